"""LagrangeBench's preprocessing as pure jax functions: its `case_setup` features, normalisation,
targets and integration.

Everything works per frame (dt = 1 between stored frames): velocities are position differences,
accelerations differences of those. All displacements and shifts go through
`bench.sph.space.box_space`, which applies the minimum image only along periodic axes (LagrangeBench
makes every axis periodic as soon as one is; walled axes of our scenes are not wrapped).

- `normalization_stats`: the metadata statistics, optionally isotropic, inflated by the training noise.
- `build_features`: the node and edge features of `physical_feature_builder`.
- `target_acceleration` / `integrate`: the normalised target and its semi-implicit Euler inverse.

Outputs are cast to the dtype of the positions given, so float32 inputs give float32 features even
when jax_enable_x64 is on (the box and statistics would otherwise promote them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bench.data.metadata import box_size, periodic_axes
from bench.particle_types import KINEMATIC_TYPES
from bench.scenes import N_WALL_LAYERS
from bench.sph.space import box_space

DEFAULT_INPUT_SEQ_LENGTH = 6
WALL_DISTANCES = ("bounds", "wall_layer")


# ---- normalisation -------------------------------------------------------------------------------
class NormalizationStats(NamedTuple):
    """Per-axis statistics (dim,), std already inflated by the training noise. A pytree (jit-safe)."""

    acc_mean: jax.Array
    acc_std: jax.Array
    vel_mean: jax.Array
    vel_std: jax.Array


def normalization_stats(
    metadata: dict[str, Any], noise_std: float = 0.0, isotropic: bool = False
) -> NormalizationStats:
    """`get_dataset_stats`: std' = sqrt(std² + noise_std²), means unchanged.

    isotropic (SEGNN/EGNN/PaiNN): mean over dims, std = sqrt(mean over dims of std²), broadcast to
    every dim; applied before the noise inflation.
    """
    dim = metadata["dim"]
    out = {}
    for name in ("acc", "vel"):
        mean = np.asarray(metadata[f"{name}_mean"], dtype=np.float64)[:dim]
        std = np.asarray(metadata[f"{name}_std"], dtype=np.float64)[:dim]
        if isotropic:
            mean = np.full(dim, mean.mean())
            std = np.full(dim, np.sqrt(np.mean(std**2)))
        std = np.sqrt(std**2 + float(noise_std) ** 2)
        out[f"{name}_mean"], out[f"{name}_std"] = jnp.asarray(mean), jnp.asarray(std)
    return NormalizationStats(**out)


# ---- resolved configuration ------------------------------------------------------------------------
@dataclass(frozen=True)
class FeatureConfig:
    """What `build_features` needs, resolved once from the metadata. Hashable: usable as a static jit argument."""

    box: tuple[float, ...]
    periodic: tuple[bool, ...]
    bounds_lo: tuple[float, ...]
    bounds_hi: tuple[float, ...]
    connectivity_radius: float
    magnitude_features: bool = False
    # the `bound` feature: distance to (bounds_lo + bound_inset, bounds_hi - bound_inset) over the
    # connectivity radius, clipped to [-1, bound_reach]; (0, 1) is LagrangeBench's
    bound_inset: float = 0.0
    bound_reach: float = 1.0
    force_fn: Callable | None = None  # f(r) for one position (dim,) -> (dim,); vmapped over particles
    input_seq_length: int = DEFAULT_INPUT_SEQ_LENGTH

    @property
    def dim(self) -> int:
        return len(self.box)

    @property
    def non_periodic_axes(self) -> tuple[int, ...]:
        return tuple(a for a, p in enumerate(self.periodic) if not p)

    def space(self) -> tuple[Callable, Callable]:
        """(displacement, shift) of this box: minimum image along the periodic axes only."""
        return box_space(self.box, self.periodic)


def feature_config(
    metadata: dict[str, Any],
    scene=None,
    magnitude_features: bool = False,
    force_fn: Callable | None = None,
    *,
    input_seq_length: int = DEFAULT_INPUT_SEQ_LENGTH,
    periodic: tuple[bool, ...] | None = None,
    wall_distance: str = "bounds",
    wall_distance_reach: float = 1.0,
) -> FeatureConfig:
    """Resolve a FeatureConfig from metadata (periodicity via `periodic_axes`, so walled scenes are
    not wrapped, unless `periodic` says otherwise: bench.data.metadata.model_periodicity).

    `wall_distance` says where the `bound` feature measures from: "bounds", the dataset's bounds,
    clipped at one connectivity radius (LagrangeBench); "wall_layer", the stored wall layer,
    (N_WALL_LAYERS - 0.5) dx inside the bounds, clipped at `wall_distance_reach` radii. The bounds
    enclose the solver's three wall layers, 2.5 dx beyond the one stored layer, farther than a
    radius (1.45 dx in every walled scene), so under "bounds" every fluid particle inside the walls
    reads 1 on every axis: the feature tells a model nothing until fluid has passed through the wall.

    The force feature uses `force_fn` when given, else the scene's force (`scene.force_fn(jnp)`) when a
    scene with an external force is passed; with neither there is no force feature.
    """
    dim = metadata["dim"]
    bounds = np.asarray(metadata["bounds"], dtype=np.float64)[:dim]
    if force_fn is None and scene is not None and scene.has_external_force:
        force_fn = scene.force_fn(xp=jnp)
    if wall_distance not in WALL_DISTANCES:
        raise ValueError(f"wall_distance must be one of {', '.join(WALL_DISTANCES)}, got {wall_distance!r}")
    if not wall_distance_reach >= 1.0:
        raise ValueError(f"wall_distance_reach must be >= 1 connectivity radius, got {wall_distance_reach!r}")
    inset, reach = 0.0, 1.0
    if wall_distance == "wall_layer":
        if "dx" not in metadata:
            raise ValueError("wall_distance 'wall_layer' needs the dataset's particle spacing: metadata has no 'dx'")
        inset, reach = (N_WALL_LAYERS - 0.5) * float(metadata["dx"]), float(wall_distance_reach)
    return FeatureConfig(
        box=tuple(float(b) for b in box_size(metadata)[:dim]),
        periodic=tuple(bool(p) for p in (periodic if periodic is not None else periodic_axes(metadata))[:dim]),
        bounds_lo=tuple(float(b) for b in bounds[:, 0]),
        bounds_hi=tuple(float(b) for b in bounds[:, 1]),
        connectivity_radius=float(metadata["default_connectivity_radius"]),
        magnitude_features=bool(magnitude_features),
        force_fn=force_fn,
        input_seq_length=int(input_seq_length),
        bound_inset=inset,
        bound_reach=reach,
    )


# ---- noise -----------------------------------------------------------------------------------------
def kinematic_mask(particle_type: jax.Array) -> jax.Array:
    """True for particles whose motion is prescribed (padding, solid and moving walls)."""
    return jnp.isin(particle_type, jnp.asarray(KINEMATIC_TYPES))


# ---- features --------------------------------------------------------------------------------------
def _safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """Euclidean norm with gradient 0 at 0 (jax-md's safe sqrt), so self-edges do not give NaN gradients."""
    d2 = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    positive = d2 > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)


