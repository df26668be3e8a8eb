"""Tests of the tree form of the QP (cmpc.solvers.forms, built by cmpc.mpc.qp) and of the tree Riccati solver behind the
``riccati`` backend (cmpc.solvers.riccati_backend, C code in _treeqp.c).

Layers: the flat QP derived from the tree is the same QP (objective, dynamics and every row,
at random points); the C solver on random tree QPs of other sizes against Clarabel on
an independently flattened QP; the backend on contingency QPs (hand-made and closed-loop ones)
against the reference; mirror symmetry; bad data and limits as typed statuses.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from qp_checks import assert_optimal
import scipy.sparse as sp

from cmpc.config.controller import Horizon
from cmpc.mpc.qp import ContingencyQP, QPData, Role, StageData
from cmpc.config.controller import Weights
from cmpc.solvers import REFERENCE_BACKEND, BackendSettings, SolveStatus, available_backends, make_backend
from cmpc.solvers.forms import TreeQP
from cmpc.physics.vehicle import VehicleParams

pytestmark = pytest.mark.skipif(
    "riccati" not in available_backends(), reason="the C extension cmpc.solvers._treeqp is not built"
)

HORIZON = Horizon.two_rate()
SMALL = Horizon.two_rate(n_short=3, n_long=4)
PARAMS = VehicleParams()
PERIOD = 0.02


def make_qp(n_traj: int, horizon: Horizon = HORIZON, weights: Weights = Weights()) -> ContingencyQP:
    roles = (Role.NOMINAL,) + (Role.CONTINGENCY,) * (n_traj - 1)
    return ContingencyQP(horizon, roles, weights, PARAMS, PERIOD)


def curved_stages(stage_builder, horizon, n_traj, *, kappa=1 / 16.5, mus=(0.25, 0.1, 0.15, 0.3)):
    """Stage data of a turn: nominal on snow, contingencies on slicker or grippier surfaces."""
    return [stage_builder(horizon, PARAMS, mu=mus[j], kappa=kappa) for j in range(n_traj)]


def mirrored(st: StageData) -> StageData:
    """The stage data of the mirror-image manoeuvre (left <-> right)."""
    disc = dataclasses.replace(st.disc, cd=-st.disc.cd)
    lin = dataclasses.replace(st.lin, c=-st.lin.c, alpha_f0=-st.lin.alpha_f0)
    return dataclasses.replace(st, disc=disc, lin=lin, e_lo=-st.e_hi, e_hi=-st.e_lo)


def flat_violation(qp: QPData, z: np.ndarray) -> float:
    Gz = qp.G @ z
    return float(
        max(np.max(Gz - qp.h_u), np.max(qp.h_l - Gz), np.max(qp.x_l - z), np.max(z - qp.x_u))
    )


def tree_rows(t: TreeQP, w: np.ndarray):
    """Dynamics residual and largest row violation of the tree point w."""
    xi, u = w[:, :, :5], w[:, :, 5:]
    dyn = np.einsum("mkij,mkj->mki", t.A, xi[:, :-1]) + np.einsum("mkij,mkj->mki", t.B, u[:, :-1]) + t.c
    dyn -= xi[:, 1:]
    rows = np.einsum("mkij,mkj->mki", t.C, w)
    with np.errstate(invalid="ignore"):
        viol = max(np.max(rows - t.hi), np.max(t.lo - rows))
    return np.abs(dyn).max(), float(viol)


def feasible_flat_point(qp: ContingencyQP, data: QPData, rng) -> np.ndarray:
    """Random inputs and slacks, states from the flat QP's own equality rows (A z = b)."""
    n = data.n
    z = rng.normal(scale=0.05, size=n)
    x_cols = data.tree.structure.columns[:, 1:, :5].ravel()  # the stage states: fixed by A z = b
    free = np.setdiff1d(np.arange(n), x_cols)
    A = data.A.tocsc()
    Ax, Af = A[:, x_cols], A[:, free]
    z[x_cols] = sp.linalg.spsolve(Ax.tocsc(), data.b - Af @ z[free])
    return z


