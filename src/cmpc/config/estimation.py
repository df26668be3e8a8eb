"""Settings of the online friction estimator and of the sensors it reads (docs/design.md,
'Friction estimation')."""

from __future__ import annotations

from dataclasses import dataclass

from cmpc.checks import check_int, check_real

__all__ = ["EstimatorConfig"]


@dataclass(frozen=True)
class EstimatorConfig:
    """The friction estimator: its sensors' noise, its filter and its detection rule.

    The sensors measure ``ux, uy, r`` (an inertial navigation system), the lateral and
    longitudinal accelerations and the road-wheel steer, each with zero-mean Gaussian noise of
    the given standard deviation, drawn from ``numpy.random.default_rng(seed)``. The defaults are
    of the order of a GPS-aided inertial system and a steering encoder.

    Detection: low friction is declared when the one-sided probability that the friction is
    below ``low_fraction * nominal_mu`` exceeds ``p_detect`` on ``n_detect`` control steps in a
    row; it is withdrawn when that probability falls below ``1 - p_detect`` on ``n_detect`` steps
    in a row, or when ``hold_s`` has passed since the last step that said "low" (a tire that
    carries no lateral force says nothing about the friction).
    """

    noise_ux: float = 0.02  # [m/s]
    noise_uy: float = 0.01  # [m/s]
    noise_r: float = 0.002  # [rad/s]
    noise_ax: float = 0.05  # [m/s^2]
    noise_ay: float = 0.05  # [m/s^2]
    noise_delta: float = 0.001  # [rad]
    seed: int = 0
    filter_tau: float = 0.1  # [s] first-order low-pass of the axle forces and slips
    low_fraction: float = 0.7  # "low friction": below this share of the nominal friction
    p_detect: float = 0.999  # probability that says "low" (and 1 - p_detect: "not low")
    n_detect: int = 5  # control steps in a row
    hold_s: float = 1.0  # [s] a detection lapses this long after its last evidence

    def __post_init__(self) -> None:
        own = "EstimatorConfig"
        for name in ("noise_ux", "noise_uy", "noise_r", "noise_ax", "noise_ay", "noise_delta"):
            check_real(own, name, getattr(self, name), ge=0)
        check_int(own, "seed", self.seed, ge=0)
        check_real(own, "filter_tau", self.filter_tau, ge=0, unit="s")
        check_real(own, "low_fraction", self.low_fraction, gt=0, lt=1)
        check_real(own, "p_detect", self.p_detect, gt=0.5, lt=1)
        check_int(own, "n_detect", self.n_detect, ge=1)
        check_real(own, "hold_s", self.hold_s, gt=0, unit="s")
