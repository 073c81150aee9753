"""Linear equation of state (Tait with gamma = 1): p = c0^2 (rho - rho0) + p_bg."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LinearEoS:
    c0: float
    rho0: float = 1.0
    p_bg: float = 0.0

    @property
    def p_ref(self) -> float:
        return self.rho0 * self.c0**2

    def pressure(self, rho):
        return self.c0**2 * (rho - self.rho0) + self.p_bg

    def density(self, p):
        return self.rho0 + (p - self.p_bg) / self.c0**2

    @property
    def transport_background_pressure(self) -> float:
        """p(rho = 0) = p_bg - p_ref (< 0): the pressure that drives the transport velocity (Adami 2013)."""
        return self.pressure(0.0)
