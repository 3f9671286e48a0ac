"""The agent's manners as a companion computer: the geofence every waypoint passes, the policy for
a lost link, a pilot taking over and a low battery, and what the loop records when one of them acts.

The loop applies these whatever the backend (the in-process simulator, pymavlink, MAVSDK):

- every waypoint is checked against ``Geofence`` in one place, just before it is sent; a blocked
  waypoint is never sent, and the planner stops proposing the ground around it
  (``exclude_around``);
- no heartbeat: nothing is commanded until the link is back; after ``link_lost_give_up_s`` the
  mission ends and the autopilot's own failsafe governs the vehicle;
- the pilot leaves the agent's mode: nothing is commanded; ``resume`` waits for the mode to come
  back, ``end`` ends the mission without commanding anything;
- the battery at or below ``battery_reserve_pct``: return to launch.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from scipy.spatial import ConvexHull

from agent.area import MissionArea
from agent.config import FailsafeConfig, MissionConfig
from agent.geo import Geofence


@dataclass(frozen=True)
class FailsafePolicy:
    """What the loop does when a failsafe acts. Times are wall-clock seconds."""

    link_lost_give_up_s: float = 30.0
    on_pilot_override: Literal["resume", "end"] = "resume"
    battery_reserve_pct: float = 15.0
    poll_s: float = 0.05  # how often a wait looks at the telemetry

    def __post_init__(self) -> None:
        if not self.link_lost_give_up_s > 0 or not self.poll_s > 0:
            raise ValueError(f"expected link_lost_give_up_s > 0 and poll_s > 0, got {self}")
        if self.on_pilot_override not in ("resume", "end"):
            raise ValueError(f"expected on_pilot_override 'resume' or 'end', got {self.on_pilot_override!r}")
        if not 0.0 <= self.battery_reserve_pct < 100.0:
            raise ValueError(f"expected battery_reserve_pct in [0, 100), got {self.battery_reserve_pct}")

    @classmethod
    def from_config(cls, cfg: FailsafeConfig) -> FailsafePolicy:
        return cls(cfg.link_lost_give_up_s, cfg.on_pilot_override, cfg.battery_reserve_pct)


class MissionOver(Exception):
    """A failsafe ended the mission; ``reason`` becomes the mission's stop reason."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message


@dataclass(frozen=True)
class MissionEvent:
    """Something a failsafe did, at mission time ``time_s`` (the vehicle clock)."""

    time_s: float
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)


def field_outline_m(area: MissionArea) -> tuple[tuple[float, float], ...]:
    """The convex hull of the field's grid cells (their corners), field metres, counter-clockwise."""
    grid = area.grid
    centres = grid.centers_m()[area.field_mask.ravel()]
    h = grid.cell_m / 2.0
    corners = np.concatenate([centres + np.array([dx, dy]) for dx in (-h, h) for dy in (-h, h)])
    hull = ConvexHull(corners)
    return tuple((float(x), float(y)) for x, y in corners[hull.vertices])


def mission_fence(mission: MissionConfig, area: MissionArea) -> Geofence:
    """The mission's geofence: ``failsafe.fence_polygon_m`` (or the field's outline) plus the
    margin, and the altitude limits."""
    f = mission.failsafe
    polygon = tuple((float(x), float(y)) for x, y in f.fence_polygon_m) if f.fence_polygon_m else field_outline_m(area)
    return Geofence(polygon, margin_m=f.geofence_margin_m, min_alt_m=f.min_alt_m, max_alt_m=f.max_alt_m)


def exclude_around(area: MissionArea, xy_m: tuple[float, float], radius_m: float) -> MissionArea | None:
    """``area`` without the field cells whose centres lie within ``radius_m`` of ``xy_m`` (and the
    cell under it), so the planner proposes that ground no more; None when no cell is left."""
    grid = area.grid
    centres = grid.centers_m().reshape(*grid.shape, 2)
    near = np.hypot(centres[..., 0] - xy_m[0], centres[..., 1] - xy_m[1]) <= radius_m
    iy, ix = grid.cell_of(np.asarray([xy_m], dtype=float))
    near[int(iy[0]), int(ix[0])] = True
    mask = area.field_mask & ~near
    if not mask.any():
        return None
    return replace(area, field_mask=mask)
