"""`bench datasets validate`: a generated dataset against its physical reference (validation.md).

TGV2D: E(t) against 0.25 exp(-16 pi^2 t / Re) while E > E0/10. TGV3D: early-time E against
E0 exp(-6 nu t). RPF: late-time binned u_x(y) against the two parabolas, and the constancy of
E_kin. LDC: time-averaged u(y) on the vertical centreline against Ghia et al. (1982). DAM: the
surge front x_f(t), the dry-bed front-speed bound 2 sqrt(gH), the arrival at the far wall.
Always: fluid particle count (mass) constant, nothing outside the domain, density of the bulk.

Velocities are finite differences of stored frames, (r_{k+1} - r_k) / frame_dt, at t_{k+1/2}.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench.data.h5format import SPLITS, read_split
from bench.data.metadata import box_size, load_metadata
from bench.data.space import periodic_displacement
from bench.metrics.divergence import LAYER_ALLOWANCE_DX, outside_walls
from bench.scenes import FLUID, N_WALL_LAYERS, Scene, scene_from_metadata

# Ghia, Ghia & Shin (1982), Re = 100, u on the vertical centreline (validation.md)
GHIA_Y = np.array(
    [
        1.0,
        0.9766,
        0.9688,
        0.9609,
        0.9531,
        0.8516,
        0.7344,
        0.6172,
        0.5,
        0.4531,
        0.2813,
        0.1719,
        0.1016,
        0.0703,
        0.0625,
        0.0547,
        0.0,
    ]
)
GHIA_U = np.array(
    [
        1.0,
        0.84123,
        0.78871,
        0.73722,
        0.68717,
        0.23151,
        0.00332,
        -0.13641,
        -0.20581,
        -0.2109,
        -0.15662,
        -0.1015,
        -0.06434,
        -0.04775,
        -0.04192,
        -0.03717,
        0.0,
    ]
)
# LagrangeBench's 2D_TGV_2500_10kevery100 metadata (lagrangebench.md §1.3), for the paper preset
LAGRANGEBENCH_TGV2D_STATS = {"vel_std": 0.0063568, "acc_std": 8.7553e-4}
DENSITY_FRAMES = 12  # frames per trajectory sampled for the bulk-density check
DENSITY_BAND = 0.03  # the weakly compressible band (validation.md: |rho/rho0 - 1| <~ 1-3% in the bulk)
PAIRED_DX = 0.5  # a fluid particle this close (in dx) to another is paired with it


# what must hold at every scale; the other checks' targets (density band, energy decay, profiles)
# are set for the `cpu` and `paper` resolutions
INTEGRITY_CHECKS = (
    "mass",
    "finite, inside the domain",
    "fluid inside the rollouts' wall test",
    "outside the obstacles",
)
# presets too coarse for the physics targets: a smoke-test scale of ~100 particles
COARSE_PRESETS = ("tiny",)


@dataclass
class ValidationResult:
    scene: str
    preset: str
    numbers: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)  # name -> (passed, text)
    figure: str | None = None

    def expected_to_fail(self, name: str) -> bool:
        """A physics target at a preset too coarse for it."""
        return self.preset in COARSE_PRESETS and name not in INTEGRITY_CHECKS

    @property
    def passed(self) -> bool:
        """Every check passes, but for physics targets at a preset too coarse for them."""
        return all(ok or self.expected_to_fail(name) for name, (ok, _) in self.checks.items())

    def text(self) -> str:
        lines = [f"validation of {self.scene} [{self.preset}]"]
        for k, v in self.numbers.items():
            lines.append(f"  {k}: {_fmt(v)}")
        for name, (ok, text) in self.checks.items():
            verdict = "PASS" if ok else f"FAIL, expected at {self.preset}" if self.expected_to_fail(name) else "FAIL"
            lines.append(f"  [{verdict}] {name}: {text}")
        if any(not ok and self.expected_to_fail(name) for name, (ok, _) in self.checks.items()):
            lines.append(
                f"  note: {self.preset} is a smoke-test scale, too coarse for the physics targets, which are set "
                "for `--preset cpu` and `paper`; at it only " + ", ".join(INTEGRITY_CHECKS) + " must pass"
            )
        if self.figure:
            lines.append(f"  figure: {self.figure}")
        return "\n".join(lines)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)) and v and isinstance(v[0], float):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return str(v)


@dataclass
class _Data:
    scene: Scene
    metadata: dict
    runs: list[np.ndarray]  # each (T, N, dim) float64, time-ordered
    tags: np.ndarray
    box: np.ndarray
    periodic: np.ndarray
    frame_dt: float
    dx: float


def load_for_validation(folder: str | Path) -> _Data:
    metadata = load_metadata(folder)
    scene = scene_from_metadata(metadata)
    if scene is None:
        raise ValueError(
            f"{folder}: case {metadata.get('case')!r} {metadata.get('dim')}D is not one of the seven scenes, and the "
            "metadata carries no scene definition (bench writes one for a scene from a file)"
        )
    splits = {s: read_split(folder, s) for s in SPLITS}
    tags = splits["train"][0].particle_type
    if scene.long_run:
        runs = [np.concatenate([splits[s][0].position for s in SPLITS]).astype(np.float64)]  # one long run, in order
    else:
        runs = [t.position.astype(np.float64) for s in SPLITS for t in splits[s]]
    return _Data(
        scene,
        metadata,
        runs,
        tags,
        box_size(metadata),
        np.asarray(scene.periodic),
        metadata["dt"] * metadata["write_every"],
        metadata["dx"],
    )


def velocities(data: _Data, run: np.ndarray) -> np.ndarray:
    fluid = run[:, data.tags == FLUID]
    return periodic_displacement(fluid[1:], fluid[:-1], data.box, data.periodic) / data.frame_dt


def validate(folder: str | Path, preset: str, report_dir: str | Path | None = None) -> ValidationResult:
    data = load_for_validation(folder)
    result = ValidationResult(data.scene.name, preset)
    _common_checks(data, result)
    if data.scene.obstacles:
        _obstacle_check(data, result)
    # a scene from a file with a case of its own has no physical reference here: the checks above
    case_check = {"TGV": _tgv, "RPF": _rpf, "LDC": _ldc, "DAM": _dam}.get(data.scene.case)
    fig_data = case_check(data, result, preset) if case_check and data.scene.is_builtin else None
    if report_dir is not None and fig_data is not None:
        result.figure = str(_figure(Path(report_dir), data.scene.name, preset, fig_data))
        Path(report_dir).mkdir(parents=True, exist_ok=True)
        (Path(report_dir) / f"{data.scene.name}.json").write_text(
            json.dumps(
                {"numbers": result.numbers, "checks": {k: list(v) for k, v in result.checks.items()}},
                indent=2,
                default=float,
            )
        )
    return result


def _obstacle_check(data: _Data, result: ValidationResult) -> None:
    """No fluid particle more than half a dx inside an obstacle (its surface is where the outer
    solid layer's kernel support begins to push)."""
    origin = data.scene.tank_origin(data.dx)
    fluid = data.tags == FLUID
    deepest = max(float(data.scene.obstacle_depth(frame[fluid] - origin).max()) for run in data.runs for frame in run)
    result.numbers["deepest fluid inside an obstacle [dx]"] = deepest / data.dx
    result.checks["outside the obstacles"] = (
        deepest <= 0.5 * data.dx,
        f"fluid at most {deepest / data.dx:.2f} dx inside an obstacle; target 0.5 dx",
    )


# ---- always ---------------------------------------------------------------------------------
def _common_checks(data: _Data, result: ValidationResult) -> None:
    n_fluid = {int((data.tags == FLUID).sum())}
    finite = all(np.isfinite(r).all() for r in data.runs)
    inside = all(((r >= -1e-6) & (r <= data.box + 1e-6)).all() for r in data.runs)
    result.checks["mass"] = (
        len(n_fluid) == 1,
        f"{n_fluid.pop()} fluid particles of mass rho0 dx^dim in every frame (no particle created or lost)",
    )
    result.checks["finite, inside the domain"] = (
        finite and inside,
        "all positions finite and inside the bounds" if finite and inside else "NaN or particles outside",
    )
    bounds = np.asarray(data.metadata["bounds"], dtype=np.float64)[: data.scene.dim]
    fluid = data.tags == FLUID
    escaped = sum(
        int(outside_walls(r, bounds[:, 0], bounds[:, 1], data.periodic, data.dx, fluid).sum()) for r in data.runs
    )
    result.checks["fluid inside the rollouts' wall test"] = (
        escaped == 0,
        f"no fluid more than {LAYER_ALLOWANCE_DX:g} dx beyond the stored wall layer, the line past which a "
        "rollout counts as diverged"
        if escaped == 0
        else f"{escaped} frames put fluid beyond it: a model trained on this truth would be called diverged for "
        "following it",
    )
    dev = _bulk_density_deviation(data)
    result.numbers["bulk density max |rho/rho0 - 1|"] = dev["max"]
    result.numbers["bulk density p99 |rho/rho0 - 1|"] = dev["p99"]
    result.numbers[f"paired fluid (nearest fluid neighbour < {PAIRED_DX:g} dx), largest fraction"] = dev["paired"]
    in_band = dev["p99"] <= DENSITY_BAND
    where = ""
    if not in_band and dev["first_beyond"] is not None:
        k = dev["first_beyond"]
        result.numbers["first sampled frame beyond the density band"] = k
        where = (
            f"; the first sampled frame beyond it: {k} (t = {k * data.frame_dt:.3g}); at most "
            f"{dev['paired']:.1%} of the fluid in pairs closer than {PAIRED_DX:g} dx (the pairing of plain "
            "SPH under tension: a coincident pair sums to rho0 + m W(0))"
        )
    result.checks["density band"] = (
        in_band,
        f"99% of bulk fluid within {dev['p99']:.2%} of rho0 (max {dev['max']:.2%}); target ±{DENSITY_BAND:.0%}{where}",
    )


def bulk_density(r: np.ndarray, fluid: np.ndarray, data: _Data) -> tuple[np.ndarray, np.ndarray]:
    """Summation density of every particle at positions r, and the bulk: fluid particles whose
    kernel support holds no wall and no free surface.

    Stored datasets keep one wall layer only, so fluid within the kernel's reach of it lacks
    support and is left out. So is fluid within the kernel's reach of a free-surface particle (one
    whose position divergence div r = -dx^dim Σ_j W'(d_ij) d_ij, dim inside the fluid, is below
    dim - 0.5), and fluid with fewer neighbours than 90% of a lattice's: their support is cut off,
    and their summation density is low by the missing part, whatever the flow's compression. (A
    neighbour count alone lets in the rows under a free surface, whose support it has cut.)
    """
    from bench.sph.free_surface import SURFACE_DIVERGENCE_GAP
    from bench.sph.kernel import QuinticKernel

    kernel = QuinticKernel(data.scene.dim, data.dx)
    vol = data.dx**data.scene.dim
    boxsize = np.where(data.periodic, data.box, 1e9)
    r = np.where(data.periodic, np.mod(r, data.box), r)
    tree = cKDTree(r, boxsize=boxsize)
    pairs = tree.sparse_distance_matrix(tree, kernel.cutoff, output_type="coo_matrix")
    # scipy keeps the explicit zero-distance self pairs: the self term W(0) is in the sum
    rho = vol * np.bincount(pairs.row, weights=np.asarray(kernel.w(pairs.data)), minlength=len(r))
    div_r = -vol * np.bincount(pairs.row, weights=np.asarray(kernel.grad_w(pairs.data)) * pairs.data, minlength=len(r))
    count = np.bincount(pairs.row, minlength=len(r))
    surface = fluid & (div_r < data.scene.dim - SURFACE_DIVERGENCE_GAP)
    near_surface = np.bincount(pairs.row, weights=surface[pairs.col], minlength=len(r)) > 0
    near_wall = np.zeros(len(r), bool)
    if (~fluid).any():
        wall_tree = cKDTree(r[~fluid], boxsize=boxsize)
        near_wall = wall_tree.query(r, distance_upper_bound=kernel.cutoff + data.dx)[0] < np.inf
    bulk = fluid & ~near_wall & ~near_surface & (count >= _lattice_neighbour_count(data.scene.dim))
    return rho, bulk


def _bulk_density_deviation(data: _Data) -> dict:
    """|rho/rho0 - 1| over the bulk (`bulk_density`) of sampled frames. Also, per sampled frame,
    the fraction of fluid particles whose nearest fluid neighbour is closer than PAIRED_DX dx (the
    largest over the frames: "paired"), and the first sampled frame (of any run) whose own p99
    leaves the band ("first_beyond", None if none): where a band that fails starts to fail.
    """
    boxsize = np.where(data.periodic, data.box, 1e9)
    devs, paired, first_beyond = [], 0.0, None
    fluid = data.tags == FLUID
    for run in data.runs:
        for k in np.linspace(0, len(run) - 1, min(DENSITY_FRAMES, len(run))).astype(int):
            rho, bulk = bulk_density(run[k], fluid, data)
            if fluid.sum() > 1:
                r = np.where(data.periodic, np.mod(run[k], data.box), run[k])
                nearest = cKDTree(r[fluid], boxsize=boxsize).query(r[fluid], k=2)[0][:, 1]
                paired = max(paired, float(np.mean(nearest < PAIRED_DX * data.dx)))
            devs.append(np.abs(rho[bulk] - 1.0))
            if devs[-1].size and np.quantile(devs[-1], 0.99) > DENSITY_BAND:
                first_beyond = int(k) if first_beyond is None else min(first_beyond, int(k))
    devs = np.concatenate(devs) if devs else np.zeros(1)
    return {
        "max": float(devs.max()),
        "p99": float(np.quantile(devs, 0.99)),
        "paired": paired,
        "first_beyond": first_beyond,
    }


def _lattice_neighbour_count(dim: int) -> int:
    """Neighbours within 3 dx (self included) of a lattice particle, less 10% for disorder."""
    g = np.arange(-3, 4)
    mesh = np.stack(np.meshgrid(*[g] * dim), -1).reshape(-1, dim)
    return int(0.9 * (np.linalg.norm(mesh, axis=1) < 3.0).sum())


# ---- per case -------------------------------------------------------------------------------
def _tgv(data: _Data, result: ValidationResult, preset: str):
    nu = data.scene.viscosity
    curves = []
    errors = []
    for run in data.runs:
        v = velocities(data, run)
        energy = 0.5 * np.mean(np.sum(v**2, -1), axis=1)
        t = (np.arange(len(energy)) + 0.5) * data.frame_dt
        if data.scene.dim == 2:
            exact = 0.25 * np.exp(-16 * math.pi**2 * t * nu)
            window = exact > 0.025
        else:
            e0 = 0.125
            exact = e0 * np.exp(-6 * nu * t)
            window = t <= 2.0  # the early, viscous phase before the cascade
        errors.append(float(np.max(np.abs(energy[window] / exact[window] - 1))))
        curves.append((t, energy, exact))
    label = "while E > E0/10" if data.scene.dim == 2 else "for t <= 2 (early phase)"
    result.numbers[f"max relative error of E(t) {label}, mean over runs"] = float(np.mean(errors))
    result.numbers[f"max relative error of E(t) {label}, worst run"] = float(np.max(errors))
    result.checks["energy decay"] = (
        float(np.mean(errors)) <= 0.05,
        f"mean max relative error {np.mean(errors):.1%}; target 5%",
    )
    if data.scene.dim == 2 and preset == "paper":
        vs, as_ = data.metadata["vel_std"], data.metadata["acc_std"]
        result.numbers["vel_std vs LagrangeBench 0.0063568"] = [v / LAGRANGEBENCH_TGV2D_STATS["vel_std"] for v in vs]
        result.numbers["acc_std vs LagrangeBench 8.7553e-4"] = [a / LAGRANGEBENCH_TGV2D_STATS["acc_std"] for a in as_]
    return {"kind": "energy", "curves": curves}


def _rpf(data: _Data, result: ValidationResult, preset: str):
    (run,) = data.runs
    nu = data.scene.viscosity
    v = velocities(data, run)
    late = slice(int(0.75 * len(v)), None)
    y = run[1:, data.tags == FLUID, 1][late].ravel()
    ux = v[late, :, 0].ravel()
    edges = np.arange(0.0, data.box[1] + 1e-12, data.dx)
    centres = 0.5 * (edges[1:] + edges[:-1])
    which = np.clip(np.digitize(y, edges) - 1, 0, len(centres) - 1)
    profile = np.bincount(which, weights=ux, minlength=len(centres)) / np.maximum(
        np.bincount(which, minlength=len(centres)), 1
    )
    exact = np.where(centres < 1.0, centres * (1 - centres), -(centres - 1) * (2 - centres)) / (2 * nu)
    l2 = float(np.linalg.norm(profile - exact) / np.linalg.norm(exact))
    energy = 0.5 * np.mean(np.sum(v**2, -1), axis=1)
    late_e = energy[late]
    result.numbers["late-time profile L2 relative error"] = l2
    result.numbers["late-time E_kin relative std"] = float(late_e.std() / late_e.mean())
    result.numbers["late-time u_max (exact 1/(8 nu))"] = [float(profile.max()), 1 / (8 * nu)]
    result.checks["velocity profile"] = (l2 <= 0.05, f"L2 relative error {l2:.2%} against the parabolas; target 5%")
    return {
        "kind": "profile",
        "x": centres,
        "sim": profile,
        "exact_x": centres,
        "exact": exact,
        "xlabel": "y",
        "ylabel": "u_x",
    }


def _ldc(data: _Data, result: ValidationResult, preset: str):
    (run,) = data.runs
    v = velocities(data, run)
    late = slice(int(0.75 * len(v)), None)
    offset = N_WALL_LAYERS * data.dx
    pos = run[1:, data.tags == FLUID][late] - offset  # cavity coordinates, [0, 1]
    near = np.abs(pos[..., 0] - 0.5) < data.dx
    y, ux = pos[..., 1][near], v[late, :, 0][near]
    edges = np.arange(0.0, 1.0 + 1e-12, data.dx)
    centres = 0.5 * (edges[1:] + edges[:-1])
    which = np.clip(np.digitize(y, edges) - 1, 0, len(centres) - 1)
    counts = np.bincount(which, minlength=len(centres))
    profile = np.bincount(which, weights=ux, minlength=len(centres)) / np.maximum(counts, 1)
    interior = (GHIA_Y > 0) & (GHIA_Y < 1)
    # the no-slip values at the floor (0) and the lid (u_lid) close the binned profile, so Ghia's
    # points within half a bin of the walls are interpolated, not extrapolated flat
    lid = data.scene.lid_velocity[0]
    ys = np.concatenate([[0.0], centres[counts > 0], [1.0]])
    us = np.concatenate([[0.0], profile[counts > 0], [lid]])
    sim_at_ghia = np.interp(GHIA_Y[interior], ys, us)
    deviation = float(np.max(np.abs(sim_at_ghia - GHIA_U[interior])))
    result.numbers["max |u - u_Ghia| at interior points"] = deviation
    result.checks["centreline profile"] = (deviation <= 0.05, f"max deviation {deviation:.3f} from Ghia; target 0.05")
    return {
        "kind": "profile",
        "x": centres,
        "sim": profile,
        "exact_x": GHIA_Y,
        "exact": GHIA_U,
        "xlabel": "y",
        "ylabel": "u_x (x = 0.5)",
        "markers": True,
    }


def _dam(data: _Data, result: ValidationResult, preset: str):
    offset = N_WALL_LAYERS * data.dx
    tank = data.scene.tank_size[0]
    fronts = []
    for run in data.runs:
        fronts.append(run[:, data.tags == FLUID, 0].max(axis=1) - offset + 0.5 * data.dx)
    fronts = np.stack(fronts)
    t = np.arange(fronts.shape[1]) * data.frame_dt
    mean_front = fronts.mean(0)
    speed = np.diff(mean_front) / data.frame_dt
    reached = np.flatnonzero(mean_front >= tank - data.dx)
    t_hit = float(t[reached[0]]) if len(reached) else float("nan")
    result.numbers["max front speed (Ritter bound 2 sqrt(gH) = 2)"] = float(speed.max())
    result.numbers["time the front reaches the far wall (t sqrt(g/H); ~2.5 expected)"] = t_hit
    result.numbers["front x_f at t = 0.5, 1.0, 1.5, 2.0"] = [
        float(np.interp(s, t, mean_front)) for s in (0.5, 1.0, 1.5, 2.0)
    ]
    result.checks["front speed"] = (float(speed.max()) < 2.0, f"max {speed.max():.3f} below the dry-bed bound 2")
    ok = not math.isnan(t_hit) and abs(t_hit - 2.5) <= 0.5
    result.checks["far-wall arrival"] = (ok, f"t = {t_hit:.3g}, expected about 2.5")
    return {"kind": "front", "t": t, "fronts": fronts}


def _figure(report_dir: Path, name: str, preset: str, fig: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    report_dir.mkdir(parents=True, exist_ok=True)
    f, ax = plt.subplots(figsize=(5, 3.5), dpi=110)
    if fig["kind"] == "energy":
        for k, (t, e, exact) in enumerate(fig["curves"]):
            ax.semilogy(t, e, color="C0", alpha=0.5, label="SPH" if k == 0 else None)
        t, _, exact = fig["curves"][0]
        ax.semilogy(t, exact, "k--", label="exact decay")
        ax.set_xlabel("t"), ax.set_ylabel("E = ½<|u|²>")
    elif fig["kind"] == "profile":
        ax.plot(fig["x"], fig["sim"], "C0-", label="SPH, late-time average")
        ax.plot(fig["exact_x"], fig["exact"], "ko" if fig.get("markers") else "k--", ms=4, label="reference")
        ax.set_xlabel(fig["xlabel"]), ax.set_ylabel(fig["ylabel"])
    else:
        for k, front in enumerate(fig["fronts"]):
            ax.plot(fig["t"], front, color="C0", alpha=0.6, label="SPH runs" if k == 0 else None)
        ax.plot(fig["t"], np.minimum(2.0 + 2.0 * fig["t"], 5.366), "k:", label="Ritter bound 2 + 2t")
        ax.axhline(5.366, color="gray", lw=0.8)
        ax.set_xlabel("t sqrt(g/H)"), ax.set_ylabel("front x_f / H")
    ax.set_title(f"{name} [{preset}]")
    ax.legend(fontsize=8)
    f.tight_layout()
    path = report_dir / f"{name}.png"
    f.savefig(path)
    plt.close(f)
    return path