# ---------------------------------------------------------------------------- the encoding
@pytest.mark.parametrize("n_traj", [1, 2, 3])
@pytest.mark.parametrize("horizon", [SMALL, HORIZON], ids=["small", "paper"])
def test_tree_is_the_flat_qp(stage_builder, n_traj, horizon):
    """Objective, dynamics and rows of the tree equal those of the flat QP at random points."""
    rng = np.random.default_rng(n_traj)
    qp = make_qp(n_traj, horizon, Weights(r_slew_contingency=0.003, q_r=0.1))
    stages = curved_stages(stage_builder, horizon, n_traj)
    x0, dprev = np.array([0.05, -0.02, 0.03, -0.4]), 0.01
    prox_ref = rng.normal(scale=0.05, size=(n_traj, horizon.n))  # the proximal term's reference
    data = qp.update(x0, dprev, stages, prox_ref)
    tree = data.tree
    assert tree.h is not qp.tree(x0, dprev, stages).h  # the term: a contingency's, DMPC's nominal's
    for _ in range(5):
        z = feasible_flat_point(qp, data, rng)
        assert np.abs(data.A @ z - data.b).max() < 1e-10
        w = tree.to_tree(z)
        np.testing.assert_allclose(tree.to_flat(w), z, rtol=1e-15, atol=1e-15)
        dyn, viol = tree_rows(tree, w)
        assert dyn < 1e-12  # flat-feasible => tree-feasible dynamics
        assert viol == pytest.approx(flat_violation(data, z), abs=1e-12)
        # Tree cost = flat objective + the constant slew term of the root (the proximal term's
        # constant r ref^2 is in neither)
        M, N1 = w.shape[:2]
        cost = sum(0.5 * w[j, k] @ tree.H[j, k] @ w[j, k] + tree.h[j, k] @ w[j, k]
                   for j in range(M) for k in range(N1))
        const = (qp.weights.r_slew + (n_traj - 1) * qp.weights.r_slew_contingency) * dprev**2
        assert cost - const == pytest.approx(data.objective(z), rel=1e-12, abs=1e-12)
        assert tree.objective(z) == pytest.approx(data.objective(z), rel=1e-14, abs=1e-14)


# ---------------------------------------------------------------------------- the C solver
def _flatten(A, B, c, H, h, C, lo, hi, x0) -> QPData:
    """A tree QP written as one flat QP over [u_0, (w_j1 .. w_jN) for every branch]."""
    M, N, nx, _ = A.shape
    nu = B.shape[3]
    nw = nx + nu
    n = nu + M * N * nw
    P = np.zeros((n, n))
    q = np.zeros(n)
    eq_rows, eq_rhs, g_rows, g_lo, g_hi = [], [], [], [], []
    u0 = np.arange(nu)

    def cols(j, k):
        return nu + (j * N + k - 1) * nw + np.arange(nw)

    for j in range(M):
        P[np.ix_(u0, u0)] += H[j, 0, nx:, nx:]
        q[u0] += h[j, 0, nx:] + H[j, 0, nx:, :nx] @ x0
        for i in range(C.shape[2]):
            if np.isfinite(lo[j, 0, i]) or np.isfinite(hi[j, 0, i]):
                row = np.zeros(n)
                row[u0] = C[j, 0, i, nx:]
                off = C[j, 0, i, :nx] @ x0
                g_rows.append(row); g_lo.append(lo[j, 0, i] - off); g_hi.append(hi[j, 0, i] - off)
        for k in range(1, N + 1):
            cw = cols(j, k)
            P[np.ix_(cw, cw)] += H[j, k]
            q[cw] += h[j, k]
            for i in range(C.shape[2]):
                if np.isfinite(lo[j, k, i]) or np.isfinite(hi[j, k, i]):
                    row = np.zeros(n)
                    row[cw] = C[j, k, i]
                    g_rows.append(row); g_lo.append(lo[j, k, i]); g_hi.append(hi[j, k, i])
        for k in range(N):
            for a in range(nx):
                row = np.zeros(n)
                row[cols(j, k + 1)[a]] = 1.0
                rhs = c[j, k, a]
                if k == 0:
                    row[u0] -= B[j, 0, a]
                    rhs += A[j, 0, a] @ x0
                else:
                    row[cols(j, k)[:nx]] -= A[j, k, a]
                    row[cols(j, k)[nx:]] -= B[j, k, a]
                eq_rows.append(row); eq_rhs.append(rhs)
    return QPData(
        P=sp.csc_matrix(np.triu(P)), q=q, A=sp.csc_matrix(np.array(eq_rows)), b=np.array(eq_rhs),
        G=sp.csc_matrix(np.array(g_rows)), h_l=np.array(g_lo), h_u=np.array(g_hi),
        x_l=np.full(n, -np.inf), x_u=np.full(n, np.inf),
    )


