"""Tests of cmpc.scenarios: the built-in scenario files, the TOML schema and its error messages."""

import math
import re

import pytest

from cmpc import scenarios
from cmpc.config.controller import ControllerConfig, Linearization
from cmpc.config.controller import Hold, Horizon
from cmpc.config.controller import Weights
from cmpc.physics.path import Arc, Clothoid, Straight
from cmpc.scenarios.scenario import Scenario, reference_turn
from cmpc.config.sim import SimConfig
from cmpc.scenarios import ScenarioError
from cmpc.solvers import BackendSettings, available_backends
from cmpc.solvers.settings import default_settings
from cmpc.physics.vehicle import PlantOptions, VehicleParams

ARC_END = 50.0 + 16.5 * math.pi / 2  # [m] end of the reference arc

# The SPEC §7 example, verbatim (s_end rounded to 75.92 there).
SPEC_EXAMPLE = """\
name = "ice_turn"
[road]
segments = [{straight = 50.0}, {arc_radius = 16.5, angle_deg = 90.0}, {straight = 50.0}]
left_edge = 3.0            # e of the left road edge [m]; right_edge = -3.0 likewise
right_edge = -3.0
[surface]
mu = 0.25                  # everywhere, unless a patch covers the point
[[surface.patches]]        # any number; later patches win where they overlap
mu = 0.10
s_start = 48.0             # [m] along the path
s_end = 75.92
e_min = -5.0               # [m] lateral extent
e_max = 5.0
[speed]
ux = 5.0                   # constant target speed [m/s]
[controller]
nominal_mu = 0.25
contingency_mu = [0.10]    # one entry per contingency; empty list = DMPC
"""

# A valid document that the error cases below edit; written here, not read from the package.
BASE = """\
name = "test_turn"
description = "a test"

[road]
segments = [{straight = 50.0}, {arc_radius = 16.5, angle_deg = 90.0}, {straight = 50.0}]
left_edge = 3.0
right_edge = -3.0

[surface]
mu = 0.25

[[surface.patches]]
mu = 0.10
s_start = 48.0
s_end = 75.92
e_min = -5.0
e_max = 5.0

[speed]
ux = 5.0

[controller]
nominal_mu = 0.25
contingency_mu = [0.10]
"""

ROAD = BASE[BASE.index("[road]"): BASE.index("[surface]")]


def edit(*pairs: str, base: str = BASE) -> str:
    """``base`` with each ``old`` replaced by ``new`` (pairs given flat: old, new, old, new ...)."""
    text = base
    for old, new in zip(pairs[::2], pairs[1::2]):
        assert old in text, f"test bug: {old!r} not in the document"
        text = text.replace(old, new, 1)
    return text


def append(extra: str) -> str:
    return BASE + "\n" + extra + "\n"


def assert_same_scenario(a: Scenario, b: Scenario) -> None:
    """Field-by-field equality (Path has no __eq__; floats approx where they are computed)."""
    assert a.name == b.name
    sa, sb = a.road.path.segments, b.road.path.segments
    assert [type(s) for s in sa] == [type(s) for s in sb]
    for x, y in zip(sa, sb):
        assert x.length == pytest.approx(y.length, rel=1e-12)
        assert x.kappa_start == pytest.approx(y.kappa_start, rel=1e-12)
        assert x.kappa_end == pytest.approx(y.kappa_end, rel=1e-12)
        if isinstance(x, Arc):
            assert (x.radius, x.angle) == pytest.approx((y.radius, y.angle), rel=1e-12)
    pa, pb = a.road.path, b.road.path
    assert (pa.x0, pa.y0, pa.heading0) == pytest.approx((pb.x0, pb.y0, pb.heading0), abs=1e-12)
    assert a.road.edges == b.road.edges
    assert a.road.surface.mu == b.road.surface.mu
    assert len(a.road.surface.patches) == len(b.road.surface.patches)
    for p, q in zip(a.road.surface.patches, b.road.surface.patches):
        assert (p.mu, p.s_start, p.s_end, p.e_min, p.e_max) == pytest.approx(
            (q.mu, q.s_start, q.s_end, q.e_min, q.e_max), rel=1e-12
        )
    assert float(a.speed.ux) == pytest.approx(float(b.speed.ux))
    ca, cb = a.controller, b.controller
    assert ca.nominal_mu == pytest.approx(cb.nominal_mu)
    assert [c.mu for c in ca.contingencies] == pytest.approx([c.mu for c in cb.contingencies])
    assert [c.name for c in ca.contingencies] == [c.name for c in cb.contingencies]
    assert [c.edges for c in ca.contingencies] == [c.edges for c in cb.contingencies]
    for f in ("horizon", "weights", "backend", "backend_settings", "control_period", "band_fraction",
              "linearization", "init_iterations", "max_consecutive_failures", "friction_circle",
              "small_angle_kinematics"):
        assert getattr(ca, f) == getattr(cb, f), f
    va, vb = a.vehicle, b.vehicle
    for f in VehicleParams.__dataclass_fields__:
        assert getattr(va, f) == pytest.approx(getattr(vb, f), rel=1e-12), f
    assert a.plant == b.plant
    assert a.sim == b.sim


