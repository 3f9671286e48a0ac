"""The mission machine's transitions, table by table: events in, commands out, no I/O, no clock.

A "world" here is a list of events written by hand (or drawn at random) and fed to ``advance``;
frames are folded with the real ``update`` so that the map's observation count is real, while
thinking is replaced by fixed decisions.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agent.autopilot.base import VehicleState
from agent.camera.frame import Footprint, Frame
from agent.compute.map_state import MapState, update
from agent.compute.refit import adopt_refit
from agent.compute.think import Thought
from agent.config import parse_mission
from agent.mission.events import (
    Abandon,
    Announce,
    Capture,
    CatchUp,
    ChargeCompute,
    Charged,
    Command,
    Compute,
    Computed,
    Ended,
    Event,
    FoldedFrame,
    FrameTaken,
    Goto,
    LegDone,
    Passing,
    PendingFrame,
    Record,
    Refit,
    RefitReady,
    Started,
    Stop,
    Target,
)
from agent.mission.settings import FlightSettings
from agent.mission.step import IN_PASSING_NOTE, MissionState, advance
from agent.stop_reason import StopReason
from sim.world import build_world

MISSION = {
    "name": "machine",
    "seed": 1,
    "budget_s": 300.0,
    "field": {"synthetic": {"seed": 1, "size_m": [30.0, 30.0], "n_patches": 5, "patch_radius_m": 2.0}},
    "gp": {"grid_cells": 32},
    "camera": {"cells_per_side": 1},
}


def setup(**overrides):
    mission = parse_mission({**MISSION, **overrides})
    world = build_world(mission)
    flight = FlightSettings.from_mission(mission, world.area)
    return MissionState.initial(MapState.initial(world.area, flight.compute), flight.step), flight.step


def frame(x: float, y: float, *, alt_m: float = 7.0) -> Frame:
    image = np.zeros((24, 24, 3), dtype=np.uint8)
    image[:12, :12, 0] = 255  # a weed patch in one corner
    return Frame(image, Footprint(x, y, 4.0, alt_m=alt_m), time_s=0.0)


def fold(cmd: Compute) -> tuple:
    state, folded = cmd.state, []
    for f in cmd.frames:
        state, xy, weed, cells = update(state, f.frame, cells_per_side=f.cells_per_side, finds_weed=f.finds_weed)
        folded.append(FoldedFrame(f.frame.footprint, f.here_m, xy, weed, f.in_passing, cells))
    return state, tuple(folded)


def answer(cmd: Compute, *, target: Target | None, think_s: float = 0.5, gp_s: float = 0.1) -> Computed:
    """What the worker would say: the frames folded for real, a fixed decision."""
    state, folded = fold(cmd)
    if cmd.kind == "fold":
        return Computed("fold", state, folded, gp_s)
    thought = Thought(state, None, None, refit_s=0.0, representation_s=think_s / 2, planning_s=think_s / 2)
    return Computed(cmd.kind, state, folded, gp_s, thought, target, StopReason.MAP_COMPLETE)


def kinds(commands: list[Command]) -> list[str]:
    return [type(c).__name__ for c in commands]


def one(commands: list[Command], kind: type):
    found = [c for c in commands if isinstance(c, kind)]
    assert len(found) == 1, commands
    return found[0]


AIR = VehicleState(x_m=20.0, y_m=20.0, alt_m=7.0, time_s=0.0, armed=True, in_air=True, mode="LOITER", in_control=False)


def start(state, settings, *, t0_s: float = 10.0):
    state, cmds = advance(state, Started((5.0, 5.0), t0_s), t0_s + 7.0, settings)
    assert kinds(cmds) == ["Capture"] and state.t0_s == t0_s
    return state


FIRST_TARGET = Target((15.0, 15.0))


def fold_then_plan(state, settings, taken: FrameTaken, now_s: float, *, target, think_s: float = 0.5):
    """A frame taken while refits run on the loop: it is folded first (``fold``), then the plan
    thinks on the map that holds it; returns the state and the plan's and its answer's commands."""
    state, cmds = advance(state, taken, now_s, settings)
    folding = one(cmds, Compute)
    assert folding.kind == "fold" and len(folding.frames) == 1
    state, cmds = advance(state, answer(folding, target=None), now_s, settings)
    plan = one(cmds, Compute)
    assert plan.kind == "plan" and plan.frames == () and plan.state is state.map
    state, more = advance(state, answer(plan, target=target, think_s=think_s, gp_s=0.0), now_s, settings)
    return state, plan, more


def first_step(state, settings, target=FIRST_TARGET):
    """Started → frame → fold → plan → charge → record and fly; returns the state in flight and
    the commands the charge gave."""
    state = start(state, settings)
    state, plan, cmds = fold_then_plan(state, settings, FrameTaken(frame(5.0, 5.0), (5.0, 5.0)), 17.0, target=target)
    assert plan.here_m == (5.0, 5.0)
    assert kinds(cmds) == ["ChargeCompute"]
    assert one(cmds, ChargeCompute).seconds == pytest.approx(0.1 + 0.5)
    state, cmds = advance(state, Charged((5.0, 5.0), 90.0), 17.6, settings)
    return state, cmds


# -- serial ---------------------------------------------------------------------------------------


def test_serial_step_by_step() -> None:
    state, settings = setup()
    state, cmds = first_step(state, settings)
    assert kinds(cmds) == ["Record", "Goto"]
    record = one(cmds, Record)
    assert record.metrics.step == 0 and record.metrics.n_observations == 1
    assert record.metrics.charged_compute_s == pytest.approx(0.6) and record.next_waypoint_m == (15.0, 15.0)
    assert record.metrics.budget_used_s == pytest.approx(7.6)
    assert state.phase == "fly"
    state, cmds = advance(state, LegDone(7.1, 14.1, True, True, (15.0, 15.0)), 24.7, settings)
    assert kinds(cmds) == ["Capture"] and state.at_m == (15.0, 15.0)
    taken = FrameTaken(frame(15.0, 15.0), (15.02, 14.99))
    state, plan, cmds = fold_then_plan(state, settings, taken, 24.7, target=None)
    assert plan.here_m == (15.0, 15.0)  # from the waypoint arrived at, not telemetry's noise
    state, cmds = advance(state, Charged((15.0, 15.0), 88.0), 25.3, settings)
    assert kinds(cmds) == ["Record", "Stop"]
    assert one(cmds, Stop).reason is StopReason.MAP_COMPLETE and one(cmds, Record).metrics.travel_s == 7.1
    assert state.phase == "done" and state.map.gp.n == 2
    assert advance(state, Charged((0.0, 0.0), 1.0), 30.0, settings) == (state, [])


@pytest.mark.parametrize(
    ("now_s", "battery_pct", "overrides", "reason"),
    [
        (400.0, 90.0, {}, "budget"),  # 390 s of a 300 s budget
        (300.0, 90.0, {}, "return reserve"),  # 10 s left: not enough to fly there and back
        (20.0, 10.0, {}, "battery reserve"),
        (20.0, 90.0, {"stop_when": {"mean_variance_below": 10.0}}, "map certain"),
        (20.0, 90.0, {}, None),
    ],
)
def test_what_ends_a_mission_before_a_leg(now_s, battery_pct, overrides, reason) -> None:
    state, settings = setup(**overrides)
    state = start(state, settings)
    taken = FrameTaken(frame(5.0, 5.0), (5.0, 5.0))
    state, _, cmds = fold_then_plan(state, settings, taken, 17.0, target=Target((25.0, 25.0)))
    state, cmds = advance(state, Charged((5.0, 5.0), battery_pct), now_s, settings)
    if reason is None:
        assert kinds(cmds) == ["Record", "Goto"]
        return
    expected = ["Announce", "Record", "Stop"] if reason == "battery reserve" else ["Record", "Stop"]
    assert kinds(cmds) == expected and one(cmds, Stop).reason == reason
    assert one(cmds, Record).next_waypoint_m is None


def test_a_skipped_frame_is_a_step_without_observations() -> None:
    state, settings = setup()
    state = start(state, settings)
    state, cmds = advance(state, FrameTaken(None, (5.0, 5.0), why="timeout"), 17.0, settings)
    plan = one(cmds, Compute)
    assert plan.frames == ()
    state, cmds = advance(state, answer(plan, target=Target((9.0, 9.0))), 17.0, settings)
    state, cmds = advance(state, Charged((5.0, 5.0), None), 17.5, settings)
    record = one(cmds, Record)
    assert record.frame_skipped and record.observations is None and state.frames == 0


def test_a_blocked_waypoint_takes_its_ground_off_the_plan() -> None:
    state, settings = setup()
    state, _ = first_step(state, settings, target=Target((15.0, 15.0)))
    state, cmds = advance(
        state, LegDone(0.0, 0.0, False, False, (5.0, 5.0), "waypoint blocked", "fence"), 18.0, settings
    )
    plan = one(cmds, Compute)  # no frame: nothing moved; plan again at once
    assert plan.kind == "plan" and plan.frames == ()
    assert not plan.area.contains(np.array([[15.0, 15.0]]))[0] and settings.area.contains(np.array([[15.0, 15.0]]))[0]
    state, cmds = advance(state, answer(plan, target=Target((5.0, 20.0))), 18.0, settings)
    state, cmds = advance(state, Charged((5.0, 5.0), None), 18.5, settings)
    assert one(cmds, Record).note == "waypoint blocked"


# -- overlapped -----------------------------------------------------------------------------------


def test_overlapped_thinks_ahead_and_charges_what_outlasts_the_flight() -> None:
    state, settings = setup(accounting="overlapped")
    state, cmds = first_step(state, settings)
    assert kinds(cmds) == ["Record", "Goto", "Compute"]
    ahead = one(cmds, Compute)
    assert ahead.kind == "ahead" and ahead.here_m == (15.0, 15.0) and ahead.pending is not None
    state, cmds = advance(state, answer(ahead, target=Target((25.0, 5.0)), think_s=9.0), 20.0, settings)
    assert cmds == []  # the decision waits for the leg
    state, cmds = advance(state, LegDone(7.0, 14.1, True, True, (15.0, 15.0)), 24.6, settings)
    assert kinds(cmds) == ["Capture"]
    state, cmds = advance(state, FrameTaken(frame(15.0, 15.0), (15.0, 15.0)), 24.6, settings)
    folding = one(cmds, Compute)
    assert folding.kind == "fold" and len(folding.frames) == 1
    state, cmds = advance(state, answer(folding, target=None, gp_s=0.2), 24.6, settings)
    # The fold (0.2 s) and what the 9 s of thinking outlasted the 7 s leg.
    assert one(cmds, ChargeCompute).seconds == pytest.approx(0.2 + 0.1 + 9.0 - 7.0)
    state, cmds = advance(state, Charged((15.0, 15.0), 80.0), 26.9, settings)
    assert kinds(cmds) == ["Record", "Goto", "Compute"] and one(cmds, Goto).target.xy_m == (25.0, 5.0)


def test_overlapped_with_the_pilot_in_charge_loses_no_frame() -> None:
    """The pilot takes the vehicle while the next leg is being thought about: the frames taken in
    passing wait for the compute, are folded after it, and the plan starts from where the vehicle
    was handed back."""
    state, settings = setup(accounting="overlapped")
    state, cmds = first_step(state, settings)
    ahead = one(cmds, Compute)
    state, cmds = advance(state, Passing(AIR), 19.0, settings)
    assert kinds(cmds) == ["Capture"] and one(cmds, Capture).in_passing
    state, cmds = advance(state, Passing(AIR), 19.1, settings)
    assert cmds == []  # one capture at a time
    state, cmds = advance(state, FrameTaken(frame(20.0, 20.0), (20.0, 20.0), in_passing=True), 19.2, settings)
    assert cmds == []  # the compute is busy
    state, cmds = advance(state, Passing(replace(AIR, x_m=21.0)), 19.3, settings)
    assert cmds == []  # not a footprint away from the last frame
    state, cmds = advance(state, answer(ahead, target=Target((25.0, 5.0))), 19.5, settings)
    folding = one(cmds, Compute)
    assert folding.kind == "fold" and len(folding.frames) == 1 and folding.frames[0].in_passing
    state, cmds = advance(state, answer(folding, target=None), 19.6, settings)
    record = one(cmds, Record)
    assert record.note == IN_PASSING_NOTE and record.metrics.n_observations == 2
    state, cmds = advance(
        state, LegDone(30.0, 17.0, True, False, (20.0, 20.0), "resumed after pilot override"), 40.0, settings
    )
    assert kinds(cmds) == ["Capture"] and state.at_m is None
    taken = FrameTaken(frame(20.0, 20.0), (20.0, 20.0))
    state, plan, cmds = fold_then_plan(state, settings, taken, 40.0, target=Target((5.0, 25.0)))
    assert plan.here_m == (20.0, 20.0)  # the ahead plan started from the wrong place: think again
    state, cmds = advance(state, Charged((20.0, 20.0), 80.0), 41.0, settings)
    assert one(cmds, Record).note == "resumed after pilot override"
    assert state.map.gp.n == state.frames == 3 == state.steps


def test_a_failsafe_ending_folds_and_records_what_is_pending() -> None:
    state, settings = setup(accounting="overlapped")
    state, cmds = first_step(state, settings)
    ahead = one(cmds, Compute)
    state, cmds = advance(state, Passing(AIR), 19.0, settings)
    state, cmds = advance(state, Ended(StopReason.LINK_LOST, "no heartbeat for 31 s"), 50.0, settings)
    assert cmds == []  # a frame is on its way, and a compute is in flight
    state, cmds = advance(state, FrameTaken(frame(20.0, 20.0), (20.0, 20.0), in_passing=True), 50.1, settings)
    assert cmds == []
    state, cmds = advance(state, answer(ahead, target=Target((25.0, 5.0))), 50.2, settings)
    state, cmds = advance(state, answer(one(cmds, Compute), target=None), 50.3, settings)
    assert kinds(cmds) == ["Record", "Stop"] and one(cmds, Stop).reason == "link lost"
    assert state.map.gp.n == 2


# -- background refits ---------------------------------------------------------------------------


@pytest.mark.parametrize("accounting", ["serial", "overlapped"])
def test_an_end_request_while_a_step_is_charged_flies_no_leg_and_keeps_its_reason(accounting) -> None:
    state, settings = setup(accounting=accounting)
    state = start(state, settings)
    taken = FrameTaken(frame(5.0, 5.0), (5.0, 5.0))
    state, _, cmds = fold_then_plan(state, settings, taken, 17.0, target=FIRST_TARGET)
    assert kinds(cmds) == ["ChargeCompute"]
    state, cmds = advance(state, Ended(StopReason.INTERRUPTED, "SIGTERM"), 17.2, settings)
    assert cmds == []  # the charge is still being waited out
    state, cmds = advance(state, Charged((5.0, 5.0), 90.0), 17.6, settings)
    assert kinds(cmds) == ["Record", "Stop"] and one(cmds, Stop).reason is StopReason.INTERRUPTED
    assert one(cmds, Record).observations is not None and one(cmds, Record).next_waypoint_m is None
    assert state.phase == "done" and state.steps == 1


def test_an_end_request_while_a_step_is_planned_records_its_frame() -> None:
    state, settings = setup()
    state = start(state, settings)
    state, cmds = advance(state, FrameTaken(frame(5.0, 5.0), (5.0, 5.0)), 17.0, settings)
    folding = one(cmds, Compute)
    state, cmds = advance(state, Ended(StopReason.INTERRUPTED, "SIGINT"), 17.1, settings)
    assert cmds == []
    state, cmds = advance(state, answer(folding, target=None), 17.3, settings)
    assert kinds(cmds) == ["Record", "Stop"] and one(cmds, Stop).reason is StopReason.INTERRUPTED
    assert one(cmds, Record).observations is not None and state.map.gp.n == 1


def test_a_refit_that_comes_back_during_a_compute_is_adopted_after_it() -> None:
    state, settings = setup(gp={"grid_cells": 32, "refit_every": 1, "hyper": {"background": True}})
    state = start(state, settings)
    given: list[Command] = []
    for i in range(2):  # two frames: a refit is due once the second is in the map
        state, cmds = advance(state, FrameTaken(frame(5.0 + i, 5.0), (5.0, 5.0)), 17.0, settings)
        plan = one(cmds, Compute)
        assert not plan.refit and len(plan.frames) == 1  # refits are the background's: fold and think at once
        state, cmds = advance(state, answer(plan, target=Target((9.0 + i, 9.0))), 17.0, settings)
        given += cmds
        state, cmds = advance(state, Charged((5.0, 5.0), None), 17.5, settings)
        if i == 0:
            state, cmds = advance(state, LegDone(2.0, 4.0, True, True, (9.0, 9.0)), 20.0, settings)
    refit = one(given, Refit)
    assert refit.state.gp.n == 2
    state, cmds = advance(state, LegDone(2.0, 1.0, True, True, (10.0, 9.0)), 22.0, settings)
    state, cmds = advance(state, FrameTaken(frame(10.0, 9.0), (10.0, 9.0)), 22.0, settings)
    plan = one(cmds, Compute)
    refitted = replace(refit.state, frames_at_refit=refit.state.frames)
    state, cmds = advance(state, RefitReady(refitted, 1.5), 22.1, settings)
    assert state.refit_held is not None and state.map.frames_at_refit == 0
    state, cmds = advance(state, answer(plan, target=Target((20.0, 9.0))), 22.2, settings)
    # the map gained the third frame meanwhile: the refit catches up in a worker, not here
    assert state.map.frames_at_refit == 0 and state.map.gp.n == 3
    catch_up = one(cmds, CatchUp)
    assert catch_up.refitted is refitted and catch_up.current is state.map
    assert one(cmds, ChargeCompute).seconds == pytest.approx(0.6 + 1.5)  # serial charges the refit
    caught_up = adopt_refit(catch_up.refitted, catch_up.current)
    assert caught_up.gp.n == 3 and caught_up.gp.hyper == refitted.gp.hyper
    state, cmds = advance(state, RefitReady(caught_up, 0.05), 22.25, settings)
    assert state.map.frames_at_refit == 2 and state.map.gp.n == 3 and state.map.gp is caught_up.gp
    assert state.background_s == pytest.approx(1.5 + 0.05)
    assert one(cmds, Refit).state is state.map  # refit_every: 1, the next refit is due at once
    # A refit adopted while the vehicle hovers is the next step's to charge and record.
    state, cmds = advance(state, RefitReady(caught_up, 0.7), 22.3, settings)
    state, cmds = advance(state, Charged((10.0, 9.0), None), 24.4, settings)
    assert one(cmds, Record).metrics.refit_s == pytest.approx(1.5)
    assert state.background_s == pytest.approx(0.05 + 0.7)


# -- every frame exactly once, whatever the order ------------------------------------------------


@pytest.mark.parametrize("schedule", ["serial", "overlapped", "lawnmower", "background"])
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("interrupt", [False, True])
def test_random_worlds_lose_no_frame(schedule, seed, interrupt) -> None:
    """Commands answered in a random order, the pilot and link failsafes at random moments,
    background refits and their catch-ups coming back whenever, an end request (a signal) at a
    random moment: frames taken == observations in the map == frames recorded, and no leg is
    flown once the end is asked for."""
    overrides: dict[str, object] = {"accounting": "overlapped"} if schedule == "overlapped" else {}
    if schedule == "lawnmower":
        overrides = {"planner": {"kind": "lawnmower"}}
    if schedule == "background":
        overrides = {"gp": {"grid_cells": 32, "refit_every": 2, "hyper": {"background": True}}}
    state, settings = setup(**overrides)
    rng = np.random.default_rng(seed)
    now = 10.0
    state, open_cmds = advance(state, Started((5.0, 5.0), now), now, settings)
    recorded = caught_up = 0
    interrupted = False
    for _ in range(400):
        recorded += sum(1 for c in open_cmds if isinstance(c, Record) and c.observations is not None)
        caught_up += sum(1 for c in open_cmds if isinstance(c, CatchUp))
        open_cmds = [c for c in open_cmds if not isinstance(c, (Record, Announce))]
        if state.phase == "done":
            break
        flying = any(isinstance(c, Goto) for c in open_cmds)
        event: Event
        if interrupt and not interrupted and state.frames > 4 and rng.random() < 0.1:
            interrupted = True  # the process is asked to end, whatever is in flight
            event = Ended(StopReason.INTERRUPTED, "SIGTERM")
        elif flying and rng.random() < 0.3:  # someone else flies: frames in passing
            xy = tuple(rng.uniform(0.0, 30.0, 2))
            event = Passing(replace(AIR, x_m=xy[0], y_m=xy[1]))
        else:
            cmd = open_cmds.pop(int(rng.integers(len(open_cmds))))
            now += float(rng.uniform(0.1, 3.0))
            event = _answer(cmd, rng, state)
        state, new = advance(state, event, now, settings)
        open_cmds += new
        assert not (interrupted and any(isinstance(c, Goto) for c in new)), "a leg flown after the end request"
    assert state.phase == "done"
    if interrupted:
        assert state.reason is StopReason.INTERRUPTED
    assert state.frames == recorded == state.map.gp.n // settings.cells_per_side**2 and state.frames > 3
    assert state.pending == ()
    assert (caught_up > 0) == (schedule == "background") or interrupted


def _answer(cmd: Command, rng: np.random.Generator, state: MissionState):
    match cmd:
        case Capture(in_passing=in_passing):
            xy = tuple(rng.uniform(0.0, 30.0, 2))
            return FrameTaken(None if rng.random() < 0.05 else frame(*xy), xy, in_passing=in_passing)
        case Compute():
            target = None if rng.random() < 0.01 else Target(tuple(rng.uniform(0.0, 30.0, 2)))
            return answer(cmd, target=target)
        case ChargeCompute():
            return Charged((5.0, 5.0), 90.0)
        case Goto(target=target):
            r = rng.random()
            if r < 0.02 and state.steps > 5:  # a failsafe ends it, once it has flown a while
                return Ended(StopReason.LINK_LOST, "given up")
            if r < 0.1:
                return LegDone(0.0, 0.0, False, False, (5.0, 5.0), "waypoint blocked", "fence")
            arrived = r > 0.35
            return LegDone(5.0, 10.0, True, arrived, target.xy_m, None if arrived else "resumed after pilot override")
        case Refit(state=snapshot):
            return RefitReady(snapshot, 0.1)
        case CatchUp(refitted=refitted, current=current):
            return RefitReady(adopt_refit(refitted, current), 0.01)
    raise AssertionError(f"unexpected command {cmd}")


# -- the failsafe policy while someone else flies ------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "vehicle", "lost_s", "now_s", "reason"),
    [
        ({}, replace(AIR, link_ok=False), 31.0, 20.0, "link lost"),  # past link_lost_give_up_s (30 s)
        ({}, replace(AIR, link_ok=False), 29.0, 20.0, None),
        ({"failsafe": {"on_pilot_override": "end"}}, AIR, None, 20.0, "pilot override"),
        ({}, AIR, None, 20.0, None),  # resume: ride it out
        ({}, AIR, None, 400.0, "budget"),  # the budget ran out while the pilot flew
        ({}, replace(AIR, battery_remaining_pct=10.0), None, 20.0, "battery reserve"),
        ({"failsafe": {"on_pilot_override": "end"}}, replace(AIR, in_control=True, mode="GUIDED"), None, 20.0, None),
    ],
)
def test_the_failsafe_policy_decides_while_someone_else_flies(overrides, vehicle, lost_s, now_s, reason) -> None:
    state, settings = setup(**overrides)
    state, _ = first_step(state, settings)
    state, cmds = advance(state, Passing(vehicle, lost_s), now_s, settings)
    if reason is None:
        assert not any(isinstance(c, Abandon) for c in cmds) and state.phase == "fly"
        return
    abandon = one(cmds, Abandon)
    assert abandon.reason == reason
    assert any(isinstance(c, Announce) and c.kind == "link given up" for c in cmds) == (reason == "link lost")
    assert kinds(cmds)[-1] == "Stop" and one(cmds, Stop).reason == reason  # nothing in flight: over at once


def test_a_leg_abandoned_while_thinking_ahead_ends_once_the_compute_is_back() -> None:
    state, settings = setup(accounting="overlapped", failsafe={"on_pilot_override": "end"})
    state, cmds = first_step(state, settings)
    ahead = one(cmds, Compute)
    state, cmds = advance(state, Passing(AIR), 19.0, settings)
    assert kinds(cmds) == ["Abandon"] and state.phase == "ending"
    state, cmds = advance(state, Ended(StopReason.PILOT_OVERRIDE, one(cmds, Abandon).message), 19.0, settings)
    state, cmds = advance(state, LegDone(3.0, 6.0, True, False, (9.0, 9.0)), 19.1, settings)  # cut short as it ended
    assert cmds == [] and state.distance_m == 6.0
    state, cmds = advance(state, answer(ahead, target=Target((1.0, 1.0))), 19.2, settings)
    assert kinds(cmds) == ["Stop"] and one(cmds, Stop).reason == "pilot override"


def test_no_frame_in_passing_without_a_link() -> None:
    state, settings = setup()
    state, _ = first_step(state, settings)
    state, cmds = advance(state, Passing(replace(AIR, link_ok=False), 2.0), 19.0, settings)
    assert cmds == []


# -- one home for each decision -------------------------------------------------------------------


def test_the_machine_alone_decides_a_refit_on_the_map_that_holds_the_frames() -> None:
    """Refits on the loop: the machine folds the step's frame first and asks the schedule on the
    map that holds it; the plan carries the decision (``Compute.refit``), never the frames."""
    state, settings = setup(gp={"grid_cells": 32, "refit_every": 2})
    state = start(state, settings)
    decided = []
    for i in range(3):
        taken = FrameTaken(frame(5.0 + i, 5.0), (5.0, 5.0))
        state, plan, cmds = fold_then_plan(state, settings, taken, 17.0 + i, target=Target((9.0 + i, 9.0)))
        decided.append(plan.refit)
        assert plan.refit == settings.refit.due(plan.state)
        refitted = replace(state.map, frames_at_refit=state.map.frames) if plan.refit else state.map
        state = replace(state, map=refitted)  # what the worker's refit leaves behind
        state, cmds = advance(state, Charged((5.0, 5.0), None), 17.5 + i, settings)
        state, cmds = advance(state, LegDone(2.0, 4.0, True, True, (9.0 + i, 9.0)), 20.0 + i, settings)
        assert not any(isinstance(c, Refit) for c in cmds)  # no background refit
    assert decided == [False, True, False]  # due once two frames are in the map


def test_the_leg_altitude_is_the_machines() -> None:
    """``Goto`` carries the altitude to fly at: the target's, else the one the last leg flew."""
    state, settings = setup(vehicle={"alt_m": 7.0, "altitudes_m": [7.0, 14.0]})
    state, cmds = first_step(state, settings, target=Target((15.0, 15.0), 14.0))
    assert one(cmds, Goto).alt_m == 14.0
    state, cmds = advance(state, LegDone(7.1, 14.1, True, True, (15.0, 15.0)), 24.7, settings)
    assert state.leg_alt_m == 14.0
    taken = FrameTaken(frame(15.0, 15.0, alt_m=14.0), (15.0, 15.0))
    state, _, cmds = fold_then_plan(state, settings, taken, 24.7, target=Target((20.0, 20.0)))
    state, cmds = advance(state, Charged((15.0, 15.0), 90.0), 25.3, settings)
    assert one(cmds, Goto).alt_m == 14.0  # no altitude in the target: where the vehicle flies


