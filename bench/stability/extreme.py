"""Extreme particle configurations fed to the relaxation and the metrics, each with its expected
behaviour stated and checked.

Everything is built in units of dx (dx = 1) in a 16 x 16 box, periodic or with a wall row at
y < 0 and y > 16, so the checks are independent of any dataset. Each case returns `Check`s:
what was expected, what was observed, and whether it held; `bench stability` tabulates them and
tests/test_stability.py asserts every one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax.numpy as jnp
import numpy as np

from bench.geometry.box import DxGeometry
from bench.metrics.rollout_metrics import MetricComputer, MetricConfig
from bench.particle_types import FLUID, SOLID_WALL
from bench.relax import Relaxation

SIDE = 16
ALPHA = 0.03  # the largest alpha of the cpu tuning grid
LOOPS = 10


@dataclass(frozen=True)
class Check:
    case: str
    expected: str
    observed: str
    passed: bool
    limitation: str = ""  # set where the expectation is known not to hold: why, and what catches it


def lattice(n: int = SIDE, spacing: float = 1.0) -> np.ndarray:
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.stack([(i.ravel() + 0.5) * spacing, (j.ravel() + 0.5) * spacing], axis=1)


def _geometry(periodic: tuple[bool, bool]) -> DxGeometry:
    lower = (0.0, 0.0) if periodic[1] else (0.0, -3.0)
    box = (SIDE, SIDE) if periodic[1] else (SIDE, SIDE + 6.0)
    return DxGeometry(dim=2, dx=1.0, lower=lower, box=box, periodic=periodic, frame_time=1.0)


def _metadata(periodic: tuple[bool, bool]) -> dict:
    g = _geometry(periodic)
    return {
        "dim": 2,
        "dx": 1.0,
        "dt": 1.0,
        "write_every": 1,
        "periodic_boundary_conditions": list(periodic) + [False],
        "bounds": [[g.lower[k], g.lower[k] + g.box[k]] for k in range(2)],
    }


def _walled(fluid: np.ndarray, layers: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Fluid plus `layers` wall rows below y = 0 and above y = SIDE (x periodic)."""
    x = np.arange(SIDE) + 0.5
    rows = [-(k + 0.5) for k in range(layers)] + [SIDE + k + 0.5 for k in range(layers)]
    walls = np.array([[xi, y] for y in rows for xi in x])
    r = np.concatenate([fluid, walls])
    tags = np.array([FLUID] * len(fluid) + [SOLID_WALL] * len(walls))
    return r, tags


def relax_until_done(rlx: Relaxation, r: np.ndarray, alpha: float = ALPHA, loops: int = LOOPS) -> np.ndarray:
    """`loops` iterations from rest (r_prev = r), re-allocating the 3 dx list on overflow."""
    r = jnp.asarray(r, jnp.float64)
    nbrs = rlx.allocate(r)
    for attempt in range(10):
        out, new = rlx.relax(r, r, nbrs, alpha, 0.0, loops)
        if not bool(new.did_buffer_overflow):
            return np.asarray(out)
        nbrs = rlx.allocate(r, extra_capacity=8 * (attempt + 1))
    raise RuntimeError("the relaxation's neighbour list kept overflowing")


def _metrics_finite(r_pred: np.ndarray, r_true: np.ndarray, tags: np.ndarray, periodic) -> tuple[bool, str]:
    mc = MetricComputer(_metadata(periodic), MetricConfig(stride=1))
    tm = mc.trajectory(np.stack([r_pred, r_pred]), np.stack([r_true, r_true]), tags)
    values = {k: float(np.asarray(v)[0]) for k, (_, v) in tm.series.items()}
    bad = [k for k, v in values.items() if not np.isfinite(v)]
    shown = ", ".join(f"{k} {v:.3g}" for k, v in sorted(values.items()))
    return not bad, (f"non-finite {bad}; " if bad else "") + shown


