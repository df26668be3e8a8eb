"""The plant's RK4 step in C (cmpc.sim.plant_kernel, ``_plant.c``) against the numpy step it replaces.

The C step follows the numpy expressions term for term: equal within 1e-14 relative (a
transcendental function may differ from numpy's by an ulp), on states far outside a closed
loop's (slips past saturation, standstill, the kinematic floor, friction 0, both kinematics, the
friction circle, load transfer, sliding friction, drag), on every piece of a path with clothoids
and on its extensions; then a closed loop with either step.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import subprocess
import sys

import numpy as np
import pytest

from cmpc.mpc.controller import CMPCController
from cmpc.physics.path import Arc, Clothoid, Path, Straight
from cmpc.physics.road import Road
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import PlantOptions, VehicleParams
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim import plant as plant_module
from cmpc.sim import plant_kernel
from cmpc.sim.loop import simulate
from cmpc.sim.plant import Plant

needs_c = pytest.mark.skipif(not plant_kernel.available(),
                             reason="the C extension cmpc.sim._plant is not built (or CMPC_PURE_NUMPY is set)")

REL = 1e-14


def _rel_err(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b)), initial=0.0))


def _road() -> Road:
    """A path with every kind of piece: straight, clothoid in, arc, clothoid out (to a right turn), straight."""
    path = Path([Straight(30.0), Clothoid(20.0, 0.0, 0.05), Arc(20.0, 1.25), Clothoid(40.0, 0.05, -0.03),
                 Straight(10.0)])
    return dataclasses.replace(reference_turn(ice=True).road, path=path)


def _random_state(rng, length):
    return np.array([rng.uniform(-20.0, length + 20.0), rng.uniform(-25.0, 25.0), rng.uniform(-1.0, 1.0),
                     rng.choice([0.0, 0.2, rng.uniform(0.0, 30.0)]), rng.uniform(-4.0, 4.0),
                     rng.uniform(-2.0, 2.0)])


@needs_c
@pytest.mark.parametrize("circle, small, transfer", list(itertools.product([False, True], repeat=3)))
def test_the_c_step_is_the_numpy_step(circle, small, transfer):
    """Every option combination, 400 random states and inputs each, sliding friction and drag on half."""
    road = _road()
    rng = np.random.default_rng(7 + 4 * circle + 2 * small + transfer)
    knots = road.path.curvature_pieces()[0]
    worst = 0.0
    for ratio, drag in ((1.0, 0.0), (0.7, 0.4)):
        options = PlantOptions(friction_circle=circle, small_angle_kinematics=small, weight_transfer=transfer,
                               sliding_ratio=ratio)
        params = VehicleParams(drag_coeff=drag, rolling_resistance=120.0 * (drag > 0))
        plant = Plant(params, road, ConstantSpeed(10.0), [0.0] * 6, options=options)
        assert plant._kernel is not None
        for i in range(200):
            y0 = _random_state(rng, road.path.length)
            if i % 10 == 0:  # on a knot exactly: the lookup's right-continuity
                y0[0] = float(rng.choice(knots))
            delta = rng.uniform(-0.5, 0.5)
            forces = (rng.uniform(-9000.0, 5000.0), rng.uniform(-4000.0, 0.0) if circle else 0.0)
            mu_f, mu_r = rng.choice([0.0, 0.1, 0.3, 1.0]), rng.choice([0.1, 0.3, 1.0])
            dt = rng.choice([0.002, 0.02])
            got = plant._kernel.step(y0, delta, forces, mu_f, mu_r, dt)
            want = plant._step_numpy(y0, delta, forces, mu_f, mu_r, dt)
            for g, w in zip(got, want):
                assert np.all(np.isfinite(g))
                worst = max(worst, _rel_err(g, w))
    assert worst <= REL


@needs_c
def test_nan_propagates_as_in_numpy():
    road = _road()
    plant = Plant(VehicleParams(), road, ConstantSpeed(10.0), [0.0] * 6)
    for i in range(6):
        y0 = np.array([10.0, 0.5, 0.1, 8.0, 0.3, 0.2])
        y0[i] = np.nan
        with np.errstate(invalid="ignore"):
            got = plant._kernel.step(y0, 0.05, (100.0, 0.0), 0.5, 0.5, 0.002)
            want = plant._step_numpy(y0, 0.05, (100.0, 0.0), 0.5, 0.5, 0.002)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(np.isnan(g), np.isnan(w))


@needs_c
def test_wrong_arrays_are_errors_not_crashes():
    road = _road()
    plant = Plant(VehicleParams(), road, ConstantSpeed(10.0), [0.0] * 6)
    k = plant._kernel
    good = (np.zeros(6), k.u, k.prm, *k.tables, np.empty(12))
    with pytest.raises(ValueError, match="rk4: y0 has 5 entries, expected 6"):
        plant_kernel.rk4(np.zeros(5), *good[1:], k.flags)
    with pytest.raises(ValueError, match="rk4: out has 6 entries, expected 12"):
        plant_kernel.rk4(*good[:7], np.empty(6), k.flags)
    with pytest.raises(ValueError, match="rk4: k0 has"):
        plant_kernel.rk4(*good[:4], np.zeros(2), *good[5:], k.flags)
    with pytest.raises(TypeError, match="float64"):
        plant_kernel.rk4(np.zeros(6, dtype=np.float32), *good[1:], k.flags)
    with pytest.raises(TypeError):
        plant_kernel.rk4(*good[:7], np.empty(12), "flags")
    with pytest.raises(TypeError, match="rk4"):
        plant_kernel.rk4(*good)


def test_pure_numpy_environment_variable_turns_the_plant_kernel_off():
    env = dict(os.environ, CMPC_PURE_NUMPY="1")
    code = ("from cmpc.sim import plant_kernel; from cmpc.scenarios.scenario import reference_turn; "
            "from cmpc.sim.plant import Plant; s = reference_turn(ice=False); "
            "print(plant_kernel.available(), Plant(s.vehicle, s.road, s.speed, [0.0] * 6)._kernel)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False None"


@needs_c
@pytest.mark.slow
def test_a_closed_loop_is_the_same_with_either_step(monkeypatch):
    """6 s of CMPC on the iced turn, into the turn: the same commands and states.

    An ulp in a plant step moves the state by about 1e-16; through the controller's QP, flat in
    its later contingency inputs, a last-ulp difference can move a command by up to the solver's
    tolerance (as for the control step's kernels, tests/test_step_kernels.py): 1e-6 rad bounds the
    commands, 1e-6 relative the states.
    """
    sc = reference_turn(ice=True)
    sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=6.0, plan_every=0))

    def run():
        ctrl = CMPCController(sc.controller_config("cmpc"), sc.road, sc.speed, sc.vehicle)
        return simulate(sc, ctrl)

    with_c = run()
    monkeypatch.setattr(plant_module, "_rk4_kernel", None)
    with_numpy = run()
    assert with_c.state.shape == with_numpy.state.shape
    assert with_c.t_ctrl.size == with_numpy.t_ctrl.size > 250
    np.testing.assert_allclose(with_c.delta_cmd, with_numpy.delta_cmd, rtol=0, atol=1e-6)
    assert _rel_err(with_c.state, with_numpy.state) < 1e-6
