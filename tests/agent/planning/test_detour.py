import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import MultiPolygon, Point, Polygon, box

from agent.geo import Geofence
from agent.planning.detour import FreeSpace, NoPathError

CLEAR_M = 0.01

# An irregular field with a pond and a pylon (grown by its margin) as no-fly zones.
FIELD = Polygon([(0, 0), (50, -5), (95, 5), (110, 35), (90, 62), (55, 70), (20, 60), (-5, 35), (5, 15)])
POND = Polygon([(30, 20), (42, 18), (46, 30), (36, 36), (28, 30)])
PYLON = Point(70, 40).buffer(2.0, quad_segs=4)
REGION = FIELD.difference(shapely.union_all([POND, PYLON]))
FENCE = Geofence(
    tuple(FIELD.exterior.coords[:-1]),
    margin_m=0.0,
    exclusions_xy_m=(tuple(POND.exterior.coords[:-1]), tuple(PYLON.exterior.coords[:-1])),
)

FREE = FreeSpace(REGION, clearance_m=CLEAR_M)
_candidates = np.random.default_rng(0).uniform([-5, -5], [110, 70], (400, 2))
# points of the free space at least 5 cm from its edges (a waypoint on a no-fly zone's edge is refused)
POINTS = _candidates[
    FREE.contains(_candidates)
    & ~shapely.intersects_xy(REGION.boundary.buffer(0.05), _candidates[:, 0], _candidates[:, 1])
]


def _legs_pass_fence(path: np.ndarray) -> bool:
    return all(FENCE.segment_violation(tuple(a), tuple(b), 10.0) is None for a, b in zip(path[:-1], path[1:]))


def _polyline_m(path: np.ndarray) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum())


def _exact_length_m(region: Polygon, a: np.ndarray, b: np.ndarray) -> float:
    """The exact shortest path: a visibility graph over every vertex of the region, a and b."""
    inside = region.buffer(1e-7, join_style="mitre")
    rings = [region.exterior, *region.interiors]
    nodes = np.concatenate([[a, b]] + [np.asarray(r.coords)[:-1] for r in rings])
    n = len(nodes)
    weights = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            if inside.covers(shapely.LineString([nodes[i], nodes[j]])):
                weights[i, j] = weights[j, i] = np.hypot(*(nodes[i] - nodes[j]))
    np.fill_diagonal(weights, 0.0)
    return float(shortest_path(np.where(np.isfinite(weights), weights, 0.0), method="FW")[0, 1])


def test_path_goes_around_a_square_hole_by_its_corners():
    free = FreeSpace(box(-10, -10, 10, 10).difference(box(-1, -1, 1, 1)), clearance_m=CLEAR_M)
    path = free.path(np.array([-5.0, 0.0]), np.array([5.0, 0.0]))
    assert path.shape == (4, 2)  # a, two corners of the hole, b
    np.testing.assert_allclose(path[[0, -1]], [[-5, 0], [5, 0]])
    np.testing.assert_allclose(np.abs(path[1:3]), 1.0, atol=2 * CLEAR_M)
    exact = 2 * np.sqrt(17.0) + 2.0
    assert exact <= free.length_m(np.array([-5.0, 0.0]), np.array([5.0, 0.0])) <= exact + 4 * CLEAR_M
    assert free.length_m(np.array([-5.0, 0.0]), np.array([5.0, 0.0])) == pytest.approx(_polyline_m(path))


def test_path_leaves_a_u_shaped_no_fly_zone_through_its_mouth():
    u = Polygon([(-10, -10), (10, -10), (10, 10), (8, 10), (8, -8), (-8, -8), (-8, 10), (-10, 10)])
    free = FreeSpace(box(-30, -30, 30, 30).difference(u))
    a, b = np.array([0.0, -5.0]), np.array([0.0, -20.0])
    path = free.path(a, b)
    assert path[1:-1, 1].max() > 10.0  # up out of the mouth
    exact = 17.0 + 2.0 + 20.0 + 10.0 * np.sqrt(2.0)  # to the mouth's corner, over the wall, down its side
    assert exact <= _polyline_m(path) <= exact + 8 * CLEAR_M
    assert all(free.visible(p, q) for p, q in zip(path[:-1], path[1:]))


def test_path_across_a_u_shaped_field_rounds_its_inner_corners():
    u = Polygon([(0, 0), (60, 0), (60, 40), (45, 40), (45, 15), (15, 15), (15, 40), (0, 40)])
    free = FreeSpace(u)
    path = free.path(np.array([7.5, 35.0]), np.array([52.5, 35.0]))
    np.testing.assert_allclose(path[1:-1], [[15, 15], [45, 15]], atol=2 * CLEAR_M)
    assert np.all(path[1:-1, 1] < 15.0) and path[1, 0] < 15.0 < 45.0 < path[2, 0]  # off the corners, in the field
    exact = 2 * np.hypot(7.5, 20.0) + 30.0
    assert exact <= _polyline_m(path) <= exact + 4 * CLEAR_M


