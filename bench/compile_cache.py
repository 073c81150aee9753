"""A persistent XLA compilation cache for bench tasks, kept beside the run store.

A `bench run all` compiles the same executables again and again: every tuning and test rollout of
a scene builds a fresh Simulator (or a pool worker has never seen it), and a rollout whose
neighbour list grows recompiles its step for each new capacity, the same capacities in every run
of that model (`bucket` rounds them). In-memory caches do not survive a new process, a dropped
simulator (`release_compiled_if_crowded`) or a resumed run. On disk they do, and a rollout whose
compilation is most of its time (a small scene's) then takes a fraction of it.

jax reads the directory when it first compiles with one set; an explicit JAX_COMPILATION_CACHE_DIR
in the environment wins, so a user can share one cache between run stores or turn it off
(JAX_ENABLE_COMPILATION_CACHE=false), and so does JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_FOLDER = "xla_cache"
# below this a compilation is cheaper than reading and deserialising its entry
MIN_COMPILE_TIME_S = 0.2


def enable_compilation_cache(runs_dir: str | Path) -> Path:
    """Cache compiled executables under runs_dir/xla_cache (or where the environment says).

    Returns the directory in use."""
    import jax

    env = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    folder = Path(env) if env else Path(runs_dir) / CACHE_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    min_s = os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_s) if min_s else MIN_COMPILE_TIME_S)
    return folder
