"""The agent's geofence on the autopilot as a second line: the MAVLink mission protocol with
``mission_type = MAV_MISSION_TYPE_FENCE``.

The pure part: ``fence_items`` turns a ``Geofence`` into the fence items an autopilot holds (the
inclusion polygon grown by the margin, then each no-fly zone, every vertex a
``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` / ``_EXCLUSION`` with param1 its polygon's vertex
count, in WGS84 degrees x 1e7), ``compare_items`` names the first difference between what was sent
and what was read back, and ``FenceOutcome`` is the finding reported beside the autopilot's other
failsafes.

The exchange (``upload_fence``, ``download_fence``) over a ``MavlinkLink``: MISSION_COUNT, then a
MISSION_ITEM_INT for each MISSION_REQUEST_INT (or MISSION_REQUEST: ArduCopter 4.7 asks with that)
until MISSION_ACK; and MISSION_REQUEST_LIST, MISSION_COUNT, a MISSION_REQUEST_INT for each item,
our MISSION_ACK. Every wait is bounded: the first by the link's measured round trip (at least
``timeout_s``), each re-send waiting twice as long as the one before, at most ``retries`` re-sends
of the same message and none after ``deadline_s`` of waiting for it.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass

from agent.autopilot.base import AutopilotError
from agent.autopilot.codec import MAVLinkMessage, mavlink2
from agent.autopilot.commands import Target, silence_hint
from agent.autopilot.failsafe_params import FailsafeFinding, fence_params_to_read, judge_fence, read_failsafe_params
from agent.autopilot.link import MavlinkLink
from agent.geo import Geofence, GeoFrame, Ring

log = logging.getLogger(__name__)

m2 = mavlink2
FENCE = m2.MAV_MISSION_TYPE_FENCE
INCLUSION = m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXCLUSION = m2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
FINDING_NAME = "autopilot fence"


def mission_result_name(result: int) -> str:
    entry = m2.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"


class FenceError(AutopilotError):
    """The fence exchange did not complete."""


class FenceRefusedError(FenceError):
    """The autopilot answered with a MISSION_ACK other than MAV_MISSION_ACCEPTED."""

    def __init__(self, what: str, result: int) -> None:
        self.result = result
        super().__init__(f"{what}: refused with {mission_result_name(result)}")

    @property
    def result_name(self) -> str:
        return mission_result_name(self.result)


class FenceTimeoutError(FenceError):
    """No answer after every re-send."""


# ---- the pure part --------------------------------------------------------------------------


@dataclass(frozen=True)
class FenceItem:
    """One polygon vertex of an autopilot's fence: the command (inclusion or exclusion), its
    polygon's vertex count (param1), and the position in degrees x 1e7."""

    command: int
    vertex_count: int
    lat_e7: int
    lon_e7: int

    def describe(self) -> str:
        kind = {INCLUSION: "inclusion", EXCLUSION: "exclusion"}.get(self.command, f"command {self.command}")
        return f"{kind} vertex of {self.vertex_count} at ({self.lat_e7 / 1e7:.7f}, {self.lon_e7 / 1e7:.7f})"


def polygon_items(command: int, ring_m: Ring, geo: GeoFrame) -> list[FenceItem]:
    """The items of one polygon (field metres) in WGS84."""
    out = []
    for x_m, y_m in ring_m:
        lat, lon = (float(v) for v in geo.field_to_wgs84(x_m, y_m))
        out.append(FenceItem(command, len(ring_m), round(lat * 1e7), round(lon * 1e7)))
    return out


KEEP_OUT_SLACK_M = 0.5  # beyond the autopilot's own fence margin: the agent's paths may touch its zones' edges
FENCE_MARGIN_PARAM = "FENCE_MARGIN"  # ArduPilot: how far from a fence its avoidance stops the vehicle


def keep_out_m(fence_margin_m: float | None) -> float:
    """How far the autopilot's fence must lie beyond the agent's, so that its avoidance (which
    stops the vehicle ``FENCE_MARGIN`` short of a fence) never stops it short of a waypoint
    the agent's own fence admits: the margin plus a little (0 where the autopilot has none)."""
    if fence_margin_m is None or not math.isfinite(fence_margin_m) or fence_margin_m <= 0:
        return 0.0
    return float(fence_margin_m) + KEEP_OUT_SLACK_M


