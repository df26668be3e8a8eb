"""The longitudinal contingency QP, stated as a tree (docs/design.md, "Speed and braking").

One root (the measured state, the last applied steer and force, and the shared first input
``(delta^0, fx^0)``) and one branch of N zero-order-hold stages per trajectory. Node k of branch j
has the stage state ``xi_k = [uy, r, dpsi, e, ux, s, delta^(k-1), fxs^(k-1)]`` and the input
``u_k = [delta^k, fxs^k, sigma_stab, sigma_env, sigma_tire, sigma_obs]`` (:data:`LONG_VARIABLES`);
``fxs = fx / (m g)``.

Rows of a node (:data:`LONG_ROWS`), soft ones one per side, each priced linearly:

- stability envelope (``sigma_stab``, ``w_stab``): yaw rate within ``mu g / ux_bar``, rear slip
  ``(uy - b r) / ux_bar`` within the derated rear peak (with ``LongStages.band_slope``, the
  front band and the rear peak are affine in the force of the stage before the node; with
  ``LongitudinalConfig.standstill_rows_off``, left out where ``ux_bar`` is below the slip floor);
- tire (``sigma_tire``, ``w_steer``): front slip inside the derated band; each axle's share of
  the force within ``band_fraction mu Fz`` of that axle (drive on the front, braking split), a
  bound on the total force per trajectory (nodes 1..N-1: the root's is bounded through the slew);
- road edges (``sigma_env``, ``w_env``);
- obstacles (``sigma_obs``, ``w_obstacle``): ``ux >= 0``, the lead gap, four region rows
  ``a_e e + a_s s <= b`` (:mod:`cmpc.mpc.longitudinal.obstacle_rows`);
- hard: steer limit and slew, force limits ``[-m brake_accel_max, m drive_accel_max]`` and slew
  ``m jerk_max dt``; at the root these bound the shared input from the applied steer and force.

The QP's speed variable is measured from the measured speed (:class:`SpeedOffset`, the tree's
``context``; :meth:`LongitudinalQP.unpack` adds it back), and a slack none of whose rows is present
at a node is held at 0 without its row ``s >= 0`` (:func:`_hold_unused_slacks`): the same QP, in
fewer interior-point iterations (docs/design.md, "The longitudinal step in C"). The dynamics and
rows of every step are written by one C call where ``cmpc.mpc.longitudinal._longstep`` is built
(:func:`cmpc.mpc.longitudinal.kernels.assembler`), by numpy otherwise.

Costs: the nominal tracks ``Q`` on ``x^k`` and ``q_ux (ux - ux_des(s_bar))^2`` at nodes 1..N, the
steer slew ``r_slew``; a contingency has ``Q`` on ``x^N`` only, no speed cost, the price
``-q_progress s^N`` of the progress it gives up, its slew ``r_slew_contingency`` and the proximal term on its first steers (and, with
``LongitudinalConfig.r_prox_force``, on its first forces); every trajectory pays the jerk
``r_jerk (fxs^k - fxs^(k-1))^2``. Trajectory weights scale a trajectory's whole cost.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cmpc.config.controller import Horizon, Weights
from cmpc.config.longitudinal import LongitudinalConfig
from cmpc.mpc.longitudinal.kernels import assembler
from cmpc.mpc.longitudinal.model import LongDiscreteModel, LongLinearModel
from cmpc.physics.vehicle import GRAVITY, SLIP_MIN_SPEED, VehicleParams
from cmpc.solvers.forms import QPData, TreeQP, TreeStructure

__all__ = ["LONG_VARIABLES", "LONG_ROWS", "N_REGION_ROWS", "LongStages", "LongitudinalQP", "SpeedOffset"]

LONG_VARIABLES = ("uy", "r", "dpsi", "e", "ux", "s", "delta_prev", "fxs_prev",
                  "delta", "fxs", "s_stab", "s_env", "s_tire", "s_obs")
V = {name: i for i, name in enumerate(LONG_VARIABLES)}
NX, NU = 8, 6
NW = NX + NU
SLACKS = ("s_stab", "s_env", "s_tire", "s_obs")
N_REGION_ROWS = 4  # region rows per node: a pop-out region and up to three observed obstacles
LONG_ROWS = (
    "yaw_hi", "yaw_lo", "rear_hi", "rear_lo", "front_hi", "front_lo", "edge_hi", "edge_lo",
    "ux_min", "lead", *(f"region{i}" for i in range(N_REGION_ROWS)),
    "steer_rate", "steer_limit", "fx_limit", "fx_rate", "friction_hi", "friction_lo",
    *(f"{s}_pos" for s in SLACKS),
)
R = {name: i for i, name in enumerate(LONG_ROWS)}
NC = len(LONG_ROWS)
_ASSEMBLE = assembler(LONG_VARIABLES, LONG_ROWS, N_REGION_ROWS)  # the C kernel, or None: numpy
_ROOT_MIN_WIDTH = 1e-9  # [rad] or [-]: narrowest interval for a root input (interior point)


@dataclass(frozen=True)
class LongStages:
    """Numbers of one update of the longitudinal QP, arrays (M, N, ...) over trajectories and stages.

    Attributes
    ----------
    disc : LongDiscreteModel
        Discrete stages (fields (M, N, ...)).
    lin : LongLinearModel
        Their linearization (front-slip model and envelopes of stage k-1 bound node k).
    ux_bar : ndarray, shape (M, N)
        The previous plan's speed at nodes 1..N [m/s] (the stability rows divide by it).
    mu : ndarray, shape (M,)
        Friction of each trajectory.
    e_lo, e_hi : ndarray, shape (M, N)
        Bounds on the CG's lateral error at nodes 1..N [m].
    ux_ref : ndarray, shape (N,)
        Nominal speed reference at nodes 1..N [m/s].
    lead : ndarray, shape (M, N)
        Largest CG progress behind the lead [m] (inf: no lead).
    region_e, region_s, region_b : ndarray, shape (M, N, N_REGION_ROWS)
        Region rows ``region_e e + region_s s <= region_b`` (inf: no row).
    band_slope : ndarray, shape (M, N, 2), optional
        Slopes of the front slip band and of the rear peak slip in the stage's force
        ``fxs = fx / (m g)`` about the force the stage was linearized at [rad]; with
        ``fxs_bar`` (M, N), the friction circle's coupling in the rows (None: the bands are
        frozen at that force).
    fxs_bar : ndarray, shape (M, N), optional
        The stages' operating force ``fx / (m g)``.
    """

    disc: LongDiscreteModel
    lin: LongLinearModel
    ux_bar: np.ndarray
    mu: np.ndarray
    e_lo: np.ndarray
    e_hi: np.ndarray
    ux_ref: np.ndarray
    lead: np.ndarray
    region_e: np.ndarray
    region_s: np.ndarray
    region_b: np.ndarray
    band_slope: np.ndarray | None = None
    fxs_bar: np.ndarray | None = None


class LongitudinalQP:
    """Assembler of the longitudinal CMPC/DMPC QP for a fixed horizon and set of trajectories.

    Parameters
    ----------
    horizon : Horizon
        Stage lengths (every stage is held constant: zero-order hold).
    n_traj : int
        Trajectories, nominal first (1 = DMPC).
    weights : Weights
        Tracking, slew, slack prices and the proximal term of the steering QP.
    speed : LongitudinalConfig
        Force limits, speed weight, jerk weight, obstacle price.
    params : VehicleParams
    control_period : float
        Time between two applied commands [s] (root slews).
    band_fraction : float
        Share of the friction the force bound allows, in (0, 1).
    trajectory_weights : sequence of float, optional
        One positive weight per trajectory scaling its whole cost (None: unweighted).
    """

    def __init__(self, horizon: Horizon, n_traj: int, weights: Weights, speed: LongitudinalConfig,
                 params: VehicleParams, control_period: float, band_fraction: float = 0.95,
                 trajectory_weights: Sequence[float] | None = None):
        if horizon.n < 2:
            raise ValueError(f"the QP needs a horizon of at least 2 stages, got {horizon.n}")
        if not (isinstance(n_traj, int) and n_traj >= 1):
            raise ValueError(f"n_traj must be an integer >= 1, got {n_traj!r}")
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control_period must be > 0, got {control_period}")
        if trajectory_weights is not None:
            trajectory_weights = tuple(float(v) for v in trajectory_weights)
            if len(trajectory_weights) != n_traj or not all(math.isfinite(v) and v > 0 for v in trajectory_weights):
                raise ValueError(f"trajectory_weights must be {n_traj} finite numbers > 0, got {trajectory_weights}")
        self.horizon, self.N, self.M = horizon, horizon.n, n_traj
        self.weights, self.speed, self.params = weights, speed, params
        self.control_period = float(control_period)
        self.band_fraction = float(band_fraction)
        self.trajectory_weights = trajectory_weights
        self._scale = np.ones(n_traj) if trajectory_weights is None else np.array(trajectory_weights)
        self._template()
        self._last: TreeQP | None = None

    # ------------------------------------------------------------------ once
    def _template(self) -> None:
        N, M = self.N, self.M
        w, sp, prm = self.weights, self.speed, self.params
        dt = self.horizon.dt
        g = GRAVITY
        # Dynamics' fixed part: the state carries the previous inputs.
        B = np.zeros((M, N, NX, NU))
        B[:, :, V["delta_prev"], 0] = 1.0
        B[:, :, V["fxs_prev"], 1] = 1.0
        self._B = B
        # Costs that do not change.
        H = np.zeros((M, N + 1, NW, NW))
        h = np.zeros((M, N + 1, NW))
        qd = 2.0 * w.q_diag  # over [uy, r, dpsi, e]
        for j in range(M):
            nodes = slice(1, N + 1) if j == 0 else slice(N, N + 1)
            for i in range(4):
                H[j, nodes, i, i] += qd[i]
            if j == 0:
                H[j, 1:, V["ux"], V["ux"]] += 2.0 * sp.q_ux
            rs = w.r_slew if j == 0 else w.r_slew_contingency
            for a, b_, r in (("delta", "delta_prev", rs), ("fxs", "fxs_prev", sp.r_jerk)):
                if r > 0:
                    H[j, :N, V[a], V[a]] += 2 * r
                    H[j, :N, V[b_], V[b_]] += 2 * r
                    H[j, :N, V[a], V[b_]] -= 2 * r
                    H[j, :N, V[b_], V[a]] -= 2 * r
        H *= self._scale[:, None, None, None]
        for s, price in zip(SLACKS, (w.w_stab, w.w_env, w.w_steer, sp.w_obstacle)):
            h[:, 1:, V[s]] = price
            H[:, 0, V[s], V[s]] += 1.0  # not variables at the root
        if M > 1 and sp.q_progress > 0:
            h[1:, N, V["s"]] -= sp.q_progress  # the contingency's progress at the horizon's end
        h *= self._scale[:, None, None]
        H[:, N, V["delta"], V["delta"]] += 1.0  # not variables at the last node
        H[:, N, V["fxs"], V["fxs"]] += 1.0
        # Proximal term on the contingencies' steers 1..prox_stages, and (LongitudinalConfig.
        # r_prox_shared, this QP's own) on the shared delta^0 toward each one's own linearization
        # steer, as in the steering QP (docs/design.md, "Steering smoothness").
        has_prox = M > 1 and w.r_prox_contingency > 0
        n_prox = min(w.prox_stages, N - 1) if has_prox else 0
        self._n_prox = n_prox
        self._prox2 = 2.0 * w.r_prox_contingency * self._scale[1:]
        self._prox_shared2 = 2.0 * sp.r_prox_shared * self._scale[1:] if has_prox else np.zeros(0)
        self._n_prox_fx = min(w.prox_stages, N - 1) if (M > 1 and sp.r_prox_force > 0) else 0
        self._prox2_fx = 2.0 * sp.r_prox_force * self._scale[1:]
        self._H, self._h = H, h

        # Rows whose numbers do not change.
        C = np.zeros((M, N + 1, NC, NW))
        lo = np.full((M, N + 1, NC), -np.inf)
        hi = np.full((M, N + 1, NC), np.inf)
        inp = slice(1, N)  # input rows at nodes 1..N-1 (the root's are set per step)
        C[:, :N, R["steer_rate"], V["delta"]] = 1.0
        C[:, :N, R["steer_rate"], V["delta_prev"]] = -1.0
        slew = prm.delta_rate_max * dt[: N - 1]
        lo[:, inp, R["steer_rate"]], hi[:, inp, R["steer_rate"]] = -slew, slew
        C[:, :N, R["steer_limit"], V["delta"]] = 1.0
        lo[:, inp, R["steer_limit"]], hi[:, inp, R["steer_limit"]] = -prm.delta_max, prm.delta_max
        self._fxs_lo, self._fxs_hi = -sp.brake_accel_max / g, sp.drive_accel_max / g
        # Friction bound of the total force in units of mu m g: each axle's share within its own
        # circle, |Fx_axle| <= band mu Fz_axle. Drive is on the front axle; braking is split.
        fzf, fzr = prm.b / prm.wheelbase, prm.a / prm.wheelbase  # static loads / (m g)
        bf = sp.brake_front_fraction
        self._drive_share = fzf
        self._brake_share = min(fzf / bf if bf > 0 else np.inf, fzr / (1.0 - bf) if bf < 1 else np.inf)
        C[:, :N, R["fx_limit"], V["fxs"]] = 1.0
        lo[:, inp, R["fx_limit"]], hi[:, inp, R["fx_limit"]] = self._fxs_lo, self._fxs_hi
        C[:, :N, R["fx_rate"], V["fxs"]] = 1.0
        C[:, :N, R["fx_rate"], V["fxs_prev"]] = -1.0
        jerk = sp.jerk_max / g * dt[: N - 1]
        lo[:, inp, R["fx_rate"]], hi[:, inp, R["fx_rate"]] = -jerk, jerk
        for name, sign in (("friction_hi", 1.0), ("friction_lo", -1.0)):
            C[:, inp, R[name], V["fxs"]] = sign
            C[:, inp, R[name], V["s_tire"]] = -1.0
        st = slice(1, N + 1)
        for name, var, sign in (("yaw_hi", "r", 1.0), ("yaw_lo", "r", -1.0), ("edge_hi", "e", 1.0),
                                ("edge_lo", "e", -1.0)):
            C[:, st, R[name], V[var]] = sign
        for name in ("yaw_hi", "yaw_lo", "rear_hi", "rear_lo"):
            C[:, st, R[name], V["s_stab"]] = -1.0
        for name in ("front_hi", "front_lo"):
            C[:, st, R[name], V["s_tire"]] = -1.0
        for name in ("edge_hi", "edge_lo"):
            C[:, st, R[name], V["s_env"]] = -1.0
        C[:, st, R["ux_min"], V["ux"]] = -1.0
        C[:, st, R["lead"], V["s"]] = 1.0
        for name in ("ux_min", "lead", *(f"region{i}" for i in range(N_REGION_ROWS))):
            C[:, st, R[name], V["s_obs"]] = -1.0
        for s in SLACKS:
            C[:, st, R[f"{s}_pos"], V[s]] = 1.0
            lo[:, st, R[f"{s}_pos"]] = 0.0
        self._C, self._lo, self._hi = C, lo, hi
        self.structure = self._structure()
        # Every step's constant part: the root's rows live in branch 0 only (the structure keeps
        # them in every branch: the flat form's pattern does not change).
        Cs = C.copy()
        Cs[1:, 0, R["steer_rate"]] = 0.0
        Cs[:, 0, R["steer_limit"]] = 0.0
        Cs[0, 0, R["steer_limit"], V["delta"]] = 1.0
        Cs[1:, 0, R["fx_limit"]] = 0.0
        Cs[1:, 0, R["fx_rate"]] = 0.0
        Cs[0, 0, R["steer_rate"]] = 0.0
        self._C_step = Cs
        # ux >= 0 is a row only below this speed of the previous plan (per stage, see _assemble_numpy).
        self._near = self.speed.brake_accel_max * self.horizon.dt + SLIP_MIN_SPEED
        # Which rows each slack relaxes (_hold_unused_slacks), and each slack's own row s >= 0.
        uses = (Cs[0, 1] != 0.0)[:, [V[name] for name in SLACKS]].T.astype(float)  # (slacks, rows)
        for name in SLACKS:
            uses[SLACKS.index(name), R[f"{name}_pos"]] = 0.0
        self._slack_rows = uses.T.copy()  # (rows, slacks)

    def _structure(self) -> TreeStructure:
        N, M = self.N, self.M
        var = np.ones((M, N + 1, NW), dtype=bool)
        var[:, 0] = False
        var[:, 0, [V["delta"], V["fxs"]]] = True
        var[:, N, [V["delta"], V["fxs"]]] = False
        A = np.zeros((M, N, NX, NX), dtype=bool)
        A[:, :, :6, :6] = True
        B = self._B != 0
        B[:, :, :6, 0:2] = True
        H = self._H != 0
        slack_vars = [V[name] for name in SLACKS]
        H[:, 1:, slack_vars, slack_vars] = True  # a slack no row uses is held at 0 (_hold_unused_slacks)
        if self._n_prox:
            H[1:, 1 : self._n_prox + 1, V["delta"], V["delta"]] = True
        if np.any(self._prox_shared2 > 0):
            H[1:, 0, V["delta"], V["delta"]] = True
        if self._n_prox_fx:
            H[1:, 1 : self._n_prox_fx + 1, V["fxs"], V["fxs"]] = True
        C = self._C != 0
        st = slice(1, N + 1)
        for name in ("rear_hi", "rear_lo"):
            C[:, st, R[name], [V["uy"], V["r"], V["fxs_prev"]]] = True
        for name in ("front_hi", "front_lo"):
            C[:, st, R[name], [V["uy"], V["r"], V["ux"], V["delta_prev"], V["fxs_prev"]]] = True
        for i in range(N_REGION_ROWS):
            C[:, st, R[f"region{i}"], [V["e"], V["s"]]] = True
        C[0, 0, R["fx_rate"], V["fxs_prev"]] = True
        return TreeStructure(var, A, B, H, C)

    # ------------------------------------------------------------------ every step
    def tree(self, x0: np.ndarray, delta_prev: float, fx_prev: float, stages: LongStages,
             prox_ref: np.ndarray | None = None, prox_ref_fx: np.ndarray | None = None) -> TreeQP:
        """The tree form of one control step's QP.

        Parameters
        ----------
        x0 : ndarray, shape (6,)
            Measured ``[uy, r, dpsi, e, ux, s]``.
        delta_prev : float
            Applied steer [rad].
        fx_prev : float
            Applied longitudinal force [N].
        stages : LongStages
        prox_ref : ndarray, shape (M, N), optional
            Steers the stages were linearized about (reference of the proximal term).
        prox_ref_fx : ndarray, shape (M, N), optional
            Forces [N] the stages were linearized about (reference of the force's proximal term).

        Returns
        -------
        TreeQP
        """
        N, M = self.N, self.M
        prm = self.params
        disc, lin = stages.disc, stages.lin
        if disc.Phi.shape[:2] != (M, N):
            raise ValueError(f"expected stage data of shape ({M}, {N}, ...), got {disc.Phi.shape[:2]}")
        H = self._H.copy()
        h = self._h.copy()
        q_ux = self.speed.q_ux * self._scale[0]
        h[0, 1:, V["ux"]] -= 2.0 * q_ux * stages.ux_ref
        shared = bool(np.any(self._prox_shared2 > 0))
        if prox_ref is not None and (self._n_prox or shared):
            ref = np.asarray(prox_ref, dtype=float)
            if ref.shape != (M, N) or not np.all(np.isfinite(ref)):
                raise ValueError(f"prox_ref must be finite with shape ({M}, {N}), got {ref.shape}")
            if self._n_prox:
                nodes = slice(1, self._n_prox + 1)
                H[1:, nodes, V["delta"], V["delta"]] += self._prox2[:, None]
                h[1:, nodes, V["delta"]] -= self._prox2[:, None] * ref[1:, nodes]
            if shared:
                H[1:, 0, V["delta"], V["delta"]] += self._prox_shared2
                h[1:, 0, V["delta"]] -= self._prox_shared2 * ref[1:, 0]
        if prox_ref_fx is not None and self._n_prox_fx:
            ref = np.asarray(prox_ref_fx, dtype=float) / (prm.mass * GRAVITY)
            if ref.shape != (M, N) or not np.all(np.isfinite(ref)):
                raise ValueError(f"prox_ref_fx must be finite with shape ({M}, {N}), got {ref.shape}")
            nodes = slice(1, self._n_prox_fx + 1)
            H[1:, nodes, V["fxs"], V["fxs"]] += self._prox2_fx[:, None]
            h[1:, nodes, V["fxs"]] -= self._prox2_fx[:, None] * ref[1:, nodes]

        x0 = np.asarray(x0, dtype=float)
        offset = float(x0[V["ux"]])
        if _ASSEMBLE is not None:
            A, B, c, C, lo, hi = self._assemble_c(stages, offset, H, h)
        else:
            A, B, c, C, lo, hi = self._assemble_numpy(stages)

        # The root: the shared input's bounds (branch 0), from the applied steer and force.
        d_lo, d_hi = _widen(*prm.steer_window(float(delta_prev), self.control_period))
        lo[0, 0, R["steer_limit"]], hi[0, 0, R["steer_limit"]] = d_lo, d_hi
        fxs_prev = float(fx_prev) / (prm.mass * GRAVITY)
        f_lo, f_hi = _widen(self._fxs_lo, self._fxs_hi)
        lo[0, 0, R["fx_limit"]], hi[0, 0, R["fx_limit"]] = f_lo, f_hi
        jerk = self.speed.jerk_max / GRAVITY * self.control_period
        lo[0, 0, R["fx_rate"]], hi[0, 0, R["fx_rate"]] = -jerk, jerk

        if _ASSEMBLE is None:  # the kernel held them
            _hold_unused_slacks(H, h, lo, hi, self._slack_rows)
        xi0 = np.concatenate((x0, [float(delta_prev), fxs_prev]))
        if _ASSEMBLE is not None:  # the kernel moved c, lo and hi
            if offset != 0.0:
                h += offset * H[..., V["ux"]]
                xi0[V["ux"]] -= offset
        else:
            _offset_speed(A, c, H, h, C, lo, hi, xi0, offset)
        tree = TreeQP(A=A, B=B, c=c, H=H, h=h, C=C, lo=lo, hi=hi, x0=xi0, structure=self.structure,
                      context=SpeedOffset(offset))
        self._last = tree
        return tree

    def _assemble_numpy(self, stages: LongStages):
        """Dynamics and rows of one step in numpy: ``A, B, c, C, lo, hi`` (the root's bounds unset)."""
        N, M = self.N, self.M
        prm = self.params
        disc, lin = stages.disc, stages.lin
        A = np.zeros((M, N, NX, NX))
        A[:, :, :6, :6] = disc.Phi
        B = self._B.copy()
        B[:, :, :6, 0:2] = disc.G
        c = np.zeros((M, N, NX))
        c[:, :, :6] = disc.cd
        C, lo, hi = self._C_step.copy(), self._lo.copy(), self._hi.copy()
        st = slice(1, N + 1)
        ux_bar = np.maximum(stages.ux_bar, SLIP_MIN_SPEED)
        r_max = stages.mu[:, None] * GRAVITY / ux_bar
        hi[:, st, R["yaw_hi"]] = r_max
        hi[:, st, R["yaw_lo"]] = r_max
        inv = 1.0 / ux_bar
        for name, sign in (("rear_hi", 1.0), ("rear_lo", -1.0)):
            C[:, st, R[name], V["uy"]] = sign * inv
            C[:, st, R[name], V["r"]] = -sign * prm.b * inv
            hi[:, st, R[name]] = lin.alpha_r_peak
            if stages.band_slope is not None:  # peak(fxs) ~ peak + slope (fxs - fxs_bar), stage k-1's force
                C[:, st, R[name], V["fxs_prev"]] = -stages.band_slope[..., 1]
                hi[:, st, R[name]] -= stages.band_slope[..., 1] * stages.fxs_bar
        ja, a0, band = lin.ja_f, lin.alpha_f0, lin.alpha_f_band
        for name, sign in (("front_hi", 1.0), ("front_lo", -1.0)):
            C[:, st, R[name], V["uy"]] = sign * ja[..., 0]
            C[:, st, R[name], V["r"]] = sign * ja[..., 1]
            C[:, st, R[name], V["ux"]] = sign * ja[..., 2]
            C[:, st, R[name], V["delta_prev"]] = -sign
            hi[:, st, R[name]] = band - sign * a0
            if stages.band_slope is not None:
                C[:, st, R[name], V["fxs_prev"]] = -stages.band_slope[..., 0]
                hi[:, st, R[name]] -= stages.band_slope[..., 0] * stages.fxs_bar
        # ux >= 0 only where the previous plan is within one stage's braking of standstill:
        # elsewhere it cannot bind, and a row whose side the solver's start (ux = 0) sat on cost
        # about 12 interior-point iterations (measured: 17 -> 29 at the median, before the speed
        # offset moved the start to the measured speed).
        near = stages.ux_bar <= self._near
        hi[:, st, R["ux_min"]] = np.where(near, 0.0, np.inf)
        hi[:, st, R["edge_hi"]] = stages.e_hi
        hi[:, st, R["edge_lo"]] = -stages.e_lo
        hi[:, st, R["lead"]] = stages.lead
        for i in range(N_REGION_ROWS):
            C[:, st, R[f"region{i}"], V["e"]] = stages.region_e[..., i]
            C[:, st, R[f"region{i}"], V["s"]] = stages.region_s[..., i]
            hi[:, st, R[f"region{i}"]] = stages.region_b[..., i]
        if self.speed.standstill_rows_off:
            # A node the previous plan reaches at a standstill: a car at rest does not slide, and
            # the slip angles there are quotients of the speed floor; the rows are not applied.
            still = stages.ux_bar < SLIP_MIN_SPEED
            for name in ("yaw_hi", "yaw_lo", "rear_hi", "rear_lo", "front_hi", "front_lo"):
                hi[:, st, R[name]] = np.where(still, np.inf, hi[:, st, R[name]])
        band_mu = self.band_fraction * stages.mu[:, None]
        hi[:, 1:N, R["friction_hi"]] = band_mu * self._drive_share
        hi[:, 1:N, R["friction_lo"]] = band_mu * self._brake_share

        return A, B, c, C, lo, hi

    def _assemble_c(self, stages: LongStages, offset: float, H: np.ndarray, h: np.ndarray):
        """:meth:`_assemble_numpy` in one C call (``_longstep.c``, assemble), the speed offset's
        moves of ``c``, ``lo`` and ``hi`` and :func:`_hold_unused_slacks` (in ``H``, ``h``) included."""
        N, M = self.N, self.M
        disc, lin = stages.disc, stages.lin
        f64 = np.ascontiguousarray
        slope = stages.band_slope
        q = np.array([GRAVITY, self.params.b, SLIP_MIN_SPEED, float(self.speed.standstill_rows_off),
                      float(slope is not None), self.band_fraction, self._drive_share, self._brake_share, offset])
        zeros = np.zeros((M, N))
        out = (np.empty((M, N, NX, NX)), np.empty((M, N, NX, NU)), np.empty((M, N, NX)), np.empty(self._C.shape),
               np.empty(self._lo.shape), np.empty(self._hi.shape))
        _ASSEMBLE(self._B, self._C_step, self._lo, self._hi, f64(disc.Phi, float), f64(disc.G, float),
                  f64(disc.cd, float), f64(stages.ux_bar, float), f64(lin.alpha_r_peak, float),
                  f64(lin.alpha_f0, float), f64(lin.alpha_f_band, float),
                  zeros if stages.fxs_bar is None else f64(stages.fxs_bar, float), f64(stages.e_lo, float),
                  f64(stages.e_hi, float), f64(stages.lead, float), f64(lin.ja_f, float),
                  np.zeros((M, N, 2)) if slope is None else f64(slope, float), f64(stages.region_e, float),
                  f64(stages.region_s, float), f64(stages.region_b, float), f64(stages.mu, float), self._near, q,
                  self._slack_rows, *out, H, h)
        return out

    def update(self, x0, delta_prev, fx_prev, stages: LongStages, prox_ref=None, prox_ref_fx=None) -> QPData:
        """The QP of one control step, flat form deferred with its tree (as :meth:`tree`).

        Parameters
        ----------
        x0, delta_prev, fx_prev, stages, prox_ref, prox_ref_fx
            As in :meth:`tree`.
        """
        return self.tree(x0, delta_prev, fx_prev, stages, prox_ref, prox_ref_fx).flat()

    def unpack(self, z: np.ndarray, qp: "QPData | TreeQP | None" = None) -> dict[str, np.ndarray]:
        """The trajectories of a flat solution.

        Parameters
        ----------
        z : ndarray, shape (n,)
        qp : QPData or TreeQP, optional
            The QP ``z`` solves (default: the last built).

        Returns
        -------
        dict of str to ndarray
            ``"x"`` (M, N+1, 6), ``"delta"`` and ``"fx"`` [N] (M, N) node inputs, and the slacks
            ``"slack_stab"``, ``"slack_env"``, ``"slack_tire"``, ``"slack_obs"`` (M, N) at nodes 1..N.
        """
        tree = self._last if qp is None else (qp if isinstance(qp, TreeQP) else qp.tree)
        if tree is None or tree.structure is not self.structure:
            raise ValueError("not a QP of this assembler (build one with update or tree first)")
        w = tree.to_tree(z)
        N = self.N
        x = w[:, :, :6].copy()
        if isinstance(tree.context, SpeedOffset):
            x[..., V["ux"]] += tree.context.ux
        out = {
            "x": x,
            "delta": w[:, :N, V["delta"]].copy(),
            "fx": w[:, :N, V["fxs"]] * (self.params.mass * GRAVITY),
        }
        for s in SLACKS:
            out["slack_" + s[2:]] = w[:, 1:, V[s]].copy()
        return out


@dataclass(frozen=True)
class SpeedOffset:
    """The speed the QP's speed variable is measured from: ``ux = SpeedOffset.ux + ux_qp`` [m/s].

    :meth:`LongitudinalQP.tree` states the QP in ``ux - ux0``, ``ux0`` the measured speed (the
    tree's ``context``); :meth:`LongitudinalQP.unpack` adds it back. The same QP, translated:
    the interior point starts at zero, which is the car at its own speed rather than at rest
    (docs/design.md, "The longitudinal step in C").
    """

    ux: float


def _offset_speed(A, c, H, h, C, lo, hi, xi0, offset: float) -> None:
    """Translate the speed variable by ``offset`` in place: ``ux = offset + ux'`` at every node.

    ``x_(k+1) = A x_k + ... + c`` becomes ``c' = c + offset (A e_ux - e_ux)``; the cost gains the
    linear term ``offset H e_ux`` (and a constant, dropped); a row ``lo <= C w <= hi`` shifts
    both sides by ``offset C e_ux``; the root's speed is ``x0 - offset``.
    """
    if offset == 0.0:
        return
    u = V["ux"]
    c += offset * A[..., u]
    c[..., u] -= offset
    h += offset * H[..., u]
    shift = offset * C[..., u]
    lo -= shift
    hi -= shift
    xi0[u] -= offset


_SLACK_VARS = [V[name] for name in SLACKS]
_SLACK_POS = [R[f"{name}_pos"] for name in SLACKS]


def _hold_unused_slacks(H, h, lo, hi, slack_rows) -> None:
    """At a node where every row a slack relaxes is absent (both sides infinite: no obstacle, no
    lead, a standstill node's slip rows), hold the slack at 0 with a unit cost instead of its row
    ``s >= 0`` and its price: the same solution, one row side fewer (in place; nodes 1..N).

    Parameters
    ----------
    H, h, lo, hi : ndarray
        The tree's costs and row bounds.
    slack_rows : ndarray, shape (NC, len(SLACKS))
        1 where a row uses a slack (its own row ``s >= 0`` excluded).
    """
    present = (np.isfinite(lo[:, 1:]) | np.isfinite(hi[:, 1:])).astype(float)
    unused = (present @ slack_rows) == 0.0  # (M, N, slacks)
    if not unused.any():
        return
    nodes = (slice(None), slice(1, None))
    pos = lo[nodes + (_SLACK_POS,)]
    lo[nodes + (_SLACK_POS,)] = np.where(unused, -np.inf, pos)
    diag = H[nodes + (_SLACK_VARS, _SLACK_VARS)]
    H[nodes + (_SLACK_VARS, _SLACK_VARS)] = np.where(unused, 1.0, diag)
    h[nodes + (_SLACK_VARS,)] = np.where(unused, 0.0, h[nodes + (_SLACK_VARS,)])


def _widen(lo: float, hi: float) -> tuple[float, float]:
    """An interval at least ``_ROOT_MIN_WIDTH`` wide (a pinned input still leaves some room)."""
    if hi - lo < _ROOT_MIN_WIDTH:
        mid = 0.5 * (lo + hi)
        return mid - 0.5 * _ROOT_MIN_WIDTH, mid + 0.5 * _ROOT_MIN_WIDTH
    return lo, hi
