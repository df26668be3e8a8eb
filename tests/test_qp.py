"""Tests of the contingency QP (cmpc.mpc.qp, paper eqs. 5a-5f) and its fixed pattern (cmpc.solvers.sparse).

Layers: the fixed-pattern fill against scipy; the QP's numbers against the formulas they encode
(dynamics rows against the DiscreteModel recursion, every constraint row against the envelopes
of (5c)-(5e) and the steering envelope, the cost against (5a)); then structural facts of the optimum that must hold whatever the solver: one
shared first input, DMPC = CMPC when the contingency costs nothing, K identical contingencies =
one contingency with K times its cost, slacks only where the dynamics force them.
"""

from __future__ import annotations

import numpy as np
import pytest
from qp_checks import assert_optimal
import scipy.sparse as sp

from cmpc.mpc.ltv import DiscreteModel, LinearModel
from cmpc.config.controller import Horizon
from types import SimpleNamespace

from cmpc.mpc.plan import Plan
from cmpc.mpc.qp import STAGE_VARIABLES, ContingencyQP, QPData, Role, StageData
from cmpc.config.controller import Weights
from cmpc.solvers import REFERENCE_BACKEND, make_backend
from cmpc.solvers.sparse import FixedPattern
from cmpc.physics.vehicle import GRAVITY, VehicleParams

HORIZON = Horizon.two_rate()  # the paper's 10 x 20 ms ZOH + 40 x 300 ms FOH
SMALL = Horizon.two_rate(n_short=3, n_long=4)
PARAMS = VehicleParams()
PERIOD = 0.02  # [s]
PAPER = Weights(slack_priority=0.0, r_slew_contingency=0.0, r_slew_contingency_tail=0.0, q_contingency_path=0.0)  # the paper's QP: absolute slack prices, no contingency slew cost


def make_qp(n_traj: int, horizon: Horizon = HORIZON, weights: Weights = PAPER) -> ContingencyQP:
    roles = (Role.NOMINAL,) + (Role.CONTINGENCY,) * (n_traj - 1)
    return ContingencyQP(horizon, roles, weights, PARAMS, PERIOD)


@pytest.fixture
def solve(ref_settings):
    """Solve a QPData with the reference backend at eps 1e-10; returns z, certified optimal.

    The structural tests compare optima of different QPs; each solution is checked to satisfy
    the KKT conditions (qp_checks.assert_optimal), so none of them is merely where the solver
    stopped.
    """

    def run(data: QPData) -> np.ndarray:
        be = make_backend(REFERENCE_BACKEND, settings=ref_settings)
        be.setup(data)
        res = be.solve()
        assert_optimal(data, res)
        return res.z

    return run


# ============================================================================ FixedPattern
def test_fixed_pattern_fill_matches_scipy():
    rng = np.random.default_rng(0)
    shape = (7, 9)
    flat = rng.choice(shape[0] * shape[1], size=25, replace=False)
    rows, cols = np.divmod(flat, shape[1])
    fp = FixedPattern(rows, cols, shape)
    for trial in range(3):
        vals = rng.normal(size=25)
        vals[:3] = 0.0  # explicit zeros stay in the pattern (solvers update by data array)
        M = fp.fill(vals)
        ref = sp.coo_matrix((vals, (rows, cols)), shape=shape).tocsc()
        assert isinstance(M, sp.csc_matrix) and M.shape == shape
        np.testing.assert_array_equal(M.toarray(), ref.toarray())
        assert M.nnz == 25 and M.has_sorted_indices
        if trial == 0:
            first, indices, indptr = M, M.indices.copy(), M.indptr.copy()
        # Filled in place: the same matrix, the same pattern, new numbers.
        assert M is first
        np.testing.assert_array_equal(M.indices, indices)
        np.testing.assert_array_equal(M.indptr, indptr)


def test_fixed_pattern_empty():
    fp = FixedPattern(np.array([], dtype=int), np.array([], dtype=int), (3, 2))
    assert fp.fill(np.zeros(0)).nnz == 0


@pytest.mark.parametrize(
    "rows, cols, shape, match",
    [
        ([0, 1, 0], [2, 3, 2], (4, 4), "duplicate"),
        ([0, 4], [0, 1], (4, 4), "out of bounds"),
        ([0, 1], [0, 4], (4, 4), "out of bounds"),
        ([0, -1], [0, 1], (4, 4), "out of bounds"),
        ([0, 1], [0], (4, 4), "1-D of one length"),
    ],
)
def test_fixed_pattern_rejects_bad_patterns(rows, cols, shape, match):
    with pytest.raises(ValueError, match=match):
        FixedPattern(np.array(rows), np.array(cols), shape)


def test_fixed_pattern_rejects_wrong_value_count():
    fp = FixedPattern(np.array([0, 1, 2]), np.array([0, 1, 2]), (3, 3))
    with pytest.raises(ValueError, match="expected 3 values"):
        fp.fill(np.ones(4))


# ============================================================================ the QP's numbers
def split(sol: dict) -> list:
    """The arrays of ContingencyQP.unpack, one namespace per trajectory."""
    return [SimpleNamespace(**{k: v[j] for k, v in sol.items()}) for j in range(sol["x"].shape[0])]


def col(data: QPData, j: int, k: int, name: str) -> int:
    """Flat column of stage variable ``name`` of trajectory j at node k (-1: not a variable)."""
    return int(data.tree.structure.columns[j, k, STAGE_VARIABLES.index(name)])


def _columns(horizon: Horizon, n_traj: int):
    """Column indices of the flat layout as cmpc.solvers.forms' docstring states it.

    ``z = [delta^0, branch_0, ..., branch_K]``, ``branch_j = [w_j1, ..., w_jN]`` with
    ``w_jk = [y (4), delta^(k-1), delta^k, sigma_stab, sigma_env, sigma_steer]`` and no
    ``delta^N`` at node N. Written out here independently of the QP's own index maps.
    """
    N = horizon.n
    per = 9 * N - 1

    def at(j, k, i):
        return 1 + j * per + 9 * (k - 1) + i - (1 if (k == N and i > 5) else 0)

    return {
        "n": 1 + n_traj * per,
        "y": lambda j, k, i: at(j, k, i),
        "dprev": lambda j, k: at(j, k, 4),
        "d": lambda j, k: 0 if k == 0 else at(j, k, 5),
        "ss": lambda j, k: at(j, k, 6),
        "se": lambda j, k: at(j, k, 7),
        "sf": lambda j, k: at(j, k, 8),
    }


