import subprocess
import sys

import pytest

from bench.cli import main
from bench.scenes import SCENES


def test_help_for_every_command():
    for argv in (["--help"], ["scenes", "--help"], ["datasets", "--help"], ["datasets", "verify", "--help"],
                 ["datasets", "list", "--help"], ["run", "--help"]):  # fmt: skip
        proc = subprocess.run([sys.executable, "-m", "bench.cli", *argv], capture_output=True, text=True)
        assert proc.returncode == 0, (argv, proc.stderr)
        assert "usage: bench" in proc.stdout


def test_scenes_lists_all_seven_with_needs(capsys):
    assert main(["scenes", "--preset", "paper"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for name in SCENES:
        assert any(line.startswith(name + " ") for line in lines), name
    ldc3d = next(line for line in lines if line.startswith("ldc3d ") and "LDC" in line)
    assert "--z" in ldc3d and ldc3d.split()[4:6] == ["yes", "yes"]
    dam = next(line for line in lines if line.startswith("dam2d   paper"))
    assert "5740 (5000+740)" in dam and "5.486x2.12" in dam


def test_run_all_does_not_pretend(capsys, monkeypatch):
    import bench.cli as cli

    ran = []
    monkeypatch.setattr(cli, "STAGES", (("datasets", "generate", lambda args: ran.append(args.preset)),) + cli.STAGES[1:])
    rc = main(["run", "all", "--preset", "tiny"])
    out = capsys.readouterr().out
    assert rc == 2 and ran == ["tiny"]
    assert "[datasets] NOT BUILT" not in out
    for stage in ("train", "tune", "evaluate", "report"):
        assert f"[{stage}] NOT BUILT YET" in out
    assert "nothing was faked" in out


def test_datasets_list(make_dataset, capsys, tmp_path):
    folder, _, _ = make_dataset()
    assert main(["datasets", "list", "--data-dir", str(folder.parent)]) == 0
    assert "TGV 2D N=100" in capsys.readouterr().out


def test_unknown_scene_is_a_usage_error():
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "scenes", "--preset", "huge"], capture_output=True, text=True)
    assert proc.returncode == 2 and "invalid choice: 'huge'" in proc.stderr


def test_train_g_variant_without_force_is_refused(capsys):
    assert main(["train", "tgv2d", "--variant", "g", "--preset", "tiny"]) == 1
    err = capsys.readouterr().err
    assert "tgv2d has no external force, so it has no _g variant" in err and "rpf2d" in err


def test_train_missing_dataset_names_the_fix(capsys, tmp_path):
    assert main(["train", "rpf2d", "--preset", "tiny", "--data-dir", str(tmp_path)]) == 1
    assert "bench datasets generate rpf2d --preset tiny" in capsys.readouterr().err


def test_train_config_unknown_key_is_an_error():
    from bench.train.configs import ConfigError, train_config

    spec = {"presets": {"tiny": {"gns": {"latent_size": 16, "latnet_size": 3}}}}
    with pytest.raises(ConfigError, match="unknown key\\(s\\) latnet_size"):
        train_config("tiny", "gns", "tgv2d", spec=spec)
