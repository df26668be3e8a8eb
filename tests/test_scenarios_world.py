"""Scenario files with the longitudinal MPC's pieces: contingencies as tables (friction, pop-out,
lead braking), speed planning, pedestrians and the lead; round trips, errors, the new built-ins,
``cmpc scenarios show`` and ``cmpc run --set``."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from cmpc import scenarios
from cmpc.cli import main
from cmpc.cli.common import UsageError, _load_scenario
from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.config.longitudinal import LeadBraking, LongitudinalConfig, PopOut
from cmpc.mpc.longitudinal.obstacle_rows import stopping_distance
from cmpc.physics.road import EdgeOverride
from cmpc.physics.vehicle import GRAVITY, VehicleParams
from cmpc.scenarios import ScenarioError

HEAD = """\
name = "t"
[road]
segments = [{straight = 100.0}]
left_edge = 3.0
right_edge = -3.0
[surface]
mu = 0.9
[speed]
ux = 10.0
"""

WORLD = HEAD + """\
[controller]
nominal_mu = 0.9
longitudinal = true
contingency_probability = [0.2, 0.1, 0.05]
[controller.speed_planning]
brake_front_fraction = 0.7
jerk_max = 8.0
[[controller.contingencies]]
name = "pedestrian"
mu = 0.9
kind = "pop_out"
s_start = 40.0
s_end = 41.0
e_min = -3.3
e_max = 0.0
t_active = 1.0
clearance = 0.4
[[controller.contingencies.edge_overrides]]
s_start = 30.0
s_end = 50.0
left = 2.0
[[controller.contingencies]]
name = "lead"
mu = 0.5
kind = "lead_brakes"
decel = 7.0
[[controller.contingencies]]
mu = 0.25
[plant]
friction_circle = true
[[pedestrians]]
s = 40.5
e_start = -4.0
e_end = 4.0
t_cross = 2.0
speed = 2.5
[[pedestrians]]
s = 70.0
e_start = 3.5
e_end = -3.5
[lead]
gap0 = 20.0
ux0 = 8.0
t_brake = 3.0
length = 4.0
"""


def _fails(text: str, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        scenarios.loads(text, source="my.toml")


def test_every_new_piece_reaches_its_dataclass():
    sc = scenarios.loads(WORLD)
    c = sc.controller
    assert c.longitudinal and c.speed_planning == LongitudinalConfig(brake_front_fraction=0.7, jerk_max=8.0)
    pop, lead, ice = c.contingencies
    assert pop.kind == "pop_out" and pop.name == "pedestrian"
    assert pop.pop_out == PopOut(40.0, 41.0, -3.3, 0.0, t_active=1.0, clearance=0.4)
    assert pop.edges.overrides == (EdgeOverride(30.0, 50.0, left=2.0),)
    assert lead.kind == "lead_brakes" and lead.lead_brakes == LeadBraking(7.0) and lead.mu == 0.5
    assert ice.kind == "friction" and ice.edges is None and ice.name == ""
    assert c.contingency_probability == (0.2, 0.1, 0.05)
    assert sc.pedestrians == (Pedestrian(40.5, -4.0, 4.0, speed=2.5, t_cross=2.0), Pedestrian(70.0, 3.5, -3.5))
    assert sc.lead == LeadVehicle(20.0, 8.0, t_brake=3.0, length=4.0)


MOVING = WORLD.replace("clearance = 0.4\n", 'clearance = 0.4\nspeed = 1.5\nfrom_side = "left"\n', 1)


def test_a_pop_out_that_enters_at_a_speed():
    pop = scenarios.loads(MOVING).controller.contingencies[0].pop_out
    assert pop == PopOut(40.0, 41.0, -3.3, 0.0, t_active=1.0, clearance=0.4, speed=1.5, from_side="left")
    text = scenarios.dumps(scenarios.loads(MOVING))
    assert "speed = 1.5" in text and 'from_side = "left"' in text
    assert "from_side" not in scenarios.dumps(scenarios.loads(WORLD))  # the defaults are not written


@pytest.mark.parametrize("text", [WORLD, MOVING, HEAD + "[controller]\nnominal_mu = 0.9\ncontingency_mu = []\n"])
def test_round_trips(text):
    sc = scenarios.loads(text)
    again = scenarios.loads(scenarios.dumps(sc), source="dumped.toml")
    assert again == sc


def test_friction_tables_load_as_the_compact_form_and_are_written_compact():
    tables = HEAD + """[controller]\nnominal_mu = 0.25