def _random_stage(rng, horizon: Horizon) -> StageData:
    """Random but well-formed numbers of one trajectory (Phi contractive so x stays O(1))."""
    N = horizon.n
    foh = horizon.foh_mask[:, None]
    disc = DiscreteModel(
        Phi=0.6 * np.eye(4) + 0.1 * rng.normal(size=(N, 4, 4)),
        Bu=rng.normal(size=(N, 4)),
        Bn=np.where(foh, rng.normal(size=(N, 4)), 0.0),
        cd=rng.normal(size=(N, 4)),
    )
    lin = LinearModel(
        A=rng.normal(size=(N, 4, 4)), B=rng.normal(size=(N, 4)), c=rng.normal(size=(N, 4)),
        alpha_f0=0.01 * rng.normal(size=N),
        ja_f=rng.uniform(0.1, 0.5, size=(N, 2)) * rng.choice([-1.0, 1.0], size=(N, 2)),
        alpha_f_band=rng.uniform(0.02, 0.1, size=N),
        alpha_r_peak=rng.uniform(0.02, 0.1, size=N),
    )
    e_lo = rng.uniform(-3.0, -1.0, size=N)
    return StageData(
        disc=disc, lin=lin, ux=rng.uniform(3.0, 8.0, size=N), mu=rng.uniform(0.1, 1.0, size=N),
        e_lo=e_lo, e_hi=e_lo + rng.uniform(1.0, 4.0, size=N),
    )


def _trajectory(rng, st: StageData, horizon: Horizon, x0, d0) -> Plan:
    """States generated by the recursion of cmpc.mpc.ltv.DiscreteModel from random inputs."""
    N = horizon.n
    d = st.disc
    delta = 0.1 * rng.normal(size=N)
    delta[0] = d0
    x = np.zeros((N + 1, 4))
    x[0] = x0
    for k in range(N):
        nxt = delta[k + 1] if k + 1 < N else 0.0  # Bn = 0 on ZOH stages and the last stage
        x[k + 1] = d.Phi[k] @ x[k] + d.Bu[k] * delta[k] + d.Bn[k] * nxt + d.cd[k]
    return Plan(
        t0=0.0, t=horizon.node_times, x=x, delta=delta, s=np.zeros(N + 1), slack_stab=rng.uniform(0, 1, N),
        slack_env=rng.uniform(0, 1, N), slack_steer=rng.uniform(0, 1, N), mu=0.3,
    )