def _random_tree(rng, M, N, nx, nu, nc):
    """A random strictly convex tree QP, feasible by construction: the bounds are placed around
    the rows' values along one random trajectory."""
    A = rng.normal(scale=0.5, size=(M, N, nx, nx))
    B = rng.normal(size=(M, N, nx, nu))
    c = rng.normal(scale=0.1, size=(M, N, nx))
    X = rng.normal(size=(M, N + 1, nx + nu, nx + nu))
    H = 0.1 * np.einsum("mkab,mkcb->mkac", X, X) + 0.01 * np.eye(nx + nu)
    h = rng.normal(size=(M, N + 1, nx + nu))
    C = rng.normal(size=(M, N + 1, nc, nx + nu))
    C[:, 0] = 0.0
    C[0, 0, :, nx:] = rng.normal(size=(nc, nu))  # root rows on the shared input only
    x0 = rng.normal(scale=0.1, size=nx)
    w = np.zeros((M, N + 1, nx + nu))
    w[:, 0, :nx] = x0
    w[:, :, nx:] = rng.normal(scale=0.3, size=(M, N + 1, nu))
    w[:, 0, nx:] = w[0, 0, nx:]
    for k in range(N):
        w[:, k + 1, :nx] = (np.einsum("mij,mj->mi", A[:, k], w[:, k, :nx])
                            + np.einsum("mij,mj->mi", B[:, k], w[:, k, nx:]) + c[:, k])
    rows = np.einsum("mkij,mkj->mki", C, w)
    lo = rows - rng.uniform(0.05, 1.0, size=rows.shape)
    hi = rows + rng.uniform(0.05, 1.0, size=rows.shape)
    lo[rng.uniform(size=lo.shape) < 0.3] = -np.inf
    hi[rng.uniform(size=hi.shape) < 0.3] = np.inf
    lo[:, 0, :][np.all(C[:, 0] == 0.0, axis=2)] = -np.inf  # no row where C is zero
    hi[:, 0, :][np.all(C[:, 0] == 0.0, axis=2)] = np.inf
    return A, B, c, H, h, C, lo, hi, x0


@pytest.mark.parametrize("M, N, nx, nu, nc", [(1, 3, 2, 1, 2), (2, 4, 3, 2, 4), (3, 6, 5, 4, 13), (4, 2, 1, 3, 1)])
def test_solver_matches_reference_on_random_trees(M, N, nx, nu, nc, ref_settings):
    """Random strictly convex tree QPs (both solver bodies: the fixed-size one and the generic
    one) against Clarabel on the flattened QP: same shared input, same objective."""
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    rng = np.random.default_rng(M * 100 + N)
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    for _ in range(4):
        arrays = _random_tree(rng, M, N, nx, nu, nc)
        flat = _flatten(*arrays)
        ref.setup(flat)
        r = ref.solve()
        assert_optimal(flat, r)  # the reference is the optimum (unique: H is positive definite)
        assert np.linalg.eigvalsh(arrays[3]).min() > 0.0
        sol = solve_tree_arrays(*arrays, tol=(1e-10, 1e-10, 1e-12))
        assert sol.status in (0, 4), sol.status
        np.testing.assert_allclose(sol.w[0, 0, nx:], r.z[:nu], atol=1e-6)
        for j in range(1, M):  # one root input for every branch
            np.testing.assert_array_equal(sol.w[j, 0, nx:], sol.w[0, 0, nx:])
        z = np.concatenate([sol.w[0, 0, nx:], sol.w[:, 1:].reshape(-1)])
        assert flat.objective(z) == pytest.approx(r.objective, rel=1e-7, abs=1e-8)
        assert np.abs(flat.A @ z - flat.b).max() < 1e-8
        assert flat_violation(flat, z) < 1e-8


