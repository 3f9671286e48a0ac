import json
from pathlib import Path

import yaml

from agent.cli import main

SMALL = {
    "name": "cli",
    "budget_s": 60.0,
    "field": {"synthetic": {"seed": 2, "size_m": [30.0, 20.0], "n_patches": 3}},
    "gp": {"grid_cells": 32},
}


def write(tmp_path: Path, data) -> Path:
    p = tmp_path / "mission.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_run_writes_the_run_directory(tmp_path, capsys):
    mission = write(tmp_path, SMALL)
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    for name in (
        "mission.yaml",
        "log.jsonl",
        "summary.json",
        "metrics.png",
        "trajectory.png",
        "posterior.png",
        "maps.npz",
    ):
        assert (run / name).is_file(), name
    summary = json.loads((run / "summary.json").read_text())
    lines = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert summary["steps"] == sum(1 for r in lines if r["kind"] == "step")
    assert summary["budget_used_s"] <= 62.0
    # the common yardstick and the prescription, final and over time, beside the truth's own zones
    assert 0.0 <= summary["cell_rmse"] < 1.0
    assert 0.0 <= summary["zone_recall_pct"] <= 100.0 and 0.0 <= summary["sprayed_pct"] <= 100.0
    assert summary["oracle_zone_recall_pct"] > 50.0 and 0.0 < summary["oracle_sprayed_pct"] < 100.0
    # the least a perfect map sprays to hold 95 % of the weed
    assert summary["perfect_map_good_recall_pct"] >= 95.0 and 0.0 < summary["perfect_map_good_sprayed_pct"] <= 100.0
    assert set(summary["at_time_s"]["60"]) >= {"cell_rmse", "zone_recall_pct", "sprayed_pct"}
    steps = [r for r in lines if r["kind"] == "step"]
    assert steps[-1]["cell_rmse"] == summary["cell_rmse"] and steps[-1]["sprayed_pct"] == summary["sprayed_pct"]
    resolved = yaml.safe_load((run / "mission.yaml").read_text())
    assert resolved["vehicle"]["alt_m"] == 7.0 and resolved["budget_s"] == 60.0
    assert "mission summary" in capsys.readouterr().out


def test_validate_accepts_a_good_file(tmp_path, capsys):
    assert main(["validate", str(write(tmp_path, SMALL))]) == 0
    assert "ok" in capsys.readouterr().err


def test_bad_input_gets_a_message_not_a_traceback(tmp_path):
    # The CLI as its own process: a traceback would reach its stderr (in-process, pytest would catch it).
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    cases = [
        ({**SMALL, "vehicle": {"speed_m_s": -2}}, "vehicle.speed_m_s"),
        ({**SMALL, "camera": {"fov_deg": 190}}, "camera.fov_deg"),
        ({**SMALL, "vehicle": {"start_m": [500.0, 5.0]}}, "outside the field"),
        ({"field": {"image": str(tmp_path / "missing.png")}}, "missing.png"),
    ]
    for data, needle in cases:
        out = subprocess.run(
            [sys.executable, "-m", "agent.cli", "validate", str(write(tmp_path, data))],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=root,
            env={**os.environ, "PYTHONPATH": str(root)},
            check=False,
        )
        assert out.returncode == 2, out.stderr
        assert needle in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_image_with_no_labelled_pixels(tmp_path, capsys):
    import cv2
    import numpy as np

    img = tmp_path / "black.png"
    cv2.imwrite(str(img), np.zeros((500, 500, 3), dtype=np.uint8))
    assert main(["validate", str(write(tmp_path, {"field": {"image": str(img), "gsd_m": 0.01}}))]) == 2
    err = capsys.readouterr().err
    assert "black.png" in err and "label" in err.lower()


def test_export_of_a_run_that_died_rebuilds_its_map_from_the_log(tmp_path, capsys):
    # a run whose process died in flight has its log (and, placed at connect, georef.json), no
    # summary and no maps: export rebuilds the map from the log, as --resume would, and writes
    import numpy as np

    mission = write(tmp_path, SMALL)
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    assert (run / "georef.json").is_file()
    finished = dict(np.load(run / "maps.npz"))
    for name in ("maps.npz", "summary.json", "weed_mean.tif", "treatment_zones.geojson"):
        (run / name).unlink()
    capsys.readouterr()
    assert main(["export", str(run)]) == 0
    out = capsys.readouterr()
    said = out.out + out.err
    frames = sum(1 for line in (run / "log.jsonl").read_text().splitlines() if '"observations"' in line)
    assert f"its map rebuilt from log.jsonl ({frames} frames)" in said.replace("\n", " ")
    rebuilt = dict(np.load(run / "maps.npz"))
    assert set(rebuilt) == set(finished)
    np.testing.assert_allclose(rebuilt["posterior_mean"], finished["posterior_mean"], atol=1e-6)
    np.testing.assert_allclose(rebuilt["posterior_variance"], finished["posterior_variance"], atol=1e-6)
    assert (run / "weed_mean.tif").is_file() and (run / "treatment_zones.geojson").is_file()


def test_the_summary_says_where_no_map_can_draw_good_zones():
    from agent.cli import _good_zones_out_of_reach

    within = {"perfect_map_good_recall_pct": 99.5, "perfect_map_good_sprayed_pct": 23.0, "oracle_sprayed_pct": 19.4}
    assert _good_zones_out_of_reach(within) is None
    beyond = {"perfect_map_good_recall_pct": 95.4, "perfect_map_good_sprayed_pct": 4.2, "oracle_sprayed_pct": 0.8}
    assert _good_zones_out_of_reach(beyond) == (
        "out of reach on this field: a perfect map's zones spray 4.2 % to hold 95 % of the weed, "
        "and a good prescription sprays at most 1.2 x the truth's 0.8 %"
    )
    assert _good_zones_out_of_reach({"oracle_sprayed_pct": 0.8}) is None  # a real flight: no truth
