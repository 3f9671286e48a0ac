"""The simulated camera: footprint maths, crops at the field's corners, and what segmentation sees."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from agent.camera.frame import Frame, FrameError, footprint_side_px
from agent.camera.segmentation import observations
from sim.camera import SimulatedCamera
from sim.field import Field

RED, GREEN = (255, 0, 0), (0, 255, 0)
ALT_2M_FOOTPRINT = 1.0 / math.tan(math.radians(16.5))  # altitude whose 33° footprint is 2 m


def capture(camera: SimulatedCamera) -> Frame:
    return asyncio.run(camera.capture())


@pytest.fixture
def corner_field(tmp_path: Path) -> Field:
    """6 x 4 m at 0.1 m/px; a 5 x 10 px weed block in the NE corner (x 5..6 m, y 3.5..4 m)."""
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[0:5, 50:60] = RED
    rgb[:, 0:3] = GREEN
    path = tmp_path / "corner.png"
    assert cv2.imwrite(str(path), rgb[..., ::-1].copy())
    return Field.from_label_image(path, 0.1)


def test_footprint_is_399_px_at_7m_33deg_1cm() -> None:
    assert footprint_side_px(7.0, 33.0, 0.0104) == pytest.approx(398.75, abs=0.01)
    assert round(footprint_side_px(7.0, 33.0, 0.0104)) == 399
    field = Field.synthetic(seed=0, size_m=(30.0, 30.0))
    cam = SimulatedCamera(field, lambda: (15.0, 15.0, 7.0, 12.5))
    assert cam.footprint_side_m == pytest.approx(2 * 7.0 * math.tan(math.radians(16.5)))
    assert cam.footprint_side_m == pytest.approx(4.147, abs=1e-3)
    assert cam.frame_px == 399
    frame = capture(cam)
    assert frame.image.shape == (399, 399, 3) and frame.image.dtype == np.uint8
    assert frame.footprint.center_m == (15.0, 15.0) and frame.time_s == 12.5
    # the frame is the field's own pixels: its weed fraction is the ground truth there
    _, fraction = observations(frame)
    truth = field.truth_fraction(np.array([[15.0, 15.0]]), frame.footprint.side_m)
    assert fraction[0] == pytest.approx(truth[0], abs=1e-12)


def test_capture_at_ne_corner_places_weeds_in_frame_and_sub_cells(corner_field: Field) -> None:
    cam = SimulatedCamera(corner_field, lambda: (6.0, 4.0, ALT_2M_FOOTPRINT, 0.0))
    frame = capture(cam)
    assert frame.footprint.side_m == pytest.approx(2.0) and frame.image.shape == (20, 20, 3)
    red = np.all(frame.image == RED, axis=2)
    expected = np.zeros((20, 20), bool)
    expected[10:15, 0:10] = True  # south-west quarter of the frame; the rest lies off the image
    np.testing.assert_array_equal(red, expected)
    assert not frame.image[:10].any() and not frame.image[:, 10:].any()

    xy, frac = observations(frame, cells_per_side=1)
    np.testing.assert_allclose(xy, [[6.0, 4.0]])
    np.testing.assert_allclose(frac, [50 / 400])
    assert frac[0] == pytest.approx(corner_field.truth_fraction(np.array([[6.0, 4.0]]), 2.0)[0])

    xy, frac = observations(frame, cells_per_side=2)  # NW, NE, SW, SE
    np.testing.assert_allclose(xy, [[5.5, 4.5], [6.5, 4.5], [5.5, 3.5], [6.5, 3.5]])
    np.testing.assert_allclose(frac, [0.0, 0.0, 0.5, 0.0])
    # the SW sub-cell is the 1 m square x 5..6, y 3..4: the truth agrees
    assert corner_field.truth_fraction(xy[2:3], 1.0)[0] == pytest.approx(0.5)


def test_capture_at_sw_corner_sees_the_crop_strip(corner_field: Field) -> None:
    frame = capture(SimulatedCamera(corner_field, lambda: (0.0, 0.0, ALT_2M_FOOTPRINT, 0.0)))
    green = np.all(frame.image == GREEN, axis=2)
    expected = np.zeros((20, 20), bool)
    expected[0:10, 10:13] = True  # only the north-east quarter is inside the image: its cols 0-2 are crop
    np.testing.assert_array_equal(green, expected)
    assert not np.all(frame.image == RED, axis=2).any()


def test_resolution_and_moving_pose(corner_field: Field) -> None:
    poses = iter([(5.5, 3.75, ALT_2M_FOOTPRINT / 4, 1.0), (1.0, 1.0, ALT_2M_FOOTPRINT / 4, 2.0)])
    cam = SimulatedCamera(corner_field, lambda: next(poses), resolution_px=50)
    first, second = capture(cam), capture(cam)
    assert first.image.shape == (50, 50, 3) and first.time_s == 1.0
    assert first.footprint.side_m == pytest.approx(0.5)
    assert np.all(first.image == RED)  # 0.5 m window in the middle of the weed block
    assert second.time_s == 2.0 and not np.all(second.image == RED, axis=2).any()
    colours = {tuple(c) for c in second.image.reshape(-1, 3)}
    assert colours <= {(0, 0, 0), RED, GREEN}


def test_altitude_widens_the_footprint_and_coarsens_the_ground_sample_distance() -> None:
    """At a fixed resolution a frame from 3x as high covers 3x the side with as many pixels: its
    ground sample distance is 3x coarser; the footprint says where it was seen from."""
    field = Field.synthetic(seed=0, size_m=(40.0, 40.0))
    alt = {"h": 7.0}
    cam = SimulatedCamera(field, lambda: (20.0, 20.0, alt["h"], 0.0), resolution_px=399)
    low = capture(cam)
    alt["h"] = 21.0
    high = capture(cam)
    assert high.footprint.side_m == pytest.approx(3 * low.footprint.side_m)
    assert low.image.shape == high.image.shape == (399, 399, 3)
    gsd = lambda f: f.footprint.side_m / f.image.shape[0]  # noqa: E731
    assert gsd(high) == pytest.approx(3 * gsd(low))
    assert (low.footprint.alt_m, high.footprint.alt_m) == (7.0, 21.0)
    # the coarse frame still measures the weed fraction of its larger window, to sampling error
    _, fraction = observations(high)
    truth = field.truth_fraction(np.array([[20.0, 20.0]]), high.footprint.side_m)[0]
    assert fraction[0] == pytest.approx(truth, abs=0.02)


def test_camera_errors(corner_field: Field) -> None:
    with pytest.raises(FrameError, match=r"alt_m=0\.0: the camera needs alt_m > 0"):
        capture(SimulatedCamera(corner_field, lambda: (1.0, 1.0, 0.0, 0.0)))
    with pytest.raises(FrameError, match="non-finite position"):
        capture(SimulatedCamera(corner_field, lambda: (math.nan, 1.0, 5.0, 0.0)))
    with pytest.raises(ValueError, match=r"fov_deg in \(0, 180\)"):
        SimulatedCamera(corner_field, lambda: (1.0, 1.0, 5.0, 0.0), fov_deg=180.0)
    with pytest.raises(ValueError, match="resolution_px"):
        SimulatedCamera(corner_field, lambda: (1.0, 1.0, 5.0, 0.0), resolution_px=0)
    with pytest.raises(TypeError, match="pose"):
        SimulatedCamera(corner_field, (1.0, 1.0, 5.0, 0.0))  # type: ignore[arg-type]