def test_solver_rejects_mismatched_arrays():
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    arrays = list(_random_tree(np.random.default_rng(0), 2, 3, 2, 1, 2))
    arrays[4] = arrays[4][:, :-1]  # h one node short
    with pytest.raises(ValueError, match="tree QP array h has shape"):
        solve_tree_arrays(*arrays)
    arrays = _random_tree(np.random.default_rng(0), 2, 3, 2, 1, 2)
    with pytest.raises(ValueError, match=r"start w0 has shape \(3,\), expected \(2, 4, 3\)"):
        solve_tree_arrays(*arrays, w0=np.zeros(3))


def test_solver_workspace_reuse_gives_the_same_solutions():
    """The buffers kept in a workspace between solves of different QPs of one size (and of
    another size in between) leave no trace: each solve equals a solve from scratch."""
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    rng = np.random.default_rng(7)
    problems = [_random_tree(rng, 3, 5, 5, 4, 13) for _ in range(3)] + [_random_tree(rng, 2, 4, 3, 2, 4)]
    fresh = [solve_tree_arrays(*p).w.copy() for p in problems]
    ws: dict = {}
    for p, ref in zip(problems + problems[::-1], fresh + fresh[::-1]):
        np.testing.assert_array_equal(solve_tree_arrays(*p, workspace=ws).w, ref)


@pytest.mark.parametrize("M, N, nx, nu, nc", [(2, 4, 3, 2, 4), (3, 6, 5, 4, 13), (1, 5, 2, 1, 2)])
def test_a_multiplier_start_gives_the_optimum_in_fewer_iterations(M, N, nx, nu, nc, ref_settings):
    """Warm starts with the multipliers (docs/design.md, warm start): a QP started from the
    solution of a nearby one (its bounds and linear cost moved), primal and multipliers, reaches
    the same optimum as from the cold start (Clarabel's), and in fewer iterations than from the
    primal point alone; its own solution as the start converges at once."""
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    rng = np.random.default_rng(11 * M + N)
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    tol = (1e-10, 1e-10, 1e-12)
    fewer = 0
    for _ in range(4):
        A, B, c, H, h, C, lo, hi, x0 = _random_tree(rng, M, N, nx, nu, nc)
        first = solve_tree_arrays(A, B, c, H, h, C, lo, hi, x0, tol=tol)
        assert first.status in (0, 4), first.status
        start = dict(w0=first.w.copy(), duals0=(first.pi.copy(), first.ll.copy(), first.lu.copy()))
        again = solve_tree_arrays(A, B, c, H, h, C, lo, hi, x0, tol=tol, t_min=1e-2, **start)
        assert again.status in (0, 4) and again.iterations < first.iterations, (again.iterations, first.iterations)
        same = _flatten(A, B, c, H, h, C, lo, hi, x0)
        objective = lambda sol: same.objective(np.concatenate([sol.w[0, 0, nx:], sol.w[:, 1:].reshape(-1)]))
        np.testing.assert_allclose(again.w[0, 0, nx:], first.w[0, 0, nx:], atol=1e-6)
        assert objective(again) == pytest.approx(objective(first), rel=1e-8, abs=1e-9)
        shift = rng.uniform(-0.05, 0.05, size=lo.shape)
        moved = (A, B, c, H, h + rng.normal(scale=0.05, size=h.shape), C, lo + shift, hi + shift, x0)
        flat = _flatten(*moved)
        ref.setup(flat)
        r = ref.solve()
        assert_optimal(flat, r)
        primal = solve_tree_arrays(*moved, tol=tol, t_min=1e-2, w0=start["w0"])
        dual = solve_tree_arrays(*moved, tol=tol, t_min=1e-2, **start)
        assert dual.status in (0, 4), dual.status
        np.testing.assert_allclose(dual.w[0, 0, nx:], r.z[:nu], atol=1e-6)
        z = np.concatenate([dual.w[0, 0, nx:], dual.w[:, 1:].reshape(-1)])
        assert flat.objective(z) == pytest.approx(r.objective, rel=1e-7, abs=1e-8)
        assert flat_violation(flat, z) < 1e-8
        fewer += dual.iterations < primal.iterations
    assert fewer >= 3, fewer


