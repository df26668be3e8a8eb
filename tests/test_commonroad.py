"""CommonRoad in and out, and the commonroad-std plant (docs/design.md, "CommonRoad").

The fit is checked on a known arc without commonroad-io; everything else needs the
``commonroad`` extra and skips without it.
"""

from __future__ import annotations

import math
import pathlib
import warnings
from dataclasses import replace

import numpy as np
import pytest

from cmpc.physics.path import Arc, Clothoid, Path, Straight
from cmpc.physics.road import Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import PlantOptions, VehicleParams
from cmpc.scenarios import ScenarioError, load, loads
from cmpc.scenarios.centerline import fit_centerline

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "src" / "cmpc" / "scenarios" / "builtin" / "commonroad"
TURN = SHIPPED / "ZAM_CmpcTurn-1_1_T-1.xml"
PARKED = SHIPPED / "ZAM_CmpcParked-1_1_T-1.xml"


def _commonroad():
    return pytest.importorskip("commonroad", reason="needs commonroad-io (the commonroad extra)")


def _vehiclemodels():
    return pytest.importorskip("vehiclemodels", reason="needs commonroad-vehicle-models (the commonroad extra)")


def _read(path, **kw):
    from cmpc.scenarios.commonroad import read_commonroad

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_commonroad(path, **kw)


# ------------------------------------------------------------------------------ the fit (no commonroad)
def test_fit_of_an_arc_has_its_curvature():
    """A 90 deg arc of radius 20 m, vertices every 2 m: curvature 1/R within 1 %."""
    R = 20.0
    t = np.linspace(0.0, math.pi / 2, 17)  # 2 m chords, as lanelet files have
    pts = np.column_stack([R * np.sin(t), R * (1 - np.cos(t))])
    path, err = fit_centerline(pts)
    # the chords lie inside the arc by up to R (1 - cos(theta / 2)) = 2.4 cm; the fit passes
    # between the vertices and the chords
    assert err < R * (1 - math.cos(math.pi / 64))
    s = np.linspace(0.1 * path.length, 0.9 * path.length, 50)
    np.testing.assert_allclose(path.curvature(s), 1 / R, rtol=0.01)
    assert abs(path.length - R * math.pi / 2) < 0.05


def test_fit_is_curvature_continuous_across_a_straight_into_an_arc():
    ref = Path([Straight(30.0), Arc(15.0, math.pi / 2), Straight(30.0)])
    s = np.linspace(0.0, ref.length, 200)
    x, y = ref.position(s)
    path, err = fit_centerline(np.column_stack([x, y]))
    assert err < 0.05  # the curvature step cannot be followed exactly by a continuous one
    for a, b in zip(path.segments[:-1], path.segments[1:]):
        assert a.kappa_end == pytest.approx(b.kappa_start, abs=1e-12)
    assert all(isinstance(seg, (Straight, Arc, Clothoid)) for seg in path.segments)
    # largest curvature jump between neighbouring points 0.25 m apart: none (continuous)
    k = path.curvature(np.linspace(0, path.length, 2000))
    assert np.max(np.abs(np.diff(k))) < 0.005


@pytest.mark.parametrize("points, match", [
    (np.zeros((1, 2)), "n >= 2"),
    (np.array([[0.0, 0.0], [np.nan, 1.0]]), "finite"),
    (np.array([[0.0, 0.0], [1.0, 0.0]]), "shorter than"),
])
def test_fit_rejects_bad_polylines(points, match):
    with pytest.raises(ValueError, match=match):
        fit_centerline(points)


# ------------------------------------------------------------------------------ the import
def test_shipped_parked_car_narrows_the_road_and_dynamic_obstacles_are_reported():
    _commonroad()
    from cmpc.scenarios.commonroad import DynamicObstaclesNotUsed, read_commonroad

    with pytest.warns(DynamicObstaclesNotUsed, match=r"\[103\]"):
        sc = read_commonroad(PARKED)
    cr = sc.commonroad
    assert cr.scenario_id == "ZAM_CmpcParked-1_1_T-1" and cr.planning_problem_id == 1
    assert cr.static_obstacles == (102,) and cr.dynamic_obstacles_not_used == (103,)
    edges = sc.road.edges
    # two 3.5 m lanes, the car on the right one: edges -1.75 and 5.25 m
    assert edges.left == pytest.approx(5.25) and edges.right == pytest.approx(-1.75)
    # the parked car (x 57.75..62.25, |y| <= 0.9; the path starts at x = 2) with the clearance
    # of the axle distances plus 1 m, plus one long horizon stage (0.3 s) at 8 m/s: the right
    # edge moves to its left side
    car = VehicleParams()
    s_lo, s_hi = 55.75 - car.a - 1.0 - 2.4, 60.25 + car.b + 1.0 + 2.4
    assert float(edges.right_at(s_lo + 0.01)) == pytest.approx(0.9)
    assert float(edges.right_at(s_hi - 0.01)) == pytest.approx(0.9)
    assert float(edges.right_at(s_lo - 0.01)) == pytest.approx(-1.75)
    assert float(edges.right_at(s_hi + 0.01)) == pytest.approx(-1.75)
    assert sc.speed.ux == pytest.approx(8.0)  # the goal's 7-9 m/s
    assert sc.sim.ux0 == pytest.approx(8.0)


