"""The fidelity evaluation on a small synthetic label image: protocol, outputs, metrics, references."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import imagehash
import numpy as np
import pytest
from PIL import Image
from skimage.metrics import structural_similarity

from sim.fidelity import (
    PAPER_MAP000,
    FidelitySettings,
    evaluation_image,
    grid_map,
    image_metrics,
    markdown_table,
    run_fidelity,
    run_trial,
    summarise,
    worse_than_paper,
)
from sim.field import Field

SMALL = FidelitySettings(grid_cells=64, n_samples=80, crop_px=100, phash_size=16)


def _label_png(path: Path) -> Path:
    """A 1200 × 1600 px RGB label image (north up): crop rows, two red weed patches."""
    rgb = np.zeros((1200, 1600, 3), np.uint8)
    rgb[:, ::40, 1] = 255  # crop rows
    yy, xx = np.mgrid[0:1200, 0:1600]
    patches = ((xx - 400) ** 2 + (yy - 300) ** 2 < 150**2) | ((xx - 1200) ** 2 + (yy - 900) ** 2 < 250**2)
    rng = np.random.default_rng(0)
    weed = patches & (rng.random(patches.shape) < 0.5)
    rgb[weed] = (255, 0, 0)
    cv2.imwrite(str(path), rgb[:, :, ::-1])
    return path


def _strip_field() -> Field:
    """A 16 × 12 m image whose field is a strip turned 40° with a weed patch; black around it."""
    labels = np.zeros((1200, 1600), np.uint8)
    corners = cv2.boxPoints(((800.0, 600.0), (1500.0, 500.0), 40.0)).astype(np.int32)
    mask = cv2.fillPoly(np.zeros_like(labels), [corners], 1).astype(bool)
    labels[mask] = 1
    yy, xx = np.mgrid[0:1200, 0:1600]
    weed = mask & ((xx - 1000) ** 2 + (yy - 700) ** 2 < 180**2)
    labels[weed & (np.random.default_rng(2).random(labels.shape) < 0.6)] = 2
    return Field(labels=labels, field_mask=mask, gsd_m=0.01, name="strip")


def test_image_metrics_are_zero_for_equal_images_and_match_the_references() -> None:
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 1, size=(64, 64))
    b = np.clip(a + rng.normal(0, 0.04, size=a.shape), 0, 1)
    same = image_metrics(a, a, 16)
    assert same == {"one_minus_ssim": 0.0, "one_minus_ssim_unit": 0.0, "hamming": 0.0, "mse": 0.0}
    m = image_metrics(a, b, 16)
    assert m["mse"] == pytest.approx(np.mean((255 * (a - b)) ** 2))
    assert m["one_minus_ssim"] == pytest.approx(1 - structural_similarity(a, b, data_range=255.0))
    assert m["one_minus_ssim_unit"] == pytest.approx(1 - structural_similarity(a, b, data_range=1.0))
    as_8bit = [Image.fromarray(np.round(255 * x).astype(np.uint8)) for x in (a, b)]
    assert m["hamming"] == imagehash.phash(as_8bit[0], hash_size=16) - imagehash.phash(as_8bit[1], hash_size=16)
    assert 0 < m["hamming"] <= 256
    # the 8-bit data range on [0, 1] images: SSIM's constants grow 255²-fold and dominate the
    # local variances (≈ 1/6 here), so 1 − SSIM shrinks by (0.03·255)² / (1/6) ≈ 350
    assert 200 < m["one_minus_ssim_unit"] / m["one_minus_ssim"] < 255.0**2
    assert image_metrics(a, b, 16, ssim_data_range=1.0)["one_minus_ssim"] == pytest.approx(m["one_minus_ssim_unit"])
    with pytest.raises(ValueError, match="one shape"):
        image_metrics(a, b[:-1], 16)


def test_evaluation_image_scales_over_the_field_and_blacks_out_the_rest() -> None:
    mean = np.array([[-0.5, 0.1, 0.3], [0.2, 0.5, 9.0]])
    mask = np.array([[False, True, True], [True, True, False]])
    np.testing.assert_allclose(evaluation_image(mean, mask), [[0.0, 0.0, 0.5], [0.25, 1.0, 0.0]])
    np.testing.assert_allclose(evaluation_image(mean, None), (mean + 0.5) / 9.5)
    np.testing.assert_array_equal(evaluation_image(np.full((2, 3), 0.4), mask), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="mask of shape"):
        evaluation_image(mean, mask[:, :2])
    with pytest.raises(ValueError, match="at least one cell"):
        evaluation_image(mean, np.zeros_like(mask))


def test_settings_name_the_protocol_and_keep_the_earlier_one() -> None:
    paper = FidelitySettings()
    assert (paper.grid_cells, paper.crop_px, paper.phash_size, paper.field_only, paper.ssim_data_range) == (
        256,
        150,
        64,
        True,
        255.0,
    )
    old = FidelitySettings.unmasked(grid_cells=64)
    assert (old.field_only, old.ssim_data_range, old.grid_cells) == (False, 1.0, 64)
    assert "field only" in paper.describe() and "no mask" in old.describe()
    with pytest.raises(ValueError, match="power of two"):
        FidelitySettings(grid_cells=100)
    with pytest.raises(ValueError, match="ssim_data_range"):
        FidelitySettings(ssim_data_range=0.0)


def test_grid_map_follows_the_weed(tmp_path: Path) -> None:
    field = Field.from_label_image(_label_png(tmp_path / "f.png"), 0.01)
    grid, mean = grid_map(field, SMALL, seed=0)
    assert mean.shape == (64, 64) and grid.cell_m == pytest.approx(16.0 / 64)
    # the big patch: image column 1200, row 900 from the top → (12 m, 3 m) in the field frame
    iy, ix = grid.cell_of(np.array([[12.0, 3.0]]))
    hot = mean[iy[0], ix[0]]
    iy0, ix0 = grid.cell_of(np.array([[14.0, 11.0]]))
    assert hot > 0.1 > mean[iy0[0], ix0[0]]


def test_a_trial_represents_the_field_only_image() -> None:
    field = _strip_field()
    settings = FidelitySettings(
        grid_cells=64, n_samples=80, crop_px=100, phash_size=16, representations=("quadtree", "hexagon")
    )
    trial = run_trial(field, settings, seed=1)
    mask = field.mask_on_grid(trial.grid)
    assert 0.2 < mask.mean() < 0.8
    np.testing.assert_array_equal(trial.image, evaluation_image(trial.grid_map, mask))
    assert np.all(trial.image[~mask] == 0.0) and trial.image[mask].max() == 1.0
    rows = {r["representation"]: r for r in trial.rows}
    for name, render in trial.renders.items():
        expect = image_metrics(trial.image, render, 16, 255.0)
        assert all(rows[name][k] == pytest.approx(v) for k, v in expect.items())
    unmasked = run_trial(
        field,
        FidelitySettings.unmasked(
            **{k: getattr(settings, k) for k in ("grid_cells", "n_samples", "crop_px", "phash_size", "representations")}
        ),
        seed=1,
    )
    np.testing.assert_allclose(unmasked.grid_map, trial.grid_map)  # same GP, other image
    assert np.all(unmasked.image[~mask] > 0.0)


def test_run_fidelity_writes_csv_markdown_and_figure(tmp_path: Path) -> None:
    png = _label_png(tmp_path / "f.png")
    md = run_fidelity(png, 0.01, tmp_path / "out", trials=2, seed=3, settings=SMALL)
    with open(tmp_path / "out" / "fidelity.csv") as fh:
        rows = list(csv.DictReader(fh))
    names = {"quadtree", "voronoi", "wedgelet", "bsp_lse", "bsp_region", "hexagon", "grid_map"}
    assert len(rows) == 2 * len(names) and {r["representation"] for r in rows} == names
    for r in rows:
        assert float(r["mse"]) >= 0 and 0 <= float(r["one_minus_ssim"]) <= float(r["one_minus_ssim_unit"]) < 1
        if r["representation"] != "grid_map":
            assert float(r["build_s"]) > 0 and int(r["n_leaves"]) >= 1 and float(r["memory_mb"]) > 0
    text = md.read_text()
    assert all(f"| {n} |" in text for n in names) and "paper" in text and "field only" in text
    assert (tmp_path / "out" / "fidelity.png").stat().st_size > 10_000
    summary = summarise(
        [{k: (v if k in ("representation", "field") else float(v)) for k, v in r.items()} for r in rows]
    )
    # every representation keeps the map recognisable: MSE well under the map's own spread
    assert all(summary[n]["mse"][0] < 500.0 for n in names)


def test_worse_than_paper_names_the_metrics_above_the_papers_row() -> None:
    paper = {n: {m: (v, 0.0) for m, v in row.items()} for n, row in PAPER_MAP000.items()}
    summary = {
        n: {
            **s,
            "one_minus_ssim_unit": (0.0, 0.0),
            "build_s": (0.1, 0.0),
            "memory_mb": (0.1, 0.0),
            "n_leaves": (10.0, 0.0),
        }
        for n, s in paper.items()
    }
    summary["voronoi"] = {**summary["voronoi"], "hamming": (1600.0, 5.0), "mse": (200.0, 1.0)}
    worse = worse_than_paper(summary)
    assert worse["voronoi"] == ["hamming", "mse"] and worse["quadtree"] == []
    table = markdown_table(summary, title="t")
    assert "| voronoi |" in table and "hamming, mse" in table and table.count("| none |") == 5
