"""Certificates that a QP reference solution is the optimum, not just where a solver stopped.

A convex QP's point ``z`` is optimal exactly when multipliers ``y`` exist that satisfy the KKT
conditions with it; :func:`kkt_residuals` measures them for a solver's ``(z, y)``, so a reference
solution that passes :func:`assert_optimal` is the optimum whatever path the solver took.
"""

from __future__ import annotations

import numpy as np

from cmpc.solvers.forms import QPData

# Tight certificate for references solved at eps 1e-10: primal residuals in the QP's units
# (the slack prices make multipliers of order 1e4), dual ones scaled as in kkt_residuals.
REFERENCE_PRIMAL = 1e-8
REFERENCE_DUAL = 1e-9


def kkt_residuals(qp: QPData, res) -> dict[str, float]:
    """Residuals of the KKT conditions in the convention of SolveResult.

    Stationarity ``P z + q + A'y_eq + G'y_ineq + y_box = 0`` with ``y > 0`` on an active upper
    side and ``y < 0`` on an active lower side; complementarity ``y (h_u - Gz) = 0`` where
    ``y > 0`` and ``y (h_l - Gz) = 0`` where ``y < 0`` (likewise for the bounds); no multiplier on
    an infinite side. Dual quantities are scaled by ``1 + max|q| + max|y|`` (the slack prices
    make multipliers of order 1e4).
    """
    z = res.z
    Gz = qp.G @ z
    y_all = np.concatenate([res.y_eq, res.y_ineq, res.y_box])
    scale = 1.0 + np.max(np.abs(qp.q)) + np.max(np.abs(y_all))
    stat = qp.full_P() @ z + qp.q + qp.A.T @ res.y_eq + qp.G.T @ res.y_ineq + res.y_box

    def comp(y, v, lo, hi):
        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        up = np.where((y > 0) & fin_hi, y * (np.where(fin_hi, hi, 0.0) - v), 0.0)
        dn = np.where((y < 0) & fin_lo, -y * (v - np.where(fin_lo, lo, 0.0)), 0.0)
        wrong_side = np.concatenate([y[(y > 0) & ~fin_hi], -y[(y < 0) & ~fin_lo]])
        return (
            max(np.max(np.abs(up), initial=0.0), np.max(np.abs(dn), initial=0.0)),
            float(np.max(wrong_side, initial=0.0)),
        )

    c_g, w_g = comp(res.y_ineq, Gz, qp.h_l, qp.h_u)
    c_b, w_b = comp(res.y_box, z, qp.x_l, qp.x_u)
    return {
        "eq": float(np.max(np.abs(qp.A @ z - qp.b), initial=0.0)),
        "ineq": float(max(np.max(Gz - qp.h_u, initial=0.0), np.max(qp.h_l - Gz, initial=0.0), 0.0)),
        "box": float(max(np.max(z - qp.x_u), np.max(qp.x_l - z), 0.0)),
        "stationarity": float(np.max(np.abs(stat)) / scale),
        "complementarity": max(c_g, c_b) / scale,
        "wrong_side": max(w_g, w_b) / scale,
    }


def assert_optimal(qp: QPData, res, primal: float = REFERENCE_PRIMAL, dual: float = REFERENCE_DUAL,
                   label: str = "") -> None:
    """The solver's ``(z, y)`` is a KKT point of ``qp``: ``z`` is a global optimum."""
    assert res.status.ok, f"{label}: {res.status} {res.message}"
    r = kkt_residuals(qp, res)
    bad = {k: v for k, v in r.items() if v > (primal if k in ("eq", "ineq", "box") else dual)}
    assert not bad, f"{label}: not a certified optimum, KKT residuals {bad}"
