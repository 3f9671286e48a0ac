"""MAVLink commands with acknowledgement: COMMAND_LONG / COMMAND_INT -> COMMAND_ACK.

Each command waits for its COMMAND_ACK and is re-sent (``confirmation`` counting up) at most
``retries`` times, and never past ``deadline_s`` from the first send. The first wait is the
link's measured round trip (``MavlinkLink.round_trip``), at least ``timeout_s``, and each re-send
waits twice as long as the one before; an ACK to any of the sends answers the command, and its
time from the first send is the next round-trip sample. ``MAV_RESULT_IN_PROGRESS`` extends the
wait. Any other result but ``ACCEPTED`` raises ``CommandRefusedError`` carrying the result and
the autopilot's own words (the STATUSTEXTs it sent while handling the command, e.g. ``PreArm: Need Position Estimate``).
Given ``link_ok``, a wait that outlasts the autopilot's heartbeat is a ``LinkLostError``, not a
retry into silence: whether the command was carried out is not known, and nothing more is sent.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from agent.autopilot.base import AutopilotError, LinkLostError
from agent.autopilot.codec import MAVLinkMessage, mavlink2
from agent.autopilot.link import MavlinkLink

log = logging.getLogger(__name__)

REASON_GRACE_S = 0.05  # status texts trailing a refusal are still its reason
LINK_POLL_S = 0.25  # longest wait for an ACK between two looks at the link, given ``link_ok``


def command_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def result_name(result: int) -> str:
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


class CommandRefusedError(AutopilotError):
    """The autopilot answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int, result: int, reasons: Sequence[str]) -> None:
        self.command = command
        self.result = result
        self.reasons = tuple(reasons)
        why = "; ".join(self.reasons) if self.reasons else "the autopilot gave no reason"
        super().__init__(f"{command_name(command)} refused with {result_name(result)}: {why}")

    @property
    def result_name(self) -> str:
        return result_name(self.result)


class CommandTimeoutError(AutopilotError):
    """No COMMAND_ACK after every retry."""


@dataclass(frozen=True)
class Target:
    """The component commands go to (the autopilot: component 1 on ArduPilot and PX4)."""

    system_id: int
    component_id: int = mavlink2.MAV_COMP_ID_AUTOPILOT1


def silence_hint(link: MavlinkLink) -> str:
    c = link.codec.counters
    if not link.codec.signing and c.signed_seen > 0:
        return (
            " The autopilot signs its messages (MAVLink 2 signing) and most likely ignores unsigned commands:"
            " give the agent the signing key file."
        )
    if link.codec.signing and c.signature_rejects > 0:
        return f" {c.signature_rejects} message(s) from the link failed our signature check: is it the autopilot's key?"
    return ""


async def _command(
    link: MavlinkLink,
    target: Target,
    command: int,
    make: Callable[[int], MAVLinkMessage],
    *,
    timeout_s: float,
    retries: int,
    in_progress_timeout_s: float,
    deadline_s: float | None,
    link_ok: Callable[[], bool] | None = None,
) -> MAVLinkMessage:
    if timeout_s <= 0 or retries < 0 or (deadline_s is not None and deadline_s <= 0):
        raise ValueError(
            f"expected timeout_s > 0, retries >= 0 and deadline_s > 0, got {timeout_s}, {retries}, {deadline_s}"
        )
    me_sys, me_comp = link.codec.system_id, link.codec.component_id

    def is_ack(msg: MAVLinkMessage) -> bool:
        return (
            msg.get_type() == "COMMAND_ACK"
            and msg.command == command
            and msg.get_srcSystem() == target.system_id
            and getattr(msg, "target_system", 0) in (0, me_sys)
            and getattr(msg, "target_component", 0) in (0, me_comp)
        )

    acks: asyncio.Queue[MAVLinkMessage] = asyncio.Queue()
    remove = link.add_listener(lambda m: acks.put_nowait(m) if is_ack(m) else None)
    sent_s = link.clock()
    end_s = sent_s + deadline_s if deadline_s is not None else float("inf")
    first_wait_s = link.round_trip.wait_s(timeout_s)
    waited_s = 0.0
    attempts = 0
    sampled = False
    try:
        for attempt in range(retries + 1):
            wait_s = min(first_wait_s * 2.0**attempt, end_s - link.clock())
            if wait_s <= 0:
                break
            link.send(make(min(attempt, 255)))
            attempts += 1
            waited_s += wait_s
            while True:
                ack = await _next_ack(acks, wait_s, command, link_ok)
                if ack is None:
                    break
                if not sampled:  # the first answer times the round trip
                    link.round_trip.sample(link.clock() - sent_s)
                    sampled = True
                if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                    wait_s = in_progress_timeout_s
                    continue
                if ack.result == mavlink2.MAV_RESULT_ACCEPTED:
                    return ack
                await asyncio.sleep(REASON_GRACE_S)
                reasons = [
                    st.text
                    for st in link.statustexts
                    if st.system_id == target.system_id
                    and st.received_s >= sent_s
                    and st.severity <= mavlink2.MAV_SEVERITY_WARNING  # a reason, not an "EKF3 origin set"
                ]
                raise CommandRefusedError(command, int(ack.result), reasons)
    finally:
        remove()
    raise CommandTimeoutError(
        f"{command_name(command)}: no COMMAND_ACK from system {target.system_id} after {attempts} tries"
        f" in {waited_s:.3g} s ({link.round_trip.describe()}).{silence_hint(link)}"
    )


