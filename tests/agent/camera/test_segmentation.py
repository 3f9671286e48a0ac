"""Segmentation of frames into weed fraction and the observation model."""

from __future__ import annotations

import numpy as np
import pytest

from agent.camera.frame import Footprint, Frame, FrameError
from agent.camera.segmentation import observations, validate_frame, weed_mask

RED = (255, 0, 0)


def frame_of(image: object, side_m: float = 4.0, cx: float = 10.0, cy: float = 20.0) -> Frame:
    footprint = Footprint(center_x_m=cx, center_y_m=cy, side_m=side_m)
    return Frame(image=image, footprint=footprint, time_s=0.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "image, pattern",
    [
        ([[[0, 0, 0]]], "numpy array, got list"),
        (np.zeros((8, 8), np.uint8), r"H x W x 3 RGB image, got shape \(8, 8\)"),
        (np.zeros((8, 8, 4), np.uint8), r"got shape \(8, 8, 4\)"),
        (np.zeros((8, 8, 3), np.float32), "uint8 image, got dtype float32"),
        (np.zeros((0, 8, 3), np.uint8), r"non-empty image, got shape \(0, 8, 3\)"),
    ],
)
def test_validate_frame_rejects_bad_images(image: object, pattern: str) -> None:
    with pytest.raises(FrameError, match=pattern):
        validate_frame(frame_of(image))


@pytest.mark.parametrize("side_m", [0.0, -1.0, float("nan"), float("inf")])
def test_validate_frame_rejects_bad_footprints(side_m: float) -> None:
    with pytest.raises(FrameError, match="footprint side_m > 0"):
        validate_frame(frame_of(np.zeros((4, 4, 3), np.uint8), side_m=side_m))
    with pytest.raises(FrameError, match="finite footprint centre"):
        validate_frame(frame_of(np.zeros((4, 4, 3), np.uint8), cx=float("nan")))
    with pytest.raises(FrameError, match="expected a Frame"):
        validate_frame(np.zeros((4, 4, 3), np.uint8))  # type: ignore[arg-type]
    validate_frame(frame_of(np.zeros((4, 4, 3), np.uint8)))  # a good one passes


@pytest.mark.parametrize("alt_m", [0.0, -7.0, float("nan"), float("inf")])
def test_validate_frame_rejects_a_footprint_altitude_that_is_not_positive(alt_m: float) -> None:
    """A frame that says it was taken from no sensible altitude is skipped, not folded into the
    map with a noise scale it cannot have."""
    good = frame_of(np.zeros((4, 4, 3), np.uint8))
    bad = Frame(
        good.image,
        Footprint(good.footprint.center_x_m, good.footprint.center_y_m, good.footprint.side_m, alt_m=alt_m),
        good.time_s,
    )
    with pytest.raises(FrameError, match="alt_m to be None or finite and > 0"):
        validate_frame(bad)
    validate_frame(Frame(good.image, Footprint(0.0, 0.0, 1.0, alt_m=14.0), 0.0))


def test_weed_mask_is_the_red_class() -> None:
    pixels = np.array(
        [[[255, 0, 0], [128, 127, 127], [127, 0, 0], [255, 128, 0], [255, 0, 128], [0, 255, 0]]],
        np.uint8,
    )
    assert weed_mask(pixels).tolist() == [[True, True, False, False, False, False]]
    with pytest.raises(FrameError):
        weed_mask(np.zeros((3, 3), np.uint8))


def test_weed_mask_thresholds_every_channel_value() -> None:
    """Every (R, G, B) on a lattice through the 127/128 threshold against the comparisons."""
    levels = np.array([0, 1, 126, 127, 128, 129, 200, 254, 255], np.uint8)
    r, g, b = np.meshgrid(levels, levels, levels, indexing="ij")
    img = np.stack([r.ravel(), g.ravel(), b.ravel()], axis=1).reshape(1, -1, 3)
    want = (img[..., 0] >= 128) & (img[..., 1] < 128) & (img[..., 2] < 128)
    np.testing.assert_array_equal(weed_mask(img), want)


def test_one_sample_per_frame() -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    img[2:5, 3:9] = RED  # 18 px
    xy, frac = observations(frame_of(img))
    assert xy.shape == (1, 2) and frac.shape == (1,)
    np.testing.assert_allclose(xy, [[10.0, 20.0]])
    np.testing.assert_allclose(frac, [0.18])


def test_sub_cells_follow_image_orientation() -> None:
    img = np.zeros((8, 8, 3), np.uint8)
    img[0:4, 4:8] = RED  # image rows 0-3 are north, cols 4-7 east: the NE quarter
    img[7, 0] = RED  # one pixel at the SW corner
    xy, frac = observations(frame_of(img, side_m=4.0, cx=10.0, cy=20.0), cells_per_side=2)
    np.testing.assert_allclose(xy, [[9.0, 21.0], [11.0, 21.0], [9.0, 19.0], [11.0, 19.0]])
    np.testing.assert_allclose(frac, [0.0, 1.0, 1 / 16, 0.0])


def test_uneven_sub_cells_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    img = np.where(rng.random((10, 13, 1)) < 0.3, np.uint8(255), np.uint8(0)) * np.array([1, 0, 0], np.uint8)
    frame = frame_of(img.astype(np.uint8), side_m=2.6, cx=5.0, cy=5.0)
    xy, frac = observations(frame, cells_per_side=3)
    red = img[..., 0] == 255
    row_edges, col_edges = [0, 3, 7, 10], [0, 4, 9, 13]  # round(linspace(0, side, 4))
    want_frac, want_xy = [], []
    for i in range(3):
        for j in range(3):
            block = red[row_edges[i] : row_edges[i + 1], col_edges[j] : col_edges[j + 1]]
            want_frac.append(block.mean())
            x = 5.0 - 1.3 + (col_edges[j] + col_edges[j + 1]) / 2 * 2.6 / 13
            y = 5.0 + 1.3 - (row_edges[i] + row_edges[i + 1]) / 2 * 2.6 / 10
            want_xy.append((x, y))
    np.testing.assert_allclose(frac, want_frac)
    np.testing.assert_allclose(xy, want_xy)


def test_cells_per_side_errors() -> None:
    frame = frame_of(np.zeros((10, 12, 3), np.uint8))
    for bad in (0, -1, 11):
        with pytest.raises(ValueError, match=r"cells_per_side in \[1, 10\]"):
            observations(frame, cells_per_side=bad)
    with pytest.raises(ValueError, match="cells_per_side to be an integer"):
        observations(frame, cells_per_side=1.5)  # type: ignore[arg-type]
    xy, frac = observations(frame, cells_per_side=10)
    assert xy.shape == (100, 2) and frac.shape == (100,) and not frac.any()
    with pytest.raises(FrameError):
        observations(frame_of(np.zeros((10, 12), np.uint8)))
