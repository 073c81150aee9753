import os
import shutil
import tempfile

# The tests' programs are small and their time is mostly XLA compiling them (every test and every
# `bench` process they start compiles its own), so they compile at XLA's lowest backend optimisation
# level, which compiles faster. Floating point keeps IEEE semantics at every level (XLA's CPU fast
# math is off), and a test that compares two runs compares two runs compiled alike. XLA_FLAGS set
# by the caller wins. Set before jax starts its backend (the imports below load jax, not start it).
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
# Every compilation goes to the session's persistent cache (below), the small ones too: an eager
# flax init alone compiles about a hundred small executables, the same in every training the tests
# start, each cheaper to read back than to compile again.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import numpy as np
import pytest

from bench.data.assemble import assemble_dataset
from bench.scenes import get_scene

_CREATED_CACHE = []


def pytest_configure(config):
    """One persistent XLA cache for the whole test session, its workers and every `bench` process
    the tests start (the tiny chains, rollouts, trainings): the same small executables compile
    once per session instead of once per test. JAX_COMPILATION_CACHE_DIR, when set, is kept."""
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        folder = tempfile.mkdtemp(prefix="bench-tests-xla-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
        _CREATED_CACHE.append(folder)
    from bench.compile_cache import enable_compilation_cache

    enable_compilation_cache(os.environ["JAX_COMPILATION_CACHE_DIR"])


# The files whose module fixtures run a whole `bench run all` (minutes each), and the heaviest
# compilations: run first, so that pytest-xdist's workers (--dist loadfile hands out files in
# collection order) do not start one of them after the rest of the suite has nearly finished.
LONG_FILES = (
    "test_e2e_tiny.py",
    "test_scene_file.py",
    "test_own_model.py",
    "test_segnn.py",
    "test_step_parity.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FILES)))  # stable: the rest keep their order


def pytest_unconfigure(config):
    for folder in _CREATED_CACHE:
        shutil.rmtree(folder, ignore_errors=True)


def synthetic_runs(scene_name: str, n_runs: int, n_frames: int, seed: int = 0, step: float = 0.01):
    """Random-walk trajectories on a tiny scene's dataset lattice; walls stay put, fluid wraps periodically."""
    scene = get_scene(scene_name)
    positions, tags = scene.initial_lattice("tiny")
    mask = scene.dataset_particle_mask("tiny")
    positions, tags = positions[mask], tags[mask]
    box = np.asarray(scene.box("tiny"))
    dx = scene.dx("tiny")
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(n_runs):
        steps = rng.normal(0.0, step * dx, size=(n_frames, *positions.shape))
        steps[:, tags != 0] = 0.0
        traj = positions[None] + np.cumsum(steps, axis=0)
        periodic = np.asarray(scene.periodic)
        traj = np.where(periodic, np.mod(traj, box), traj)
        runs.append(traj)
    return scene, runs, tags


@pytest.fixture
def make_dataset(tmp_path):
    def make(scene_name="tgv2d", n_runs=4, n_frames=30, name=None):
        scene, runs, tags = synthetic_runs(scene_name, n_runs, n_frames)
        folder = tmp_path / (name or f"{scene_name}_ds")
        assemble_dataset(scene, "tiny", runs, tags, folder)
        return folder, runs, tags

    return make


@pytest.fixture
def make_rollout(make_dataset, tmp_path):
    """A rollout folder as `bench rollout` writes it (bench.evaluate.write_evaluation), without a
    trained model: the predictions are the evaluation chunks' truth plus noise of `noise` dx on the
    fluid. `diverge_at` {trajectory: step}: from that step on its positions are NaN and its
    metrics stop there, as a diverged rollout's are. Returns (rollout folder, dataset folder)."""
    from bench.data.h5format import read_split
    from bench.evaluate import Evaluation, chunk_windows, split_chunks, write_evaluation
    from bench.metrics.rollout_metrics import MetricConfig, TrajectoryMetrics
    from bench.relax import RelaxParams

    def make(
        scene_name="ldc2d",
        n_steps=8,
        isl=6,
        n_trajs=2,
        noise=0.3,
        relax=RelaxParams(),
        diverge_at=None,
        dataset=None,
        name=None,
        seed=1,
    ):
        folder = dataset if dataset is not None else make_dataset(scene_name)[0]
        chunks = split_chunks(folder, "test", isl, n_steps, n_trajs)
        dx = get_scene(scene_name).dx("tiny")
        rng = np.random.default_rng(seed)
        ev = Evaluation("test", n_steps, relax, MetricConfig())
        lengths = [t.position.shape[0] for t in read_split(folder, "test")]
        ev.windows = [(w.trajectory, w.start + isl) for w in chunk_windows(lengths, isl, n_steps, n_trajs)]
        for k, (traj, ptype) in enumerate(chunks):
            truth = np.swapaxes(traj[:, isl : isl + n_steps], 0, 1)
            pred = truth + rng.normal(0.0, noise * dx, truth.shape) * (ptype == 0)[:, None]
            d = (diverge_at or {}).get(k)
            if d is not None:
                pred[d:] = np.nan
            t_end = n_steps if d is None else d
            mse = ((pred[:t_end] - truth[:t_end]) ** 2).sum(-1).mean(-1)
            ev.trajectories.append(TrajectoryMetrics({"mse": (np.arange(t_end), mse)}, d))
            ev.model_s.append(np.zeros(n_steps))
            ev.relax_s.append(np.zeros(n_steps))
            ev.positions.append(pred.astype(np.float32))
        ev.info.update(
            {
                "dataset": str(folder.resolve()),
                "input_seq_length": isl,
                "n_trajs": n_trajs,
                "checkpoint": str(tmp_path / "runs" / f"{scene_name}_gns_baseline" / "best"),
                "model": "gns",
                "variant": "baseline",
            }
        )
        out = tmp_path / (name or f"rollout_{relax.label()}")
        write_evaluation(ev, out)
        return out, folder

    return make


def cli_fails(capsys, argv, names) -> str:
    """Run the CLI; assert exit 1 and one `bench: error:` line on stderr naming every input in
    `names`. Returns the line."""
    from bench.cli import main

    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 1, err
    assert len(lines) == 1 and lines[0].startswith("bench: error: "), err
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def tree(folder) -> set[str]:
    """Every path under folder (hidden temporaries included), relative to it."""
    from pathlib import Path

    return {str(p.relative_to(folder)) for p in Path(folder).rglob("*")}


@pytest.fixture
def interrupt_after(monkeypatch):
    """interrupt_after(module, name, n): module.name raises KeyboardInterrupt from its (n+1)-th
    call on (a Ctrl-C partway through a long command); returns the list of calls made."""

    def patch(module, name: str, n: int) -> list:
        calls = []
        real = getattr(module, name)

        def interrupting(*args, **kwargs):
            calls.append(1)
            if len(calls) > n:
                raise KeyboardInterrupt
            return real(*args, **kwargs)

        monkeypatch.setattr(module, name, interrupting)
        return calls

    return patch
