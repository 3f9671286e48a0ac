import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.affinity import rotate
from shapely.geometry import MultiPolygon, Point, Polygon, box

from agent.mapping.grid import Grid
from agent.planning.boustrophedon import boustrophedon_waypoints
from agent.planning.detour import FreeSpace
from agent.planning.lawnmower import lawnmower_waypoints

SIDE_M = 4.15  # the footprint at 7 m and 33°

RECT = box(4, 10, 60, 26)
L_FIELD = Polygon([(0, 0), (60, 0), (60, 20), (20, 20), (20, 50), (0, 50)])
U_FIELD = Polygon([(0, 0), (60, 0), (60, 40), (45, 40), (45, 15), (15, 15), (15, 40), (0, 40)])
FIELD = Polygon([(0, 0), (50, -5), (95, 5), (110, 35), (90, 62), (55, 70), (20, 60), (-5, 35), (5, 15)])
POND = Polygon([(30, 20), (42, 18), (46, 30), (36, 36), (28, 30)])
PYLON = Point(70, 40).buffer(2.0)
FIELD_WITH_HOLES = FIELD.difference(shapely.union_all([POND, PYLON]))
ROTATED = rotate(box(0, 0, 70, 25), 30, origin=(0, 0))
TWO_PARTS = MultiPolygon([box(0, 0, 30, 20), box(40, 5, 70, 30)])

SHAPES = {
    "rectangle": RECT,
    "L": L_FIELD,
    "U": U_FIELD,
    "field with pond and pylon": FIELD_WITH_HOLES,
    "rotated": ROTATED,
    "two parts": TWO_PARTS,
}


def _step_m(along: np.ndarray) -> float:
    return SIDE_M / (abs(along[0]) + abs(along[1]))


def _long_axis(region: Polygon | MultiPolygon) -> np.ndarray:
    xy = np.asarray(shapely.minimum_rotated_rectangle(region).exterior.coords)
    e1, e2 = xy[1] - xy[0], xy[2] - xy[1]
    edge = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    return edge / np.hypot(*edge)


def _uncovered(region: Polygon | MultiPolygon, wp: np.ndarray, side_m: float = SIDE_M) -> Polygon | MultiPolygon:
    h = side_m / 2.0
    frames = shapely.union_all(shapely.box(wp[:, 0] - h, wp[:, 1] - h, wp[:, 0] + h, wp[:, 1] + h))
    return region.difference(frames.buffer(1e-6))


def _raster_gaps(region: Polygon | MultiPolygon, wp: np.ndarray, cell_m: float = 0.05) -> int:
    """How many points of a ``cell_m`` raster over the region lie in no footprint."""
    x0, y0, x1, y1 = region.bounds
    nx, ny = int(np.ceil((x1 - x0) / cell_m)), int(np.ceil((y1 - y0) / cell_m))
    seen = np.zeros((ny, nx), dtype=bool)
    h = SIDE_M / 2.0
    for cx, cy in wp:
        i0, i1 = np.ceil((cx - h - x0) / cell_m - 0.5), np.floor((cx + h - x0) / cell_m - 0.5)
        j0, j1 = np.ceil((cy - h - y0) / cell_m - 0.5), np.floor((cy + h - y0) / cell_m - 0.5)
        seen[max(int(j0), 0) : max(int(j1) + 1, 0), max(int(i0), 0) : max(int(i1) + 1, 0)] = True
    jy, ix = np.nonzero(~seen)
    return int(np.count_nonzero(shapely.contains_xy(region, x0 + (ix + 0.5) * cell_m, y0 + (jy + 0.5) * cell_m)))


def _runs(labels: np.ndarray) -> list[str]:
    return [str(labels[0])] + [str(b) for a, b in zip(labels[:-1], labels[1:]) if a != b]


