"""The tree solver's bodies for the stages of its two QPs (``_treeqp.c``, ``solve_8_6_24_shaped``
and ``solve_5_4_13_shaped``).

At the longitudinal sizes (nx 8, nu 6, nc 24), where A acts on the first 6 states only and only
the first 2 inputs enter B, and at the steering-only sizes (nx 5, nu 4, nc 13), where A acts on
the first 4 states and only the first input enters B (``stage_shape``), the solver skips A's and
B's zeros, keeps H's nonzeros only, forms one node's barrier Hessian at a time and leaves out the
rows absent everywhere (docs/design.md, "The longitudinal step in C" and "Peers and the step
profile"). Each must give the generic body's numbers to the bit (the generic body runs for the
same QP with one more row, absent: a size no special body has), and the optimum of an
independent solver; data of those sizes without that shape goes to the sizes' full body.
"""

from __future__ import annotations

import numpy as np
import pytest
from qp_checks import assert_optimal
from test_treeqp import _flatten

from cmpc.solvers import REFERENCE_BACKEND, available_backends, make_backend

pytestmark = pytest.mark.skipif(
    "riccati" not in available_backends(), reason="the C extension cmpc.solvers._treeqp is not built"
)

# (nx, nu, nc, na, nbs): the longitudinal QP's stage and the steering-only QP's
LONG = (8, 6, 24, 6, 2)
STEER = (5, 4, 13, 4, 1)
SHAPES = pytest.mark.parametrize("dims", [LONG, STEER], ids=["longitudinal", "steering"])
NAMES = {LONG: "longitudinal", STEER: "steering"}


def _body(arrays):
    """The name of the body the solver runs for these arrays (``_treeqp.body``)."""
    from cmpc.solvers import _treeqp

    A, B, C = arrays[0], arrays[1], arrays[5]
    M, N, nx, _ = A.shape
    return _treeqp.body(M, N, nx, B.shape[3], C.shape[2], np.ascontiguousarray(A), np.ascontiguousarray(B))


