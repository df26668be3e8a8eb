"""Constructors of the public API reject bad numbers with a ValueError naming field and value."""

from __future__ import annotations

import math

import pytest

from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.config.sim import SimConfig
from cmpc.physics.speed import ConstantSpeed
from cmpc.checks import check_int, check_real


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: ConstantSpeed(True), r"ConstantSpeed\.ux must be a number, got True"),
        (lambda: ConstantSpeed(0.0), r"ConstantSpeed\.ux must be > 0 m/s, got 0"),
        (lambda: ConstantSpeed(math.inf), r"ConstantSpeed\.ux must be finite"),
        (lambda: Contingency(mu=True), r"Contingency\.mu must be a number, got True"),
        (lambda: Contingency(mu=2.5), r"Contingency\.mu must be in \(0, 2\], got 2\.5"),
        (lambda: ControllerConfig(nominal_mu=-0.3), r"ControllerConfig\.nominal_mu must be in \(0, 2\], got -0\.3"),
        (lambda: ControllerConfig(band_fraction="a"), r"ControllerConfig\.band_fraction must be a number, got 'a'"),
        (lambda: ControllerConfig(band_fraction=1.0), r"ControllerConfig\.band_fraction must be in \[0\.5, 1\), got 1"),
        (lambda: ControllerConfig(control_period=0.0), r"ControllerConfig\.control_period must be in \(0, 1\] s, got 0"),
        (lambda: ControllerConfig(init_iterations=True), r"ControllerConfig\.init_iterations must be an integer, got True"),
        (lambda: ControllerConfig(max_consecutive_failures=0), r"max_consecutive_failures must be an integer >= 1, got 0"),
        (lambda: SimConfig(dt_plant=math.nan), r"SimConfig\.dt_plant must be finite, got nan"),
        (lambda: SimConfig(dt_plant=0.05), r"SimConfig\.dt_plant must be in \(0, 0\.01\] s, got 0\.05"),
        (lambda: SimConfig(t_max=-1.0), r"SimConfig\.t_max must be > 0 s, got -1"),
        (lambda: SimConfig(plan_every=True), r"SimConfig\.plan_every must be an integer, got True"),
        (lambda: SimConfig(e0="1"), r"SimConfig\.e0 must be a number"),
    ],
)
def test_bad_numbers_are_rejected_at_construction(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_valid_numbers_are_stored_as_floats():
    import numpy as np

    assert type(ConstantSpeed(np.float32(5.0)).ux) is float
    assert Contingency(mu=np.int64(1)).mu == 1.0
    assert check_real("X", "y", 3, ge=3) == 3.0
    assert check_int("X", "n", np.int64(4), ge=0) == 4
