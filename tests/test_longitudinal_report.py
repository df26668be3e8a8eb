"""Figures, report tables and the CMPC-DMPC comparison of runs with speed, braking and road users
(cmpc.report.longitudinal, cmpc.report.comparison, cmpc.report.html) on synthetic runs
(tests/longitudinal_runs.py) and on a steering-only run."""

import re

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.config.longitudinal import LeadBraking, PopOut
from cmpc.report import longitudinal as lon
from cmpc.report.canvas import CLOSED_LOOP, NOMINAL, save
from cmpc.report.comparison import comparison_markdown, comparison_rows
from cmpc.report.html import write_report
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.metrics import compute_metrics
from cmpc.sim.result import SimResult
from cmpc.solvers import SolveStatus

from longitudinal_runs import DT, straight_scenario, synthetic_run

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def crossing():
    """A pedestrian crosses at s = 40 from t = 1 s; the car brakes from t = 1 s and stops short."""
    ped = Pedestrian(s=40.0, e_start=4.0, e_end=-4.0, t_cross=1.0)
    sc = straight_scenario(pedestrians=(ped,), pop_out=PopOut(39.0, 41.0, -3.0, 3.0, t_active=0.5))
    r = synthetic_run(sc, t_end=8.0, t_brake=1.0, decel=5.0)
    r.metrics = compute_metrics(r, sc)
    return r, sc


@pytest.fixture(scope="module")
def following():
    sc = straight_scenario(lead=LeadVehicle(gap0=5.0, ux0=10.0, t_brake=1.0, decel=6.0),
                           lead_brakes=LeadBraking(8.0, 2.0))
    r = synthetic_run(sc, t_end=5.0, t_brake=1.5, decel=8.0)
    r.metrics = compute_metrics(r, sc)
    return r, sc


@pytest.fixture(scope="module")
def steering_only():
    """A result as the steering-only loop leaves it: 2 s on the snow turn's approach at 5 m/s,
    no force, accelerations, road users, or plans with a speed."""
    sc = reference_turn(ice=False)
    t = DT * np.arange(1001)
    n = t.size
    state = np.column_stack([5.0 * t, 0.1 * np.sin(t), np.zeros(n), np.full(n, 5.0), np.zeros(n), np.zeros(n)])
    r = SimResult(scenario="snow_turn", controller="dmpc", t=t, state=state, delta=np.zeros(n),
                  mu_front=np.full(n, 0.25), mu_rear=np.full(n, 0.25), t_ctrl=t[:-1:10], delta_cmd=np.zeros(100),
                  status=[SolveStatus.SOLVED] * 100, solve_ms=np.ones(100), step_ms=np.ones(100),
                  iterations=np.ones(100), fallback=np.zeros(100, dtype=bool), slack_stab_max=np.zeros(100),
                  slack_env_max=np.zeros(100))
    r.metrics = compute_metrics(r, sc)
    return r, sc


def _lines(ax, color):
    return [ln for ln in ax.get_lines() if ln.get_color() == color]


def test_which_runs_have_longitudinal_data(crossing, following, steering_only):
    assert lon.has_longitudinal_data(crossing[0]) and lon.has_longitudinal_data(following[0])
    assert not lon.has_longitudinal_data(steering_only[0])


def test_the_snapshots_drawn_include_the_last_one_before_each_event(crossing, following):
    r, sc = crossing
    times = [s.t for s in lon.pick_event_snapshots(r, sc, 4)]
    assert times == sorted(times) and len(times) <= lon.MAX_SNAPSHOTS
    assert 0.4 in [round(t, 6) for t in times]  # the pop-out region becomes active at 0.5 s
    assert 1.0 in [round(t, 6) for t in times]  # the pedestrian starts crossing at 1 s
    # ... and is on the road from 1 + (4 - 3.3) / 1.5 = 1.467 s: the next snapshot is at 1.6 s
    assert 1.6 in [round(t, 6) for t in times]
    assert 1.0 in [round(s.t, 6) for s in lon.pick_event_snapshots(*following, 0)]  # the lead brakes at 1 s
    with pytest.raises(ValueError, match="n must be an integer >= 0"):
        lon.pick_event_snapshots(r, sc, -1)


