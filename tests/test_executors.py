"""The local process pool's abort (bench.harness.executors): an interrupted chain stops its workers,
even one stuck in native code that ignores SIGINT, instead of waiting for their tasks."""

import os
import time

from bench.harness import executors


def _started(pool_executor, future, timeout: float = 60.0) -> list:
    deadline = time.monotonic() + timeout
    while not future.running() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert future.running(), "the worker never started the task"
    time.sleep(1.0)  # inside the task's call
    return list(pool_executor.pool._processes.values())


def test_an_aborted_pool_terminates_a_worker_that_ignores_sigint(monkeypatch):
    monkeypatch.setattr(executors, "ABORT_GRACE_S", 1.0)
    ex = executors.ProcessPoolExecutor(1)
    # os.system ignores SIGINT in the caller while the command runs: a stand-in for a worker inside
    # one long XLA call, where Python cannot raise KeyboardInterrupt
    future = ex.pool.submit(os.system, "sleep 30")
    workers = _started(ex, future)
    t0 = time.monotonic()
    ex.close(abort=True)
    assert time.monotonic() - t0 < 15.0  # the grace and the terminate, not the task's 30 s
    assert workers and not any(p.is_alive() for p in workers)


def test_an_aborted_pool_lets_an_interruptible_worker_stop_by_itself(monkeypatch):
    monkeypatch.setattr(executors, "ABORT_GRACE_S", 30.0)
    ex = executors.ProcessPoolExecutor(1)
    future = ex.pool.submit(time.sleep, 60)
    workers = _started(ex, future)
    t0 = time.monotonic()
    ex.close(abort=True)
    assert time.monotonic() - t0 < 15.0  # its KeyboardInterrupt, well inside the grace
    assert workers and not any(p.is_alive() for p in workers)
    assert all(p.exitcode == 0 for p in workers)  # it left by itself: not terminated (-SIGTERM)
