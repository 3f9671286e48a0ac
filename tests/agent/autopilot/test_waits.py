"""The backends' shared wait loop and waypoint fence check."""

from __future__ import annotations

import asyncio

import pytest

from agent.autopilot.base import AutopilotError, LinkLostError, PilotOverrideError
from agent.autopilot.waits import wait_until


def wait(done, changed, **kw):
    kw.setdefault("timeout_s", 1.0)
    kw.setdefault("link_ok", lambda: True)
    return wait_until(
        done, changed, what="test wait", heartbeat_timeout_s=3.0, describe=lambda: "mode GUIDED, armed True", **kw
    )


def test_returns_when_telemetry_makes_it_done() -> None:
    async def run() -> float:
        changed, state = asyncio.Event(), {"alt": 0.0}

        async def climb() -> None:
            for alt in (2.0, 5.0, 7.0):
                await asyncio.sleep(0.01)
                state["alt"] = alt
                changed.set()

        loop = asyncio.get_running_loop()
        t0 = loop.time()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(climb())
            await wait(lambda: state["alt"] >= 7.0, changed)
        return loop.time() - t0

    assert asyncio.run(run()) < 0.2  # woken by the events, not by the 0.25 s poll


def test_timeout_names_what_and_the_vehicle_state() -> None:
    with pytest.raises(AutopilotError, match=r"test wait: not done after 0.05 s \(mode GUIDED, armed True\)"):
        asyncio.run(wait(lambda: False, asyncio.Event(), timeout_s=0.05))


def test_link_loss_and_check_raise_at_once() -> None:
    with pytest.raises(LinkLostError, match="no heartbeat from the autopilot for over 3 s"):
        asyncio.run(wait(lambda: False, asyncio.Event(), link_ok=lambda: False))

    def pilot() -> None:
        raise PilotOverrideError("left GUIDED")

    with pytest.raises(PilotOverrideError, match="left GUIDED"):
        asyncio.run(wait(lambda: False, asyncio.Event(), check=pilot))
