"""The tank's wall layers rebuilt for the relaxation (bench.geometry.wall_layers, RelaxParams.complete_walls):
the rebuilt set is the solver's own, the first fluid row then has the interior's density, and a
fluid particle pushed into the wall is pushed back out."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from bench.geometry.box import DxGeometry
from bench.geometry.wall_layers import complete_wall_layers
from bench.relax import Relaxation, RelaxationConfigError, RelaxParams, relaxation_for
from bench.scenes import FLUID, N_WALL_LAYERS, SOLID_WALL, get_scene

jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize("name,preset", [("ldc2d", "tiny"), ("ldc2d", "cpu"), ("dam2d", "cpu"), ("ldc3d", "tiny")])
def test_the_rebuilt_layers_are_the_solvers_wall_particles_the_dataset_dropped(name, preset):
    # the solver's lattice holds three wall layers; the dataset keeps the innermost (its mask);
    # rebuilt from what it keeps, the outer layers are the dropped particles exactly, with their
    # types (the LDC lid's outer rows are lid); DAM's tank is no multiple of dx long, so its far
    # wall's layer is off the 2.5 dx line
    scene = get_scene(name)
    r, tags = scene.initial_lattice(preset)
    kept = scene.dataset_particle_mask(preset)
    bounds = np.asarray(scene.bounds(preset))
    dx = scene.dx(preset)
    stored = kept & (tags != FLUID)
    ghosts, source = complete_wall_layers(
        r[stored], bounds[:, 0], bounds[:, 1], [not w for w in scene.walled_axes], dx, N_WALL_LAYERS
    )
    dropped = r[~kept]
    assert len(ghosts) == len(dropped) > 0
    d, nearest = cKDTree(dropped).query(ghosts)
    assert d.max() < 1e-9 * dx and len(set(nearest)) == len(dropped)  # one ghost per dropped site
    np.testing.assert_array_equal(tags[stored][source], tags[~kept][nearest])


def test_no_walled_axis_or_no_wall_gives_no_ghosts():
    walls = np.array([[0.25, 0.25], [0.75, 0.25]])
    ghosts, source = complete_wall_layers(walls, [0, 0], [1, 1], [True, True], 0.1, 3)
    assert ghosts.shape == (0, 2) and source.shape == (0,)
    ghosts, _ = complete_wall_layers(np.zeros((0, 2)), [0, 0], [1, 1], [False, False], 0.1, 3)
    assert ghosts.shape == (0, 2)


DX = 0.05


def channel(nx=12, ny=12):
    """Fluid lattice walled along y (periodic in x), each wall stored as its innermost layer only,
    2.5 dx inside the bounds, as a dataset stores it."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    fluid = np.stack([(i.ravel() + 0.5) * DX, (j.ravel() + 0.5 + N_WALL_LAYERS) * DX], axis=1)
    xs = (np.arange(nx) + 0.5) * DX
    low = np.stack([xs, np.full(nx, (N_WALL_LAYERS - 0.5) * DX)], axis=1)
    high = np.stack([xs, np.full(nx, (ny + N_WALL_LAYERS + 0.5) * DX)], axis=1)
    r = np.concatenate([fluid, low, high])
    tags = np.array([FLUID] * len(fluid) + [SOLID_WALL] * (2 * nx))
    box = (nx * DX, (ny + 2 * N_WALL_LAYERS) * DX)
    geo = DxGeometry(
        dim=2, dx=DX, lower=(0.0, 0.0), box=tuple(b / DX for b in box), periodic=(True, False), frame_time=1.0
    )
    ghosts, source = complete_wall_layers(r[tags != FLUID], [0.0, 0.0], box, [True, False], DX, N_WALL_LAYERS)
    stored = Relaxation(geo, tags, has_walls=True)
    completed = Relaxation(geo, tags, has_walls=True, ghost_walls=ghosts, ghost_types=tags[tags != FLUID][source])
    return r, tags, stored, completed


def first_row_density(rlx, r, tags):
    r_hat = rlx.with_ghosts(rlx.geometry.to_dx(jnp.asarray(r)))
    rho = np.asarray(rlx.density(r_hat, rlx.allocate(jnp.asarray(r)).idx))[: len(tags)]
    y = r[:, 1]
    fluid = tags == FLUID
    first = fluid & (y < y[fluid].min() + 0.5 * DX)
    middle = fluid & (np.abs(y - np.median(y[fluid])) < 0.5 * DX)
    return rho[first].mean(), rho[middle].mean()


