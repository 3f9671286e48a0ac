"""Footprints from the pose at exposure and the camera's intrinsics; telemetry interpolated."""

import math

import numpy as np
import pytest

from agent.autopilot.base import VehicleState
from agent.camera.frame import Footprint, Frame, footprint_side_m
from agent.camera.georef import (
    Intrinsics,
    Pose,
    TiltedFrame,
    georeferenced_footprint,
    pixels_to_ground_m,
    polygon_area_m2,
    tilt_deg,
)
from agent.camera.pose import PoseHistory
from agent.camera.segmentation import observations

K = Intrinsics.from_fov(33.0, 400, 400)


def test_a_level_frame_is_the_simulators_north_up_square():
    fp = georeferenced_footprint(Pose(10.0, 20.0, 7.0), K, max_tilt_deg=15.0)
    side = footprint_side_m(7.0, 33.0)
    assert fp.side_m == pytest.approx(side) and fp.center_m == pytest.approx((10.0, 20.0))
    h = side / 2
    np.testing.assert_allclose(fp.corners_m, [[10 - h, 20 + h], [10 + h, 20 + h], [10 + h, 20 - h], [10 - h, 20 - h]])


def test_yaw_turns_the_footprint_with_the_nose():
    fp = georeferenced_footprint(Pose(0.0, 0.0, 7.0, yaw_deg=90.0), K, max_tilt_deg=15.0)
    h = footprint_side_m(7.0, 33.0) / 2
    # nose east: the image's top edge lies east, its top-left corner north-east
    np.testing.assert_allclose(fp.corners_m[0], [h, h], atol=1e-9)
    np.testing.assert_allclose(fp.corners_m[1], [h, -h], atol=1e-9)
    fp = georeferenced_footprint(Pose(0.0, 0.0, 7.0, yaw_deg=30.0), K, max_tilt_deg=15.0)
    top_mid = (np.asarray(fp.corners_m[0]) + np.asarray(fp.corners_m[1])) / 2
    assert math.degrees(math.atan2(top_mid[0], top_mid[1])) == pytest.approx(30.0)


def test_pitch_shifts_the_footprint_forward_into_a_trapezoid():
    pose = Pose(0.0, 0.0, 10.0, pitch_deg=10.0)  # nose up: the camera looks ahead (north)
    fp = georeferenced_footprint(pose, K, max_tilt_deg=15.0)
    assert fp.center_y_m == pytest.approx(10.0 * math.tan(math.radians(10.0)))
    c = np.asarray(fp.corners_m)
    top, bottom = c[1, 0] - c[0, 0], c[2, 0] - c[3, 0]
    assert top > bottom  # the far edge is the wider
    assert fp.side_m == pytest.approx(math.sqrt(polygon_area_m2(c)))
    # every pixel's ray lands where the exact ray-plane intersection says (centre pixel checked)
    centre = pixels_to_ground_m(pose, K, np.array([[200.0, 200.0]]))[0]
    assert centre == pytest.approx((0.0, 10.0 * math.tan(math.radians(10.0))))


def test_frames_tilted_beyond_the_limit_are_refused():
    assert tilt_deg(Pose(0, 0, 7, roll_deg=12.0, pitch_deg=9.0)) == pytest.approx(
        math.degrees(math.acos(math.cos(math.radians(12)) * math.cos(math.radians(9))))
    )
    with pytest.raises(TiltedFrame, match=r"tilted 20.0° at exposure, beyond camera.max_tilt_deg 15°"):
        georeferenced_footprint(Pose(0, 0, 7, roll_deg=20.0), K, max_tilt_deg=15.0)
    georeferenced_footprint(Pose(0, 0, 7, roll_deg=14.9), K, max_tilt_deg=15.0)


def test_cell_samples_of_a_turned_frame_sit_on_the_ground_they_show():
    image = np.zeros((400, 400, 3), dtype=np.uint8)
    image[:200, :200] = (255, 0, 0)  # weed in the image's top-left quarter
    fp = georeferenced_footprint(Pose(5.0, 5.0, 7.0, yaw_deg=90.0), K, max_tilt_deg=15.0)
    xy, frac = observations(Frame(image, fp, 0.0), 2)
    np.testing.assert_allclose(frac, [1.0, 0.0, 0.0, 0.0])
    q = footprint_side_m(7.0, 33.0) / 4
    # nose east: the image's top-left quarter is the ground's north-east quarter
    np.testing.assert_allclose(xy[0], [5.0 + q, 5.0 + q], atol=1e-9)
    # a north-up square footprint places them as before
    xy_sq, _ = observations(Frame(image, Footprint(5.0, 5.0, 4 * q, 7.0), 0.0), 2)
    np.testing.assert_allclose(xy_sq[0], [5.0 - q, 5.0 + q])


def test_pose_history_interpolates_between_samples():
    h = PoseHistory()
    assert h.at(0.0) is None
    s = dict(armed=True, in_air=True)
    h.add(100.0, VehicleState(0.0, 0.0, 7.0, 10.0, yaw_deg=350.0, **s))
    h.add(101.0, VehicleState(2.0, 4.0, 9.0, 11.0, yaw_deg=10.0, **s))
    h.add(100.5, VehicleState(float("nan"), 0.0, 7.0, 10.5, **s))  # no position: ignored
    p = h.at(100.25)
    assert p is not None
    assert (p.x_m, p.y_m, p.alt_m, p.time_s) == pytest.approx((0.5, 1.0, 7.5, 10.25))
    assert p.yaw_deg == pytest.approx(355.0)  # the short way round through north
    assert h.at(99.0) == h.at(100.0) and h.at(200.0) == h.at(101.0)
