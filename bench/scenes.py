"""The seven LagrangeBench scenes: geometry, physics, what each one needs, and its presets.

Later stages ask a `Scene` what it needs (`periodic`, `has_walls`, `has_moving_lid`,
`has_external_force`, `free_surface`) instead of testing its name.

Presets keep the physics (Re, forcing, geometry) and the time between stored frames
(`frame_dt = dt * write_every`) of the `paper` preset; only the resolution, the number of
trajectories and their length shrink. The `paper` preset is exactly the LagrangeBench datasets
(their particle counts, boxes, dx and connectivity radii, as published).
The `verdict` preset is `cpu`'s resolution at the paper's horizons (TGV 2D 120, TGV 3D 55, the
others 400 or 395), with at least 4 test trajectories (chunks) per scene: the scale at which
paper_vs_ours judges the paper's claims (docs/verdict.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from bench.particle_types import FLUID, KINEMATIC_TYPES, MOVING_WALL, PAD, RIGID_BODY, SOLID_WALL  # noqa: F401 (re-exported)
from bench.sph.timestep import TimeStepLimits, time_step_limits

PRESETS = ("tiny", "cpu", "verdict", "paper")
DEFAULT_PRESET = "cpu"

VERTICAL_AXIS = 1  # y: gravity, the lid and the RPF force switch act along or across it
N_WALL_LAYERS = 3  # 3 dx >= the quintic kernel's support 3h, so wall-adjacent fluid has full support


@dataclass(frozen=True)
class Preset:
    """The scale of one scene's dataset.

    `cells` is the number of lattice cells along the scene's reference length, so dx divides
    the geometry exactly. `write_every` fixes dt through the scene's frame spacing.
    """

    cells: int
    write_every: int
    n_trajectories: int  # TGV/DAM: independent seeds; RPF/LDC: one long run cut into splits
    n_frames: int  # stored frames per trajectory, after the skipped warm-up frames
    skip_first_n_frames: int  # warm-up frames dropped before storing (RPF, LDC)
    relax_steps: int  # steps of the transport-velocity relaxation of the initial lattice
    n_rollout_steps: int  # the evaluation horizon at this scale (paper: 400/120/55/395)


@dataclass(frozen=True)
class Scene:
    name: str  # short name, as LagrangeBench infers it from a folder: "tgv2d"
    case: str  # metadata "case": TGV | RPF | LDC | DAM
    dim: int
    reference_length: float  # the length `Preset.cells` divides
    fluid_size: tuple[float, ...]  # extent of the initial fluid block
    tank_size: tuple[float, ...]  # interior of the walls (equals the periodic box without walls)
    walled_axes: tuple[bool, ...]  # axes bounded by wall particles; the others are periodic
    frame_dt: float  # physical time between stored frames
    viscosity: float  # dynamic viscosity eta (= nu, rho0 = 1)
    u_ref: float
    p_bg_factor: float
    relax_p_bg_factor: float
    density_evolution: bool = False  # continuity equation (DAM) instead of summation density
    artificial_alpha: float = 0.0
    g_ext_magnitude: float = 0.0
    force: str | None = None  # "rpf_step" | "gravity" | None
    lid_velocity: tuple[float, ...] | None = None  # velocity of the MOVING_WALL particles
    free_surface: bool = False
    presets: dict[str, Preset] = field(default_factory=dict, compare=False, repr=False)
    c_ref_factor: float = 10.0  # c0 = 10 u_ref, Mach ~ 0.1
    u_max_factor: float = 1.0  # the largest expected speed over u_ref, for the convective limit

    # ---- what the scene needs -------------------------------------------------------------
    @property
    def periodic(self) -> tuple[bool, ...]:
        return tuple(not w for w in self.walled_axes)

    @property
    def has_walls(self) -> bool:
        return any(self.walled_axes)

    @property
    def has_moving_lid(self) -> bool:
        return self.lid_velocity is not None

    @property
    def has_external_force(self) -> bool:
        return self.force is not None

    @property
    def c0(self) -> float:
        return self.c_ref_factor * self.u_ref

    @property
    def u_max(self) -> float:
        return self.u_max_factor * self.u_ref

    # ---- scale-dependent geometry -----------------------------------------------------------
    def preset(self, preset: str) -> Preset:
        if preset not in self.presets:
            raise ValueError(f"unknown preset {preset!r} for scene {self.name}; choose one of {PRESETS}")
        return self.presets[preset]

    def dx(self, preset: str) -> float:
        return self.reference_length / self.preset(preset).cells

    def dt(self, preset: str) -> float:
        # rounded so that paper dt values come out exactly as in LagrangeBench (4e-4, not 4.0000000000000003e-4)
        return float(f"{self.frame_dt / self.preset(preset).write_every:.12g}")

    def cells_along(self, size: tuple[float, ...], preset: str) -> tuple[int, ...]:
        dx = self.dx(preset)
        return tuple(int(round(s / dx)) for s in size)

    def box(self, preset: str) -> tuple[float, ...]:
        dx = self.dx(preset)
        # rounded to 15 digits so that 5.366 + 6 * 0.1 reads 5.966, not 5.965999999999999
        return tuple(
            float(f"{t + 2 * N_WALL_LAYERS * dx if walled else t:.15g}")
            for t, walled in zip(self.tank_size, self.walled_axes)
        )

    def bounds(self, preset: str) -> list[list[float]]:
        return [[0.0, float(b)] for b in self.box(preset)]

    def connectivity_radius(self, preset: str) -> float:
        return connectivity_radius(self.dx(preset))

    def time_step_limits(self, preset: str) -> TimeStepLimits:
        """The convective, viscous and body-force limits on the SPH step at this preset's dx."""
        return time_step_limits(self.dx(preset), self.c0, self.u_max, self.viscosity, self.g_ext_magnitude)

    def cfl_dt(self, preset: str) -> float:
        return self.time_step_limits(preset).dt

    def check_minimum_image(self, preset: str) -> None:
        """A periodic axis must span two kernel supports (6 dx), or the minimum image misses pairs."""
        dx = self.dx(preset)
        for axis, (periodic, size) in enumerate(zip(self.periodic, self.box(preset))):
            if periodic and size < 6 * dx * (1 - 1e-9):
                raise ValueError(
                    f"{self.name} [{preset}]: periodic axis {'xyz'[axis]} spans {size / dx:.3g} dx < 6 dx, "
                    "two kernel supports; use more cells"
                )

    # ---- particles ----------------------------------------------------------------------------
    def initial_lattice(self, preset: str) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centred simulation lattice with three wall layers: positions (N, dim) float64, tags (N,)."""
        fluid, walls, wall_tags, _ = self._lattice(preset)
        positions = np.concatenate([fluid, walls])
        tags = np.concatenate([np.full(len(fluid), FLUID), wall_tags]).astype(np.int32)
        return positions, tags

    def dataset_particle_mask(self, preset: str) -> np.ndarray:
        """Which particles of `initial_lattice` are stored: fluid plus the innermost wall layer.

        Index form of LagrangeBench's gen_dataset.py masks: rows outside the innermost layer are
        dropped on every walled axis; on the other walled axes only solid walls are dropped, so the
        lid keeps its full innermost row, corners included (LDC2D: 56 lid particles).
        """
        fluid, _, wall_tags, wall_cells = self._lattice(preset)
        n_tank = self.cells_along(self.tank_size, preset)
        lid_axis = VERTICAL_AXIS if self.has_moving_lid else None
        keep = np.ones(len(wall_tags), dtype=bool)
        for axis, walled in enumerate(self.walled_axes):
            if not walled:
                continue
            inner = (wall_cells[:, axis] >= N_WALL_LAYERS - 1) & (wall_cells[:, axis] <= n_tank[axis] + N_WALL_LAYERS)
            if axis == lid_axis or lid_axis is None:
                keep &= inner
            else:
                keep &= inner | (wall_tags == MOVING_WALL)
        return np.concatenate([np.ones(len(fluid), dtype=bool), keep])

    def num_particles(self, preset: str) -> dict[str, int]:
        """Particle counts: in the simulation and in the stored dataset."""
        _, tags = self.initial_lattice(preset)
        mask = self.dataset_particle_mask(preset)
        return {
            "fluid": int((tags == FLUID).sum()),
            "walls_sim": int((tags != FLUID).sum()),
            "walls_dataset": int((tags[mask] != FLUID).sum()),
            "dataset": int(mask.sum()),
        }

    def _lattice(self, preset: str):
        dx = self.dx(preset)
        offset = np.array([N_WALL_LAYERS if w else 0 for w in self.walled_axes])
        n_fluid = self.cells_along(self.fluid_size, preset)
        fluid_cells = _grid(n_fluid) + offset
        fluid = (fluid_cells + 0.5) * dx
        if not self.has_walls:
            return fluid, np.zeros((0, self.dim)), np.zeros(0, dtype=np.int32), np.zeros((0, self.dim), dtype=int)
        n_tank = self.cells_along(self.tank_size, preset)
        n_full = tuple(n + 2 * N_WALL_LAYERS if w else n for n, w in zip(n_tank, self.walled_axes))
        cells = _grid(n_full)
        interior = np.ones(len(cells), dtype=bool)
        for axis, walled in enumerate(self.walled_axes):
            if walled:
                c = cells[:, axis]
                interior &= (c >= N_WALL_LAYERS) & (c < n_tank[axis] + N_WALL_LAYERS)
        wall_cells = cells[~interior]
        wall_tags = np.full(len(wall_cells), SOLID_WALL, dtype=np.int32)
        if self.has_moving_lid:
            # the lid is every wall row above the cavity, side-wall tops included (jax-sph ldc.py)
            top = VERTICAL_AXIS
            wall_tags[wall_cells[:, top] >= n_tank[top] + N_WALL_LAYERS] = MOVING_WALL
        return fluid, (wall_cells + 0.5) * dx, wall_tags, wall_cells

    # ---- external force -------------------------------------------------------------------------
    def force_fn(self, xp=np) -> Callable | None:
        """The raw external force per unit mass, f(r) for positions (..., dim); None without force.

        `xp` is the array module (numpy, or jax.numpy for use inside jitted code).
        """
        if self.force is None:
            return None
        return FORCE_FUNCTIONS[self.force](self.dim, self.g_ext_magnitude, xp)


def _grid(n: tuple[int, ...]) -> np.ndarray:
    """All integer cells of an n[0] x n[1] (x n[2]) block, x fastest (as meshgrid 'xy' ravel)."""
    axes = [np.arange(k) for k in n]
    mesh = np.meshgrid(*axes, indexing="xy")
    return np.stack([m.ravel() for m in mesh], axis=-1).astype(int)


def connectivity_radius(dx: float) -> float:
    """LagrangeBench's graph cutoff: 1.45 dx rounded to two significant digits (gen_dataset.py)."""
    x = 1.45 * dx
    return float(np.format_float_positional(x, precision=2, unique=False, fractional=False, trim="k"))