def test_a_multiplier_start_is_checked():
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    arrays = _random_tree(np.random.default_rng(1), 2, 3, 2, 1, 2)
    sol = solve_tree_arrays(*arrays)
    pi, ll, lu = sol.pi.copy(), sol.ll.copy(), sol.lu.copy()
    with pytest.raises(ValueError, match=r"multiplier start ll has shape \(2, 4\), expected \(2, 4, 2\)"):
        solve_tree_arrays(*arrays, duals0=(pi, ll[..., 0], lu))
    ll[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="multiplier start ll is not finite"):
        solve_tree_arrays(*arrays, duals0=(pi, ll, lu))
    with pytest.raises(ValueError, match="dual_floor > 0"):
        solve_tree_arrays(*arrays, duals0=(pi, sol.ll, lu), dual_floor=0.0)
    # the solver's own buffers are not checked (the backend passes them every step): a NaN
    # multiplier of a row is raised to the floor, a NaN of the dynamics is a typed failure
    ws: dict = {}
    own = solve_tree_arrays(*arrays, workspace=ws)
    own.ll[0, 1, 0] = np.nan
    again = solve_tree_arrays(*arrays, workspace=ws, w0=own.w.copy(), duals0=(own.pi, own.ll, own.lu), t_min=1e-2)
    assert again.status == 0 and np.all(np.isfinite(again.ll))
    again.pi[0, 1, 0] = np.nan
    broken = solve_tree_arrays(*arrays, workspace=ws, w0=again.w.copy(), duals0=(again.pi, again.ll, again.lu))
    assert broken.status == 2  # TREEQP_NUMERICS: the backend's NUMERICAL_ERROR, then its fallback


# ---------------------------------------------------------------------------- the backend
def _reference(qp: ContingencyQP, x0, dprev, stages, ref_settings):
    """The reference solution, certified optimal (KKT) so that the comparison is to the optimum."""
    data = qp.update(x0, dprev, stages)
    be = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    be.setup(data)
    r = be.solve()
    assert_optimal(data, r)
    return r


@pytest.mark.parametrize("n_traj", [1, 2, 4])
def test_backend_matches_reference_on_contingency_qps(stage_builder, n_traj, ref_settings, obj_error):
    """Hand-made turns, offsets and previous commands: u0 and objective as the reference's."""
    qp = make_qp(n_traj)
    be = make_backend("riccati")
    for kappa, x0, dprev in [
        (1 / 16.5, np.array([0.0, 0.0, 0.0, 0.0]), 0.0),
        (1 / 16.5, np.array([0.1, 0.05, -0.05, 1.5]), 0.04),
        (-1 / 30.0, np.array([-0.2, 0.1, 0.1, -2.0]), -0.1),
        (0.0, np.array([0.0, 0.0, 0.0, 0.3]), 0.3),  # previous command beyond the slew step
    ]:
        stages = curved_stages(stage_builder, HORIZON, n_traj, kappa=kappa)
        r = _reference(qp, x0, dprev, stages, ref_settings)
        be.update(qp.tree(x0, dprev, stages))
        res = be.solve()
        assert res.status is SolveStatus.SOLVED, res.message
        assert abs(res.z[0] - r.z[0]) < 1e-5
        assert obj_error(res.objective, r.objective) < 1e-6
        assert res.iterations > 0 and res.solve_time > 0


@pytest.mark.parametrize("n_traj", [1, 2, 3])
def test_c_objective_is_the_flat_objective(stage_builder, n_traj):
    """The backend's objective (the C sum over the tree) is the flat QP's ``1/2 z'Pz + q'z`` at
    its solution, to round-off; also at a point whose non-variable entries, root state and later
    branches' root inputs hold junk, which the flat objective does not see."""
    from cmpc.solvers.riccati_backend import _library

    qp = make_qp(n_traj)
    be = make_backend("riccati")
    stages = curved_stages(stage_builder, HORIZON, n_traj)
    tree = qp.tree(np.array([0.1, 0.05, -0.05, 1.5]), 0.04, stages)
    be.update(tree)
    res = be.solve()
    assert res.status.ok
    assert res.objective == pytest.approx(tree.objective(res.z), rel=1e-12, abs=1e-12)
    st = tree.structure
    M, N, nx, nu, _ = st.shape
    rng = np.random.default_rng(3)
    w = tree.to_tree(res.z)
    junk = w + rng.normal(size=w.shape) * ~st.variables  # entries that are not variables
    junk[1:, 0, nx:] += 5.0  # the other branches' root inputs (branch 0's is the variable)
    var = st.variables.astype(float)
    got = _library().objective(M, N, nx, nu, tree.H, tree.h, junk, var, tree.x0)
    assert got == pytest.approx(tree.objective(res.z), rel=1e-12, abs=1e-12)
    with pytest.raises(ValueError, match="w has"):
        _library().objective(M, N, nx, nu, tree.H, tree.h, junk[:, :-1].copy(), var, tree.x0)
    with pytest.raises(TypeError, match="var must be a contiguous float64"):
        _library().objective(M, N, nx, nu, tree.H, tree.h, junk, st.variables, tree.x0)


