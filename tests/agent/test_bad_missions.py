"""The bad-mission corpus: every file is refused by ``validate`` with a message that names the key
(no traceback, no hang), and ``run`` refuses the same file before any flight.

The files are generated from the table below into a temporary folder; one subprocess
(``bad_mission_driver.py``) runs ``validate`` and ``run`` on all of them, and a sample goes
through the real ``python -m agent.cli`` too."""

from __future__ import annotations

import copy
import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
import yaml

from agent.config import ConfigError, load_mission

BASE = {
    "name": "bad",
    "budget_s": 30.0,
    "field": {"synthetic": {"seed": 1, "size_m": [30.0, 20.0], "n_patches": 2}},
    "gp": {"grid_cells": 32},
    "output_dir": "{corpus}/runs",  # where run would write: it must stay empty
}
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}  # this tree's agent, whatever is installed
EXIT_CONFIG = 2


def merged(base: dict, update: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


def png_header_only(path: Path, width: int, height: int) -> None:
    """A PNG that declares ``width`` x ``height`` RGB pixels and holds none (a header to read)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))


def label_png(path: Path, width: int, height: int) -> None:
    import cv2
    import numpy as np

    img = np.zeros((height, width, 3), np.uint8)
    img[:, :, 1] = 255  # all crop
    cv2.imwrite(str(path), img)


# (id, mission: a dict merged into BASE or raw YAML text, the key the message must name)
CASES: list[tuple[str, dict | str, str]] = [
    # non-finite numbers: each would switch a check off
    ("margin-inf", {"failsafe": {"geofence_margin_m": float("inf")}}, "failsafe.geofence_margin_m"),
    ("fence-nan-vertex", {"failsafe": {"fence_polygon_m": [[0, 0], [float("nan"), 0], [20, 20]]}}, "fence_polygon_m"),
    ("heartbeat-inf", {"failsafe": {"heartbeat_timeout_s": float("inf")}}, "failsafe.heartbeat_timeout_s"),
    ("budget-inf", {"budget_s": float("inf")}, "budget_s"),
    ("budget-nan", {"budget_s": float("nan")}, "budget_s"),
    ("speed-inf", {"vehicle": {"speed_m_s": float("inf")}}, "vehicle.speed_m_s"),
    ("lambda-cost-inf", {"planner": {"lambda_cost": float("inf")}}, "planner.lambda_cost"),
    ("lambda-visit-inf", {"planner": {"lambda_visit": float("inf")}}, "planner.lambda_visit"),
    ("start-nan", {"vehicle": {"start_m": [float("nan"), 5.0]}}, "vehicle.start_m"),
    ("alt-nan", {"vehicle": {"alt_m": float("nan")}}, "vehicle.alt_m"),
    ("climb-inf", {"vehicle": {"climb_m_s": float("inf")}}, "vehicle.climb_m_s"),
    ("fov-nan", {"camera": {"fov_deg": float("nan")}}, "camera.fov_deg"),
    ("jitter-inf", {"gp": {"jitter": float("inf")}}, "gp.jitter"),
    ("refit-tol-inf", {"gp": {"refit_tol": float("inf")}}, "gp.refit_tol"),
    ("give-up-inf", {"failsafe": {"link_lost_give_up_s": float("inf")}}, "failsafe.link_lost_give_up_s"),
    ("reserve-nan", {"failsafe": {"battery_reserve_pct": float("nan")}}, "failsafe.battery_reserve_pct"),
    ("min-alt-minus-inf", {"failsafe": {"min_alt_m": float("-inf")}}, "failsafe.min_alt_m"),
    ("max-alt-inf", {"failsafe": {"max_alt_m": float("inf")}}, "failsafe.max_alt_m"),
    ("size-inf", {"field": {"synthetic": {"size_m": [float("inf"), 30.0]}}}, "field.synthetic.size_m"),
    ("row-heading-nan", {"field": {"synthetic": {"row_heading_deg": float("nan")}}}, "row_heading_deg"),
    ("synthetic-gsd-inf", {"field": {"synthetic": {"gsd_m": float("inf")}}}, "field.synthetic.gsd_m"),
    ("kappa-nan", {"planner": {"weed": {"kappa": float("nan")}}}, "planner.weed.kappa"),
    ("slope-inf", {"camera": {"noise_model": {"slope": float("inf")}}}, "camera.noise_model.slope"),
    ("mean-tol-nan", {"representation": {"quadtree": {"mean_tol": float("nan")}}}, "quadtree.mean_tol"),
    ("stop-nan", {"stop_when": {"mean_variance_below": float("nan")}}, "stop_when.mean_variance_below"),
    ("heading-nan", {"autopilot": {"heading_deg": float("nan")}}, "autopilot.heading_deg"),
    ("overlap-nan", {"planner": {"lawnmower": {"overlap": float("nan")}}}, "planner.lawnmower.overlap"),
    ("detect-inf", {"metrics": {"detect_alt_m": float("inf")}}, "metrics.detect_alt_m"),
    ("min-leaf-inf", {"representation": {"quadtree": {"min_leaf_m": float("inf")}}}, "quadtree.min_leaf_m"),
    ("spacing-inf", {"planner": {"candidate_spacing_m": float("inf")}}, "planner.candidate_spacing_m"),
    ("frame-s-nan", {"planner": {"weed": {"frame_s": float("nan")}}}, "planner.weed.frame_s"),
    ("altitudes-inf", {"vehicle": {"altitudes_m": [7.0, float("inf")]}}, "vehicle.altitudes_m"),
    # out of a physical range
    ("speed-1000", {"vehicle": {"speed_m_s": 1000}}, "vehicle.speed_m_s"),
    ("climb-100", {"vehicle": {"climb_m_s": 100}}, "vehicle.climb_m_s"),
    ("fov-179.9", {"camera": {"fov_deg": 179.9}}, "camera.fov_deg"),
    ("fov-0.5", {"camera": {"fov_deg": 0.5}}, "camera.fov_deg"),
    ("budget-1e9", {"budget_s": 1e9}, "budget_s"),
    ("budget-0", {"budget_s": 0}, "budget_s"),
    ("lambda-cost-1e6", {"planner": {"lambda_cost": 1e6}}, "planner.lambda_cost"),
    ("heartbeat-0", {"failsafe": {"heartbeat_timeout_s": 0}}, "failsafe.heartbeat_timeout_s"),
    ("heartbeat-1000", {"failsafe": {"heartbeat_timeout_s": 1000}}, "failsafe.heartbeat_timeout_s"),
    ("give-up-0", {"failsafe": {"link_lost_give_up_s": 0}}, "failsafe.link_lost_give_up_s"),
    ("margin-1e6", {"failsafe": {"geofence_margin_m": 1e6}}, "failsafe.geofence_margin_m"),
    ("margin-negative", {"failsafe": {"geofence_margin_m": -1}}, "failsafe.geofence_margin_m"),
    ("min-alt-negative", {"failsafe": {"min_alt_m": -1}}, "failsafe.min_alt_m"),
    ("alt-500", {"vehicle": {"alt_m": 500}}, "vehicle.alt_m"),
    ("alt-0", {"vehicle": {"alt_m": 0}}, "vehicle.alt_m"),
    ("start-far", {"vehicle": {"start_m": [1e9, 0.0]}}, "vehicle.start_m"),
    ("synthetic-gsd-1e-9", {"field": {"synthetic": {"gsd_m": 1e-9}}}, "field.synthetic.gsd_m"),
    ("n-patches-1e8", {"field": {"synthetic": {"n_patches": 100000000}}}, "field.synthetic.n_patches"),
    ("n-patches-negative", {"field": {"synthetic": {"n_patches": -3}}}, "field.synthetic.n_patches"),
    ("seed-negative", {"seed": -1}, "seed"),
    ("synthetic-seed-negative", {"field": {"synthetic": {"seed": -1}}}, "field.synthetic.seed"),
    ("seed-2-40", {"seed": 2**40}, "seed"),
    ("size-5000", {"field": {"synthetic": {"size_m": [5000.0, 30.0]}}}, "field.synthetic.size_m"),
    ("size-1", {"field": {"synthetic": {"size_m": [1.0, 30.0]}}}, "field.synthetic.size_m"),
    ("row-spacing-tiny", {"field": {"synthetic": {"row_spacing_m": 0.001}}}, "field.synthetic.row_spacing_m"),
    ("patch-radius-1e6", {"field": {"synthetic": {"patch_radius_m": 1e6}}}, "field.synthetic.patch_radius_m"),
    ("density-2", {"field": {"synthetic": {"weed_density": 2.0}}}, "field.synthetic.weed_density"),
    ("max-paths-1e9", {"planner": {"max_paths": 10**9}}, "planner.max_paths"),
    ("warmup-1e7", {"gp": {"hyper": {"nuts": {"num_warmup": 10**7}}}}, "gp.hyper.nuts.num_warmup"),
    ("max-iter-0", {"gp": {"hyper": {"max_iter": 0}}}, "gp.hyper.max_iter"),
    ("refit-every-0", {"gp": {"refit_every": 0}}, "gp.refit_every"),
    ("heading-1000", {"autopilot": {"heading_deg": 1000}}, "autopilot.heading_deg"),
    ("reserve-100", {"failsafe": {"battery_reserve_pct": 100}}, "failsafe.battery_reserve_pct"),
    ("horizon-20", {"planner": {"horizon": 20}}, "planner.horizon"),
    ("rmse-points-0", {"metrics": {"rmse_points": 0}}, "metrics.rmse_points"),
    ("resolution-2", {"camera": {"resolution_px": 2}}, "camera.resolution_px"),
    ("cells-per-side-0", {"camera": {"cells_per_side": 0}}, "camera.cells_per_side"),
    (
        "origin-lat-95",
        {"autopilot": {"placement": "origin", "origin": {"lat_deg": 95.0, "lon_deg": 8.0}}},
        "autopilot.origin.lat_deg",
    ),
    (
        "origin-alt-1e6",
        {"autopilot": {"placement": "origin", "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 1e6}}},
        "autopilot.origin.alt_m",
    ),
    # wrong types, booleans for numbers, names that are not file names, markup
    ("seed-true", {"seed": True}, "seed"),
    ("budget-true", {"budget_s": True}, "budget_s"),
    ("alt-false", {"vehicle": {"alt_m": False}}, "vehicle.alt_m"),
    ("patches-true", {"field": {"synthetic": {"n_patches": True}}}, "field.synthetic.n_patches"),
    ("fence-bool-vertex", {"failsafe": {"fence_polygon_m": [[0, 0], [True, 0], [20, 20]]}}, "fence_polygon_m"),
    ("start-bool", {"vehicle": {"start_m": [True, 1.0]}}, "vehicle.start_m"),
    ("resolution-true", {"camera": {"resolution_px": True}}, "camera.resolution_px"),
    ("speed-word", {"vehicle": {"speed_m_s": "fast"}}, "vehicle.speed_m_s"),
    ("budget-markup", {"budget_s": "[/oops]"}, "budget_s"),
    ("name-markup", {"name": "[/x]"}, "name"),
    ("name-escape", {"name": "../../../x"}, "name"),
    ("name-empty", {"name": ""}, "name"),
    ("name-slash", {"name": "a/b"}, "name"),
    ("name-space", {"name": "my run"}, "name"),
    ("name-long", {"name": "n" * 70}, "name"),
    ("name-number", {"name": 7}, "name"),
    ("kind-markup", {"planner": {"kind": "[bold red]x[/]"}}, "planner.kind"),
    ("size-one-side", {"field": {"synthetic": {"size_m": [30.0]}}}, "field.synthetic.size_m"),
    ("planner-astar", {"planner": {"kind": "astar"}}, "planner.kind"),
    ("accounting-lazy", {"accounting": "lazy"}, "accounting"),
    ("grid-100", {"gp": {"grid_cells": 100}}, "gp.grid_cells"),
    # the fence
    ("fence-far", {"failsafe": {"fence_polygon_m": [[1000, 1000], [1010, 1000], [1010, 1010]]}}, "fence_polygon_m"),
    ("fence-zero-area", {"failsafe": {"fence_polygon_m": [[0, 0], [10, 0], [20, 0]]}}, "fence_polygon_m"),
    ("fence-two-vertices", {"failsafe": {"fence_polygon_m": [[0, 0], [1, 1]]}}, "fence_polygon_m"),
    ("fence-misses-start", {"failsafe": {"fence_polygon_m": [[0, 0], [5, 0], [5, 5], [0, 5]]}}, "fence_polygon_m"),
    ("fence-vertex-far", {"failsafe": {"fence_polygon_m": [[0, 0], [1e9, 0], [0, 20]]}}, "fence_polygon_m"),
    ("min-above-max", {"failsafe": {"min_alt_m": 10.0, "max_alt_m": 8.0}}, "min_alt_m"),
    ("alt-above-fence", {"failsafe": {"max_alt_m": 5.0}}, "vehicle.alt_m"),
    # cross-checks
    ("altitudes-200", {"vehicle": {"altitudes_m": [7, 200]}}, "vehicle.altitudes_m"),
    ("altitudes-band", {"vehicle": {"altitudes_m": [7, 40]}}, "vehicle.altitudes_m"),
    ("detect-below", {"metrics": {"detect_alt_m": 5}}, "metrics.detect_alt_m"),
    ("tile-overlap", {"planner": {"weed": {"tile_overlap_m": 9.0}}}, "planner.weed.tile_overlap_m"),
    ("slope-negative-scale", {"vehicle": {"altitudes_m": [2, 7]}, "camera": {"noise_model": {"slope": 2}}}, "noise"),
    ("window-cap", {"budget_s": 120, "camera": {"fov_deg": 120}, "vehicle": {"alt_m": 30}}, "camera.fov_deg"),
    ("budget-below-climb", {"budget_s": 10, "vehicle": {"alt_m": 7}}, "budget_s"),
    ("synthetic-pixels", {"field": {"synthetic": {"size_m": [2000.0, 2000.0], "gsd_m": 0.001}}}, "field"),
    ("origin-missing", {"autopilot": {"placement": "origin"}}, "autopilot"),
    ("origin-unused", {"autopilot": {"origin": {"lat_deg": 47.0, "lon_deg": 8.0}}}, "autopilot"),
    ("connect-bad", {"autopilot": {"connect": "udp-ish:nowhere"}}, "autopilot.connect"),
    ("oracle-over-mavlink", {"planner": {"kind": "oracle"}, "autopilot": {"connect": "udpin:0.0.0.0:14550"}}, "oracle"),
    # every representation block, in use or not
    ("voronoi-unknown", {"representation": {"voronoi": {"bogus": 1}}}, "representation.voronoi"),
    ("hexagon-word", {"representation": {"hexagon": {"spacing_px": "wide"}}}, "representation.hexagon"),
    ("hexagon-small", {"representation": {"hexagon": {"spacing_px": 0.1}}}, "representation.hexagon"),
    ("wedgelet-nan", {"representation": {"wedgelet": {"mean_threshold": float("nan")}}}, "representation.wedgelet"),
    ("bsp-lse-bool", {"representation": {"bsp_lse": {"max_depth": True}}}, "representation.bsp_lse"),
    ("bsp-region-unknown", {"representation": {"bsp_region": {"depth": 3}}}, "representation.bsp_region"),
    # keys
    ("unknown-key", {"bogus": 1}, "bogus"),
    ("unknown-nested", {"vehicle": {"sped_m_s": 2}}, "sped_m_s"),
    # files next to the mission (written by the test)
    ("signing-key-missing", {"autopilot": {"signing_key_file": "no-such.key"}}, "autopilot.signing_key_file"),
    ("signing-key-empty", {"autopilot": {"signing_key_file": "empty.key"}}, "autopilot.signing_key_file"),
    ("signing-key-dir", {"autopilot": {"signing_key_file": "a-folder"}}, "autopilot.signing_key_file"),
    ("signing-key-huge", {"autopilot": {"signing_key_file": "huge.key"}}, "autopilot.signing_key_file"),
    ("output-file", {"output_dir": "{corpus}/a-file"}, "output_dir"),
    ("output-under-file", {"output_dir": "{corpus}/a-file/runs"}, "output_dir"),
    ("image-and-synthetic", {"field": {"image": "small.png", "synthetic": {}}}, "field"),
    ("image-missing", {"field": {"image": "missing.png", "synthetic": None}}, "missing.png"),
    ("image-not-an-image", {"field": {"image": "text.png", "synthetic": None}}, "field.image"),
    ("image-1px", {"field": {"image": "one.png", "synthetic": None}}, "field.gsd_m"),
    ("image-gsd-100", {"field": {"image": "small.png", "gsd_m": 100, "synthetic": None}}, "field.gsd_m"),
    ("image-gsd-tiny", {"field": {"image": "small.png", "gsd_m": 1e-9, "synthetic": None}}, "field.gsd_m"),
    ("image-20000", {"field": {"image": "huge.png", "synthetic": None}}, "field.image"),
    ("image-2.5km", {"field": {"image": "wide.png", "gsd_m": 1.0, "synthetic": None}}, "field.gsd_m"),
    ("image-closing-0", {"field": {"image": "small.png", "closing_m": 0, "synthetic": None}}, "field.closing_m"),
    # YAML itself
    ("duplicate-key", "budget_s: 30\nname: dup\nbudget_s: 3000\n", "budget_s"),
    ("duplicate-nested", "vehicle:\n  alt_m: 7\n  alt_m: 70\n", "alt_m"),
    (
        "anchors-7-deep",
        "a: &a [x, x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
        "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
        "e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d, *d]\nf: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e, *e]\n"
        "g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f, *f]\n",
        "anchors",
    ),
    ("anchor-loop", "vehicle: &v {alt_m: 7, more: *v}\n", "anchors"),
    ("nested-deep", "name: " + "[" * 20000 + "]" * 20000 + "\n", "YAML"),
    ("not-a-mapping", "- 1\n- 2\n", "mapping"),
    ("a-scalar", "just words\n", "mapping"),
    ("bad-syntax", "budget_s: 10\nvehicle: [oops\n", "line"),
    ("tab-indent", "vehicle:\n\talt_m: 7\n", "YAML"),
    ("binary", b"\x89\xff\x00\xfe garbage".decode("latin-1"), "text"),
    ("huge-file", "# padding\n" * 200_000 + "budget_s: 30\n", "bytes"),
]


def write_corpus(folder: Path) -> dict[str, tuple[Path, str]]:
    folder.mkdir()
    (folder / "empty.key").write_bytes(b"")
    (folder / "huge.key").write_bytes(b"k" * 100_000)
    (folder / "a-folder").mkdir()
    (folder / "a-file").write_text("not a folder")
    (folder / "text.png").write_text("not an image")
    label_png(folder / "one.png", 1, 1)
    label_png(folder / "small.png", 1000, 800)
    label_png(folder / "wide.png", 2500, 200)
    png_header_only(folder / "huge.png", 20000, 20000)
    files = {}
    for name, data, key in CASES:
        path = folder / f"{name}.yaml"
        if isinstance(data, str):
            if name == "binary":
                path.write_bytes(data.encode("latin-1"))
            else:
                path.write_text(data.replace("{corpus}", str(folder)))
        else:
            path.write_text(yaml.safe_dump(merged(BASE, data)).replace("{corpus}", str(folder)))
        files[name] = (path, key)
    return files


def test_the_corpus_is_large_and_its_ids_unique():
    ids = [name for name, _, _ in CASES]
    assert len(ids) >= 100 and len(set(ids)) == len(ids)


def test_the_base_mission_is_good(tmp_path):
    path = tmp_path / "good.yaml"
    path.write_text(yaml.safe_dump({**BASE, "output_dir": str(tmp_path / "runs")}))
    out = subprocess.run(
        [sys.executable, "-m", "agent.cli", "validate", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=ENV,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "lawnmower sweep" in out.stderr and "memory about" in out.stderr


def test_every_bad_mission_is_refused_by_validate_and_run_with_its_key_named(tmp_path):
    files = write_corpus(tmp_path / "corpus")
    listing = tmp_path / "files.json"
    listing.write_text(json.dumps([str(p) for p, _ in files.values()]))
    runs = tmp_path / "corpus" / "runs"
    done = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "agent" / "bad_mission_driver.py"), str(listing)],
        capture_output=True,
        text=True,
        timeout=420,
        cwd=ROOT,
        env=ENV,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    results = [json.loads(line) for line in done.stdout.splitlines()]
    by_path = {(r["path"], r["command"]): r for r in results}
    wrong = []
    for name, (path, key) in files.items():
        for command in ("validate", "run"):
            r = by_path[(str(path), command)]
            err = r["stderr"]
            problem_lines = [line for line in err.splitlines() if line.startswith("  - ") or "error" in line]
            if r["rc"] != EXIT_CONFIG or "Traceback" in err or key not in err:
                wrong.append(f"{name} ({command}): rc {r['rc']}, stderr {err[-600:]!r}")
            elif not any(key in line for line in problem_lines):
                wrong.append(f"{name} ({command}): the key is not on one message line: {err!r}")
    assert not wrong, "\n".join(wrong)
    assert not runs.exists() or not any(runs.iterdir()), "run made a run directory for a refused mission"


SAMPLE = ["margin-inf", "name-markup", "duplicate-key", "anchors-7-deep", "image-20000", "signing-key-missing"]


@pytest.mark.parametrize("name", SAMPLE)
def test_a_sample_through_the_real_cli(tmp_path, name):
    files = write_corpus(tmp_path / "corpus")
    path, key = files[name]
    for command in (["validate", str(path)], ["run", str(path), "--quiet"]):
        out = subprocess.run(
            [sys.executable, "-m", "agent.cli", *command],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
            env=ENV,
            check=False,
        )
        assert out.returncode == EXIT_CONFIG, out.stderr
        assert key in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert not (tmp_path / "corpus" / "runs").exists()


def test_load_mission_refuses_the_schema_level_cases_in_process(tmp_path):
    # The same table without the subprocess: the schema's own message names the key.
    files = write_corpus(tmp_path / "corpus")
    refused_here = 0
    for path, key in files.values():
        try:
            load_mission(path)
        except ConfigError as exc:
            refused_here += 1
            assert key in str(exc) or "field" in key or "output_dir" in key, (path.name, str(exc))
    assert refused_here >= 80
