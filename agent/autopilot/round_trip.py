"""How long to wait for an answer on one link: the command round trip, measured.

The estimator is TCP's (RFC 6298): a smoothed round trip ``srtt_s`` and its mean deviation
``rttvar_s`` from every COMMAND_ACK; the wait before a command is sent again is
``srtt_s + 4 * rttvar_s``, never below the caller's floor nor above ``max_s``. An ACK that comes
after a command was re-sent is timed from the first send (it may answer that one): the estimate
errs long, which a slow router needs, and never short.
"""

from __future__ import annotations

from dataclasses import dataclass

CLOCK_GRANULARITY_S = 0.01


@dataclass
class RoundTrip:
    """The measured command round trip of one link."""

    max_s: float = 10.0
    srtt_s: float | None = None
    rttvar_s: float = 0.0
    samples: int = 0
    longest_s: float = 0.0

    def sample(self, rtt_s: float) -> None:
        """One command's time from its (first) send to its COMMAND_ACK."""
        if not rtt_s >= 0.0:
            return
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = rtt_s, rtt_s / 2.0
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - rtt_s)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * rtt_s
        self.samples += 1
        self.longest_s = max(self.longest_s, rtt_s)

    def wait_s(self, floor_s: float) -> float:
        """How long to wait for an ACK before sending again: at least ``floor_s``."""
        if self.srtt_s is None:
            return floor_s
        rto_s = self.srtt_s + max(CLOCK_GRANULARITY_S, 4.0 * self.rttvar_s)
        return max(floor_s, min(self.max_s, rto_s))

    def describe(self) -> str:
        if self.srtt_s is None:
            return "no command round trip measured yet"
        return (
            f"command round trip {self.srtt_s * 1e3:.0f} ms ± {self.rttvar_s * 1e3:.0f} ms"
            f" (longest {self.longest_s * 1e3:.0f} ms, {self.samples} ACKs)"
        )
