"""A small field with a pond, for the missions over an area: in field metres, and placed on Earth
beside CMAC (the MAVLink simulator's and ArduCopter SITL's default home)."""

from __future__ import annotations

from typing import Any

import numpy as np

from agent.geo import GeoFrame

OUTLINE_M = [[0.0, 0.0], [40.0, 0.0], [46.0, 24.0], [16.0, 30.0], [0.0, 18.0]]
POND_M = [[17.0, 9.0], [24.0, 9.0], [24.0, 16.0], [17.0, 16.0]]
CMAC = (-35.363262, 149.165237)


def latlon(ring: list[list[float]], at: tuple[float, float] = CMAC) -> list[list[float]]:
    """Points east/north of ``at`` (metres) as [lat, lon] pairs."""
    frame = GeoFrame(at[0], at[1])
    lat, lon = frame.enu_to_geodetic(np.array([p[0] for p in ring]), np.array([p[1] for p in ring]))[:2]
    return [[float(a), float(o)] for a, o in zip(lat, lon)]


def latlon_area(*, pond_m: list[list[float]] = POND_M, pond_margin_m: float = 1.0) -> dict[str, Any]:
    """The field and its pond as an ``area:`` of WGS84 vertices, its south-west corner at CMAC."""
    return {
        "vertices_latlon_deg": latlon(OUTLINE_M),
        "exclusions": [{"vertices_latlon_deg": latlon(pond_m), "margin_m": pond_margin_m}],
        "takeoff_latlon_deg": latlon([[4.0, 4.0]])[0],
    }