[[controller.contingencies]]\nname = "ice"\nmu = 0.1
[[controller.contingencies.edge_overrides]]\ns_start = 10.0\ns_end = 20.0\nright = -2.0
"""
    compact = HEAD + """[controller]\nnominal_mu = 0.25\ncontingency_mu = [0.1]\ncontingency_names = ["ice"]
[[controller.contingency_edges]]\nindex = 0\ns_start = 10.0\ns_end = 20.0\nright = -2.0
"""
    assert scenarios.loads(tables) == scenarios.loads(compact)
    text = scenarios.dumps(scenarios.loads(tables))
    assert "contingency_mu = [0.1]" in text and "[[controller.contingencies]]" not in text


def test_the_builtins_still_write_the_compact_form():
    assert "contingency_mu = [0.1]" in scenarios.dumps(scenarios.load("ice_turn"))


WORLD_BAD = [
    ("both-forms", WORLD.replace("longitudinal = true", "longitudinal = true\ncontingency_mu = [0.1]"),
     r"my\.toml: controller\.contingency_mu: give the contingencies either as \[\[controller\.contingencies\]\] "
     r"tables or as contingency_mu"),
    ("both-forms-names", WORLD.replace("longitudinal = true", 'longitudinal = true\ncontingency_names = ["a"]'),
     r"controller\.contingency_names: give the contingencies either"),
    ("no-form", HEAD + "[controller]\nnominal_mu = 0.9\n",
     r"my\.toml: controller\.contingency_mu: missing required key \(or give the contingencies as "
     r"\[\[controller\.contingencies\]\] tables\)"),
    ("kind-typo", WORLD.replace('kind = "pop_out"', 'kind = "popout"'),
     r"controller\.contingencies\[0\]\.kind: must be one of 'friction', 'pop_out', 'lead_brakes', "
     r"got \"popout\"; did you mean 'pop_out'\?"),
    ("kind-keys", WORLD.replace('kind = "lead_brakes"', 'kind = "friction"'),
     r"controller\.contingencies\[1\]\.decel: not a key of a friction contingency \(a key of "
     r"kind = \"lead_brakes\""),
    ("pop-out-missing", WORLD.replace("s_end = 41.0\n", ""),
     r"controller\.contingencies\[0\]\.s_end: missing required key"),
    ("pop-out-order", WORLD.replace("s_end = 41.0", "s_end = 39.0"),
     r"my\.toml: controller\.contingencies\[0\]: PopOut needs s_start < s_end, got 40 and 39"),
    ("pop-out-clearance", WORLD.replace("clearance = 0.4", "clearance = -1.0"),
     r"controller\.contingencies\[0\]\.clearance: must be in \[0, 10\] m"),
    ("pop-out-clearance-huge", WORLD.replace("clearance = 0.4", "clearance = 1e6"),
     r"controller\.contingencies\[0\]\.clearance: must be in \[0, 10\] m"),
    ("pop-out-speed", MOVING.replace("speed = 1.5", "speed = 0.0"),
     r"controller\.contingencies\[0\]\.speed: must be > 0 m/s, got 0"),
    ("pop-out-side", MOVING.replace('from_side = "left"', 'from_side = "top"'),
     r"controller\.contingencies\[0\]\.from_side: must be 'right' or 'left', got 'top'"),
    ("lead-decel", WORLD.replace("decel = 7.0", "decel = 0.0"),
     r"controller\.contingencies\[1\]\.decel: must be > 0"),
    ("contingency-mu", WORLD.replace("mu = 0.5", "mu = 3.0"), r"controller\.contingencies\[1\]\.mu: must be in \(0, 2\]"),
    ("unknown-key", WORLD.replace("kind = \"lead_brakes\"", "kind = \"lead_brakes\"\ndecell = 1.0"),
     r"controller\.contingencies\[1\]\.decell: unknown key; did you mean 'decel'\?"),
    ("obstacle-needs-longitudinal", WORLD.replace("longitudinal = true", "longitudinal = false"),
     r"controller\.contingencies\[0\]\.kind: a pop_out contingency needs the longitudinal MPC: set "
     r"\[controller\] longitudinal = true"),
    ("longitudinal-needs-circle", WORLD.replace("friction_circle = true", "friction_circle = false"),
     r"my\.toml: plant\.friction_circle: must be true with controller\.longitudinal = true"),
    ("speed-planning", WORLD.replace("brake_front_fraction = 0.7", "brake_front_fraction = 1.5"),
     r"controller\.speed_planning\.brake_front_fraction: must be in \[0, 1\]"),
    ("speed-planning-key", WORLD.replace("jerk_max = 8.0", "jerk_maxx = 8.0"),
     r"controller\.speed_planning\.jerk_maxx: unknown key; did you mean 'jerk_max'\?"),
    ("probability-count", WORLD.replace("[0.2, 0.1, 0.05]", "[0.2]"),
     r"controller\.contingency_probability: must have one entry per contingency \(3\), got 1"),
    ("edge-override", WORLD.replace("left = 2.0", "left = -4.0"),
     r"controller\.contingencies\[0\]\.edge_overrides\[0\]: makes the edges of contingency 0 cross"),
    ("pedestrian-missing", WORLD.replace("e_end = 4.0\n", ""), r"pedestrians\[0\]\.e_end: missing required key"),
    ("pedestrian-speed", WORLD.replace("speed = 2.5", "speed = 0.0"), r"my\.toml: pedestrians\[0\]\.speed: must be > 0"),
    ("pedestrian-same-e", WORLD.replace("e_end = -3.5", "e_end = 3.5"),
     r"my\.toml: pedestrians\[1\]: Pedestrian needs e_start != e_end, got 3.5 for both"),
    ("pedestrian-t", WORLD.replace("t_cross = 2.0", "t_cross = -1.0"), r"pedestrians\[0\]\.t_cross: must be >= 0"),
    ("pedestrian-type", WORLD.replace("s = 40.5", 's = "near"'), r"pedestrians\[0\]\.s: must be a number, got \"near\""),
    ("pedestrian-key", WORLD.replace("s = 70.0", "s = 70.0\nwidth = 1.0"), r"pedestrians\[1\]\.width: unknown key"),
    ("pedestrians-table", HEAD + "[controller]\nnominal_mu = 0.9\ncontingency_mu = []\n[pedestrians]\ns = 1.0\n",
     r"my\.toml: pedestrians: must be an array of tables \(write \[\[pedestrians\]\]\)"),
    ("lead-missing", WORLD.replace("ux0 = 8.0\n", ""), r"my\.toml: lead\.ux0: missing required key"),
    ("lead-gap", WORLD.replace("gap0 = 20.0", "gap0 = 0.0"), r"my\.toml: lead\.gap0: must be > 0"),
    ("lead-key", WORLD.replace("length = 4.0", "lenght = 4.0"), r"lead\.lenght: unknown key; did you mean 'length'\?"),
]


@pytest.mark.parametrize("text, match", [c[1:] for c in WORLD_BAD], ids=[c[0] for c in WORLD_BAD])
def test_bad_input_names_file_key_and_reason(text, match):
    _fails(text, match)


# --------------------------------------------------------------------------------------------
# the built-ins


NEW = ("ice_turn_fast", "pedestrian_crossing", "pedestrian_stays", "lead_brakes")


def test_the_new_builtins_exist_and_are_longitudinal_with_the_friction_circle():
    names = scenarios.builtin_names()
    for name in NEW:
        assert name in names
        sc = scenarios.load(name)
        assert sc.controller.longitudinal and sc.plant.friction_circle
        assert tomllib.loads(scenarios.builtin_text(name))["description"]
    kinds = {n: [c.kind for c in scenarios.load(n).controller.contingencies] for n in NEW}
    assert kinds == {"ice_turn_fast": ["friction"], "pedestrian_crossing": ["pop_out"],
                     "pedestrian_stays": ["pop_out"], "lead_brakes": ["lead_brakes"]}


def test_ice_turn_fast_is_the_iced_turn_faster_than_ice_allows_on_any_line():
    fast, ice = scenarios.load("ice_turn_fast"), scenarios.load("ice_turn")
    assert fast.road == ice.road and fast.controller.contingencies == ice.controller.contingencies
    w = 3.0 - VehicleParams().width / 2
    rho = 16.5 + 5.83 * w  # docs/design.md: the widest line through the 90 deg turn
    v = float(fast.speed.ux)
    assert v**2 / rho > 0.10 * GRAVITY  # no line on ice ...
    assert v**2 / rho < 0.25 * GRAVITY  # ... while snow holds the widest one


def test_pedestrian_crossing_steps_in_too_late_to_stop_or_pass_ahead():
    sc = scenarios.load("pedestrian_crossing")
    (p,) = sc.pedestrians
    v = float(sc.speed.ux)
    sp = sc.controller.speed_planning
    params = VehicleParams()
    front, rear = params.a + 0.9, params.b + 0.9
    gap = (p.s - p.size / 2) - (front + v * p.t_cross)  # front bumper to the footprint at t_cross
    assert 0 < gap < stopping_distance(v, sp.brake_accel_max, sp.jerk_max)  # the file's 9.61 < 10.04 m
    # Passing ahead: the body right of the leading edge by the clearance, the CG at most at the
    # edge less half the width; the rear bumper past the footprint even at the drive limit.
    lead_edge = p.e_start + p.size / 2
    band = (3.0 - params.width / 2) - params.width / 2 - sp.obstacle_clearance
    reached = (band - lead_edge) / p.speed
    travel = gap + p.size + front + rear
    passed = (-v + np.sqrt(v * v + 2 * sp.drive_accel_max * travel)) / sp.drive_accel_max
    assert reached == pytest.approx(1.23, abs=0.01) and passed > reached
    pop = sc.controller.contingencies[0].pop_out
    assert (pop.s_start, pop.s_end) == (p.s - p.size / 2, p.s + p.size / 2)
    # The whole crossing, entered from the right at the pedestrian's speed from its leading edge.
    assert pop.e_min == pytest.approx(lead_edge) and pop.e_max == pytest.approx(p.e_end + p.size / 2)
    assert pop.speed == p.speed and pop.from_side == "right"
    stays = scenarios.load("pedestrian_stays")
    assert stays.pedestrians[0].t_cross is None
    assert stays.road == sc.road and stays.controller == sc.controller


def test_lead_brakes_starts_closer_than_the_gap_braking_needs():
    sc = scenarios.load("lead_brakes")
    lead, mu, v = sc.lead, sc.road.surface.mu, float(sc.speed.ux)
    assert lead.ux0 == v and lead.decel == pytest.approx(mu * GRAVITY, abs=0.01)
    p = VehicleParams()
    f = sc.controller.speed_planning.brake_front_fraction
    ego_decel = mu * GRAVITY * (p.b / p.wheelbase) / f  # the front axle's friction limits it
    ramp = v * (ego_decel / sc.controller.speed_planning.jerk_max) / 2  # reaching full braking
    needed = v**2 / (2 * ego_decel) - v**2 / (2 * lead.decel) + ramp + sc.controller.contingencies[0].lead_brakes.gap
    assert needed == pytest.approx(6.1, abs=0.05)  # the file's arithmetic
    assert lead.gap0 < needed


@pytest.mark.parametrize("name", scenarios.builtin_names())
def test_scenarios_show_prints_text_that_loads_to_the_same_scenario(name, capsys):
    assert main(["scenarios", "show", name]) == 0
    shown = capsys.readouterr().out
    assert shown == scenarios.builtin_text(name)
    assert scenarios.loads(shown) == scenarios.load(name)
    assert main(["scenarios", "show", name, "--as-read"]) == 0
    assert scenarios.loads(capsys.readouterr().out) == scenarios.load(name)


def test_scenarios_show_of_a_file_prints_it_as_read(tmp_path, capsys):
    path = tmp_path / "w.toml"
    path.write_text(WORLD)
    assert main(["scenarios", "show", str(path)]) == 0
    assert scenarios.loads(capsys.readouterr().out) == scenarios.load(path)


def test_scenarios_lists_the_new_builtins_and_how_to_show_them(capsys):
    assert main(["scenarios"]) == 0 and main(["scenarios", "list"]) == 0
    out = capsys.readouterr().out
    for name in NEW:
        assert name in out
    assert "cmpc scenarios show NAME" in out and "1 pedestrian" in out and "a lead car" in out


def test_scenarios_show_needs_a_name_and_refuses_unknown_actions(capsys):
    assert main(["scenarios", "show"]) == 2
    assert main(["scenarios", "shwo"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main(["scenarios", "show", "no_such_one"]) == 2


# --------------------------------------------------------------------------------------------
# cmpc run --set


def test_set_makes_the_steering_only_variant_of_ice_turn_fast():
    base = scenarios.load("ice_turn_fast")
    variant = _load_scenario("ice_turn_fast", overrides=["controller.longitudinal=false"])
    assert not variant.controller.longitudinal
    assert variant.road == base.road and variant.speed == base.speed and variant.plant == base.plant
    assert variant.controller.contingencies == base.controller.contingencies


def test_set_takes_key_paths_and_toml_values(tmp_path):
    sc = _load_scenario("ice_turn", overrides=["surface.patches[0].mu=0.12", "speed.ux=4", 'name="x"',
                                               "controller.contingency_mu=[0.1, 0.2]",
                                               'controller.contingency_names=["a", "b"]'])
    assert sc.road.surface.patches[0].mu == 0.12 and float(sc.speed.ux) == 4.0 and sc.name == "x"
    assert [c.mu for c in sc.controller.contingencies] == [0.1, 0.2]
    path = tmp_path / "w.toml"
    path.write_text(WORLD)
    assert _load_scenario(str(path), overrides=["lead.t_brake=5.0"]).lead.t_brake == 5.0


@pytest.mark.parametrize(
    "item, match",
    [
        ("controller.longitudinal", r"--set needs KEY=VALUE"),
        ("controller.longitudinal=flase", r"'flase' is not a TOML value"),
        ("a..b=1", r"not a key path"),
        ("surface.patches[4].mu=0.1", r"surface\.patches has 1 entries in the base scenario, no \[4\]"),
        ("controller.longitudinl=true", r"controller\.longitudinl: unknown key; did you mean 'longitudinal'\?"),
        ("controller.longitudinal=true", r"\(with --set controller\.longitudinal=true\): plant\.friction_circle"),
    ],
)
def test_set_refuses_bad_items_with_a_clear_message(item, match):
    with pytest.raises(UsageError, match=match):
        _load_scenario("ice_turn", overrides=[item])


def test_set_on_a_commonroad_file_or_a_missing_one_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError, match="convert the CommonRoad file first"):
        _load_scenario(str(tmp_path / "a.xml"), overrides=["speed.ux=3"])
    with pytest.raises(UsageError, match="no such"):
        _load_scenario("ice_trun", overrides=["speed.ux=3"])


def test_cmpc_run_with_set_runs_the_variant(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "ice_turn_fast", "--set", "controller.longitudinal=false", "--set", "simulation.t_max=0.2",
            "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    assert (out / "metrics.json").is_file()
    assert "ice_turn_fast/cmpc" in capsys.readouterr().out
