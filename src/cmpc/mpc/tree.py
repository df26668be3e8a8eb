"""The contingency QP in stage-wise tree form, for structure-exploiting solvers.

:class:`cmpc.mpc.qp.ContingencyQP` states the QP over one flat vector ``z``. The same QP is a tree:
one root (the measured state and the shared input ``delta^0``) and one branch of N stages per
trajectory. :func:`build_tree` writes it stage by stage,

    min  sum_j sum_k 1/2 w_jk' H_jk w_jk + h_jk' w_jk,     w_jk = [xi_jk; u_jk]   (k = 0..N)
    s.t. xi_j,k+1 = A_jk xi_jk + B_jk u_jk + c_jk,  lo_jk <= C_jk w_jk <= hi_jk,
         xi_j0 = xi_0 and u_j0 = u_0 for every branch j,

so that a Riccati recursion per branch solves each Newton step in time linear in N and in the
number of branches (:mod:`cmpc.solvers.riccati_backend`).

The stage state is ``xi_k = [y_k (4), delta^(k-1)]`` and the stage input
``u_k = [delta^k, sigma_stab^k, sigma_env^k, sigma_steer^k]``. Two substitutions make the
discrete model causal and the slew terms stage-local:

- A first-order-hold stage couples ``delta^(k+1)`` into ``x^(k+1)`` (``Bn``). With
  ``y_k = x^k - Bn_(k-1) delta^k`` the dynamics read
  ``y_(k+1) = Phi_k y_k + (Phi_k Bn_(k-1) + Bu_k) delta^k + cd_k``, and every constraint or
  cost on ``x^k`` is one on ``(y_k, delta^k)`` at node k.
- The previous input ``delta^(k-1)`` is carried in the state, so the slew cost and bound
  ``delta^k - delta^(k-1)`` live at node k; at the root it is the last applied command.

Node 0 carries no slacks and node N no input: their unused input entries get a unit quadratic
cost and no constraint, so they solve to zero and keep the stage Hessians positive definite.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cmpc.physics.vehicle import GRAVITY

if TYPE_CHECKING:  # pragma: no cover
    from cmpc.mpc.qp import ContingencyQP, StageData

__all__ = ["TreeQP", "build_tree", "NX", "NU", "NC"]

NX = 5  # [uy, r, dpsi, e] shifted by the FOH term, and the previous steer
NU = 4  # steer, stability / environment / steering slacks
NW = NX + NU
NC = 13  # constraint rows per node (see _ROW)

# Columns of w = [xi; u].
_Y = slice(0, 4)
_DPREV, _D, _SS, _SE, _SF = 4, 5, 6, 7, 8
# Rows per node: envelopes as in ContingencyQP (r+, r-, beta+, beta-, steer+, steer-, e+, e-),
# then slew, steer bound, and the three slacks >= 0.
_SLEW, _DBOX, _SLACK0 = 8, 9, 10
# [rad] Narrowest interval for delta^0: a previous command outside the steer limits pins
# delta^0 to the limit (lo = hi), which an interior-point method cannot hold exactly.
_ROOT_MIN_WIDTH = 1e-9


@dataclass
class TreeQP:
    """One contingency QP in tree form (arrays row-major, branch-major).

    ``h`` is the assembler's own read-only array (the slack prices do not change); copy it to
    modify it.

    Attributes
    ----------
    A : ndarray, shape (M, N, NX, NX)
    B : ndarray, shape (M, N, NX, NU)
    c : ndarray, shape (M, N, NX)
    H : ndarray, shape (M, N+1, NW, NW)
        Symmetric stage Hessians.
    h : ndarray, shape (M, N+1, NW)
    C : ndarray, shape (M, N+1, NC, NW)
    lo, hi : ndarray, shape (M, N+1, NC)
        Row bounds; an infinite bound is no constraint.
    x0 : ndarray, shape (NX,)
        Root state ``[x^0, delta_prev]``.
    Bn_prev : ndarray, shape (M, N+1, 4)
        ``Bn_(k-1)`` of node k (zero at the root): ``x^k = y_k + Bn_prev[k] delta^k``.
    assembler : ContingencyQP
        The flat QP this tree encodes (layout, cost for the objective).
    delta_prev : float
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    H: np.ndarray
    h: np.ndarray
    C: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    x0: np.ndarray
    Bn_prev: np.ndarray
    assembler: "ContingencyQP"
    delta_prev: float

    @property
    def shape(self) -> tuple[int, int]:
        """(branches M, stages N)."""
        return self.A.shape[0], self.A.shape[1]

    def finite(self) -> bool:
        """True if every number that must be finite is (bounds may be infinite, never NaN)."""
        for a in (self.A, self.B, self.c, self.H, self.h, self.C, self.x0):
            if not np.all(np.isfinite(a)):
                return False
        return not (np.any(np.isnan(self.lo)) or np.any(np.isnan(self.hi)))

    # ------------------------------------------------------------------ flat <-> tree
    def to_flat(self, w: np.ndarray) -> np.ndarray:
        """The flat QP vector ``z`` of a tree point ``w`` of shape (M, N+1, NW)."""
        qp = self.assembler
        L, N = qp.layout, qp.N
        z = np.empty(L.n)
        z[0] = w[0, 0, _D]
        for j in range(w.shape[0]):
            o = L.off(j)
            x = w[j, 1:, _Y] + self.Bn_prev[j, 1:] * w[j, 1:, _D, None]
            z[o : o + 4 * N] = x.ravel()
            s = o + 4 * N
            z[s : s + N - 1] = w[j, 1:N, _D]
            s += N - 1
            z[s : s + N] = w[j, 1:, _SS]
            z[s + N : s + 2 * N] = w[j, 1:, _SE]
            z[s + 2 * N : s + 3 * N] = w[j, 1:, _SF]
        return z

    def to_tree(self, z: np.ndarray) -> np.ndarray:
        """The tree point of a flat vector ``z`` (inverse of :meth:`to_flat`; unused inputs 0)."""
        qp = self.assembler
        L, N = qp.layout, qp.N
        M = self.A.shape[0]
        w = np.zeros((M, N + 1, NW))
        for j in range(M):
            o = L.off(j)
            x = z[o : o + 4 * N].reshape(N, 4)
            s = o + 4 * N
            delta = np.concatenate(([z[0]], z[s : s + N - 1]))  # delta^0..delta^(N-1)
            s += N - 1
            w[j, :N, _D] = delta
            w[j, 0, _Y] = self.x0[:4]
            w[j, 0, _DPREV] = self.delta_prev
            w[j, 1:, _DPREV] = delta
            w[j, 1:, _Y] = x - self.Bn_prev[j, 1:] * w[j, 1:, _D, None]
            w[j, 1:, _SS] = z[s : s + N]
            w[j, 1:, _SE] = z[s + N : s + 2 * N]
            w[j, 1:, _SF] = z[s + 2 * N : s + 3 * N]
        return w

    def objective(self, z: np.ndarray) -> float:
        """The flat QP's objective ``1/2 z'Pz + q'z`` at ``z``."""
        qp = self.assembler
        return float(0.5 * z @ (qp.full_P @ z) + qp.linear_cost(self.delta_prev) @ z)


