"""do-mpc as a nonlinear peer: its multi-stage NMPC (IPOPT) on the nonlinear Fiala model.

A reference for time and outcome, not a second implementation of cmpc's controller
(docs/design.md, "Peers"). The model is the plant's: exact path-relative kinematics, the
Fiala brush tire with one friction coefficient, the speed held at the profile's value; the
state ``[s, e, dpsi, uy, r, delta]``, the input the steer rate (bounded by the hardware limit),
the steer itself bounded by its limit. Curvature, road edges and target speed along the
horizon are functions of the predicted progress ``s`` (linear interpolants of the road's
numbers), so every stage sees the road where the plan puts the car.

* Scenarios: the friction ``mu`` is do-mpc's uncertain parameter, with the values nominal
  first, then the contingencies (``n_robust = 1``: the tree branches once, after the first
  input, which all scenarios share: the structure of eq. (5f)). DMPC has the nominal value alone.
* Cost (paper 5a-5b): do-mpc sums one stage cost over all scenarios; the contingency
  trajectory's tracking and slew cost is switched off by a weight that is 1 at the nominal
  ``mu`` and 0 at a contingency's (exact at those values), the terminal cost
  ``dpsi^2 + e^2`` applies to every scenario.
* Envelopes: the road edges (body width included) and the stability envelope (yaw rate,
  rear slip at the rear tire's peak, each with the scenario's ``mu``) are do-mpc soft
  constraints priced like the QP's slacks (500 and 50).
* Horizon: do-mpc needs one step length. It gets the same number of stages and the same
  look-ahead (N stages of ``sum(dt) / N``: 50 x 0.244 s for the default 10 x 20 ms + 40 x
  300 ms), collocation on each.
* Closed loop: the plant (:class:`cmpc.sim.plant.Plant`), the steering actuator, a control
  period longer than cmpc's (0.1 s by default: IPOPT needs far more than 20 ms a step), and
  the command ``delta_0 + v_0 * period``.

Needs the ``peers`` extra (casadi, do-mpc).
"""

from __future__ import annotations

import contextlib
import io
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from cmpc.config.controller import ControllerConfig
from cmpc.physics.vehicle import normal_loads
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.actuator import SteeringActuator
from cmpc.sim.plant import Plant

__all__ = ["DoMpcRun", "DoMpcPeer", "require_do_mpc", "run_do_mpc"]

GRAVITY = 9.81


def require_do_mpc():
    """Import do-mpc, or raise ImportError naming the extra that installs it."""
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            # Its import says which optional features (ONNX, OPC UA, PyTorch) are absent.
            warnings.filterwarnings("ignore", category=UserWarning, module="do_mpc")
            import do_mpc
    except ImportError as err:
        raise ImportError("the do-mpc peer needs the optional extra 'peers': pip install 'cmpc[peers]'") from err
    return do_mpc


def _fiala(ca, alpha, mu, fz, c):
    """The Fiala brush force (same as :func:`cmpc.tire.fiala`) as a casadi expression.

    The cubic at ``tan(alpha)`` clamped to the sliding limit ``3 mu fz / C`` equals ``-mu fz
    sign(alpha)`` there, so the clamp gives the saturated branch without a switch (continuous
    slope, which IPOPT needs).
    """
    sat = 3.0 * mu * fz / c  # tan of the sliding slip angle
    t = ca.fmin(ca.fmax(ca.tan(alpha), -sat), sat)
    return -c * t + c**2 / (3.0 * mu * fz) * ca.fabs(t) * t - c**3 / (27.0 * mu**2 * fz**2) * t**3


def _smooth_profile(ca, grid: np.ndarray, values: np.ndarray, width: float = 0.5):
    """``f(s)``: the sampled profile as a sum of smooth steps (``tanh`` over ``width`` metres).

    The road's curvature jumps where an arc starts; a linear interpolant's kink there (and
    its zero second derivative) stalls IPOPT, a smooth step of the same size does not.
    """
    values = np.asarray(values, dtype=float)
    jumps = np.flatnonzero(np.abs(np.diff(values)) > 1e-12)
    s = ca.SX.sym("s")
    expr = float(values[0])  # Python floats: a numpy scalar times a casadi symbol goes through numpy
    for j in jumps:
        mid = float(0.5 * (grid[j] + grid[j + 1]))
        expr = expr + float(0.5 * (values[j + 1] - values[j])) * (1.0 + ca.tanh((s - mid) / width))
    return ca.Function("profile", [s], [expr])


