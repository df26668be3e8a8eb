"""The contingencies' relative slack prices, a part of :class:`cmpc.mpc.qp.ContingencyQP`.

With ``Weights.slack_priority > 0`` a trajectory's slacks are fractions of the bounds they relax,
priced ``q_e L^2 F^rank`` at each node and floored at the absolute prices (docs/design.md,
"Relative slacks priced by priority" and "The contingency's reach"); the stability slack keeps
the absolute price before ``Weights.stab_priority_start`` ("The contingency's first stages"). :class:`RelativeSlackPrices`
computes those prices and each row kind's slack unit; it relies on the assembler's ``weights``,
``ROW_KINDS`` and the constants its template works out once (``_all_relative``,
``_relative_at``, ``_absolute_at``, ``_tw_column``, ``_price_factors``, ``_floor_prices``, ``_stab_paper_nodes``,
and for the C kernel ``_relative``, ``_c_price_tw``, ``_c_price_prm``).
"""

from __future__ import annotations

import numpy as np

from cmpc.mpc import ckernels as _ck
from cmpc.mpc.rows import SLACKS, RowKind
from cmpc.mpc.rows import VAR as _VAR
from cmpc.mpc.rows import coefficient as _coef
from cmpc.mpc.stages import StageView

__all__ = ["RelativeSlackPrices"]


class RelativeSlackPrices:
    """Slack units and node prices of relative slacks, for an assembler of the contingency QP."""

    def _slack_units(self, kind: RowKind, view: StageView) -> np.ndarray:
        """The unit of a kind's slack on each trajectory, (M, N): its bound where the trajectory
        takes relative slacks, 1 where it keeps the absolute ones (``Weights.slack_priority_scope``)."""
        ref = self._slack_ref(kind, view)
        if ref.ndim == 2 and not self._all_relative:
            ref = np.array(ref, dtype=float)  # a copy: the bound itself is read elsewhere
            ref[self._absolute_at] = 1.0
        return ref

    @staticmethod
    def _slack_ref(kind: RowKind, view: StageView) -> np.ndarray:
        """A kind's ``slack_ref`` at this update as a float array, evaluated once per view (the
        relative prices and the rows both read it; :meth:`tree` gives each update its view)."""
        refs = view.slack_refs
        ref = refs.get(kind.name)
        if ref is None:
            ref = refs[kind.name] = np.asarray(_coef(kind.slack_ref, view), dtype=float)
        return ref

    def _relative_prices(self, h: np.ndarray, view: StageView) -> np.ndarray:
        """``h`` with each node's slack prices ``q_e L^2 F^rank`` (relative slacks).

        ``L`` is the trajectory's CG corridor half-width at the node: the tracking cost of
        standing at the road edge there, the unit of the priority ladder (docs/design.md,
        "Relative slacks priced by priority"). A trajectory's weight scales its prices, as in the absolute form.
        """
        h = h.copy()
        k = self._stab_paper_nodes
        bound: dict[str, np.ndarray] = {}
        if self.weights.slack_floor > 0 or k:  # each slack's bound b: the largest of the rows it relaxes
            for kind in self.ROW_KINDS:
                if kind.slack is not None and kind.slack_ref is not None:
                    b = self._slack_ref(kind, view)
                    bound[kind.slack] = np.maximum(bound[kind.slack], b) if kind.slack in bound else b
        if _ck.slack_prices is not None and self._prices_in_c(h, view, bound):
            return h
        unit = self.weights.q_e * view.corridor**2  # (M, N)
        tw = self._tw_column
        if tw is not None:
            unit = unit * tw
        rel = self._relative_at
        floor = None
        if self.weights.slack_floor > 0:  # the absolute prices per fraction of the bound, w b
            # w_floor w b, times the trajectory's weight (x 1.0, which changes no number, skipped)
            fp = self._floor_prices
            floor = {s: fp[s] * bound[s] if tw is None else fp[s] * bound[s] * tw for s in SLACKS}
        for s, factor in zip(SLACKS, self._price_factors):
            p = factor * unit
            if floor is not None:
                p = np.maximum(p, floor[s])
            h[rel, 1:, _VAR[s]] = p[rel]
        if k:  # up to Weights.stab_priority_start: the paper's price w_stab b (times the weight)
            b = bound["s_stab"]
            b = (b if b.shape == unit.shape else np.broadcast_to(b, unit.shape))[:, :k]
            p = self.weights.w_stab * b if tw is None else self.weights.w_stab * b * tw
            h[rel, 1:k + 1, _VAR["s_stab"]] = p[rel]
        return h

    def _prices_in_c(self, h: np.ndarray, view: StageView, bound: dict[str, np.ndarray]) -> bool:
        """:meth:`_relative_prices`' writes into ``h`` by the C kernel (the same operations in the
        same order, :mod:`cmpc.mpc.ckernels`); False, nothing written, where its arrays do not have
        the shapes it takes (then numpy does it)."""
        corridor = view.corridor
        M, N = h.shape[0], h.shape[1] - 1
        if corridor.shape != (M, N) or corridor.dtype != np.float64 or not h.flags.c_contiguous:
            return False
        if bound:
            bs = tuple(bound.get(s) for s in SLACKS)
            if any(b is None or b.shape != (M, N) or b.dtype != np.float64 for b in bs):
                return False
            bs = tuple(np.ascontiguousarray(b) for b in bs)
        else:  # neither floors nor the paper's first stages: no bound is read
            bs = (corridor,) * 3
        _ck.slack_prices(h, np.ascontiguousarray(corridor), *bs, self._c_price_tw, self._relative, self._c_price_prm)
        return True
