"""Quintic spline kernel (Morris 1997) with h = dx and support 3h, as jax-sph and neuralsph use it.

W(q) = sigma [(3-q)^5_+ - 6(2-q)^5_+ + 15(1-q)^5_+],  q = r/h,
sigma_2D = 7/(478 pi h^2), sigma_3D = 3/(359 pi h^3).
The 3D constant is Morris' published 359 (the exact value would be 360): it integrates to 1.0028
and a perfect lattice sums to rho = 1.0028; kept to match the LagrangeBench datasets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp

SUPPORT = 3.0  # in units of h


def quintic_sigma(dim: int, h: float) -> float:
    if dim == 1:
        return 1.0 / (120.0 * h)
    if dim == 2:
        return 7.0 / (478.0 * math.pi * h**2)
    if dim == 3:
        return 3.0 / (359.0 * math.pi * h**3)
    raise ValueError(f"the quintic kernel is defined for dim 1, 2, 3; got {dim}")


@dataclass(frozen=True)
class QuinticKernel:
    dim: int
    h: float

    @property
    def cutoff(self) -> float:
        return SUPPORT * self.h

    def w(self, r):
        q = r / self.h
        s = quintic_sigma(self.dim, self.h)
        return s * (_p5(3.0 - q) - 6.0 * _p5(2.0 - q) + 15.0 * _p5(1.0 - q))

    def grad_w(self, r):
        """dW/dr (<= 0), zero at r = 0 and beyond the support."""
        q = r / self.h
        s = quintic_sigma(self.dim, self.h) / self.h
        return s * (-5.0 * _p4(3.0 - q) + 30.0 * _p4(2.0 - q) - 75.0 * _p4(1.0 - q))


def _p5(x):
    x = jnp.maximum(x, 0.0)
    return x * x * x * x * x


def _p4(x):
    x = jnp.maximum(x, 0.0)
    return x * x * x * x
