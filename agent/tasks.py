"""Structured concurrency helpers: every task the agent starts lives under a ``TaskGroup``."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from typing import Any


@contextlib.asynccontextmanager
async def task_scope() -> AsyncIterator[asyncio.TaskGroup]:
    """An ``asyncio.TaskGroup`` that raises a lone failure as itself, not wrapped in an
    ``ExceptionGroup``, so callers keep catching the errors they know (``LinkLostError``...).
    Several failures at once stay a group."""
    try:
        async with asyncio.TaskGroup() as tg:
            yield tg
    except BaseExceptionGroup as group:
        if len(group.exceptions) == 1:
            raise group.exceptions[0] from None
        raise


class Background:
    """The long-lived tasks of one owner (a link's heartbeat, a transport's reader, telemetry
    followers) under one ``TaskGroup``, entered by the first ``start`` and left by ``close``.

    ``close`` cancels what still runs and waits for it; a task that failed before then has
    cancelled the task that started the group, as in any TaskGroup, and ``close`` raises its
    error (a lone one as itself). Start and close from the same task."""

    def __init__(self) -> None:
        self._stack: contextlib.AsyncExitStack | None = None
        self._group: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task[None]] = []

    async def start(self, work: Coroutine[Any, Any, None], *, name: str) -> asyncio.Task[None]:
        if self._group is None:
            self._stack = contextlib.AsyncExitStack()
            self._group = await self._stack.enter_async_context(task_scope())
        task = self._group.create_task(work, name=name)
        self._tasks.append(task)
        return task

    @property
    def running(self) -> bool:
        return any(not t.done() for t in self._tasks)

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        stack, self._stack, self._group, self._tasks = self._stack, None, None, []
        if stack is not None:
            await stack.aclose()
