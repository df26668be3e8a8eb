"""Tests of the longitudinal controller (cmpc.mpc.longitudinal.controller) and make_controller.

The controller's contract is the steering-only one's plus the force: a typed status, the
fall-back to the shifted plan on a failed solve (counted, then a restart), a held command on a
non-finite measurement, commands within their limits, plans carrying speed and force; the
factory returns the class the configuration asks for, and both step alike.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.config.longitudinal import LeadBraking, PopOut
from cmpc.mpc import make_controller
from cmpc.mpc.controller import CMPCController
from cmpc.mpc.longitudinal.controller import LongitudinalController
from cmpc.mpc.longitudinal.obstacle_rows import Mode
from cmpc.physics.obstacles import LeadState, Observation, Region
from cmpc.physics.path import Path, Straight
from cmpc.physics.road import Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import VehicleParams
from cmpc.solvers import SolveResult, SolveStatus, available_backends

pytestmark = pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built")

P = VehicleParams()
ROAD = Road(Path([Straight(200.0)]), RoadEdges(3.0, -3.0), SurfaceMap(0.8))
SPEED = ConstantSpeed(10.0)
STATE = np.array([0.0, 0.1, 0.0, 10.0, 0.0, 0.0])


def config(contingencies=(Contingency(mu=0.3),), **kw):
    return ControllerConfig(nominal_mu=0.8, contingencies=contingencies, longitudinal=True, backend="riccati", **kw)


class Failing:
    """A backend wrapper that fails every solve while ``fail`` is set."""

    def __init__(self, inner):
        self.inner, self.fail, self.name = inner, False, "failing"
        self.supports_warm_start = False

    def setup(self, qp):
        self.inner.setup(qp)

    def update(self, qp):
        self.inner.update(qp)

    def solve(self, warm_start=None):
        if self.fail:
            return SolveResult(SolveStatus.FAILED, None, math.nan, 0, 0.0, message="injected")
        return self.inner.solve()


def test_make_controller_returns_the_configured_class():
    assert type(make_controller(config(), ROAD, SPEED, P)) is LongitudinalController
    steer = ControllerConfig(contingencies=(Contingency(mu=0.3),))
    c = make_controller(steer, ROAD, SPEED, P)
    assert type(c) is CMPCController
    out = c.step(STATE, 0.0, 0.0, fx_applied=100.0, observation=Observation())  # accepted, ignored
    assert out.fx is None and out.status.ok
    with pytest.raises(ValueError, match="needs a ControllerConfig"):
        make_controller("cmpc", ROAD, SPEED, P)
    with pytest.raises(ValueError, match="longitudinal = true"):
        LongitudinalController(steer, ROAD, SPEED, P)


def test_step_returns_force_and_plans_with_speed():
    ctrl = make_controller(config(), ROAD, SPEED, P)
    out = ctrl.step(STATE, 0.0, 0.0, fx_applied=0.0)
    assert out.status is SolveStatus.SOLVED and not out.fallback
    n = ctrl.config.horizon.n
    assert len(out.plans) == 2
    for plan in out.plans:
        assert plan.ux.shape == (n + 1,) and plan.fx.shape == (n,) and plan.s.shape == (n + 1,)
        assert plan.ux[0] == pytest.approx(10.0) and plan.s[0] == pytest.approx(0.0)
    assert out.fx == pytest.approx(out.plans[0].fx[0]) == pytest.approx(out.plans[1].fx[0])
    assert out.delta == out.plans[0].delta[0] == out.plans[1].delta[0]
    step = P.mass * ctrl.config.speed_planning.jerk_max * ctrl.config.control_period
    assert abs(out.fx) <= step * (1 + 1e-9)
    assert set(out.timings) == {"model", "assemble", "solve"}


def test_failed_solves_fall_back_then_restart():
    wrappers = []

    def wrap(be):
        w = Failing(be)
        wrappers.append(w)
        return w

    ctrl = make_controller(config(max_consecutive_failures=3), ROAD, SPEED, P, backend_wrapper=wrap)
    first = ctrl.step(STATE, 0.0, 0.0, fx_applied=0.0)
    wrappers[-1].fail = True
    out = ctrl.step(STATE + [0.2, 0, 0, 0, 0, 0], 0.02, first.delta, fx_applied=first.fx)
    assert out.fallback and out.status is SolveStatus.FAILED and ctrl.failures == 1
    # The fall-back command is the shifted plan's input at this time, within the rate limits.
    assert out.fx == pytest.approx(float(np.interp(0.02, first.plans[0].t[:-1], first.plans[0].fx)), abs=1e-6)
    for k in range(2):
        wrappers[-1].fail = True
        ctrl.step(STATE, 0.04 + 0.02 * k, out.delta, fx_applied=out.fx)
    assert ctrl.resets == 1 and ctrl.plans is None
    out = ctrl.step(STATE, 0.1, out.delta, fx_applied=out.fx)  # a fresh backend: it solves again
    assert out.status.ok and not out.fallback


def test_non_finite_measurement_holds_both_commands():
    ctrl = make_controller(config(), ROAD, SPEED, P)
    first = ctrl.step(STATE, 0.0, 0.0, fx_applied=0.0)
    bad = STATE.copy()
    bad[3] = np.nan
    out = ctrl.step(bad, 0.02, first.delta, fx_applied=first.fx)
    assert out.status is SolveStatus.INVALID_DATA and out.invalid_measurement
    assert out.delta == first.delta and out.fx == first.fx
    assert ctrl.invalid_measurements == 1


def test_bad_arguments_are_errors():
    ctrl = make_controller(config(), ROAD, SPEED, P)
    with pytest.raises(ValueError, match="state must have shape"):
        ctrl.step(np.zeros(5), 0.0)
    with pytest.raises(ValueError, match="finite time"):
        ctrl.step(STATE, math.inf)
    with pytest.raises(ValueError, match="observation must be an Observation"):
        ctrl.step(STATE, 0.0, observation={"lead": None})


def test_observed_obstacle_and_lead_shape_every_plan():
    pop = PopOut(s_start=60.0, s_end=62.0, e_min=-3.0, e_max=3.0, t_active=0.0)
    conts = (Contingency(mu=0.8, pop_out=pop), Contingency(mu=0.8, lead_brakes=LeadBraking(decel=8.0, gap=3.0)))
    ctrl = make_controller(config(conts), ROAD, SPEED, P)
    obs = Observation(obstacles=(Region(100.0, 101.0, -3.0, 3.0),), lead=LeadState(s_rear=40.0, ux=10.0))
    out = ctrl.step(STATE, 0.0, 0.0, fx_applied=0.0, observation=obs)
    assert out.status.ok
    modes = ctrl.predictor.modes
    assert modes[0] == [Mode.STOP] and modes[1] == [Mode.STOP, Mode.STOP] and modes[2] == [Mode.STOP]
    front = P.a + 0.9
    nominal, pedestrian, lead = out.plans
    assert pedestrian.s.max() + front <= 60.0 - 0.5 + 1e-3  # stops before the pop-out region
    assert max(p.s.max() for p in out.plans) + front <= 100.0 - 0.5 + 1e-3  # and before the obstacle
    t = ctrl.predictor.node_times
    braking = 40.0 + np.where(t < 10 / 8.0, 10 * t - 4 * t**2, 10**2 / 16)
    assert np.all(lead.s + front <= braking - 3.0 + 1e-3)  # behind a lead braking at 8 m/s^2
    assert np.all(nominal.s + front <= 40.0 + 10 * t - 0.5 + 1e-3)  # behind a lead at its speed


def test_set_nominal_mu_reaches_the_next_step():
    ctrl = make_controller(config(), ROAD, SPEED, P)
    ctrl.step(STATE, 0.0, 0.0, fx_applied=0.0)
    ctrl.set_nominal_mu(0.2)
    out = ctrl.step(STATE + [0.2, 0, 0, 0, 0, 0], 0.02, 0.0, fx_applied=0.0)
    assert out.plans[0].mu == 0.2 and ctrl.mus == (0.2, 0.3)
    with pytest.raises(ValueError, match="mu must be in"):
        ctrl.set_nominal_mu(0.0)


def test_step_profile_records_the_phases():
    ctrl = make_controller(config(), ROAD, SPEED, P)
    prof = ctrl.enable_profile()
    for k in range(3):
        ctrl.step(STATE + [0.2 * k, 0, 0, 0, 0, 0], 0.02 * k, 0.0, fx_applied=0.0)
    p50 = prof.p50_ms()
    assert p50["solve"] > 0 and p50["linearize"] > 0 and p50["shift"] > 0
    assert p50["step"] >= p50["solve"]


def test_a_measurement_jump_reinitializes_the_plans():
    ctrl = make_controller(config(), ROAD, SPEED, P)
    first = ctrl.step(STATE, 0.0, 0.0, fx_applied=0.0)
    jumped = STATE + [5.0, 0, 0, 0, 0, 0]  # 5 m of progress in 20 ms
    out = ctrl.step(jumped, 0.02, first.delta, fx_applied=first.fx)
    assert out.reinitialized and ctrl.reinitializations == 1 and out.status.ok
    assert out.plans[0].s[0] == pytest.approx(5.0)


def test_a_pop_out_that_has_been_seen_is_no_longer_a_contingency():
    """Once an observed obstacle overlaps the pop-out's s-range the event it prepared for has
    happened: the region leaves the contingency (the observation binds every trajectory), and an
    obstacle elsewhere does not retire it."""
    pop = PopOut(s_start=40.0, s_end=41.0, e_min=-3.0, e_max=3.0, speed=3.0, from_side="right")
    ctrl = make_controller(config((Contingency(mu=0.8, pop_out=pop),)), ROAD, SPEED, P)
    state = np.array([0.0, 0.0, 0.0, 8.0, 0.0, 0.0])
    ctrl.step(state, 0.0, observation=Observation())
    assert len(ctrl.predictor._tasks(1, 0.0, state, Observation())) == 1
    elsewhere = Observation(obstacles=(Region(70.0, 71.0, -1.0, 1.0),))
    assert len(ctrl.predictor._tasks(1, 0.0, state, elsewhere)) == 2  # the pop-out and the obstacle
    assert ctrl.predictor.happened == set()
    stepped_out = Observation(obstacles=(Region(40.2, 40.8, -3.0, -2.4, speed=3.0, from_side="right"),))
    ctrl.step(state + [0.16, 0, 0, 0, 0, 0], 0.02, observation=stepped_out)
    assert ctrl.predictor.happened == {0}
    tasks = ctrl.predictor._tasks(1, 0.04, state, Observation())
    assert tasks == []  # retired, and nothing is observed any more
