"""The numbers of one QP update, per trajectory and stage: what the contingency QP reads.

:class:`StageData` (one trajectory) and :class:`StageBatch` (all trajectories, batched) carry the
discrete model, its linearization and the envelopes' numbers; :class:`StageView` is what the row
kinds of :mod:`cmpc.mpc.qp` read from them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cmpc.config.controller import Horizon
from cmpc.mpc.ltv import DiscreteModel, LinearModel
from cmpc.physics.vehicle import GRAVITY, VehicleParams

__all__ = ["StageData", "StageBatch", "StageView"]


@dataclass(frozen=True)
class StageData:
    """Numbers of one trajectory for one QP update.

    Attributes
    ----------
    disc : DiscreteModel
        Discrete stages (N).
    lin : LinearModel
        The linearization behind ``disc`` (front-slip model and envelopes per stage).
    ux : ndarray, shape (N,)
        Speed at nodes 1..N [m/s].
    mu : ndarray, shape (N,)
        Friction this trajectory assumes at nodes 1..N.
    e_lo, e_hi : ndarray, shape (N,)
        Bounds on the CG's lateral error at nodes 1..N [m] (road edge +- half width).
    """

    disc: DiscreteModel
    lin: LinearModel
    ux: np.ndarray
    mu: np.ndarray
    e_lo: np.ndarray
    e_hi: np.ndarray


class StageBatch(Sequence):
    """The stage data of every trajectory of one update, kept as (M, N, ...) arrays.

    The controller linearizes and discretizes all trajectories at once. Kept batched, the tree
    form reads them without stacking copies; as a sequence it is one :class:`StageData` (views)
    per trajectory, so it goes wherever a list of StageData does.

    Parameters
    ----------
    disc, lin : DiscreteModel, LinearModel
        Arrays with a leading (trajectory, stage) pair of axes, ``(M, N, ...)``.
    ux, mu, e_lo, e_hi : ndarray, shape (M, N)
    """

    def __init__(self, disc: DiscreteModel, lin: LinearModel, ux, mu, e_lo, e_hi):
        self.disc, self.lin = disc, lin
        self.ux, self.mu, self.e_lo, self.e_hi = ux, mu, e_lo, e_hi
        shape = np.shape(ux)
        for name, a in (("ux", ux), ("mu", mu), ("e_lo", e_lo), ("e_hi", e_hi), ("disc.Phi", disc.Phi), ("lin.A", lin.A)):
            if len(shape) != 2 or np.shape(a)[:2] != shape:
                raise ValueError(f"StageBatch: {name} has shape {np.shape(a)}, expected (M, N, ...) = {shape}")

    @classmethod
    def of(cls, stages: Sequence[StageData]) -> "StageBatch":
        """The batch of a sequence of StageData (stacked copies; a StageBatch is returned as is).

        Parameters
        ----------
        stages : sequence of StageData

        Returns
        -------
        StageBatch
        """
        if isinstance(stages, StageBatch):
            return stages

        def stack(model_cls, get):
            return model_cls(*(np.stack([getattr(get(s), f) for s in stages]) for f in model_cls.__dataclass_fields__))

        return cls(
            stack(DiscreteModel, lambda s: s.disc), stack(LinearModel, lambda s: s.lin),
            *(np.stack([getattr(s, f) for s in stages]) for f in ("ux", "mu", "e_lo", "e_hi")),
        )

    def __len__(self) -> int:
        return self.ux.shape[0]

    def __getitem__(self, j):
        if not isinstance(j, (int, np.integer)):
            raise TypeError(f"StageBatch indices are integers, got {type(j).__name__}")
        if not -len(self) <= j < len(self):
            raise IndexError(f"trajectory {j} out of range for {len(self)}")
        return StageData(
            disc=self.disc.take(j), lin=self.lin.take(j),
            ux=self.ux[j], mu=self.mu[j], e_lo=self.e_lo[j], e_hi=self.e_hi[j],
        )


class StageView:
    """What the coefficients and bounds of a :class:`RowKind` may read.

    Parameters
    ----------
    params : VehicleParams
    horizon : Horizon
    batch : StageBatch or None
        The update's stage data (None when a fixed kind is evaluated once, at construction).

    Attributes
    ----------
    params, horizon, batch
    lin : LinearModel
        ``batch.lin`` (arrays (M, N, ...)).
    """

    def __init__(self, params: VehicleParams, horizon: Horizon, batch: StageBatch | None = None):
        self.params, self.horizon, self.batch = params, horizon, batch
        self.slack_refs: dict[str, np.ndarray] = {}  # each row kind's slack bound this update (cmpc.mpc.slack_prices)

    @property
    def lin(self) -> LinearModel:
        """The batch's linearization, (M, N, ...) arrays."""
        return self._batch.lin

    @property
    def _batch(self) -> StageBatch:
        if self.batch is None:
            raise ValueError("a RowKind marked fixed read stage data; only the horizon and the parameters are fixed")
        return self.batch

    @cached_property
    def inv_ux(self) -> np.ndarray:
        """``1 / ux`` at nodes 1..N, (M, N) [s/m]."""
        return 1.0 / self._batch.ux

    @cached_property
    def r_max(self) -> np.ndarray:
        """Steady-state yaw-rate limit ``mu g / ux`` at nodes 1..N, (M, N) [rad/s] (5d)."""
        return self._batch.mu * GRAVITY * self.inv_ux

    @cached_property
    def slew_max(self) -> np.ndarray:
        """Steer change allowed over each stage 0..N-2, ``delta_rate_max dt_k``, (N-1,) [rad]."""
        return self.params.delta_rate_max * self.horizon.dt[: self.horizon.n - 1]

    @cached_property
    def corridor(self) -> np.ndarray:
        """Half the width the CG may use, ``(e_hi - e_lo) / 2`` at nodes 1..N, (M, N) [m].

        At least 0.1 m (a trajectory whose edges close in still has a unit for its slack).
        """
        half = 0.5 * (self._batch.e_hi - self._batch.e_lo)
        return np.where(np.isfinite(half), np.maximum(half, 0.1), 1.0)
