"""MAVLink link-layer figures: messages parsed per second, command round trip on loopback, a
short flight against the MAVLink simulator at a speed-up, and a whole mission flown over MAVLink.

    python bench/mavlink.py [--messages 20000] [--commands 50] [--legs 10] [--speedup 20]
                            [--mission examples/missions/default.yaml] [--budget 2400] [--backend pymavlink]
                            [--accounting serial|overlapped]

``--mission none`` skips the mission (it takes budget / speedup wall seconds and more). Then, where
the ArduCopter SITL binary is (``../shared/sitl/arducopter``), the same short mission
(``--compare-budget``, 240 s) flown against SITL and against the built-in simulator, each at
x``--compare-speedup`` (5) from a fresh boot, side by side: frames, weed coverage, budget used,
median leg time and the peak ground speed in GUIDED; the lawnmower flies the same legs on both
(``--compare-planner mission`` flies the mission's planner, whose path depends on every frame).
Where the PX4 SITL binary is (``../shared/px4/bin/px4``), PX4 SIH flies it too (a fresh boot,
default parameters, its onboard UDP link; the peak speed is in Hold, where the agent flies it).
Prints figures only (no assertions).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import socket
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.app import build_flight  # noqa: E402
from agent.app.ground import build_world  # noqa: E402
from agent.autopilot.codec import MavlinkCodec  # noqa: E402
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.commands import Target, command_long  # noqa: E402
from agent.autopilot.link import MavlinkLink  # noqa: E402
from agent.autopilot.mavlink import MavlinkAutopilot, MavlinkOptions  # noqa: E402
from agent.config import load_mission  # noqa: E402
from agent.geo import AtHome  # noqa: E402
from sim.mavlink_vehicle import INSTANT_BOOT, MavlinkVehicleServer  # noqa: E402
from sim.px4 import px4_binary, px4_sitl  # noqa: E402
from sim.sitl import arducopter_sitl, sitl_binary  # noqa: E402


def telemetry_frames(n: int, key: bytes | None) -> list[bytes]:
    """A mix like an autopilot's stream: positions, attitude, status, heartbeats."""
    tx = MavlinkCodec(system_id=1, component_id=1, signing_key=key, signing_timestamp=1 if key else None)
    mav = tx.mav
    makers = [
        lambda i: mav.global_position_int_encode(i, -353632620 + i, 1491652370, 591000, 7000, 200, 0, 0, 9000),
        lambda i: mav.attitude_encode(i, 0.01, -0.02, 1.5, 0.0, 0.0, 0.0),
        lambda i: mav.sys_status_encode(0, 0, 0, 100, 12000, 1500, 80, 0, 0, 0, 0, 0, 0),
        lambda i: mav.heartbeat_encode(2, 3, 217, 4, 4),
    ]
    return [tx.encode(makers[i % 4](i)) for i in range(n)]


def parse_rate(frames: list[bytes], *, datagram: bool, key: bytes | None) -> float:
    rx = MavlinkCodec(system_id=1, component_id=191, signing_key=key, signing_timestamp=0 if key else None)
    if datagram:
        t0 = time.perf_counter()
        for f in frames:
            rx.feed(f, datagram=True)
    else:
        blob = b"".join(frames)
        t0 = time.perf_counter()
        for i in range(0, len(blob), 4096):
            rx.feed(blob[i : i + 4096])
    dt = time.perf_counter() - t0
    assert rx.counters.messages_in == len(frames), rx.counters
    return len(frames) / dt


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def round_trips(n: int) -> list[float]:
    port = free_udp_port()
    async with MavlinkVehicleServer(f"udpin:127.0.0.1:{port}", speedup=1.0):
        link = await MavlinkLink.open(f"udpout:127.0.0.1:{port}", heartbeat_hz=1.0)
        try:
            await link.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s=5.0)
            out = []
            for _ in range(n):
                t0 = time.perf_counter()
                await command_long(link, Target(1), m2.MAV_CMD_DO_CHANGE_SPEED, (1, 2.0, -1))
                out.append(time.perf_counter() - t0)
            return out
        finally:
            await link.close()


LEG_S = 120.0  # the bound on each goto (wall-clock s), as the Commander gives one in a mission


async def flight(legs: int, speedup: float) -> tuple[float, float]:
    """Takeoff, ``legs`` random 5-20 m gotos in a 40 m field, RTL: (vehicle seconds, wall seconds)."""
    port = free_udp_port()
    rng = np.random.default_rng(0)
    async with MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=speedup, **INSTANT_BOOT, rtl_alt_m=7.0):
        ap = MavlinkAutopilot(
            f"udpin:127.0.0.1:{port}", placement=AtHome((20.0, 20.0)), options=MavlinkOptions(flight_timeout_s=120.0)
        )
        try:
            await ap.connect()
            w0, t0 = time.perf_counter(), await ap.time_s()
            await ap.takeoff(7.0)
            for _ in range(legs):
                x, y = rng.uniform(0.0, 40.0, 2)
                await ap.goto(float(x), float(y), 7.0, limit_s=LEG_S)
            await ap.return_to_launch()
            return await ap.time_s() - t0, time.perf_counter() - w0
        finally:
            await ap.close()


