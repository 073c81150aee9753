"""External-force treatment, the paper's `_g` variant (Eq. (4), Appendix D, as the authors' code does it).

Training target and inference integration, per frame (dt = 1 per stored frame):

    a_target = a - s·f_s(r_t),    a = a_pred + s·f_s(r_t),    s = (dt·write_every)²,

with r_t the most recent (noisy) input position and f_s the external force smoothed over the
distance a particle travels in one frame. The normalisation statistics stay the metadata ones
(computed with the force in), as the authors' code keeps them.

- `force_scale`: s, the per-frame acceleration of a unit force under per-SPH-step semi-implicit Euler.
- `smoothing_sigma`: σ of the smoothing Gaussian, from the dataset's velocity statistics.
- `rpf_erf_force`: route (i), the analytical convolution of the RPF square wave with N(0, σ²).
- `kernel_smoothed_force`: route (ii), a quintic-kernel convolution of any force by fixed quadrature.
- `ForceTreatment` / `resolve_force_treatment`: the whole treatment, resolved once from a scene and
  its metadata; its methods are pure and jittable and carry no configuration branches.

Every force function here maps positions (..., dim) -> forces (..., dim), so it can be called on
(N, dim) arrays directly or vmapped over single positions (dim,) as `FeatureConfig.force_fn` is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from bench.case.config import MODEL_VARIANTS
from bench.data.metadata import box_size
from bench.scenes import SCENES, VERTICAL_AXIS, Scene, scene_from_metadata
from bench.sph.kernel import SUPPORT, QuinticKernel

SMOOTHINGS = ("erf", "kernel", "none")
INPUT_FEATURES = ("smoothed", "raw")
DEFAULT_NOISE_STD = 3e-4  # LagrangeBench's training noise for RPF (TrainConfig.noise_std)
DEFAULT_N_QUADRATURE = {1: 401, 2: 41, 3: 21}  # lattice points per axis over [-3h, 3h]
RPF_PERIOD = 2.0  # channel height: the step force is +1 on [0, 1], -1 on (1, 2), periodic in y
RPF_JUMP = 1.0

ForceFn = Callable[[jax.Array], jax.Array]


# ---- scale and width --------------------------------------------------------------------------
def force_scale(metadata: dict[str, Any]) -> float:
    """(dt·write_every)²: the per-frame acceleration that a unit constant force produces.

    Per SPH step semi-implicit Euler (v += Δt f, x += Δt v) from rest gives x_n = x_0 + Δt² f n(n+1)/2;
    frames every M steps then have the second difference x_{(k+1)M} - 2x_{kM} + x_{(k-1)M} = (MΔt)² f
    exactly (the linear n term cancels). RPF2D 0.0025, RPF3D 0.01, DAM2D 0.0009 for the paper datasets.
    """
    return float((metadata["dt"] * metadata["write_every"]) ** 2)


def smoothing_sigma(metadata: dict[str, Any], noise_std: float = DEFAULT_NOISE_STD) -> float:
    """σ = sqrt(mean_over_axes(vel_std²) + noise_std²), in position units (per-frame displacement).

    Formula (Appendix D, and the authors' force_smoothing notebook, neuralsph.md §4):
    - `vel_std` in the metadata is the per-axis std of the finite-difference velocity
      r_{t+1} - r_t, i.e. a displacement per frame: a length, which is what a particle may travel
      across the force field between two frames, so it is used directly as the Gaussian's width.
    - The per-axis stds are made isotropic by their quadratic mean, RMS = sqrt(Σ_a std_a² / dim),
      "assuming that the velocity components are independent Gaussian random variables".
    - The training noise is added in quadrature, as `get_dataset_stats` inflates stds
      (std' = sqrt(std² + noise_std²)): the model sees noisy velocities.

    Values: RPF2D vel_std [0.035877, 0.000685], noise 3e-4 -> σ = 0.025375 (the reference's
    ≈0.0254; the paper rounds to 0.025 = dx); RPF3D [0.073901, 0.001400, 0.001137], noise 3e-4 ->
    σ = 0.042681 (the reference's ≈0.043; the paper rounds up to 0.05 = dx). The noise barely
    matters here (it moves σ by 2e-6). The authors' code hard-codes the rounded values; we derive σ.
    """
    dim = int(metadata["dim"])
    std = np.asarray(metadata["vel_std"], dtype=np.float64)[:dim]
    return float(np.sqrt(np.mean(std**2) + float(noise_std) ** 2))


# ---- route (i): analytical erf form for the RPF step -------------------------------------------
def rpf_erf_force(sigma: float, dim: int, magnitude: float = 1.0) -> ForceFn:
    """The RPF square wave (+m for y <= 1, -m for 1 < y < 2, period 2) convolved with N(0, σ²) in y.

    f_x(y) = m [erf(y/(√2σ)) - erf((y-1)/(√2σ)) + erf((y-2)/(√2σ))] is the paper's form: the jumps
    at y = 0 (up), 1 (down) and 2 (up) inside one period. It is the K = 1 truncation of the exact
    periodic sum over all images,

        f_x(y) = m [-1 + Σ_k (erf((y - 2k)/(√2σ)) - erf((y - 2k - 1)/(√2σ)))],

    with the terms of k = ±1 that saturate on [0, 2] replaced by ±1. That is only valid for y in
    [0, 2] and small σ: at y = 2 the dropped term -erf((y-3)/(√2σ)) is 1 - erfc(1/(√2σ)), and at
    y = 0 the dropped erf((y+2)/(√2σ)) - erf((y+1)/(√2σ)) is -erfc(1/(√2σ)) (approx.), so the
    three-term form gives f(0) = erf(1/s) - erf(2/s) ≠ 0 once σ ≳ 0.12 (8.6e-4 at σ = 0.3). Here y
    is first wrapped into [0, 2) and the sum keeps every image k with -K <= k <= K, K chosen from σ
    so the neglected terms are below float64 round-off; then f(0) = f(1) = f(2) = 0 for any σ.
    Other components are 0.
    """
    if sigma <= 0:
        raise ValueError(f"smoothing sigma must be positive, got {sigma}")
    # for y in [0, 2) a dropped pair |k| > K is at most erfc(2K/(√2σ)); 2K/(√2σ) >= 6 puts it < 2e-17
    n_images = max(1, int(math.ceil(3.0 * math.sqrt(2.0) * sigma)))
    ks = np.arange(-n_images, n_images + 1, dtype=np.float64)
    s = math.sqrt(2.0) * float(sigma)
    e_x = np.eye(dim)[0]

    def force(r):
        y = jnp.mod(r[..., VERTICAL_AXIS : VERTICAL_AXIS + 1], RPF_PERIOD)  # (..., 1)
        k = jnp.asarray(ks, dtype=r.dtype)
        up = jax.scipy.special.erf((y - RPF_PERIOD * k) / s)
        down = jax.scipy.special.erf((y - RPF_PERIOD * k - RPF_JUMP) / s)
        fx = magnitude * (jnp.sum(up - down, axis=-1, keepdims=True) - 1.0)
        return (fx * jnp.asarray(e_x, dtype=r.dtype)).astype(r.dtype)

    return force


# ---- route (ii): kernel convolution by fixed quadrature ----------------------------------------
def quintic_axis_std(dim: int) -> float:
    """Standard deviation of one component of an offset drawn from the quintic kernel W(|r|, h=1).

    Var = (1/dim) ∫ r² W dV / ∫ W dV = m_{dim+1} / (dim · m_{dim-1}), m_k = ∫_0^3 W(q) q^k dq, and
    ∫_0^a (a-q)^5 q^k dq = a^(k+6) k! 5!/(k+6)!, so m_k ∝ 3^(k+6) - 6·2^(k+6) + 15.
    1D 0.707107 (= 1/√2), 2D 0.695046, 3D 0.683130: the quintic kernel of smoothing length h
    spreads like N(0, (0.69 h)²), not N(0, h²).
    """

    def m(k):
        return math.factorial(k) * math.factorial(5) / math.factorial(k + 6) * (3 ** (k + 6) - 6 * 2 ** (k + 6) + 15)

    return math.sqrt(m(dim + 1) / (dim * m(dim - 1)))


def kernel_h_for_sigma(sigma: float, dim: int) -> float:
    """The quintic h whose per-axis spread equals N(0, σ²): h = σ / quintic_axis_std(dim) (≈1.44σ in 2D).

    The paper says "a kernel W(r|h) with h = σ_u", but with h = σ the quintic kernel smooths a step
    over only 0.69σ, and its smoothed step differs from the erf form by up to 0.17 (17 % of |f|).
    With the matched standard deviation the two differ by < 1 % (the remaining shape difference of
    a compact kernel and a Gaussian), so the kernel route uses this h.
    """
    return float(sigma) / quintic_axis_std(dim)


def _rotation(dim: int) -> np.ndarray:
    """A fixed rotation that puts no low-index lattice plane normal to a coordinate axis.

    An axis-aligned lattice evaluates an axis-aligned step on whole lattice planes at once, so the
    smoothed step becomes a staircase with stairs of a plane's weight (≈ 0.1 at 41 points per axis);
    rotated, the points project onto an axis at (nearly) all-distinct coordinates and the stairs
    shrink to single points' weights.
    """
    if dim == 1:
        return np.eye(1)
    if dim == 2:
        t = math.atan((math.sqrt(5.0) - 1.0) / 2.0)  # tan θ = 1/golden ratio, badly approximable
        return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    if dim == 3:
        # about the axis (1, 2^(1/3), 2^(2/3)) (a cubic-irrational direction) by the golden angle
        axis = np.array([1.0, 2.0 ** (1 / 3), 2.0 ** (2 / 3)])
        axis /= np.linalg.norm(axis)
        angle = math.pi * (3.0 - math.sqrt(5.0))
        k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)  # Rodrigues
    raise ValueError(f"dim must be 1, 2 or 3, got {dim}")


def quadrature_lattice(h: float, dim: int, n_quadrature: int, rotate: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (P, dim) inside the support 3h and weights (P,) = W(|δ|, h)·ΔV / Σ, summing to 1.

    The lattice has n_quadrature cell-centred points per axis on [-3h, 3h] (the centre is a point for
    odd n), rotated by `_rotation` (a rotated cube still covers the support ball); points outside
    the support (W = 0) are dropped.
    """
    if n_quadrature < 3:
        raise ValueError(f"n_quadrature must be >= 3, got {n_quadrature}")
    cut = SUPPORT * h
    g = (np.arange(n_quadrature) + 0.5) / n_quadrature * 2.0 * cut - cut
    mesh = np.meshgrid(*([g] * dim), indexing="ij")
    offsets = np.stack([m.ravel() for m in mesh], axis=-1)
    if rotate:
        offsets = offsets @ _rotation(dim).T
    r = np.linalg.norm(offsets, axis=-1)
    with jax.ensure_compile_time_eval():  # concrete even when called under jit
        w = np.asarray(QuinticKernel(dim, h).w(r), dtype=np.float64)
    keep = w > 0
    offsets, w = offsets[keep], w[keep]
    return offsets, w / w.sum()


def kernel_smoothed_force(
    force_fn: ForceFn,
    h: float,
    dim: int,
    box: tuple[float, ...],
    periodic: tuple[bool, ...],
    n_quadrature: int | None = None,
    *,
    origin: tuple[float, ...] | None = None,
    rotate: bool = True,
) -> ForceFn:
    """Route (ii): f_s(r) = ∫ W(|r - r'|, h) f(r') dr' ≈ Σ_q w_q f(r + δ_q), for any force function.

    `force_fn` maps (..., dim) -> (..., dim). The quadrature is fixed (`quadrature_lattice`), its
    weights sum to 1, so a constant force is returned unchanged to round-off. On periodic axes the
    sample points r + δ are wrapped into [origin, origin + box) (the minimum image of the offset);
    on the others they are not. For the smoothing of N(0, σ²) pass h = kernel_h_for_sigma(σ, dim).
    Jittable and vmappable over positions; cost P force evaluations per position (P ≈ 1300 in 2D
    and 4900 in 3D at the default n_quadrature).
    """
    n = DEFAULT_N_QUADRATURE[dim] if n_quadrature is None else int(n_quadrature)
    offsets, weights = quadrature_lattice(float(h), dim, n, rotate)
    box_a = np.asarray(box, dtype=np.float64)[:dim]
    origin_a = np.zeros(dim) if origin is None else np.asarray(origin, dtype=np.float64)[:dim]
    wrap = np.asarray(periodic, dtype=bool)[:dim]

    def smoothed(r):
        dtype = r.dtype
        pts = r[..., None, :] + jnp.asarray(offsets, dtype=dtype)  # (..., P, dim)
        lo, length = jnp.asarray(origin_a, dtype=dtype), jnp.asarray(box_a, dtype=dtype)
        pts = jnp.where(jnp.asarray(wrap), lo + jnp.mod(pts - lo, length), pts)
        f = force_fn(pts)  # (..., P, dim)
        return jnp.einsum("...pd,p->...d", f, jnp.asarray(weights, dtype=dtype)).astype(dtype)

    return smoothed


# ---- the treatment ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForceTreatment:
    """The `_g` treatment (or none, `variant == "baseline"`), resolved once. Hashable (jit-static).

    - `subtract_from_target(acc, r_t)`: acc - scale·f_s(r_t), on the un-normalised per-frame target.
    - `add_to_prediction(r_t)`: scale·f_s(r_t), the `external_acc` that `integrate` adds; None for
      the baseline, so `integrate(..., external_acc=None)` runs its unchanged path.
    - `input_feature_fn`: the force given to the model as its `force` input feature.

    Input feature decision: `input_feature = "smoothed"` for `_g`. The model then sees the same
    force f_s that is subtracted from its target and added back at inference, so the residual it
    learns is a function of its inputs everywhere, including the 2σ-wide band around the RPF jumps
    where raw and smoothed differ; and it matches the paper's reported ("ex2") RPF checkpoints,
    for which the authors replaced the dataset force.py by the smoothed function (neuralsph.md §4:
    the current code would feed the raw force, which is what the "ext" runs saw). For DAM the two
    are identical. Set `input_feature = "raw"` (dataclasses.replace) to feed LagrangeBench's raw
    force instead. The baseline feeds the raw force (LagrangeBench), whatever this field says.
    """

    variant: str  # "baseline" | "g"
    scene_name: str | None
    scale: float  # (dt·write_every)², 0 for the baseline
    smoothing: str  # "erf" | "kernel" | "none"
    sigma: float | None  # Gaussian width of the smoothing (None when not smoothed)
    kernel_h: float | None  # quintic h of the kernel route (None otherwise)
    raw_force_fn: ForceFn | None  # the scene's force, (..., dim) -> (..., dim)
    smoothed_force_fn: ForceFn | None  # what is subtracted and added back (= raw when "none")
    input_feature: str = "smoothed"  # "smoothed" | "raw"

    @property
    def active(self) -> bool:
        return self.variant == "g"

    @property
    def input_feature_fn(self) -> ForceFn | None:
        if self.active and self.input_feature == "smoothed":
            return self.smoothed_force_fn
        return self.raw_force_fn

    def external_acc(self, r_t: jax.Array) -> jax.Array:
        """scale·f_s(r_t), (N, dim), per-frame units, in the dtype of r_t."""
        return (self.scale * self.smoothed_force_fn(r_t)).astype(r_t.dtype)

    def subtract_from_target(self, acc: jax.Array, r_t: jax.Array) -> jax.Array:
        """The `_g` target: un-normalised acc (N, dim) minus scale·f_s at the most recent position r_t."""
        if not self.active:
            return acc
        return (acc - self.external_acc(r_t)).astype(acc.dtype)

    def subtract_from_normalized_target(self, target: jax.Array, r_t: jax.Array, stats) -> jax.Array:
        """The same on `target_acceleration`'s output: (a - mean)/std - scale·f_s/std, stats unchanged."""
        if not self.active:
            return target
        return (target - self.external_acc(r_t) / stats.acc_std).astype(target.dtype)

    def add_to_prediction(self, r_t: jax.Array) -> jax.Array | None:
        """`external_acc` for `integrate` at the most recent position r_t; None for the baseline."""
        if not self.active:
            return None
        return self.external_acc(r_t)


def resolve_force_treatment(
    scene: Scene | None,
    metadata: dict[str, Any],
    variant: str = "baseline",
    smoothing: str | None = None,
    noise_std: float = DEFAULT_NOISE_STD,
    *,
    sigma: float | None = None,
    n_quadrature: int | None = None,
    input_feature: str = "smoothed",
) -> ForceTreatment:
    """Resolve the treatment of a dataset for `variant` "baseline" (none) or "g".

    smoothing: None picks "erf" for the RPF step and "none" for constant gravity (DAM), where every
    smoothing returns the constant ("erf" is then the identity: the convolution of a constant).
    "kernel" is route (ii) with h = kernel_h_for_sigma(σ, dim). σ = smoothing_sigma(metadata,
    noise_std) unless `sigma` is given (the authors' code hard-codes 0.025 / 0.05).
    """
    if variant not in MODEL_VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {MODEL_VARIANTS}")
    if smoothing is not None and smoothing not in SMOOTHINGS:
        raise ValueError(f"unknown smoothing {smoothing!r}; choose one of {SMOOTHINGS}")
    if input_feature not in INPUT_FEATURES:
        raise ValueError(f"unknown input_feature {input_feature!r}; choose one of {INPUT_FEATURES}")
    if scene is None:
        scene = scene_from_metadata(metadata)
    raw = scene.force_fn(jnp) if scene is not None and scene.has_external_force else None
    name = scene.name if scene is not None else None

    if variant == "baseline":
        return ForceTreatment("baseline", name, 0.0, "none", None, None, raw, raw, input_feature)

    if raw is None:
        with_force = ", ".join(s.name for s in SCENES.values() if s.has_external_force)
        what = f"scene {name}" if name else f"dataset (case {metadata.get('case')!r}, dim {metadata.get('dim')})"
        raise ValueError(
            f"variant 'g' subtracts the external force, but {what} has no external force; "
            f"the scenes with one are: {with_force}. Use variant 'baseline' for {name or 'this dataset'}."
        )

    dim = scene.dim
    if smoothing is None:
        smoothing = "erf" if scene.force == "rpf_step" else "none"
    sig = kernel_h = None
    if smoothing == "none":
        smoothed = raw
    else:
        sig = float(sigma) if sigma is not None else smoothing_sigma(metadata, noise_std)
        if smoothing == "erf":
            if scene.force == "rpf_step":
                smoothed = rpf_erf_force(sig, dim, scene.g_ext_magnitude)
            elif scene.force == "gravity":
                smoothed = raw  # the Gaussian convolution of a constant is the constant
            else:
                raise ValueError(f"no analytical smoothing for force {scene.force!r} of {name}; use smoothing='kernel'")
        else:
            kernel_h = kernel_h_for_sigma(sig, dim)
            smoothed = kernel_smoothed_force(
                raw,
                kernel_h,
                dim,
                tuple(box_size(metadata)[:dim]),
                scene.periodic,
                n_quadrature,
                origin=tuple(np.asarray(metadata["bounds"], dtype=np.float64)[:dim, 0]),
            )
    return ForceTreatment("g", name, force_scale(metadata), smoothing, sig, kernel_h, raw, smoothed, input_feature)
