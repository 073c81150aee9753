"""The Neural SPH relaxation (paper Eq. 5-6, as the authors' code does it).

After the learned simulator predicts r~_{t+1}, `loops` iterations of

    r <- r + alpha * a,   a = -grad(p)/rho + beta * nu-term,

move the fluid particles towards a uniform density. Everything is in units of dx (h = 1, mass 1,
rho_ref = 1, quintic kernel, cutoff 3), the linear EoS p = p_ref (rho - 1) with p_ref = 100, and
summation density with the free-surface treatment: rho < rho_threshold -> 1 (no suction at a free
surface or an under-supported wall row), rho > 2 - rho_threshold -> clipped. Velocities are the
displacements from the previous frame r_t (dx per frame), which stays fixed over the loops.
Walls (Adami 2012, from fluid neighbours, no body-force term) only where the scene has walls; the
viscous term only when beta > 0. Only fluid particles move.

Deviations from the authors' `relax_wrapper`, on purpose:

- the minimum image only along periodic axes (the reference wraps every axis of every scene, so a
  DAM splash leaving the top would re-enter at the bottom);
- walls and the lid are set to the ground truth *before* relaxing (the reference relaxes against
  the model's untrained wall predictions and resets them afterwards); `walls_first=False`
  reproduces the reference order;
- a neighbour-list overflow is detected (`did_buffer_overflow`), and the caller re-allocates and
  redoes the step (the reference drops pairs silently);
- the lid's prescribed velocity enters the no-slip wall condition (the reference derives wall
  velocities from positions, so its lid is at rest).

An option, off by default (the authors' behaviour): `complete_walls` rebuilds the tank's outer wall
layers the dataset left out (bench.geometry.wall_layers) as static particles of the relaxation, so
the first fluid row has full kernel support and a fluid particle pushed into the wall meets the
solver's three layers, not one.

The neighbour list is its own (cutoff 3 dx, ~2^d more pairs than the model's graph) and is kept
between loops and steps with a skin (`skin`, in dx): it is rebuilt only when a particle moved more
than half the skin (benchmarks/relax_timing.py measures the trade-off).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bench.geometry.box import DxGeometry
from bench.geometry.dx_lists import DEFAULT_SKIN, relaxation_list_fns
from bench.particle_types import FLUID
from bench.sph.density import summation_density
from bench.sph.eos import LinearEoS
from bench.sph.forces import pair_coefficient, pressure_viscous_acceleration
from bench.sph.kernel import QuinticKernel
from bench.sph.pairs import pair_geometry
from bench.sph.space import box_space
from bench.sph.walls import wall_state

P_REF = 100.0  # c0 = 10 u_ref with u_ref = 1 dx/frame, p_ref = c0^2 (the reference's constants)
RHO_THRESHOLD = 0.98


class RelaxationConfigError(ValueError):
    """A relaxation setting that makes no sense (negative alpha, loops = 0 with alpha set, ...)."""


@dataclass(frozen=True)
class RelaxParams:
    """(loops, alpha, beta) of one relaxed rollout. loops = 0 (and alpha = beta = 0) is no relaxation.

    momentum: the fraction of the relaxation's displacement that becomes velocity. True (1) is the
    authors' code: the next step's velocities are differences of the stored, relaxed, positions.
    False (0) moves the whole input window by the displacement instead, so the relaxation corrects
    positions and leaves the window's velocities as the model made them
    (`Relaxation.carry_displacement`). A number f between moves the window by (1 - f) of it: the
    velocities take f of the displacement.

    complete_walls: relax against the tank's walls rebuilt to the solver's layers (module docstring);
    False relaxes against the dataset's one stored layer, as the authors' code does."""

    loops: int = 0
    alpha: float = 0.0
    beta: float = 0.0
    momentum: bool | float = True
    complete_walls: bool = False

    def __post_init__(self):
        if not isinstance(self.loops, (int, np.integer)) or isinstance(self.loops, bool) or self.loops < 0:
            raise RelaxationConfigError(
                f"relaxation loops must be an integer >= 0, got {self.loops!r}: give loops=0 (no relaxation) or "
                "loops >= 1"
            )
        for name in ("alpha", "beta"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise RelaxationConfigError(
                    f"relaxation {name} must be a finite number >= 0, got {v!r}: give {name} >= 0 (0 turns it off)"
                )
        if self.loops == 0 and (self.alpha or self.beta):
            raise RelaxationConfigError(
                f"alpha={self.alpha}, beta={self.beta} given with loops=0: set loops >= 1 to relax, or drop alpha/beta"
            )
        if self.loops > 0 and self.alpha == 0:
            raise RelaxationConfigError(f"loops={self.loops} with alpha=0 moves nothing: give alpha > 0 or loops=0")
        m = self.momentum
        if not (isinstance(m, (bool, np.bool_)) or (isinstance(m, numbers.Real) and math.isfinite(m) and 0 <= m <= 1)):
            raise RelaxationConfigError(
                f"relaxation momentum must be true, false or a fraction in [0, 1] (the part of the displacement "
                f"that becomes velocity), got {m!r}"
            )
        if self.carried < 1 and not self.enabled:
            raise RelaxationConfigError(
                f"momentum={m!r} given with loops=0: there is no relaxation to keep out of the velocities"
            )
        if not isinstance(self.complete_walls, (bool, np.bool_)):
            raise RelaxationConfigError(f"relaxation complete_walls must be true or false, got {self.complete_walls!r}")
        if self.complete_walls and not self.enabled:
            raise RelaxationConfigError(
                "complete_walls=True given with loops=0: there is no relaxation to give walls to"
            )

    @property
    def enabled(self) -> bool:
        return self.loops > 0

    @property
    def viscous(self) -> bool:
        return self.beta > 0

    @property
    def carried(self) -> float:
        """The fraction of the displacement that becomes velocity (1: the authors' code)."""
        return float(self.momentum)

    def label(self) -> str:
        if not self.enabled:
            return "none"
        s = f"l{self.loops}_a{self.alpha:g}"
        s += f"_b{self.beta:g}" if self.beta else ""
        c = self.carried
        momentum = "" if c == 1 else "_nm" if c == 0 else f"_m{c:g}"
        return s + momentum + ("_cw" if self.complete_walls else "")

    def as_dict(self) -> dict[str, Any]:
        """loops, alpha, beta, and momentum / complete_walls only where they differ from the
        authors' behaviour: the run keys and records of the default do not name them."""
        d: dict[str, Any] = {"loops": self.loops, "alpha": self.alpha, "beta": self.beta}
        if self.carried < 1:
            d["momentum"] = False if self.carried == 0 else self.carried
        if self.complete_walls:
            d["complete_walls"] = True
        return d


class Relaxation:
    """The relaxation for one dataset and one particle set (types fixed over a rollout)."""

    def __init__(
        self,
        geometry: DxGeometry,
        particle_type: np.ndarray,
        *,
        has_walls: bool,
        wall_velocity: np.ndarray | None = None,
        rho_threshold: float = RHO_THRESHOLD,
        p_ref: float = P_REF,
        skin: float = DEFAULT_SKIN,
        capacity_multiplier: float = 1.25,
        ghost_walls: np.ndarray | None = None,
        ghost_types: np.ndarray | None = None,
        ghost_velocity: np.ndarray | None = None,
    ):
        """ghost_walls (G, dim), physical: static wall particles the relaxation adds to the particle
        set it is given (the rebuilt wall layers), with their types and prescribed velocities
        (default zero); they take part in the density and the wall condition and are never
        returned."""
        self.geometry = g = geometry
        own = np.asarray(particle_type)
        self.n_own = len(own)
        if self.n_own == 0:
            raise ValueError("no particles to relax: the particle set is empty; pass at least one particle")
        ghosts = np.zeros((0, g.dim)) if ghost_walls is None else np.asarray(ghost_walls, dtype=np.float64)
        if ghosts.size and ghost_types is None:
            raise ValueError("ghost_walls given without ghost_types: pass the type of each ghost wall particle")
        if ghosts.size and np.any(np.asarray(ghost_types) == FLUID):
            raise ValueError("ghost_types holds a fluid type: ghost particles are wall particles")
        self.n_ghosts = len(ghosts)
        self.ghosts_hat = jnp.asarray((ghosts - np.asarray(g.lower)) / g.dx)
        self.tags = np.concatenate([own, np.asarray(ghost_types if self.n_ghosts else [], own.dtype)])
        self.n = len(self.tags)
        self.fluid = jnp.asarray(self.tags == FLUID)
        self.fluid_own = self.fluid[: self.n_own]
        self.has_walls = bool(has_walls) and bool((self.tags != FLUID).any())
        self.rho_threshold = float(rho_threshold)
        self.kernel = QuinticKernel(g.dim, 1.0)
        self.eos = LinearEoS(math.sqrt(p_ref), 1.0, 0.0)
        self.displacement, self.shift = box_space(g.box, g.periodic)
        # prescribed wall velocity (physical) -> dx per frame
        u = np.zeros((self.n_own, g.dim)) if wall_velocity is None else np.asarray(wall_velocity, dtype=float)
        u_ghost = np.zeros((self.n_ghosts, g.dim)) if ghost_velocity is None else np.asarray(ghost_velocity, float)
        u = np.concatenate([u, u_ghost.reshape(self.n_ghosts, g.dim)])
        self.wall_velocity = jnp.asarray(u * g.frame_time / g.dx)
        self.skin = float(skin)
        self.neighbor_fn = relaxation_list_fns(g, skin, capacity_multiplier)
        self.half = self.neighbor_fn.half  # the pair sums follow the list (bench/sph/pairs.py)
        self.w_self = float(self.kernel.w(0.0))
        self._first_list = None  # the last list `first_list` allocated (its buffer sizes are reused)

    # ---- neighbours (not jittable: allocation) ------------------------------------------------
    def with_ghosts(self, r_hat: jax.Array) -> jax.Array:
        """The particle set r_hat (N, dim), in dx units, with the ghost walls appended."""
        if not self.n_ghosts:
            return r_hat
        return jnp.concatenate([r_hat, self.ghosts_hat.astype(r_hat.dtype)])

    def allocate(self, r: jax.Array, extra_capacity: int = 0):
        r_hat = self.with_ghosts(self.geometry.to_dx(jnp.asarray(r)))
        return self.neighbor_fn.allocate(r_hat, extra_capacity=extra_capacity)

    def first_list(self, r: jax.Array):
        """The list a rollout starts from: the previous start's buffers rebuilt on r while they
        hold it, else a new allocation. Every new buffer size recompiles the jitted relaxation (and
        jax-md's eager allocation compiles its own operations), so rollouts of one dataset keep one
        shape; padding changes no sum over real pairs."""
        r_hat = self.with_ghosts(self.geometry.to_dx(jnp.asarray(r)))
        if self._first_list is not None:
            nbrs = self._first_list.update(r_hat)
            if not bool(nbrs.did_buffer_overflow):
                return nbrs
        self._first_list = self.neighbor_fn.allocate(r_hat)
        return self._first_list

    def forget_lists(self) -> None:
        """The next rollout allocates its list from its own first frame (see CellListFns)."""
        self._first_list = None

    def keep_list(self, nbrs) -> None:
        """A list grown during a rollout: later rollouts start from its buffer sizes (so a tuning
        grid compiles each grown size once, not once per rollout that overflows)."""
        if self._first_list is None or nbrs.idx.shape[1] > self._first_list.idx.shape[1]:
            self._first_list = nbrs

    # ---- physics (pure, jittable) -------------------------------------------------------------
    def density(self, r_hat: jax.Array, idx: jax.Array) -> jax.Array:
        """Thresholded summation density (the relaxation's rho, before the wall condition) of
        r_hat, the particle set with its ghost walls appended (`with_ghosts`)."""
        pairs = pair_geometry(r_hat, idx, self.displacement, coincide=1e-12, half=self.half)
        w = jnp.where(pairs.valid, self.kernel.w(pairs.d), 0.0)
        return self._threshold(summation_density(w, pairs, 1.0, self.n, self.w_self))

    def _threshold(self, rho: jax.Array) -> jax.Array:
        if not self.rho_threshold:
            return rho
        rho = jnp.where(rho < self.rho_threshold, 1.0, rho)
        return jnp.minimum(rho, 2.0 - self.rho_threshold)

    def acceleration(self, r_hat, r_prev_hat, idx, beta, viscous: bool) -> jax.Array:
        """a_i = -grad(p)/rho (+ beta nu-term), zero for non-fluid particles (dx units)."""
        n = self.n
        pairs = pair_geometry(r_hat, idx, self.displacement, coincide=1e-12, half=self.half)
        w = jnp.where(pairs.valid, self.kernel.w(pairs.d), 0.0)
        dw = jnp.where(pairs.valid, self.kernel.grad_w(pairs.d), 0.0)
        rho = self._threshold(summation_density(w, pairs, 1.0, n, self.w_self))
        p = self.eos.pressure(rho)
        u = self.displacement(r_hat, r_prev_hat)
        if self.has_walls:
            u, p = wall_state(u, p, rho, w, pairs, self.fluid, self.wall_velocity, None, n)
            rho = jnp.where(self.fluid, rho, self.eos.density(p))
        coef = pair_coefficient(rho, dw, pairs, 1.0, n)
        # eta = 1 on beta-scaled velocities: beta may be traced, the term is linear in u
        a = pressure_viscous_acceleration(rho, p, beta * u, coef, pairs, 1.0 if viscous else 0.0, n)
        return jnp.where(self.fluid[:, None], a, 0.0)

    def relax(self, r: jax.Array, r_prev: jax.Array, nbrs, alpha, beta, loops, viscous: bool = False):
        """`loops` relaxation iterations of physical positions r (N, dim) with fixed r_prev.

        alpha, beta and loops may be traced (one compilation serves a whole tuning grid); `viscous`
        is static. Returns (relaxed r, neighbour list); check `did_buffer_overflow` and redo the
        step with a re-allocated list when it is set.
        """
        g = self.geometry
        r_hat, r_prev_hat = self.with_ghosts(g.to_dx(r)), self.with_ghosts(g.to_dx(r_prev))
        fluid = self.fluid[:, None]

        def body(_, carry):
            r_hat, nbrs = carry
            nbrs = nbrs.update(r_hat)
            a = self.acceleration(r_hat, r_prev_hat, nbrs.idx, beta, viscous)
            # the box constants are float64 under jax_enable_x64: keep float32 inputs float32
            return jnp.where(fluid, self.shift(r_hat, alpha * a), r_hat).astype(r_hat.dtype), nbrs

        r_hat, nbrs = jax.lax.fori_loop(0, loops, body, (r_hat, nbrs))
        # walls keep their input positions bit for bit (no round trip through dx units)
        r_hat = r_hat[: self.n_own]
        return jnp.where(self.fluid_own[:, None], g.from_dx(r_hat).astype(r.dtype), r), nbrs

    def carry_displacement(
        self, window: jax.Array, before: jax.Array, after: jax.Array, moved: jax.Array | float = 1.0
    ) -> jax.Array:
        """The input window (N, T, dim) with every frame of each fluid particle moved by `moved` x its
        relaxation displacement `after - before` (minimum image on periodic axes). With moved = 1 the
        window's finite-difference velocities stay what they were, so appending `after` gives the
        velocity the model predicted (relaxation without momentum); with moved = 1 - f the velocity
        takes the fraction f of the displacement. Walls are returned bit for bit."""
        g = self.geometry
        d = moved * self.displacement(g.to_dx(after), g.to_dx(before))
        shifted = g.from_dx(self.shift(g.to_dx(window), d[:, None, :]))
        return jnp.where(self.fluid_own[:, None, None], shifted.astype(window.dtype), window)


def relaxation_for(
    metadata: dict[str, Any], scene, particle_type: np.ndarray, walls: np.ndarray | None = None, **kwargs
) -> Relaxation:
    """The relaxation of a dataset: walls only where the scene has walls; the lid's velocity from the
    scene. `walls` (N, dim), the particle set's positions (only its wall particles are read): the
    tank's outer wall layers are rebuilt from them (`RelaxParams.complete_walls`)."""
    from bench.scene_setup import prescribed_wall_velocity
    from bench.scenes import N_WALL_LAYERS

    geometry = DxGeometry.from_metadata(metadata)
    tags = np.asarray(particle_type)
    wall_u = prescribed_wall_velocity(scene, tags) if scene.has_walls else None
    if walls is not None and scene.has_walls:
        from bench.geometry.box import Geometry
        from bench.geometry.wall_layers import complete_wall_layers

        phys = Geometry.from_metadata(metadata)
        wall_idx = np.flatnonzero(tags != FLUID)
        ghosts, source = complete_wall_layers(
            np.asarray(walls, np.float64)[wall_idx], phys.lower, phys.upper, phys.periodic, phys.dx, N_WALL_LAYERS
        )
        kwargs.update(
            ghost_walls=ghosts,
            ghost_types=tags[wall_idx][source],
            ghost_velocity=None if wall_u is None else wall_u[wall_idx][source],
        )
    return Relaxation(geometry, tags, has_walls=scene.has_walls, wall_velocity=wall_u, **kwargs)
