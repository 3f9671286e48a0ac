"""Structured concurrency helpers: every task the agent starts lives under a ``TaskGroup``."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator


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