def bad(text: str, message: str, source: str = "my.toml") -> ScenarioError:
    """``loads(text)`` must raise ScenarioError whose message starts with ``message`` (literal)."""
    with pytest.raises(ScenarioError, match="^" + re.escape(message)) as info:
        scenarios.loads(text, source=source)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1, msg
    assert info.value.__suppress_context__ or info.value.__context__ is None
    return info.value


# --------------------------------------------------------------------------------------------
# built-ins


def test_builtin_names_are_sorted_and_include_the_reference_scenarios():
    names = scenarios.builtin_names()
    assert names == sorted(names)
    assert {"snow_turn", "ice_turn"} <= set(names)


def test_builtin_path_is_the_shipped_toml_file():
    for name in scenarios.builtin_names():
        p = scenarios.builtin_path(name)
        assert p.is_file() and p.suffix == ".toml" and p.stem == name


@pytest.mark.parametrize("ice", [False, True])
def test_builtin_equals_reference_turn(ice):
    name = "ice_turn" if ice else "snow_turn"
    loaded = scenarios.load(name)
    ref = reference_turn(ice=ice)
    assert_same_scenario(loaded, ref)
    # The data classes of the road are frozen dataclasses: exact equality where defined.
    assert loaded.road.path.segments == ref.road.path.segments
    assert loaded.road.surface == ref.road.surface
    assert loaded.controller == ref.controller


def test_ice_patch_is_the_spec_patch():
    (patch,) = scenarios.load("ice_turn").road.surface.patches
    assert patch.mu == 0.10
    assert patch.s_start == 48.0
    assert patch.s_end == pytest.approx(ARC_END, abs=1e-12)
    assert (patch.e_min, patch.e_max) == (-5.0, 5.0)
    assert scenarios.load("snow_turn").road.surface.patches == ()


