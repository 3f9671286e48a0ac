"""The agent's geofence on the autopilot (``agent.autopilot.fence_mission``): the items it becomes,
the upload and read-back against the MAVLink simulator in memory on a virtual clock (refusals, a
read-back that differs, lost messages sent again, the fence parameters), and what a mission does
with the finding (a warning, or no take-off with ``require_autopilot_failsafes``)."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
import pytest
from mavlink_harness import FAST, SMALL, fly_in_memory, free_udp_port
from virtual_clock import run_virtual

from agent.autopilot.base import AutopilotError
from agent.autopilot.codec import mavlink2 as m2
from agent.autopilot.failsafe_params import FailsafeFinding, judge_fence
from agent.autopilot.fence_mission import (
    EXCLUSION,
    INCLUSION,
    FenceItem,
    FenceRefusedError,
    Tries,
    compare_items,
    describe_items,
    fence_items,
    keep_out_m,
    upload_fence,
)
from agent.autopilot.inprocess import InProcessAutopilot
from agent.autopilot.mavlink import MavlinkAutopilot
from agent.geo import AtHome, Geofence, GeoFrame
from sim.mavlink_vehicle import FAILSAFE_PARAMS, INSTANT_BOOT, CopterSim, MavlinkVehicleServer
from sim.vehicle import KinematicVehicle

GEO = GeoFrame(-35.363262, 149.165237, 584.0)
TRIANGLE = ((5.0, 5.0), (10.0, 5.0), (7.0, 9.0))
SQUARE = ((20.0, 10.0), (24.0, 10.0), (24.0, 14.0), (20.0, 14.0))
SIM_KEEP_OUT_M = keep_out_m(2.0)  # the simulator's FENCE_MARGIN, as ArduCopter's default, plus the slack


def as_stored(items: list[FenceItem]) -> list[tuple[int, float, int, int]]:
    """Items as the simulator stores them: (command, param1, lat e7, lon e7)."""
    return [(i.command, float(i.vertex_count), i.lat_e7, i.lon_e7) for i in items]


FENCE = Geofence.rectangle(30.0, 20.0, margin_m=5.0, exclusions_xy_m=(TRIANGLE, SQUARE))
ARDUPILOT = FAILSAFE_PARAMS["ardupilot"]


def test_the_items_of_a_polygon_with_two_exclusions() -> None:
    items = fence_items(FENCE, GEO)
    assert [(i.command, i.vertex_count) for i in items] == [(INCLUSION, 4)] * 4 + [(EXCLUSION, 3)] * 3 + [
        (EXCLUSION, 4)
    ] * 4
    assert describe_items(items) == "11 items: inclusion of 4 vertices, 2 exclusions"
    # Each vertex where the field frame puts it, to the 1e-7 degree (about 1 cm): the inclusion
    # polygon grown by the margin with mitred corners, counter-clockwise, then each no-fly zone.
    rings = [((-5.0, -5.0), (35.0, -5.0), (35.0, 25.0), (-5.0, 25.0)), TRIANGLE, SQUARE]
    got = [tuple(float(v) for v in GEO.wgs84_to_field(i.lat_e7 / 1e7, i.lon_e7 / 1e7)) for i in items]
    want = [v for ring in rings for v in ring]
    assert all(min(math.dist(g, w) for g in got[:4]) < 0.02 for w in want[:4])
    assert np.asarray(got[4:]) == pytest.approx(np.asarray(want[4:]), abs=0.02)
    xs, ys = zip(*got[:4])
    assert 0.5 * sum(xs[k - 1] * ys[k] - xs[k] * ys[k - 1] for k in range(4)) > 0  # counter-clockwise
    lat, lon = (float(v) for v in GEO.field_to_wgs84(*FENCE.inclusion_polygon_m()[0]))
    assert (items[0].lat_e7, items[0].lon_e7) == (round(lat * 1e7), round(lon * 1e7))


def test_compare_names_the_first_difference() -> None:
    items = fence_items(FENCE, GEO)
    assert compare_items(items, list(items)) is None
    assert compare_items(items, items[:-1]) == "10 items read back, 11 sent"
    moved = [*items[:5], FenceItem(EXCLUSION, 3, items[5].lat_e7 + 1, items[5].lon_e7), *items[6:]]
    why = compare_items(items, moved)
    assert why is not None and why.startswith("item 5: sent exclusion vertex of 3 at (") and "read back" in why
    assert f"{items[5].lat_e7 / 1e7:.7f}" in why and f"{(items[5].lat_e7 + 1) / 1e7:.7f}" in why
    recounted = [FenceItem(INCLUSION, 5, i.lat_e7, i.lon_e7) if k == 0 else i for k, i in enumerate(items)]
    assert "item 0: sent inclusion vertex of 4" in (compare_items(items, recounted) or "")


def test_the_fence_parameters_judged() -> None:
    assert judge_fence("ArduPilot", {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0}) == (
        True,
        "FENCE_ENABLE=1, FENCE_TYPE=7, FENCE_ACTION=1",
    )
    assert not judge_fence("ArduPilot", {"FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0})[0]
    assert not judge_fence("ArduPilot", {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 3.0, "FENCE_ACTION": 1.0})[0]  # no polygon
    assert not judge_fence("ArduPilot", {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 4.0, "FENCE_ACTION": 0.0})[0]  # report only
    assert not judge_fence("ArduPilot", {"FENCE_ENABLE": 1.0, "FENCE_TYPE": None, "FENCE_ACTION": 1.0})[0]  # unknown
    assert judge_fence("PX4", {"GF_ACTION": 3.0}) == (True, "GF_ACTION=3")
    assert not judge_fence("PX4", {"GF_ACTION": 0.0})[0]


@contextlib.asynccontextmanager
async def connected(**sim: Any) -> AsyncIterator[tuple[MavlinkVehicleServer, MavlinkAutopilot, list[str]]]:
    """The simulator and the pymavlink backend on one in-memory link, connected (under ``run_virtual``)."""
    statuses: list[str] = []
    server, link = MavlinkVehicleServer.in_memory(**{**INSTANT_BOOT, **sim})
    ap = MavlinkAutopilot(link=link, placement=AtHome((0.0, 0.0)), options=FAST, on_status=statuses.append)
    async with server:
        try:
            await ap.connect()
            yield server, ap, statuses
        finally:
            await ap.close()


def upload(
    fence: Geofence = FENCE, before: Callable[[CopterSim], object] | None = None, **sim: Any
) -> tuple[FailsafeFinding, MavlinkVehicleServer, list[str], float]:
    """The finding of one upload against the simulator (``before`` sets its faults once the agent
    is connected), and the virtual seconds the upload took."""

    async def run() -> tuple[FailsafeFinding, MavlinkVehicleServer, list[str], float]:
        async with connected(**sim) as (server, ap, statuses):
            if before is not None:
                before(server.sim)
            t0 = asyncio.get_running_loop().time()
            finding = await ap.upload_fence(fence)
            return finding, server, statuses, asyncio.get_running_loop().time() - t0

    return run_virtual(run())


def test_upload_and_read_back_against_the_simulator_are_equal() -> None:
    finding, server, statuses, took_s = upload()
    assert finding.ok, finding
    assert finding.name == "autopilot fence"
    assert finding.detail == (
        "uploaded 11 items: inclusion of 4 vertices, 2 exclusions, read back equal; "
        "enabled: FENCE_ENABLE=1, FENCE_TYPE=7, FENCE_ACTION=1"
    )
    assert server.sim.fence == [
        (i.command, float(i.vertex_count), i.lat_e7, i.lon_e7)
        for i in fence_items(FENCE, GEO, keep_out_m=SIM_KEEP_OUT_M)
    ]
    seen = [t for t, _ in server.sim.mission_seen]
    assert seen == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * 11 + ["MISSION_REQUEST_LIST"] + [
        "MISSION_REQUEST_INT"
    ] * 11 + ["MISSION_ACK"]
    assert any(s.startswith("fence on the autopilot: autopilot fence: on (uploaded 11 items") for s in statuses)
    assert took_s < 1.0  # no wait ran out


@pytest.mark.parametrize("result", [m2.MAV_MISSION_NO_SPACE, m2.MAV_MISSION_ERROR])
def test_a_refused_upload_is_named_in_the_finding(result: int) -> None:
    name = m2.enums["MAV_MISSION_RESULT"][result].name
    finding, server, _, _ = upload(before=lambda sim: sim.refuse_fence(result))
    assert not finding.ok
    assert finding.detail.startswith(f"upload refused (fence upload of 11 items: refused with {name})"), finding
    assert "FENCE_ENABLE=1" in finding.detail  # the parameters are read all the same
    assert server.sim.fence == []


def test_a_fence_arducopter_would_refuse_is_refused_by_the_simulator_too() -> None:
    async def run() -> None:
        async with connected() as (_, ap, _):
            items = [FenceItem(INCLUSION, 2, 0, 0)] * 2  # ArduCopter 4.7 SITL: MAV_MISSION_ERROR
            assert ap.link is not None and ap.target is not None
            with pytest.raises(FenceRefusedError, match="refused with MAV_MISSION_ERROR"):
                await upload_fence(ap.link, ap.target, items, Tries())

    run_virtual(run())


def test_a_read_back_that_differs_is_named() -> None:
    finding, _, _, _ = upload(before=lambda sim: sim.corrupt_fence(2, dlat_e7=1))
    assert not finding.ok
    assert "read back different (item 2: sent inclusion vertex of 4 at (" in finding.detail, finding
    assert finding.detail.endswith("; enabled: FENCE_ENABLE=1, FENCE_TYPE=7, FENCE_ACTION=1")


@pytest.mark.parametrize(
    ("params", "shown"),
    [({"FENCE_ENABLE": 0.0}, "FENCE_ENABLE=0, FENCE_TYPE=7"), ({"FENCE_TYPE": 3.0}, "FENCE_TYPE=3")],
)
def test_the_fence_disabled_is_not_ok(params: dict[str, float], shown: str) -> None:
    finding, _, _, _ = upload(failsafe_params={**ARDUPILOT, **params})
    assert not finding.ok
    assert "read back equal; not enabled: " in finding.detail and shown in finding.detail, finding


def test_px4_is_judged_by_gf_action() -> None:
    finding, _, _, _ = upload(flavour="px4", failsafe_params={**FAILSAFE_PARAMS["px4"], "GF_ACTION": 0.0})
    assert not finding.ok and finding.detail.endswith("read back equal; not enabled: GF_ACTION=0"), finding


@pytest.mark.parametrize(
    ("lost", "seq"),
    [("MISSION_COUNT", None), ("MISSION_ITEM_INT", 2), ("MISSION_REQUEST_LIST", None), ("MISSION_REQUEST_INT", 1)],
)
def test_a_lost_message_is_sent_again(lost: str, seq: int | None) -> None:
    finding, server, _, took_s = upload(before=lambda sim: sim.drop_incoming(lost, seq))
    assert finding.ok, finding
    sent = [s for t, s in server.sim.mission_seen if t == lost and (seq is None or s == seq)]
    assert len(sent) == 2  # lost once, sent again
    assert FAST.command_timeout_s <= took_s < 2 * FAST.command_timeout_s  # after one wait


def test_an_autopilot_that_stops_answering_is_a_finding_within_the_waits() -> None:
    finding, _, _, took_s = upload(before=lambda sim: sim.drop_incoming("MISSION_REQUEST_INT", 3, times=100))
    assert not finding.ok
    assert "not read back (fence read-back of item 3 of 11: no answer from system 1 after 4 tries in 15 s" in (
        finding.detail
    ), finding
    assert math.isclose(took_s, 15.0, abs_tol=0.1)  # 1 + 2 + 4 + 8 s (FAST: 1 s, 3 re-sends)


def test_the_in_process_autopilot_has_no_fence_of_its_own() -> None:
    ap = InProcessAutopilot(KinematicVehicle((0.0, 0.0), 2.0, 1.0))
    finding = run_virtual(ap.upload_fence(FENCE))
    assert finding.ok and finding.detail.startswith("not applicable: the in-process simulator has no autopilot fence")


# ---- what a mission does with the finding ----------------------------------------------------------


def test_a_mission_warns_about_a_fence_not_enabled_and_flies(tmp_path) -> None:
    off = {**ARDUPILOT, "FENCE_ENABLE": 0.0}
    data = {**SMALL, "budget_s": 20.0, "failsafe": {"upload_fence": True}}
    flown = run_virtual(fly_in_memory(data, tmp_path, failsafe_params=off))
    (fence,) = flown.journal_events("autopilot fence")
    assert fence["fence_ok"] is False and "read back equal; not enabled: FENCE_ENABLE=0" in fence["message"]
    (warned,) = flown.journal_events("autopilot failsafe off")
    assert warned["message"].startswith("fence, autopilot fence: ") and warned["failsafes"]["autopilot fence"] is False
    assert flown.result.steps  # a warning: it flies
    assert len(flown.server.sim.fence) == 4  # the field's outline, grown by the margin
    assert [e.kind for e in flown.result.events][:2] == ["autopilot fence", "autopilot failsafe off"]


def test_a_mission_that_requires_the_fence_does_not_take_off_when_it_is_refused(tmp_path) -> None:
    data = {**SMALL, "budget_s": 20.0, "failsafe": {"upload_fence": True, "require_autopilot_failsafes": True}}
    with pytest.raises(AutopilotError) as raised:
        run_virtual(fly_in_memory(data, tmp_path, setup=lambda server, flight: server.sim.refuse_fence()))
    line = str(raised.value)
    assert "\n" not in line
    assert line.startswith(
        "autopilot fence: OFF (upload refused (fence upload of 4 items: refused with MAV_MISSION_NO_SPACE)"
    )
    assert line.endswith(": not taking off (failsafe.require_autopilot_failsafes)")


def test_a_mission_with_the_fence_on_the_autopilot_flies_without_a_warning(tmp_path) -> None:
    data = {**SMALL, "budget_s": 20.0, "failsafe": {"upload_fence": True, "require_autopilot_failsafes": True}}
    flown = run_virtual(fly_in_memory(data, tmp_path))
    (fence,) = flown.journal_events("autopilot fence")
    assert fence["fence_ok"] is True and "read back equal; enabled" in fence["message"]
    assert not flown.journal_events("autopilot failsafe off") and flown.result.steps


@pytest.mark.udp
def test_mavsdk_uploads_the_same_fence_to_the_simulator_and_reads_it_back() -> None:
    """MAVSDK's geofence plugin (one polygon per inclusion or exclusion) against the simulator over
    loopback UDP: the same items stored, downloaded again equal, the parameters read."""
    from agent.autopilot.mavsdk import MavsdkAutopilot

    port = free_udp_port()

    async def run() -> tuple[FailsafeFinding, list[tuple[int, float, int, int]]]:
        async with MavlinkVehicleServer(f"udpout:127.0.0.1:{port}", speedup=20.0, **INSTANT_BOOT) as server:
            ap = MavsdkAutopilot(f"udpin:127.0.0.1:{port}", placement=AtHome((0.0, 0.0)), options=FAST)
            try:
                async with asyncio.timeout(60):
                    await ap.connect()
                    return await ap.upload_fence(FENCE), server.sim.fence
            finally:
                await ap.close()

    finding, stored = asyncio.run(run())
    assert finding.ok, finding
    assert "read back equal; enabled: FENCE_ENABLE=1, FENCE_TYPE=7, FENCE_ACTION=1" in finding.detail
    assert stored == [
        (i.command, float(i.vertex_count), i.lat_e7, i.lon_e7)
        for i in fence_items(FENCE, GEO, keep_out_m=SIM_KEEP_OUT_M)
    ]


def test_the_autopilots_fence_lies_beyond_the_agents_by_its_own_margin() -> None:
    """ArduCopter's avoidance stops the vehicle FENCE_MARGIN short of a fence: its fence is the
    agent's grown by that much (and a little), each zone shrunk by it, so the agent's waypoints at
    its zones' edges stay reachable."""
    import shapely

    assert keep_out_m(None) == 0.0 and keep_out_m(0.0) == 0.0 and keep_out_m(2.0) == 2.5
    plain, kept = fence_items(FENCE, GEO), fence_items(FENCE, GEO, keep_out_m=2.5)
    assert [(i.command, i.vertex_count) for i in plain] == [(i.command, i.vertex_count) for i in kept]

    def rings(items: list[FenceItem]) -> list[Any]:
        out, at = [], 0
        while at < len(items):
            run = items[at : at + items[at].vertex_count]
            xs, ys = GEO.wgs84_to_field([i.lat_e7 / 1e7 for i in run], [i.lon_e7 / 1e7 for i in run])
            out.append(shapely.Polygon(list(zip(xs, ys))))
            at += len(run)
        return out

    (inc_plain, *zones_plain), (inc_kept, *zones_kept) = rings(plain), rings(kept)
    assert inc_kept.contains(inc_plain.buffer(2.4))
    for zp, zk in zip(zones_plain, zones_kept):
        assert zp.buffer(-2.4).contains(zk) or zk.equals_exact(zp, 0.02)  # shrunk, or too thin to shrink
