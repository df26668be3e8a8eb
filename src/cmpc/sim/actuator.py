"""The steering actuator: a rate limit with an optional first-order lag, and a pure delay.

The actuator belongs to the plant (docs/design.md, "Closed loop"): the controller's command goes
through :class:`CommandDelay` (whole control periods, a fault of the scenario) and then
:class:`SteeringActuator`, whose output is the road-wheel angle the plant sees.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from cmpc.checks import check_int, check_real

__all__ = ["SteeringActuator", "CommandDelay"]


class SteeringActuator:
    """Road-wheel steer that follows the command under a rate limit, optionally lagged.

    Each :meth:`step` of length ``dt`` moves the steer at the rate
    ``(command - delta) / tau`` (a first-order lag with time constant ``tau``), or with
    ``tau = 0`` at the rate that reaches the command within the step, ``(command - delta) / dt``;
    either way clipped to ``+/- rate_max``, then integrated over the step (explicit Euler).

    Parameters
    ----------
    rate_max : float
        Steer rate limit [rad/s]; > 0.
    tau : float, optional
        Time constant of the lag [s]; 0 (the default) is none.
    delta0 : float, optional
        Initial steer [rad].

    Attributes
    ----------
    delta : float
        The current steer [rad].
    """

    def __init__(self, rate_max: float, tau: float = 0.0, delta0: float = 0.0):
        self.rate_max = check_real("SteeringActuator", "rate_max", rate_max, gt=0, unit="rad/s")
        self.tau = check_real("SteeringActuator", "tau", tau, ge=0, unit="s")
        self.delta = check_real("SteeringActuator", "delta0", delta0, unit="rad")

    def step(self, command: float, dt: float) -> float:
        """Follow ``command`` for ``dt`` seconds.

        Parameters
        ----------
        command : float
            Steer command [rad].
        dt : float
            Step length [s]; > 0.

        Returns
        -------
        float
            The steer at the end of the step [rad] (also :attr:`delta`).
        """
        if not dt > 0:
            raise ValueError(f"SteeringActuator.step: dt must be > 0 s, got {dt!r}")
        delta = self.delta
        want = (command - delta) / self.tau if self.tau > 0 else (command - delta) / dt
        self.delta = delta + dt * float(np.clip(want, -self.rate_max, self.rate_max))
        return self.delta


class CommandDelay:
    """A pure delay of whole control periods: a first-in, first-out queue of commands.

    The command pushed at control step ``k`` comes out at step ``k + steps``; until then the
    queue hands out ``initial``. With ``steps = 0`` every command passes straight through.

    Parameters
    ----------
    steps : int
        Delay in control periods; >= 0.
    initial : float, optional
        What comes out before the first pushed command does [rad].
    """

    def __init__(self, steps: int, initial: float = 0.0):
        self.steps = check_int("CommandDelay", "steps", steps, ge=0)
        initial = check_real("CommandDelay", "initial", initial, unit="rad")
        self._queue: deque[float] = deque([initial] * self.steps)

    def push(self, command: float) -> float:
        """Queue this step's command and return the one that reaches the actuator now.

        Parameters
        ----------
        command : float
            This control step's command [rad].

        Returns
        -------
        float
            The command of ``steps`` control steps ago (``initial`` before there was one).
        """
        if not self.steps:
            return command
        self._queue.append(command)
        return self._queue.popleft()
