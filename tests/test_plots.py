"""Tests of cmpc.report.figures and cmpc.report.html on a tiny closed loop (short horizon, 3 s)."""

import base64
import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest
from matplotlib.figure import Figure

from cmpc.report import figures as plots
from cmpc.config.controller import Horizon
from cmpc.report.html import write_report
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate
from cmpc.physics.vehicle import VehicleParams

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def scenario():
    """The iced reference turn, cut to 3 s with a 13-stage horizon so that a run is cheap."""
    sc = reference_turn(ice=True)
    return replace(
        sc,
        sim=replace(sc.sim, t_max=3.0, plan_every=5),
        controller=replace(sc.controller, horizon=Horizon.two_rate(n_short=3, n_long=10)),
    )


@pytest.fixture(scope="module")
def runs(scenario):
    return {kind: simulate(scenario, kind) for kind in ("dmpc", "cmpc")}


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data.startswith(PNG_SIGNATURE)


def _n_lines_of_color(ax, color) -> int:
    return sum(1 for ln in ax.get_lines() if ln.get_color() == color)


def _check_saved(fig, tmp_path, name):
    out = tmp_path / f"{name}.png"
    assert plots.save(fig, out) == str(out)
    assert _is_png(out)


def test_fiala_figure(tmp_path):
    fig = plots.fiala_figure()
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 1
    ax = fig.axes[0]
    assert ax.get_xlim() == (0.0, 15.0)
    # three surfaces + the linear reference, each drawn as a curve of the 601-point grid
    curves = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 100]
    assert len(curves) == 4
    _check_saved(fig, tmp_path, "fiala")


def test_fiala_figure_peak_matches_saturation():
    p = VehicleParams()
    fig = plots.fiala_figure(p, mus=(0.25,), labels=("snow",))
    ax = fig.axes[0]
    markers = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and len(ln.get_xdata()) == 1]
    assert len(markers) == 1
    fzf = p.mass * 9.81 * p.b / p.wheelbase
    assert math.isclose(float(markers[0].get_xdata()[0]), math.degrees(math.atan(3 * 0.25 * fzf / p.cf)), rel_tol=1e-9)
    assert math.isclose(float(markers[0].get_ydata()[0]), 0.25 * fzf / 1e3, rel_tol=1e-9)


def test_fiala_figure_rejects_mismatched_labels():
    with pytest.raises(ValueError, match="one label per mu"):
        plots.fiala_figure(mus=(0.9, 0.25), labels=("asphalt",))


def test_road_figure(runs, scenario, tmp_path):
    fig = plots.road_figure([runs["dmpc"], runs["cmpc"]], scenario, titles=("DMPC", "CMPC"))
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 2
    assert [ax.get_title() for ax in fig.axes] == ["DMPC", "CMPC"]
    for ax in fig.axes:
        assert ax.get_aspect() == 1.0
        assert ax.get_xlabel() == "x [m]"
    # the ice patch is drawn in both panels
    assert all(len(ax.patches) >= 1 for ax in fig.axes)
    # CMPC's panel has the red contingency horizons, DMPC's none
    red = plots.contingency_colors(1)[0]
    assert _n_lines_of_color(fig.axes[0], red) == 0
    assert _n_lines_of_color(fig.axes[1], red) > 0
    _check_saved(fig, tmp_path, "road")


def test_road_figure_horizons_start_at_the_car(runs, scenario):
    r = runs["cmpc"]
    snap = r.plans[2]
    fig = plots.road_figure([r], scenario, snapshot_times=[snap.t])
    ax = fig.axes[0]
    x_car, y_car = scenario.road.path.to_global(
        np.interp(snap.t, r.t, r.state[:, 0]), np.interp(snap.t, r.t, r.state[:, 1])
    )
    n_nodes = snap.plans[0].s.size
    horizons = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-" and len(ln.get_xdata()) == n_nodes]
    assert len(horizons) == len(snap.plans) == 2
    for ln in horizons:
        assert math.isclose(ln.get_xdata()[0], float(x_car), abs_tol=1e-6)
        assert math.isclose(ln.get_ydata()[0], float(y_car), abs_tol=1e-6)


def test_road_figure_needs_scenario(runs):
    with pytest.raises(ValueError, match="SimResult"):
        plots.road_figure(runs["dmpc"], None)


def test_phase_figure(runs, scenario, tmp_path):
    fig = plots.phase_figure(runs["cmpc"], scenario)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 1
    _check_saved(fig, tmp_path, "phase")
    fig = plots.phase_figure(runs["dmpc"], scenario, snapshot_time=1.0)
    assert len(fig.axes) == 1


