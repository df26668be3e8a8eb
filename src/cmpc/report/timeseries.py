"""Diagnostics of closed-loop runs over progress or time: steer, lateral error, slacks and
friction (:func:`timeseries_figure`), and the QP solve and control-step times
(:func:`solve_time_figure`).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from cmpc.report.canvas import ICE, ROAD, RUN_COLORS, check_results, new_figure, scenarios_for
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = ["timeseries_figure", "solve_time_figure"]

# matplotlib >= 3.10 spells horizontal box plots orientation="horizontal" (vert= is deprecated).
_HORIZONTAL_BOX = (
    {"orientation": "horizontal"} if "orientation" in inspect.signature(Axes.boxplot).parameters else {"vert": False}
)


def _low_mu_ranges(scenario: Scenario) -> list[tuple[float, float]]:
    base = scenario.road.surface.mu
    return [(p.s_start, p.s_end) for p in scenario.road.surface.patches if p.mu < base]


def timeseries_figure(
    results: Sequence[SimResult],
    labels: Sequence[str] | None = None,
    scenario: Scenario | Sequence[Scenario] | None = None,
    *,
    x_axis: str = "s",
) -> Figure:
    """Stacked diagnostics of several runs against progress ``s`` [m] or time ``t`` [s].

    Panels (top to bottom): steer angle [deg] (applied solid, commanded dotted); lateral error
    ``e`` [m] with the limits of the CG, ``left - w/2`` and ``right + w/2`` (grey, needs the
    scenario); the largest stability and environment slack of each control step's plans (solid
    and dashed, symmetric-log scale so that small and large slacks both show); the friction under
    the front axle. Low-friction patches are shaded cyan when plotting against ``s``.

    Parameters
    ----------
    results : sequence of SimResult
        The runs.
    labels : sequence of str, optional
        One label per run (default ``"<scenario>/<controller>"``).
    scenario : Scenario or sequence of Scenario, optional
        The scenario of all runs, or of each (for the road limits and the patches).
    x_axis : {"s", "t"}
        Progress [m] or time [s] on the horizontal axis.
    """
    labels = check_results(results, labels, "timeseries_figure")
    scenarios = scenarios_for(results, scenario, "timeseries_figure")
    if x_axis not in ("s", "t"):
        raise ValueError(f"x_axis must be 's' or 't', got {x_axis!r}")
    fig = new_figure(8.0, 9.0)
    axes = fig.subplots(4, 1, sharex=True)
    ax_d, ax_e, ax_sl, ax_mu = axes
    shaded: set[tuple[float, float]] = set()
    limits: set[tuple[float, ...]] = set()
    run_handles = []
    for k, (r, sc, label) in enumerate(zip(results, scenarios, labels)):
        c = RUN_COLORS[k % len(RUN_COLORS)]
        run_handles.append(Line2D([], [], color=c, lw=1.6, label=label))
        s = r.state[:, 0]
        xs = s if x_axis == "s" else r.t
        xc = np.interp(r.t_ctrl, r.t, s) if x_axis == "s" else r.t_ctrl
        ax_d.plot(xs, np.degrees(r.delta), color=c, lw=1.2)
        if r.delta_cmd.size:
            ax_d.step(xc, np.degrees(r.delta_cmd), where="post", color=c, lw=0.7, ls=":")
        ax_e.plot(xs, r.state[:, 1], color=c, lw=1.3)
        if sc is not None:
            half = 0.5 * sc.vehicle.width
            left, right = sc.road.edges.left_at(s) - half, sc.road.edges.right_at(s) + half
            key = (x_axis, float(xs[0]), float(xs[-1]), float(left.min()), float(left.max()),
                   float(right.min()), float(right.max()))
            if key not in limits:  # the same road twice: draw its limits once
                limits.add(key)
                ax_e.plot(xs, left, color=ROAD, lw=1.2, zorder=1)
                ax_e.plot(xs, right, color=ROAD, lw=1.2, zorder=1)
            if x_axis == "s":
                for rng in _low_mu_ranges(sc):
                    if rng not in shaded:
                        shaded.add(rng)
                        for ax in axes:
                            ax.axvspan(rng[0], rng[1], color=ICE, alpha=0.25, lw=0, zorder=0)
        if r.slack_stab_max.size:
            ax_sl.plot(xc, r.slack_stab_max, color=c, lw=1.0)
            ax_sl.plot(xc, r.slack_env_max, color=c, lw=1.0, ls="--")
        ax_mu.plot(xs, r.mu_front, color=c, lw=1.3)
    extra = [Patch(facecolor=ICE, alpha=0.25, label="low friction (patch)")] if shaded else []
    fig.legend(handles=run_handles + extra, loc="outside upper center", ncol=min(len(run_handles) + len(extra), 5),
               fontsize=8, frameon=False)
    ax_d.set_ylabel("steer δ [deg]")
    ax_d.legend(handles=[Line2D([], [], color="k", lw=1.2, label="applied"),
                         Line2D([], [], color="k", lw=0.7, ls=":", label="commanded")],
                fontsize=8, loc="lower left", framealpha=0.9)
    ax_e.set_ylabel("lateral error e [m]")
    if limits:
        ax_e.legend(handles=[Line2D([], [], color=ROAD, lw=1.2, label="CG limits (edge ∓ w/2)")],
                    fontsize=8, loc="lower left", framealpha=0.9)
    ax_sl.set_ylabel("max slack")
    ax_sl.set_yscale("symlog", linthresh=1e-2)
    # At least the linear range's height: slacks at the solver's tolerance (1e-13) draw as zero
    # instead of filling an axis scaled to them.
    ax_sl.set_ylim(0.0, max(ax_sl.get_ylim()[1], 0.1))
    ax_sl.legend(handles=[Line2D([], [], color="k", lw=1.0, label="stability [rad, rad/s]"),
                          Line2D([], [], color="k", lw=1.0, ls="--", label="environment [m]")],
                 fontsize=8, loc="upper left", framealpha=0.9)
    ax_mu.set_ylabel("μ front axle")
    ax_mu.set_ylim(bottom=0.0)
    ax_mu.set_xlabel("progress s [m]" if x_axis == "s" else "time t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.25)
    return fig


def solve_time_figure(results: Sequence[SimResult], labels: Sequence[str] | None = None) -> Figure:
    """Per-step QP solve time and whole-step time of each run, and their distributions.

    Left: ``step_ms`` (line) and ``solve_ms`` (dots) against time, log scale (the first step,
    with its extra successive linearizations, is far above the rest). Right: horizontal box plots
    per run and kind (box p25-p75 with the median, whiskers p5-p95, a cross at the maximum).

    Parameters
    ----------
    results : sequence of SimResult
        The runs.
    labels : sequence of str, optional
        One label per run (default ``"<scenario>/<controller>"``).
    """
    labels = check_results(results, labels, "solve_time_figure")
    fig = new_figure(11.0, 4.6)
    ax_t, ax_b = fig.subplots(1, 2, width_ratios=(1.6, 1.0))
    data, names, cols = [], [], []
    for k, (r, label) in enumerate(zip(results, labels)):
        c = RUN_COLORS[k % len(RUN_COLORS)]
        ax_t.plot(r.t_ctrl, r.step_ms, color=c, lw=0.6, alpha=0.8)
        ax_t.plot(r.t_ctrl, r.solve_ms, ".", color=c, ms=1.5, alpha=0.5)
        for vals, kind in ((r.solve_ms, "solve"), (r.step_ms, "step")):
            v = np.asarray(vals, dtype=float)
            data.append(v[v > 0] if np.any(v > 0) else np.full(1, np.nan))
            names.append(f"{label}  {kind}")
            cols.append(c)
    ax_t.set_yscale("log")
    ax_t.set_xlabel("time t [s]")
    ax_t.set_ylabel("time per control step [ms]")
    ax_t.set_title("per control step (log scale)", fontsize=8)
    ax_t.grid(True, which="both", alpha=0.2)
    handles = [Line2D([], [], color=RUN_COLORS[k % len(RUN_COLORS)], lw=1.5, label=lab)
               for k, lab in enumerate(labels)]
    handles += [Line2D([], [], color="k", lw=0.6, label="whole step"),
                Line2D([], [], color="k", ls="", marker=".", ms=5, label="QP solve")]
    ax_t.legend(handles=handles, fontsize=7, ncol=2, loc="upper right", framealpha=0.9)
    pos = np.arange(len(data))[::-1]  # first run on top
    bp = ax_b.boxplot(data, positions=pos, widths=0.6, whis=(5, 95), showfliers=False, patch_artist=True,
                      **_HORIZONTAL_BOX)
    for box, c in zip(bp["boxes"], cols):
        box.set_facecolor(c)
        box.set_alpha(0.35)
    for median in bp["medians"]:
        median.set_color("black")
    for p, d, c in zip(pos, data, cols):
        if np.all(np.isfinite(d)):
            ax_b.plot(float(np.max(d)), p, "x", color=c, ms=5)
    ax_b.set_yticks(pos, names, fontsize=7)
    ax_b.set_xscale("log")
    ax_b.set_xlabel("time per control step [ms]")
    ax_b.set_title("box p25-p75 | median, whiskers p5-p95, × max", fontsize=8)
    ax_b.grid(True, axis="x", which="both", alpha=0.2)
    return fig
