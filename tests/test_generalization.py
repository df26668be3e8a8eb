"""The generalization suite's generator: the prepared-line rule, the documents, the sweep file."""

from __future__ import annotations

import math

import pytest

from cmpc.campaigns.sweep import SweepSpecError, expand, load_spec, loads_spec
from dataclasses import replace

from cmpc.physics.vehicle import GRAVITY, VehicleParams
from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import (
    DIRECTIONS,
    FRICTION_PAIRS,
    MIN_MARGIN,
    SPEEDS,
    VEHICLES,
    ci_subset,
    generalization_case,
    latin_square_cases,
    rate_limited_cg_limit,
    suite_cases,
    turn_geometry,
    vehicle_params,
)


def _rho(radius: float, w: float, angle_deg: float = 90.0) -> float:
    """The widest single arc, written from the geometry again (docs/design.md)."""
    c = math.cos(math.radians(angle_deg) / 2)
    return radius + w * (1 + c) / (1 - c)


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize("pair", list(FRICTION_PAIRS))
def test_rule_puts_dmpc_short_of_friction_and_leaves_a_line_with_margin(speed, pair):
    mu_c = FRICTION_PAIRS[pair][1]
    g = turn_geometry(speed, mu_c)
    need = speed**2 / (mu_c * GRAVITY)
    assert g.need == pytest.approx(need)
    assert need > 1.5 * g.radius  # the centerline needs far more than the patch gives
    assert need <= _rho(g.radius, g.cg_limit) / 1.1  # a prepared line with >= 10 % margin
    assert g.rho == pytest.approx(_rho(g.radius, g.cg_limit))
    # every case is the reference turn scaled: the same proportions
    assert g.cg_limit / g.radius == pytest.approx(2.1 / 16.5)


def test_rule_gives_back_the_reference_turn_at_its_own_speed_and_ice():
    g = turn_geometry(5.0, 0.10)
    assert g.need == pytest.approx(25.48, abs=0.01)  # docs/design.md: 25.5 of 28.7 m
    assert (g.radius, g.cg_limit) == (pytest.approx(16.5), pytest.approx(2.1))
    assert g.rho == pytest.approx(28.74, abs=0.01)
    doc = generalization_case("default", 5.0, "snow_ice", "left")
    assert doc["road"]["left_edge"] == pytest.approx(3.0)


def test_a_rate_limited_line_tends_to_the_single_arc_as_the_steer_rate_grows():
    g = turn_geometry(5.0, 0.10)  # the reference turn: R 16.5, w 2.1, rho 28.74
    fast = replace(VehicleParams(), delta_rate_max=1e4)
    assert rate_limited_cg_limit(fast, 5.0, 0.10, g.radius, g.rho) == pytest.approx(2.1, rel=1e-3)
    # a slower steer needs more width for the same line, a tighter line less
    widths = [rate_limited_cg_limit(replace(VehicleParams(), delta_rate_max=math.radians(r)), 5.0, 0.10,
                                    g.radius, g.rho) for r in (60.0, 20.0, 10.0, 5.0)]
    assert widths == sorted(widths) and widths[0] > 2.1
    assert rate_limited_cg_limit(VehicleParams(), 5.0, 0.10, g.radius, 0.9 * g.rho) < widths[1]


@pytest.mark.parametrize("angle", [45.0, 60.0, 110.0, 135.0, 160.0])
def test_other_angles_keep_the_radius_and_the_widest_lines_margin(angle):
    ref = turn_geometry(5.0, 0.10)
    g = turn_geometry(5.0, 0.10, angle_deg=angle)
    assert g.angle_deg == angle and g.radius == ref.radius  # DMPC's problem is the same
    assert g.rho == pytest.approx(_rho(g.radius, g.cg_limit, angle))
    assert g.margin == pytest.approx(ref.margin)  # the same 12.8 % margin
    assert (g.cg_limit > ref.cg_limit) == (angle > 90.0)  # larger turns need a wider road


@pytest.mark.parametrize("angle", [60.0, 135.0])
def test_a_rate_limited_line_of_another_angle_tends_to_its_single_arc(angle):
    g = turn_geometry(5.0, 0.10, angle_deg=angle)
    fast = replace(VehicleParams(), delta_rate_max=1e4)
    assert rate_limited_cg_limit(fast, 5.0, 0.10, g.radius, g.rho, angle) == pytest.approx(g.cg_limit, rel=1e-3)
    slow = replace(VehicleParams(), delta_rate_max=math.radians(10.0))
    assert rate_limited_cg_limit(slow, 5.0, 0.10, g.radius, g.rho, angle) > g.cg_limit


