"""Bad input across the CLI (issue 7): every case gives one line on stderr that names the input and
the fix, a non-zero exit status, and leaves no partial output behind.

One tiny training (`bench train tgv2d --preset tiny --steps 2`) provides the checkpoint; the other
cases fail before any model work, except the full-disk ones, which run a 2-step rollout / training.
"""

import errno
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import main

CORRUPT = "truncated or corrupt"


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Datasets of three scenes (2D periodic, 3D periodic, 2D walled) and a tgv2d GNS checkpoint."""
    from conftest import synthetic_runs

    from bench.data.assemble import assemble_dataset

    root = tmp_path_factory.mktemp("bad_input")
    ds = {}
    for name in ("tgv2d", "tgv3d", "ldc2d"):
        scene, runs, tags = synthetic_runs(name, 3, 30)
        ds[name] = assemble_dataset(scene, "tiny", runs, tags, root / "ds" / name)
    argv = [
        "train",
        "tgv2d",
        "--preset",
        "tiny",
        "--path",
        str(ds["tgv2d"]),
        "--out",
        str(root / "runs"),
        "--steps",
        "2",
        "--no-progress",
    ]
    assert main(argv) == 0
    return {"root": root, "ds": ds, "ckpt": root / "runs" / "tiny" / "tgv2d_gns_baseline" / "latest"}


def fails(capsys, argv, names, fix):
    """Run the CLI; assert exit 1 and one `bench: error:` line naming every input in `names` and
    matching the fix `fix` (a regex). Returns the line."""
    from conftest import cli_fails

    line = cli_fails(capsys, argv, names)  # exit 1, one line (so no traceback), every input named
    assert re.search(fix, line), (fix, line)
    return line


def nothing_written(out: Path) -> None:
    """No output folder at all: neither the result nor a temporary sibling nor an empty parent."""
    assert not out.exists(), sorted(out.rglob("*"))
    assert not list(out.parent.glob(f".{out.name}*")), list(out.parent.iterdir())


def copy_dataset(world, tmp_path, scene="tgv2d") -> Path:
    return Path(shutil.copytree(world["ds"][scene], tmp_path / f"{scene}_copy"))


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def rollout(world, out, *extra, ckpt=None):
    return [
        "rollout",
        ckpt or world["ckpt"],
        "--steps",
        "2",
        "--n-trajs",
        "1",
        "--stride",
        "1",
        "--out",
        out,
        "--no-progress",
        *extra,
    ]


def train(dataset, out, *extra, scene="tgv2d"):
    return [
        "train",
        scene,
        "--preset",
        "tiny",
        "--path",
        dataset,
        "--out",
        out,
        "--steps",
        "2",
        "--no-progress",
        *extra,
    ]


# ---- missing or corrupt dataset ------------------------------------------------------------------
def test_missing_dataset_for_training(world, capsys, tmp_path):
    out = tmp_path / "out"
    fails(capsys, train(tmp_path / "nope", out), [tmp_path / "nope"], "generate it with `bench datasets generate tgv2d")
    nothing_written(out)


def test_missing_dataset_for_a_rollout(world, capsys, tmp_path):
    out = tmp_path / "out"
    fails(
        capsys,
        rollout(world, out, "--dataset", tmp_path / "nope"),
        [tmp_path / "nope"],
        "pass a folder holding metadata.json",
    )
    nothing_written(out)


def test_missing_dataset_in_a_real_process(world, tmp_path):
    """The exit status and stderr of the installed entry point (not only of `main`)."""
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-m", "bench.cli", *map(str, train(tmp_path / "nope", out))],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1
    assert p.stderr.strip().splitlines() == [
        f"bench: error: {tmp_path / 'nope'}: no dataset; generate it with `bench datasets generate tgv2d --preset tiny`"
    ]
    nothing_written(out)


def test_truncated_training_split(world, capsys, tmp_path):
    ds, out = copy_dataset(world, tmp_path), tmp_path / "out"
    truncate(ds / "train.h5")
    fails(capsys, train(ds, out), [ds / "train.h5"], CORRUPT)
    nothing_written(out)  # the run folder (config.json) is written only once the dataset was read


def test_truncated_test_split(world, capsys, tmp_path):
    ds, out = copy_dataset(world, tmp_path), tmp_path / "out"
    truncate(ds / "test.h5")
    fails(capsys, rollout(world, out, "--dataset", ds), [ds / "test.h5"], CORRUPT)
    nothing_written(out)


@pytest.mark.parametrize(
    "text,problem",
    [
        ('{"dim": 2, ', "not valid JSON"),
        ("[1, 2]", "must hold a JSON object"),
        ('{"dim": 2}', "missing key"),
    ],
)
def test_corrupt_metadata(world, capsys, tmp_path, text, problem):
    ds, out = copy_dataset(world, tmp_path), tmp_path / "out"
    (ds / "metadata.json").write_text(text)
    fails(capsys, rollout(world, out, "--dataset", ds), [ds / "metadata.json", problem], "regenerate")
    nothing_written(out)


def test_metadata_with_a_nan_statistic(world, capsys, tmp_path):
    import json

    ds, out = copy_dataset(world, tmp_path), tmp_path / "out"
    meta = json.loads((ds / "metadata.json").read_text())
    meta["acc_std"][0] = float("nan")
    (ds / "metadata.json").write_text(json.dumps(meta))  # Python writes NaN, which json.loads reads back
    fails(capsys, train(ds, out), [ds / "metadata.json", "acc_std"], "finite numbers")
    nothing_written(out)


# ---- checkpoint and dataset do not match ---------------------------------------------------------
def test_dataset_of_the_wrong_dimension(world, capsys, tmp_path):
    out = tmp_path / "out"
    fails(
        capsys,
        rollout(world, out, "--dataset", world["ds"]["tgv3d"]),
        [world["ckpt"], world["ds"]["tgv3d"], "2D", "3D"],
        "use a 2D dataset of scene tgv2d",
    )
    nothing_written(out)


def test_checkpoint_of_another_scene_for_a_rollout(world, capsys, tmp_path):
    out = tmp_path / "out"
    fails(
        capsys,
        rollout(world, out, "--dataset", world["ds"]["ldc2d"]),
        [world["ckpt"], "tgv2d", "ldc2d"],
        "evaluate it on a tgv2d dataset",
    )
    nothing_written(out)


def _foreign_checkpoint(world, out, run):
    """`out/tiny/<run>/latest` holding the tgv2d GNS checkpoint, as if copied there by hand."""
    latest = out / "tiny" / run / "latest"
    shutil.copytree(world["ckpt"], latest)
    return latest, {p: p.read_bytes() for p in latest.parent.rglob("*") if p.is_file()}


def test_resuming_from_a_checkpoint_of_another_model(world, capsys, tmp_path):
    out = tmp_path / "runs"
    latest, before = _foreign_checkpoint(world, out, "tgv2d_segnn_baseline")
    fails(
        capsys,
        train(world["ds"]["tgv2d"], out, "--model", "segnn"),
        [latest, "gns baseline on tgv2d", "segnn baseline"],
        "move that checkpoint away or pass another --out",
    )
    assert {p: p.read_bytes() for p in latest.parent.rglob("*") if p.is_file()} == before  # untouched, no config.json


def test_resuming_from_a_checkpoint_of_another_scene(world, capsys, tmp_path):
    out = tmp_path / "runs"
    latest, before = _foreign_checkpoint(world, out, "ldc2d_gns_baseline")
    fails(
        capsys,
        train(world["ds"]["ldc2d"], out, scene="ldc2d"),
        [latest, "on tgv2d", "on ldc2d"],
        "move that checkpoint away",
    )
    assert {p: p.read_bytes() for p in latest.parent.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize(
    "damage", [truncate, lambda p: p.write_bytes(b"not msgpack" * 7), lambda p: p.write_bytes(b"\x93\x01\x02\x03")]
)
def test_corrupt_checkpoint(world, capsys, tmp_path, damage):
    ckpt, out = Path(shutil.copytree(world["ckpt"], tmp_path / "ckpt")), tmp_path / "out"
    damage(ckpt / "checkpoint.msgpack")
    fails(capsys, rollout(world, out, ckpt=ckpt), [ckpt / "checkpoint.msgpack"], "corrupt|not a bench checkpoint")
    nothing_written(out)


def test_a_corrupt_latest_checkpoint_and_restart(world, capsys, tmp_path):
    # the error said "train again", which failed the same way: only deleting it by hand helped
    from bench.cli import main

    run = tmp_path / "out" / "tiny" / "tgv2d_gns_baseline"
    shutil.copytree(world["ckpt"], run / "latest")
    (run / "train_log.jsonl").write_text('{"step": 1, "loss": 0.5}\n')  # what a training leaves beside latest/
    truncate(run / "latest" / "checkpoint.msgpack")
    fails(capsys, train(world["ds"]["tgv2d"], tmp_path / "out"), [run / "latest" / "checkpoint.msgpack"], "--restart")
    assert main([str(a) for a in train(world["ds"]["tgv2d"], tmp_path / "out", "--restart")]) == 0
    assert "restarting: removed" in capsys.readouterr().out
    assert (run / "latest" / "checkpoint.msgpack").is_file()


# ---- configs: unknown keys and out-of-range values -----------------------------------------------
GRID = "presets:\n  tiny:\n    alpha_grid: {a}\n    loops_grid: {l}\n    beta_grid: {b}\n"


def test_spec_with_an_unknown_key(world, capsys, tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text(GRID.format(a="[0.01]", l="[3]", b="[]") + "    colour: red\n")
    fails(
        capsys,
        ["plan", "--preset", "tiny", "--spec", spec, "--runs-dir", tmp_path / "runs"],
        [spec, "colour"],
        "allowed: alpha_grid",
    )
    nothing_written(tmp_path / "runs")


@pytest.mark.parametrize(
    "a,loops,b,key,value",
    [
        ("[-0.01]", "[3]", "[]", "alpha_grid", "-0.01"),  # negative alpha
        ("[0.01]", "[0, 3]", "[]", "loops_grid", "0"),  # loops = 0 in the grid (alpha is always set there)
        ("[0.01]", "[3]", "[-0.2]", "beta_grid", "-0.2"),
        ("[.nan]", "[3]", "[]", "alpha_grid", "nan"),
        ("[0.01]", "[2.5]", "[]", "loops_grid", "2.5"),
        ("0.01", "[3]", "[]", "alpha_grid", "0.01"),  # not a list
        ("[high]", "[3]", "[]", "alpha_grid", "high"),
    ],
)
def test_spec_with_an_out_of_range_value(world, capsys, tmp_path, a, loops, b, key, value):
    spec = tmp_path / "spec.yaml"
    spec.write_text(GRID.format(a=a, l=loops, b=b))
    fails(
        capsys,
        ["plan", "--preset", "tiny", "--spec", spec, "--runs-dir", tmp_path / "runs"],
        [spec, key, value],
        f"fix {key}|write it as",
    )
    nothing_written(tmp_path / "runs")


def test_spec_missing_a_grid(world, capsys, tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text("presets:\n  tiny:\n    alpha_grid: [0.01]\n")
    fails(
        capsys,
        ["plan", "--preset", "tiny", "--spec", spec, "--runs-dir", tmp_path / "runs"],
        [spec, "loops_grid"],
        "add it",
    )


# Every scene can take the viscous term: RelaxParams accepts beta > 0 for any scene and
# relaxation_for (bench/relax.py) applies it wherever beta > 0 (walls or not, free surface or not),
# so "beta without a viscous-capable scene" cannot happen; what is refused is a beta that does
# nothing (loops = 0) or a negative / non-finite one.
@pytest.mark.parametrize(
    "argv,names,fix",
    [
        (["--loops", "1", "--alpha", "-0.1"], ["alpha", "-0.1"], "give alpha >= 0"),
        (["--loops", "1", "--alpha", "nan"], ["alpha", "nan"], "give alpha >= 0"),
        (["--loops", "0", "--alpha", "0.01"], ["alpha=0.01", "loops=0"], "set loops >= 1 to relax, or drop alpha"),
        (["--loops", "0", "--beta", "0.2"], ["beta=0.2", "loops=0"], "set loops >= 1 to relax, or drop alpha/beta"),
        (["--loops", "1", "--alpha", "0.01", "--beta", "-1"], ["beta", "-1"], "give beta >= 0"),
        (["--loops", "-2"], ["loops", "-2"], "give loops=0"),
        (["--loops", "3"], ["loops=3", "alpha=0"], "give alpha > 0 or loops=0"),
    ],
)
def test_rollout_with_bad_relaxation_parameters(world, capsys, tmp_path, argv, names, fix):
    out = tmp_path / "out"
    fails(capsys, rollout(world, out, *argv), names, fix)
    nothing_written(out)


@pytest.mark.parametrize("steps", ["-3", "0"])
def test_training_with_no_steps_to_run(world, capsys, tmp_path, steps):
    # 0 steps used to exit 0 and write an untrained latest/
    out = tmp_path / "out"
    fails(capsys, train(world["ds"]["tgv2d"], out, "--steps", steps), ["--steps", steps], "give --steps >= 1")
    nothing_written(out)


@pytest.mark.parametrize(
    "argv,names,fix",
    [
        (["--n-trajs", "0"], ["--n-trajs", "0"], "give --n-trajs >= 1"),  # a TypeError traceback before
        (["--n-trajs", "-1"], ["--n-trajs", "-1"], "leave it out for all"),  # silently all before
        (["--steps", "0"], ["--steps", "0"], "give --steps >= 1"),
        (["--stride", "0"], ["--stride", "0"], "give --stride >= 1"),
        (["--loops", "1000000", "--alpha", "0.01"], ["--loops", "1000000"], "at most 1000"),  # ran ~2 h before
    ],
)
def test_rollout_with_counts_out_of_range(world, capsys, tmp_path, argv, names, fix):
    out = tmp_path / "out"
    fails(capsys, rollout(world, out, *argv), names, fix)
    nothing_written(out)


def test_training_on_a_dataset_of_another_scene(world, capsys, tmp_path):
    # exited 0 and wrote an rpf2d checkpoint trained on TGV data before
    out = tmp_path / "out"
    fails(
        capsys, train(world["ds"]["tgv2d"], out, scene="rpf2d"), [world["ds"]["tgv2d"], "tgv2d", "rpf2d"], "not rpf2d"
    )
    nothing_written(out)


def test_generate_with_a_negative_skin(capsys, tmp_path):
    # a negative Verlet skin silently changed the ground truth (the same folder name) before
    out = tmp_path / "data"
    argv = ["datasets", "generate", "tgv2d", "--preset", "tiny", "--skin", "-1", "--out", out, "--no-progress"]
    fails(capsys, argv, ["--skin", "-1"], "give --skin >= 0")
    nothing_written(out)


def test_rollouts_of_best_and_latest_write_their_own_folders(world, capsys, tmp_path):
    # both were written to <run>/test_none_2steps before: the second overwrote the first
    from bench.cli import main

    run = tmp_path / "tgv2d_gns_baseline"  # the module's run, with a best/ beside its latest/
    ckpt, best = run / "latest", run / "best"
    shutil.copytree(world["ckpt"], ckpt)
    shutil.copytree(world["ckpt"], best)
    out = tmp_path / "out"
    assert main([str(a) for a in rollout(world, out, ckpt=ckpt)]) == 0
    assert main([str(a) for a in rollout(world, out, ckpt=best)]) == 0
    assert main([str(a) for a in rollout(world, out, "--stride", "2", ckpt=ckpt)]) == 0
    capsys.readouterr()
    folders = sorted(p.name for p in (out / run.name).iterdir())
    assert len(folders) == 3, folders
    assert sum(f.startswith("latest_test_none_2steps-") for f in folders) == 2
    assert sum(f.startswith("best_test_none_2steps-") for f in folders) == 1


# ---- outputs that cannot be written --------------------------------------------------------------
@pytest.fixture
def unwritable(tmp_path):
    """An output folder nobody can write: a read-only folder, or (as root, whom chmod does not
    stop) a path under a regular file, which fails for everyone."""
    if os.geteuid() != 0:
        folder = tmp_path / "readonly"
        folder.mkdir()
        folder.chmod(0o555)
        yield folder / "out"
        folder.chmod(0o755)
    else:
        (tmp_path / "a_file").write_text("not a folder")
        yield tmp_path / "a_file" / "out"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a_file" if os.geteuid() == 0 else "readonly"]


@pytest.mark.parametrize("command", ["rollout", "train", "generate"])
def test_unwritable_output_folder(world, capsys, unwritable, command):
    argv = {
        "rollout": lambda: rollout(world, unwritable),
        "train": lambda: train(world["ds"]["tgv2d"], unwritable),
        "generate": lambda: ["datasets", "generate", "tgv2d", "--preset", "tiny", "--out", unwritable, "--no-progress"],
    }[command]()
    fails(capsys, argv, [unwritable], "pass --out a writable folder")  # the fixture checks that nothing was written


# A quota folder needs root and a mount (or a loop device), which the tests cannot rely on, so a
# full disk is simulated in-process: os.fsync (which every atomic writer of bench/atomic.py and
# bench/case/checkpoint.py calls after writing, as a real full disk reports ENOSPC at write or
# flush time) raises ENOSPC once the files of the output were partly written.
@pytest.fixture
def full_disk(monkeypatch):
    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), os.readlink(f"/proc/self/fd/{fd}"))

    monkeypatch.setattr(os, "fsync", no_space)


def test_full_disk_during_a_rollout(world, capsys, tmp_path, full_disk):
    out = tmp_path / "out"
    fails(capsys, rollout(world, out), [str(tmp_path), "No space left on device"], "free disk space")
    nothing_written(out)


def test_full_disk_during_training(world, capsys, tmp_path, full_disk):
    out = tmp_path / "out"
    fails(capsys, train(world["ds"]["tgv2d"], out), [str(out), "No space left on device"], "free disk space")
    nothing_written(out)  # no checkpoint was saved: the run folder and its config.json are removed


@pytest.mark.parametrize("case", ["missing", "corrupt", "not a results file"])
@pytest.mark.parametrize("command", [["report", "--no-progress"], ["table", "all"], ["plot"]])
def test_results_json_missing_or_corrupt(capsys, tmp_path, case, command):
    from conftest import tree

    reports = tmp_path / "reports"
    (reports / "tiny").mkdir(parents=True)
    f = reports / "tiny" / "results.json"
    if case == "corrupt":
        f.write_text('{"preset": "tiny", "rows": [')  # cut off mid-write
    elif case == "not a results file":
        f.write_text('{"hello": 1}')
    before = tree(tmp_path)
    fix = {
        "missing": "run `bench run all --preset tiny` first",
        "corrupt": "not valid JSON.*rerun `bench run all --preset tiny`",
        "not a results file": "not a results file.*rerun",
    }[case]
    fails(capsys, [*command, "--preset", "tiny", "--reports", reports], [f], fix)
    assert tree(tmp_path) == before  # no table, figure or page written


def test_table_2_without_segnn_results(capsys, tmp_path):
    # printed "wrote " and exited 0 before
    from bench.results import write_results

    reports = tmp_path / "reports"
    results = {"preset": "tiny", "rows": [], "models": ["gns"], "scenes": ["tgv2d"], "tuning": [], "timing": []}
    results.update(solver_ms_per_frame={}, trainings=[], n_steps={"tgv2d": 10}, tune_models=["gns"], alpha_margin=2)
    results.update(stage_s={}, stage_runs={}, total_s=0.0, failures=[])
    write_results(results, reports / "tiny" / "results.json")
    line = fails(capsys, ["table", "2", "--preset", "tiny", "--reports", reports], ["Table 2", "gns"], "needs SEGNN")
    assert "results.json" in line


@pytest.mark.parametrize(
    "command,flag",
    [
        (["table", "all"], "--scenes"),
        (["table", "all"], "--data-dir"),
        (["table", "1"], "--runs-dir"),
        (["plot"], "--scenes"),
        (["plot"], "--data-dir"),
        (["stability"], "--scenes"),
    ],
)
def test_commands_offer_only_the_flags_they_read(capsys, command, flag):
    # table and plot took --scenes, --data-dir and --runs-dir and never read them before
    with pytest.raises(SystemExit) as e:
        main([*command, flag, "x"])
    assert e.value.code == 2 and f"unrecognized arguments: {flag}" in capsys.readouterr().err


def test_report_without_its_run_store(capsys, tmp_path):
    from bench.results import write_results

    reports = tmp_path / "reports"
    write_results(
        {"preset": "tiny", "rows": [], "models": ["gns"], "scenes": ["tgv2d"], "runs_dir": str(tmp_path / "gone")},
        reports / "tiny" / "results.json",
    )
    fails(capsys, ["report", "--preset", "tiny", "--reports", reports], [tmp_path / "gone"], "pass --runs-dir")
    assert sorted(p.name for p in (reports / "tiny").iterdir()) == ["results.json"]


@pytest.mark.parametrize(
    "argv,names,fix",
    [
        (["--set", "bogus=1"], ["--set bogus=1", "'bogus'"], "known settings: .*lr_start"),
        (["--set", "lr_start"], ["--set 'lr_start'"], "give KEY=VALUE"),
        (["--set", "seed=3"], ["--set seed=3"], "give --seed instead"),
        (["--set", "latent_size=abc"], ["--set latent_size=abc", "latent_size"], "integer"),
        (["--set", "lr_start=1e-3", "--set", "lr_start=2e-3"], ["--set lr_start"], "give each setting once"),
        (["--seed", "-1"], ["--seed", "-1"], "give --seed >= 0"),
    ],
)
def test_training_with_a_bad_setting(world, capsys, tmp_path, argv, names, fix):
    out = tmp_path / "out"
    fails(capsys, train(world["ds"]["tgv2d"], out, *argv), names, fix)
    nothing_written(out)


def test_training_with_settings_and_a_seed_gets_its_own_run_and_records_them(world, capsys, tmp_path):
    # no way to change a setting without editing experiments/train.yaml before
    from bench.cli import _train_settings, main, train_run_name

    out = tmp_path / "out"
    argv = train(world["ds"]["tgv2d"], out, "--seed", "3", "--set", "latent_size=8", "--set", "lr_start=2e-3")
    assert main([str(a) for a in argv]) == 0
    (run,) = (out / "tiny").iterdir()
    assert run.name.startswith("tgv2d_gns_baseline_s3_set-")
    config = json.loads((run / "latest" / "config.json").read_text())
    assert (config["seed"], config["latent_size"], config["lr_start"]) == (3, 8, 2e-3)
    # the same settings in another order name that run (a second `bench train` resumes it); other
    # settings, or none, name their own
    name = lambda seed, *items: train_run_name("tgv2d", "gns", "baseline", seed, _train_settings(list(items)))  # noqa: E731
    assert name(3, "lr_start=2e-3", "latent_size=8") == run.name
    assert len({run.name, name(3, "latent_size=4"), name(0, "latent_size=8", "lr_start=2e-3"), name(3), name(0)}) == 5
    assert name(0) == "tgv2d_gns_baseline"
