"""``export`` from a damaged run directory: each damaged map refused in one line, exit 2, and the
products written before left as they were."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from agent.cli import main


@pytest.fixture
def run(tmp_path: Path) -> tuple[Path, Path]:
    path = tmp_path / "m.yaml"
    mission = {
        "budget_s": 40.0,
        "field": {"synthetic": {"seed": 1, "size_m": [20.0, 20.0], "n_patches": 2}},
        "gp": {"grid_cells": 32},
        "output_dir": str(tmp_path / "runs"),
    }
    path.write_text(yaml.safe_dump(mission))
    assert main(["run", str(path), "--quiet"]) == 0
    (run_dir,) = (tmp_path / "runs").iterdir()
    return run_dir, path


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        ("truncated", "maps.npz cannot be read"),
        ("nan", "not a finite number"),
        ("huge cell", "grid_cell_m 1000000.0 is not a cell side"),
    ],
)
def test_export_refuses_damaged_maps_in_one_line_and_writes_nothing(run, capsys, damage: str, needle: str) -> None:
    import numpy as np

    run_dir, _ = run
    maps = run_dir / "maps.npz"
    tif = run_dir / "weed_mean.tif"
    before = tif.read_bytes()
    if damage == "truncated":
        maps.write_bytes(maps.read_bytes()[: maps.stat().st_size // 2])
    else:
        with np.load(maps) as npz:
            arrays = {k: npz[k] for k in npz.files}
        if damage == "nan":
            arrays["posterior_mean"] = np.where(arrays["field_mask"], np.nan, arrays["posterior_mean"])
        else:
            arrays["grid_cell_m"] = np.float64(1e6)
        np.savez_compressed(maps, **arrays)
    capsys.readouterr()
    assert main(["export", str(run_dir)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "Traceback" not in err, err
    assert tif.read_bytes() == before  # the products of before are left as they were