def test_speed_force_figure(crossing, tmp_path):
    r, sc = crossing
    fig = lon.speed_force_figure(r, sc)
    assert isinstance(fig, Figure)
    ax_v, ax_f = fig.axes
    (loop,) = _lines(ax_v, CLOSED_LOOP)
    np.testing.assert_array_equal(loop.get_ydata(), r.state[:, 3])
    n = len(lon.pick_event_snapshots(r, sc, 4))
    assert len(_lines(ax_v, NOMINAL)) == n and len(_lines(ax_f, NOMINAL)) == n  # one nominal plan each
    # the applied force is drawn in kN and reaches the braking force m * 5 m/s^2
    (applied,) = _lines(ax_f, CLOSED_LOOP)
    assert np.min(applied.get_ydata()) == pytest.approx(-sc.vehicle.mass * 5.0 / 1e3)
    out = save(fig, tmp_path / "speed.png")
    assert open(out, "rb").read(8) == PNG_SIGNATURE
    fig = lon.speed_force_figure(r, sc, snapshot_times=[3.0])
    assert len(_lines(fig.axes[0], NOMINAL)) == 1


def test_friction_use_figure_marks_the_metric(crossing, steering_only):
    for r, sc in (crossing, steering_only):
        fig = lon.friction_use_figure(r, sc)
        texts = [t.get_text() for t in fig.axes[1].texts]
        assert any(f"peak {r.metrics['max_friction_use']:.2f}" in t for t in texts), texts
    assert "(accelerations logged)" in lon.friction_use_figure(*crossing).get_suptitle()
    assert "(accelerations from the state)" in lon.friction_use_figure(*steering_only).get_suptitle()


def test_st_figure_draws_the_road_users_and_the_plans(crossing, following):
    r, sc = crossing
    fig = lon.st_figure(r, sc)
    ax = fig.axes[0]
    hatched = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_hatch()]
    assert len(hatched) == 1  # the pop-out region, from its t_active on
    assert hatched[0].get_xy() == (0.5, 39.0) and hatched[0].get_height() == pytest.approx(2.0)
    # the body band and the pedestrian beside and on the road
    assert len(ax.collections) == 3
    lo, hi = ax.get_ylim()
    assert lo < -1.44 and hi > 41.0
    n = len(lon.pick_event_snapshots(r, sc, 4))
    assert len(_lines(ax, NOMINAL)) == n
    # the nominal plan starts at the front bumper
    first = _lines(ax, NOMINAL)[0]
    assert first.get_ydata()[0] == pytest.approx(r.state[0, 0] + 1.19 + 0.9)
    r2, sc2 = following
    ax2 = lon.st_figure(r2, sc2).axes[0]
    n2 = len(lon.pick_event_snapshots(r2, sc2, 4))
    assert len([ln for ln in ax2.get_lines() if ln.get_linestyle() == ":"]) == n2  # lead braking now, per plan


def test_the_figures_render_without_longitudinal_data(steering_only, tmp_path):
    r, sc = steering_only
    for make in (lon.speed_force_figure, lon.friction_use_figure, lon.st_figure):
        out = save(make(r, sc), tmp_path / f"{make.__name__}.png")
        assert open(out, "rb").read(8) == PNG_SIGNATURE
    texts = [t.get_text() for t in lon.speed_force_figure(r, sc).axes[1].texts]
    assert "no longitudinal force logged (steering-only run)" in texts
    assert lon.write_figures(tmp_path / "none", r, sc, "run") == {}
    assert not (tmp_path / "none").exists()


def test_write_figures(crossing, tmp_path):
    r, sc = crossing
    written = lon.write_figures(tmp_path, r, sc, "run")
    assert list(written) == ["run_speed_force.png", "run_friction.png", "run_st.png"]
    for name, caption in written.items():
        assert (tmp_path / name).read_bytes().startswith(PNG_SIGNATURE)
        assert caption.startswith("straight/cmpc: ")
    with pytest.raises(ValueError, match="non-empty file-name prefix"):
        lon.write_figures(tmp_path, r, sc, "")
    with pytest.raises(ValueError, match="takes one SimResult"):
        lon.st_figure([r], sc)


