"""The peers of ``cmpc bench --peers``: HPIPM's stage-wise mapping of the tree QP, do-mpc's
NMPC, the report's keys, and the message without the extra."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cmpc.config.controller import Horizon, Weights
from cmpc.mpc.qp import ContingencyQP, Role
from cmpc.physics.vehicle import VehicleParams
from cmpc.solvers import REFERENCE_BACKEND, SolveStatus, make_backend
from cmpc.solvers.forms import TreeQP, TreeStructure

casadi = pytest.importorskip("casadi", reason="the HPIPM peer needs casadi (the extra 'peers')")
if not casadi.has_conic("hpipm"):
    pytest.skip("this casadi build has no hpipm plugin", allow_module_level=True)

from cmpc.bench.hpipm_peer import HpipmPeer, StageMap  # noqa: E402

HORIZON = Horizon.two_rate()
PARAMS = VehicleParams()


def make_qp(n_traj: int) -> ContingencyQP:
    roles = (Role.NOMINAL,) + (Role.CONTINGENCY,) * (n_traj - 1)
    return ContingencyQP(HORIZON, roles, Weights(), PARAMS, 0.02)


CASES = [
    (1 / 16.5, np.array([0.0, 0.0, 0.0, 0.0]), 0.0),
    (1 / 16.5, np.array([0.1, 0.05, -0.05, 1.5]), 0.04),
    (-1 / 30.0, np.array([-0.2, 0.1, 0.1, -2.0]), -0.1),
    (0.0, np.array([0.0, 0.0, 0.0, 0.3]), 0.3),  # previous command beyond the slew step
]


@pytest.mark.parametrize("n_traj", [1, 2, 3])
def test_hpipm_gives_the_reference_optimum_on_contingency_qps(stage_builder, n_traj, ref_settings, obj_error):
    """The stacked stage-wise QP has the tree's optimum: HPIPM's u0 and objective are the
    reference's (Clarabel at 1e-10 on the flat form) and ours, on turns both ways, offsets and a
    previous command beyond the slew step."""
    qp = make_qp(n_traj)
    peer = HpipmPeer(qp.structure)
    ours = make_backend("riccati")
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    mus = (0.25, 0.1, 0.15)
    for kappa, x0, dprev in CASES:
        stages = [stage_builder(HORIZON, PARAMS, mu=mus[j], kappa=kappa) for j in range(n_traj)]
        tree = qp.tree(x0, dprev, stages, np.zeros((n_traj, HORIZON.n)))
        ref.setup(tree.flat())
        r = ref.solve()
        ours.update(tree)
        o = ours.solve()
        h = peer.solve(tree)
        assert r.status.ok and o.status.ok
        assert h.result.status is SolveStatus.SOLVED, h.result.message
        assert abs(h.result.z[0] - r.z[0]) < 1e-6
        assert abs(h.result.z[0] - o.z[0]) < 1e-6
        assert obj_error(h.result.objective, r.objective) < 1e-6
        assert h.result.iterations > 0 and h.result.solve_time > 0
        for j in range(1, n_traj):  # one shared input, by construction
            assert h.w[j, 0, 5] == h.w[0, 0, 5]


def test_stage_map_dimensions():
    """HPIPM's dimensions: the root's state and shared input, then M stacked stages; the last
    stage has no input and carries the last node's slacks as states."""
    qp = make_qp(2)
    sm = StageMap(qp.structure)
    N = HORIZON.n
    assert len(sm.nx) == len(sm.nu) == len(sm.ng) == N + 1
    assert sm.nx[0] == 5 and sm.nu[0] == 1  # x0 (4 + previous steer), delta^0
    assert sm.nx[1:N] == [10] * (N - 1) and sm.nu[1 : N - 1] == [8] * (N - 2)
    assert sm.nu[N - 1] == 8 + 6 and sm.nx[N] == 10 + 6 and sm.nu[N] == 0
    assert sm.n == sum(sm.nx) + sum(sm.nu)
    assert (sm.col[:, 0, :5] == np.arange(5)).all()  # both branches' roots are one state


def _random_tree(rng, M, N, nx, nu, nc):
    """A strictly convex random tree, feasible by construction, with rows at the root that touch
    its fixed state and rows of every size (single entries become bounds)."""
    A = rng.normal(scale=0.5, size=(M, N, nx, nx))
    B = rng.normal(size=(M, N, nx, nu))
    c = rng.normal(scale=0.1, size=(M, N, nx))
    X = rng.normal(size=(M, N + 1, nx + nu, nx + nu))
    H = 0.1 * np.einsum("mkab,mkcb->mkac", X, X) + 0.01 * np.eye(nx + nu)
    h = rng.normal(size=(M, N + 1, nx + nu))
    C = rng.normal(size=(M, N + 1, nc, nx + nu))
    C[:, :, 0, :] = 0.0
    C[:, :, 0, nx] = rng.choice([-2.0, 1.0], size=(M, N + 1))  # a bound of the first input
    C[1:, 0] = 0.0
    x0 = rng.normal(scale=0.1, size=nx)
    w = np.zeros((M, N + 1, nx + nu))
    w[:, 0, :nx] = x0
    w[:, :, nx:] = rng.normal(scale=0.3, size=(M, N + 1, nu))
    w[:, 0, nx:] = w[0, 0, nx:]
    for k in range(N):
        w[:, k + 1, :nx] = np.einsum("mij,mj->mi", A[:, k], w[:, k, :nx]) + np.einsum("mij,mj->mi", B[:, k], w[:, k, nx:]) + c[:, k]
    rows = np.einsum("mkij,mkj->mki", C, w)
    lo = rows - rng.uniform(0.05, 1.0, size=rows.shape)
    hi = rows + rng.uniform(0.05, 1.0, size=rows.shape)
    lo[rng.uniform(size=lo.shape) < 0.3] = -np.inf
    hi[rng.uniform(size=hi.shape) < 0.3] = np.inf
    zero = np.all(C == 0.0, axis=3)
    lo[zero], hi[zero] = -np.inf, np.inf
    var = np.ones((M, N + 1, nx + nu), dtype=bool)
    var[:, 0, :nx] = False
    st = TreeStructure(var, np.ones(A.shape, bool), np.ones(B.shape, bool), np.ones(H.shape, bool), C != 0)
    return TreeQP(A=A, B=B, c=c, H=H, h=h, C=C, lo=lo, hi=hi, x0=x0, structure=st)