def _rpf_step_force(dim: int, magnitude: float, xp):
    e_x = xp.asarray(np.eye(dim)[0])

    def force(r):
        return xp.where(r[..., 1:2] > 1.0, -magnitude, magnitude) * e_x

    return force


def _gravity_force(dim: int, magnitude: float, xp):
    e_y = xp.asarray(np.eye(dim)[VERTICAL_AXIS])

    def force(r):
        return -magnitude * e_y * xp.ones_like(r[..., :1])

    return force


FORCE_FUNCTIONS = {"rpf_step": _rpf_step_force, "gravity": _gravity_force}

# The body of force.py that LagrangeBench imports from a dataset folder (`force_fn(r)` for one
# position (dim,) -> (dim,), vmapped by LagrangeBench over particles).
FORCE_PY_SOURCE = {
    ("rpf_step", 2): "return jnp.where(r[1] > 1.0, -1.0, 1.0) * jnp.array([1.0, 0.0])",
    ("rpf_step", 3): "return jnp.where(r[1] > 1.0, -1.0, 1.0) * jnp.array([1.0, 0.0, 0.0])",
    ("gravity", 2): "return jnp.array([0.0, -1.0])",
}


def _tgv2d() -> Scene:
    return Scene(
        name="tgv2d",
        case="TGV",
        dim=2,
        reference_length=1.0,
        fluid_size=(1.0, 1.0),
        tank_size=(1.0, 1.0),
        walled_axes=(False, False),
        frame_dt=0.04,
        viscosity=0.01,
        u_ref=1.0,
        p_bg_factor=0.0,
        relax_p_bg_factor=0.0,
        presets={
            "paper": Preset(50, 100, 200, 126, 0, 5000, 120),
            "cpu": Preset(25, 50, 8, 126, 0, 1000, 120),
            "verdict": Preset(25, 50, 16, 126, 0, 1000, 120),
            "tiny": Preset(10, 20, 4, 51, 0, 200, 20),
        },
    )


