"""Tests of the QP backends (cmpc.solvers) over every installed backend.

Layers: a tiny QP whose solution and multipliers are known in closed form (checks the sign
conventions of :class:`cmpc.solvers.SolveResult`), the stored closed-loop QPs against a tight
Clarabel reference, KKT residuals of the returned primal-dual pair, the update path the controller
uses, bad data as a typed status, and the registry.
"""

from __future__ import annotations

import numpy as np
import pytest
from qp_checks import assert_optimal, kkt_residuals
import scipy.sparse as sp

import cmpc.solvers as solvers
from cmpc.solvers.forms import QPData
from cmpc.solvers import BackendSettings, QPBackend, SolveStatus, make_backend, register_backend

INF = np.inf


# ---------------------------------------------------------------------------- known multipliers
def _separable_qp() -> tuple[QPData, np.ndarray, dict[str, np.ndarray]]:
    """``min 1/2 |z - c|^2`` with one active constraint of each kind, multipliers in closed form.

    With P = I and q = -c, stationarity reads ``z - c + A'y_eq + G'y_ineq + y_box = 0``; each
    constraint touches one variable, so each multiplier is ``c_i - z_i`` of its variable.
    """
    c = np.array([3.0, 2.0, -2.0, 1.0, -1.0, 0.2])
    P = sp.identity(6, format="csc")
    q = -c
    # z0 = 1 (equality): y_eq = c0 - 1 = 2.
    A = sp.csc_matrix(np.array([[1.0, 0, 0, 0, 0, 0]]))
    b = np.array([1.0])
    # z1 <= 0.5 (upper side active): +1.5; z2 >= -0.5 (lower side active): -1.5;
    # -1 <= z5 <= 1 (inactive, two-sided): 0.
    G = sp.csc_matrix(np.array([[0, 1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0], [0, 0, 0, 0, 0, 1.0]]))
    h_l = np.array([-INF, -0.5, -1.0])
    h_u = np.array([0.5, INF, 1.0])
    # z3 <= 0.25 (upper bound active): +0.75; z4 >= 0 (lower bound active): -1.
    x_l = np.array([-INF, -INF, -INF, -INF, 0.0, -INF])
    x_u = np.array([INF, INF, INF, 0.25, INF, INF])
    z = np.array([1.0, 0.5, -0.5, 0.25, 0.0, 0.2])
    duals = {
        "y_eq": np.array([2.0]),
        "y_ineq": np.array([1.5, -1.5, 0.0]),
        "y_box": np.array([0.0, 0.0, 0.0, 0.75, -1.0, 0.0]),
    }
    return QPData(P, q, A, b, G, h_l, h_u, x_l, x_u), z, duals


def test_multiplier_signs_match_the_documented_convention(new_backend, backend_tol):
    """Upper-side multipliers positive, lower-side negative, as SolveResult documents."""
    qp, z_exact, duals = _separable_qp()
    be = new_backend()
    assert isinstance(be, QPBackend)
    be.setup(qp)
    res = be.solve()
    assert res.status is SolveStatus.SOLVED, res.message
    # Well-conditioned 6-variable QP: every backend is far inside its closed-loop tolerance.
    np.testing.assert_allclose(res.z, z_exact, atol=1e-6)
    assert res.objective == pytest.approx(qp.objective(z_exact), abs=1e-6)
    for key, want in duals.items():
        got = getattr(res, key)
        assert got is not None, f"{key} missing"
        np.testing.assert_allclose(got, want, atol=1e-5, err_msg=key)


# ---------------------------------------------------------------------------- stored instances
def _solve(be, qp: QPData):
    be.setup(qp)
    return be.solve()