def test_rectangle_gives_todays_lawnmower_frames():
    grid = Grid(origin_m=(0.0, 0.0), cell_m=0.5, shape=(128, 128))
    mask = np.zeros(grid.shape, dtype=bool)
    mask[20:52, 8:120] = True  # the rectangle [4, 60] x [10, 26] m
    start = np.array([0.0, 0.0])
    lawn = lawnmower_waypoints(grid, mask, footprint_side_m=SIDE_M, start_m=start)
    wp = boustrophedon_waypoints(RECT, footprint_side_m=SIDE_M, start_m=start)
    assert wp.shape == lawn.shape == (56, 2)  # 4 lanes of 14 frames; area / step² is 52.0
    np.testing.assert_allclose(wp, lawn, atol=1e-9)
    assert _uncovered(RECT, wp).is_empty


@pytest.mark.parametrize("name", SHAPES)
def test_every_point_is_seen_and_every_waypoint_is_inside_off_the_holes(name):
    region = SHAPES[name]
    wp = boustrophedon_waypoints(region, footprint_side_m=SIDE_M, start_m=np.array([0.0, 0.0]))
    assert _uncovered(region, wp).is_empty
    assert shapely.contains(region, shapely.points(wp)).all()
    holes = [Polygon(r) for p in shapely.get_parts(region) for r in p.interiors]
    assert not any(shapely.intersects(h, shapely.points(wp)).any() for h in holes)
    # Close to the rectangle formula: area over the lane spacing times the frame step.
    step = _step_m(_long_axis(region))
    assert region.area / SIDE_M**2 <= wp.shape[0] <= 1.3 * region.area / step**2


def test_field_with_pond_and_pylon_has_no_gap_on_a_5_cm_raster():
    wp = boustrophedon_waypoints(FIELD_WITH_HOLES, footprint_side_m=SIDE_M)
    assert _raster_gaps(FIELD_WITH_HOLES, wp) == 0
    assert not shapely.intersects(POND, shapely.points(wp)).any()
    assert not shapely.intersects(PYLON, shapely.points(wp)).any()


def test_lanes_of_a_rotated_field_run_along_its_long_axis():
    wp = boustrophedon_waypoints(ROTATED, footprint_side_m=SIDE_M)
    along = np.array([np.cos(np.radians(30)), np.sin(np.radians(30))])
    across = np.array([-along[1], along[0]])
    step = SIDE_M / (np.cos(np.radians(30)) + np.sin(np.radians(30)))
    lane_of = np.round((wp @ across) / step, 6)
    lanes = np.unique(lane_of)
    np.testing.assert_allclose(np.diff(lanes), 1.0)  # lanes one step apart
    for v in lanes:
        u = np.sort(wp[lane_of == v] @ along)
        assert np.all(np.diff(u) <= step + 1e-9)


def test_overlap_narrows_the_lanes_and_along_deg_turns_them():
    wp = boustrophedon_waypoints(RECT, footprint_side_m=SIDE_M, overlap=0.3)
    np.testing.assert_allclose(np.diff(np.unique(np.round(wp[:, 1], 6))), 0.7 * SIDE_M)
    assert _uncovered(RECT, wp).is_empty
    wp = boustrophedon_waypoints(RECT, footprint_side_m=SIDE_M, along_deg=90.0)
    xs = np.unique(np.round(wp[:, 0], 6))
    assert xs.size == 14  # ceil(56 / 4.15) lanes running north-south
    assert _uncovered(RECT, wp).is_empty


@pytest.mark.parametrize("corner", [(0.0, 0.0), (64.0, 0.0), (64.0, 30.0), (0.0, 30.0)])
def test_route_starts_at_the_lane_end_nearest_the_start(corner):
    start = np.array(corner)
    wp = boustrophedon_waypoints(RECT, footprint_side_m=SIDE_M, start_m=start)
    lane_y = np.round(wp[:, 1], 6)
    ends = np.concatenate([wp[lane_y == y][[0, -1]] for y in np.unique(lane_y)])
    assert np.hypot(*(wp[0] - start)) == pytest.approx(np.hypot(*(ends - start).T).min())


def test_u_is_swept_arm_base_arm_each_cell_whole():
    wp = boustrophedon_waypoints(U_FIELD, footprint_side_m=SIDE_M, start_m=np.array([0.0, 40.0]))
    arm = np.where(wp[:, 0] < 15.0, "left arm", "right arm")
    labels = np.where(wp[:, 1] > 16.0, arm, "base")
    assert _runs(labels) == ["left arm", "base", "right arm"]


