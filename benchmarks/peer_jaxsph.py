"""Peer throughput benchmark: jax-sph 0.1.0 (PyPI) on the LagrangeBench-sized cases.

Measures wall-clock steps/s of jax-sph's own time step -- the jitted
``jax_sph.integrator.si_euler`` advance (kick, drift, neighbour-list update,
``WCSPH`` forward, boundary conditions) plus the host-side neighbour-list
overflow check / reallocation that ``jax_sph.simulate.simulate`` does every
step.  float32, solver "SPH", QSK kernel, no output written, initial state
taken straight from the case (no relaxation, no state0 file).  Prints one
JSON line on stdout; jax-sph's own prints go to stderr.

The jax-sph wheel/sdist does not ship the repository's ``cases/`` folder, so
the four case geometries (box, particles, initial velocity, boundary
conditions) are defined below as small ``SimulationSetup`` subclasses, with
the parameters of the cases' yaml files.  Everything numerical is jax-sph's.

Install (Python 3.11.7 is "> 3.11" for jax-sph's metadata, hence the flags)::

    python3 -m venv /work/.venv-jaxsph
    /work/.venv-jaxsph/bin/pip install "jax[cpu]==0.4.29" jaxlib==0.4.29 absl-py \
        h5py "jraph>=0.0.6.dev0" matscipy omegaconf pandas pyvista
    /work/.venv-jaxsph/bin/pip install --no-deps --ignore-requires-python jax-sph==0.1.0

Run::

    /work/.venv-jaxsph/bin/python benchmarks/peer_jaxsph.py --case tgv2d --steps 1000
"""

import argparse
import contextlib
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax_sph import partition
from jax_sph.case_setup import SimulationSetup
from jax_sph.defaults import set_defaults
from jax_sph.integrator import si_euler
from jax_sph.jax_md.partition import Sparse
from jax_sph.solver import WCSPH
from jax_sph.utils import Tag, pos_box_2d, pos_init_cartesian_2d, wall_tags


def _only_2d(self, *args):
    raise NotImplementedError("only the 2D variant of this case is defined here")


class TGV(SimulationSetup):
    """Taylor-Green vortex: fully periodic box of fluid, no walls."""

    def _box_size2D(self, n_walls):
        return np.ones(2)

    def _box_size3D(self, n_walls):
        return np.full(3, 2 * np.pi)

    def _init_velocity2D(self, r):
        x, y = 2 * jnp.pi * r
        return jnp.array([-jnp.cos(x) * jnp.sin(y), jnp.sin(x) * jnp.cos(y)])

    def _init_velocity3D(self, r):
        x, y, z = r
        c = jnp.cos(z)
        return jnp.array([jnp.sin(x) * jnp.cos(y) * c, -jnp.cos(x) * jnp.sin(y) * c, 0.0])

    def _init_walls_2d(self, dx, n_walls):  # no walls; only used for wall normals
        return np.zeros((0, 2))

    def _init_walls_3d(self, dx, n_walls):
        return np.zeros((0, 3))

    def _external_acceleration_fn(self, r):
        return jnp.zeros_like(r)

    def _boundary_conditions_fn(self, state):
        return state


class WalledBox2D(SimulationSetup):
    """Fluid block `fluid` in the corner of a box `inner` with n_walls wall layers."""

    inner, fluid, pad, u_lid, gravity = (1.0, 1.0), (1.0, 1.0), 0.0, 0.0, 0.0

    def __init__(self, cfg):
        super().__init__(cfg)
        self.offset_vec = np.full(2, cfg.solver.n_walls * cfg.case.dx)

    def _box_size2D(self, n_walls):
        return np.array(self.inner) + 2 * n_walls * self.case.dx + self.pad

    def _init_walls_2d(self, dx, n_walls):
        return pos_box_2d(np.array(self.inner), dx, n_walls)

    def _init_pos2D(self, box_size, dx, n_walls):
        r_w = self._init_walls_2d(dx, n_walls)
        r_f = n_walls * dx + pos_init_cartesian_2d(np.array(self.fluid), dx)
        r = jnp.concatenate([r_w, r_f])
        tag = jnp.concatenate([jnp.full(len(r_w), Tag.SOLID_WALL, dtype=int), jnp.full(len(r_f), Tag.FLUID, dtype=int)])
        if self.u_lid:  # the top wall layers move
            lid = r[:, 1] > self.inner[1] + n_walls * dx
            tag = jnp.where(lid, Tag.MOVING_WALL, tag)
        return r, tag

    def _init_velocity2D(self, r):
        return jnp.zeros_like(r)

    def _external_acceleration_fn(self, r):
        return jnp.zeros_like(r).at[:, 1].set(-self.gravity)

    def _boundary_conditions_fn(self, state):
        tag = state["tag"][:, None]
        wall = jnp.isin(tag, wall_tags)
        u_wall = jnp.where(tag == Tag.MOVING_WALL, jnp.array([self.u_lid, 0.0]), 0.0)
        for k in ("u", "v"):
            state[k] = jnp.where(wall, u_wall, state[k])
        for k in ("dudt", "dvdt"):
            state[k] = jnp.where(wall, 0.0, state[k])
        return state

    _box_size3D = _init_walls_3d = _init_velocity3D = _only_2d


class LDC(WalledBox2D):
    u_lid = 1.0


