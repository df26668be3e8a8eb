"""Tests of the online friction estimator (cmpc.mpc.friction) and of its place in the loop.

Layers: the closed-form Fiala inversion against the tire model; the estimator on measurements
made from the tire model at a steady turn (it detects ice where the front tire is near the ice's
limit, says nothing on a straight, and does not take snow for ice); the configuration and the
scenario file; then closed loops on ``ice_unknown`` (slow): detection within 0.5 s, no false
alarm without the patch, CMPC with estimation on the road as CMPC without it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cmpc.cli import main
from cmpc.config.estimation import EstimatorConfig
from cmpc.files import write_timeseries_csv
from cmpc.mpc.friction import FrictionEstimator, fiala_force, invert_fiala
from cmpc.physics.tire import fiala
from cmpc.physics.vehicle import GRAVITY, VehicleParams
from cmpc.scenarios import ScenarioError, builtin_path, dumps, load, loads
from cmpc.sim.loop import simulate

PARAMS = VehicleParams()
FZ_F = PARAMS.mass * GRAVITY * PARAMS.b / PARAMS.wheelbase
FZ_R = PARAMS.mass * GRAVITY * PARAMS.a / PARAMS.wheelbase
PERIOD = 0.02


# ============================================================================ the inversion
@pytest.mark.parametrize("mu", [0.1, 0.25, 0.9])
def test_fiala_force_is_the_tire_model(mu):
    for alpha in np.linspace(0.001, 0.3, 25):
        ref = -float(fiala(alpha, mu, FZ_F, PARAMS.cf))
        assert fiala_force(math.tan(alpha), mu, FZ_F, PARAMS.cf) == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("mu", [0.1, 0.25, 0.9])
def test_invert_fiala_returns_the_friction_of_the_force(mu):
    """From the edge of the linear region to past the peak, the force tells the friction."""
    alpha_sl = math.atan(3 * mu * FZ_F / PARAMS.cf)
    for alpha in np.linspace(0.05 * alpha_sl, 2.0 * alpha_sl, 30):
        t = math.tan(alpha)
        assert invert_fiala(t, fiala_force(t, mu, FZ_F, PARAMS.cf), FZ_F, PARAMS.cf) == pytest.approx(mu, rel=1e-9)


def test_invert_fiala_in_the_linear_region_and_without_slip():
    c = PARAMS.cf
    assert invert_fiala(0.01, c * 0.01, FZ_F, c) == 2.0  # the linear force: any friction fits
    assert invert_fiala(0.0, 0.0, FZ_F, c) == 2.0  # no slip: no information
    assert invert_fiala(0.05, 0.0, FZ_F, c) == 0.0  # slip and no force: no friction at all


# ============================================================================ the estimator
def _steady_turn(mu: float, front_share: float, ux: float = 5.0):
    """A steady left turn whose front tire uses ``front_share`` of ``mu`` (clean measurements)."""
    fyf = front_share * mu * FZ_F
    fyr = PARAMS.a / PARAMS.b * fyf  # steady: a Fyf = b Fyr
    alpha_sl_f, alpha_sl_r = (math.atan(3 * mu * fz / c) for fz, c in ((FZ_F, PARAMS.cf), (FZ_R, PARAMS.cr)))

    def slip(force, fz, c, hi):  # |alpha| of the Fiala force (bisection on the rising branch)
        lo = 0.0
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fiala_force(math.tan(mid), mu, fz, c) < force else (lo, mid)
        return 0.5 * (lo + hi)

    alpha_f = -slip(fyf, FZ_F, PARAMS.cf, alpha_sl_f)
    alpha_r = -slip(fyr, FZ_R, PARAMS.cr, alpha_sl_r)
    ay = (fyf + fyr) / PARAMS.mass
    r = ay / ux
    uy = ux * math.tan(alpha_r) + PARAMS.b * r
    delta = math.atan((uy + PARAMS.a * r) / ux) - alpha_f
    return ux, uy, r, 0.0, ay, delta


def _run(estimator, measurement, n, noise=None, seed=0):
    rng = np.random.default_rng(seed)
    cfg = estimator.config
    std = np.array([cfg.noise_ux, cfg.noise_uy, cfg.noise_r, cfg.noise_ax, cfg.noise_ay, cfg.noise_delta])
    out = []
    for k in range(n):
        m = np.array(measurement) + (0 if noise is None else noise * std * rng.standard_normal(6))
        out.append(estimator.update(k * PERIOD, *m))
    return out


def test_estimator_finds_ice_in_a_steady_turn_near_its_limit():
    est = FrictionEstimator(EstimatorConfig(), PARAMS, nominal_mu=0.25, period=PERIOD)
    out = _run(est, _steady_turn(0.10, 0.8), 60, noise=1.0)
    first = next(k for k, e in enumerate(out) if e.detected)
    # Not before the filter's settling (3 time constants: 15 steps) and the rule's 5 steps; with
    # noise a step may fall short of 0.999 and restart the count (here: detected at step 20).
    assert 19 <= first < 30
    clean = _run(FrictionEstimator(EstimatorConfig(), PARAMS, nominal_mu=0.25, period=PERIOD),
                 _steady_turn(0.10, 0.8), 30)
    assert next(k for k, e in enumerate(clean) if e.detected) == 19
    assert all(e.p_low == 0.5 for e in clean[:15])  # the settling steps say nothing
    assert all(e.detected for e in out[first:])
    late = np.array([e.mu for e in out[30:]])
    assert np.mean(late) == pytest.approx(0.10, abs=0.015)
    assert all(e.p_low > 0.9 for e in out[30:]) and np.median([e.p_low for e in out[30:]]) > 0.99
    sigma = np.array([e.sigma for e in out[30:]])
    assert np.all((sigma > 0) & (sigma < 0.05))
    # The stated deviation is not overconfident: the estimates scatter by no more than it says.
    assert np.std(late) <= np.mean(sigma)


def test_estimator_clean_measurements_give_the_friction_exactly():
    for mu, share in ((0.10, 0.6), (0.25, 0.8), (0.9, 0.9)):
        est = FrictionEstimator(EstimatorConfig(), PARAMS, nominal_mu=0.25, period=PERIOD)
        out = _run(est, _steady_turn(mu, share), 5)
        assert out[-1].mu == pytest.approx(mu, rel=1e-6)


def test_estimator_does_not_take_snow_for_ice():
    """The centerline on snow (the front tire at 62 % of snow's limit): never detected."""
    for seed in range(3):
        est = FrictionEstimator(EstimatorConfig(), PARAMS, nominal_mu=0.25, period=PERIOD)
        out = _run(est, _steady_turn(0.25, 0.62), 500, noise=1.0, seed=seed)
        assert not any(e.detected for e in out)
        assert np.median([e.p_low for e in out]) < 0.01


def test_estimator_says_nothing_on_a_straight():
    est = FrictionEstimator(EstimatorConfig(), PARAMS, nominal_mu=0.25, period=PERIOD)
    out = _run(est, (5.0, 0.0, 0.0, 0.0, 0.0, 0.0), 500, noise=1.0)
    assert not any(e.detected for e in out)
    assert np.mean([e.p_low for e in out]) == pytest.approx(0.5, abs=0.1)


def test_detection_lapses_after_the_hold_time_without_evidence():
    cfg = EstimatorConfig(hold_s=0.5)
    est = FrictionEstimator(cfg, PARAMS, nominal_mu=0.25, period=PERIOD)
    on_ice = _run(est, _steady_turn(0.10, 0.8), 30)
    assert on_ice[-1].detected
    straight = [est.update(0.6 + k * PERIOD, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0) for k in range(60)]
    lapsed = next(k for k, e in enumerate(straight) if not e.detected)
    # The filter carries the turn's evidence a few steps into the straight: the hold counts from
    # the last step that said "low".
    last_low = max(k for k, e in enumerate(straight) if e.p_low > cfg.p_detect)
    assert 0 < last_low < lapsed
    assert (lapsed - last_low) * PERIOD == pytest.approx(0.5, abs=PERIOD + 1e-9)
    assert all(e.detected for e in straight[:lapsed]) and not any(e.detected for e in straight[lapsed:])


def test_detection_is_withdrawn_when_the_tires_prove_more_friction():
    est = FrictionEstimator(EstimatorConfig(hold_s=100.0), PARAMS, nominal_mu=0.25, period=PERIOD)
    assert _run(est, _steady_turn(0.10, 0.8), 30)[-1].detected
    snow = [est.update(1.0 + k * PERIOD, *_steady_turn(0.25, 0.8)) for k in range(30)]
    assert not snow[-1].detected


# ============================================================================ configuration
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"noise_uy": -0.1}, r"noise_uy must be >= 0"),
        ({"low_fraction": 1.0}, r"low_fraction must be in \(0, 1\)"),
        ({"p_detect": 0.5}, r"p_detect must be in \(0.5, 1\)"),
        ({"n_detect": 0}, r"n_detect must be"),
        ({"hold_s": 0.0}, r"hold_s must be > 0"),
        ({"seed": -1}, r"seed must be"),
    ],
)
def test_estimator_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EstimatorConfig(**kwargs)