def test_a_visible_pair_is_joined_straight():
    free = FreeSpace(REGION)
    a, b = np.array([10.0, 40.0]), np.array([25.0, 10.0])
    assert free.visible(a, b)
    np.testing.assert_array_equal(free.path(a, b), [a, b])
    assert free.length_m(a, b) == pytest.approx(np.hypot(*(a - b)))


def test_visibility_counts_an_edge_as_inside_and_a_hole_or_the_outside_as_not():
    free = FreeSpace(box(0, 0, 10, 10).difference(box(4, 4, 6, 6)))
    assert free.visible(np.array([0.0, 0.0]), np.array([10.0, 0.0]))  # along the boundary
    assert free.visible(np.array([4.0, 4.0]), np.array([6.0, 4.0]))  # along the hole's edge
    assert free.visible(np.array([2.0, 2.0]), np.array([8.0, 8.0])) is False  # across the hole
    assert free.visible(np.array([2.0, 2.0]), np.array([12.0, 2.0])) is False  # out of the field


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_paths_are_shortest_and_stay_inside(seed):
    rng = np.random.default_rng(seed)
    free = FREE
    a, b = POINTS[rng.choice(len(POINTS), 2, replace=False)]
    path = free.path(a, b)
    length = free.length_m(a, b)
    exact = _exact_length_m(REGION, a, b)
    assert exact - 1e-9 <= length <= exact + 2 * CLEAR_M * (len(path) - 1)
    assert length == pytest.approx(_polyline_m(path))
    assert free.length_m(b, a) == pytest.approx(length, abs=1e-6)
    assert _legs_pass_fence(path)
    assert all(free.visible(p, q) for p, q in zip(path[:-1], path[1:]))


def test_lengths_m_agrees_with_length_m_for_each_candidate():
    a = POINTS[0]
    bs = POINTS[1:51]
    lengths = FREE.lengths_m(a, bs)
    assert lengths.shape == (50,)
    np.testing.assert_allclose(lengths, [FREE.length_m(a, b) for b in bs])
    assert np.all(lengths >= np.hypot(*(bs - a).T) - 1e-9)
    assert FREE.lengths_m(a, np.zeros((0, 2))).shape == (0,)


def test_points_outside_the_region_are_refused():
    inside = np.array([10.0, 40.0])
    for outside in ([36.0, 27.0], [70.0, 40.0], [200.0, 0.0]):  # in the pond, on the pylon, off the field
        with pytest.raises(NoPathError, match="outside the flyable region"):
            FREE.path(inside, np.array(outside))
        with pytest.raises(NoPathError, match="outside the flyable region"):
            FREE.path(np.array(outside), inside)
        with pytest.raises(NoPathError, match="outside the flyable region"):
            FREE.lengths_m(inside, np.array([inside, outside]))
    assert issubclass(NoPathError, ValueError)
    got = FREE.lengths_m(inside, np.array([[36.0, 27.0], [20.0, 40.0]]), unreachable=np.inf)
    assert got[0] == np.inf and got[1] == pytest.approx(10.0)


def test_parts_that_do_not_touch_have_no_path_between_them():
    free = FreeSpace(MultiPolygon([box(0, 0, 10, 10), box(20, 0, 30, 10)]))
    with pytest.raises(NoPathError, match="no path"):
        free.length_m(np.array([5.0, 5.0]), np.array([25.0, 5.0]))
    with pytest.raises(NoPathError, match="no path"):
        free.path(np.array([5.0, 5.0]), np.array([25.0, 5.0]))
    np.testing.assert_allclose(
        free.lengths_m(np.array([5.0, 5.0]), np.array([[25.0, 5.0], [5.0, 9.0]]), unreachable=-1.0), [-1.0, 4.0]
    )


def test_bad_regions_and_clearances_are_refused():
    with pytest.raises(ValueError, match="positive area"):
        FreeSpace(Polygon())
    with pytest.raises(ValueError, match="Polygon or MultiPolygon"):
        FreeSpace(shapely.LineString([(0, 0), (1, 1)]))
    with pytest.raises(ValueError, match="clearance_m"):
        FreeSpace(box(0, 0, 1, 1), clearance_m=0.0)


def test_route_length_adds_the_detour_of_each_leg():
    free = FreeSpace(box(-10, -10, 10, 10).difference(box(-1, -1, 1, 1)))
    route = np.array([[-5.0, 0.0], [5.0, 0.0], [5.0, 5.0]])
    assert free.route_length_m(route) == pytest.approx(free.length_m(route[0], route[1]) + 5.0)