def test_backend_is_mirror_symmetric(stage_builder):
    """The mirror-image QP (left turn <-> right turn) gives the mirror-image command."""
    qp = make_qp(2)
    be = make_backend("riccati")
    stages = curved_stages(stage_builder, HORIZON, 2)
    x0, dprev = np.array([0.05, 0.02, -0.01, 0.7]), 0.02
    be.setup(qp.tree(x0, dprev, stages))
    left = be.solve()
    be.update(qp.tree(-x0, -dprev, [mirrored(s) for s in stages]))
    right = be.solve()
    assert left.status.ok and right.status.ok
    assert abs(left.z[0]) > 1e-3  # a real command, not a trivial zero
    assert right.z[0] == pytest.approx(-left.z[0], abs=1e-7)
    assert right.objective == pytest.approx(left.objective, rel=1e-6)


@pytest.mark.slow
def test_backend_matches_reference_along_a_closed_loop_run(ref_settings):
    """QPs of the first 12 s of ice_turn/cmpc (approach, swing wide, the ice), every 10th.

    Some of these QPs are nearly flat in u0: Clarabel and PIQP at eps 1e-10 disagree by up to
    7e-5 rad while their objectives agree to 1e-9, and Clarabel once stopped 2.7e-7 (3e-6
    relative) above the optimum. So the test holds the tree solver to the objective (no worse
    than the better of the two references, to 1e-6 relative), to feasibility, and to u0 where u0
    is well determined (the median error)."""
    from cmpc.sim.loop import simulate
    from cmpc.scenarios.scenario import reference_turn

    captured = []
    orig = ContingencyQP.update

    def spy(self, x0, dprev, stages, prox_ref=None, last_move=None):
        captured.append((self, np.array(x0), dprev, stages, prox_ref, last_move))
        return orig(self, x0, dprev, stages, prox_ref, last_move)

    sc = reference_turn(ice=True)
    sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=12.0))
    cfg = dataclasses.replace(sc.controller_config("cmpc"), backend="riccati")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ContingencyQP, "update", spy)
        res = simulate(sc, cfg)
    assert res.metrics["solver_failures"] == 0
    assert len(captured) > 500
    be = make_backend("riccati")
    refs = [make_backend(REFERENCE_BACKEND, settings=ref_settings), make_backend("piqp", settings=ref_settings)]
    du0, excess = [], []
    for qp, x0, dprev, stages, prox_ref, last_move in captured[::10]:
        data = qp.update(x0, dprev, stages, prox_ref, last_move)
        best = None
        for ref in refs:
            ref.setup(data)
            r = ref.solve()
            if r.status.ok and (best is None or data.objective(r.z) < data.objective(best.z)):
                best = r
        be.update(data)
        got = be.solve()
        assert got.status.ok, got.message
        assert flat_violation(data, got.z) < 1e-8 and np.abs(data.A @ got.z - data.b).max() < 1e-8
        j_best = data.objective(best.z)
        excess.append((data.objective(got.z) - j_best) / max(abs(j_best), 1e-2))
        du0.append(abs(got.z[0] - best.z[0]))
    assert max(excess) < 1e-6, max(excess)
    assert np.median(du0) < 1e-7, np.median(du0)


