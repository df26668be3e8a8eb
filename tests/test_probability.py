"""Tests of the probability-weighted cost (``ControllerConfig.contingency_probability``).

``J = (1 - sum P_i) J_nom + sum P_i J_i``, each trajectory's whole cost (tracking, slew, slack
prices) times its weight; absent, the paper's unweighted sum. Consequences checked here: the
configuration and the scenario file reject what is not a probability; K = 2 identical
contingencies at P/2 each is K = 1 at P (one QP optimum, one closed loop); P -> 0 tends to DMPC;
P = 1/2 with one contingency is the paper's sum halved (the same minimizer); the tree solver and
a flat solver agree on a weighted QP.
"""

from __future__ import annotations

import numpy as np
import pytest
from qp_checks import assert_optimal

from cmpc.config.controller import Contingency, ControllerConfig, Horizon, Weights
from cmpc.mpc.qp import ContingencyQP, QPData, Role
from cmpc.physics.vehicle import VehicleParams
from cmpc.campaigns.sweep import load_spec
from cmpc.campaigns.sweep.trials import expand
from cmpc.report.canvas import save
from cmpc.report.probability import tradeoff_figure, tradeoff_keys, tradeoff_table
from cmpc.scenarios import ScenarioError, builtin_path, dumps, from_dict, load, loads
from cmpc.sim.loop import simulate
from cmpc.solvers import REFERENCE_BACKEND, BackendSettings, available_backends, make_backend

HORIZON = Horizon.two_rate()
PARAMS = VehicleParams()
PERIOD = 0.02  # [s]
X0_CENTRE = np.zeros(4)
X0_EASY = np.array([0.05, 0.02, 0.03, 0.5])  # [uy, r, dpsi, e]


# The paper's QP (absolute slack prices, no contingency slew cost): the identities below are
# exact there. With the default relative slacks the step's cost is divided by its largest
# weighted slack price (ContingencyQP.cost_scale), which differs between K = 1 at P and K = 2 at
# P/2, so their objectives and the solver's stopping points are not comparable at 1e-7.
PAPER = Weights(slack_priority=0.0, r_slew_contingency=0.0, r_slew_contingency_tail=0.0, q_contingency_path=0.0)


def make_qp(n_traj: int, weights=None) -> ContingencyQP:
    roles = (Role.NOMINAL,) + (Role.CONTINGENCY,) * (n_traj - 1)
    return ContingencyQP(HORIZON, roles, PAPER, PARAMS, PERIOD, trajectory_weights=weights)


def weights_of(probs) -> tuple[float, ...]:
    return ControllerConfig(
        contingencies=tuple(Contingency(0.1) for _ in probs), contingency_probability=probs
    ).trajectory_weights


@pytest.fixture
def solve(ref_settings):
    """Solve with the reference backend at eps 1e-10, the optimum certified by its KKT conditions."""

    def run(data: QPData, backend: str = REFERENCE_BACKEND) -> np.ndarray:
        be = make_backend(backend, settings=ref_settings)
        be.setup(data)
        res = be.solve()
        assert_optimal(data, res)
        return res.z

    return run


def _obstacle(stage_builder):
    """Snow on a straight; the contingency's road ends at the centreline, so it pays from there."""
    nom = stage_builder(HORIZON, PARAMS, mu=0.25)
    blocked = stage_builder(HORIZON, PARAMS, mu=0.25, left_edge=0.0)
    return nom, blocked


# ============================================================================ configuration
def test_default_is_the_unweighted_sum():
    cfg = ControllerConfig(contingencies=(Contingency(0.1),))
    assert cfg.contingency_probability is None and cfg.trajectory_weights is None
    assert make_qp(2).trajectory_weights is None


def test_trajectory_weights_are_one_minus_the_sum_then_the_probabilities():
    assert weights_of([0.2, 0.3]) == pytest.approx((0.5, 0.2, 0.3))
    assert isinstance(ControllerConfig(contingencies=(Contingency(0.1),), contingency_probability=[0.4])
                      .contingency_probability, tuple)


