"""ice_turn_fast in the real loop: the longitudinal CMPC keeps the road by slowing down for the
ice, and no more than that (docs/design.md, "Speed and braking", "Why the contingency braked").

Measured on a shared 2-core AMD EPYC, one run about 20-40 s each. The speed limits of the iced
turn (mu 0.1, centerline radius 16.5 m, the widest line 28.74 m: the scenario file's arithmetic):
sqrt(0.1 g 16.5) = 4.02 m/s on the centerline, sqrt(0.1 g 28.74) = 5.31 m/s on the widest line.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import dataclasses

from cmpc.campaigns.reproduce import run_many
from cmpc.scenarios import builtin_path, load, loads
from cmpc.solvers import available_backends

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built"),
]

G = 9.81
CENTERLINE_LIMIT = math.sqrt(0.1 * G * 16.5)  # 4.02 m/s
WIDEST_LIMIT = math.sqrt(0.1 * G * 28.74)  # 5.31 m/s
ICE_START = 48.0  # [m], the patch's s_start


def _variant(speed=None, audi=False):
    text = builtin_path("ice_turn_fast").read_text()
    if speed is not None:
        text = text.replace("ux = 7.0", f"ux = {speed}")
    if audi:  # the Audi TTS
        text += "\n[vehicle]\nmass = 1512.4\nyaw_inertia = 2250.0\na = 1.0441\nb = 1.4248\ncf = 160e3\ncr = 180e3\n"
    return loads(text)


def _ice_turn_planned():
    sc = load("ice_turn")
    return dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, longitudinal=True))


@pytest.fixture(scope="module")
def runs():
    """The file's five CMPC runs, two at a time (about 20-40 s each on one core)."""
    jobs = {"7": load("ice_turn_fast"), "6": _variant(speed=6.0), "8": _variant(speed=8.0),
            "audi": _variant(audi=True), "ice_turn": _ice_turn_planned()}
    results = run_many([(sc, "cmpc") for sc in jobs.values()], workers=2)
    return dict(zip(jobs, results))


@pytest.fixture(scope="module")
def run7(runs):
    return load("ice_turn_fast"), runs["7"]


def test_cmpc_stays_within_0_3_m_of_the_road_and_does_not_crawl(run7):
    """Measured: on the road (0.00 m), slowest 3.09 m/s, 24.1 s, no fall-back (3.16 m/s and 23.6 s
    before the shared steer's proximal term, 3.87 m/s and 22.3 s before the speed offset and the held slacks of docs/design.md, "The longitudinal step in C";
    before the contingency saw the friction circle: 0.00 m, 1.27 m/s, not finished in t_max)."""
    sc, run = run7
    m = run.metrics
    assert m["max_edge_excess_m"] <= 0.3
    assert m["completed"]
    assert m["min_speed_mps"] >= 0.75 * CENTERLINE_LIMIT  # the centerline's ice limit is 4.02 m/s
    assert m["fallbacks"] == 0


def test_cmpc_reaches_the_ice_no_faster_than_the_widest_line_holds(run7):
    """Measured: 5.04 m/s at the ice (the widest line holds 5.31; 5.22 before the shared steer's
    proximal term). It was 5.35 m/s (a strict xfail)
    before the speed offset and the held slacks, which move the plans within the solver's
    tolerances where the QP is flat (docs/design.md, "The longitudinal step in C"): a margin of
    0.09 m/s, not a property of the formulation."""
    sc, run = run7
    s, ux = run.state[:, 0], run.state[:, 3]
    assert np.interp(ICE_START, s, ux) <= WIDEST_LIMIT


@pytest.mark.parametrize("speed", [6.0, 8.0])
def test_other_speeds_stay_within_0_3_m(runs, speed):
    """Measured: on the road at both; slowest 3.16 and 3.57 m/s, 24.8 and 22.1 s."""
    m = runs[f"{speed:g}"].metrics
    assert m["completed"]
    assert m["max_edge_excess_m"] <= 0.3


@pytest.fixture(scope="module")
def audi(runs):
    return runs["audi"].metrics


def test_the_audi_tts_stays_on_the_road(audi):
    """Measured: on the road (0.00 m), 22.1 s, at the ice 4.79 m/s (23.9 s and 4.46 m/s before the
    shared steer's proximal term, 26.9 s and 4.35 m/s before
    the speed offset and the held slacks)."""
    assert audi["completed"]
    assert audi["max_edge_excess_m"] <= 0.3


def test_the_audi_tts_does_not_crawl(audi):
    """Measured: slowest 4.10 m/s (3.45 before the shared steer's proximal term; 3.02 is 0.75 of the centerline's ice limit); 2.11 m/s, a strict
    xfail, before the speed offset and the held slacks."""
    assert audi["min_speed_mps"] >= 0.75 * CENTERLINE_LIMIT


def test_ice_turn_with_speed_planning_slows_only_for_the_ice(runs):
    """ice_turn with longitudinal = true. Measured: on the road, slowest 3.60 m/s (was 1.17 m/s,
    37.9 s), 26.2 s."""
    m = runs["ice_turn"].metrics
    assert m["completed"]
    assert m["max_edge_excess_m"] <= 0.0
    assert m["min_speed_mps"] >= 0.75 * CENTERLINE_LIMIT
