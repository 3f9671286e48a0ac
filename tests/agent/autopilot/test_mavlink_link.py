"""The MAVLink link layer in memory: codec, counters, signing, commands with ACK, heartbeats."""

from __future__ import annotations

import asyncio

import pytest
from virtual_clock import run_virtual

from agent.autopilot.base import LinkLostError
from agent.autopilot.codec import MavlinkCodec, mavlink2
from agent.autopilot.commands import (
    CommandRefusedError,
    CommandTimeoutError,
    Target,
    command_int,
    command_long,
    request_stream,
    set_message_interval,
)
from agent.autopilot.endpoint import EndpointError, parse_endpoint
from agent.autopilot.link import MavlinkLink
from agent.autopilot.round_trip import RoundTrip
from agent.autopilot.transport import MemoryTransport

KEY = bytes(range(32))


def heartbeat(codec: MavlinkCodec, custom_mode: int = 4) -> bytes:
    return codec.encode(
        codec.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
            1,
            custom_mode,
            mavlink2.MAV_STATE_STANDBY,
        )
    )


def test_round_trip_and_garbage_is_counted_and_dropped() -> None:
    tx = MavlinkCodec(system_id=1, component_id=1)
    rx = MavlinkCodec(system_id=1, component_id=191)
    good = heartbeat(tx, 5)
    msgs = rx.feed(b"\x00\x11garbage" + good + b"\xfe\x01" + heartbeat(tx, 6), datagram=False)
    # The stray v1 start byte "\xfe\x01" swallows the head of the next frame: both are lost, counted.
    assert [m.custom_mode for m in msgs] == [5]
    assert rx.counters.bad_data >= 1
    # A corrupted CRC: counted, dropped, and the next frame still decodes.
    rx2 = MavlinkCodec(system_id=1, component_id=191)
    bad = bytearray(heartbeat(tx, 7))
    bad[-1] ^= 0xFF
    msgs = rx2.feed(bytes(bad) + heartbeat(tx, 8), datagram=False)
    assert [m.custom_mode for m in msgs] == [8]
    assert rx2.counters.bad_data == 1
    assert rx2.counters.messages_in == 1


def test_stream_reassembles_split_frames() -> None:
    tx = MavlinkCodec(system_id=1, component_id=1)
    rx = MavlinkCodec(system_id=2, component_id=191)
    data = b"".join(heartbeat(tx, m) for m in range(10))
    out = []
    for i in range(0, len(data), 7):
        out += rx.feed(data[i : i + 7], datagram=False)
    assert [m.custom_mode for m in out] == list(range(10))
    assert rx.counters.bad_data == 0 and rx.counters.truncated == 0


def test_truncated_datagram_is_counted_not_glued_to_the_next() -> None:
    tx = MavlinkCodec(system_id=1, component_id=1)
    rx = MavlinkCodec(system_id=2, component_id=191)
    frame = heartbeat(tx, 3)
    assert rx.feed(frame[:9], datagram=True) == []
    assert rx.counters.truncated == 1
    msgs = rx.feed(heartbeat(tx, 4), datagram=True)
    assert [m.custom_mode for m in msgs] == [4]
    assert rx.counters.bad_data == 0