def _tgv3d() -> Scene:
    two_pi = 2.0 * math.pi
    return Scene(
        name="tgv3d",
        case="TGV",
        dim=3,
        reference_length=two_pi,
        fluid_size=(two_pi,) * 3,
        tank_size=(two_pi,) * 3,
        walled_axes=(False,) * 3,
        frame_dt=0.5,
        viscosity=0.02,
        u_ref=1.0,
        p_bg_factor=0.0,
        relax_p_bg_factor=0.01,
        presets={
            "paper": Preset(20, 100, 400, 61, 0, 5000, 55),
            "cpu": Preset(10, 50, 4, 61, 0, 500, 55),
            "verdict": Preset(10, 50, 16, 61, 0, 500, 55),
            "tiny": Preset(6, 25, 3, 31, 0, 100, 20),
        },
    )


def _rpf2d() -> Scene:
    return Scene(
        name="rpf2d",
        case="RPF",
        dim=2,
        reference_length=1.0,
        fluid_size=(1.0, 2.0),
        tank_size=(1.0, 2.0),
        walled_axes=(False, False),
        frame_dt=0.05,
        viscosity=0.1,
        u_ref=1.0,
        p_bg_factor=0.05,
        relax_p_bg_factor=0.05,
        g_ext_magnitude=1.0,
        force="rpf_step",
        u_max_factor=1.25,
        presets={
            # paper: 41 001 frames, the first 998 skipped -> 40 003 stored (jaxsph.md §9.2)
            "paper": Preset(40, 100, 1, 40003, 998, 5000, 400),
            "cpu": Preset(20, 50, 1, 1000, 400, 1000, 100),
            "verdict": Preset(20, 50, 1, 6496, 400, 1000, 400),
            "tiny": Preset(10, 25, 1, 120, 20, 200, 20),
        },
    )


