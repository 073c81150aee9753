"""The seven LagrangeBench scenes: geometry, physics, what each one needs, and its presets.

Each scene is a file (bench/experiments/scenes/NAME.yaml, the format in bench.scene_file and
docs/scenes.md); this module turns a file into a `Scene` and holds the built-in seven.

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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.particle_types import FLUID, KINEMATIC_TYPES, MOVING_WALL, PAD, RIGID_BODY, SOLID_WALL  # noqa: F401 (re-exported)
from bench.scene_file import SCHEME_KEYS, SceneFileError, read_scene_doc, scene_fields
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
    # the solver's regularisation at this scale where it differs from the scene's flow, as sorted
    # (field, value) pairs of bench.scene_file.SCHEME_KEYS; () keeps the flow's
    scheme: tuple[tuple[str, Any], ...] = ()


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
    # Monaghan's artificial pressure epsilon (bench.sph.forces.tensile_pressure); 0: the authors' scheme
    tensile_correction: float = 0.0
    # delta-SPH's delta (bench.sph.density.density_diffusion_rate); 0: the authors' scheme
    density_diffusion: float = 0.0
    # the particle shifting coefficient A (bench.sph.shifting); 0: the authors' scheme
    particle_shifting: float = 0.0
    # with density_evolution: the summation density where the support is full (bench.sph.solver)
    bulk_summation: bool = False
    presets: dict[str, Preset] = field(default_factory=dict, compare=False, repr=False)
    c_ref_factor: float = 10.0  # c0 = 10 u_ref, Mach ~ 0.1
    u_max_factor: float = 1.0  # the largest expected speed over u_ref, for the convective limit
    initial_velocity: str = "zero"  # "zero" | "taylor_green" (bench.scene_setup.initial_velocity)
    # solid obstacles inside the tank, in its frame (low corner at 0): ("disc", centre, radius) or
    # ("box", lo, hi); their particles are walls, N_WALL_LAYERS deep under the surface
    obstacles: tuple = ()
    force_direction: tuple[float, ...] | None = None  # the unit direction of a "constant" force
    # the scene file as parsed; a dataset of a scene that is not built in carries it in its metadata
    definition: Any = field(default=None, compare=False, repr=False)

    # ---- what the scene needs -------------------------------------------------------------
    @property
    def long_run(self) -> bool:
        """One long run cut into splits (RPF, LDC), not independent seeds (TGV, DAM)."""
        return all(p.n_trajectories == 1 for p in self.presets.values())

    @property
    def is_builtin(self) -> bool:
        return self.name in BUILTIN_SCENES

    @property
    def periodic(self) -> tuple[bool, ...]:
        return tuple(not w for w in self.walled_axes)

    @property
    def has_walls(self) -> bool:
        return any(self.walled_axes) or bool(self.obstacles)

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

    def solver_scheme(self, preset: str) -> dict[str, Any]:
        """The SPH scheme's regularisation options (bench.scene_file.SCHEME_KEYS) at `preset`: the
        flow's, with what the preset sets for itself."""
        scheme = {k: getattr(self, k) for k in SCHEME_KEYS}
        scheme.update(self.preset(preset).scheme)
        return scheme

    def regularisation(self, preset: str) -> dict[str, Any]:
        """The regularisation options that are on at `preset` ({}: the authors' scheme); a dataset's
        metadata records them (bench.generate)."""
        return {k: v for k, v in self.solver_scheme(preset).items() if v}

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
        fluid, walls, wall_tags, _, solids, _ = self._lattice(preset)
        positions = np.concatenate([fluid, walls, solids])
        tags = np.concatenate([np.full(len(fluid), FLUID), wall_tags, np.full(len(solids), SOLID_WALL)])
        return positions, tags.astype(np.int32)

    def dataset_particle_mask(self, preset: str) -> np.ndarray:
        """Which particles of `initial_lattice` are stored: fluid plus the innermost wall layer.

        Index form of LagrangeBench's gen_dataset.py masks: rows outside the innermost layer are
        dropped on every walled axis; on the other walled axes only solid walls are dropped, so the
        lid keeps its full innermost row, corners included (LDC2D: 56 lid particles). An obstacle
        keeps its outer layer, the particles within 1 dx of its surface.
        """
        fluid, _, wall_tags, wall_cells, _, solid_depth = self._lattice(preset)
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
        outer = solid_depth <= self.dx(preset) * (1 + 1e-9)
        return np.concatenate([np.ones(len(fluid), dtype=bool), keep, outer])

    def tank_origin(self, dx: float) -> np.ndarray:
        """Where the tank's low corner lies in the simulation box: N_WALL_LAYERS dx in on every
        walled axis (the wall layers come first), 0 on the periodic ones."""
        return np.array([N_WALL_LAYERS * dx if w else 0.0 for w in self.walled_axes])

    def obstacle_depth(self, points: np.ndarray) -> np.ndarray:
        """How deep each point (tank frame) lies inside the obstacles: the distance to the nearest
        obstacle surface inside one, <= 0 outside all."""
        depth = np.full(len(points), -np.inf)
        for kind, a, b in self.obstacles:
            if kind == "disc":
                d = b - np.linalg.norm(points - np.asarray(a), axis=1)
            else:
                d = np.min(np.minimum(points - np.asarray(a), np.asarray(b) - points), axis=1)
            depth = np.maximum(depth, d)
        return depth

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
        offset = np.array([N_WALL_LAYERS if w else 0 for w in self.walled_axes])  # in cells
        n_fluid = self.cells_along(self.fluid_size, preset)
        fluid_cells = _grid(n_fluid) + offset
        fluid = (fluid_cells + 0.5) * dx
        solids, solid_depth = np.zeros((0, self.dim)), np.zeros(0)
        if self.obstacles:
            centres = (_grid(self.cells_along(self.tank_size, preset)) + offset + 0.5) * dx
            depth = self.obstacle_depth(centres - self.tank_origin(dx))
            solid = (depth > 0) & (depth <= N_WALL_LAYERS * dx * (1 + 1e-9))
            solids, solid_depth = centres[solid], depth[solid]
            fluid = fluid[self.obstacle_depth(fluid - self.tank_origin(dx)) <= 0]
        if not any(self.walled_axes):
            no_walls = np.zeros((0, self.dim)), np.zeros(0, dtype=np.int32), np.zeros((0, self.dim), dtype=int)
            return fluid, *no_walls, solids, solid_depth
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
        return fluid, (wall_cells + 0.5) * dx, wall_tags, wall_cells, solids, solid_depth

    # ---- external force -------------------------------------------------------------------------
    def force_fn(self, xp=np) -> Callable | None:
        """The raw external force per unit mass, f(r) for positions (..., dim); None without force.

        `xp` is the array module (numpy, or jax.numpy for use inside jitted code).
        """
        if self.force is None:
            return None
        if self.force == "constant":
            return _constant_force(self.force_direction, self.g_ext_magnitude, xp)
        return FORCE_FUNCTIONS[self.force](self.dim, self.g_ext_magnitude, xp)

    def force_py_body(self) -> str:
        """The body of the dataset's force.py `force_fn(r)` (LagrangeBench imports it)."""
        if self.force == "constant":
            values = ", ".join(repr(float(self.g_ext_magnitude * d)) for d in self.force_direction)
            return f"return jnp.array([{values}])"
        return FORCE_PY_SOURCE[(self.force, self.dim)]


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


