"""The stage of the contingency QP: its variables and the kinds of constraint row it holds.

A stage (node k of a trajectory's branch) has the state ``[y_k (4), delta^(k-1)]`` and the
input ``[delta^k, sigma_stab^k, sigma_env^k, sigma_steer^k]`` (:data:`STAGE_VARIABLES`). Each
:class:`RowKind` of :data:`ROW_KINDS` is one constraint of the paper's eqs. (5c)-(5e) (and the
steering envelope) at every node; :class:`cmpc.mpc.qp.ContingencyQP` writes them into the tree
form, from which the flat form is derived. Adding a constraint kind is one entry here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from cmpc.mpc.stages import StageView

__all__ = ["STAGE_VARIABLES", "NX", "NU", "NW", "VAR", "MODEL_STATE", "SLACKS", "RowKind", "ROW_KINDS", "value_of",
           "coefficient"]

STAGE_VARIABLES = ("uy", "r", "dpsi", "e", "delta_prev", "delta", "s_stab", "s_env", "s_steer")
"""Entries of a stage point ``w_k = [xi_k; u_k]``: ``y_k`` (the model state shifted by the FOH
term), the previous steer, the steer and the three slacks."""
NX = 5  # stage state: y (4) and the previous steer
NU = 4  # stage input: steer and three slacks
NW = NX + NU
VAR = {name: i for i, name in enumerate(STAGE_VARIABLES)}
MODEL_STATE = ("uy", "r", "dpsi", "e")  # entries of the model state x^k (terms on them are substituted)
SLACKS = ("s_stab", "s_env", "s_steer")


@dataclass(frozen=True)
class RowKind:
    """One kind of constraint row, at every node of every trajectory.

    The row is ``lo <= scale * sum(terms) <= hi`` (hard), or, with a slack,
    ``lo - sigma <= scale * sum(terms) <= hi + sigma`` written as one one-sided row per finite
    side (upper side first).

    Attributes
    ----------
    name : str
    terms : mapping of str to coefficient
        Coefficients on the model state ``"uy", "r", "dpsi", "e"`` (the entries of ``x^k``;
        the assembler applies the FOH substitution), on ``"delta"`` (``delta^k``),
        ``"delta_prev"`` (``delta^(k-1)``) or ``"delta_end"`` (the steer at the end of stage
        k-1: ``delta^k`` after a FOH stage, ``delta^(k-1)`` after a ZOH stage). A coefficient is a
        number or ``f(view) -> (M, N) array``.
    lo, hi : coefficient or None
        Bounds of the expression (None: that side is unbounded); ``f(view)`` may return (M, N)
        arrays, or (N-1,) for ``nodes="inputs"``.
    slack : str or None
        The slack that relaxes the row (``"s_stab"``, ``"s_env"``, ``"s_steer"``); None: hard.
    scale : callable or None
        ``f(view) -> (M, N)`` multiplying every term (a row ``a (g . x)`` keeps its rounding).
    slack_ref : callable or None
        ``f(view) -> (M, N)``: the size of the bound the slack relaxes (its unit). With relative
        slacks (:attr:`cmpc.config.controller.Weights.slack_priority` > 0) the row is
        ``lo - ref sigma <= expr <= hi + ref sigma``: ``sigma`` is dimensionless, the violation
        as a fraction of ``ref``.
    nodes : {"states", "inputs"}
        Nodes 1..N, or nodes 1..N-1 (where ``delta^k`` is a variable).
    fixed : bool
        The numbers depend on the horizon and the parameters only: evaluated once.
    """

    name: str
    terms: Mapping[str, object]
    lo: object = None
    hi: object = None
    slack: str | None = None
    scale: Callable[[StageView], np.ndarray] | None = None
    slack_ref: Callable[[StageView], np.ndarray] | None = None
    nodes: str = "states"
    fixed: bool = False

    def __post_init__(self):
        bad = [t for t in self.terms if t not in MODEL_STATE + ("delta", "delta_prev", "delta_end")]
        if bad or not self.terms:
            raise ValueError(f"RowKind {self.name!r}: terms must name {MODEL_STATE + ('delta', 'delta_prev', 'delta_end')}, got {sorted(self.terms)}")
        if self.slack is not None and self.slack not in SLACKS:
            raise ValueError(f"RowKind {self.name!r}: slack must be one of {SLACKS} or None, got {self.slack!r}")
        if self.nodes not in ("states", "inputs"):
            raise ValueError(f"RowKind {self.name!r}: nodes must be 'states' or 'inputs', got {self.nodes!r}")
        if self.lo is None and self.hi is None:
            raise ValueError(f"RowKind {self.name!r}: needs lo, hi or both")
        if self.fixed and any(t in MODEL_STATE for t in self.terms):
            raise ValueError(f"RowKind {self.name!r}: a term on the state changes with the model: not fixed")

    @property
    def n_rows(self) -> int:
        """Rows per node: one for a hard row, one per bounded side for a soft one."""
        if self.slack is None:
            return 1
        return int(self.hi is not None) + int(self.lo is not None)


def value_of(c, view: StageView):
    """A row kind's coefficient or bound at one update: ``c(view)`` if it is a function, else ``c``.

    Parameters
    ----------
    c : number, array or callable
        A coefficient or bound of a :class:`RowKind`.
    view : StageView
        The update's stage data.
    """
    return c(view) if callable(c) else c


def coefficient(c, view: StageView):
    """:func:`value_of` as the C row writer takes it: a Python number as is, else a float array.

    Parameters
    ----------
    c : number, array or callable
        A coefficient or bound of a :class:`RowKind`.
    view : StageView
        The update's stage data.
    """
    v = c(view) if callable(c) else c  # value_of, inline: some 24 coefficients an update
    return v if isinstance(v, (float, int)) else np.asarray(v, dtype=float)


ROW_KINDS: tuple[RowKind, ...] = (
    # (5d) yaw rate within the steady-state limit mu g / ux.
    RowKind("yaw_rate", {"r": 1.0}, lo=lambda v: -v.r_max, hi=lambda v: v.r_max, slack="s_stab",
            slack_ref=lambda v: v.r_max),
    # (5d) rear slip (small angle, (uy - b r) / ux) within the rear tire's peak.
    RowKind(
        "rear_slip", {"uy": 1.0, "r": lambda v: -v.params.b}, scale=lambda v: v.inv_ux,
        lo=lambda v: -v.lin.alpha_r_peak, hi=lambda v: v.lin.alpha_r_peak, slack="s_stab",
        slack_ref=lambda v: v.lin.alpha_r_peak,
    ),
    # Front slip, linearized (alpha_f0 + ja_f . x - delta_end), inside the tire's useful band.
    RowKind(
        "front_slip", {"uy": lambda v: v.lin.ja_f[..., 0], "r": lambda v: v.lin.ja_f[..., 1], "delta_end": -1.0},
        lo=lambda v: -v.lin.alpha_f_band - v.lin.alpha_f0, hi=lambda v: v.lin.alpha_f_band - v.lin.alpha_f0,
        slack="s_steer", slack_ref=lambda v: v.lin.alpha_f_band,
    ),
    # (5e) lateral error between this trajectory's edges.
    RowKind("lateral_error", {"e": 1.0}, lo=lambda v: v.batch.e_lo, hi=lambda v: v.batch.e_hi, slack="s_env",
            slack_ref=lambda v: v.corridor),
    # (5c) slew: |delta^k - delta^(k-1)| <= delta_rate_max dt_(k-1).
    RowKind(
        "steer_rate", {"delta": 1.0, "delta_prev": -1.0}, lo=lambda v: -v.slew_max, hi=lambda v: v.slew_max,
        nodes="inputs", fixed=True,
    ),
    # (5c) steer limit; at the root it is the bound of delta^0 (ContingencyQP.root_bounds).
    RowKind(
        "steer_limit", {"delta": 1.0}, lo=lambda v: -v.params.delta_max, hi=lambda v: v.params.delta_max,
        nodes="inputs", fixed=True,
    ),
)
