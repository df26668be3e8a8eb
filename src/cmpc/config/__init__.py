"""Configuration: what a controller, a solver, a fault set-up and a simulation are built from.

Frozen, validated dataclasses and enums, and nothing that runs: importing these modules loads no
solver, so reading and checking a scenario stays cheap (``cmpc.scenarios`` builds on this floor).
"""

from cmpc.config.controller import (
    Contingency,
    ControllerConfig,
    Hold,
    Horizon,
    Linearization,
    Stage0Steer,
    Weights,
)
from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.config.estimation import EstimatorConfig
from cmpc.config.longitudinal import LeadBraking, LongitudinalConfig, PopOut
from cmpc.config.faults import FAULT_KINDS, MAX_ACTUATOR_DELAY, FaultConfig, delay_steps
from cmpc.config.sim import CONTROLLER_KINDS, SimConfig
from cmpc.solvers.settings import BackendSettings

__all__ = [
    "BackendSettings",
    "CONTROLLER_KINDS",
    "Contingency",
    "ControllerConfig",
    "EstimatorConfig",
    "FAULT_KINDS",
    "FaultConfig",
    "Hold",
    "LeadBraking",
    "LeadVehicle",
    "LongitudinalConfig",
    "Pedestrian",
    "PopOut",
    "Horizon",
    "Linearization",
    "MAX_ACTUATOR_DELAY",
    "SimConfig",
    "Stage0Steer",
    "Weights",
    "delay_steps",
]