def coincident_particles() -> list[Check]:
    r = lattice()
    a, b = 8 * SIDE + 8, 8 * SIDE + 9
    r[b] = r[a]  # exactly on top of its neighbour; the vacated site leaves a hole
    tags = np.full(len(r), FLUID)
    rlx = Relaxation(_geometry((True, True)), tags, has_walls=False)
    out = relax_until_done(rlx, r)
    step = np.max(np.linalg.norm(out - r, axis=1))
    ok, shown = _metrics_finite(out, lattice(), tags, (True, True))
    return [
        Check(
            "coincident pair: relaxation",
            "finite; no step above 1 dx (the pair has no direction: 0/0 is "
            "defined as no pair force, where the authors' code gives NaN)",
            f"finite {bool(np.isfinite(out).all())}, largest step {step:.3g} dx, pair gap "
            f"{np.linalg.norm(out[a] - out[b]):.3g} dx",
            bool(np.isfinite(out).all()) and step < 1.0,
        ),
        Check("coincident pair: metrics", "all six metrics finite", shown, ok),
    ]


def dense_cluster(seed: int = 0) -> list[Check]:
    """10 particles within 0.1 dx at one lattice site (9 extra particles)."""
    rng = np.random.default_rng(seed)
    r = lattice()
    c = 8 * SIDE + 8
    centre = r[c].copy()
    ang = rng.uniform(0, 2 * np.pi, 9)
    rad = rng.uniform(0, 0.05, 9)
    extra = centre + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    r_all = np.concatenate([r, extra])
    members = np.r_[c, np.arange(len(r), len(r_all))]
    tags = np.full(len(r_all), FLUID)
    rlx = Relaxation(_geometry((True, True)), tags, has_walls=False)

    def spread(x):
        return float(np.sqrt(np.mean(np.sum((x[members] - x[members].mean(0)) ** 2, axis=1))))

    before = spread(r_all)
    out = relax_until_done(rlx, r_all, loops=50)
    after = spread(out)
    ok, shown = _metrics_finite(out, r_all, tags, (True, True))
    return [
        Check(
            "dense cluster (10 within 0.1 dx): relaxation",
            "finite; the cluster disperses (RMS radius grows 5x over 50 loops at alpha 0.03)",
            f"RMS radius {before:.3g} -> {after:.3g} dx",
            bool(np.isfinite(out).all()) and after > 5 * before,
        ),
        Check("dense cluster: metrics", "all six metrics finite", shown, ok),
    ]


def isolated_particle() -> list[Check]:
    r = np.array([[SIDE / 2, SIDE / 2]])
    tags = np.array([FLUID])
    rlx = Relaxation(_geometry((True, True)), tags, has_walls=False)
    out = relax_until_done(rlx, r)
    ok, shown = _metrics_finite(out, r + 0.1, tags, (True, True))
    return [
        Check(
            "isolated particle: relaxation",
            "does not move (rho < 0.98 is a free surface: no suction)",
            f"moved {np.abs(out - r).max():.3g} dx",
            bool(np.all(out == r)),
        ),
        Check("isolated particle: metrics", "all six metrics finite", shown, ok),
    ]


def particle_on_the_wall() -> list[Check]:
    fluid = lattice()
    fluid = np.concatenate([fluid, [[4.0, 0.0], [9.5, -0.5]]])  # on the wall surface; on a wall particle
    r, tags = _walled(fluid)
    rlx = Relaxation(_geometry((True, False)), tags, has_walls=True)
    out = relax_until_done(rlx, r)
    f = tags == FLUID
    lowest = float(out[f, 1].min())
    walls_fixed = bool(np.all(out[~f] == r[~f]))
    ok, shown = _metrics_finite(out, r, tags, (True, False))
    return [
        Check(
            "particle on the wall: relaxation",
            "finite; walls do not move; no fluid particle ends further inside the wall than it started (y >= -0.5)",
            f"lowest fluid y {lowest:.3g}, walls unmoved {walls_fixed}",
            bool(np.isfinite(out).all()) and walls_fixed and lowest >= -0.5,
        ),
        Check("particle on the wall: metrics", "all six metrics finite", shown, ok),
    ]


