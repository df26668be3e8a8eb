"""Fault injection settings: sensor noise and dropouts, actuator delay, solver failures."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from cmpc.checks import is_int, is_real
from cmpc.physics.vehicle import STATE_NAMES

__all__ = ["FAULT_KINDS", "MAX_ACTUATOR_DELAY", "FaultConfig", "delay_steps"]


# Keys of ``metrics["faults_injected"]``: control steps on which each fault was injected.
FAULT_KINDS = (
    "solver_fail",
    "iteration_cap",
    "nan",
    "jump",
    "noise",
    "actuator_delay",
    "friction_scale",
)


MAX_ACTUATOR_DELAY = 1.0  # [s] longest steering delay accepted (bounds the FIFO)


_NX = len(STATE_NAMES)  # plant state [s, e, dpsi, ux, uy, r]


def _steps(name: str, value: object) -> tuple[int, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"FaultConfig.{name} must be a sequence of control-step indices, got {value!r}")
    out = tuple(value)
    for k in out:
        if not is_int(k) or k < 0:
            raise ValueError(f"FaultConfig.{name} must hold integers >= 0, got {k!r}")
    out = tuple(int(k) for k in out)
    if len(set(out)) != len(out):
        dup = next(k for k in out if out.count(k) > 1)
        raise ValueError(f"FaultConfig.{name} lists step {dup} more than once")
    return tuple(sorted(out))


def _vector6(name: str, value: object, *, nonnegative: bool) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"FaultConfig.{name} must be 6 numbers [s, e, dpsi, ux, uy, r], got {value!r}")
    out = tuple(value)
    if len(out) != _NX:
        raise ValueError(f"FaultConfig.{name} must have 6 entries [s, e, dpsi, ux, uy, r], got {len(out)}")
    for v in out:
        if not is_real(v) or not math.isfinite(v) or (nonnegative and v < 0):
            need = "finite numbers >= 0" if nonnegative else "finite numbers"
            raise ValueError(f"FaultConfig.{name} must hold {need}, got {v!r}")
    return tuple(float(v) for v in out)


@dataclass(frozen=True)
class FaultConfig:
    """Faults one closed-loop run injects (the default injects none).

    Attributes
    ----------
    solver_fail_steps : tuple of int
        Control steps whose QP solve is forced to fail (status ``FAILED``).
    iteration_cap : int or None
        Iteration limit of the backend (its ``max_iter``) on the capped steps; a solve that needs
        more returns ``MAX_ITERATIONS``. None: no cap.
    iteration_cap_steps : tuple of int
        Control steps on which the cap applies; empty with a cap set: every step.
    nan_steps : tuple of int
        Control steps on which the whole measured state is NaN.
    jump_steps : tuple of int
        Control steps on which ``jump`` is added to the measured state.
    jump : tuple of 6 float
        Measurement jump ``[s, e, dpsi, ux, uy, r]`` in the state's units ([m], [m], [rad],
        [m/s], [m/s], [rad/s]).
    noise_std : tuple of 6 float
        Standard deviations of the Gaussian measurement noise, same order and units; zeros: none.
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``).
    actuator_delay : float
        Pure delay of the steering command [s], a whole number of control periods, at most
        ``MAX_ACTUATOR_DELAY``.
    friction_scale : float
        Factor on the plant's surface friction, in (0, 2]; the controller's friction is unchanged.
    """

    solver_fail_steps: tuple[int, ...] = ()
    iteration_cap: int | None = None
    iteration_cap_steps: tuple[int, ...] = ()
    nan_steps: tuple[int, ...] = ()
    jump_steps: tuple[int, ...] = ()
    jump: tuple[float, ...] = (0.0,) * _NX
    noise_std: tuple[float, ...] = (0.0,) * _NX
    seed: int = 0
    actuator_delay: float = 0.0  # [s]
    friction_scale: float = 1.0  # [-]

    def __post_init__(self) -> None:
        for name in ("solver_fail_steps", "iteration_cap_steps", "nan_steps", "jump_steps"):
            object.__setattr__(self, name, _steps(name, getattr(self, name)))
        object.__setattr__(self, "jump", _vector6("jump", self.jump, nonnegative=False))
        object.__setattr__(self, "noise_std", _vector6("noise_std", self.noise_std, nonnegative=True))
        cap = self.iteration_cap
        if cap is not None and (not is_int(cap) or cap < 1):
            raise ValueError(f"FaultConfig.iteration_cap must be an integer >= 1 or None, got {cap!r}")
        if cap is None and self.iteration_cap_steps:
            raise ValueError(
                f"FaultConfig.iteration_cap_steps {self.iteration_cap_steps!r} need an iteration_cap, got None"
            )
        if not is_int(self.seed) or self.seed < 0:
            raise ValueError(f"FaultConfig.seed must be an integer >= 0, got {self.seed!r}")
        d = self.actuator_delay
        if not is_real(d) or not math.isfinite(d) or not 0 <= d <= MAX_ACTUATOR_DELAY:
            raise ValueError(f"FaultConfig.actuator_delay must be in [0, {MAX_ACTUATOR_DELAY}] s, got {d!r}")
        fs = self.friction_scale
        if not is_real(fs) or not math.isfinite(fs) or not 0 < fs <= 2:
            raise ValueError(f"FaultConfig.friction_scale must be in (0, 2], got {fs!r}")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "actuator_delay", float(d))
        object.__setattr__(self, "friction_scale", float(fs))
        if cap is not None:
            object.__setattr__(self, "iteration_cap", int(cap))

    @property
    def noisy(self) -> bool:
        """True if any measurement noise is configured."""
        return any(v > 0 for v in self.noise_std)

    @property
    def solver_faults(self) -> bool:
        """True if any solve is forced to fail or capped."""
        return bool(self.solver_fail_steps) or self.iteration_cap is not None

    @property
    def active(self) -> bool:
        """True unless this configuration injects nothing."""
        default = FaultConfig()
        return any(getattr(self, f.name) != getattr(default, f.name) for f in fields(self) if f.name != "seed")


def delay_steps(delay: float, control_period: float) -> int:
    """Control periods in ``delay`` [s]; a ValueError unless it is a whole number of them.

    Parameters
    ----------
    delay : float
        Actuator delay [s].
    control_period : float
        Controller period [s].
    """
    n = round(delay / control_period)
    if abs(n * control_period - delay) > 1e-9 * max(1.0, delay):
        raise ValueError(
            f"FaultConfig.actuator_delay must be a whole number of control periods "
            f"({control_period} s), got {delay!r}"
        )
    return int(n)