def test_with_completed_walls_the_first_fluid_row_has_the_interiors_density():
    # one stored layer truncates the first row's kernel (rho ~ 0.993, a suction towards the wall);
    # the completed layers give it the interior's full support
    r, tags, stored, completed = channel()
    first, middle = first_row_density(stored, r, tags)
    assert first < middle - 3e-3, (first, middle)
    first, middle = first_row_density(completed, r, tags)
    assert first == pytest.approx(middle, abs=1e-9)


def relax(rlx, r, alpha, loops):
    r = jnp.asarray(r)
    out, nbrs = rlx.relax(r, r, rlx.allocate(r), alpha, 0.0, loops)
    assert not bool(nbrs.did_buffer_overflow)
    return np.asarray(out)


def test_a_fluid_particle_pushed_into_the_wall_is_pushed_back_only_with_completed_walls():
    # a particle of the first row pushed half a dx beyond the stored layer, towards where the solver
    # had its outer layers: with only the stored layer beside it, almost nothing pushes it back;
    # with the layers rebuilt behind it, it is pushed back towards the fluid
    r, tags, stored, completed = channel()
    fluid = tags == FLUID
    layer = (N_WALL_LAYERS - 0.5) * DX
    i = np.flatnonzero(fluid & (r[:, 1] < r[fluid, 1].min() + 0.5 * DX))[4]
    r = r.copy()
    r[i, 1] = layer - 0.5 * DX
    moved_stored = relax(stored, r, 0.02, 1)[i, 1] - r[i, 1]
    moved_completed = relax(completed, r, 0.02, 1)[i, 1] - r[i, 1]
    assert moved_completed > 0.01 * DX, moved_completed
    assert moved_stored < 0.2 * moved_completed, (moved_stored, moved_completed)


def test_the_relaxation_returns_its_own_particles_and_never_moves_walls():
    r, tags, _, completed = channel()
    assert completed.n_ghosts == 2 * 12 * (N_WALL_LAYERS - 1)
    r = r.copy()
    r[tags == FLUID] += np.random.default_rng(0).normal(0, 0.05 * DX, r[tags == FLUID].shape)
    out = relax(completed, r, 0.02, 3)
    assert out.shape == r.shape
    np.testing.assert_array_equal(out[tags != FLUID], r[tags != FLUID])
    assert np.abs(out[tags == FLUID] - r[tags == FLUID]).max() > 0


def test_relaxation_for_rebuilds_the_layers_only_when_given_the_walls_and_only_where_there_are_walls():
    ldc = get_scene("ldc2d")
    r, tags = ldc.initial_lattice("tiny")
    kept = ldc.dataset_particle_mask("tiny")
    r, tags = r[kept], tags[kept]
    metadata = {
        "dim": 2,
        "dx": ldc.dx("tiny"),
        "bounds": ldc.bounds("tiny"),
        "periodic_boundary_conditions": [False, False],
        "dt": 1.0,
        "write_every": 1,
    }
    assert relaxation_for(metadata, ldc, tags).n_ghosts == 0
    rlx = relaxation_for(metadata, ldc, tags, walls=r)
    assert rlx.n_ghosts == (~ldc.dataset_particle_mask("tiny")).sum()
    # the lid's outer rows move with the lid
    lid = rlx.tags[rlx.n_own :] == tags.max()
    assert lid.any() and np.all(np.asarray(rlx.wall_velocity)[rlx.n_own :][lid][:, 0] > 0)
    tgv = get_scene("tgv2d")
    r2, t2 = tgv.initial_lattice("tiny")
    md = dict(metadata, bounds=tgv.bounds("tiny"), dx=tgv.dx("tiny"), periodic_boundary_conditions=[True, True])
    assert relaxation_for(md, tgv, t2, walls=r2).n_ghosts == 0


def test_complete_walls_is_a_named_setting_of_its_own():
    p = RelaxParams(3, 0.03, complete_walls=True)
    assert p.label() == "l3_a0.03_cw" and p.as_dict()["complete_walls"] is True
    assert "complete_walls" not in RelaxParams(3, 0.03).as_dict()  # the authors' behaviour keeps its keys
    assert RelaxParams(**p.as_dict()) == p
    assert RelaxParams(3, 0.03, momentum=False, complete_walls=True).label() == "l3_a0.03_nm_cw"
    with pytest.raises(RelaxationConfigError, match="complete_walls=True given with loops=0"):
        RelaxParams(complete_walls=True)
    with pytest.raises(RelaxationConfigError, match="complete_walls must be true or false"):
        RelaxParams(1, 0.01, complete_walls="yes")