def build_features(
    positions: jax.Array,
    particle_type: jax.Array,
    senders: jax.Array,
    receivers: jax.Array,
    stats: NormalizationStats,
    config: FeatureConfig,
) -> dict[str, jax.Array]:
    """`physical_feature_builder` on the input window positions[:, :isl] (N, isl, dim).

    Keys: vel_hist (N, (isl-1)·dim), vel_mag (N, isl-1) if config.magnitude_features,
    bound (N, 2k) for k > 0 non-periodic axes, force (N, dim) if config.force_fn,
    rel_disp (E, dim), rel_dist (E, 1), senders, receivers (E,).
    `particle_type` is not a feature (the model embeds it); it is taken for LagrangeBench's call shape.
    Padding edges carry index N: their gathers are clamped and their rel_disp/rel_dist are 0.
    """
    del particle_type
    isl = config.input_seq_length
    if positions.shape[1] < isl:
        raise ValueError(f"positions hold {positions.shape[1]} frames, the input window is {isl}")
    dtype = positions.dtype
    x = positions[:, :isl]
    n = x.shape[0]
    displacement, _ = config.space()
    r = config.connectivity_radius
    last = x[:, -1]
    features: dict[str, jax.Array] = {}

    vel = displacement(x[:, 1:], x[:, :-1])  # (N, isl-1, dim), v_k = disp(x_{k+1}, x_k)
    vel = (vel - stats.vel_mean) / stats.vel_std
    features["vel_hist"] = vel.reshape(n, -1).astype(dtype)  # time-major [v0x, v0y, v1x, ...]
    if config.magnitude_features:
        features["vel_mag"] = _safe_norm(vel).astype(dtype)

    # LagrangeBench adds `bound` (all axes) only when no axis is periodic; we add it for every
    # non-periodic axis, so LDC3D (walls on x, y, periodic z) gets the x and y distances. With no
    # periodic axis the layout [x-lo (all axes), hi-x (all axes)] is LagrangeBench's.
    axes = list(config.non_periodic_axes)
    if axes:
        lo = jnp.asarray(config.bounds_lo)[jnp.asarray(axes)] + config.bound_inset
        hi = jnp.asarray(config.bounds_hi)[jnp.asarray(axes)] - config.bound_inset
        xa = last[:, axes]
        bound = jnp.concatenate([xa - lo, hi - xa], axis=1) / r
        features["bound"] = jnp.clip(bound, -1.0, config.bound_reach).astype(dtype)

    if config.force_fn is not None:
        features["force"] = jax.vmap(config.force_fn)(last).astype(dtype)

    senders = jnp.asarray(senders)
    receivers = jnp.asarray(receivers)
    valid = (senders < n) & (receivers < n)
    x_s = jnp.take(last, senders, axis=0, mode="clip")
    x_r = jnp.take(last, receivers, axis=0, mode="clip")
    rel_disp = jnp.where(valid[:, None], displacement(x_r, x_s) / r, 0.0)
    features["rel_disp"] = rel_disp.astype(dtype)
    features["rel_dist"] = _safe_norm(rel_disp, keepdims=True).astype(dtype)
    features["senders"] = senders
    features["receivers"] = receivers
    return features


