"""Scenes from files (bench.scene_file, bench.scenes): the built-in seven as files giving the
datasets the Python-defined scenes gave, one line per kind of mistake in a file, and a scene none
of the built-ins is (a periodic channel with a disc obstacle) generated, validated and run through
the tiny chain."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.scene_file import SceneFileError
from bench.scenes import BUILTIN_SCENES, SCENE_DIR, SCENES, get_scene, scene_from_definition, scene_from_metadata

ROOT = Path(__file__).resolve().parents[1]
CHANNEL = ROOT / "examples" / "scenes" / "channel2d_disc.yaml"
BENCH = [sys.executable, "-m", "bench.cli"]
# the tiny test splits that the Python-defined scenes (before the scene files) generated
REFERENCE = Path(__file__).parent / "data" / "scene_files"


def run_bench(args, timeout=900):
    return subprocess.run(BENCH + args, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_the_builtin_scenes_are_their_files():
    assert tuple(SCENES)[: len(BUILTIN_SCENES)] == BUILTIN_SCENES
    for name in BUILTIN_SCENES:
        path = SCENE_DIR / f"{name}.yaml"
        assert get_scene(str(path)) is SCENES[name]  # the file, read again, is the same scene
        assert (ROOT / "experiments" / "scenes" / f"{name}.yaml").read_text() == path.read_text()
    assert SCENES["tgv2d"].initial_velocity == "taylor_green" and SCENES["ldc2d"].initial_velocity == "zero"


@pytest.mark.parametrize("name", ["tgv2d", "ldc2d"])
def test_a_builtin_scene_from_its_file_gives_the_dataset_it_gave_before(name, tmp_path):
    """The tiny dataset against the one the Python-defined scene generated: the same metadata and
    particles, positions to float32 rounding (the reference was made on another run of XLA)."""
    ref = np.load(REFERENCE / f"{name}_tiny.npz")
    out = run_bench(["datasets", "generate", name, "--preset", "tiny", "--out", str(tmp_path)])
    assert out.returncode == 0, out.stderr[-2000:]
    folder = tmp_path / "tiny" / str(ref["folder"])
    assert folder.is_dir(), list((tmp_path / "tiny").iterdir())
    meta, want = json.loads((folder / "metadata.json").read_text()), json.loads(str(ref["metadata"]))
    assert set(meta) == set(want)
    for key, value in want.items():
        if key.endswith(("_mean", "_std")):
            np.testing.assert_allclose(meta[key], value, rtol=1e-5, atol=1e-9, err_msg=key)
        else:
            assert meta[key] == value, key
    import h5py

    with h5py.File(folder / "test.h5") as h:
        group = h[sorted(h.keys())[0]]
        np.testing.assert_array_equal(group["particle_type"][:], ref["particle_type"])
        np.testing.assert_allclose(group["position"][:], ref["position"], rtol=0, atol=1e-5)


def _doc(**changes):
    doc = yaml.safe_load((SCENE_DIR / "ldc2d.yaml").read_text())
    doc["name"] = "mycavity"
    for path, value in changes.items():
        *parents, leaf = path.split(".")
        node = doc
        for p in parents:
            node = node[p]
        if value is DELETE:
            del node[leaf]
        else:
            node[leaf] = value
    return doc


DELETE = object()


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"geometry.tank_size": [1.0, 1.0]}, "geometry.tank_size is not a key of the format; use one of"),
        ({"flow.viscosity": DELETE}, "flow.viscosity is missing; add it"),
        ({"flow.viscosity": "low"}, "flow.viscosity must be a finite number, got 'low'"),
        ({"geometry.tank": [1.0]}, r"geometry.tank must list 2 numbers \(one per axis\)"),
        ({"geometry.walls": ["x", "q"]}, "geometry.walls must list walled axes among"),
        ({"geometry.fluid": [2.0, 1.0]}, r"geometry.fluid \[2.0, 1.0\] does not fit the tank"),
        ({"geometry.walls": ["x"]}, r"geometry.lid_velocity needs walls on y .*add y to walls"),
        ({"flow.force": {"kind": "magnetic"}}, "flow.force.kind is 'magnetic'; use one of rpf_step, gravity, constant"),
        ({"flow.force": {"kind": "constant"}}, r"flow.force.direction is missing; give the force's direction"),
        ({"flow.force": {"kind": "gravity", "direction": [1, 0]}}, "flow.force.direction is fixed by kind gravity"),
        ({"flow.initial_velocity": "vortex"}, "flow.initial_velocity is 'vortex'; use one of zero, taylor_green"),
        ({"geometry.obstacles": [{"disc": {"center": [0.05, 0.5], "radius": 0.1}}]}, "does not fit inside the tank"),
        ({"geometry.obstacles": [{"circle": {}}]}, r"geometry.obstacles\[0\] is .*write \{disc:"),
        ({"geometry.obstacles": [{"box": {"lo": [0.5, 0.5], "hi": [0.4, 0.6]}}]}, "must have lo < hi on every axis"),
        ({"flow.tensile_correction": -0.2}, "flow.tensile_correction must be >= 0, got -0.2"),
        ({"flow.particle_shifting": -1}, "flow.particle_shifting must be >= 0, got -1"),
        (
            {"flow.bulk_summation": True, "flow.density_evolution": False},
            "flow.bulk_summation keeps the continuity density at the free surface.*density_evolution: true",
        ),
        (
            {"flow.density_diffusion": 0.1, "flow.density_evolution": False},
            "flow.density_diffusion smooths the density the continuity equation carries.*density_evolution: true",
        ),
        ({"presets.cpu.cells": 0}, "presets.cpu.cells must be >= 1, got 0"),
        ({"presets.cpu.frames": DELETE}, "presets.cpu.frames is missing"),
        (
            {"presets.huge": dict(yaml.safe_load((SCENE_DIR / "ldc2d.yaml").read_text())["presets"]["cpu"])},
            "presets.huge is not a preset; use tiny, cpu, verdict, paper",
        ),
        ({"name": "My Cavity"}, "name must be a lower-case identifier"),
        ({"name": "ldc2d", "flow.viscosity": 0.02}, "name 'ldc2d' is a built-in scene; give your scene another name"),
        ({"dim": 4}, "dim must be 2 or 3, got 4"),
    ],
)
def test_a_bad_scene_file_gets_one_line_naming_the_key_and_the_fix(changes, message, tmp_path):
    with pytest.raises(SceneFileError, match=message):
        scene_from_definition(_doc(**changes), "my.yaml")


@pytest.mark.parametrize(
    "key, value",
    [("tensile_correction", 0.2), ("density_diffusion", 0.1), ("particle_shifting", 1.0), ("bulk_summation", True)],
)
def test_the_scheme_options_reach_the_solver_and_are_off_by_default(key, value):
    from bench.scene_setup import production_config, relaxation_config

    assert all(not getattr(SCENES[name], key) for name in BUILTIN_SCENES)  # the authors' scheme
    doc = _doc(**{f"flow.{key}": value, "flow.density_evolution": True, "name": f"cavity{key.replace('_', '')}"})
    scene = scene_from_definition(doc, "my.yaml")
    assert getattr(production_config(scene, "tiny"), key) == value
    assert not getattr(relaxation_config(scene, "tiny"), key)  # the lattice relaxation is not a flow


def test_a_disc_in_3d_and_unreadable_files_are_refused(tmp_path):
    doc = yaml.safe_load((SCENE_DIR / "ldc3d.yaml").read_text())
    doc.update(name="box3d")
    doc["geometry"]["obstacles"] = [{"disc": {"center": [0.5, 0.5, 0.25], "radius": 0.1}}]
    with pytest.raises(SceneFileError, match=r"geometry.obstacles\[0\] is a disc in a 3D scene; use a box"):
        scene_from_definition(doc, "box3d.yaml")
    (tmp_path / "broken.yaml").write_text("name: [unclosed\n")
    with pytest.raises(SceneFileError, match="broken.yaml: not valid YAML"):
        get_scene(str(tmp_path / "broken.yaml"))
    with pytest.raises(SceneFileError, match="nowhere.yaml: no such scene file"):
        get_scene(str(tmp_path / "nowhere.yaml"))
    out = run_bench(["datasets", "generate", str(tmp_path / "broken.yaml"), "--preset", "tiny"])
    assert out.returncode == 1 and out.stderr.count("\n") == 1 and "not valid YAML" in out.stderr


def test_the_channel_scene_geometry():
    scene = get_scene(str(CHANNEL))
    assert scene.name == "channel2d_disc" and not scene.is_builtin and scene.has_walls and scene.has_external_force
    assert scene.periodic == (True, False)
    pos, tags = scene.initial_lattice("cpu")
    dx = scene.dx("cpu")
    offset = np.array([0.0, 3 * dx])
    depth = scene.obstacle_depth(pos - offset)
    fluid = tags == 0
    assert np.all(depth[fluid] <= 0)  # no fluid inside the disc
    disc = (~fluid) & (depth > 0)
    # the disc's solid: every lattice cell within 3 dx under its surface, the outer layer stored
    assert 0 < depth[disc].min() and depth[disc].max() <= 3 * dx + 1e-12
    n_cells = int(round(2.0 / dx) * round(1.0 / dx))
    assert fluid.sum() + disc.sum() == n_cells - int((depth > 3 * dx + 1e-12).sum())
    stored = scene.dataset_particle_mask("cpu")
    assert np.all(depth[disc & stored] <= dx + 1e-12) and np.all(depth[disc & ~stored] > dx)
    np.testing.assert_allclose(scene.force_fn()(pos[:3]), [[0.4, 0.0]] * 3)
    assert scene.force_py_body() == "return jnp.array([0.4, 0.0])"


@pytest.fixture(scope="module")
def channel_chain(tmp_path_factory):
    root = tmp_path_factory.mktemp("channel")
    where = ["--data-dir", str(root / "datasets"), "--runs-dir", str(root / "runs"), "--reports", str(root / "reports")]
    out = run_bench(["run", "all", "--preset", "tiny", "--scenes", str(CHANNEL), *where, "--no-animations"])
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return root


def test_the_channel_runs_through_the_tiny_chain(channel_chain):
    res = json.loads((channel_chain / "reports" / "tiny" / "results.json").read_text())
    assert res["scenes"] == ["channel2d_disc"] and not res["failures"]
    labels = {r["label"] for r in res["rows"]}
    # a force: the _g variant; walls (the channel's and the disc's): tuned with the wall treatment;
    # no paper's-setting row (the paper has no such scene)
    assert labels >= {"GNS", "GNS_g", "GNS_g,p"} and not any("paper" in label for label in labels)
    assert all(r["status"] == "done" for r in res["rows"])
    table = (channel_chain / "reports" / "tiny" / "table1.md").read_text()
    assert "| channel2d_disc | GNS_g,p" in table


def test_the_channel_dataset_carries_its_scene(channel_chain):
    """The dataset's metadata holds the scene's definition: a process that never read the file
    (validate --path here) knows the scene, its obstacle included, from the dataset alone."""
    (folder,) = (channel_chain / "datasets" / "tiny").glob("channel2d_disc_2D_CHANNEL_*")
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["case"] == "CHANNEL" and meta["bench"]["scene"] == "channel2d_disc"
    assert scene_from_metadata(meta) is get_scene(str(CHANNEL))
    assert "jnp.array([0.4, 0.0])" in (folder / "force.py").read_text()
    out = run_bench(
        [
            "datasets",
            "validate",
            str(CHANNEL),
            "--preset",
            "tiny",
            "--path",
            str(folder),
            "--reports",
            str(folder.parent),
        ]
    )
    assert out.returncode == 0, out.stdout + out.stderr
    for check in ("mass", "finite, inside the domain", "density band", "outside the obstacles"):
        assert f"[PASS] {check}" in out.stdout, out.stdout


def test_a_preset_sets_its_own_regularisation_and_the_others_keep_the_flows():
    from bench.scene_setup import production_config

    doc = _doc(**{"flow.density_evolution": True, "name": "cavityscheme"})
    doc["presets"]["tiny"]["scheme"] = {"particle_shifting": 0.5, "bulk_summation": True}
    scene = scene_from_definition(doc, "my.yaml")
    tiny, cpu = production_config(scene, "tiny"), production_config(scene, "cpu")
    assert (tiny.particle_shifting, tiny.bulk_summation) == (0.5, True)
    assert (cpu.particle_shifting, cpu.bulk_summation) == (0.0, False)
    assert scene.regularisation("tiny") == {"particle_shifting": 0.5, "bulk_summation": True}
    assert scene.regularisation("cpu") == {}
    # built in: the verdict DAM alone departs from the authors' scheme
    regularised = {(n, p) for n in BUILTIN_SCENES for p in SCENES[n].presets if SCENES[n].regularisation(p)}
    assert regularised == {("dam2d", "verdict")}
    assert SCENES["dam2d"].regularisation("verdict") == {"particle_shifting": 0.5, "bulk_summation": True}


@pytest.mark.parametrize(
    "scheme, density_evolution, message",
    [
        (
            {"viscosity": 0.1},
            True,
            r"presets.tiny.scheme.viscosity is not a key of the format; use one of bulk_summation",
        ),
        ({"particle_shifting": -0.5}, True, "presets.tiny.scheme.particle_shifting must be >= 0, got -0.5"),
        ({"bulk_summation": "yes"}, True, "presets.tiny.scheme.bulk_summation must be"),
        ({"bulk_summation": True}, False, "presets.tiny.scheme.bulk_summation keeps the continuity density"),
        ({"density_diffusion": 0.1}, False, "presets.tiny.scheme.density_diffusion smooths the density"),
        ([0.5], True, "presets.tiny.scheme must be a mapping"),
    ],
)
def test_a_bad_preset_scheme_names_the_key_and_the_fix(scheme, density_evolution, message):
    doc = _doc(**{"flow.density_evolution": density_evolution})
    doc["presets"]["tiny"]["scheme"] = scheme
    with pytest.raises(SceneFileError, match=message):
        scene_from_definition(doc, "my.yaml")
