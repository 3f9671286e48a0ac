"""Which autopilot on the link is ours.

``autopilot.target_system`` / ``target_component`` pin it: only that system's (and component's)
HEARTBEAT is taken. Unpinned, a HEARTBEAT alone proves nothing (any radio on the channel can
send one): every autopilot heard is asked for something (``probe``: a MAV_CMD_REQUEST_MESSAGE
it must acknowledge), and the first that answers is the vehicle. The others are reported and
ignored from then on.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from agent.autopilot.base import AutopilotError
from agent.autopilot.codec import MAVLinkMessage, mavlink2
from agent.autopilot.commands import CommandRefusedError, Target, request_message
from agent.autopilot.link import MavlinkLink


@dataclass(frozen=True)
class Pin:
    """The autopilot to fly: None for any system (or component)."""

    system_id: int | None = None
    component_id: int | None = None

    @property
    def pinned(self) -> bool:
        return self.system_id is not None

    def matches(self, system_id: int, component_id: int) -> bool:
        return (self.system_id is None or system_id == self.system_id) and (
            self.component_id is None or component_id == self.component_id
        )

    def describe(self) -> str:
        if self.system_id is None:
            return "any autopilot that answers"
        comp = "any component" if self.component_id is None else f"component {self.component_id}"
        return f"system {self.system_id}, {comp}"


def is_autopilot_heartbeat(msg: MAVLinkMessage) -> bool:
    return msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID


Probe = Callable[[int, int], Awaitable[bool]]
"""Ask (system, component) for something; True once it answered."""


async def choose_autopilot(
    link: MavlinkLink,
    pin: Pin,
    *,
    probe: Probe,
    timeout_s: float,
    on_ignored: Callable[[int, int, str], None] | None = None,
) -> MAVLinkMessage:
    """The HEARTBEAT of the autopilot to fly (heard before this call or within ``timeout_s``):
    the pinned one, or the first one heard that answers ``probe``. ``TimeoutError`` if none."""
    news: asyncio.Queue[tuple[bool, MAVLinkMessage]] = asyncio.Queue()  # (answered, its heartbeat)
    seen: set[tuple[int, int]] = set()

    def offer(msg: MAVLinkMessage) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        if not is_autopilot_heartbeat(msg) or key in seen:
            return
        seen.add(key)
        if pin.matches(*key):
            news.put_nowait((pin.pinned, msg))  # a pinned autopilot needs no proof
        elif on_ignored is not None:
            on_ignored(key[0], key[1], f"not the pinned autopilot ({pin.describe()})")

    async def ask(msg: MAVLinkMessage) -> None:
        sys_id, comp_id = msg.get_srcSystem(), msg.get_srcComponent()
        if await probe(sys_id, comp_id):
            news.put_nowait((True, msg))
        elif on_ignored is not None:
            on_ignored(sys_id, comp_id, "a HEARTBEAT that never answered our requests")

    remove = link.add_listener(offer)
    for peer in list(link.heartbeats.values()):  # heard before we asked
        offer(peer.message)
    probes: list[asyncio.Task[None]] = []
    asked: set[tuple[int, int]] = set()
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                answered, msg = await news.get()
                if answered:
                    chosen = (msg.get_srcSystem(), msg.get_srcComponent())
                    for other in sorted(asked - {chosen}):
                        if on_ignored is not None:
                            on_ignored(*other, f"system {chosen[0]} component {chosen[1]} answered first")
                    return msg
                asked.add((msg.get_srcSystem(), msg.get_srcComponent()))
                probes.append(asyncio.create_task(ask(msg), name="autopilot probe"))
    finally:
        remove()
        for task in probes:
            task.cancel()
        for task in probes:
            with contextlib.suppress(asyncio.CancelledError):
                await task


def request_answered(link: MavlinkLink, **kw: float) -> Probe:
    """The probe: MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION; any COMMAND_ACK back from that
    system (accepted or not) is an answer, no ACK after the retries is none."""

    async def probe(system_id: int, component_id: int) -> bool:
        try:
            target = Target(system_id, component_id)
            await request_message(link, target, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, **kw)
        except CommandRefusedError:
            return True
        except AutopilotError:
            return False
        return True

    return probe
