"""The contingencies of a scenario file, in either of their two forms, and the edge overrides.

The compact form (the paper's friction contingencies; files written before obstacle
contingencies existed keep loading unchanged)::

    [controller]
    contingency_mu = [0.10]
    contingency_names = ["ice"]
    [[controller.contingency_edges]]      # index (0-based), s_start, s_end, left and/or right

The table form, one table per contingency, which can also carry an obstacle
(:class:`cmpc.config.longitudinal.PopOut`, :class:`cmpc.config.longitudinal.LeadBraking`;
both need ``[controller] longitudinal = true``)::

    [[controller.contingencies]]
    name = "pedestrian"
    mu = 0.9
    kind = "pop_out"                      # "friction" (default), "pop_out" or "lead_brakes"
    s_start = 38.7                        # pop_out: s_start, s_end, e_min, e_max [m] (required),
    s_end = 40.3                          #          t_active [s], clearance [m], speed [m/s],
    e_min = -3.3                          #          from_side = "right" | "left" (optional)
    e_max = 4.3
    [[controller.contingencies.edge_overrides]]  # this contingency's own edges, as in [road]

    # lead_brakes: decel [m/s^2] (required), gap [m] (optional)

A file gives one form or the other, not both. ``contingency_probability`` (one entry per
contingency) goes with either. The writer (:mod:`cmpc.scenarios.writer`) writes the compact
form when every contingency is a friction one, the table form otherwise.
"""

from __future__ import annotations

import math
from typing import Any

from cmpc.config.controller import Contingency
from cmpc.config.longitudinal import LeadBraking, PopOut
from cmpc.physics.path import Arc, Path, Straight
from cmpc.physics.road import EdgeOverride, Road, RoadEdges
from cmpc.scenarios.document import Doc, core_reason, join_key, show_value
from cmpc.scenarios.fields import read_record, record_entries, record_keys
from cmpc.scenarios.tables import Table, read_choice, read_mu, read_number, read_string

__all__ = [
    "OVERRIDE_KEYS",
    "CONTINGENCY_KINDS",
    "POP_OUT_REQUIRED",
    "LEAD_BRAKING_REQUIRED",
    "COMPACT_KEYS",
    "read_override",
    "inside_edge_problem",
    "read_contingencies",
    "read_probability",
    "contingency_entries",
]

OVERRIDE_KEYS = ("s_start", "s_end", "left", "right")
CONTINGENCY_KINDS = ("friction", "pop_out", "lead_brakes")
POP_OUT_REQUIRED = ("s_start", "s_end", "e_min", "e_max")
LEAD_BRAKING_REQUIRED = ("decel",)
COMPACT_KEYS = ("contingency_mu", "contingency_names", "contingency_edges")  # the compact form's keys
_KIND_KEYS = {
    "friction": (),
    "pop_out": record_keys(PopOut, POP_OUT_REQUIRED),
    "lead_brakes": record_keys(LeadBraking, LEAD_BRAKING_REQUIRED),
}
_OBSTACLE_KEYS = tuple(dict.fromkeys(k for keys in _KIND_KEYS.values() for k in keys))
_TABLE_KEYS = ("name", "mu", "kind", "edge_overrides") + _OBSTACLE_KEYS


def read_override(doc: Doc, t: Table) -> EdgeOverride:
    """One edge override table: ``s_start``, ``s_end`` (may be +-inf), ``left`` and/or ``right``.

    Parameters
    ----------
    doc : Doc
        The document.
    t : Table
        The override's table.
    """
    s_start = t.number("s_start", required=True, allow_inf=True)
    s_end = t.number("s_end", required=True, allow_inf=True)
    if not s_end > s_start:
        doc.fail(t.at("s_end"), f"must be > s_start ({show_value(s_start)}), got {show_value(s_end)}")
    left = t.number("left")
    right = t.number("right")
    if left is None and right is None:
        doc.fail(t.path, "an edge override needs 'left' and/or 'right'")
    if left is not None and right is not None and not right < left:
        doc.fail(t.at("right"), f"must be < left ({show_value(left)}), got {show_value(right)}")
    return doc.make(t.path, EdgeOverride, s_start, s_end, left, right)


