"""Settings of the longitudinal MPC and of its obstacle contingencies (docs/design.md, 'Speed and
braking').

With ``ControllerConfig.longitudinal = True`` the MPC plans the speed as well as the steer: its
state gains the speed ``ux`` and the progress ``s``, its input the longitudinal force ``fx``.
:class:`LongitudinalConfig` holds the force limits, the brake split and the costs of that
extension; :class:`PopOut` and :class:`LeadBraking` are the two obstacle contingencies a
:class:`cmpc.config.controller.Contingency` may carry beside its friction.
"""

from __future__ import annotations

from dataclasses import dataclass

from cmpc.checks import check_real

__all__ = ["LongitudinalConfig", "PopOut", "LeadBraking"]


_FLAGS = ("standstill_rows_off", "friction_coupling")
# [m] the largest clearance kept from an obstacle or a pop-out region: one wider than any road
# makes every region a wall
MAX_CLEARANCE = 10.0


@dataclass(frozen=True)
class LongitudinalConfig:
    """Force limits, brake split and costs of the longitudinal MPC.

    The force limits are given as accelerations so that one setting fits any vehicle: the
    bounds of ``fx`` are ``mass * drive_accel_max`` and ``-mass * brake_accel_max``, its slew
    ``mass * jerk_max`` per second. Drive acts on the front axle; braking is split
    ``brake_front_fraction`` front, the rest rear.

    Attributes
    ----------
    drive_accel_max : float
        Engine limit as an acceleration [m/s^2] (> 0).
    brake_accel_max : float
        Brake limit as a deceleration [m/s^2] (> 0); the friction limits it further.
    jerk_max : float
        Slew bound of ``fx / mass`` [m/s^3] (> 0).
    brake_front_fraction : float
        Share of the braking force on the front axle, in [0, 1].
    q_ux : float
        Nominal speed-tracking weight on ``(ux - ux_des(s))^2`` [1/(m/s)^2] (>= 0).
    r_jerk : float
        Weight on ``((fx^k - fx^(k-1)) / (mass g))^2`` per stage, every trajectory (> 0).
    obstacle_clearance : float
        Clearance kept from an obstacle the nominal trajectory sees in the road [m] (>= 0).
    w_obstacle : float
        Price of the obstacle and gap slack [1/m] (> 0).
    r_prox_force : float
        Proximal term on the contingencies' first ``Weights.prox_stages`` forces,
        ``r (fxs - fxs_lin)^2`` with ``fxs = fx / (m g)`` and ``fxs_lin`` the force the stages
        were linearized about (>= 0; 0: none). See docs/design.md, "Speed and braking".
    r_prox_shared : float
        The shared steer's proximal term in this QP, ``r (delta^0 - delta_lin^0)^2`` on each
        contingency as ``Weights.r_prox_shared`` in the steering-only QP [1/rad^2] (>= 0; 0:
        none). It keeps the value the speed-planning runs were measured with (1e5) where the
        steering-only QP's is 1e6; see docs/design.md, "Steering smoothness".
    q_progress : float
        Price per metre of progress a contingency gives up: ``-q_progress s^N`` in every
        contingency's cost [1/m] (>= 0; 0, the default: none, a contingency is indifferent to
        how far it gets). Keep it below every slack price per metre, so that no row is traded
        for progress. See
        docs/design.md, "Speed and braking", "Why the contingency braked".
    standstill_rows_off : bool
        Leave out the yaw-rate and slip rows at the nodes the previous plan reaches below
        ``SLIP_MIN_SPEED`` (a car at rest does not slide; its slip angles there are quotients of
        the speed floor).
    friction_coupling : bool
        Linearize the front slip band and the rear peak slip in the stage's own force (the
        friction circle: braking shrinks the lateral capacity), not only at the previous plan's
        force.
    """

    drive_accel_max: float = 2.0
    brake_accel_max: float = 8.0
    jerk_max: float = 10.0
    brake_front_fraction: float = 0.6
    q_ux: float = 0.1
    r_jerk: float = 1.0
    obstacle_clearance: float = 0.5
    w_obstacle: float = 5000.0
    r_prox_force: float = 0.0
    r_prox_shared: float = 100000.0
    q_progress: float = 0.0
    standstill_rows_off: bool = True
    friction_coupling: bool = True

    def __post_init__(self) -> None:
        own = "LongitudinalConfig"
        check_real(own, "drive_accel_max", self.drive_accel_max, gt=0, unit="m/s^2")
        check_real(own, "brake_accel_max", self.brake_accel_max, gt=0, unit="m/s^2")
        check_real(own, "jerk_max", self.jerk_max, gt=0, unit="m/s^3")
        check_real(own, "brake_front_fraction", self.brake_front_fraction, ge=0, le=1)
        check_real(own, "q_ux", self.q_ux, ge=0)
        check_real(own, "r_jerk", self.r_jerk, gt=0)
        check_real(own, "obstacle_clearance", self.obstacle_clearance, ge=0, le=MAX_CLEARANCE, unit="m")
        check_real(own, "w_obstacle", self.w_obstacle, gt=0)
        check_real(own, "r_prox_force", self.r_prox_force, ge=0)
        check_real(own, "r_prox_shared", self.r_prox_shared, ge=0)
        check_real(own, "q_progress", self.q_progress, ge=0)
        for name in _FLAGS:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{own}.{name} must be true or false, got {getattr(self, name)!r}")
        for name in self.__dataclass_fields__:
            if name not in _FLAGS:
                object.__setattr__(self, name, float(getattr(self, name)))


