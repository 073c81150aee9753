"""Experiment specs (experiments/benchmark.yaml) and what each scene needs.

A spec is resolved once per preset into: the scenes, the models, the variants of each scene
(`_g` only where the scene has an external force), the table rows of each scene (Table 1's
structure), the tuning chains (one per tuned model, scene and variant) and the grids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bench.case.config import MODELS
from bench.models.registry import ModelNameError, model_label, resolve_model
from bench.paper_numbers import TABLE3
from bench.scene_file import SceneFileError
from bench.scenes import BUILTIN_SCENES, PRESETS, SCENES, Scene, get_scene, is_scene_file

# shipped in the package (a clone also reaches it as experiments/, a link to bench/experiments/)
DEFAULT_SPEC = Path(__file__).resolve().parents[1] / "experiments" / "benchmark.yaml"
KEYS = {
    "models",
    "tune_models",
    "alpha_grid",
    "loops_grid",
    "beta_grid",
    "viscous_min_gain",
    "alpha_margin",
    "metric_guard",
    "paper_setting",
    "relax_without_momentum",
    "relax_complete_walls",
    "valid_trajs",
    "test_trajs",
    "metric_stride",
    "timing_loops",
    "scenes",
    "seeds",
    "workers",
    "pretrained",
}
PAPER_SETTING_SUFFIX = " (paper's setting)"
TIMING_SCENES = ("rpf2d", "rpf3d")  # the paper's Table 4
TIMING_ALPHA = 0.001  # as the authors' timing runs


@dataclass(frozen=True)
class Row:
    """One row of Tables 1/2: a model variant with or without (tuned) relaxation."""

    scene: str
    model: str
    variant: str  # baseline | g
    relax: str  # none | p | p_nu | paper (the paper's Table 3 setting of the scene)

    @property
    def label(self) -> str:
        paper_nu = self.relax == "paper" and bool(TABLE3[self.scene][2])
        subs = (
            (["g"] if self.variant == "g" else [])
            + (["p"] if self.relax in ("p", "p_nu", "paper") else [])
            + (["ν"] if self.relax == "p_nu" or paper_nu else [])
        )
        label = model_label(self.model) + ("_" + ",".join(subs) if subs else "")
        return label + (PAPER_SETTING_SUFFIX if self.relax == "paper" else "")


@dataclass(frozen=True)
class Spec:
    preset: str
    scenes: tuple[str, ...]
    models: tuple[str, ...]
    tune_models: tuple[str, ...]
    alpha_grid: tuple[float, ...]
    loops_grid: tuple[int, ...]
    beta_grid: tuple[float, ...]
    viscous_min_gain: float
    alpha_margin: float  # a choice needs its loops at alpha_margin x alpha to survive too (1: no margin)
    valid_trajs: int
    test_trajs: int
    metric_stride: int
    timing_loops: tuple[int, ...]
    workers: int = 1  # local process-pool size of `bench run all` when --workers is not given
    # a folder of LagrangeBench checkpoints used instead of the matching baseline trainings
    # (bench.harness.pretrained); None: every model is trained
    pretrained: str | None = None
    # no choice with a validation MSE, Sinkhorn or MSE_Ekin above metric_guard x the unrelaxed
    # model's (bench.harness.tuning.guarded); None: the paper's recipe, no guard
    metric_guard: float | None = None
    # training seeds per (scene, model, variant): the replicates every table row is evaluated on
    # (tuning runs on seed 0 alone, as the paper tuned once); 1: one training per model
    seeds: int = 1
    # every tuned variant also evaluated at the paper's Table 3 (loops, alpha, beta) of its scene
    paper_setting: bool = True
    # scenes whose relaxed rollouts (tuning, tuned and paper's-setting rows) move the input window
    # with the relaxation, so its displacement does not become velocity (RelaxParams.momentum);
    # the others keep the authors' behaviour
    relax_without_momentum: tuple[str, ...] = ()
    # scenes whose relaxed rollouts relax against the tank's walls rebuilt to the solver's layers
    # (RelaxParams.complete_walls; the datasets store one); the others against the stored layer,
    # as the authors' code does
    relax_complete_walls: tuple[str, ...] = ()

    def relax_momentum(self, scene: str) -> bool:
        """Whether the relaxation of `scene` carries its displacement into the next velocity."""
        return scene not in self.relax_without_momentum

    def relax_flags(self, scene: str) -> dict[str, bool]:
        """The RelaxParams flags of every relaxed rollout of `scene` (momentum, complete_walls)."""
        return {"momentum": self.relax_momentum(scene), "complete_walls": scene in self.relax_complete_walls}

    def scene(self, name: str) -> Scene:
        return SCENES[name]

    def variants(self, scene: str) -> tuple[str, ...]:
        return ("baseline", "g") if SCENES[scene].has_external_force else ("baseline",)

    def n_steps(self, scene: str) -> int:
        return SCENES[scene].preset(self.preset).n_rollout_steps

    def trainings(self) -> list[tuple[str, str, str]]:
        return [(s, m, v) for s in self.scenes for m in self.models for v in self.variants(s)]

    @property
    def seed_list(self) -> tuple[int, ...]:
        return tuple(range(self.seeds))

    def chains(self) -> list[tuple[str, str, str]]:
        """(scene, model, variant) tuned with the three-step recipe: the baseline model of every
        scene and the _g model of scenes with a force (RPF 2D: only _g, as the paper's rows)."""
        out = []
        for s in self.scenes:
            for m in self.tune_models:
                for v in self.variants(s):
                    if s == "rpf2d" and v == "baseline":
                        continue  # the paper's Table 1 has no GNS_p row for RPF 2D
                    out.append((s, m, v))
        return out

    def rows(self, scene: str, model: str) -> list[Row]:
        """Table 1's structure: the trained variants, then each tuned variant with relaxation (p)
        and with the viscous term (p_nu; evaluated and shown only where tuning kept beta > 0)."""
        rows = [Row(scene, model, v, "none") for v in self.variants(scene)]
        tuned = {v for s, _, v in self.chains() if s == scene}
        for v in self.variants(scene):
            if v in tuned:
                rows += [Row(scene, model, v, "p"), Row(scene, model, v, "p_nu")]
        if self.paper_setting and scene in TABLE3:
            rows += [Row(scene, model, v, "paper") for v in self.variants(scene) if v in tuned]
        return rows

    def timing_scenes(self) -> tuple[str, ...]:
        return tuple(s for s in TIMING_SCENES if s in self.scenes)


def load_benchmark_spec(
    preset: str, path: str | Path | None = None, scenes: list[str] | None = None, pretrained: str | Path | None = None
) -> Spec:
    """The spec of one preset from `path` (default experiments/benchmark.yaml); a bad file, key or
    value raises ValueError naming the file, the key and what is allowed."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    path = Path(DEFAULT_SPEC if path is None else path)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ValueError(
            f"{path}: cannot read the experiment spec ({_one_line(e)}); pass a YAML file like "
            "experiments/benchmark.yaml"
        ) from None
    presets = raw.get("presets") if isinstance(raw, dict) else None
    block = presets.get(preset) if isinstance(presets, dict) else None
    if not isinstance(block, dict):
        raise ValueError(f"{path}: no block presets.{preset} (a mapping of {', '.join(sorted(KEYS))})")
    unknown = set(block) - KEYS
    if unknown:
        raise ValueError(
            f"{path}: unknown key(s) {sorted(unknown, key=str)} in preset {preset!r}; allowed: "
            f"{', '.join(sorted(KEYS))}"
        )
    where = f"{path} (preset {preset})"
    names = tuple(scenes or _seq(block, "scenes", str, where) or BUILTIN_SCENES)
    try:  # a scene file is read and known from here on, by its name
        names = tuple(get_scene(s).name if is_scene_file(s) else s for s in names)
    except SceneFileError as e:
        raise ValueError(str(e) if scenes else f"{where}: scenes: {e}") from None
    bad = [s for s in names if s not in SCENES]
    if bad:
        source = "" if scenes else f"{where}: scenes: "
        raise ValueError(f"{source}unknown scene(s) {bad}; choose from {', '.join(SCENES)}")
    models = _seq(block, "models", str, where, MODELS)
    tune = _seq(block, "tune_models", str, where, models[:1])
    for m in (*models, *tune):
        try:  # a researcher's model is imported now, so a wrong name stops the chain before it starts
            resolve_model(m)
        except ModelNameError as e:
            raise ValueError(f"{where}: {e}") from None
    if len(set(models)) != len(models) or not set(tune) <= set(models) or not tune:
        raise ValueError(
            f"{where}: models {list(models)} / tune_models {list(tune)}: each model once, tune_models non-empty "
            "and within models"
        )
    alpha = _seq(block, "alpha_grid", float, where, minimum=0, strict=True, required=True)
    loops = _seq(block, "loops_grid", int, where, minimum=1, required=True)
    beta = _seq(block, "beta_grid", float, where, minimum=0, strict=True, required=True)
    if not alpha:
        raise ValueError(f"{where}: alpha_grid is empty; give at least one alpha > 0")
    return Spec(
        preset=preset,
        scenes=names,
        models=models,
        tune_models=tune,
        alpha_grid=alpha,
        loops_grid=loops,
        beta_grid=beta,
        viscous_min_gain=_number(block, "viscous_min_gain", float, where, 0.01, minimum=0),
        alpha_margin=_number(block, "alpha_margin", float, where, 1.0, minimum=1),
        metric_guard=None
        if block.get("metric_guard") is None
        else _number(block, "metric_guard", float, where, None, minimum=1),
        valid_trajs=_number(block, "valid_trajs", int, where, -1, minimum=-1),
        test_trajs=_number(block, "test_trajs", int, where, -1, minimum=-1),
        metric_stride=_number(block, "metric_stride", int, where, 10, minimum=1),
        timing_loops=_seq(block, "timing_loops", int, where, (0, 1, 3, 5), minimum=0),
        workers=_number(block, "workers", int, where, 1, minimum=1),
        seeds=_number(block, "seeds", int, where, 1, minimum=1),
        paper_setting=_flag(block, "paper_setting", where, True),
        relax_without_momentum=_scene_names(block, "relax_without_momentum", where),
        relax_complete_walls=_walled_scene_names(block, "relax_complete_walls", where),
        pretrained=str(pretrained) if pretrained is not None else _pretrained(block, where),
    )


def _walled_scene_names(block: dict, key: str, where: str) -> tuple[str, ...]:
    names = _scene_names(block, key, where)
    open_ = [s for s in names if not SCENES[s].has_walls]
    if open_:
        raise ValueError(f"{where}: {key}: {open_} have no walls to complete; list scenes with walls only")
    return names


def _scene_names(block: dict, key: str, where: str) -> tuple[str, ...]:
    names = _seq(block, key, str, where)
    bad = [s for s in names if s not in SCENES]
    if bad:
        raise ValueError(f"{where}: {key}: unknown scene(s) {bad}; choose from {', '.join(SCENES)}")
    return names


def _flag(block: dict, key: str, where: str, default: bool) -> bool:
    v = block.get(key, default)
    if not isinstance(v, bool):
        raise ValueError(f"{where}: {key} must be true or false, got {v!r}")
    return v


def _pretrained(block: dict, where: str) -> str | None:
    v = block.get("pretrained")
    if v is not None and not isinstance(v, str):
        raise ValueError(f"{where}: pretrained must be a folder path (or null), got {v!r}")
    return v


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def _convert(value: Any, kind: type, key: str, where: str, minimum: float | None, strict: bool):
    """One value of `key`: a number of `kind` (an int where kind is int), finite, >= minimum
    (> minimum where strict); else a ValueError naming the key and the value."""
    try:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if kind is int:
            ok = ok and float(value).is_integer()
        elif kind is str:
            ok = isinstance(value, str)
        if ok and minimum is not None:
            ok = value > minimum if strict else value >= minimum
    except OverflowError:  # an integer beyond float range
        ok = False
    if not ok:
        what = {int: "an integer", float: "a finite number", str: "a name"}[kind]
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        raise ValueError(f"{where}: {key} value {value!r} is not {what}{bound}; fix {key} in the spec")
    return kind(value)


def _seq(block, key, kind, where, default=(), minimum=None, strict=False, required=False) -> tuple:
    if key not in block or block[key] is None:
        if required:
            raise ValueError(f"{where}: missing key {key}; add it (see experiments/benchmark.yaml)")
        return tuple(default)
    values = block[key]
    if not isinstance(values, (list, tuple)):
        raise ValueError(f"{where}: {key} must be a list, got {values!r}; write it as [a, b, ...]")
    return tuple(_convert(v, kind, key, where, minimum, strict) for v in values)


def _number(block, key, kind, where, default, minimum=None):
    return _convert(block[key], kind, key, where, minimum, False) if key in block else default