def _rpf3d() -> Scene:
    return Scene(
        name="rpf3d",
        case="RPF",
        dim=3,
        reference_length=1.0,
        fluid_size=(1.0, 2.0, 0.5),
        tank_size=(1.0, 2.0, 0.5),
        walled_axes=(False, False, False),
        frame_dt=0.1,
        viscosity=0.1,
        u_ref=1.0,
        p_bg_factor=0.02,
        relax_p_bg_factor=0.05,
        g_ext_magnitude=1.0,
        force="rpf_step",
        u_max_factor=1.25,
        presets={
            "paper": Preset(20, 100, 1, 20003, 498, 5000, 400),
            # z = 0.5 must hold two kernel supports (6 dx) for the minimum image: at least 12 cells
            "cpu": Preset(12, 60, 1, 240, 50, 500, 50),
            "verdict": Preset(12, 60, 1, 6496, 50, 500, 400),
            "tiny": Preset(12, 60, 1, 40, 5, 100, 4),
        },
    )


def _ldc2d() -> Scene:
    return Scene(
        name="ldc2d",
        case="LDC",
        dim=2,
        reference_length=1.0,
        fluid_size=(1.0, 1.0),
        tank_size=(1.0, 1.0),
        walled_axes=(True, True),
        frame_dt=0.04,
        viscosity=0.01,
        u_ref=1.0,
        p_bg_factor=0.01,
        relax_p_bg_factor=0.0,
        lid_velocity=(1.0, 0.0),
        presets={
            "paper": Preset(50, 100, 1, 20003, 1248, 5000, 400),
            "cpu": Preset(25, 50, 1, 1000, 750, 1000, 100),
            "verdict": Preset(25, 50, 1, 6496, 750, 1000, 400),
            "tiny": Preset(10, 20, 1, 120, 50, 200, 20),
        },
    )


