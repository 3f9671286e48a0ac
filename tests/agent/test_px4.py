"""Missions flown against the real PX4 firmware, PX4 SITL with its built-in SIH quadrotor
(``../shared/px4/bin/px4``, or ``$PX4_SITL``), as users fly it: both backends on its onboard UDP
link, a fresh PX4 (default parameters) for each flight, at a speed factor of 5. The pymavlink
flight also has a pilot on PX4's ground-station link switching to Position mode mid-leg for 15 s
(sticks centred over MANUAL_CONTROL, as a joystick would), and a 6 s (wall clock) cut of the
agent's link. Skipped, with the reason, where the binary is absent.

Every flight checks what the agent promises on PX4: every frame in the map and the journal once,
landed and disarmed, the ground speed while the agent flies it at most 2.2 m/s, the budget held
to touchdown within 2 s (the return reserve is PX4's own RTL, read from its parameters), every
frame taken at rest (below 0.3 m/s), no position or clock reading dropped and no message of
PX4's own counted as foreign."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import random
import signal
import struct
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from flights import fly_async
from pymavlink import mavutil
from test_sitl import Steps, Watched, ground_speed, mission_data

from agent.app import build_flight
from agent.autopilot.base import Autopilot
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.flavour import PX4
from agent.autopilot.mavlink import MavlinkAutopilot
from agent.config import parse_mission
from agent.journal import Journal, read_journal
from agent.mission.driver import MissionResult
from agent.tasks import task_scope
from sim.px4 import Px4, px4_binary, px4_sitl

SPEEDUP = 5
TOUCHDOWN_BELOW_M = 3.0  # the return's altitude (PX4's estimate) under which it may be at rest
TOUCHDOWN_STILL_M = 0.2  # ... and fell less than this in the second before: at the ground
ROOT = Path(__file__).resolve().parents[2]
POSCTL, HOLD = PX4.custom_mode("POSCTL"), PX4.custom_mode("AUTO_LOITER")

pytestmark = [
    pytest.mark.px4,
    pytest.mark.skipif(not px4_binary().is_file(), reason=f"no PX4 SITL binary at {px4_binary()}"),
]


class UdpLinkCut:
    """A UDP relay between PX4's onboard link and the agent that drops everything both ways while
    ``cut``: it listens where PX4 sends (``px4.offboard_port``), forwards to the agent's
    ``agent_port``, and sends the agent's replies on to the port PX4 listens on."""

    def __init__(self, px4: Px4, agent_port: int) -> None:
        self.px4_addr = ("127.0.0.1", 14580 + px4.instance)
        self.listen_port, self.agent_addr = px4.offboard_port, ("127.0.0.1", agent_port)
        self.cut = False
        self.dropped = 0

    @contextlib.asynccontextmanager
    async def serving(self) -> AsyncIterator[UdpLinkCut]:
        loop = asyncio.get_running_loop()
        relay = self

        class Side(asyncio.DatagramProtocol):
            def __init__(self, forward: Any) -> None:
                self.forward = forward

            def datagram_received(self, data: bytes, addr: Any) -> None:
                if relay.cut:
                    relay.dropped += len(data)
                else:
                    self.forward(data)

        to_agent: asyncio.DatagramTransport | None = None
        to_px4: asyncio.DatagramTransport | None = None
        to_px4, _ = await loop.create_datagram_endpoint(
            lambda: Side(lambda d: to_agent.sendto(d, self.agent_addr) if to_agent else None),
            local_addr=("127.0.0.1", self.listen_port),
        )
        to_agent, _ = await loop.create_datagram_endpoint(
            lambda: Side(lambda d: to_px4.sendto(d, self.px4_addr) if to_px4 else None),
            local_addr=("127.0.0.1", 0),
        )
        try:
            yield self
        finally:
            to_agent.close()
            to_px4.close()


