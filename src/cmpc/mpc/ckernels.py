"""The C kernels of the control step (docs/design.md, "The step in C").

A control step of the contingency MPC works on arrays of 50-200 entries: in numpy, most of the
time of the linearization, the discretization, the plan shift and the QP's dynamics blocks is
the overhead of some hundred array calls, not arithmetic. The optional C extension
``cmpc.mpc._step`` runs the same arithmetic in one call each:

- the stage linearization of :func:`cmpc.mpc.ltv.linearize`,
- the plan interpolation of :meth:`cmpc.mpc.prediction.Predictor.shift`,
- the dynamics and cost blocks of :meth:`cmpc.mpc.qp.ContingencyQP.tree`, the rows of each
  :class:`cmpc.mpc.rows.RowKind` (its coefficient functions still run in Python; the writes,
  the FOH substitution and the lower sides in C) and the relative slack prices of
  :mod:`cmpc.mpc.slack_prices` (all in ``_step.c``),
- the whole discretization of :func:`cmpc.mpc.ltv.discretize` on the batched exponential
  (``_expm.c``, linked into the same extension).

Its functions take the numpy arrays themselves (the buffer protocol) and check their sizes;
through ctypes, converting one array's address cost 1.4 us, more than some of the kernels.

Each kernel is None where the extension is not built, and then the numpy code runs (the same
expressions; tests/test_step_kernels.py holds the two within 1e-12). The environment variable
``CMPC_PURE_NUMPY=1``, read at import, turns these kernels off (the QP solver's own C is not
one of them): for comparisons and for debugging.
"""

from __future__ import annotations

import importlib
import os

__all__ = ["PURE_NUMPY", "load_extension", "linearize", "discretize", "interp_plan", "assemble_dynamics",
           "write_rows", "slack_prices", "available"]

PURE_NUMPY = os.environ.get("CMPC_PURE_NUMPY", "").strip() not in ("", "0")


def load_extension(name: str):
    """The optional C extension ``name``, or None: not built, not loadable, or ``CMPC_PURE_NUMPY`` set.

    Every kernel module of cmpc loads its extension through this, so that one variable turns
    them all off (the QP solver's own C is not one of them).

    Parameters
    ----------
    name : str
        The extension's module name, e.g. ``"cmpc.mpc._step"``.
    """
    if PURE_NUMPY:
        return None
    try:
        return importlib.import_module(name)
    except ImportError:  # not built: numpy does the work
        return None


_step = load_extension("cmpc.mpc._step")

linearize = None if _step is None else _step.linearize
"""``linearize(x, delta, ux, kappa, mu, fx, prm, out, flags)`` (``_step.c``), or None."""
interp_plan = None if _step is None else _step.interp_plan
"""``interp_plan(tau, t, x, delta, s, x_out, delta_out, s_out)`` (``_step.c``), or None."""
discretize = None if _step is None else _step.discretize
"""``discretize(A, B, c, dt, foh, out) -> code`` (``_expm.c``, linked into ``_step``), or None."""
write_rows = None if _step is None else _step.write_rows
"""``write_rows(C, lo, hi, Bn_prev, foh, d, dprev, n, r0, r1, terms, scale, lo, hi, slack, ref)``, or None."""
assemble_dynamics = None if _step is None else _step.assemble_dynamics
"""``assemble_dynamics(Phi, Bu, Bn, cd, track, qd2, A, B, c, H, Bn_prev, d)`` (``_step.c``), or None."""
slack_prices = None if _step is None else _step.slack_prices
"""``slack_prices(h, corridor, b_stab, b_env, b_steer, tw, rel, prm)`` (``_step.c``), or None."""


def available() -> dict[str, bool]:
    """Which kernels are loaded (False: the numpy code runs).

    Returns
    -------
    dict of str to bool
        ``"linearize"``, ``"discretize"``, ``"interp_plan"``, ``"assemble_dynamics"``, ``"write_rows"``,
        ``"slack_prices"``.
    """
    return {"linearize": linearize is not None, "discretize": discretize is not None,
            "interp_plan": interp_plan is not None, "assemble_dynamics": assemble_dynamics is not None,
            "write_rows": write_rows is not None, "slack_prices": slack_prices is not None}
