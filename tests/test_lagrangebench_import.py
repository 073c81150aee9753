"""LagrangeBench 0.2.0 checkpoints read into bench's models give LagrangeBench's outputs.

The fixtures under tests/data/lagrangebench/ were made by LagrangeBench itself
(benchmarks/make_lagrangebench_fixture.py: its Trainer, save_haiku, case.allocate_eval and the
model of runner.setup_model); the expected values below are LagrangeBench's outputs or the
settings that script gave LagrangeBench, never values computed by the code under test.
LagrangeBench is not needed here, except by the one test that hands a written checkpoint back to it
(skipped without its venv).

Tolerance of the model outputs: |bench - LagrangeBench| <= ACC_RTOL * max|LagrangeBench acc|. Both
models run in float32 on the same float32 inputs; they differ only in the order of floating-point
sums (bench's GNS splits the edge MLP's first matmul per node, segment sums see edges in another
order, SEGNN's fused tensor product contracts in another order), each ~1 ulp (6e-8 at unit scale)
through ~10 layers with LayerNorm. Observed: <= 1.5e-6 of the scale; 2e-5 leaves 10x margin, while
a wrong parameter mapping moves the outputs by O(1). Features are compared in float64 (LagrangeBench
preprocesses in float64 by default) to FEATURE_ATOL = 1e-12 (observed 1e-15).
"""

import dataclasses
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from bench.case import graph as nb
from bench.case.config import CaseConfig
from bench.case.features import build_features, feature_config, normalization_stats
from bench.case.learned_case import build_model
from bench.models.lagrangebench_checkpoint import (
    case_config_fields,
    model_settings,
    read_checkpoint,
    to_flax_params,
    write_checkpoint,
)
from bench.scenes import scene_from_metadata

DATA = Path(__file__).parent / "data" / "lagrangebench"
FIXTURES = ("gns_tgv2d", "gns_ldc2d", "segnn_tgv2d")
ACC_RTOL = 2e-5
FEATURE_ATOL = 1e-12
ISL = 6
LB_PYTHON = os.environ.get("LAGRANGEBENCH_PYTHON", "/work/.venv-lb/bin/python")
FIXTURE_SCRIPT = Path(__file__).parents[1] / "benchmarks" / "make_lagrangebench_fixture.py"

# what benchmarks/make_lagrangebench_fixture.py asked LagrangeBench for (its FIXTURES)
EXPECTED_SETTINGS = {
    "gns_tgv2d": dict(
        model="gns",
        latent_size=16,
        num_mp_steps=2,
        blocks_per_step=2,
        noise_std=3e-4,
        magnitude_features=False,
        isotropic_norm=False,
    ),
    "gns_ldc2d": dict(
        model="gns",
        latent_size=16,
        num_mp_steps=2,
        blocks_per_step=3,
        noise_std=1e-3,
        magnitude_features=False,
        isotropic_norm=False,
    ),
    "segnn_tgv2d": dict(
        model="segnn",
        latent_size=16,
        num_mp_steps=2,
        blocks_per_step=2,
        noise_std=3e-4,
        magnitude_features=True,
        isotropic_norm=True,
        lmax_attributes=1,
        lmax_hidden=1,
        velocity_aggregate="avg",
        decoder_blocks=2,
    ),
}


@dataclasses.dataclass
class Fixture:
    folder: Path
    window: dict
    metadata: dict

    @property
    def features(self) -> dict:
        """LagrangeBench's model inputs (float64 as its case built them; indices as they were)."""
        return {k[len("feat_") :]: self.window[k] for k in self.window if k.startswith("feat_")}

    @property
    def particle_type(self) -> np.ndarray:
        return self.window["particle_type"]


def fixture(name: str) -> Fixture:
    folder = DATA / name
    with np.load(folder / "window.npz") as w:
        window = {k: w[k] for k in w.files}
    return Fixture(folder, window, json.loads((folder / "dataset_metadata.json").read_text()))


def float32(features: dict) -> dict:
    """The model's inputs: LagrangeBench's jmp policy casts the float features to float32."""
    return {
        k: (np.asarray(v, np.float32) if np.asarray(v).dtype.kind == "f" else np.asarray(v))
        for k, v in features.items()
    }