class DoMpcPeer:
    """do-mpc's multi-stage NMPC for one controller configuration.

    Parameters
    ----------
    scenario : Scenario
        Road, speed profile and vehicle.
    config : ControllerConfig
        Nominal and contingency friction, horizon and weights (its QP backend is not used).
    ipopt_max_iter : int
        IPOPT's iteration limit per step.
    ipopt_options : dict, optional
        More IPOPT options (``{"print_level": 5}`` shows its iterations).
    """

    def __init__(
        self, scenario: Scenario, config: ControllerConfig, ipopt_max_iter: int = 200, ipopt_options: dict | None = None
    ):
        do_mpc = require_do_mpc()
        import casadi as ca

        self.config = config
        p = scenario.vehicle
        road, path = scenario.road, scenario.road.path
        h = config.horizon
        self.n_horizon = int(h.n)
        self.t_step = float(np.sum(h.dt)) / h.n
        self.mus = (float(config.nominal_mu),) + tuple(float(c.mu) for c in config.contingencies)

        # Road numbers along the path, as linear interpolants of s (beyond the ends: the end values).
        grid = np.linspace(0.0, path.length, max(200, int(path.length / 0.25) + 1))
        half = 0.5 * p.width
        kappa = _smooth_profile(ca, grid, path.curvature(grid))
        e_hi = _smooth_profile(ca, grid, np.asarray(road.edges.left_at(grid), dtype=float) - half)
        e_lo = _smooth_profile(ca, grid, np.asarray(road.edges.right_at(grid), dtype=float) + half)
        ux_of = _smooth_profile(ca, grid, scenario.speed.ux_des(grid))

        model = do_mpc.model.Model("continuous")
        s = model.set_variable("_x", "s")
        e = model.set_variable("_x", "e")
        dpsi = model.set_variable("_x", "dpsi")
        uy = model.set_variable("_x", "uy")
        r = model.set_variable("_x", "r")
        delta = model.set_variable("_x", "delta")
        v = model.set_variable("_u", "v")  # steer rate
        mu = model.set_variable("_p", "mu")
        k, ux = kappa(s), ux_of(s)
        fzf, fzr = (float(x) for x in normal_loads(p))
        alpha_f = ca.atan((uy + p.a * r) / ux) - delta
        alpha_r = ca.atan((uy - p.b * r) / ux)
        fyf = _fiala(ca, alpha_f, mu, fzf, p.cf)
        fyr = _fiala(ca, alpha_r, mu, fzr, p.cr)
        ds = (ux * ca.cos(dpsi) - uy * ca.sin(dpsi)) / (1.0 - k * e)
        model.set_rhs("s", ds)
        model.set_rhs("e", ux * ca.sin(dpsi) + uy * ca.cos(dpsi))
        model.set_rhs("dpsi", r - k * ds)
        model.set_rhs("uy", (fyf + fyr) / p.mass - r * ux)
        model.set_rhs("r", (p.a * fyf - p.b * fyr) / p.yaw_inertia)
        model.set_rhs("delta", v)
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = self.n_horizon
        mpc.settings.t_step = self.t_step
        mpc.settings.n_robust = 1
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {
            "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0, "ipopt.max_iter": int(ipopt_max_iter),
            "ipopt.tol": 1e-6,  # IPOPT's default 1e-8 costs iterations, not a better steer command
            **{f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()},
        }
        w = config.weights
        q = [float(v) for v in w.q_diag]  # on [uy, r, dpsi, e]
        X, U, P = model.x, model.u, model.p
        track = q[0] * X["uy"] ** 2 + q[1] * X["r"] ** 2 + q[2] * X["dpsi"] ** 2 + q[3] * X["e"] ** 2
        on = 1.0  # 1 at the nominal mu, 0 at every contingency's
        for mc in self.mus[1:]:
            on = on * (P["mu"] - mc) / (self.mus[0] - mc)
        slew = w.r_slew * (U["v"] * self.t_step) ** 2
        mpc.set_objective(lterm=on * (track + slew), mterm=track)
        mpc.bounds["lower", "_x", "delta"] = -p.delta_max
        mpc.bounds["upper", "_x", "delta"] = p.delta_max
        mpc.bounds["lower", "_u", "v"] = -p.delta_rate_max
        mpc.bounds["upper", "_u", "v"] = p.delta_rate_max
        # The constraints in the symbols of the set-up model (do-mpc rebuilds them in setup).
        X, P = model.x, model.p
        s2, e2, uy2, r2, mu2 = X["s"], X["e"], X["uy"], X["r"], P["mu"]
        sc2 = s2
        ux2 = ux_of(sc2)
        mpc.set_nl_cons("edge_left", e2 - e_hi(sc2), ub=0.0, soft_constraint=True, penalty_term_cons=w.w_env)
        mpc.set_nl_cons("edge_right", e_lo(sc2) - e2, ub=0.0, soft_constraint=True, penalty_term_cons=w.w_env)
        r_max = mu2 * GRAVITY / ux2
        a_peak = ca.atan(3.0 * mu2 * fzr / p.cr)
        mpc.set_nl_cons("yaw_hi", r2 - r_max, ub=0.0, soft_constraint=True, penalty_term_cons=w.w_stab)
        mpc.set_nl_cons("yaw_lo", -r2 - r_max, ub=0.0, soft_constraint=True, penalty_term_cons=w.w_stab)
        slip = (uy2 - p.b * r2) / ux2
        mpc.set_nl_cons("slip_hi", slip - a_peak, ub=0.0, soft_constraint=True, penalty_term_cons=w.w_stab)
        mpc.set_nl_cons("slip_lo", -slip - a_peak, ub=0.0, soft_constraint=True, penalty_term_cons=w.w_stab)
        mpc.set_uncertainty_values(mu=np.array(self.mus))
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            # do-mpc's own checks call numpy on casadi values (casadi's FutureWarning) and warn
            # that rterm is unset: the slew cost is in the stage cost, as in the paper's (5a).
            warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
            warnings.filterwarnings("ignore", message="rterm was not set")
            mpc.setup()
        self.mpc = mpc
        self._ux0 = float(scenario.speed.ux_des(0.0))
        self._initialized = False

    def step(self, x: np.ndarray) -> tuple[float, float, int, bool, str]:
        """One NMPC solve from the model state ``x = [s, e, dpsi, uy, r, delta]``.

        Parameters
        ----------
        x : ndarray, shape (6,)

        Returns
        -------
        (float, float, int, bool, str)
            Steer rate ``v_0`` [rad/s], solve wall time [s], IPOPT iterations, success, and
            IPOPT's return status.
        """
        x = np.asarray(x, dtype=float).reshape(-1, 1)
        if not self._initialized:
            self.mpc.x0 = x
            self.mpc.set_initial_guess()
            self._guess_progress(float(x[0, 0]))
            self._initialized = True
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            u = self.mpc.make_step(x)
        elapsed = time.perf_counter() - t0
        stats = self.mpc.solver_stats
        return (float(np.asarray(u).ravel()[0]), elapsed, int(stats.get("iter_count", 0)),
                bool(stats.get("success", False)), str(stats.get("return_status", "")))


    def _guess_progress(self, s0: float) -> None:
        """First guess: progress advancing at the target speed along the horizon (not standing)."""
        ux = float(self._ux0)
        opt = self.mpc.opt_x_num
        for k in range(self.n_horizon + 1):
            for b in range(len(opt["_x", k])):
                for c in range(len(opt["_x", k, b])):
                    xk = np.array(opt["_x", k, b, c]).ravel()
                    xk[0] = s0 + ux * self.t_step * k
                    opt["_x", k, b, c] = xk