def test_scenario_file_takes_the_estimator_table():
    text = builtin_path("ice_unknown").read_text() + "\n[controller.estimator]\nnoise_uy = 0.02\nn_detect = 4\n"
    sc = loads(text)
    assert sc.controller.friction_estimation is True
    assert sc.controller.estimator == EstimatorConfig(noise_uy=0.02, n_detect=4)
    assert loads(dumps(sc)) == sc
    with pytest.raises(ScenarioError, match=r"controller\.estimator\.p_detect"):
        loads(builtin_path("ice_unknown").read_text() + "\n[controller.estimator]\np_detect = 2.0\n")
    with pytest.raises(ScenarioError, match=r"controller\.estimator\.noise_yaw: unknown key"):
        loads(builtin_path("ice_unknown").read_text() + "\n[controller.estimator]\nnoise_yaw = 0.1\n")


def test_scenarios_show_prints_ice_unknown(capsys):
    assert main(["scenarios", "show", "ice_unknown"]) == 0
    text = capsys.readouterr().out
    assert "friction_estimation = true" in text and 's_start = 56.0' in text
    assert loads(text) == load("ice_unknown")


# ============================================================================ closed loops
def _without_patch(sc):
    return replace(sc, road=replace(sc.road, surface=replace(sc.road.surface, patches=())))


