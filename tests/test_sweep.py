"""Tests of cmpc.campaigns.sweep: the sweep file, its expansion, the executors, the output folder, resume.

Trials are cut short (a 13-stage horizon, 1-1.5 s of simulated time: well under a second of
work each) so that the process-pool, Dask and kill-and-resume tests stay fast.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

import cmpc
from cmpc import cli
from cmpc.campaigns import sweep
from cmpc.campaigns.sweep import trials as sweep_trials
from cmpc.scenarios import builtin_path, from_dict
from cmpc.campaigns.sweep import (
    TIMING_COLUMNS,
    Distribution,
    DistKind,
    SweepOutputError,
    SweepSpecError,
    expand,
    format_path,
    load_spec,
    loads_spec,
    parse_path,
    read_rows,
    run_sweep,
    run_trial,
    summarize,
    write_figures,
)

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SRC = Path(cmpc.__file__).resolve().parents[1]  # the folder that holds the cmpc package

SHORT = """
[set]
"controller.horizon.n_short" = 3
"controller.horizon.n_long" = 10
"simulation.t_max" = {t_max}
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def ice_doc() -> dict:
    return tomllib.loads(builtin_path("ice_turn").read_text(encoding="utf-8"))


# --------------------------------------------------------------------------------------------
# key paths


@pytest.mark.parametrize("text, parts", [
    ("speed.ux", ("speed", "ux")),
    ("surface.patches[0].s_start", ("surface", "patches", 0, "s_start")),
    ("road.segments[1].arc_radius", ("road", "segments", 1, "arc_radius")),
    ("a[2][3].b-c_d", ("a", 2, 3, "b-c_d")),
])
def test_key_paths_parse_and_format_back(text, parts):
    assert parse_path(text) == parts
    assert format_path(parts) == text


@pytest.mark.parametrize("text", ["", "speed..ux", ".ux", "speed.", "a[x]", "a[-1]", "a b", "[0]"])
def test_bad_key_paths_are_rejected(text):
    with pytest.raises(ValueError, match="not a key path"):
        parse_path(text)


# --------------------------------------------------------------------------------------------
# the sweep file: loud, one-line rejection


