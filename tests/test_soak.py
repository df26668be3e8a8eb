"""Soak: one closed-loop CMPC run of 5 km on a random road (cmpc.scenarios.roadgen), in this process.

The road: arcs of 15-200 m radius (raised to what the drawn speed allows on the nominal snow,
``v^2 / R <= 0.7 mu g``), both directions, joined by clothoids; friction patches of mu 0.10-0.25;
measurement noise on every state; a constant speed drawn from [5, 15] m/s by the seed. It must
run to the end of the road without an exception, with finite commands and states throughout and
memory that does not grow beyond what the run records.

Run time: the plant step is 10 ms (``simulation.dt_plant``, the coarsest the scenario file
allows; RK4 on the tire dynamics stays accurate there, see below) instead of the default 2 ms:
the plant's Python RK4 then takes 2 substeps per control period instead of 10 (a 1 km run of
this generator, seed 1: 49 s of wall time at 2 ms, 30 s at 10 ms, max edge excess 2.957 m and
2.996 m). The 5 km run took 117-132 s of CPU on this project's 2-core AMD EPYC machine
(24,845 control steps at the drawn 10.1 m/s; 169 s of wall time at a load of about 2). The controller is untouched: the paper's horizon
(10 x 20 ms + 40 x 300 ms), control every 20 ms.

Run it alone and see its report with ``pytest tests/test_soak.py -m slow -s``.
"""

from __future__ import annotations

import gc
import os
import time
from pathlib import Path

import numpy as np
import pytest

from cmpc import simulate
from cmpc.scenarios.roadgen import random_road
from cmpc.scenarios import from_dict
from cmpc.vehicle import VehicleParams

SEED = 1
LENGTH_M = 5000.0
# RK4 at 10 ms: the fastest plant mode is the lateral tire dynamics, (cf + cr) / (m ux) =
# 320e3 / (1868 * 5) = 34 1/s at the slowest soak speed: |lambda h| = 0.34, well inside RK4's
# stability interval (2.78) and with a local error of order (lambda h)^5 / 120 ~ 4e-5.
DT_PLANT = 0.01
# Memory: the run keeps its time series (plant- and control-rate arrays, below); beyond those
# the resident set may grow by at most this much. A leak of one horizon-sized array per control
# step (50 stages x 4 states x 8 B = 1.6 kB; ~25,000 steps at 10 m/s) would add ~40 MB.
RSS_ALLOWANCE = 32 * 2**20  # [B]


def _rss() -> int:
    """Resident set size of this process [B] (Linux /proc, else psutil)."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    psutil = pytest.importorskip("psutil", reason="no /proc/self/status and no psutil to measure RSS")
    return int(psutil.Process(os.getpid()).memory_info().rss)


def _recorded_bytes(result) -> int:
    """Bytes of the time series a SimResult holds (what the run is meant to keep)."""
    arrays = [v for v in vars(result).values() if isinstance(v, np.ndarray)]
    return sum(a.nbytes for a in arrays) + 8 * len(result.status)


def soak_document() -> dict:
    doc = random_road(SEED, LENGTH_M)
    doc["simulation"] = {"dt_plant": DT_PLANT, "plan_every": 0}
    return doc


@pytest.mark.slow
def test_a_5km_random_road_runs_clean_in_bounded_memory():
    doc = soak_document()
    scenario = from_dict(doc, source=f"random road {SEED}")
    path = scenario.road.path
    speed = doc["speed"]["ux"]
    # Premises: the road is the one the soak is about.
    assert path.length >= LENGTH_M - 1e-6
    assert 5.0 <= speed <= 15.0
    radii = [seg["arc_radius"] for seg in doc["road"]["segments"] if "arc_radius" in seg]
    assert any(r > 0 for r in radii) and any(r < 0 for r in radii)  # left and right turns
    assert 15.0 <= min(abs(r) for r in radii) and max(abs(r) for r in radii) <= 200.0
    assert doc["surface"]["patches"] and any(doc["faults"]["noise_std"])

    gc.collect()
    rss_start = _rss()
    samples: list[tuple[float, int]] = []

    def progress(fraction: float) -> None:
        if fraction >= 0.1 * (len(samples) + 1):
            samples.append((fraction, _rss()))

    t0, cpu0 = time.perf_counter(), time.process_time()
    result = simulate(scenario, "cmpc", progress=progress)  # an exception here is a crash
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    gc.collect()
    rss_end = _rss()
    recorded = _recorded_bytes(result)
    m = result.metrics

    bad_cmd = int(np.sum(~np.isfinite(result.delta_cmd)))
    bad_applied = int(np.sum(~np.isfinite(result.delta)))
    distance = float(result.state[-1, 0])
    print(f"\nsoak: random road seed {SEED}, {path.length:.1f} m, {len(doc['road']['segments'])} segments "
          f"({len(radii)} arcs: {sum(r > 0 for r in radii)} left, {sum(r < 0 for r in radii)} right, "
          f"|R| {min(abs(r) for r in radii):.1f}-{max(abs(r) for r in radii):.1f} m), "
          f"{len(doc['surface']['patches'])} patches, speed {speed:.3f} m/s, dt_plant {DT_PLANT} s")
    print(f"soak: distance {distance:.1f} m, completed {m['completed']}, {m['steps']} control steps, "
          f"wall {wall:.1f} s, CPU {cpu:.1f} s ({1e3 * wall / m['steps']:.2f} ms a step; controller step p50 "
          f"{m['step_ms']['p50']:.2f} ms, p95 {m['step_ms']['p95']:.2f}, max {m['step_ms']['max']:.1f})")
    print(f"soak: non-finite commands {bad_cmd}, non-finite applied steer {bad_applied}, "
          f"solver failures {m['solver_failures']}, fallbacks {m['fallbacks']}, resets {m['resets']}, "
          f"noise steps {m['faults_injected']['noise']}")
    print(f"soak: max edge excess {m['max_edge_excess_m']:.3f} m, max |e| {m['max_abs_e_m']:.3f} m, "
          f"max |beta| {m['max_abs_beta_rad']:.3f} rad, max |delta| {m['max_abs_delta_rad']:.3f} rad")
    print(f"soak: RSS start {rss_start / 2**20:.1f} MiB, end {rss_end / 2**20:.1f} MiB "
          f"(growth {(rss_end - rss_start) / 2**20:.1f} MiB; recorded series {recorded / 2**20:.1f} MiB); "
          "at 10%..100%: " + ", ".join(f"{r / 2**20:.0f}" for _, r in samples))

    assert m["completed"] and distance >= path.length  # ran to the end of the road
    assert bad_cmd == 0 and bad_applied == 0
    assert np.all(np.isfinite(result.state))
    assert m["max_abs_delta_rad"] <= VehicleParams().delta_max + 1e-12
    assert m["faults_injected"]["noise"] == m["steps"]  # noise on every measurement
    assert rss_end - rss_start <= recorded + RSS_ALLOWANCE, (
        f"RSS grew {(rss_end - rss_start) / 2**20:.1f} MiB, more than the recorded series "
        f"({recorded / 2**20:.1f} MiB) + {RSS_ALLOWANCE / 2**20:.0f} MiB")