def test_backend_statuses(stage_builder):
    """Bad data, a flat QP and an iteration limit are statuses; solve before setup is an error."""
    qp = make_qp(2, SMALL)
    stages = curved_stages(stage_builder, SMALL, 2)
    x0 = np.zeros(4)
    be = make_backend("riccati")
    with pytest.raises(RuntimeError, match="before setup"):
        be.solve()
    flat = dataclasses.replace(qp.update(x0, 0.0, stages), tree=None)  # structure unknown
    be.setup(flat)
    res = be.solve()
    assert res.status is SolveStatus.INVALID_DATA and "tree form" in res.message and res.z is None
    bad = [dataclasses.replace(stages[0], ux=np.full(SMALL.n, np.nan)), stages[1]]
    be.update(qp.tree(x0, 0.0, bad))
    res = be.solve()
    assert res.status is SolveStatus.INVALID_DATA and res.z is None
    be.update(qp.tree(x0, 0.0, stages))  # recovers on good data
    assert be.solve().status is SolveStatus.SOLVED
    capped = make_backend("riccati", settings=BackendSettings(max_iter=2), fallback=None)
    capped.setup(qp.update(x0, 0.0, stages))
    res = capped.solve()
    assert res.status is SolveStatus.MAX_ITERATIONS and res.z is None and res.iterations == 2


def test_backend_falls_back_on_the_flat_qp(stage_builder, monkeypatch, ref_settings, obj_error):
    """Where the tree solver does not converge, the fallback solves the flat QP; the result says
    so and counts both solvers' iterations. Without a fallback the failure is the result."""
    import cmpc.solvers.riccati_backend as rb

    qp = make_qp(2)
    stages = curved_stages(stage_builder, HORIZON, 2)
    x0, dprev = np.array([0.1, 0.05, -0.05, 1.5]), 0.04
    real = rb.solve_tree_arrays

    def stalls(*args, **kwargs):
        sol = real(*args, **{**kwargs, "max_iter": 3})
        sol.status = 2  # as a numerical breakdown reports it
        return sol

    monkeypatch.setattr(rb, "solve_tree_arrays", stalls)
    be = make_backend("riccati")
    be.setup(qp.update(x0, dprev, stages))
    res = be.solve()
    ref = _reference(qp, x0, dprev, stages, ref_settings)
    assert res.status is SolveStatus.SOLVED and "numerical_error" in res.message and "piqp" in res.message
    assert res.iterations > 3 and be.fallbacks == 1
    assert obj_error(res.objective, ref.objective) < 1e-6
    # A bare tree: the fallback solves its derived flat form (before the flat form was derived
    # from the tree, a bare tree had none and the failure was the result).
    be.setup(qp.tree(x0, dprev, stages))
    res = be.solve()
    assert res.status is SolveStatus.SOLVED and be.fallbacks == 2
    assert obj_error(res.objective, ref.objective) < 1e-6
    alone = make_backend("riccati", fallback=None)
    alone.setup(qp.tree(x0, dprev, stages))
    assert alone.solve().status is SolveStatus.NUMERICAL_ERROR


def test_stage_batch_is_the_list_of_its_stage_data(stage_builder):
    """A StageBatch gives the tree and the flat QP of the list of StageData it holds, and reads
    as that list."""
    from cmpc.mpc.ltv import DiscreteModel, LinearModel
    from cmpc.mpc.qp import StageBatch

    qp = make_qp(3)
    stages = curved_stages(stage_builder, HORIZON, 3)
    stack = lambda get: np.stack([get(s) for s in stages])  # noqa: E731
    batch = StageBatch(
        disc=DiscreteModel(*(stack(lambda s, f=f: getattr(s.disc, f)) for f in DiscreteModel.__dataclass_fields__)),
        lin=LinearModel(*(stack(lambda s, f=f: getattr(s.lin, f)) for f in LinearModel.__dataclass_fields__)),
        ux=stack(lambda s: s.ux), mu=stack(lambda s: s.mu), e_lo=stack(lambda s: s.e_lo), e_hi=stack(lambda s: s.e_hi),
    )
    assert len(batch) == 3 and [s.mu[0] for s in batch] == [s.mu[0] for s in stages]
    np.testing.assert_array_equal(batch[-1].disc.Phi, stages[2].disc.Phi)
    x0, dprev = np.array([0.1, 0.05, 0.02, -0.3]), 0.01
    a, b = qp.tree(x0, dprev, batch), qp.tree(x0, dprev, stages)
    for name in ("A", "B", "c", "H", "h", "C", "lo", "hi", "x0"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.context.Bn_prev, b.context.Bn_prev)
    fa, fb = qp.update(x0, dprev, batch), qp.update(x0, dprev, stages)
    np.testing.assert_array_equal(fa.b, fb.b)
    np.testing.assert_array_equal(fa.h_u, fb.h_u)
    with pytest.raises(IndexError, match="trajectory 3 out of range for 3"):
        batch[3]
    with pytest.raises(TypeError, match="StageBatch indices are integers"):
        batch[0:2]
    with pytest.raises(ValueError, match=r"StageBatch: mu has shape \(3, 49\)"):
        StageBatch(batch.disc, batch.lin, batch.ux, batch.mu[:, 1:], batch.e_lo, batch.e_hi)