@pytest.mark.parametrize("horizon", [HORIZON, SMALL], ids=["paper", "small"])
def test_equality_rows_reproduce_the_discrete_model(horizon):
    rng = np.random.default_rng(5)
    n_traj = 3
    qp = make_qp(n_traj, horizon)
    x0 = rng.normal(size=4)
    d0 = 0.03
    stages = [_random_stage(rng, horizon) for _ in range(n_traj)]
    trajs = [_trajectory(rng, st, horizon, x0, d0) for st in stages]
    data = qp.update(x0, 0.02, stages)
    z = qp.warm_vector(trajs, data)
    assert z.size == data.n == _columns(horizon, n_traj)["n"]
    # Exact up to rounding: the rows are the recursion, term by term.
    scale = 1.0 + np.max(np.abs(data.b))
    assert np.max(np.abs(data.A @ z - data.b)) <= 1e-13 * scale
    # unpack inverts warm_vector (x^k = y_k + Bn_(k-1) delta^k: up to rounding).
    for got, want in zip(split(qp.unpack(z, data)), trajs):
        for f in ("delta", "slack_stab", "slack_env", "slack_steer"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
        np.testing.assert_allclose(got.x, want.x, rtol=1e-15, atol=1e-15)
    # Each state enters exactly its two stages: moving dpsi of trajectory 1 at node 3 breaks
    # its own row of stage 2 (y_3 = ...) and the 4 model rows of stage 3 (through Phi_3, dense
    # here), not the row that carries the previous steer. Rows: 5 per stage, branch-major.
    c = _columns(horizon, n_traj)["y"](1, 3, 2)
    assert c == col(data, 1, 3, "dpsi")
    z2 = z.copy()
    z2[c] += 1.0
    bad = np.nonzero(np.abs(data.A @ z2 - data.b) > 1e-9)[0]
    N = horizon.n
    assert set(bad) == {5 * N + 5 * 2 + 2} | set(range(5 * N + 5 * 3, 5 * N + 5 * 3 + 4))


def test_one_shared_first_input():
    """(5f) by construction: column 0 is the only variable in more than one trajectory's rows."""
    rng = np.random.default_rng(2)
    n_traj = 3
    qp = make_qp(n_traj, SMALL)
    stages = [_random_stage(rng, SMALL) for _ in range(n_traj)]
    data = qp.update(np.zeros(4), 0.0, stages)
    N = SMALL.n
    # Column 0 enters every trajectory's dynamics (its first stage, and the row that carries it
    # as node 1's previous steer); no row of G (its slew and steer bounds are its variable bounds).
    for M, rows_per, shared in ((data.A, 5 * N, n_traj), (data.G, data.G.shape[0] // n_traj, 0)):
        M = M.tocsc()
        for c in range(data.n):
            blocks = set(M.indices[M.indptr[c] : M.indptr[c + 1]] // rows_per)
            assert len(blocks) == (shared if c == 0 else 1) or (c != 0 and len(blocks) == 0), c
    # Stage 0 of every trajectory carries its own Bu on the shared column (and the previous
    # steer row of y_1's stage state takes delta^0).
    A = data.A.toarray()
    for j, st in enumerate(stages):
        np.testing.assert_array_equal(A[5 * N * j : 5 * N * j + 4, 0], -st.disc.Bu[0])
        assert A[5 * N * j + 4, 0] == -1.0
        np.testing.assert_allclose(data.b[5 * N * j : 5 * N * j + 4], st.disc.cd[0], atol=0)


def _signature_rows(G, h_l, h_u):
    """Rows keyed by (columns, coefficient signs); values (coefficients, h_l, h_u)."""
    G = sp.csr_matrix(G)
    out = {}
    for i in range(G.shape[0]):
        cols = G.indices[G.indptr[i] : G.indptr[i + 1]]
        vals = G.data[G.indptr[i] : G.indptr[i + 1]]
        order = np.argsort(cols)
        cols, vals = cols[order], vals[order]
        key = (tuple(int(c) for c in cols), tuple(np.sign(vals).astype(int)))
        assert key not in out, f"two rows with signature {key}"
        out[key] = (vals, h_l[i], h_u[i])
    return out


def test_constraint_rows_are_the_envelopes_of_5c_5e():
    """Every row kind, evaluated at a random point, against the constraint it encodes
    ((5c)-(5e) and the steering envelope), written here in the model state x^k."""
    rng = np.random.default_rng(9)
    horizon = SMALL
    n_traj = 2
    qp = make_qp(n_traj, horizon)
    x0 = rng.normal(size=4)
    stages = [_random_stage(rng, horizon) for _ in range(n_traj)]
    trajs = [_trajectory(rng, st, horizon, x0, 0.01) for st in stages]
    data = qp.update(x0, 0.0, stages)
    tree = data.tree
    w = tree.to_tree(qp.warm_vector(trajs, data))
    rows = np.einsum("mkij,mkj->mki", tree.C, w)  # (M, N+1, NC)
    N, b, v = horizon.n, PARAMS.b, PARAMS.delta_rate_max
    end_input = [k + 1 if horizon.foh_mask[k] else k for k in range(N)]
    R = {name: qp.rows_of(name) for name in ("yaw_rate", "rear_slip", "front_slip", "lateral_error",
                                              "steer_rate", "steer_limit")}
    checked = 0
    for j, (st, t) in enumerate(zip(stages, trajs)):
        lin = st.lin
        for k in range(1, N + 1):
            i = k - 1  # stage k-1 ends at node k; its numbers sit at index k-1
            uy, r, e = t.x[k, 0], t.x[k, 1], t.x[k, 3]
            ss, se, sf = t.slack_stab[i], t.slack_env[i], t.slack_steer[i]
            ux = st.ux[i]

            def soft(name, expr, lo, hi, slack):
                up, down = R[name]
                assert rows[j, k, up] == pytest.approx(expr - slack, rel=1e-12, abs=1e-12), (name, k)
                assert rows[j, k, down] == pytest.approx(-expr - slack, rel=1e-12, abs=1e-12), (name, k)
                assert tree.hi[j, k, up] == pytest.approx(hi, rel=1e-14) and tree.lo[j, k, up] == -np.inf
                assert tree.hi[j, k, down] == pytest.approx(-lo, rel=1e-14) and tree.lo[j, k, down] == -np.inf

            r_max = st.mu[i] * GRAVITY / ux  # (5d) |r| <= mu g / ux + s
            soft("yaw_rate", r, -r_max, r_max, ss)
            # (5d) |uy/ux - b r/ux| <= alpha_r_peak + s
            soft("rear_slip", (uy - b * r) / ux, -lin.alpha_r_peak[i], lin.alpha_r_peak[i], ss)
            # steering envelope |alpha_f0 + ja . [uy, r] - delta_end| <= band + s
            d_end = t.delta[end_input[i]] if end_input[i] < N else 0.0
            ja, band, a0 = lin.ja_f[i], lin.alpha_f_band[i], lin.alpha_f0[i]
            soft("front_slip", ja[0] * uy + ja[1] * r - d_end, -band - a0, band - a0, sf)
            # (5e) e_lo - s <= e <= e_hi + s
            soft("lateral_error", e, st.e_lo[i], st.e_hi[i], se)
            if k < N:  # (5c) |delta^k - delta^(k-1)| <= v dt, |delta^k| <= delta_max
                (slew,), (box,) = R["steer_rate"], R["steer_limit"]
                assert rows[j, k, slew] == pytest.approx(t.delta[k] - t.delta[k - 1], abs=1e-15)
                assert (tree.lo[j, k, slew], tree.hi[j, k, slew]) == pytest.approx((-v * horizon.dt[i], v * horizon.dt[i]))
                assert rows[j, k, box] == t.delta[k]
                assert (tree.lo[j, k, box], tree.hi[j, k, box]) == (-PARAMS.delta_max, PARAMS.delta_max)
            checked += 1
    assert checked == n_traj * N
    # The flat form holds the same constraints: equal violation at the same point.
    z = tree.to_flat(w)
    flat = max(np.max(data.G @ z - data.h_u), np.max(data.h_l - data.G @ z), np.max(data.x_l - z), np.max(z - data.x_u))
    with np.errstate(invalid="ignore"):
        tv = max(np.max(rows - tree.hi), np.max(tree.lo - rows))
    assert flat == pytest.approx(tv, abs=1e-12)


@pytest.mark.parametrize("n_long", [4, 5], ids=["N-odd", "N-even"])
def test_regression_slew_rows_hold_for_odd_horizons(n_long):
    """Regression: the slew rows' values were interleaved against their group-major COO order,
    so for odd N they read |delta^k + delta^(k-1)| <= v dt (N = 50 was right only by the
    symmetry of the bounds). A constant steer must satisfy every slew row, with zero change."""
    horizon = Horizon.two_rate(n_short=3, n_long=n_long)
    rng = np.random.default_rng(8)
    qp = make_qp(2, horizon)
    stages = [_random_stage(rng, horizon) for _ in range(2)]
    data = qp.update(np.zeros(4), 0.2, stages)
    C = _columns(horizon, 2)
    z = np.zeros(data.n)
    for j in range(2):
        for k in range(horizon.n):
            z[C["d"](j, k)] = 0.2
            if k:
                z[C["dprev"](j, k)] = 0.2
        z[C["dprev"](j, horizon.n)] = 0.2
    slew = np.isfinite(data.h_l)  # the only two-sided rows
    assert slew.sum() == 2 * (horizon.n - 1)
    np.testing.assert_array_equal((data.G @ z)[slew], 0.0)


def test_bounds_of_inputs_and_slacks():
    rng = np.random.default_rng(3)
    qp = make_qp(2, SMALL)
    stages = [_random_stage(rng, SMALL) for _ in range(2)]
    C = _columns(SMALL, 2)
    N, dmax, step = SMALL.n, PARAMS.delta_max, PARAMS.delta_rate_max * PERIOD
    data = qp.update(np.zeros(4), 0.1, stages)
    assert (data.x_l[0], data.x_u[0]) == pytest.approx((0.1 - step, 0.1 + step))
    for j in range(2):
        for k in range(1, N):
            assert (data.x_l[C["d"](j, k)], data.x_u[C["d"](j, k)]) == (-dmax, dmax)
        for k in range(1, N + 1):
            for s in ("ss", "se", "sf"):
                assert (data.x_l[C[s](j, k)], data.x_u[C[s](j, k)]) == (0.0, np.inf)
            for i in range(4):
                assert (data.x_l[C["y"](j, k, i)], data.x_u[C["y"](j, k, i)]) == (-np.inf, np.inf)
    # Near the steer limit the slew window is cut at delta_max ...
    data = qp.update(np.zeros(4), dmax - 0.001, stages)
    assert (data.x_l[0], data.x_u[0]) == pytest.approx((dmax - 0.001 - step, dmax))
    # ... and beyond it (a previous command out of range) delta0 is pinned at the limit, in an
    # interval of 1e-9 rad (the tree form's root bound, which the flat form is derived from:
    # an interior-point method needs some room).
    data = qp.update(np.zeros(4), -dmax - 0.1, stages)
    assert data.x_l[0] == pytest.approx(-dmax, abs=1e-9) and data.x_u[0] == pytest.approx(-dmax, abs=1e-9)
    assert 0 < data.x_u[0] - data.x_l[0] <= 1.1e-9


@pytest.mark.parametrize("proximal", [False, True], ids=["paper", "proximal"])
@pytest.mark.parametrize(
    "weights",
    [PAPER, Weights(slack_priority=0.0, q_uy=0.3, q_r=0.7, q_e=2.0, r_slew=0.05, r_slew_contingency=0.02, prox_stages=4,
                        r_prox_shared=3e3, w_stab_quad=7.0, w_env_quad=11.0, w_steer_quad=13.0,
                        r_slew_contingency_tail=0.3, q_contingency_path=0.05)],
    ids=["default", "options"],
)
def test_objective_is_the_cost_of_5a(weights, proximal):
    """``1/2 z'Pz + q'z`` plus its constant is (5a) written out.

    With a proximal reference, plus ``r_prox_contingency sum_(k=1..prox_stages) (delta^k -
    ref^k)^2 + r_prox_shared (delta^0 - ref^0)^2`` for each contingency; without one, the
    paper's cost alone (with the slack prices' quadratic parts where they are set).
    """
    rng = np.random.default_rng(4)
    n_traj = 3
    qp = make_qp(n_traj, HORIZON, weights)
    x0 = rng.normal(size=4)
    stages = [_random_stage(rng, HORIZON) for _ in range(n_traj)]
    trajs = [_trajectory(rng, st, HORIZON, x0, 0.04) for st in stages]
    dp = -0.03
    prox_ref = rng.normal(scale=0.05, size=(n_traj, HORIZON.n)) if proximal else None
    data = qp.update(x0, dp, stages, prox_ref)
    z = qp.warm_vector(trajs, data)
    qd = weights.q_diag
    J = 0.0
    const = 0.0
    for j, t in enumerate(trajs):
        nominal = j == 0
        nodes = t.x[1:] if nominal else t.x[-1:]  # contingency: terminal cost ...
        J += float(np.sum(nodes**2 * qd))
        if not nominal:  # ... and the path's at the fraction q_contingency_path before it
            J += weights.q_contingency_path * float(np.sum(t.x[1:-1] ** 2 * qd))
        r = weights.r_slew if nominal else weights.r_slew_contingency
        slew = np.diff(np.concatenate(([dp], t.delta)))
        J += r * float(np.sum(slew**2))
        const += r * dp**2
        if not nominal:  # the moves into the inputs past the proximal window
            J += weights.r_slew_contingency_tail * float(np.sum(slew[weights.prox_stages + 1:] ** 2))
        J += weights.w_stab * t.slack_stab.sum() + weights.w_env * t.slack_env.sum()
        J += weights.w_steer * t.slack_steer.sum()
        J += weights.w_stab_quad * float(np.sum(t.slack_stab**2)) + weights.w_env_quad * float(np.sum(t.slack_env**2))
        J += weights.w_steer_quad * float(np.sum(t.slack_steer**2))
        if proximal and not nominal:
            d0 = trajs[0].delta[0]  # the shared input (warm_vector takes the nominal's)
            J += weights.r_prox_shared * (d0 - prox_ref[j, 0]) ** 2
            const += weights.r_prox_shared * prox_ref[j, 0] ** 2
            kp = slice(1, weights.prox_stages + 1)
            J += weights.r_prox_contingency * float(np.sum((t.delta[kp] - prox_ref[j, kp]) ** 2))
            const += weights.r_prox_contingency * float(np.sum(prox_ref[j, kp] ** 2))
    assert data.objective(z) + const == pytest.approx(J, rel=1e-12)
    # full_P is the symmetric Hessian of the same quadratic.
    Pf = data.full_P()
    assert abs(Pf - Pf.T).max() == 0
    assert 0.5 * z @ (Pf @ z) + data.q @ z == pytest.approx(data.objective(z), rel=1e-12)


def test_environment_bounds_are_the_stage_edges(stage_builder):
    """h_u of the e rows: e_hi = left edge - w/2 and -e_lo = -(right edge + w/2)."""
    qp = make_qp(2)
    nom = stage_builder(HORIZON, PARAMS, mu=0.25, left_edge=2.5, right_edge=-3.5)
    cont = stage_builder(HORIZON, PARAMS, mu=0.10, left_edge=1.0, right_edge=-2.0)
    data = qp.update(np.zeros(4), 0.0, [nom, cont])
    C = _columns(HORIZON, 2)
    G = data.G.tocsc()
    half = 0.5 * PARAMS.width
    for j, (left, right) in enumerate([(2.5, -3.5), (1.0, -2.0)]):
        for k in range(1, HORIZON.n + 1):
            c = C["y"](j, k, 3)
            rows = G.indices[G.indptr[c] : G.indptr[c + 1]]
            coef = G.data[G.indptr[c] : G.indptr[c + 1]]
            assert sorted(coef) == [-1.0, 1.0]  # e appears in exactly the two environment rows
            assert data.h_u[rows[coef > 0]][0] == pytest.approx(left - half)
            assert data.h_u[rows[coef < 0]][0] == pytest.approx(-(right + half))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"roles": (Role.CONTINGENCY, Role.NOMINAL)}, "roles must start with Role.NOMINAL"),
        ({"roles": ()}, "roles must start with Role.NOMINAL"),
        ({"horizon": Horizon.two_rate(n_short=1, n_long=0)}, "at least 2 stages"),
        ({"control_period": 0.0}, "control_period must be > 0"),
        ({"control_period": float("nan")}, "control_period must be > 0"),
    ],
)
def test_contingency_qp_rejects_bad_setup(kwargs, match):
    args = dict(horizon=HORIZON, roles=(Role.NOMINAL,), weights=PAPER, params=PARAMS, control_period=PERIOD)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ContingencyQP(**args)


