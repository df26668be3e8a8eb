"""The trade-off of a probability-weighted contingency: the price of being prepared (the deviation
where the contingency does not happen) against the price of not being prepared (the edge excess
where it does), over the contingency's probability P.

It reads a sweep's rows whose grid varies a ``contingency_probability`` entry and a friction
(``...mu``) with at least two values: the highest friction is where the contingency does not
happen, the lowest where it does (the built-in sweep ``probability``: snow and ice).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from cmpc.report.canvas import new_figure

__all__ = ["tradeoff_keys", "tradeoff_table", "tradeoff_figure"]


def tradeoff_keys(keys: Sequence[str]) -> tuple[str, str] | None:
    """The probability key and the friction key among a sweep's grid keys, or None.

    Parameters
    ----------
    keys : sequence of str
        The grid keys (paths into the scenario document).

    Returns
    -------
    (str, str) or None
        ``(probability_key, friction_key)`` when exactly one key of each kind is varied.
    """
    prob = [k for k in keys if "contingency_probability" in k]
    mu = [k for k in keys if k.rsplit(".", 1)[-1] in ("mu", "friction_scale") and k not in prob]
    if len(prob) == 1 and len(mu) == 1:
        return prob[0], mu[0]
    return None


def tradeoff_table(rows: Sequence[dict], prob_key: str, mu_key: str, controller: str = "cmpc") -> list[dict]:
    """One row per probability: the deviation at the highest friction, the excess at the lowest.

    Parameters
    ----------
    rows : sequence of dict
        The sweep's trial rows.
    prob_key, mu_key : str
        The grid keys of the probability and of the friction (:func:`tradeoff_keys`).
    controller : str
        The controller whose runs are read.

    Returns
    -------
    list of dict
        Sorted by P: ``p``, ``rms_e_high_mu_m`` and ``max_abs_e_high_mu_m`` (the RMS and the
        largest lateral deviation where the friction is high, each the mean over the runs at that
        P), ``max_edge_excess_low_mu_m`` (the
        largest edge excess where it is low), and ``completed`` (every run at that P finished the
        path). A value is None where no run at that P finished without raising.
    """
    ok = [r for r in rows if r.get("controller") == controller and r.get("status") == "ok"]
    mus = sorted({float(r[mu_key]) for r in rows if r.get("controller") == controller})
    if len(mus) < 2:
        raise ValueError(f"the trade-off needs at least two values of {mu_key}, got {mus}")
    lo, hi = mus[0], mus[-1]
    out = []
    for p in sorted({float(r[prob_key]) for r in rows if r.get("controller") == controller}):
        at = [r for r in ok if float(r[prob_key]) == p]

        def mean(metric: str, mu: float) -> float | None:
            vals = [r[metric] for r in at if float(r[mu_key]) == mu and r.get(metric) is not None]
            return float(np.mean(vals)) if vals else None

        out.append({
            "p": p,
            "rms_e_high_mu_m": mean("rms_e_m", hi),
            "max_abs_e_high_mu_m": mean("max_abs_e_m", hi),
            "max_edge_excess_low_mu_m": mean("max_edge_excess_m", lo),
            "completed": bool(at) and all(bool(r.get("completed")) for r in at),
        })
    return out


def tradeoff_figure(rows: Sequence[dict], prob_key: str, mu_key: str, name: str, threshold: float,
                    controller: str = "cmpc") -> Figure:
    """Left: the RMS deviation at high friction and the edge excess at low friction over P; right:
    one against the other, each point labelled with its P.

    Parameters
    ----------
    rows : sequence of dict
        The sweep's trial rows.
    prob_key, mu_key : str
        The grid keys of the probability and of the friction (:func:`tradeoff_keys`).
    name : str
        The sweep's name (in the title).
    threshold : float
        The success threshold on the edge excess [m] (a dashed line).
    controller : str
        The controller whose runs are drawn.
    """
    table = tradeoff_table(rows, prob_key, mu_key, controller)
    mus = sorted({float(r[mu_key]) for r in rows if r.get("controller") == controller})
    p = np.array([t["p"] for t in table])
    dev = np.array([np.nan if t["rms_e_high_mu_m"] is None else t["rms_e_high_mu_m"] for t in table])
    exc = np.array([np.nan if t["max_edge_excess_low_mu_m"] is None else t["max_edge_excess_low_mu_m"]
                    for t in table])
    fig = new_figure(11.0, 4.2)
    left, right = fig.subplots(1, 2)
    left.plot(p, dev, "o-", color="#1f77b4", label=f"RMS e at mu {mus[-1]:g} (price of being prepared)")
    left.plot(p, exc, "s-", color="#d62728", label=f"max edge excess at mu {mus[0]:g} (price of not being prepared)")
    left.axhline(threshold, color="grey", ls="--", lw=1, label="success threshold")
    left.set_xscale("log")
    left.set_xlabel(f"contingency probability P ({prob_key})")
    left.set_ylabel("[m]")
    left.legend(fontsize=8)
    left.set_title(f"{name}: {controller.upper()} over P")
    right.plot(dev, exc, "k.-")
    for i, (pi, x, y) in enumerate(zip(p, dev, exc)):
        if np.isfinite(x) and np.isfinite(y):  # labels alternate above and below: neighbours crowd
            right.annotate(f"P={pi:g}", (x, y), textcoords="offset points", xytext=(2, 6 if i % 2 else -12),
                           fontsize=7)
    right.axhline(threshold, color="grey", ls="--", lw=1)
    right.set_xlabel(f"RMS lateral deviation at mu {mus[-1]:g} [m]")
    right.set_ylabel(f"max edge excess at mu {mus[0]:g} [m]")
    right.set_title("trade-off")
    return fig
