"""What every figure of cmpc shares: a fresh Agg figure, the PNG writer, colours, argument checks.

Every figure is a :class:`matplotlib.figure.Figure` with its own Agg canvas; nothing global is
touched (no ``pyplot``, no backend switch, no rcParams), so the report modules are safe to
import anywhere. Colours follow the paper: closed loop green, nominal horizon blue,
contingency horizons red (several in shades from red to orange), ice cyan, road edge grey.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cmpc.files import write_atomic
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = [
    "DPI",
    "CLOSED_LOOP",
    "NOMINAL",
    "ICE",
    "ROAD",
    "RUN_COLORS",
    "contingency_colors",
    "new_figure",
    "save",
    "check_results",
    "scenarios_for",
]

DPI = 130  # PNG resolution [dots per inch]
CLOSED_LOOP = "#2ca02c"  # green
NOMINAL = "#1f5fd6"  # blue
ICE = "#5fd3e8"  # cyan
ROAD = "#8c8c8c"  # grey
# Colours of several runs in one figure, in order.
RUN_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


def contingency_colors(k: int) -> list[str]:
    """``k`` shades from red to orange for the contingency horizons (pure red when ``k = 1``).

    Parameters
    ----------
    k : int
        The number of contingencies (0 gives none).
    """
    if k <= 0:
        return []
    reds = ("#d62728", "#f26b1d", "#f5a300", "#b3001b", "#ff8c69")
    return [reds[i % len(reds)] for i in range(k)]


def new_figure(width: float, height: float, layout: str | None = "constrained") -> Figure:
    """A fresh figure with its own Agg canvas (no ``pyplot`` state).

    Parameters
    ----------
    width, height : float
        Size [inch].
    layout : str or None
        matplotlib's layout engine (``"constrained"``, or None to place axes by hand).
    """
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: str | os.PathLike, dpi: int = DPI) -> str:
    """Write ``fig`` as a PNG file (atomically: :func:`cmpc.files.write_atomic`); return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : path-like
        The file; it must end in ``.png``. Missing folders are created.
    dpi : int
        Resolution [dots per inch].
    """
    path = os.fspath(path)
    if not path.lower().endswith(".png"):
        raise ValueError(f"save writes PNG files; the path must end in .png, got {path!r}")
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    FigureCanvasAgg(fig)  # always render with Agg, whatever canvas the figure had
    write_atomic(path, lambda fh: fig.savefig(fh, dpi=dpi, format="png"))
    return path


def check_results(results: Sequence[SimResult], labels: Sequence[str] | None, name: str) -> list[str]:
    """Check a list of runs for a figure and return their labels (``"<scenario>/<controller>"``).

    Parameters
    ----------
    results : sequence of SimResult
        The runs (at least one).
    labels : sequence of str, optional
        One label per run.
    name : str
        The figure function, for messages.

    Raises
    ------
    ValueError
        For a single result instead of a list, an empty list, or a wrong number of labels.
    """
    if isinstance(results, SimResult):
        raise ValueError(f"{name} takes a list of SimResult, got a single SimResult")
    if len(results) == 0:
        raise ValueError(f"{name} needs at least one SimResult, got none")
    for i, r in enumerate(results):
        if not isinstance(r, SimResult):
            raise ValueError(f"{name}: results[{i}] must be a SimResult, got {type(r).__name__}")
    if labels is None:
        return [f"{r.scenario}/{r.controller}" for r in results]
    labels = [str(x) for x in labels]
    if len(labels) != len(results):
        raise ValueError(f"{name}: need one label per result ({len(results)}), got {len(labels)}")
    return labels


def scenarios_for(results: Sequence[SimResult], scenario, name: str) -> list[Scenario | None]:
    """The scenario of each run: one for all, one per run, or None.

    Parameters
    ----------
    results : sequence of SimResult
        The runs.
    scenario : Scenario, sequence of Scenario, or None
        What the caller gave.
    name : str
        The figure function, for messages.
    """
    if scenario is None or isinstance(scenario, Scenario):
        return [scenario] * len(results)
    scs = list(scenario)
    if len(scs) != len(results):
        raise ValueError(f"{name}: need one scenario per result ({len(results)}), got {len(scs)}")
    for i, sc in enumerate(scs):
        if not isinstance(sc, Scenario):
            raise ValueError(f"{name}: scenario[{i}] must be a Scenario, got {type(sc).__name__}")
    return scs