def imported(folder: Path, features: dict, particle_type, **model_kw):
    """(bench model, its params converted from the checkpoint in `folder`) for these features."""
    ck = read_checkpoint(folder)
    settings = model_settings(ck.config, ck.params)
    model = build_model(
        CaseConfig(**case_config_fields(settings)),
        2,
        bound_axes=(0, 1) if "bound" in features else None,
        homogeneous_particles=bool(particle_type.min() == particle_type.max()),
    )
    if model_kw:
        model = model.clone(**model_kw)
    template = jax.eval_shape(model.init, jax.random.PRNGKey(0), float32(features), particle_type)
    return model, to_flax_params(settings["model"], ck.params, template)


def assert_acc_close(acc, reference):
    acc, reference = np.asarray(acc), np.asarray(reference)
    assert acc.shape == reference.shape and acc.dtype == np.float32
    err = float(np.abs(acc - reference).max())
    assert err <= ACC_RTOL * float(np.abs(reference).max()), f"max |bench - LagrangeBench| = {err:.3g}"


def lagrangebench_periodic(metadata: dict) -> tuple[bool, ...]:
    """LagrangeBench's case_builder: every axis periodic as soon as one flag is, else none."""
    return (any(metadata["periodic_boundary_conditions"]),) * metadata["dim"]


def edge_set(senders, receivers, n: int) -> set[tuple[int, int]]:
    return {(int(s), int(r)) for s, r in zip(senders, receivers) if s < n and r < n}


# ---- the models ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", FIXTURES)
def test_imported_model_on_lagrangebench_features_gives_lagrangebench_output(name):
    fx = fixture(name)
    for folder, key in ((fx.folder, "acc"), (fx.folder / "best", "acc_best")):
        model, params = imported(folder, fx.features, fx.particle_type)
        assert_acc_close(model.apply(params, float32(fx.features), fx.particle_type)["acc"], fx.window[key])


def test_imported_segnn_matches_on_e3nn_tensor_product_path_too():
    """The same parameters drive bench's unfused e3nn tensor products (its reference path)."""
    fx = fixture("segnn_tgv2d")
    model, params = imported(fx.folder, fx.features, fx.particle_type, fused_tensor_products=False)
    assert_acc_close(model.apply(params, float32(fx.features), fx.particle_type)["acc"], fx.window["acc"])


def test_trained_parameters_are_not_an_init():
    """The fixtures' outputs come from trained weights: a fresh init of the same model differs."""
    fx = fixture("gns_tgv2d")
    model, params = imported(fx.folder, fx.features, fx.particle_type)
    fresh = model.init(jax.random.PRNGKey(0), float32(fx.features), fx.particle_type)
    acc = np.asarray(model.apply(fresh, float32(fx.features), fx.particle_type)["acc"])
    assert np.abs(acc - fx.window["acc"]).max() > 100 * ACC_RTOL * np.abs(fx.window["acc"]).max()
    ln = params["params"]["MLP_0"]["LayerNorm_0"]  # init: scale 1, bias 0
    assert np.abs(ln["scale"] - 1).max() > 1e-3 and np.abs(ln["bias"]).max() > 1e-3


@pytest.mark.parametrize("name", FIXTURES)
def test_settings_and_checkpoint_metadata(name):
    ck = read_checkpoint(DATA / name)
    settings = model_settings(ck.config, ck.params)
    for key, value in EXPECTED_SETTINGS[name].items():
        assert settings[key] == value, key
    assert settings["input_seq_length"] == ISL and settings["feature_periodicity"] == "lagrangebench"
    meta = json.loads((DATA / name / "metadata_ckp.json").read_text())
    assert ck.step == meta["step"] == 20 and ck.loss == meta["loss"]
    assert ck.state == {}
    assert ck.config["model"]["name"] == name.split("_")[0]
    # the settings that are TrainConfig fields make a valid TrainConfig
    from bench.train.config import TrainConfig

    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    shared = {
        "model",
        "latent_size",
        "num_mp_steps",
        "blocks_per_step",
        "input_seq_length",
        "magnitude_features",
        "noise_std",
        "feature_periodicity",
    }
    assert shared <= fields
    config = TrainConfig(**{k: settings[k] for k in shared})
    assert (config.model, config.latent_size, config.feature_periodicity) == (name.split("_")[0], 16, "lagrangebench")


