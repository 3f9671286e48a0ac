"""The baselines' waypoint sources: the lawnmower's route, random field cells (the oracle, which
knows the ground truth, is the simulator's: ``sim.oracle``, given by the composition root).

A baseline flies where its source says, a frame at each waypoint; the GP is updated (and
refitted) on every frame for the map's figures, but nothing is planned on it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agent.area import MissionArea
from agent.camera.frame import Footprint, footprint_side_m
from agent.config import ConfigError, MissionConfig
from agent.planning.lawnmower import area_lawnmower_waypoints
from agent.planning.random_waypoints import RandomWaypoints
from agent.stop_reason import StopReason


class WaypointSource(Protocol):
    """Where a baseline flies next.

    ``observed`` hears every frame as it is taken; ``next_waypoint`` is asked from where the
    vehicle is (None: the route is done, the mission ends with ``stop_reason``); ``leg_done``
    hears how the leg to that waypoint went (``moved`` False: the geofence blocked it).
    ``charges_compute``: the time of these calls is the step's planning time, charged to the
    budget like the other stages (False for a route computed before take-off).
    """

    stop_reason: StopReason
    charges_compute: bool

    def observed(self, footprint: Footprint) -> None: ...

    def next_waypoint(self, here_m: tuple[float, float]) -> tuple[float, float] | None: ...

    def leg_done(self, target_m: tuple[float, float], *, arrived: bool, moved: bool) -> None: ...


class WaypointList:
    """A route computed before take-off, flown in order: an interrupted leg is flown again, a
    blocked waypoint skipped."""

    charges_compute = False

    def __init__(self, waypoints_m: np.ndarray, *, stop_reason: StopReason) -> None:
        self.waypoints_m = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
        self.stop_reason = stop_reason
        self._k = 0

    def observed(self, footprint: Footprint) -> None:
        pass

    def next_waypoint(self, here_m: tuple[float, float]) -> tuple[float, float] | None:
        if self._k >= len(self.waypoints_m):
            return None
        return (float(self.waypoints_m[self._k][0]), float(self.waypoints_m[self._k][1]))

    def leg_done(self, target_m: tuple[float, float], *, arrived: bool, moved: bool) -> None:
        if arrived or not moved:
            self._k += 1


BASELINES = ("lawnmower", "random", "oracle")
ORACLE_NEEDS_SIMULATOR = (
    "planner.kind: 'oracle' needs the simulator's ground truth and cannot fly a MAVLink autopilot "
    "(autopilot.connect or --connect is set); use 'ipp', 'lawnmower' or 'random' there"
)
ORACLE_NEEDS_TRUTH = (
    "planner.kind: 'oracle' flies to the weed it knows from the simulator's ground truth, "
    "and this mission has none (no world under its area)"
)


def baseline_source(mission: MissionConfig, area: MissionArea) -> WaypointSource:
    """The waypoint source of the mission's baseline planner (``planner.kind`` in ``BASELINES``)
    that needs no ground truth.

    The oracle does: the composition root gives it (``sim.oracle``) to a mission flown over the
    simulator's world; asked for here it is a ``ConfigError``."""
    kind = mission.planner.kind
    side_m = footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg)
    if kind == "lawnmower":
        route = area_lawnmower_waypoints(
            area,
            footprint_side_m=side_m,
            overlap=mission.planner.lawnmower.overlap,
            flyable_margin_m=mission.failsafe.geofence_margin_m,
        )
        return WaypointList(route, stop_reason=StopReason.LAWNMOWER_COMPLETE)
    if kind == "random":
        return RandomWaypoints(area.grid, area.field_mask, seed=mission.seed)
    if kind == "oracle":
        raise ConfigError([ORACLE_NEEDS_SIMULATOR if mission.autopilot.connect is not None else ORACLE_NEEDS_TRUTH])
    raise ValueError(f"planner.kind {kind!r} is not a baseline (one of {', '.join(BASELINES)})")
