import asyncio

import pytest

from agent.autopilot.base import AutopilotError
from agent.autopilot.inprocess import InProcessAutopilot
from sim.vehicle import KinematicVehicle


def run(coro):
    return asyncio.run(coro)


def test_takeoff_goto_rtl_on_the_simulated_clock():
    async def mission():
        v = KinematicVehicle(start_xy_m=(5.0, 5.0), speed_m_s=2.0, climb_m_s=1.0)
        ap = InProcessAutopilot(v)
        await ap.connect()
        await ap.takeoff(7.0)
        assert await ap.time_s() == pytest.approx(7.0)
        await ap.goto(5.0, 25.0, 7.0, limit_s=60.0)
        s = await ap.state()
        assert (s.x_m, s.y_m, s.alt_m) == (5.0, 25.0, 7.0) and s.armed and s.in_air
        assert s.time_s == pytest.approx(17.0)
        await ap.charge_compute(0.5)
        assert await ap.time_s() == pytest.approx(17.5)
        await ap.return_to_launch()
        s = await ap.state()
        assert (s.x_m, s.y_m, s.alt_m) == (5.0, 5.0, 0.0) and not s.armed
        assert s.time_s == pytest.approx(17.5 + 10.0 + 7.0)
        await ap.close()

    run(mission())


def test_commands_are_refused_before_connect_and_takeoff():
    async def mission():
        ap = InProcessAutopilot(KinematicVehicle(start_xy_m=(0, 0)))
        with pytest.raises(AutopilotError, match="connect"):
            await ap.takeoff(7.0)
        await ap.connect()
        with pytest.raises(AutopilotError, match="not armed"):
            await ap.goto(1.0, 1.0, 7.0, limit_s=60.0)
        with pytest.raises(AutopilotError, match="> 0"):
            await ap.takeoff(0.0)

    run(mission())