@pytest.mark.slow
def test_ice_unknown_detected_within_half_a_second_and_cmpc_stays_on_the_road(tmp_path):
    """Measured (AMD EPYC, one core, about 50 s): detection 0.14 s after the front axle reaches
    the ice, no false alarm; CMPC with estimation completes 0.09 m past the edge (inside the 0.3 m
    bound of `cmpc reproduce`), CMPC without it 0.00 m: after the patch, leaving the ice with the
    yaw rate of the ice line, it weaves on the exit straight (RMS e 1.21 m against 0.93 m)."""
    sc = load("ice_unknown")
    r = simulate(sc, "cmpc")
    m = r.metrics
    assert m["completed"] and m["false_alarms"] == 0
    assert m["detection_delay_s"] is not None and 0.0 <= m["detection_delay_s"] <= 0.5
    assert m["max_edge_excess_m"] <= 0.3
    # On the ice the nominal modelled the estimate, and went back to snow after the patch.
    s_ctrl = np.interp(r.t_ctrl, r.t, r.state[:, 0])
    on_ice = (s_ctrl > 60.0) & (s_ctrl < 74.0)
    assert np.all(r.low_mu_detected[on_ice])
    assert np.all(np.abs(r.nominal_mu_used[on_ice] - 0.10) < 0.03)
    assert np.all(r.nominal_mu_used[s_ctrl > 90.0] == 0.25)
    without = simulate(replace(sc, controller=replace(sc.controller, friction_estimation=False)), "cmpc")
    assert without.metrics["completed"] and without.metrics["max_edge_excess_m"] <= 0.3
    assert "detection_delay_s" not in without.metrics
    # The time series carries the estimate.
    write_timeseries_csv(tmp_path / "ts.csv", r)
    header = (tmp_path / "ts.csv").read_text().splitlines()[0].split(",")
    assert header[-5:] == ["mu_estimate", "mu_sigma", "low_mu_probability", "low_mu_detected", "nominal_mu_used"]


@pytest.mark.slow
def test_no_false_alarm_without_the_patch():
    """The same road on snow everywhere, default noise: no detection, and the run is the snow
    turn's bit for bit (the estimator only reads)."""
    sc = _without_patch(load("ice_unknown"))
    r = simulate(sc, "cmpc")
    assert r.metrics["false_alarms"] == 0 and r.metrics["detection_delay_s"] is None
    assert not np.any(r.low_mu_detected)
    ref = simulate(load("snow_turn"), "cmpc")
    np.testing.assert_array_equal(r.delta_cmd, ref.delta_cmd)


@pytest.mark.slow
def test_dmpc_with_estimation_adapts_too_late():
    """DMPC detects the ice as fast but, unprepared, leaves the road (measured: 3.86 m)."""
    r = simulate(load("ice_unknown"), "dmpc")
    assert r.metrics["detection_delay_s"] is not None and r.metrics["detection_delay_s"] <= 0.5
    assert r.metrics["max_edge_excess_m"] > 1.0