class DAM(WalledBox2D):
    # Colagrossi dam break; `pad` leaves a gap so the periodic box doesn't couple walls
    inner, fluid, pad, gravity = (5.366, 2.0), (2.0, 1.0), 0.1, 1.0

    def _boundary_conditions_fn(self, state):
        state = super()._boundary_conditions_fn(state)
        state["p"] = jnp.where(state["tag"] == Tag.SOLID_WALL, 0.0, state["p"])
        return state


# (case class, config overrides {section: {key: value}})
CASES = {
    "tgv2d": (TGV, {"case": {"dim": 2, "dx": 0.02, "viscosity": 0.01}, "solver": {"dt": 4e-4}}),
    "ldc2d": (
        LDC,
        {
            "case": {"dim": 2, "dx": 0.02, "viscosity": 0.01},
            "solver": {"dt": 4e-4, "is_bc_trick": True},
            "eos": {"p_bg_factor": 0.01},
        },
    ),
    "dam2d": (
        DAM,
        {
            "case": {"dim": 2, "dx": 0.02, "viscosity": 5e-5, "g_ext_magnitude": 1.0, "u_ref": 2**0.5},
            "solver": {"dt": 3e-4, "is_bc_trick": True, "density_evolution": True, "artificial_alpha": 0.1},
        },
    ),
    "tgv3d": (TGV, {"case": {"dim": 3, "dx": 0.314159265, "viscosity": 0.02}, "solver": {"dt": 5e-3}}),
}


def build(name, backend):
    """Set up case, solver, neighbour list and integrator as jax_sph.simulate does."""
    Case, overrides = CASES[name]
    cfg = set_defaults()
    cfg.config = f"{name}.yaml"  # jax-sph only derives the case name from it
    cfg.dtype = "float32"  # = JAX default (jax_enable_x64 stays off)
    cfg.solver.name = "SPH"
    cfg.nl.backend = backend
    cfg.io.write_type = []
    for section, values in overrides.items():
        for key, value in values.items():
            cfg[section][key] = value

    cfg, box, state, g_ext_fn, bc_fn, nw_fn, eos, _, disp_fn, shift_fn = Case(cfg).initialize()
    solver = WCSPH(
        disp_fn,
        eos,
        g_ext_fn,
        cfg.case.dx,
        cfg.case.dim,
        cfg.solver.dt,
        cfg.case.c_ref,
        cfg.solver.eta_limiter,
        cfg.solver.name,
        cfg.kernel.name,
        cfg.solver.is_bc_trick,
        cfg.solver.density_evolution,
        cfg.solver.artificial_alpha,
        cfg.solver.free_slip,
        cfg.solver.density_renormalize,
        cfg.solver.heat_conduction,
    )
    neighbor_fn = partition.neighbor_list(
        disp_fn,
        box,
        r_cutoff=solver._kernel_fn.cutoff,
        backend=backend,
        capacity_multiplier=1.25,
        mask_self=False,
        format=Sparse,
        num_particles_max=state["r"].shape[0],
        num_partitions=cfg.nl.num_partitions,
        pbc=np.array(cfg.case.pbc),
    )
    advance = jax.jit(si_euler(cfg.solver.tvf, solver.forward_wrapper(), shift_fn, bc_fn, nw_fn))
    return cfg, state, neighbor_fn, advance


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=CASES, required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--backend", choices=["jaxmd_vmap", "matscipy"], default="jaxmd_vmap")
    ap.add_argument("--warmup", type=int, default=5)
    args = ap.parse_args()

    with contextlib.redirect_stdout(sys.stderr):
        cfg, state, neighbor_fn, advance = build(args.case, args.backend)
    assert state["r"].dtype == jnp.float32, state["r"].dtype
    dt = cfg.solver.dt
    n = int((state["tag"] != Tag.PAD_VALUE).sum())
    nbrs = neighbor_fn.allocate(state["r"], num_particles=n)
    reallocs = 0

    def step(state, nbrs):  # one iteration of jax_sph.simulate's loop, minus I/O
        nonlocal reallocs
        state_, nbrs_ = advance(dt, state, nbrs)
        if nbrs_.did_buffer_overflow:  # grow the edge list and redo the step
            reallocs += 1
            nbrs = neighbor_fn.allocate(state["r"], num_particles=n)
            state_, nbrs_ = advance(dt, state, nbrs)
        return state_, nbrs_

    for _ in range(args.warmup):  # the first call compiles
        state, nbrs = step(state, nbrs)
    jax.block_until_ready((state, nbrs.idx))

    reallocs = 0
    t0 = time.perf_counter()
    for _ in range(args.steps):
        state, nbrs = step(state, nbrs)
    jax.block_until_ready((state, nbrs.idx))
    seconds = time.perf_counter() - t0

    if reallocs:
        print(f"neighbour list reallocated {reallocs}x in the timed steps", file=sys.stderr)
    if not bool(jnp.isfinite(state["u"]).all()):
        print("warning: non-finite velocities", file=sys.stderr)
    print(
        json.dumps(
            {
                "case": args.case,
                "particles": n,
                "steps": args.steps,
                "seconds": round(seconds, 4),
                "steps_per_s": round(args.steps / seconds, 3),
                "backend": args.backend,
                "dtype": "float32",
                "jax_sph": "0.1.0",
            }
        )
    )


if __name__ == "__main__":
    main()
