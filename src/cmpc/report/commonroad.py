"""A closed-loop run as a CommonRoad trajectory and solution file (docs/design.md, "CommonRoad").

The plant's log (path coordinates at the plant rate) is sampled at the CommonRoad scenario's
time step and mapped to the global frame: position of the centre of gravity, orientation,
speed ``sqrt(ux^2 + uy^2)``, slip angle ``atan2(uy, ux)``, yaw rate and the applied steer, i.e.
the states of CommonRoad's single-track model (``VehicleModel.ST``, whose position is the centre
of gravity). The solution names the scenario and planning problem the run was imported from;
a scenario cmpc wrote itself gets the id ``ZAM_<name>-1_1_T-1`` and planning problem 1.

commonroad-io is imported when a solution is made, not with this module.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np

from cmpc.files import write_atomic
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = ["commonroad_trajectory", "commonroad_solution", "write_commonroad_solution", "DEFAULT_TIME_STEP",
           "solution_ids"]

DEFAULT_TIME_STEP = 0.1  # [s] sampling of the export of a scenario that did not come from CommonRoad
_COST_FUNCTION = "WX1"  # a cost function every CommonRoad evaluation of ST solutions accepts
_VEHICLE_TYPES = {1: "FORD_ESCORT", 2: "BMW_320i", 3: "VW_VANAGON"}


def solution_ids(scenario: Scenario) -> tuple[str, int, float, int]:
    """``(scenario id, planning problem id, time step [s], initial time step)`` of the export.

    Parameters
    ----------
    scenario : Scenario
    """
    cr = scenario.commonroad
    if cr is not None:
        return cr.scenario_id, cr.planning_problem_id, cr.time_step, cr.initial_time_step
    name = re.sub(r"[^A-Za-z0-9]", "", scenario.name.title()) or "Cmpc"
    return f"ZAM_{name}-1_1_T-1", 1, DEFAULT_TIME_STEP, 0


def _samples(result: SimResult, dt: float) -> np.ndarray:
    """Indices of the plant log nearest to the multiples of ``dt`` it covers."""
    t = np.asarray(result.t)
    n = int(math.floor(t[-1] / dt + 1e-9)) + 1
    return np.searchsorted(t, np.arange(n) * dt - 1e-9)


def commonroad_trajectory(result: SimResult, scenario: Scenario):
    """The run as a ``commonroad.scenario.trajectory.Trajectory`` of ``STState``.

    Parameters
    ----------
    result : SimResult
        A finished run (its non-finite tail, if the run diverged, is dropped).
    scenario : Scenario
        The scenario it ran (for the path and the time step).
    """
    from commonroad.scenario.state import STState
    from commonroad.scenario.trajectory import Trajectory

    _, _, dt, t0 = solution_ids(scenario)
    idx = _samples(result, dt)
    st = np.asarray(result.state)[idx]
    delta = np.asarray(result.delta)[idx]
    ok = np.all(np.isfinite(st), axis=1) & np.isfinite(delta)
    if not ok[0]:
        raise ValueError("the run's initial state is not finite; there is nothing to export")
    n = int(np.argmin(ok)) if not ok.all() else len(ok)
    st, delta = st[:n], delta[:n]
    x, y, psi = scenario.road.path.to_global(st[:, 0], st[:, 1], st[:, 2])
    ux, uy, r = st[:, 3], st[:, 4], st[:, 5]
    states = [
        STState(position=np.array([float(x[k]), float(y[k])]), steering_angle=float(delta[k]),
                velocity=float(math.hypot(ux[k], uy[k])), orientation=float(math.remainder(psi[k], math.tau)),
                yaw_rate=float(r[k]), slip_angle=float(math.atan2(uy[k], ux[k])), time_step=t0 + k)
        for k in range(n)
    ]
    return Trajectory(t0, states)


def commonroad_solution(result: SimResult, scenario: Scenario):
    """The run as a ``commonroad.common.solution.Solution`` (single-track model, ST states).

    Parameters
    ----------
    result : SimResult
    scenario : Scenario
        The vehicle type is ``[plant] commonroad_vehicle`` (BMW 320i by default).
    """
    from commonroad.common.common_scenario import ScenarioID
    from commonroad.common.solution import (
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )

    sid, pp, _, _ = solution_ids(scenario)
    trajectory = commonroad_trajectory(result, scenario)
    vehicle_type = VehicleType[_VEHICLE_TYPES[scenario.plant.commonroad_vehicle]]
    pps = PlanningProblemSolution(pp, VehicleModel.ST, vehicle_type, CostFunction[_COST_FUNCTION], trajectory)
    compute = float(np.sum(result.step_ms)) / 1e3 if len(result.step_ms) else None
    return Solution(ScenarioID.from_benchmark_id(sid, "2020a"), [pps], computation_time=compute)


def write_commonroad_solution(result: SimResult, scenario: Scenario, path: str | os.PathLike) -> None:
    """Write the run as a CommonRoad solution XML file (atomically).

    Parameters
    ----------
    result : SimResult
    scenario : Scenario
    path : str or path-like
        The file to write; CommonRoad's ``CommonRoadSolutionReader.open`` reads it back.
    """
    from commonroad.common.solution import CommonRoadSolutionWriter

    text = CommonRoadSolutionWriter(commonroad_solution(result, scenario)).dump()
    write_atomic(path, lambda f: f.write(text.encode("utf-8")))
