"""Trained models from elsewhere for `bench run all --pretrained DIR`: LagrangeBench 0.2.0
checkpoint folders found under DIR, by (scene, model), used instead of training.

A LagrangeBench run folder is `{model}_{dataset}_{date}/` with its checkpoint files and `best/`
(the checkpoint of the lowest validation loss, the one its `infer` mode evaluates); the scene comes
from the run config's dataset (`dataset.name`, else the folder name of `dataset.src`, e.g.
`2D_LDC_2708_10kevery100` -> ldc2d). LagrangeBench publishes no `_g` models: only baseline
trainings are replaced.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from bench.models.lagrangebench_checkpoint import PARAMS_ARRAY, PARAMS_TREE, read_checkpoint
from bench.scenes import SCENES

_DATASET = re.compile(r"(?i)(?:^|[^0-9a-z])([23])d_(tgv|rpf|ldc|dam)")
_NAME = re.compile(r"(?i)^(tgv|rpf|ldc|dam)_?([23])d$")


def scene_of_run(config: dict) -> str | None:
    """The bench scene of a LagrangeBench run config, or None when it names none."""
    ds = config.get("dataset") or {}
    name = str(ds.get("name") or "")
    m = _NAME.match(name)
    if m:
        return f"{m.group(1).lower()}{m.group(2)}d"
    m = _DATASET.search(Path(str(ds.get("src") or "")).name)
    if m:
        return f"{m.group(2).lower()}{m.group(1)}d"
    return None


def find_lagrangebench_checkpoints(root: str | Path) -> dict[tuple[str, str], Path]:
    """(scene, model) -> checkpoint folder (a run's best/ where it has one) under `root`.
    Two checkpoints of the same (scene, model), or one whose scene cannot be told, is a
    ValueError naming the folders."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"--pretrained {root}: not a folder; pass the folder holding LagrangeBench checkpoint folders")
    found: dict[tuple[str, str], Path] = {}
    runs = sorted({p.parent for p in root.rglob(PARAMS_TREE)})
    runs = [r for r in runs if not (r.name == "best" and r.parent in runs)]  # a run with best/: best/
    for run in runs:
        folder = run / "best" if (run / "best" / PARAMS_TREE).is_file() else run
        ckpt = read_checkpoint(folder)
        model = str((ckpt.config.get("model") or {}).get("name", "")).lower()
        scene = scene_of_run(ckpt.config)
        if scene not in SCENES:
            raise ValueError(
                f"{folder}: cannot tell its scene from the run config's dataset "
                f"({(ckpt.config.get('dataset') or {}).get('src')!r}); move it out of --pretrained"
            )
        key = (scene, model)
        if key in found:
            raise ValueError(
                f"--pretrained {root}: two {model} checkpoints of {scene} ({found[key]} and {folder}); keep one"
            )
        found[key] = folder
    return found


def checkpoint_fingerprint(folder: str | Path) -> str:
    """Hash of the parameter files: a changed checkpoint gives a new import run."""
    folder = Path(folder)
    h = hashlib.sha256()
    for name in (PARAMS_TREE, PARAMS_ARRAY, "metadata_ckp.json"):
        p = folder / name
        h.update(name.encode() + (p.read_bytes() if p.is_file() else b"-"))
    return h.hexdigest()[:16]