BAD_SPECS = [
    ("unknown-top-key", 'base = "ice_turn"\ncontollers = ["dmpc"]\n',
     r"s\.toml: contollers: unknown key; did you mean 'controllers'\?"),
    ("missing-base", 'controllers = ["dmpc"]\n', r"s\.toml: base: missing required key"),
    ("unknown-builtin", 'base = "ice_trun"\n',
     r"s\.toml: base: no built-in scenario or file 'ice_trun'; did you mean 'ice_turn'\?"),
    ("missing-base-file", 'base = "nothere.toml"\n', r"s\.toml: base: .*nothere\.toml: no such file"),
    ("base-not-a-string", "base = 3\n", r"s\.toml: base: must be a built-in scenario name, a path or a"),
    ("bad-inline-base", '[base]\nname = "x"\n', r"s\.toml: base: road: missing required table$"),
    ("bad-controller", 'base = "ice_turn"\ncontrollers = ["cmpcc"]\n',
     r"s\.toml: controllers\[0\]: must be one of dmpc, cmpc, got 'cmpcc'; did you mean 'cmpc'\?"),
    ("empty-controllers", 'base = "ice_turn"\ncontrollers = []\n', r"s\.toml: controllers: must be a non-empty"),
    ("twice-controller", 'base = "ice_turn"\ncontrollers = ["dmpc", "dmpc"]\n', r"controllers: lists a controller twice"),
    ("negative-seed", 'base = "ice_turn"\nseed = -1\n', r"s\.toml: seed: must be an integer >= 0, got -1"),
    ("bad-threshold", 'base = "ice_turn"\nsuccess_edge_excess_m = -0.1\n', r"success_edge_excess_m: must be a number >= 0"),
    ("grid-not-array", 'base = "ice_turn"\n[grid]\n"speed.ux" = 5.0\n',
     r's\.toml: grid\."speed\.ux": must be a non-empty array of values, got 5 \(float\)'),
    ("grid-empty", 'base = "ice_turn"\n[grid]\n"speed.ux" = []\n', r'grid\."speed\.ux": must be a non-empty array'),
    ("grid-bad-path", 'base = "ice_turn"\n[grid]\n"speed..ux" = [5.0]\n', r'grid\."speed\.\.ux": not a key path'),
    ("grid-index-out-of-range", 'base = "ice_turn"\n[grid]\n"surface.patches[3].mu" = [0.1]\n',
     r'grid\."surface\.patches\[3\]\.mu": surface\.patches has 1 entries in the base scenario, no \[3\]'),
    ("grid-through-a-number", 'base = "ice_turn"\n[grid]\n"speed.ux.x" = [1.0]\n',
     r'grid\."speed\.ux\.x": speed\.ux is not a table in the base scenario \(float\)'),
    ("grid-index-without-array", 'base = "snow_turn"\n[grid]\n"surface.patches[0].mu" = [0.1]\n',
     r'grid\."surface\.patches\[0\]\.mu": surface\.patches is not in the base scenario'),
    ("grid-unknown-scenario-key", 'base = "ice_turn"\n[grid]\n"speed.uxx" = [5.0]\n',
     r"s\.toml: point 0 \(speed\.uxx = 5\): speed\.uxx: unknown key; did you mean 'ux'\?"),
    ("grid-bad-value", 'base = "ice_turn"\n[grid]\n"speed.ux" = [5.0, -1.0]\n',
     r"s\.toml: point 1 \(speed\.ux = -1\): speed\.ux: must be > 0 \[m/s\], got -1\.0"),
    ("grid-wrong-type", 'base = "ice_turn"\n[grid]\n"controller.horizon.n_long" = [10.5]\n',
     r"point 0 \(controller\.horizon\.n_long = 10\.5\): controller\.horizon\.n_long: must be an integer"),
    ("grid-bad-combination", 'base = "ice_turn"\n[grid]\n"surface.patches[0].s_start" = [40.0, 80.0]\n',
     r"point 1 \(surface\.patches\[0\]\.s_start = 80\): surface\.patches\[0\]\.s_end: must be > s_start"),
    ("grid-reserved-name", 'base = "ice_turn"\n[grid]\ncontroller = [{nominal_mu = 0.25}]\n',
     r"grid\.controller: has the name of a result column"),
    ("grid-overlap", 'base = "ice_turn"\n[grid]\n"surface.patches[0]" = [{mu = 0.1, s_start = 1.0, s_end = 2.0}]\n'
                     '"surface.patches[0].mu" = [0.1]\n',
     r'grid\."surface\.patches\[0\]": contains the varied key \'surface\.patches\[0\]\.mu\''),
    ("set-under-varied", 'base = "ice_turn"\n[set]\n"speed.ux" = 5.0\n[grid]\nspeed = [{ux = 4.0}]\n',
     r"grid\.speed: contains the key 'speed\.ux' of \[set\], which it would replace"),
    ("set-and-grid", 'base = "ice_turn"\n[set]\n"speed.ux" = 5.0\n[grid]\n"speed.ux" = [4.0]\n',
     r'grid\."speed\.ux": is also in \[set\]'),
    ("set-twice", 'base = "ice_turn"\n[set]\n"speed.ux" = 5.0\n[set.speed]\nux = 4.0\n', r'set\."speed\.ux": is given twice'),
    ("cmpc-without-contingency", 'base = "ice_turn"\n[set]\n"controller.contingency_mu" = []\n'
                                 '"controller.contingency_names" = []\n',
     r"s\.toml: point 0 \(the base scenario\): controller cmpc: scenario 'ice_turn' defines no contingency"),
    ("random-no-samples", 'base = "ice_turn"\n[random]\n"speed.ux" = {uniform = [4.5, 5.5]}\n',
     r"s\.toml: random\.samples: must be an integer in 1\.\.\d+ \(draws per grid point\), missing required key"),
    ("random-zero-samples", 'base = "ice_turn"\n[random]\nsamples = 0\n"speed.ux" = {uniform = [4.5, 5.5]}\n',
     r"random\.samples: must be an integer in 1\.\.\d+ .*got 0"),
    ("random-nothing", 'base = "ice_turn"\n[random]\nsamples = 3\n', r"s\.toml: random: draws nothing"),
    ("random-not-a-distribution", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = [4.5, 5.5]\n',
     r'random\."speed\.ux": must be a distribution table \(\{uniform = \[\.\.\.\]\}'),
    ("random-two-kinds", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = {uniform = [4.5, 5.5], normal = [5.0, 0.1]}\n',
     r'random\."speed\.ux"\.normal: a distribution table has exactly one key'),
    ("random-extra-key", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = {uniform = [4.5, 5.5], clip = 1}\n',
     r'random\."speed\.ux"\.clip: a distribution table has exactly one key'),
    ("uniform-backwards", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = {uniform = [5.5, 4.5]}\n',
     r'random\."speed\.ux"\.uniform: uniform needs low < high, got \[5\.5, 4\.5\]'),
    ("normal-negative-std", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = {normal = [5.0, -0.1]}\n',
     r"normal needs a standard deviation >= 0, got -0\.1"),
    ("uniform-one-number", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = {uniform = [5.0]}\n',
     r"uniform needs two numbers, got 1"),
    ("integers-floats", 'base = "ice_turn"\n[random]\nsamples = 3\n"controller.horizon.n_long" = {integers = [1.0, 2.0]}\n',
     r"integers needs two integers"),
    ("choice-empty", 'base = "ice_turn"\n[random]\nsamples = 3\n"speed.ux" = {choice = []}\n', r"choice needs at least one value"),
    ("random-and-grid", 'base = "ice_turn"\n[grid]\n"speed.ux" = [5.0]\n[random]\nsamples = 2\n"speed.ux" = {uniform = [4.5, 5.5]}\n',
     r'random\."speed\.ux": is varied twice'),
    ("random-bad-draw", 'base = "ice_turn"\n[random]\nsamples = 50\n"speed.ux" = {normal = [0.5, 1.0]}\n',
     r"s\.toml: point \d+ \(speed\.ux = -[0-9.]+\): speed\.ux: must be > 0 \[m/s\]"),
    ("too-many-trials", 'base = "ice_turn"\n[random]\nsamples = 1000000\n"speed.ux" = {uniform = [4.5, 5.5]}\n',
     r"s\.toml: random: expands to 2000000 trials, more than the limit of 1000000"),
    ("set-not-a-table", 'base = "ice_turn"\nset = 3\n', r"s\.toml: set: must be a table"),
    ("invalid-toml", 'base = "ice_turn"\n[grid\n', r"s\.toml: line 2: invalid TOML \(.*column 6\)"),
]


@pytest.mark.parametrize("text, message", [c[1:] for c in BAD_SPECS], ids=[c[0] for c in BAD_SPECS])
def test_bad_sweep_files_name_file_key_and_reason(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(SweepSpecError) as info:
        expand(load_spec(path))
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path) + ": ")
    assert re.search(message, msg), msg


def test_sweep_errors_are_scenario_errors_without_traceback_chain(tmp_path):
    from cmpc.scenarios import ScenarioError

    with pytest.raises(ScenarioError) as info:
        load_spec(write(tmp_path, 'base = "ice_turn"\nbogus = 1\n'))
    assert info.value.__cause__ is None and info.value.__suppress_context__


