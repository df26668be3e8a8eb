"""Tests of the longitudinal step's speed work (docs/design.md, "The longitudinal step in C").

- The QP in the speed offset (``ux`` measured from the measured speed, ``SpeedOffset``) is the
  same QP: on closed-loop QPs of the iced turn, the untranslated statement and the translated one
  give the same plans (Clarabel at 1e-10), and the tree solver takes fewer iterations on it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cmpc.mpc.factory import make_controller
from cmpc.mpc.longitudinal.qp import V, SpeedOffset, _offset_speed
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate
from cmpc.solvers import BackendSettings, available_backends, make_backend

needs_riccati = pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built")


@pytest.fixture(scope="module")
def closed_loop():
    """Every tree QP of 8 s of the iced turn (its approach and the ice) with ``longitudinal = true`` (the real loop)."""
    sc = reference_turn(ice=True)
    cfg = dataclasses.replace(sc.controller_config("cmpc"), longitudinal=True)
    ctrl = make_controller(cfg, sc.road, sc.speed, sc.vehicle)
    trees = []
    tree = ctrl.qp.tree

    def keep(*args, **kwargs):
        out = tree(*args, **kwargs)
        trees.append(dataclasses.replace(out, **{f: getattr(out, f).copy() for f in ("c", "H", "h", "C", "lo", "hi", "x0")}))
        return out

    ctrl.qp.tree = keep
    simulate(dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=8.0, plan_every=0)), ctrl)
    return ctrl, trees


def _untranslated(tree):
    """The same QP with the speed variable in m/s again (offset 0)."""
    arrays = {f: getattr(tree, f).copy() for f in ("c", "h", "lo", "hi", "x0")}
    _offset_speed(tree.A, arrays["c"], tree.H, arrays["h"], tree.C, arrays["lo"], arrays["hi"], arrays["x0"],
                  -tree.context.ux)
    return dataclasses.replace(tree, context=None, **arrays)


def test_the_speed_offset_is_the_same_qp(closed_loop):
    """Same shared input, same optimal cost (less the translation's constant), same nominal plan.

    The later contingency inputs are nearly free (terminal cost only), so two solutions within
    the tolerances differ there (docs/design.md, warm start); the test holds what is unique.
    """
    if "clarabel" not in available_backends():
        pytest.skip("Clarabel is not installed")
    ctrl, trees = closed_loop
    settings = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)
    for tree in trees[::40]:
        assert isinstance(tree.context, SpeedOffset) and tree.context.ux > 1.0
        assert tree.x0[V["ux"]] == 0.0  # the root's speed is the offset itself
        plain = _untranslated(tree)
        sols, results = [], []
        for qp in (tree, plain):
            be = make_backend("clarabel", settings=settings)
            be.setup(qp.flat())
            res = be.solve()
            assert res.status.ok, res.message
            results.append(res)
            sols.append(ctrl.qp.unpack(res.z, qp))
        # The objectives differ by a constant: the same point's cost in both statements.
        w = plain.to_tree(results[1].z)
        w[..., V["ux"]] -= tree.context.ux
        constant = tree.objective(tree.to_flat(w)) - plain.objective(results[1].z)
        gap = results[0].objective - results[1].objective - constant
        assert abs(gap) <= 1e-7 * max(1.0, abs(results[1].objective)), gap
        a, b = sols
        assert abs(a["delta"][0, 0] - b["delta"][0, 0]) < 1e-5  # [rad]; some QPs are flat in u0 too
        assert abs(a["fx"][0, 0] - b["fx"][0, 0]) < 5.0  # [N] (3e-4 m g): flat within the jerk window
        np.testing.assert_allclose(a["x"][0], b["x"][0], atol=1e-3)  # the nominal plan


@needs_riccati
def test_the_speed_offset_saves_interior_point_iterations(closed_loop):
    """Started at zero, the solver starts at the car's own speed rather than at rest."""
    _, trees = closed_loop
    counts = {True: [], False: []}
    for tree in trees[::4]:
        for translated, qp in ((True, tree), (False, _untranslated(tree))):
            be = make_backend("riccati")
            be.setup(qp)
            res = be.solve()
            assert res.status.ok
            counts[translated].append(res.iterations)
    # Measured on this loop: 19.0 against 20.6 on average (every QP), 19 against 20 at the median.
    assert np.mean(counts[True]) <= np.mean(counts[False]) - 1.0, counts