def test_controller_qps_carry_their_tree_form():
    """The controller's QPs carry their tree form, which the riccati backend solves; a wrapper
    around the backend (as fault injection uses) sees an ordinary QPData."""
    from cmpc.mpc.controller import CMPCController
    from cmpc.scenarios.scenario import reference_turn

    sc = reference_turn(ice=False)
    cfg = dataclasses.replace(sc.controller_config("cmpc"), backend="riccati")
    ctrl = CMPCController(cfg, sc.road, sc.speed, sc.vehicle)
    seen = []
    inner_update = ctrl._backend.update
    ctrl._backend.update = lambda q: (seen.append(q), inner_update(q))[1]
    ctrl._backend.setup = ctrl._backend.update
    x = np.array([0.0, 0.3, 0.0, 5.0, 0.0, 0.0])
    out = ctrl.step(x, 0.0)
    assert out.status is SolveStatus.SOLVED and not out.fallback
    assert seen and all(isinstance(q, QPData) and isinstance(q.tree, TreeQP) for q in seen)
    assert seen[-1].tree is seen[-1].tree  # built once


def test_without_the_extension_piqp_is_the_default():
    """Where the C extension did not build (it is optional), cmpc works on PIQP."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['cmpc.solvers._treeqp'] = None\n"
        "import cmpc.solvers as s\n"
        "from cmpc.mpc.controller import ControllerConfig\n"
        "print(s.DEFAULT_BACKEND, ControllerConfig().backend, 'riccati' in s.available_backends())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["piqp", "piqp", "False"]


def test_a_new_row_kind_is_one_table_entry(stage_builder, ref_settings, obj_error):
    """A constraint kind added as one RowKind entry (here a soft heading-error bound) is honoured
    by the tree solver and by a flat solver of the derived flat form, which agree."""
    from cmpc.mpc.qp import RowKind

    stages = curved_stages(stage_builder, HORIZON, 2)
    x0, dprev = np.array([0.05, -0.02, 0.03, -0.4]), 0.01
    base = make_qp(2)
    free = _reference(base, x0, dprev, stages, ref_settings)
    dpsi_free = base.unpack(free.z, base.update(x0, dprev, stages))["x"][..., 2]
    limit = 0.5 * float(np.max(np.abs(dpsi_free[:, 1:])))
    assert limit > 1e-3

    class HeadingQP(ContingencyQP):
        ROW_KINDS = ContingencyQP.ROW_KINDS + (
            RowKind("heading", {"dpsi": 1.0}, lo=-limit, hi=limit, slack="s_stab"),
        )

    qp = HeadingQP(HORIZON, (Role.NOMINAL, Role.CONTINGENCY), Weights(), PARAMS, PERIOD)
    assert qp.NC == base.NC + 2 and qp.rows_of("heading") == (10, 11)
    data = qp.update(x0, dprev, stages)
    tree_be = make_backend("riccati", fallback=None)
    tree_be.setup(data)
    got = tree_be.solve()
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    ref.setup(data)
    want = ref.solve()
    assert got.status.ok and want.status.ok
    assert got.z[0] == pytest.approx(want.z[0], abs=1e-6)
    assert obj_error(got.objective, want.objective) < 1e-6
    for res in (got, want):
        sol = qp.unpack(res.z, data)
        dpsi, s_stab = sol["x"][:, 1:, 2], sol["slack_stab"]
        assert np.max(np.abs(dpsi) - limit - s_stab) < 1e-6  # the new rows hold
    # ... and they bind: the stability slack or the heading moved against the free solution.
    assert want.objective > free.objective + 1e-6
