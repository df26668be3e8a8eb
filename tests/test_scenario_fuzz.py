"""Property test of cmpc.scenarios.loads: any document gives a Scenario or a ScenarioError.

Documents are the valid ice_turn scenario (with every optional table filled in) after one or more
mutations: deleted, unknown, misspelt keys; values of the wrong type, NaN, inf, zero, negative,
huge; crossed edges, broken patches, impossible geometry; garbage and corrupted TOML text. Each
mutation kind is recorded; a last test checks that enough distinct kinds were rejected.
"""

import copy
import dataclasses
import datetime
import math
import re
from collections import Counter

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cmpc import scenarios
from cmpc.config.controller import ControllerConfig
from cmpc.config.controller import Weights
from cmpc.scenarios.scenario import Scenario
from cmpc.config.sim import SimConfig
from cmpc.scenarios import ScenarioError
from cmpc.solvers import BackendSettings, available_backends
from cmpc.physics.vehicle import PlantOptions, VehicleParams

SOURCE = "fuzz.toml"
MIN_BAD_KINDS = 30

# The last test counts what the property tests before it rejected: one process runs them all
# (tests/conftest.py).
ONE_WORKER = True
KINDS_TRIED: Counter = Counter()  # mutation kind -> examples
KINDS_REJECTED: Counter = Counter()  # mutation kind -> examples rejected (single-mutation runs)
OUTCOMES: Counter = Counter()  # "accepted" / "rejected"

