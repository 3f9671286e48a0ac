"""A MAVLink link in asyncio: a transport, the codec, message dispatch, waits and our heartbeat.

``receive(data, peer)`` is the only way bytes come in (the transport calls it; tests call it
directly), and ``send(msg)`` the only way they go out, so everything above this layer can be
driven in memory. Waiting for a message is ``await link.wait_for(predicate, timeout_s=...)``:
no polling, no blocking ``recv_match``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable, Hashable
from dataclasses import dataclass

from agent.autopilot.codec import MavlinkCodec, MAVLinkMessage, mavlink2
from agent.autopilot.endpoint import parse_endpoint
from agent.autopilot.round_trip import RoundTrip
from agent.autopilot.transport import MemoryTransport, Transport, open_transport
from agent.tasks import Background

log = logging.getLogger(__name__)

Listener = Callable[[MAVLinkMessage], None]


@dataclass
class PeerHeartbeat:
    """The last HEARTBEAT heard from one (system, component)."""

    system_id: int
    component_id: int
    message: MAVLinkMessage
    received_s: float  # local monotonic clock


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str
    system_id: int
    component_id: int
    received_s: float  # local monotonic clock


class MavlinkLink:
    """One MAVLink link. Build with ``await MavlinkLink.open(url, ...)`` or around a transport."""

    def __init__(self, codec: MavlinkCodec, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.codec = codec
        self.clock = clock
        self.transport: Transport | None = None
        self.heartbeats: dict[tuple[int, int], PeerHeartbeat] = {}
        self.statustexts: deque[StatusText] = deque(maxlen=64)
        self.round_trip = RoundTrip()  # commands' measured round trip: how long to wait for an ACK
        self._listeners: list[Listener] = []
        self._background = Background()
        self._closed = False
        # what our HEARTBEAT says we are: an onboard controller, or where the autopilot's
        # failsafe for a dead agent wants one, a ground station (``Flavour.heartbeat_type``)
        self.heartbeat_type = mavlink2.MAV_TYPE_ONBOARD_CONTROLLER

    # ---- construction -------------------------------------------------------------------
    @classmethod
    async def open(
        cls,
        url: str,
        *,
        system_id: int = 1,
        component_id: int = 191,
        signing_key: bytes | None = None,
        heartbeat_hz: float | None = 1.0,
    ) -> MavlinkLink:
        """Open ``url`` (see ``agent.autopilot.endpoint``) and, unless ``heartbeat_hz`` is None,
        send HEARTBEAT as an onboard controller at that rate."""
        link = cls(MavlinkCodec(system_id=system_id, component_id=component_id, signing_key=signing_key))
        link.transport = await open_transport(parse_endpoint(url), link.receive)
        if heartbeat_hz is not None:
            await link.start_heartbeat(heartbeat_hz)
        return link

    @classmethod
    def in_memory(cls, codec: MavlinkCodec, transport: MemoryTransport) -> MavlinkLink:
        link = cls(codec)
        link.transport = transport
        return link

    # ---- traffic ------------------------------------------------------------------------
    def receive(self, data: bytes, peer: Hashable = None) -> list[MAVLinkMessage]:
        """Bytes from ``peer``: decode, record heartbeats and status texts, tell the listeners."""
        datagram = self.transport.datagram if self.transport is not None else True
        msgs = self.codec.feed(data, peer=peer, datagram=datagram)
        now = self.clock()
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "HEARTBEAT":
                key = (msg.get_srcSystem(), msg.get_srcComponent())
                self.heartbeats[key] = PeerHeartbeat(key[0], key[1], msg, now)
            elif mtype == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
                st = StatusText(
                    int(msg.severity), text.rstrip("\x00"), msg.get_srcSystem(), msg.get_srcComponent(), now
                )
                self.statustexts.append(st)
            for listener in list(self._listeners):
                listener(msg)
        return msgs

    def send(self, msg: MAVLinkMessage) -> None:
        if self.transport is None or self._closed:
            return
        self.transport.send(self.codec.encode(msg))

    @property
    def mav(self) -> mavlink2.MAVLink:
        """Message constructors: ``link.send(link.mav.heartbeat_encode(...))``."""
        return self.codec.mav

    def add_listener(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener`` with every good message; returns a function that removes it."""
        self._listeners.append(listener)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(listener)

        return remove

    async def wait_for(self, predicate: Callable[[MAVLinkMessage], bool], *, timeout_s: float) -> MAVLinkMessage:
        """The next message for which ``predicate`` is true; ``TimeoutError`` after ``timeout_s``."""
        fut: asyncio.Future[MAVLinkMessage] = asyncio.get_running_loop().create_future()

        def check(msg: MAVLinkMessage) -> None:
            if not fut.done() and predicate(msg):
                fut.set_result(msg)

        remove = self.add_listener(check)
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        finally:
            remove()

    # ---- heartbeats ---------------------------------------------------------------------
    def heartbeat_age_s(self, system_id: int, component_id: int) -> float:
        """Seconds since that peer's last HEARTBEAT (infinite if never heard)."""
        hb = self.heartbeats.get((system_id, component_id))
        return float("inf") if hb is None else self.clock() - hb.received_s

    def send_heartbeat(self) -> None:
        """Our HEARTBEAT, of ``heartbeat_type`` (MAVLink 2: the wire version is the dialect's)."""
        self.send(
            self.mav.heartbeat_encode(
                self.heartbeat_type, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
            )
        )

    async def start_heartbeat(self, rate_hz: float = 1.0) -> None:
        """Send our HEARTBEAT at ``rate_hz`` until ``close`` (once; a second call does nothing)."""
        if rate_hz <= 0:
            raise ValueError(f"expected heartbeat rate > 0 Hz, got {rate_hz}")
        if not self._background.running:
            await self._background.start(self._heartbeats(1.0 / rate_hz), name="mavlink heartbeat")

    async def _heartbeats(self, period_s: float) -> None:
        while True:
            self.send_heartbeat()
            await asyncio.sleep(period_s)

    # ---- teardown -----------------------------------------------------------------------
    async def close(self) -> None:
        """Stop the heartbeat and close the transport. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        await self._background.close()
        if self.transport is not None:
            await self.transport.close()

    def describe(self) -> str:
        c = self.codec.counters
        where = self.transport.describe() if self.transport is not None else "no transport"
        return (
            f"{where}: {c.messages_in} messages in, {c.messages_out} out, {c.bad_data} bad, "
            f"{c.truncated} truncated, {c.signature_rejects} rejected for signing"
        )