async def mission(
    path: str, budget_s: float, speedup: float, backend: str, accounting: str | None
) -> dict[str, float | str]:
    """The mission file flown over loopback UDP against the MAVLink simulator (ArduCopter
    conventions, its usual 5 s of pre-arm refusals, RTL_ALT set to the mission altitude)."""
    port = free_udp_port()
    m = load_mission(path)
    m = m.model_copy(
        update={
            "budget_s": budget_s,
            "accounting": accounting or m.accounting,
            "autopilot": m.autopilot.model_copy(update={"connect": f"udpin:127.0.0.1:{port}", "backend": backend}),
        }
    )
    world = build_world(m)
    async with MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=speedup, rtl_alt_m=m.vehicle.alt_m):
        flight = build_flight(m, world=world, options=MavlinkOptions(arm_retry_s=0.2))
        w0 = time.perf_counter()
        result = await flight.fly()
        wall_s = time.perf_counter() - w0
    steps = result.steps
    compute_s = sum(s.gp_s + s.representation_s + s.planning_s for s in steps)
    hover_s = sum(s.charged_compute_s for s in steps)
    return {
        "wall_s": wall_s,
        "budget_used_s": result.budget_used_s,
        "steps": len(steps),
        "stop": result.stop_reason,
        "weed_pct": steps[-1].weed_coverage_pct or 0.0,
        "map_pct": steps[-1].map_coverage_pct or 0.0,
        "compute_s": compute_s,
        "hover_s": hover_s,
    }


