"""Tests of the CMPC controller (cmpc.mpc.controller) in closed loop on the reference turn.

(a) A solver failure never crashes the loop: a fake backend registered through
``cmpc.solvers.register_backend`` fails on command; the controller falls back on its previous
plan (rate limited), counts the failure, resets after ``max_consecutive_failures`` and recovers.
(b) The QP the controller builds bounds e by each trajectory's road edges -/+ half the width.
(c) Contingency fidelity (slow): the contingency plan, rolled through the NONLINEAR plant with
the contingency's friction, stays near the plan's predicted lateral error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

import cmpc.solvers as solvers
from cmpc.mpc.controller import CMPCController
from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.mpc.qp import ContingencyQP
from cmpc.physics.road import EdgeOverride, RoadEdges
from cmpc.scenarios.scenario import reference_turn
from cmpc.config.sim import SimConfig
from cmpc.sim.loop import simulate
from cmpc.sim.plant import rk4_step
from cmpc.solvers import BackendSettings, SolveResult, SolveStatus, make_backend, register_backend
from cmpc.physics.speed import longitudinal_force
from cmpc.physics.vehicle import derivatives, derivatives_axles


# ============================================================================ (a) failures
@dataclass
class Switch:
    """Shared by every FlakyBackend the controller makes (it makes a new one on reset)."""

    fail: bool = False
    fail_calls: set[int] = field(default_factory=set)  # solve-call indices that fail
    calls: int = 0
    instances: int = 0


class FlakyBackend:
    """PIQP that returns NUMERICAL_ERROR (and no solution) when the switch says so."""

    name = "flaky"

    def __init__(self, switch: Switch, settings: BackendSettings = BackendSettings()):
        self._inner = make_backend("piqp", settings=settings)
        self._switch = switch
        switch.instances += 1

    def setup(self, qp) -> None:
        self._inner.setup(qp)

    def update(self, qp) -> None:
        self._inner.update(qp)

    def solve(self, warm_start=None) -> SolveResult:
        sw = self._switch
        call = sw.calls
        sw.calls += 1
        if sw.fail or call in sw.fail_calls:
            return SolveResult(SolveStatus.NUMERICAL_ERROR, None, float("nan"), 7, 1e-4, message="injected")
        return self._inner.solve(warm_start)


@pytest.fixture
def flaky(monkeypatch) -> Switch:
    """Register the fake backend as ``"flaky"`` for this test only."""
    monkeypatch.setattr(solvers.registry, "_REGISTRY", dict(solvers.registry._REGISTRY))
    switch = Switch()
    register_backend("flaky", lambda **kw: FlakyBackend(switch, **kw))
    return switch


class Plant:
    """The nonlinear plant (docs/design.md, "Physics") on snow, RK4 at 2 ms, steer applied as commanded."""

    def __init__(self, scenario, e0: float):
        self.sc = scenario
        self.state = np.array([0.0, e0, 0.0, float(scenario.speed.ux_des(0.0)), 0.0, 0.0])
        self.t = 0.0

    def advance(self, delta: float, period: float = 0.02, substeps: int = 10) -> None:
        p, path = self.sc.vehicle, self.sc.road.path
        h = period / substeps
        for _ in range(substeps):
            fx = longitudinal_force(self.state[0], self.state[3], self.sc.speed, p)
            self.state = rk4_step(
                lambda y: derivatives(y, delta, fx, p, 0.25, float(path.curvature(y[0]))), self.state, h
            )
        self.t += period


def _command_ok(out, prev_cmd: float, params) -> None:
    step = params.delta_rate_max * 0.02
    assert math.isfinite(out.delta)
    assert abs(out.delta) <= params.delta_max
    assert abs(out.delta - prev_cmd) <= step + 1e-12


def test_solver_failures_fall_back_count_reset_and_recover(flaky):
    sc = reference_turn(ice=True)
    cfg = replace(sc.controller_config("cmpc"), backend="flaky", max_consecutive_failures=5)
    ctrl = CMPCController(cfg, sc.road, sc.speed, sc.vehicle)
    plant = Plant(sc, e0=0.5)  # 0.5 m left: the plan steers, so fallback commands are not zero
    params = sc.vehicle
    step_lim = params.delta_rate_max * cfg.control_period
    prev_cmd, last = 0.0, None

    def step(fail: bool):
        nonlocal prev_cmd, last
        flaky.fail = fail
        out = ctrl.step(plant.state, plant.t, prev_cmd)
        _command_ok(out, prev_cmd, params)
        if fail and last is not None and last.plans:
            # Fallback: the previous plan's input at this time, rate limited.
            p = last.plans[0]
            want = float(np.interp(plant.t - p.t0, p.t[:-1], p.delta))
            want = float(np.clip(want, prev_cmd - step_lim, prev_cmd + step_lim))
            assert out.delta == pytest.approx(want, abs=1e-12)
        plant.advance(out.delta)
        prev_cmd, last = out.delta, out
        return out

    # Until the command turns: the proximal term on the shared input holds it near the first
    # plan's (about 0) for the first 0.25-0.5 s (docs/design.md, "Steering smoothness").
    for _ in range(40):
        out = step(False)
        assert out.status is SolveStatus.SOLVED and not out.fallback and out.plans
        if abs(prev_cmd) > 1e-3:
            break
    assert ctrl.failures == 0
    assert abs(prev_cmd) > 1e-3

    # Three failures in a row (fewer than max_consecutive_failures): fall back, keep the plan.
    for i in range(3):
        out = step(True)
        assert out.fallback and out.status is SolveStatus.NUMERICAL_ERROR
        assert len(out.plans) == 2
        assert ctrl.failures == i + 1 and ctrl.consecutive_failures == i + 1
    assert ctrl.resets == 0

    out = step(False)  # recovers from the shifted plan
    assert out.status is SolveStatus.SOLVED and not out.fallback
    assert ctrl.consecutive_failures == 0 and ctrl.failures == 3

    # Five in a row: the fifth resets the controller (plans and backend dropped).
    instances = flaky.instances
    for i in range(5):
        out = step(True)
        assert out.fallback
    assert ctrl.resets == 1 and ctrl.failures == 8 and ctrl.consecutive_failures == 0
    assert out.plans == () and ctrl.plans is None
    assert flaky.instances == instances + 1  # a fresh backend

    # Failing again with no plan at all: hold the previous command.
    out = step(True)
    assert out.fallback and out.delta == prev_cmd and out.plans == ()

    # The backend works again: a fresh start solves, and the loop goes on.
    for _ in range(5):
        out = step(False)
        assert out.status is SolveStatus.SOLVED and not out.fallback and len(out.plans) == 2
    assert ctrl.failures == 9 and ctrl.resets == 1
    assert np.all(np.isfinite(plant.state))
    assert abs(plant.state[1]) < 0.6  # still near the line it was steering back to


def test_simulate_reports_failures(flaky):
    """In simulate, injected failures are counted and reported; the run completes its time."""
    sc = reference_turn(ice=True)
    sc = replace(sc, sim=replace(sc.sim, t_max=0.6, plan_every=0))
    cfg = replace(sc.controller_config("dmpc"), backend="flaky")
    # Solve calls: 0-4 are the first step's successive linearizations; then one per step.
    flaky.fail_calls = {8, 9, 15}
    res = simulate(sc, cfg)
    failed = [not s.ok for s in res.status]
    assert sum(failed) == 3 and res.metrics["solver_failures"] == 3
    assert res.metrics["fallbacks"] == 3 and list(np.nonzero(res.fallback)[0]) == [4, 5, 11]
    assert res.t[-1] == pytest.approx(0.6, abs=1e-9)
    assert np.all(np.isfinite(res.delta_cmd))
    assert np.all(np.abs(np.diff(res.delta_cmd)) <= sc.vehicle.delta_rate_max * 0.02 + 1e-12)


# ============================================================================ (b) edges in the QP
def test_qp_bounds_e_by_each_trajectorys_edges(monkeypatch):
    """The controller's QP: e <= left(s) - w/2 and -e <= -(right(s) + w/2), per trajectory."""
    sc = reference_turn(ice=False)
    road = replace(sc.road, edges=RoadEdges(2.5, -3.5))
    cont_edges = RoadEdges(3.0, -3.0, overrides=(EdgeOverride(20.7, 30.7, left=0.5),))
    cfg = ControllerConfig(nominal_mu=0.25, contingencies=(Contingency(0.10, edges=cont_edges),))
    ctrl = CMPCController(cfg, road, sc.speed, sc.vehicle)
    recorded = []
    orig = ContingencyQP.update

    def update(self, *args):
        qp = orig(self, *args)
        recorded.append((qp.G.copy(), qp.h_u.copy(), qp.tree.structure.columns))
        return qp

    monkeypatch.setattr(ContingencyQP, "update", update)
    state = np.array([10.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    first = ctrl.step(state, 0.0)
    # Same state and time again: the plan is shifted by zero, so this QP sits at first's s.
    ctrl.step(state, 0.0, first.delta)
    G, h_u, columns = recorded[-1]
    G = G.tocsc()
    half = 0.5 * sc.vehicle.width
    N = cfg.horizon.n
    k = np.arange(1, N + 1)
    for j, edges in enumerate((road.edges, cont_edges)):
        s = first.plans[j].s[1:]
        upper, lower = np.empty(N), np.empty(N)
        for n, c in enumerate(columns[j, k, 3]):  # the lateral error e of trajectory j at node k
            rows = G.indices[G.indptr[c] : G.indptr[c + 1]]
            coef = G.data[G.indptr[c] : G.indptr[c + 1]]
            assert sorted(coef) == [-1.0, 1.0]
            upper[n] = h_u[rows[coef > 0]][0]
            lower[n] = h_u[rows[coef < 0]][0]
        np.testing.assert_allclose(upper, edges.left_at(s) - half, atol=1e-12)
        np.testing.assert_allclose(lower, -(edges.right_at(s) + half), atol=1e-12)
    assert np.any(np.isclose(upper, 0.5 - half))  # the override lies inside the horizon


# ============================================================================ (c) fidelity
def _rollout(states0: np.ndarray, plans, end_input: np.ndarray, scenario, h: float = 0.002) -> np.ndarray:
    """Roll each plan's inputs through the nonlinear plant; e at the plan's nodes, (S, N+1).

    Inputs as the LTV model has them (cmpc.mpc.ltv): stage k holds delta[k] (ZOH) or ramps
    delta[k] -> delta[end_input[k]] (FOH). Friction is the plan's own mu on both axles,
    curvature the path's at the rolled-out s, speed held at the profile (the model's known ux).
    """
    t_nodes = plans[0].t
    D = np.stack([p.delta for p in plans])
    mu = np.array([p.mu for p in plans])
    params, path, speed = scenario.vehicle, scenario.road.path, scenario.speed
    y = np.array(states0, dtype=float)
    out = [y[:, 1].copy()]
    for k in range(D.shape[1]):
        dt = t_nodes[k + 1] - t_nodes[k]
        n = max(1, int(round(dt / h)))
        hh = dt / n
        d0, d1 = D[:, k], D[:, end_input[k]]

        def f(yy, frac):
            yy = yy.copy()
            yy[:, 3] = speed.ux_des(yy[:, 0])
            dy = derivatives_axles(yy, d0 + (d1 - d0) * frac, 0.0, params, mu, mu, path.curvature(yy[:, 0]))
            dy[:, 3] = 0.0
            return dy

        for i in range(n):
            a, m, b = i / n, (i + 0.5) / n, (i + 1) / n
            k1 = f(y, a)
            k2 = f(y + 0.5 * hh * k1, m)
            k3 = f(y + 0.5 * hh * k2, m)
            k4 = f(y + hh * k3, b)
            y = y + (hh / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(y[:, 1].copy())
    return np.array(out).T


@pytest.mark.slow
def test_contingency_plan_is_drivable_on_ice():
    """The contingency plan's lateral error against its inputs driven on the nonlinear plant.

    Closed-loop CMPC on ice_turn up to t = 9 s (before the turn, s = 45 m; the 12.2 s horizon
    reaches through it); plans at t = 5, 7, 8 s and the last one (8.98 s), each rolled out from
    the plant state at its time with mu = 0.10 on both axles.

    Tolerances, from what the model is: the LTV model is a first-order expansion about the
    previous plan shifted by one period (one linearization per step), so a plan that changes
    little between steps is linearized about itself and its error is second order in that
    change and in the tire's curvature near the useful band (the contingency on ice runs the
    front tire at the band). Measured on 17 plans between 1 s and 9 s: up to 0.053 m (t = 7 s)
    in the first 3 s and 0.15 m over the whole 12.2 s; at the plans used here 0.026 / 0.053 /
    0.003 / 0.005 m and 0.13 / 0.15 / 0.07 / 0.02 m. Re-linearizing at a fixed state does not
    tighten this: at t = 6 s it alternates between two plans with 0.056 / 0.075 m (3 s). So 0.08
    m and 0.25 m. For scale, what they catch: the paper's small-angle kinematics in the model
    give 2.4-4.4 m over the horizon, linearizing at the stage start 1-4.7 m.
    """
    sc = reference_turn(ice=True)
    sc = replace(sc, sim=SimConfig(t_max=9.0, plan_every=1))
    cfg = sc.controller_config("cmpc")
    ctrl = CMPCController(cfg, sc.road, sc.speed, sc.vehicle)
    res = simulate(sc, ctrl)
    assert res.metrics["solver_failures"] == 0
    end_input = ctrl.qp.end_input
    snaps = [s for s in res.plans if any(abs(s.t - t) < 0.011 for t in (5.0, 7.0, 8.0))] + [res.plans[-1]]
    assert len(snaps) == 4 and snaps[-1].t > 8.9
    states = np.array([res.state[int(np.argmin(np.abs(res.t - s.t)))] for s in snaps])
    assert np.all(states[:, 0] < 48.0)  # still before the ice (and the turn)
    plans = [s.plans[1] for s in snaps]
    assert all(p.mu == pytest.approx(0.10) for p in plans)
    e_roll = _rollout(states, plans, end_input, sc)
    for s, p, e in zip(snaps, plans, e_roll):
        assert e[0] == pytest.approx(p.x[0, 3], abs=1e-12)  # same start
        err = np.abs(e - p.x[:, 3])
        first = p.t <= 3.0 + 1e-9
        print(f"\nt = {s.t:.2f} s: |e_rollout - e_plan| <= {err[first].max():.4f} m (3 s), {err.max():.4f} m (12.2 s)")
        assert err[first].max() < 0.08, (s.t, err[first].max())
        assert err.max() < 0.25, (s.t, err.max())
        # The plan is not trivial: it swings about 2 m wide before the turn.
        assert np.ptp(p.x[:, 3]) > 2.0


def test_warm_start_is_the_shifted_plan_for_backends_that_take_one():
    """A backend that declares supports_warm_start gets the previous plan shifted in time."""
    from cmpc.solvers import make_backend, register_backend

    seen = []

    class Spy:
        name = "spy-warm"
        supports_warm_start = True

        def __init__(self, **kwargs):
            self.inner = make_backend("piqp", **kwargs)

        def setup(self, qp):
            self.inner.setup(qp)

        def update(self, qp):
            self.inner.update(qp)

        def solve(self, warm_start=None):
            seen.append(None if warm_start is None else np.array(warm_start))
            return self.inner.solve()

    register_backend("spy-warm", Spy)
    sc = reference_turn(ice=True)
    from dataclasses import replace as _replace

    ctrl = CMPCController(_replace(sc.controller, backend="spy-warm"), sc.road, sc.speed, sc.vehicle)
    state = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    first = ctrl.step(state, 0.0)
    ctrl.step(state, 0.02, first.delta)
    assert all(w is not None and w.shape == (ctrl.qp.structure.n,) for w in seen)
    # The last warm start carries the first plan's input at t = 0.02 s (node 1 of the plan).
    assert seen[-1][0] == pytest.approx(first.plans[0].delta[1], abs=1e-12)