@pytest.mark.parametrize("make, message", [
    (lambda p: p / "missing.toml", r"missing\.toml: no such file"),
    (lambda p: p, r"is a directory, not a sweep file"),
])
def test_sweep_file_errors(tmp_path, make, message):
    with pytest.raises(SweepSpecError, match=message):
        load_spec(make(tmp_path))


def test_distribution_checks_its_arguments():
    with pytest.raises(ValueError, match="uniform needs two finite numbers"):
        Distribution(DistKind.UNIFORM, (0.0, math.inf))
    with pytest.raises(ValueError, match="integers needs low <= high"):
        Distribution(DistKind.INTEGERS, (3, 2))
    assert Distribution("normal", [0.0, 1.0]).kind is DistKind.NORMAL


# --------------------------------------------------------------------------------------------
# expansion


SPEC = """
base = "ice_turn"
controllers = ["dmpc", "cmpc"]
seed = 3
[grid]
"surface.patches[0].s_start" = [40.0, 44.0, 48.0]
"speed.ux" = [4.75, 5.25]
[random]
samples = 4
"simulation.e0" = {normal = [0.0, 0.1]}
"vehicle.cf" = {uniform = [100e3, 140e3]}
"surface.patches[0].mu" = {choice = [0.08, 0.10]}
"controller.horizon.n_long" = {integers = [40, 45]}
"""


def test_expansion_is_deterministic_and_ordered(tmp_path):
    spec = load_spec(write(tmp_path, SPEC))
    base_before = copy.deepcopy(spec.base)
    trials = expand(spec)
    again = expand(load_spec(write(tmp_path, SPEC)))
    assert spec.base == base_before  # expansion does not touch the base document
    assert len(trials) == spec.n_trials == 3 * 2 * 4 * 2
    assert [(t.trial_id, t.params, t.doc) for t in trials] == [(t.trial_id, t.params, t.doc) for t in again]
    assert len({t.trial_id for t in trials}) == len(trials)
    assert [t.trial for t in trials] == list(range(len(trials)))
    assert [t.controller for t in trials[:4]] == ["dmpc", "cmpc", "dmpc", "cmpc"]
    assert [t.point for t in trials[:4]] == [0, 0, 1, 1]
    assert [t.sample for t in trials[:10:2]] == [0, 1, 2, 3, 0]
    # The first grid key varies slowest; every grid point sees the same random draws.
    assert [t.params["surface.patches[0].s_start"] for t in trials[::16]] == [40.0, 44.0, 48.0]
    assert [t.params["speed.ux"] for t in trials[:16:8]] == [4.75, 5.25]
    e0 = [t.params["simulation.e0"] for t in trials if t.point < 4 and t.controller == "dmpc"]
    assert e0 == [t.params["simulation.e0"] for t in trials if 4 <= t.point < 8 and t.controller == "dmpc"]
    assert len(set(e0)) == 4
    for t in trials:
        assert t.doc["speed"]["ux"] == t.params["speed.ux"]
        assert t.doc["surface"]["patches"][0]["s_start"] == t.params["surface.patches[0].s_start"]
        assert t.doc["simulation"]["e0"] == t.params["simulation.e0"]  # a missing table is created
        assert 100e3 <= t.doc["vehicle"]["cf"] < 140e3
        assert t.doc["surface"]["patches"][0]["mu"] in (0.08, 0.10)
        assert type(t.doc["controller"]["horizon"]["n_long"]) is int
        assert 40 <= t.doc["controller"]["horizon"]["n_long"] <= 45
        assert t.trial_id.startswith(f"{t.trial:04d}-")
        assert from_dict(t.doc) is not None


def test_random_streams_are_per_key_and_follow_the_seed(tmp_path):
    def draws(text):
        return [t.params for t in expand(load_spec(write(tmp_path, text))) if t.controller == "dmpc"]

    base = draws(SPEC)
    other_seed = draws(SPEC.replace("seed = 3", "seed = 4"))
    assert [p["simulation.e0"] for p in base] != [p["simulation.e0"] for p in other_seed]
    assert [p["speed.ux"] for p in base] == [p["speed.ux"] for p in other_seed]
    fewer = draws(SPEC.replace('"vehicle.cf" = {uniform = [100e3, 140e3]}\n', ""))
    assert [p["simulation.e0"] for p in base] == [p["simulation.e0"] for p in fewer]


def test_nested_tables_are_the_same_keys_as_quoted_paths(tmp_path):
    quoted = 'base = "ice_turn"\n[set]\n"simulation.t_max" = 2.0\n[grid]\n"speed.ux" = [4.8, 5.2]\n'
    nested = 'base = "ice_turn"\n[set.simulation]\nt_max = 2.0\n[grid.speed]\nux = [4.8, 5.2]\n'
    a, b = (expand(load_spec(write(tmp_path, text))) for text in (quoted, nested))
    assert [(t.trial_id, t.params) for t in a] == [(t.trial_id, t.params) for t in b]
    assert load_spec(write(tmp_path, nested)).parameters == ("speed.ux",)


def test_set_creates_what_a_varied_key_then_reaches_into(tmp_path):
    text = ('base = "snow_turn"\ncontrollers = ["dmpc"]\n'
            '[set]\n"surface.patches" = [{mu = 0.1, s_start = 48.0, s_end = 75.0}]\n'
            '[grid]\n"surface.patches[0].mu" = [0.08, 0.12]\n')
    trials = expand(load_spec(write(tmp_path, text)))
    assert [t.doc["surface"]["patches"] for t in trials] == [
        [{"mu": mu, "s_start": 48.0, "s_end": 75.0}] for mu in (0.08, 0.12)]


