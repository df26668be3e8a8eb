"""The C kernels of the control step, loaded through ctypes (docs/design.md, "The step in C").

A control step of the contingency MPC works on arrays of 50-200 entries: in numpy, most of the
time of the linearization, the discretization and the plan shift is the overhead of some
hundred array calls, not arithmetic. The optional C extensions run the same arithmetic in one
call each:

- ``cmpc.mpc._predict`` (``_predict.c``): the stage linearization of
  :func:`cmpc.mpc.ltv.linearize` and the plan interpolation of
  :meth:`cmpc.mpc.prediction.Predictor.shift`;
- ``cmpc.mpc._expm`` (``_expm.c``): the batched exponential and, on it, the whole
  discretization of :func:`cmpc.mpc.ltv.discretize`.

Each kernel is None where its extension is not built, and then the numpy code runs (the same
expressions; tests/test_step_kernels.py holds the two within 1e-12). The environment variable
``CMPC_PURE_NUMPY=1``, read at import, turns these kernels off (the QP solver's own C is not
one of them): for comparisons and for debugging.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os

__all__ = ["PURE_NUMPY", "linearize", "discretize", "interp_plan", "available"]

PURE_NUMPY = os.environ.get("CMPC_PURE_NUMPY", "").strip() not in ("", "0")

_P = ctypes.c_void_p  # double* passed as an address (ndarray.ctypes.data): the cheapest conversion
_L = ctypes.c_long


def _library(name: str):
    """The shared library of extension ``name``, or None (not built, or not loadable)."""
    if PURE_NUMPY:
        return None
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        return None
    try:
        return ctypes.CDLL(spec.origin)
    except OSError:  # pragma: no cover - a broken build: numpy does the work
        return None


def _function(lib, name: str, restype, argtypes):
    if lib is None:
        return None
    fn = getattr(lib, name, None)
    if fn is None:  # pragma: no cover - an older build of the extension
        return None
    fn.restype = restype
    fn.argtypes = argtypes
    return fn


_predict = _library("cmpc.mpc._predict")
_expm = _library("cmpc.mpc._expm")

linearize = _function(_predict, "cmpc_linearize", None, [_L] + [_P] * 7 + [ctypes.c_int, _P])
"""``cmpc_linearize(n, x, delta, ux, kappa, mu, fx, prm, flags, out)`` (``_predict.c``), or None."""
interp_plan = _function(_predict, "cmpc_interp_plan", None, [_L, _P, _L] + [_P] * 7)
"""``cmpc_interp_plan(n_tau, tau, nt, t, x, delta, s, x_out, delta_out, s_out)``, or None."""
discretize = _function(_expm, "cmpc_discretize", ctypes.c_int, [_L, _L] + [_P] * 6)
"""``cmpc_discretize(n, N, A, B, c, dt, foh, out)`` (``_expm.c``), or None."""


def available() -> dict[str, bool]:
    """Which kernels are loaded (False: the numpy code runs).

    Returns
    -------
    dict of str to bool
        ``"linearize"``, ``"discretize"``, ``"interp_plan"``.
    """
    return {"linearize": linearize is not None, "discretize": discretize is not None,
            "interp_plan": interp_plan is not None}