def fence_items(fence: Geofence, geo: GeoFrame, *, keep_out_m: float = 0.0) -> list[FenceItem]:
    """The autopilot's fence for ``fence``: the inclusion polygon (grown by the margin, mitred,
    counter-clockwise) and then each no-fly zone, converted with ``geo``. ``keep_out_m`` lies the
    autopilot's fence that far beyond the agent's: the inclusion grown by it, each zone shrunk
    by it (a zone too thin to shrink is given as it is)."""
    import shapely

    inclusion = fence.inclusion_polygon_m()
    if keep_out_m > 0:
        grown = shapely.geometry.polygon.orient(shapely.Polygon(inclusion).buffer(keep_out_m, join_style="mitre"), 1.0)
        inclusion = tuple((float(x), float(y)) for x, y in list(grown.exterior.coords)[:-1])
    items = polygon_items(INCLUSION, inclusion, geo)
    for ring in fence.exclusions_xy_m:
        if keep_out_m > 0:
            core = shapely.Polygon(ring).buffer(0).buffer(-keep_out_m, join_style="mitre")
            if isinstance(core, shapely.Polygon) and not core.is_empty and core.area > 0.01:
                ring = tuple((float(x), float(y)) for x, y in list(core.exterior.coords)[:-1])
        items += polygon_items(EXCLUSION, ring, geo)
    return items


def item_from_message(msg: MAVLinkMessage) -> FenceItem:
    """A MISSION_ITEM_INT (or MISSION_ITEM, degrees as floats) as a ``FenceItem``."""
    if msg.get_type() == "MISSION_ITEM":
        lat_e7, lon_e7 = round(float(msg.x) * 1e7), round(float(msg.y) * 1e7)
    else:
        lat_e7, lon_e7 = int(msg.x), int(msg.y)
    return FenceItem(int(msg.command), round(float(msg.param1)), lat_e7, lon_e7)


def compare_items(sent: Sequence[FenceItem], read: Sequence[FenceItem]) -> str | None:
    """None when the fence read back is the one sent (commands, vertex counts, positions to the
    1e-7 degree), else the first difference."""
    if len(sent) != len(read):
        return f"{len(read)} items read back, {len(sent)} sent"
    for k, (a, b) in enumerate(zip(sent, read)):
        if a != b:
            return f"item {k}: sent {a.describe()}, read back {b.describe()}"
    return None


def polygons(items: Sequence[FenceItem]) -> list[tuple[int, int]]:
    """The polygons of a fence as (command, vertex count), each a run of ``vertex_count`` items."""
    out, at = [], 0
    while at < len(items):
        out.append((items[at].command, items[at].vertex_count))
        at += max(1, items[at].vertex_count)
    return out


def describe_items(items: Sequence[FenceItem]) -> str:
    """``8 items: inclusion of 5 vertices, 1 exclusion``."""
    shapes = polygons(items)
    inclusions = [n for c, n in shapes if c == INCLUSION]
    exclusions = sum(1 for c, _ in shapes if c == EXCLUSION)
    inc = f"inclusion of {inclusions[0]} vertices" if len(inclusions) == 1 else f"{len(inclusions)} inclusions"
    return f"{len(items)} items: {inc}, {exclusions} exclusion{'s' if exclusions != 1 else ''}"


@dataclass(frozen=True)
class FenceOutcome:
    """What became of the agent's fence on the autopilot: ``refused`` (the autopilot's answer,
    None: accepted), ``read_back`` (True: equal, False: ``differs`` says how, None: not read back,
    ``why_not_read`` says why), and whether the autopilot's fence is ``enabled`` with an action
    (``params``: the parameters it was judged by)."""

    items: int
    summary: str
    refused: str | None
    read_back: bool | None
    differs: str | None
    enabled: bool
    params: str
    why_not_read: str | None = None

    @property
    def ok(self) -> bool:
        return self.refused is None and self.read_back is True and self.enabled

    def finding(self) -> FailsafeFinding:
        if self.refused is not None:
            upload = f"upload refused ({self.refused})"
        else:
            upload = f"uploaded {self.summary}"
            if self.read_back is True:
                upload += ", read back equal"
            elif self.read_back is False:
                upload += f", read back different ({self.differs})"
            else:
                upload += f", not read back ({self.why_not_read})"
        enabled = "enabled" if self.enabled else "not enabled"
        return FailsafeFinding(FINDING_NAME, self.ok, f"{upload}; {enabled}: {self.params}")