def test_decoder_blocks_follow_the_readout_modules():
    """LagrangeBench's documented SEGNN-10-64 (360K) had one readout block, the 0.2.0 code two."""
    ck = read_checkpoint(DATA / "segnn_tgv2d")
    one = {k: v for k, v in ck.params.items() if not k.startswith("segnn/readout_1/")}
    assert model_settings(ck.config, one)["decoder_blocks"] == 1
    assert model_settings(ck.config)["decoder_blocks"] == ck.config["model"]["num_mlp_layers"]
    gap = {k: v for k, v in ck.params.items() if not k.startswith("segnn/readout_0/")}
    with pytest.raises(ValueError, match="readout"):
        model_settings(ck.config, gap)


# ---- the features --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", FIXTURES)
def test_normalisation_stats_equal_lagrangebench(name):
    """Isotropic average first, then std' = sqrt(std^2 + noise_std^2): as LagrangeBench's case."""
    fx = fixture(name)
    ck = read_checkpoint(fx.folder)
    s = model_settings(ck.config)
    with jax.enable_x64(True):  # LagrangeBench's case computed them in float64
        stats = normalization_stats(fx.metadata, s["noise_std"], isotropic=s["isotropic_norm"])
    for key in ("acc_mean", "acc_std", "vel_mean", "vel_std"):
        np.testing.assert_allclose(np.asarray(getattr(stats, key)), fx.window[f"stats_{key}"], rtol=1e-14, atol=0)
    raw = np.asarray(fx.metadata["vel_std"], np.float64)
    assert np.all(fx.window["stats_vel_std"] > (np.sqrt(np.mean(raw**2)) if s["isotropic_norm"] else raw))


def _bench_features(fx: Fixture, settings: dict, periodic=None, senders=None, receivers=None):
    """bench's features of the stored window (float64, as LagrangeBench's default preprocessing),
    on LagrangeBench's edges unless given, with the scene's axes unless `periodic`."""
    cfg = feature_config(
        fx.metadata, scene_from_metadata(fx.metadata), settings["magnitude_features"], input_seq_length=ISL
    )
    if periodic is not None:
        cfg = dataclasses.replace(cfg, periodic=tuple(periodic))
    stats = normalization_stats(fx.metadata, settings["noise_std"], isotropic=settings["isotropic_norm"])
    senders = fx.features["senders"] if senders is None else senders
    receivers = fx.features["receivers"] if receivers is None else receivers
    positions = jnp.asarray(fx.window["positions"], jnp.float64)
    f = build_features(positions, fx.particle_type, senders, receivers, stats, cfg)
    return {k: np.asarray(v) for k, v in f.items()}, cfg


def _bench_graph(fx: Fixture, periodic) -> tuple[np.ndarray, np.ndarray]:
    spec = dataclasses.replace(nb.graph_spec(fx.metadata), periodic=tuple(periodic))
    nbrs = nb.allocate(spec, fx.window["positions"][:, ISL - 1].astype(np.float64))
    return tuple(np.asarray(e) for e in nb.edges(nbrs))


@pytest.mark.parametrize("name", ("gns_tgv2d", "segnn_tgv2d"))
def test_bench_features_equal_lagrangebench_on_periodic_data(name):
    """TGV: bench's scene is periodic like LagrangeBench's reading; features, graph and output agree."""
    fx = fixture(name)
    settings = model_settings(read_checkpoint(fx.folder).config)
    with jax.enable_x64(True):
        ours, cfg = _bench_features(fx, settings)
        assert cfg.periodic == (True, True)
        assert set(ours) == set(fx.features)
        for key, value in fx.features.items():
            assert ours[key].shape == value.shape, key
            np.testing.assert_allclose(ours[key], value, rtol=0, atol=FEATURE_ATOL, err_msg=key)
        # bench's own graph: the same edge set (self edges included), in its own order and capacity
        senders, receivers = _bench_graph(fx, cfg.periodic)
    n = fx.particle_type.shape[0]
    assert edge_set(senders, receivers, n) == edge_set(fx.features["senders"], fx.features["receivers"], n)
    with jax.enable_x64(True):
        own, _ = _bench_features(fx, settings, senders=senders, receivers=receivers)
    model, params = imported(fx.folder, own, fx.particle_type)
    assert_acc_close(model.apply(params, float32(own), fx.particle_type)["acc"], fx.window["acc"])


def _wrap_only_pairs(positions: np.ndarray, box: np.ndarray, radius: float) -> set[tuple[int, int]]:
    """Pairs within `radius` through a periodic wrap but not directly (numpy, all pairs)."""
    d = positions[:, None] - positions[None]
    direct = np.sqrt((d**2).sum(-1))
    wrapped = np.sqrt(((d - box * np.round(d / box)) ** 2).sum(-1))
    i, j = np.nonzero((wrapped < radius) & (direct >= radius))
    return {(int(a), int(b)) for a, b in zip(i, j)}