def build_tree(qp: "ContingencyQP", x0: np.ndarray, delta_prev: float, stages: list["StageData"]) -> TreeQP:
    """The tree form of ``qp.update(x0, delta_prev, stages)`` (the same QP, stage by stage).

    Parameters
    ----------
    qp : ContingencyQP
        Horizon, roles, weights and limits.
    x0 : ndarray, shape (4,)
        Measured MPC state.
    delta_prev : float
        Last applied steer [rad].
    stages : list of StageData, one per trajectory
    """
    N, M = qp.N, qp.n_traj
    if len(stages) != M:
        raise ValueError(f"expected {M} trajectories of stage data, got {len(stages)}")
    tpl = _template(qp)
    from cmpc.mpc.qp import StageBatch  # (cmpc.mpc.qp imports this module)

    if isinstance(stages, StageBatch):  # already (M, N, ...) arrays
        disc, lin, ux, mu, e_lo, e_hi = stages.disc, stages.lin, stages.ux, stages.mu, stages.e_lo, stages.e_hi
    else:
        disc = _Stacked([s.disc for s in stages])
        lin = _Stacked([s.lin for s in stages])
        ux, mu, e_lo, e_hi = (np.stack([getattr(s, f) for s in stages]) for f in ("ux", "mu", "e_lo", "e_hi"))
    Phi, Bu, cd = disc.Phi, disc.Bu, disc.cd  # (M, N, 4, 4), (M, N, 4), (M, N, 4)
    Bn_prev = np.zeros((M, N + 1, 4))
    Bn_prev[:, 1:] = disc.Bn  # Bn_(k-1) of node k; 0 on the last stage
    Bn = Bn_prev[:, 1:]

    # Dynamics.
    A = np.zeros((M, N, NX, NX))
    A[:, :, :4, :4] = Phi
    B = tpl.B.copy()
    B[:, :, :4, 0] = np.einsum("mkij,mkj->mki", Phi, Bn_prev[:, :N]) + Bu
    c = np.zeros((M, N, NX))
    c[:, :, :4] = cd

    # Costs: x^k = y_k + Bn_(k-1) delta^k, so the tracking cost x'Qx adds Q Bn to the (y, delta)
    # entries and Bn'Q Bn to (delta, delta); the rest is in the template.
    H = tpl.H.copy()
    qb = tpl.track[:, 1:, None] * Bn * tpl.qd2  # (M, N, 4), zero where a node has no tracking cost
    H1 = H[:, 1:]
    H1[:, :, _Y, _D] += qb
    H1[:, :, _D, _Y] += qb
    H1[:, :, _D, _D] += np.einsum("mka,mka->mk", qb, Bn)

    # Constraint rows at nodes 1..N: the T_k = [I, Bn] parts on delta^k, and the speed- and
    # tire-dependent rows; everything constant is in the template.
    Cm = tpl.C.copy()
    C1 = Cm[:, 1:]
    inv = 1.0 / ux  # (M, N)
    ja = lin.ja_f  # (M, N, 2)
    b_rear = qp.params.b
    bn_uy, bn_r, bn_e = Bn[..., 0], Bn[..., 1], Bn[..., 3]
    C1[:, :, 0, _D] += bn_r
    C1[:, :, 1, _D] -= bn_r
    beta_d = inv * (bn_uy - b_rear * bn_r)
    C1[:, :, 2, 0] = inv
    C1[:, :, 2, 1] = -b_rear * inv
    C1[:, :, 2, _D] += beta_d
    C1[:, :, 3, 0] = -inv
    C1[:, :, 3, 1] = b_rear * inv
    C1[:, :, 3, _D] -= beta_d
    slip_d = ja[..., 0] * bn_uy + ja[..., 1] * bn_r
    C1[:, :, 4, 0] = ja[..., 0]
    C1[:, :, 4, 1] = ja[..., 1]
    C1[:, :, 4, _D] += slip_d
    C1[:, :, 5, 0] = -ja[..., 0]
    C1[:, :, 5, 1] = -ja[..., 1]
    C1[:, :, 5, _D] -= slip_d
    C1[:, :, 6, _D] += bn_e
    C1[:, :, 7, _D] -= bn_e
    hi = tpl.hi.copy()
    hi1 = hi[:, 1:]
    rmax = mu * GRAVITY * inv
    ar = lin.alpha_r_peak
    band = lin.alpha_f_band
    af0 = lin.alpha_f0
    hi1[:, :, 0] = rmax
    hi1[:, :, 1] = rmax
    hi1[:, :, 2] = ar
    hi1[:, :, 3] = ar
    hi1[:, :, 4] = band - af0
    hi1[:, :, 5] = band + af0
    hi1[:, :, 6] = e_hi
    hi1[:, :, 7] = -e_lo
    lo = tpl.lo.copy()
    # The root input's bound, once (branch 0).
    d_lo, d_hi = qp.root_bounds(delta_prev)
    if d_hi - d_lo < _ROOT_MIN_WIDTH:  # a fixed command: an interior point needs some room
        mid = 0.5 * (d_lo + d_hi)
        d_lo, d_hi = mid - 0.5 * _ROOT_MIN_WIDTH, mid + 0.5 * _ROOT_MIN_WIDTH
    lo[0, 0, _DBOX] = d_lo
    hi[0, 0, _DBOX] = d_hi

    xi0 = np.concatenate((np.asarray(x0, dtype=float), [float(delta_prev)]))
    return TreeQP(
        A=A, B=B, c=c, H=H, h=tpl.h, C=Cm, lo=lo, hi=hi, x0=xi0, Bn_prev=Bn_prev, assembler=qp,
        delta_prev=float(delta_prev),
    )


