import subprocess
import sys

import pytest

from bench.cli import main
from bench.scenes import BUILTIN_SCENES


def test_help_for_every_command():
    for argv in (
        ["--help"],
        ["scenes", "--help"],
        ["datasets", "--help"],
        ["datasets", "verify", "--help"],
        ["datasets", "list", "--help"],
        ["run", "--help"],
    ):
        proc = subprocess.run([sys.executable, "-m", "bench.cli", *argv], capture_output=True, text=True)
        assert proc.returncode == 0, (argv, proc.stderr)
        assert "usage: bench" in proc.stdout


def test_scenes_lists_all_seven_with_needs(capsys):
    assert main(["scenes", "--preset", "paper"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for name in BUILTIN_SCENES:
        assert any(line.startswith(name + " ") for line in lines), name
    ldc3d = next(line for line in lines if line.startswith("ldc3d ") and "LDC" in line)
    assert "--z" in ldc3d and ldc3d.split()[4:6] == ["yes", "yes"]
    dam = next(line for line in lines if line.split()[:2] == ["dam2d", "paper"])
    assert "5740 (5000+740)" in dam and "5.486x2.12" in dam
    regularised = {line.split()[0] for line in lines if line.startswith("  ")}  # scene files of other tests may be
    assert not regularised & set(BUILTIN_SCENES)  # the built-in paper presets are the authors' scheme throughout
    main(["scenes", "--preset", "verdict"])
    assert "  dam2d verdict: particle_shifting 0.5, bulk_summation True" in capsys.readouterr().out.splitlines()


def test_plan_marks_what_is_done_and_run_all_refuses_a_bad_executor(capsys, tmp_path):
    from bench.harness.pipeline import Pipeline
    from bench.harness.spec import load_benchmark_spec
    from bench.harness.store import RunStore

    spec = load_benchmark_spec("tiny", scenes=["tgv2d"])
    key = Pipeline(spec, tmp_path / "runs", tmp_path / "data").generate_task("tgv2d")["key"]
    RunStore(tmp_path / "runs").write(key, "generate", {}, "done", {}, None, 0.0)
    assert (
        main(
            [
                "plan",
                "--preset",
                "tiny",
                "--scenes",
                "tgv2d",
                "--runs-dir",
                str(tmp_path / "runs"),
                "--data-dir",
                str(tmp_path / "data"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "datasets           done" in out and "train              pending" in out
    assert main(["run", "all", "--preset", "tiny", "--executor", "dask", "--runs-dir", str(tmp_path / "r")]) == 1
    assert "--scheduler" in capsys.readouterr().err


def test_datasets_list(make_dataset, capsys, tmp_path):
    folder, _, _ = make_dataset()
    assert main(["datasets", "list", "--data-dir", str(folder.parent)]) == 0
    assert "TGV 2D N=100" in capsys.readouterr().out


def test_unknown_scene_is_a_usage_error():
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "scenes", "--preset", "huge"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "invalid choice: 'huge'" in proc.stderr


def test_train_g_variant_without_force_is_refused(capsys):
    assert main(["train", "tgv2d", "--variant", "g", "--preset", "tiny"]) == 1
    err = capsys.readouterr().err
    assert "tgv2d has no external force, so it has no _g variant" in err and "rpf2d" in err


def test_train_missing_dataset_names_the_fix(capsys, tmp_path):
    assert main(["train", "rpf2d", "--preset", "tiny", "--data-dir", str(tmp_path)]) == 1
    assert "bench datasets generate rpf2d --preset tiny" in capsys.readouterr().err


def test_train_config_unknown_key_is_an_error():
    from bench.train.recipes import ConfigError, train_config

    spec = {"presets": {"tiny": {"gns": {"latent_size": 16, "latnet_size": 3}}}}
    with pytest.raises(ConfigError, match="unknown key\\(s\\) latnet_size"):
        train_config("tiny", "gns", "tgv2d", spec=spec)


def test_cpu_trainings_scale_their_schedule_with_the_scene_step_count():
    from bench.train.recipes import train_config

    base = train_config("cpu", "gns", "tgv2d")
    small = train_config("cpu", "gns", "rpf3d")
    assert small.step_max < base.step_max
    f = small.step_max / base.step_max
    assert small.pushforward_steps == tuple([-1] + [round(s * f) for s in base.pushforward_steps[1:]])
    assert small.eval_every == round(base.eval_every * f) and small.checkpoint_every == round(base.checkpoint_every * f)
    # the global scene overrides still apply at every preset (LagrangeBench's noise for LDC/DAM)
    assert train_config("cpu", "gns", "ldc2d").noise_std == 1e-3 == train_config("paper", "gns", "ldc2d").noise_std
    paper = train_config("paper", "gns", "rpf3d")
    assert (paper.step_max, paper.latent_size, paper.num_mp_steps) == (500000, 128, 10)


def test_steps_scales_the_schedule_as_a_scene_step_count_does():
    # `bench train ldc2d --steps N` gets the schedule the preset would give a scene of N steps:
    # learning-rate warm-up and decay, pushforward switches, validations, checkpoints
    from bench.train.recipes import train_config

    own = train_config("cpu", "gns", "ldc2d")
    longer = train_config("cpu", "gns", "ldc2d", steps=3 * own.step_max)
    assert longer.step_max == 3 * own.step_max
    assert longer.lr_decay_steps == 3 * own.lr_decay_steps and longer.lr_warmup_steps == 3 * own.lr_warmup_steps
    assert longer.pushforward_steps == tuple(s if s < 0 else 3 * s for s in own.pushforward_steps)
    assert longer.eval_every == 3 * own.eval_every and longer.checkpoint_every == 3 * own.checkpoint_every
    # asking for the scene's own count changes nothing
    assert train_config("cpu", "gns", "ldc2d", steps=own.step_max) == own


def test_a_variant_block_overrides_that_variant_only():
    from bench.train.recipes import ConfigError, train_config

    spec = {
        "presets": {
            "tiny": {
                "scale_schedule_with_steps": True,
                "segnn": {"latent_size": 8, "step_max": 100, "eval_every": 10},
                "scenes": {"dam2d": {"segnn": {"step_max": 200, "g": {"step_max": 400}}}},
            }
        }
    }
    base = train_config("tiny", "segnn", "dam2d", spec=spec)
    g = train_config("tiny", "segnn", "dam2d", spec=spec, variant="g")
    assert (base.step_max, base.eval_every, base.variant) == (200, 20, "baseline")
    # the variant's own step count rescales the schedule as a scene's does
    assert (g.step_max, g.eval_every, g.variant) == (400, 40, "g")
    assert train_config("tiny", "segnn", "rpf2d", spec=spec, variant="g").step_max == 100
    bad = {"presets": {"tiny": {"segnn": {"latent_size": 8}, "scenes": {"dam2d": {"segnn": {"g": 400}}}}}}
    with pytest.raises(ConfigError, match="'g' must be a mapping"):
        train_config("tiny", "segnn", "dam2d", spec=bad, variant="g")


@pytest.mark.parametrize("argv", [["runs"], ["runs", "list"], ["scenes"], ["datasets", "list"]])
def test_commands_that_compute_nothing_do_not_import_jax(tmp_path, argv):
    # every command imported jax first (1.7 s before `bench runs` printed a line)
    extra = {"runs": ["--runs-dir", str(tmp_path)], "datasets": ["--data-dir", str(tmp_path)]}.get(argv[0], [])
    probe = f"import sys; from bench.cli import main; rc = main({argv + extra!r}); print(rc, 'jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.stdout.split()[-2:] == ["0", "False"], out.stdout[-500:] + out.stderr[-2000:]


def test_the_tpu_probe_notice_is_dropped_and_other_backend_notices_kept():
    import logging

    from bench.cli import _NoTpuProbeNotice

    def record(msg):
        return logging.LogRecord("jax._src.xla_bridge", logging.WARNING, __file__, 1, msg, (), None)

    f = _NoTpuProbeNotice()
    assert not f.filter(record("Unable to initialize backend 'tpu': INTERNAL: Failed to open libtpu.so"))
    assert f.filter(record("An NVIDIA GPU may be present on this machine, but a CUDA-enabled jaxlib is not installed"))


def test_runs_list_and_show_are_commands_of_their_own_and_keep_options_on_either_side(tmp_path, capsys):
    from bench.cli import build_parser, main
    from bench.harness.store import RunStore

    store = RunStore(tmp_path / "runs")
    store.mark_running("abcdef0123456789", "evaluate", {"scene": "tgv2d", "model": "gns"})
    parse = build_parser().parse_args
    for argv in (["runs"], ["runs", "list"], ["runs", "--runs-dir", "R", "list"], ["runs", "list", "--runs-dir", "R"]):
        args = parse(argv)
        assert args.runs_command in (None, "list") and getattr(args, "runs_dir", "runs") == (
            "R" if "R" in argv else "runs"
        )
    assert parse(["runs", "--status", "failed"]).status == "failed"
    assert main(["runs", "--runs-dir", str(tmp_path / "runs"), "show", "abcd"]) == 0
    assert '"key": "abcdef0123456789"' in capsys.readouterr().out
    assert main(["runs", "list", "--runs-dir", str(tmp_path / "runs")]) == 0
    assert "abcdef0123456789" in capsys.readouterr().out
    # `bench runs show --help` is show's own usage, not the list's
    with pytest.raises(SystemExit):
        parse(["runs", "show", "--help"])
    assert capsys.readouterr().out.startswith("usage: bench runs show [-h] [--runs-dir RUNS_DIR] key")


def test_a_closed_pipe_ends_the_listing_quietly(tmp_path):
    from bench.harness.store import RunStore

    store = RunStore(tmp_path / "runs")
    for k in range(3000):
        store.mark_running(f"{k:016x}", "evaluate", {"scene": "tgv2d"})
    cmd = [sys.executable, "-m", "bench.cli", "runs", "--runs-dir", str(tmp_path / "runs")]
    lister = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    lister.stdout.readline()
    lister.stdout.close()  # as `| head -1` does
    err = lister.stderr.read().decode()
    assert lister.wait(timeout=120) == 141 and err == "", err
