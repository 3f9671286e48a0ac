"""How the process asks a mission in flight to end: SIGTERM (systemd, docker) and SIGINT (Ctrl-C).

The first signal ends the mission the way its own end does (return to launch or land, per
``autopilot.end_action``), waits for touchdown up to a bound and lets the summary be written;
a second signal skips the wait (once the return is commanded). ``EndRequest`` is the plain
object the mission driver watches; ``ending_on_signals`` connects it to the signals for the
lifetime of a running loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
from collections.abc import Iterator, Sequence

INTERRUPT_WAIT_S = 300.0  # wall-clock seconds an interrupted mission waits for touchdown
ENDING_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class EndRequest:
    """``first`` is set by the first request (with ``reason``), ``second`` by any later one."""

    def __init__(self) -> None:
        self.first = asyncio.Event()
        self.second = asyncio.Event()
        self.reason: str | None = None
        self.count = 0

    def request(self, reason: str) -> None:
        self.count += 1
        if self.reason is None:
            self.reason = reason
            self.first.set()
        else:
            self.second.set()

    @property
    def exit_code(self) -> int | None:
        """The shell's code for the first signal (128 + its number), None if none came."""
        for sig in ENDING_SIGNALS:
            if self.reason == sig.name:
                return 128 + int(sig)
        return None


@contextlib.contextmanager
def ending_on_signals(request: EndRequest, signals: Sequence[signal.Signals] = ENDING_SIGNALS) -> Iterator[None]:
    """While inside, each of ``signals`` calls ``request.request(<its name>)`` instead of its
    default action. Signals reach only the main thread: elsewhere (a loop in a worker thread)
    this installs nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    loop = asyncio.get_running_loop()
    for sig in signals:
        loop.add_signal_handler(sig, request.request, sig.name)
    try:
        yield
    finally:
        for sig in signals:
            loop.remove_signal_handler(sig)


@contextlib.contextmanager
def deferred_signals(request: EndRequest, signals: Sequence[signal.Signals] = ENDING_SIGNALS) -> Iterator[None]:
    """While inside (no loop running: the summary and the plots being written), each of
    ``signals`` is recorded in ``request`` and otherwise waits: the run directory is finished
    first. Main thread only; elsewhere this installs nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in signals}
    for sig in signals:
        signal.signal(sig, lambda signum, _frame: request.request(signal.Signals(signum).name))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
