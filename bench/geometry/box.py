"""A dataset's geometry, parsed from its metadata once: dimension, dx, bounds, box, periodicity,
frame time; in physical units and in units of dx (the relaxation's and the density metrics')."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bench.data.metadata import box_size, periodic_axes


@dataclass(frozen=True)
class Geometry:
    """Physical geometry. `periodic` is the scene's (walls where the scene has them), whatever
    periodicity a model's features assume (bench.data.metadata.model_periodicity)."""

    dim: int
    dx: float
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    box: tuple[float, ...]  # upper - lower
    periodic: tuple[bool, ...]
    frame_time: float  # dt * write_every: physical time between stored frames

    @classmethod
    def from_metadata(cls, metadata: dict[str, Any]) -> "Geometry":
        dim = int(metadata["dim"])
        bounds = np.asarray(metadata["bounds"], dtype=np.float64)[:dim]
        return cls(
            dim=dim,
            dx=float(metadata["dx"]),
            lower=tuple(float(v) for v in bounds[:, 0]),
            upper=tuple(float(v) for v in bounds[:, 1]),
            box=tuple(float(b) for b in box_size(metadata)[:dim]),
            periodic=tuple(bool(p) for p in periodic_axes(metadata)[:dim]),
            frame_time=float(metadata["dt"]) * float(metadata["write_every"]),
        )

    def in_dx(self) -> "DxGeometry":
        return DxGeometry(
            dim=self.dim,
            dx=self.dx,
            lower=self.lower,
            box=tuple(b / self.dx for b in self.box),
            periodic=self.periodic,
            frame_time=self.frame_time,
        )


@dataclass(frozen=True)
class DxGeometry:
    """The box in units of dx (h = 1): the relaxation's and the density metrics' frame. Hashable:
    the key of their compiled functions and neighbour lists."""

    dim: int
    dx: float
    lower: tuple[float, ...]  # physical lower bounds
    box: tuple[float, ...]  # box lengths / dx
    periodic: tuple[bool, ...]
    frame_time: float

    @classmethod
    def from_metadata(cls, metadata: dict[str, Any]) -> "DxGeometry":
        return Geometry.from_metadata(metadata).in_dx()

    def to_dx(self, r: jax.Array) -> jax.Array:
        return (r - jnp.asarray(self.lower, r.dtype)) / self.dx

    def from_dx(self, r_hat: jax.Array) -> jax.Array:
        return r_hat * self.dx + jnp.asarray(self.lower, r_hat.dtype)