async def compared_flight(
    target: str, mission_path: str, budget_s: float, speedup: float, planner: str | None
) -> dict[str, Any]:
    """The mission against ``target`` ("sitl" or "built-in"), from a fresh boot, over TCP (SITL)
    or UDP (the simulator, with its SITL-like defaults): what the side-by-side rows print."""
    m = load_mission(mission_path)
    with contextlib.ExitStack() as stack:
        if target == "sitl":
            sitl = stack.enter_context(arducopter_sitl(speedup=speedup))
            connect = f"tcp:127.0.0.1:{sitl.port}"
        elif target == "px4":
            px4 = stack.enter_context(px4_sitl(speedup=speedup))
            connect = f"udpin:127.0.0.1:{px4.offboard_port}"
        else:
            port = free_udp_port()
            connect = f"udpin:127.0.0.1:{port}"
        m = m.model_copy(
            update={
                "budget_s": budget_s,
                "autopilot": m.autopilot.model_copy(update={"connect": connect, "backend": "pymavlink"}),
                "planner": m.planner.model_copy(update={"kind": planner}) if planner else m.planner,
            }
        )
        flight = build_flight(m)
        autopilot = flight.autopilot
        assert isinstance(autopilot, MavlinkAutopilot)
        speeds: list[float] = []

        async def watch() -> None:
            while True:
                await asyncio.sleep(0.05)
                if autopilot.mode in ("GUIDED", "AUTO_LOITER") and autopilot.tm.in_air:
                    speeds.append(autopilot.tm.ground_speed_m_s)

        async with contextlib.AsyncExitStack() as astack:
            if target == "built-in":
                await astack.enter_async_context(
                    MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=speedup, rtl_alt_m=m.vehicle.alt_m)
                )
            async with asyncio.TaskGroup() as tg:
                watcher = tg.create_task(watch())
                try:
                    result = await flight.fly()
                finally:
                    watcher.cancel()
    legs = [s.travel_s for s in result.steps[1:] if s.travel_s > 0]
    by_length = [(round(s.distance_m, 1), round(s.travel_s, 2)) for s in result.steps[1:] if s.travel_s > 0]
    return {
        "frames": len(result.steps),
        "weed_pct": result.steps[-1].weed_coverage_pct or 0.0,
        "budget_used_s": result.budget_used_s,
        "budget_s": budget_s,
        "leg_s": statistics.median(legs) if legs else math.nan,
        "peak_m_s": max(speeds, default=math.nan),
        "legs": by_length,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20000)
    parser.add_argument("--commands", type=int, default=50)
    parser.add_argument("--legs", type=int, default=10)
    parser.add_argument("--speedup", type=float, default=20.0)
    parser.add_argument(
        "--mission", default=str(Path(__file__).resolve().parents[1] / "examples" / "missions" / "default.yaml")
    )
    parser.add_argument("--budget", type=float, default=2400.0, help="mission budget, vehicle seconds")
    parser.add_argument("--backend", choices=["pymavlink", "mavsdk"], default="pymavlink")
    parser.add_argument("--accounting", choices=["serial", "overlapped"], help="override the mission's accounting")
    parser.add_argument("--compare-budget", type=float, default=240.0, help="SITL vs built-in mission budget, s")
    parser.add_argument("--compare-speedup", type=float, default=5.0)
    parser.add_argument(
        "--compare-with", nargs="+", choices=["sitl", "px4"], default=["sitl", "px4"], help="the firmware to fly"
    )
    parser.add_argument("--compare-mission", default=None, help="the mission for SITL vs built-in (default: --mission)")
    parser.add_argument(
        "--compare-planner",
        default="lawnmower",
        help="the planner for SITL vs built-in: lawnmower (default) flies the same legs on both; 'mission': its own",
    )
    args = parser.parse_args()

    key = bytes(range(32))
    for signed in (False, True):
        frames = telemetry_frames(args.messages, key if signed else None)
        label = "signed" if signed else "unsigned"
        for datagram in (True, False):
            rates = [parse_rate(frames, datagram=datagram, key=key if signed else None) for _ in range(3)]
            how = "one frame per datagram" if datagram else "4 KiB stream chunks"
            print(f"parse, {label:8s} {how:22s}: {statistics.median(rates):10,.0f} messages/s")

    rtt = asyncio.run(round_trips(args.commands))
    rtt_ms = sorted(t * 1e3 for t in rtt)
    print(
        f"COMMAND_LONG -> COMMAND_ACK on loopback UDP ({args.commands} runs): "
        f"median {statistics.median(rtt_ms):.2f} ms,"
        f" p95 {rtt_ms[int(0.95 * (len(rtt_ms) - 1))]:.2f} ms, min {rtt_ms[0]:.2f} ms"
    )

    vehicle_s, wall_s = asyncio.run(flight(args.legs, args.speedup))
    print(
        f"flight of {args.legs} legs at x{args.speedup:g}: {vehicle_s:.1f} s vehicle time in {wall_s:.2f} s wall"
        f" (effective x{vehicle_s / wall_s:.1f})"
    )

    if args.mission != "none":
        r = asyncio.run(mission(args.mission, args.budget, args.speedup, args.backend, args.accounting))
        print(
            f"mission {Path(args.mission).name} ({args.accounting or 'its own'} accounting), "
            f"{args.budget:.0f} s budget over MAVLink"
            f" ({args.backend}) at x{args.speedup:g}:"
            f" {r['wall_s']:.1f} s wall from connect to touchdown, {r['budget_used_s']:.0f} s of budget used,"
            f" {r['steps']} steps,"
            f" stop: {r['stop']}; weed coverage {r['weed_pct']:.1f} %, map coverage {r['map_pct']:.1f} %;"
            f" compute {r['compute_s']:.1f} s wall cost {r['hover_s']:.0f} s of hover on the vehicle clock"
        )

    compare = args.compare_mission or (args.mission if args.mission != "none" else None)
    if compare is None:
        return
    found = [t for t, binary in (("sitl", sitl_binary()), ("px4", px4_binary())) if binary.is_file()]
    targets = [t for t in found if t in args.compare_with]
    if not targets:
        print(f"SITL vs built-in: skipped, no ArduCopter SITL at {sitl_binary()} nor PX4 SITL at {px4_binary()}")
        return
    rows = {
        target: asyncio.run(
            compared_flight(
                target,
                compare,
                args.compare_budget,
                args.compare_speedup,
                None if args.compare_planner == "mission" else args.compare_planner,
            )
        )
        for target in (*targets, "built-in")
    }
    print(
        f"{Path(compare).name}, planner {args.compare_planner}, {args.compare_budget:.0f} s budget, pymavlink,"
        f" x{args.compare_speedup:g}, fresh boot:"
    )
    for target, r in rows.items():
        print(
            f"  {target:9s}: {r['frames']:3.0f} frames, weed coverage {r['weed_pct']:5.1f} %,"
            f" budget used {r['budget_used_s']:.1f} of {r['budget_s']:.0f} s, median leg {r['leg_s']:.2f} s,"
            f" peak speed in the agent's mode {r['peak_m_s']:.2f} m/s"
        )
    if "sitl" in rows:
        a, b = rows["built-in"], rows["sitl"]
        print(
            f"  built-in / SITL: frames {a['frames'] / b['frames']:.3f}, median leg time {a['leg_s'] / b['leg_s']:.3f}"
        )


if __name__ == "__main__":
    main()
