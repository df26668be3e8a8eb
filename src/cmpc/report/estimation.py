"""The friction estimator of a run over progress: the estimate with its one-sigma band against the
friction under the axles, the nominal friction the controller used, and the probability of low
friction with the detections (:mod:`cmpc.mpc.friction`)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from cmpc.report.canvas import new_figure
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = ["estimation_figure"]


def estimation_figure(result: SimResult, scenario: Scenario) -> Figure:
    """Two panels against progress ``s`` [m]: friction (estimate +- sigma, under the front and
    rear axles, the nominal used) and the probability of low friction (detections shaded).

    Parameters
    ----------
    result : SimResult
        A run with friction estimation.
    scenario : Scenario
        Its scenario (the detection threshold).

    Raises
    ------
    ValueError
        If the run has no friction estimate.
    """
    if not result.mu_estimate.size:
        raise ValueError(f"estimation_figure: run {result.scenario}/{result.controller} has no friction estimate "
                         "(set [controller] friction_estimation = true)")
    ctrl = scenario.controller
    s_ctrl = np.interp(result.t_ctrl[: result.mu_estimate.size], result.t, result.state[:, 0])
    mu, sd = result.mu_estimate, result.mu_sigma
    shown = np.minimum(mu, 1.0)
    fig = new_figure(8.0, 5.6)
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(result.state[:, 0], result.mu_front, color="#17becf", lw=2, label="under the front axle (true)")
    top.plot(result.state[:, 0], result.mu_rear, color="#9edae5", lw=1.5, ls="--", label="under the rear axle (true)")
    top.fill_between(s_ctrl, np.maximum(shown - sd, 0.0), np.minimum(shown + sd, 1.0), color="#ff7f0e", alpha=0.25,
                     lw=0, label="estimate +- sigma")
    top.plot(s_ctrl, shown, color="#ff7f0e", lw=1, label="estimate")
    top.plot(s_ctrl, result.nominal_mu_used, color="#1f77b4", lw=1.5, label="nominal used by the controller")
    top.axhline(ctrl.estimator.low_fraction * ctrl.nominal_mu, color="grey", ls=":", lw=1, label="low-friction threshold")
    top.set_ylim(0.0, max(0.5, 1.6 * ctrl.nominal_mu))
    top.set_ylabel("friction [-]")
    top.legend(fontsize=7, ncol=2, loc="upper right")
    top.set_title(f"{result.scenario}/{result.controller}: friction estimated online")
    bottom.plot(s_ctrl, result.low_mu_probability, color="#d62728", lw=1, label="P(friction below threshold)")
    det = result.low_mu_detected.astype(float)
    bottom.fill_between(s_ctrl, 0.0, det, step="post", color="#d62728", alpha=0.15, lw=0, label="low friction detected")
    bottom.axhline(ctrl.estimator.p_detect, color="grey", ls="--", lw=1, label="detection level")
    bottom.set_ylim(-0.02, 1.02)
    bottom.set_xlabel("progress s [m]")
    bottom.set_ylabel("probability")
    bottom.legend(fontsize=7, loc="upper right")
    return fig
