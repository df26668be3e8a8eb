"""The command line as a user meets it: help, exit codes, one-line errors, outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cmpc.cli import main

TINY = """
name = "tiny_turn"
[road]
segments = [{straight = 8.0}, {arc_radius = 16.5, angle_deg = 20.0}]
left_edge = 3.0
right_edge = -3.0
[surface]
mu = 0.25
[[surface.patches]]
mu = 0.10
s_start = 6.0
s_end = 12.0
[speed]
ux = 5.0
[controller]
nominal_mu = 0.25
contingency_mu = [0.10]
[controller.horizon]
n_short = 10
n_long = 10
[simulation]
t_max = 1.0
"""


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cmpc.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_help_lists_every_command():
    out = run_cli("--help")
    assert out.returncode == 0
    for cmd in ("reproduce", "run", "scenarios", "bench"):
        assert cmd in out.stdout


@pytest.mark.parametrize("cmd", ["reproduce", "run", "scenarios", "bench"])
def test_subcommand_help(cmd):
    out = run_cli(cmd, "--help")
    assert out.returncode == 0
    assert "usage:" in out.stdout


def test_scenarios_lists_builtins(capsys):
    assert main(["scenarios"]) == 0
    text = capsys.readouterr().out
    assert "snow_turn" in text and "ice_turn" in text
    assert "ice_patch_speed" in text  # the shipped example sweeps


def test_builtin_sweep_by_name_dry_run(tmp_path):
    assert main(["sweep", "ice_patch_speed", "--dry-run", "--out", str(tmp_path / "s")]) == 0


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["run", "no_such_scenario", "--out", "x"], "no_such_scenario"),
        (["run", "ice_turn", "--controller", "lqr", "--out", "x"], "invalid choice"),
        (["reproduce"], "--out"),
        (["frobnicate"], "invalid choice"),
        (["reproduce", "--out", "x", "--jobs", "0"], "--jobs"),
    ],
)
def test_bad_input_exits_2_with_one_line(argv, fragment, tmp_path):
    out = run_cli(*argv)
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, out.stderr
    assert fragment in lines[0]
    assert "Traceback" not in out.stderr


def test_bad_scenario_file_names_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("mu = 0.25\n[[surface", "mu = -0.3\n[[surface"))
    out = run_cli("run", str(bad), "--out", str(tmp_path / "o"))
    assert out.returncode == 2
    assert "bad.toml" in out.stderr and "surface.mu" in out.stderr
    assert not (tmp_path / "o").exists()


def test_run_writes_results_and_refuses_to_overwrite(tmp_path):
    scen = tmp_path / "tiny.toml"
    scen.write_text(TINY)
    out_dir = tmp_path / "out"
    assert main(["run", str(scen), "--controller", "cmpc", "--out", str(out_dir)]) == 0
    metrics = json.loads((out_dir / "metrics.json").read_text())
    run = metrics["runs"]["tiny_turn/cmpc"]
    for key in ("completed", "max_edge_excess_m", "max_abs_e_m", "rms_e_m", "min_e_m",
                "max_abs_beta_rad", "max_abs_r_radps", "solver_failures", "steps"):
        assert key in run
    for key in ("solve_ms", "step_ms"):
        assert set(run[key]) >= {"mean", "p50", "p95", "max"}
    assert run["steps"] == 50
    assert (out_dir / "timeseries.csv").read_text().startswith("t,s,e,dpsi")
    html = (out_dir / "report.html").read_text()
    assert "data:image/png;base64," in html and "http://" not in html
    before = (out_dir / "metrics.json").read_bytes()
    # A second run into the same folder is refused (exit 2) and leaves the results untouched.
    assert main(["run", str(scen), "--out", str(out_dir)]) == 2
    assert (out_dir / "metrics.json").read_bytes() == before
    assert main(["run", str(scen), "--out", str(out_dir), "--force", "--no-figures"]) == 0
    assert not (out_dir / "report.html").exists()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_outputs_that_cannot_be_written_are_refused_before_the_run(tmp_path, monkeypatch, capsys):
    scen = tmp_path / "tiny.toml"
    scen.write_text(TINY)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    cases = [
        (["run", str(scen), "--out", str(tmp_path / "afile" / "sub")], "is a file: cannot make"),
        (["run", str(scen), "--out", ".", "--force"], "is the current folder or holds it"),
        (["run", str(scen), "--out", "..", "--force"], "is the current folder or holds it"),
        (["run", str(scen), "--out", str(tmp_path / "o"), "--commonroad-solution", str(tmp_path / "adir"),
          "--force"], "--commonroad-solution " + str(tmp_path / "adir") + " is a folder; name a file"),
        (["bench", "--quick", "--out", str(tmp_path / "adir"), "--force"], "is a folder; name a file"),
    ]
    monkeypatch.chdir(tmp_path / "adir")
    for argv, match in cases:
        assert main(argv) == 2, argv
        assert match in capsys.readouterr().err, argv
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile", "tiny.toml"]  # nothing written
    assert list((tmp_path / "adir").iterdir()) == []


def test_cmpc_on_a_scenario_without_contingency_is_bad_input(tmp_path):
    scen = tmp_path / "nocont.toml"
    scen.write_text(TINY.replace("contingency_mu = [0.10]", "contingency_mu = []"))
    assert main(["run", str(scen), "--controller", "cmpc", "--out", str(tmp_path / "o")]) == 2
    assert main(["run", str(scen), "--controller", "dmpc", "--out", str(tmp_path / "o"), "--no-figures"]) == 0


def test_bench_quick_writes_the_spec_json(tmp_path):
    path = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--out", str(path)]) == 0
    rep = json.loads(path.read_text())
    for key in ("cpu", "python", "solver", "runs", "ratio_cmpc_dmpc_step_p50", "baselines",
                "speedup_vs_cvxpy_cmpc_p50", "scaling"):
        assert key in rep
    for kind in ("dmpc", "cmpc"):
        r = rep["runs"][kind]
        for k in ("solve_ms", "step_ms", "iterations"):
            assert set(r[k]) == {"mean", "p50", "p95", "max"}
            assert r[k]["p50"] > 0
        assert r["steps"] > 0
        assert rep["baselines"]["cvxpy_clarabel"][kind]["step_ms"]["p50"] > 0
    # the ratio against the CMPC loops that bracket CVXPY's replay, and the host's drift over it
    br = rep["baselines"]["cvxpy_clarabel"]["bracket"]
    assert br["cmpc_step_p50_before"] > 0 and br["cmpc_step_p50_after"] > 0
    base = rep["baselines"]["cvxpy_clarabel"]["cmpc"]["step_ms"]["p50"]
    mean = 0.5 * (br["cmpc_step_p50_before"] + br["cmpc_step_p50_after"])
    assert rep["speedup_vs_cvxpy_cmpc_p50_bracketed"] == pytest.approx(base / mean)
    assert rep["cmpc_step_p50_drift_over_baseline"] == pytest.approx(br["cmpc_step_p50_after"] / br["cmpc_step_p50_before"])
    # and in one closed loop, CVXPY solving each recorded step's QP right after it
    it = rep["baselines"]["cvxpy_clarabel"]["interleaved"]
    assert it["steps"] >= 2 and it["cvxpy_solve_ms"]["p50"] > 0
    assert it["cvxpy_step_ms"]["p50"] > it["cvxpy_solve_ms"]["p50"]  # plus our model time
    assert rep["speedup_vs_cvxpy_cmpc_p50_interleaved"] == pytest.approx(
        it["cvxpy_step_ms"]["p50"] / it["cmpc_step_ms"]["p50"])
    assert set(rep["scaling"]) == {"horizon", "contingencies"}
    assert all(v > 0 for v in rep["scaling"]["horizon"].values())
    # The closed loop's wall time and the plant's step, C beside numpy (or why not).
    loop = rep["closed_loop"]["cmpc"]
    assert loop["simulated_s"] > 0 and loop["wall_s"] > 0 and 0 < loop["controller_share"] < 1
    from cmpc.sim import plant_kernel

    if plant_kernel.available():
        assert loop["plant"] == "C"
        assert rep["plant"]["c_step_us"]["p50"] > 0 and rep["plant"]["numpy_step_us"]["p50"] > 0
        assert rep["plant"]["steps"] > 0
    else:
        assert "not built" in rep["plant"]["skipped"]
    # The default backend, and PIQP beside it in the same process.
    from cmpc.solvers import DEFAULT_BACKEND

    assert rep["solver"].startswith(DEFAULT_BACKEND)
    if DEFAULT_BACKEND != "piqp":
        alt = rep["alternatives"]["piqp"]
        assert alt["cmpc"]["step_ms"]["p50"] > 0 and alt["speedup_cmpc_step_p50"] > 0
    assert main(["bench", "--quick", "--out", str(path)]) == 2  # exists, no --force
    assert main(["bench", "--quick", "--out", str(path), "--force", "--backend", "nope"]) == 2


def test_public_python_names_of_the_contract():
    """SPEC §7: cmpc.simulate and cmpc.scenarios.load, cmpc.physics.tire.fiala, cmpc.physics.vehicle names."""
    import cmpc
    import cmpc.scenarios
    from cmpc.sim.loop import simulate
    from cmpc.physics.tire import fiala  # noqa: F401
    from cmpc.physics.vehicle import VehicleParams, derivatives  # noqa: F401

    assert cmpc.simulate is simulate
    assert callable(cmpc.scenarios.load)
    with pytest.raises(AttributeError):
        cmpc.no_such_name  # noqa: B018


def test_peers_without_the_extra_name_it(tmp_path):
    """Without casadi, ``--peers`` stops before measuring anything with a message naming the extra."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['casadi'] = None; sys.modules['do_mpc'] = None\n"
        "from cmpc.cli import main\n"
        f"sys.exit(main(['bench', '--quick', '--peers', '--out', {str(tmp_path / 'b.json')!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "extra 'peers'" in proc.stderr and "pip install 'cmpc[peers]'" in proc.stderr
    assert "bench:" not in proc.stderr  # no measurement started
    assert not (tmp_path / "b.json").exists()
