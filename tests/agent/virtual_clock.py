"""An asyncio event loop on a virtual clock, for protocol and failsafe tests without waiting.

``loop.time()`` is virtual: whenever nothing is ready to run, the clock jumps to the next timer
instead of sleeping, so ``asyncio.sleep(30)`` and ``asyncio.timeout(120)`` cost no wall time and
a test's timings are exact. Work in a worker thread (``asyncio.to_thread``) stops the clock: the
loop waits for the thread for real, and the virtual clock stands still meanwhile, so compute
takes no vehicle time and a slow machine flies the same mission as a fast one. A loop with
nothing scheduled and no thread to wait for can never wake: that is a ``Deadlock``.

    run_virtual(main())  # like asyncio.run(main())
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Callable, Coroutine
from concurrent.futures import Executor
from typing import Any, TypeVar, TypeVarTuple, Unpack

T = TypeVar("T")
Ts = TypeVarTuple("Ts")


class Deadlock(RuntimeError):
    """Every task waits, no timer is set and no thread is working: nothing will ever happen."""


class _Selector(selectors.DefaultSelector):
    def __init__(self, loop: VirtualClockLoop) -> None:
        super().__init__()
        self._loop = loop

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        loop = self._loop
        if loop.threads_working:  # wait for the thread for real, the virtual clock standing still
            return super().select(0 if timeout == 0 else None)
        if timeout is None:
            events = super().select(0)
            if not events:
                waiting = "; ".join(_where(t) for t in asyncio.all_tasks(loop)) or "no task"
                raise Deadlock(f"every task is waiting and no timer or worker thread will wake one: {waiting}")
            return events
        if timeout > 0:
            loop.advance(timeout)
        return super().select(0)


def _where(task: asyncio.Task[Any]) -> str:
    frames = task.get_stack(limit=1)
    at = f"{frames[0].f_code.co_filename}:{frames[0].f_lineno}" if frames else "?"
    return f"{task.get_name()} at {at}"


class VirtualClockLoop(asyncio.SelectorEventLoop):
    """``asyncio.SelectorEventLoop`` whose clock is virtual (see the module's doc)."""

    def __init__(self) -> None:
        self._now_s = 0.0
        self.threads_working = 0
        super().__init__(_Selector(self))

    def time(self) -> float:
        return self._now_s

    def advance(self, seconds: float) -> None:
        self._now_s += seconds

    def run_in_executor(
        self, executor: Executor | None, func: Callable[[Unpack[Ts]], T], *args: *Ts
    ) -> asyncio.Future[T]:
        future = super().run_in_executor(executor, func, *args)
        self.threads_working += 1

        def done(_: asyncio.Future[T]) -> None:
            self.threads_working -= 1

        future.add_done_callback(done)
        return future

    async def shutdown_default_executor(self) -> None:
        self.threads_working += 1  # its own thread joins the workers
        try:
            await super().shutdown_default_executor()
        finally:
            self.threads_working -= 1


def run_virtual(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run`` on a ``VirtualClockLoop``."""
    with asyncio.Runner(loop_factory=VirtualClockLoop) as runner:
        return runner.run(main)