def test_load_by_path_str_and_pathlike(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(BASE, encoding="utf-8")
    a = scenarios.load(f)
    b = scenarios.load(str(f))
    assert a.name == b.name == "test_turn"
    assert_same_scenario(a, b)


def test_load_builtin_file_by_its_path():
    assert_same_scenario(scenarios.load(scenarios.builtin_path("ice_turn")), reference_turn(ice=True))


def test_spec_example_loads_as_written():
    sc = scenarios.loads(SPEC_EXAMPLE)
    ref = reference_turn(ice=True)
    assert sc.road.path.segments == ref.road.path.segments
    assert sc.road.edges == ref.road.edges
    assert sc.road.surface.patches[0].s_end == pytest.approx(ARC_END, abs=0.01)
    assert [c.mu for c in sc.controller.contingencies] == [0.10]
    assert sc.controller_config("dmpc").contingencies == ()


def test_empty_contingency_list_is_dmpc_only():
    sc = scenarios.loads(edit("contingency_mu = [0.10]", "contingency_mu = []"))
    assert sc.controller.kind == "dmpc"


# --------------------------------------------------------------------------------------------
# optional tables


FULL = (BASE + """
contingency_names = ["ice", "obstacle"]
backend = "clarabel"
control_period = 0.02
band_fraction = 0.9
linearization = "mid"
init_iterations = 3

[controller.weights]
q_e = 2.0
w_env = 400

[controller.horizon]
n_short = 5
dt_short = 0.02
n_long = 20
dt_long = 0.25

[controller.backend_settings]
max_iter = 100

[[controller.contingency_edges]]
index = 1
s_start = 60.0
s_end = inf
left = 1.0

[vehicle]
mass = 1500
delta_max_deg = 25.0
delta_rate_max = 0.5

[plant]
sliding_ratio = 0.9
friction_circle = true

[simulation]
dt_plant = 0.001
t_max = 40.0
e0 = 0.5
plan_every = 0
""").replace("contingency_mu = [0.10]", "contingency_mu = [0.10, 0.25]")


def test_every_optional_table_reaches_its_dataclass():
    sc = scenarios.loads(FULL)
    c = sc.controller
    assert [x.name for x in c.contingencies] == ["ice", "obstacle"]
    assert c.backend == "clarabel"
    assert c.band_fraction == 0.9 and c.linearization is Linearization.MID and c.init_iterations == 3
    assert c.weights == Weights(q_e=2.0, w_env=400.0)
    assert c.horizon == Horizon.two_rate(5, 0.02, 20, 0.25)
    assert c.horizon.holds[-1] is Hold.FOH
    assert c.backend_settings.max_iter == 100
    assert c.contingencies[0].edges is None
    obstacle = c.contingencies[1].edges
    assert float(obstacle.left_at(70.0)) == 1.0 and float(obstacle.left_at(10.0)) == 3.0
    assert sc.road.edges.overrides == ()  # the obstacle narrows the contingency's road only
    assert sc.vehicle.mass == 1500.0
    assert sc.vehicle.delta_max == pytest.approx(math.radians(25.0))
    assert sc.vehicle.delta_rate_max == 0.5
    assert sc.plant == PlantOptions(sliding_ratio=0.9, friction_circle=True)
    assert sc.sim == SimConfig(dt_plant=0.001, t_max=40.0, e0=0.5, plan_every=0)


GEOMETRY = edit(
    "segments = [{straight = 50.0}, {arc_radius = 16.5, angle_deg = 90.0}, {straight = 50.0}]",
    "segments = [{straight = 20.0}, {clothoid = 10.0, kappa_start = 0.0, kappa_end = -0.05},\n"
    "            {arc_radius = -20.0, angle = 0.5}, {clothoid = 10.0, kappa_start = -0.05, kappa_end = 0.0}]\n"
    "x0 = 1.0\ny0 = 2.0\nheading0_deg = 90.0",
    "right_edge = -3.0",
    "right_edge = -3.0\n\n[[road.edge_overrides]]\ns_start = -inf\ns_end = 15.0\nright = -1.0",
)


def test_geometry_extras():
    text = GEOMETRY
    sc = scenarios.loads(text)
    segs = sc.road.path.segments
    assert isinstance(segs[1], Clothoid) and isinstance(segs[2], Arc) and segs[2].radius == -20.0
    assert segs[2].angle == 0.5
    assert sc.road.path.heading0 == pytest.approx(math.pi / 2)
    assert float(sc.road.edges.right_at(12.0)) == -1.0


@pytest.mark.parametrize("text", [BASE, FULL, SPEC_EXAMPLE, GEOMETRY])
def test_dumps_round_trip(text):
    sc = scenarios.loads(text)
    again = scenarios.loads(scenarios.dumps(sc), source="dumped.toml")
    assert_same_scenario(sc, again)
    assert again.controller == sc.controller


def test_dumps_round_trip_of_builtins_and_variants():
    for sc in (reference_turn(ice=True), reference_turn(ice=False, radius=15.0, speed=5.25)):
        assert_same_scenario(scenarios.loads(scenarios.dumps(sc)), sc)


def _with_backend(backend: str, settings: str = "") -> str:
    text = BASE.replace("[controller]\n", f'[controller]\nbackend = "{backend}"\n', 1)
    return text + (f"\n[controller.backend_settings]\n{settings}\n" if settings else "")


@pytest.mark.skipif("osqp" not in available_backends(), reason="OSQP is not installed")
def test_a_backend_brings_its_own_settings_and_a_file_replaces_only_the_keys_it_gives():
    """OSQP's 20000 iterations at 1e-7 where the interior-point backends take 200 (with 200 every
    OSQP solve of the closed loop failed); a key in [controller.backend_settings] replaces that
    one, the others stay the backend's; the written file reads back the same settings, also a
    value equal to another backend's default."""
    assert ControllerConfig(backend="osqp").backend_settings == default_settings("osqp")
    assert default_settings("osqp").max_iter == 20000 and default_settings("osqp").eps_abs == 1e-7
    assert ControllerConfig().backend_settings == BackendSettings()
    sc = scenarios.loads(_with_backend("osqp"))
    assert sc.controller.backend_settings == default_settings("osqp")
    sc = scenarios.loads(_with_backend("osqp", "max_iter = 200"))
    assert sc.controller.backend_settings == BackendSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=200)
    for text in (_with_backend("osqp"), _with_backend("osqp", "max_iter = 200"), _with_backend("piqp", "max_iter = 50")):
        sc = scenarios.loads(text)
        assert scenarios.loads(scenarios.dumps(sc)).controller.backend_settings == sc.controller.backend_settings
    with pytest.raises(ValueError, match="backend_settings must be a BackendSettings or None"):
        ControllerConfig(backend_settings={"max_iter": 5})


# --------------------------------------------------------------------------------------------
# bad input: file name, key path and reason in one line

