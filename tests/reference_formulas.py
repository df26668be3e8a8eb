"""Formulas written out independently of cmpc, for the tests to compare against."""

from __future__ import annotations

import math


def spec_fiala(alpha: float, mu: float, fz: float, c: float) -> float:
    """SPEC §2 Fiala formula (scalar, ``math`` only)."""
    alpha_sl = math.atan(3.0 * mu * fz / c)
    if abs(alpha) >= alpha_sl:
        return -mu * fz * math.copysign(1.0, alpha)
    t = math.tan(alpha)
    return -c * t + c**2 / (3.0 * mu * fz) * abs(t) * t - c**3 / (27.0 * mu**2 * fz**2) * t**3