def test_sequence_numbers_count_up() -> None:
    tx = MavlinkCodec(system_id=1, component_id=1)
    rx = MavlinkCodec(system_id=2, component_id=191)
    seqs = [rx.feed(heartbeat(tx), datagram=True)[0].get_seq() for _ in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0


def test_signing_accepts_the_key_and_rejects_others() -> None:
    tx = MavlinkCodec(system_id=1, component_id=1, signing_key=KEY, signing_timestamp=1000)
    same = MavlinkCodec(system_id=2, component_id=191, signing_key=KEY, signing_timestamp=1000)
    other = MavlinkCodec(system_id=2, component_id=191, signing_key=bytes(32), signing_timestamp=1000)
    unkeyed = MavlinkCodec(system_id=2, component_id=191)
    frame = heartbeat(tx, 9)
    assert [m.custom_mode for m in same.feed(frame, datagram=True)] == [9]
    assert other.feed(frame, datagram=True) == [] and other.counters.signature_rejects == 1
    # Without a key the frame decodes, and we notice that the other side signs.
    assert len(unkeyed.feed(frame, datagram=True)) == 1 and unkeyed.counters.signed_seen == 1
    # A keyed receiver refuses unsigned traffic.
    plain = MavlinkCodec(system_id=1, component_id=1)
    assert same.feed(heartbeat(plain), datagram=True) == [] and same.counters.signature_rejects == 1
    with pytest.raises(ValueError, match="32-byte"):
        MavlinkCodec(system_id=1, component_id=1, signing_key=b"short")


@pytest.mark.parametrize(
    ("url", "kind", "host", "port", "device", "baud"),
    [
        ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550, "", 57600),
        ("udp:127.0.0.1:14550", "udpin", "127.0.0.1", 14550, "", 57600),
        ("udpin://:14540", "udpin", "0.0.0.0", 14540, "", 57600),
        ("udpout:127.0.0.1:14550", "udpout", "127.0.0.1", 14550, "", 57600),
        ("tcp:127.0.0.1:5760", "tcp", "127.0.0.1", 5760, "", 57600),
        ("tcpin:0.0.0.0:5760", "tcpin", "0.0.0.0", 5760, "", 57600),
        ("serial:/dev/ttyACM0:921600", "serial", "", 0, "/dev/ttyACM0", 921600),
        ("serial:///dev/ttyUSB0", "serial", "", 0, "/dev/ttyUSB0", 57600),
        (
            "serial:/dev/serial/by-id/usb-ArduPilot_fmuv3-if00,115200",
            "serial",
            "",
            0,
            "/dev/serial/by-id/usb-ArduPilot_fmuv3-if00",
            115200,
        ),
    ],
)
def test_parse_endpoint(url: str, kind: str, host: str, port: int, device: str, baud: int) -> None:
    ep = parse_endpoint(url)
    assert (ep.kind, ep.host, ep.port, ep.device, ep.baud) == (kind, host, port, device, baud)
    assert parse_endpoint(ep.url()) == ep


def test_mavsdk_urls() -> None:
    assert parse_endpoint("udpin:0.0.0.0:14540").mavsdk_url() == "udpin://0.0.0.0:14540"
    assert parse_endpoint("tcp:127.0.0.1:5760").mavsdk_url() == "tcpout://127.0.0.1:5760"
    assert parse_endpoint("serial:/dev/ttyACM0:921600").mavsdk_url() == "serial:///dev/ttyACM0:921600"


@pytest.mark.parametrize("url", ["", "udp", "udpin:14550", "http://x:1", "udpout:host:0", "tcp:host:99999", "serial:"])
def test_parse_endpoint_errors(url: str) -> None:
    with pytest.raises(EndpointError, match="expected|port"):
        parse_endpoint(url)


# ---- commands against a scripted autopilot in memory -------------------------------------------


class ScriptedAutopilot:
    """System 1 / component 1 answering COMMAND_LONG / COMMAND_INT from a script of results."""

    def __init__(self, results: list[int | None], reason: str = "") -> None:
        self.codec = MavlinkCodec(system_id=1, component_id=1)
        self.results = results
        self.reason = reason
        self.commands: list[object] = []
        self.link: MavlinkLink | None = None

    def receive(self, data: bytes) -> None:
        for msg in self.codec.feed(data, datagram=True):
            if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
                continue
            self.commands.append(msg)
            result = self.results.pop(0) if self.results else mavlink2.MAV_RESULT_ACCEPTED
            if result is None:  # stay silent: a lost command or a lost ACK
                continue
            assert self.link is not None
            if self.reason and result != mavlink2.MAV_RESULT_ACCEPTED:
                info = self.codec.mav.statustext_encode(mavlink2.MAV_SEVERITY_INFO, b"EKF3 IMU1 origin set")
                self.link.receive(self.codec.encode(info))  # news, not a reason
                self.link.receive(self.codec.encode(self.codec.mav.statustext_encode(2, self.reason.encode())))
            ack = self.codec.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
            self.link.receive(self.codec.encode(ack))