@dataclass
class DoMpcRun:
    """A closed-loop run of the do-mpc peer.

    Attributes
    ----------
    step_ms : ndarray
        Wall time of each NMPC step [ms].
    iterations : ndarray of int
        IPOPT iterations of each step.
    failures : int
        Steps whose IPOPT status was not a success (the command is still applied: do-mpc
        returns its last iterate).
    statuses : dict of str to int
        How often each IPOPT return status occurred.
    completed : bool
        The car reached the end of the simulated stretch.
    max_edge_excess_m, max_abs_e_m, min_e_m : float
        Outcome over the stretch, as in cmpc's metrics.
    steps : int
    t_step : float
        The NMPC's uniform stage length [s].
    period : float
        The control period of the loop [s].
    """

    step_ms: np.ndarray
    iterations: np.ndarray
    failures: int
    statuses: dict
    completed: bool
    max_edge_excess_m: float
    max_abs_e_m: float
    min_e_m: float
    steps: int
    t_step: float
    period: float


def run_do_mpc(
    scenario: Scenario,
    kind: str,
    *,
    s_start: float = 30.0,
    s_end: float | None = None,
    max_steps: int | None = None,
    period: float = 0.1,
    dt_plant: float = 0.002,
) -> DoMpcRun:
    """Drive the plant with the do-mpc peer from ``s_start`` to ``s_end`` (or ``max_steps``).

    Parameters
    ----------
    scenario : Scenario
        The road, vehicle and controller set-up (``scenario.controller_config(kind)``).
    kind : {"dmpc", "cmpc"}
    s_start : float
        Progress where the car starts, on the centerline at the target speed [m].
    s_end : float, optional
        Stop when the car passes it [m]; default the end of the path.
    max_steps : int, optional
        Stop after this many control steps.
    period : float
        Control period [s]; > 0.
    dt_plant : float
        Plant integration step [s]; the period is split into whole steps.

    Returns
    -------
    DoMpcRun
    """
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"period must be > 0 s, got {period!r}")
    cfg = scenario.controller_config(kind)
    peer = DoMpcPeer(scenario, cfg)
    p = scenario.vehicle
    path = scenario.road.path
    s_end = path.length if s_end is None else float(s_end)
    ux0 = float(scenario.speed.ux_des(s_start))
    plant = Plant(p, scenario.road, scenario.speed, [s_start, 0.0, 0.0, ux0, 0.0, 0.0], options=scenario.plant)
    actuator = SteeringActuator(p.delta_rate_max, scenario.sim.actuator_tau, delta0=0.0)
    substeps = max(1, int(round(period / dt_plant)))
    dt = period / substeps
    n_max = int(math.ceil(1.5 * (s_end - s_start) / max(ux0, 0.1) / period)) + 10
    if max_steps is not None:
        n_max = min(n_max, int(max_steps))
    times, iters, statuses = [], [], {}
    failures = 0
    s_log, e_log = [plant.state[0]], [plant.state[1]]
    completed = False
    for _ in range(n_max):
        y = plant.state
        x = np.array([y[0], y[1], y[2], y[4], y[5], actuator.delta])
        v0, elapsed, it, ok, status = peer.step(x)
        times.append(elapsed * 1e3)
        iters.append(it)
        statuses[status] = statuses.get(status, 0) + 1
        failures += int(not ok)
        command = float(np.clip(actuator.delta + v0 * period, -p.delta_max, p.delta_max))
        for _ in range(substeps):
            delta = actuator.step(command, dt)
            plant.step(delta, dt)
            s_log.append(plant.state[0])
            e_log.append(plant.state[1])
        if not np.all(np.isfinite(plant.state)):
            break
        if plant.state[0] >= s_end:
            completed = True
            break
    s_arr, e_arr = np.asarray(s_log), np.asarray(e_log)
    excess = scenario.road.edge_excess(s_arr, e_arr, p.width)
    return DoMpcRun(
        step_ms=np.asarray(times), iterations=np.asarray(iters), failures=failures, statuses=statuses,
        completed=completed, max_edge_excess_m=float(np.max(excess)), max_abs_e_m=float(np.max(np.abs(e_arr))),
        min_e_m=float(np.min(e_arr)), steps=len(times), t_step=peer.t_step, period=period,
    )