def _constant_force(direction: tuple[float, ...], magnitude: float, xp):
    g = xp.asarray(np.asarray(direction) * magnitude)

    def force(r):
        return g * xp.ones_like(r[..., :1])

    return force


FORCE_FUNCTIONS = {"rpf_step": _rpf_step_force, "gravity": _gravity_force}  # and "constant" (a direction)

# The body of force.py that LagrangeBench imports from a dataset folder (`force_fn(r)` for one
# position (dim,) -> (dim,), vmapped by LagrangeBench over particles).
FORCE_PY_SOURCE = {
    ("rpf_step", 2): "return jnp.where(r[1] > 1.0, -1.0, 1.0) * jnp.array([1.0, 0.0])",
    ("rpf_step", 3): "return jnp.where(r[1] > 1.0, -1.0, 1.0) * jnp.array([1.0, 0.0, 0.0])",
    ("gravity", 2): "return jnp.array([0.0, -1.0])",
}


# the built-in scenes' files, shipped in the package (a clone also reaches them as experiments/scenes/)
SCENE_DIR = Path(__file__).resolve().parent / "experiments" / "scenes"
BUILTIN_SCENES = ("tgv2d", "rpf2d", "ldc2d", "dam2d", "tgv3d", "rpf3d", "ldc3d")