FUZZ_SETTINGS = settings(
    max_examples=8,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

ARC_END = 50.0 + 16.5 * math.pi / 2


def valid_doc() -> dict:
    """The ice_turn scenario with every optional table present (floats for float fields)."""
    return {
        "name": "ice_turn",
        "description": "fuzz base",
        "road": {
            "segments": [{"straight": 50.0}, {"arc_radius": 16.5, "angle_deg": 90.0}, {"straight": 50.0}],
            "left_edge": 3.0,
            "right_edge": -3.0,
            "edge_overrides": [{"s_start": 10.0, "s_end": 20.0, "left": 2.5}],
        },
        "surface": {
            "mu": 0.25,
            "patches": [{"mu": 0.10, "s_start": 48.0, "s_end": ARC_END, "e_min": -5.0, "e_max": 5.0}],
        },
        "speed": {"ux": 5.0},
        "controller": {
            "nominal_mu": 0.25,
            "contingency_mu": [0.10],
            "contingency_names": ["ice"],
            "backend": "piqp",
            "linearization": "end",
            "init_iterations": 5,
            "friction_circle": False,
            "weights": {"q_e": 1.0, "w_env": 500.0},
            "horizon": {"n_short": 10, "dt_short": 0.02, "n_long": 40, "dt_long": 0.3},
            "backend_settings": {"max_iter": 200},
            "contingency_edges": [{"index": 0, "s_start": 100.0, "s_end": 120.0, "right": -2.0}],
        },
        "vehicle": {"mass": 1868.0, "delta_max_deg": 27.0, "width": 1.8},
        "plant": {"sliding_ratio": 1.0, "weight_transfer": False},
        "simulation": {"dt_plant": 0.002, "plan_every": 10, "e0": 0.0},
    }


# Every key valid somewhere (a misspelling that lands on one of these may be valid).
VALID_KEYS = {
    "name", "description", "road", "surface", "speed", "controller", "vehicle", "plant", "simulation",
    "segments", "left_edge", "right_edge", "edge_overrides", "x0", "y0", "heading0", "heading0_deg",
    "straight", "arc_radius", "angle", "angle_deg", "clothoid", "kappa_start", "kappa_end",
    "s_start", "s_end", "left", "right", "mu", "patches", "e_min", "e_max", "ux",
    "nominal_mu", "contingency_mu", "contingency_names", "backend", "weights", "horizon",
    "backend_settings", "contingency_edges", "index", "n_short", "dt_short", "n_long", "dt_long",
    "long_hold", "delta_max_deg", "delta_rate_max_deg_s",
} | {f.name for cls in (VehicleParams, PlantOptions, SimConfig, Weights, BackendSettings, ControllerConfig)
     for f in dataclasses.fields(cls)}

# Keys whose removal must be rejected.
REQUIRED = [
    ("name",), ("road",), ("road", "segments"), ("road", "left_edge"), ("road", "right_edge"),
    ("road", "segments", 0, "straight"), ("road", "segments", 1, "arc_radius"),
    ("road", "segments", 1, "angle_deg"), ("road", "edge_overrides", 0, "s_start"),
    ("road", "edge_overrides", 0, "left"), ("surface",), ("surface", "mu"),
    ("surface", "patches", 0, "mu"), ("surface", "patches", 0, "s_start"), ("surface", "patches", 0, "s_end"),
    ("speed",), ("speed", "ux"), ("controller",), ("controller", "nominal_mu"),
    ("controller", "contingency_mu"), ("controller", "contingency_edges", 0, "index"),
    ("controller", "contingency_edges", 0, "s_end"), ("controller", "contingency_edges", 0, "right"),
]


# --------------------------------------------------------------------------------------------
# a tiny TOML writer (everything inline: one `key = value` line per top-level key)

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def toml_str(text: str) -> str:
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ch == "\x7f":
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_key(key: str) -> str:
    return key if _BARE.fullmatch(key) else toml_str(key)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return toml_str(v)
    if isinstance(v, (datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(doc: dict) -> str:
    return "".join(f"{toml_key(k)} = {toml_value(v)}\n" for k, v in doc.items())


# --------------------------------------------------------------------------------------------
# navigating the document


def entries(node, path=()):
    """Every (path, value) below ``node`` (dict keys and list indices)."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield path + (k,), v
        yield from entries(v, path + (k,))


def get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def put(doc, path, value):
    get(doc, path[:-1])[path[-1]] = value


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def leaves(doc, pred):
    return [p for p, v in entries(doc) if pred(v)]


def table_paths(doc):
    return [()] + [p for p, v in entries(doc) if isinstance(v, dict)]


def dict_keys(doc):
    return [p for p in (p for p, _ in entries(doc)) if isinstance(p[-1], str)]


any_scalar = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=6),
    st.booleans(),
    st.dates(),
)
numberish = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                      st.floats(-100, 100))


# --------------------------------------------------------------------------------------------
# mutations of the document: each returns True if the result must be rejected


def m_delete_key(doc, draw):
    del_path = draw(st.sampled_from(dict_keys(doc)))
    del get(doc, del_path[:-1])[del_path[-1]]
    return False


def m_delete_required(doc, draw):
    path = draw(st.sampled_from(REQUIRED))
    del get(doc, path[:-1])[path[-1]]
    return True


def m_unknown_key(doc, draw):
    table = get(doc, draw(st.sampled_from(table_paths(doc))))
    table["zz_" + draw(st.text(max_size=8))] = draw(any_scalar)
    return True


def _rename(doc, path, new):
    parent = get(doc, path[:-1])
    items = [(new if k == path[-1] else k, v) for k, v in parent.items()]
    parent.clear()
    parent.update(items)


def m_typo_key(doc, draw):
    path = draw(st.sampled_from(dict_keys(doc)))
    key = path[-1]
    i = draw(st.integers(0, len(key) - 1))
    how = draw(st.sampled_from(["drop", "double", "swap", "replace"]))
    if how == "drop":
        new = key[:i] + key[i + 1:]
    elif how == "double":
        new = key[:i] + key[i] + key[i:]
    elif how == "swap" and i + 1 < len(key):
        new = key[:i] + key[i + 1] + key[i] + key[i + 2:]
    else:
        new = key[:i] + draw(st.sampled_from("xqz_0")) + key[i + 1:]
    if new == key or new in get(doc, path[:-1]):
        return False
    _rename(doc, path, new)
    return new not in VALID_KEYS


def m_case_key(doc, draw):
    path = draw(st.sampled_from(dict_keys(doc)))
    new = path[-1].upper()
    _rename(doc, path, new)
    return True


def _replace_number(draw, doc, value_strategy, *, ints_only=False, floats_only=False):
    pred = lambda v: is_number(v) and (not ints_only or isinstance(v, int)) and (
        not floats_only or isinstance(v, float))
    path = draw(st.sampled_from(leaves(doc, pred)))
    put(doc, path, draw(value_strategy) if not callable(value_strategy) else value_strategy(get(doc, path)))
    return path


def m_number_to_string(doc, draw):
    _replace_number(draw, doc, st.one_of(st.text(max_size=6), st.sampled_from(["5.0", "1", "nan", ""])))
    return True


def m_number_to_bool(doc, draw):
    _replace_number(draw, doc, st.booleans())
    return True


def m_number_to_list(doc, draw):
    _replace_number(draw, doc, st.lists(numberish, max_size=3))
    return True


def m_number_to_table(doc, draw):
    _replace_number(draw, doc, st.dictionaries(st.text(max_size=3), numberish, max_size=2))
    return True


def m_number_to_date(doc, draw):
    _replace_number(draw, doc, st.one_of(st.dates(), st.times(), st.datetimes()))
    return True


def m_nan(doc, draw):
    _replace_number(draw, doc, st.just(math.nan))
    return True


def m_inf(doc, draw):
    _replace_number(draw, doc, st.sampled_from([math.inf, -math.inf]))
    return False


def m_negative(doc, draw):
    _replace_number(draw, doc, lambda v: -abs(v) - 1)
    return False


def m_zero(doc, draw):
    _replace_number(draw, doc, lambda v: 0 if isinstance(v, int) else 0.0)
    return False


def m_huge(doc, draw):
    _replace_number(draw, doc, st.sampled_from([1e300, -1e300, 1.7976931348623157e308, 10**18, 10**30]))
    return False


def m_tiny(doc, draw):
    _replace_number(draw, doc, st.sampled_from([5e-324, 1e-300, -1e-300, 1e-9]))
    return False


def m_float_for_int(doc, draw):
    _replace_number(draw, doc, lambda v: float(v), ints_only=True)
    return True


def m_int_for_float(doc, draw):
    _replace_number(draw, doc, lambda v: int(v) if math.isfinite(v) else v, floats_only=True)
    return False


def m_string_to_number(doc, draw):
    path = draw(st.sampled_from(leaves(doc, lambda v: isinstance(v, str))))
    put(doc, path, draw(numberish))
    return True


def m_bool_to_number(doc, draw):
    path = draw(st.sampled_from(leaves(doc, lambda v: isinstance(v, bool))))
    put(doc, path, draw(st.sampled_from([0, 1, 1.0, "true"])))
    return True


def m_random_string(doc, draw):
    path = draw(st.sampled_from(leaves(doc, lambda v: isinstance(v, str))))
    put(doc, path, draw(st.text(max_size=10)))
    return False


def m_section_to_scalar(doc, draw):
    key = draw(st.sampled_from(["road", "surface", "speed", "controller", "vehicle", "plant", "simulation"]))
    doc[key] = draw(st.one_of(numberish, st.text(max_size=4), st.lists(numberish, max_size=2)))
    return True


def m_swap_edges(doc, draw):
    road = doc["road"]
    road["left_edge"], road["right_edge"] = road["right_edge"], road["left_edge"]
    return True


def m_equal_edges(doc, draw):
    doc["road"]["right_edge"] = doc["road"]["left_edge"]
    return True


def m_crossing_override(doc, draw):
    left = draw(st.floats(-10.0, -3.0))
    doc["road"]["edge_overrides"].append({"s_start": draw(st.floats(0, 100)), "s_end": 150.0, "left": left})
    return True


def m_wide_inside_override(doc, draw):
    doc["road"]["edge_overrides"].append(
        {"s_start": draw(st.floats(50.0, 70.0)), "s_end": 71.0, "left": draw(st.floats(16.5, 100.0))})
    return True


def m_override_without_edges(doc, draw):
    ov = doc["road"]["edge_overrides"][0]
    ov.pop("left")
    return True


def m_patch_s_reversed(doc, draw):
    p = doc["surface"]["patches"][0]
    p["s_end"] = p["s_start"] - draw(st.floats(0.0, 100.0))
    return True


def m_patch_e_reversed(doc, draw):
    p = doc["surface"]["patches"][0]
    p["e_max"] = p["e_min"] - draw(st.floats(0.0, 10.0))
    return True


def m_mu_out_of_range(doc, draw):
    path = draw(st.sampled_from([("surface", "mu"), ("surface", "patches", 0, "mu"), ("controller", "nominal_mu"),
                                 ("controller", "contingency_mu", 0)]))
    put(doc, path, draw(st.one_of(st.floats(-1e9, 0.0), st.floats(2.0, 1e9, exclude_min=True))))
    return True


def m_empty_segments(doc, draw):
    doc["road"]["segments"] = []
    return True


def m_segment_two_kinds(doc, draw):
    seg = draw(st.sampled_from(doc["road"]["segments"]))
    extra = draw(st.sampled_from([k for k in ("straight", "arc_radius", "clothoid") if k not in seg]))
    seg[extra] = 10.0
    return True


def m_segment_no_kind(doc, draw):
    i = draw(st.integers(0, 2))
    doc["road"]["segments"][i] = draw(st.sampled_from([{}, {"length": 5.0}, {"angle_deg": 90.0}]))
    return True


def m_segment_not_table(doc, draw):
    i = draw(st.integers(0, 2))
    doc["road"]["segments"][i] = draw(st.one_of(numberish, st.text(max_size=3), st.lists(numberish, max_size=2)))
    return True


def m_arc_too_tight(doc, draw):
    sign = draw(st.sampled_from([1.0, -1.0]))
    doc["road"]["segments"][1]["arc_radius"] = sign * draw(st.floats(1e-3, 3.0))
    return True


def m_arc_bad_angle(doc, draw):
    doc["road"]["segments"][1]["angle_deg"] = draw(st.floats(-1e6, 0.0))
    return True


def m_contingency_bad_element(doc, draw):
    doc["controller"]["contingency_mu"].append(draw(st.one_of(st.text(max_size=3), st.just(0.0), st.just(2.5),
                                                              st.booleans(), st.just([0.1]))))
    doc["controller"].pop("contingency_names")
    return True


def m_names_mismatch(doc, draw):
    doc["controller"]["contingency_names"] = draw(st.sampled_from([[], ["a", "b"], ["a", "b", "c"]]))
    return True


def m_contingency_edge_bad_index(doc, draw):
    doc["controller"]["contingency_edges"][0]["index"] = draw(st.one_of(st.integers(1, 10**6),
                                                                        st.integers(-10**6, -1)))
    return True


def m_backend_unknown(doc, draw):
    name = draw(st.text(max_size=8).filter(lambda s: s not in available_backends()))
    doc["controller"]["backend"] = name
    return True


def m_horizon_bad(doc, draw):
    h = doc["controller"]["horizon"]
    how = draw(st.sampled_from(["none", "negative", "huge", "dt"]))
    if how == "none":
        h["n_short"] = h["n_long"] = 0
    elif how == "negative":
        h[draw(st.sampled_from(["n_short", "n_long"]))] = draw(st.integers(-10**9, -1))
    elif how == "huge":
        h["n_long"] = draw(st.integers(10_001, 10**18))
    else:
        h[draw(st.sampled_from(["dt_short", "dt_long"]))] = draw(st.floats(-1e3, 0.0))
    return True


def m_both_angle_forms(doc, draw):
    doc["vehicle"]["delta_max"] = draw(st.floats(0.1, 0.5))
    return True


def m_empty_name(doc, draw):
    doc["name"] = draw(st.sampled_from(["", " ", "\t", " x", "a/b"]))
    return True


def m_random_segments(doc, draw):
    seg = st.one_of(
        st.fixed_dictionaries({"straight": numberish}),
        st.fixed_dictionaries({"arc_radius": numberish, "angle_deg": numberish}),
        st.fixed_dictionaries({"arc_radius": numberish, "angle": numberish}),
        st.fixed_dictionaries({"clothoid": numberish, "kappa_start": numberish, "kappa_end": numberish}),
        st.dictionaries(st.sampled_from(["straight", "arc_radius", "angle", "clothoid", "kappa_end", "x"]),
                        any_scalar, max_size=3),
    )
    doc["road"]["segments"] = draw(st.lists(seg, max_size=5))
    return False


def m_random_patches(doc, draw):
    key = st.sampled_from(["mu", "s_start", "s_end", "e_min", "e_max"])
    doc["surface"]["patches"] = draw(st.lists(st.dictionaries(key, numberish, max_size=5), max_size=4))
    return False


def m_random_overrides(doc, draw):
    key = st.sampled_from(["s_start", "s_end", "left", "right"])
    target = draw(st.sampled_from([("road", "edge_overrides"), ("controller", "contingency_edges")]))
    extra = {"index": draw(st.integers(-1, 2))} if target[0] == "controller" else {}
    put(doc, target, draw(st.lists(st.dictionaries(key, numberish, max_size=4).map(lambda d: {**extra, **d}),
                                   max_size=3)))
    return False


def m_random_section(doc, draw):
    key = draw(st.sampled_from(["vehicle", "plant", "simulation"]))
    fields = {"vehicle": VehicleParams, "plant": PlantOptions, "simulation": SimConfig}[key]
    names = [f.name for f in dataclasses.fields(fields)]
    doc[key] = draw(st.dictionaries(st.sampled_from(names), any_scalar, max_size=4))
    return False


def m_valid_perturbation(doc, draw):
    doc["speed"]["ux"] = draw(st.floats(0.5, 30.0))
    doc["surface"]["mu"] = draw(st.floats(0.01, 2.0))
    doc["road"]["segments"][1]["arc_radius"] = draw(st.sampled_from([1.0, -1.0])) * draw(st.floats(3.5, 1e4))
    doc["controller"]["contingency_mu"] = draw(st.lists(st.floats(0.01, 2.0), max_size=3))
    doc["controller"].pop("contingency_names")
    doc["controller"].pop("contingency_edges")
    return False


DOC_MUTATIONS = {name[2:]: fn for name, fn in globals().copy().items() if name.startswith("m_")}


# --------------------------------------------------------------------------------------------
# mutations of the TOML text


def t_garbage(text, draw):
    return draw(st.text(max_size=200)), True


def t_toml_like_garbage(text, draw):
    return draw(st.text(alphabet='[]{}="\'.,#\n abcnmu0123456789-+e_', max_size=200)), True


def t_truncated(text, draw):
    return text[: draw(st.integers(0, len(text) - 1))], False


def t_insert_char(text, draw):
    i = draw(st.integers(0, len(text)))
    return text[:i] + draw(st.characters()) + text[i:], False


def t_delete_line(text, draw):
    lines = text.splitlines(keepends=True)
    del lines[draw(st.integers(0, len(lines) - 1))]
    return "".join(lines), False


def t_duplicate_line(text, draw):
    lines = text.splitlines(keepends=True)
    i = draw(st.integers(0, len(lines) - 1))
    lines.insert(i, lines[i])
    return "".join(lines), True


def t_huge_integer(text, draw):
    return text.replace("plan_every = 10", "plan_every = " + "9" * draw(st.integers(19, 5000))), False


def t_deep_nesting(text, draw):
    n = draw(st.integers(1, 3000))
    return text + "zz = " + "[" * n + "]" * n + "\n", True


TEXT_MUTATIONS = {name[2:]: fn for name, fn in globals().copy().items() if name.startswith("t_")}
ALL_KINDS = sorted(DOC_MUTATIONS) + sorted(TEXT_MUTATIONS)


def test_the_base_document_is_valid():
    sc = scenarios.loads(to_toml(valid_doc()), source=SOURCE)
    assert sc.name == "ice_turn"
    assert sc.road.surface.patches[0].s_end == pytest.approx(ARC_END)
    assert sc.controller.contingencies[0].edges is not None


def test_kinds_are_distinct():
    assert not set(DOC_MUTATIONS) & set(TEXT_MUTATIONS)
    assert len(ALL_KINDS) >= MIN_BAD_KINDS


def check(text: str, kinds: list[str], must_fail: bool, *, single: bool) -> None:
    """``loads`` returns a Scenario or raises a one-line ScenarioError; never anything else."""
    for kind in kinds:
        event(kind)
        KINDS_TRIED[kind] += 1
    try:
        sc = scenarios.loads(text, source=SOURCE)
    except ScenarioError as err:
        msg = str(err)
        assert msg.startswith(SOURCE + ": "), msg
        assert len(msg.splitlines()) == 1, msg
        assert len(msg) < 1000, msg
        OUTCOMES["rejected"] += 1
        if single:
            KINDS_REJECTED[kinds[0]] += 1
        return
    assert not must_fail, f"accepted a document that must be rejected ({kinds}):\n{text}"
    assert isinstance(sc, Scenario)
    OUTCOMES["accepted"] += 1


def mutate(kind: str, draw, doc: dict) -> tuple[str, bool]:
    if kind in TEXT_MUTATIONS:
        return TEXT_MUTATIONS[kind](to_toml(doc), draw)
    must_fail = DOC_MUTATIONS[kind](doc, draw)
    return to_toml(doc), must_fail


@pytest.mark.parametrize("kind", ALL_KINDS)
@FUZZ_SETTINGS
@given(data=st.data())
def test_single_mutation(kind, data):
    doc = valid_doc()
    text, must_fail = mutate(kind, data.draw, doc)
    check(text, [kind], must_fail, single=True)


@settings(FUZZ_SETTINGS, max_examples=150)
@given(data=st.data())
def test_mutation_chains(data):
    """Several document mutations in a row, optionally ending with a text mutation."""
    doc = valid_doc()
    kinds = data.draw(st.lists(st.sampled_from(sorted(DOC_MUTATIONS)), min_size=1, max_size=4))
    for kind in kinds:
        try:
            DOC_MUTATIONS[kind](doc, data.draw)
        except (KeyError, IndexError, TypeError, AttributeError):
            pass  # an earlier mutation removed what this one edits: the document stays as it is
    text = to_toml(doc)
    if data.draw(st.booleans()):
        tkind = data.draw(st.sampled_from(sorted(TEXT_MUTATIONS)))
        text, _ = TEXT_MUTATIONS[tkind](text, data.draw)
        kinds.append(tkind)
    check(text, kinds, False, single=False)


def test_zz_enough_distinct_bad_input_kinds():
    """Runs after the property tests (file order): they must have rejected >= 30 kinds."""
    if not KINDS_TRIED:
        pytest.skip("the property tests did not run in this session")
    assert len(KINDS_REJECTED) >= MIN_BAD_KINDS, sorted(KINDS_REJECTED)
    assert OUTCOMES["accepted"] > 0 and OUTCOMES["rejected"] > 0, OUTCOMES