class _Stacked:
    """The fields of several stage models (DiscreteModel or LinearModel), each stacked (M, N, ...)."""

    def __init__(self, models: list):
        self._models = models

    def __getattr__(self, name: str) -> np.ndarray:
        return np.stack([getattr(m, name) for m in self._models])


@dataclass(frozen=True)
class _Template:
    """The numbers of a tree QP that depend only on the assembler (built once per ContingencyQP)."""

    B: np.ndarray
    H: np.ndarray
    h: np.ndarray
    C: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    qd2: np.ndarray  # (4,) 2 x tracking weights
    track: np.ndarray  # (M, N+1) 1 where the node has the tracking cost


def _template(qp: "ContingencyQP") -> _Template:
    tpl = getattr(qp, "_tree_template", None)
    if tpl is None:
        tpl = _make_template(qp)
        qp._tree_template = tpl
    return tpl


def _make_template(qp: "ContingencyQP") -> _Template:
    from cmpc.mpc.qp import Role  # local: cmpc.mpc.qp imports this module

    N, M = qp.N, qp.n_traj
    w, prm = qp.weights, qp.params
    B = np.zeros((M, N, NX, NU))
    B[:, :, 4, 0] = 1.0  # the state carries the previous steer
    qd2 = 2.0 * w.q_diag
    track = np.zeros((M, N + 1))
    H = np.zeros((M, N + 1, NW, NW))
    for j, role in enumerate(qp.roles):
        track[j, 1:] = 1.0 if role is Role.NOMINAL else 0.0
        track[j, N] = 1.0
        r = w.r_slew if role is Role.NOMINAL else w.r_slew_contingency
        if r > 0:  # r (delta^k - delta^(k-1))^2, k = 0..N-1
            H[j, :N, _D, _D] += 2.0 * r
            H[j, :N, _DPREV, _DPREV] += 2.0 * r
            H[j, :N, _D, _DPREV] -= 2.0 * r
            H[j, :N, _DPREV, _D] -= 2.0 * r
    H[:, :, np.arange(4), np.arange(4)] += track[..., None] * qd2  # tracking cost on y
    # Unused inputs: the root's slacks and the last node's steer.
    for col in (_SS, _SE, _SF):
        H[:, 0, col, col] += 1.0
    H[:, N, _D, _D] += 1.0
    h = np.zeros((M, N + 1, NW))
    h[:, 1:, _SS] = w.w_stab
    h[:, 1:, _SE] = w.w_env
    h[:, 1:, _SF] = w.w_steer

    Cm = np.zeros((M, N + 1, NC, NW))
    lo = np.full((M, N + 1, NC), -np.inf)
    hi = np.full((M, N + 1, NC), np.inf)
    C1 = Cm[:, 1:]
    C1[:, :, 0, 1], C1[:, :, 1, 1] = 1.0, -1.0  # r
    C1[:, :, 6, 3], C1[:, :, 7, 3] = 1.0, -1.0  # e
    # Steer at the end of stage k-1 in the steering envelope: delta^k on FOH stages, else delta^(k-1).
    dend = np.where(qp.horizon.foh_mask, _D, _DPREV)
    node = np.arange(N)
    C1[:, node, 4, dend] -= 1.0
    C1[:, node, 5, dend] += 1.0
    C1[:, :, 0:4, _SS] -= 1.0
    C1[:, :, 4:6, _SF] -= 1.0
    C1[:, :, 6:8, _SE] -= 1.0
    # Slew and steer bounds at nodes 1..N-1.
    v_dt = prm.delta_rate_max * qp.horizon.dt[: N - 1]
    Cm[:, 1:N, _SLEW, _D] = 1.0
    Cm[:, 1:N, _SLEW, _DPREV] = -1.0
    lo[:, 1:N, _SLEW] = -v_dt
    hi[:, 1:N, _SLEW] = v_dt
    Cm[:, 1:N, _DBOX, _D] = 1.0
    lo[:, 1:N, _DBOX] = -prm.delta_max
    hi[:, 1:N, _DBOX] = prm.delta_max
    for i, col in enumerate((_SS, _SE, _SF)):
        Cm[:, 1:, _SLACK0 + i, col] = 1.0
        lo[:, 1:, _SLACK0 + i] = 0.0
    Cm[0, 0, _DBOX, _D] = 1.0  # the root input's bound (its numbers change every step)
    for a in (B, H, h, Cm, lo, hi):
        a.flags.writeable = False
    return _Template(B=B, H=H, h=h, C=Cm, lo=lo, hi=hi, qd2=qd2, track=track)