# ---- targets and integration ---------------------------------------------------------------------
def target_acceleration(
    positions: jax.Array,
    stats: NormalizationStats,
    displacement: Callable,
    input_seq_length: int = DEFAULT_INPUT_SEQ_LENGTH,
    unroll=0,
) -> jax.Array:
    """`_compute_target`'s acc: frames p0, p1, p2 = positions[:, isl-2+u : isl+1+u] (N, 3, dim),
    acc = disp(p2, p1) - disp(p1, p0), normalised (acc - acc_mean)/acc_std'. `unroll` may be traced.

    For a `_g` variant, subtract (dt·write_every)² f(r) from the frames' acceleration before
    normalising; `integrate(..., external_acc=...)` adds it back.
    """
    p = jax.lax.dynamic_slice_in_dim(positions, input_seq_length - 2 + unroll, 3, axis=1)
    acc = displacement(p[:, 2], p[:, 1]) - displacement(p[:, 1], p[:, 0])
    return ((acc - stats.acc_mean) / stats.acc_std).astype(positions.dtype)


def integrate(
    normalized_acc: jax.Array,
    positions_window: jax.Array,
    stats: NormalizationStats,
    displacement: Callable,
    shift: Callable,
    external_acc: jax.Array | None = None,
) -> jax.Array:
    """`integrate_fn`, semi-implicit Euler with dt = 1 frame: the next positions (N, dim).

    a = acc_mean + normalized_acc·acc_std' (+ external_acc, per-frame units: (dt·write_every)² f(r)),
    v = disp(x_t, x_{t-1}) + a, x_{t+1} = shift(x_t, v); x_t, x_{t-1} are the window's last two frames.
    """
    x_t, x_prev = positions_window[:, -1], positions_window[:, -2]
    acc = stats.acc_mean + normalized_acc * stats.acc_std
    if external_acc is not None:
        acc = acc + external_acc
    vel = displacement(x_t, x_prev) + acc
    return shift(x_t, vel).astype(positions_window.dtype)
