"""What a closed-loop run is set up with: the plant step, the duration, the initial offsets."""

from __future__ import annotations

from dataclasses import dataclass

from cmpc.checks import check_int, check_real

__all__ = ["CONTROLLER_KINDS", "SimConfig"]


CONTROLLER_KINDS = ("dmpc", "cmpc")


@dataclass(frozen=True)
class SimConfig:
    """Closed-loop simulation settings."""

    dt_plant: float = 0.002  # RK4 step of the plant [s]
    t_max: float | None = None  # [s]; None: 1.5 x (path length / speed) + 5 s
    actuator_tau: float = 0.0  # first-order steering lag [s]; 0 = none (the rate limit always applies)
    plan_every: int = 10  # keep the plans of every n-th control step (0: none)
    e0: float = 0.0  # initial lateral error [m]
    dpsi0: float = 0.0  # initial heading error [rad]
    ux0: float | None = None  # initial longitudinal speed [m/s]; None: the target speed at the start
    uy0: float = 0.0  # initial lateral speed [m/s]
    r0: float = 0.0  # initial yaw rate [rad/s]

    def __post_init__(self) -> None:
        check_real("SimConfig", "dt_plant", self.dt_plant, gt=0, le=0.01, unit="s")
        if self.t_max is not None:
            check_real("SimConfig", "t_max", self.t_max, gt=0, unit="s")
        check_real("SimConfig", "actuator_tau", self.actuator_tau, ge=0, unit="s")
        check_int("SimConfig", "plan_every", self.plan_every, ge=0)
        if self.ux0 is not None:
            check_real("SimConfig", "ux0", self.ux0, gt=0, unit="m/s")
        for name in ("e0", "dpsi0", "uy0", "r0"):
            check_real("SimConfig", name, getattr(self, name))