def test_a_case_of_another_angle_turns_that_much_with_room_for_its_line():
    right = generalization_case("default", 5.0, "snow_ice", "left")
    doc = generalization_case("default", 5.0, "snow_ice", "left", angle_deg=135.0)
    assert generalization_case("default", 5.0, "snow_ice", "left", angle_deg=90.0) == right
    assert doc["name"] == right["name"] + "-135deg" and "135 deg turn" in doc["description"]
    straight, arc, exit_ = doc["road"]["segments"]
    g = turn_geometry(5.0, 0.10, angle_deg=135.0)
    assert arc == {"arc_radius": pytest.approx(16.5), "angle_deg": 135.0}
    # the widest line leaves the outer edge (rho - R - w) tan(theta / 2) before the arc: the
    # straights grow by what that exceeds the 90 deg turn's lead (28.74 - 18.6 = 10.14 m)
    lead = (g.rho - g.radius - g.cg_limit) * math.tan(math.radians(135.0) / 2)
    assert straight["straight"] == pytest.approx(50.0 + lead - 10.14, abs=0.01)
    assert exit_["straight"] == pytest.approx(straight["straight"])
    patch = doc["surface"]["patches"][0]
    assert patch["s_end"] == pytest.approx(straight["straight"] + 16.5 * math.radians(135.0))
    sc = from_dict(doc)
    assert sc.road.path.length == pytest.approx(2 * straight["straight"] + 16.5 * math.radians(135.0))


@pytest.mark.parametrize("angle", [0.0, 180.0, -30.0, 200.0, float("nan"), True, "90"])
def test_angles_outside_a_single_turn_are_rejected(angle):
    with pytest.raises(ValueError, match="angle_deg must be"):
        generalization_case("default", 5.0, "snow_ice", "left", angle_deg=angle)


def test_only_cases_whose_rate_limited_line_lacks_the_margin_are_widened():
    widened = []
    for case in suite_cases():
        mu_c = FRICTION_PAIRS[case["pair"]][1]
        params = vehicle_params(case["vehicle"])
        scaled = turn_geometry(case["speed"], mu_c)
        g = turn_geometry(case["speed"], mu_c, params)
        assert g.radius == scaled.radius  # DMPC's problem is unchanged
        short = rate_limited_cg_limit(params, case["speed"], mu_c, g.radius, MIN_MARGIN * g.need) > scaled.cg_limit
        assert g.rate_widened == short
        if short:
            widened.append((case["vehicle"], case["speed"], case["pair"]))
            # widened to the rule's margin for the rate-limited line, beyond the 10 %
            assert g.cg_limit > scaled.cg_limit
            assert rate_limited_cg_limit(params, case["speed"], mu_c, g.radius, scaled.rho) \
                == pytest.approx(g.cg_limit)
            assert "widened for the steer rate" in generalization_case(**case)["description"]
        else:
            assert g.cg_limit == scaled.cg_limit
    # the R 3.7 m turns at 5 m/s on dry/wet: 20 deg/s of steer cannot ramp to the line in time
    assert sorted(set(widened)) == sorted((v, 5.0, "dry_wet") for v in VEHICLES)


def test_no_rate_limited_line_is_a_clear_error():
    slow = replace(VehicleParams(), delta_rate_max=math.radians(0.5))
    with pytest.raises(ValueError, match="no steer-rate-limited line"):
        turn_geometry(5.0, 0.45, slow)


@pytest.mark.parametrize("case", suite_cases(), ids=lambda c: "-".join(str(v) for v in c.values()))
def test_every_case_is_a_valid_scenario_with_the_patch_over_the_arc(case):
    doc = generalization_case(**case)
    sc = from_dict(doc)
    mu_n, mu_c = FRICTION_PAIRS[case["pair"]]
    g = turn_geometry(case["speed"], mu_c, vehicle_params(case["vehicle"]))
    arc = doc["road"]["segments"][1]
    assert abs(arc["arc_radius"]) == pytest.approx(g.radius)
    assert (arc["arc_radius"] > 0) == (case["direction"] == "left")
    assert doc["road"]["left_edge"] - 0.9 == pytest.approx(g.cg_limit)
    patch = sc.road.surface.patches[0]
    assert patch.mu == mu_c and sc.road.surface.mu == mu_n
    approach = doc["road"]["segments"][0]["straight"]
    assert approach == pytest.approx(50.0 * max(1.0, g.need / 25.484), rel=1e-4)
    assert patch.s_start == pytest.approx(approach - 2.0)
    assert patch.s_end == pytest.approx(approach + g.radius * math.pi / 2)
    assert doc["speed"]["ux"] == case["speed"]
    cfg = sc.controller_config("cmpc")
    assert cfg is not None


def test_vehicles_carry_their_published_parameters():
    sc = from_dict(generalization_case("audi_tts", 10.0, "wet_snow", "left"))
    assert sc.vehicle.mass == 1512.4 and sc.vehicle.cf == 160e3
    gti = from_dict(generalization_case("me227_gti", 10.0, "wet_snow", "right"))
    assert gti.vehicle.delta_max == pytest.approx(math.radians(30.0))
    assert from_dict(generalization_case("default", 5.0, "snow_ice", "left")).vehicle.mass == 1868.0