def _ldc3d() -> Scene:
    return Scene(
        name="ldc3d",
        case="LDC",
        dim=3,
        reference_length=1.0,
        fluid_size=(1.0, 1.0, 0.5),
        tank_size=(1.0, 1.0, 0.5),
        walled_axes=(True, True, False),
        frame_dt=0.09,
        viscosity=0.01,
        u_ref=1.0,
        p_bg_factor=0.01,
        relax_p_bg_factor=0.0,
        lid_velocity=(1.0, 0.0, 0.0),
        presets={
            "paper": Preset(24, 100, 1, 20001, 555, 5000, 400),
            "cpu": Preset(12, 50, 1, 240, 200, 500, 50),
            "verdict": Preset(12, 50, 1, 6496, 200, 500, 400),
            "tiny": Preset(12, 50, 1, 40, 5, 100, 4),
        },
    )


def _dam2d() -> Scene:
    return Scene(
        name="dam2d",
        case="DAM",
        dim=2,
        reference_length=1.0,  # the column height H
        fluid_size=(2.0, 1.0),
        tank_size=(5.366, 2.0),
        walled_axes=(True, True),
        frame_dt=0.03,
        viscosity=5e-5,
        u_ref=math.sqrt(2.0),
        p_bg_factor=0.0,
        relax_p_bg_factor=0.0,
        density_evolution=True,
        artificial_alpha=0.1,
        g_ext_magnitude=1.0,
        force="gravity",
        free_surface=True,
        u_max_factor=math.sqrt(2.0),
        presets={
            # paper: 100 kept seeds (of 115; 15 blew up in LagrangeBench's generation)
            "paper": Preset(50, 100, 100, 401, 0, 5000, 395),
            # 6 time units: collapse, impact on the far wall (t ~ 2.5), run-up and the plunging wave;
            # 8 seeds = 4 train, 2 valid, 2 test: with one validation run the checkpoint selection's
            # survival said little about the test's (benchmarks/learning_curve.py --test-probe)
            "cpu": Preset(25, 50, 8, 201, 0, 1000, 195),
            "verdict": Preset(25, 50, 16, 401, 0, 1000, 395),
            "tiny": Preset(10, 20, 4, 61, 0, 200, 20),
        },
    )


SCENES: dict[str, Scene] = {s.name: s for s in (_tgv2d(), _rpf2d(), _ldc2d(), _dam2d(), _tgv3d(), _rpf3d(), _ldc3d())}


def get_scene(name: str) -> Scene:
    key = name.lower()
    if key not in SCENES:
        raise ValueError(f"unknown scene {name!r}; the scenes are: {', '.join(SCENES)}")
    return SCENES[key]


def scene_from_metadata(metadata: dict) -> Scene | None:
    """The scene a dataset's metadata describes (by case and dim), or None for a foreign dataset."""
    case, dim = str(metadata.get("case", "")).upper(), metadata.get("dim")
    for scene in SCENES.values():
        if scene.case == case and scene.dim == dim:
            return scene
    return None
