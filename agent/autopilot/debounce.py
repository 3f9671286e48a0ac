"""Flight mode and arming from HEARTBEATs, debounced (no I/O).

A change the agent did not ask for is believed once two HEARTBEATs in a row show it: a pilot's
switch shows in every HEARTBEAT from then on (the agent believes it one HEARTBEAT later, ~1 s,
and the autopilot ignores the agent's position targets outside its mode meanwhile), while a
spoofed HEARTBEAT between the autopilot's own is never repeated and is dropped as a flap. A
change the agent commanded and the autopilot accepted (``expect``) is believed at once.
``latest`` is the last HEARTBEAT as it came: a command that would change the mode by itself is
sent only while that, too, shows the agent's mode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

ModeWord = tuple[int, bool]  # (custom_mode, armed)
FLAPS_KEPT = 8


@dataclass
class ModeDebounce:
    """``believed`` is the (custom_mode, armed) the agent acts on; ``flaps`` counts the changes
    that one HEARTBEAT showed and the next did not confirm (the first ``FLAPS_KEPT`` of them in
    ``flapped``)."""

    believed: ModeWord | None = None
    flaps: int = 0
    flapped: list[ModeWord] = field(default_factory=list)  # the words shown once and dropped
    latest: ModeWord | None = None  # what the last HEARTBEAT showed, believed or not
    _candidate: ModeWord | None = None
    _expected: set[ModeWord] = field(default_factory=set)

    def expect(self, custom_mode: int | None = None, armed: bool | None = None) -> None:
        """The agent asked for this mode (and/or arming state) and the autopilot accepted: the
        next HEARTBEAT that shows it is believed at once."""
        mode = custom_mode if custom_mode is not None else (self.believed[0] if self.believed else None)
        arm = armed if armed is not None else (self.believed[1] if self.believed else None)
        if mode is not None and arm is not None:
            self._expected.add((mode, arm))

    def heartbeat(self, custom_mode: int, armed: bool) -> ModeWord:
        """Fold one HEARTBEAT in; returns what is believed now."""
        word = (custom_mode, armed)
        self.latest = word
        if self.believed is None or word == self.believed:
            if self._candidate is not None and self._candidate != word:
                self._flap(self._candidate)  # shown once, then not again
            self.believed, self._candidate = word, None
        elif word in self._expected or word == self._candidate:
            self.believed, self._candidate = word, None
            self._expected.clear()
        else:
            if self._candidate is not None:
                self._flap(self._candidate)
            self._candidate = word
        return self.believed

    def _flap(self, word: ModeWord) -> None:
        self.flaps += 1
        if len(self.flapped) < FLAPS_KEPT:
            self.flapped.append(word)