def test_update_rejects_wrong_number_of_trajectories(stage_builder):
    qp = make_qp(2)
    st = stage_builder(HORIZON, PARAMS, mu=0.25)
    with pytest.raises(ValueError, match="expected 2 trajectories of stage data, got 1"):
        qp.update(np.zeros(4), 0.0, [st])



def test_update_defers_the_flat_arrays_to_their_first_use(stage_builder, monkeypatch):
    """``update`` builds the tree form; the flat arrays are derived from it once, on first
    access, and are the QP of the given numbers even after the assembler has moved on."""
    import dataclasses

    import cmpc.solvers.forms as forms

    qp = make_qp(2)
    st = [stage_builder(HORIZON, PARAMS, mu=mu) for mu in (0.25, 0.1)]
    calls = []
    flatten = forms.flatten
    monkeypatch.setattr(forms, "flatten", lambda t: calls.append(1) or flatten(t))
    x0 = np.array([0.1, 0.0, 0.02, 0.3])
    data = qp.update(x0, 0.01, st)
    assert calls == [] and data.tree is not None and calls == []  # the tree form needs no flat QP
    q = data.q.copy()
    assert calls == [1]
    b, A = data.b.copy(), data.A.toarray()
    assert calls == [1]  # built once
    assert data.n == q.size and np.isfinite(data.objective(np.zeros(data.n)))
    # the same numbers as a QP built eagerly from the same data
    eager = flatten(qp.tree(x0, 0.01, st))
    np.testing.assert_array_equal(b, eager.b)
    np.testing.assert_array_equal(A, eager.A.toarray())
    kept = dataclasses.replace(data, q=2 * q)  # an ordinary QPData from here on
    np.testing.assert_array_equal(kept.q, 2 * q)
    np.testing.assert_array_equal(kept.b, b)
    with pytest.raises(AttributeError, match="no attribute 'missing'"):
        data.missing


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"r_slew": 0.0}, "r_slew must be > 0"),
        ({"w_env": -1.0}, "Weights.w_env must be a finite number >= 0"),
        ({"q_e": float("inf")}, "Weights.q_e must be a finite number >= 0"),
        ({"w_stab": True}, "Weights.w_stab must be a finite number >= 0"),
    ],
)
def test_weights_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Weights(**kwargs)


