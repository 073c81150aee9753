"""`bench rollout` and `bench render` end to end on a tiny trained model, and their bad inputs."""

import json

import h5py
import numpy as np
import pytest

from bench.cli import main
from bench.train.config import TrainConfig
from bench.train.loop import train

TINY = dict(
    latent_size=8,
    num_mp_steps=1,
    noise_std=0.0,
    step_max=4,
    pushforward_steps=(-1,),
    pushforward_unrolls=(0,),
    pushforward_probs=(1,),
    eval_every=2,
    eval_n_trajs=1,
    eval_rollout_steps=4,
    checkpoint_every=2,
    log_every=0,
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import jax
    from conftest import synthetic_runs

    from bench.data.assemble import assemble_dataset

    # as `bench train` runs (every bench command enables float64): `bench rollout` below reuses the
    # cached neighbour functions of this process, which keep the dtypes they were built with
    jax.config.update("jax_enable_x64", True)
    root = tmp_path_factory.mktemp("cli_rollout")
    out = {}
    for scene_name in ("ldc2d", "tgv2d"):
        scene, runs, tags = synthetic_runs(scene_name, 3, 30)
        folder = root / f"{scene_name}_ds"
        assemble_dataset(scene, "tiny", runs, tags, folder)
        run = root / "runs" / f"{scene_name}_gns_baseline"
        train(TrainConfig(**TINY), folder, run, progress=False)
        out[scene_name] = (folder, run)
    return root, out


def test_rollout_writes_metrics_and_render_draws_them(trained, capsys):
    root, runs = trained
    folder, run = runs["ldc2d"]
    rc = main(
        [
            "rollout",
            str(run / "latest"),
            "--steps",
            "8",
            "--loops",
            "1",
            "--alpha",
            "0.01",
            "--stride",
            "2",
            "--out",
            str(root / "ro"),
            "--no-progress",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "mse" in out and "sinkhorn" in out
    (result,) = (root / "ro" / "ldc2d_gns_baseline").glob("latest_test_l1_a0.01_8steps-*")
    summary = json.loads((result / "summary.json").read_text())
    assert summary["relax"] == {"loops": 1, "alpha": 0.01, "beta": 0.0}
    for name in ("mse", "mse_fluid", "ekin", "sinkhorn", "rho_mae", "dirichlet", "chamfer"):
        assert name in summary["metrics"], name
    lines = (result / "metrics.csv").read_text().splitlines()
    assert lines[0] == "trajectory,metric,step,frame,value" and len(lines) > 8
    # rollout.npz alone: the predictions, their truth, the frame before step 1, the particle types
    # and one numbering (rollout step 1..8, the dataset frame and time of each), against the dataset
    npz = dict(np.load(result / "rollout.npz"))
    n = npz["positions"].shape[0]
    assert npz["positions"].shape[1] == 8 and list(npz["step"]) == list(range(1, 9))
    meta = json.loads((folder / "metadata.json").read_text())
    with h5py.File(folder / "test.h5") as f:
        keys = sorted(f.keys())
        # chunks of 6 input + 8 steps, back to back in each trajectory: step 1 of chunk c is frame 14 c + 6
        chunks = [(i, 14 * c + 6) for i, key in enumerate(keys) for c in range(len(f[f"{key}/position"]) // 14)]
        assert n == len(chunks) and n >= 2
        for k in range(n):
            want_traj, want_first = chunks[k]
            assert npz["dataset_trajectory"][k] == want_traj and list(npz["frame"][k]) == list(
                range(want_first, want_first + 8)
            )
            stored = f[f"{keys[want_traj]}/position"][()]
            np.testing.assert_array_equal(npz["truth"][k], stored[npz["frame"][k]])
            np.testing.assert_array_equal(npz["last_input"][k], stored[want_first - 1])
            np.testing.assert_array_equal(npz["particle_type"][k], f[f"{keys[want_traj]}/particle_type"][()])
    np.testing.assert_allclose(npz["time"], npz["frame"] * meta["dt"] * meta["write_every"])
    rows = [r.split(",") for r in lines[1:]]
    mse1 = {(int(k), int(step), int(frame)) for k, m, step, frame, _ in rows if m == "mse"}
    assert mse1 == {(k, s, chunks[k][1] + s - 1) for k in range(n) for s in range(1, 9)}
    assert summary["timing"]["relax_s_per_step_median"] > 0
    # without momentum: its own folder, and the setting in its summary
    argv = ["rollout", str(run / "latest"), "--steps", "8", "--loops", "1", "--alpha", "0.01", "--stride", "2"]
    assert main([*argv, "--no-momentum", "--out", str(root / "ro"), "--no-progress"]) == 0
    (free,) = (root / "ro" / "ldc2d_gns_baseline").glob("latest_test_l1_a0.01_nm_8steps-*")
    assert json.loads((free / "summary.json").read_text())["relax"]["momentum"] is False
    assert not np.array_equal(np.load(free / "rollout.npz")["positions"], np.load(result / "rollout.npz")["positions"])
    assert main(["render", str(result)]) == 0
    assert (result / "density_traj0.png").stat().st_size > 1000


def test_rollout_of_a_checkpoint_on_another_scene_is_refused(trained, capsys):
    root, runs = trained
    _, ldc_run = runs["ldc2d"]
    tgv_folder, _ = runs["tgv2d"]
    rc = main(
        ["rollout", str(ldc_run / "latest"), "--dataset", str(tgv_folder), "--steps", "4", "--out", str(root / "x")]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "trained on ldc2d" in err and "tgv2d" in err
    assert not (root / "x").exists()


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--loops", "0", "--alpha", "0.01"], "loops=0"),
        (["--loops", "1", "--alpha", "-0.1"], "alpha"),
        (["--no-momentum"], "--no-momentum needs a relaxation"),
        (["--momentum", "0.5"], "--momentum needs a relaxation"),
        (["--loops", "1", "--alpha", "0.01", "--momentum", "1.5"], "give a fraction in [0, 1]"),
        (["--loops", "1", "--alpha", "0.01", "--momentum", "0.5", "--no-momentum"], "not both"),
    ],
)
def test_rollout_bad_relaxation_parameters(trained, capsys, argv, match):
    root, runs = trained
    _, run = runs["tgv2d"]
    assert main(["rollout", str(run / "latest"), "--out", str(root / "y"), *argv]) == 1
    assert match in capsys.readouterr().err
    assert not (root / "y").exists()


def test_rollout_of_a_missing_checkpoint_names_the_fix(trained, capsys):
    root, runs = trained
    _, run = runs["tgv2d"]
    assert main(["rollout", str(run)]) == 1
    assert "best/ or latest/" in capsys.readouterr().err


def test_rollout_runs_with_the_numerics_of_a_harness_task(trained):
    """A fresh `bench rollout` process enables float64 as `bench run all` tasks do: no float64 array
    (Sinkhorn potentials, statistics) is truncated to float32, which jax warns about."""
    import os
    import subprocess
    import sys

    root, runs = trained
    _, run = runs["tgv2d"]
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.cli",
            "rollout",
            str(run / "latest"),
            "--steps",
            "4",
            "--stride",
            "2",
            "--out",
            str(root / "x64"),
            "--no-progress",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "sinkhorn" in proc.stdout
    truncated = [line for line in proc.stderr.splitlines() if "float64" in line and "not available" in line]
    assert not truncated, truncated
