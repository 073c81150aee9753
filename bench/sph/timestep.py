"""The SPH time step: convective (CFL), viscous and body-force limits, and a check of a given dt."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TimeStepLimits:
    convective: float
    viscous: float
    body_force: float

    @property
    def dt(self) -> float:
        return min(self.convective, self.viscous, self.body_force)

    def binding(self) -> str:
        return min(
            ("convective", self.convective),
            ("viscous", self.viscous),
            ("body force", self.body_force),
            key=lambda x: x[1],
        )[0]


def time_step_limits(h: float, c0: float, u_max: float, viscosity: float, g: float) -> TimeStepLimits:
    """dt <= min(0.25 h / (c0 + u_max), 0.125 h^2 / nu, 0.25 sqrt(h / |g|)) (validation.md "Always").

    jax-sph uses 0.25 for the viscous limit too; 0.125 is the stricter textbook value.
    """
    return TimeStepLimits(
        convective=0.25 * h / (c0 + u_max),
        viscous=0.125 * h * h / viscosity if viscosity > 0 else math.inf,
        body_force=0.25 * math.sqrt(h / g) if g > 0 else math.inf,
    )


class TimeStepError(ValueError):
    pass


def check_time_step(dt: float, limits: TimeStepLimits, what: str = "dt") -> None:
    """Refuse a dt above the stability limit, naming the binding criterion and the largest stable dt."""
    if not (dt > 0 and math.isfinite(dt)):
        raise TimeStepError(f"{what} must be a positive number, got {dt!r}")
    if dt > limits.dt * (1 + 1e-9):
        raise TimeStepError(
            f"{what} = {dt:.4g} exceeds the stable SPH step {limits.dt:.4g} (binding: {limits.binding()} limit; "
            f"convective {limits.convective:.4g}, viscous {limits.viscous:.4g}, body force {limits.body_force:.4g}); "
            f"use dt <= {limits.dt:.4g}, i.e. a larger write_every for the same frame spacing"
        )