def test_shipped_turn_follows_the_route_and_widens_over_the_adjacent_lane():
    _commonroad()
    sc = _read(TURN)
    cr = sc.commonroad
    assert cr.lanelets == (1, 2, 3) and cr.fit_max_error_m < 0.05
    path = sc.road.path
    assert path.length == pytest.approx(38.0 + 20.0 * math.pi / 2 + 40.0, abs=0.1)
    # the heading turns by 90 deg
    assert float(path.heading(path.length) - path.heading(0.0)) == pytest.approx(math.pi / 2, abs=1e-3)
    s = np.linspace(0, path.length, 300)
    assert np.all(np.abs(sc.road.edges.left_at(s) - 5.25) < 0.05)
    assert np.all(np.abs(sc.road.edges.right_at(s) + 1.75) < 0.05)
    own = _read(TURN, adjacent_lanes=False).road.edges
    assert np.all(np.abs(own.left_at(s) - 1.75) < 0.05)


def test_converted_file_reads_back_to_the_same_scenario(tmp_path, capsys):
    _commonroad()
    from cmpc.cli import main

    out = tmp_path / "parked.toml"
    assert main(["convert", str(PARKED), "--out", str(out), "--mu", "0.5", "--contingency-mu", "0.2", "0.1"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "1 dynamic obstacle(s) not used" in err and "[103]" in err
    text = out.read_text()
    assert "dynamic_obstacles_not_used = [103]" in text
    back = load(out)
    direct = _read(PARKED, mu=0.5, contingency_mu=(0.2, 0.1))
    assert back == direct
    assert main(["convert", str(PARKED), "--out", str(out)]) == 2  # exists, no --force


def _write_variant(tmp_path, edit, name="variant.xml"):
    """The shipped parked-car file with ``edit(scenario, planning_problem_set)`` applied, written anew."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        OverwriteExistingFile,
    )
    from commonroad.common.util import FileFormat

    scenario, pps = CommonRoadFileReader(str(PARKED)).open()
    scenario, pps = edit(scenario, pps)
    out = tmp_path / name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        CommonRoadFileWriter(scenario, pps, author="cmpc tests", affiliation="cmpc", source="test",
                             tags=set(), file_format=FileFormat.XML).write_to_file(str(out), OverwriteExistingFile.ALWAYS)
    return out


def test_bad_commonroad_files_get_clear_errors(tmp_path):
    _commonroad()
    import shapely
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import (
        RectObstacleShape,
    )
    from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.state import CustomState, InitialState

    with pytest.raises(ScenarioError, match="no such file"):
        _read(tmp_path / "missing.xml")
    other = tmp_path / "other.xml"
    other.write_text('<?xml version="1.0"?>\n<osm version="0.6"></osm>\n')
    with pytest.raises(ScenarioError, match=r"other\.xml: not a CommonRoad file"):
        _read(other)
    broken = tmp_path / "broken.xml"
    broken.write_text('<?xml version="1.0"?>\n<commonRoad><lanelet id="x">')
    with pytest.raises(ScenarioError, match="not a readable CommonRoad scenario"):
        _read(broken)

    def no_problem(sc, pps):
        return sc, PlanningProblemSet([])

    with pytest.raises(ScenarioError, match="has no planning problem"):
        _read(_write_variant(tmp_path, no_problem))
    with pytest.raises(ScenarioError, match="has no planning problem 7; it has \\[1\\]"):
        _read(PARKED, planning_problem_id=7)

    def off_road(sc, pps):
        pps.planning_problem_dict[1].initial_state.position = np.array([2.0, 30.0])
        return sc, pps

    with pytest.raises(ScenarioError, match=r"initial position \(2, 30\) is on no lanelet"):
        _read(_write_variant(tmp_path, off_road))

    def backwards(sc, pps):
        pps.planning_problem_dict[1].initial_state.orientation = math.pi
        return sc, pps

    with pytest.raises(ScenarioError, match="against lanelet 1's direction"):
        _read(_write_variant(tmp_path, backwards))

    def off_map(sc, pps):
        goal = CustomState(time_step=pps.planning_problem_dict[1].goal.state_list[0].time_step,
                           position=RectOccupancy(shapely.Point(60.0, 40.0), 5.0, 5.0, 0.0))
        pps.planning_problem_dict[1].goal = GoalRegion([goal])
        return sc, pps

    with pytest.raises(ScenarioError, match="the goal's position lies on no lanelet"):
        _read(_write_variant(tmp_path, off_map))

    def behind(sc, pps):  # on the road, but behind the start: no successor leads there
        goal = CustomState(time_step=pps.planning_problem_dict[1].goal.state_list[0].time_step,
                           position=RectOccupancy(shapely.Point(60.0, 0.0), 3.0, 5.0, 0.0))
        pps.planning_problem_dict[1].goal = GoalRegion([goal])
        pps.planning_problem_dict[1].initial_state.position = np.array([80.0, 0.0])
        return sc, pps

    with pytest.raises(ScenarioError, match=r"the goal lies behind the initial position along the route \(lanelets \[1\]\)"):
        _read(_write_variant(tmp_path, behind))

    def blocked(sc, pps):
        wall = StaticObstacle(sc.generate_object_id(), ObstacleType.CONSTRUCTION_ZONE,
                              RectObstacleShape(width=6.6, length=2.0),
                              InitialState(position=np.array([90.0, 1.75]), orientation=0.0, time_step=0))
        sc.add_objects(wall)
        return sc, pps

    with pytest.raises(ScenarioError, match=r"static obstacle \d+ leaves 0.20 m of road beside it"):
        _read(_write_variant(tmp_path, blocked))


def test_cli_rejects_convert_of_a_toml_file(tmp_path, capsys):
    from cmpc.cli import main

    assert main(["convert", "ice_turn.toml", "--out", str(tmp_path / "x.toml")]) == 2
    assert "reads CommonRoad files" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the std plant
def _straight_road(mu: float) -> Road:
    return Road(Path([Straight(1000.0)]), RoadEdges(500.0, -500.0), SurfaceMap(mu))


def test_plant_model_is_checked():
    with pytest.raises(ValueError, match="PlantOptions.model must be one of"):
        PlantOptions(model="st")
    with pytest.raises(ValueError, match="commonroad_vehicle must be 1, 2 or 3"):
        PlantOptions(model="commonroad-std", commonroad_vehicle=4)
    from cmpc.scenarios import dumps

    doc = dumps(replace(load("snow_turn"), plant=PlantOptions(model="commonroad-std")))
    assert 'model = "commonroad-std"' in doc
    assert loads(doc).plant.model == "commonroad-std"
    with pytest.raises(ScenarioError, match="plant"):
        loads(doc.replace('model = "commonroad-std"', 'model = "st"'))


def test_std_plant_agrees_with_cmpc_plant_in_a_gentle_turn():
    """5 m/s, 2 deg of steer on snow: both near the kinematic yaw rate V delta / L, within 5 %."""
    _vehiclemodels()
    from cmpc.sim.plant import Plant
    from cmpc.sim.std_plant import StdPlant

    v = VehicleParams()
    road = _straight_road(0.25)
    delta = math.radians(2.0)
    r = {}
    for cls in (Plant, StdPlant):
        plant = cls(v, road, ConstantSpeed(5.0), [0, 0, 0, 5, 0, 0])
        for i in range(2500):  # 5 s; the steer ramps in over 0.2 s
            plant.step(delta * min(1.0, (i + 1) / 100), 2e-3)
        r[cls.__name__] = plant.state
    kinematic = 5.0 * delta / v.wheelbase
    for state in r.values():
        assert state[5] == pytest.approx(kinematic, rel=0.05)
        assert state[3] == pytest.approx(5.0, abs=0.02)  # the speed law holds the speed
    assert r["StdPlant"][5] == pytest.approx(r["Plant"][5], rel=0.05)


def test_std_friction_scaling_sets_the_peak_and_the_saturated_lateral_acceleration():
    _vehiclemodels()
    from vehiclemodels.utils import tire_model

    from cmpc.sim.std_plant import StdPlant

    v = VehicleParams()
    ay = {}
    for mu in (0.1, 0.25, 0.5):
        plant = StdPlant(v, _straight_road(mu), ConstantSpeed(8.0), [0, 0, 0, 8, 0, 0])
        tire = plant.model_params(mu).tire
        alpha = np.radians(np.linspace(0.05, 20.0, 400))
        peak = max(abs(tire_model.formula_lateral(-a, 0, 1e4, tire)[0]) for a in alpha)
        assert peak / 1e4 == pytest.approx(mu, rel=1e-3)  # pure-slip peak = mu F_z
        samples = []
        for i in range(2500):  # 15 deg of steer at 8 m/s: the front axle saturates
            plant.step(math.radians(15.0) * min(1.0, (i + 1) / 250), 2e-3)
            if i >= 2000:
                samples.append(plant.accelerations(0.0)[1])
        ay[mu] = float(np.mean(samples))
        # saturated: the lateral acceleration is set by the friction, a little below mu g
        assert 0.85 * mu * 9.81 < ay[mu] < 1.02 * mu * 9.81
    assert ay[0.5] / ay[0.1] == pytest.approx(5.0, rel=0.12)


# ------------------------------------------------------------------------------ slow: run and export
@pytest.mark.slow
@pytest.mark.parametrize("xml", [TURN, PARKED], ids=["turn", "parked"])
def test_shipped_scenarios_run_and_export_a_solution_that_reads_back(xml, tmp_path):
    _commonroad()
    from commonroad.common.solution import CommonRoadSolutionReader, VehicleModel

    from cmpc.cli import main

    sol = tmp_path / "solution.xml"
    out = tmp_path / "run"
    assert main(["run", str(xml), "--out", str(out), "--no-figures", "--commonroad-solution", str(sol)]) == 0
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    (run,) = metrics["runs"].values()
    assert run["completed"]
    assert metrics["commonroad"]["scenario_id"] == xml.stem
    solution = CommonRoadSolutionReader.open(str(sol))
    assert str(solution.scenario_id) == xml.stem
    (pps,) = solution.planning_problem_solutions
    assert pps.planning_problem_id == 1 and pps.vehicle_model is VehicleModel.ST
    states = pps.trajectory.state_list
    assert states[0].time_step == 0
    assert len(states) == pytest.approx(run["duration_s"] / 0.1, abs=2)
    sc = _read(xml)
    # the first state is the planning problem's initial one; the last is at the path's end
    np.testing.assert_allclose(states[0].position, [2.0, 0.0], atol=0.01)
    end = np.array(sc.road.path.position(sc.road.path.length)).ravel()
    assert np.hypot(*(states[-1].position - end)) < 1.0
    assert all(s.velocity > 3.0 for s in states)
    if xml == PARKED:  # past the parked car (x 57.75..62.25, |y| <= 0.9) with the body clear of it
        beside = [s for s in states if 57.0 < s.position[0] < 63.0]
        assert beside and min(s.position[1] for s in beside) > 0.9 + 0.9 - 0.1
    else:
        assert run["max_edge_excess_m"] == 0.0


@pytest.mark.slow
def test_std_plant_reference_experiments():
    """The paper's four experiments on commonroad-vehicle-models' std plant (README numbers).

    Measured on a shared 2-core AMD EPYC: ice DMPC leaves the road by 4.55 m, ice CMPC stays on
    it (0.00 m), snow both on it. The bounds are the issue's: DMPC >= 1 m off on ice, CMPC within
    0.3 m.
    """
    _vehiclemodels()
    from cmpc.sim.loop import simulate

    excess = {}
    for name in ("ice_turn", "snow_turn"):
        sc = load(name)
        sc = replace(sc, plant=replace(sc.plant, model="commonroad-std"))
        for ctrl in ("dmpc", "cmpc"):
            m = simulate(sc, ctrl).metrics
            assert m["completed"] and m["solver_failures"] == 0
            excess[name, ctrl] = m["max_edge_excess_m"]
    assert excess["ice_turn", "dmpc"] >= 1.0
    assert excess["ice_turn", "cmpc"] <= 0.3
    assert excess["snow_turn", "dmpc"] <= 0.3 and excess["snow_turn", "cmpc"] <= 0.3


def test_initial_time_step_is_kept_for_the_export(tmp_path):
    _commonroad()

    def later(sc, pps):
        pps.planning_problem_dict[1].initial_state.time_step = 5
        return sc, pps

    sc = _read(_write_variant(tmp_path, later))
    assert sc.commonroad.initial_time_step == 5
    from cmpc.report.commonroad import solution_ids
    from cmpc.scenarios import dumps

    assert solution_ids(sc) == ("ZAM_CmpcParked-1_1_T-1", 1, 0.1, 5)
    assert loads(dumps(sc)).commonroad.initial_time_step == 5
    # a scenario of cmpc's own gets an artificial id, planning problem 1, 0.1 s from step 0
    assert solution_ids(load("ice_turn")) == ("ZAM_IceTurn-1_1_T-1", 1, 0.1, 0)
