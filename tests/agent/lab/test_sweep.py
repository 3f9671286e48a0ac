"""A tiny sweep on a real local Ray: the table, the skip on rerun, a failed run recorded."""

import json
import shutil
from pathlib import Path

import pytest
import yaml

from agent.lab.results import read_table
from agent.lab.sweep import run_sweep
from agent.lab.sweepfile import parse_sweep

ray = pytest.importorskip("ray")

BASE = {
    "budget_s": 25.0,
    "field": {"synthetic": {"seed": 1, "size_m": [30.0, 30.0], "n_patches": 4}},
    "gp": {"grid_cells": 32},
}
TINY = {
    "name": "tiny",
    "base": BASE,
    "axes": {"planner.kind": ["ipp", "lawnmower"], "seed": [0]},
    "starts": {"random": 2, "seed": 0},
}


@pytest.fixture(scope="module")
def local_ray():
    from agent.lab.run import ONE_THREAD_ENV

    ray.init(
        address="local",  # a Ray of its own, never a cluster another test (or `ray start`) left running
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        object_store_memory=128 * 1024 * 1024,
        runtime_env={"env_vars": dict(ONE_THREAD_ENV)},
    )
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def tiny_sweep(local_ray, tmp_path_factory):
    plan = parse_sweep(TINY, base_dir=Path("."))
    out = tmp_path_factory.mktemp("tiny")
    seen = []
    outcome = run_sweep(plan, out, on_progress=seen.append)
    return plan, out, outcome, seen


def test_a_tiny_sweep_writes_one_row_and_one_run_directory_per_run(tiny_sweep):
    plan, out, outcome, seen = tiny_sweep
    assert len(plan.runs) == 4
    assert (outcome.done, outcome.failed, outcome.skipped, outcome.interrupted) == (4, 0, 0, False)
    assert seen[-1].done == 4 and seen[-1].running == 0
    rows = read_table(out / "results.csv")
    assert [r["run_id"] for r in rows] == [r.run_id for r in plan.runs]
    by_id = {r.run_id: r for r in plan.runs}
    for row in rows:
        run = by_id[row["run_id"]]
        assert row["status"] == "ok" and row["error"] is None
        assert row["planner.kind"] == run.mission.planner.kind and row["seed"] == run.mission.seed
        assert row["vehicle.start_m"] == list(run.start_m)
        assert row["method"] == run.method and row["field"] == "synthetic default 30x30 m"
        assert 0 < row["budget_used_s"] <= 25.0 + 1.0 and row["steps"] >= 1
        assert row["wall_s"] > 0 and row["host"]
        folder = out / "runs" / row["run_id"]
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["steps"] == row["steps"]
        steps = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
        assert len([s for s in steps if s["kind"] == "step"]) == row["steps"]
        assert (folder / "mission.yaml").read_text() == run.mission.to_yaml()
    described = yaml.safe_load((out / "sweep.yaml").read_text())
    assert [r["run_id"] for r in described["runs"]] == [r.run_id for r in plan.runs]


def test_a_rerun_flies_only_what_is_missing_or_torn(tiny_sweep, tmp_path):
    plan, out, _, _ = tiny_sweep
    shutil.copytree(out, tmp_path, dirs_exist_ok=True)
    again = run_sweep(plan, tmp_path)
    assert (again.done, again.failed, again.skipped) == (0, 0, 4)
    # A sweep killed mid-way leaves runs missing or torn: the rerun flies exactly those.
    shutil.rmtree(tmp_path / "runs" / plan.runs[0].run_id)
    (tmp_path / "runs" / plan.runs[3].run_id / "result.json").write_text('{"run_id": "')
    resumed = run_sweep(plan, tmp_path)
    assert (resumed.done, resumed.failed, resumed.skipped) == (2, 0, 2)
    assert len(read_table(tmp_path / "results.csv")) == 4


def test_the_report_draws_every_figure_and_tables_every_method(tiny_sweep, tmp_path):
    from agent.lab.report import write_report

    _, out, _, _ = tiny_sweep
    written = write_report(out, tmp_path)
    names = {p.name for p in written}
    for stem in ("curves", "time", "trajectories"):
        assert f"{stem}_synthetic_default_30x30_m.png" in names and f"{stem}_synthetic_default_30x30_m.svg" in names
    assert all(p.stat().st_size > 5000 for p in written if p.suffix in (".png", ".svg"))
    report = (tmp_path / "report.md").read_text()
    assert "4 runs finished, 0 failed" in report
    table = [line for line in report.splitlines() if line.startswith(("| ipp/quadtree", "| lawnmower"))]
    assert len(table) == 2 and all(line.split("|")[2].strip() == "2" for line in table)
    assert "t80 ÷ lawnmower" in report


