"""A-priori speed profile and the longitudinal feedforward-feedback law (docs/design.md, Closed loop).

The MPC steers; the speed is set upstream (paper §III-A, after Funke et al. 2017):
``fx = m ax_des(s) + drag + rolling + K_x (ux_des(s) - ux)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_real
from cmpc.physics.vehicle import VehicleParams

__all__ = ["ConstantSpeed", "SpeedProfile", "longitudinal_force", "DEFAULT_KX"]

DEFAULT_KX = 3000.0  # speed feedback gain [N/(m/s)] (Gerdes-lab form; docs/design.md, Closed loop)


@dataclass(frozen=True)
class ConstantSpeed:
    """Constant target speed ``ux`` [m/s] along the whole path."""

    ux: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "ux", check_real("ConstantSpeed", "ux", self.ux, gt=0, unit="m/s"))

    def ux_des(self, s: ArrayLike) -> np.ndarray:
        """Target speed [m/s] at progress s."""
        return np.full(np.shape(s), float(self.ux))

    def ax_des(self, s: ArrayLike) -> np.ndarray:
        """Target longitudinal acceleration [m/s^2] at progress s."""
        return np.zeros(np.shape(s))


SpeedProfile = ConstantSpeed


def longitudinal_force(
    s: float, ux: float, profile: SpeedProfile, params: VehicleParams, kx: float = DEFAULT_KX
) -> float:
    """Drive force [N] of the feedforward-feedback speed law ``m ax_des + kx (ux_des - ux)``.

    Parameters
    ----------
    s : float
        Progress [m], where the profile is read.
    ux : float
        Measured longitudinal speed [m/s].
    profile : SpeedProfile
        Target speed ``ux_des(s)`` and acceleration ``ax_des(s)``.
    params : VehicleParams
        Supplies the mass.
    kx : float
        Speed feedback gain [N/(m/s)].
    """
    ux_des = float(profile.ux_des(s))
    ff = params.mass * float(profile.ax_des(s))
    resist = params.drag_coeff * ux_des**2 + params.rolling_resistance
    return ff + resist + kx * (ux_des - ux)