def test_stored_instances_match_reference(new_backend, backend_name, backend_tol, qp_instances, obj_error):
    """Every stored closed-loop QP: status, u0 and objective against Clarabel at eps 1e-10."""
    assert len(qp_instances) >= 20
    be = new_backend()
    rows, failures = [], []
    for inst in qp_instances:
        res = _solve(be, inst.qp)
        if not res.status.ok:
            assert res.z is None, f"{inst.label}: {res.status} must not carry a solution"
            failures.append(f"{inst.label}: {res.status.name} after {res.iterations} iterations")
            continue
        du0 = abs(res.z[0] - inst.z_ref[0])
        dobj = obj_error(res.objective, inst.obj_ref)
        assert res.objective == pytest.approx(inst.qp.objective(res.z), rel=1e-12, abs=1e-15)
        rows.append((inst.label, du0, dobj, res.iterations))
    if backend_tol.always_converges:
        assert not failures, failures
    else:
        # A backend allowed to give up (OSQP) must still solve some of them, and what it calls
        # SOLVED below must be right.
        assert rows, "no instance solved"
    worst_u0 = max(rows, key=lambda r: r[1])
    worst_obj = max(rows, key=lambda r: r[2])
    iters = [r[3] for r in rows]
    print(
        f"\n{backend_name}: {len(rows)}/{len(qp_instances)} solved; max |du0| = {worst_u0[1]:.2e} rad "
        f"({worst_u0[0]}), max obj err = {worst_obj[2]:.2e} ({worst_obj[0]}), "
        f"iterations {min(iters)}-{max(iters)} (median {int(np.median(iters))})"
    )
    assert worst_u0[1] <= backend_tol.u0, worst_u0
    assert worst_obj[2] <= backend_tol.objective, worst_obj


def test_reference_solutions_are_consistent(qp_instances):
    """The stored reference solves its own QP: feasible, and its objective is the stored one."""
    for inst in qp_instances:
        qp, z = inst.qp, inst.z_ref
        assert np.max(np.abs(qp.A @ z - qp.b)) < 1e-8, inst.label
        Gz = qp.G @ z
        assert np.all(Gz <= qp.h_u + 1e-8) and np.all(Gz >= qp.h_l - 1e-8), inst.label
        assert np.all(z <= qp.x_u + 1e-8) and np.all(z >= qp.x_l - 1e-8), inst.label
        assert qp.objective(z) == pytest.approx(inst.obj_ref, rel=1e-12, abs=1e-15)
    # The set covers the cases the tests are for: DMPC and CMPC, and active slacks on ice.
    runs = {i.run for i in qp_instances}
    assert runs == {"snow_turn/dmpc", "snow_turn/cmpc", "ice_turn/dmpc", "ice_turn/cmpc"}
    assert max(i.slack_env_max for i in qp_instances if i.run == "ice_turn/dmpc") > 1.0
    assert max(i.slack_env_max for i in qp_instances if i.run == "ice_turn/cmpc") > 0.01


def _tilted(qp: QPData, j: int, eps: float) -> QPData:
    """The same QP with ``eps z_j`` added to the objective."""
    q = qp.q.copy()
    q[j] += eps
    return QPData(P=qp.P, q=q, A=qp.A, b=qp.b, G=qp.G, h_l=qp.h_l, h_u=qp.h_u, x_l=qp.x_l, x_u=qp.x_u)


@pytest.mark.slow
def test_reference_solutions_are_the_unique_optimum(qp_instances, ref_settings):
    """The stored reference is the QP's optimum and its first input the only optimal one.

    It was where Clarabel stopped when the file was made; re-solved now, the reference backend
    must return a certified optimum (KKT residuals, :mod:`qp_checks`) with the stored objective
    and u0. The slacks are priced linearly, so an optimal face with many points is possible: a
    tilt ``+-eps u0`` of the objective moves the solution to the two ends of such a face, so the
    spread of u0 under the two tilts does not shrink with eps there. Where u0 is unique it is
    ``2 eps / curvature`` and shrinks with eps. Measured: spread / eps = 36 (u0 free, the
    objective's curvature in u0 is 0.055) or 0 to roundoff (u0 on its slew bound); 10x smaller
    at eps 10x smaller on every instance.
    """
    be = make_backend(solvers.REFERENCE_BACKEND, settings=ref_settings)

    def u0_spread(qp: QPData, eps: float) -> float:
        u0 = []
        for sign in (1.0, -1.0):
            be.setup(_tilted(qp, 0, sign * eps))
            tilted = be.solve()
            assert tilted.status.ok
            u0.append(tilted.z[0])
        return u0[1] - u0[0]  # minimizing +eps u0 gives the smaller u0

    worst = 0.0
    for inst in qp_instances:
        be.setup(inst.qp)
        res = be.solve()
        assert_optimal(inst.qp, res, label=inst.label)
        assert abs(res.z[0] - inst.z_ref[0]) < 1e-7, inst.label
        assert res.objective == pytest.approx(inst.obj_ref, rel=1e-8, abs=1e-10), inst.label
        wide, narrow = u0_spread(inst.qp, 1e-5), u0_spread(inst.qp, 1e-6)
        assert wide > -1e-12 and narrow > -1e-12, (inst.label, wide, narrow)
        assert narrow <= 0.2 * wide + 1e-11, (inst.label, wide, narrow)  # unique u0
        worst = max(worst, narrow)
    print(f"\nreference u0 spread under +-1e-6 u0 tilts: max {worst:.2e} rad")