def scene_from_definition(doc: Any, where: str = "scene definition") -> Scene:
    """The scene a parsed scene file describes, known from here on to `get_scene` by its name."""
    fields, presets = scene_fields(doc, where)
    unknown = [p for p in presets if p not in PRESETS]
    if unknown:
        raise SceneFileError(f"{where}: presets.{unknown[0]} is not a preset; use {', '.join(PRESETS)}")
    scene = Scene(**fields, presets={name: Preset(*p.values()) for name, p in presets.items()}, definition=doc)
    return _register(scene, where)


def load_scene(path: str | Path) -> Scene:
    """The scene a scene file describes (bench.scene_file: a bad file names the key and the fix)."""
    return scene_from_definition(read_scene_doc(path), str(path))


def _register(scene: Scene, where: str) -> Scene:
    known = SCENES.get(scene.name)
    if known is None:
        SCENES[scene.name] = scene
        return scene
    if known.definition != scene.definition:
        what = "a built-in scene" if known.is_builtin else "another scene file's"
        raise SceneFileError(f"{where}: name {scene.name!r} is {what}; give your scene another name")
    return known


def _builtin_scenes() -> None:
    for name in BUILTIN_SCENES:
        path = SCENE_DIR / f"{name}.yaml"
        scene = load_scene(path)
        if scene.name != name:
            raise SceneFileError(f"{path}: name is {scene.name!r}; write name: {name}")
        missing = [p for p in PRESETS if p not in scene.presets]
        if missing:
            raise SceneFileError(f"{path}: presets.{missing[0]} is missing; a built-in scene has {', '.join(PRESETS)}")


# every scene known to this process: the built-ins, then those loaded from files
SCENES: dict[str, Scene] = {}
_builtin_scenes()


def is_scene_file(name: str) -> bool:
    return name.endswith((".yaml", ".yml")) or "/" in name


def get_scene(name: str) -> Scene:
    """A scene by name (a built-in, or one loaded from its file already) or by its file's path."""
    if is_scene_file(name):
        return load_scene(name)
    key = name.lower()
    if key not in SCENES:
        raise ValueError(
            f"unknown scene {name!r}; the scenes are: {', '.join(SCENES)}, or give a scene file's path (docs/scenes.md)"
        )
    return SCENES[key]


def scene_from_metadata(metadata: dict) -> Scene | None:
    """The scene a dataset's metadata describes: by the scene bench wrote it for (its definition
    travels in the metadata for a scene from a file), else by case and dim; None for a foreign
    dataset."""
    written = metadata.get("bench") if isinstance(metadata.get("bench"), dict) else {}
    if written.get("scene_definition") is not None:
        return scene_from_definition(written["scene_definition"], "the dataset's metadata (bench.scene_definition)")
    if written.get("scene") in SCENES:
        return SCENES[written["scene"]]
    case, dim = str(metadata.get("case", "")).upper(), metadata.get("dim")
    for name in BUILTIN_SCENES:
        scene = SCENES[name]
        if scene.case == case and scene.dim == dim:
            return scene
    return None
