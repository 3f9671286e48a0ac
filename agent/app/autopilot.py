"""The autopilot a mission names: its ``autopilot`` section (or ``--connect`` / ``--backend``)
turned into the MAVLink backend's options and placement, checked before anything connects."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from agent.area import MissionArea
from agent.autopilot.base import Autopilot
from agent.autopilot.connect_string import open_autopilot
from agent.autopilot.endpoint import EndpointError, parse_endpoint
from agent.autopilot.mavlink import MavlinkOptions
from agent.config import ConfigError, MissionConfig
from agent.failsafe import mission_fence
from agent.geo import AtHome, GeoFrame
from agent.planning.baselines import ORACLE_NEEDS_SIMULATOR

NEIGHBOURHOOD_SLACK_M = 200.0  # beyond the fence, positions are believed up to this far (an RTL climbs, drifts)


def with_connection(mission: MissionConfig, *, connect: str | None = None, backend: str | None = None) -> MissionConfig:
    """The mission with ``connect`` / ``backend`` (the command line's) folded into its
    ``autopilot`` section.

    Refused (``ConfigError``) before anything connects: a bad connection string, and the oracle
    baseline over MAVLink (it needs the simulator's ground truth)."""
    update = {}
    if connect:
        update["connect"] = connect
    if backend:
        update["backend"] = backend
    if update:
        mission = mission.model_copy(update={"autopilot": mission.autopilot.model_copy(update=update)})
    if mission.autopilot.connect is not None:
        problems = []
        try:
            parse_endpoint(mission.autopilot.connect)
        except EndpointError as exc:
            problems.append(f"autopilot.connect: {exc}")
        if mission.planner.kind == "oracle":
            problems.append(ORACLE_NEEDS_SIMULATOR)
        if problems:
            raise ConfigError(problems)
    return mission


def placement(mission: MissionConfig, area: MissionArea) -> GeoFrame | AtHome:
    """Where the mission's field is on Earth: at the vehicle's home (the start point is home) or
    with field (0, 0) at ``autopilot.origin``."""
    a = mission.autopilot
    if area.geo is not None:  # a boundary in WGS84 is where it is
        return area.geo
    if a.placement == "origin":
        assert a.origin is not None
        return GeoFrame(a.origin.lat_deg, a.origin.lon_deg, a.origin.alt_m, a.heading_deg)
    return AtHome(area.start_m, a.heading_deg)


def mission_options(mission: MissionConfig, area: MissionArea, options: MavlinkOptions | None = None) -> MavlinkOptions:
    """The MAVLink backend's options for ``mission``: ``options`` (default: the defaults of the
    waits) with the mission's ids, pin, speed, end action, heartbeat timeout, and the field's
    neighbourhood (positions farther than the fence plus ``NEIGHBOURHOOD_SLACK_M`` are dropped)."""
    a = mission.autopilot
    fence = mission_fence(mission, area)
    cx, cy = area.start_m
    reach_m = max(math.dist((cx, cy), v) for v in fence.polygon_xy_m) + fence.margin_m + NEIGHBOURHOOD_SLACK_M
    return dataclasses.replace(
        options if options is not None else MavlinkOptions(),
        system_id=a.system_id,
        component_id=a.component_id,
        target_system=a.target_system,
        target_component=a.target_component,
        speed_m_s=mission.vehicle.speed_m_s,
        finish=a.end_action,
        heartbeat_timeout_s=mission.failsafe.heartbeat_timeout_s,
        neighbourhood_m=(float(cx), float(cy), float(reach_m)),
    )


def mission_autopilot(
    mission: MissionConfig,
    area: MissionArea,
    *,
    options: MavlinkOptions | None = None,
    on_status: Callable[[str], None] | None = None,
) -> Autopilot:
    """The (unconnected) MAVLink backend the mission's ``autopilot`` section names; ``options``
    overrides the defaults of the waits (``mission_options``: the section's ids, speed, end
    action and heartbeat timeout always apply). The geofence is the loop's, not the backend's:
    one check, in one place."""
    a = mission.autopilot
    if a.connect is None:
        raise ConfigError(["autopilot.connect: no connection string (give one, or --connect)"])
    return open_autopilot(
        a.connect,
        placement=placement(mission, area),
        backend=a.backend,
        signing_key_file=a.signing_key_file,
        options=mission_options(mission, area, options),
        on_status=on_status,
    )