def test_no_grid_is_one_point_per_controller(tmp_path):
    trials = expand(load_spec(write(tmp_path, 'base = "snow_turn"\ncontrollers = ["cmpc"]\n')))
    assert [(t.point, t.sample, t.controller, t.params) for t in trials] == [(0, 0, "cmpc", {})]


def test_inline_base_and_base_file_relative_to_the_sweep_file(tmp_path):
    text = builtin_path("snow_turn").read_text(encoding="utf-8")
    (tmp_path / "scen").mkdir()
    (tmp_path / "scen" / "mine.toml").write_text(text, encoding="utf-8")
    (tmp_path / "sweeps").mkdir()
    by_file = load_spec(write(tmp_path / "sweeps", 'base = "../scen/mine.toml"\n'))
    inline_text = "\n".join(
        line.replace("[", "[base.", 1) if line.startswith("[") else line for line in text.splitlines())
    inline = load_spec(write(tmp_path, 'controllers = ["dmpc"]\n[base]\n' + inline_text))
    assert by_file.base == inline.base == tomllib.loads(text)
    assert expand(by_file)[0].doc == expand(inline)[0].doc
    assert by_file.name == "s"  # the file's stem


def test_spec_and_trial_ids_change_with_the_base(tmp_path):
    a = expand(load_spec(write(tmp_path, 'base = "ice_turn"\n')))
    b = expand(load_spec(write(tmp_path, 'base = "ice_turn"\n[set]\n"simulation.t_max" = 9.0\n')))
    assert [t.trial for t in a] == [t.trial for t in b]
    assert {t.trial_id for t in a}.isdisjoint(t.trial_id for t in b)
    assert sweep.sweep_hash(a) != sweep.sweep_hash(b)


# --------------------------------------------------------------------------------------------
# one trial


def test_run_trial_turns_an_exception_into_an_error_row(monkeypatch):
    def boom(scenario, controller):
        raise RuntimeError("solver exploded\nbadly")

    monkeypatch.setattr(sweep_trials, "simulate", boom)  # what run_trial calls
    row = run_trial(ice_doc(), "cmpc")
    assert row["status"] == "error"
    assert row["error"] == "RuntimeError: solver exploded\\nbadly"
    assert row["wall_s"] >= 0 and ":" in row["worker"]


def test_run_trial_of_an_invalid_document_is_an_error_row():
    doc = ice_doc()
    doc["speed"]["ux"] = -1.0
    row = run_trial(doc, "dmpc")
    assert row["status"] == "error" and "speed.ux: must be > 0" in row["error"]


def test_flatten_metrics():
    import numpy as np

    flat = sweep.flatten_metrics({"a": 1, "solve_ms": {"p50": 2.0, "max": np.float64(3.0)},
                                  "f": {"x": {"y": True}}, "l": [1, 2]})
    assert flat == {"a": 1, "solve_ms_p50": 2.0, "solve_ms_max": 3.0, "f_x_y": True, "l": "[1, 2]"}
    assert type(flat["solve_ms_max"]) is float


# --------------------------------------------------------------------------------------------
# the same table on the local pool and on a Dask cluster


# Two horizons, the second the shortest the file checks accept (2 stages). The horizon rule is
# off (preview_multiple = 0): it would append stages to the short horizons.
POOL_SPEC = """
base = "ice_turn"
controllers = ["dmpc", "cmpc"]
seed = 11
[set]
"simulation.t_max" = 1.0
"controller.preview_multiple" = 0.0
[grid]
"controller.horizon" = [{n_short = 3, n_long = 10}, {n_short = 2, n_long = 0}]
"speed.ux" = [4.75, 5.25]
[random]
samples = 1
"simulation.e0" = {normal = [0.0, 0.1]}
"""


def _deterministic(table):
    keep = [c for c in table.column_names if c not in TIMING_COLUMNS]
    return table.select(keep).sort_by("trial_id")


def test_local_pool_and_dask_cluster_give_the_same_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = load_spec(write(tmp_path, POOL_SPEC))
    doc = copy.deepcopy(spec.base)
    doc["controller"]["horizon"] = {"n_short": 1, "n_long": 0}
    bad = run_trial(doc, "dmpc")  # a trial's own problem is its row, never a crashed sweep
    assert bad["status"] == "error" and "needs at least two stages" in bad["error"]

    pool = run_sweep(spec, tmp_path / "pool", workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=logging.ERROR) as cluster:
        dask = run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert "local process pool, 2 workers" in pool.executor
    assert "Dask cluster at tcp://" in dask.executor and "2 worker threads" in dask.executor

    a = pq.read_table(tmp_path / "pool" / "trials.parquet")
    b = pq.read_table(tmp_path / "dask" / "trials.parquet")
    assert a.num_rows == b.num_rows == 8
    assert a.schema == b.schema
    assert _deterministic(a).equals(_deterministic(b))
    assert len(set(b.column("worker").to_pylist())) >= 1

    rows = a.to_pylist()
    assert all(r["status"] == "ok" for r in rows)
    assert all(r["error"] is None and r["steps"] in (50, 51) and r["max_edge_excess_m"] is not None for r in rows)
    assert {json.loads(r["controller.horizon"])["n_long"] for r in rows} == {0, 10}  # a table cell: JSON
    for name in ("completed", "max_edge_excess_m", "max_abs_e_m", "rms_e_m", "min_e_m", "max_abs_beta_rad",
                 "max_abs_r_radps", "solver_failures", "solve_ms_p50", "step_ms_p95", "steps"):
        assert name in a.column_names

    assert pool.errors == dask.errors == 0 and pool.lost == dask.lost == 0
    s = json.loads((tmp_path / "pool" / "summary.json").read_text())
    assert s["trials"] == s["done"] == 8 and s["errors"] == 0
    assert s["controllers"]["cmpc"]["errors"] == 0
    for key in ("edge_excess_map.png", "success_rates.png", "edge_excess_cdf.png"):
        assert (tmp_path / "pool" / key).read_bytes().startswith(PNG_SIGNATURE)
    manifest = json.loads((tmp_path / "dask" / "sweep.json").read_text())
    assert manifest["status"] == "complete" and manifest["trials"] == 8