def agent_link(autopilot: ScriptedAutopilot) -> MavlinkLink:
    link = MavlinkLink.in_memory(MavlinkCodec(system_id=1, component_id=191), MemoryTransport(autopilot.receive))
    autopilot.link = link
    return link


def test_command_accepted_first_time() -> None:
    ap = ScriptedAutopilot([mavlink2.MAV_RESULT_ACCEPTED])
    link = agent_link(ap)
    ack = asyncio.run(command_long(link, Target(1), mavlink2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 7.0)))
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert len(ap.commands) == 1
    cmd = ap.commands[0]
    assert (cmd.command, cmd.param7, cmd.target_system, cmd.target_component) == (22, 7.0, 1, 1)  # type: ignore[attr-defined]


def test_refusal_carries_result_and_statustext_reason() -> None:
    ap = ScriptedAutopilot([mavlink2.MAV_RESULT_FAILED], reason="PreArm: Need Position Estimate")
    link = agent_link(ap)
    with pytest.raises(CommandRefusedError) as info:
        asyncio.run(command_long(link, Target(1), mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1,)))
    err = info.value
    assert err.result == mavlink2.MAV_RESULT_FAILED and err.result_name == "MAV_RESULT_FAILED"
    assert err.reasons == ("PreArm: Need Position Estimate",)  # the INFO text beside it is left out
    assert "MAV_CMD_COMPONENT_ARM_DISARM refused with MAV_RESULT_FAILED: PreArm: Need Position Estimate" in str(err)
    assert len(ap.commands) == 1  # refusals are not retried at this level


def test_lost_acks_are_retried_with_confirmation_then_time_out() -> None:
    ap = ScriptedAutopilot([None, None, mavlink2.MAV_RESULT_ACCEPTED])
    link = agent_link(ap)
    asyncio.run(command_long(link, Target(1), mavlink2.MAV_CMD_DO_CHANGE_SPEED, (1, 2, -1), timeout_s=0.05, retries=3))
    assert [c.confirmation for c in ap.commands] == [0, 1, 2]  # type: ignore[attr-defined]

    silent = ScriptedAutopilot([None] * 10)
    link = agent_link(silent)
    with pytest.raises(CommandTimeoutError, match="after 3 tries"):
        asyncio.run(command_long(link, Target(1), mavlink2.MAV_CMD_DO_CHANGE_SPEED, (1, 2), timeout_s=0.03, retries=2))
    assert len(silent.commands) == 3


def test_timeout_says_when_the_autopilot_signs() -> None:
    silent = ScriptedAutopilot([None] * 10)
    link = agent_link(silent)
    signer = MavlinkCodec(system_id=1, component_id=1, signing_key=KEY)
    link.receive(heartbeat(signer))
    with pytest.raises(CommandTimeoutError, match="signing key"):
        asyncio.run(command_long(link, Target(1), mavlink2.MAV_CMD_NAV_TAKEOFF, timeout_s=0.02, retries=0))