async def pilot(
    px4: Px4,
    watched: Watched,
    autopilot: Autopilot,
    steps_before: int,
    steps: Steps,
    switched: asyncio.Event,
    *,
    gives_back: bool = True,
) -> None:
    """A ground station with a joystick on PX4's GCS link: its sticks centred (MANUAL_CONTROL at
    20 Hz, from the start: PX4 takes Position mode only with a manual control source, and a source
    that stops is an RC loss); once the agent has flown ``steps_before`` steps and the vehicle is
    moving (mid-leg), Position mode for 15 vehicle seconds, then (``gives_back``) Hold again."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{px4.gcs_port}", source_system=255, source_component=190)
    sysid = px4.system_id
    t0: float | None = None
    switched_back = False
    try:
        while True:
            gcs.mav.manual_control_send(sysid, 0, 0, 500, 0, 0)
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            while (msg := gcs.recv_match(blocking=False)) is not None:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
                    if t0 is not None and not switched_back:
                        watched.pilot_log.append(f"mode {time.monotonic() - t0:.2f} {PX4.mode_name(msg.custom_mode)}")
                elif msg.get_type() == "COMMAND_ACK" and t0 is not None:
                    watched.pilot_log.append(f"{time.monotonic() - t0:.2f} {msg}")
            if t0 is None and len(steps.steps) >= steps_before and ground_speed(autopilot) > 1.0:
                gcs.mav.command_long_send(sysid, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)  # POSCTL
                t0 = time.monotonic()
                switched.set()
            elif gives_back and t0 is not None and not switched_back and time.monotonic() - t0 >= 15.0 / SPEEDUP:
                gcs.mav.command_long_send(sysid, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)  # AUTO_LOITER
                watched.pilot_seconds = (time.monotonic() - t0) * SPEEDUP
                switched_back = True
            await asyncio.sleep(0.05)
    finally:
        gcs.close()


async def cut_the_link(cut: UdpLinkCut, watched: Watched, steps_before: int, steps: Steps) -> None:
    await steps.reached(steps_before)
    cut.cut = True
    await asyncio.sleep(6.0)  # wall seconds: twice the agent's 3 s heartbeat timeout
    cut.cut = False
    watched.dropped_bytes = cut.dropped


def _record_sends_while_the_pilot_has_it(autopilot: Autopilot, watched: Watched, switched: asyncio.Event) -> None:
    """Note every command the agent puts on the link while PX4's latest HEARTBEAT shows Position,
    once the pilot switched to it (PX4 boots in Position with a joystick on its link)."""
    assert isinstance(autopilot, MavlinkAutopilot)
    connect = autopilot.connect

    async def connect_and_watch() -> None:
        await connect()
        link = autopilot.link
        assert link is not None
        send = link.send

        def send_noting(msg: Any) -> None:
            latest = autopilot.tm.modes.latest
            if switched.is_set() and latest is not None and latest[0] == POSCTL and msg.get_type() != "HEARTBEAT":
                watched.sent_while_pilot.append(f"{msg.get_type()} {getattr(msg, 'command', '')}".strip())
            send(msg)

        link.send = send_noting  # type: ignore[method-assign]

    autopilot.connect = connect_and_watch  # type: ignore[method-assign]


def fly(
    px4: Px4,
    tmp_path: Path,
    *,
    backend: str,
    pilot_and_cut: bool = False,
    budget_s: float = 120.0,
    pilot_keeps_it: bool = False,
) -> tuple[MissionResult, Watched, Any, Journal]:
    """The mission flown on ``px4``; ``pilot_and_cut``: a pilot in Position mode for 15 s mid-leg
    and a 6 s link cut; ``pilot_keeps_it``: a pilot who takes it mid-leg and keeps it, with
    ``failsafe.on_pilot_override: end``."""
    watched = Watched()

    async def run() -> tuple[MissionResult, Journal, Any]:
        async with contextlib.AsyncExitStack() as stack:
            connect = f"udpin:127.0.0.1:{px4.offboard_port}"
            if pilot_and_cut:
                agent_port = random.randrange(20000, 30000)
                cut = await stack.enter_async_context(UdpLinkCut(px4, agent_port).serving())
                connect = f"udpin:127.0.0.1:{agent_port}"
            data = mission_data(connect, backend, tmp_path, budget_s)
            if pilot_keeps_it:
                data["failsafe"] = {"on_pilot_override": "end"}
            mission = parse_mission(data)
            flight = build_flight(mission, on_status=watched.statuses.append)
            autopilot = flight.autopilot
            camera_capture = flight.camera.capture

            async def capture_at_rest():  # the speed "at rest" is judged by as each frame is taken
                watched.capture_speeds.append(autopilot.rest_speed_m_s)
                return await camera_capture()

            flight.camera.capture = capture_at_rest  # type: ignore[method-assign]
            journal = Journal.create(tmp_path, name="px4")
            steps = Steps()

            descent: list[tuple[float, float]] = []  # (vehicle time, altitude) in the return

            async def watch() -> None:  # the ground speed while the agent flies the vehicle in Hold
                last_s = -1.0
                while True:
                    await asyncio.sleep(0.05)
                    s = await autopilot.state()
                    if s.mode == "AUTO_LOITER" and s.in_air:
                        watched.guided_speeds.append(ground_speed(autopilot))
                    if s.mode == "AUTO_RTL" and s.time_s - last_s >= 1.0:  # PX4's return, for the log
                        watched.pilot_log.append(f"RTL {s.time_s:.1f} s: ({s.x_m:.1f}, {s.y_m:.1f}) at {s.alt_m:.1f} m")
                        last_s = s.time_s
                    if s.mode in ("AUTO_RTL", "AUTO_LAND") and watched.touchdown_s is None:
                        descent.append((s.time_s, s.alt_m))
                        watched.touchdown_s = touchdown_s(descent)

            async with asyncio.timeout(400), task_scope() as tg:
                helpers = [tg.create_task(watch())]
                if pilot_and_cut:
                    switched = asyncio.Event()
                    helpers.append(tg.create_task(pilot(px4, watched, autopilot, 2, steps, switched)))
                    helpers.append(tg.create_task(cut_the_link(cut, watched, 5, steps)))
                    _record_sends_while_the_pilot_has_it(autopilot, watched, switched)
                elif pilot_keeps_it:
                    switched = asyncio.Event()
                    helpers.append(tg.create_task(pilot(px4, watched, autopilot, 2, steps, switched, gives_back=False)))
                    _record_sends_while_the_pilot_has_it(autopilot, watched, switched)
                try:
                    result = await fly_async(flight, journal=journal, on_step=steps)
                finally:
                    journal.close()
                    for h in helpers:
                        h.cancel()
            return result, journal, mission

    result, journal, mission = asyncio.run(run())
    return result, watched, mission, journal


def touchdown_s(descent: list[tuple[float, float]]) -> float | None:
    """The vehicle time the return came to rest at the ground: the first sample under
    ``TOUCHDOWN_BELOW_M`` whose altitude is within ``TOUCHDOWN_STILL_M`` of the one a second
    before (the landing descends at 0.7 m/s, so this is at most 0.7 s after the touchdown,
    the stricter way). Not an altitude of 0: PX4's estimate of it at the
    ground has read 1.3 to 1.5 m, and wandered 0.2 to 2.3 m while its land detector took 21 s."""
    t_s, alt_m = descent[-1]
    if alt_m > TOUCHDOWN_BELOW_M or t_s - descent[0][0] < 1.0:
        return None
    before = next(a for t, a in reversed(descent) if t <= t_s - 1.0)
    return t_s if before - alt_m < TOUCHDOWN_STILL_M else None


def check_the_flight(
    result: MissionResult, watched: Watched, mission: Any, journal: Journal, px4_system_id: int
) -> None:
    events = [(round(e.time_s, 1), e.kind, e.message) for e in result.events]
    print("\n".join(map(str, events + [(s.step, s.time_s, s.budget_used_s, s.travel_s) for s in result.steps])))
    print("\n".join(watched.statuses))
    print("\n".join(watched.pilot_log))
    assert result.stop_reason in ("budget", "return reserve", "map complete"), (result.stop_reason, events)
    contents = read_journal(journal.path)
    frames = [r for r in contents.steps if "observations" in r]
    samples = sum(len(r["observations"]["weed_fraction"]) for r in frames)
    assert len(frames) >= 5, (result.stop_reason, result.budget_used_s, events, watched.statuses[-15:])
    assert samples == result.state.gp.n == len(frames) * mission.cells_per_side**2
    assert "landed and disarmed" in watched.statuses and any(s.startswith("found PX4") for s in watched.statuses)
    # The reserve is PX4's own RTL, read from its parameters: the budget holds to touchdown. The
    # budget's end is the disarm, after PX4's land detector, which on SIH takes 9-10 s of vehicle
    # time and on a busy machine has taken 21 s (the estimated altitude wandering at the ground).
    assert watched.touchdown_s is not None, watched.pilot_log[-5:]
    t0_s = result.steps[0].time_s - result.steps[0].budget_used_s
    to_touchdown_s = watched.touchdown_s - t0_s
    used_s = result.budget_used_s
    print(f"budget {mission.budget_s:.0f} s: touchdown at {to_touchdown_s:.1f} s, disarmed at {used_s:.1f} s")
    assert to_touchdown_s <= mission.budget_s + 2.0, (to_touchdown_s, result.budget_used_s, watched.pilot_log[-5:])
    (rtl,) = [s for s in watched.statuses if s.startswith("RTL: at up to 30 m (cone 45°")]
    assert len(watched.guided_speeds) > 50 and max(watched.guided_speeds) <= 2.2, max(watched.guided_speeds)
    assert len(watched.capture_speeds) == len(frames) and max(watched.capture_speeds) <= 0.3, max(
        watched.capture_speeds
    )
    # PX4's telemetry believed as it comes, and all of it is PX4's (its EVENT messages included).
    t = result.telemetry
    assert t["implausible_dropped"] == 0, t
    # a ground station's HEARTBEATs, forwarded by PX4 from its other link, are foreign; PX4's never
    own = [f for f in t["foreign_systems"] if int(f.split("/")[0]) == px4_system_id]
    assert not own and (t["foreign_messages"] == 0 or t["foreign_systems"]), t
    # No mode shown for a single HEARTBEAT while armed. At its disarm PX4 restores a mode a user
    # chose (UserModeIntention::onDisarm) and may leave it again at once: once, in the flight where
    # the pilot had chosen Position mode, one HEARTBEAT after the disarm showed "POSCTL (disarmed)".
    flapped = t.get("mode_flaps_shown", [])
    assert t.get("mode_flaps_debounced", 0) == len(flapped), f"{t}"  # a str: shown whole
    assert all(w.endswith("(disarmed)") for w in flapped), f"{t}"
    # Its dead-agent failsafes read and reported, integers as integers.
    (report,) = [s for s in watched.statuses if s.startswith("failsafes for a dead agent: data link loss")]
    assert "=?" not in report and "COM_LOW_BAT_ACT=3" in report and "GF_ACTION=2" in report, report


def modes_from_the_switch(pilot_log: list[str]) -> list[str]:
    """The modes the pilot's ground station saw from PX4's first HEARTBEAT in Position mode on.
    PX4 acknowledges the switch before its HEARTBEATs show it: the one or two sent meanwhile
    still show Hold, the mode the pilot switched from (and nothing else)."""
    modes = [line.split()[-1] for line in pilot_log if line.startswith("mode ")]
    first = modes.index("POSCTL") if "POSCTL" in modes else len(modes)
    assert set(modes[:first]) <= {"AUTO_LOITER"} and first <= 2, pilot_log
    return modes[first:]


def test_pymavlink_with_a_pilot_in_position_mode_and_a_link_cut(tmp_path: Path) -> None:
    with px4_sitl(speedup=SPEEDUP, cwd=tmp_path / "px4") as px4:
        result, watched, mission, journal = fly(px4, tmp_path, backend="pymavlink", pilot_and_cut=True, budget_s=150.0)
    check_the_flight(result, watched, mission, journal, px4.system_id)
    kinds = [e.kind for e in result.events]
    assert "pilot override" in kinds and "control back" in kinds, kinds
    assert watched.pilot_seconds >= 15.0 and watched.sent_while_pilot == [], watched.sent_while_pilot
    # the vehicle stayed in Position mode until the pilot switched back: nothing put it in Hold
    modes = modes_from_the_switch(watched.pilot_log)
    assert modes and set(modes) == {"POSCTL"}, watched.pilot_log
    assert "link lost" in kinds and "link back" in kinds and watched.dropped_bytes > 0, kinds


def test_a_pilot_who_keeps_it_ends_the_mission_with_no_command_sent(tmp_path: Path) -> None:
    """``failsafe.on_pilot_override: end`` (pymavlink): the pilot switches to Position mode mid-leg and
    keeps it; the mission ends there, its summary says so, and from the pilot's switch on the agent
    sent nothing (no return, no mode): the vehicle stays in the pilot's Position mode."""
    with px4_sitl(speedup=SPEEDUP, cwd=tmp_path / "px4") as px4:
        result, watched, _, journal = fly(px4, tmp_path, backend="pymavlink", pilot_keeps_it=True, budget_s=120.0)
    kinds = [e.kind for e in result.events]
    assert result.stop_reason == "pilot override", (result.stop_reason, kinds, watched.statuses[-10:])
    assert "pilot override" in kinds and "control back" not in kinds, kinds
    assert watched.sent_while_pilot == [], watched.sent_while_pilot
    # PX4's modes from the switch to the flight's end, as the pilot's ground station saw them
    modes = modes_from_the_switch(watched.pilot_log)
    assert modes and set(modes) == {"POSCTL"}, watched.pilot_log
    assert read_journal(journal.path).records[-1]["stop_reason"] == "pilot override"