def test_ldc2d_scene_features_differ_from_lagrangebench_exactly_as_stated():
    """LagrangeBench read the published flags [true]*3: every axis wrapped, no `bound`. bench's
    scene mode keeps the walls: 4 more node inputs (GNS 30 instead of 26) and no edges through the
    wrap; velocities and every other edge are the same."""
    fx = fixture("gns_ldc2d")
    settings = model_settings(read_checkpoint(fx.folder).config)
    assert lagrangebench_periodic(fx.metadata) == (True, True)
    n, dim = fx.particle_type.shape[0], 2
    with jax.enable_x64(True):
        ours, cfg = _bench_features(fx, settings)
        scene_senders, scene_receivers = _bench_graph(fx, cfg.periodic)
    assert cfg.periodic == (False, False)
    assert set(ours) - set(fx.features) == {"bound"} and set(fx.features) <= set(ours)
    assert ours["bound"].shape == (n, 2 * dim)
    width_lb = fx.features["vel_hist"].shape[1] + 16  # + the particle-type embedding
    width_ours = width_lb + ours["bound"].shape[1]
    assert (width_lb, width_ours) == (26, 30)
    np.testing.assert_allclose(ours["vel_hist"], fx.features["vel_hist"], rtol=0, atol=FEATURE_ATOL)

    lb_edges = edge_set(fx.features["senders"], fx.features["receivers"], n)
    scene_edges = edge_set(scene_senders, scene_receivers, n)
    last = fx.window["positions"][:, ISL - 1].astype(np.float64)
    box = np.diff(np.asarray(fx.metadata["bounds"], np.float64), axis=1)[:, 0]
    through_wrap = _wrap_only_pairs(last, box, fx.metadata["default_connectivity_radius"])
    assert through_wrap and scene_edges <= lb_edges
    assert lb_edges - scene_edges == through_wrap  # in this window: the lid's two end particles

    # on LagrangeBench's edges bench's scene displacements differ only on the wrapped ones
    wrapped = np.array(
        [(int(s), int(r)) in through_wrap for s, r in zip(fx.features["senders"], fx.features["receivers"])]
    )
    differ = np.abs(ours["rel_disp"] - fx.features["rel_disp"]).max(axis=1) > 1e-9
    assert np.array_equal(differ, wrapped)

    # the LagrangeBench GNS does not fit the scene features: its encoder takes 26 inputs
    ck = read_checkpoint(fx.folder)
    model = build_model(CaseConfig(**case_config_fields(settings)), dim)
    template = jax.eval_shape(model.init, jax.random.PRNGKey(0), float32(ours), fx.particle_type)
    with pytest.raises(
        ValueError, match=r"gns/~_encoder/MLP/~/linear_0/w has shape \(26, 16\), flax MLP_0/Dense_0/kernel \(30, 16\)"
    ):
        to_flax_params("gns", ck.params, template)


def test_ldc2d_with_lagrangebench_periodicity_bench_features_equal_lagrangebench():
    """With every axis wrapped (LagrangeBench's reading of its flags) bench's features, graph and the
    imported model's output on them equal LagrangeBench's."""
    fx = fixture("gns_ldc2d")
    settings = model_settings(read_checkpoint(fx.folder).config)
    periodic = lagrangebench_periodic(fx.metadata)
    n = fx.particle_type.shape[0]
    with jax.enable_x64(True):
        ours, _ = _bench_features(fx, settings, periodic=periodic)
        assert set(ours) == set(fx.features)
        for key, value in fx.features.items():
            np.testing.assert_allclose(ours[key], value, rtol=0, atol=FEATURE_ATOL, err_msg=key)
        senders, receivers = _bench_graph(fx, periodic)
        assert edge_set(senders, receivers, n) == edge_set(fx.features["senders"], fx.features["receivers"], n)
        own, _ = _bench_features(fx, settings, periodic=periodic, senders=senders, receivers=receivers)
    model, params = imported(fx.folder, own, fx.particle_type)
    assert_acc_close(model.apply(params, float32(own), fx.particle_type)["acc"], fx.window["acc"])


