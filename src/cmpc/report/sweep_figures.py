"""Figures of a sweep: the edge-excess map over the grid, the success shares, and the
distribution of the edge excess, beside the run figures of :mod:`cmpc.report.figures`.

They read a sweep's rows and summary as plain data (:mod:`cmpc.campaigns.sweep` writes them);
nothing here depends on how the sweep ran.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from cmpc.report.canvas import new_figure, save
from cmpc.report.probability import tradeoff_figure, tradeoff_keys

__all__ = ["map_figure", "success_figure", "cdf_figure", "write_figures", "CONTROLLER_COLORS"]


CONTROLLER_COLORS = {"dmpc": "#1f77b4", "cmpc": "#d62728"}  # one colour per controller


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def map_figure(summary: dict, controllers: Sequence[str], name: str, threshold: float) -> Figure:
    """The mean max edge excess over the grid: a line over one grid key, else a heat map per
    controller over the first two keys (each cell labelled with its value).

    Parameters
    ----------
    summary : dict
        The sweep's summary, with its ``grid_map``.
    controllers : sequence of str
        The controllers, in order (one panel, bar or curve each).
    name : str
        The sweep's name (in the title).
    threshold : float
        The success threshold on the max edge excess [m].
    """
    grid = summary["grid_map"]
    keys, axes = grid["keys"], grid["values"]
    ctrls = list(controllers)
    maps = [np.asarray(grid["mean_edge_excess_m"][c], dtype=float) for c in ctrls]
    finite = [m[np.isfinite(m)] for m in maps]
    vmax = max([float(f.max()) for f in finite if f.size] + [threshold, 1e-3])
    if len(keys) == 1:
        fig = new_figure(6.4, 4.0)
        ax = fig.add_subplot()
        xs = np.arange(len(axes[0]))
        for c, m in zip(ctrls, maps):
            ax.plot(xs, m, "o-", color=CONTROLLER_COLORS.get(c), label=c.upper())
        ax.axhline(threshold, color="grey", ls="--", lw=1, label="success threshold")
        ax.set_xticks(xs, [_label(v) for v in axes[0]])
        ax.set_xlabel(keys[0])
        ax.set_ylabel("mean max edge excess [m]")
        ax.legend()
        ax.set_title(f"{name}: edge excess over {keys[0]}")
        return fig
    fig = new_figure(4.2 * len(ctrls) + 1.0, 4.2)
    axs = fig.subplots(1, len(ctrls), squeeze=False)[0]
    image = None
    for ax, c, m in zip(axs, ctrls, maps):
        shown = np.ma.masked_invalid(m.T)  # rows: the second key, columns: the first
        image = ax.imshow(shown, origin="lower", aspect="auto", cmap="magma_r", vmin=0.0, vmax=vmax)
        for (j, i), v in np.ndenumerate(m.T):
            text = "n/a" if not math.isfinite(v) else f"{v:.2f}"
            dark = math.isfinite(v) and v > 0.55 * vmax
            ax.text(i, j, text, ha="center", va="center", fontsize=8, color="white" if dark else "black")
        ax.set_xticks(range(len(axes[0])), [_label(v) for v in axes[0]])
        ax.set_yticks(range(len(axes[1])), [_label(v) for v in axes[1]])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(keys[1])
        ax.set_title(f"{c.upper()}: mean max edge excess [m]")
    fig.colorbar(image, ax=list(axs), label="max edge excess [m] (0 = on the road)")
    return fig


def success_figure(summary: dict, controllers: Sequence[str], name: str, threshold: float) -> Figure:
    """One bar per controller: the shares of trials that succeeded, failed, or raised.

    Parameters
    ----------
    summary : dict
        The sweep's summary.
    controllers : sequence of str
        The controllers, in order (one panel, bar or curve each).
    name : str
        The sweep's name (in the title).
    threshold : float
        The success threshold on the max edge excess [m].
    """
    ctrls = list(controllers)
    fig = new_figure(6.4, 1.2 + 0.7 * len(ctrls))
    ax = fig.add_subplot()
    parts = (("success", "#2ca02c"), ("failed (off the road or not completed)", "#ff7f0e"),
             ("error (the run raised)", "#7f7f7f"))
    for y, c in enumerate(ctrls):
        s = summary["controllers"][c]
        n = max(s["trials"], 1)
        shares = (s["success"] / n, (s["trials"] - s["success"] - s["errors"]) / n, s["errors"] / n)
        left = 0.0
        for (label, color), share in zip(parts, shares):
            ax.barh(y, share, left=left, color=color, label=label if y == 0 else None)
            if share >= 0.08:
                ax.text(left + share / 2, y, f"{100 * share:.0f}%", ha="center", va="center", color="white")
            left += share
    ax.set_yticks(range(len(ctrls)), [f"{c.upper()} ({summary['controllers'][c]['trials']})" for c in ctrls])
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of trials")
    ax.set_title(f"{name}: success = completed and edge excess <= {threshold:g} m")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.35 if len(ctrls) < 3 else -0.2), ncol=3,
              fontsize=8, frameon=False)
    return fig


def cdf_figure(rows: Sequence[dict], controllers: Sequence[str], name: str, threshold: float) -> Figure:
    """The empirical distribution of the max edge excess per controller (runs that did not raise).

    Parameters
    ----------
    rows : sequence of dict
        The trials' rows.
    controllers : sequence of str
        The controllers, in order (one panel, bar or curve each).
    name : str
        The sweep's name (in the title).
    threshold : float
        The success threshold on the max edge excess [m].
    """
    fig = new_figure(6.4, 4.0)
    ax = fig.add_subplot()
    for c in controllers:
        x = np.sort([r["max_edge_excess_m"] for r in rows
                     if r["controller"] == c and r.get("status") == "ok" and r.get("max_edge_excess_m") is not None])
        if x.size:
            ax.step(np.concatenate([[0.0], x]), np.arange(x.size + 1) / x.size, where="post",
                    color=CONTROLLER_COLORS.get(c), label=f"{c.upper()} ({x.size} runs)")
    ax.axvline(threshold, color="grey", ls="--", lw=1, label="success threshold")
    ax.set_xlabel("max edge excess [m]")
    ax.set_ylabel("share of runs at or below")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{name}: distribution of the edge excess")
    ax.legend()
    return fig


def write_figures(out: str | os.PathLike, rows: Sequence[dict], summary: dict, *,
                  controllers: Sequence[str], name: str, threshold: float) -> dict[str, str]:
    """Write the summary figures as PNG into ``out``; returns file name -> caption.

    ``edge_excess_map.png`` (when the summary has a ``grid_map``), ``success_rates.png`` and
    ``edge_excess_cdf.png``; ``probability_tradeoff.png`` when the grid varies a contingency's
    probability and a friction (:mod:`cmpc.report.probability`).

    Parameters
    ----------
    out : path-like
        The folder.
    rows : sequence of dict
        The trials' rows.
    summary : dict
        The sweep's summary (:func:`cmpc.campaigns.sweep.summarize`).
    controllers : sequence of str
        The sweep's controllers, in order.
    name : str
        The sweep's name (in the titles).
    threshold : float
        The success threshold on the max edge excess [m].
    """
    out = Path(out)
    figures: dict[str, str] = {}
    if "grid_map" in summary:
        keys = summary["grid_map"]["keys"]
        save(map_figure(summary, controllers, name, threshold), out / "edge_excess_map.png")
        figures["edge_excess_map.png"] = f"mean max edge excess per controller over {' x '.join(keys)}"
        pair = tradeoff_keys(keys)
        if pair is not None:
            for c in controllers:
                if any(r.get("controller") == c for r in rows):
                    file = "probability_tradeoff.png" if c == "cmpc" else f"probability_tradeoff_{c}.png"
                    save(tradeoff_figure(rows, *pair, name, threshold, controller=c), out / file)
                    figures[file] = (f"{c.upper()}: deviation at the highest friction against edge excess "
                                     f"at the lowest, over {pair[0]}")
    save(success_figure(summary, controllers, name, threshold), out / "success_rates.png")
    figures["success_rates.png"] = "share of trials that succeeded, failed, or raised, per controller"
    save(cdf_figure(rows, controllers, name, threshold), out / "edge_excess_cdf.png")
    figures["edge_excess_cdf.png"] = "distribution of the max edge excess per controller"
    return figures


