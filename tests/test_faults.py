"""Fault injection: the controller survives every fault kind, counts it and recovers.

Each closed loop is short (3 s, a 5 + 15 stage horizon) on the iced reference turn with a 5 m
approach, so the faults hit while the car is cornering onto ice. Every run's commands are
checked: finite, within the steer limit, and rate limited from one control step to the next.
The totals of injected faults are printed at the end of the module (``pytest -s``).

PIQP occasionally stops at its iteration limit on a hard step of this loop without any fault
(a "natural" failure); the assertions count those apart from the injected ones instead of
assuming a fault-free run never fails.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from cmpc.mpc.controller import JUMP_E, JUMP_S, CMPCController
from cmpc.sim.sensors import MeasurementFaults
from cmpc.sim.solver_faults import FaultyBackend, SolverFaultInjector
from cmpc.config.faults import FAULT_KINDS, MAX_ACTUATOR_DELAY, FaultConfig
from cmpc.config.controller import Horizon
from cmpc.scenarios.scenario import Scenario, reference_turn
from cmpc.sim.loop import simulate
from cmpc.sim.result import SimResult
from cmpc.solvers import SolveStatus
from cmpc.physics.vehicle import SLIP_MIN_SPEED

TIMING_KEYS = ("solve_ms", "step_ms")
NOISE = (0.05, 0.05, 0.01, 0.05, 0.05, 0.01)  # [m, m, rad, m/s, m/s, rad/s]
_INJECTED: Counter[str] = Counter()  # faults injected by this module's tests, by kind


@pytest.fixture(scope="module", autouse=True)
def _report_totals():
    yield
    total = {k: _INJECTED[k] for k in FAULT_KINDS} | {"unit-level": _INJECTED["unit-level"]}
    print(f"\nfaults injected by tests/test_faults.py: {total}; crashes: 0")


def _short(faults: FaultConfig = FaultConfig(), **ctrl) -> Scenario:
    sc = reference_turn(ice=True, approach=5.0)
    return replace(
        sc,
        sim=replace(sc.sim, t_max=3.0),
        controller=replace(sc.controller, horizon=Horizon.two_rate(n_short=5, n_long=15), **ctrl),
        faults=faults,
    )


def _run(sc: Scenario, kind: str = "cmpc") -> SimResult:
    r = simulate(sc, kind)
    _INJECTED.update(r.metrics["faults_injected"])
    _check_commands(r, sc)
    return r


def _check_commands(r: SimResult, sc: Scenario) -> None:
    p = sc.vehicle
    cmd = r.delta_cmd
    assert cmd.size == r.metrics["steps"] > 0
    assert np.all(np.isfinite(cmd))
    assert np.max(np.abs(cmd)) <= p.delta_max + 1e-12
    step = p.delta_rate_max * sc.controller.control_period
    assert np.max(np.abs(np.diff(cmd)), initial=0.0) <= step + 1e-12
    assert abs(cmd[0]) <= step + 1e-12  # from the initial straight wheel
    assert np.all(np.isfinite(r.state)) and np.all(np.isfinite(r.delta))


@pytest.fixture(scope="module")
def clean() -> SimResult:
    """The fault-free short run, for comparison."""
    return _run(_short())


def _natural_failures(r: SimResult, injected: tuple[int, ...] = ()) -> int:
    """Failed solves on steps where no solver fault was injected and the measurement was valid."""
    skip = set(injected)
    return sum(
        1 for k, st in enumerate(r.status) if not st.ok and k not in skip and not r.invalid_measurement[k]
    )


def _recovers(r: SimResult, k: int, within: int = 3) -> None:
    """A new solution comes within ``within`` steps from ``k``, and most steps after are solved."""
    after = r.status[k:]
    assert any(st is SolveStatus.SOLVED for st in after[:within])
    assert sum(st.ok for st in after) >= len(after) - 3


def _no_timing(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in TIMING_KEYS}


def _controller(sc: Scenario | None = None, **kw) -> CMPCController:
    sc = sc or _short()
    return CMPCController(sc.controller, sc.road, sc.speed, sc.vehicle, **kw)


def _cornering_state(ux: float = 5.0) -> np.ndarray:
    return np.array([10.0, 0.1, 0.02, ux, 0.05, 0.2])


# ------------------------------------------------------------------------------ closed loop


def test_no_faults_reports_zero_counts(clean):
    r = clean
    m = r.metrics
    assert m["faults_injected"] == dict.fromkeys(FAULT_KINDS, 0)
    assert (m["invalid_measurements"], m["reinitializations"], m["resets"]) == (0, 0, 0)
    assert m["solver_failures"] == m["fallbacks"] == _natural_failures(r) <= 3


def test_forced_solver_failures_fall_back_and_recover():
    steps = (10, 11, 12)
    r = _run(_short(FaultConfig(solver_fail_steps=steps)))
    m = r.metrics
    assert [r.status[k] for k in steps] == [SolveStatus.FAILED] * 3
    assert r.fallback[10:13].all()
    _recovers(r, 13)
    assert m["solver_failures"] == m["fallbacks"] == 3 + _natural_failures(r, steps)
    assert m["faults_injected"]["solver_fail"] == 3
    assert m["resets"] == 0


def test_consecutive_forced_failures_reset_the_controller():
    # max_consecutive_failures = 5: seven failures in a row restart the controller once.
    steps = tuple(range(20, 27))
    r = _run(_short(FaultConfig(solver_fail_steps=steps)))
    m = r.metrics
    assert m["solver_failures"] == 7 + _natural_failures(r, steps)
    assert m["resets"] == 1
    _recovers(r, 27)  # fresh start from a new guess
    assert m["completed"] is False and m["steps"] == 150


def test_iteration_cap_on_chosen_steps():
    cap = 2
    steps = (30, 31)
    r = _run(_short(FaultConfig(iteration_cap=cap, iteration_cap_steps=steps)))
    m = r.metrics
    assert [r.status[k] for k in steps] == [SolveStatus.MAX_ITERATIONS] * 2
    # PIQP retries a failed solve once on a fresh solver (piqp_backend), so at most 2 x cap.
    assert all(r.iterations[k] <= 2 * cap for k in steps)
    assert m["solver_failures"] == 2 + _natural_failures(r, steps)
    assert m["faults_injected"]["iteration_cap"] == 2
    _recovers(r, 32)


def test_iteration_cap_on_every_step_never_crashes():
    # No solve ever succeeds: the wheel stays straight, the controller restarts every 5 steps.
    sc = _short(FaultConfig(iteration_cap=1))
    r = _run(sc)
    m = r.metrics
    n = m["steps"]
    assert all(s is SolveStatus.MAX_ITERATIONS for s in r.status)
    assert m["solver_failures"] == n and m["faults_injected"]["iteration_cap"] == n
    assert m["resets"] == n // sc.controller.max_consecutive_failures
    assert np.all(r.delta_cmd == 0.0)


def test_nan_measurement_holds_the_command_and_recovers():
    nan_steps = (40, 41, 42)
    r = _run(_short(FaultConfig(nan_steps=nan_steps)))
    m = r.metrics
    held = r.delta_cmd[39]
    assert held != 0.0  # cornering: a held command is a real one
    for k in nan_steps:
        assert r.status[k] is SolveStatus.INVALID_DATA
        assert r.invalid_measurement[k] and r.fallback[k]
        assert r.delta_cmd[k] == held
    # Recovered: the next valid measurement is solved from the kept plans.
    assert r.status[43] is SolveStatus.SOLVED and not r.fallback[43]
    _recovers(r, 43, within=1)
    assert not r.reinitialized.any()  # the kept plans still describe the car
    assert m["invalid_measurements"] == 3 and m["faults_injected"]["nan"] == 3
    # A held step attempts no solve: it is a fallback, not a solver failure.
    assert m["solver_failures"] == _natural_failures(r)
    assert m["fallbacks"] == 3 + m["solver_failures"]


def test_large_measurement_jump_reinitializes_the_plans():
    r = _run(_short(FaultConfig(jump_steps=(50,), jump=(0.0, 1.5 * JUMP_E, 0.0, 0.0, 0.0, 0.0))))
    m = r.metrics
    # The jump step and the step after (back to the true state) are both far from the plan.
    assert np.flatnonzero(r.reinitialized).tolist() == [50, 51]
    assert m["reinitializations"] == 2 and m["faults_injected"]["jump"] == 1
    assert r.status[50] is SolveStatus.SOLVED and r.status[51] is SolveStatus.SOLVED


def test_small_measurement_jump_keeps_the_plans():
    r = _run(_short(FaultConfig(jump_steps=(50,), jump=(0.5 * JUMP_S, 0.5 * JUMP_E, 0.0, 0.5, 0.1, 0.05))))
    assert r.metrics["reinitializations"] == 0 and r.metrics["faults_injected"]["jump"] == 1
    assert r.status[50] is SolveStatus.SOLVED


def test_noise_runs_are_bit_identical_for_one_seed(clean):
    sc = _short(FaultConfig(noise_std=NOISE, seed=11))
    a, b = _run(sc), _run(sc)
    assert a.metrics["faults_injected"]["noise"] == a.metrics["steps"]
    assert _no_timing(a.metrics) == _no_timing(b.metrics)
    assert np.array_equal(a.delta_cmd, b.delta_cmd) and np.array_equal(a.state, b.state)
    assert not np.array_equal(a.delta_cmd, clean.delta_cmd)


def test_measurement_faults_follow_the_seed():
    state = _cornering_state()
    seqs = []
    for seed in (11, 11, 12):
        sensor = MeasurementFaults(FaultConfig(noise_std=NOISE, seed=seed, nan_steps=(1,)))
        seqs.append(np.array([sensor.measure(state, k) for k in range(4)]))
    assert np.array_equal(seqs[0], seqs[1], equal_nan=True)
    assert not np.array_equal(seqs[0], seqs[2], equal_nan=True)
    assert np.all(np.isnan(seqs[0][1])) and np.all(np.isfinite(seqs[0][[0, 2, 3]]))
    assert np.all(np.abs(seqs[0][[0, 2, 3]] - state) < 6 * np.asarray(NOISE))
    assert sensor.counts == {"nan": 1, "jump": 0, "noise": 3}


def test_actuator_delay_is_a_fifo_of_control_periods():
    sc = _short(FaultConfig(actuator_delay=0.04))
    r = _run(sc)
    substeps = round(sc.controller.control_period / sc.sim.dt_plant)
    n_delay = 2
    end = (np.arange(r.delta_cmd.size) + 1) * substeps  # plant sample at the end of each period
    assert np.all(r.delta[: n_delay * substeps + 1] == 0.0)
    # No lag: the wheel reaches the command of n_delay periods earlier by the end of a period.
    np.testing.assert_allclose(r.delta[end[n_delay:]], r.delta_cmd[:-n_delay], atol=1e-12)
    assert r.metrics["faults_injected"]["actuator_delay"] == r.metrics["steps"]


def test_actuator_delay_with_lag():
    sc = _short(FaultConfig(actuator_delay=0.06))
    r = _run(replace(sc, sim=replace(sc.sim, actuator_tau=0.05)))
    assert r.metrics["faults_injected"]["actuator_delay"] == r.metrics["steps"]


def test_friction_scale_changes_the_plant_only(clean):
    sc = _short(FaultConfig(friction_scale=0.8))
    r = _run(sc)
    mus = set(np.unique(np.concatenate([r.mu_front, r.mu_rear])).round(12))
    assert mus == {round(0.25 * 0.8, 12), round(0.10 * 0.8, 12)}  # snow and ice, both slicker
    assert sc.controller.nominal_mu == 0.25 and sc.controller.contingencies[0].mu == 0.10
    assert r.metrics["faults_injected"]["friction_scale"] == r.metrics["steps"]
    assert r.metrics["max_abs_e_m"] != clean.metrics["max_abs_e_m"]


def test_every_fault_at_once_dmpc_and_cmpc():
    faults = FaultConfig(
        solver_fail_steps=(5, 60, 61),
        iteration_cap=2,
        iteration_cap_steps=(70, 90),
        nan_steps=(20, 21, 80),
        jump_steps=(100,),
        jump=(3.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        noise_std=NOISE,
        seed=5,
        actuator_delay=0.02,
        friction_scale=0.9,
    )
    for kind in ("dmpc", "cmpc"):
        r = _run(_short(faults), kind)
        m = r.metrics
        n = m["steps"]
        assert m["faults_injected"] == {
            "solver_fail": 3, "iteration_cap": 2, "nan": 3, "jump": 1,
            "noise": n - 3, "actuator_delay": n, "friction_scale": n,
        }
        assert m["invalid_measurements"] == 3
        assert m["solver_failures"] == 5 + _natural_failures(r, (5, 60, 61, 70, 90))
        assert [r.status[k] for k in (20, 21, 80)] == [SolveStatus.INVALID_DATA] * 3
        assert r.reinitialized[100]  # the 3 m jump in s
        _recovers(r, 101)


def test_simulate_leaves_a_passed_controller_as_it_came():
    sc = _short(FaultConfig(solver_fail_steps=(3,)))
    ctrl = _controller(sc)
    r = simulate(sc, ctrl)
    _INJECTED.update(r.metrics["faults_injected"])
    assert r.metrics["faults_injected"]["solver_fail"] == 1 and r.status[3] is SolveStatus.FAILED
    assert ctrl.backend_wrapper is None and not isinstance(ctrl._backend, FaultyBackend)


def test_delay_not_a_whole_number_of_periods_is_a_configuration_error():
    with pytest.raises(ValueError, match=r"actuator_delay must be a whole number of control periods"):
        _short(FaultConfig(actuator_delay=0.03))


# ------------------------------------------------------------------------------ FaultConfig


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"solver_fail_steps": (3, -1)}, r"solver_fail_steps must hold integers >= 0, got -1"),
        ({"nan_steps": (1.5,)}, r"nan_steps must hold integers >= 0, got 1.5"),
        ({"jump_steps": (True,)}, r"jump_steps must hold integers >= 0, got True"),
        ({"nan_steps": (4, 4)}, r"nan_steps lists step 4 more than once"),
        ({"nan_steps": 3}, r"nan_steps must be a sequence of control-step indices, got 3"),
        ({"iteration_cap": 0}, r"iteration_cap must be an integer >= 1 or None, got 0"),
        ({"iteration_cap_steps": (2,)}, r"iteration_cap_steps \(2,\) need an iteration_cap, got None"),
        ({"jump": (1.0, 2.0)}, r"jump must have 6 entries"),
        ({"jump": (0, math.nan, 0, 0, 0, 0)}, r"jump must hold finite numbers, got nan"),
        ({"noise_std": (0, 0, -0.1, 0, 0, 0)}, r"noise_std must hold finite numbers >= 0, got -0.1"),
        ({"noise_std": "abcdef"}, r"noise_std must be 6 numbers"),
        ({"seed": -2}, r"seed must be an integer >= 0, got -2"),
        ({"seed": 1.0}, r"seed must be an integer >= 0, got 1.0"),
        ({"actuator_delay": -0.02}, r"actuator_delay must be in \[0, 1.0\] s, got -0.02"),
        ({"actuator_delay": 2 * MAX_ACTUATOR_DELAY}, r"actuator_delay must be in \[0, 1.0\] s, got 2.0"),
        ({"friction_scale": 0.0}, r"friction_scale must be in \(0, 2\], got 0.0"),
        ({"friction_scale": math.inf}, r"friction_scale must be in \(0, 2\], got inf"),
    ],
)
def test_fault_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=r"FaultConfig\." + match):
        FaultConfig(**kwargs)


def test_fault_config_normalizes_and_defaults():
    fc = FaultConfig(nan_steps=[9, 2], jump=[0, 1, 0, 0, 0, 0], noise_std=np.zeros(6))
    assert fc.nan_steps == (2, 9) and fc.jump == (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    assert fc.noise_std == (0.0,) * 6 and not fc.noisy
    assert not FaultConfig().active and fc.active and not fc.solver_faults
    assert FaultConfig(iteration_cap=5).solver_faults
    assert Scenario(name="x", road=_short().road, speed=_short().speed).faults == FaultConfig()
    with pytest.raises(ValueError, match=r"Scenario.faults must be a FaultConfig, got dict"):
        replace(_short(), faults={"nan_steps": (1,)})


# ------------------------------------------------------------------------------ backend wrapper


def test_faulty_backend_without_simulate():
    sc = _short()
    faults = FaultConfig(solver_fail_steps=(1,), iteration_cap=1, iteration_cap_steps=(2,))
    inj = SolverFaultInjector(faults, sc.controller.backend, sc.controller.backend_settings)
    ctrl = _controller(sc, backend_wrapper=inj.wrap)
    assert isinstance(ctrl._backend, FaultyBackend) and ctrl._backend.name == f"faulty:{sc.controller.backend}"
    state = _cornering_state()
    statuses = []
    for k in range(4):
        inj.step = k
        out = ctrl.step(state + [0.1 * k, 0, 0, 0, 0, 0], 0.02 * k)
        statuses.append(out.status)
    assert statuses == [SolveStatus.SOLVED, SolveStatus.FAILED, SolveStatus.MAX_ITERATIONS, SolveStatus.SOLVED]
    assert inj.counts == {"solver_fail": 1, "iteration_cap": 1}
    assert ctrl.failures == 2
    _INJECTED.update({"unit-level": 2})


def test_backend_that_raises_or_returns_nan_is_a_failed_solve():
    class Raising:
        name = "raising"

        def __init__(self, inner):
            self.inner = inner

        def setup(self, qp):
            self.inner.setup(qp)

        def update(self, qp):
            self.inner.update(qp)

        def solve(self, warm_start=None):
            raise RuntimeError("solver crashed")

    class NanSolution(Raising):
        def solve(self, warm_start=None):
            res = self.inner.solve(warm_start)
            return replace(res, z=np.full_like(res.z, np.nan))

    for wrapper, status in ((Raising, SolveStatus.FAILED), (NanSolution, SolveStatus.NUMERICAL_ERROR)):
        ctrl = _controller(backend_wrapper=wrapper)
        out = ctrl.step(_cornering_state(), 0.0, 0.05)
        assert out.status is status and out.fallback
        assert out.delta == 0.05 and ctrl.failures == 1
        _INJECTED.update({"unit-level": 1})


# ------------------------------------------------------------------------------ controller alone


@pytest.mark.parametrize("bad", [(1, math.nan), (3, math.inf), (5, -math.inf)])
def test_controller_holds_on_a_non_finite_measurement(bad):
    ctrl = _controller()
    state = _cornering_state()
    first = ctrl.step(state, 0.0)
    plans = ctrl.plans
    corrupt = state.copy()
    corrupt[bad[0]] = bad[1]
    out = ctrl.step(corrupt, 0.02, delta_applied=first.delta)
    assert out.status is SolveStatus.INVALID_DATA and out.invalid_measurement and out.fallback
    assert out.delta == first.delta and ctrl.plans is plans and out.plans == plans
    assert ctrl.invalid_measurements == 1 and ctrl.failures == 0
    again = ctrl.step(state + [0.1, 0, 0, 0, 0, 0], 0.04, delta_applied=first.delta)
    assert again.status is SolveStatus.SOLVED and not again.reinitialized
    _INJECTED.update({"unit-level": 1})


def test_a_finite_but_absurd_measurement_is_a_failed_solve_not_an_exception():
    # 1e300 in every component overflows the linearization (inf, then NaN in the exponential):
    # the step falls back on the plans it has and the next sane measurement is solved again
    ctrl = _controller()
    state = _cornering_state()
    first = ctrl.step(state, 0.0)
    out = ctrl.step(np.full(6, 1e300), 0.02, delta_applied=first.delta)
    assert out.status is SolveStatus.NUMERICAL_ERROR and out.fallback and math.isfinite(out.delta)
    assert abs(out.delta - first.delta) <= ctrl.params.delta_rate_max * 0.02 + 1e-12
    again = ctrl.step(state + [0.1, 0, 0, 0, 0, 0], 0.04, delta_applied=out.delta)
    assert again.status is SolveStatus.SOLVED
    _INJECTED.update({"unit-level": 1})


def test_controller_nan_on_the_very_first_step():
    ctrl = _controller()
    out = ctrl.step(np.full(6, np.nan), 0.0, delta_applied=math.nan)
    assert out.status is SolveStatus.INVALID_DATA and out.delta == 0.0 and out.plans == ()
    out = ctrl.step(_cornering_state(), 0.02)
    assert out.status is SolveStatus.SOLVED
    _INJECTED.update({"unit-level": 1})


@pytest.mark.parametrize(
    ("offset", "reinit"),
    [
        ((0.0, 0.9 * JUMP_E, 0, 0, 0, 0), False),
        ((0.0, 1.1 * JUMP_E, 0, 0, 0, 0), True),
        ((0.0, -1.1 * JUMP_E, 0, 0, 0, 0), True),
        ((0.9 * JUMP_S, 0.0, 0, 0, 0, 0), False),
        ((1.1 * JUMP_S, 0.0, 0, 0, 0, 0), True),
        ((0.0, 0.0, 0.4, 0, 0, 0), True),
        ((0.0, 0.0, 0.0, 3.0, 1.0, 0.3), False),  # speeds and yaw rate: the QP absorbs them
    ],
)
def test_jump_threshold(offset, reinit):
    ctrl = _controller()
    state = _cornering_state()
    first = ctrl.step(state, 0.0)
    # Where the plan puts the car 20 ms later, plus the jump.
    plan = ctrl.plans[0]
    pred = state.copy()
    pred[0] = np.interp(0.02, plan.t, plan.s)
    pred[1] = np.interp(0.02, plan.t, plan.x[:, 3])
    pred[2] = np.interp(0.02, plan.t, plan.x[:, 2])
    out = ctrl.step(pred + np.asarray(offset), 0.02, delta_applied=first.delta)
    assert out.reinitialized is reinit and ctrl.reinitializations == int(reinit)
    assert out.status is SolveStatus.SOLVED
    assert abs(out.delta - first.delta) <= ctrl.params.delta_rate_max * 0.02 + 1e-12
    _INJECTED.update({"unit-level": 1})


class _Stopping:
    """A speed profile that brings the car to rest (duck-typed like ConstantSpeed)."""

    def ux_des(self, s):
        return np.maximum(5.0 - np.asarray(s, dtype=float), 0.0)

    def ax_des(self, s):
        return np.zeros(np.shape(s))


@pytest.mark.parametrize("ux", [0.0, 0.1, SLIP_MIN_SPEED])
@pytest.mark.parametrize("profile", ["constant", "stopping"])
def test_standstill_does_not_divide_by_zero(ux, profile):
    sc = _short()
    speed = sc.speed if profile == "constant" else _Stopping()
    ctrl = CMPCController(sc.controller, sc.road, speed, sc.vehicle)
    p = ctrl.params
    state = np.array([12.0, 0.3, 0.05, ux, 0.0, 0.0])  # on the arc, where the profile has stopped
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        outs = [ctrl.step(state, 0.02 * k) for k in range(3)]
    for out in outs:
        assert math.isfinite(out.delta) and abs(out.delta) <= p.delta_max
        assert out.status is SolveStatus.SOLVED
        for plan in out.plans:
            assert np.all(np.isfinite(plan.x)) and np.all(np.isfinite(plan.delta))
    step = p.delta_rate_max * sc.controller.control_period
    assert abs(outs[0].delta) <= step + 1e-12
    assert all(abs(b.delta - a.delta) <= step + 1e-12 for a, b in zip(outs, outs[1:]))


def test_command_rate_limited_against_the_last_command_not_only_the_wheel():
    # With a delayed actuator the wheel lags the commands; the command stream stays rate limited.
    ctrl = _controller()
    state = _cornering_state()
    p = ctrl.params
    step = p.delta_rate_max * ctrl.config.control_period
    prev = ctrl.step(state, 0.0, delta_applied=0.0).delta
    for k, wheel in enumerate((-0.2, 0.2, -0.2), start=1):
        out = ctrl.step(state + [0.1 * k, 0, 0, 0, 0, 0], 0.02 * k, delta_applied=wheel)
        assert abs(out.delta - prev) <= step + 1e-12
        prev = out.delta


def test_invalid_time_is_a_caller_error():
    ctrl = _controller()
    with pytest.raises(ValueError, match=r"t must be a finite time \[s\], got nan"):
        ctrl.step(_cornering_state(), math.nan)


# ------------------------------------------------------------------------------ full run


@pytest.mark.slow
def test_full_ice_turn_with_slick_ice_noise_and_delay():
    sc = reference_turn(ice=True)
    faults = FaultConfig(
        friction_scale=0.8, noise_std=(0.02, 0.02, 0.005, 0.02, 0.02, 0.005), seed=7, actuator_delay=0.04
    )
    sc = replace(sc, faults=faults)
    r = simulate(sc, "cmpc")
    _INJECTED.update(r.metrics["faults_injected"])
    _check_commands(r, sc)
    m = r.metrics
    print("\nice_turn CMPC, friction x0.8, noise, 40 ms delay:", _no_timing(m))
    assert m["completed"]
    assert math.isfinite(m["max_edge_excess_m"])
    assert m["faults_injected"]["noise"] == m["steps"] == m["faults_injected"]["actuator_delay"]
