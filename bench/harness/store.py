"""The run store: one folder per run, named by a stable hash of its full configuration.

    RUNS/store/<key>/           written atomically when the run ends (bench/atomic.py)
        record.json             {key, kind, config, status: done|failed, error, result, env, times}
        ...                     the run's own files (an evaluation: summary.json, metrics.csv, ...)
    RUNS/store/.running/<key>   a marker while a run is in progress (pid, host, start time)

The key hashes the task's configuration, the code version (`bench.__version__`) and the
fingerprint of the dataset it reads, so a changed config, code version or dataset gives a new
run and never reuses a stale result. A killed run leaves at most a stale `.running` marker and a
temporary dot-folder, never a record: `bench run all` after a kill recomputes exactly the runs
without a `done` record. Status "pending" is a planned run without a record or marker.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from bench.atomic import atomic_folder

STORE = "store"
RUNNING = ".running"


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def run_key(config: dict[str, Any]) -> str:
    """A stable 16-hex-digit key of a run's full configuration (dict order does not matter)."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()[:16]


def dataset_fingerprint(folder: str | Path) -> str:
    """Hash of metadata.json and the split files' sizes: changes when the dataset is regenerated
    with other settings, stays when it is copied. Missing folder: 'absent' (the run will make it)."""
    folder = Path(folder)
    meta = folder / "metadata.json"
    if not meta.is_file():
        return "absent"
    h = hashlib.sha256(meta.read_bytes())
    for split in ("train", "valid", "test"):
        p = folder / f"{split}.h5"
        h.update(f"{split}:{p.stat().st_size if p.is_file() else -1}".encode())
    return h.hexdigest()[:16]


def environment() -> dict[str, Any]:
    import bench

    env = {
        "bench": bench.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "host": socket.gethostname(),
    }
    try:
        import jax

        env["jax"] = jax.__version__
        env["device"] = str(jax.devices()[0])
    except Exception as e:  # noqa: BLE001 (environment capture must never fail a run)
        env["jax"] = f"unavailable ({e})"
    return env


@dataclass
class Record:
    key: str
    kind: str
    config: dict[str, Any]
    status: str  # done | failed | running | pending
    result: dict[str, Any]
    error: str | None = None
    started: float | None = None
    finished: float | None = None
    folder: Path | None = None
    env: dict[str, Any] | None = None  # where and with which code it ran (bench, python, jax, host)

    @property
    def wall_s(self) -> float | None:
        if self.started is None or self.finished is None:
            return None
        return self.finished - self.started


class RunStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.store = self.root / STORE
        self.running_dir = self.store / RUNNING

    def folder(self, key: str) -> Path:
        return self.store / key

    def get(self, key: str) -> Record | None:
        """The finished record of `key` (done or failed), or a 'running' placeholder, or None."""
        f = self.folder(key) / "record.json"
        if f.is_file():
            try:
                d = json.loads(f.read_text())
            except json.JSONDecodeError as e:  # cannot happen with atomic writes; say so if it does
                raise RuntimeError(f"{f}: corrupt run record ({e}); delete the folder to recompute the run") from None
            return Record(
                d["key"],
                d["kind"],
                d["config"],
                d["status"],
                d.get("result", {}),
                d.get("error"),
                d.get("started"),
                d.get("finished"),
                self.folder(key),
                d.get("env"),
            )
        marker = self.running_dir / key
        if marker.is_file():
            info = json.loads(marker.read_text() or "{}")
            return Record(key, info.get("kind", "?"), info.get("config", {}), "running", {}, None, info.get("started"))
        return None

    def is_done(self, key: str) -> bool:
        r = self.get(key)
        return r is not None and r.status == "done"

    def mark_running(self, key: str, kind: str, config: dict[str, Any]) -> None:
        self.running_dir.mkdir(parents=True, exist_ok=True)
        info = {
            "kind": kind,
            "config": config,
            "started": time.time(),
            "pid": os.getpid(),
            "host": socket.gethostname(),
        }
        tmp = self.running_dir / f".{key}.tmp"
        tmp.write_text(canonical_json(info))
        os.replace(tmp, self.running_dir / key)

    def clear_running(self, key: str) -> None:
        try:
            (self.running_dir / key).unlink()
        except FileNotFoundError:
            pass

    def write(
        self,
        key: str,
        kind: str,
        config: dict[str, Any],
        status: str,
        result: dict[str, Any],
        error: str | None,
        started: float,
        files: dict[str, Path] | None = None,
        writer=None,
    ) -> Record:
        """Write the record atomically; `writer(tmp_folder)` may add the run's own files."""
        finished = time.time()
        with atomic_folder(self.folder(key)) as tmp:
            if writer is not None:
                writer(tmp)
            env = environment()
            record = {
                "key": key,
                "kind": kind,
                "config": config,
                "status": status,
                "result": result,
                "error": error,
                "started": started,
                "finished": finished,
                "env": env,
            }
            (tmp / "record.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
        self.clear_running(key)
        return Record(key, kind, config, status, result, error, started, finished, self.folder(key), env)

    def records(self) -> Iterator[Record]:
        if not self.store.is_dir():
            return
        for p in sorted(self.store.iterdir()):
            if p.name.startswith(".") or not p.is_dir():
                continue
            r = self.get(p.name)
            if r is not None:
                yield r
        if self.running_dir.is_dir():
            for p in sorted(self.running_dir.iterdir()):
                if not p.name.startswith(".") and not (self.folder(p.name) / "record.json").is_file():
                    r = self.get(p.name)
                    if r is not None:
                        yield r
