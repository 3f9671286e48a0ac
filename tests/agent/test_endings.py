"""Every way the process ends brings the vehicle home: the CLI as a subprocess flying the MAVLink
simulator over loopback UDP (the vehicle clock 20x the wall clock), ended by SIGTERM (what
systemd and docker send), SIGINT (Ctrl-C), two signals, and ``kill -9`` followed by a rerun. In
memory: the autopilot's own failsafes for a dead agent, warned about or required."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import os
import signal
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from mavlink_harness import FAST, SMALL, SPEEDUP, fly_in_memory, fly_over_mavlink, free_udp_port, wait_until
from virtual_clock import run_virtual

from agent.autopilot.base import AutopilotError
from agent.autopilot.codec import mavlink2 as m2
from agent.journal import read_log
from sim.mavlink_vehicle import MavlinkVehicleServer

ROOT = Path(__file__).resolve().parents[2]
WALL_LIMIT_S = 240.0  # every wait below is bounded by this (a stuck run fails, it never hangs)


class Agent:
    """``weedmap-agent run`` in a subprocess, flying ``port``."""

    def __init__(self, proc: asyncio.subprocess.Process, runs: Path) -> None:
        self.proc, self.runs = proc, runs

    @classmethod
    async def start(cls, mission: Path, port: int, runs: Path, *extra: str) -> Agent:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "agent.cli",
            "run",
            *([str(mission)] if mission else []),
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--output-dir",
            str(runs),
            "--quiet",
            *extra,
            cwd=ROOT,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"},
        )
        return cls(proc, runs)

    async def steps(self) -> int:
        logs = list(self.runs.glob("*/log.jsonl"))
        if not logs:
            return 0
        newest = max(logs, key=lambda p: p.stat().st_mtime)
        return sum(1 for r in read_log(newest) if r["kind"] == "step")

    async def until_steps(self, n: int) -> None:
        async with asyncio.timeout(WALL_LIMIT_S):
            while await self.steps() < n:
                if self.proc.returncode is not None:
                    raise AssertionError(f"the agent exited with {self.proc.returncode} before {n} steps")
                await asyncio.sleep(0.2)

    async def finish(self) -> tuple[int, str]:
        async with asyncio.timeout(WALL_LIMIT_S):
            _, err = await self.proc.communicate()
        assert self.proc.returncode is not None
        return self.proc.returncode, err.decode()


def write_mission(tmp_path: Path, **changes: Any) -> Path:
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump({**SMALL, "budget_s": 600.0, **changes}))
    return path


def landed_at_home(server: MavlinkVehicleServer) -> bool:
    x, y, z = server.sim.vehicle.position_m
    return not server.sim.armed and z == 0.0 and math.hypot(x, y) < 0.1


def run_dirs(runs: Path) -> list[Path]:
    return sorted(p for p in runs.iterdir() if p.is_dir())


def sim(port: int) -> MavlinkVehicleServer:
    return MavlinkVehicleServer(
        f"udpout:127.0.0.1:{port}", speedup=SPEEDUP, prearm_s=0.0, gps_lock_s=0.0, rtl_alt_m=7.0
    )


@pytest.mark.udp
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_ends_the_mission_landed_at_home_with_a_summary(tmp_path, sig, code) -> None:
    mission, port = write_mission(tmp_path), free_udp_port()

    async def run() -> tuple[int, str, bool, float]:
        async with sim(port) as server:
            agent = await Agent.start(mission, port, tmp_path / "runs")
            await agent.until_steps(5)
            assert server.sim.armed and server.sim.alt_m > 6.0
            agent.proc.send_signal(sig)
            rc, err = await agent.finish()
            return rc, err, landed_at_home(server), server.sim.boot_s

    rc, err, home, _ = asyncio.run(run())
    assert rc == code, err
    assert home, err  # landed at home, disarmed, before the process exited
    assert "Traceback" not in err and f"ended by {sig.name}" in err and "landed and disarmed" in err
    (run_dir,) = run_dirs(tmp_path / "runs")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "interrupted" and summary["events"]["interrupted"] == 1
    records = read_log(run_dir / "log.jsonl")
    (event,) = [r for r in records if r.get("event") == "interrupted"]
    assert event["signal"] == sig.name and "returning to launch" in event["message"]
    assert records[-1]["kind"] == "end" and records[-1]["stop_reason"] == "interrupted"
    assert summary["budget_used_s"] < 600.0


@pytest.mark.udp
def test_a_second_signal_skips_the_wait_once_the_return_is_commanded(tmp_path) -> None:
    mission, port = write_mission(tmp_path), free_udp_port()

    async def run() -> tuple[int, str]:
        async with sim(port) as server:
            agent = await Agent.start(mission, port, tmp_path / "runs")
            await agent.until_steps(5)
            agent.proc.send_signal(signal.SIGTERM)
            async with asyncio.timeout(WALL_LIMIT_S):
                while server.sim.mode != "RTL":  # the return is commanded
                    await asyncio.sleep(0.01)
            agent.proc.send_signal(signal.SIGINT)
            rc, err = await agent.finish()
            async with asyncio.timeout(WALL_LIMIT_S):  # the autopilot flies the rest by itself
                while server.sim.armed:
                    await asyncio.sleep(0.05)
            assert landed_at_home(server)
            return rc, err

    rc, err = asyncio.run(run())
    assert rc == 143 and "landed and disarmed" not in err, err  # it did not wait for the touchdown
    (run_dir,) = run_dirs(tmp_path / "runs")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["events"]["return wait skipped"] == 1 and summary["stop_reason"] == "interrupted"
    (skipped,) = [r for r in read_log(run_dir / "log.jsonl") if r.get("event") == "return wait skipped"]
    assert "the vehicle is in RTL at" in skipped["message"]


@pytest.mark.slow
@pytest.mark.udp
def test_after_kill_9_a_rerun_is_refused_unless_it_resumes_with_the_budget_left(tmp_path) -> None:
    mission, port = write_mission(tmp_path, budget_s=300.0), free_udp_port()
    runs = tmp_path / "runs"

    async def run() -> dict[str, Any]:
        async with sim(port) as server:
            first = await Agent.start(mission, port, runs)
            await first.until_steps(8)
            first.proc.kill()  # kill -9: no return, no summary; the vehicle hovers in GUIDED
            await first.finish()
            (killed,) = run_dirs(runs)
            assert server.sim.armed and server.sim.mode == "GUIDED" and server.sim.alt_m > 6.0
            fresh = await Agent.start(mission, port, runs)  # a fresh run on top: refused
            refused_rc, refused_err = await fresh.finish()
            assert server.sim.armed and server.sim.alt_m > 6.0 and server.sim.mode == "GUIDED"
            resumed = await Agent.start(None, port, runs, "--resume", str(killed))  # type: ignore[arg-type]
            resumed_rc, resumed_err = await resumed.finish()
            return {
                "killed": killed,
                "refused": (refused_rc, refused_err),
                "resumed": (resumed_rc, resumed_err),
                "home": landed_at_home(server),
            }

    out = asyncio.run(run())
    rc, err = out["refused"]
    assert rc == 3 and "already airborne" in err and "--resume" in err and "Traceback" not in err, err
    rc, err = out["resumed"]
    assert rc == 0 and out["home"], err
    records = read_log(out["killed"] / "log.jsonl")
    flights = [r for r in records if r["kind"] == "flight"]
    assert len(flights) == 2
    used_1 = max(r["budget_used_s"] for r in records if r["kind"] == "step" and r["flight"] == 1)
    (left,) = [r for r in records if r.get("event") == "budget left"]
    assert f"{300.0 - used_1:.0f} of 300 s" in left["message"]
    (end,) = [r for r in records if r["kind"] == "end"]
    assert end["flight"] == 2 and used_1 + end["budget_used_s"] <= 300.0 + 2.0  # one budget for both


def test_autopilot_failsafes_off_are_warned_about_or_refused(tmp_path) -> None:
    off = {"FS_GCS_ENABLE": 0.0, "MAV_GCS_SYSID": 255.0, "FS_OPTIONS": 0.0, "BATT_FS_LOW_ACT": 2.0,
           "BATT_FS_CRT_ACT": 1.0, "FENCE_ENABLE": 0.0, "FENCE_ACTION": 1.0}  # fmt: skip
    data = {**SMALL, "budget_s": 40.0}
    flown = run_virtual(fly_in_memory(data, tmp_path / "warned", failsafe_params=dict(off)))
    (event,) = flown.journal_events("autopilot failsafe off")
    assert "GCS heartbeat loss, fence" in event["message"] and "MAV_GCS_SYSID=255" in event["message"]
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    strict = {**data, "failsafe": {"require_autopilot_failsafes": True}}
    with pytest.raises(AutopilotError, match=r"failsafes for a dead agent are off \(GCS heartbeat loss, fence\)"):
        run_virtual(fly_in_memory(strict, tmp_path / "refused", failsafe_params=dict(off)))
    flown = run_virtual(fly_in_memory(strict, tmp_path / "set"))  # the simulator's own are set: it flies
    assert flown.result.steps and not flown.journal_events("autopilot failsafe off")


def test_a_pinned_autopilot_that_never_speaks_is_a_clear_error(tmp_path) -> None:
    data = {**SMALL, "budget_s": 40.0}
    opts = dataclasses.replace(FAST, connect_timeout_s=3.0)
    with pytest.raises(AutopilotError, match=r"no autopilot to fly .* heard system 1 component 1, but no system 9"):
        run_virtual(fly_in_memory({**data, "autopilot": {"target_system": 9}}, tmp_path / "nine", options=opts))


def test_a_refused_return_is_journaled_sent_again_and_watched_to_the_ground(tmp_path) -> None:
    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: len(steps) >= 3)  # the next mode change asked for is the return's
        server.sim.refuse(m2.MAV_CMD_DO_SET_MODE, m2.MAV_RESULT_DENIED, "Mode change to RTL denied", times=1)

    flown = run_virtual(fly_in_memory({**SMALL, "budget_s": 60.0}, tmp_path, during=during))
    (refused,) = flown.journal_events("return refused")
    assert "MAV_RESULT_DENIED" in refused["message"] and "Mode change to RTL denied" in refused["message"]
    assert flown.result.stop_reason in ("budget", "return reserve", "map complete")
    assert landed_at_home(flown.server)  # sent again 2 s later, accepted, flown to the ground
    assert flown.records[-1]["kind"] == "end"


@pytest.mark.udp
def test_mavsdk_refuses_an_autopilot_other_than_the_pinned_one(tmp_path) -> None:
    data = {**SMALL, "budget_s": 40.0, "autopilot": {"target_system": 9}}
    with pytest.raises(AutopilotError, match="found autopilot system 1 first, not the pinned system 9"):
        asyncio.run(fly_over_mavlink(data, tmp_path, backend="mavsdk"))


def test_a_link_lost_during_the_return_is_watched_then_given_up_and_the_vehicle_still_lands(tmp_path) -> None:
    async def during(server, flight, steps, events) -> None:
        await wait_until(lambda: flight.autopilot.mode == "RTL", timeout_s=600.0)  # the agent saw it return
        server.sim.drop_link(120.0)  # vehicle seconds: the rest of the return, touchdown and more

    data = {**SMALL, "budget_s": 60.0, "failsafe": {"heartbeat_timeout_s": 1.0, "link_lost_give_up_s": 5.0}}
    flown = run_virtual(fly_in_memory(data, tmp_path, during=during))
    kinds = [e.kind for e in flown.events]
    assert kinds[-2:] == ["return watched", "link given up"], kinds
    sim = flown.server.sim
    assert sim.mode == "RTL" and sim.armed  # the agent gave up watching; the autopilot flies on
    for _ in range(1200):  # 120 vehicle seconds more of the simulator alone
        sim.step(0.1)
    assert landed_at_home(flown.server)
    assert flown.records[-1]["kind"] == "end"


@pytest.mark.udp
def test_mavsdk_reads_the_autopilot_failsafes_too(tmp_path) -> None:
    off = {"FS_GCS_ENABLE": 0.0, "MAV_GCS_SYSID": 255.0, "FS_OPTIONS": 0.0, "BATT_FS_LOW_ACT": 2.0,
           "BATT_FS_CRT_ACT": 1.0, "FENCE_ENABLE": 1.0, "FENCE_ACTION": 1.0}  # fmt: skip
    data = {**SMALL, "budget_s": 40.0, "failsafe": {"require_autopilot_failsafes": True}}
    with pytest.raises(AutopilotError, match=r"failsafes for a dead agent are off \(GCS heartbeat loss\)"):
        asyncio.run(fly_over_mavlink(data, tmp_path, backend="mavsdk", failsafe_params=off))