def test_kkt_residuals_small(new_backend, backend_name, backend_tol, qp_instances):
    """The returned (z, y) satisfy the KKT conditions: this is what pins the sign conventions.

    A sign error in one multiplier block would leave a stationarity residual of the size of the
    multipliers (1e2-1e4 here, scaled ~1), far above the tolerance.
    """
    be = new_backend()
    worst: dict[str, tuple[float, str]] = {}
    for inst in qp_instances:
        res = _solve(be, inst.qp)
        if not res.status.ok:
            continue
        for k, v in kkt_residuals(inst.qp, res).items():
            if v > worst.get(k, (-1.0, ""))[0]:
                worst[k] = (v, inst.label)
    assert worst, "no instance solved"
    print(f"\n{backend_name} KKT: " + ", ".join(f"{k} {v:.1e}" for k, (v, _) in worst.items()))
    for k in ("eq", "ineq", "box"):
        assert worst[k][0] <= backend_tol.primal, (k, worst[k])
    for k in ("stationarity", "complementarity", "wrong_side"):
        assert worst[k][0] <= backend_tol.kkt, (k, worst[k])


def test_update_path_matches_reference(new_backend, backend_tol, qp_instances):
    """The controller's path: set up once with a run's first QP, then update the numbers only.

    The stored QPs of one run share the fixed pattern (explicit zeros included: straight-road
    stages have exact zeros in Phi), so a backend that re-reads the pattern, or a stacked matrix
    that drops zeros, shows here; so does state carried from one solve to the next (see the
    regression tests below).
    """
    for run in sorted({i.run for i in qp_instances}):
        seq = [i for i in qp_instances if i.run == run]
        be = new_backend()
        be.setup(seq[0].qp)
        for inst in seq:
            assert inst.qp.A.nnz == seq[0].qp.A.nnz and inst.qp.G.nnz == seq[0].qp.G.nnz
            be.update(inst.qp)
            res = be.solve()
            if not res.status.ok:
                assert not backend_tol.always_converges, f"{inst.label}: {res.status}"
                continue
            assert abs(res.z[0] - inst.z_ref[0]) <= backend_tol.u0, inst.label


@pytest.mark.parametrize("where", ["q", "A", "b"])
def test_non_finite_data_is_a_status_and_recovers(new_backend, where):
    """NaN in the data gives INVALID_DATA (no exception, no solution); good data solves again."""
    qp, z_exact, _ = _separable_qp()
    be = new_backend()
    be.setup(qp)
    assert be.solve().status is SolveStatus.SOLVED
    bad = QPData(
        P=qp.P, q=qp.q.copy(), A=qp.A.copy(), b=qp.b.copy(), G=qp.G, h_l=qp.h_l, h_u=qp.h_u,
        x_l=qp.x_l, x_u=qp.x_u,
    )
    if where == "q":
        bad.q[2] = np.nan
    elif where == "A":
        bad.A.data[0] = np.nan
    else:
        bad.b[0] = np.inf
    be.update(bad)
    res = be.solve()
    assert res.status is SolveStatus.INVALID_DATA
    assert res.z is None and not res.status.ok and np.isnan(res.objective)
    be.update(qp)
    res = be.solve()
    assert res.status is SolveStatus.SOLVED
    np.testing.assert_allclose(res.z, z_exact, atol=1e-6)


def test_solve_before_setup_is_an_error(backend_name):
    be = make_backend(backend_name)
    with pytest.raises(RuntimeError, match="before setup"):
        be.solve()


