"""The agent's TaskGroups: a lone failure raised as itself, long-lived tasks closed with their owner."""

from __future__ import annotations

import asyncio

import pytest
from virtual_clock import run_virtual

from agent.tasks import Background, task_scope


def test_task_scope_raises_a_lone_failure_as_itself() -> None:
    async def fails() -> None:
        await asyncio.sleep(1.0)
        raise KeyError("gone")

    async def main() -> None:
        async with task_scope() as tg:
            tg.create_task(fails())
            tg.create_task(asyncio.sleep(10.0))  # cancelled when the other fails

    with pytest.raises(KeyError, match="gone"):
        run_virtual(main())


def test_background_tasks_run_until_close_and_a_failure_is_raised_there() -> None:
    ticks: list[float] = []

    async def tick() -> None:
        while True:
            ticks.append(asyncio.get_running_loop().time())
            await asyncio.sleep(1.0)

    async def closes_cleanly() -> bool:
        background = Background()
        await background.start(tick(), name="tick")
        await asyncio.sleep(3.5)
        assert background.running
        await background.close()
        return background.running

    assert run_virtual(closes_cleanly()) is False and ticks == [0.0, 1.0, 2.0, 3.0]

    async def breaks() -> None:
        await asyncio.sleep(2.0)
        raise OSError("reader died")

    async def owner() -> None:
        background = Background()
        await background.start(breaks(), name="reader")
        try:
            await asyncio.sleep(10.0)  # cancelled when the reader dies
        finally:
            await background.close()

    with pytest.raises(OSError, match="reader died"):
        run_virtual(owner())