BAD = [
    # TOML syntax
    ("toml-syntax", edit("left_edge = 3.0", "left_edge = = 3.0"), "my.toml: line 6: invalid TOML ("),
    ("toml-unterminated", BASE + 'x = "abc', "my.toml: line 25: invalid TOML (Unterminated string"),
    ("toml-unclosed-array", BASE + "x = [1,\n\n", "my.toml: line 25: invalid TOML ("),
    ("toml-duplicate-table", BASE + "[speed]\nux = 4.0\n", "my.toml: line 25: invalid TOML ("),
    # top level
    ("missing-name", edit('name = "test_turn"\n', ""), "my.toml: name: missing required key"),
    ("empty-name", edit('name = "test_turn"', 'name = ""'), "my.toml: name: must be a non-empty string"),
    ("name-with-slash", edit('name = "test_turn"', 'name = "a/b"'), "my.toml: name: must not contain"),
    ("name-not-string", edit('name = "test_turn"', "name = 3"),
     "my.toml: name: must be a string, got 3 (integer)"),
    ("typo-top", edit('name = "test_turn"', 'nmae = "test_turn"'),
     "my.toml: nmae: unknown key; did you mean 'name'?"),
    ("unknown-top", edit('description = "a test"', 'description = "a test"\ncolour = 1'),
     "my.toml: colour: unknown key; expected one of: commonroad, controller, description"),
    ("description-type", edit('description = "a test"', "description = 1.0"),
     "my.toml: description: must be a string"),
    ("missing-road", edit("[road]", "[rood]"), "my.toml: rood: unknown key; did you mean 'road'?"),
    ("missing-speed", edit("[speed]\nux = 5.0\n", ""), "my.toml: speed: missing required table"),
    ("road-not-table", edit(ROAD, "road = 1\n"), "my.toml: road: must be a table, got 1 (integer)"),
    ("road-missing", edit(ROAD, ""), "my.toml: road: missing required table"),
    # road
    ("typo-segments", edit("segments =", "segmnts ="), "my.toml: road.segmnts: unknown key; did you mean 'segments'?"),
    ("empty-segments", edit("segments = [{straight = 50.0}, {arc_radius = 16.5, angle_deg = 90.0}, {straight = 50.0}]",
                            "segments = []"), "my.toml: road.segments: must contain at least one segment"),
    ("segments-not-array", edit("segments = [{straight = 50.0}, {arc_radius = 16.5, angle_deg = 90.0}, {straight = 50.0}]",
                                "segments = {straight = 50.0}"), "my.toml: road.segments: must be an array"),
    ("segment-not-table", edit("{straight = 50.0}, {arc", "50.0, {arc"), "my.toml: road.segments[0]: must be a table"),
    ("segment-no-kind", edit("{straight = 50.0}, {arc", "{length = 50.0}, {arc"),
     "my.toml: road.segments[0].length: unknown key; expected one of"),
    ("segment-two-kinds", edit("{straight = 50.0}, {arc", "{straight = 50.0, clothoid = 5.0}, {arc"),
     "my.toml: road.segments[0]: a segment is exactly one of"),
    ("segment-foreign-key", edit("{straight = 50.0}, {arc", "{straight = 50.0, angle_deg = 5.0}, {arc"),
     "my.toml: road.segments[0].angle_deg: not a key of a straight segment"),
    ("straight-string", edit("{straight = 50.0}, {arc", '{straight = "50"}, {arc'),
     'my.toml: road.segments[0].straight: must be a number, got "50" (string)'),
    ("straight-bool", edit("{straight = 50.0}, {arc", "{straight = true}, {arc"),
     "my.toml: road.segments[0].straight: must be a number, got true (boolean)"),
    ("straight-negative", edit("{straight = 50.0}, {arc", "{straight = -5.0}, {arc"),
     "my.toml: road.segments[0].straight: must be > 0 [m], got -5.0"),
    ("straight-inf", edit("{straight = 50.0}, {arc", "{straight = inf}, {arc"),
     "my.toml: road.segments[0].straight: must be finite, got inf"),
    ("straight-huge", edit("{straight = 50.0}, {arc", "{straight = 1e300}, {arc"),
     "my.toml: road.segments: the path is longer than the limit"),
    ("arc-zero-radius", edit("arc_radius = 16.5", "arc_radius = 0.0"),
     "my.toml: road.segments[1].arc_radius: must be nonzero"),
    ("arc-negative-angle", edit("angle_deg = 90.0", "angle_deg = -90.0"),
     "my.toml: road.segments[1].angle_deg: must be > 0"),
    ("arc-no-angle", edit(", angle_deg = 90.0", ""), "my.toml: road.segments[1].angle_deg: missing required key"),
    ("arc-both-angles", edit("angle_deg = 90.0", "angle_deg = 90.0, angle = 1.5"),
     "my.toml: road.segments[1].angle_deg: give angle [rad] or angle_deg, not both"),
    ("arc-inside-left", edit("arc_radius = 16.5", "arc_radius = 3.0"),
     "my.toml: road.segments[1]: arc |radius| 3 m is not larger than the road's half-width on the inside"),
    ("arc-inside-right", edit("arc_radius = 16.5", "arc_radius = -2.5"),
     "my.toml: road.segments[1]: arc |radius| 2.5 m is not larger than the road's half-width on the inside "
     "of the turn (right edge"),
    ("clothoid-missing-kappa", edit("{straight = 50.0}, {arc", "{clothoid = 5.0, kappa_start = 0.0}, {arc"),
     "my.toml: road.segments[0].kappa_end: missing required key"),
    ("clothoid-too-sharp", edit("{straight = 50.0}, {arc", "{clothoid = 5.0, kappa_start = 0.0, kappa_end = 0.5}, {arc"),
     "my.toml: road.segments[0]: clothoid radius 2 m at s = 5 m is not larger"),
    ("missing-left-edge", edit("left_edge = 3.0\n", ""), "my.toml: road.left_edge: missing required key"),
    ("left-edge-bool", edit("left_edge = 3.0", "left_edge = true"),
     "my.toml: road.left_edge: must be a number, got true (boolean)"),
    ("edges-swapped", edit("left_edge = 3.0", "left_edge = -3.0", "right_edge = -3.0", "right_edge = 3.0"),
     "my.toml: road.right_edge: must be < left_edge (-3.0), got 3.0"),
    ("heading-both", edit("right_edge = -3.0", "right_edge = -3.0\nheading0 = 0.0\nheading0_deg = 0.0"),
     "my.toml: road.heading0_deg: give heading0 [rad] or heading0_deg, not both"),
    ("override-crossing", edit("right_edge = -3.0", "right_edge = -3.0\n[[road.edge_overrides]]\n"
                               "s_start = 10.0\ns_end = 20.0\nright = 4.0"),
     "my.toml: road.edge_overrides[0]: makes the road edges cross"),
    ("override-empty", edit("right_edge = -3.0", "right_edge = -3.0\n[[road.edge_overrides]]\n"
                            "s_start = 10.0\ns_end = 20.0"),
     "my.toml: road.edge_overrides[0]: an edge override needs 'left' and/or 'right'"),
    ("override-reversed", edit("right_edge = -3.0", "right_edge = -3.0\n[[road.edge_overrides]]\n"
                               "s_start = 20.0\ns_end = 10.0\nleft = 1.0"),
     "my.toml: road.edge_overrides[0].s_end: must be > s_start (20.0), got 10.0"),
    ("override-inside-arc", edit("right_edge = -3.0", "right_edge = -3.0\n[[road.edge_overrides]]\n"
                                 "s_start = 55.0\ns_end = 60.0\nleft = 17.0"),
     "my.toml: road.segments[1]: arc |radius| 16.5 m is not larger than the road's half-width on the inside "
     "of the turn (left edge at e = 17 m over s in [55, 60) m)"),
    # surface
    ("patch-mu-negative", edit("mu = 0.10", "mu = -0.3"), "my.toml: surface.patches[0].mu: must be in (0, 2], got -0.3"),
    ("patch-mu-huge", edit("mu = 0.10", "mu = 1e9"), "my.toml: surface.patches[0].mu: must be in (0, 2], got 1000000000.0"),
    ("patch-mu-nan", edit("mu = 0.10", "mu = nan"), "my.toml: surface.patches[0].mu: must be a number, got nan"),
    ("patch-reversed", edit("s_start = 48.0", "s_start = 80.0"),
     "my.toml: surface.patches[0].s_end: must be > s_start (80.0), got 75.92"),
    ("patch-empty-s", edit("s_start = 48.0", "s_start = 75.92"), "my.toml: surface.patches[0].s_end: must be > s_start"),
    ("patch-e-reversed", edit("e_min = -5.0", "e_min = 5.0"),
     "my.toml: surface.patches[0].e_max: must be > e_min (5.0), got 5.0"),
    ("patch-missing-mu", edit("mu = 0.10\n", ""), "my.toml: surface.patches[0].mu: missing required key"),
    ("patch-typo", edit("e_min = -5.0", "emin = -5.0"), "my.toml: surface.patches[0].emin: unknown key; did you mean 'e_min'?"),
    ("patches-single-bracket", edit("[[surface.patches]]", "[surface.patches]"),
     "my.toml: surface.patches: must be an array of tables (write [[surface.patches]])"),
    ("surface-mu-zero", edit("mu = 0.25", "mu = 0"), "my.toml: surface.mu: must be in (0, 2], got 0.0"),
    ("surface-mu-missing", edit("mu = 0.25\n", ""), "my.toml: surface.mu: missing required key"),
    # speed
    ("ux-zero", edit("ux = 5.0", "ux = 0"), "my.toml: speed.ux: must be > 0 [m/s], got 0.0"),
    ("ux-string", edit("ux = 5.0", 'ux = "fast"'), 'my.toml: speed.ux: must be a number, got "fast" (string)'),
    ("ux-date", edit("ux = 5.0", "ux = 1979-05-27"), "my.toml: speed.ux: must be a number, got 1979-05-27 (date)"),
    ("ux-array", edit("ux = 5.0", "ux = [5.0]"), "my.toml: speed.ux: must be a number, got [5.0] (array)"),
    # controller
    ("nominal-missing", edit("nominal_mu = 0.25\n", ""), "my.toml: controller.nominal_mu: missing required key"),
    ("nominal-out-of-range", edit("nominal_mu = 0.25", "nominal_mu = 3.0"),
     "my.toml: controller.nominal_mu: must be in (0, 2], got 3.0"),
    ("contingency-missing", edit("contingency_mu = [0.10]\n", ""),
     "my.toml: controller.contingency_mu: missing required key"),
    ("contingency-scalar", edit("contingency_mu = [0.10]", "contingency_mu = 0.1"),
     "my.toml: controller.contingency_mu: must be an array, got 0.1 (float)"),
    ("contingency-element", edit("contingency_mu = [0.10]", 'contingency_mu = [0.1, "ice"]'),
     'my.toml: controller.contingency_mu[1]: must be a number, got "ice" (string)'),
    ("contingency-element-range", edit("contingency_mu = [0.10]", "contingency_mu = [0.1, -0.1]"),
     "my.toml: controller.contingency_mu[1]: must be in (0, 2], got -0.1"),
    ("contingency-names-length", append('contingency_names = ["a", "b"]'),
     "my.toml: controller.contingency_names: must have one entry per contingency_mu (1), got 2"),
    ("backend-unknown", append('backend = "piqpp"'),
     "my.toml: controller.backend: unknown or not installed QP backend \"piqpp\" (did you mean 'piqp'?); available:"),
    ("controller-typo", append("nominal_muu = 0.2"), "my.toml: controller.nominal_muu: unknown key; did you mean 'nominal_mu'?"),
    ("band-fraction", append("band_fraction = 1.5"), "my.toml: controller.band_fraction: must be in [0.5, 1), got 1.5"),
    ("linearization", append('linearization = "ned"'),
     "my.toml: controller.linearization: must be one of 'end', 'mid', 'start', got \"ned\"; did you mean 'end'?"),
    ("init-iterations-float", append("init_iterations = 2.0"),
     "my.toml: controller.init_iterations: must be an integer, got 2.0 (float)"),
    ("weights-negative", append("[controller.weights]\nq_e = -1.0"),
     "my.toml: controller.weights.q_e: must be a finite number >= 0, got -1.0"),
    ("weights-typo", append("[controller.weights]\nq_ee = 1.0"), "my.toml: controller.weights.q_ee: unknown key; did you mean 'q_e'?"),
    ("weights-r-slew-zero", append("[controller.weights]\nr_slew = 0.0"), "my.toml: controller.weights.r_slew: must be > 0"),
    ("horizon-float-count", append("[controller.horizon]\nn_short = 10.0"),
     "my.toml: controller.horizon.n_short: must be an integer, got 10.0 (float)"),
    ("horizon-bool-count", append("[controller.horizon]\nn_long = true"),
     "my.toml: controller.horizon.n_long: must be an integer, got true (boolean)"),
    ("horizon-negative-count", append("[controller.horizon]\nn_long = -1"), "my.toml: controller.horizon.n_long: must be >= 0"),
    ("horizon-zero-dt", append("[controller.horizon]\ndt_long = 0.0"), "my.toml: controller.horizon.dt_long: must be > 0 [s]"),
    ("horizon-no-stages", append("[controller.horizon]\nn_short = 0\nn_long = 0"),
     "my.toml: controller.horizon: needs at least two stages"),
    ("horizon-one-stage", append("[controller.horizon]\nn_short = 1\nn_long = 0"),
     "my.toml: controller.horizon: needs at least two stages (n_short + n_long >= 2; the QP shares the first), got 1"),
    ("horizon-tiny-dt", append("[controller.horizon]\ndt_short = 1e-9"),
     "my.toml: controller.horizon.dt_short: must be in [0.001, 10] s, got 1e-09"),
    ("horizon-huge-dt", append("[controller.horizon]\ndt_long = 1e6"),
     "my.toml: controller.horizon.dt_long: must be in [0.001, 10] s"),
    ("horizon-rule-too-long", edit("contingency_mu = [0.10]", "contingency_mu = [0.0001]"),
     "my.toml: the horizon rule (preview_multiple 2) at 5 m/s and mu 0.0001 needs 33989 stages"),
    ("run-too-long", append("[simulation]\nt_max = 1e9"), "my.toml: a run of up to 1e+09 s at a plant step of 0.002 s is 5e+11 plant steps, more than 2,000,000"),
    ("run-too-fine", append("[simulation]\ndt_plant = 1e-9"), "my.toml: a run of up to 42.7754 s at a plant step of 1e-09 s"),
    ("period-below-plant-step", append("control_period = 0.0001"),
     "my.toml: controller.control_period (0.0001 s) must be at least one plant step"),
    ("speed-too-high", edit("ux = 5.0", "ux = 1e6"), "my.toml: speed.ux: must be at most 100 m/s"),
    ("init-iterations-huge", append("init_iterations = 1000000"),
     "my.toml: controller.init_iterations: must be at most 100, got 1000000"),
    ("slack-priority-huge", append("[controller.weights]\nslack_priority = 1e200"),
     "my.toml: controller.weights.slack_priority: must be at most 1000"),
    ("q-e-zero-with-relative-prices", append("[controller.weights]\nq_e = 0.0"),
     "my.toml: controller.weights.q_e: must be > 0 with slack_priority > 0"),
    ("heading-huge", edit("right_edge = -3.0", "right_edge = -3.0\nheading0 = 1e17"),
     "my.toml: road.heading0: must be within +-2 pi [rad], got 1e+17"),
    ("heading-deg-huge", edit("right_edge = -3.0", "right_edge = -3.0\nheading0_deg = 720.0"),
     "my.toml: road.heading0_deg: must be within +-360 [deg]"),
    ("road-narrower-than-car", edit("left_edge = 3.0\nright_edge = -3.0", "left_edge = 0.5\nright_edge = -0.5"),
     "my.toml: the road (edges -0.5 to 0.5 m) must be wider than the vehicle (1.8 m)"),
    ("start-off-the-road", append("[simulation]\ne0 = 10.0"),
     "my.toml: simulation.e0 (10 m) must start the car between the road's edges (-3 to 3 m at s = 0)"),
    ("vehicle-mass-typo", append("[vehicle]\nmass = 1e-6"),
     "my.toml: vehicle.mass: must be in [50, 100000] kg (a road vehicle), got 1e-06"),
    ("vehicle-steer-rate-typo", append("[vehicle]\ndelta_rate_max_deg_s = 1e-6"),
     "my.toml: vehicle.delta_rate_max_deg_s: must be in [0.5, 2000] deg/s (a road vehicle), got 1e-06"),
    ("name-dots", edit('name = "test_turn"', 'name = ".."'), 'my.toml: name: must not be ".." (it names files)'),
    ("name-long", edit('name = "test_turn"', 'name = "' + "x" * 101 + '"'),
     "my.toml: name: must be at most 100 characters, got 101"),
    ("horizon-huge", append("[controller.horizon]\nn_long = 1000000000"),
     "my.toml: controller.horizon: n_short + n_long must be at most"),
    ("horizon-hold", append('[controller.horizon]\nlong_hold = "linear"'),
     "my.toml: controller.horizon.long_hold: must be one of 'zoh', 'foh'"),
    ("settings-range", append("[controller.backend_settings]\neps_abs = 2.0"),
     "my.toml: controller.backend_settings.eps_abs: must be in (0, 1)"),
    ("contingency-edge-index", append("[[controller.contingency_edges]]\nindex = 1\ns_start = 0.0\ns_end = 10.0\nleft = 1.0"),
     "my.toml: controller.contingency_edges[0].index: must be a contingency index in 0..0"),
    ("contingency-edge-no-contingency",
     edit("contingency_mu = [0.10]", "contingency_mu = []\n[[controller.contingency_edges]]\n"
          "index = 0\ns_start = 0.0\ns_end = 10.0\nleft = 1.0"),
     "my.toml: controller.contingency_edges[0].index: there are no contingencies"),
    ("contingency-edge-index-bool", append("[[controller.contingency_edges]]\nindex = false\ns_start = 0.0\ns_end = 1.0\nleft = 1.0"),
     "my.toml: controller.contingency_edges[0].index: must be an integer, got false (boolean)"),
    ("contingency-edge-crossing", append("[[controller.contingency_edges]]\nindex = 0\ns_start = 0.0\ns_end = 10.0\nleft = -4.0"),
     "my.toml: controller.contingency_edges[0]: makes the edges of contingency 0 cross"),
    ("contingency-edge-missing-s", append("[[controller.contingency_edges]]\nindex = 0\ns_end = 10.0\nleft = 1.0"),
     "my.toml: controller.contingency_edges[0].s_start: missing required key"),
    # vehicle, plant, simulation
    ("vehicle-negative-mass", append("[vehicle]\nmass = -1.0"), "my.toml: vehicle.mass: must be a finite number > 0, got -1.0"),
    ("vehicle-string", append('[vehicle]\ncf = "stiff"'), 'my.toml: vehicle.cf: must be a number, got "stiff" (string)'),
    ("vehicle-both-angle-forms", append("[vehicle]\ndelta_max = 0.4\ndelta_max_deg = 25.0"),
     "my.toml: vehicle.delta_max_deg: give delta_max or delta_max_deg, not both"),
    ("vehicle-steer-limit", append("[vehicle]\ndelta_max_deg = 95.0"),
     "my.toml: vehicle.delta_max_deg: must be < pi/2 rad"),
    ("vehicle-typo", append("[vehicle]\nmas = 1500.0"), "my.toml: vehicle.mas: unknown key; did you mean 'mass'?"),
    ("vehicle-not-table", edit('description = "a test"', 'description = "a test"\nvehicle = 5'),
     "my.toml: vehicle: must be a table, got 5 (integer)"),
    ("plant-range", append("[plant]\nsliding_ratio = 2"), "my.toml: plant.sliding_ratio: must be in (0, 1], got 2.0"),
    ("plant-bool", append("[plant]\nfriction_circle = 1"), "my.toml: plant.friction_circle: must be true or false, got 1 (integer)"),
    ("sim-range", append("[simulation]\ndt_plant = 0.1"), "my.toml: simulation.dt_plant: must be in (0, 0.01] s"),
    ("sim-integer", append("[simulation]\nplan_every = 1.5"), "my.toml: simulation.plan_every: must be an integer, got 1.5 (float)"),
    ("sim-unknown", append("[simulation]\nseed = 1"), "my.toml: simulation.seed: unknown key; expected one of:"),
    ("sim-t-max", append("[simulation]\nt_max = -1.0"), "my.toml: simulation.t_max: must be > 0 s, got -1"),
    ("deep-unknown-weird-key", append('[simulation]\n"bad\\nkey" = 1'), 'my.toml: simulation."bad\\nkey": unknown key'),
]


