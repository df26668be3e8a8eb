"""Tests of the longitudinal contingency QP (cmpc.mpc.longitudinal.qp) and its rows
(cmpc.mpc.longitudinal.obstacle_rows).

Layers: the tree solver (riccati) against Clarabel and PIQP on the flat form of the same tree,
on QPs of random operating points (with obstacle and lead rows) and on QPs of a closed loop
(u0 within 1e-6, objective within 1e-6 relative); the shared first input; the hard force bounds
at the root; the rules of the region modes, the lead bound and the edges' window; bad input.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cmpc.config.controller import Contingency, ControllerConfig, Horizon, Weights
from cmpc.config.longitudinal import LongitudinalConfig
from cmpc.mpc.longitudinal.model import LongDiscreteModel, LongLinearModel, LongOperatingPoint
from cmpc.mpc.longitudinal.model import discretize_zoh, linearize_long
from cmpc.mpc.longitudinal.obstacle_rows import (
    MODE_TOLERANCE,
    CarLimits,
    Mode,
    RegionTask,
    choose_mode,
    feasibility_misses,
    occupied_at,
    stopping_distance,
    lead_bound,
    region_row,
    tight_edges,
)
from cmpc.mpc.longitudinal.qp import N_REGION_ROWS, R, V, LongitudinalQP, LongStages
from cmpc.physics.obstacles import LeadState, Region
from cmpc.physics.road import EdgeOverride, RoadEdges
from cmpc.physics.vehicle import GRAVITY, VehicleParams
from cmpc.solvers import BackendSettings, available_backends, make_backend

P = VehicleParams()
HORIZON = Horizon.two_rate()
PERIOD = 0.02
SP = LongitudinalConfig()

needs_riccati = pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built")


def random_stages(rng, M, horizon=HORIZON, *, ux=8.0, lead=True, region=True) -> LongStages:
    """Stage data about a random plan: a gentle turn, each trajectory its own friction."""
    N = horizon.n
    t = horizon.node_times
    mus = np.array([0.8, 0.3, 0.5, 0.2])[:M]
    xs, lins, discs = [], [], []
    for j in range(M):
        x = np.zeros((N, 6))
        x[:, 0] = rng.normal(0, 0.05, N)
        x[:, 1] = 0.02 * ux + rng.normal(0, 0.02, N)
        x[:, 2] = rng.normal(0, 0.02, N)
        x[:, 3] = rng.normal(0, 0.3, N)
        x[:, 4] = ux + rng.normal(0, 0.3, N)
        x[:, 5] = ux * 0.5 * (t[1:] + t[:-1])
        op = LongOperatingPoint(x, rng.normal(0, 0.01, N), rng.normal(0, 800, N), np.full(N, 0.02),
                                np.zeros(N), np.full(N, mus[j]))
        lin = linearize_long(op, P, brake_front_fraction=SP.brake_front_fraction)
        lins.append(lin)
        discs.append(discretize_zoh(lin, horizon.dt))
        xs.append(x)
    stack = lambda cls, objs: cls(*(np.stack([getattr(o, f) for o in objs]) for f in cls.__dataclass_fields__))
    s_nodes = ux * t[1:]
    reg_e, reg_s = np.zeros((M, N, N_REGION_ROWS)), np.zeros((M, N, N_REGION_ROWS))
    reg_b = np.full((M, N, N_REGION_ROWS), np.inf)
    if region:  # the last trajectory stops before s = 60 m; the nominal passes right of a box
        reg_s[-1, :, 0] = 1.0
        reg_b[-1, 3:, 0] = 60.0
        reg_e[0, :, 1] = 1.0
        reg_b[0, (s_nodes > 30) & (s_nodes < 40), 1] = -0.5
    lead_b = np.full((M, N), np.inf)
    if lead:
        lead_b[:] = 70.0 + 5.0 * t[1:]
    return LongStages(
        disc=stack(LongDiscreteModel, discs), lin=stack(LongLinearModel, lins), ux_bar=np.stack([x[:, 4] for x in xs]),
        mu=mus, e_lo=np.full((M, N), -2.1), e_hi=np.full((M, N), 2.1), ux_ref=np.full(N, ux + 1.0),
        lead=lead_b, region_e=reg_e, region_s=reg_s, region_b=reg_b,
    )


def make_qp(M, weights=Weights(), sp=None):
    return LongitudinalQP(HORIZON, M, weights, SP if sp is None else sp, P, PERIOD)


def _references(data):
    out = []
    settings = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)
    for name in ("clarabel", "piqp"):
        if name in available_backends():
            be = make_backend(name, settings=settings)
            be.setup(data)
            r = be.solve()
            assert r.status.ok, (name, r.message)
            out.append((name, r))
    if not out:
        pytest.skip("neither Clarabel nor PIQP is installed")
    return out


@needs_riccati
@pytest.mark.parametrize("M", [1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_riccati_matches_clarabel_and_piqp_on_random_qps(M, seed):
    rng = np.random.default_rng(seed)
    # seed 2 also carries the contingencies' proximal term on the force
    speed = LongitudinalConfig(r_prox_force=1e4 if seed == 2 else 0.0)
    qp = LongitudinalQP(HORIZON, M, Weights(), speed, P, PERIOD)
    stages = random_stages(rng, M)
    x0 = np.array([0.02, 0.1, -0.02, 0.4, 8.0, 0.0])
    prox = rng.normal(0, 0.01, (M, HORIZON.n))
    prox_fx = rng.normal(0, 500, (M, HORIZON.n))
    data = qp.update(x0, 0.01, -300.0, stages, prox, prox_fx)
    be = make_backend("riccati")
    be.setup(data)
    got = be.solve()
    assert got.status.ok, got.message
    for name, ref in _references(data):
        j_ref = data.objective(ref.z)
        assert abs(data.objective(got.z) - j_ref) / max(abs(j_ref), 1.0) < 1e-6, name
        assert np.abs(got.z[:2] - ref.z[:2]).max() < 1e-6, (name, got.z[:2], ref.z[:2])


@needs_riccati
def test_riccati_matches_the_references_on_closed_loop_qps():
    """QPs of the first 1.5 s of ice_turn with longitudinal = true (every 15th step).

    Linearized about the last plan alone: about the mean of the last two (the default), Clarabel
    and PIQP disagree on u0 by 5e-5 to 1.2e-4 on these QPs (measured), so none of them tests
    the agreement on a well-determined u0; the tree solver still matched the better of them
    within 2e-7."""
    import sys

    from cmpc.mpc import make_controller
    from cmpc.scenarios.loader import load

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from long_driver import drive

    sc = load("ice_turn")
    cfg = dataclasses.replace(sc.controller, longitudinal=True, backend="riccati", average_linearization=False)
    ctrl = make_controller(cfg, sc.road, sc.speed, sc.vehicle)
    trees = []
    orig = ctrl.qp.tree

    def spy(*a, **k):
        tr = orig(*a, **k)
        trees.append(dataclasses.replace(tr, H=tr.H.copy(), h=tr.h.copy(), C=tr.C.copy(), lo=tr.lo.copy(),
                                         hi=tr.hi.copy()))
        return tr

    ctrl.qp.tree = spy
    drive(ctrl, sc, 1.5)
    assert len(trees) >= 75
    be = make_backend("riccati")
    du0 = []
    for tr in trees[::15]:
        data = tr.flat()
        be.setup(data)
        got = be.solve()
        assert got.status.ok
        refs = _references(data)
        best = min((r for _, r in refs), key=lambda r: data.objective(r.z))
        j_best = data.objective(best.z)
        assert (data.objective(got.z) - j_best) / max(abs(j_best), 1.0) < 1e-6
        spread = max(np.abs(a.z[:2] - b.z[:2]).max() for _, a in refs for _, b in refs)
        du0.append((np.abs(got.z[:2] - best.z[:2]).max(), spread))
    # Where the references agree on u0 (it is well determined) the tree solver agrees with them.
    determined = [d for d, spread in du0 if spread < 1e-7]
    assert len(determined) >= 2 and max(determined) < 1e-6, du0


@needs_riccati
def test_shared_first_input_and_hard_force_bounds():
    """(delta^0, fx^0) is one variable of every trajectory, inside the steer window and one
    control period of jerk from the applied force, whatever the trajectories want."""
    rng = np.random.default_rng(5)
    qp = make_qp(3)
    stages = random_stages(rng, 3)
    fx_prev = -4000.0
    tree = qp.tree(np.array([0.0, 0.0, 0.0, 1.5, 8.0, 0.0]), 0.0, fx_prev, stages)
    be = make_backend("riccati")
    be.setup(tree.flat())
    res = be.solve()
    assert res.status.ok
    w = tree.to_tree(res.z)
    assert np.ptp(w[:, 0, V["delta"]]) == 0 and np.ptp(w[:, 0, V["fxs"]]) == 0
    sol = qp.unpack(res.z)
    step = P.mass * SP.jerk_max * PERIOD
    assert abs(sol["fx"][0, 0] - fx_prev) <= step * (1 + 1e-6)
    fx = sol["fx"]
    assert fx.min() >= -P.mass * SP.brake_accel_max * (1 + 1e-6)
    assert fx.max() <= P.mass * SP.drive_accel_max * (1 + 1e-6)
    jerk = np.abs(np.diff(fx, axis=1)) / (P.mass * SP.jerk_max * HORIZON.dt[:-1])
    assert jerk.max() <= 1 + 1e-6
    assert abs(sol["delta"][0, 0]) <= P.delta_rate_max * PERIOD * (1 + 1e-6)


@needs_riccati
def test_a_stop_row_stops_the_trajectory_and_the_lead_bound_holds():
    rng = np.random.default_rng(7)
    qp = make_qp(2)
    stages = random_stages(rng, 2, lead=False)
    be = make_backend("riccati")
    be.setup(qp.update(np.array([0.0, 0.0, 0.0, 0.0, 8.0, 0.0]), 0.0, 0.0, stages))
    res = be.solve()
    assert res.status.ok
    sol = qp.unpack(res.z)
    assert sol["x"][1, 4:, 5].max() <= 60.0 + 1e-6  # the contingency stops before s = 60
    assert sol["x"][0, -1, 5] > 60.0  # the nominal does not
    # ux >= 0 holds where the linearization's plan is near standstill.
    slow = dataclasses.replace(stages, ux_bar=np.where(np.arange(2)[:, None] == 1, 0.3, stages.ux_bar))
    be.update(qp.update(np.array([0.0, 0.0, 0.0, 0.0, 8.0, 0.0]), 0.0, 0.0, slow))
    assert sol["x"][1, :, 4].min() < -0.1  # without the row the stop reverses
    sol = qp.unpack(be.solve().z)
    assert sol["x"][1, :, 4].min() >= -1e-6
    assert sol["x"][1, 4:, 5].max() <= 60.0 + 1e-6
    # A lead at 30 m braking to a stop bounds every trajectory.
    lead = lead_bound(LeadState(30.0, 8.0), HORIZON.node_times, gap=2.0, front=2.09, decel=4.0)
    stages = dataclasses.replace(stages, lead=np.tile(lead, (2, 1)))
    be.update(qp.update(np.array([0.0, 0.0, 0.0, 0.0, 8.0, 0.0]), 0.0, 0.0, stages))
    res = be.solve()
    sol = qp.unpack(res.z)
    assert np.all(sol["x"][:, 1:, 5] <= lead + 1e-6)


def test_lead_bound_stops_at_v2_over_2d():
    t = np.linspace(0, 10, 11)
    b = lead_bound(LeadState(20.0, 10.0), t, gap=2.0, front=2.0, decel=5.0)
    assert b[-1] == pytest.approx(20.0 + 10.0**2 / (2 * 5.0) - 4.0)
    const = lead_bound(LeadState(20.0, 10.0), t, gap=2.0, front=2.0)
    np.testing.assert_allclose(const, 16.0 + 10.0 * t[1:])


CAR = CarLimits(front=2.0, rear=2.0, width=1.8, decel=5.0, jerk=10.0, lateral_accel=5.0)
ROAD = RoadEdges(3.0, -3.0)
T11 = np.linspace(0.0, 5.0, 11)


def _mode(task, s_plan, e_plan=None, *, s=0.0, e=0.0, ux=10.0, t=0.0, car=CAR):
    e_plan = np.zeros(11) if e_plan is None and s_plan is not None else e_plan
    return choose_mode(task, t, T11, s, e, ux, s_plan, e_plan, car=car, edges=ROAD)


def test_stopping_distance_with_the_jerk_ramp():
    # 10 m/s, 8 m/s^2 reached at 10 m/s^3 in 0.8 s: 10 * 0.8 - 10 * 0.8^3 / 6 = 7.147 m on the
    # ramp, 6.8 m/s left, 6.8^2 / 16 = 2.89 m after it.
    assert stopping_distance(10.0, 8.0, 10.0) == pytest.approx(7.146667 + 2.89, abs=1e-5)
    assert stopping_distance(10.0, 8.0, 10.0, decel_now=8.0) == pytest.approx(6.25)
    # Stopped within the ramp: 0.5 m/s at 10 m/s^3 takes sqrt(0.1) s, 2/3 of v t.
    assert stopping_distance(0.5, 8.0, 10.0) == pytest.approx(0.5 * np.sqrt(0.1) * 2 / 3)
    assert stopping_distance(0.0, 8.0, 10.0) == 0.0


def test_the_occupied_part_grows_at_the_speed_from_its_side():
    right = Region(10.0, 11.0, -3.0, 3.0, speed=2.0, from_side="right")
    lo, hi = right.occupied([-0.1, 0.0, 1.0, 2.5, 10.0])
    assert lo[0] == np.inf and hi[0] == -np.inf  # nothing before the onset
    np.testing.assert_allclose(lo[1:], -3.0)
    np.testing.assert_allclose(hi[1:], [-3.0, -1.0, 2.0, 3.0])  # e_min + speed tau, clipped at e_max
    left = Region(10.0, 11.0, -3.0, 3.0, speed=2.0, from_side="left", depth0=0.5)
    lo, hi = left.occupied([0.0, 1.0, 5.0])
    np.testing.assert_allclose(lo, [2.5, 0.5, -3.0])  # e_max - depth0 - speed tau
    np.testing.assert_allclose(hi, 3.0)
    whole = Region(10.0, 11.0, -1.0, 1.0)
    np.testing.assert_allclose(np.column_stack(whole.occupied([0.0, 3.0])), [[-1.0, 1.0], [-1.0, 1.0]])
    assert right.reach_time(-1.0, 1.0) == pytest.approx(1.0)
    assert left.reach_time(-1.0, 1.0) == pytest.approx((2.5 - 1.0) / 2.0)
    assert right.reach_time(4.0, 5.0) == np.inf and whole.reach_time(0.0, 0.5) == 0.0


def test_a_pop_out_onset_is_now_or_t_active():
    task = RegionTask(Region(10.0, 11.0, -3.0, 3.0, speed=2.0), t_active=3.0, clearance=0.5)
    lo, hi = occupied_at(task, 1.0, np.array([1.0, 2.0, 4.0]))  # absolute 2, 3, 5 s
    assert hi[0] == -np.inf and hi[1] == pytest.approx(-3.0) and hi[2] == pytest.approx(1.0)
    lo, hi = occupied_at(task, 5.0, np.array([0.0, 1.0]))  # later: it steps out now
    np.testing.assert_allclose(hi, [-3.0, -1.0])


def test_region_rows_hold_where_the_occupied_part_is():
    task = RegionTask(Region(40.0, 42.0, -3.0, 3.0, speed=2.0), t_active=0.0, clearance=0.5)
    s_bar, e_bar = 10.0 * T11, np.zeros(11)
    # The band is e +- 1.4: the occupied part [-3, -3 + 2 t] reaches it from t = 0.8 s on.
    reach = T11[1:] >= 0.8
    a_e, a_s, b = region_row(task, Mode.STOP, 0.0, T11, s_bar, e_bar, front=2.0, rear=2.0, width=1.8)
    assert np.all(a_s == 1) and np.all(a_e == 0)
    assert np.all(np.isinf(b[~reach])) and np.all(b[reach] == 40.0 - 0.5 - 2.0)
    a_e, a_s, b = region_row(task, Mode.CLEAR, 0.0, T11, s_bar, e_bar, front=2.0, rear=2.0, width=1.8)
    assert np.all(a_s == -1) and np.all(b[reach] == -(42.0 + 0.5 + 2.0)) and np.all(np.isinf(b[~reach]))
    # A band further left is reached later: from (1.6 - 1.4 + 3) / 2 = 1.6 s on.
    _, _, b = region_row(task, Mode.STOP, 0.0, T11, s_bar, np.full(11, 1.6), front=2.0, rear=2.0, width=1.8)
    np.testing.assert_array_equal(np.isfinite(b), T11[1:] >= 1.6)
    a_e, a_s, b = region_row(task, Mode.PASS_LEFT, 0.0, T11, s_bar, e_bar, front=2.0, rear=2.0, width=1.8)
    over = (s_bar[1:] + 2.0 >= 39.5) & (s_bar[1:] - 2.0 <= 42.5)
    assert over.any() and np.all(a_e == -1)
    hi = np.minimum(-3.0 + 2.0 * T11[1:], 3.0)  # e_min + speed t, clipped at e_max
    np.testing.assert_allclose(b[over], -(hi[over] + 0.5 + 0.9))  # e >= hi + c + w/2
    assert np.all(np.isinf(b[~over]))
    a_e, a_s, b = region_row(task, Mode.PASS_RIGHT, 0.0, T11, s_bar, e_bar, front=2.0, rear=2.0, width=1.8)
    np.testing.assert_allclose(b[over], -3.0 - 1.4)


def test_static_region_rows_are_the_whole_region_from_t_active():
    task = RegionTask(Region(40.0, 42.0, 0.0, 3.0), t_active=1.0, clearance=0.5)
    s_bar = 10.0 * T11
    _, _, b = region_row(task, Mode.STOP, 0.0, T11, s_bar, np.zeros(11), front=2.0, rear=2.0, width=1.8)
    assert np.all(np.isinf(b[T11[1:] < 1.0])) and np.all(b[T11[1:] >= 1.0] == 37.5)
    # A band entirely right of a half-road region never meets it: no stop row.
    _, _, b = region_row(task, Mode.STOP, 0.0, T11, s_bar, np.full(11, -1.5), front=2.0, rear=2.0, width=1.8)
    assert np.all(np.isinf(b))


def test_the_mode_is_stop_when_far():
    cross = RegionTask(Region(60.0, 61.0, -3.0, 3.0, speed=3.0), 0.0, 0.5)
    goes = np.linspace(0.0, 50.0, 11)
    assert _mode(cross, goes) is Mode.STOP  # 57.5 m to stop in; nothing else can be met
    assert _mode(cross, None) is Mode.STOP
    misses = feasibility_misses(cross, 0.0, 0.0, 0.0, 10.0, CAR, ROAD)
    assert misses[Mode.STOP] < 0 < min(misses[Mode.CLEAR], misses[Mode.PASS_LEFT], misses[Mode.PASS_RIGHT])


def test_the_mode_is_a_pass_or_clear_when_close_and_fast():
    # 20 m/s, the front bumper 1 m before the stop line: no stop (40 m at 5 m/s^2); the body is
    # past 61.5 m after (61.5 + 2 - 56.5) / 20 = 0.35 s, before the pedestrian (1.5 m/s from
    # the right kerb) reaches the band |e| <= 1.4 after 1.07 s.
    cross = RegionTask(Region(60.0, 61.0, -3.0, 3.0, speed=1.5), 0.0, 0.5)
    goes = 56.5 + 20.0 * T11
    mode = _mode(cross, goes, s=56.5, ux=20.0)
    assert mode in (Mode.CLEAR, Mode.PASS_LEFT)
    misses = feasibility_misses(cross, 0.0, 56.5, 0.0, 20.0, CAR, ROAD)
    assert misses[Mode.STOP] > 0 and misses[Mode.CLEAR] <= 0
    assert _mode(cross, None, s=56.5, ux=20.0) in (Mode.CLEAR, Mode.PASS_LEFT)


def test_a_plan_that_stopped_switches_when_the_nominal_passes_and_a_pass_is_feasible():
    """The old rule chose the mode the contingency's own plan came closest to, so a contingency
    that planned a stop kept stopping; the mode now follows where the nominal goes."""
    cross = RegionTask(Region(60.0, 61.0, -3.0, 3.0, speed=1.0), 0.0, 0.5)
    # 8 m/s at e = 1.5, 9 m before the stop line (57.5): a stop needs 3.79 + 6.75^2 / 10 =
    # 8.35 m, and the body is past after (63.5 - 48.5) / 8 = 1.875 s, the occupied part then
    # reaching -1.125 m: a pass with the CG at e >= 0.275 m fits.
    state = dict(s=48.5, e=1.5, ux=8.0)
    misses = feasibility_misses(cross, 0.0, 48.5, 1.5, 8.0, CAR, ROAD)
    assert misses[Mode.STOP] <= 0 and misses[Mode.PASS_LEFT] <= 0
    nominal_goes = 48.5 + 8.0 * T11
    assert _mode(cross, nominal_goes, np.full(11, 1.5), **state) in (Mode.PASS_LEFT, Mode.CLEAR)
    nominal_stops = np.minimum(48.5 + 8.0 * T11, 57.0)
    assert _mode(cross, nominal_stops, np.full(11, 1.5), **state) is Mode.STOP


def test_no_feasible_mode_gives_the_least_infeasible():
    cross = RegionTask(Region(60.0, 61.0, -3.0, 3.0, speed=3.0), 0.0, 0.5)
    misses = feasibility_misses(cross, 0.0, 50.0, 0.0, 10.0, CAR, ROAD)
    assert min(misses.values()) > MODE_TOLERANCE
    best = min(misses, key=misses.get)
    assert _mode(cross, 50.0 + 10.0 * T11, s=50.0) is best


def test_the_first_step_rule_is_the_same_rule():
    static_half = RegionTask(Region(12.0, 14.0, 0.0, 3.0), t_active=0.0, clearance=0.5)
    assert _mode(static_half, None) is Mode.PASS_RIGHT  # cannot stop in 9.5 m; right of it fits
    whole = RegionTask(Region(40.0, 42.0, -3.0, 3.0), t_active=1.0, clearance=0.5)
    assert _mode(whole, None) is Mode.STOP
    late = RegionTask(Region(40.0, 42.0, -3.0, 3.0), t_active=4.5, clearance=0.5)
    assert _mode(late, None) is Mode.STOP  # a stop is feasible and comes first
    assert _mode(late, np.linspace(0, 100, 11)) is Mode.CLEAR  # the nominal goes: past before 4.5 s


def test_tight_edges_take_the_narrowest_over_the_window():
    edges = RoadEdges(3.0, -3.0, (EdgeOverride(s_start=10.2, s_end=10.4, left=1.0),))
    s = np.array([9.0, 10.0, 20.0])
    right, left = tight_edges(edges, s, s - 0.5, s + 0.5)
    np.testing.assert_allclose(left, [3.0, 1.0, 3.0])  # the 20 cm narrowing inside [9.5, 10.5]
    np.testing.assert_allclose(right, -3.0)


def test_qp_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_traj must be an integer >= 1"):
        LongitudinalQP(HORIZON, 0, Weights(), SP, P, PERIOD)
    with pytest.raises(ValueError, match="control_period must be > 0"):
        LongitudinalQP(HORIZON, 1, Weights(), SP, P, 0.0)
    with pytest.raises(ValueError, match="trajectory_weights must be 2 finite numbers"):
        LongitudinalQP(HORIZON, 2, Weights(), SP, P, PERIOD, trajectory_weights=(1.0,))
    qp = make_qp(2)
    with pytest.raises(ValueError, match="expected stage data of shape"):
        qp.tree(np.zeros(6), 0.0, 0.0, random_stages(np.random.default_rng(0), 1))


def test_regression_a_stop_that_overshoots_stays_a_stop():
    """A car that stopped 0.3 m past the stop bound (the plant overshoots the plan at low speed)
    switched to a pass, which it could no longer make, and drove into the region: standing, no
    mode can be met, and the stop is the least infeasible."""
    half = RegionTask(Region(60.0, 62.0, 0.0, 3.0), t_active=0.0, clearance=0.5)
    stop_at = 60.0 - 0.5 - 2.0
    goes = stop_at + 0.3 + 5.0 * T11
    assert _mode(half, goes, s=stop_at + 0.3, ux=0.0) is Mode.STOP


@needs_riccati
def test_the_shared_steers_proximal_term_pulls_delta0_toward_each_contingencys_reference():
    """``LongitudinalConfig.r_prox_shared`` in the longitudinal QP as ``Weights.r_prox_shared`` in
    the steering one: ``r (delta^0 - delta_lin_j^0)^2`` on every contingency j (docs/design.md,
    "Steering smoothness"); the nominal carries none, with r = 0 the QP is the one without it,
    and the steering QP's ``Weights.r_prox_shared`` does not enter."""
    rng = np.random.default_rng(11)
    stages = random_stages(rng, 2, lead=False, region=False)
    x0 = np.array([0.0, 0.0, 0.0, 0.5, 8.0, 0.0])
    r = 1e5
    ref = np.zeros((2, HORIZON.n))
    off = make_qp(2, Weights(r_prox_shared=7e5), dataclasses.replace(SP, r_prox_shared=0.0)).tree(x0, 0.0, 0.0, stages, ref)
    solved = {}
    for target in (-0.004, 0.004):
        ref = np.zeros((2, HORIZON.n))
        ref[0, 0] = -target  # the nominal's reference: no term, so no pull
        ref[1, 0] = target
        qp = make_qp(2, Weights(r_prox_shared=0.0), dataclasses.replace(SP, r_prox_shared=r))
        tree = qp.tree(x0, 0.0, 0.0, stages, ref)
        dH = tree.H - off.H
        assert dH[1, 0, V["delta"], V["delta"]] == pytest.approx(2 * r)
        assert np.count_nonzero(dH) == 1
        assert (tree.h - off.h)[1, 0, V["delta"]] == pytest.approx(-2 * r * target)
        be = make_backend("riccati")
        be.setup(tree.flat())
        res = be.solve()
        assert res.status.ok
        solved[target] = qp_delta0 = qp.unpack(res.z, tree)["delta"][0, 0]
        assert abs(qp_delta0) <= P.delta_rate_max * PERIOD * (1 + 1e-6)
    assert solved[0.004] > solved[-0.004] + 1e-3  # delta^0 follows the contingency's reference
