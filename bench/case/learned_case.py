"""A learned simulator resolved for one dataset: force treatment, features, normalisation
statistics, graph and model, from a training config and the dataset's metadata.

What `Trainer` trains and what `bench.case.simulator.Simulator` rolls out; building one reads the
metadata and the training split's particle tags (SEGNN needs to know whether the particles are
all of one kind), never a trajectory's positions."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from bench.case import graph as nb
from bench.case.config import CaseConfig
from bench.case.external_force import ForceTreatment, resolve_force_treatment
from bench.case.features import FeatureConfig, NormalizationStats, feature_config, normalization_stats
from bench.case.step import StepStatic, graph_features
from bench.data.h5format import split_particle_types
from bench.data.metadata import load_metadata, model_periodicity
from bench.models.gns import GNS
from bench.models.registry import ModelInputs, resolve_model
from bench.scenes import scene_from_metadata


@dataclass(frozen=True)
class LearnedCase:
    config: CaseConfig  # or a TrainConfig, which holds one
    dataset_dir: Path
    metadata: dict
    scene: Any  # bench.scenes.Scene, or None for a foreign dataset
    force: ForceTreatment
    fcfg: FeatureConfig
    stats: NormalizationStats
    graph: nb.GraphSpec
    model: Any  # GNS, SEGNN or the module of a model factory (bench.models.registry)

    @classmethod
    def resolve(
        cls, config: CaseConfig, dataset_dir: str | Path, particle_types: list[np.ndarray] | None = None
    ) -> "LearnedCase":
        """`particle_types`: the training split's tags, if the caller has read them already."""
        dataset_dir = Path(dataset_dir)
        metadata = load_metadata(dataset_dir)
        scene = scene_from_metadata(metadata)
        isl = config.input_seq_length
        force = resolve_force_treatment(scene, metadata, config.variant, noise_std=config.noise_std)
        periodic = model_periodicity(metadata, config.feature_periodicity)
        fcfg = feature_config(
            metadata,
            scene,
            config.magnitude_features,
            force_fn=force.input_feature_fn,
            input_seq_length=isl,
            periodic=periodic,
            wall_distance=config.wall_distance,
            wall_distance_reach=config.wall_distance_reach,
        )
        entry = resolve_model(config.model)
        # SEGNN uses isotropic statistics (one mean/std for all axes), as LagrangeBench
        stats = normalization_stats(metadata, config.noise_std, isotropic=entry.isotropic_statistics)
        graph = nb.graph_spec(metadata, config.capacity_multiplier, periodic=periodic)
        if config.model != "gns" and particle_types is None:
            particle_types = split_particle_types(dataset_dir, "train")
        model = model_for(config, int(metadata["dim"]), fcfg, particle_types)
        return cls(config, dataset_dir, metadata, scene, force, fcfg, stats, graph, model)

    @property
    def isl(self) -> int:
        return self.config.input_seq_length

    @property
    def step_static(self) -> StepStatic:
        return StepStatic(self.model, self.fcfg, self.graph, self.force, self.isl)

    def parameter_shapes(self, window: np.ndarray, particle_type: np.ndarray) -> Any:
        """The model's parameters as a shape/dtype pytree (traced, never run), from one input
        window (N, isl, dim): a checkpoint's target structure."""
        nbrs = nb.allocate(self.graph, window[:, self.isl - 1])

        def init(window, particle_type, nbrs, stats):
            feats, _ = graph_features(self.step_static, window, particle_type, nbrs, stats)
            # shapes only: the key's value does not matter
            return self.model.init(jax.random.PRNGKey(0), feats, particle_type)

        # the features are traced with the model, not computed: nothing here is compiled
        return jax.eval_shape(init, window, particle_type, nbrs, self.stats)


def build_model(
    config: CaseConfig,
    dim: int,
    *,
    bound_axes: tuple[int, ...] | None = None,
    has_force: bool = False,
    homogeneous_particles: bool = True,
    receivers_sorted: bool = False,
):
    """The model `config` names, for inputs with a `bound` feature on `bound_axes` (None: no
    walled axis), a `force` feature when `has_force`, and particle types unless all are one kind.
    `receivers_sorted`: the graph's receivers come ascending (bench's cell list), which the GNS's
    segment sums may assume. A `package.module:factory` gets these as a `ModelInputs`."""
    entry = resolve_model(config.model)
    if not entry.builtin:
        inputs = ModelInputs(
            dim=dim,
            n_velocities=config.input_seq_length - 1,
            bound_axes=tuple(bound_axes or ()),
            has_force=has_force,
            has_magnitudes=config.magnitude_features,
            homogeneous_particles=homogeneous_particles,
            receivers_sorted=receivers_sorted,
        )
        return entry.factory(config, inputs)
    if config.model == "gns":
        return GNS(
            particle_dimension=dim,
            latent_size=config.latent_size,
            blocks_per_step=config.blocks_per_step,
            num_mp_steps=config.num_mp_steps,
            receivers_sorted=receivers_sorted,
        )
    # imported here: e3nn (and the scipy it loads) takes seconds, which a GNS-only process never needs
    from bench.models.segnn import segnn_for

    return segnn_for(
        dim,
        has_bound=bool(bound_axes),
        has_force=has_force,
        homogeneous_particles=homogeneous_particles,
        has_magnitudes=config.magnitude_features,
        n_vels=config.input_seq_length - 1,
        scalar_units=config.latent_size,
        num_mp_steps=config.num_mp_steps,
        blocks_per_step=config.blocks_per_step,
        lmax_attributes=config.segnn_lmax_attributes,
        lmax_hidden=config.segnn_lmax_hidden,
        velocity_aggregate=config.segnn_velocity_aggregate,
        decoder_blocks=config.segnn_decoder_blocks,
        bound_axes=bound_axes or None,
    )


def model_for(config: CaseConfig, dim: int, fcfg: FeatureConfig, particle_types: list[np.ndarray] | None):
    """`build_model` for the inputs `fcfg` builds; SEGNN (and a factory's model) are told whether
    the training split's particles are all of one type."""
    homogeneous = True
    if config.model != "gns":
        types = np.unique(np.concatenate([np.unique(t) for t in particle_types]))
        homogeneous = len(types) == 1
    # the training graph's receivers are ascending (bench/sph/cell_list.py)
    return build_model(
        config,
        dim,
        bound_axes=tuple(fcfg.non_periodic_axes) or None,
        has_force=fcfg.force_fn is not None,
        homogeneous_particles=homogeneous,
        receivers_sorted=True,
    )