def _absent(dims, trial=3):
    """Rows left absent everywhere: up to four of the middle rows."""
    nc = dims[2]
    return tuple(range(nc // 2 - 2, nc // 2 + 2))[: trial + 1]


def _shaped_tree(rng, M, N, dims=LONG, *, absent_rows=None, shaped=True, coupled=False):
    """A random strictly convex tree QP of the sizes ``dims``, feasible by construction, with
    the stage's zeros (unless ``shaped`` is False; ``coupled``: but for one entry of A, the last
    state in state 2 in the last stage of the last branch) and some rows absent everywhere."""
    NX, NU, NC, NA, NBS = dims
    absent_rows = _absent(dims) if absent_rows is None else absent_rows
    nw = NX + NU
    A = rng.normal(scale=0.5, size=(M, N, NX, NX))
    B = rng.normal(size=(M, N, NX, NU))
    if shaped:
        A[..., NA:, :] = 0.0
        A[..., :, NA:] = 0.0
        B[..., NBS:] = 0.0
        B[..., NA:, :NBS] = np.eye(NX - NA, NBS)  # the previous inputs carried as states
        if coupled:
            A[-1, -1, 2, NX - 1] = 0.4
    c = rng.normal(scale=0.1, size=(M, N, NX))
    c[..., NA:] = 0.0
    X = rng.normal(size=(M, N + 1, nw, nw))
    X[rng.uniform(size=X.shape) < 0.7] = 0.0  # a sparse H: the body keeps its nonzeros only
    H = 0.1 * np.einsum("mkab,mkcb->mkac", X, X) + 0.01 * np.eye(nw)
    h = rng.normal(size=(M, N + 1, nw))
    C = rng.normal(size=(M, N + 1, NC, nw))
    C[rng.uniform(size=C.shape) < 0.6] = 0.0  # rows of 1-14 entries
    C[:, 0] = 0.0
    C[0, 0, :, NX:] = rng.normal(size=(NC, NU))  # root rows on the shared input only
    x0 = rng.normal(scale=0.1, size=NX)
    w = np.zeros((M, N + 1, nw))
    w[:, 0, :NX] = x0
    w[:, :, NX:] = rng.normal(scale=0.3, size=(M, N + 1, NU))
    w[:, 0, NX:] = w[0, 0, NX:]
    for k in range(N):
        w[:, k + 1, :NX] = (np.einsum("mij,mj->mi", A[:, k], w[:, k, :NX])
                            + np.einsum("mij,mj->mi", B[:, k], w[:, k, NX:]) + c[:, k])
    rows = np.einsum("mkij,mkj->mki", C, w)
    lo = rows - rng.uniform(0.05, 1.0, size=rows.shape)
    hi = rows + rng.uniform(0.05, 1.0, size=rows.shape)
    lo[rng.uniform(size=lo.shape) < 0.3] = -np.inf
    hi[rng.uniform(size=hi.shape) < 0.3] = np.inf
    none = np.all(C == 0.0, axis=3)  # no row where C is zero
    lo[none], hi[none] = -np.inf, np.inf
    lo[:, :, list(absent_rows)], hi[:, :, list(absent_rows)] = -np.inf, np.inf
    return A, B, c, H, h, C, lo, hi, x0


def _assert_the_optimum(arrays, w, ref, nx, nu):
    """The tree solution ``w`` of ``arrays`` is the reference solver's optimum of the same QP, flat."""
    flat = _flatten(*arrays)
    ref.setup(flat)
    r = ref.solve()
    assert_optimal(flat, r)
    np.testing.assert_allclose(w[0, 0, nx:], r.z[:nu], atol=1e-6)
    z = np.concatenate([w[0, 0, nx:], w[:, 1:].reshape(-1)])
    assert flat.objective(z) == pytest.approx(r.objective, rel=1e-7, abs=1e-8)


def _one_more_absent_row(arrays):
    """The same QP with one more row, absent everywhere: the generic body solves it."""
    A, B, c, H, h, C, lo, hi, x0 = arrays
    pad = [(0, 0), (0, 0), (0, 1)]
    return (A, B, c, H, h, np.pad(C, pad + [(0, 0)]), np.pad(lo, pad, constant_values=-np.inf),
            np.pad(hi, pad, constant_values=np.inf), x0)


@SHAPES
@pytest.mark.parametrize("M, N", [(1, 5), (2, 6), (3, 4)])
def test_the_shaped_body_gives_the_generic_bodys_bits_and_the_optimum(M, N, dims, ref_settings):
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    NX, NU, NC = dims[:3]
    rng = np.random.default_rng(10 * M + N + NX)
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    for trial in range(3):
        absent = _absent(dims, trial)
        arrays = _shaped_tree(rng, M, N, dims, absent_rows=absent)
        assert _body(arrays) == f"{NAMES[dims]} shaped"
        assert _body(_one_more_absent_row(arrays)) == "generic"
        long_ = solve_tree_arrays(*arrays, tol=(1e-10, 1e-10, 1e-12))
        generic = solve_tree_arrays(*_one_more_absent_row(arrays), tol=(1e-10, 1e-10, 1e-12))
        assert long_.status in (0, 4) and long_.status == generic.status
        assert long_.iterations == generic.iterations
        assert (long_.res_p, long_.res_d, long_.mu) == (generic.res_p, generic.res_d, generic.mu)
        np.testing.assert_array_equal(long_.w, generic.w)
        np.testing.assert_array_equal(long_.pi, generic.pi)
        for a, b in ((long_.tl, generic.tl), (long_.tu, generic.tu), (long_.ll, generic.ll), (long_.lu, generic.lu)):
            np.testing.assert_array_equal(a, b[..., :NC])
            assert not np.any(b[..., NC])  # the absent row: no slack, no multiplier
        for row in absent:  # the rows left out: 0 in the outputs
            assert not np.any(long_.tl[..., row]) and not np.any(long_.ll[..., row])
        _assert_the_optimum(arrays, long_.w, ref, NX, NU)


@SHAPES
def test_the_shaped_body_takes_a_multiplier_start_of_every_row(dims):
    """The body that leaves out the rows absent everywhere reads a multiplier start in the full
    row layout: started from the generic body's solution it stays there, like the generic body."""
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    rng = np.random.default_rng(5)
    arrays = _shaped_tree(rng, 2, 5, dims)
    tol = (1e-10, 1e-10, 1e-12)
    cold = solve_tree_arrays(*arrays, tol=tol)
    assert cold.status == 0
    start = dict(w0=cold.w.copy(), duals0=(cold.pi.copy(), cold.ll.copy(), cold.lu.copy()), t_min=1e-2)
    long_ = solve_tree_arrays(*arrays, tol=tol, **start)
    wide = _one_more_absent_row(arrays)
    pad = lambda a: np.pad(a, [(0, 0), (0, 0), (0, 1)])
    generic = solve_tree_arrays(*wide, tol=tol, w0=start["w0"], duals0=(cold.pi.copy(), pad(cold.ll), pad(cold.lu)),
                                t_min=1e-2)
    assert long_.status == generic.status == 0
    assert long_.iterations == generic.iterations < cold.iterations
    np.testing.assert_array_equal(long_.w, generic.w)
    np.testing.assert_allclose(long_.w, cold.w, atol=1e-6)


@SHAPES
def test_data_of_the_shaped_sizes_without_their_shape_is_solved_too(dims, ref_settings):
    """A coupling the shaped body would drop (A acting on a copied input, a slack column of B)
    sends the QP to the full body of those sizes: still the optimum."""
    from cmpc.solvers.riccati_backend import solve_tree_arrays

    NX, NU = dims[:2]
    rng = np.random.default_rng(7)
    ref = make_backend(REFERENCE_BACKEND, settings=ref_settings)
    for shaped, coupled in ((False, False), (True, True)):
        arrays = _shaped_tree(rng, 2, 5, dims, shaped=shaped, coupled=coupled)
        assert _body(arrays) == f"{NAMES[dims]} full"
        sol = solve_tree_arrays(*arrays, tol=(1e-10, 1e-10, 1e-12))
        assert sol.status in (0, 4)
        _assert_the_optimum(arrays, sol.w, ref, NX, NU)


@pytest.mark.parametrize("kind", ["dmpc", "cmpc"])
def test_the_controllers_steering_qp_runs_the_steering_shaped_body(kind):
    """The contingency QP as :class:`cmpc.mpc.qp.ContingencyQP` states it has the steering stage's
    shape at every step of a closed loop's start (else it would be solved, slower, by the full body)."""
    from cmpc.mpc.factory import make_controller
    from cmpc.scenarios.scenario import reference_turn

    sc = reference_turn(ice=True)
    ctrl = make_controller(sc.controller_config(kind), sc.road, sc.speed, sc.vehicle)
    state = np.array([30.0, 0.2, 0.01, sc.speed.ux_des(30.0), 0.0, 0.0])
    for step in range(3):
        ctrl.step(state, 0.1 * step)
        tree = ctrl.qp._last
        assert _body((tree.A, tree.B, tree.c, tree.H, tree.h, tree.C)) == "steering shaped"