# ============================================================================ structure of the optimum
X0_EASY = np.array([0.05, 0.02, 0.03, 0.5])  # [uy, r, dpsi, e]: 0.5 m left, feasible without slack
DP_EASY = 0.01  # [rad] previous command


def _contingency_cost(qp: ContingencyQP, traj) -> float:
    """Terminal cost plus slack cost of one contingency trajectory (5a)."""
    w = qp.weights
    return float(
        np.sum(w.q_diag * traj.x[-1] ** 2)
        + w.w_stab * traj.slack_stab.sum() + w.w_env * traj.slack_env.sum()
        + w.w_steer * traj.slack_steer.sum()
    )


def test_stored_cmpc_instances_share_their_first_input(qp_instances):
    """On the controller's own QPs: one delta0, identical in every unpacked trajectory."""
    qp = make_qp(2)
    seen = 0
    for inst in qp_instances:
        if inst.n_traj != 2:
            continue
        # The stored QPs are flat (any layout: those stored before the flat form was derived
        # from the tree have one column per model state, input and slack), equality rows one
        # block per trajectory: the shared column 0 enters both trajectories' dynamics.
        rows = inst.qp.A[:, 0].nonzero()[0]
        assert set(rows // (inst.qp.A.shape[0] // 2)) == {0, 1}
        assert inst.qp.x_l[0] <= inst.z_ref[0] <= inst.qp.x_u[0]
        # The two trajectories are different (the contingency swings wide or cuts in) yet the
        # first input is one number: that is (5f).
        seen += 1
    assert seen >= 10


def test_dmpc_equals_cmpc_when_the_contingency_costs_nothing(stage_builder, solve):
    """Contingency = nominal friction, edges and model, on a straight with room to spare.

    The contingency has only a terminal cost and slacks; here it can reach e = dpsi = 0 by the
    end of 12.2 s without slack for any first input near the nominal's, so its optimal cost is
    zero independent of delta0, the coupling (5f) has zero multiplier and the nominal
    trajectory and the objective equal DMPC's. Agreement is to the solver's accuracy (eps
    1e-10; measured ~1e-9).
    """
    nom = stage_builder(HORIZON, PARAMS, mu=0.25)
    dq, cq = make_qp(1), make_qp(2)
    dd = dq.update(X0_EASY, DP_EASY, [nom])
    cd = cq.update(X0_EASY, DP_EASY, [nom, nom])
    zd, zc = solve(dd), solve(cd)
    td = split(dq.unpack(zd, dd))[0]
    tn, tc = split(cq.unpack(zc, cd))
    assert abs(zd[0]) > 1e-3  # a real steering problem, not the trivial zero
    assert zc[0] == pytest.approx(zd[0], abs=1e-7)
    np.testing.assert_allclose(tn.x, td.x, atol=1e-6)
    np.testing.assert_allclose(tn.delta, td.delta, atol=1e-6)
    assert cd.objective(zc) == pytest.approx(dd.objective(zd), abs=1e-8)
    assert _contingency_cost(cq, tc) == pytest.approx(0.0, abs=1e-7)


def _obstacle_stages(stage_builder):
    """Snow on a straight; the contingency's road ends at the centreline (an obstacle that may
    enter the left half: ``Contingency.edges``), so from the centre it must pay slack."""
    nom = stage_builder(HORIZON, PARAMS, mu=0.25)
    blocked = stage_builder(HORIZON, PARAMS, mu=0.25, left_edge=0.0)
    return nom, blocked


X0_CENTRE = np.zeros(4)


def test_binding_contingency_moves_the_first_input(stage_builder, solve):
    """The converse of the test above: a contingency that pays pulls delta0 off DMPC's."""
    nom, blocked = _obstacle_stages(stage_builder)
    dq, cq = make_qp(1), make_qp(2)
    zd = solve(dq.update(X0_CENTRE, 0.0, [nom]))
    dc = cq.update(X0_CENTRE, 0.0, [nom, blocked])
    zc = solve(dc)
    assert zd[0] == pytest.approx(0.0, abs=1e-9)  # DMPC: already on the line
    # CMPC steers right, away from the obstacle, as fast as the slew limit allows.
    assert zc[0] == pytest.approx(-PARAMS.delta_rate_max * PERIOD, abs=1e-9)
    assert _contingency_cost(cq, split(cq.unpack(zc, dc))[1]) > 1.0


def _scale_trajectory_cost(data: QPData, qp: ContingencyQP, j: int, factor: float) -> QPData:
    """The same QP with trajectory j's cost (its P and q entries) times ``factor``."""
    cols = np.zeros(data.n, dtype=bool)
    branch = data.tree.structure.columns[j, 1:]
    cols[branch[branch >= 0]] = True
    P = data.P.tocoo()
    inside = cols[P.row] & cols[P.col]
    assert np.all(inside == (cols[P.row] | cols[P.col]))  # no cross terms (r_slew_c = 0)
    vals = np.where(inside, factor * P.data, P.data)
    q = np.where(cols, factor * data.q, data.q)
    return QPData(
        P=sp.csc_matrix((vals, (P.row, P.col)), shape=P.shape), q=q, A=data.A.copy(), b=data.b.copy(),
        G=data.G.copy(), h_l=data.h_l.copy(), h_u=data.h_u.copy(), x_l=data.x_l.copy(), x_u=data.x_u.copy(),
    )


def test_two_identical_contingencies_are_one_with_double_cost(stage_builder, solve):
    """K = 2 identical contingencies = K = 1 with the contingency's cost (terminal Q and slack
    W) doubled.

    Given delta0 the contingencies decouple, so each copy solves the same subproblem and costs
    V_c(delta0); the K = 2 problem is min J_nom + 2 V_c(delta0). The objective relation is
    therefore J(K=2) = J(K=1 with the contingency cost x 2), and J(K=2) > J(K=1) wherever the
    contingency pays (here about 5000 for 0.9 m of environment slack over the nodes it needs to
    get right of the obstacle).
    """
    nom, blocked = _obstacle_stages(stage_builder)
    q1, q2 = make_qp(2), make_qp(3)
    # Two previous commands; with slack priced at 500 against Q = 1 the contingency pushes
    # delta0 onto a bound (its slew window here), so delta0 equals K = 1's as well: the
    # objective is what tells the two apart.
    for dp in (0.0, -0.03):
        d1 = q1.update(X0_CENTRE, dp, [nom, blocked])
        d2 = q2.update(X0_CENTRE, dp, [nom, blocked, blocked])
        d1x2 = _scale_trajectory_cost(d1, q1, 1, 2.0)
        z1, z2, z1x2 = solve(d1), solve(d2), solve(d1x2)
        t2 = split(q2.unpack(z2, d2))
        t1x2 = split(q1.unpack(z1x2, d1))
        assert z2[0] == pytest.approx(z1x2[0], abs=1e-8)
        # The nominal's own cost is ~1e-4 of the objective here, so at eps 1e-10 the solver
        # pins its later inputs only to ~1e-4 (measured 9e-5 Clarabel, 2.5e-5 PIQP).
        np.testing.assert_allclose(t2[0].delta, t1x2[0].delta, atol=1e-3)
        J2, J1x2, J1 = d2.objective(z2), d1x2.objective(z1x2), d1.objective(z1)
        assert J2 == pytest.approx(J1x2, rel=1e-8)
        assert J2 > J1 + 1.0
        # Each copy costs V_c(delta0): the (undoubled) contingency cost of the doubled problem.
        vc = _contingency_cost(q1, t1x2[1])
        assert vc > 1.0
        assert _contingency_cost(q2, t2[1]) == pytest.approx(vc, rel=1e-6)
        assert _contingency_cost(q2, t2[2]) == pytest.approx(vc, rel=1e-6)


def test_two_identical_free_contingencies_change_nothing(stage_builder, solve):
    """Where the contingency costs nothing (the straight), K = 2 = K = 1 = DMPC, objective too."""
    nom = stage_builder(HORIZON, PARAMS, mu=0.25)
    ice = stage_builder(HORIZON, PARAMS, mu=0.10)
    q1, q2 = make_qp(2), make_qp(3)
    d1 = q1.update(X0_EASY, DP_EASY, [nom, ice])
    d2 = q2.update(X0_EASY, DP_EASY, [nom, ice, ice])
    z1, z2 = solve(d1), solve(d2)
    assert z2[0] == pytest.approx(z1[0], abs=1e-7)
    np.testing.assert_allclose(q2.unpack(z2, d2)["x"][0], q1.unpack(z1, d1)["x"][0], atol=1e-6)
    assert d2.objective(z2) == pytest.approx(d1.objective(z1), abs=1e-8)


@pytest.mark.parametrize("n_traj", [1, 2])
def test_slacks_zero_when_feasible_without_them(stage_builder, solve, n_traj):
    """A state on the straight, 0.5 m off centre: every constraint can be met, so no slack.

    Slack is priced linearly (W = 50, 500, 5000), so any slack above the solver's tolerance
    would be a wrongly signed or missing constraint term.
    """
    stages = [stage_builder(HORIZON, PARAMS, mu=0.25), stage_builder(HORIZON, PARAMS, mu=0.10)][:n_traj]
    qp = make_qp(n_traj)
    z = solve(qp.update(X0_EASY, DP_EASY, stages))
    for t in split(qp.unpack(z)):
        for s in (t.slack_stab, t.slack_env, t.slack_steer):
            assert np.max(s) < 1e-8


@pytest.mark.parametrize("n_traj", [1, 2])
def test_slack_takes_the_violation_the_dynamics_cannot_avoid(stage_builder, solve, n_traj):
    """Measured 2.5 m left of centre with the left edge at 3 m and a 1.8 m wide body.

    The bound is e <= 3 - 0.9 = 2.1 m, so the plan starts 0.4 m outside. In the first 20 ms the
    car (at rest laterally, delta0 within 0.007 rad of the previous 0) moves laterally by well
    under 1 mm, so the environment slack at node 1 is the 0.4 m violation; a slack priced
    linearly sits exactly on the violation, e - e_hi, wherever it is positive; and the plan
    brings the car back inside, after which the slack is zero.
    """
    x0 = np.array([0.0, 0.0, 0.0, 2.5])
    stages = [stage_builder(HORIZON, PARAMS, mu=0.25), stage_builder(HORIZON, PARAMS, mu=0.10)][:n_traj]
    qp = make_qp(n_traj)
    z = solve(qp.update(x0, 0.0, stages))
    t_nodes = HORIZON.node_times[1:]
    for t, st in zip(split(qp.unpack(z)), stages):
        e = t.x[1:, 3]
        violation = np.maximum(np.maximum(e - st.e_hi, st.e_lo - e), 0.0)
        np.testing.assert_allclose(t.slack_env, violation, atol=1e-7)
        assert abs(e[0] - 2.5) < 1e-3
        assert t.slack_env[0] == pytest.approx(0.4, abs=1e-3)
        assert np.all(t.slack_env[t_nodes <= 0.5] > 0.1)  # the car cannot get 0.4 m in 0.5 s
        assert np.all(t.slack_env[t_nodes >= 8.0] < 1e-8)  # back on the road
        assert t.x[-1, 3] < 2.1


@pytest.mark.parametrize("weights", [
    Weights(slack_priority=10.0, slack_priority_scope="all", slack_floor=0.0, r_move_change=3.0, r_prox_nominal=500.0,
            prox_stages=5),
    Weights(slack_priority=4.0, slack_priority_scope="all", slack_floor=0.0, q_e=2.0, r_move_change=0.5),
], ids=["all-options", "priority-4"])
def test_objective_with_relative_slacks_move_change_and_nominal_proximal(weights):
    """The cost (5a) with the smoothness and slack options written out: relative slacks
    priced ``q_e L^2 F^rank`` per node (L the corridor half-width; the stability slack ``w_stab b``
    up to ``stab_priority_start``), ``r_move_change
    (delta^0 - delta^-1 - last_move)^2`` and the nominal's proximal term."""
    rng = np.random.default_rng(5)
    n_traj = 2
    qp = make_qp(n_traj, HORIZON, weights)
    x0 = rng.normal(size=4)
    stages = [_random_stage(rng, HORIZON) for _ in range(n_traj)]
    trajs = [_trajectory(rng, st, HORIZON, x0, 0.04) for st in stages]
    dp, last_move = -0.03, 0.004
    prox_ref = rng.normal(scale=0.05, size=(n_traj, HORIZON.n))
    data = qp.update(x0, dp, stages, prox_ref, last_move)
    z = qp.warm_vector(trajs, data)
    qd, f = weights.q_diag, weights.slack_priority
    J, const = 0.0, 0.0
    for j, (st, t) in enumerate(zip(stages, trajs)):
        nominal = j == 0
        J += float(np.sum((t.x[1:] if nominal else t.x[-1:]) ** 2 * qd))
        r = weights.r_slew if nominal else weights.r_slew_contingency
        slew = np.diff(np.concatenate(([dp], t.delta)))
        J += r * float(np.sum(slew**2))
        const += r * dp**2
        if not nominal:  # the contingency's tail (the defaults): its moves past the window, its path
            J += weights.r_slew_contingency_tail * float(np.sum(slew[weights.prox_stages + 1:] ** 2))
            J += weights.q_contingency_path * float(np.sum(t.x[1:-1] ** 2 * qd))
        unit = weights.q_e * np.maximum(0.5 * (st.e_hi - st.e_lo), 0.1) ** 2
        # The stability slack at the nodes up to stab_priority_start: the paper's price, w_stab b.
        early = np.cumsum(HORIZON.dts) <= weights.stab_priority_start + 1e-9
        b_stab = np.maximum(st.mu * GRAVITY / st.ux, st.lin.alpha_r_peak)
        price_stab = np.where(early, weights.w_stab * b_stab, f**2 * unit)
        J += float(np.sum(price_stab * t.slack_stab + unit * (f**3 * t.slack_env + f * t.slack_steer)))
        r_prox = weights.r_prox_nominal if nominal else weights.r_prox_contingency
        kp = slice(1, weights.prox_stages + 1)
        J += r_prox * float(np.sum((t.delta[kp] - prox_ref[j, kp]) ** 2))
        const += r_prox * float(np.sum(prox_ref[j, kp] ** 2))
        if r_prox > 0:  # the term on the shared input, toward this trajectory's reference
            J += weights.r_prox_shared * (trajs[0].delta[0] - prox_ref[j, 0]) ** 2
            const += weights.r_prox_shared * prox_ref[j, 0] ** 2
    c = dp + last_move
    J += weights.r_move_change * (trajs[0].delta[0] - c) ** 2
    const += weights.r_move_change * c**2
    assert data.objective(z) + const == pytest.approx(J, rel=1e-11)


def test_relative_slacks_are_fractions_of_the_bound_they_relax():
    """With slack_priority > 0 each soft row is ``|expr| <= b (1 + sigma)``: the slack's
    coefficient is the bound's size (r_max, alpha_r_peak, the front band, the corridor)."""
    rng = np.random.default_rng(9)
    horizon = SMALL
    qp = make_qp(2, horizon, Weights(slack_priority=10.0, slack_priority_scope="all"))
    stages = [_random_stage(rng, horizon) for _ in range(2)]
    tree = qp.update(rng.normal(size=4), 0.0, stages).tree
    col = {s: STAGE_VARIABLES.index(s) for s in ("s_stab", "s_env", "s_steer")}
    for j, st in enumerate(stages):
        for k in range(1, horizon.n + 1):
            i = k - 1
            refs = {"yaw_rate": ("s_stab", st.mu[i] * GRAVITY / st.ux[i]),
                    "rear_slip": ("s_stab", st.lin.alpha_r_peak[i]),
                    "front_slip": ("s_steer", st.lin.alpha_f_band[i]),
                    "lateral_error": ("s_env", max(0.5 * (st.e_hi[i] - st.e_lo[i]), 0.1))}
            for name, (slack, ref) in refs.items():
                for row in qp.rows_of(name):
                    assert tree.C[j, k, row, col[slack]] == pytest.approx(-ref, rel=1e-12), (name, k)


def test_relative_slacks_on_the_contingencies_only_leave_the_nominal_the_paper_prices():
    """``slack_priority_scope = "contingencies"``: the nominal's rows and prices are the absolute
    ones (so DMPC is the paper's QP), each contingency's slack is a fraction of its bound."""
    rng = np.random.default_rng(11)
    horizon = SMALL
    w = Weights(slack_priority=10.0, slack_priority_scope="contingencies")
    qp = make_qp(2, horizon, w)
    stages = [_random_stage(rng, horizon) for _ in range(2)]
    x0 = rng.normal(size=4)
    tree = qp.update(x0, 0.0, stages).tree
    absolute = make_qp(2, horizon, PAPER).update(x0, 0.0, stages).tree
    relative = make_qp(2, horizon, Weights(slack_priority=10.0, slack_priority_scope="all")).update(x0, 0.0, stages).tree
    for a in ("C", "h", "H", "lo", "hi"):
        np.testing.assert_array_equal(getattr(tree, a)[0], getattr(absolute, a)[0], err_msg=a)
        np.testing.assert_array_equal(getattr(tree, a)[1], getattr(relative, a)[1], err_msg=a)
    col = STAGE_VARIABLES.index("s_env")
    assert tree.h[0, 1, col] == PAPER.w_env
    assert tree.h[1, 1, col] == pytest.approx(1000.0 * (0.5 * (stages[1].e_hi[0] - stages[1].e_lo[0])) ** 2)
    dmpc = make_qp(1, horizon, w).update(x0, 0.0, stages[:1]).tree
    paper = make_qp(1, horizon, PAPER).update(x0, 0.0, stages[:1]).tree
    for a in ("C", "h", "H", "lo", "hi"):
        np.testing.assert_array_equal(getattr(dmpc, a), getattr(paper, a), err_msg=a)


def test_the_slack_floor_keeps_the_relative_prices_at_least_the_absolute_ones():
    """``slack_floor = 1``: each relative price per fraction is ``max(q_e L^2 F^rank, w b)``, ``b`` the
    bound the slack relaxes (the larger of the two for the stability slack)."""
    rng = np.random.default_rng(17)
    stages = [_random_stage(rng, SMALL) for _ in range(2)]
    w = Weights(slack_priority=10.0, slack_priority_scope="all", slack_floor=1.0)
    tree = make_qp(2, SMALL, w).update(rng.normal(size=4), 0.0, stages).tree
    bare = make_qp(2, SMALL, Weights(slack_priority=10.0, slack_priority_scope="all", slack_floor=0.0)).update(
        rng.normal(size=4), 0.0, stages).tree
    col = {s: STAGE_VARIABLES.index(s) for s in ("s_stab", "s_env", "s_steer")}
    raised = 0
    for j, st in enumerate(stages):
        refs = {"s_stab": (w.w_stab, np.maximum(st.mu * GRAVITY / st.ux, st.lin.alpha_r_peak)),
                "s_env": (w.w_env, np.maximum(0.5 * (st.e_hi - st.e_lo), 0.1)),
                "s_steer": (w.w_steer, st.lin.alpha_f_band)}
        for s, (price, b) in refs.items():
            expected = np.maximum(bare.h[j, 1:, col[s]], price * b)
            np.testing.assert_allclose(tree.h[j, 1:, col[s]], expected, rtol=1e-13)
            raised += int(np.sum(price * b > bare.h[j, 1:, col[s]]))
    assert raised > 0  # the floor binds somewhere in this draw


@pytest.mark.parametrize("start, paper_nodes", [(0.2, 10), (0.0, 0), (0.5, 11), (0.19, 9)])
def test_the_stability_slack_keeps_the_paper_price_up_to_stab_priority_start(start, paper_nodes):
    """On the paper's horizon (nodes at 0.02, ..., 0.2, 0.5, ... s) a contingency's stability slack
    is priced ``w_stab b`` per fraction at the nodes up to ``stab_priority_start`` and
    ``max(q_e L^2 F^2, w_stab b)`` after it; its other slacks and the nominal's prices do not move."""
    rng = np.random.default_rng(23)
    stages = [_random_stage(rng, HORIZON) for _ in range(2)]
    x0 = rng.normal(size=4)
    w = Weights(stab_priority_start=start)
    qp = make_qp(2, HORIZON, w)
    tree = qp.update(x0, 0.0, stages).tree
    scale = qp.cost_scale
    late = make_qp(2, HORIZON, Weights(stab_priority_start=0.0))
    ref = late.update(x0, 0.0, stages).tree
    assert late.cost_scale == scale
    col = {s: STAGE_VARIABLES.index(s) for s in ("s_stab", "s_env", "s_steer")}
    st = stages[1]
    b = np.maximum(st.mu * GRAVITY / st.ux, st.lin.alpha_r_peak)
    unit = w.q_e * np.maximum(0.5 * (st.e_hi - st.e_lo), 0.1) ** 2
    priority = np.maximum(w.slack_priority**2 * unit, w.slack_floor * w.w_stab * b)
    k = paper_nodes
    np.testing.assert_allclose(tree.h[1, 1:k + 1, col["s_stab"]] * scale, w.w_stab * b[:k], rtol=1e-13)
    np.testing.assert_allclose(tree.h[1, k + 1:, col["s_stab"]] * scale, priority[k:], rtol=1e-13)
    assert k == 0 or np.any(w.w_stab * b[:k] < priority[:k])  # the rule lowers some in this draw
    np.testing.assert_array_equal(tree.h[1, :, [col["s_env"], col["s_steer"]]], ref.h[1, :, [col["s_env"], col["s_steer"]]])
    np.testing.assert_array_equal(tree.h[0], ref.h[0])  # the nominal keeps the paper's prices
    for a in ("C", "H", "lo", "hi"):
        np.testing.assert_array_equal(getattr(tree, a), getattr(ref, a), err_msg=a)


def test_weights_reject_an_unknown_slack_priority_scope():
    with pytest.raises(ValueError, match="slack_priority_scope must be one of 'all', 'contingencies'"):
        Weights(slack_priority_scope="nominal")


def test_cost_scale_divides_the_cost_and_keeps_the_minimizer(solve, monkeypatch):
    """Relative prices on a 20 m corridor reach 4e5; the step's cost is divided by its largest
    price over PRICE_SCALE: the Hessian and linear cost shrink by that factor, the optimum stays."""
    import cmpc.mpc.qp as qp_module

    rng = np.random.default_rng(13)
    stages = [_random_stage(rng, HORIZON) for _ in range(2)]
    for st in stages:
        st.e_lo[:] = -20.0
        st.e_hi[:] = 20.0
    x0 = rng.normal(scale=0.1, size=4)
    qp = make_qp(2, HORIZON, Weights(slack_priority=10.0, slack_priority_scope="all"))
    data = qp.update(x0, 0.01, stages)
    scale = qp.cost_scale
    assert scale == pytest.approx(1000.0 * 400.0 / qp_module.PRICE_SCALE)
    H, h = data.tree.H.copy(), data.tree.h.copy()
    z = solve(data)
    monkeypatch.setattr(qp_module, "PRICE_SCALE", np.inf)
    data = qp.update(x0, 0.01, stages)
    assert qp.cost_scale == 1.0
    np.testing.assert_allclose(H * scale, data.tree.H, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(h * scale, data.tree.h, rtol=1e-13, atol=1e-9)
    z_unscaled = solve(data)
    np.testing.assert_allclose(z, z_unscaled, atol=1e-6)
    assert make_qp(2, HORIZON).update(x0, 0.01, stages) is not None  # absolute prices: never scaled
    assert make_qp(2, HORIZON).cost_scale == 1.0


def test_move_change_cost_pulls_the_shared_input_toward_the_last_move(solve):
    """A large r_move_change makes delta^0 continue the last move (within its slew window)."""
    rng = np.random.default_rng(3)
    stages = [_random_stage(rng, HORIZON) for _ in range(2)]
    x0 = rng.normal(scale=0.1, size=4)
    free = solve(make_qp(2, HORIZON).update(x0, 0.0, stages))[0]
    step = PARAMS.delta_rate_max * 0.02
    target = 0.25 * step if free < 0 else -0.25 * step  # a move away from the free optimum
    gaps = [abs(solve(make_qp(2, HORIZON, Weights(slack_priority=0.0, r_move_change=r)).update(x0, 0.0, stages, None, target))[0]
                - target) for r in (1e2, 1e4, 1e6, 1e8)]
    assert abs(free - target) > 0.1 * step
    assert all(b < a for a, b in zip([abs(free - target)] + gaps, gaps)), gaps  # closer as r grows
    assert gaps[-1] < 0.01 * step


@pytest.mark.parametrize("kwargs, message", [
    ({"slack_priority": 0.5}, "Weights.slack_priority must be 0"),
    ({"slack_priority": 10.0, "q_e": 0.0}, "q_e must be > 0"),
    ({"r_move_change": -1.0}, "Weights.r_move_change must be a finite number >= 0"),
    ({"r_prox_nominal": float("inf")}, "Weights.r_prox_nominal must be a finite number >= 0"),
])
def test_smoothness_and_slack_options_reject_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Weights(**kwargs)
