"""The [faults] table of scenario files."""

from __future__ import annotations

import pytest

from cmpc.scenarios import ScenarioError, dumps, loads

BASE = """
name = "f"
[road]
segments = [{straight = 10.0}]
left_edge = 3.0
right_edge = -3.0
[surface]
mu = 0.25
[speed]
ux = 5.0
[controller]
nominal_mu = 0.25
contingency_mu = []
"""


def test_no_faults_table_means_no_faults():
    assert not loads(BASE).faults.active


def test_faults_table_maps_onto_fault_config():
    sc = loads(BASE + """
[faults]
nan_steps = [3, 4]
solver_fail_steps = [7]
iteration_cap = 2
iteration_cap_steps = [9]
jump_steps = [5]
jump = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]
noise_std = [0.0, 0.01, 0.0, 0.0, 0.0, 0.0]
seed = 3
actuator_delay = 0.04
friction_scale = 0.8
""")
    f = sc.faults
    assert f.nan_steps == (3, 4) and f.solver_fail_steps == (7,)
    assert f.iteration_cap == 2 and f.iteration_cap_steps == (9,)
    assert f.jump[1] == 0.5 and f.noise_std[1] == 0.01 and f.seed == 3
    assert f.actuator_delay == 0.04 and f.friction_scale == 0.8
    assert loads(dumps(sc)) == sc  # written back, the faults table is kept
    assert "[faults]" not in dumps(loads(BASE))  # and only when there are faults


@pytest.mark.parametrize(
    "body, match",
    [
        ("friction_scale = 3.0", r"f\.toml: faults\.friction_scale: .*\(0, 2\]"),
        ("friction_scal = 1.0", r"faults\.friction_scal: unknown key; did you mean 'friction_scale'"),
        ("noise_std = [0.0, 0.01]", r"faults\.noise_std: must have 6 entries"),
        ("nan_steps = [1.5]", r"faults\.nan_steps\[0\]: must be an integer"),
        ("seed = \"x\"", r"faults\.seed: must be an integer"),
        ("jump = [0, 0, 0, 0, 0, \"a\"]", r"faults\.jump\[5\]: must be a number"),
        ("iteration_cap_steps = [2]", r"f\.toml: faults: .*iteration_cap"),
    ],
)
def test_bad_faults_are_one_line_errors(body, match):
    with pytest.raises(ScenarioError, match=match):
        loads(BASE + "[faults]\n" + body + "\n", source="f.toml")
