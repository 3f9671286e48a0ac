"""``--max-memory`` and ``gp.max_memory_mb`` on the command line: the flag over the key, bad
values refused with a message, ``validate --continue`` counting the earlier flights, and a
capped run going sparse for memory and saying so."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.cli import main
from agent.compute.map_memory import ROWS_FOR, map_limits
from agent.config import parse_mission
from agent.mapping.memory import sparse_refit_bytes
from agent.memory_estimate import CAP_HEADROOM, COARSEST_SPACING_PER_LENGTHSCALE, inducing_points, memory_floor_bytes
from sim.world import build_world

SMALL: dict[str, Any] = {
    "name": "cli_memory",
    "budget_s": 60.0,
    "field": {"synthetic": {"seed": 2, "size_m": [30.0, 20.0], "n_patches": 3}},
    "gp": {"grid_cells": 32, "refit_every": 3},
}


def write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "mission.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def said(capsys) -> str:
    return " ".join(capsys.readouterr().err.split())


def floor_mb(data: dict) -> float:
    mission = parse_mission(data)
    world = build_world(mission)
    return memory_floor_bytes(mission, world.area, world.field.labels.shape, world.field.gsd_m) / 1e6


@pytest.mark.parametrize("value", ["-5", "0", "lots", "nan"])
def test_a_bad_flag_is_refused_with_a_message(tmp_path, capsys, value) -> None:
    mission = write(tmp_path, SMALL)
    for command in ("run", "validate"):
        with pytest.raises(SystemExit) as exit_:
            main([command, str(mission), f"--max-memory={value}"])
        assert exit_.value.code == 2
        assert f"argument --max-memory: expected megabytes, a number in (0, 1e+06], got '{value}'" in said(capsys)


@pytest.mark.parametrize("value", [-5, 0, "lots"])
def test_a_bad_key_is_refused_with_a_message(tmp_path, capsys, value) -> None:
    mission = write(tmp_path, {**SMALL, "gp": {**SMALL["gp"], "max_memory_mb": value}})
    assert main(["validate", str(mission)]) == 2
    assert f"gp.max_memory_mb: {value!r} is not allowed" in said(capsys)


def test_the_flag_overrides_the_key_and_a_cap_too_small_is_refused(tmp_path, capsys) -> None:
    low = floor_mb(SMALL) + 1.0  # the rest of the process and 1 MB: no sparse map of this grid fits
    mission = write(tmp_path, {**SMALL, "gp": {**SMALL["gp"], "max_memory_mb": low}})
    assert main(["validate", str(mission)]) == 2
    out = said(capsys)
    assert f"gp.max_memory_mb: {low:g} MB cannot hold this mission" in out and "coarsest lattice" in out
    named = int(out.split("raise it to at least ")[1].split(" MB")[0])
    assert main(["validate", str(mission), "--max-memory", str(named)]) == 0  # the cap it names holds
    assert main(["validate", str(mission), "--max-memory", "4000"]) == 0
    assert "within the cap of 4,000 MB" in said(capsys)


def test_validate_continue_counts_the_journaled_observations(tmp_path, capsys) -> None:
    mission = write(tmp_path, SMALL)
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    n = json.loads((run / "summary.json").read_text())["observations"]
    capsys.readouterr()
    assert main(["validate", str(mission), "--continue", str(run)]) == 0
    assert f"{n:,} of them from earlier flights" in said(capsys)
    assert main(["validate", str(mission), "--continue", str(tmp_path)]) == 2
    assert "is not a run directory" in said(capsys)


def test_a_capped_run_goes_sparse_for_memory_and_says_so(tmp_path, capsys) -> None:
    """A cap that leaves the map room for the coarsest sparse map and few exact observations:
    the run goes sparse at a refit, the summary and the journal's step say when and why, and
    the next battery, continued under the same cap, loads the map sparse."""
    data = {**SMALL, "camera": {"cells_per_side": 4}, "gp": {"grid_cells": 64, "refit_every": 3}}
    m = parse_mission(data)
    area = build_world(m).area
    coarsest = inducing_points(m, area, 0.05, COARSEST_SPACING_PER_LENGTHSCALE, 2048)
    map_mb = sparse_refit_bytes(coarsest, coarsest, ROWS_FOR, area.grid.size, 4) / 1e6
    cap = (floor_mb(data) + map_mb + 0.1) / (1.0 - CAP_HEADROOM)
    limits = map_limits(int((map_mb + 0.1) * 1e6), cells=area.grid.size, grid_bytes=4)
    mission = write(tmp_path, data)
    runs = tmp_path / "runs"
    assert main(["run", str(mission), "--output-dir", str(runs), "--quiet", "--max-memory", f"{cap:.3f}"]) == 0
    (run,) = runs.iterdir()
    summary = json.loads((run / "summary.json").read_text())
    form = summary["map"]
    assert form["form"] == "sparse" and form["sparse_reason"] == "memory"
    assert 0 < form["sparse_at_observations"] <= limits.max_exact_n < summary["observations"]
    assert form["inducing_points"] <= limits.max_inducing
    assert summary["max_memory_bytes"] == int(float(f"{cap:.3f}") * 1e6)
    assert summary["memory_estimate_bytes"] <= summary["max_memory_bytes"]
    steps = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    noted = [r for r in steps if r.get("kind") == "step" and "map" in r]
    assert len(noted) == 1 and noted[0]["map"]["sparse_reason"] == "memory"
    assert "│ map" in capsys.readouterr().out  # the summary's row: sparse, since when and why
    assert main(["run", str(mission), "--continue", str(run), "--quiet", "--max-memory", f"{cap:.3f}"]) == 0
    assert "inducing points (memory)" in said(capsys)  # the load, sparse for memory
    again = json.loads((run / "summary.json").read_text())["map"]
    assert again["form"] == "sparse" and again["sparse_reason"] == "memory"
