import numpy as np
import pytest

from bench.data.assemble import assemble_dataset
from bench.scenes import get_scene
from bench.validation import validate


def shear_flow_dataset(tmp_path, scale):
    """RPF lattice advected exactly by `scale` times the steady parabolic profile."""
    scene = get_scene("rpf2d")
    r0, tags = scene.initial_lattice("tiny")
    y = r0[:, 1]
    nu = scene.viscosity
    u = np.where(y < 1, y * (1 - y), -(y - 1) * (2 - y)) / (2 * nu) * scale
    t = np.arange(60)[:, None] * scene.frame_dt
    traj = np.repeat(r0[None], 60, axis=0)
    traj[..., 0] = np.mod(r0[None, :, 0] + u[None] * t, 1.0)
    folder = tmp_path / f"rpf_{scale}"
    assemble_dataset(scene, "tiny", [traj], tags, folder)
    return folder


def test_exact_profile_passes_and_a_wrong_one_fails(tmp_path):
    good = validate(shear_flow_dataset(tmp_path, 1.0), "tiny", report_dir=tmp_path / "rep")
    assert good.numbers["late-time profile L2 relative error"] < 0.01
    assert good.checks["velocity profile"][0] and good.checks["mass"][0]
    assert (tmp_path / "rep" / "rpf2d.png").exists() and (tmp_path / "rep" / "rpf2d.json").exists()
    slow = validate(shear_flow_dataset(tmp_path, 0.8), "tiny")
    assert slow.numbers["late-time profile L2 relative error"] == pytest.approx(0.2, abs=0.01)
    assert not slow.checks["velocity profile"][0]


def test_lattice_density_is_in_the_band(tmp_path):
    result = validate(shear_flow_dataset(tmp_path, 0.0), "tiny")  # a lattice at rest
    # a perfect lattice sums to 1.000063 everywhere
    assert result.numbers["bulk density max |rho/rho0 - 1|"] == pytest.approx(6.3e-5, abs=2e-6)


def test_at_tiny_a_physics_target_missed_is_expected_but_a_lost_particle_is_not(tmp_path):
    from bench.validation import ValidationResult

    missed = validate(shear_flow_dataset(tmp_path, 0.8), "tiny")  # the profile is 20% off
    assert not missed.checks["velocity profile"][0] and missed.passed
    text = missed.text()
    assert "[FAIL, expected at tiny] velocity profile" in text and "too coarse for the physics targets" in text
    # the same checks at cpu: a failure
    at_cpu = ValidationResult("rpf2d", "cpu", checks=dict(missed.checks))
    assert not at_cpu.passed and "[FAIL] velocity profile" in at_cpu.text() and "coarse" not in at_cpu.text()
    lost = ValidationResult("rpf2d", "tiny", checks={**missed.checks, "mass": (False, "99 fluid particles")})
    assert not lost.passed and "[FAIL] mass" in lost.text()


def test_pairs_that_break_the_density_band_are_counted_and_dated(tmp_path):
    # a lattice at rest in which, from frame 30 on, every 20th fluid particle sits 0.05 dx from
    # another one: each such pair sums to about rho0 + m W(0), far outside the band
    scene = get_scene("rpf2d")
    r0, tags = scene.initial_lattice("tiny")
    dx = scene.dx("tiny")
    traj = np.repeat(r0[None], 60, axis=0)
    movers = np.flatnonzero(tags == 0)[::20]
    traj[30:, movers] = r0[movers + 1] + [0.05 * dx, 0.0]
    folder = tmp_path / "paired"
    assemble_dataset(scene, "tiny", [traj], tags, folder)
    result = validate(folder, "tiny")
    band, message = result.checks["density band"]
    assert not band
    first = result.numbers["first sampled frame beyond the density band"]
    assert 30 <= first <= 36  # the first of the sampled frames (every 59/11 frames) after the pairing
    paired = result.numbers["paired fluid (nearest fluid neighbour < 0.5 dx), largest fraction"]
    assert paired == pytest.approx(2 * len(movers) / (tags == 0).sum())
    assert f"the first sampled frame beyond it: {first}" in message
    at_rest = validate(shear_flow_dataset(tmp_path, 0.0), "tiny")
    assert at_rest.checks["density band"][0]
    assert at_rest.numbers["paired fluid (nearest fluid neighbour < 0.5 dx), largest fraction"] == 0.0
    assert "first sampled frame beyond the density band" not in at_rest.numbers


def test_the_bulk_leaves_out_a_free_surface_and_keeps_a_pair_inside():
    """A free lattice block (no walls) whose top row has lifted by 0.4 dx, as a free surface
    spreads: the row under it keeps most of a lattice's neighbours, and its summation density is
    low by the support the surface took away, which is no compression. The bulk leaves it out (a
    neighbour count alone lets it in), and still sees a pair deep inside."""
    from types import SimpleNamespace

    from bench.sph.kernel import QuinticKernel
    from bench.validation import DENSITY_BAND, _lattice_neighbour_count, bulk_density

    dx = 0.1
    x, y = np.meshgrid((np.arange(40) + 0.5) * dx, (np.arange(20) + 0.5) * dx, indexing="ij")
    r = np.stack([x.ravel(), y.ravel()], 1)
    top = r[:, 1] > 1.9
    r[top, 1] += 0.4 * dx
    fluid = np.ones(len(r), bool)
    box = np.array([9.0, 9.0])
    data = SimpleNamespace(scene=SimpleNamespace(dim=2), dx=dx, periodic=np.array([False, False]), box=box)
    rho, bulk = bulk_density(r, fluid, data)
    assert bulk.sum() > 300
    assert np.abs(rho[bulk] - 1).max() < DENSITY_BAND
    d = np.linalg.norm(r[:, None] - r[None], axis=-1)
    counted = (d <= QuinticKernel(2, dx).cutoff).sum(1) >= _lattice_neighbour_count(2)
    under = (r[:, 1] > 1.75) & (r[:, 1] < 1.9) & (np.abs(r[:, 0] - 2.0) < 1.0)  # the row under the lifted one
    assert counted[under].all() and (rho[under] < 1 - DENSITY_BAND).all() and not bulk[under].any()
    # a particle moved onto its neighbour in the middle of the block: that pair is in the bulk
    k = int(np.argmin(np.linalg.norm(r - [2.0, 1.0], axis=1)))
    r[k] = r[k + 1] + [0.05 * dx, 0.0]
    rho, bulk = bulk_density(r, fluid, data)
    assert bulk[k] and rho[k] > 1 + 0.1  # the band is 3%