def test_a_failing_run_is_recorded_with_its_error_and_the_sweep_goes_on(local_ray, tmp_path):
    # The run's clock starts before its mission is parsed and its field generated (a 30 m field at
    # 1 cm a pixel: tens of milliseconds), so a 1 ms run timeout has passed before the first step.
    sweep = {
        "name": "timeouts",
        "base": {**BASE, "budget_s": 20.0},
        "run_timeout_s": 0.001,
        "axes": {"budget_s": [2400.0]},
    }
    plan = parse_sweep(sweep, base_dir=Path("."))
    outcome = run_sweep(plan, tmp_path)
    assert (outcome.done, outcome.failed) == (0, 1)
    (row,) = read_table(tmp_path / "results.csv")
    assert row["status"] == "failed"
    assert "still flying after 0.001 s" in row["error"]
    folder = tmp_path / "runs" / row["run_id"]
    assert (folder / "mission.yaml").is_file()  # what the run had written is kept
    assert json.loads((folder / "result.json").read_text())["status"] == "failed"

    # A failed run is flown again by the next run of the sweep (here it fails again, the same way).
    again = run_sweep(plan, tmp_path)
    assert (again.done, again.failed, again.skipped) == (0, 1, 0)


def test_ctrl_c_stops_the_sweep_cleanly_and_the_rerun_flies_only_what_was_left(local_ray, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from agent.lab.sweep import finished

    sweep = {"name": "interrupted", "base": BASE, "axes": {"seed": list(range(6)), "planner.kind": ["lawnmower"]}}
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(sweep))
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "sweep", str(path), "--out", str(out), "--max-parallel", "1", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # Ctrl-C reaches it, even under `cmd &`
    )
    plan = parse_sweep(sweep, base_dir=tmp_path)
    deadline = time.monotonic() + 240.0
    while not any(finished(out, r) for r in plan.runs):  # another process's progress: read off its disk
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run finished"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    done_before = sum(1 for r in plan.runs if finished(out, r))
    assert 1 <= done_before < 6
    resumed = run_sweep(plan, out)
    assert (resumed.done, resumed.skipped, resumed.failed) == (6 - done_before, done_before, 0)


def _damaged(out: Path, tmp_path: Path, damage: str) -> Path:
    """A copy of the tiny sweep's directory with one thing damaged."""
    import csv

    copy = tmp_path / "sweep"
    shutil.copytree(out, copy)
    table = copy / "results.csv"
    with open(table, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    if damage == "a missing column":
        col = header.index("status")
        rows = [r[:col] + r[col + 1 :] for r in rows]
    elif damage == "an extra cell":
        rows[2] = rows[2] + ["surplus"]
    elif damage == "a t80 that is not a number":
        rows[1][header.index("t80_s")] = "soon"
    elif damage == "a status of neither ok nor failed":
        rows[1][header.index("status")] = "maybe"
    elif damage == "a changed digit in a run log":
        log = copy / "runs" / rows[1][0] / "log.jsonl"
        records = log.read_text(encoding="utf-8").splitlines()
        k = next(i for i, r in enumerate(records) if '"budget_used_s": ' in r)
        at = records[k].index('"budget_used_s": ') + len('"budget_used_s": ')
        records[k] = records[k][:at] + str((int(records[k][at]) + 1) % 10) + records[k][at + 1 :]
        log.write_text("\n".join(records) + "\n", encoding="utf-8")
    elif damage == "a damaged run log":
        log = copy / "runs" / rows[1][0] / "log.jsonl"
        records = log.read_text(encoding="utf-8").splitlines()
        records[2] = records[2][: len(records[2]) // 2]
        log.write_text("\n".join(records) + "\n", encoding="utf-8")
    with open(table, "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows(rows)
    return copy


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        ("a missing column", "no column status"),
        ("an extra cell", "line 3: more cells than the"),
        ("a t80 that is not a number", "column t80_s: 'soon' is not a finite number"),
        ("a status of neither ok nor failed", "column status: 'maybe', expected one of ok, failed"),
        ("a damaged run log", "is not a JSON record"),
        ("a changed digit in a run log", "was changed"),
    ],
)
def test_a_damaged_sweep_directory_is_refused_by_report_in_one_line(tiny_sweep, tmp_path, capsys, damage, needle):
    from agent.cli import main

    _, out, _, _ = tiny_sweep
    sweep_dir = _damaged(out, tmp_path, damage)
    assert main(["report", str(sweep_dir), "--out", str(tmp_path / "report")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "Traceback" not in err, err
    assert not (tmp_path / "report").exists()  # nothing written
