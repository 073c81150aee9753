"""Weakly compressible SPH solver (jax-sph's "SPH" scheme), semi-implicit Euler, jax-md neighbours.

One `advance` call runs a block of steps (one stored frame) inside a single jitted loop. The
neighbour list is updated every step; if it overflowed anywhere in the block, the block's result
is discarded, the list is re-allocated with more room, and the block is redone, so no pair is
ever dropped. After each block the state is checked: non-finite values or a particle outside the
domain along a walled axis stop the run with an error that names the particle.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition

from bench.particle_types import FLUID
from bench.sph.cell_list import CellListFns
from bench.sph.density import continuity_density_rate, density_diffusion_rate, summation_density
from bench.sph.eos import LinearEoS
from bench.sph.forces import (
    artificial_viscosity_acceleration,
    background_pressure_acceleration,
    pair_coefficient,
    pair_pressure,
    pressure_viscous_acceleration,
    tensile_pressure,
    transport_stress,
)
from bench.sph.free_surface import surface_and_near
from bench.sph.kernel import QuinticKernel
from bench.sph.pairs import pair_geometry
from bench.sph.shifting import shifting_displacement
from bench.sph.space import box_space
from bench.sph.walls import wall_state

log = logging.getLogger(__name__)

SOLVER_REALLOCATIONS = 8


class SimulationError(RuntimeError):
    """The simulation produced an invalid state (NaN, a particle outside the domain)."""


@dataclass(frozen=True)
class SPHConfig:
    dim: int
    dx: float
    dt: float
    box: tuple[float, ...]
    periodic: tuple[bool, ...]
    c0: float
    viscosity: float
    p_bg: float = 0.0
    rho0: float = 1.0
    density_evolution: bool = False
    artificial_alpha: float = 0.0
    tensile_correction: float = 0.0  # Monaghan's epsilon (bench.sph.forces.tensile_pressure); 0: off, as jax-sph
    density_diffusion: float = 0.0  # delta-SPH's delta (bench.sph.density.density_diffusion_rate); 0: off, as jax-sph
    particle_shifting: float = 0.0  # the shifting coefficient A (bench.sph.shifting); 0: off, as jax-sph
    # with density_evolution: the summation density where the support is full (beyond the kernel's
    # reach of a free surface, bench.sph.free_surface), the continuity density at and near the surface
    bulk_summation: bool = False
    tvf: float = 0.0  # 1.0 during the relaxation of the initial lattice, 0 in production
    force: Callable | None = None  # f(r) for positions (N, dim), jax.numpy
    neighbor_skin: float = 0.0  # Verlet skin in units of dx; 0 rebuilds every step as jax-sph
    capacity_multiplier: float = 1.25
    neighbor_backend: str = "auto"  # bench/sph/cell_list.py ("cells"); "jaxmd": jax-md's neighbour list, the same pairs
    half_pairs: bool = (
        True  # each pair once, its terms scattered to both particles (bench/sph/pairs.py); False: every directed pair
    )

    @property
    def mass(self) -> float:
        return self.rho0 * self.dx**self.dim


class SPHState(NamedTuple):
    r: jax.Array
    u: jax.Array
    dudt: jax.Array
    dvdt: jax.Array
    rho: jax.Array
    p: jax.Array


class SPHSolver:
    """Solver for one particle set (positions, tags) under one configuration."""

    def __init__(self, config: SPHConfig, tags: np.ndarray, u_prescribed: np.ndarray | None = None):
        self.config = c = config
        for name in ("density_diffusion", "bulk_summation"):
            if getattr(c, name) and not c.density_evolution:
                raise ValueError(
                    f"SPHConfig.{name} acts on the continuity density, and density_evolution is False; "
                    f"set density_evolution=True or leave {name} out"
                )
        self.n = len(tags)
        self.tags = np.asarray(tags)
        self.fluid_np = self.tags == FLUID
        self.has_walls = bool((~self.fluid_np).any())
        dtype = jnp.zeros(()).dtype  # float64 when jax_enable_x64
        self.fluid = jnp.asarray(self.fluid_np)
        self.u_prescribed = jnp.asarray(
            np.zeros((self.n, c.dim)) if u_prescribed is None else u_prescribed, dtype=dtype
        )
        self.kernel = QuinticKernel(c.dim, c.dx)
        self.eos = LinearEoS(c.c0, c.rho0, c.p_bg)
        self.displacement, self.shift = box_space(c.box, c.periodic)
        skin = c.neighbor_skin * c.dx
        backend = c.neighbor_backend
        if backend == "auto":
            backend = "cells"  # faster than jax-md's on a CPU (benchmarks/sph_throughput.py --backends compares them)
        if backend == "cells":
            self.neighbor_fn = CellListFns(
                self.displacement, c.box, c.periodic, self.kernel.cutoff, skin, c.capacity_multiplier, half=c.half_pairs
            )
        elif backend == "jaxmd":
            self.neighbor_fn = partition.neighbor_list(
                self.displacement,
                jnp.asarray(c.box, dtype=dtype),
                self.kernel.cutoff,
                dr_threshold=skin,
                capacity_multiplier=c.capacity_multiplier,
                mask_self=False,
                format=partition.OrderedSparse if c.half_pairs else partition.Sparse,
            )
        else:
            raise ValueError(f"neighbor_backend must be 'jaxmd', 'cells' or 'auto', got {backend!r}")
        self.neighbor_backend = backend
        self.w_self = float(self.kernel.w(0.0))  # the self term of the summation density on a half list
        self.w_dx = float(self.kernel.w(c.dx))  # the tensile correction's reference: W at the lattice spacing
        self._advance = jax.jit(self._advance_impl, static_argnums=2)
        self._forward_jit = jax.jit(self.forward)
        self._update = jax.jit(lambda nbrs, r: nbrs.update(r))
        self._template = None  # the last allocated list: its static fields key the jit caches
        self.reallocations = 0

    # ---- physics -------------------------------------------------------------------------
    def forward(self, r, u, v, rho_prev, idx, dt):
        """Accelerations, thermodynamic state and shifting displacement at positions r:
        (dudt, dvdt, rho, p, dr); dr is zero unless `particle_shifting` is on."""
        c, n, kernel = self.config, self.n, self.kernel
        pairs = pair_geometry(r, idx, self.displacement, coincide=1e-9 * c.dx, half=c.half_pairs)
        w = jnp.where(pairs.valid, kernel.w(pairs.d), 0.0)
        dw = jnp.where(pairs.valid, kernel.grad_w(pairs.d), 0.0)
        g = c.force(r) if c.force is not None else None
        dr = jnp.zeros_like(r)
        if c.particle_shifting or c.bulk_summation:  # both need the free-surface test: once per step
            surface, near = surface_and_near(rho_prev, dw, pairs, self.fluid, c.mass, c.dim, n)
        if c.particle_shifting:
            dr = shifting_displacement(
                rho_prev,
                u,
                w,
                dw,
                pairs,
                self.fluid,
                surface | near,
                c.mass,
                kernel.h,
                dt,
                c.particle_shifting,
                self.w_dx,
                n,
            )
        if c.density_evolution:
            rate = continuity_density_rate(rho_prev, u, dw, pairs, c.mass, n)
            if c.density_diffusion:
                rate = rate + density_diffusion_rate(
                    rho_prev, g, dw, pairs, self.fluid, c.mass, c.density_diffusion, kernel.h, c.c0, c.rho0, n
                )
            rho = rho_prev + dt * rate
            if c.particle_shifting:
                # the shift moves particles after this step's advection; the continuity equation is
                # linear in the displacement, so the density follows the compression it makes
                rho = rho + continuity_density_rate(rho_prev, dr, dw, pairs, c.mass, n)
            if c.bulk_summation:
                full = self.fluid & ~surface & ~near
                rho = jnp.where(full, summation_density(w, pairs, c.mass, n, self.w_self), rho)
        else:
            rho = summation_density(w, pairs, c.mass, n, self.w_self)
        p = self.eos.pressure(rho)
        u_ghost = u
        if self.has_walls:
            u_ghost, p = wall_state(u, p, rho, w, pairs, self.fluid, self.u_prescribed, g, n)
            rho = jnp.where(self.fluid, rho, self.eos.density(p))
        coef = pair_coefficient(rho, dw, pairs, c.mass, n)
        stress = None
        if c.tvf:
            stress = jnp.where(self.fluid[:, None, None], transport_stress(rho, u, v), 0.0)
        p_extra = None
        if c.tensile_correction:
            p_extra = tensile_pressure(pair_pressure(rho, p, pairs, n), w, self.w_dx, c.tensile_correction)
        dudt = pressure_viscous_acceleration(rho, p, u_ghost, coef, pairs, c.viscosity, n, stress, p_extra)
        if c.artificial_alpha:
            dudt = dudt + artificial_viscosity_acceleration(
                rho, u, dw, pairs, self.fluid, c.mass, c.artificial_alpha, kernel.h, n
            )
        if g is not None:
            dudt = dudt + g
        dudt = jnp.where(self.fluid[:, None], dudt, 0.0)
        if c.tvf:
            dvdt = background_pressure_acceleration(coef, pairs, self.eos.transport_background_pressure, n)
            dvdt = jnp.where(self.fluid[:, None], dvdt, 0.0)
        else:
            dvdt = jnp.zeros_like(dudt)
        return dudt, dvdt, rho, p, dr

    def _step(self, carry, _=None):
        state, nbrs, overflow = carry
        c = self.config
        u = state.u + c.dt * state.dudt  # walls: dudt = 0 keeps the prescribed velocity
        v = u + c.tvf * 0.5 * c.dt * state.dvdt if c.tvf else u
        r = jnp.where(self.fluid[:, None], self.shift(state.r, c.dt * v), state.r)
        nbrs = nbrs.update(r)
        dudt, dvdt, rho, p, dr = self.forward(r, u, v, state.rho, nbrs.idx, c.dt)
        if c.particle_shifting:
            r = jnp.where(self.fluid[:, None], self.shift(r, dr), r)  # the forces above stay those at r
        return (SPHState(r, u, dudt, dvdt, rho, p), nbrs, overflow | (nbrs.did_buffer_overflow != 0)), None

    def _advance_impl(self, state, nbrs, n_steps):
        carry = (state, nbrs, jnp.zeros((), dtype=bool))
        carry = jax.lax.fori_loop(0, n_steps, lambda _, cr: self._step(cr)[0], carry)
        return carry

    # ---- driver --------------------------------------------------------------------------
    def allocate(self, r, extra_capacity: int = 0):
        nbrs = self.neighbor_fn.allocate(jnp.asarray(r), extra_capacity=extra_capacity)
        self._template = nbrs
        return nbrs

    def neighbors(self, r):
        """A neighbour list for positions r, reusing the last allocation when it has room.

        Every allocation makes new cell-list functions, which are static fields of the list and
        would force `advance` to recompile; re-filling the previous list keeps the compiled code.
        """
        r = jnp.asarray(r, dtype=self.u_prescribed.dtype)
        if self._template is not None:
            nbrs = self._update(self._template, r)
            if not bool(nbrs.did_buffer_overflow):
                return nbrs
        return self.allocate(r)

    def initial_state(self, r, u0=None, nbrs=None) -> tuple[SPHState, object]:
        dtype = self.u_prescribed.dtype
        r = jnp.asarray(r, dtype=dtype)
        u = jnp.where(self.fluid[:, None], jnp.asarray(u0, dtype) if u0 is not None else 0.0, self.u_prescribed)
        nbrs = self.neighbors(r) if nbrs is None else nbrs
        rho0 = jnp.full(self.n, self.config.rho0, dtype=dtype)
        dudt, dvdt, rho, p, _ = self._forward_jit(r, u, u, rho0, nbrs.idx, 0.0)
        state = SPHState(r, u, dudt, dvdt, rho, p)
        self.check_state(state, "initial state")
        return state, nbrs

    def advance(self, state: SPHState, nbrs, n_steps: int, where: str = "") -> tuple[SPHState, object]:
        """Run n_steps; re-allocate and redo on neighbour overflow; check the result."""
        for attempt in range(SOLVER_REALLOCATIONS + 1):
            new_state, new_nbrs, overflow = self._advance(state, nbrs, n_steps)
            if not bool(overflow):
                self.check_state(new_state, where)
                return new_state, new_nbrs
            old = nbrs.idx.shape[1]
            # room for the densest configuration seen in this block, plus growth per retry
            extra = int(math.ceil(0.25 * (attempt + 1) * old / self.n))
            candidates = [state.r]
            if bool(jnp.all(jnp.isfinite(new_state.r))):
                candidates.append(new_state.r)
            nbrs = max((self.allocate(rc, extra) for rc in candidates), key=lambda nb: nb.idx.shape[1])
            self.reallocations += 1
            log.info("neighbour list overflow %s: capacity %d -> %d pairs, block redone", where, old, nbrs.idx.shape[1])
        raise SimulationError(f"{where}: neighbour list still overflows after {SOLVER_REALLOCATIONS} re-allocations")

    def check_state(self, state: SPHState, where: str) -> None:
        r = np.asarray(state.r)
        bad = ~np.isfinite(r).all(axis=1) | ~np.isfinite(np.asarray(state.u)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise SimulationError(f"{where}: particle {k} (tag {self.tags[k]}) has a non-finite position or velocity")
        box = np.asarray(self.config.box)
        walled = ~np.asarray(self.config.periodic)
        outside = ((r < 0) | (r >= box)) & walled
        if outside.any():
            k, axis = (int(v) for v in np.argwhere(outside)[0])
            raise SimulationError(
                f"{where}: particle {k} (tag {self.tags[k]}) left the domain on axis {'xyz'[axis]} at "
                f"{r[k, axis]:.6g} (domain [0, {box[axis]:.6g}))"
            )
