"""Figures of the paper's experiments (Figs. 4-7) and of the closed-loop diagnostics.

Every function builds a fresh :class:`matplotlib.figure.Figure` with its own Agg canvas and
returns it; nothing global is touched (no ``pyplot``, no backend switch, no rcParams), so the
module is safe to import anywhere. :func:`save` writes a figure as PNG.

Data in: :class:`~cmpc.sim.result.SimResult` (plant-rate states ``[s, e, dpsi, ux, uy, r]``,
control-rate solve data and the kept :class:`~cmpc.sim.loop.PlanSnapshot` s, whose plans hold the
MPC states ``x = [uy, r, dpsi, e]`` and the progress ``s`` of every node) and the
:class:`~cmpc.scenarios.scenario.Scenario` that produced it (road, surface, controller set-up).

The shared canvas, PNG writer and colours are in :mod:`cmpc.report.canvas`, the time-series
diagnostics in :mod:`cmpc.report.timeseries` and the sweep figures in
:mod:`cmpc.report.sweep_figures`; this module re-exports the first two's public names.

Colours follow the paper: closed loop green, nominal horizon blue, contingency horizons red
(several contingencies in shades from red to orange), ice cyan, road boundary grey.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from cmpc.physics.path import Path
from cmpc.physics.road import Road
from cmpc.physics.tire import fiala, saturation_slip, useful_slip
from cmpc.physics.vehicle import GRAVITY, VehicleParams, normal_loads
from cmpc.scenarios.scenario import Scenario
from cmpc.report.canvas import (
    CLOSED_LOOP,
    DPI,
    ICE,
    NOMINAL,
    ROAD,
    check_results,
    contingency_colors,
    new_figure,
    save,
    scenarios_for,
)
from cmpc.report.timeseries import solve_time_figure, timeseries_figure
from cmpc.sim.result import PlanSnapshot, SimResult

__all__ = [
    "DPI",
    "CLOSED_LOOP",
    "NOMINAL",
    "ICE",
    "ROAD",
    "contingency_colors",
    "save",
    "fiala_figure",
    "road_figure",
    "draw_road",
    "phase_figure",
    "timeseries_figure",
    "solve_time_figure",
    "pick_snapshots",
    "stability_envelope",
]


# --------------------------------------------------------------------------------------------
# Fig. 4: Fiala curves


def fiala_figure(
    params: VehicleParams = VehicleParams(),
    mus: Sequence[float] = (0.9, 0.25, 0.10),
    labels: Sequence[str] = ("asphalt", "snow", "ice"),
    alpha_max_deg: float = 15.0,
) -> Figure:
    """Front-axle lateral force against slip angle for several surfaces (paper Fig. 4).

    The force is drawn as ``-Fy`` (positive for positive slip) in kN over ``0..alpha_max_deg``;
    a dot marks each curve's saturation slip ``atan(3 mu fz_f / C_f)`` (the peak) and a tick the
    useful-slip band edge (95 % of the peak) that the MPC's steering envelope keeps to.

    Parameters
    ----------
    params : VehicleParams
        The vehicle (front cornering stiffness and static front load).
    mus : sequence of float
        Friction coefficients, one curve each.
    labels : sequence of str
        One label per curve.
    alpha_max_deg : float
        The largest slip angle drawn [deg].
    """
    if len(mus) != len(labels):
        raise ValueError(f"fiala_figure: need one label per mu ({len(mus)}), got {len(labels)}")
    if not mus:
        raise ValueError("fiala_figure needs at least one mu, got none")
    if not (math.isfinite(alpha_max_deg) and alpha_max_deg > 0):
        raise ValueError(f"alpha_max_deg must be > 0, got {alpha_max_deg!r}")
    fzf, _ = normal_loads(params)
    fzf = float(fzf)
    alpha = np.radians(np.linspace(0.0, alpha_max_deg, 601))
    fig = new_figure(6.4, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    colors = ("#333333", NOMINAL, "#d62728", "#9467bd", "#ff7f0e")
    for i, (mu, label) in enumerate(zip(mus, labels)):
        c = colors[i % len(colors)]
        f = -fiala(alpha, mu, fzf, params.cf) / 1e3
        a_sl = float(saturation_slip(mu, fzf, params.cf))
        a_band = float(useful_slip(mu, fzf, params.cf))
        ax.plot(np.degrees(alpha), f, color=c, lw=2.0, label=f"{label} (\u03bc = {mu:g})")
        if math.degrees(a_sl) <= alpha_max_deg:
            ax.plot(math.degrees(a_sl), mu * fzf / 1e3, "o", color=c, ms=6)
            ax.annotate(
                f"{math.degrees(a_sl):.1f}\u00b0",
                (math.degrees(a_sl), mu * fzf / 1e3),
                textcoords="offset points", xytext=(4, 5), fontsize=8, color=c,
            )
        if math.degrees(a_band) <= alpha_max_deg:
            ax.plot(math.degrees(a_band), 0.95 * mu * fzf / 1e3, "|", color=c, ms=10, mew=1.5)
    lin = np.degrees(alpha) <= alpha_max_deg
    ax.plot(np.degrees(alpha[lin]), params.cf * alpha[lin] / 1e3, ":", color="#999999", lw=1.0,
            label=f"linear, C_f = {params.cf / 1e3:g} kN/rad")
    ax.set_ylim(0.0, 1.15 * max(mus) * fzf / 1e3)
    ax.set_xlim(0.0, alpha_max_deg)
    ax.set_xlabel("front slip angle \u03b1_f [deg]")
    ax.set_ylabel("front lateral force \u2212F_yf [kN]")
    ax.set_title(f"Fiala brush tire, front axle (F_z = {fzf / 1e3:.2f} kN)")
    ax.grid(True, alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        Line2D([], [], ls="", marker="o", color="#555555", label="saturation slip (peak)"),
        Line2D([], [], ls="", marker="|", ms=10, mew=1.5, color="#555555", label="95 % of peak (MPC band)"),
    ]
    ax.legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.9)
    return fig


# --------------------------------------------------------------------------------------------
# Figs. 5-6: the runs on the road


def _turn_range(path: Path) -> tuple[float, float] | None:
    """``(s_start, s_end)`` of the curved part of the path, or None for a straight path."""
    starts = path.segment_starts
    curved = [i for i, g in enumerate(path.segments) if g.kappa_start != 0.0 or g.kappa_end != 0.0]
    if not curved:
        return None
    return float(starts[curved[0]]), float(starts[curved[-1] + 1])


def _snapshot_s(result: SimResult, snap: PlanSnapshot) -> float:
    return float(snap.plans[0].s[0]) if snap.plans else float(np.interp(snap.t, result.t, result.state[:, 0]))


def pick_snapshots(result: SimResult, path: Path, n: int = 5) -> list[PlanSnapshot]:
    """``n`` plan snapshots spread from before the turn to inside it (by the car's progress).

    Targets (for a path with a curved part from ``s0`` to ``s1``): ``s0 - 25``, ``s0 - 12``,
    ``s0``, then evenly inside the turn; on a straight path evenly over the run. Each target takes
    the snapshot whose start progress is nearest; duplicates are dropped.

    Parameters
    ----------
    result : SimResult
        The run (its kept plan snapshots).
    path : Path
        The road's centerline (where its curved part is).
    n : int
        How many snapshots.
    """
    snaps = [p for p in result.plans if p.plans]
    if not snaps or n <= 0:
        return []
    s_snap = np.array([_snapshot_s(result, p) for p in snaps])
    turn = _turn_range(path)
    if turn is None:
        targets = np.linspace(s_snap.min(), s_snap.max(), n + 2)[1:-1]
    else:
        s0, s1 = turn
        before = [s0 - 25.0, s0 - 12.0, s0]
        n_in = max(0, n - len(before))
        inside = list(s0 + (s1 - s0) * np.arange(1, n_in + 1) / (n_in + 1))
        targets = np.array((before + inside)[:n])
    chosen: list[int] = []
    for target in targets:
        i = int(np.argmin(np.abs(s_snap - target)))
        if i not in chosen:
            chosen.append(i)
    return [snaps[i] for i in sorted(chosen)]


def _select_snapshots(
    result: SimResult, path: Path, times: Sequence[float] | None, n: int
) -> list[PlanSnapshot]:
    """The kept snapshots nearest ``times`` (in time order, no duplicates), or :func:`pick_snapshots`."""
    if times is None:
        return pick_snapshots(result, path, n)
    kept = [p for p in result.plans if p.plans]
    if not kept:
        return []
    tk = np.array([p.t for p in kept])
    idx = sorted({int(np.argmin(np.abs(tk - t))) for t in times})
    return [kept[i] for i in idx]


def _patch_polygon(path: Path, road: Road, patch, s_lo: float, s_hi: float, ds: float = 0.5) -> np.ndarray | None:
    """Global outline (M, 2) of a friction patch clipped to ``[s_lo, s_hi]`` and a finite width."""
    a, b = max(patch.s_start, s_lo), min(patch.s_end, s_hi)
    if not b > a:
        return None
    pad = 6.0  # [m] beyond the edges, where a patch's lateral extent is unbounded
    e_lo = patch.e_min if math.isfinite(patch.e_min) else road.edges.right - pad
    e_hi = patch.e_max if math.isfinite(patch.e_max) else road.edges.left + pad
    s = np.linspace(a, b, max(2, int(math.ceil((b - a) / ds)) + 1))
    x1, y1 = path.to_global(s, np.full_like(s, e_lo))
    x2, y2 = path.to_global(s[::-1], np.full_like(s, e_hi))
    return np.column_stack([np.concatenate([x1, x2]), np.concatenate([y1, y2])])


def draw_road(ax, scenario: Scenario, s_lo: float, s_hi: float) -> list:
    """Draw the friction patches, the road edges and the centerline over ``[s_lo, s_hi]``.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes, in the global x-y frame [m].
    scenario : Scenario
        Its road (path, edges, surface).
    s_lo, s_hi : float
        The stretch of the path to draw [m].

    Returns
    -------
    list
        Legend handles of what was drawn (patches by friction, edge, centerline).
    """
    road = scenario.road
    path = road.path
    handles = []
    base = road.surface.mu
    seen_mu: set[float] = set()
    for patch in road.surface.patches:
        if patch.mu == base:
            continue
        poly = _patch_polygon(path, road, patch, s_lo, s_hi)
        if poly is None:
            continue
        color = ICE if patch.mu < base else "#c9a66b"
        ax.add_patch(Polygon(poly, closed=True, facecolor=color, edgecolor="none", alpha=0.45, zorder=0))
        if patch.mu not in seen_mu:
            seen_mu.add(patch.mu)
            kind = "ice" if patch.mu < base else "grip"
            handles.append(Patch(facecolor=color, alpha=0.45, label=f"{kind} \u03bc = {patch.mu:g}"))
    s = np.linspace(s_lo, s_hi, max(200, int((s_hi - s_lo) / 0.25)))
    for side in (road.edges.left_at(s), road.edges.right_at(s)):
        x, y = path.to_global(s, side)
        ax.plot(x, y, color=ROAD, lw=2.0, zorder=1)
    x, y = path.to_global(s, np.zeros_like(s))
    ax.plot(x, y, "--", color="#555555", lw=0.8, zorder=1)
    handles.append(Line2D([], [], color=ROAD, lw=2.0, label="road edge"))
    handles.append(Line2D([], [], color="#555555", ls="--", lw=0.8, label="centerline"))
    return handles


def _draw_horizons(ax, path: Path, snap: PlanSnapshot, stride: int, colors: list[str], number: int | None) -> None:
    for j, plan in enumerate(snap.plans):
        c = NOMINAL if j == 0 else colors[(j - 1) % len(colors)]
        x, y = path.to_global(plan.s, plan.x[:, 3])
        idx = np.arange(0, plan.s.size, stride)
        if idx[-1] != plan.s.size - 1:
            idx = np.append(idx, plan.s.size - 1)
        z = 4 if j == 0 else 3
        ax.plot(x, y, "-", color=c, lw=0.8, alpha=0.6, zorder=z)
        ax.plot(x[idx[1:]], y[idx[1:]], "o", color=c, ms=3.2, mfc="none" if j else c, mew=1.0, zorder=z)
    x0, y0 = path.to_global(snap.plans[0].s[0], snap.plans[0].x[0, 3])
    ax.plot(x0, y0, "s", color="black", ms=4.5, zorder=6)
    if number is not None:
        ax.annotate(
            f"{number}", (float(x0), float(y0)), textcoords="offset points", xytext=(-9, 4),
            fontsize=8, fontweight="bold", zorder=7,
        )


def road_figure(
    results: Sequence[SimResult],
    scenario: Scenario | Sequence[Scenario],
    titles: Sequence[str] | None = None,
    *,
    snapshot_times: Sequence[float] | None = None,
    n_snapshots: int = 5,
    node_stride: int = 5,
    s_range: tuple[float, float] | None = None,
) -> Figure:
    """The runs on the road, one panel each, side by side (paper Figs. 5 and 6).

    Each panel shows, in the global x-y frame: the road edges (grey), the centerline (dashed),
    friction patches whose mu differs from the base (ice cyan), the closed-loop CG path (green)
    and, at a few instants (black squares, numbered), the nominal horizon (blue, filled dots) and
    the contingency horizons (red/orange, open dots), every ``node_stride``-th node marked (10 of
    50 with the default horizon).

    Parameters
    ----------
    results : list of SimResult
    scenario : Scenario or list of Scenario
        The scenario of each run (one for all, or one per run).
    titles : list of str, optional
        Panel titles; default ``"<scenario>/<controller>"`` with the edge excess.
    snapshot_times : list of float, optional
        Times [s] of the horizons to draw (the nearest kept snapshot each); default
        :func:`pick_snapshots` with ``n_snapshots``.
    node_stride : int
        Mark every n-th horizon node.
    s_range : (float, float), optional
        Stretch of the path to draw [m]; default from 30 m before the turn (or the first
        snapshot) to the end of the run or of the farthest horizon drawn.
    """
    labels = check_results(results, titles, "road_figure")
    scenarios = scenarios_for(results, scenario, "road_figure")
    if any(sc is None for sc in scenarios):
        raise ValueError("road_figure needs the scenario of every run, got None")
    if not isinstance(node_stride, int) or node_stride < 1:
        raise ValueError(f"node_stride must be an integer >= 1, got {node_stride!r}")
    n = len(results)
    fig = new_figure(6.0 * n, 6.7, layout=None)  # resized to the data's aspect ratio below
    axes = fig.subplots(1, n, squeeze=False, sharex=True, sharey=True)[0]
    n_cont = max((len(p.plans) - 1 for r in results for p in r.plans), default=0)
    colors = contingency_colors(max(n_cont, 1))
    handles: dict[str, object] = {}  # legend entries by label, first panel's first
    chosen = [_select_snapshots(r, sc.road.path, snapshot_times, n_snapshots) for r, sc in zip(results, scenarios)]
    if s_range is not None:
        s_lo, s_top = float(s_range[0]), float(s_range[1])
        if not s_top > s_lo:
            raise ValueError(f"s_range must be (s_lo, s_hi) with s_hi > s_lo, got {s_range!r}")
    else:
        s_lo, s_top = math.inf, -math.inf
        for r, sc, snaps in zip(results, scenarios, chosen):
            path = sc.road.path
            turn = _turn_range(path)
            s_first = min((_snapshot_s(r, p) for p in snaps), default=0.0)
            s_lo = min(s_lo, 0.0 if turn is None else max(0.0, min(turn[0] - 30.0, s_first - 5.0)))
            s_hi = max(path.length, float(np.max(r.state[:, 0])))
            s_plan_max = max((float(np.max(p.s)) for snap in snaps for p in snap.plans), default=s_hi)
            s_top = max(s_top, s_hi, s_plan_max + 2.0)
    for ax, r, sc, label, snaps in zip(axes, results, scenarios, labels, chosen):
        path = sc.road.path
        st = r.state
        for h in draw_road(ax, sc, s_lo, s_top):
            handles.setdefault(h.get_label(), h)
        shown = (st[:, 0] >= s_lo) & (st[:, 0] <= s_top)
        x, y = path.to_global(st[shown, 0], st[shown, 1])
        ax.plot(x, y, color=CLOSED_LOOP, lw=2.2, zorder=5)
        for i, snap in enumerate(snaps, start=1):
            _draw_horizons(ax, path, snap, node_stride, colors, i)
        exc = r.metrics.get("max_edge_excess_m")
        title = label if titles is not None or exc is None else f"{label}  (past edge: {exc:.2f} m)"
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x [m]")
        ax.grid(True, alpha=0.25)
    # Common limits over all panels; the figure takes the data's aspect ratio (equal axes).
    lims = np.array([[ax.dataLim.x0, ax.dataLim.x1, ax.dataLim.y0, ax.dataLim.y1] for ax in axes])
    x0, x1 = lims[:, 0].min() - 2.0, lims[:, 1].max() + 2.0
    y0, y1 = lims[:, 2].min() - 2.0, lims[:, 3].max() + 2.0
    for ax in axes:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
    # Manual layout in inches: every panel exactly of the data's aspect ratio (constrained
    # layout mis-places titles of fixed-aspect axes).
    panel_h = 5.4  # [in]
    panel_w = float(np.clip(panel_h * (x1 - x0) / (y1 - y0), 2.5, 9.0))
    panel_h = panel_w * (y1 - y0) / (x1 - x0)
    left, right, gap, top, bottom = 0.75, 0.2, 0.3, 0.4, 1.0  # [in]
    width = left + n * panel_w + (n - 1) * gap + right
    height = bottom + panel_h + top
    fig.set_size_inches(width, height)
    for i, ax in enumerate(axes):
        ax.set_position([(left + i * (panel_w + gap)) / width, bottom / height, panel_w / width, panel_h / height])
    axes[0].set_ylabel("y [m]")
    handles = list(handles.values())
    handles += [Line2D([], [], color=CLOSED_LOOP, lw=2.2, label="closed loop (CG)"),
                Line2D([], [], color=NOMINAL, marker="o", ms=3.2, lw=0.8, label="nominal horizon")]
    for k in range(n_cont):
        handles.append(Line2D([], [], color=colors[k], marker="o", mfc="none", ms=3.2, lw=0.8,
                              label="contingency horizon" if n_cont == 1 else f"contingency {k + 1}"))
    handles.append(Line2D([], [], ls="", marker="s", color="black", ms=4.5, label="car at plan time"))
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=math.ceil(len(handles) / 2),
               fontsize=8, frameon=False)
    return fig


# --------------------------------------------------------------------------------------------
# Fig. 7: the (beta, r) phase plane


def stability_envelope(mu: float, ux: float, params: VehicleParams) -> np.ndarray:
    """Corners (5, 2) of the stability envelope (paper 5d) in the ``(beta, r)`` plane, closed.

    ``|r| <= mu g / ux`` and ``|beta - b r / ux| <= alpha_r_peak`` with
    ``alpha_r_peak = atan(3 mu fz_r / C_r)`` and the static rear load ``fz_r = m g a / L``.

    Parameters
    ----------
    mu : float
        The friction coefficient of the envelope.
    ux : float
        The longitudinal speed [m/s], > 0.
    params : VehicleParams
        The vehicle.
    """
    if not (math.isfinite(ux) and ux > 0):
        raise ValueError(f"stability_envelope needs ux > 0 m/s, got {ux!r}")
    _, fzr = normal_loads(params)
    a_peak = float(saturation_slip(mu, float(fzr), params.cr))
    r_max = mu * GRAVITY / ux
    b = params.b
    pts = [
        (b * r_max / ux + a_peak, r_max),
        (b * r_max / ux - a_peak, r_max),
        (-b * r_max / ux - a_peak, -r_max),
        (-b * r_max / ux + a_peak, -r_max),
    ]
    return np.array(pts + pts[:1])


def _default_phase_snapshot(result: SimResult, path: Path) -> PlanSnapshot | None:
    snaps = [p for p in result.plans if p.plans]
    if not snaps:
        return None
    slack = np.array([max(float(np.max(pl.slack_stab)) for pl in p.plans[1:]) if len(p.plans) > 1 else 0.0
                      for p in snaps])
    if slack.max() > 1e-3:
        return snaps[int(np.argmax(slack))]
    turn = _turn_range(path)
    target = turn[0] if turn else float(np.median([_snapshot_s(result, p) for p in snaps]))
    s_snap = np.array([_snapshot_s(result, p) for p in snaps])
    return snaps[int(np.argmin(np.abs(s_snap - target)))]


def phase_figure(
    result: SimResult,
    scenario: Scenario,
    snapshot_time: float | None = None,
    *,
    node_stride: int = 5,
) -> Figure:
    """Stability envelopes, predicted and closed-loop ``(beta, r)`` (paper Fig. 7).

    Draws the stability-envelope parallelograms for the nominal mu (blue) and each contingency mu
    (red/orange) at the speed of the chosen snapshot, the closed-loop ``(atan(uy/ux), r)`` of the
    whole run (green, the snapshot instant marked), and the plans of one snapshot as
    ``(uy/ux, r)`` (nominal blue, contingencies red, every ``node_stride``-th node marked).

    Parameters
    ----------
    snapshot_time : float, optional
        Time [s] of the plans to show (nearest kept snapshot). Default: the snapshot whose
        contingency plans use the most stability slack, or, when none uses any, the one nearest
        the turn entry.
    """
    if not isinstance(result, SimResult):
        raise ValueError(f"phase_figure takes one SimResult, got {type(result).__name__}")
    params = scenario.vehicle
    path = scenario.road.path
    kept = [p for p in result.plans if p.plans]
    if snapshot_time is None:
        snap = _default_phase_snapshot(result, path)
    elif kept:
        tk = np.array([p.t for p in kept])
        snap = kept[int(np.argmin(np.abs(tk - snapshot_time)))]
    else:
        snap = None
    if snap is not None:
        s_snap = _snapshot_s(result, snap)
    else:
        s_snap = float(result.state[0, 0])
    ux = float(scenario.speed.ux_des(s_snap))
    mus = (scenario.controller.nominal_mu,) + tuple(c.mu for c in scenario.controller.contingencies)
    colors = contingency_colors(max(len(mus) - 1, 1))

    fig = new_figure(6.4, 5.2)
    ax = fig.add_subplot(1, 1, 1)
    handles = []
    for j, mu in enumerate(mus):
        c = NOMINAL if j == 0 else colors[(j - 1) % len(colors)]
        env = stability_envelope(mu, ux, params)
        ax.plot(env[:, 0], env[:, 1], color=c, lw=1.6, zorder=2)
        ax.fill(env[:, 0], env[:, 1], color=c, alpha=0.06, zorder=1)
        kind = "nominal" if j == 0 else "contingency"
        handles.append(Line2D([], [], color=c, lw=1.6, label=f"envelope \u03bc = {mu:g} ({kind})"))
    st = result.state
    beta = np.arctan2(st[:, 4], np.maximum(st[:, 3], 1e-3))
    ax.plot(beta, st[:, 5], color=CLOSED_LOOP, lw=1.6, alpha=0.9, zorder=4)
    handles.append(Line2D([], [], color=CLOSED_LOOP, lw=1.6, label="closed loop"))
    if snap is not None:
        for j, plan in enumerate(snap.plans):
            c = NOMINAL if j == 0 else colors[(j - 1) % len(colors)]
            ux_p = np.maximum(np.asarray(scenario.speed.ux_des(plan.s), dtype=float), 1e-3)
            b_p = plan.x[:, 0] / ux_p
            r_p = plan.x[:, 1]
            idx = np.arange(node_stride, plan.s.size, node_stride)
            ax.plot(b_p, r_p, "--", color=c, lw=0.9, alpha=0.8, zorder=3)
            ax.plot(b_p[idx], r_p[idx], "o", color=c, ms=3.5, mfc="none" if j else c, zorder=5)
            if j == 0:
                name = "nominal plan"
            else:
                name = "contingency plan" if len(snap.plans) == 2 else f"contingency {j} plan"
            handles.append(Line2D([], [], color=c, marker="o", ms=3.5, mfc="none" if j else c, lw=0.9, ls="--",
                                  label=name))
        i0 = int(np.argmin(np.abs(result.t - snap.t)))
        ax.plot(beta[i0], st[i0, 5], "s", color="black", ms=6, zorder=6)
        handles.append(Line2D([], [], ls="", marker="s", color="black", ms=6, label=f"car at t = {snap.t:.2f} s"))
        ax.set_title(f"{result.scenario}/{result.controller}: plans at t = {snap.t:.2f} s "
                     f"(s = {s_snap:.1f} m), u_x = {ux:g} m/s", fontsize=10)
    else:
        ax.set_title(f"{result.scenario}/{result.controller}, u_x = {ux:g} m/s", fontsize=10)
    ax.axhline(0.0, color="#bbbbbb", lw=0.6, zorder=0)
    ax.axvline(0.0, color="#bbbbbb", lw=0.6, zorder=0)
    ax.set_xlabel("sideslip \u03b2 \u2248 u_y/u_x [rad]")
    ax.set_ylabel("yaw rate r [rad/s]")
    ax.grid(True, alpha=0.25)
    ax.legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.9)
    return fig
