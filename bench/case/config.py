"""The learned simulator's settings: the model, its inputs and the variant, the half of a
training configuration that a rollout needs (bench.train.config.TrainConfig adds the training
half; on disk the two are one flat record, as LagrangeBench's config)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.case.features import WALL_DISTANCES
from bench.data.metadata import FEATURE_PERIODICITY
from bench.models.registry import BUILTIN_MODELS, ModelNameError, check_model_name

MODELS = BUILTIN_MODELS
MODEL_VARIANTS = ("baseline", "g")

# the lowest value of the numeric fields that have one
_MINIMUM = {
    "latent_size": 1,
    "num_mp_steps": 1,
    "blocks_per_step": 1,
    "noise_std": 0,
    "wall_distance_reach": 1,
    "input_seq_length": 2,
    "capacity_multiplier": 1,
}


def check_field(owner: str, name: str, annotation: str, v: Any) -> None:
    """A config value of the annotated type (int, float, bool, str, optional, tuple of numbers)."""

    def number(x, integer: bool) -> bool:
        if isinstance(x, bool) or not isinstance(
            x, (int, np.integer) if integer else (int, float, np.integer, np.floating)
        ):
            return False
        try:
            return integer or math.isfinite(x)
        except OverflowError:  # an integer beyond float range
            return False

    def numbers(x, integer: bool) -> bool:
        return isinstance(x, (list, tuple)) and all(number(e, integer) for e in x)

    if v is None and "None" in str(annotation):
        return
    check, what = {
        "int": (lambda: number(v, True), "an integer"),
        "float": (lambda: number(v, False), "a finite number"),
        "bool": (lambda: isinstance(v, (bool, np.bool_)), "true or false"),
        "str": (lambda: isinstance(v, str), "a string"),
        "tuple[int, ...]": (lambda: numbers(v, True), "a list of integers"),
        "tuple[float, ...]": (lambda: numbers(v, False), "a list of finite numbers"),
    }.get(str(annotation).replace(" | None", ""), (lambda: True, ""))
    if not check():
        raise ValueError(f"{owner} {name} must be {what}, got {v!r}; fix {name} in experiments/train.yaml")


def check_minimum(owner: str, config: Any, minimum: dict[str, float]) -> None:
    for name, lowest in minimum.items():
        v = getattr(config, name)
        if v is not None and v < lowest:
            fix = "pass --steps N >= 0 or fix step_max" if name == "step_max" else f"fix {name}"
            raise ValueError(f"{owner} {name} must be >= {lowest:g}, got {v!r}; {fix} in experiments/train.yaml")


@dataclass(frozen=True)
class CaseConfig:
    # "baseline" or "g" (external force removed from the target, added back at inference)
    variant: str = "baseline"
    # model: "gns" (latent_size = MLP width), "segnn" (latent_size = scalar units, isotropic stats),
    # or a researcher's own as "package.module:factory" (bench.models.registry)
    model: str = "gns"
    latent_size: int = 128
    num_mp_steps: int = 10
    blocks_per_step: int = 2
    # SEGNN only (LagrangeBench's model keys): spherical-harmonics orders of the attributes and of
    # the hidden irreps, how the velocity attribute aggregates the history ("avg" | "last"), and
    # the decoder's gated blocks (None: blocks_per_step, as LagrangeBench 0.2.0 builds it)
    segnn_lmax_attributes: int = 1
    segnn_lmax_hidden: int = 1
    segnn_velocity_aggregate: str = "avg"
    segnn_decoder_blocks: int | None = None
    # the training noise: the normalisation statistics include it (LagrangeBench), and the `_g`
    # force treatment scales with it
    noise_std: float = 3e-4
    input_seq_length: int = 6
    magnitude_features: bool = False
    capacity_multiplier: float | None = None  # None: 1.25, or 2.0 for walled scenes
    # which axes the model's graph and features wrap: "scene", the scene's (walls are walls, with a
    # `bound` feature per walled axis); "lagrangebench", LagrangeBench's reading of the metadata
    # (every axis periodic as soon as one flag is, `bound` only when none is), for models trained
    # by LagrangeBench, whose walled datasets say periodic everywhere. The relaxation, the metrics
    # and the divergence test always keep the scene's walls.
    feature_periodicity: str = "scene"
    # where the `bound` feature (distance to the walls, per walled axis, over the connectivity
    # radius) measures from: "bounds", the dataset's bounds, clipped at 1 (LagrangeBench; the bounds
    # lie 2.5 dx beyond the stored wall layer, so every fluid particle inside reads 1), or
    # "wall_layer", the stored wall layer, clipped at wall_distance_reach radii
    # (bench.case.features.feature_config)
    wall_distance: str = "bounds"
    wall_distance_reach: float = 1.0

    def __post_init__(self):
        owner = type(self).__name__
        for f in dataclasses.fields(self):
            check_field(owner, f.name, f.type, getattr(self, f.name))
        try:
            check_model_name(self.model)
        except ModelNameError as e:
            raise ValueError(str(e)) from None
        if self.variant not in MODEL_VARIANTS:
            raise ValueError(f"variant must be 'baseline' or 'g', got {self.variant!r}")
        if self.segnn_velocity_aggregate not in ("avg", "last"):
            raise ValueError(f"segnn_velocity_aggregate must be 'avg' or 'last', got {self.segnn_velocity_aggregate!r}")
        if self.wall_distance not in WALL_DISTANCES:
            raise ValueError(f"wall_distance must be one of {', '.join(WALL_DISTANCES)}, got {self.wall_distance!r}")
        if self.feature_periodicity not in FEATURE_PERIODICITY:
            raise ValueError(
                f"feature_periodicity must be one of {', '.join(FEATURE_PERIODICITY)}, got {self.feature_periodicity!r}"
            )
        check_minimum(owner, self, _MINIMUM)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CaseConfig":
        """The config of a record that holds exactly this class's fields (unknown keys refused)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
        return cls(**d)

    @classmethod
    def from_record(cls, d: dict[str, Any]) -> "CaseConfig":
        """The case half of a flat training record (a checkpoint's config): the training keys are
        not the simulator's concern and are left out."""
        known = {f.name for f in dataclasses.fields(CaseConfig)}
        return CaseConfig(**{k: v for k, v in d.items() if k in known})