@pytest.mark.parametrize("text, message", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_input_names_file_key_and_reason(text, message):
    bad(text, message)


def test_bad_case_ids_are_unique():
    ids = [c[0] for c in BAD]
    assert len(ids) == len(set(ids))


def test_error_is_a_value_error_without_a_chained_traceback():
    err = bad(edit("mu = 0.25", "mu = 0"), "my.toml: surface.mu:")
    assert isinstance(err, ValueError)
    assert err.__cause__ is None


def test_core_errors_are_reraised_with_the_key_path():
    # VehicleParams itself rejects a nonpositive width; the loader adds file and key path.
    with pytest.raises(ValueError, match="VehicleParams.width") as core:
        VehicleParams(width=0.0)
    err = bad(append("[vehicle]\nwidth = 0.0"), "my.toml: vehicle.width: ")
    assert str(core.value).split(" ", 1)[1] in str(err)
    # ControllerConfig's own check of the control period.
    with pytest.raises(ValueError):
        ControllerConfig(control_period=-1.0)
    bad(append("control_period = -1.0"), "my.toml: controller.control_period: must be in (0, 1] s")


def test_default_source_name():
    with pytest.raises(ScenarioError, match=r"^<string>: speed\.ux: "):
        scenarios.loads(edit("ux = 5.0", "ux = -1.0"))


def test_control_characters_never_break_the_line():
    err = bad(BASE + '"multi\\nline\\u2028" = 1\n', 'my.toml: controller."multi\\nline\\u2028": unknown key')
    assert "\n" not in str(err)


# --------------------------------------------------------------------------------------------
# files


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match=re.escape(f"{missing}: no such file")):
        scenarios.load(missing)