# --------------------------------------------------------------------------------------------
# kill and resume


KILL_SPEC = """
base = "ice_turn"
controllers = ["dmpc", "cmpc"]
seed = 5
{short}
[grid]
"speed.ux" = [4.75, 5.0, 5.25]
[random]
samples = 2
"simulation.e0" = {{normal = [0.0, 0.05]}}
""".format(short=SHORT.format(t_max=6.0))  # a few tenths of a second a trial: room to kill between them


def _live_processes(pgid: int) -> list[int]:
    """Processes of a process group that are not zombies (Linux /proc; else asks the kernel)."""
    if not Path("/proc/self/stat").exists():
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return []
        return [pgid]
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            live.append(int(stat.parent.name))
    return live


def test_a_killed_sweep_resumes_without_losing_or_repeating_trials(tmp_path, capsys):
    spec_file = write(tmp_path, KILL_SPEC)
    out = tmp_path / "out"
    expected = [t.trial_id for t in expand(load_spec(spec_file))]
    assert len(expected) == 12
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
           "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "cmpc.cli", "sweep", str(spec_file), "--out", str(out), "--workers", "2"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    parts = out / "trials"
    try:
        deadline = time.monotonic() + 120
        while len(list(parts.glob("part-*.parquet"))) < 3:
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline, "no trial finished in time"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)  # the driver only, as `kill -9 PID` would
        proc.wait(timeout=30)
        deadline = time.monotonic() + 20
        while _live_processes(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _live_processes(proc.pid), "pool workers outlived their killed driver"
    finally:
        if _live_processes(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in parts.glob("part-*.parquet")}
    assert 3 <= len(before) < len(expected), "kill came too late to test resume"
    assert not (out / "trials.parquet").exists()
    assert len(read_rows(out)) == len(before)  # every part that exists is complete

    assert cli.main(["sweep", str(spec_file), "--out", str(out)]) == cli.EXIT_BAD_INPUT  # exists
    assert "pass --resume" in capsys.readouterr().err
    assert cli.main(["sweep", str(spec_file), "--out", str(out), "--resume", "--workers", "2"]) == cli.EXIT_OK
    printed = capsys.readouterr().out
    assert f"{len(expected) - len(before)} trials run, {len(before)} found done" in printed

    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in parts.glob("part-*.parquet")}
    assert {k: after[k] for k in before} == before  # finished trials were not run again
    ids = pq.read_table(out / "trials.parquet").column("trial_id").to_pylist()
    assert sorted(ids) == sorted(expected) and len(ids) == len(set(ids)) == 12
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["status"] == "complete" and manifest["resumed"] == 1

    # Resuming a finished sweep runs nothing and rewrites the same table.
    assert cli.main(["sweep", str(spec_file), "--out", str(out), "--resume", "--no-figures"]) == cli.EXIT_OK
    assert "0 trials run, 12 found done" in capsys.readouterr().out
    assert pq.read_table(out / "trials.parquet").column("trial_id").to_pylist() == ids


# --------------------------------------------------------------------------------------------
# a Dask cluster on loopback that loses a worker, or the sweep's client


# Trials long enough (about a second each, 20 s simulated) that a poll every 0.05 s catches a
# worker between two of them: at 1.5 s simulated, once the plant's step ran in C, a trial took
# under 0.1 s and the sweep could end before the test saw a worker finish one and start another.
LOSS_SPEC = """
base = "ice_turn"
controllers = ["dmpc", "cmpc"]
seed = 7
[set]
"controller.horizon.n_short" = 3
"controller.horizon.n_long" = 10
"simulation.t_max" = 20.0
"simulation.dt_plant" = 0.01
[grid]
"speed.ux" = [4.75, 5.0, 5.25]
[random]
samples = 2
"simulation.e0" = {normal = [0.0, 0.05]}
"""
CLUSTER_START_S = 90.0  # bound on the scheduler's and a worker's start-up
SWEEP_S = 240.0  # bound on one sweep of LOSS_SPEC (12 trials of about a second each)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
            "OPENBLAS_NUM_THREADS": "1"}


