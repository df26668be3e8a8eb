"""Tests of cmpc.physics.road: path geometry, projection, edges, surface and edge excess."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from cmpc.physics.road import EdgeOverride, FrictionPatch, Road, RoadEdges, SurfaceMap
from cmpc.physics.path import Arc, Clothoid, Path, Segment, Straight

R_REF = 16.5  # [m] reference turn radius (SPEC §6)


@pytest.fixture(scope="module")
def turn() -> Path:
    """The reference left turn: straight 50 m, arc 16.5 m by 90 deg, straight 50 m."""
    return Path([Straight(50.0), Arc(R_REF, math.pi / 2), Straight(50.0)])


@pytest.fixture(scope="module")
def spiral_turn() -> Path:
    """A right turn with clothoid transitions, off the origin and at a skewed heading."""
    return Path(
        [
            Straight(20.0),
            Clothoid(20.0, 0.0, -1 / 20),
            Arc(-20.0, math.pi / 3),
            Clothoid(20.0, -1 / 20, 0.0),
            Straight(20.0),
        ],
        x0=-3.0,
        y0=7.0,
        heading0=0.4,
    )


# -- segments ---------------------------------------------------------------------------------


def test_segment_derived_quantities():
    arc = Arc(-10.0, 0.5)
    assert arc.length == pytest.approx(5.0)
    assert arc.kappa == pytest.approx(-0.1)
    assert Straight(3).length == 3.0 and isinstance(Straight(3).length, float)
    assert Clothoid(10.0, 0.1, 0.3).sharpness == pytest.approx(0.02)
    assert isinstance(Arc(1.0, 1.0), Segment)


# -- reference geometry -----------------------------------------------------------------------


def test_reference_turn_geometry(turn):
    arc_len = R_REF * math.pi / 2
    assert turn.length == pytest.approx(100.0 + arc_len, abs=1e-12)
    np.testing.assert_allclose(turn.segment_starts, [0.0, 50.0, 50.0 + arc_len, 100.0 + arc_len])
    x, y = turn.position(turn.length)
    assert x == pytest.approx(50.0 + R_REF, abs=1e-12)
    assert y == pytest.approx(R_REF + 50.0, abs=1e-12)
    assert turn.heading(turn.length) == pytest.approx(math.pi / 2, abs=1e-14)
    np.testing.assert_allclose(turn.curvature([50.0, 55.0, 70.0, 75.9]), 1 / R_REF)
    np.testing.assert_allclose(turn.curvature([0.0, 49.99, 76.0, 125.0]), 0.0)


def test_reference_arc_is_exact_circle(turn):
    theta = np.linspace(0.0, math.pi / 2, 11)
    s = 50.0 + R_REF * theta
    x, y = turn.position(s)
    np.testing.assert_allclose(x, 50.0 + R_REF * np.sin(theta), atol=1e-12)
    np.testing.assert_allclose(y, R_REF - R_REF * np.cos(theta), atol=1e-12)
    np.testing.assert_allclose(turn.heading(s), theta, atol=1e-14)


def test_right_arc_mirrors_left_arc():
    segs_left = [Straight(10.0), Arc(12.0, 1.2), Clothoid(15.0, 1 / 12, -0.02), Straight(5.0)]
    segs_right = [Straight(10.0), Arc(-12.0, 1.2), Clothoid(15.0, -1 / 12, 0.02), Straight(5.0)]
    left, right = Path(segs_left), Path(segs_right)
    s = np.linspace(-5.0, left.length + 5.0, 97)
    xl, yl = left.position(s)
    xr, yr = right.position(s)
    np.testing.assert_allclose(xr, xl, atol=1e-12)
    np.testing.assert_allclose(yr, -yl, atol=1e-12)
    np.testing.assert_allclose(right.heading(s), -left.heading(s), atol=1e-14)
    np.testing.assert_allclose(right.curvature(s), -left.curvature(s), atol=1e-15)
    assert yl[-1] > 0.0 > yr[-1]  # left turn ends up on the left


# -- clothoids --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "clothoid",
    [
        Clothoid(40.0, 0.0, 0.08),
        Clothoid(30.0, 0.05, -0.1),  # curvature changes sign
        Clothoid(200.0, 0.0, 0.2),  # turns 20 rad: split into many pieces
        Clothoid(100.0, 0.0, 1.0),  # turns 50 rad, radius down to 1 m
    ],
)
def test_clothoid_heading_and_position_match_quadrature(clothoid):
    x0, y0, h0 = 1.0, -2.0, 0.3
    path = Path([clothoid], x0=x0, y0=y0, heading0=h0)
    sig = (clothoid.kappa_end - clothoid.kappa_start) / clothoid.length

    def phi(t):
        return h0 + clothoid.kappa_start * t + 0.5 * sig * t * t

    s = np.linspace(0.0, clothoid.length, 33)
    np.testing.assert_allclose(path.heading(s), phi(s), rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(
        path.curvature(s[:-1]), clothoid.kappa_start + sig * s[:-1], atol=1e-15
    )
    opts = dict(epsabs=1e-12, epsrel=1e-12, limit=2000)
    x_ref = [x0 + quad(lambda t: math.cos(phi(t)), 0.0, si, **opts)[0] for si in s]
    y_ref = [y0 + quad(lambda t: math.sin(phi(t)), 0.0, si, **opts)[0] for si in s]
    x, y = path.position(s)
    np.testing.assert_allclose(x, x_ref, atol=1e-9)
    np.testing.assert_allclose(y, y_ref, atol=1e-9)


def test_constant_curvature_clothoid_equals_arc_and_straight():
    s = np.linspace(0.0, 10.0, 11)
    arc, clo = Path([Arc(-8.0, 1.25)]), Path([Clothoid(10.0, -1 / 8, -1 / 8)])
    np.testing.assert_allclose(np.stack(clo.position(s)), np.stack(arc.position(s)), atol=1e-12)
    line, flat = Path([Straight(10.0)]), Path([Clothoid(10.0, 0.0, 0.0)])
    np.testing.assert_allclose(np.stack(flat.position(s)), np.stack(line.position(s)), atol=1e-12)


def test_nearly_constant_clothoid_is_close_to_arc():
    # Regression guard: Fresnel-integral formulas cancel catastrophically as dkappa/ds -> 0.
    s = np.linspace(0.0, 20.0, 5)
    arc = Path([Arc(20.0, 1.0)])
    clo = Path([Clothoid(20.0, 0.05, 0.05 + 1e-10)])
    np.testing.assert_allclose(np.stack(clo.position(s)), np.stack(arc.position(s)), atol=1e-9)


# -- continuity and extensions ----------------------------------------------------------------


def test_continuity_at_joints(spiral_turn):
    p = spiral_turn
    joints = p.segment_starts
    eps = 1e-9
    for f in (lambda s: np.stack(p.position(s)), p.heading, p.curvature):
        np.testing.assert_allclose(f(joints - eps), f(joints + eps), atol=1e-8)


def test_curvature_jumps_at_arc_joint_and_is_right_continuous(turn):
    assert turn.curvature(50.0) == pytest.approx(1 / R_REF)
    assert turn.curvature(np.nextafter(50.0, 0.0)) == 0.0


def test_extension_beyond_ends_is_straight(spiral_turn):
    p = spiral_turn
    d = np.array([0.5, 10.0, 300.0])
    x_s, y_s = p.position(-d)
    np.testing.assert_allclose(x_s, p.x0 - d * math.cos(p.heading0), atol=1e-12)
    np.testing.assert_allclose(y_s, p.y0 - d * math.sin(p.heading0), atol=1e-12)
    xe, ye = p.position(p.length)
    he = p.heading(p.length)
    x_e, y_e = p.position(p.length + d)
    np.testing.assert_allclose(x_e, xe + d * math.cos(he), atol=1e-10)
    np.testing.assert_allclose(y_e, ye + d * math.sin(he), atol=1e-10)
    np.testing.assert_allclose(p.heading(p.length + d), he, atol=1e-14)
    np.testing.assert_allclose(p.heading(-d), p.heading0, atol=1e-14)
    np.testing.assert_allclose(p.curvature(np.concatenate([-d, p.length + d])), 0.0)


def test_end_heading_is_total_turn(spiral_turn):
    # two clothoids turning 0.5 rad each plus a 60 deg arc, all to the right
    expected = 0.4 - (0.5 + math.pi / 3 + 0.5)
    assert spiral_turn.heading(spiral_turn.length) == pytest.approx(expected, abs=1e-13)
    assert spiral_turn.min_radius == pytest.approx(20.0)


def test_shapes_are_preserved(spiral_turn):
    s = np.linspace(0.0, 50.0, 12).reshape(3, 4)
    assert spiral_turn.curvature(s).shape == (3, 4)
    assert spiral_turn.heading(s).shape == (3, 4)
    assert all(a.shape == (3, 4) for a in spiral_turn.position(s))
    assert np.shape(spiral_turn.heading(5.0)) == ()
    assert all(np.shape(a) == () for a in spiral_turn.position(5.0))
    assert spiral_turn.position(np.zeros(0))[0].shape == (0,)


# -- frame transforms -------------------------------------------------------------------------


def test_to_global_offsets_left_of_path(turn):
    x, y = turn.to_global(10.0, 2.0)  # heading 0: left is +y
    assert (x, y) == (pytest.approx(10.0), pytest.approx(2.0))
    s_exit = turn.segment_starts[2] + 5.0  # heading pi/2: left is -x
    x, y, psi = turn.to_global(s_exit, np.array([1.5, -1.5]), dpsi=0.1)
    np.testing.assert_allclose(x, [R_REF + 50.0 - 1.5, R_REF + 50.0 + 1.5], atol=1e-12)
    np.testing.assert_allclose(y, R_REF + 5.0, atol=1e-12)
    np.testing.assert_allclose(psi, [math.pi / 2 + 0.1] * 2, atol=1e-14)


def test_to_global_agrees_with_position_and_heading(spiral_turn):
    p = spiral_turn
    s = np.linspace(-5.0, p.length + 5.0, 61)
    e = np.linspace(-4.0, 4.0, 61)
    x, y, psi = p.to_global(s, e, dpsi=-0.2)
    xc, yc = p.position(s)
    h = p.heading(s)
    np.testing.assert_allclose(psi, h - 0.2, atol=1e-14)
    np.testing.assert_allclose(x, xc - e * np.sin(h), atol=1e-12)
    np.testing.assert_allclose(y, yc + e * np.cos(h), atol=1e-12)


def test_to_path_round_trip_reference(turn):
    rng = np.random.default_rng(1)
    s = rng.uniform(-30.0, turn.length + 30.0, 1500)
    e = rng.uniform(-5.0, 5.0, 1500)
    s2, e2 = turn.to_path(*turn.to_global(s, e))
    np.testing.assert_allclose(s2, s, atol=1e-6)
    np.testing.assert_allclose(e2, e, atol=1e-6)


def test_to_path_round_trip_with_clothoids(spiral_turn):
    p = spiral_turn
    rng = np.random.default_rng(2)
    s = rng.uniform(-10.0, p.length + 10.0, 1500)
    e = rng.uniform(-0.75, 0.75, 1500) * p.min_radius
    # include the joints themselves, where the curvature jumps
    s = np.concatenate([s, p.segment_starts, p.segment_starts])
    e = np.concatenate([e, np.full(6, 7.0), np.full(6, -7.0)])
    s2, e2 = p.to_path(*p.to_global(s, e))
    np.testing.assert_allclose(s2, s, atol=1e-6)
    np.testing.assert_allclose(e2, e, atol=1e-6)


def test_to_path_shapes_and_nonfinite(turn):
    s, e = turn.to_path(np.array([[10.0], [20.0]]), np.array([1.0, -1.0, 0.0]))
    assert s.shape == e.shape == (2, 3)
    np.testing.assert_allclose(e, [[1.0, -1.0, 0.0]] * 2, atol=1e-9)
    s, e = turn.to_path(np.nan, 1.0)
    assert np.isnan(s) and np.isnan(e)
    s, e = turn.to_path(5.0, -1.0)
    assert np.shape(s) == () and float(s) == pytest.approx(5.0) and float(e) == pytest.approx(-1.0)


# -- road edges -------------------------------------------------------------------------------


def test_edges_default_and_overrides():
    edges = RoadEdges()
    np.testing.assert_array_equal(edges.left_at([0.0, 100.0]), [3.0, 3.0])
    np.testing.assert_array_equal(edges.right_at([0.0, 100.0]), [-3.0, -3.0])

    narrowed = edges.with_override(EdgeOverride(10.0, 20.0, left=1.0))
    assert edges.overrides == ()  # the original is unchanged
    s = np.array([9.99, 10.0, 15.0, 19.99, 20.0])
    np.testing.assert_array_equal(narrowed.left_at(s), [3.0, 1.0, 1.0, 1.0, 3.0])
    np.testing.assert_array_equal(narrowed.right_at(s), [-3.0] * 5)

    both = narrowed.with_override(EdgeOverride(15.0, 30.0, left=2.0, right=-1.0))
    s = np.array([12.0, 15.0, 25.0, 30.0])
    np.testing.assert_array_equal(both.left_at(s), [1.0, 2.0, 2.0, 3.0])  # later wins
    np.testing.assert_array_equal(both.right_at(s), [-3.0, -1.0, -1.0, -3.0])
    assert both.left_at(np.ones((2, 2))).shape == (2, 2)


def test_edges_accept_list_of_overrides():
    edges = RoadEdges(overrides=[EdgeOverride(0.0, 1.0, right=-2.0)])
    assert isinstance(edges.overrides, tuple)
    assert edges.right_at(0.5) == -2.0


# -- surface ----------------------------------------------------------------------------------


def test_surface_patches_and_overlap_order():
    surf = SurfaceMap(
        0.25,
        [
            FrictionPatch(0.10, 48.0, 75.92, e_min=-5.0, e_max=5.0),
            FrictionPatch(0.9, 60.0, 70.0, e_min=0.0),
        ],
    )
    assert isinstance(surf.patches, tuple)
    s = np.array([0.0, 48.0, 50.0, 50.0, 65.0, 65.0, 75.92, 50.0, 50.0])
    e = np.array([0.0, 0.0, 5.0, 5.01, 1.0, -1.0, 0.0, -5.0, -5.01])
    np.testing.assert_array_equal(
        surf.mu_at(s, e), [0.25, 0.10, 0.10, 0.25, 0.9, 0.10, 0.25, 0.10, 0.25]
    )
    swapped = SurfaceMap(0.25, tuple(reversed(surf.patches)))
    assert swapped.mu_at(65.0, 1.0) == pytest.approx(0.10)  # now the ice patch wins
    grid = surf.mu_at(np.array([[0.0], [65.0]]), np.array([-1.0, 1.0, 10.0]))
    np.testing.assert_array_equal(grid, [[0.25, 0.25, 0.25], [0.10, 0.9, 0.9]])
    assert surf.with_patch(FrictionPatch(2.0, 0.0, 1.0)).mu_at(0.5, 0.0) == 2.0
    # The point form the plant uses is the array form, point by point (edges, overlaps, NaN).
    s = np.concatenate([s, [np.nan, 50.0, np.inf, -np.inf]])
    e = np.concatenate([e, [0.0, np.nan, 0.0, 0.0]])
    for m in (surf, swapped, SurfaceMap(0.5), surf.with_patch(FrictionPatch(0.3, -np.inf, np.inf, e_max=0.0))):
        got = [m.mu_point(si, ei) for si, ei in zip(s, e)]
        assert all(type(g) is float for g in got)
        np.testing.assert_array_equal(got, m.mu_at(s, e))


# -- road -------------------------------------------------------------------------------------


def test_edge_excess(turn):
    edges = RoadEdges(3.0, -3.0).with_override(EdgeOverride(60.0, 70.0, left=2.0))
    road = Road(turn, edges, SurfaceMap(0.25))
    s = np.array([0.0, 0.0, 0.0, 0.0, 65.0, 65.0])
    e = np.array([0.0, 2.1, 2.5, -2.5, 1.5, -4.0])
    np.testing.assert_allclose(
        road.edge_excess(s, e, 1.8), [0.0, 0.0, 0.4, 0.4, 0.4, 1.9], atol=1e-12
    )
    assert road.edge_excess(0.0, 3.5, 0.0) == pytest.approx(0.5)
    np.testing.assert_allclose(road.edge_excess(0.0, 2.5, [0.0, 1.0, 2.0]), [0.0, 0.0, 0.5])


# -- bad input --------------------------------------------------------------------------------

_PATH = Path([Straight(1.0)])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Straight(0.0), r"Straight\.length must be > 0, got 0\.0"),
        (lambda: Straight(-2.0), r"Straight\.length must be > 0, got -2\.0"),
        (lambda: Straight(math.nan), r"Straight\.length must not be NaN"),
        (lambda: Straight(math.inf), r"Straight\.length must be finite, got inf"),
        (lambda: Straight("5"), r"Straight\.length must be a real number, got '5'"),
        (lambda: Straight(True), r"Straight\.length must be a real number, got True"),
        (lambda: Arc(0.0, 1.0), r"Arc\.radius must be nonzero, got 0\.0"),
        (lambda: Arc(math.inf, 1.0), r"Arc\.radius must be finite, got inf"),
        (lambda: Arc(10.0, 0.0), r"Arc\.angle must be > 0.*got 0\.0"),
        (lambda: Arc(10.0, -1.0), r"Arc\.angle must be > 0.*got -1\.0"),
        (lambda: Arc(10.0, math.nan), r"Arc\.angle must not be NaN"),
        (lambda: Clothoid(0.0, 0.0, 0.1), r"Clothoid\.length must be > 0, got 0\.0"),
        (lambda: Clothoid(1.0, math.nan, 0.1), r"Clothoid\.kappa_start must not be NaN"),
        (lambda: Clothoid(1.0, 0.0, math.inf), r"Clothoid\.kappa_end must be finite, got inf"),
        (lambda: Path([]), r"Path\.segments must contain at least one segment, got \[\]"),
        (lambda: Path(5.0), r"Path\.segments must be a sequence.*got 5\.0"),
        (lambda: Path("straight"), r"Path\.segments must be a sequence.*got 'straight'"),
        (lambda: Path([Straight(1.0), 3.0]), r"Path\.segments\[1\] must be a Straight.*3\.0"),
        (lambda: Path([Straight(1.0)], x0=math.nan), r"Path\.x0 must not be NaN"),
        (lambda: Path([Straight(1.0)], heading0=math.inf), r"Path\.heading0 must be finite"),
        (lambda: EdgeOverride(5.0, 5.0, left=1.0), r"EdgeOverride\.s_end must be > .*s_end=5\.0"),
        (lambda: EdgeOverride(math.nan, 5.0, left=1.0), r"EdgeOverride\.s_start must not be NaN"),
        (lambda: EdgeOverride(0.0, 5.0), r"EdgeOverride must replace at least one edge"),
        (lambda: EdgeOverride(0.0, 5.0, left=math.inf), r"EdgeOverride\.left must be finite"),
        (
            lambda: EdgeOverride(0.0, 5.0, left=-1.0, right=1.0),
            r"EdgeOverride\.right must be < EdgeOverride\.left, got right=1\.0, left=-1\.0",
        ),
        (
            lambda: RoadEdges(left=-3.0, right=3.0),
            r"RoadEdges\.right must be < RoadEdges\.left, got right=3\.0, left=-3\.0",
        ),
        (lambda: RoadEdges(left=2.0, right=2.0), r"RoadEdges\.right must be < RoadEdges\.left"),
        (lambda: RoadEdges(left=math.nan), r"RoadEdges\.left must not be NaN"),
        (lambda: RoadEdges(overrides=(3.0,)), r"RoadEdges\.overrides\[0\] must be an EdgeOverride"),
        (
            lambda: RoadEdges().with_override(EdgeOverride(10.0, 20.0, right=4.0)),
            r"RoadEdges\.overrides make the edges cross at s=10\.0: right=4\.0, left=3\.0",
        ),
        (
            lambda: RoadEdges(
                overrides=(EdgeOverride(0.0, 20.0, left=-1.0, right=-2.0),
                           EdgeOverride(10.0, 30.0, right=0.0))
            ),
            r"cross at s=10\.0: right=0\.0, left=-1\.0",
        ),
        (lambda: FrictionPatch(0.0, 0.0, 1.0), r"FrictionPatch\.mu must be in \(0, 2\], got 0\.0"),
        (lambda: FrictionPatch(2.5, 0.0, 1.0), r"FrictionPatch\.mu must be in \(0, 2\], got 2\.5"),
        (lambda: FrictionPatch(math.nan, 0.0, 1.0), r"FrictionPatch\.mu must not be NaN"),
        (lambda: FrictionPatch(0.5, 1.0, 1.0), r"FrictionPatch\.s_end must be > .*s_end=1\.0"),
        (lambda: FrictionPatch(0.5, 0.0, math.nan), r"FrictionPatch\.s_end must not be NaN"),
        (
            lambda: FrictionPatch(0.5, 0.0, 1.0, e_min=2.0, e_max=-2.0),
            r"FrictionPatch\.e_max must be > FrictionPatch\.e_min, got e_min=2\.0, e_max=-2\.0",
        ),
        (lambda: SurfaceMap(-0.3), r"SurfaceMap\.mu must be in \(0, 2\], got -0\.3"),
        (lambda: SurfaceMap(math.inf), r"SurfaceMap\.mu must be finite, got inf"),
        (lambda: SurfaceMap(0.5, patches=(0.1,)), r"SurfaceMap\.patches\[0\] must be a Friction"),
        (lambda: Road("path", RoadEdges(), SurfaceMap(0.9)), r"Road\.path must be a Path"),
        (lambda: Road(_PATH, None, SurfaceMap(0.9)), r"Road\.edges must be a RoadEdges, got None"),
        (lambda: Road(_PATH, RoadEdges(), 0.9), r"Road\.surface must be a SurfaceMap, got 0\.9"),
        (
            lambda: Road(_PATH, RoadEdges(), SurfaceMap(0.9)).edge_excess(0.0, 0.0, -1.0),
            r"width must be finite and >= 0, got -1\.0",
        ),
    ],
)
def test_bad_input_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_dataclasses_are_frozen():
    with pytest.raises(AttributeError):
        Straight(1.0).length = 2.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        RoadEdges().left = 1.0  # type: ignore[misc]


def test_paths_compare_by_segments_and_start_pose():
    a = Path([Straight(50.0), Arc(16.5, math.pi / 2)])
    b = Path([Straight(50.0), Arc(16.5, math.pi / 2)])
    assert a == b and hash(a) == hash(b)
    assert a != Path([Straight(50.0), Arc(-16.5, math.pi / 2)])
    assert a != Path([Straight(50.0), Arc(16.5, math.pi / 2)], x0=1.0)