def test_stability_envelope_corners():
    p = VehicleParams()
    env = plots.stability_envelope(0.25, 5.0, p)
    assert env.shape == (5, 2)
    assert np.array_equal(env[0], env[-1])
    r_max = 0.25 * 9.81 / 5.0
    fzr = p.mass * 9.81 * p.a / p.wheelbase
    a_peak = math.atan(3 * 0.25 * fzr / p.cr)
    assert np.allclose(np.abs(env[:, 1]), r_max)
    # every corner lies on |beta - b r / ux| = alpha_r_peak
    assert np.allclose(np.abs(env[:, 0] - p.b * env[:, 1] / 5.0), a_peak)
    with pytest.raises(ValueError, match="ux > 0"):
        plots.stability_envelope(0.25, 0.0, p)


def test_timeseries_figure(runs, scenario, tmp_path):
    fig = plots.timeseries_figure([runs["dmpc"], runs["cmpc"]], ["dmpc", "cmpc"], scenario)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 4
    _check_saved(fig, tmp_path, "timeseries")
    fig = plots.timeseries_figure([runs["dmpc"]], x_axis="t")
    assert len(fig.axes) == 4
    with pytest.raises(ValueError, match="x_axis"):
        plots.timeseries_figure([runs["dmpc"]], x_axis="time")
    with pytest.raises(ValueError, match="one label per result"):
        plots.timeseries_figure([runs["dmpc"], runs["cmpc"]], ["only one"])


def test_solve_time_figure(runs, tmp_path):
    fig = plots.solve_time_figure([runs["dmpc"], runs["cmpc"]], ["dmpc", "cmpc"])
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 2
    _check_saved(fig, tmp_path, "solve_times")


def test_save_rejects_other_formats(tmp_path):
    with pytest.raises(ValueError, match="PNG"):
        plots.save(plots.fiala_figure(), tmp_path / "fiala.svg")


def test_plots_leave_matplotlib_state_alone():
    import matplotlib

    backend = matplotlib.get_backend()
    before = dict(matplotlib.rcParams)
    plots.fiala_figure()
    assert matplotlib.get_backend() == backend
    assert dict(matplotlib.rcParams) == before


def _metrics(runs, scenario):
    return {"runs": {f"{scenario.name}/{k}": r.metrics for k, r in runs.items()}}


def test_write_report(runs, scenario, tmp_path):
    names = {"fiala": plots.fiala_figure(), "ice": plots.road_figure(list(runs.values()), scenario),
             "solve_times": plots.solve_time_figure(list(runs.values()))}
    figures = {}
    for name, fig in names.items():
        plots.save(fig, tmp_path / f"{name}.png")
        figures[name] = f"{name}.png"
    metrics = _metrics(runs, scenario)
    json.dumps(metrics)  # the metrics.json shape
    checks = [
        {"name": "ice/cmpc stays on the road", "passed": True, "detail": "0.00 m < 0.3 m"},
        {"name": "a <script> & \"quote\"", "passed": False, "detail": "e < 0"},
    ]
    path = write_report(tmp_path, metrics, figures, "cmpc <test> report",
                        notes=["short run: 3 s & 13 stages"], extra={"checks": checks})
    assert path == tmp_path / "report.html"
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    for run in metrics["runs"]:
        assert f'<td class="name">{run}</td>' in text
    # each run once in the metrics table and once in the speed-and-road-users one; no comparison of
    # steering-only runs without road users
    assert text.count("<tr><td class=\"name\">ice_turn/") == 4
    assert text.count('<table class="metrics">') == 1 and text.count('<table class="longitudinal">') == 1
    assert '<table class="comparison">' not in text
    # one embedded PNG per figure, no external references
    uris = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(uris) == len(figures)
    assert all(base64.b64decode(u).startswith(PNG_SIGNATURE) for u in uris)
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "<script" not in text
    # everything escaped
    assert "cmpc &lt;test&gt; report" in text
    assert "a &lt;script&gt; &amp; &quot;quote&quot;" in text
    assert "3 s &amp; 13 stages" in text
    assert "1 of 2 checks passed" in text
    assert "FAIL" in text


def test_write_report_takes_file_to_caption(runs, scenario, tmp_path):
    plots.save(plots.fiala_figure(), tmp_path / "fiala.png")
    path = write_report(tmp_path, _metrics(runs, scenario), {"fiala.png": "Tire curves <Fig. 4>"}, "t")
    text = path.read_text(encoding="utf-8")
    assert text.count("data:image/png;base64,") == 1
    assert "<figcaption>Tire curves &lt;Fig. 4&gt;</figcaption>" in text


def test_write_report_rejects_bad_input(runs, scenario, tmp_path):
    metrics = _metrics(runs, scenario)
    with pytest.raises(ValueError, match="not found"):
        write_report(tmp_path, metrics, {"ice": "missing.png"}, "t")
    (tmp_path / "fake.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="not a PNG"):
        write_report(tmp_path, metrics, {"ice": "fake.png"}, "t")
    with pytest.raises(ValueError, match="unknown extra key"):
        write_report(tmp_path, metrics, {}, "t", extra={"chekcs": []})
    with pytest.raises(ValueError, match="'runs'"):
        write_report(tmp_path, {"snow_turn/dmpc": {}}, {}, "t")
