"""The closed-loop simulator: plant, actuator and sensors around a controller, and the metrics.

- :mod:`~cmpc.sim.plant`: the nonlinear vehicle on the road (friction under each axle, RK4);
- :mod:`~cmpc.sim.actuator`: steering rate limit, first-order lag and pure delay;
- :mod:`~cmpc.sim.sensors`: the measurement the controller sees (noise, NaN, jumps);
- :mod:`~cmpc.sim.solver_faults`: forced solver failures and iteration caps;
- :mod:`~cmpc.sim.road_users`: pedestrians and the lead car as functions of time, and what the
  car observes of them;
- :mod:`~cmpc.sim.loop`: the closed loop wiring them together, :func:`~cmpc.sim.loop.simulate`;
- :mod:`~cmpc.sim.result`: :class:`~cmpc.sim.result.SimResult`, the run's time series and plans;
- :mod:`~cmpc.sim.metrics`: :func:`~cmpc.sim.metrics.compute_metrics` and
  :func:`~cmpc.sim.metrics.stats`, used by runs, sweeps and the benchmark.
"""
