"""The contingency QP written in CVXPY with parameters, as a careful user would.

Two uses: the speed baseline of ``cmpc bench`` (CVXPY + Clarabel with parameters, so
canonicalization happens once and each step only sets parameter values), and an independent
formulation of (5a)-(5f) — written from the paper, not from :mod:`cmpc.mpc.qp`'s matrices — whose
solution the tests compare with ours.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from cmpc.config.controller import Horizon, Weights
from cmpc.mpc.qp import Role, StageData, proximal_weights
from cmpc.physics.vehicle import GRAVITY, VehicleParams

__all__ = ["CvxpyContingencyQP"]


class CvxpyContingencyQP:
    """Parametrized CVXPY problem for one horizon and set of trajectory roles."""

    def __init__(
        self,
        horizon: Horizon,
        roles: tuple[Role, ...],
        weights: Weights,
        params: VehicleParams,
        control_period: float,
    ):
        unsupported = [n for n in ("r_move_change",) if getattr(weights, n) != 0]
        if unsupported:
            raise ValueError(f"the CVXPY statement writes the default cost only; Weights.{unsupported[0]} "
                             f"must be 0 here, got {getattr(weights, unsupported[0])}")
        N = horizon.n
        self.N = N
        self.roles = tuple(roles)
        self.params = params
        self.control_period = control_period
        w = weights
        end_input = np.where(horizon.foh_mask, np.arange(N) + 1, np.arange(N))
        # Nodes 1..N at or before Weights.stab_priority_start: the stability slack's price is the paper's there.
        self._stab_paper = np.cumsum(horizon.dts) <= weights.stab_priority_start + 1e-9
        foh = horizon.foh_mask
        dt = horizon.dt
        v = params.delta_rate_max
        # Phi_0 x0 as one parameter: a parameter times a parameter is not DPP.
        self.phi0x0 = cp.Parameter(4, name="phi0_x0")
        self.d_lo = cp.Parameter(name="delta0_lo")
        self.d_hi = cp.Parameter(name="delta0_hi")
        self.d_prev = cp.Parameter(name="delta_prev")
        self.per: list[dict] = []
        cost = 0
        cons = []
        delta0 = cp.Variable(name="delta0")
        self.delta0 = delta0
        qd = w.q_diag
        r_prox = proximal_weights(w, self.roles)  # per trajectory (0: no proximal term)
        for j, role in enumerate(self.roles):
            P = {
                "Phi": [None] + [cp.Parameter((4, 4), name=f"Phi{j}_{k}") for k in range(1, N)],
                "phi0x0": cp.Parameter(4, name=f"phi0x0{j}"),
                "Bu": cp.Parameter((N, 4), name=f"Bu{j}"),
                "Bn": cp.Parameter((N, 4), name=f"Bn{j}"),
                "cd": cp.Parameter((N, 4), name=f"cd{j}"),
                "rmax": cp.Parameter(N, name=f"rmax{j}"),
                "inv_ux": cp.Parameter(N, name=f"inv_ux{j}"),
                "ar_peak": cp.Parameter(N, name=f"ar_peak{j}"),
                "ja0": cp.Parameter(N, name=f"ja0{j}"),
                "ja1": cp.Parameter(N, name=f"ja1{j}"),
                "af0": cp.Parameter(N, name=f"af0{j}"),
                "band": cp.Parameter(N, name=f"band{j}"),
                "e_lo": cp.Parameter(N, name=f"e_lo{j}"),
                "e_hi": cp.Parameter(N, name=f"e_hi{j}"),
            }
            X = cp.Variable((N, 4), name=f"x{j}")  # nodes 1..N
            D = cp.Variable(N - 1, name=f"d{j}")  # nodes 1..N-1
            ss = cp.Variable(N, nonneg=True, name=f"ss{j}")
            se = cp.Variable(N, nonneg=True, name=f"se{j}")
            sf = cp.Variable(N, nonneg=True, name=f"sf{j}")
            delta = cp.hstack([cp.reshape(delta0, (1,), order="C"), D])
            P.update(X=X, D=D, ss=ss, se=se, sf=sf)
            for k in range(N):
                free = P["phi0x0"] if k == 0 else P["Phi"][k] @ X[k - 1]
                rhs = free + P["Bu"][k] * delta[k] + P["cd"][k]
                if foh[k]:
                    rhs = rhs + P["Bn"][k] * delta[k + 1]
                cons.append(X[k] == rhs)
            uy, r, e = X[:, 0], X[:, 1], X[:, 3]
            dend = delta[end_input]
            relative = w.relative_for(role is Role.CONTINGENCY)
            if relative:  # slacks as fractions of their bounds (docs/design.md, "Relative slacks")
                P["corridor"] = cp.Parameter(N, nonneg=True, name=f"corridor{j}")
                for name in ("price_stab", "price_env", "price_steer"):  # per fraction of the bound
                    P[name] = cp.Parameter(N, nonneg=True, name=f"{name}{j}")
                s_r, s_a = cp.multiply(P["rmax"], ss), cp.multiply(P["ar_peak"], ss)
                s_f, s_e = cp.multiply(P["band"], sf), cp.multiply(P["corridor"], se)
            else:
                s_r, s_a, s_f, s_e = ss, ss, sf, se
            cons += [
                cp.abs(r) <= P["rmax"] + s_r,
                cp.abs(cp.multiply(P["inv_ux"], uy - params.b * r)) <= P["ar_peak"] + s_a,
                cp.abs(P["af0"] + cp.multiply(P["ja0"], uy) + cp.multiply(P["ja1"], r) - dend) <= P["band"] + s_f,
                e <= P["e_hi"] + s_e,
                e >= P["e_lo"] - s_e,
                cp.abs(D) <= params.delta_max,
                cp.abs(delta[1:] - delta[:-1]) <= v * dt[: N - 1],
            ]
            nodes = slice(None) if role is Role.NOMINAL else slice(N - 1, N)
            for i in range(4):
                if qd[i] > 0:
                    cost += qd[i] * cp.sum_squares(X[nodes, i])
                    if role is not Role.NOMINAL and w.q_contingency_path > 0 and N > 1:  # nodes 1..N-1
                        cost += w.q_contingency_path * qd[i] * cp.sum_squares(X[: N - 1, i])
            r_slew = w.r_slew if role is Role.NOMINAL else w.r_slew_contingency
            if r_slew > 0:
                cost += r_slew * (cp.sum_squares(delta[1:] - delta[:-1]) + cp.square(delta0 - self.d_prev))
            k_tail = min(w.prox_stages + 1, N)  # a contingency's moves into inputs k > prox_stages
            if role is not Role.NOMINAL and w.r_slew_contingency_tail > 0 and k_tail < N:
                cost += w.r_slew_contingency_tail * cp.sum_squares(delta[k_tail:] - delta[k_tail - 1:-1])
            if relative:  # max(q_e L^2 F^rank, slack_floor w b) per node
                cost += P["price_stab"] @ ss + P["price_env"] @ se + P["price_steer"] @ sf
            else:
                cost += w.w_stab * cp.sum(ss) + w.w_env * cp.sum(se) + w.w_steer * cp.sum(sf)
            for quad, slack in ((w.w_stab_quad, ss), (w.w_env_quad, se), (w.w_steer_quad, sf)):
                if quad > 0:  # the slack prices' quadratic parts
                    cost += quad * cp.sum_squares(slack)
            # Proximal term r (delta^k - ref^k)^2, k = 1..n_prox, as (s delta^k - s ref^k)^2 with
            # s = sqrt(r) or 0 (no reference): a parameter times a variable keeps the problem DPP.
            n_prox = min(w.prox_stages, N - 1)
            if r_prox[j] > 0 and n_prox > 0:
                P["prox_s"] = cp.Parameter(nonneg=True, name=f"prox_s{j}")
                P["prox_sref"] = cp.Parameter(n_prox, name=f"prox_sref{j}")
                cost += cp.sum_squares(P["prox_s"] * D[:n_prox] - P["prox_sref"])
            if r_prox[j] > 0 and w.r_prox_shared > 0:
                # The same term on the shared delta^0, r_shared (delta^0 - ref_j^0)^2.
                P["prox_s0"] = cp.Parameter(nonneg=True, name=f"prox_s0{j}")
                P["prox_sref0"] = cp.Parameter(name=f"prox_sref0{j}")
                cost += cp.square(P["prox_s0"] * delta0 - P["prox_sref0"])
            self.per.append(P)
        self.r_prox, self.r_prox_shared, self.weights = r_prox, w.r_prox_shared, w
        cons += [delta0 >= self.d_lo, delta0 <= self.d_hi]
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def set(
        self, x0: np.ndarray, delta_prev: float, stages: list[StageData], prox_ref: np.ndarray | None = None
    ) -> None:
        """Set the parameter values of one control step (same inputs as ContingencyQP.update).

        Parameters
        ----------
        x0 : ndarray, shape (4,)
            Measured MPC state.
        delta_prev : float
            Last applied steer [rad].
        stages : list of StageData
            One per trajectory.
        prox_ref : ndarray, shape (trajectories, N), optional
            Steer of the linearization point: the contingencies' proximal reference (None: no
            proximal term).
        """
        p = self.params
        self.d_prev.value = float(delta_prev)
        step = p.delta_rate_max * self.control_period
        self.d_lo.value = max(-p.delta_max, delta_prev - step)
        self.d_hi.value = min(p.delta_max, delta_prev + step)
        for j, (P, st) in enumerate(zip(self.per, stages)):
            if "prox_s" in P:
                on = prox_ref is not None
                n_prox = P["prox_sref"].shape[0]
                P["prox_s"].value = float(np.sqrt(self.r_prox[j])) if on else 0.0
                ref = np.asarray(prox_ref, dtype=float)[j, 1 : 1 + n_prox] if on else np.zeros(n_prox)
                P["prox_sref"].value = P["prox_s"].value * ref
            if "prox_s0" in P:
                P["prox_s0"].value = float(np.sqrt(self.r_prox_shared)) if prox_ref is not None else 0.0
                P["prox_sref0"].value = P["prox_s0"].value * (float(prox_ref[j][0]) if prox_ref is not None else 0.0)
            for k in range(1, self.N):
                P["Phi"][k].value = st.disc.Phi[k]
            P["phi0x0"].value = st.disc.Phi[0] @ np.asarray(x0, dtype=float)
            P["Bu"].value = st.disc.Bu
            P["Bn"].value = st.disc.Bn
            P["cd"].value = st.disc.cd
            P["rmax"].value = st.mu * GRAVITY / st.ux
            P["inv_ux"].value = 1.0 / st.ux
            P["ar_peak"].value = st.lin.alpha_r_peak
            P["ja0"].value = st.lin.ja_f[:, 0]
            P["ja1"].value = st.lin.ja_f[:, 1]
            P["af0"].value = st.lin.alpha_f0
            P["band"].value = st.lin.alpha_f_band
            P["e_lo"].value = st.e_lo
            P["e_hi"].value = st.e_hi
            if "corridor" in P:  # as cmpc.mpc.stages.StageView.corridor
                half = 0.5 * (np.asarray(st.e_hi, dtype=float) - np.asarray(st.e_lo, dtype=float))
                corridor = np.where(np.isfinite(half), np.maximum(half, 0.1), 1.0)
                P["corridor"].value = corridor
                unit = self.weights.q_e * corridor**2
                f_stab, f_env, f_steer = self.weights.slack_price_factors()
                floor = self.weights.slack_floor
                w = self.weights
                b_stab = np.maximum(P["rmax"].value, P["ar_peak"].value)
                P["price_stab"].value = np.where(self._stab_paper, w.w_stab * b_stab,
                                                 np.maximum(f_stab * unit, floor * w.w_stab * b_stab))
                P["price_env"].value = np.maximum(f_env * unit, floor * w.w_env * corridor)
                P["price_steer"].value = np.maximum(f_steer * unit, floor * w.w_steer * P["band"].value)

    def solve(self, solver: str = "CLARABEL", **kwargs) -> tuple[str, float | None, float]:
        """Solve; returns ``(status, delta0, wall time [s])``."""
        t0 = time.perf_counter()
        self.problem.solve(solver=solver, **kwargs)
        elapsed = time.perf_counter() - t0
        d0 = self.delta0.value
        return self.problem.status, (None if d0 is None else float(d0)), elapsed