class LoopbackCluster:
    """A Dask scheduler and single-threaded workers on 127.0.0.1, each its own OS process.

    Workers run without a nanny, so a killed worker stays dead (a lost machine); every process
    has its own session, and :meth:`close` kills them all (their logs are in ``folder``).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: dict[str, subprocess.Popen] = {}
        self.address = ""
        self.client = None

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.folder / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen([sys.executable, "-m", *args], env=_env(), stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()  # the child holds its own descriptor
        self.procs[name] = proc
        return proc

    def start(self, n_workers: int) -> None:
        from distributed import Client

        info = self.folder / "scheduler.json"
        sched = self._spawn("scheduler", ["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                                          "--no-dashboard", "--scheduler-file", str(info)])
        deadline = time.monotonic() + CLUSTER_START_S
        while not info.exists():
            assert sched.poll() is None, f"the scheduler exited: {self.log('scheduler')}"
            assert time.monotonic() < deadline, "the scheduler did not start in time"
            time.sleep(0.1)
        while not self.address:
            try:
                self.address = json.loads(info.read_text())["address"]
            except (ValueError, KeyError):  # being written
                assert time.monotonic() < deadline, "the scheduler did not write its address in time"
                time.sleep(0.1)
        assert self.address.startswith("tcp://127.0.0.1:")
        for i in range(n_workers):
            self._spawn(f"worker{i}", ["distributed.cli.dask_worker", self.address, "--nthreads", "1",
                                       "--no-nanny", "--host", "127.0.0.1", "--no-dashboard", "--name", f"worker{i}"])
        self.client = Client(self.address, timeout=CLUSTER_START_S, set_as_default=False)
        self.client.wait_for_workers(n_workers, timeout=CLUSTER_START_S)

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(errors="replace")[-2000:]

    def workers(self) -> dict[str, tuple[str, int]]:
        """Worker address -> (name, pid) of the workers the scheduler knows."""
        names = self.client.run_on_scheduler(
            lambda dask_scheduler: {addr: ws.name for addr, ws in dask_scheduler.workers.items()})
        return {addr: (name, self.procs[name].pid) for addr, name in names.items()}

    def computed(self) -> dict[str, int]:
        """Trial id -> how many times the scheduler saw its task finish (processing -> memory)."""
        def count(dask_scheduler):
            out: dict[str, int] = {}
            for t in dask_scheduler.transition_log:  # (key, start, finish, ...)
                if str(t[0]).startswith("cmpc-trial-") and (t[1], t[2]) == ("processing", "memory"):
                    out[str(t[0])] = out.get(str(t[0]), 0) + 1
            return out

        return {_key_trial(k): n for k, n in self.client.run_on_scheduler(count).items()}

    def close(self) -> None:
        try:
            if self.client is not None:
                self.client.close(timeout=10)
        finally:
            for proc in self.procs.values():
                if proc.poll() is None:
                    try:
                        os.killpg(proc.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                proc.wait(timeout=30)


@pytest.fixture
def loopback_cluster(tmp_path):
    pytest.importorskip("distributed")
    folder = tmp_path / "cluster"
    folder.mkdir()
    cluster = LoopbackCluster(folder)
    try:
        cluster.start(2)
        yield cluster
    finally:
        cluster.close()


def _sweep_process(spec_file: Path, out: Path, address: str, *extra: str) -> subprocess.Popen:
    log = open(out.parent / f"{out.name}-client.log", "ab")  # noqa: SIM115 - closed below
    try:
        return subprocess.Popen([sys.executable, "-m", "cmpc.cli", "sweep", str(spec_file), "--out", str(out),
                                 "--scheduler", address, "--no-figures", *extra], env=_env(), stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    finally:
        log.close()


def _parts(out: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "trials").glob("part-*.parquet")}


def _assert_every_trial_once(out: Path, expected: list[str]) -> list[dict]:
    """The finished folder holds each expected trial exactly once: parts, table and summary."""
    assert sorted(_parts(out)) == sorted(f"part-{i}.parquet" for i in expected)  # none missing or extra
    assert not list((out / "trials").glob(".*.tmp"))
    rows = pq.read_table(out / "trials.parquet").to_pylist()
    ids = [r["trial_id"] for r in rows]
    assert len(ids) == len(set(ids)), "a trial is in the table twice"
    assert sorted(ids) == sorted(expected), "the table misses trials or has others"
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["status"] != "ok"]
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["trials"], summary["done"], summary["errors"], summary["lost"]) == (len(expected),) * 2 + (0, 0)
    assert sum(c["trials"] for c in summary["controllers"].values()) == len(expected)
    assert json.loads((out / "sweep.json").read_text())["status"] == "complete"
    return rows


def _wait_for(what: str, ready, proc: subprocess.Popen, timeout: float = SWEEP_S) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"the sweep ended before {what}"
        assert time.monotonic() < deadline, f"timed out waiting until {what}"
        time.sleep(0.05)


def _key_trial(key: str) -> str:
    return key.split("-", 3)[3]  # cmpc-trial-<hash8>-<trial_id>


@pytest.mark.slow
def test_a_sweep_survives_a_killed_dask_worker(tmp_path, loopback_cluster):
    cluster = loopback_cluster
    spec_file = write(tmp_path, LOSS_SPEC)
    expected = [t.trial_id for t in expand(load_spec(spec_file))]
    assert len(expected) == 12
    out = tmp_path / "out"
    workers = cluster.workers()
    proc = _sweep_process(spec_file, out, cluster.address)
    try:
        # Kill a worker once some, not all, trials are done: one that has finished a trial
        # (its result delivered and written) and is running another.
        victim: dict = {}

        def busy_worker_after_three() -> bool:
            if len(_parts(out)) < 3:
                return False
            finished = {r["worker"].rsplit(":", 1)[1] for r in read_rows(out)}
            for addr, keys in cluster.client.processing().items():
                if keys and str(workers[addr][1]) in finished:
                    victim.update(address=addr, keys=[_key_trial(k) for k in keys])
                    return True
            return False

        _wait_for("a worker had finished a trial and was running another", busy_worker_after_three, proc)
        name, pid = workers[victim["address"]]
        os.kill(pid, signal.SIGKILL)
        done_at_kill = len(_parts(out))
        assert done_at_kill < len(expected), "the kill came too late: every trial was done"
        assert proc.wait(timeout=SWEEP_S) == cli.EXIT_OK, cluster.log(name)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    printed = (tmp_path / "out-client.log").read_text()
    assert f"{len(expected)} trials run, 0 found done" in printed, printed

    rows = _assert_every_trial_once(out, expected)
    left = cluster.workers()
    assert [n for n, _ in left.values()] == [n for n, _ in workers.values() if n != name]  # it stayed dead
    survivor = f":{next(iter(left.values()))[1]}"
    by_id = {r["trial_id"]: r for r in rows}
    # The trials the killed worker held (but had not finished) ran again, on the other worker.
    held = [by_id[i]["worker"] for i in victim["keys"]]
    assert all(w.endswith((survivor, f":{pid}")) for w in held), (victim, held)
    rerun = [i for i, w in zip(victim["keys"], held) if w.endswith(survivor)]
    assert rerun, f"no trial was in flight on the killed worker ({victim}, {held})"
    # No trial ran twice: those whose rows came from the killed worker were not run again after
    # it died (a delivered result is not recomputed). A result lost on its way from the dying
    # worker would be a reason to run one again; then its row is the other worker's.
    computed = cluster.computed()
    from_victim = [i for i, r in by_id.items() if r["worker"].endswith(f":{pid}")]
    assert from_victim and all(computed.get(i) == 1 for i in from_victim), (from_victim, computed)
    assert all(computed.get(i) in (1, 2) for i in expected), computed
    print(f"\nworker loss: killed {name} (pid {pid}) with {done_at_kill} of {len(expected)} "
          f"trials done, holding {len(victim['keys'])}; {len(rerun)} of them ran again on the other worker; "
          f"runs per trial: {sorted(computed.values())}")


@pytest.mark.slow
def test_a_sweep_resumes_on_a_dask_cluster_after_its_client_is_killed(tmp_path, loopback_cluster):
    cluster = loopback_cluster
    spec_file = write(tmp_path, LOSS_SPEC)
    expected = [t.trial_id for t in expand(load_spec(spec_file))]
    out = tmp_path / "out"
    proc = _sweep_process(spec_file, out, cluster.address)
    try:
        _wait_for("three trials were done", lambda: len(_parts(out)) >= 3, proc)
        os.kill(proc.pid, signal.SIGKILL)  # the client only: `kill -9 PID`
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    before = _parts(out)
    assert 3 <= len(before) < len(expected), "the kill came too late to test resume"
    assert not (out / "trials.parquet").exists()
    assert len(read_rows(out)) == len(before)  # every part that exists is complete
    assert len(cluster.workers()) == 2  # the cluster is unharmed

    again = _sweep_process(spec_file, out, cluster.address, "--resume")
    try:
        assert again.wait(timeout=SWEEP_S) == cli.EXIT_OK, (tmp_path / "out-client.log").read_text()
    finally:
        if again.poll() is None:
            os.killpg(again.pid, signal.SIGKILL)
            again.wait(timeout=30)
    printed = (tmp_path / "out-client.log").read_text()
    assert f"{len(expected) - len(before)} trials run, {len(before)} found done" in printed, printed
    after = _parts(out)
    assert {k: after[k] for k in before} == before  # finished trials were not run again
    _assert_every_trial_once(out, expected)
    assert json.loads((out / "sweep.json").read_text())["resumed"] == 1
    print(f"\nclient loss: killed the client with {len(before)} of {len(expected)} trials done; "
          f"--resume ran the other {len(expected) - len(before)}; runs per trial on the cluster: "
          f"{sorted(cluster.computed().values())}")


# --------------------------------------------------------------------------------------------
# the output folder (nothing is run)


def test_output_folder_rules(tmp_path):
    spec = load_spec(write(tmp_path, 'base = "ice_turn"\n'))
    other = tmp_path / "other"
    other.mkdir()
    (other / "sweep.json").write_text(json.dumps({"sweep_hash": "0123456789abcdef"}))
    with pytest.raises(SweepOutputError, match="holds another sweep .*use a new --out, or --force"):
        run_sweep(spec, other, resume=True)
    with pytest.raises(SweepOutputError, match="already exists; pass --resume to continue it or --force"):
        run_sweep(spec, other)
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "notes.txt").write_text("mine")
    with pytest.raises(SweepOutputError, match="is not a sweep's output folder"):
        run_sweep(spec, plain, resume=True)
    assert (plain / "notes.txt").read_text() == "mine"
    with pytest.raises(SweepOutputError, match="--resume or --force, not both"):
        run_sweep(spec, tmp_path / "new", resume=True, force=True)
    with pytest.raises(ValueError, match="workers applies to the local pool"):
        run_sweep(spec, tmp_path / "new", workers=2, scheduler="tcp://127.0.0.1:1")


def test_cli_sweep_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    bad = write(tmp_path, 'base = "ice_turn"\n[grid]\n"speed.ux" = [5.0, -1.0]\n')
    assert cli.main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "point 1 (speed.ux = -1): speed.ux: must be > 0" in err
    assert not (tmp_path / "o").exists()
    good = write(tmp_path, SPEC, "good.toml")
    for argv, message in [
        (["--out", "o", "--workers", "0"], "--workers must be >= 1"),
        (["--out", "o", "--workers", "2", "--scheduler", "tcp://x:1"], "--workers sets the local pool"),
        (["--out", "o", "--resume", "--force"], "--resume or --force, not both"),
        ([], "required: --out"),
    ]:
        assert cli.main(["sweep", str(good), *argv]) == cli.EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err


def test_cli_sweep_dry_run_counts_and_writes_nothing(tmp_path, capsys):
    good = write(tmp_path, SPEC)
    assert cli.main(["sweep", str(good), "--dry-run", "--out", str(tmp_path / "o")]) == cli.EXIT_OK
    assert "48 trials = 24 points x 2 controllers" in capsys.readouterr().out
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------
# summary and figures (synthetic rows)


def _row(point, controller, excess, *, completed=True, status="ok", **params):
    row = {"trial_id": f"{point}-{controller}", "trial": 2 * point + (controller == "cmpc"), "point": point,
           "sample": 0, "controller": controller, "status": status, **params}
    if status == "ok":
        row.update(completed=completed, max_edge_excess_m=excess, solver_failures=0, step_ms_p50=1.0)
    return row


def test_summary_success_paired_and_grid_map(tmp_path):
    spec = load_spec(write(tmp_path, 'base = "ice_turn"\n[grid]\n"speed.ux" = [4.0, 5.0]\n'
                                     '"surface.mu" = [0.2, 0.3]\n'))
    grid = [(4.0, 0.2), (4.0, 0.3), (5.0, 0.2), (5.0, 0.3)]
    dmpc = [0.0, 1.0, 4.0, None]
    cmpc = [0.0, 0.1, 0.5, 0.2]
    rows = []
    for p, ((ux, mu), d, c) in enumerate(zip(grid, dmpc, cmpc)):
        kw = {"speed.ux": ux, "surface.mu": mu}
        rows.append(_row(p, "dmpc", d, status="ok" if d is not None else "error", **kw))
        rows.append(_row(p, "cmpc", c, completed=p != 1, **kw))
    s = summarize(rows, spec)
    assert s["trials"] == 8 and s["done"] == 8 and s["errors"] == 1
    d, c = s["controllers"]["dmpc"], s["controllers"]["cmpc"]
    assert (d["success"], d["errors"], d["success_rate"]) == (1, 1, 0.25)
    assert (c["success"], c["success_rate"]) == (2, 0.5)  # 0.1 m but not completed; 0.5 m > 0.3 m
    assert c["edge_excess_m"]["max"] == 0.5 and d["edge_excess_m"]["max"] == 4.0
    assert d["off_road"] == 2
    assert s["paired"] == {"controllers": ["dmpc", "cmpc"], "points": 3, "cmpc_lower": 2, "dmpc_lower": 0,
                           "equal": 1, "mean_difference_m": pytest.approx((0.0 - 0.9 - 3.5) / 3),
                           "note": s["paired"]["note"]}
    gm = s["grid_map"]
    assert gm["keys"] == ["speed.ux", "surface.mu"] and gm["values"] == [[4.0, 5.0], [0.2, 0.3]]
    assert gm["mean_edge_excess_m"]["dmpc"][1][0] == 4.0 and math.isnan(gm["mean_edge_excess_m"]["dmpc"][1][1])
    assert gm["success_rate"]["cmpc"] == [[1.0, 0.0], [0.0, 1.0]]
    figures = write_figures(tmp_path, rows, s, spec)
    assert set(figures) == {"edge_excess_map.png", "success_rates.png", "edge_excess_cdf.png"}
    for name in figures:
        assert (tmp_path / name).read_bytes().startswith(PNG_SIGNATURE)


def test_one_grid_key_draws_a_line_and_no_grid_draws_no_map(tmp_path):
    one = load_spec(write(tmp_path, 'base = "ice_turn"\n[grid]\n"speed.ux" = [4.0, 5.0]\n'))
    rows = [_row(0, "dmpc", 0.0, **{"speed.ux": 4.0}), _row(1, "cmpc", 0.2, **{"speed.ux": 5.0})]
    s = summarize(rows, one)
    assert s["grid_map"]["keys"] == ["speed.ux"]
    (tmp_path / "one").mkdir()
    assert "edge_excess_map.png" in write_figures(tmp_path / "one", rows, s, one)
    none = load_spec(write(tmp_path, 'base = "ice_turn"\n'))
    s = summarize([_row(0, "dmpc", 0.0)], none)
    assert "grid_map" not in s and "paired" in s
    (tmp_path / "none").mkdir()
    assert "edge_excess_map.png" not in write_figures(tmp_path / "none", [_row(0, "dmpc", 0.0)], s, none)


# --------------------------------------------------------------------------------------------
# shared ground: the one process pool and the one atomic writer


def _short_scenario():
    doc = ice_doc()
    doc["controller"]["horizon"] = {"n_short": 3, "n_long": 10}
    doc["simulation"] = {"t_max": 0.5}
    return from_dict(doc, source="short")


def test_reproduce_runs_on_the_sweeps_process_pool_in_job_order():
    from cmpc.campaigns.reproduce import run_many

    sc = _short_scenario()
    jobs = [(sc, "dmpc"), (sc, "cmpc")]
    done: list[int] = []
    parallel = run_many(jobs, workers=2, on_done=lambda i, r: done.append(i))
    serial = run_many(jobs, workers=1)
    assert sorted(done) == [0, 1]
    assert [r.controller for r in parallel] == ["dmpc", "cmpc"]
    for p, s in zip(parallel, serial):  # a worker process computes the same run, bit for bit
        assert p.state.tobytes() == s.state.tobytes()
        assert p.metrics["max_edge_excess_m"] == s.metrics["max_edge_excess_m"]


def test_a_failing_run_in_the_pool_raises_its_error():
    from cmpc.campaigns.reproduce import run_many

    sc = _short_scenario()
    with pytest.raises(ValueError, match="controller must be one of"):
        run_many([(sc, "dmpc"), (sc, "no-such-controller")], workers=2)


def test_the_atomic_writer_keeps_the_old_file_when_writing_fails(tmp_path):
    from cmpc.files import write_atomic, write_json

    target = tmp_path / "summary.json"
    write_json(target, {"b": 1, "a": float("nan")}, sort_keys=False)
    assert target.read_text() == '{\n  "b": 1,\n  "a": null\n}\n'  # insertion order, NaN as null

    def broken(fh):
        fh.write(b"half a fi")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomic(target, broken)
    assert json.loads(target.read_text()) == {"a": None, "b": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary file left


@pytest.mark.parametrize("address", ["bogus", "tcp://host", "127.0.0.1", "tcp://127.0.0.1:port"])
def test_a_malformed_scheduler_address_is_refused_at_once(address):
    pytest.importorskip("distributed")
    from cmpc.campaigns.sweep.executors import DaskCluster

    # refused before a Client is made (a Client of a bad address waits 60 s to close when collected)
    with pytest.raises(ConnectionError, match=r"an address is \[scheme://\]host:port"):
        DaskCluster(address)