@pytest.mark.parametrize(
    "probs, n, match",
    [
        ([0.2], 2, r"one entry per contingency \(2\), got 1"),
        ([0.2, 0.3], 1, r"one entry per contingency \(1\), got 2"),
        ([0.0], 1, r"contingency_probability\[0\] must be in \(0, 1\)"),
        ([1.0], 1, r"contingency_probability\[0\] must be in \(0, 1\)"),
        ([0.3, -0.1], 2, r"contingency_probability\[1\] must be in \(0, 1\)"),
        ([float("nan")], 1, r"contingency_probability\[0\] must be finite"),
        ([True], 1, r"contingency_probability\[0\] must be a number"),
        ([0.6, 0.4], 2, r"must sum to < 1 .* got sum 1"),
        (0.3, 1, r"must be a sequence of numbers or None"),
        ([0.3], 0, r"one entry per contingency \(0\), got 1"),
    ],
)
def test_config_rejects_what_is_not_a_probability(probs, n, match):
    with pytest.raises(ValueError, match=match):
        ControllerConfig(contingencies=tuple(Contingency(0.1) for _ in range(n)), contingency_probability=probs)


@pytest.mark.parametrize(
    "weights, match",
    [((1.0,), r"2 finite numbers > 0"), ((0.5, 0.0), r"2 finite numbers > 0"), ((0.5, np.inf), r"finite")],
)
def test_qp_rejects_bad_trajectory_weights(weights, match):
    with pytest.raises(ValueError, match=match):
        make_qp(2, weights)


def test_dmpc_of_a_weighted_scenario_drops_the_probabilities():
    sc = loads(builtin_path("ice_turn").read_text().replace(
        'contingency_names = ["ice"]', 'contingency_names = ["ice"]\ncontingency_probability = [0.2]'))
    assert sc.controller_config("cmpc").contingency_probability == (0.2,)
    dm = sc.controller_config("dmpc")
    assert dm.contingencies == () and dm.contingency_probability is None


# ============================================================================ scenario file
def _with_probability(value: str) -> str:
    return builtin_path("ice_turn").read_text().replace(
        'contingency_names = ["ice"]', f'contingency_names = ["ice"]\ncontingency_probability = {value}')


def test_scenario_reads_and_writes_the_probabilities():
    sc = loads(_with_probability("[0.125]"))
    assert sc.controller.contingency_probability == (0.125,)
    again = loads(dumps(sc))
    assert again == sc
    assert "contingency_probability = [0.125]" in dumps(sc)
    # Absent stays absent: the writer adds no key to the paper's scenarios.
    assert "contingency_probability" not in dumps(load("ice_turn"))


@pytest.mark.parametrize(
    "value, match",
    [
        ("[0.2, 0.3]", r"controller\.contingency_probability: must have one entry per contingency_mu \(1\), got 2"),
        ("[1.5]", r"controller\.contingency_probability\[0\]: must be a probability in \(0, 1\), got 1\.5"),
        ("[0]", r"controller\.contingency_probability\[0\]: must be a probability in \(0, 1\), got 0"),
        ('["high"]', r"controller\.contingency_probability\[0\]"),
        ("0.2", r"controller\.contingency_probability"),
    ],
)
def test_scenario_rejects_bad_probabilities(value, match):
    with pytest.raises(ScenarioError, match=match):
        loads(_with_probability(value))


def test_scenario_rejects_probabilities_summing_to_one():
    text = _with_probability("[0.5, 0.5]").replace("contingency_mu = [0.10]", "contingency_mu = [0.10, 0.05]")
    text = text.replace('contingency_names = ["ice"]', 'contingency_names = ["ice", "glaze"]')
    with pytest.raises(ScenarioError, match=r"must sum to < 1 .*got sum 1"):
        loads(text)