# ---- bad checkpoints -----------------------------------------------------------------------------
@pytest.fixture
def ckp(tmp_path):
    """A writable copy of the gns_tgv2d run folder."""
    dst = tmp_path / "gns_tgv2d"
    shutil.copytree(DATA / "gns_tgv2d", dst)
    return dst


class _Mkdir:
    """Unpickling this creates a folder: the stand-in for code a hostile pickle would run."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return os.mkdir, (self.path,)


def test_missing_params_array(ckp):
    (ckp / "params_array.npy").unlink()
    with pytest.raises(ValueError, match=r"params_array\.npy: missing"):
        read_checkpoint(ckp)


def test_params_tree_with_an_object_is_refused_without_running_it(ckp, tmp_path):
    marker = tmp_path / "ran"
    (ckp / "params_tree.pkl").write_bytes(pickle.dumps({"gns/~/embed": {"embeddings": _Mkdir(marker)}}))
    with pytest.raises(ValueError, match=r"params_tree\.pkl: holds more than builtin.*mkdir"):
        read_checkpoint(ckp)
    assert not marker.exists()
    with open(ckp / "params_tree.pkl", "rb") as f:  # the file is a real threat to a plain unpickler
        pickle.load(f)
    assert marker.is_dir()


def test_opt_state_is_never_unpickled(ckp, tmp_path):
    marker = tmp_path / "ran"
    (ckp / "opt_state.pkl").write_bytes(pickle.dumps(_Mkdir(marker)))
    read_checkpoint(ckp)
    assert not marker.exists()


def _records(path: Path) -> list[np.ndarray]:
    out, size = [], path.stat().st_size
    with open(path, "rb") as f:
        while f.tell() < size:
            out.append(np.load(f))
    return out


def _write_records(path: Path, arrays) -> None:
    with open(path, "wb") as f:
        for a in arrays:
            np.save(f, a)


def test_one_array_too_many(ckp):
    arrays = _records(ckp / "params_array.npy")
    _write_records(ckp / "params_array.npy", arrays + [np.zeros(3, np.float32)])
    with pytest.raises(ValueError, match=rf"params_array\.npy: holds more arrays than the {len(arrays)} leaves"):
        read_checkpoint(ckp)


def test_one_array_too_few(ckp):
    arrays = _records(ckp / "params_array.npy")
    _write_records(ckp / "params_array.npy", arrays[:-1])
    with pytest.raises(ValueError, match=rf"params_array\.npy: array {len(arrays)} of the {len(arrays)} .* unreadable"):
        read_checkpoint(ckp)


def test_one_leaf_too_many_in_the_tree(ckp):
    with open(ckp / "params_tree.pkl", "rb") as f:
        tree = pickle.load(f)  # our own fixture: plain dicts
    tree["gns/~/extra"] = {"w": 0}
    (ckp / "params_tree.pkl").write_bytes(pickle.dumps(tree))
    with pytest.raises(
        ValueError, match=r"params_array\.npy: array \d+ of the \d+ that params_tree\.pkl names is unreadable"
    ):
        read_checkpoint(ckp)


def test_corrupt_array_file(ckp):
    data = bytearray((ckp / "params_array.npy").read_bytes())
    data[:6] = b"garbag"
    (ckp / "params_array.npy").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"params_array\.npy: array 1 of the"):
        read_checkpoint(ckp)


def test_not_a_lagrangebench_checkpoint(tmp_path, ckp):
    with pytest.raises(ValueError, match="not a folder"):
        read_checkpoint(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"empty: not a LagrangeBench checkpoint \(no params_tree\.pkl\)"):
        read_checkpoint(tmp_path / "empty")
    with pytest.raises(ValueError, match=r"checkpoints below it: .*gns_tgv2d"):
        read_checkpoint(tmp_path)  # the ckp/ folder above the run folders
    (tmp_path / "ours").mkdir()
    (tmp_path / "ours" / "checkpoint.msgpack").write_bytes(b"")
    with pytest.raises(ValueError, match="a bench checkpoint"):
        read_checkpoint(tmp_path / "ours")


def test_config_from_the_run_folder_and_missing_config(ckp):
    (ckp / "best" / "config.yaml").unlink()
    assert read_checkpoint(ckp / "best").config == read_checkpoint(ckp).config
    (ckp / "config.yaml").unlink()
    with pytest.raises(ValueError, match=r"best: no config\.yaml here or in .*gns_tgv2d"):
        read_checkpoint(ckp / "best")


def test_shape_mismatch_and_unmatched_parameters():
    fx = fixture("gns_tgv2d")
    ck = read_checkpoint(fx.folder)
    model = build_model(CaseConfig(**case_config_fields(model_settings(ck.config))), 2)
    template = jax.eval_shape(model.init, jax.random.PRNGKey(0), float32(fx.features), fx.particle_type)

    bad = {k: dict(v) for k, v in ck.params.items()}
    bad["gns/~_processor/MLP_1/~/linear_0"]["w"] = np.zeros((31, 16), np.float32)
    with pytest.raises(
        ValueError,
        match=r"gns/~_processor/MLP_1/~/linear_0/w has shape \(31, 16\), flax MLP_2/Dense_0/kernel \(32, 16\)",
    ):
        to_flax_params("gns", bad, template)

    extra = {**ck.params, "gns/~_decoder/MLP/~/linear_2": {"w": np.zeros((16, 2), np.float32)}}
    with pytest.raises(ValueError, match=r"gns/~_decoder/MLP/~/linear_2/w have no place"):
        to_flax_params("gns", extra, template)

    missing = {k: v for k, v in ck.params.items() if k != "gns/~/embed"}
    with pytest.raises(ValueError, match=r"gns/~/embed/embeddings \(for flax Embed_0/embedding\) is missing"):
        to_flax_params("gns", missing, template)

    with pytest.raises(ValueError, match="model kind 'painn'"):
        to_flax_params("painn", ck.params, template)


def test_unsupported_models_and_settings(ckp):
    config = yaml.safe_load((ckp / "config.yaml").read_text())
    config["model"]["name"] = "painn"
    (ckp / "config.yaml").write_text(yaml.safe_dump(config))
    ck = read_checkpoint(ckp)  # reading works; the model is what bench lacks
    with pytest.raises(ValueError, match=r"model.name 'painn': bench has no port of PaiNN"):
        model_settings(ck.config)
    for name in ("egnn", "linear", "transformer"):
        with pytest.raises(ValueError, match=f"model.name '{name}'"):
            model_settings({"model": {"name": name}})

    segnn = read_checkpoint(DATA / "segnn_tgv2d").config
    for norm in ("batch", "instance"):
        bad = {**segnn, "model": {**segnn["model"], "segnn_norm": norm}}
        with pytest.raises(ValueError, match=rf"model.segnn_norm '{norm}'"):
            model_settings(bad)
    bad = {**segnn, "model": {**segnn["model"], "velocity_aggregate": "sum"}}
    with pytest.raises(ValueError, match="model.velocity_aggregate 'sum'"):
        model_settings(bad)


# ---- writing -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", FIXTURES)
def test_written_checkpoint_has_lagrangebench_names_and_values(name, tmp_path):
    """bench's writer gives back LagrangeBench's own tree: the same haiku names (e3nn indices
    included) and the same arrays, which bench reads back onto the same model."""
    fx = fixture(name)
    ck = read_checkpoint(fx.folder)
    model, params = imported(fx.folder, fx.features, fx.particle_type)
    out = write_checkpoint(tmp_path / "written", model, params, ck.config, step=ck.step, loss=ck.loss)
    back = read_checkpoint(out)
    assert set(back.params) == set(ck.params)
    for module, leaves in ck.params.items():
        assert set(back.params[module]) == set(leaves), module
        for k, v in leaves.items():
            assert np.array_equal(back.params[module][k], v), f"{module}/{k}"
    assert (back.step, back.loss, back.state, back.config) == (ck.step, ck.loss, {}, ck.config)


def test_writer_refuses_a_config_of_another_model(tmp_path):
    fx = fixture("gns_tgv2d")
    ck = read_checkpoint(fx.folder)
    model, params = imported(fx.folder, fx.features, fx.particle_type)
    other = {**ck.config, "model": {**ck.config["model"], "latent_dim": 32}}
    with pytest.raises(ValueError, match="config gives latent_size = 32, the model has 16"):
        write_checkpoint(tmp_path / "w", model, params, other)
    assert not (tmp_path / "w").exists()


@pytest.mark.skipif(not Path(LB_PYTHON).is_file(), reason=f"LagrangeBench venv {LB_PYTHON} not installed")
@pytest.mark.parametrize("name", FIXTURES)
def test_lagrangebench_loads_the_written_checkpoint(name, tmp_path):
    """LagrangeBench's load_haiku and its model run bench's written folder to the fixture's output."""
    fx = fixture(name)
    ck = read_checkpoint(fx.folder)
    model, params = imported(fx.folder, fx.features, fx.particle_type)
    out = write_checkpoint(tmp_path / "written", model, params, ck.config, step=ck.step, loss=ck.loss)
    np.save(tmp_path / "acc.npy", fx.window["acc"])
    run = subprocess.run(
        [
            LB_PYTHON,
            str(FIXTURE_SCRIPT),
            "check",
            "--checkpoint",
            str(out),
            "--window",
            str(fx.folder / "window.npz"),
            "--acc",
            str(tmp_path / "acc.npy"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["max_abs_diff"] <= ACC_RTOL * result["acc_abs_max"], result


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


# ---- `bench models import lagrangebench` end to end --------------------------------------------
@pytest.fixture(scope="module")
def lb_ldc2d(tmp_path_factory):
    """The fixture's dataset again (bench's tiny ldc2d), once with LagrangeBench's published flags
    (periodic everywhere) and once with bench's honest ones (walls)."""
    import shutil

    from bench.cli import main

    root = tmp_path_factory.mktemp("lb_import")
    assert main(["datasets", "generate", "ldc2d", "--preset", "tiny", "--out", str(root / "ds"), "--no-progress"]) == 0
    (honest,) = [p for p in (root / "ds").rglob("metadata.json")]
    honest = honest.parent
    lb = root / "lb" / honest.name
    shutil.copytree(honest, lb)
    meta = json.loads((lb / "metadata.json").read_text())
    meta["periodic_boundary_conditions"] = [True, True, True]
    (lb / "metadata.json").write_text(json.dumps(meta))
    return root, honest, lb


def test_imported_checkpoint_rolls_out_as_lagrangebench_steps(lb_ldc2d, capsys):
    """`bench models import` + the harness's simulator: one rollout step from LagrangeBench's stored
    window equals LagrangeBench's own step (its acceleration, integrated as LagrangeBench does)."""
    from bench.case.checkpoint import load_checkpoint
    from bench.case.simulator import load_simulator
    from bench.cli import main
    from bench.relax import RelaxParams

    root, _, lb = lb_ldc2d
    fx = fixture("gns_ldc2d")
    assert (
        main(["models", "import", "lagrangebench", str(fx.folder), "--dataset", str(lb), "--out", str(root / "imp")])
        == 0
    )
    out = capsys.readouterr().out
    (best,) = list((root / "imp").glob("*/best"))
    assert str(best) in out
    raw = load_checkpoint(best)
    assert raw.config["feature_periodicity"] == "lagrangebench" and raw.extra["imported_from"] == str(
        fx.folder.resolve()
    )
    sim, trainer = load_simulator(best, lb)
    stats = trainer.stats
    np.testing.assert_allclose(np.asarray(stats.acc_std), fx.window["stats_acc_std"], rtol=1e-6)  # the same dataset
    window = fx.window["positions"]  # (N, isl + 1, dim)
    ptype = fx.particle_type.astype(np.int32)
    res = sim.rollout(window, ptype, 1, RelaxParams())
    acc = fx.window["acc"] * fx.window["stats_acc_std"] + fx.window["stats_acc_mean"]
    box = np.asarray(trainer.fcfg.box)
    x5, x4 = window[:, -2].astype(np.float64), window[:, -3].astype(np.float64)
    v = (x5 - x4 + box / 2) % box - box / 2
    expected = (x5 + v + acc) % box
    fluid = ptype == 0
    got = np.asarray(res.positions[0], np.float64)
    d = (got - expected + box / 2) % box - box / 2
    scale = np.abs(acc[fluid]).max()
    assert np.abs(d[fluid]).max() <= 2e-5 * max(scale, 1e-3) + 1e-6, np.abs(d[fluid]).max()


def test_import_onto_features_the_model_never_saw_names_the_parameter(lb_ldc2d, capsys):
    from bench.cli import main

    root, honest, _ = lb_ldc2d
    rc = main(
        [
            "models",
            "import",
            "lagrangebench",
            str(fixture("gns_ldc2d").folder),
            "--dataset",
            str(honest),
            "--out",
            str(root / "imp_honest"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "linear_0/w has shape (26, 16)" in err[0] and "(30, 16)" in err[0], err
    assert not (root / "imp_honest").exists() or not any((root / "imp_honest").rglob("checkpoint.msgpack"))
