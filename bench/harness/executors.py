"""Where tasks run: in this process (default), a local process pool, or a Dask cluster.

All three take the same task dicts and the same `execute_task`; a stage is a list of independent
tasks, so datasets, trainings and evaluations scale out the same way. Dask is also the route to
Slurm/PBS: start a dask-jobqueue cluster and pass its scheduler address.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import signal
import time
from typing import Any, Callable, Iterator

from bench.harness.tasks import execute_task

Done = Callable[[dict[str, Any]], None]
# an aborted chain's workers get this long after a SIGINT to stop by themselves (their run's
# marker and temporary folder cleared) before they are terminated: a step of a model whose
# particles piled up can stay inside one XLA call for minutes, and Python raises
# KeyboardInterrupt only after it returns
ABORT_GRACE_S = 15.0


class InProcessExecutor:
    name = "in-process"
    parallelism = 1

    def run(self, tasks: list[dict[str, Any]], runs_dir: str) -> Iterator[dict[str, Any]]:
        for task in tasks:
            yield execute_task(task, runs_dir)

    def close(self, abort: bool = False) -> None:
        pass


class ProcessPoolExecutor:
    """A pool of `workers` spawned processes (spawn: jax is not fork-safe)."""

    name = "process pool"

    def __init__(self, workers: int):
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.workers = self.parallelism = workers
        self.pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))

    def run(self, tasks, runs_dir):
        futures = [self.pool.submit(execute_task, t, runs_dir) for t in tasks]
        for f in cf.as_completed(futures):
            yield f.result()

    def close(self, abort: bool = False) -> None:
        """Wait for the running tasks; `abort` (the chain was interrupted or failed): cancel the
        queued ones and stop the workers, each left with at most a stale marker for `bench run all`
        to recompute (bench/harness/store.py) and a training with its last latest/."""
        if not abort:
            self.pool.shutdown(cancel_futures=True)
            return
        workers = list((self.pool._processes or {}).values())  # no public handle before Python 3.14
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in workers:
            if p.is_alive():
                try:
                    os.kill(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + ABORT_GRACE_S
        for p in workers:
            p.join(max(0.0, deadline - time.monotonic()))
        for p in workers:
            if p.is_alive():
                p.terminate()
                p.join(5.0)


class DaskExecutor:
    """Tasks on a Dask distributed cluster (`scheduler`: an address, or a `Client`/`LocalCluster`).

    Workers must see the same file system (the run store and datasets are files)."""

    name = "dask"

    def __init__(self, scheduler: Any):
        try:
            from distributed import Client
        except ImportError as e:
            raise RuntimeError("the Dask executor needs `pip install dask distributed`") from e
        self._own = not isinstance(scheduler, Client)
        self.client = Client(scheduler) if self._own else scheduler

    @property
    def parallelism(self) -> int:
        """Worker threads of the cluster now (for the ETA; at least 1)."""
        return max(1, sum(self.client.nthreads().values()))

    def run(self, tasks, runs_dir):
        from distributed import as_completed

        # pure=False: a task is identified by its key in our store, not by dask's hashing
        futures = [
            self.client.submit(execute_task, t, runs_dir, key=f"{t['kind']}-{t['key']}", pure=False) for t in tasks
        ]
        for f in as_completed(futures):
            yield f.result()

    def close(self, abort: bool = False) -> None:
        if self._own:
            self.client.close()


def make_executor(kind: str = "local", workers: int = 1, scheduler: str | None = None):
    if kind == "dask":
        if not scheduler:
            raise ValueError("--executor dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
        return DaskExecutor(scheduler)
    if kind != "local":
        raise ValueError(f"unknown executor {kind!r}; choose local or dask")
    return InProcessExecutor() if workers <= 1 else ProcessPoolExecutor(workers)
