"""Density snapshots of a rollout, as the paper's Figures 1 and 5: particles coloured by rho/rho_ref.

rho is the raw summation density (quintic kernel, h = dx, cutoff 3 dx, no threshold), so free
surfaces show as under-dense; the colour bar marks the 0.98-1.02 band that the relaxation's
threshold treats as "physical". 3D scenes show the slab |z - z_mid| < dx.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from bench.geometry.box import DxGeometry
from bench.geometry.dx_lists import cell_list_fns
from bench.metrics.density import density_and_gradient
from bench.sph.space import box_space

BAND = (0.98, 1.02)
_density_jit = jax.jit(density_and_gradient, static_argnums=2)  # one compilation, not one per operation


@functools.lru_cache(maxsize=16)
def _density_fns(geometry: DxGeometry):
    """The displacement and the cell list of one geometry, built once: `_density_jit` keys its
    compilation on the displacement function, so a fresh one per frame would compile every frame."""
    disp, _ = box_space(geometry.box, geometry.periodic)
    return disp, cell_list_fns(geometry)


def particle_density(frame: np.ndarray, metadata: dict[str, Any]) -> np.ndarray:
    geometry = DxGeometry.from_metadata(metadata)
    disp, lists = _density_fns(geometry)
    r_hat = geometry.to_dx(jnp.asarray(frame, jnp.float64 if frame.dtype == np.float64 else jnp.float32))
    nbrs = lists.allocate(r_hat)
    rho, _ = _density_jit(r_hat, nbrs.idx, disp)
    return np.asarray(rho)


def render_density(
    frames: Sequence[np.ndarray], titles: Sequence[str], metadata: dict[str, Any], out: str | Path, suptitle: str = ""
) -> Path:
    """One panel per frame (N, dim); writes a PNG to `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dim = int(metadata["dim"])
    dx = float(metadata["dx"])
    bounds = np.asarray(metadata["bounds"], float)[:dim]
    n = len(frames)
    aspect = (bounds[1, 1] - bounds[1, 0]) / (bounds[0, 1] - bounds[0, 0])
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n + 1.0, 3.2 * aspect + 0.6), squeeze=False)
    norm = matplotlib.colors.TwoSlopeNorm(vcenter=1.0, vmin=0.94, vmax=1.06)
    sc = None
    for ax, frame, title in zip(axes[0], frames, titles):
        frame = np.asarray(frame)
        ok = np.isfinite(frame).all(axis=1)
        rho = np.full(len(frame), np.nan)
        if ok.all():
            rho = particle_density(frame, metadata)
        pts = frame
        if dim == 3:
            zmid = bounds[2].mean()
            keep = np.abs(frame[:, 2] - zmid) < dx
            pts, rho = frame[keep], rho[keep]
        size = max(0.5, 12000.0 / max(len(pts), 1))
        sc = ax.scatter(pts[:, 0], pts[:, 1], c=rho, s=size, cmap="RdBu_r", norm=norm, linewidths=0)
        ax.set_xlim(*bounds[0])
        ax.set_ylim(*bounds[1])
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    cb = fig.colorbar(sc, ax=axes[0].tolist(), shrink=0.85)
    cb.set_label(r"$\rho/\rho_{ref}$")
    cb.ax.axhspan(*BAND, color="k", alpha=0.15)
    cb.ax.axhline(BAND[0], color="k", lw=0.8)
    cb.ax.axhline(BAND[1], color="k", lw=0.8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out
