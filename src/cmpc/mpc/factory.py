"""The controller a configuration asks for: steering-only CMPC/DMPC or the longitudinal MPC."""

from __future__ import annotations

from collections.abc import Callable

from cmpc.config.controller import ControllerConfig
from cmpc.mpc.controller import CMPCController
from cmpc.mpc.longitudinal.controller import LongitudinalController
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile
from cmpc.physics.vehicle import VehicleParams
from cmpc.solvers import QPBackend

__all__ = ["make_controller"]


def make_controller(
    config: ControllerConfig,
    road: Road,
    speed: SpeedProfile,
    params: VehicleParams,
    *,
    backend_wrapper: Callable[[QPBackend], QPBackend] | None = None,
) -> CMPCController:
    """A :class:`LongitudinalController` if ``config.longitudinal``, else a :class:`CMPCController`.

    Both take ``step(state, t, delta_applied=None, *, fx_applied=None, observation=None)``; the
    longitudinal one fills ``ControlOutput.fx``.

    Parameters
    ----------
    config : ControllerConfig
    road : Road
    speed : SpeedProfile
    params : VehicleParams
    backend_wrapper : callable, optional
        Applied to every backend the controller makes.
    """
    if not isinstance(config, ControllerConfig):
        raise ValueError(f"make_controller needs a ControllerConfig, got {type(config).__name__}")
    cls = LongitudinalController if config.longitudinal else CMPCController
    return cls(config, road, speed, params, backend_wrapper=backend_wrapper)