def empty_fluid_set() -> list[Check]:
    r, tags = _walled(np.zeros((0, 2)))
    rlx = Relaxation(_geometry((True, False)), tags, has_walls=True)
    out = relax_until_done(rlx, r)
    checks = [
        Check(
            "no fluid (walls only): relaxation",
            "the identity (nothing to relax)",
            f"max change {np.abs(out - r).max():.3g}",
            bool(np.all(out == r)),
        )
    ]
    for what, call in (
        (
            "no particles at all: relaxation",
            lambda: Relaxation(_geometry((True, True)), np.zeros(0, int), has_walls=False),
        ),
        (
            "no particles at all: metrics",
            lambda: _metrics_finite(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int), (True, True)),
        ),
    ):
        checks.append(_expect_error(what, call))
    return checks


def _expect_error(what: str, call: Callable) -> Check:
    try:
        call()
    except ValueError as e:
        return Check(what, "a clear ValueError", f"ValueError: {e}", "no particles" in str(e))
    return Check(what, "a clear ValueError", "accepted without an error", False)


def _packed_walled(spacing: float, loops: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = int(round(SIDE / spacing))
    rw, tw = _walled(lattice(n, spacing))
    return rw, tw, relax_until_done(Relaxation(_geometry((True, False)), tw, has_walls=True), rw, loops=loops)


def _between_walls(r: np.ndarray, tags: np.ndarray) -> float:
    """How far the deepest fluid particle sits beyond the wall surfaces y = 0 and y = SIDE (<= 0: none)."""
    y = r[tags == FLUID, 1]
    return float(max(-y.min(), y.max() - SIDE))


def fully_packed_box() -> list[Check]:
    r = lattice(2 * SIDE, 0.5)  # four times the reference density, rho clipped at 1.02 everywhere
    tags = np.full(len(r), FLUID)
    out = relax_until_done(Relaxation(_geometry((True, True)), tags, has_walls=False), r)
    periodic_still = float(np.abs(out - r).max())
    rw, tw, outw = _packed_walled(0.9, LOOPS)  # 1.23x: far beyond what a trained model predicts
    f = tw == FLUID
    depth = _between_walls(outw, tw)
    walls_fixed = bool(np.all(outw[~f] == rw[~f]))
    r4, t4, out4 = _packed_walled(0.5, LOOPS)
    depth4 = _between_walls(out4, t4)
    ok, shown = _metrics_finite(out4, r4, t4, (True, False))
    return [
        Check(
            "fully packed periodic box (4x density)",
            "uniform clipped density: nothing moves (to 1e-9 dx)",
            f"largest step {periodic_still:.3g} dx",
            periodic_still < 1e-9,
        ),
        Check(
            "compressed walled box (1.23x density)",
            "finite; walls unmoved; the fluid stays off the walls",
            f"deepest fluid particle {depth:.3g} dx past a wall surface, walls unmoved {walls_fixed}",
            bool(np.isfinite(outw).all()) and walls_fixed and depth < 0,
        ),
        Check(
            "fully packed walled box (4x density)",
            "the fluid stays between the walls",
            f"deepest fluid particle {depth4:.3g} dx past a wall surface after {LOOPS} loops at alpha {ALPHA}",
            depth4 < 0,
            limitation="the free-surface clip saturates rho at 1.02, so the pressure is uniform and "
            "acts as a repulsion from every neighbour; one row of walls per dx repels less than the 4x denser "
            "fluid, which then creeps into the wall (1.56x density: reaches the surface after 50 loops; 1.23x: "
            "stays 0.28 dx off it). A trained model is far from such packing; no clamp is applied",
        ),
        Check("fully packed walled box: metrics", "all six metrics finite", shown, ok),
    ]


CASES: dict[str, Callable[[], list[Check]]] = {
    "coincident": coincident_particles,
    "cluster": dense_cluster,
    "isolated": isolated_particle,
    "on_wall": particle_on_the_wall,
    "empty": empty_fluid_set,
    "packed": fully_packed_box,
}


def all_checks() -> list[Check]:
    return [c for case in CASES.values() for c in case()]
