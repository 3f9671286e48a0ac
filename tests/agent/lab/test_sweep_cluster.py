"""Sweeps on a real multi-node Ray cluster on this machine, driven through the CLI's
``--address`` as the sweep documentation's cluster steps have it: a head (which flies nothing:
no CPUs) and a second node that flies every run, so each run's files travel back to the
driver's output directory through Ray; and a driver stopped mid-sweep and started again against
the same cluster flies only what was left."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from agent.lab.results import read_table
from agent.lab.sweep import finished
from agent.lab.sweepfile import parse_sweep

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow

BASE = {
    "budget_s": 25.0,
    "field": {"synthetic": {"seed": 1, "size_m": [30.0, 30.0], "n_patches": 4}},
    "gp": {"grid_cells": 32},
}
SMALL_OBJECT_STORE_BYTES = 80 * 1024 * 1024


@pytest.fixture(scope="module")
def cluster():
    """A head with no CPUs (the machine the sweep is started on) and one worker node of one CPU."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 0, "object_store_memory": SMALL_OBJECT_STORE_BYTES, "include_dashboard": False},
    )
    try:
        worker = cluster.add_node(num_cpus=1, object_store_memory=SMALL_OBJECT_STORE_BYTES)
        cluster.wait_for_nodes()
        yield cluster, worker
    finally:
        cluster.shutdown()


def sweep_command(path: Path, out: Path, address: str) -> list[str]:
    return [sys.executable, "-m", "agent.cli", "sweep", str(path), "--address", address, "--out", str(out), "--quiet"]


def write_sweep(tmp_path: Path, sweep: dict) -> Path:
    path = tmp_path / f"{sweep['name']}.yaml"
    path.write_text(yaml.safe_dump(sweep))
    return path


def test_a_sweep_flown_on_the_second_node_brings_every_run_back_to_the_drivers_directory(cluster, tmp_path):
    c, _ = cluster
    sweep = {"name": "on_a_cluster", "base": BASE, "axes": {"planner.kind": ["ipp", "lawnmower"]}}
    path = write_sweep(tmp_path, sweep)
    out = tmp_path / "out"
    proc = subprocess.run(sweep_command(path, out, c.address), capture_output=True, text=True, timeout=480)
    assert proc.returncode == 0, proc.stderr
    assert "2 flown, 0 failed, 0 already finished, of 2" in " ".join(proc.stderr.split())
    plan = parse_sweep(sweep, base_dir=tmp_path)
    rows = read_table(out / "results.csv")
    assert [r["run_id"] for r in rows] == [r.run_id for r in plan.runs]
    for run, row in zip(plan.runs, rows, strict=True):
        assert row["status"] == "ok" and row["error"] is None, row["error"]
        folder = out / "runs" / run.run_id
        assert sorted(p.name for p in folder.iterdir()) == ["log.jsonl", "mission.yaml", "result.json", "summary.json"]
        assert (folder / "mission.yaml").read_text() == run.mission.to_yaml()
        summary = json.loads((folder / "summary.json").read_text())
        steps = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
        assert summary["steps"] == row["steps"] == len([s for s in steps if s["kind"] == "step"]) >= 1
        assert json.loads((folder / "result.json").read_text()) == json.loads(json.dumps(finished(out, run)))
    assert not list(out.glob("runs/.*.tmp"))  # every run directory written whole


def test_a_driver_stopped_and_started_again_against_the_same_cluster_flies_only_what_was_left(cluster, tmp_path):
    c, _ = cluster
    sweep = {"name": "stopped", "base": BASE, "axes": {"seed": [0, 1, 2, 3], "planner.kind": ["lawnmower"]}}
    path = write_sweep(tmp_path, sweep)
    out = tmp_path / "out"
    plan = parse_sweep(sweep, base_dir=tmp_path)
    proc = subprocess.Popen(
        sweep_command(path, out, c.address),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # Ctrl-C reaches it, even under `cmd &`
    )
    deadline = time.monotonic() + 300.0
    while not any(finished(out, r) for r in plan.runs):  # another process's progress: read off its disk
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run finished"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    kept = {r.run_id: (out / "runs" / r.run_id / "result.json").read_bytes() for r in plan.runs if finished(out, r)}
    assert 1 <= len(kept) < len(plan.runs)

    again = subprocess.run(sweep_command(path, out, c.address), capture_output=True, text=True, timeout=480)
    assert again.returncode == 0, again.stderr
    left = len(plan.runs) - len(kept)
    assert f"{left} flown, 0 failed, {len(kept)} already finished, of 4" in " ".join(again.stderr.split())
    assert all(finished(out, r) for r in plan.runs)
    for run_id, data in kept.items():  # a run done before the stop is not flown again
        assert (out / "runs" / run_id / "result.json").read_bytes() == data
    assert len(read_table(out / "results.csv")) == len(plan.runs)