@pytest.mark.parametrize("subset", [ci_subset, latin_square_cases])
def test_subsets_cover_every_level_of_every_factor_and_are_deterministic(subset):
    sub = subset()
    assert sub == subset()
    full = suite_cases()
    assert len(full) == 54 and all(c in full for c in sub)
    for key, levels in (("vehicle", VEHICLES), ("speed", SPEEDS), ("pair", FRICTION_PAIRS),
                        ("direction", DIRECTIONS)):
        assert {c[key] for c in sub} == set(levels), key


def test_latin_square_lets_each_vehicle_meet_each_speed_and_pair():
    sub = latin_square_cases()
    assert len(sub) == 9
    for v in VEHICLES:
        assert {c["speed"] for c in sub if c["vehicle"] == v} == set(SPEEDS)
        assert {c["pair"] for c in sub if c["vehicle"] == v} == set(FRICTION_PAIRS)


@pytest.mark.parametrize("args, message", [
    (("audi", 10.0, "snow_ice", "left"), "unknown vehicle 'audi'"),
    (("default", 10.0, "slush", "left"), "unknown friction pair 'slush'"),
    (("default", 10.0, "snow_ice", "up"), "direction must be one of left, right"),
    (("default", -1.0, "snow_ice", "left"), "speed must be a finite number > 0"),
    (("default", float("nan"), "snow_ice", "left"), "speed must be a finite number > 0"),
    (("default", 10.0, (0.2, 0.3), "left"), "mu_contingency < mu_nominal"),
    (("default", 10.0, (0.2,), "left"), "a friction pair is a name or"),
    (("default", 3.0, (0.9, 0.8), "left"), "needs 63.8 deg of steer, more than the vehicle's 27.0 deg"),
])
def test_bad_inputs_are_rejected_clearly(args, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        generalization_case(*args)


def test_geometry_rejects_bad_friction():
    with pytest.raises(ValueError, match=r"mu_contingency must be in \(0, 2\]"):
        turn_geometry(10.0, 2.5)
    with pytest.raises(ValueError, match="mu_contingency must be a finite number > 0"):
        turn_geometry(10.0, True)


def test_builtin_sweep_expands_to_the_whole_suite():
    spec = load_spec("generalization")
    assert spec.generator == "generalization" and spec.n_trials == 108
    trials = expand(spec)
    assert [t.params for t in trials[::2]] == suite_cases()
    assert trials[0].doc == generalization_case(**suite_cases()[0])


def test_generator_sweep_applies_set_and_random_to_each_document(tmp_path):
    text = """generator = "generalization"
controllers = ["cmpc"]
[set]
"simulation.t_max" = 3.0
[grid]
vehicle = ["audi_tts"]
speed = [5.0, 10.0]
pair = ["snow_ice"]
direction = ["right"]
"""
    trials = expand(loads_spec(text, source=str(tmp_path / "g.toml")))
    assert [t.doc["speed"]["ux"] for t in trials] == [5.0, 10.0]
    assert all(t.doc["simulation"]["t_max"] == 3.0 for t in trials)


def test_generator_sweep_may_list_the_optional_angle(tmp_path):
    text = """generator = "generalization"
controllers = ["cmpc"]
[grid]
vehicle = ["default"]
speed = [5.0]
pair = ["snow_ice"]
direction = ["left"]
angle_deg = [60.0, 90.0, 135.0]
"""
    trials = expand(loads_spec(text, source=str(tmp_path / "a.toml")))
    assert [t.doc["road"]["segments"][1]["angle_deg"] for t in trials] == [60.0, 90.0, 135.0]
    assert trials[1].doc == generalization_case("default", 5.0, "snow_ice", "left")
    with pytest.raises(SweepSpecError, match="angle_deg must be in"):
        expand(loads_spec(text.replace("135.0]", "190.0]"), source=str(tmp_path / "b.toml")))


@pytest.mark.parametrize("text, message", [
    ('generator = "nope"\n[grid]\nvehicle = ["default"]', "generator: must be one of generalization"),
    ('generator = "generalization"\nbase = "ice_turn"', "give a base or a generator, not both"),
    ('generator = "generalization"\n[grid]\nvehicle = ["default"]', "missing: speed, pair, direction"),
    ('generator = "generalization"\n[grid]\nvehicle = ["default"]\nspeed = [5.0]\npair = ["snow_ice"]\n'
     'direction = ["left"]\n"speed.ux" = [1.0]', "is not an argument of the generator"),
    ('generator = "generalization"\n[grid]\nvehicle = ["default", "nope"]\nspeed = [5.0]\n'
     'pair = ["snow_ice"]\ndirection = ["left"]', "unknown vehicle 'nope'"),
])
def test_bad_generator_sweeps_are_rejected_clearly(tmp_path, text, message):
    with pytest.raises(SweepSpecError, match=message):
        expand(loads_spec(text, source=str(tmp_path / "g.toml")))


def test_cases_keep_the_paper_horizon():
    for c in suite_cases():
        assert "horizon" not in generalization_case(**c)["controller"]