def test_mavsdk(tmp_path: Path) -> None:
    with px4_sitl(speedup=SPEEDUP, cwd=tmp_path / "px4") as px4:
        result, watched, mission, journal = fly(px4, tmp_path, backend="mavsdk", budget_s=120.0)
    check_the_flight(result, watched, mission, journal, px4.system_id)


def _set_params(gcs: Any, params: dict[str, int]) -> None:
    """PARAM_SET over PX4's ground-station link, each confirmed by its PARAM_VALUE holding the
    value. PX4 carries an integer parameter's bytes in the message's float (as it reads them back
    in ``flavour.param_value``). (PX4 answers the first address it heard on that link: one
    connection does this and the watching.)"""
    deadline = time.monotonic() + 30.0
    for name, value in params.items():
        as_float = struct.unpack("<f", struct.pack("<i", value))[0]
        while True:
            assert time.monotonic() < deadline, f"PX4 never confirmed {name} = {value}"
            gcs.param_set_send(name, as_float, parm_type=m2.MAV_PARAM_TYPE_INT32)
            msg = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if msg is not None and msg.param_id == name:
                if struct.unpack("<i", struct.pack("<f", msg.param_value))[0] == value:
                    break


@pytest.mark.parametrize(
    ("sig", "params"),
    [(signal.SIGKILL, {"NAV_DLL_ACT": 2}), (signal.SIGTERM, {})],
    ids=["kill-9-px4-return", "sigterm-agent-return"],
)
def test_killed_or_terminated_mid_mission_the_vehicle_lands_at_home(
    tmp_path: Path, sig: signal.Signals, params: dict[str, int]
) -> None:
    """The agent in a subprocess (the CLI, as users run it): after ``kill -9`` with NAV_DLL_ACT set
    (the README's advice), PX4 notices the agent's link is gone and returns by itself; after
    SIGTERM, with PX4's defaults (NAV_DLL_ACT 0), the agent itself returns, lands and writes its
    summary. A ground station on PX4's GCS link watches."""
    mission = tmp_path / "mission.yaml"
    data = {
        "name": "px4-kill",
        "seed": 3,
        "budget_s": 150.0,
        "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
        "gp": {"grid_cells": 64},
    }
    mission.write_text(yaml.safe_dump(data))
    home: tuple[float, float] | None = None
    last: tuple[float, float, float] | None = None
    modes: list[int] = []
    killed = disarmed = landed = False
    landed_state: int | None = None  # EXTENDED_SYS_STATE's: PX4's land detector
    err = ""
    with px4_sitl(speedup=SPEEDUP, cwd=tmp_path / "px4") as px4:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{px4.gcs_port}", source_system=254, source_component=190)
        gcs.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        _set_params(gcs, params)
        agent = subprocess.Popen(
            [sys.executable, "-m", "agent.cli", "run", str(mission),
             "--connect", f"udpin:127.0.0.1:{px4.offboard_port}", "--output-dir", str(tmp_path / "runs"), "--quiet"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "300"},
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 200.0
            said = 0.0
            while time.monotonic() < deadline and not landed:
                if time.monotonic() - said > 1.0:  # an onboard peer: it keeps no ground-station link alive
                    gcs.mav.heartbeat_send(
                        mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )
                    said = time.monotonic()
                kinds = ["HEARTBEAT", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE"]
                msg = gcs.recv_match(type=kinds, blocking=True, timeout=0.5)
                if msg is None or msg.get_srcSystem() != px4.system_id or msg.get_srcComponent() != 1:
                    continue
                if msg.get_type() == "EXTENDED_SYS_STATE":
                    landed_state = int(msg.landed_state)
                    landed = disarmed and landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
                    continue
                if msg.get_type() == "GLOBAL_POSITION_INT":
                    if msg.lat != 0:
                        last = (msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0)
                        home = home or last[:2]
                    continue
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if killed:
                    modes.append(int(msg.custom_mode))
                    disarmed = not armed
                elif armed and last is not None and last[2] > 6.0:
                    logs = list((tmp_path / "runs").glob("*/log.jsonl"))
                    steps = sum(1 for r in read_journal(logs[0]).records if r.get("kind") == "step") if logs else 0
                    if steps >= 5:
                        agent.send_signal(sig)
                        killed = True
            _, err_bytes = agent.communicate(timeout=120.0)
            rc, err = agent.returncode, err_bytes.decode()
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.wait()
            gcs.close()
    assert killed and landed, ([PX4.mode_name(m) for m in modes], err[-2000:])
    assert PX4.custom_mode("AUTO_RTL") in modes, [PX4.mode_name(m) for m in modes]
    assert home is not None and last is not None
    north_m = (last[0] - home[0]) * 111_195.0
    east_m = (last[1] - home[1]) * 111_195.0 * math.cos(math.radians(home[0]))
    # Landed at home: disarmed on the ground by PX4's land detector, within 2 m of where it took
    # off (SIH's altitude estimate on the ground reads up to 1.5 m off, so it is no test of it).
    assert landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND, landed_state
    assert math.hypot(north_m, east_m) < 2.0, (north_m, east_m, last)
    if sig == signal.SIGKILL:  # nothing of the agent ran: no summary, PX4's own Return
        assert rc == -signal.SIGKILL and "data link loss: on (NAV_DLL_ACT=2)" in err, err[-2000:]
        assert not list((tmp_path / "runs").glob("*/summary.json"))
    else:
        assert rc == 143 and "ended by SIGTERM" in err and "data link loss: OFF (NAV_DLL_ACT=0)" in err, err
        (summary,) = (tmp_path / "runs").glob("*/summary.json")
        assert json.loads(summary.read_text())["stop_reason"] == "interrupted"


def test_an_agent_killed_mid_flight_is_resumed_on_the_vehicle_still_in_the_air_and_its_run_exported(
    tmp_path: Path,
) -> None:
    """A native abort of the MAVSDK library ends the agent's process as ``kill -9`` does: no
    summary. PX4 holds the vehicle in Hold; ``run --resume RUN_DIR`` (MAVSDK again) takes it over
    in the air with the budget the flight had left, flies on from the journaled frames, returns,
    lands and writes the summary. ``export`` writes the GIS products of the dead run (its map
    rebuilt from the log, placed where the agent found the vehicle) and of the finished one."""
    mission = tmp_path / "mission.yaml"
    data = {
        "name": "px4-resume",
        "seed": 3,
        "budget_s": 150.0,
        "field": {"synthetic": {"seed": 3, "size_m": [30.0, 30.0], "n_patches": 30, "patch_radius_m": 1.5}},
        "gp": {"grid_cells": 64},
        "autopilot": {"backend": "mavsdk"},
    }
    mission.write_text(yaml.safe_dump(data))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "300"}
    with px4_sitl(speedup=SPEEDUP, cwd=tmp_path / "px4") as px4:
        connect = ["--connect", f"udpin:127.0.0.1:{px4.offboard_port}"]
        first = subprocess.Popen(
            [sys.executable, "-m", "agent.cli", "run", str(mission), *connect, "--output-dir", str(tmp_path / "runs"),
             "--quiet"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 120.0
            steps = 0
            while steps < 5:
                assert time.monotonic() < deadline and first.poll() is None, "the first flight never got 5 frames"
                time.sleep(0.5)
                logs = list((tmp_path / "runs").glob("*/log.jsonl"))
                steps = sum(1 for r in read_journal(logs[0]).records if r.get("kind") == "step") if logs else 0
            first.send_signal(signal.SIGKILL)
            first.wait()
        finally:
            if first.poll() is None:
                first.kill()
                first.wait()
        (run_dir,) = (tmp_path / "runs").iterdir()
        assert not (run_dir / "summary.json").exists()
        # what the dead run left is a product already: placed at connect, its map rebuilt from its log
        assert json.loads((run_dir / "georef.json").read_text())["source"] == "the vehicle's home"
        early = subprocess.run(
            [sys.executable, "-m", "agent.cli", "export", str(run_dir)], cwd=ROOT, capture_output=True, env=env
        )
        said = early.stdout.decode() + early.stderr.decode()
        assert early.returncode == 0 and "did not finish" in said and "rebuilt from log.jsonl" in said, said[-2000:]
        assert (run_dir / "treatment_zones.geojson").exists() and (run_dir / "maps.npz").exists()
        resumed = subprocess.run(
            [sys.executable, "-m", "agent.cli", "run", "--resume", str(run_dir), *connect, "--quiet"],
            cwd=ROOT, capture_output=True, env=env, timeout=240,
        )  # fmt: skip
    err = resumed.stderr.decode() + resumed.stdout.decode()
    assert resumed.returncode == 0, err[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] in ("budget", "return reserve", "map complete"), summary
    contents = read_journal(run_dir / "log.jsonl")
    frames = [r for r in contents.steps if "observations" in r]
    assert len(frames) >= steps + 2, (len(frames), steps)  # the first flight's frames and the resumed ones
    assert "landed and disarmed" in err, err[-3000:]
    exported = subprocess.run(
        [sys.executable, "-m", "agent.cli", "export", str(run_dir)], cwd=ROOT, capture_output=True, env=env
    )
    assert exported.returncode == 0, exported.stderr.decode()[-2000:]
    assert (run_dir / "treatment_zones.geojson").exists() and (run_dir / "weed_mean.tif").exists()
