"""Excess Green segmentation on rendered frames of crop rows with weed blobs of known area."""

import asyncio
import math

import numpy as np
import pytest
from rendered_field import render_rows

from agent.camera.exg import ExgSegmenter, excess_green, find_rows, otsu_threshold, vegetation_mask
from agent.camera.frame import Footprint, Frame, FrameError
from agent.camera.segmentation import observations
from agent.camera.segmenters import SegmentedCamera, frame_gsd_m, segment

GSD_M = 0.0125


def test_excess_green_and_otsu_on_known_values():
    image = np.array([[[0, 255, 0], [255, 0, 0], [0, 0, 0], [100, 100, 100]]], dtype=np.uint8)
    np.testing.assert_allclose(excess_green(image)[0], [2.0, -1.0, 0.0, 0.0])
    values = np.concatenate([np.full(100, 0.1), np.full(50, 0.6)])
    t = otsu_threshold(values)
    assert 0.1 < t <= 0.6
    assert otsu_threshold(np.full(10, 0.3)) == pytest.approx(0.3)


@pytest.mark.parametrize("seed", range(4))
def test_exg_gets_the_weed_fraction_within_two_points(seed):
    angle = 15.0 + 37.0 * seed
    r = render_rows(seed=seed, row_angle_deg=angle, n_weeds=30, gsd_m=GSD_M)
    assert 0.025 < r.weed_fraction < 0.2  # the frame has weed worth finding
    mask = ExgSegmenter(row_spacing_m=0.5).weed_mask(r.image, GSD_M)
    assert abs(mask.mean() - r.weed_fraction) <= 0.02
    # and it is the weed it found, not a count that happens to match
    assert (mask & r.weed).sum() >= 0.9 * r.weed.sum()
    assert (mask & r.crop).sum() <= 0.02 * r.crop.sum()


def test_rows_are_found_at_their_angle():
    for angle in (0.0, 33.0, 90.0, 151.0):
        r = render_rows(seed=7, row_angle_deg=angle, n_weeds=5, gsd_m=GSD_M)
        fit = find_rows(vegetation_mask(r.image), 0.5 / GSD_M)
        assert fit is not None and fit.strength > 0.5
        normal = (angle + 90.0) % 180.0
        diff = abs((fit.normal_deg - normal + 90.0) % 180.0 - 90.0)
        assert diff < 1.5, (angle, fit)


def test_a_frame_without_rows_counts_all_vegetation_as_weed():
    for seed in range(3):
        r = render_rows(seed=seed, n_weeds=30, row_width_m=0.0, gsd_m=GSD_M)  # no crop drawn
        assert not r.crop.any()
        mask = ExgSegmenter(row_spacing_m=0.5).weed_mask(r.image, GSD_M)
        assert abs(mask.mean() - r.weed_fraction) <= 0.02


def test_bare_soil_has_no_weed():
    r = render_rows(seed=1, n_weeds=0, row_width_m=0.0, gsd_m=GSD_M)
    assert ExgSegmenter().weed_mask(r.image, GSD_M).mean() < 0.005


def test_a_segmented_frame_gives_per_cell_fractions():
    r = render_rows(seed=2, n_weeds=30, gsd_m=GSD_M)
    side_m = r.image.shape[0] * GSD_M
    frame = Frame(r.image, Footprint(10.0, 10.0, side_m, 7.0), 0.0)
    assert frame_gsd_m(frame) == pytest.approx(GSD_M)
    seg = segment(frame, ExgSegmenter(row_spacing_m=0.5))
    _, whole = observations(seg, 1)
    assert abs(whole[0] - r.weed_fraction) <= 0.02
    xy, cells = observations(seg, 4)
    h = r.image.shape[0] // 4
    truth = [r.weed[i * h : (i + 1) * h, j * h : (j + 1) * h].mean() for i in range(4) for j in range(4)]
    np.testing.assert_allclose(cells, truth, atol=0.03)
    assert xy.shape == (16, 2) and math.isclose(cells.mean(), whole[0], abs_tol=1e-9)


def test_a_mask_of_the_wrong_shape_is_refused():
    r = render_rows(seed=2, side_px=64)
    frame = Frame(r.image, Footprint(1.0, 1.0, 0.8), 0.0, weed_mask=np.zeros((3, 3), dtype=bool))
    with pytest.raises(FrameError, match="weed mask"):
        observations(frame)


def test_the_segmented_camera_masks_each_frame():
    r = render_rows(seed=5, n_weeds=30, gsd_m=GSD_M)

    class Still:
        async def capture(self) -> Frame:
            return Frame(r.image, Footprint(5.0, 5.0, r.image.shape[0] * GSD_M, 7.0), 1.0)

        async def ready(self) -> None:
            pass

        def close(self) -> None:
            pass

    frame = asyncio.run(SegmentedCamera(Still(), ExgSegmenter(row_spacing_m=0.5)).capture())
    assert frame.weed_mask is not None and abs(frame.weed_mask.mean() - r.weed_fraction) <= 0.02