# ============================================================================ the QP
def test_weights_scale_each_trajectory_cost(stage_builder):
    """The weighted objective is (1 - P) J_nom + P J_c at any point, J_nom and J_c the paper's."""
    nom, blocked = _obstacle(stage_builder)
    rng = np.random.default_rng(3)
    p = 0.3
    d_sum = make_qp(2).update(X0_CENTRE, 0.01, [nom, blocked])
    d_nom = make_qp(1).update(X0_CENTRE, 0.01, [nom])
    d_w = make_qp(2, weights_of([p])).update(X0_CENTRE, 0.01, [nom, blocked])
    n1 = d_nom.n
    for _ in range(3):
        z = rng.normal(size=d_sum.n)
        # The flat vector is [root, nominal branch, contingency branch]: its first n1 entries are
        # the nominal's, so the DMPC QP gives J_nom at them.
        j_nom = d_nom.objective(z[:n1])
        j_c = d_sum.objective(z) - j_nom
        assert d_w.objective(z) == pytest.approx((1 - p) * j_nom + p * j_c, rel=1e-12)


@pytest.mark.parametrize("x0, dp", [(X0_CENTRE, 0.0), (X0_CENTRE, -0.03), (X0_EASY, 0.01)])
@pytest.mark.parametrize("p", [0.05, 0.3, 0.8])
def test_two_identical_contingencies_at_half_are_one_at_p(stage_builder, solve, x0, dp, p):
    """K = 2 identical contingencies at P/2 each is K = 1 at P: u0 and objective.

    Given delta0 the copies decouple and each solves the same subproblem at cost V_c(delta0), so
    the K = 2 objective is (1 - P) J_nom + 2 (P/2) V_c = the K = 1 objective.
    """
    nom, blocked = _obstacle(stage_builder)
    q1, q2 = make_qp(2, weights_of([p])), make_qp(3, weights_of([p / 2, p / 2]))
    d1 = q1.update(x0, dp, [nom, blocked])
    d2 = q2.update(x0, dp, [nom, blocked, blocked])
    z1, z2 = solve(d1), solve(d2)
    assert z2[0] == pytest.approx(z1[0], abs=1e-8)
    assert d2.objective(z2) == pytest.approx(d1.objective(z1), rel=1e-7, abs=1e-9)
    t1, t2 = q1.unpack(z1, d1), q2.unpack(z2, d2)
    np.testing.assert_allclose(t2["x"][0], t1["x"][0], atol=1e-4)
    np.testing.assert_allclose(t2["x"][1], t2["x"][2], atol=1e-4)


def test_half_probability_is_the_paper_sum_halved(stage_builder, solve):
    """K = 1 at P = 1/2 weighs both trajectories by 1/2: the paper's minimizer, half its objective."""
    nom, blocked = _obstacle(stage_builder)
    for dp in (0.0, -0.02):
        d_sum = make_qp(2).update(X0_CENTRE, dp, [nom, blocked])
        d_half = make_qp(2, weights_of([0.5])).update(X0_CENTRE, dp, [nom, blocked])
        z_sum, z_half = solve(d_sum), solve(d_half)
        assert z_half[0] == pytest.approx(z_sum[0], abs=1e-8)
        assert d_half.objective(z_half) == pytest.approx(0.5 * d_sum.objective(z_sum), rel=1e-7)