async def fence_finding(
    items: Sequence[FenceItem],
    *,
    upload: Callable[[], Awaitable[None]],
    download: Callable[[], Awaitable[list[FenceItem]]] | None,
    read_param: Callable[[str], Awaitable[float | None]],
    flavour_name: str,
    why_not_read: str = "",
) -> FailsafeFinding:
    """Upload ``items``, read them back (``download``; None: the backend cannot, ``why_not_read``
    says why) and compare, read the autopilot's fence parameters: the finding. A refusal or a
    timeout (``FenceError``) is reported in the finding, not raised."""
    refused = differs = why_not = None
    read_back: bool | None = None
    try:
        await upload()
    except FenceError as exc:
        refused = str(exc)
    if refused is None:
        if download is None:
            why_not = why_not_read
        else:
            try:
                differs = compare_items(items, await download())
                read_back = differs is None
            except FenceError as exc:
                why_not = str(exc)
    values = await read_failsafe_params(read_param, flavour_name, fence_params_to_read(flavour_name))
    enabled, params = judge_fence(flavour_name, values)
    outcome = FenceOutcome(len(items), describe_items(items), refused, read_back, differs, enabled, params, why_not)
    return outcome.finding()


def not_applicable(why: str) -> FailsafeFinding:
    """The finding of a backend with no autopilot fence of its own."""
    return FailsafeFinding(FINDING_NAME, True, f"not applicable: {why}")


# ---- the exchange ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Tries:
    """How long to wait for each answer and how often to send again (``MavlinkOptions``)."""

    timeout_s: float = 1.0
    retries: int = 3
    deadline_s: float = 30.0


class _Inbox:
    """The fence-protocol messages from ``target`` to us (or to everyone), queued as they come."""

    TYPES = frozenset({"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT",
                       "MISSION_ITEM"})  # fmt: skip

    def __init__(self, link: MavlinkLink, target: Target) -> None:
        self.queue: asyncio.Queue[MAVLinkMessage] = asyncio.Queue()
        me = (link.codec.system_id, link.codec.component_id)

        def keep(msg: MAVLinkMessage) -> None:
            if (
                msg.get_type() in self.TYPES
                and getattr(msg, "mission_type", 0) == FENCE
                and msg.get_srcSystem() == target.system_id
                and getattr(msg, "target_system", 0) in (0, me[0])
                and getattr(msg, "target_component", 0) in (0, me[1])
            ):
                self.queue.put_nowait(msg)

        self.remove = link.add_listener(keep)

    async def get(self, timeout_s: float) -> MAVLinkMessage | None:
        try:
            async with asyncio.timeout(timeout_s):
                return await self.queue.get()
        except TimeoutError:
            return None


class _Resender:
    """Sends a message and sends it again each time the wait for its answer runs out: the wait
    doubling from the link's round trip, at most ``retries`` times, within ``deadline_s``."""

    def __init__(self, link: MavlinkLink, tries: Tries) -> None:
        self.link, self.tries = link, tries

    def start(self, make: Callable[[], MAVLinkMessage]) -> None:
        self.make = make
        self.attempt = 0
        self.waited_s = 0.0
        self.first_wait_s = self.link.round_trip.wait_s(self.tries.timeout_s)
        self.link.send(make())

    def wait_s(self) -> float:
        return max(0.0, min(self.first_wait_s * 2.0**self.attempt, self.tries.deadline_s - self.waited_s))

    def again(self, waited_s: float) -> bool:
        """After a wait of ``waited_s`` with no answer: send again (True) or give up (False)."""
        self.waited_s += waited_s
        if self.attempt >= self.tries.retries or self.waited_s >= self.tries.deadline_s:
            return False
        self.attempt += 1
        self.link.send(self.make())
        return True


