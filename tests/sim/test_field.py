"""Fields: label images, the synthetic generator, ground truth and crops, against brute force."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from agent.camera.frame import Footprint
from agent.mapping.grid import Grid
from sim.field import (
    Field,
    FieldError,
    auto_closing_px,
    component_gap_px,
    row_spacing_px,
)
from sim.synthetic import default_gsd_m, synthetic_layout

REAL_GT = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "weedmap" / "000_gt.png"
RED, GREEN = (255, 0, 0), (0, 255, 0)


def write_rgb(path: Path, rgb: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))
    return path


def corner_image() -> np.ndarray:
    """40 rows x 60 cols RGB, north up: a 5x10 weed block in the NE corner, crop along the west."""
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[0:5, 50:60] = RED  # image rows 0-4 = the north edge, cols 50-59 = the east edge
    rgb[:, 0:3] = GREEN
    return rgb


@pytest.fixture
def corner_field(tmp_path: Path) -> Field:
    return Field.from_label_image(write_rgb(tmp_path / "corner.png", corner_image()), 0.1)


def random_field(seed: int, shape: tuple[int, int] = (37, 53), gsd_m: float = 0.1) -> Field:
    rng = np.random.default_rng(seed)
    labels = rng.choice(np.array([0, 1, 2], np.uint8), size=shape, p=[0.5, 0.3, 0.2])
    return Field(labels=labels, field_mask=labels > 0, gsd_m=gsd_m, name="random")


def brute_window(field: Field, x_m: float, y_m: float, side_m: float) -> np.ndarray:
    """Bool (rows, cols): pixels whose centre lies within half of the ``round(side/gsd)``-px window."""
    g = field.gsd_m
    half = round(side_m / g) * g / 2.0
    rows, cols = field.labels.shape
    cx = (np.arange(cols) + 0.5) * g
    cy = (np.arange(rows) + 0.5) * g
    return (np.abs(cy - y_m) < half)[:, None] & (np.abs(cx - x_m) < half)[None, :]


# ------------------------------------------------------------------ label images


def test_label_image_is_flipped_so_row_zero_is_south(corner_field: Field) -> None:
    f = corner_field
    assert f.labels.shape == (40, 60) and f.labels.dtype == np.uint8
    assert f.width_m == pytest.approx(6.0) and f.height_m == pytest.approx(4.0)
    assert np.all(f.labels[35:40, 50:60] == 2)  # north rows are the last rows
    assert f.n_weed_px == 50 and np.count_nonzero(f.weed_mask) == 50
    assert np.all(f.labels[:, 0:3] == 1)
    assert f.name == "corner"
    # the weed block is at x 5..6 m, y 3.5..4 m in the field frame
    assert f.truth_fraction(np.array([[5.5, 3.75]]), 0.5)[0] == pytest.approx(1.0)
    assert f.truth_fraction(np.array([[5.5, 0.25]]), 0.5)[0] == 0.0


@pytest.mark.parametrize("closing_m", [0.5, None])
def test_field_mask_closes_gaps_and_fills_holes(tmp_path: Path, closing_m: float | None) -> None:
    rgb = np.zeros((40, 40, 3), np.uint8)
    rgb[10:30, 10] = rgb[10:30, 29] = rgb[10, 10:30] = rgb[29, 10:30] = GREEN  # a square outline
    # two 2-px gaps, narrower than the 0.5 m (5 px) kernel, and than the automatic one: no rows,
    # so the median gap between the labelled regions (3 px centre to centre, a 3 px kernel)
    rgb[10, 15:17] = rgb[20:22, 29] = 0
    rgb[35, 35] = RED  # a lone weed outside it
    f = Field.from_label_image(write_rgb(tmp_path / "ring.png", rgb), 0.1, closing_m=closing_m)
    expected = np.zeros((40, 40), bool)
    expected[10:30, 10:30] = True
    expected[35, 35] = True
    np.testing.assert_array_equal(f.field_mask, expected[::-1])
    assert f.field_area_m2 == pytest.approx(401 * 0.01)
    assert f.contains(np.array([[2.0, 2.0], [1.05, 2.0]])).tolist() == [True, True]
    assert f.contains(np.array([[0.5, 0.5], [-0.1, 2.0], [np.nan, 1.0]])).tolist() == [False] * 3


def test_label_image_errors(tmp_path: Path) -> None:
    with pytest.raises(FieldError, match=r"nope\.png: no such file"):
        Field.from_label_image(tmp_path / "nope.png", 0.01)
    text = tmp_path / "notes.png"
    text.write_text("this is not an image")
    with pytest.raises(FieldError, match=r"notes\.png: not a readable image"):
        Field.from_label_image(text, 0.01)
    black = write_rgb(tmp_path / "black.png", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(FieldError, match=r"black\.png: no labelled pixels .*\(255,0,0\)"):
        Field.from_label_image(black, 0.01)
    gray = tmp_path / "gray.png"
    cv2.imwrite(str(gray), np.full((8, 8), 255, np.uint8))
    with pytest.raises(FieldError, match=r"gray\.png: expected a 3-channel RGB image, got 1 channel"):
        Field.from_label_image(gray, 0.01)
    good = write_rgb(tmp_path / "good.png", corner_image())
    for bad in (0.0, -0.01, float("nan"), "wide"):
        with pytest.raises(FieldError, match=r"good\.png: gsd_m must be a .*number > 0"):
            Field.from_label_image(good, bad)  # type: ignore[arg-type]


def test_field_constructor_validates() -> None:
    labels = np.zeros((4, 4), np.uint8)
    with pytest.raises(FieldError, match="labels must be 0 .* found 3"):
        Field(labels=labels + 3, field_mask=np.ones((4, 4), bool), gsd_m=0.1, name="x")
    with pytest.raises(FieldError, match=r"field_mask must be a bool array of shape \(4, 4\)"):
        Field(labels=labels, field_mask=np.ones((4, 5), bool), gsd_m=0.1, name="x")
    with pytest.raises(FieldError, match="gsd_m must be"):
        Field(labels=labels, field_mask=np.ones((4, 4), bool), gsd_m=0.0, name="x")
    f = Field(labels=labels, field_mask=np.ones((4, 4), bool), gsd_m=0.1, name="x")
    with pytest.raises(ValueError):
        f.labels[0, 0] = 2  # read-only: the field is immutable


# ------------------------------------------------------------------ ground truth


@pytest.mark.parametrize("window_m", [0.3, 0.4, 1.17, 2.0])
def test_truth_fraction_matches_brute_force(window_m: float) -> None:
    f = random_field(1)
    rng = np.random.default_rng(2)
    # points over and beyond the image (5.3 x 3.7 m), so windows hang off every edge and corner
    pts = rng.uniform([-1.0, -1.0], [6.3, 4.7], size=(300, 2))
    got = f.truth_fraction(pts, window_m)
    n = round(window_m / f.gsd_m)
    want = [np.count_nonzero(f.weed_mask & brute_window(f, x, y, window_m)) / n**2 for x, y in pts]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_truth_fraction_edges() -> None:
    f = random_field(3, shape=(40, 40))
    whole = f.truth_fraction(np.array([[2.0, 2.0]]), 4.0)[0]
    assert whole == pytest.approx(f.n_weed_px / f.labels.size)
    assert f.truth_fraction(np.array([[-5.0, -5.0], [50.0, 2.0]]), 2.0).tolist() == [0.0, 0.0]
    # a window centred on the SW corner sees one quarter of its pixels inside the image
    corner = f.truth_fraction(np.array([[0.0, 0.0]]), 2.0)[0]
    assert corner == pytest.approx(np.count_nonzero(f.weed_mask[:10, :10]) / 400)
    assert f.truth_fraction(np.array([1.0, 1.0]), 1.0).shape == (1,)
    with pytest.raises(ValueError, match="window_m > 0"):
        f.truth_fraction(np.array([[1.0, 1.0]]), 0.0)
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        f.truth_fraction(np.zeros((3, 3)), 1.0)


def test_footprint_slices_match_brute_force_and_clip() -> None:
    f = random_field(4)
    rng = np.random.default_rng(5)
    for x, y in rng.uniform([-1.5, -1.5], [6.8, 5.2], size=(100, 2)):
        fp = Footprint(center_x_m=float(x), center_y_m=float(y), side_m=1.37)
        rows, cols = f.footprint_slices(fp)
        got = np.zeros(f.labels.shape, bool)
        got[rows, cols] = True
        np.testing.assert_array_equal(got, brute_window(f, x, y, 1.37))
        assert 0 <= rows.start <= rows.stop <= 37 and 0 <= cols.start <= cols.stop <= 53
    rows, cols = f.footprint_slices(Footprint(center_x_m=-10.0, center_y_m=2.0, side_m=1.0))
    assert f.labels[rows, cols].size == 0


def test_random_points_are_uniform_over_the_mask() -> None:
    mask = np.zeros((100, 200), bool)
    mask[10:30, 20:60] = True  # 800 px
    mask[50:90, 100:180] = True  # 3200 px
    f = Field(labels=mask.astype(np.uint8), field_mask=mask, gsd_m=0.05, name="two")
    pts = f.random_points(20000, seed=7)
    assert pts.shape == (20000, 2) and f.contains(pts).all()
    in_small = np.mean(pts[:, 0] < 3.0 + 1e-9)
    assert in_small == pytest.approx(0.2, abs=0.015)
    np.testing.assert_array_equal(pts, f.random_points(20000, seed=7))
    assert not np.array_equal(pts, f.random_points(20000, seed=8))
    # a sparse mask (two pixels in opposite corners) takes the direct path
    sparse = np.zeros((300, 300), bool)
    sparse[0, 0] = sparse[299, 299] = True
    fs = Field(labels=sparse.astype(np.uint8), field_mask=sparse, gsd_m=0.1, name="sparse")
    sp = fs.random_points(1000, seed=1)
    assert fs.contains(sp).all()
    assert np.mean(sp[:, 0] < 0.1) == pytest.approx(0.5, abs=0.06)
    assert fs.random_points(0, seed=1).shape == (0, 2)
    empty = Field(labels=sparse.astype(np.uint8), field_mask=np.zeros_like(sparse), gsd_m=0.1, name="e")
    with pytest.raises(ValueError, match="'e': the field mask is empty"):
        empty.random_points(10, seed=1)


def test_grid_maps_follow_the_grid_orientation(corner_field: Field) -> None:
    grid = Grid(origin_m=(0.0, 0.0), cell_m=0.5, shape=(8, 12))  # 6 x 4 m
    truth = corner_field.truth_on_grid(grid, 0.5)
    assert truth.shape == (8, 12)
    # weed block at x 5..6, y 3.5..4: the two north-east cells [iy=7, ix=10..11]
    expected = np.zeros((8, 12))
    expected[7, 10:12] = 1.0
    np.testing.assert_allclose(truth, expected)
    np.testing.assert_allclose(truth.ravel(), corner_field.truth_fraction(grid.centers_m(), 0.5))
    mask = corner_field.mask_on_grid(Grid(origin_m=(0.0, 0.0), cell_m=0.5, shape=(10, 14)))
    assert mask.shape == (10, 14)
    np.testing.assert_array_equal(mask[:8, :12], corner_field.field_mask[2::5, 2::5][:8, :12])
    assert not mask[8:].any() and not mask[:, 12:].any()  # beyond the image


def test_ground_on_grid_holds_every_cell_with_field_pixels() -> None:
    """A 1.0 x 0.7 m field at 0.1 m/px on 0.4 m cells: the east column of cells (x 0.8..1.2) has
    its centres outside the field but holds field pixels, so it is ground; beyond it nothing is."""
    labels = np.zeros((7, 10), np.uint8)
    f = Field(labels=labels, field_mask=np.ones((7, 10), bool), gsd_m=0.1, name="x")
    grid = Grid(origin_m=(0.0, 0.0), cell_m=0.4, shape=(3, 3))
    ground = f.ground_on_grid(grid)
    assert ground.tolist() == [[True, True, True], [True, True, True], [False, False, False]]
    assert f.mask_on_grid(grid).tolist() == [[True, True, False], [True, True, False], [False, False, False]]
    brute = np.zeros(grid.shape, bool)  # every pixel centre, one at a time
    for r in range(7):
        for c in range(10):
            iy, ix = grid.cell_of(np.array([[(c + 0.5) * 0.1, (r + 0.5) * 0.1]]))
            brute[iy[0], ix[0]] = True
    np.testing.assert_array_equal(ground, brute)


# ------------------------------------------------------------------ crops


def reference_crop(field: Field, fp: Footprint, pad: int = 100) -> np.ndarray:
    """Labels of the footprint window, north up, by padding the whole image (no clipping logic)."""
    g = field.gsd_m
    n = round(fp.side_m / g)
    padded = np.pad(field.labels, pad)
    inside = brute_window(
        Field(labels=padded, field_mask=padded > 0, gsd_m=g, name="pad"),
        fp.center_x_m + pad * g, fp.center_y_m + pad * g, fp.side_m,
    )  # fmt: skip
    rows, cols = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
    assert rows.size == n and cols.size == n
    return padded[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1][::-1]


def test_rgb_crop_puts_the_ne_weed_block_in_the_right_place(corner_field: Field) -> None:
    fp = Footprint(center_x_m=6.0, center_y_m=4.0, side_m=2.0)  # centred on the NE image corner
    img = corner_field.rgb_crop(fp, 20)
    assert img.shape == (20, 20, 3) and img.dtype == np.uint8
    red = np.all(img == RED, axis=2)
    expected = np.zeros((20, 20), bool)
    expected[10:15, 0:10] = True  # y 3.5..4 -> rows 10-14 (row 0 = y 5, north); x 5..6 -> cols 0-9
    np.testing.assert_array_equal(red, expected)
    assert not img[:10].any() and not img[:, 10:].any()  # north of and east of the image: black
    big = corner_field.rgb_crop(fp, 40)  # nearest-neighbour upsampling doubles the block
    expected_big = np.zeros((40, 40), bool)
    expected_big[20:30, 0:20] = True
    np.testing.assert_array_equal(np.all(big == RED, axis=2), expected_big)
    colours = {tuple(c) for c in corner_field.rgb_crop(fp, 7).reshape(-1, 3)}
    assert colours <= {(0, 0, 0), RED, GREEN}  # labels never blend


@pytest.mark.parametrize(
    "cx, cy",
    # near the four corners, off each edge, and in the middle (off pixel-edge ties)
    [(0.02, 0.03), (5.27, 0.01), (0.04, 3.68), (5.31, 3.72), (2.61, -0.43), (-0.33, 1.92), (2.66, 1.87)],
)
def test_rgb_crop_at_corners_and_edges_matches_padded_reference(cx: float, cy: float) -> None:
    f = random_field(6)
    fp = Footprint(center_x_m=cx, center_y_m=cy, side_m=1.5)
    img = f.rgb_crop(fp, 15)
    labels = reference_crop(f, fp)
    palette = np.array([[0, 0, 0], [0, 255, 0], [255, 0, 0]], np.uint8)
    np.testing.assert_array_equal(img, palette[labels])


def test_rgb_crop_outside_and_errors() -> None:
    f = random_field(7)
    far = f.rgb_crop(Footprint(center_x_m=100.0, center_y_m=100.0, side_m=1.0), 12)
    assert far.shape == (12, 12, 3) and not far.any()
    with pytest.raises(ValueError, match="out_px"):
        f.rgb_crop(Footprint(center_x_m=1.0, center_y_m=1.0, side_m=1.0), 0)
    with pytest.raises(ValueError, match="side_m > 0"):
        f.rgb_crop(Footprint(center_x_m=1.0, center_y_m=1.0, side_m=-1.0), 10)


# ------------------------------------------------------------------ synthetic fields


def test_synthetic_is_seeded_and_sized() -> None:
    a = Field.synthetic(seed=11, size_m=(30.0, 20.0))
    b = Field.synthetic(seed=11, size_m=(30.0, 20.0))
    c = Field.synthetic(seed=12, size_m=(30.0, 20.0))
    np.testing.assert_array_equal(a.labels, b.labels)
    assert not np.array_equal(a.labels, c.labels)
    assert a.gsd_m == 0.0104 and a.labels.shape == (round(20 / 0.0104), round(30 / 0.0104))
    assert a.field_mask.all() and a.field_area_m2 == pytest.approx(30 * 20, rel=1e-3)
    assert set(np.unique(a.labels)) == {0, 1, 2}
    assert default_gsd_m((300.0, 300.0)) == pytest.approx(0.075)


def test_synthetic_300m_field_is_about_4000px_and_quick() -> None:
    t0 = time.perf_counter()
    f = Field.synthetic(seed=0, size_m=(300.0, 300.0))
    elapsed_s = time.perf_counter() - t0
    print(f"300 m synthetic field: {f.labels.shape} px at {f.gsd_m} m/px in {elapsed_s:.2f} s")
    assert f.labels.shape == (4000, 4000) and f.gsd_m == pytest.approx(0.075)
    crop_frac = np.mean(f.labels == 1)
    weed_frac = f.n_weed_px / f.labels.size
    assert 0.05 < crop_frac < 0.3 and 0.0 < weed_frac < 0.02


def test_synthetic_weeds_are_clustered_in_patches() -> None:
    lay = synthetic_layout(seed=5, size_m=(40.0, 40.0), gsd_m=0.02, n_patches=6, weed_density=0.3)
    rows, cols = lay.labels.shape
    cx = (np.arange(cols) + 0.5) * lay.gsd_m
    cy = (np.arange(rows) + 0.5) * lay.gsd_m
    in_patch = np.zeros(lay.labels.shape, bool)
    for (px, py), r in zip(lay.patch_centres_m, lay.patch_radii_m):
        in_patch |= ((cx[None, :] - px) ** 2 + (cy[:, None] - py) ** 2) <= r**2
    weed = lay.labels == 2
    inside, outside = weed[in_patch].mean(), weed[~in_patch].mean()
    print(f"weed fraction inside patches {inside:.4f}, outside {outside:.5f}")
    assert inside > 0.08 and inside > 20 * outside
    assert 0 < np.count_nonzero(weed & ~in_patch)  # a few isolated weeds (and patch tails)
    # a field without patches has only the isolated weeds: far fewer
    none = synthetic_layout(seed=5, size_m=(40.0, 40.0), gsd_m=0.02, n_patches=0)
    assert np.count_nonzero(none.labels == 2) < 0.05 * np.count_nonzero(weed)


@pytest.mark.parametrize("heading_deg, axis", [(0.0, 0), (90.0, 1)])
def test_synthetic_crop_rows_follow_heading_and_spacing(heading_deg: float, axis: int) -> None:
    f = Field.synthetic(
        seed=2, size_m=(20.0, 20.0), gsd_m=0.02, n_patches=0, row_spacing_m=0.5,
        row_heading_deg=heading_deg,
    )  # fmt: skip
    # rows running north (heading 0) vary across columns; rows running east across rows
    profile = (f.labels == 1).mean(axis=axis)
    spectrum = np.abs(np.fft.rfft(profile - profile.mean()))
    freq_per_m = np.fft.rfftfreq(profile.size, d=f.gsd_m)
    assert freq_per_m[np.argmax(spectrum)] == pytest.approx(1 / 0.5, abs=0.06)
    other = (f.labels == 1).mean(axis=1 - axis)
    assert other.std() < 0.2 * profile.std()  # flat along the rows


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"size_m": (0.0, 30.0)}, "size_m width must be a finite number > 0"),
        ({"size_m": (30.0,)}, "size_m must be two numbers"),
        ({"gsd_m": -1.0}, "gsd_m must be a finite number > 0"),
        ({"n_patches": -1}, "n_patches must be an integer >= 0"),
        ({"n_patches": 2.5}, "n_patches must be an integer >= 0"),
        ({"patch_radius_m": 0.0}, "patch_radius_m must be"),
        ({"weed_density": 1.5}, r"weed_density must be in \[0, 1\]"),
        ({"row_spacing_m": float("nan")}, "row_spacing_m must be"),
        ({"row_width_m": 0.6}, "row_width_m must be smaller than row_spacing_m"),
        ({"plant_radius_m": -0.01}, "plant_radius_m must be"),
        ({"row_heading_deg": float("inf")}, "row_heading_deg must be finite"),
        ({"size_m": (300.0, 300.0), "gsd_m": 0.0104}, "pixels, more than the .* allowed"),
    ],
)
def test_synthetic_parameter_validation(kwargs: dict[str, Any], pattern: str) -> None:
    args: dict[str, Any] = {"seed": 0, "size_m": (30.0, 30.0)} | kwargs
    with pytest.raises(FieldError, match=pattern):
        Field.synthetic(**args)


# ------------------------------------------------------------------ WeedMap field 000


needs_000 = pytest.mark.skipif(not REAL_GT.is_file(), reason=f"WeedMap ground truth not found at {REAL_GT}")


@pytest.fixture(scope="module")
def weedmap000() -> Field:
    """WeedMap 000 at its own GSD, read once for the module (a few seconds)."""
    return Field.from_label_image(REAL_GT, 0.0104)


@needs_000
def test_weedmap_000_weed_fraction_and_field_area(weedmap000: Field) -> None:
    f = weedmap000
    assert f.labels.shape == (5854, 5995)
    weed_pct = 100.0 * f.n_weed_px / f.labels.size
    crop_pct = 100.0 * np.count_nonzero(f.labels == 1) / f.labels.size
    print(f"WeedMap 000: weed {weed_pct:.3f} %, crop {crop_pct:.3f} %, field {f.field_area_m2:.0f} m^2")
    assert weed_pct == pytest.approx(2.34, abs=0.02)
    assert crop_pct == pytest.approx(2.52, abs=0.02)
    # ~1,600 m^2 closed and filled: 1,547 with the former fixed 0.5 m kernel (49 px), 1,556
    # with the automatic one (one row spacing, 52.7 px: 53 px)
    assert f.field_area_m2 == pytest.approx(1546.9, rel=0.01)
    assert f.warnings == ()
    pts = f.random_points(5000, seed=0)
    assert f.contains(pts).all()
    truth = f.truth_fraction(pts, 4.15)
    assert 0.0 < truth.mean() < 0.2 and math.isfinite(truth.max())


@needs_000
def test_weedmap_000_mask_follows_its_rows_at_any_gsd(weedmap000: Field) -> None:
    """Read at 3x its GSD (rows 1.6 m apart in field metres), 000 keeps the same mask: the
    automatic closing is one row spacing in pixels. A fixed 0.5 m kernel (17 px there) left
    about a quarter of it."""
    coarse = Field.from_label_image(REAL_GT, 0.0312)
    fine_frac, coarse_frac = weedmap000.field_mask.mean(), coarse.field_mask.mean()
    print(f"field mask: {100 * fine_frac:.2f} % of the image at 0.0104 m/px, {100 * coarse_frac:.2f} % at 0.0312")
    assert coarse_frac == pytest.approx(fine_frac, rel=0.03)
    assert 0.40 < fine_frac < 0.42  # the strip: 41 % of the image
    assert coarse.warnings == () and weedmap000.warnings == ()
    assert coarse.field_area_m2 == pytest.approx(9 * weedmap000.field_area_m2, rel=0.03)
    labelled = (weedmap000.labels > 0).view(np.uint8)
    assert row_spacing_px(labelled) == pytest.approx(52.7, abs=1.0)  # 0.55 m rows at 1.04 cm/px


def rows_image(spacing_px: int = 60, width_px: int = 4, angle_deg: float = 0.0) -> np.ndarray:
    """480 x 640 RGB, north up: crop rows ``width_px`` wide every ``spacing_px`` inside a
    400 x 560 px rectangle (black around it), turned by ``angle_deg``, and a few weeds on them."""
    labels: np.ndarray = np.zeros((480, 640), np.uint8)
    for c in range(40, 600, spacing_px):
        labels[40:440, c : c + width_px] = 1
    labels[200:210, 100:104] = 2
    if angle_deg:
        rot = cv2.getRotationMatrix2D((320.0, 240.0), angle_deg, 1.0)
        labels = cv2.warpAffine(labels, rot, (640, 480), flags=cv2.INTER_NEAREST)
    return np.array([[0, 0, 0], GREEN, RED], np.uint8)[labels]


@pytest.mark.parametrize("angle_deg", [0.0, 37.0])
def test_row_spacing_is_measured_at_any_heading(angle_deg: float) -> None:
    labelled = np.asarray(rows_image(angle_deg=angle_deg).any(axis=2), dtype=np.uint8)
    assert row_spacing_px(labelled) == pytest.approx(60.0, abs=2.0)
    assert auto_closing_px(labelled)[0] in range(59, 63)


def test_no_rows_no_spacing() -> None:
    rng = np.random.default_rng(0)
    blobs = np.zeros((600, 600), np.uint8)
    for _ in range(80):
        cv2.circle(blobs, (int(rng.integers(0, 600)), int(rng.integers(0, 600))), int(rng.integers(2, 15)), 1, -1)
    assert row_spacing_px(blobs) is None
    two = np.zeros((50, 50), np.uint8)
    two[10:20, 5:10] = two[10:20, 20:25] = 1  # 10 background columns between them: 11 px apart
    assert row_spacing_px(two) is None and component_gap_px(two) == pytest.approx(11.0)
    assert auto_closing_px(two)[0] == 11
    one = np.zeros((50, 50), np.uint8)
    one[10:20, 5:10] = 1
    assert component_gap_px(one) is None and auto_closing_px(one)[0] == 1


def test_rows_far_apart_the_automatic_closing_bridges_and_a_tiny_one_warns(tmp_path: Path) -> None:
    png = write_rgb(tmp_path / "rows.png", rows_image(spacing_px=60))
    for gsd_m in (0.01, 0.03):  # rows 0.6 m or 1.8 m apart: the same mask
        auto = Field.from_label_image(png, gsd_m)
        assert auto.warnings == ()
        covered = auto.field_mask[40:440, 40:580].mean()
        assert covered > 0.98 and auto.field_mask.sum() < 1.02 * 400 * 544
    tiny = Field.from_label_image(png, 0.01, closing_m=0.05)  # 5 px: the 56 px gaps stay open
    assert tiny.field_mask.mean() < 0.1
    assert len(tiny.warnings) == 1
    assert "rows.png" in tiny.warnings[0] and "covers 7 % of" in tiny.warnings[0]
    assert "closing_m" in tiny.warnings[0] and "5 px = 0.05 m" in tiny.warnings[0]
    assert Field.synthetic(seed=0, size_m=(10.0, 10.0), gsd_m=0.05).warnings == ()


def test_closing_m_must_be_positive(tmp_path: Path) -> None:
    good = write_rgb(tmp_path / "good.png", corner_image())
    for bad in (0.0, -1.0, float("inf"), "wide"):
        with pytest.raises(FieldError, match=r"good\.png: closing_m must be a finite number > 0"):
            Field.from_label_image(good, 0.1, closing_m=bad)  # type: ignore[arg-type]


def test_validate_prints_the_field_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agent.cli import main

    write_rgb(tmp_path / "rows.png", rows_image(spacing_px=60))
    mission = tmp_path / "m.yaml"
    # start on the first row (x 0.41 m, y 2.4 m): inside even the rows-only mask
    mission.write_text(
        "field: {image: rows.png, gsd_m: 0.01, closing_m: 0.05}\n"
        "vehicle: {start_m: [0.41, 2.4], alt_m: 2.0}\n"
        "failsafe: {min_alt_m: 1.0}\n"
    )
    assert main(["validate", str(mission)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "field.closing_m" in err and "ok" in err
    mission.write_text("field: {image: rows.png, gsd_m: 0.01}\n")
    assert main(["validate", str(mission)]) == 0
    assert "warning" not in capsys.readouterr().err
