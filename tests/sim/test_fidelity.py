"""The fidelity evaluation on a small synthetic label image: outputs, metrics, references."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest
from skimage.metrics import structural_similarity

from sim.fidelity import (
    FidelitySettings,
    grid_map,
    image_metrics,
    run_fidelity,
    summarise,
    to_255,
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


def test_image_metrics_are_zero_for_equal_images_and_match_the_references() -> None:
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 255, size=(64, 64))
    b = np.clip(a + rng.normal(0, 10, size=a.shape), 0, 255)
    same = image_metrics(a, a, 16)
    assert same == {"one_minus_ssim": 0.0, "hamming": 0.0, "mse": 0.0}
    m = image_metrics(a, b, 16)
    assert m["mse"] == pytest.approx(np.mean((a - b) ** 2))
    assert m["one_minus_ssim"] == pytest.approx(1 - structural_similarity(a, b, data_range=255.0))
    assert 0 < m["hamming"] <= 256
    np.testing.assert_array_equal(to_255(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]), 0.0, 1.0),
                                  [0.0, 0.0, 127.5, 255.0, 255.0])


def test_grid_map_follows_the_weed(tmp_path: Path) -> None:
    field = Field.from_label_image(_label_png(tmp_path / "f.png"), 0.01)
    grid, mean = grid_map(field, SMALL, seed=0)
    assert mean.shape == (64, 64) and grid.cell_m == pytest.approx(16.0 / 64)
    # the big patch: image column 1200, row 900 from the top → (12 m, 3 m) in the field frame
    iy, ix = grid.cell_of(np.array([[12.0, 3.0]]))
    hot = mean[iy[0], ix[0]]
    iy0, ix0 = grid.cell_of(np.array([[14.0, 11.0]]))
    assert hot > 0.1 > mean[iy0[0], ix0[0]]


def test_run_fidelity_writes_csv_markdown_and_figure(tmp_path: Path) -> None:
    png = _label_png(tmp_path / "f.png")
    md = run_fidelity(png, 0.01, tmp_path / "out", trials=2, seed=3, settings=SMALL)
    with open(tmp_path / "out" / "fidelity.csv") as fh:
        rows = list(csv.DictReader(fh))
    names = {"quadtree", "voronoi", "wedgelet", "bsp_lse", "bsp_region", "hexagon", "grid_map"}
    assert len(rows) == 2 * len(names) and {r["representation"] for r in rows} == names
    for r in rows:
        assert float(r["mse"]) >= 0 and 0 <= float(r["one_minus_ssim"]) < 1
        if r["representation"] != "grid_map":
            assert float(r["build_s"]) > 0 and int(r["n_leaves"]) >= 1 and float(r["memory_mb"]) > 0
    text = md.read_text()
    assert all(f"| {n} |" in text for n in names) and "paper" in text
    assert (tmp_path / "out" / "fidelity.png").stat().st_size > 10_000
    summary = summarise([{k: (v if k in ("representation", "field") else float(v)) for k, v in r.items()} for r in rows])
    # every representation keeps the map recognisable: MSE well under the map's own spread
    assert all(summary[n]["mse"][0] < 500.0 for n in names)
