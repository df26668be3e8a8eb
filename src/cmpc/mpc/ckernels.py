"""The C kernels of the control step, loaded through ctypes (docs/design.md, "The step in C").

A control step of the contingency MPC works on arrays of 50-200 entries: in numpy, most of the
time of the linearization, the discretization and the plan shift is the overhead of some
hundred array calls, not arithmetic. The optional C extension ``cmpc.mpc._predict`` runs the
same arithmetic in one call each: the stage linearization of :func:`cmpc.mpc.ltv.linearize` and
the plan interpolation of :meth:`cmpc.mpc.prediction.Predictor.shift` (``_predict.c``), and the
whole discretization of :func:`cmpc.mpc.ltv.discretize` on the batched exponential
(``_expm.c``, linked into the same extension). Its functions take the numpy arrays themselves
and check their sizes (ctypes' conversion of an array's address cost 1.4 us, more than some of
the kernels).

Each kernel is None where the extension is not built, and then the numpy code runs (the same
expressions; tests/test_step_kernels.py holds the two within 1e-12). The environment variable
``CMPC_PURE_NUMPY=1``, read at import, turns these kernels off (the QP solver's own C is not
one of them): for comparisons and for debugging.
"""

from __future__ import annotations

import importlib
import os

__all__ = ["PURE_NUMPY", "linearize", "discretize", "interp_plan", "available"]

PURE_NUMPY = os.environ.get("CMPC_PURE_NUMPY", "").strip() not in ("", "0")


def _module():
    """The extension ``cmpc.mpc._predict``, or None (not built, not loadable, or turned off)."""
    if PURE_NUMPY:
        return None
    try:
        return importlib.import_module("cmpc.mpc._predict")
    except ImportError:  # not built: numpy does the work
        return None


_predict = _module()

linearize = None if _predict is None else _predict.linearize
"""``linearize(x, delta, ux, kappa, mu, fx, prm, out, flags)`` (``_predict.c``), or None."""
interp_plan = None if _predict is None else _predict.interp_plan
"""``interp_plan(tau, t, x, delta, s, x_out, delta_out, s_out)`` (``_predict.c``), or None."""
discretize = None if _predict is None else _predict.discretize
"""``discretize(A, B, c, dt, foh, out) -> code`` (``_expm.c``, linked into ``_predict``), or None."""


def available() -> dict[str, bool]:
    """Which kernels are loaded (False: the numpy code runs).

    Returns
    -------
    dict of str to bool
        ``"linearize"``, ``"discretize"``, ``"interp_plan"``.
    """
    return {"linearize": linearize is not None, "discretize": discretize is not None,
            "interp_plan": interp_plan is not None}