@dataclass(frozen=True)
class PopOut:
    """A region an obstacle (a pedestrian) may occupy from a time on: the pop-out contingency.

    The region is a box in path coordinates. Without ``speed`` the contingency assumes it
    occupied, whole, from ``t_active`` (scenario time) on. With ``speed`` the obstacle enters it
    from ``from_side`` at that lateral speed, and the contingency assumes it steps out now (at
    ``max(t, t_active)``, ``t`` the step's time): ``tau`` seconds later it occupies ``[e_min,
    min(e_max, e_min + speed tau)]`` (from the right; from the left the mirror, ``[max(e_min,
    e_max - speed tau), e_max]``), nothing before. The contingency must either stop before the
    occupied part or pass beside it, keeping ``clearance`` between the car's body and it
    (docs/design.md, "Pass or stop").

    Attributes
    ----------
    s_start, s_end : float
        Progress range of the region [m], ``s_start < s_end``.
    e_min, e_max : float
        Lateral range of the region [m], ``e_min < e_max`` (positive left).
    t_active : float
        Scenario time from which the region may be occupied [s] (>= 0).
    clearance : float
        Distance kept between the body and the region [m] (>= 0).
    speed : float or None
        Lateral speed of the obstacle entering the region [m/s] (> 0); None: the whole region
        at once.
    from_side : {"right", "left"}
        The side it enters from: ``"right"`` at ``e_min``, moving toward ``e_max``; ``"left"``
        the reverse. Used only with ``speed``.
    """

    s_start: float
    s_end: float
    e_min: float
    e_max: float
    t_active: float = 0.0
    clearance: float = 0.5
    speed: float | None = None
    from_side: str = "right"

    def __post_init__(self) -> None:
        own = "PopOut"
        for name in ("s_start", "s_end", "e_min", "e_max"):
            object.__setattr__(self, name, check_real(own, name, getattr(self, name), unit="m"))
        if not self.s_start < self.s_end:
            raise ValueError(f"PopOut needs s_start < s_end, got {self.s_start:g} and {self.s_end:g}")
        if not self.e_min < self.e_max:
            raise ValueError(f"PopOut needs e_min < e_max, got {self.e_min:g} and {self.e_max:g}")
        object.__setattr__(self, "t_active", check_real(own, "t_active", self.t_active, ge=0, unit="s"))
        object.__setattr__(self, "clearance", check_real(own, "clearance", self.clearance, ge=0, le=MAX_CLEARANCE,
                                                         unit="m"))
        if self.speed is not None:
            object.__setattr__(self, "speed", check_real(own, "speed", self.speed, gt=0, unit="m/s"))
        if self.from_side not in ("right", "left"):
            raise ValueError(f"PopOut.from_side must be 'right' or 'left', got {self.from_side!r}")


@dataclass(frozen=True)
class LeadBraking:
    """The lead-vehicle contingency: the car ahead brakes at ``decel`` from now on.

    Attributes
    ----------
    decel : float
        The lead's assumed maximum deceleration [m/s^2] (> 0).
    gap : float
        Bumper-to-bumper distance kept behind the lead [m] (>= 0).
    """

    decel: float
    gap: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "decel", check_real("LeadBraking", "decel", self.decel, gt=0, unit="m/s^2"))
        object.__setattr__(self, "gap", check_real("LeadBraking", "gap", self.gap, ge=0, unit="m"))
