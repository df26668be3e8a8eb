"""The sensors: what the controller measures of the plant state, with the scenario's faults.

The plant state stays clean; only the measurement handed to
:meth:`cmpc.mpc.controller.CMPCController.step` is corrupted: replaced by NaN on chosen control
steps, moved by a fixed jump on others, and noisy (Gaussian, per state component) on all.
Everything is deterministic: the noise comes from ``numpy.random.default_rng(seed)``, one draw of
six standard normals per control step, so two runs with the same configuration are
bit-identical.
"""

from __future__ import annotations

import numpy as np

from cmpc.config.faults import FaultConfig
from cmpc.physics.vehicle import STATE_NAMES

__all__ = ["MeasurementFaults"]


class MeasurementFaults:
    """Corrupts the measured state, control step by control step (NaN, jump, noise).

    The noise generator draws six standard normals every step whether or not noise is added,
    so the noise sequence does not depend on the other faults. On a NaN step the whole
    measurement is NaN; otherwise the noise is added first, then the jump.

    Parameters
    ----------
    config : FaultConfig
        ``nan_steps``, ``jump_steps`` and ``jump``, ``noise_std`` and ``seed`` are used.

    Attributes
    ----------
    counts : dict of str to int
        Steps on which each kind (``"nan"``, ``"jump"``, ``"noise"``) was applied (noise is not
        counted on a NaN step, which hides it).
    """

    def __init__(self, config: FaultConfig):
        self.config = config
        self._rng = np.random.default_rng(config.seed)
        self._std = np.asarray(config.noise_std)
        self._jump = np.asarray(config.jump)
        self._nan = frozenset(config.nan_steps)
        self._jumps = frozenset(config.jump_steps)
        self.counts = {"nan": 0, "jump": 0, "noise": 0}

    def measure(self, state: np.ndarray, step: int) -> np.ndarray:
        """The measurement the controller sees at a control step.

        Call it once per control step, in order: each call advances the noise generator.

        Parameters
        ----------
        state : ndarray, shape (6,)
            True plant state ``[s, e, dpsi, ux, uy, r]`` (not modified).
        step : int
            Control-step index (0 is the first call of the controller in a run).

        Returns
        -------
        ndarray, shape (6,)
            A new array: the state with this step's faults.
        """
        z = self._rng.standard_normal(len(STATE_NAMES))
        y = np.array(state, dtype=float)
        if step in self._nan:
            self.counts["nan"] += 1
            return np.full(len(STATE_NAMES), np.nan)
        if self.config.noisy:
            y = y + self._std * z
            self.counts["noise"] += 1
        if step in self._jumps:
            y = y + self._jump
            self.counts["jump"] += 1
        return y