def test_parts_of_a_multipolygon_are_each_swept_whole():
    wp = boustrophedon_waypoints(TWO_PARTS, footprint_side_m=SIDE_M, start_m=np.array([70.0, 30.0]))
    labels = np.where(wp[:, 0] < 35.0, "west", "east")
    assert _runs(labels) == ["east", "west"]


def test_transitions_between_cells_stay_short_around_the_no_fly_zones():
    free = FreeSpace(FIELD_WITH_HOLES)
    wp = boustrophedon_waypoints(FIELD_WITH_HOLES, footprint_side_m=SIDE_M, start_m=np.array([0.0, 0.0]), free=free)
    legs = np.array([free.length_m(a, b) for a, b in zip(wp[:-1], wp[1:])])
    step = _step_m(_long_axis(FIELD_WITH_HOLES))
    # Within a lane a leg is at most a step; the few cell changes add little to the route.
    jumps = legs[legs > 2.0 * step]
    assert jumps.size <= 8
    assert legs.sum() <= 1.15 * wp.shape[0] * step


def test_bad_regions_footprints_and_overlaps_are_refused():
    with pytest.raises(ValueError, match="positive area"):
        boustrophedon_waypoints(Polygon(), footprint_side_m=SIDE_M)
    with pytest.raises(ValueError, match="Polygon or MultiPolygon"):
        boustrophedon_waypoints(shapely.LineString([(0, 0), (1, 1)]), footprint_side_m=SIDE_M)
    for side in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="footprint_side_m"):
            boustrophedon_waypoints(RECT, footprint_side_m=side)
    for overlap in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="overlap"):
            boustrophedon_waypoints(RECT, footprint_side_m=SIDE_M, overlap=overlap)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    side_m=st.floats(2.0, 6.0),
    overlap=st.sampled_from([0.0, 0.25]),
    along_deg=st.one_of(st.none(), st.floats(-90.0, 90.0)),
)
def test_random_fields_with_a_hole_are_covered_from_inside(seed, side_m, overlap, along_deg):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(5, 11))
    angles = np.sort(rng.uniform(0, 2 * np.pi, k))
    radii = rng.uniform(12, 35, k)
    field = Polygon(np.c_[radii * np.cos(angles), radii * np.sin(angles)]).buffer(0)
    region = field.difference(Point(rng.uniform(-8, 8, 2)).buffer(rng.uniform(0.5, 5.0)))
    if not isinstance(region, Polygon | MultiPolygon) or region.area < 20:
        return
    wp = boustrophedon_waypoints(region, footprint_side_m=side_m, overlap=overlap, along_deg=along_deg)
    assert _uncovered(region, wp, side_m).is_empty
    assert shapely.contains(region, shapely.points(wp)).all()


def test_a_comb_of_many_cells_sweeps_each_tooth_whole_and_orders_them_in_the_free_space_given():
    comb = shapely.union_all([box(0, 0, 75, 10)] + [box(10 * i, 10, 10 * i + 5, 50) for i in range(8)])
    over_the_gaps = FreeSpace(box(-5, -5, 80, 55))  # the gaps between the teeth may be flown over
    start = np.array([0.0, 0.0])
    inside = boustrophedon_waypoints(comb, footprint_side_m=SIDE_M, start_m=start)
    across = boustrophedon_waypoints(comb, footprint_side_m=SIDE_M, start_m=start, free=over_the_gaps)
    for wp in (inside, across):
        assert _uncovered(comb, wp).is_empty
        tooth = np.where(wp[:, 1] > 12.0, np.floor(wp[:, 0] / 10.0), -1).astype(int)
        runs = _runs(tooth)
        assert sorted(runs) == [str(t) for t in range(-1, 8)]  # the base and each tooth in one run
    # Each order is the shorter where its transitions were measured.
    assert over_the_gaps.route_length_m(across) < over_the_gaps.route_length_m(inside)
    assert FreeSpace(comb).route_length_m(inside) < FreeSpace(comb).route_length_m(across)
