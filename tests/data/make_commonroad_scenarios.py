"""Write the CommonRoad scenarios cmpc ships, with commonroad-io (run it again after changing them).

    .venv/bin/python tests/data/make_commonroad_scenarios.py

Two small hand-made scenarios (country code ZAM, CommonRoad's code for artificial maps), written
to ``src/cmpc/scenarios/builtin/commonroad/``:

- ``ZAM_CmpcTurn-1_1_T-1.xml``: two lanes in the same direction (3.5 m each, a dashed line
  between them), a 40 m approach, a 90 deg left turn of centerline radius 20 m on the right lane,
  a 40 m exit. The car starts on the right lane at 5 m/s; the goal is the exit's last 10 m at
  4-6 m/s.
- ``ZAM_CmpcParked-1_1_T-1.xml``: the same two lanes on a 120 m straight, a car parked on the
  right lane 60 m ahead, and a faster car on the left lane far ahead (a dynamic obstacle, which
  cmpc reports as not used). The car starts on the right lane at 8 m/s; goal speed 7-9 m/s.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
import shapely
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
from commonroad.common.util import FileFormat, Interval
from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
from commonroad.planning.goal import GoalRegion
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
from commonroad.prediction.prediction import TrajectoryPrediction
from commonroad.scenario.lanelet import Lanelet, LaneletType, LineMarking
from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
from commonroad.scenario.scenario import Scenario, ScenarioID
from commonroad.scenario.state import CustomState, InitialState
from commonroad.scenario.trajectory import Trajectory

OUT = pathlib.Path(__file__).resolve().parents[2] / "src" / "cmpc" / "scenarios" / "builtin" / "commonroad"
LANE = 3.5  # [m] lane width
DT = 0.1  # [s] the scenarios' time step


def _offset(center: np.ndarray, heading: np.ndarray, e: float) -> np.ndarray:
    """The polyline ``e`` to the left of ``center`` (heading per vertex)."""
    return center + e * np.column_stack([-np.sin(heading), np.cos(heading)])


def _centerline(pieces: list[tuple[str, float, float]], step: float = 1.0):
    """Vertices and headings of straights ("S", length, 0) and arcs ("A", radius, angle), one list per piece."""
    x, y, psi = 0.0, 0.0, 0.0
    out = []
    for kind, a, b in pieces:
        if kind == "S":
            t = np.linspace(0.0, a, max(2, math.ceil(a / step) + 1))
            xs, ys, ps = x + t * math.cos(psi), y + t * math.sin(psi), np.full(t.shape, psi)
        else:
            t = np.linspace(0.0, a * b, max(2, math.ceil(a * b / step) + 1))
            ps = psi + t / a
            xs = x + a * (np.sin(ps) - math.sin(psi))
            ys = y - a * (np.cos(ps) - math.cos(psi))
        out.append((np.column_stack([xs, ys]), ps))
        x, y, psi = float(xs[-1]), float(ys[-1]), float(ps[-1])
    return out


def _two_lanes(pieces, first_id: int) -> list[Lanelet]:
    """Right lane (centerline = the pieces) and left lane, same direction, dashed between."""
    right_ids = [first_id + i for i in range(len(pieces))]
    left_ids = [first_id + 100 + i for i in range(len(pieces))]
    lanelets = []
    for i, (c, psi) in enumerate(_centerline(pieces)):
        for lane, ids, other, e in (("right", right_ids, left_ids, 0.0), ("left", left_ids, right_ids, LANE)):
            center = _offset(c, psi, e)
            lanelets.append(Lanelet(
                left_vertices=_offset(c, psi, e + LANE / 2),
                center_vertices=center,
                right_vertices=_offset(c, psi, e - LANE / 2),
                lanelet_id=ids[i],
                predecessor=[ids[i - 1]] if i > 0 else [],
                successor=[ids[i + 1]] if i + 1 < len(ids) else [],
                adjacent_left=other[i] if lane == "right" else None,
                adjacent_left_same_direction=True if lane == "right" else None,
                adjacent_right=other[i] if lane == "left" else None,
                adjacent_right_same_direction=True if lane == "left" else None,
                line_marking_left_vertices=LineMarking.DASHED if lane == "right" else LineMarking.SOLID,
                line_marking_right_vertices=LineMarking.SOLID if lane == "right" else LineMarking.DASHED,
                lanelet_type={LaneletType.URBAN},
            ))
    return lanelets


def _write(scenario: Scenario, problem: PlanningProblem, name: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    writer = CommonRoadFileWriter(scenario, PlanningProblemSet([problem]), author="cmpc developers",
                                  affiliation="cmpc", source="hand-made for cmpc's tests",
                                  tags=set(), file_format=FileFormat.XML)
    writer.write_to_file(str(OUT / name), OverwriteExistingFile.ALWAYS, check_validity=True)
    print("wrote", OUT / name)


def turn() -> None:
    """The two-lane left turn."""
    sid = ScenarioID(country_id="ZAM", map_name="CmpcTurn", map_id=1, configuration_id=1,
                     obstacle_behavior="T", prediction_id=1)
    scenario = Scenario(DT, scenario_id=sid)
    pieces = [("S", 40.0, 0.0), ("A", 20.0, math.pi / 2), ("S", 40.0, 0.0)]
    for lanelet in _two_lanes(pieces, 1):
        scenario.add_objects(lanelet)
    end = _centerline(pieces)[-1][0][-1]  # (x, y) of the exit's end
    goal = CustomState(time_step=Interval(0, 400), velocity=Interval(4.0, 6.0),
                       position=RectOccupancy(shapely.Point(*(end - np.array([0.0, 5.0]))), 3.0, 10.0, math.pi / 2))
    problem = PlanningProblem(1, InitialState(position=np.array([2.0, 0.0]), orientation=0.0, velocity=5.0,
                                              yaw_rate=0.0, slip_angle=0.0, time_step=0),
                              GoalRegion([goal]))
    _write(scenario, problem, f"{sid}.xml")


def parked() -> None:
    """The two-lane straight with a parked car on the right lane and a car ahead on the left."""
    sid = ScenarioID(country_id="ZAM", map_name="CmpcParked", map_id=1, configuration_id=1,
                     obstacle_behavior="T", prediction_id=1)
    scenario = Scenario(DT, scenario_id=sid)
    for lanelet in _two_lanes([("S", 120.0, 0.0)], 1):
        scenario.add_objects(lanelet)
    car = RectObstacleShape(width=1.8, length=4.5)
    scenario.add_objects(StaticObstacle(scenario.generate_object_id(), ObstacleType.PARKED_VEHICLE, car,
                                        InitialState(position=np.array([60.0, 0.0]), orientation=0.0,
                                                     time_step=0)))
    v = 15.0  # [m/s] the car ahead, on the left lane, faster than the ego car
    states = [CustomState(position=np.array([100.0 + v * DT * k, LANE]), orientation=0.0, velocity=v,
                          time_step=k) for k in range(1, 11)]
    scenario.add_objects(DynamicObstacle(
        scenario.generate_object_id(), ObstacleType.CAR, car,
        InitialState(position=np.array([100.0, LANE]), orientation=0.0, velocity=v, time_step=0),
        TrajectoryPrediction(Trajectory(1, states), car)))
    goal = CustomState(time_step=Interval(0, 400), velocity=Interval(7.0, 9.0),
                       position=RectOccupancy(shapely.Point(115.0, LANE / 2), 2 * LANE, 10.0, 0.0))
    problem = PlanningProblem(1, InitialState(position=np.array([2.0, 0.0]), orientation=0.0, velocity=8.0,
                                              yaw_rate=0.0, slip_angle=0.0, time_step=0),
                              GoalRegion([goal]))
    _write(scenario, problem, f"{sid}.xml")


if __name__ == "__main__":
    turn()
    parked()
