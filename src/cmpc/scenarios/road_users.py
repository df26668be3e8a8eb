"""The other road users of a scenario file: ``[[pedestrians]]`` and ``[lead]``.

Each table takes the fields of its dataclass in :mod:`cmpc.config.actors` (the plant's truth;
the controller sees them only as a car would, docs/design.md, "Road users and the closed
loop")::

    [[pedestrians]]          # one table per pedestrian
    s = 40.0                 # progress of its crossing line [m]         (required)
    e_start = -4.0           # where it stands [m]                       (required)
    e_end = 4.0              # where its crossing ends [m]               (required)
    speed = 1.5              # walking speed [m/s]
    t_cross = 2.4            # when it starts walking [s]; absent: it never does
    size = 0.6               # side of its square footprint [m]

    [lead]                   # the car ahead on the path
    gap0 = 20.0              # initial bumper-to-bumper gap [m]          (required)
    ux0 = 10.0               # its speed until it brakes [m/s]           (required)
    t_brake = 4.0            # when it brakes [s]; absent: never
    decel = 6.0              # its deceleration until it stops [m/s^2]
    length = 4.5             # [m]
"""

from __future__ import annotations

from typing import Any

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.scenarios.document import Doc
from cmpc.scenarios.fields import read_record, record_entries, record_keys
from cmpc.scenarios.tables import Table

__all__ = [
    "PEDESTRIAN_REQUIRED",
    "LEAD_REQUIRED",
    "PEDESTRIAN_KEYS",
    "LEAD_KEYS",
    "MAX_PEDESTRIANS",
    "read_pedestrians",
    "read_lead",
    "pedestrian_entries",
    "lead_entries",
]

PEDESTRIAN_REQUIRED = ("s", "e_start", "e_end")
LEAD_REQUIRED = ("gap0", "ux0")
PEDESTRIAN_KEYS = record_keys(Pedestrian, PEDESTRIAN_REQUIRED)
LEAD_KEYS = record_keys(LeadVehicle, LEAD_REQUIRED)
MAX_PEDESTRIANS = 1000  # the plant checks each one every control step


def read_pedestrians(doc: Doc, top: Table) -> tuple[Pedestrian, ...]:
    """The optional ``[[pedestrians]]`` tables.

    Parameters
    ----------
    doc : Doc
        The document.
    top : Table
        The document's top level.
    """
    tables = top.tables("pedestrians", PEDESTRIAN_KEYS)
    if len(tables) > MAX_PEDESTRIANS:
        doc.fail(top.at("pedestrians"), f"at most {MAX_PEDESTRIANS} pedestrians, got {len(tables)}")
    return tuple(read_record(doc, t, Pedestrian, PEDESTRIAN_REQUIRED) for t in tables)


def read_lead(doc: Doc, top: Table) -> LeadVehicle | None:
    """The optional ``[lead]`` table.

    Parameters
    ----------
    doc : Doc
        The document.
    top : Table
        The document's top level.
    """
    t = top.table("lead", LEAD_KEYS)
    return None if t is None else read_record(doc, t, LeadVehicle, LEAD_REQUIRED)


def pedestrian_entries(p: Pedestrian) -> dict[str, Any]:
    """The keys of one ``[[pedestrians]]`` table (required ones, then those off their default).

    Parameters
    ----------
    p : Pedestrian
        The pedestrian.
    """
    return record_entries(p, PEDESTRIAN_REQUIRED)


def lead_entries(lead: LeadVehicle) -> dict[str, Any]:
    """The keys of the ``[lead]`` table (required ones, then those off their default).

    Parameters
    ----------
    lead : LeadVehicle
        The lead vehicle.
    """
    return record_entries(lead, LEAD_REQUIRED)
