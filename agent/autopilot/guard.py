"""The gate every MAVLink message passes before the backend believes it: from the autopilot it
flies (others are counted as foreign), and plausible (``agent.autopilot.plausibility``). No I/O:
the caller gives the local clock."""

from __future__ import annotations

from collections import Counter
from typing import Any

from agent.autopilot.codec import MAVLinkMessage
from agent.autopilot.plausibility import Fix, PlausibilityFilter, PlausibilityLimits
from agent.autopilot.telemetry import CLOCK_SOURCES  # the messages that set the clock are the ones it tests


class TelemetryGuard:
    """``admit(msg, now_s)``: whether the backend may fold ``msg`` in. ``counts()`` is what was
    kept out, for the summary."""

    def __init__(self, limits: PlausibilityLimits | None = None) -> None:
        self.filter = PlausibilityFilter(limits if limits is not None else PlausibilityLimits())
        self.foreign: Counter[str] = Counter()  # by message type, from any other system or component
        self.foreign_systems: set[tuple[int, int]] = set()
        self.mode_flaps = 0  # set by the backend from its debounced modes
        self.clock_sources = CLOCK_SOURCES  # the messages that set the clock are the ones it tests

    def foreign_message(self, msg: MAVLinkMessage) -> None:
        self.foreign[msg.get_type()] += 1
        if msg.get_type() == "HEARTBEAT":
            self.foreign_systems.add((msg.get_srcSystem(), msg.get_srcComponent()))

    def admit(self, msg: MAVLinkMessage, now_s: float) -> bool:
        mtype = msg.get_type()
        if mtype == "GLOBAL_POSITION_INT":
            fix = Fix(int(msg.time_boot_ms), msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0)
            return self.filter.position(fix, now_s) is None
        if mtype in self.clock_sources:
            return self.filter.clock(int(msg.time_boot_ms), now_s) is None
        return True

    def sustained(self, now_s: float) -> bool:
        return self.filter.sustained(now_s)

    def counts(self) -> dict[str, Any]:
        """Messages kept out: implausible ones by reason, foreign ones, mode flaps debounced."""
        return {
            "implausible_dropped": self.filter.total_rejected,
            "implausible_by_reason": dict(sorted(self.filter.rejected.items())),
            "foreign_messages": sum(self.foreign.values()),
            "foreign_heartbeats": self.foreign["HEARTBEAT"],
            "foreign_systems": sorted(f"{s}/{c}" for s, c in self.foreign_systems),
            "mode_flaps_debounced": self.mode_flaps,
        }
