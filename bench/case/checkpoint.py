"""Training checkpoints: one msgpack file with everything a resume needs, plus the config as JSON.

Layout of a checkpoint folder (`<out>/latest/`, `<out>/best/`):

    checkpoint.msgpack   flax.serialization.msgpack_serialize of
                         {"format", "params", "opt_state", "step", "jax_key", "numpy_rng",
                          "config", "extra"}
                         params / opt_state: flax.serialization.to_state_dict (nested dicts of
                         numpy arrays; optax namedtuples become dicts), restored onto a template
                         pytree with from_state_dict. numpy_rng, config and extra are JSON strings
                         (the PCG64 state holds 128-bit integers, which msgpack cannot).
    config.json          the TrainConfig, for people and tools (the msgpack copy is authoritative)

Every file is written atomically: to a temporary file in the same folder, fsync, then os.replace.
The msgpack file alone is the resume state, so a crash leaves either the old or the new checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from bench.atomic import atomic_file

FORMAT = 1
CHECKPOINT_FILE = "checkpoint.msgpack"
CONFIG_JSON = "config.json"
REQUIRED = {"format", "params", "opt_state", "step", "jax_key", "numpy_rng", "config", "extra"}


@dataclass
class Checkpoint:
    params: Any
    opt_state: Any
    step: int
    jax_key: np.ndarray
    numpy_rng: dict
    config: dict
    extra: dict = field(default_factory=dict)


def atomic_write(path: str | Path, data: bytes) -> None:
    """`data` as file `path`, all or nothing (bench.atomic.atomic_file)."""
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)


def _numpy_tree(tree):
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)


def save_checkpoint(
    folder: str | Path,
    *,
    params,
    opt_state,
    step: int,
    jax_key,
    numpy_rng: dict,
    config: dict,
    extra: dict | None = None,
) -> Path:
    """Write `folder/checkpoint.msgpack` and `folder/config.json`; return the msgpack path."""
    folder = Path(folder)
    payload = {
        "format": FORMAT,
        "params": serialization.to_state_dict(_numpy_tree(params)),
        "opt_state": serialization.to_state_dict(_numpy_tree(opt_state)),
        "step": int(step),
        "jax_key": np.asarray(jax_key),
        "numpy_rng": json.dumps(numpy_rng),
        "config": json.dumps(config),
        "extra": json.dumps(extra or {}),
    }
    path = folder / CHECKPOINT_FILE
    atomic_write(path, serialization.msgpack_serialize(payload))
    atomic_write(folder / CONFIG_JSON, (json.dumps(config, indent=2) + "\n").encode())
    return path


def _as_template_dtypes(template, tree):
    # a checkpoint's parameters take the template's dtypes (a float64 leaf restored as it was
    # would run the model in float64, twice as slow)
    return jax.tree.map(lambda t, x: np.asarray(x, dtype=t.dtype) if hasattr(t, "dtype") else x, template, tree)


def load_checkpoint(folder: str | Path, params_template=None, opt_state_template=None) -> Checkpoint:
    """Read a checkpoint folder (or its msgpack file). With templates, params/opt_state come back as
    those pytrees (optax state namedtuples included); without, as the raw nested dicts."""
    path = Path(folder)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint here (expected {CHECKPOINT_FILE})")
    try:
        raw = serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # msgpack raises ValueError, TypeError, its own FormatError/StackError, ...
        raise ValueError(
            f"{path}: not a readable checkpoint ({type(e).__name__}: {' '.join(str(e).split())}); "
            "the file is truncated or corrupt: restore it from a copy, or start the training over "
            "(`bench train ... --restart`)"
        ) from None
    if not isinstance(raw, dict) or not REQUIRED <= set(raw):
        raise ValueError(
            f"{path}: not a bench checkpoint (needs the entries {', '.join(sorted(REQUIRED))}); "
            "pass a folder written by `bench train`"
        )
    if raw.get("format") != FORMAT:
        raise ValueError(f"{path}: checkpoint format {raw.get('format')!r}, this code reads {FORMAT}")
    params, opt_state = raw["params"], raw["opt_state"]
    if params_template is not None:
        params = _as_template_dtypes(params_template, serialization.from_state_dict(params_template, params))
    if opt_state_template is not None:
        opt_state = _as_template_dtypes(
            opt_state_template, serialization.from_state_dict(opt_state_template, opt_state)
        )
    return Checkpoint(
        params=params,
        opt_state=opt_state,
        step=int(raw["step"]),
        jax_key=np.asarray(raw["jax_key"]),
        numpy_rng=json.loads(raw["numpy_rng"]),
        config=json.loads(raw["config"]),
        extra=json.loads(raw["extra"]),
    )