def test_in_progress_extends_the_wait() -> None:
    ap = ScriptedAutopilot([mavlink2.MAV_RESULT_IN_PROGRESS])
    link = agent_link(ap)

    async def run() -> int:
        task = asyncio.create_task(
            command_long(
                link, Target(1), mavlink2.MAV_CMD_NAV_TAKEOFF, timeout_s=0.02, retries=0, in_progress_timeout_s=2.0
            )
        )
        await asyncio.sleep(0.1)  # well past timeout_s: only IN_PROGRESS keeps it waiting
        final = ap.codec.mav.command_ack_encode(22, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
        link.receive(ap.codec.encode(final))
        return int((await task).result)

    assert asyncio.run(run()) == mavlink2.MAV_RESULT_ACCEPTED


def test_acks_for_someone_else_are_ignored() -> None:
    ap = ScriptedAutopilot([None])
    link = agent_link(ap)

    async def run() -> None:
        task = asyncio.create_task(command_long(link, Target(1), 22, timeout_s=0.2, retries=0))
        await asyncio.sleep(0.01)
        other = ap.codec.mav.command_ack_encode(22, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)  # for the GCS
        link.receive(ap.codec.encode(other))
        with pytest.raises(CommandTimeoutError):
            await task

    asyncio.run(run())


def test_command_int_and_message_interval() -> None:
    ap = ScriptedAutopilot([])
    link = agent_link(ap)

    async def run() -> None:
        await command_int(
            link, Target(1), mavlink2.MAV_CMD_DO_REPOSITION, frame=5, params=(-1, 1), x=473977000, y=85456000, z=495.0
        )
        await set_message_interval(link, Target(1), mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0)

    asyncio.run(run())
    rep, interval = ap.commands
    assert (rep.command, rep.frame, rep.x, rep.y, rep.z, rep.param2) == (192, 5, 473977000, 85456000, 495.0, 1.0)  # type: ignore[attr-defined]
    assert (interval.command, interval.param1, interval.param2) == (511, 33.0, 100000.0)  # type: ignore[attr-defined]


def test_heartbeat_task_and_statustext_log() -> None:
    sent = MemoryTransport()
    link = MavlinkLink.in_memory(MavlinkCodec(system_id=1, component_id=191), sent)

    async def run() -> None:
        await link.start_heartbeat(50.0)
        await asyncio.sleep(0.11)  # on the virtual clock: exactly 0.11 s
        await link.close()
        await link.close()

    run_virtual(run())
    rx = MavlinkCodec(system_id=9, component_id=9)
    hbs = [m for d in sent.sent for m in rx.feed(d, datagram=True)]
    assert len(hbs) == 6  # at 0, 0.02, ... 0.10 s
    assert all(m.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER and m.get_srcComponent() == 191 for m in hbs)
    ap = MavlinkCodec(system_id=1, component_id=1)
    link.receive(ap.encode(ap.mav.statustext_encode(4, b"EKF3 IMU0 is using GPS")))
    assert link.statustexts[-1].text == "EKF3 IMU0 is using GPS"
    link.receive(heartbeat(ap))
    assert link.heartbeat_age_s(1, 1) < 1.0 and link.heartbeat_age_s(1, 2) == float("inf")


# ---- round trips measured, slow routers, streams ------------------------------------------------


class SlowRouter:
    """An autopilot behind a router that delivers every COMMAND_ACK ``delay_s`` late (a loaded
    MAVProxy at a speed-up: 2.5-4.1 s), streaming GLOBAL_POSITION_INT if ``streaming``."""

    def __init__(self, delay_s: float, *, ack: bool = True, streaming: bool = False) -> None:
        self.codec = MavlinkCodec(system_id=1, component_id=1)
        self.delay_s, self.ack, self.streaming = delay_s, ack, streaming
        self.sent = 0
        self.link: MavlinkLink | None = None

    def attach(self) -> MavlinkLink:
        loop = asyncio.get_running_loop()
        self.link = MavlinkLink(MavlinkCodec(system_id=1, component_id=191), clock=loop.time)
        self.link.transport = MemoryTransport(self.receive)
        return self.link

    def receive(self, data: bytes) -> None:
        loop = asyncio.get_running_loop()
        for msg in self.codec.feed(data, datagram=True):
            if msg.get_type() != "COMMAND_LONG":
                continue
            self.sent += 1
            if self.streaming:
                pos = self.codec.mav.global_position_int_encode(0, 1, 1, 0, 0, 0, 0, 0, 0)
                loop.call_later(0.1, self._deliver, self.codec.encode(pos))
            if self.ack:
                ack = self.codec.mav.command_ack_encode(
                    msg.command, 0, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
                loop.call_later(self.delay_s, self._deliver, self.codec.encode(ack))

    def _deliver(self, data: bytes) -> None:
        assert self.link is not None
        self.link.receive(data)


def test_round_trip_estimate() -> None:
    rt = RoundTrip()
    assert rt.wait_s(1.0) == 1.0  # nothing measured: the caller's floor
    rt.sample(0.1)
    assert (rt.srtt_s, rt.rttvar_s) == (0.1, 0.05) and rt.wait_s(0.05) == pytest.approx(0.3)
    assert rt.wait_s(1.0) == 1.0  # never below the floor
    for _ in range(50):
        rt.sample(3.0)
    assert rt.wait_s(1.0) == pytest.approx(3.0, abs=0.2) and rt.longest_s == 3.0
    rt.sample(100.0)
    assert rt.wait_s(1.0) == rt.max_s  # and never above the cap
    assert "longest 100000 ms" in rt.describe()


def test_acks_that_come_late_through_a_slow_router_are_waited_for() -> None:
    """ACKs 2.5 s late (1 s first wait): the first command still succeeds (waits of 1, 2, 4 s, and the
    late ACK answers it), and from then on the measured round trip sets the wait: one send each."""

    async def run() -> tuple[int, float]:
        router = SlowRouter(2.5)
        link = router.attach()
        await command_long(link, Target(1), mavlink2.MAV_CMD_DO_CHANGE_SPEED, (1, 2, -1))
        first = router.sent
        for _ in range(5):  # another command: the first one's ACKs to its re-sends come later still
            await command_long(link, Target(1), mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (33, 1e5))
        return router.sent - first, link.round_trip.wait_s(1.0)

    resent_after, wait_s = run_virtual(run())
    assert resent_after == 5 and wait_s > 2.5


def test_a_total_deadline_bounds_the_retries() -> None:
    async def run() -> tuple[float, int]:
        router = SlowRouter(0.0, ack=False)
        link = router.attach()
        t0 = asyncio.get_running_loop().time()
        with pytest.raises(CommandTimeoutError, match="after 3 tries in 5 s"):
            await command_long(link, Target(1), 22, timeout_s=1.0, retries=10, deadline_s=5.0)
        return asyncio.get_running_loop().time() - t0, router.sent

    elapsed_s, sent = run_virtual(run())
    assert elapsed_s == pytest.approx(5.0) and sent == 3  # at 0, 1 and 3 s; the wait from 3 s cut to 2 s


def test_a_link_lost_while_waiting_for_an_ack_is_a_lost_link_not_more_retries() -> None:
    """Nothing answers, and ``link_ok`` says the link is lost 5.5 s after the first send: a
    ``LinkLostError`` then, with no send after it, where without ``link_ok`` the same command is
    retried into the silence until it times out."""

    async def run(watch: bool) -> tuple[type[Exception], float, int]:
        router = SlowRouter(0.0, ack=False)
        link = router.attach()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        link_ok = (lambda: loop.time() - t0 < 5.5) if watch else None
        with pytest.raises((LinkLostError, CommandTimeoutError)) as info:
            await command_long(link, Target(1), 22, timeout_s=1.0, retries=3, link_ok=link_ok)
        return type(info.value), loop.time() - t0, router.sent

    kind, elapsed_s, sent = run_virtual(run(True))
    assert kind is LinkLostError and 5.5 <= elapsed_s <= 5.75 and sent == 3  # sent at 0, 1 and 3 s; not at 7 s
    kind, elapsed_s, sent = run_virtual(run(False))
    assert kind is CommandTimeoutError and elapsed_s == pytest.approx(15.0) and sent == 4


def test_a_stream_request_succeeds_when_the_stream_arrives() -> None:
    async def run(router: SlowRouter) -> str:
        link = router.attach()
        return await request_stream(
            link, Target(1), mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0, timeout_s=0.5, retries=1
        )

    assert run_virtual(run(SlowRouter(0.01))) == "acknowledged"
    assert run_virtual(run(SlowRouter(0.0, ack=False, streaming=True))) == "arriving"
    with pytest.raises(CommandTimeoutError):
        run_virtual(run(SlowRouter(0.0, ack=False)))