def inside_edge_problem(path: Path, edges: RoadEdges) -> tuple[int, str] | None:
    """The first segment whose inside road edge reaches its centre of curvature, if any.

    Both edges must satisfy ``1 - kappa e > 0`` (for an arc: ``|radius|`` larger than the
    half-width on the inside of the turn). Curvature is linear and the edges are constant
    between override breakpoints, so checking the ends of each such interval suffices.

    Parameters
    ----------
    path : Path
        The centerline.
    edges : RoadEdges
        The edges to check along it.
    """
    breaks = sorted({b for ov in edges.overrides for b in (ov.s_start, ov.s_end) if math.isfinite(b)})
    starts = path.segment_starts
    for i, seg in enumerate(path.segments):
        if isinstance(seg, Straight):
            continue
        s0, s1 = float(starts[i]), float(starts[i + 1])
        cuts = [s0] + [b for b in breaks if s0 < b < s1] + [s1]
        for a, b in zip(cuts[:-1], cuts[1:]):
            sides = (("left", float(edges.left_at(a))), ("right", float(edges.right_at(a))))
            for s in (a, b):
                kappa = seg.kappa_start + (seg.kappa_end - seg.kappa_start) * (s - s0) / seg.length
                for side, edge in sides:
                    if kappa * edge < 1.0:
                        continue
                    where = f" over s in [{a:.6g}, {b:.6g}) m" if len(cuts) > 2 else ""
                    if isinstance(seg, Arc):
                        what = f"arc |radius| {abs(seg.radius):.6g} m"
                    else:
                        what = f"clothoid radius {1.0 / abs(kappa):.6g} m at s = {s:.6g} m"
                    return i, (f"{what} is not larger than the road's half-width on the inside "
                               f"of the turn ({side} edge at e = {edge:.6g} m{where})")
    return None


def _with_override(doc: Doc, t: Table, road: Road, edges: RoadEdges, which: str) -> RoadEdges:
    """``edges`` with the override of table ``t``, checked on the road's path."""
    override = read_override(doc, t)
    try:
        new = edges.with_override(override)
    except ValueError as err:
        doc.fail(t.path, f"makes the edges of {which} cross ({core_reason(err)})")
    problem = inside_edge_problem(road.path, new)
    if problem is not None:
        doc.fail(t.path, f"for {which}, road.segments[{problem[0]}]: {problem[1]}")
    return new


def _read_compact(doc: Doc, ctrl: Table, road: Road) -> tuple[Contingency, ...]:
    mus_path = ctrl.at("contingency_mu")
    raw_mus = ctrl.array("contingency_mu", required=True)
    mus = [read_mu(doc, join_key(mus_path, i), v) for i, v in enumerate(raw_mus)]
    names = [""] * len(mus)
    raw_names = ctrl.array("contingency_names")
    if raw_names is not None:
        names_path = ctrl.at("contingency_names")
        names = [read_string(doc, join_key(names_path, i), v) for i, v in enumerate(raw_names)]
        if len(names) != len(mus):
            doc.fail(ctrl.at("contingency_names"),
                     f"must have one entry per contingency_mu ({len(mus)}), got {len(names)}")
    edges: dict[int, RoadEdges] = {}
    for t in ctrl.tables("contingency_edges", ("index",) + OVERRIDE_KEYS):
        index = t.integer("index", required=True)
        if not 0 <= index < len(mus):
            if not mus:
                doc.fail(t.at("index"), "there are no contingencies (contingency_mu is empty), "
                                        f"got {index}")
            doc.fail(t.at("index"), f"must be a contingency index in 0..{len(mus) - 1} (0-based, "
                                    f"one per contingency_mu), got {index}")
        edges[index] = _with_override(doc, t, road, edges.get(index, road.edges), f"contingency {index}")
    return tuple(
        doc.make(join_key(mus_path, i), Contingency, mu, edges.get(i), name)
        for i, (mu, name) in enumerate(zip(mus, names))
    )


