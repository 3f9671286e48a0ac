"""Every line of a journal checked as it is read back: a changed digit names its line, a record
no agent writes names its key, a torn last line is set aside exactly as it is reported, and a
log too large is refused before it is read."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml

from agent.cli import main

MISSION: dict[str, Any] = {
    "budget_s": 40.0,
    "field": {"synthetic": {"seed": 1, "size_m": [20.0, 20.0], "n_patches": 2}},
    "gp": {"grid_cells": 32},
}


def _mission_file(folder: Path) -> Path:
    path = folder / "m.yaml"
    path.write_text(yaml.safe_dump({**MISSION, "output_dir": str(folder / "runs")}))
    return path


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One finished run directory, flown once for the module's tests (each damages a copy)."""
    folder = tmp_path_factory.mktemp("flown")
    assert main(["run", str(_mission_file(folder)), "--quiet"]) == 0
    (run_dir,) = (folder / "runs").iterdir()
    return run_dir


@pytest.fixture
def run(flown: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A finished run directory of this test's own (a copy of ``flown``) and its mission file."""
    run_dir = tmp_path / "runs" / flown.name
    shutil.copytree(flown, run_dir)
    return run_dir, _mission_file(tmp_path)


def _lines(run_dir: Path) -> list[str]:
    return (run_dir / "log.jsonl").read_text(encoding="utf-8").splitlines()


def _write(run_dir: Path, lines: list[str]) -> None:
    (run_dir / "log.jsonl").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _step_at(lines: list[str]) -> int:
    return next(i for i, line in enumerate(lines) if '"kind": "step"' in line and '"observations"' in line)


def test_every_line_is_chained(run) -> None:
    run_dir, _ = run
    lines = _lines(run_dir)
    assert lines and all(line.endswith('"}') and ', "chain": "' in line for line in lines)


@pytest.mark.parametrize("where", ["middle", "last"])
@pytest.mark.parametrize("command", ["resume", "continue", "export"])
def test_a_changed_digit_is_named_by_its_line(run, capsys, where: str, command: str) -> None:
    run_dir, mission = run
    lines = _lines(run_dir)
    k = _step_at(lines) if where == "middle" else len(lines) - 1
    # a digit of a number changed, the JSON still valid
    text = lines[k]
    at = next(i for i, ch in enumerate(text) if ch.isdigit() and text[i - 1] in ": .")
    lines[k] = text[:at] + str((int(text[at]) + 1) % 10) + text[at + 1 :]
    _write(run_dir, lines)
    capsys.readouterr()
    args = {
        "resume": ["run", "--resume", str(run_dir), "--quiet"],
        "continue": ["run", str(mission), "--continue", str(run_dir), "--quiet"],
        "export": ["export", str(run_dir)],
    }[command]
    assert main(args) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"log.jsonl line {k + 1}:" in err and "was changed" in err and "Traceback" not in err, err


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda r: r | {"x_m": float("nan")}, "'x_m' is"),
        (lambda r: r | {"y_m": 1e308}, "'y_m' is 1e+308, expected a number in"),
        (lambda r: r | {"hyper": {**r["hyper"], "wiggle": 1.0}}, "'hyper' is not a mapping of exactly"),
        (lambda r: {k: v for k, v in r.items() if k != "budget_used_s"}, "'budget_used_s' is missing"),
        (lambda r: r | {"flight": "one"}, "'flight' is 'one', expected an integer >= 1"),
        (lambda r: r | {"weed_coverage_pct": "lots"}, "'weed_coverage_pct' is 'lots'"),
        (lambda r: r | {"footprint": {**r["footprint"], "side_m": 1e300}}, "'side_m' is 1e+300"),
        (lambda r: r | {"observations": {"xy_m": [[0.0, 0.0]], "weed_fraction": [0.1, 0.2]}}, "one per xy_m"),
        (
            lambda r: r | {"cells": {**r["cells"], "weed_px": [v + 1 for v in r["cells"]["seen_px"]]}},
            "'cells.weed_px' counts more weed pixels than 'cells.seen_px' counts pixels",
        ),
        (
            lambda r: r | {"cells": {**r["cells"], "cols": len(r["cells"]["seen_px"]) + 1}},
            "'cells.seen_px' is not a list of whole rows",
        ),
        (lambda r: r | {"cells": {**r["cells"], "row": -1}}, "'row' is -1, expected an integer >= 0"),
        (lambda r: r | {"cells": {**r["cells"], "px_m2": 0.0}}, "'px_m2' is 0.0, expected a number in"),
        (lambda r: r | {"cells": {**r["cells"], "seen_px": [0.5] * len(r["cells"]["seen_px"])}}, "a pixel count"),
    ],
)
def test_a_step_no_agent_writes_is_refused_naming_its_line_and_key(run, capsys, change, needle) -> None:
    run_dir, _ = run
    lines = _lines(run_dir)
    k = _step_at(lines)
    record = json.loads(lines[k])
    lines[k] = json.dumps(change({key: v for key, v in record.items() if key != "chain"}))
    _write(run_dir, lines)
    capsys.readouterr()
    assert main(["run", "--resume", str(run_dir), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"line {k + 1}:" in err and needle in err and "Traceback" not in err, err


def test_a_header_of_an_unknown_schema_is_refused(run, capsys) -> None:
    run_dir, _ = run
    lines = _lines(run_dir)
    lines[0] = json.dumps({**json.loads(lines[0]), "schema": "two"})
    _write(run_dir, lines)
    assert main(["export", str(run_dir)]) == 2
    assert "line 1: 'schema' is 'two', expected an integer >= 1" in " ".join(capsys.readouterr().err.split())


def test_a_torn_last_line_is_set_aside_as_reported_and_the_next_flight_reads_back(run, capsys) -> None:
    run_dir, _ = run
    lines = _lines(run_dir)
    torn = lines[-1][: len(lines[-1]) // 2]
    _write(run_dir, [*lines[:-1], torn])  # cut short, yet ending with a newline
    capsys.readouterr()
    assert main(["run", "--resume", str(run_dir), "--quiet"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "left out" in err
    assert (run_dir / "log.jsonl.torn").read_text(encoding="utf-8") == torn + "\n"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["flight"] == 2 and len(summary["flights"]) == 2
    assert main(["export", str(run_dir)]) == 0  # the log, with flight 2 after the set-aside line, reads whole


def test_a_journal_too_large_is_refused_before_it_is_read(run, capsys) -> None:
    run_dir, _ = run
    with open(run_dir / "log.jsonl", "r+b") as f:
        f.truncate(200_000_000)  # sparse: the size says 200 MB, nothing to read
    assert main(["run", "--resume", str(run_dir), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "200000000 bytes, more than the 64000000 a journal may hold" in err and "Traceback" not in err, err


def test_a_log_whose_header_was_cut_away_is_refused(run, capsys) -> None:
    # without its header the chained lines could not be checked: never read as a log of no schema
    run_dir, _ = run
    lines = _lines(run_dir)
    _write(run_dir, lines[1:])
    assert main(["export", str(run_dir)]) == 2
    assert "line 1: a chained line with no schema-3 header before it" in " ".join(capsys.readouterr().err.split())
