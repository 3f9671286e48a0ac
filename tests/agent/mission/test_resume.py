"""Missions continued from their journal: the map rebuilt from the log is the map the mission
had; ``--continue`` flies further flights into one run directory; ``--resume`` picks up a run
killed with SIGKILL; journals of another mission, a newer schema or a damaged log are refused."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import flights
import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.config import parse_mission
from agent.journal import JournalError, read_journal
from agent.mission.resume import load_run, rebuild_map
from agent.mission.settings import FlightSettings
from sim.world import build_world

SMALL = {
    "name": "resume",
    "seed": 4,
    "budget_s": 60.0,
    "field": {"synthetic": {"seed": 4, "size_m": [30.0, 20.0], "n_patches": 3}},
    "gp": {"grid_cells": 32, "refit_every": 3},
}


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def said(capsys) -> str:
    """What the CLI printed on stderr, as one line (the console wraps long lines)."""
    return " ".join(capsys.readouterr().err.split())


def observations(records: list[dict]) -> int:
    return sum(len(r["observations"]["weed_fraction"]) for r in records if "observations" in r)


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"accounting": "overlapped"},
        {"planner": {"kind": "lawnmower"}},
        {"gp": {"grid_cells": 32, "refit_every": 3, "sparse_above": 10}},  # sparse in flight, loaded sparse
        {"gp": {"grid_cells": 32, "refit_every": 3, "sparse_by_cost": True, "sparse_spacing_per_lengthscale": 1.0}},
        # sparse by cost early, loaded past sparse_above: still sparse by cost, since then
        {
            "gp": {
                "grid_cells": 32,
                "refit_every": 3,
                "sparse_by_cost": True,
                "sparse_spacing_per_lengthscale": 1.0,
                "sparse_above": 80,  # it goes sparse by cost at 72 of its 92 observations
            }
        },
    ],
)
def test_the_map_rebuilt_from_the_journal_is_the_mission_map(tmp_path, overrides) -> None:
    mission = parse_mission({**SMALL, **overrides})
    flown = flights.fly(mission, journal_dir=tmp_path)
    world, result, journal = flown.world, flown.result, flown.journal
    assert journal is not None
    contents = read_journal(journal.path)
    rebuilt, footprints = rebuild_map(contents.records, world.area, FlightSettings.from_mission(mission, world.area))
    live = result.state
    assert rebuilt.gp.n == live.gp.n == observations(contents.steps) and rebuilt.frames == live.frames
    assert len(footprints) == live.frames
    assert rebuilt.gp.hyper == live.gp.hyper
    gp_keys = overrides.get("gp", {})
    assert rebuilt.gp.is_sparse == live.gp.is_sparse == ("sparse_above" in gp_keys or "sparse_by_cost" in gp_keys)
    assert rebuilt.gp.sparse_note == live.gp.sparse_note  # when and why it went sparse, as flown
    if "sparse_by_cost" in gp_keys:
        assert live.gp.sparse_note is not None and live.gp.sparse_note.reason == "cost"
        assert "sparse_above" not in gp_keys or live.gp.n > gp_keys["sparse_above"]  # loaded past it
    np.testing.assert_allclose(rebuilt.mean_map(world.area), live.mean_map(world.area), atol=1e-6)
    np.testing.assert_allclose(rebuilt.var_map(world.area), live.var_map(world.area), atol=1e-6)
    assert np.array_equal(rebuilt.coverage.seen, live.coverage.seen)
    if live.fine is not None:
        assert rebuilt.fine is not None and np.array_equal(rebuilt.fine.mask.seen, live.fine.mask.seen)
    # the weed the frames saw per cell, journaled pixel by pixel: the zones' map as it was
    assert live.shares is not None and rebuilt.shares is not None and live.shares.seen_m2.sum() > 0
    assert np.array_equal(rebuilt.shares.seen_m2, live.shares.seen_m2)
    assert np.array_equal(rebuilt.shares.weed_m2, live.shares.weed_m2)
    np.testing.assert_allclose(rebuilt.zones_map(world.area), live.zones_map(world.area), atol=1e-6)  # the mean's


def test_three_flights_continue_one_map(tmp_path, capsys) -> None:
    mission = write(tmp_path / "mission.yaml", {**SMALL, "budget_s": 40.0})
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    for _ in range(2):
        assert main(["run", str(mission), "--continue", str(run), "--quiet"]) == 0
    contents = read_journal(run)
    assert [r["flight"] for r in contents.records if r["kind"] == "flight"] == [1, 2, 3]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["flight"] == 3 and [f["flight"] for f in summary["flights"]] == [1, 2, 3]
    assert all(f["stop_reason"] != "no end record" and f["frames"] > 0 for f in summary["flights"])
    assert summary["observations"] == observations(contents.steps)  # one map of every flight's frames
    coverage = [f["map_coverage_pct"] for f in summary["flights"]]
    assert coverage[0] < coverage[1] <= coverage[2]  # each flight went on from where the last one stopped
    steps = [r["step"] for r in contents.steps]
    assert steps == list(range(len(steps)))
    assert (run / "mission-flight2.yaml").is_file() and "flight 3 of" in said(capsys)


def test_resume_after_sigkill_loses_nothing_journaled(tmp_path, capsys) -> None:
    mission = write(tmp_path / "mission.yaml", {**SMALL, "budget_s": 400.0})
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "run", str(mission), "--output-dir", str(runs), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    kill_after = int(np.random.default_rng().integers(3, 12))  # steps
    try:
        deadline = time.monotonic() + 120.0
        while True:  # another process: its journal is all there is to watch
            logs = list(runs.glob("*/log.jsonl"))
            if logs and logs[0].read_text().count('"kind": "step"') >= kill_after:
                break
            assert proc.poll() is None, "the mission ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    (run,) = runs.iterdir()
    before = read_journal(run)
    with open(run / "log.jsonl", "a") as log:  # a line cut short as a crash mid-write leaves it
        log.write('{"kind": "step", "step": 99, "observ')
    assert not (run / "summary.json").exists()
    assert main(["run", "--resume", str(run), "--quiet"]) == 0
    out = said(capsys)
    assert "cut short" in out and f"{observations(before.steps)} observations from earlier flights" in out
    after = read_journal(run)
    assert after.records[: len(before.records)] == before.records  # flight 1 as it was
    assert not after.torn and (run / "log.jsonl.torn").read_text().startswith('{"kind": "step", "step": 99')
    summary = json.loads((run / "summary.json").read_text())
    assert summary["observations"] == observations(after.steps)
    assert [f["stop_reason"] for f in summary["flights"]][0] == "no end record"
    assert summary["flights"][0]["frames"] == sum(1 for r in before.steps if "observations" in r) >= kill_after - 1


def test_another_missions_journal_is_refused(tmp_path, capsys) -> None:
    mission = write(tmp_path / "mission.yaml", SMALL)
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    other = write(tmp_path / "other.yaml", {**SMALL, "seed": 5})
    capsys.readouterr()
    assert main(["run", str(other), "--continue", str(run), "--quiet"]) == 2
    assert "journal of another mission" in said(capsys)
    assert main(["run", str(mission), "--resume", str(run), "--quiet"]) == 2
    assert "--continue RUN_DIR" in said(capsys)
    assert main(["run", "--resume", str(tmp_path), "--quiet"]) == 2
    assert "not a run directory" in said(capsys)
    # Another battery may fly another budget.
    assert (
        main(
            [
                "run",
                str(write(tmp_path / "longer.yaml", {**SMALL, "budget_s": 30.0})),
                "--continue",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )


def _journal(tmp_path: Path, lines: list[str]) -> Path:
    run = tmp_path / "run"
    run.mkdir(parents=True)
    (run / "log.jsonl").write_text("".join(line + "\n" for line in lines))
    return run


def test_damaged_and_newer_journals_are_refused_with_reasons(tmp_path) -> None:
    mission = parse_mission(SMALL)
    area = build_world(mission).area
    header = {"kind": "header", "schema": 2, "mission_hash": mission.identity_hash(), "agent_version": "0"}
    newer = _journal(tmp_path / "a", [json.dumps({**header, "schema": 4})])
    with pytest.raises(JournalError, match="schema 4"):
        load_run(newer, mission, area)
    damaged = _journal(tmp_path / "b", [json.dumps(header), "{not json", json.dumps({"kind": "flight", "flight": 1})])
    with pytest.raises(JournalError, match="line 2 .*damaged"):
        load_run(damaged, mission, area)
    old = _journal(
        tmp_path / "c", [json.dumps({"kind": "step", "step": 0, "x_m": 1.0, "y_m": 2.0, "budget_used_s": 3.0})]
    )
    with pytest.raises(JournalError, match="no header line"):
        load_run(old, mission, area)
    torn = _journal(tmp_path / "d", [json.dumps(header), json.dumps({"kind": "flight", "flight": 1}), '{"kind": "st'])
    resumed = load_run(torn, mission, area)
    assert resumed.journal.torn and resumed.flight == 2 and resumed.map.gp.n == 0


def test_cells_past_the_missions_grid_are_refused() -> None:
    mission = parse_mission(SMALL)
    area = build_world(mission).area
    step: dict[str, Any] = {
        "kind": "step",
        "step": 0,
        "observations": {"xy_m": [[5.0, 5.0]], "weed_fraction": [0.1]},
        "footprint": {"x_m": 5.0, "y_m": 5.0, "side_m": 4.15},
        "cells": {"row": 31, "col": 0, "cols": 2, "px_m2": 1e-4, "weed_px": [0] * 4, "seen_px": [100] * 4},
    }
    with pytest.raises(JournalError, match="step 0: its cells reach past the mission's 32 x 32 grid"):
        rebuild_map([step], area, FlightSettings.from_mission(mission, area))
    bad = {**step, "cells": {**step["cells"], "row": 0, "weed_px": [101] * 4}}
    with pytest.raises(JournalError, match="step 0: its cells do not hold together"):
        rebuild_map([bad], area, FlightSettings.from_mission(mission, area))


def test_a_memory_budget_loads_the_journal_sparse(tmp_path) -> None:
    """A flight flown exact, continued under a budget its exact map's next refit would pass, is
    loaded sparse (once, from the observations) and says it went sparse for memory there."""
    from agent.mapping.memory import exact_refit_bytes

    mission = parse_mission(SMALL)
    flown = flights.fly(mission, journal_dir=tmp_path)
    assert flown.journal is not None and not flown.result.state.gp.is_sparse
    contents = read_journal(flown.journal.path)
    n = observations(contents.steps)
    area = flown.world.area
    budget = exact_refit_bytes(n, area.grid.size, 4)  # the map fits, its next refit does not
    capped = FlightSettings.from_mission(mission, area, map_budget_bytes=budget)
    rebuilt, _ = rebuild_map(contents.records, area, capped)
    note = rebuilt.gp.sparse_note
    assert rebuilt.gp.is_sparse and rebuilt.gp.n == n and note is not None and note.reason == "memory"
    assert note.n == n
    free, _ = rebuild_map(contents.records, area, FlightSettings.from_mission(mission, area))
    assert not free.gp.is_sparse