async def _next_ack(
    acks: asyncio.Queue[MAVLinkMessage], wait_s: float, command: int, link_ok: Callable[[], bool] | None
) -> MAVLinkMessage | None:
    """The next ACK within ``wait_s``, or None; ``LinkLostError`` once ``link_ok`` says the
    autopilot's heartbeat has stopped."""
    loop = asyncio.get_running_loop()
    end_s = loop.time() + wait_s
    while True:
        if link_ok is not None and not link_ok():
            raise LinkLostError(
                f"{command_name(command)}: no heartbeat from the autopilot while waiting for its COMMAND_ACK;"
                " nothing more sent"
            )
        left_s = end_s - loop.time()
        if left_s <= 0:
            return None
        try:
            async with asyncio.timeout(left_s if link_ok is None else min(left_s, LINK_POLL_S)):
                return await acks.get()
        except TimeoutError:
            continue


async def command_long(
    link: MavlinkLink,
    target: Target,
    command: int,
    params: Sequence[float] = (),
    *,
    timeout_s: float = 1.0,
    retries: int = 3,
    in_progress_timeout_s: float = 10.0,
    deadline_s: float | None = None,
    link_ok: Callable[[], bool] | None = None,
) -> MAVLinkMessage:
    """Send COMMAND_LONG (up to 7 params, the rest 0) and return its accepting COMMAND_ACK."""
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    p = [float(v) for v in params] + [0.0] * (7 - len(params))

    def make(confirmation: int) -> MAVLinkMessage:
        return link.mav.command_long_encode(target.system_id, target.component_id, command, confirmation, *p)

    return await _command(
        link,
        target,
        command,
        make,
        timeout_s=timeout_s,
        retries=retries,
        in_progress_timeout_s=in_progress_timeout_s,
        deadline_s=deadline_s,
        link_ok=link_ok,
    )


async def command_int(
    link: MavlinkLink,
    target: Target,
    command: int,
    *,
    frame: int,
    params: Sequence[float] = (),
    x: int = 0,
    y: int = 0,
    z: float = 0.0,
    timeout_s: float = 1.0,
    retries: int = 3,
    in_progress_timeout_s: float = 10.0,
    deadline_s: float | None = None,
    link_ok: Callable[[], bool] | None = None,
) -> MAVLinkMessage:
    """Send COMMAND_INT (params 1-4, x/y as degE7 integers, z) and return its accepting COMMAND_ACK."""
    if len(params) > 4:
        raise ValueError(f"COMMAND_INT takes at most 4 params, got {len(params)}")
    p = [float(v) for v in params] + [0.0] * (4 - len(params))

    def make(_confirmation: int) -> MAVLinkMessage:
        return link.mav.command_int_encode(
            target.system_id, target.component_id, frame, command, 0, 0, *p, int(x), int(y), float(z)
        )

    return await _command(
        link,
        target,
        command,
        make,
        timeout_s=timeout_s,
        retries=retries,
        in_progress_timeout_s=in_progress_timeout_s,
        deadline_s=deadline_s,
        link_ok=link_ok,
    )


async def set_message_interval(link: MavlinkLink, target: Target, message_id: int, rate_hz: float, **kw: float) -> None:
    """Ask for ``message_id`` at ``rate_hz`` (0 stops it) with MAV_CMD_SET_MESSAGE_INTERVAL."""
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
    await command_long(link, target, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, interval_us), **kw)  # type: ignore[arg-type]


async def request_stream(
    link: MavlinkLink, target: Target, message_id: int, rate_hz: float, **kw: float
) -> Literal["acknowledged", "arriving"]:
    """Ask for a stream (``set_message_interval``); a request that is not acknowledged, or is
    refused, still succeeds when the stream arrives while it is asked for (a router that is slow
    with ACKs, or an autopilot already streaming it at a rate of its own). Raises the command's
    error when neither happens."""
    seen = 0

    def count(msg: MAVLinkMessage) -> None:
        nonlocal seen
        if msg.get_msgId() == message_id and msg.get_srcSystem() == target.system_id:
            seen += 1

    remove = link.add_listener(count)
    try:
        await set_message_interval(link, target, message_id, rate_hz, **kw)
        return "acknowledged"
    except (CommandTimeoutError, CommandRefusedError) as exc:
        if seen == 0:
            raise
        log.info("%s; the stream arrives all the same (%d messages)", exc, seen)
        return "arriving"
    finally:
        remove()


async def request_message(link: MavlinkLink, target: Target, message_id: int, **kw: float) -> None:
    """Ask for one ``message_id`` now with MAV_CMD_REQUEST_MESSAGE."""
    await command_long(link, target, mavlink2.MAV_CMD_REQUEST_MESSAGE, (message_id,), **kw)  # type: ignore[arg-type]
