"""A researcher's model by name (`package.module:factory`, bench.models.registry): the example
under examples/ through the tiny chain (training, tuning on it, evaluation, tables, report), and
the errors a wrong name gets."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from bench.models.registry import ModelNameError, check_model_name, model_label, model_slug, resolve_model
from bench.train.recipes import ConfigError, load_training_spec, train_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = "examples.mpnn:make_model"
BENCH = [sys.executable, "-m", "bench.cli"]


def run_bench(args, cwd=ROOT, timeout=900):
    return subprocess.run(BENCH + args, capture_output=True, text=True, timeout=timeout, cwd=cwd)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """`bench run all --preset tiny --scenes tgv2d` with the example model alone, tuned on itself."""
    root = tmp_path_factory.mktemp("own_model")
    spec = yaml.safe_load((ROOT / "experiments" / "benchmark.yaml").read_text())
    tiny = spec["presets"]["tiny"]
    tiny.update(models=[EXAMPLE], tune_models=[EXAMPLE])
    (root / "benchmark.yaml").write_text(yaml.safe_dump({"presets": {"tiny": tiny}}))
    where = ["--data-dir", str(root / "datasets"), "--runs-dir", str(root / "runs")]
    out = run_bench(
        ["run", "all", "--preset", "tiny", "--scenes", "tgv2d", "--spec", str(root / "benchmark.yaml"), *where]
        + ["--reports", str(root / "reports"), "--no-animations"]
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return root


def test_the_example_model_runs_through_the_chain_under_its_own_name(chain):
    res = json.loads((chain / "reports" / "tiny" / "results.json").read_text())
    assert res["models"] == [EXAMPLE] and not res["failures"]
    rows = {r["label"]: r for r in res["rows"]}
    assert {"MPNN", "MPNN_p", "MPNN_p (paper's setting)"} <= set(rows)
    assert all(r["status"] == "done" and r["model"] == EXAMPLE for r in rows.values())
    (t,) = res["trainings"]
    assert t["architecture"] == "MPNN-2-16" and t["status"] == "done"
    (tuning,) = res["tuning"]
    assert tuning["model"] == EXAMPLE and tuning["p"] is not None  # tuned on the example itself
    # the training folder is named by the model's slug and its config names the model
    folders = list((chain / "runs" / "train" / "tiny").glob("tgv2d_examples.mpnn-make_model_baseline-*"))
    assert len(folders) == 1, list((chain / "runs" / "train" / "tiny").iterdir())
    assert json.loads((folders[0] / "best" / "config.json").read_text())["model"] == EXAMPLE
    # its table, named after it, with every row and finite metrics
    table = (chain / "reports" / "tiny" / "table_examples.mpnn-make_model.csv").read_text().splitlines()
    assert table[0].startswith("Scene,Model,n,")
    labels = {line.split(",")[1] for line in table[1:]}
    assert {"MPNN", "MPNN_p"} <= labels and "GNS" not in labels
    index = (chain / "reports" / "tiny" / "index.html").read_text()
    assert "Table: MPNN" in index and "examples.mpnn-make_model" in index


def test_the_models_parameters_are_the_factorys(chain):
    """The trained parameters are those of the module the factory builds (its layer names and
    shapes), so the chain did not fall back to a built-in model."""
    import jax
    import numpy as np

    from bench.case.simulator import load_simulator

    resolve_model(EXAMPLE)  # imports examples.mpnn (the working directory is the repository's)
    MPNN = sys.modules["examples.mpnn"].MPNN

    (folder,) = (chain / "runs" / "train" / "tiny").glob("tgv2d_examples.mpnn-make_model_baseline-*")
    sim, case = load_simulator(folder / "best")
    assert isinstance(case.model, MPNN) and (case.model.width, case.model.steps, case.model.dim) == (16, 2, 2)
    names = {jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(sim.params)[0]}
    assert any("MLP_0" in n and "Dense_0" in n for n in names), sorted(names)[:5]
    assert not any("EdgeMLP" in n or "Embed" in n for n in names)

    # the parameter count is MPNN's at width 16 and 2 steps: encoder on 10 velocities + 9 types,
    # per step an edge MLP on 2 x 16 + 3 and a node MLP on 2 x 16, the decoder to 2 dimensions
    def mlp(fan_in):
        return (fan_in + 1) * 16 + 17 * 16

    expected = mlp(10 + 9) + 2 * (mlp(32 + 3) + mlp(32)) + 17 * 2
    assert sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(sim.params)) == expected


@pytest.mark.parametrize(
    "name, message",
    [
        ("GNS", "is not a model name; give gns, segnn, or your own as package.module:factory"),
        ("examples.mpnn", "is not a model name"),
        ("examples.mpnn:make model", "is not a model name"),
    ],
)
def test_a_malformed_model_name_says_what_to_write(name, message):
    with pytest.raises(ModelNameError, match=message):
        check_model_name(name)


def test_an_unimportable_or_missing_factory_names_the_fix(tmp_path, monkeypatch):
    with pytest.raises(ModelNameError, match="cannot import 'no_such_package.models'.*PYTHONPATH"):
        resolve_model("no_such_package.models:make")
    with pytest.raises(ModelNameError, match="examples.mpnn has no callable 'nothing'"):
        resolve_model("examples.mpnn:nothing")
    # a label that would mix its rows with the built-in model's
    (tmp_path / "own_model_labels.py").write_text("def make(config, inputs):\n    pass\n\n\nmake.label = 'GNS'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModelNameError, match="its label 'GNS' must be a string other than GNS, SEGNN; set make.label"):
        resolve_model("own_model_labels:make")


def test_labels_slugs_and_the_recipe_of_a_named_model():
    assert model_label(EXAMPLE) == "MPNN" and model_label("segnn") == "SEGNN"
    assert model_slug(EXAMPLE) == "examples.mpnn-make_model" and model_slug("gns") == "gns"
    entry = resolve_model(EXAMPLE)
    assert not entry.builtin and not entry.isotropic_statistics and entry.version == "1"
    # without a block of its own it trains with the preset's GNS recipe (scene settings included)
    gns, own = train_config("cpu", "gns", "dam2d"), train_config("cpu", EXAMPLE, "dam2d")
    assert own.model == EXAMPLE
    assert {**own.to_dict(), "model": "gns"} == gns.to_dict()
    # with one, that block
    spec = load_training_spec()
    spec["presets"]["tiny"][EXAMPLE] = {**spec["presets"]["tiny"]["gns"], "latent_size": 8}
    assert train_config("tiny", EXAMPLE, "tgv2d", spec).latent_size == 8
    assert train_config("tiny", "gns", "tgv2d", spec).latent_size == 16
    with pytest.raises(ConfigError, match="is not a model name"):
        train_config("tiny", "mpnn", "tgv2d")


def test_the_cli_refuses_a_wrong_model_before_any_work(tmp_path):
    out = run_bench(["train", "tgv2d", "--preset", "tiny", "--model", "examples.mpnn:nothing", "--out", str(tmp_path)])
    assert out.returncode == 1 and "examples.mpnn has no callable 'nothing'" in out.stderr
    assert not any(tmp_path.iterdir())
    spec = tmp_path / "benchmark.yaml"
    block = yaml.safe_load((ROOT / "experiments" / "benchmark.yaml").read_text())["presets"]["tiny"]
    spec.write_text(yaml.safe_dump({"presets": {"tiny": {**block, "models": ["gns", "no_such.pkg:f"]}}}))
    out = run_bench(["plan", "--preset", "tiny", "--spec", str(spec), "--data-dir", str(tmp_path / "d")])
    assert out.returncode == 1 and f"{spec} (preset tiny)" in out.stderr and "cannot import 'no_such.pkg'" in out.stderr
