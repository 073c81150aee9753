import math

import numpy as np
import pytest

from bench.scenes import BUILTIN_SCENES, FLUID, MOVING_WALL, PRESETS, SCENES, SOLID_WALL, connectivity_radius, get_scene

# LagrangeBench's published datasets: particles, box, dx, R
LAGRANGEBENCH_TABLE = {
    "tgv2d": (2500, (1.0, 1.0), 0.02, 0.029),
    "rpf2d": (3200, (1.0, 2.0), 0.025, 0.036),
    "ldc2d": (2708, (1.12, 1.12), 0.02, 0.029),
    "dam2d": (5740, (5.486, 2.12), 0.02, 0.029),
    "tgv3d": (8000, (2 * math.pi,) * 3, math.pi / 10, 0.46),
    "rpf3d": (8000, (1.0, 2.0, 0.5), 0.05, 0.072),
    "ldc3d": (8160, (1.25, 1.25, 0.5), 1 / 24, 0.060),
}
# jaxsph.md §9: fluid / simulation particle counts and the LagrangeBench SPH steps
SIM_COUNTS = {"ldc2d": (2500, 3136), "dam2d": (5000, 7244), "ldc3d": (6912, 10800)}
PAPER_DT = {"tgv2d": 4e-4, "rpf2d": 5e-4, "ldc2d": 4e-4, "dam2d": 3e-4, "tgv3d": 5e-3, "rpf3d": 1e-3, "ldc3d": 9e-4}


def test_all_seven_scenes():
    assert set(BUILTIN_SCENES) == {"tgv2d", "rpf2d", "ldc2d", "dam2d", "tgv3d", "rpf3d", "ldc3d"} <= set(SCENES)


@pytest.mark.parametrize("name", list(LAGRANGEBENCH_TABLE))
def test_paper_preset_matches_lagrangebench(name):
    n, box, dx, radius = LAGRANGEBENCH_TABLE[name]
    scene = get_scene(name)
    assert scene.num_particles("paper")["dataset"] == n
    np.testing.assert_allclose(scene.box("paper"), box, rtol=1e-12)
    assert scene.dx("paper") == pytest.approx(dx, rel=1e-12)
    assert scene.connectivity_radius("paper") == radius
    assert scene.dt("paper") == PAPER_DT[name]
    assert scene.preset("paper").write_every == 100


@pytest.mark.parametrize("name", list(SIM_COUNTS))
def test_simulation_lattice_counts(name):
    fluid, total = SIM_COUNTS[name]
    counts = get_scene(name).num_particles("paper")
    assert counts["fluid"] == fluid
    assert counts["fluid"] + counts["walls_sim"] == total


def test_ldc2d_innermost_layer_composition():
    # lid 56 (full row, corners included) + bottom 52 + two sides of 50 (reference §9.3)
    scene = get_scene("ldc2d")
    pos, tags = scene.initial_lattice("paper")
    keep = scene.dataset_particle_mask("paper")
    pos, tags = pos[keep], tags[keep]
    dx = scene.dx("paper")
    assert (tags == MOVING_WALL).sum() == 56
    assert ((tags == SOLID_WALL) & (pos[:, 1] < 3 * dx)).sum() == 52
    assert (tags == SOLID_WALL).sum() == 52 + 100
    # every kept wall particle lies in the innermost ring, 2.5 dx from the box edge: the bottom or
    # lid row (corners included), or a side column between them
    walls = pos[tags != FLUID]
    box = np.asarray(scene.box("paper"))
    edge = np.minimum(walls, box - walls)
    row = np.isclose(edge[:, 1], 2.5 * dx)
    column = np.isclose(edge[:, 0], 2.5 * dx) & (edge[:, 1] > 2.5 * dx)
    assert np.all(row | column)


@pytest.mark.parametrize("name", BUILTIN_SCENES)
@pytest.mark.parametrize("preset", PRESETS)
def test_presets_keep_physics_and_frame_spacing(name, preset):
    scene = get_scene(name)
    assert scene.dt(preset) * scene.preset(preset).write_every == pytest.approx(scene.frame_dt, rel=1e-9)
    assert scene.dt(preset) <= scene.cfl_dt(preset) * (1 + 1e-9), "dt above the CFL/viscous/force limit"
    scene.check_minimum_image(preset)


def test_minimum_image_check_catches_thin_periodic_axes():
    import dataclasses

    scene = get_scene("rpf3d")
    thin = dataclasses.replace(
        scene, presets={**scene.presets, "tiny": dataclasses.replace(scene.preset("tiny"), cells=8)}
    )
    with pytest.raises(ValueError, match="periodic axis z spans 4 dx < 6 dx"):
        thin.check_minimum_image("tiny")


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_lattice_is_inside_box_and_has_no_duplicates(name):
    scene = get_scene(name)
    pos, tags = scene.initial_lattice("tiny")
    box = np.asarray(scene.box("tiny"))
    assert np.all(pos > 0) and np.all(pos < box)
    dx = scene.dx("tiny")
    keys = np.round(pos / dx * 2).astype(int)
    assert len(np.unique(keys, axis=0)) == len(pos)
    fluid = pos[tags == FLUID]
    assert len(fluid) == np.prod([round(s / dx) for s in scene.fluid_size])


def test_needs():
    assert get_scene("tgv2d").periodic == (True, True) and not get_scene("tgv2d").has_walls
    assert get_scene("ldc3d").periodic == (False, False, True) and get_scene("ldc3d").has_moving_lid
    assert get_scene("dam2d").free_surface and get_scene("dam2d").has_external_force
    assert not get_scene("ldc2d").has_external_force
    assert [s for s in BUILTIN_SCENES if SCENES[s].has_external_force] == ["rpf2d", "dam2d", "rpf3d"]


def test_force_functions():
    rpf = get_scene("rpf2d").force_fn()
    f = rpf(np.array([[0.3, 0.5], [0.3, 1.5]]))
    np.testing.assert_array_equal(f, [[1.0, 0.0], [-1.0, 0.0]])
    dam = get_scene("dam2d").force_fn()
    np.testing.assert_array_equal(dam(np.array([[1.0, 0.2]])), [[0.0, -1.0]])
    assert get_scene("tgv3d").force_fn() is None


def test_connectivity_radius_rounding():
    assert connectivity_radius(0.02) == 0.029
    assert connectivity_radius(1 / 24) == 0.06
    assert connectivity_radius(math.pi / 10) == 0.46


def test_unknown_scene_and_preset_errors():
    with pytest.raises(ValueError, match="unknown scene 'tgv4d'"):
        get_scene("tgv4d")
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        get_scene("tgv2d").dx("huge")


@pytest.mark.parametrize("name", BUILTIN_SCENES)
@pytest.mark.parametrize("preset", PRESETS)
def test_test_split_holds_the_rollout_horizon(name, preset):
    from bench.data.splits import split_counts
    from bench.data.windows import eval_chunks, train_windows

    p = get_scene(name).preset(preset)
    if p.n_trajectories == 1:
        n_train, _, n_test = split_counts(p.n_frames)
        lengths_train, lengths_test = [n_train], [n_test]
    else:
        n_train, _, n_test = split_counts(p.n_trajectories)
        lengths_train, lengths_test = [p.n_frames] * n_train, [p.n_frames] * n_test
    assert eval_chunks(lengths_test, 6, p.n_rollout_steps)
    assert train_windows(lengths_train, 6, 3)
