"""The plant's RK4 step in C (docs/design.md, "The plant in C").

A closed loop spends most of its time integrating the plant: ten 2 ms RK4 steps per 20 ms
control step, four evaluations of the nonlinear vehicle each, and in numpy each evaluation is
some fifty calls on scalars. The optional extension ``cmpc.sim._plant`` runs a whole step of
:meth:`cmpc.sim.plant.Plant.step` in one call, the same expressions in the same order
(tests/test_plant_kernel.py holds the two together).

:data:`rk4` is None where the extension is not built or where ``CMPC_PURE_NUMPY=1`` (read at
import, as for the control step's kernels, :mod:`cmpc.mpc.ckernels`), and then the plant's numpy
code runs.
"""

from __future__ import annotations

from cmpc.mpc.ckernels import load_extension

__all__ = ["rk4", "available"]

_plant = load_extension("cmpc.sim._plant")

rk4 = None if _plant is None else _plant.rk4
"""``rk4(y0, u, prm, knots, k0, sig, s0, out, flags)`` (``_plant.c``), or None."""


def available() -> bool:
    """True when the plant's step runs in C."""
    return rk4 is not None