def test_probability_to_zero_tends_to_dmpc(stage_builder, solve):
    """Where the contingency binds, P -> 0 brings delta0 back to DMPC's; P = 1/2 keeps CMPC's.

    Two cases: the snow turn with an ice contingency (CMPC's delta0 at the other end of the slew
    window; measured: DMPC's from P = 0.01 down), and the straight with a blocked left half,
    where the nominal is nearly indifferent to delta0 (its cost is ~1e-4 of the objective) and
    only P <= 1e-8 lets it win (measured gap 7e-4 rad at 1e-8, 1e-5 at 1e-10).
    """
    nom, blocked = _obstacle(stage_builder)
    ice = stage_builder(HORIZON, PARAMS, mu=0.10, kappa=1 / 16.5)
    snow_turn = stage_builder(HORIZON, PARAMS, mu=0.25, kappa=1 / 16.5)
    for x0, stages in ((X0_EASY, [snow_turn, ice]), (X0_CENTRE, [nom, blocked])):
        u_dmpc = solve(make_qp(1).update(x0, 0.0, stages[:1]))[0]
        u_cmpc = solve(make_qp(2).update(x0, 0.0, stages))[0]
        assert abs(u_cmpc - u_dmpc) > 5e-3  # the contingency matters here
        gaps = []
        for p in (0.5, 0.1, 1e-2, 1e-4, 1e-6, 1e-8, 1e-10):
            u = solve(make_qp(2, weights_of([p])).update(x0, 0.0, stages))[0]
            gaps.append(abs(u - u_dmpc))
        assert gaps[0] == pytest.approx(abs(u_cmpc - u_dmpc), abs=1e-8)
        assert all(b <= a + 1e-9 for a, b in zip(gaps, gaps[1:])), gaps
        assert gaps[-1] < 0.01 * gaps[0], gaps


@pytest.mark.parametrize("backend", [b for b in ("riccati", "piqp") if b in available_backends()])
def test_backends_agree_on_a_weighted_qp(stage_builder, solve, backend):
    """The tree solver (riccati) and a flat one (PIQP) solve the weighted QP the reference solves.

    Both at the controller's settings; 1e-5 rad is what the stored closed-loop QPs hold them to
    (tests/conftest.py, TOLERANCES).
    """
    nom, blocked = _obstacle(stage_builder)
    ice = stage_builder(HORIZON, PARAMS, mu=0.10, kappa=1 / 16.5)
    snow_turn = stage_builder(HORIZON, PARAMS, mu=0.25, kappa=1 / 16.5)
    q = make_qp(3, weights_of([0.15, 0.05]))
    for stages, x0 in (([nom, blocked, blocked], X0_CENTRE), ([snow_turn, ice, blocked], X0_EASY)):
        data = q.update(x0, 0.0, stages)
        z_ref = solve(data)
        be = make_backend(backend, settings=BackendSettings())
        be.setup(data)
        res = be.solve()
        assert res.status.ok, res.status
        assert res.z[0] == pytest.approx(z_ref[0], abs=1e-5)
        assert data.objective(res.z) == pytest.approx(data.objective(z_ref), rel=1e-6, abs=1e-8)


# ============================================================================ closed loop
def _short_iced_turn(probability: str):
    """The iced turn with a 4 m approach (the arc from the first second on), weighted."""
    text = builtin_path("ice_turn").read_text()
    text = text.replace("{straight = 50.0},                      # approach", "{straight = 4.0},  # approach", 1)
    text = text.replace("s_start = 48.0", "s_start = 2.0").replace("s_end = 75.91813939211579", "s_end = 29.9")
    text = text.replace('contingency_names = ["ice"]', f"contingency_probability = {probability}")
    return text + "\n[simulation]\nt_max = 2.5\n"


def test_closed_loop_two_halves_is_one_whole():
    """A short closed loop into the iced turn: K = 2 at P/2 each drives as K = 1 at P."""
    one = loads(_short_iced_turn("[0.2]"))
    two = loads(_short_iced_turn("[0.1, 0.1]").replace("contingency_mu = [0.10]", "contingency_mu = [0.10, 0.10]"))
    assert one.road.path.length < 80.0  # the approach is 4 m
    r1, r2 = simulate(one, "cmpc"), simulate(two, "cmpc")
    assert len(r1.delta_cmd) == len(r2.delta_cmd) >= 100
    assert np.max(np.abs(r1.delta_cmd)) > 0.05  # steering into the arc, not idling
    # Each step solves to the backend's tolerance; the two differ by rounding only.
    np.testing.assert_allclose(r2.delta_cmd, r1.delta_cmd, atol=1e-5)
    np.testing.assert_allclose(r2.state[-1], r1.state[-1], atol=1e-4)