def _read_table(doc: Doc, t: Table, road: Road, index: int) -> Contingency:
    """One ``[[controller.contingencies]]`` table."""
    mu = read_mu(doc, t.at("mu"), t.raw("mu", required=True))
    name = t.string("name") or ""
    kind = read_choice(doc, t.at("kind"), t.data["kind"], CONTINGENCY_KINDS) if "kind" in t else "friction"
    own = _KIND_KEYS[kind]
    for key in t.data:
        if key in _OBSTACLE_KEYS and key not in own:
            owner = next(k for k, keys in _KIND_KEYS.items() if key in keys)
            keys = ", ".join(own) if own else "none beyond name, mu, kind, edge_overrides"
            doc.fail(t.at(key), f"not a key of a {kind} contingency (a key of kind = \"{owner}\"; "
                                f"the {kind} keys: {keys})")
    pop_out = read_record(doc, t, PopOut, POP_OUT_REQUIRED) if kind == "pop_out" else None
    lead = read_record(doc, t, LeadBraking, LEAD_BRAKING_REQUIRED) if kind == "lead_brakes" else None
    edges = None
    for o in t.tables("edge_overrides", OVERRIDE_KEYS):
        edges = _with_override(doc, o, road, edges or road.edges, f"contingency {index}")
    return doc.make(t.path, Contingency, mu, edges, name, pop_out=pop_out, lead_brakes=lead)


def read_contingencies(doc: Doc, ctrl: Table, road: Road, longitudinal: bool) -> tuple[Contingency, ...]:
    """The contingencies of the ``[controller]`` table, in the compact or the table form.

    Parameters
    ----------
    doc : Doc
        The document.
    ctrl : Table
        The ``[controller]`` table.
    road : Road
        The road (its edges are the base of a contingency's own edges).
    longitudinal : bool
        ``controller.longitudinal``: obstacle contingencies need it.
    """
    compact = [k for k in COMPACT_KEYS if k in ctrl]
    if "contingencies" in ctrl and compact:
        doc.fail(ctrl.at(compact[0]), "give the contingencies either as [[controller.contingencies]] "
                                      "tables or as contingency_mu (with contingency_names, "
                                      "contingency_edges), not both")
    if "contingencies" not in ctrl:
        if "contingency_mu" not in ctrl:
            doc.fail(ctrl.at("contingency_mu"), "missing required key (or give the contingencies as "
                                                "[[controller.contingencies]] tables)")
        return _read_compact(doc, ctrl, road)
    out = []
    for i, t in enumerate(ctrl.tables("contingencies", _TABLE_KEYS)):
        c = _read_table(doc, t, road, i)
        if c.kind != "friction" and not longitudinal:
            doc.fail(t.at("kind"), f"a {c.kind} contingency needs the longitudinal MPC: set "
                                   "[controller] longitudinal = true")
        out.append(c)
    return tuple(out)


def read_probability(doc: Doc, ctrl: Table, n_contingencies: int) -> tuple[float, ...] | None:
    """``contingency_probability``: one P_i in (0, 1) per contingency, their sum < 1.

    Parameters
    ----------
    doc : Doc
        The document.
    ctrl : Table
        The ``[controller]`` table.
    n_contingencies : int
        How many contingencies the file gives.
    """
    raw = ctrl.array("contingency_probability")
    if raw is None:
        return None
    path = ctrl.at("contingency_probability")
    if len(raw) != n_contingencies:
        per = "contingency" if "contingencies" in ctrl else "contingency_mu"
        doc.fail(path, f"must have one entry per {per} ({n_contingencies}), got {len(raw)}")
    probs = []
    for i, v in enumerate(raw):
        p = read_number(doc, join_key(path, i), v)
        if not 0.0 < p < 1.0:
            doc.fail(join_key(path, i), f"must be a probability in (0, 1), got {show_value(p)}")
        probs.append(p)
    if probs and not math.fsum(probs) < 1.0:
        doc.fail(path, f"must sum to < 1 (the nominal trajectory's weight is 1 - sum), "
                       f"got sum {show_value(math.fsum(probs))}")
    return tuple(probs)


def contingency_entries(c: Contingency) -> dict[str, Any]:
    """The keys of one ``[[controller.contingencies]]`` table (without its edge overrides).

    Parameters
    ----------
    c : Contingency
        The contingency.
    """
    out: dict[str, Any] = {}
    if c.name:
        out["name"] = c.name
    out["mu"] = c.mu
    if c.kind != "friction":
        out["kind"] = c.kind
    if c.pop_out is not None:
        out.update(record_entries(c.pop_out, POP_OUT_REQUIRED))
    if c.lead_brakes is not None:
        out.update(record_entries(c.lead_brakes, LEAD_BRAKING_REQUIRED))
    return out