def _stays_pair():
    """pedestrian_stays-type runs: nobody crosses; DMPC keeps 10 m/s, CMPC slows to 7 m/s at 2 m/s^2
    from t = 2 s. CMPC: 20 m, 12.75 m in 1.5 s, then 67.25 m at 7 m/s: 13.107 s against 10 s."""
    sc = straight_scenario(pedestrians=(Pedestrian(s=40.0, e_start=4.0, e_end=-4.0),),
                           pop_out=PopOut(39.0, 41.0, -3.0, 3.0), name="pedestrian_stays")
    d = synthetic_run(sc, t_end=10.2, controller="dmpc", plans=False)
    c = synthetic_run(sc, t_end=13.2, t_brake=2.0, decel=2.0, v_end=7.0, plans=False)
    return compute_metrics(d, sc), compute_metrics(c, sc)


def test_comparison_of_cmpc_and_dmpc():
    d, c = _stays_pair()
    runs = {"snow_turn/dmpc": {"travel_time_s": 25.0}, "snow_turn/cmpc": {"travel_time_s": 25.1},
            "pedestrian_stays/dmpc": d, "pedestrian_stays/cmpc": c, "lonely/cmpc": c}
    (row,) = comparison_rows(runs)  # the steering-only pair and the unpaired run are left out
    assert row["scenario"] == "pedestrian_stays"
    assert row["travel_time_dmpc_s"] == pytest.approx(10.0)
    assert row["travel_time_diff_s"] == pytest.approx(2.0 + 1.5 + 67.25 / 7.0 - 10.0)
    assert row["max_decel_dmpc_mps2"] == 0.0 and row["max_decel_cmpc_mps2"] == pytest.approx(2.0)
    assert row["collided_dmpc"] is False and row["collided_cmpc"] is False
    md = comparison_markdown([row])
    assert md.splitlines()[2] == "| pedestrian_stays | 10.00 | 13.11 | 3.11 | 0.00 | 2.00 | no | no |"
    assert comparison_markdown([]) == ""
    # a pair of which one did not reach the end has no difference
    (row,) = comparison_rows({"x/dmpc": {**d, "travel_time_s": None}, "x/cmpc": c})
    assert row["travel_time_diff_s"] is None
    with pytest.raises(ValueError, match="must be a mapping of metrics"):
        comparison_rows({"x/dmpc": 3})


def test_report_shows_the_longitudinal_metrics_and_the_comparison(crossing, tmp_path):
    d, c = _stays_pair()
    r, sc = crossing
    figures = lon.write_figures(tmp_path, r, sc, "run")
    metrics = {"runs": {"pedestrian_stays/dmpc": d, "pedestrian_stays/cmpc": c, "straight/cmpc": r.metrics}}
    text = write_report(tmp_path, metrics, figures, "t").read_text(encoding="utf-8")
    assert text.count("data:image/png;base64,") == 3
    assert '<h2 id="run_speed_force">Speed and longitudinal force (run)</h2>' in text
    assert '<h2 id="run_st">Progress against time: the car, the road users and the plans (run)</h2>' in text
    table = re.search(r'<table class="longitudinal">.*?</table>', text, re.S).group(0)
    assert f"<td>{r.metrics['min_clearance_m']:.2f}</td>" in table  # 17.61
    assert table.count("<tr>") == 4
    comp = re.search(r'<table class="comparison">.*?</table>', text, re.S).group(0)
    assert '<td class="name">pedestrian_stays</td>' in comp and "<td>3.11</td>" in comp
    assert "straight" not in comp  # no DMPC run to compare with


def test_the_run_report_adds_the_figures_of_a_longitudinal_run(crossing, steering_only, tmp_path):
    """`cmpc run` and `cmpc reproduce` write their figures through _write_run_figures."""
    from cmpc.cli.common import _write_run_figures

    r, sc = crossing
    figs = _write_run_figures(tmp_path / "lon", [r], sc, "run")
    assert {"run_speed_force.png", "run_friction.png", "run_st.png"} <= set(figs)
    r0, sc0 = steering_only
    figs = _write_run_figures(tmp_path / "old", [r0], sc0, "run")
    assert not any(name.endswith(("_speed_force.png", "_friction.png", "_st.png")) for name in figs)