# ---------------------------------------------------------------------------- registry, settings
def test_registry_lists_the_required_backends():
    names = solvers.available_backends()
    # piqp and clarabel are hard dependencies (pyproject); the default and the reference exist.
    assert {"piqp", "clarabel"} <= set(names)
    assert solvers.DEFAULT_BACKEND in names and solvers.REFERENCE_BACKEND in names


def test_unknown_backend_rejected():
    with pytest.raises(ValueError, match="unknown QP backend 'nope'"):
        make_backend("nope")


def test_register_backend_rejects_bad_name_and_serves_factories(monkeypatch):
    monkeypatch.setattr(solvers.registry, "_REGISTRY", dict(solvers.registry._REGISTRY))
    with pytest.raises(ValueError, match="non-empty string"):
        register_backend("", lambda **kw: None)
    made = []

    def factory(**kwargs):
        made.append(kwargs)
        return make_backend("piqp", **kwargs)

    register_backend("mine", factory)
    assert "mine" in solvers.available_backends()
    settings = BackendSettings(eps_abs=1e-6)
    be = make_backend("mine", settings=settings)
    assert made == [{"settings": settings}] and be.name == "piqp"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"eps_abs": 0.0}, "eps_abs must be in"),
        ({"eps_rel": 1.5}, "eps_rel must be in"),
        ({"max_iter": 0}, "max_iter must be an integer"),
        ({"max_iter": 2.5}, "max_iter must be an integer"),
        ({"time_limit": -1.0}, "time_limit must be > 0"),
    ],
)
def test_backend_settings_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BackendSettings(**kwargs)


# ---------------------------------------------------------------------------- PIQP retry
def test_regression_piqp_retries_a_failed_update_on_a_fresh_solver(monkeypatch):
    """Regression: after update() PIQP's equilibration differs from a fresh setup's, and one
    closed-loop CMPC QP (snow_turn/cmpc step 398) hit the 200-iteration limit on the update
    path while a fresh solver needs 25. The backend retries such a failure once on a fresh
    solver; a failure on a fresh solver is returned as it is."""
    pytest.importorskip("piqp")
    import piqp

    from cmpc.solvers.piqp_backend import PiqpBackend

    qp, z_exact, _ = _separable_qp()

    class Stuck:
        """Stands in for a PIQP solver that runs out of iterations."""

        def __init__(self):
            self.result = type("R", (), {"info": type("I", (), {"iter": 200})()})()

        def update(self, **kwargs):
            pass

        def solve(self):
            return piqp.PIQP_MAX_ITER_REACHED

    be = PiqpBackend()
    be.setup(qp)
    be._solver = Stuck()
    be.update(qp)
    res = be.solve()
    assert res.status is SolveStatus.SOLVED
    np.testing.assert_allclose(res.z, z_exact, atol=1e-6)
    assert res.iterations > 200 and "retried on a fresh solver" in res.message
    assert not isinstance(be._solver, Stuck)  # the fresh solver serves the next steps

    # On a fresh setup there is nothing to retry: the failure is the answer.
    be = PiqpBackend(settings=BackendSettings(max_iter=1))
    be.setup(qp)
    res = be.solve()
    assert res.status is SolveStatus.MAX_ITERATIONS and res.iterations == 1 and res.z is None



def test_regression_osqp_update_path_starts_cold(qp_instances):
    """Regression: OSQP started each solve from the previous step's iterate; on the stored
    snow_turn/dmpc QP at step 600 after the one at step 400 it then stopped early on its
    relative dual criterion (scaled by multipliers of order 1e4, the slack prices) and reported
    SOLVED with u0 off by 1.4e-3 rad; from a cold start it is 2.3e-5."""
    pytest.importorskip("osqp")
    by_label = {i.label: i for i in qp_instances}
    before, inst = by_label["snow_turn/dmpc@400"], by_label["snow_turn/dmpc@600"]
    be = make_backend("osqp")
    be.setup(before.qp)
    assert be.solve().status is SolveStatus.SOLVED
    be.update(inst.qp)
    res = be.solve()
    assert res.status is SolveStatus.SOLVED
    assert abs(res.z[0] - inst.z_ref[0]) < 1e-4
