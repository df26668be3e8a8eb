"""Writing a scenario as TOML: :func:`dumps`, the inverse of :func:`cmpc.scenarios.loads`.

Only what differs from the defaults is written for the optional tables; angles are written in
degrees where that reads back exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from cmpc.config.controller import Hold, Horizon
from cmpc.config.faults import FaultConfig
from cmpc.physics.road import EdgeOverride
from cmpc.physics.path import Arc, Straight
from cmpc.physics.speed import ConstantSpeed
from cmpc.scenarios.contingencies import contingency_entries
from cmpc.scenarios.document import format_key, toml_scalar, toml_string, toml_value
from cmpc.scenarios.fields import Field
from cmpc.scenarios.scenario import Scenario
from cmpc.scenarios.sections import (
    COMMONROAD_ID_LISTS,
    FAULT_KEYS,
    CONTROLLER_FIELDS,
    PLANT_FIELDS,
    SETTINGS_FIELDS,
    ESTIMATOR_FIELDS,
    SIM_FIELDS,
    SPEED_PLANNING_FIELDS,
    VEHICLE_FIELDS,
    WEIGHTS_FIELDS,
)
from cmpc.scenarios.road_users import lead_entries, pedestrian_entries
from cmpc.solvers.registry import DEFAULT_BACKEND
from cmpc.solvers.settings import default_settings

__all__ = ["dumps"]


def _angle_entry(key: str, rad: float) -> tuple[str, float]:
    """``(key_deg, degrees)`` if that reads back to exactly ``rad``, else ``(key, rad)``."""
    deg = math.degrees(rad)
    return (f"{key}_deg", deg) if math.radians(deg) == rad else (key, rad)


def _changed(obj: Any, fields: Sequence[Field], default: Any = None) -> dict[str, Any]:
    """File entries for the fields of ``obj`` that differ from ``default`` (None: the dataclass
    defaults, ``type(obj)()``).

    A field with a degree alias is written in degrees when that reads back exactly.
    """
    if default is None:
        default = type(obj)()
    aliases = {f.field: f for f in fields if f.scale != 1.0}
    out: dict[str, Any] = {}
    for f in fields:
        if f.scale != 1.0:
            continue
        value = getattr(obj, f.field)
        if value is None or value == getattr(default, f.field):
            continue
        alias = aliases.get(f.field)
        if alias is not None and (value / alias.scale) * alias.scale == value:
            out[alias.key] = value / alias.scale
        else:
            out[f.key] = value
    return out


def _horizon_entries(h: Horizon) -> dict[str, Any]:
    if h == Horizon.two_rate():
        return {}
    n = h.n
    n_short = 0
    while n_short < n and h.holds[n_short] is Hold.ZOH and h.dts[n_short] == h.dts[0]:
        n_short += 1
    kwargs: dict[str, Any] = {"n_short": n_short, "n_long": n - n_short}
    if n_short:
        kwargs["dt_short"] = h.dts[0]
    if n - n_short:
        kwargs["dt_long"] = h.dts[n_short]
        kwargs["long_hold"] = h.holds[n_short]
    if Horizon.two_rate(**kwargs) != h:
        raise ValueError("the controller's horizon is not of the two-rate form; it cannot be written")
    if kwargs.get("long_hold") is Hold.FOH:
        del kwargs["long_hold"]
    return kwargs


def _override_entries(ov: EdgeOverride) -> dict[str, Any]:
    out: dict[str, Any] = {"s_start": ov.s_start, "s_end": ov.s_end}
    if ov.left is not None:
        out["left"] = ov.left
    if ov.right is not None:
        out["right"] = ov.right
    return out


def dumps(scenario: Scenario) -> str:
    """The TOML text of a scenario; ``loads(dumps(sc))`` gives back an equal scenario.

    Only what differs from the defaults is written for the optional tables.

    Parameters
    ----------
    scenario : Scenario
        The scenario to write.

    Raises
    ------
    ValueError
        If the scenario uses something the file format cannot express (a non-constant speed
        profile, a horizon not of the two-rate form, contingency edges that are not the road's
        edges plus overrides).
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"dumps() needs a Scenario, got {type(scenario).__name__}")
    road, ctrl = scenario.road, scenario.controller
    if not isinstance(scenario.speed, ConstantSpeed):
        raise ValueError(f"only a constant speed can be written, got {type(scenario.speed).__name__}")
    lines = [f"name = {toml_string(scenario.name)}", "", "[road]", "segments = ["]
    for seg in road.path.segments:
        if isinstance(seg, Straight):
            entry: dict[str, Any] = {"straight": seg.length}
        elif isinstance(seg, Arc):
            key, angle = _angle_entry("angle", seg.angle)
            entry = {"arc_radius": seg.radius, key: angle}
        else:
            entry = {"clothoid": seg.length, "kappa_start": seg.kappa_start, "kappa_end": seg.kappa_end}
        lines.append(f"    {toml_value(entry)},")
    lines += [
        "]",
        f"left_edge = {toml_scalar(road.edges.left)}",
        f"right_edge = {toml_scalar(road.edges.right)}",
    ]
    path = road.path
    if path.x0 or path.y0 or path.heading0:
        key, heading = _angle_entry("heading0", path.heading0)
        lines += [
            f"x0 = {toml_scalar(path.x0)}",
            f"y0 = {toml_scalar(path.y0)}",
            f"{key} = {toml_scalar(heading)}",
        ]

    def table(header: str, entries: dict[str, Any], *, always: bool = False,
              array: bool = False) -> None:
        if entries or always:
            lines.extend(["", f"[[{header}]]" if array else f"[{header}]"])
            lines.extend(f"{format_key(k)} = {toml_value(v)}" for k, v in entries.items())

    for ov in road.edges.overrides:
        table("road.edge_overrides", _override_entries(ov), array=True)
    table("surface", {"mu": road.surface.mu}, always=True)
    for p in road.surface.patches:
        entries = {"mu": p.mu, "s_start": p.s_start, "s_end": p.s_end}
        if p.e_min != -math.inf:
            entries["e_min"] = p.e_min
        if p.e_max != math.inf:
            entries["e_max"] = p.e_max
        table("surface.patches", entries, array=True)
    table("speed", {"ux": float(scenario.speed.ux)}, always=True)

    # The compact form while every contingency is a friction one, the table form otherwise.
    tabled = any(c.kind != "friction" for c in ctrl.contingencies)
    entries = {"nominal_mu": ctrl.nominal_mu}
    if not tabled:
        entries["contingency_mu"] = [c.mu for c in ctrl.contingencies]
    if not tabled and any(c.name for c in ctrl.contingencies):
        entries["contingency_names"] = [c.name for c in ctrl.contingencies]
    if ctrl.contingency_probability is not None:
        entries["contingency_probability"] = list(ctrl.contingency_probability)
    if ctrl.backend != DEFAULT_BACKEND:
        entries["backend"] = ctrl.backend
    entries.update(_changed(ctrl, CONTROLLER_FIELDS))
    table("controller", entries, always=True)
    table("controller.weights", _changed(ctrl.weights, WEIGHTS_FIELDS))
    table("controller.horizon", _horizon_entries(ctrl.horizon))
    # relative to the backend's own defaults, which the reader starts from
    table("controller.backend_settings", _changed(ctrl.backend_settings, SETTINGS_FIELDS, default_settings(ctrl.backend)))
    table("controller.estimator", _changed(ctrl.estimator, ESTIMATOR_FIELDS))
    table("controller.speed_planning", _changed(ctrl.speed_planning, SPEED_PLANNING_FIELDS))
    base = road.edges
    for i, c in enumerate(ctrl.contingencies):
        if tabled:
            table("controller.contingencies", contingency_entries(c), array=True)
        if c.edges is None:
            continue
        n = len(base.overrides)
        own = (c.edges.left, c.edges.right, c.edges.overrides[:n])
        if own != (base.left, base.right, base.overrides):
            raise ValueError(f"contingency {i}'s edges are not the road's edges plus overrides; "
                             "they cannot be written")
        for ov in c.edges.overrides[n:]:
            if tabled:
                table("controller.contingencies.edge_overrides", _override_entries(ov), array=True)
            else:
                table("controller.contingency_edges", {"index": i, **_override_entries(ov)}, array=True)
    table("vehicle", _changed(scenario.vehicle, VEHICLE_FIELDS))
    table("plant", _changed(scenario.plant, PLANT_FIELDS))
    table("simulation", _changed(scenario.sim, SIM_FIELDS))
    no_faults = FaultConfig()
    table("faults", {k: list(v) if isinstance(v, tuple) else v for k in FAULT_KEYS
                     if (v := getattr(scenario.faults, k)) != getattr(no_faults, k)})
    for p in scenario.pedestrians:
        table("pedestrians", pedestrian_entries(p), array=True)
    if scenario.lead is not None:
        table("lead", lead_entries(scenario.lead), always=True)
    cr = scenario.commonroad
    if cr is not None:
        entries = {k: getattr(cr, k) for k in ("scenario_id", "planning_problem_id", "time_step",
                                                "initial_time_step", "source")}
        entries.update({k: list(getattr(cr, k)) for k in COMMONROAD_ID_LISTS})
        entries["fit_max_error_m"] = cr.fit_max_error_m
        table("commonroad", entries)
    return "\n".join(lines) + "\n"
