"""Experiment specs (experiments/benchmark.yaml) and what each scene needs.

A spec is resolved once per preset into: the scenes, the models, the variants of each scene
(`_g` only where the scene has an external force), the table rows of each scene (Table 1's
structure), the tuning chains (one per tuned model, scene and variant) and the grids.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bench.scenes import PRESETS, SCENES, Scene

DEFAULT_SPEC = Path(__file__).resolve().parents[2] / "experiments" / "benchmark.yaml"
KEYS = {"models", "tune_models", "alpha_grid", "loops_grid", "beta_grid", "viscous_min_gain", "valid_trajs",
        "test_trajs", "metric_stride", "timing_loops", "scenes"}  # fmt: skip
MODELS = ("gns", "segnn")
MODEL_LABEL = {"gns": "GNS", "segnn": "SEGNN"}
TIMING_SCENES = ("rpf2d", "rpf3d")  # the paper's Table 4
TIMING_ALPHA = 0.001  # as the authors' timing runs


@dataclass(frozen=True)
class Row:
    """One row of Tables 1/2: a model variant with or without (tuned) relaxation."""

    scene: str
    model: str
    variant: str  # baseline | g
    relax: str  # none | p | p_nu

    @property
    def label(self) -> str:
        subs = (["g"] if self.variant == "g" else []) + (["p"] if self.relax in ("p", "p_nu") else []) + (
            ["ν"] if self.relax == "p_nu" else [])  # fmt: skip
        return MODEL_LABEL[self.model] + ("_" + ",".join(subs) if subs else "")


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
    valid_trajs: int
    test_trajs: int
    metric_stride: int
    timing_loops: tuple[int, ...]

    def scene(self, name: str) -> Scene:
        return SCENES[name]

    def variants(self, scene: str) -> tuple[str, ...]:
        return ("baseline", "g") if SCENES[scene].has_external_force else ("baseline",)

    def n_steps(self, scene: str) -> int:
        return SCENES[scene].preset(self.preset).n_rollout_steps

    def trainings(self) -> list[tuple[str, str, str]]:
        return [(s, m, v) for s in self.scenes for m in self.models for v in self.variants(s)]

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
        return rows

    def timing_scenes(self) -> tuple[str, ...]:
        return tuple(s for s in TIMING_SCENES if s in self.scenes)


def load_spec(preset: str, path: str | Path = DEFAULT_SPEC, scenes: list[str] | None = None) -> Spec:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    path = Path(path)
    raw = yaml.safe_load(path.read_text()) or {}
    block: dict[str, Any] = (raw.get("presets") or {}).get(preset)
    if block is None:
        raise ValueError(f"{path}: no block for preset {preset!r}")
    unknown = set(block) - KEYS
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {sorted(unknown)} in preset {preset!r}; allowed: {', '.join(sorted(KEYS))}")
    names = tuple(scenes or block.get("scenes") or SCENES)
    bad = [s for s in names if s not in SCENES]
    if bad:
        raise ValueError(f"unknown scene(s) {bad}; choose from {', '.join(SCENES)}")
    models = tuple(block.get("models", MODELS))
    tune = tuple(block.get("tune_models", models[:1]))
    if any(m not in MODELS for m in models) or not set(tune) <= set(models) or not tune:
        raise ValueError(f"{path}: models {models} / tune_models {tune} must be among {MODELS}, tune_models non-empty and within models")
    alpha = tuple(float(a) for a in block["alpha_grid"])
    loops = tuple(int(n) for n in block["loops_grid"])
    beta = tuple(float(b) for b in block["beta_grid"])
    if not alpha or min(alpha) <= 0 or (loops and min(loops) < 1) or (beta and min(beta) <= 0):
        raise ValueError(f"{path}: alpha_grid must be non-empty and > 0, loops_grid >= 1, beta_grid > 0 (preset {preset})")
    return Spec(
        preset=preset, scenes=names, models=models, tune_models=tune, alpha_grid=alpha, loops_grid=loops,
        beta_grid=beta, viscous_min_gain=float(block.get("viscous_min_gain", 0.01)),
        valid_trajs=int(block.get("valid_trajs", -1)), test_trajs=int(block.get("test_trajs", -1)),
        metric_stride=int(block.get("metric_stride", 10)),
        timing_loops=tuple(int(n) for n in block.get("timing_loops", (0, 1, 3, 5))),
    )  # fmt: skip