def test_directory(tmp_path):
    with pytest.raises(ScenarioError, match=re.escape(f"{tmp_path}: is a directory, not a scenario file")):
        scenarios.load(tmp_path)


def test_unknown_builtin_name_suggests_the_closest():
    with pytest.raises(ScenarioError, match=r"^ice_trun: no such built-in scenario or file \(did you mean 'ice_turn'\?\)"):
        scenarios.load("ice_trun")
    with pytest.raises(ScenarioError, match="built-ins: " + ", ".join(scenarios.builtin_names()) + "$"):
        scenarios.builtin_path("nope")


def test_file_errors_name_the_path(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text(edit("ux = 5.0", "ux = -1.0"), encoding="utf-8")
    with pytest.raises(ScenarioError, match=re.escape(f"{f}: speed.ux: must be > 0 [m/s], got -1.0")):
        scenarios.load(f)


def test_not_utf8(tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes(BASE.replace("a test", "caf\xe9").encode("latin-1"))
    with pytest.raises(ScenarioError, match=re.escape(f"{f}: not UTF-8 text")):
        scenarios.load(f)


def test_utf8_bom_is_accepted(tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + BASE.encode("utf-8"))
    assert scenarios.load(f).name == "test_turn"


def test_empty_file(tmp_path):
    f = tmp_path / "empty.toml"
    f.write_text("", encoding="utf-8")
    with pytest.raises(ScenarioError, match=re.escape(f"{f}: name: missing required key")):
        scenarios.load(f)


def test_deeply_nested_toml_is_rejected_cleanly():
    with pytest.raises(ScenarioError, match=r"^my\.toml: .*invalid TOML"):
        scenarios.loads("a = " + "[" * 3000 + "]" * 3000, source="my.toml")


def test_straight_segment_kinds_build_core_objects():
    sc = scenarios.loads(BASE)
    assert [type(s) for s in sc.road.path.segments] == [Straight, Arc, Straight]


def test_builtins_equal_reference_turn_as_whole_objects():
    from cmpc.scenarios.scenario import reference_turn
    from cmpc.scenarios import load

    assert load("snow_turn") == reference_turn(ice=False)
    assert load("ice_turn") == reference_turn(ice=True)
    assert load("ice_turn") != reference_turn(ice=False)