@pytest.mark.parametrize("M, N, nx, nu, nc", [(1, 3, 2, 1, 2), (2, 4, 3, 2, 4), (3, 5, 4, 2, 5)])
def test_hpipm_matches_the_reference_on_random_trees(M, N, nx, nu, nc, ref_settings):
    """The mapping is not specific to the contingency QP: random trees (every entry coupled,
    rows on the root's fixed state, negative bound coefficients) have the reference's optimum."""
    rng = np.random.default_rng(10 * M + N)
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    for _ in range(3):
        tree = _random_tree(rng, M, N, nx, nu, nc)
        peer = HpipmPeer(tree.structure)
        ref.setup(tree.flat())
        r = ref.solve()
        h = peer.solve(tree)
        assert r.status.ok and h.result.status is SolveStatus.SOLVED
        np.testing.assert_allclose(h.result.z, r.z, atol=1e-6)
        assert h.result.objective == pytest.approx(r.objective, rel=1e-7, abs=1e-8)


def test_hpipm_failure_is_a_status(stage_builder):
    """An iteration limit HPIPM cannot meet is a typed status with no solution, not an exception."""
    qp = make_qp(2)
    peer = HpipmPeer(qp.structure, max_iter=2)
    stages = [stage_builder(HORIZON, PARAMS, mu=mu, kappa=1 / 16.5) for mu in (0.25, 0.1)]
    h = peer.solve(qp.tree(np.array([0.1, 0.05, -0.05, 1.5]), 0.04, stages))
    assert h.result.status is SolveStatus.MAX_ITERATIONS and h.result.z is None and h.w is None
    other = make_qp(1)
    with pytest.raises(ValueError, match="another structure"):
        peer.solve(other.tree(np.zeros(4), 0.0, stages[:1]))


def test_do_mpc_peer_drives_a_few_steps():
    """do-mpc's NMPC from the approach: solves, steers within the limits, keeps the car on the road."""
    pytest.importorskip("do_mpc", reason="the do-mpc peer needs do-mpc (the extra 'peers')")
    from cmpc.bench.do_mpc_peer import run_do_mpc
    from cmpc.scenarios.scenario import reference_turn

    run = run_do_mpc(reference_turn(ice=True), "dmpc", s_start=30.0, max_steps=3, period=0.1)
    assert run.steps == 3 and run.failures == 0 and run.iterations.min() > 0
    assert np.all(run.step_ms > 0)
    assert run.max_edge_excess_m == 0.0 and run.max_abs_e_m < 0.5
    assert run.t_step == pytest.approx(HORIZON.length / HORIZON.n)
    with pytest.raises(ValueError, match="period"):
        run_do_mpc(reference_turn(ice=True), "dmpc", max_steps=1, period=0.0)


@pytest.mark.slow
def test_bench_quick_with_peers_and_profile_writes_the_schema(tmp_path):
    """``cmpc bench --quick --peers --profile``: the peers' keys, the ratios and the phases."""
    pytest.importorskip("do_mpc", reason="the do-mpc peer needs do-mpc (the extra 'peers')")
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "cmpc.cli", "bench", "--quick", "--peers", "--profile", "--out", str(out)],
        capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rep = json.loads(out.read_text())
    stat_keys = {"mean", "p50", "p95", "max"}
    for kind in ("dmpc", "cmpc"):
        h = rep["peers"]["hpipm"][kind]
        assert set(h["solve_ms"]) >= stat_keys and set(h["iterations"]) >= stat_keys
        assert set(h["ours"]["solve_ms"]) >= stat_keys
        assert h["instances"] > 0 and sum(h["statuses"].values()) == h["instances"]
        assert h["failures"] == h["instances"] - h["statuses"].get("solved", 0)
        if h["statuses"].get("solved"):  # the peer's failures are measured, not forbidden
            assert h["u0_max_abs_diff"] < 1e-4
        d = rep["peers"]["do_mpc"][kind]
        assert set(d["step_ms"]) >= stat_keys and set(d["iterations"]) >= stat_keys and d["steps"] > 0
        for key in (f"ratio_ours_hpipm_{kind}_solve_p50", f"ratio_ours_do_mpc_{kind}_step_p50"):
            assert rep[key] > 0
        prof = rep["profile"][kind]
        assert set(prof) == {"shift", "linearize", "discretize", "assemble", "solve", "unpack", "other", "step",
                             "step_cpu"}
        assert 0 < prof["step_cpu"] <= prof["step"] + 1e-3
        assert all(prof[k] > 0 for k in ("linearize", "discretize", "assemble", "solve"))
    assert "peers (ms)" in proc.stdout and "step phases" in proc.stdout

