"""The friction estimator in the loop: the sensors it reads, its estimate each control step, and
the nominal friction it hands the controller (docs/design.md, 'Friction estimation').

The sensors read the clean plant (``ux, uy, r``, the accelerometer's ``ax, ay`` and the applied
steer) and add the seeded Gaussian noise of :class:`cmpc.config.estimation.EstimatorConfig`: one
draw of six standard normals per control step, from a generator of its own, so the estimator's
noise does not change the other faults' and a run without estimation draws nothing.
"""

from __future__ import annotations

import numpy as np

from cmpc.mpc.controller import CMPCController
from cmpc.mpc.friction import FrictionEstimator
from cmpc.sim.plant import Plant

__all__ = ["EstimationLoop"]


class EstimationLoop:
    """Sensors, estimator and the controller's nominal friction, one control step at a time.

    Parameters
    ----------
    ctrl : CMPCController
        The controller; its configuration's ``estimator`` and ``nominal_mu`` are used.
    """

    def __init__(self, ctrl: CMPCController):
        cfg = ctrl.config
        self.config = cfg.estimator
        self.nominal_mu = cfg.nominal_mu
        self.estimator = FrictionEstimator(cfg.estimator, ctrl.params, cfg.nominal_mu, cfg.control_period)
        self._rng = np.random.default_rng(cfg.estimator.seed)
        c = cfg.estimator
        self._std = np.array([c.noise_ux, c.noise_uy, c.noise_r, c.noise_ax, c.noise_ay, c.noise_delta])
        self.log: dict[str, list] = {"mu": [], "sigma": [], "p_low": [], "detected": [], "nominal_mu": []}

    def step(self, t: float, plant: Plant, delta: float, ctrl: CMPCController) -> None:
        """Measure, estimate, and set the controller's nominal friction for this step.

        While low friction is detected the nominal trajectory models the estimate (at most the
        configured nominal friction); otherwise the configured nominal friction.

        Parameters
        ----------
        t : float
            Time [s].
        plant : Plant
            The plant, read clean (the noise is added here).
        delta : float
            The applied steer [rad].
        ctrl : CMPCController
            The controller whose nominal friction is set.
        """
        ax, ay = plant.accelerations(delta)
        x = plant.state
        clean = np.array([x[3], x[4], x[5], ax, ay, delta])
        ux, uy, r, ax_m, ay_m, d_m = clean + self._std * self._rng.standard_normal(6)
        est = self.estimator.update(t, ux, uy, r, ax_m, ay_m, d_m)
        mu = min(max(est.mu, 0.02), self.nominal_mu) if est.detected else self.nominal_mu
        ctrl.set_nominal_mu(mu)
        for key, v in zip(self.log, (est.mu, est.sigma, est.p_low, est.detected, mu)):
            self.log[key].append(v)

    def arrays(self) -> dict[str, np.ndarray]:
        """The control-rate log as the :class:`cmpc.sim.result.SimResult` fields it fills."""
        return {
            "mu_estimate": np.asarray(self.log["mu"], dtype=float),
            "mu_sigma": np.asarray(self.log["sigma"], dtype=float),
            "low_mu_probability": np.asarray(self.log["p_low"], dtype=float),
            "low_mu_detected": np.asarray(self.log["detected"], dtype=bool),
            "nominal_mu_used": np.asarray(self.log["nominal_mu"], dtype=float),
        }
