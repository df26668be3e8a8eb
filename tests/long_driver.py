"""A small closed loop for the longitudinal MPC's tests (the real loop lives in cmpc.sim).

The plant applies the controller's force: drive on the front axle, braking split as the MPC
assumes, each axle's force clipped to its own friction and the lateral capacity derated by it;
brakes hold a car at standstill instead of pushing it backward.
"""
import numpy as np
from cmpc.physics.tire import fiala
from cmpc.physics.vehicle import normal_loads, progress_rate
from cmpc.sim.plant import Plant, rk4_step
from cmpc.mpc.longitudinal.model import axle_longitudinal_forces


class ForcePlant(Plant):
    """The plant with the MPC's force: braking split, each axle's force clipped to its friction."""

    def __init__(self, *args, brake_front_fraction=0.6, **kw):
        super().__init__(*args, **kw)
        self.bf = brake_front_fraction

    def derivative(self, y, delta, fx, mu_f, mu_r):
        p = self.params
        s, e, dpsi, ux, uy, r = y
        fzf, fzr = normal_loads(p)
        fxf, fxr = axle_longitudinal_forces(np.array(fx), self.bf)
        fxf = float(np.clip(fxf, -mu_f * fzf, mu_f * fzf))
        fxr = float(np.clip(fxr, -mu_r * fzr, mu_r * fzr))
        if ux <= 0.0:  # brakes hold a car at standstill; they do not push it backward
            fxf, fxr = max(fxf, 0.0), max(fxr, 0.0)
        v = max(ux, 0.5)
        af = np.arctan((uy + p.a * r) / v) - delta
        ar = np.arctan((uy - p.b * r) / v)
        fyf = float(fiala(af, mu_f, fzf, p.cf, fx=fxf))
        fyr = float(fiala(ar, mu_r, fzr, p.cr, fx=fxr))
        kappa = float(self.road.path.curvature(s))
        sd = float(progress_rate(e, dpsi, ux, uy, kappa))
        return np.array([sd, ux * np.sin(dpsi) + uy * np.cos(dpsi), r - kappa * sd,
                         (fxf + fxr) / p.mass + r * uy, (fyf + fyr) / p.mass - r * ux,
                         (p.a * fyf - p.b * fyr) / p.yaw_inertia])

    def step_fx(self, delta, fx, dt):
        y0 = self.state
        mu_f, mu_r = self.axle_friction(y0)
        self.state = rk4_step(lambda y: self.derivative(y, delta, fx, mu_f, mu_r), y0, dt)
        if self.state[3] < 0.0 and fx <= 0.0:
            self.state = self.state.copy()
            self.state[3] = 0.0


def drive(ctrl, scenario, t_end, *, ux0=None, observe=None, dt_plant=0.002):
    """Run ``ctrl`` on a ForcePlant; returns arrays of t, state, delta, fx and the outputs' flags."""
    period = ctrl.config.control_period
    n_sub = int(round(period / dt_plant))
    ux0 = float(scenario.speed.ux_des(0.0)) if ux0 is None else ux0
    plant = ForcePlant(scenario.vehicle, scenario.road, scenario.speed, [0, 0, 0, ux0, 0, 0],
                       brake_front_fraction=ctrl.config.speed_planning.brake_front_fraction)
    delta = fx = t = 0.0
    rec = {"status": [], "t": [], "x": [], "delta": [], "fx": [], "fallback": [], "step": [], "iters": []}
    while t < t_end - 1e-9:
        obs = observe(t, plant.state) if observe else None
        out = ctrl.step(plant.state, t, delta, fx_applied=fx, observation=obs)
        delta, fx = out.delta, out.fx
        for k, v in (("t", t), ("x", plant.state.copy()), ("delta", delta), ("fx", fx), ("fallback", out.fallback),
                     ("step", out.step_time), ("iters", out.iterations), ("status", out.status.name)):
            rec[k].append(v)
        for _ in range(n_sub):
            plant.step_fx(delta, fx, dt_plant)
        t += period
    return {k: np.asarray(v) for k, v in rec.items()}
