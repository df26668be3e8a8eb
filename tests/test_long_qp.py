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
    Mode,
    RegionTask,
    choose_mode,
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


def make_qp(M, weights=Weights()):
    return LongitudinalQP(HORIZON, M, weights, SP, P, PERIOD)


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
    sp = dataclasses.replace(sc.controller.speed_planning, average_linearization=False)
    cfg = dataclasses.replace(sc.controller, longitudinal=True, backend="riccati", speed_planning=sp)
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


def _mode(task, s_plan, e_plan=None, **kw):
    t = np.linspace(0.0, 5.0, 11)
    args = dict(front=2.0, rear=2.0, width=1.8, decel=5.0, edges=RoadEdges(3.0, -3.0))
    args.update(kw)
    e_plan = np.zeros(11) if e_plan is None and s_plan is not None else e_plan
    return choose_mode(task, 0.0, t, s_plan, e_plan, 0.0, 10.0, **args)


def test_region_modes_from_the_previous_plan():
    whole = RegionTask(Region(40.0, 42.0, -3.0, 3.0), t_active=1.0, clearance=0.5)
    half = RegionTask(Region(40.0, 42.0, 0.0, 3.0), t_active=1.0, clearance=0.5)
    stops = np.minimum(np.linspace(0, 50, 11), 37.0)
    goes = np.linspace(0, 50, 11)
    far = np.linspace(0, 100, 11)  # past the region before it is active
    assert _mode(whole, stops) is Mode.STOP
    assert _mode(whole, goes) is Mode.STOP  # no room beside it: only a stop
    assert _mode(half, goes) is Mode.PASS_RIGHT
    assert _mode(half, goes, e_plan=np.full(11, 1.0)) is Mode.PASS_RIGHT  # the left has no room
    assert _mode(RegionTask(Region(40.0, 42.0, -0.5, 0.5), 1.0, 0.5), goes, e_plan=np.full(11, 1.0)) is Mode.PASS_LEFT
    late = RegionTask(Region(40.0, 42.0, -3.0, 3.0), t_active=4.5, clearance=0.5)
    assert _mode(late, far) is Mode.CLEAR
    # First step: the stopping-distance test (10 m/s at 5 m/s^2 needs 10 m).
    assert _mode(whole, None) is Mode.STOP
    near = RegionTask(Region(12.0, 14.0, -3.0, 3.0), t_active=0.0, clearance=0.5)
    assert _mode(near, None) is Mode.STOP  # cannot pass: a stop is all that is left
    near_half = RegionTask(Region(12.0, 14.0, 0.0, 3.0), t_active=0.0, clearance=0.5)
    assert _mode(near_half, None) is Mode.PASS_RIGHT


def test_region_rows():
    task = RegionTask(Region(40.0, 42.0, 0.0, 3.0), t_active=1.0, clearance=0.5)
    t = np.linspace(0.0, 5.0, 11)
    s_bar = 10.0 * t
    a_e, a_s, b = region_row(task, Mode.STOP, 0.0, t, s_bar, front=2.0, rear=2.0, width=1.8)
    assert np.all(a_s == 1) and np.all(a_e == 0)
    assert np.all(np.isinf(b[t[1:] < 1.0])) and np.all(b[t[1:] >= 1.0] == 40.0 - 0.5 - 2.0)
    a_e, a_s, b = region_row(task, Mode.PASS_RIGHT, 0.0, t, s_bar, front=2.0, rear=2.0, width=1.8)
    over = (s_bar[1:] + 2.0 >= 39.5) & (s_bar[1:] - 2.0 <= 42.5)
    assert over.any() and np.all(b[over] == -(0.5 + 0.9)) and np.all(np.isinf(b[~over]))
    a_e, a_s, b = region_row(task, Mode.CLEAR, 0.0, t, s_bar, front=2.0, rear=2.0, width=1.8)
    assert np.all(a_s == -1) and b[-1] == -(42.0 + 0.5 + 2.0)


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
    switched to a pass, which it could no longer make, and drove into the region: the mode is the
    one the previous plan comes closest to meeting."""
    half = RegionTask(Region(60.0, 62.0, 0.0, 3.0), t_active=0.0, clearance=0.5)
    stop_at = 60.0 - 0.5 - 2.0
    stopped = np.full(11, stop_at + 0.3)
    assert _mode(half, stopped) is Mode.STOP
    assert _mode(half, stopped, e_plan=np.full(11, -1.3)) is Mode.PASS_RIGHT  # nearly beside it: pass
