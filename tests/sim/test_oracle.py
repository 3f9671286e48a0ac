import numpy as np
import pytest

from agent.camera.frame import Footprint
from sim.field import Field
from sim.oracle import OracleWaypoints
from sim.truth import CoverageTally, GroundTruth

GSD_M = 0.1
SIDE_M = 4.0  # 40 px footprints: cells of 2 px, windows of 16 cells (3.2 m)
SPEED_M_S = 2.0


def _truth(
    weed_boxes_px: list[tuple[int, int, int, int]], shape_px: tuple[int, int] = (100, 300)
) -> tuple[Field, GroundTruth]:
    """A field of crop with weed in the given ``(row0, row1, col0, col1)`` boxes (row 0 south)."""
    labels = np.ones(shape_px, dtype=np.uint8)
    for r0, r1, c0, c1 in weed_boxes_px:
        labels[r0:r1, c0:c1] = 2
    field = Field(labels=labels, field_mask=np.ones(shape_px, dtype=bool), gsd_m=GSD_M, name="hand-made")
    truth = GroundTruth(
        weed_px=field.weed_mask,
        field_px=field.field_mask,
        footprint_px=field.footprint_slices,
        eval_points_m=np.zeros((0, 2)),
        eval_truth=np.zeros(0),
    )
    return field, truth


def _oracle(truth: GroundTruth) -> OracleWaypoints:
    return OracleWaypoints(truth, gsd_m=GSD_M, footprint_side_m=SIDE_M, speed_m_s=SPEED_M_S)


def _covers(truth: GroundTruth, centre_m: tuple[float, float], box_px: tuple[int, int, int, int]) -> bool:
    rows, cols = truth.footprint_px(Footprint(centre_m[0], centre_m[1], SIDE_M))
    r0, r1, c0, c1 = box_px
    return rows.start <= r0 and r1 <= rows.stop and cols.start <= c0 and c1 <= cols.stop


# The vehicle at (2, 5) m. A: 16 weed pixels about 4 m east; big: 100 pixels about 18 m east;
# far: 36 pixels about 26 m east. Per second of travel (plus the 1 s frame), big beats A by about
# half again, and A beats far by more than twice: the oracle weighs weed against travel, so neither
# "the nearest weed" nor "the most weed" picks both right.
A = (48, 52, 58, 62)
BIG = (45, 55, 195, 205)
FAR = (47, 53, 277, 283)
HERE = (2.0, 5.0)


def test_more_weed_further_away_wins_when_it_is_more_per_second():
    _, truth = _truth([A, BIG])
    target = _oracle(truth).next_waypoint(HERE)
    assert target is not None and _covers(truth, target, BIG)


def test_nearer_weed_wins_when_the_far_weed_is_less_per_second():
    _, truth = _truth([A, FAR])
    target = _oracle(truth).next_waypoint(HERE)
    assert target is not None and _covers(truth, target, A)


def test_the_best_score_is_unseen_weed_over_travel_seconds():
    _, truth = _truth([BIG])
    oracle = _oracle(truth)
    score = oracle.scores(HERE, oracle._unseen_weed)
    target = oracle.next_waypoint(HERE)
    assert target is not None
    seconds = np.hypot(target[0] - HERE[0], target[1] - HERE[1]) / SPEED_M_S + oracle.frame_s
    assert score.max() == pytest.approx(100 / seconds)
    # The pick is the nearest of the candidates whose window holds the whole patch.
    centres = [(x, y) for y in oracle._cy_m for x in oracle._cx_m]
    holding = [c for c in centres if _covers(truth, c, BIG)]
    nearest = min(np.hypot(x - HERE[0], y - HERE[1]) for x, y in holding)
    assert np.hypot(target[0] - HERE[0], target[1] - HERE[1]) == pytest.approx(nearest)


def test_it_never_picks_a_seen_footprint_while_unseen_weed_remains_and_then_maps_the_rest():
    rng = np.random.default_rng(4)
    boxes = []
    for _ in range(12):
        r, c = int(rng.integers(0, 95)), int(rng.integers(0, 290))
        boxes.append((r, r + int(rng.integers(2, 6)), c, c + int(rng.integers(2, 10))))
    field, truth = _truth(boxes)
    oracle, tally = _oracle(truth), CoverageTally(truth)
    seen = np.zeros(truth.weed_px.shape, dtype=bool)
    here, phase_two = HERE, 0
    for _ in range(400):
        target = oracle.next_waypoint(here)
        if target is None:
            break
        assert field.contains(np.asarray([target]))[0]
        rows, cols = truth.footprint_px(Footprint(target[0], target[1], SIDE_M))
        unseen_weed = np.count_nonzero(truth.weed_px[rows, cols] & ~seen[rows, cols])
        unseen_field = np.count_nonzero(truth.field_px[rows, cols] & ~seen[rows, cols])
        if tally.weed_coverage_pct < 100.0:
            assert unseen_weed > 0, "picked a footprint with no unseen weed while some weed was unseen"
        else:
            phase_two += 1
            assert unseen_field > 0
        footprint = Footprint(target[0], target[1], SIDE_M)
        oracle.observed(footprint)
        tally.add(footprint)
        seen[rows, cols] = True
        oracle.leg_done(target, arrived=True, moved=True)
        here = target
    else:
        pytest.fail("the oracle never said it was done")
    assert tally.weed_coverage_pct == 100.0 and tally.map_coverage_pct == 100.0
    assert phase_two > 0 and oracle.unseen_weed_px == 0 and oracle.unseen_field_px == 0


def test_its_counts_of_unseen_pixels_stay_exact():
    _, truth = _truth([A, BIG, FAR])
    oracle = _oracle(truth)
    seen = np.zeros(truth.weed_px.shape, dtype=bool)
    for x, y in [(6.1, 5.0), (19.93, 4.4), (21.0, 6.2), (0.3, 0.2), (29.9, 9.9)]:  # frames anywhere, edges too
        fp = Footprint(x, y, SIDE_M)
        oracle.observed(fp)
        seen[truth.footprint_px(fp)] = True
        assert oracle.unseen_weed_px == np.count_nonzero(truth.weed_px & ~seen)
        assert oracle.unseen_field_px == np.count_nonzero(truth.field_px & ~seen)


def test_a_blocked_waypoint_takes_its_ground_off():
    _, truth = _truth([BIG])
    oracle = _oracle(truth)
    first = oracle.next_waypoint(HERE)
    assert first is not None
    oracle.leg_done(first, arrived=False, moved=False)
    second = oracle.next_waypoint(HERE)
    assert second is not None and np.hypot(second[0] - first[0], second[1] - first[1]) > SIDE_M / 2


def test_candidates_keep_to_the_allowed_ground():
    _, truth = _truth([A, BIG])
    oracle = OracleWaypoints(
        truth, gsd_m=GSD_M, footprint_side_m=SIDE_M, speed_m_s=SPEED_M_S, allowed=lambda xy: xy[:, 0] < 12.0
    )  # BIG lies beyond x = 12 m
    target = oracle.next_waypoint(HERE)
    assert target is not None and target[0] < 12.0 and _covers(truth, target, A)
