"""cmpc: Contingency Model Predictive Control for automated vehicles.

``cmpc.simulate(scenario, controller)`` runs one closed-loop experiment (see
:func:`cmpc.sim.loop.simulate`); ``cmpc.scenarios.load(name_or_path)`` reads a scenario.
Submodules load on first use, so ``import cmpc.physics.tire`` stays light.
"""

__version__ = "0.1.0"

__all__ = ["simulate", "__version__"]


def __getattr__(name: str):
    if name == "simulate":
        from cmpc.sim.loop import simulate

        return simulate
    raise AttributeError(f"module 'cmpc' has no attribute {name!r}")