def test_overlapped_folds_a_pending_frame_before_thinking_ahead_and_replans_if_the_leg_wins() -> None:
    """A frame still pending as the leg starts is folded before the thinking ahead (a refit may
    come due with it); a leg that arrives before that thinking began plans afresh, never waits."""
    state, settings = setup(accounting="overlapped")
    state = start(state, settings)
    state, _, cmds = fold_then_plan(state, settings, FrameTaken(frame(5.0, 5.0), (5.0, 5.0)), 17.0, target=FIRST_TARGET)
    late = PendingFrame(
        frame(6.0, 6.0), (6.0, 6.0), cells_per_side=1, noise_scale=1.0, finds_weed=True, in_passing=True
    )
    state = replace(state, pending=(late,), frames=state.frames + 1)  # a frame in passing that came in late
    state, cmds = advance(state, Charged((5.0, 5.0), 90.0), 17.6, settings)
    assert kinds(cmds) == ["Record", "Goto", "Compute"]
    folding = one(cmds, Compute)
    assert folding.kind == "fold" and folding.frames == (late,)
    state, cmds = advance(state, LegDone(7.0, 14.1, True, True, (15.0, 15.0)), 24.6, settings)
    assert not state.ahead_usable and kinds(cmds) == ["Capture"]  # the thinking ahead never began
    state, cmds = advance(state, answer(folding, target=None), 24.6, settings)
    assert kinds(cmds) == ["Record"]  # the late frame, a step of its own
    state, plan, cmds = fold_then_plan(state, settings, FrameTaken(frame(15.0, 15.0), (15.0, 15.0)), 24.6, target=None)
    assert plan.here_m == (15.0, 15.0) and kinds(cmds) == ["ChargeCompute"]
    assert state.map.gp.n == 3 == state.frames