# ============================================================================ the example sweep
def test_probability_sweep_runs_the_iced_and_the_snow_turn_over_p():
    spec = load_spec("probability")
    trials = expand(spec)
    assert spec.controllers == ("cmpc",)
    ps = sorted({t.params["controller.contingency_probability[0]"] for t in trials})
    mus = sorted({t.params["surface.patches[0].mu"] for t in trials})
    assert len(trials) == len(ps) * 2 and mus == [0.10, 0.25] and len(ps) >= 6
    assert 0.5 in ps  # the paper's sum, halved
    for t in trials:
        sc = from_dict(t.doc)
        assert sc.controller.contingency_probability == (t.params["controller.contingency_probability[0]"],)
        assert sc.road.surface.patches[0].mu == t.params["surface.patches[0].mu"]
    # The snow point's surface is the snow turn's: mu 0.25 everywhere.
    snow = from_dict(next(t for t in trials if t.params["surface.patches[0].mu"] == 0.25).doc)
    s = np.linspace(0.0, snow.road.path.length, 200)
    assert np.all(snow.road.surface.mu_at(s, np.zeros_like(s)) == load("snow_turn").road.surface.mu)


def _rows():
    """Made-up rows of a probability x friction grid: larger P, wider on snow, less off on ice."""
    rows = []
    for p in (0.01, 0.1, 0.5):
        rows.append({"controller": "cmpc", "status": "ok", "completed": True, "p_key": p, "mu_key": 0.25,
                     "max_abs_e_m": 0.2 + p, "rms_e_m": 0.1 + p, "max_edge_excess_m": 0.0})
        rows.append({"controller": "cmpc", "status": "ok", "completed": True, "p_key": p, "mu_key": 0.10,
                     "max_abs_e_m": 3.0, "rms_e_m": 2.0, "max_edge_excess_m": 1.0 - p})
    rows.append({"controller": "cmpc", "status": "error", "p_key": 0.9, "mu_key": 0.10})
    return rows


def test_tradeoff_keys_find_the_probability_and_the_friction():
    assert tradeoff_keys(["controller.contingency_probability[0]", "surface.patches[0].mu"]) == (
        "controller.contingency_probability[0]", "surface.patches[0].mu")
    assert tradeoff_keys(["speed.ux", "surface.patches[0].mu"]) is None
    assert tradeoff_keys(["controller.contingency_probability[0]"]) is None


def test_tradeoff_table_reads_deviation_on_the_high_and_excess_on_the_low_friction(tmp_path):
    table = tradeoff_table(_rows(), "p_key", "mu_key")
    assert [t["p"] for t in table] == [0.01, 0.1, 0.5, 0.9]
    assert [t["max_abs_e_high_mu_m"] for t in table[:3]] == pytest.approx([0.21, 0.3, 0.7])
    assert [t["rms_e_high_mu_m"] for t in table[:3]] == pytest.approx([0.11, 0.2, 0.6])
    assert [t["max_edge_excess_low_mu_m"] for t in table[:3]] == pytest.approx([0.99, 0.9, 0.5])
    assert table[3] == {"p": 0.9, "rms_e_high_mu_m": None, "max_abs_e_high_mu_m": None, "max_edge_excess_low_mu_m": None,
                        "completed": False}
    save(tradeoff_figure(_rows(), "p_key", "mu_key", "test", 0.3), tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="at least two values of mu_key"):
        tradeoff_table([r for r in _rows() if r["mu_key"] == 0.25], "p_key", "mu_key")