async def _answer(inbox: _Inbox, r: _Resender, link: MavlinkLink, target: Target, what: str) -> MAVLinkMessage:
    """The autopilot's next message, the last send repeated on each silence as ``r`` allows;
    ``FenceTimeoutError`` once it allows no more."""
    while True:
        wait_s = r.wait_s()
        msg = await inbox.get(wait_s)
        if msg is not None:
            return msg
        if not r.again(wait_s):
            raise _gave_up(link, target, what, r)


def _gave_up(link: MavlinkLink, target: Target, what: str, r: _Resender) -> FenceTimeoutError:
    return FenceTimeoutError(
        f"{what}: no answer from system {target.system_id} after {r.attempt + 1} tries in {r.waited_s:.3g} s"
        f" ({link.round_trip.describe()}).{silence_hint(link)}"
    )


async def upload_fence(link: MavlinkLink, target: Target, items: Sequence[FenceItem], tries: Tries = Tries()) -> None:
    """Upload ``items`` as the autopilot's fence (replacing the one it holds); returns once the
    autopilot has accepted it. ``FenceRefusedError``: its MISSION_ACK refused it;
    ``FenceTimeoutError``: it stopped answering."""
    mav = link.mav
    inbox = _Inbox(link, target)
    r = _Resender(link, tries)
    sent_last = False  # the last item has been sent: the next answer should be the ACK

    def item(seq: int) -> Callable[[], MAVLinkMessage]:
        i = items[seq]
        return lambda: mav.mission_item_int_encode(
            target.system_id, target.component_id, seq, m2.MAV_FRAME_GLOBAL, i.command, 0, 0,
            float(i.vertex_count), 0.0, 0.0, 0.0, i.lat_e7, i.lon_e7, 0.0, FENCE,
        )  # fmt: skip

    what = f"fence upload of {len(items)} items"
    try:
        r.start(lambda: mav.mission_count_encode(target.system_id, target.component_id, len(items), FENCE))
        while True:
            msg = await _answer(inbox, r, link, target, what)
            kind = msg.get_type()
            if kind == "MISSION_ACK":
                if msg.type != m2.MAV_MISSION_ACCEPTED:
                    raise FenceRefusedError(what, int(msg.type))
                if sent_last or not items:
                    return
                log.info("%s: an early MISSION_ACK (accepted) ignored", what)
            elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                seq = int(msg.seq)
                if not 0 <= seq < len(items):
                    raise FenceError(f"{what}: the autopilot asked for item {seq}")
                r.start(item(seq))
                sent_last = sent_last or seq == len(items) - 1
    finally:
        inbox.remove()


async def download_fence(link: MavlinkLink, target: Target, tries: Tries = Tries()) -> list[FenceItem]:
    """The fence the autopilot holds, item by item, acknowledged at the end."""
    mav = link.mav
    inbox = _Inbox(link, target)
    r = _Resender(link, tries)

    async def ask(
        make: Callable[[], MAVLinkMessage], wanted: Callable[[MAVLinkMessage], bool], what: str
    ) -> MAVLinkMessage:
        r.start(make)
        while True:
            msg = await _answer(inbox, r, link, target, what)
            if msg.get_type() == "MISSION_ACK" and msg.type != m2.MAV_MISSION_ACCEPTED:
                raise FenceRefusedError(what, int(msg.type))
            if wanted(msg):
                return msg

    try:
        count = await ask(
            lambda: mav.mission_request_list_encode(target.system_id, target.component_id, FENCE),
            lambda m: m.get_type() == "MISSION_COUNT",
            "fence read-back (MISSION_REQUEST_LIST)",
        )
        out = []
        for seq in range(int(count.count)):
            msg = await ask(
                lambda seq=seq: mav.mission_request_int_encode(target.system_id, target.component_id, seq, FENCE),  # type: ignore[misc]
                lambda m, seq=seq: m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(m.seq) == seq,  # type: ignore[misc]
                f"fence read-back of item {seq} of {count.count}",
            )
            out.append(item_from_message(msg))
        link.send(mav.mission_ack_encode(target.system_id, target.component_id, m2.MAV_MISSION_ACCEPTED, FENCE))
        return out
    finally:
        inbox.remove()