def test_a_leg_flown_slower_than_priced_is_reserved_for_the_next_one() -> None:
    """An autopilot that flies legs slower than the mission's speed and limits say (its approach,
    its settling) makes the next leg cost as much more: the last turn-back moves by the overrun."""
    priced_s = np.hypot(10.0, 10.0) / 2.0  # 5,5 -> 15,15 at 2 m/s

    def decide(travel_s: float, now_s: float) -> str:
        state, settings = setup()
        state, _ = first_step(state, settings)
        state, _ = advance(state, LegDone(travel_s, 14.1, True, True, (15.0, 15.0)), 24.7, settings)
        taken = FrameTaken(frame(15.0, 15.0), (15.0, 15.0))
        state, _, _ = fold_then_plan(state, settings, taken, 24.7, target=Target((25.0, 25.0)))
        state, cmds = advance(state, Charged((15.0, 15.0), 90.0), now_s, settings)
        return "fly" if "Goto" in kinds(cmds) else one(cmds, Stop).reason

    lo, hi = 30.0, 310.0  # the latest moment the leg is still flown when legs take what they are priced at
    for _ in range(40):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if decide(priced_s, mid) == "fly" else (lo, mid)
    assert decide(priced_s, lo) == "fly" and decide(priced_s, lo + 0.01) == "return reserve"
    assert decide(priced_s + 10.0, lo) == "return reserve" and decide(priced_s + 10.0, lo - 9.9) == "return reserve"
    assert decide(priced_s + 10.0, lo - 10.01) == "fly"
    assert decide(priced_s - 3.0, lo) == "fly"  # a leg faster than priced reserves nothing less
