"""Disks: the output directory checked before take-off, and a disk that fills mid-mission (a real
tmpfs, filled to ENOSPC between two steps) ends the mission with the vehicle home."""

from pathlib import Path

import flights
import numpy as np
import pytest
import yaml
from tiny_disk import fill, tiny_disk

from agent.config import ConfigError
from agent.journal import Journal, read_journal
from agent.preflight import check_output_dir

SMALL = {
    "name": "disk",
    "seed": 3,
    "budget_s": 120.0,
    "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 5, "patch_radius_m": 2.5}},
    "gp": {"grid_cells": 32},
}


PAGE_BYTES = 4096  # tmpfs pages: a file's last page takes bytes after the disk is full


def test_a_disk_that_fills_mid_mission_ends_it_with_the_vehicle_home(tmp_path):
    flight = flights.flight(SMALL)
    world = flight.world
    with tiny_disk(tmp_path / "disk", 4096) as disk:
        journal = Journal.create(disk, name="disk")
        steps = []
        log_at_fill: list[int] = []

        def on_step(m):
            steps.append(m)
            if len(steps) == 3:
                log_at_fill.append((journal.path / "log.jsonl").stat().st_size)
                fill(disk)

        result = flights.fly(flight, journal=journal, on_step=on_step).result
        journal.close()
        lost = journal.lost
        contents = read_journal(journal.path)
        raw = (journal.path / "log.jsonl").read_bytes()
    assert result.stop_reason == "disk full"
    assert [e.kind for e in result.events] == ["disk full"]
    # the mission's safe ending flown: back over the start and landed
    assert flight.vehicle.alt_m == 0.0
    assert np.allclose(result.trajectory_m[-1], world.area.start_m)
    # the log: every line complete, nothing torn, the three steps before the disk filled and those
    # that still fitted in the page the log had begun (the file system's last free bytes)
    assert raw.endswith(b"\n") and not contents.torn
    kept = len(contents.steps)
    assert 3 <= kept < len(result.steps)
    assert len(raw) <= -(-log_at_fill[0] // PAGE_BYTES) * PAGE_BYTES
    assert lost is not None and lost.disk_full and lost.lines_kept == len(contents.records)
    assert lost.by_kind["step"] == len(result.steps) - kept and lost.by_kind["end"] == 1 and lost.by_kind["event"] == 1


def test_the_output_directory_is_checked_before_take_off(tmp_path):
    in_the_way = tmp_path / "runs"
    in_the_way.write_text("a file where the runs go")
    for create in (False, True):
        with pytest.raises(ConfigError, match="output_dir: .* is a file, not a directory"):
            check_output_dir(in_the_way, 1000, create=create)
        with pytest.raises(ConfigError, match="cannot be made: .* is a file"):
            check_output_dir(in_the_way / "below", 1000, create=create)
    check_output_dir(tmp_path / "new" / "runs", 1000, create=True)
    assert (tmp_path / "new" / "runs").is_dir() and not list((tmp_path / "new" / "runs").iterdir())
    with tiny_disk(tmp_path / "small", 1024) as small:
        with pytest.raises(ConfigError, match=r"output_dir: .* has 1\.0 MiB free; the run directory needs about 2\.0"):
            check_output_dir(small, 2 * 2**20, create=False)


def test_a_read_only_output_directory_is_refused_by_validate_and_run(tmp_path):
    import subprocess
    import sys

    ro = tmp_path / "ro"
    with tiny_disk(ro, 1024):
        done = subprocess.run(["mount", "-o", "remount,ro", str(ro)], capture_output=True, timeout=30, check=False)
        if done.returncode != 0:
            pytest.skip("cannot remount read-only")
        mission = tmp_path / "m.yaml"
        mission.write_text(yaml.safe_dump({**SMALL, "output_dir": str(ro / "runs")}))
        for command in (["validate", str(mission)], ["run", str(mission), "--quiet"]):
            out = subprocess.run(
                [sys.executable, "-m", "agent.cli", *command],
                capture_output=True,
                text=True,
                timeout=120,
                cwd=Path(__file__).resolve().parents[2],
                check=False,
            )
            assert out.returncode == 2, out.stderr
            assert "output_dir" in out.stderr and "not writable" in out.stderr, out.stderr
            assert "Traceback" not in out.stderr
        assert not (ro / "runs").exists()


def test_a_disk_that_fills_over_mavlink_ends_the_mission_landed_at_home(tmp_path):
    # The MAVLink simulator on the in-memory link, on a virtual clock: the disk fills after 3 steps.
    import math

    from mavlink_harness import fly_in_memory, wait_until
    from virtual_clock import run_virtual

    async def fill_after_three(server, flight, steps, events):
        await wait_until(lambda: len(steps) >= 3)
        fill(disk)

    with tiny_disk(tmp_path / "disk", 4096) as disk:
        flown = run_virtual(fly_in_memory(SMALL, disk, during=fill_after_three))
        (run,) = [p for p in disk.iterdir() if p.is_dir()]
        raw = (run / "log.jsonl").read_bytes()
        contents = read_journal(run)
    assert flown.result.stop_reason == "disk full"
    x, y, z = flown.server.sim.vehicle.position_m  # east/north of home, and home is the start point
    assert not flown.server.sim.armed and z == 0.0 and math.hypot(x, y) < 0.1
    assert raw.endswith(b"\n") and not contents.torn
    assert 3 <= len(contents.steps) < len(flown.result.steps)


def test_run_on_a_disk_that_fills_prints_the_summary_says_what_was_lost_and_exits_4(tmp_path, monkeypatch, capsys):
    # The real CLI on a real tmpfs that passes the check before take-off; the disk is filled (for
    # real, to ENOSPC) right after the third step is journaled.
    from agent.cli import EXIT_INCOMPLETE, main
    from agent.mission.driver import MissionDriver

    record = MissionDriver._record

    log_at_fill: list[int] = []

    async def record_then_fill(self, command):
        await record(self, command)
        if len(self.steps) == 3:
            log_at_fill.append((self.journal.path / "log.jsonl").stat().st_size)
            fill(disk)

    monkeypatch.setattr(MissionDriver, "_record", record_then_fill)
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(SMALL))
    with tiny_disk(tmp_path / "disk", 40 * 1024) as disk:
        rc = main(["run", str(mission), "--quiet", "--output-dir", str(disk / "runs")])
        (run,) = (disk / "runs").iterdir()
        contents = read_journal(run)
        raw = (run / "log.jsonl").read_bytes()
        has_summary = (run / "summary.json").exists() or (run / "summary.json.tmp").exists()
    out, err = capsys.readouterr()
    assert rc == EXIT_INCOMPLETE
    assert "disk full" in out  # the summary table, printed though it could not be written
    assert "log.jsonl could not be written (No space left on device)" in err and "were not written" in err
    assert "Traceback" not in err
    assert raw.endswith(b"\n") and not contents.torn and len(contents.steps) >= 3
    assert len(raw) <= -(-log_at_fill[0] // PAGE_BYTES) * PAGE_BYTES  # only what fitted in the log's last page
    assert not has_summary  # and no half of one


@pytest.mark.slow
def test_a_refused_return_on_a_full_disk_is_said_with_what_was_lost(tmp_path, monkeypatch, capsys):
    # The disk fills after the third step and the autopilot refuses the return: every event is
    # printed, the journal's loss is counted (the refusals among it), exit 4, no traceback.
    from agent.autopilot.base import AutopilotError
    from agent.autopilot.inprocess import InProcessAutopilot
    from agent.cli import EXIT_INCOMPLETE, main
    from agent.mission.driver import MissionDriver

    record = MissionDriver._record

    log_at_fill: list[int] = []

    async def record_then_fill(self, command):
        await record(self, command)
        if len(self.steps) == 3:
            log_at_fill.append((self.journal.path / "log.jsonl").stat().st_size)
            fill(disk)

    async def return_refused(self):
        raise AutopilotError("return refused by the autopilot")

    monkeypatch.setattr(MissionDriver, "_record", record_then_fill)
    monkeypatch.setattr(InProcessAutopilot, "return_to_launch", return_refused)
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(SMALL))
    with tiny_disk(tmp_path / "disk", 40 * 1024) as disk:
        rc = main(["run", str(mission), "--quiet", "--output-dir", str(disk / "runs")])
        (run,) = (disk / "runs").iterdir()
        contents = read_journal(run)
        log_size = (run / "log.jsonl").stat().st_size
    err = capsys.readouterr().err
    assert rc == EXIT_INCOMPLETE, err
    assert "disk full at" in err and "return refused by the autopilot" in err and "Traceback" not in err
    assert len(contents.steps) >= 3 and not contents.torn
    assert log_size <= -(-log_at_fill[0] // PAGE_BYTES) * PAGE_BYTES  # only what fitted in the log's last page
    (lost,) = [line for line in err.splitlines() if line.startswith("error") and "were not written" in line]
    assert "1 end" in lost and " event" in lost
