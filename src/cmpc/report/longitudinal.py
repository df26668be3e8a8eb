"""Figures of the speed, the braking and the other road users of a run (docs/design.md, "Figures
of speed, braking and road users").

- :func:`speed_force_figure`: the speed and the longitudinal force against time, applied and
  planned (the nominal and contingency plans of a few kept snapshots);
- :func:`friction_use_figure`: the friction circle, ``ax`` against ``ay`` normalized by
  ``mu g`` with the unit circle, and that use against time;
- :func:`st_figure`: progress against time: the car's body, the pedestrians' footprints (on the
  road or beside it), the pop-out regions the contingencies assume, the lead's body, and the
  plans' front bumper at a few snapshots.

Every function renders any run, a steering-only one too (what it lacks is left out and said
so); :func:`has_longitudinal_data` tells whether a run has anything of its own to show, and
:func:`write_figures` writes the three for such a run and nothing for another. Data in: a
:class:`~cmpc.sim.result.SimResult` (its ``fx``, ``accel``, ``fx_cmd``, ``lead`` and
``pedestrians`` logs, the plans' ``ux`` and ``fx``) and its
:class:`~cmpc.scenarios.scenario.Scenario` (vehicle, force limits, road users). Colours as in
:mod:`cmpc.report.canvas`: closed loop green, nominal blue, contingencies red to orange.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from cmpc.physics.obstacles import body_extent, braking_travel
from cmpc.physics.vehicle import GRAVITY
from cmpc.report.canvas import CLOSED_LOOP, ICE, NOMINAL, ROAD, contingency_colors, new_figure, save
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.metrics import body_accelerations, friction_under_car, pedestrian_footprints
from cmpc.sim.result import PlanSnapshot, SimResult

__all__ = [
    "has_longitudinal_data",
    "pick_event_snapshots",
    "speed_force_figure",
    "friction_use_figure",
    "st_figure",
    "write_figures",
    "FIGURE_CAPTIONS",
]

PEDESTRIAN = "#8c564b"  # brown
LEAD = "#9467bd"  # purple
MAX_SNAPSHOTS = 6  # plans drawn at most per figure; more hide each other

# Caption of each figure :func:`write_figures` writes, by its name after the prefix.
FIGURE_CAPTIONS: dict[str, str] = {
    "speed_force": (
        "Speed and longitudinal force against time: applied (green; the force command dotted), the "
        "target speed (grey dashed), and the nominal (blue) and contingency (red, dashed) plans of a few "
        "control steps (numbered squares); the force limits dotted."
    ),
    "friction": (
        "Friction use: the body-frame accelerations divided by the friction under the car times g "
        "(the axles' friction weighted by their loads), with the unit circle the tires can give, and the use "
        "sqrt(ax^2 + ay^2) / (mu g) against time."
    ),
    "st": (
        "Progress against time: the car's body (green band), the pedestrians' footprints (brown: on "
        "the road, light: beside it), the regions the pop-out contingency assumes (hatched), the "
        "lead's body (purple), and the front bumper of the nominal (blue) and contingency (red, "
        "dashed) plans of a few control steps."
    ),
}


def has_longitudinal_data(result: SimResult) -> bool:
    """Whether the run planned its speed or met other road users.

    True when the longitudinal MPC commanded a force (``fx_cmd``), a kept plan carries a
    speed, or pedestrians or a lead vehicle are logged.

    Parameters
    ----------
    result : SimResult
    """
    planned = any(p.ux is not None for snap in result.plans for p in snap.plans)
    ped = np.asarray(result.pedestrians)
    return bool(result.fx_cmd.size or planned or np.asarray(result.lead).size or (ped.ndim == 3 and ped.shape[1]))


def _events(result: SimResult, scenario: Scenario) -> list[tuple[float, bool]]:
    """``(time, after)`` of what changes what the car must do: a pedestrian starts to cross, the
    lead starts to brake, a pop-out region becomes active (``after`` False: the plans just before
    matter), and a pedestrian first on the road (``after`` True: when the nominal sees it)."""
    times = [p.t_cross for p in scenario.pedestrians if p.t_cross is not None]
    if scenario.lead is not None and scenario.lead.t_brake is not None:
        times.append(scenario.lead.t_brake)
    times += [c.pop_out.t_active for c in scenario.controller.contingencies if c.pop_out is not None]
    events = [(float(t), False) for t in sorted(set(times))]
    _, on_road = pedestrian_footprints(result, scenario)
    for k in range(on_road.shape[1]):
        if np.any(on_road[:, k]):
            events.append((float(result.t[np.argmax(on_road[:, k])]), True))
    return events


def pick_event_snapshots(result: SimResult, scenario: Scenario, n: int = 4) -> list[PlanSnapshot]:
    """Kept snapshots to draw: the plans around each event, and ``n`` spread over the run.

    Events: a pedestrian starting to cross, the lead starting to brake and a pop-out region
    becoming active (scenario times; the last snapshot at or before each), and a pedestrian
    first on the road (the first snapshot at or after it: the nominal plan sees it from then
    on). At most :data:`MAX_SNAPSHOTS` in all, the events' first; in time order.

    Parameters
    ----------
    result : SimResult
        The run (its kept snapshots with plans).
    scenario : Scenario
        Its road users.
    n : int
        Snapshots spread evenly over the run's duration (>= 0).
    """
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"pick_event_snapshots: n must be an integer >= 0, got {n!r}")
    kept = [p for p in result.plans if p.plans]
    if not kept:
        return []
    tk = np.array([p.t for p in kept])
    chosen: list[int] = []
    for t, after in _events(result, scenario):
        if after:
            later = np.flatnonzero(tk >= t - 1e-9)
            i = int(later[0]) if later.size else tk.size - 1
        else:
            before = np.flatnonzero(tk <= t + 1e-9)
            i = int(before[-1]) if before.size else 0
        if i not in chosen:
            chosen.append(i)
    t_end = float(result.t[-1]) if result.t.size else float(tk[-1])
    for t in np.linspace(0.0, t_end, n + 1)[:-1] if n else ():
        i = int(np.argmin(np.abs(tk - t)))
        if i not in chosen:
            chosen.append(i)
    return [kept[i] for i in sorted(chosen[:MAX_SNAPSHOTS])]


def _snapshots(result: SimResult, scenario: Scenario, times: Sequence[float] | None, n: int) -> list[PlanSnapshot]:
    if times is None:
        return pick_event_snapshots(result, scenario, n)
    kept = [p for p in result.plans if p.plans]
    if not kept:
        return []
    tk = np.array([p.t for p in kept])
    return [kept[i] for i in sorted({int(np.argmin(np.abs(tk - float(t)))) for t in times})]


def _plan_color(j: int, colors: list[str]) -> str:
    return NOMINAL if j == 0 else colors[(j - 1) % len(colors)]


def _plan_legend(n_cont: int, colors: list[str], what: str) -> list[Line2D]:
    handles = [Line2D([], [], color=NOMINAL, lw=1.0, label=f"nominal {what}")]
    for k in range(n_cont):
        label = f"contingency {what}" if n_cont == 1 else f"contingency {k + 1} {what}"
        handles.append(Line2D([], [], color=colors[k % len(colors)], lw=1.0, ls="--", label=label))
    handles.append(Line2D([], [], ls="", marker="s", color="black", ms=4, label="plan made (numbered)"))
    return handles


def _mark_snapshot(ax, t: float, y: float, number: int) -> None:
    ax.plot(t, y, "s", color="black", ms=4, zorder=6)
    ax.annotate(f"{number}", (t, y), textcoords="offset points", xytext=(-8, 4), fontsize=8, fontweight="bold",
                zorder=7)


def _check_run(result: SimResult, scenario: Scenario, name: str) -> None:
    if not isinstance(result, SimResult):
        raise ValueError(f"{name} takes one SimResult, got {type(result).__name__}")
    if not isinstance(scenario, Scenario):
        raise ValueError(f"{name} needs the run's Scenario, got {type(scenario).__name__}")
    if result.t.size == 0:
        raise ValueError(f"{name}: run {result.scenario}/{result.controller} has no samples")


def speed_force_figure(
    result: SimResult,
    scenario: Scenario,
    snapshot_times: Sequence[float] | None = None,
    *,
    n_snapshots: int = 4,
) -> Figure:
    """Speed and longitudinal force against time, applied and planned.

    Top: the speed ``ux`` (green), the target ``ux_des(s)`` at the car's progress (grey dashed),
    the plans' speed. Bottom: the applied force (green) and the MPC's command (dotted), the
    plans' force (stage values held over each stage), the engine and brake limits of
    ``ControllerConfig.speed_planning`` and the friction's braking limit ``-mu m g`` (``mu`` under
    the car, :func:`cmpc.sim.metrics.friction_under_car`). Plans without a speed (steering-only) are not drawn; a run without a logged force
    shows the speed only.

    Parameters
    ----------
    result : SimResult
        The run.
    scenario : Scenario
        Its scenario (target speed, vehicle mass, force limits).
    snapshot_times : sequence of float, optional
        Times [s] of the plans to draw (the nearest kept snapshot each); default
        :func:`pick_event_snapshots` with ``n_snapshots``.
    n_snapshots : int
        Snapshots spread over the run when ``snapshot_times`` is not given.
    """
    _check_run(result, scenario, "speed_force_figure")
    snaps = [s for s in _snapshots(result, scenario, snapshot_times, n_snapshots) if s.plans[0].ux is not None]
    t, st = result.t, result.state
    t_end = float(t[-1])
    m = scenario.vehicle.mass
    n_cont = max((len(s.plans) - 1 for s in snaps), default=0)
    colors = contingency_colors(max(n_cont, 1))
    fig = new_figure(8.0, 6.4)
    ax_v, ax_f = fig.subplots(2, 1, sharex=True)
    ax_v.plot(t, st[:, 3], color=CLOSED_LOOP, lw=2.0, zorder=5)
    ax_v.plot(t, np.asarray(scenario.speed.ux_des(st[:, 0]), dtype=float), "--", color=ROAD, lw=1.0, zorder=2)
    has_fx = result.fx.size == t.size and t.size > 0
    if has_fx:
        ax_f.step(t, result.fx / 1e3, where="pre", color=CLOSED_LOOP, lw=1.6, zorder=5)
    if result.fx_cmd.size and result.fx_cmd.size <= result.t_ctrl.size:
        ax_f.step(result.t_ctrl[: result.fx_cmd.size], result.fx_cmd / 1e3, where="post", color="black", lw=0.8,
                  ls=":", zorder=6)
    for number, snap in enumerate(snaps, start=1):
        for j, plan in enumerate(snap.plans):
            if plan.ux is None:
                continue
            c, ls = _plan_color(j, colors), "-" if j == 0 else "--"
            tp = snap.t + plan.t
            ax_v.plot(tp, plan.ux, ls, color=c, lw=1.0, alpha=0.85, zorder=3 + (j == 0))
            if plan.fx is not None and plan.fx.size:
                ax_f.step(tp[: plan.fx.size + 1], np.append(plan.fx, plan.fx[-1]) / 1e3, where="post", color=c,
                          lw=1.0, ls=ls, alpha=0.85, zorder=3 + (j == 0))
        _mark_snapshot(ax_v, snap.t, float(snap.plans[0].ux[0]), number)
        if snap.plans[0].fx is not None and snap.plans[0].fx.size:
            _mark_snapshot(ax_f, snap.t, float(snap.plans[0].fx[0]) / 1e3, number)
    lp = scenario.controller.speed_planning
    ax_f.axhline(m * lp.drive_accel_max / 1e3, color=ROAD, ls=":", lw=1.0)
    ax_f.axhline(-m * lp.brake_accel_max / 1e3, color=ROAD, ls=":", lw=1.0)
    mu = friction_under_car(result, scenario)
    if mu.size == t.size:
        ax_f.plot(t, -mu * m * GRAVITY / 1e3, "-.", color=ICE, lw=1.2, zorder=2)
    if not has_fx and not result.fx_cmd.size:
        ax_f.text(0.5, 0.5, "no longitudinal force logged (steering-only run)", transform=ax_f.transAxes,
                  ha="center", va="center", fontsize=9, color="#555555")
    ax_v.set_ylabel("speed u_x [m/s]")
    ax_v.set_ylim(bottom=min(0.0, float(np.nanmin(st[:, 3]))) - 0.3)
    ax_v.set_title(f"{result.scenario}/{result.controller}: speed and longitudinal force", fontsize=10)
    handles = [Line2D([], [], color=CLOSED_LOOP, lw=2.0, label="closed loop (force: applied)"),
               Line2D([], [], color=ROAD, ls="--", lw=1.0, label="target u_x,des(s)"),
               Line2D([], [], color="black", lw=0.8, ls=":", label="MPC force command"),
               Line2D([], [], color=ROAD, lw=1.0, ls=":", label="engine and brake limits"),
               Line2D([], [], color=ICE, lw=1.2, ls="-.", label="friction limit \u2212\u03bc m g")]
    handles += _plan_legend(n_cont, colors, "plan") if snaps else []
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=7, frameon=False)
    ax_f.set_ylabel("longitudinal force F_x [kN]")
    ax_f.set_xlabel("time t [s]")
    for ax in (ax_v, ax_f):
        ax.set_xlim(-0.02 * t_end, t_end)
        ax.grid(True, alpha=0.25)
    return fig


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` index of each run of True in a 1-D mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def friction_use_figure(result: SimResult, scenario: Scenario) -> Figure:
    """The friction circle: ``ax`` against ``ay`` normalized by ``mu g``, and the use against time.

    ``mu`` is the axles' friction weighted by their static loads
    (:func:`cmpc.sim.metrics.friction_under_car`), the accelerations those of
    :func:`cmpc.sim.metrics.body_accelerations` (logged, or from the state for a run that
    logged none: the title says which). Left: the closed loop in the ``(ay, ax) / (mu g)``
    plane with the unit circle, the peak marked. Right: ``sqrt(ax^2 + ay^2) / (mu g)`` against
    time, the level 1 dotted, times on lower friction than the road's base shaded cyan.

    Parameters
    ----------
    result : SimResult
        The run.
    scenario : Scenario
        Its scenario (the road's base friction).
    """
    _check_run(result, scenario, "friction_use_figure")
    idx, acc, source = body_accelerations(result)
    mu = friction_under_car(result, scenario)
    fig = new_figure(10.0, 4.6)
    ax_c, ax_t = fig.subplots(1, 2, width_ratios=(1.0, 1.5))
    circle = np.linspace(0.0, 2.0 * math.pi, 361)
    ax_c.plot(np.cos(circle), np.sin(circle), color=ROAD, lw=1.2, zorder=1)
    ax_c.axhline(0.0, color="#bbbbbb", lw=0.6, zorder=0)
    ax_c.axvline(0.0, color="#bbbbbb", lw=0.6, zorder=0)
    title = f"{result.scenario}/{result.controller}: friction use"
    if idx.size and mu.size == result.t.size:
        g = mu[idx] * GRAVITY
        nx, ny = acc[:, 0] / g, acc[:, 1] / g
        use = np.hypot(nx, ny)
        tt = result.t[idx]
        ax_c.plot(ny, nx, color=CLOSED_LOOP, lw=1.2, zorder=3)
        ax_t.plot(tt, use, color=CLOSED_LOOP, lw=1.2, zorder=3)
        finite = np.isfinite(use)
        if np.any(finite):
            k = int(np.flatnonzero(finite)[np.argmax(use[finite])])
            ax_c.plot(ny[k], nx[k], "o", color="black", ms=5, zorder=5)
            ax_t.plot(tt[k], use[k], "o", color="black", ms=5, zorder=5)
            right = tt[k] > 0.6 * float(result.t[-1])  # keep the label inside the axes
            ax_t.annotate(f"peak {use[k]:.2f} at t = {tt[k]:.2f} s", (tt[k], use[k]), textcoords="offset points",
                          xytext=(-6, 4) if right else (6, 4), ha="right" if right else "left", fontsize=8)
            title += f", peak {use[k]:.2f}"
            lim = max(1.1, 1.05 * float(np.max(use[finite])))
        else:
            lim = 1.1
        title += " (accelerations logged)" if source == "logged" else " (accelerations from the state)"
        low = mu < scenario.road.surface.mu
        for i0, i1 in _spans(low):
            ax_t.axvspan(result.t[i0], result.t[i1], color=ICE, alpha=0.25, lw=0, zorder=0)
        ax_t.set_ylim(0.0, lim)
    else:
        lim = 1.1
        ax_t.text(0.5, 0.5, "fewer than two samples: no accelerations", transform=ax_t.transAxes, ha="center",
                  va="center", fontsize=9, color="#555555")
    ax_c.set_xlim(-lim, lim)
    ax_c.set_ylim(-lim, lim)
    ax_c.set_aspect("equal", adjustable="box")
    ax_c.set_xlabel("lateral a_y / (\u03bc g)")
    ax_c.set_ylabel("longitudinal a_x / (\u03bc g), braking < 0")
    ax_c.grid(True, alpha=0.25)
    ax_t.axhline(1.0, color=ROAD, ls=":", lw=1.2)
    ax_t.set_xlim(0.0, float(result.t[-1]))
    ax_t.set_xlabel("time t [s]")
    ax_t.set_ylabel("\u221a(a_x\u00b2 + a_y\u00b2) / (\u03bc g)")
    ax_t.grid(True, alpha=0.25)
    handles = [Line2D([], [], color=CLOSED_LOOP, lw=1.2, label="closed loop"),
               Line2D([], [], color=ROAD, lw=1.2, label="friction limit (unit circle)"),
               Line2D([], [], ls="", marker="o", color="black", ms=5, label="peak")]
    if np.any(mu < scenario.road.surface.mu):
        handles.append(Patch(facecolor=ICE, alpha=0.25, label="lower friction than the road's"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=10)
    return fig


def _lead_if_braking(s_rear: float, ux: float, decel: float, t: np.ndarray) -> np.ndarray:
    """Rear-bumper progress of a lead at ``(s_rear, ux)`` that brakes at ``decel`` until it stops."""
    return s_rear + braking_travel(ux, decel, t)


def st_figure(
    result: SimResult,
    scenario: Scenario,
    snapshot_times: Sequence[float] | None = None,
    *,
    n_snapshots: int = 4,
) -> Figure:
    """Progress against time: the car's body, the road users and the plans at a few snapshots.

    Drawn: the body span ``[s - rear, s + front]`` (green band, :func:`body_extent`); each
    pedestrian's footprint ``s +- size/2`` (brown while on the road, light while beside it,
    :func:`cmpc.sim.metrics.pedestrian_footprints`); each pop-out contingency's region from
    its ``t_active`` on (hatched); the lead's body ``[s_rear, s_rear + length]`` (purple) and,
    at each snapshot of a run with a lead-braking contingency, the lead's rear bumper less the
    kept gap should it brake now (purple dotted); the nominal and contingency plans' front
    bumper ``s + front`` against absolute time.

    Parameters
    ----------
    result : SimResult
        The run.
    scenario : Scenario
        Its scenario (vehicle, road users, contingencies).
    snapshot_times : sequence of float, optional
        Times [s] of the plans to draw (the nearest kept snapshot each); default
        :func:`pick_event_snapshots` with ``n_snapshots``.
    n_snapshots : int
        Snapshots spread over the run when ``snapshot_times`` is not given.
    """
    _check_run(result, scenario, "st_figure")
    front, rear = body_extent(scenario.vehicle.a, scenario.vehicle.b)
    snaps = _snapshots(result, scenario, snapshot_times, n_snapshots)
    t, s = result.t, result.state[:, 0]
    t_end = float(t[-1])
    n_cont = max((len(sn.plans) - 1 for sn in snaps), default=0)
    colors = contingency_colors(max(n_cont, 1))
    fig = new_figure(8.0, 5.6)
    ax = fig.add_subplot(1, 1, 1)
    ax.fill_between(t, s - rear, s + front, color=CLOSED_LOOP, alpha=0.35, lw=0, zorder=3)
    ax.plot(t, s + front, color=CLOSED_LOOP, lw=1.2, zorder=4)
    handles: list = [Patch(facecolor=CLOSED_LOOP, alpha=0.35, label="car's body (front bumper solid)")]
    tops = [float(np.nanmax(s)) + front]
    foot, on_road = pedestrian_footprints(result, scenario)
    for k in range(foot.shape[1]):
        lo, hi = foot[:, k, 0], foot[:, k, 1]
        ax.fill_between(t, lo, hi, where=~on_road[:, k], color=PEDESTRIAN, alpha=0.35, lw=0, zorder=2,
                        interpolate=False)
        ax.fill_between(t, lo, hi, where=on_road[:, k], color=PEDESTRIAN, alpha=0.9, lw=0, zorder=2,
                        interpolate=False)
        tops.append(float(np.nanmax(hi)))
    if foot.shape[1]:
        handles += [Patch(facecolor=PEDESTRIAN, alpha=0.9, label="pedestrian on the road"),
                    Patch(facecolor=PEDESTRIAN, alpha=0.35, label="pedestrian beside the road")]
    pop_outs = [c.pop_out for c in scenario.controller.contingencies if c.pop_out is not None]
    for p in pop_outs:
        if p.t_active < t_end:
            ax.add_patch(Rectangle((p.t_active, p.s_start), t_end - p.t_active, p.s_end - p.s_start, fill=False,
                                   hatch="///", edgecolor=colors[0], lw=0.8, alpha=0.7, zorder=1))
            tops.append(p.s_end)
    if pop_outs:
        handles.append(Patch(fill=False, hatch="///", edgecolor=colors[0], label="pop-out region (contingency)"))
    lead = np.asarray(result.lead, dtype=float)
    braking = [c.lead_brakes for c in scenario.controller.contingencies if c.lead_brakes is not None]
    if scenario.lead is not None and lead.shape == (t.size, 2):
        ax.fill_between(t, lead[:, 0], lead[:, 0] + scenario.lead.length, color=LEAD, alpha=0.45, lw=0, zorder=2)
        handles.append(Patch(facecolor=LEAD, alpha=0.45, label="lead's body"))
        tops.append(float(np.nanmax(lead[:, 0])) + scenario.lead.length)
    for number, snap in enumerate(snaps, start=1):
        for j, plan in enumerate(snap.plans):
            c, ls = _plan_color(j, colors), "-" if j == 0 else "--"
            ax.plot(snap.t + plan.t, plan.s + front, ls, color=c, lw=1.0, alpha=0.9, zorder=5 + (j == 0))
        _mark_snapshot(ax, snap.t, float(snap.plans[0].s[0]) + front, number)
        if braking and scenario.lead is not None and lead.shape == (t.size, 2):
            i = min(int(np.searchsorted(t, snap.t - 1e-9)), t.size - 1)
            tp = snap.plans[0].t
            for b in braking:
                ax.plot(snap.t + tp, _lead_if_braking(lead[i, 0], lead[i, 1], b.decel, tp) - b.gap, ":",
                        color=LEAD, lw=1.2, zorder=4)
    if braking and scenario.lead is not None and snaps:
        handles.append(Line2D([], [], color=LEAD, ls=":", lw=1.2, label="lead braking now, less the gap (contingency)"))
    if snaps:
        handles += _plan_legend(n_cont, colors, "plan (front bumper)")
    bottom = float(np.nanmin(s)) - rear - 2.0
    top = min(max(tops) + 8.0, scenario.road.path.length + front + 8.0)
    ax.set_ylim(bottom, max(top, bottom + 10.0))
    ax.set_xlim(-0.02 * t_end, t_end)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("progress s [m]")
    ax.set_title(f"{result.scenario}/{result.controller}: progress against time", fontsize=10)
    ax.grid(True, alpha=0.25)
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=7, frameon=False)
    return fig


def write_figures(out: str | os.PathLike, result: SimResult, scenario: Scenario, prefix: str) -> dict[str, str]:
    """Write the three figures of a run with longitudinal data as PNG; nothing for another run.

    Files ``<prefix>_speed_force.png``, ``<prefix>_friction.png`` and ``<prefix>_st.png`` in
    ``out``, when :func:`has_longitudinal_data` holds.

    Parameters
    ----------
    out : path-like
        The folder.
    result : SimResult
        The run.
    scenario : Scenario
        Its scenario.
    prefix : str
        File-name prefix (non-empty).

    Returns
    -------
    dict of str to str
        File name (relative to ``out``) -> caption, in display order; empty when the run has no
        longitudinal data.
    """
    if not isinstance(prefix, str) or not prefix:
        raise ValueError(f"write_figures needs a non-empty file-name prefix, got {prefix!r}")
    if not has_longitudinal_data(result):
        return {}
    out = Path(out)
    run = f"{result.scenario}/{result.controller}"
    written = {}
    for name, make in (("speed_force", speed_force_figure), ("friction", friction_use_figure), ("st", st_figure)):
        file = f"{prefix}_{name}.png"
        save(make(result, scenario), out / file)
        written[file] = f"{run}: {FIGURE_CAPTIONS[name]}"
    return written
