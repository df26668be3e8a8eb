"""The model predictive controller: prediction model, QP, and the receding-horizon loop.

:mod:`~cmpc.mpc.ltv` linearizes and discretizes the vehicle about an operating point,
:mod:`~cmpc.mpc.qp` states the contingency QP stage by stage, and
:mod:`~cmpc.mpc.controller` runs shift, predict, solve and fall back at each control step.
"""

from cmpc.mpc.factory import make_controller

__all__ = ["make_controller"]
