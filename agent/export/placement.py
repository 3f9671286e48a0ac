"""Where a run's field lies on Earth, as the export needs it: ``georef.json`` in the run directory.

A run flown over MAVLink knows its field's place once the autopilot has reported home (placement
``at_home``) or from the mission (``autopilot.origin``); the run writes that ``GeoFrame`` to
``georef.json``. A simulated run at home has no Earth position of its own: its start point is
placed at ``DEFAULT_HOME`` (ArduPilot SITL's default home, the one ``weedmap-agent sim`` boots at)
so that its products open in a GIS all the same.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from agent.config import MissionConfig
from agent.geo import GeoFrame

GEOREF_FILE = "georef.json"
DEFAULT_HOME = (-35.363262, 149.165237, 584.0)  # [deg, deg, m AMSL] ArduPilot SITL's CMAC


class PlacementError(ValueError):
    """A run directory whose field cannot be placed on Earth; the message says why."""


def mission_geoframe(mission: MissionConfig, start_xy_m: tuple[float, float]) -> tuple[GeoFrame, str]:
    """The field's place from the mission alone, and where it came from: ``autopilot.origin``, or
    the start point at ``DEFAULT_HOME`` for a field placed at home."""
    a = mission.autopilot
    if a.placement == "origin":
        assert a.origin is not None
        return GeoFrame(a.origin.lat_deg, a.origin.lon_deg, a.origin.alt_m, a.heading_deg), "autopilot.origin"
    lat, lon, alt = DEFAULT_HOME
    geo = GeoFrame.at_home(lat, lon, alt, start_xy_m=start_xy_m, heading_deg=a.heading_deg)
    return geo, "default home (the start point at ArduPilot SITL's home)"


def geoframe_record(geo: GeoFrame, source: str) -> dict[str, Any]:
    return {
        "lat_deg": geo.lat_deg,
        "lon_deg": geo.lon_deg,
        "alt_m": geo.alt_m,
        "heading_deg": geo.heading_deg,
        "anchor_xy_m": list(geo.anchor_xy_m),
        "source": source,
    }


def write_georef(run_dir: Path, geo: GeoFrame, source: str) -> Path:
    """``georef.json`` in ``run_dir``: the field's ``GeoFrame`` and where it came from."""
    path = run_dir / GEOREF_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(geoframe_record(geo, source), indent=2), encoding="utf-8")
    tmp.replace(path)
    return path


def read_georef(run_dir: Path) -> tuple[GeoFrame, str] | None:
    """The ``GeoFrame`` of ``run_dir``'s ``georef.json`` and its source; None when there is none.
    ``PlacementError`` for a file that does not hold one."""
    path = run_dir / GEOREF_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        anchor = data.get("anchor_xy_m", [0.0, 0.0])
        values = [float(data[k]) for k in ("lat_deg", "lon_deg", "alt_m", "heading_deg")]
        if not all(math.isfinite(v) for v in values):
            raise ValueError("a value is not finite")
        lat, lon, alt, heading = values
        geo = GeoFrame(lat, lon, alt, heading, (float(anchor[0]), float(anchor[1])))
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise PlacementError(
            f"{path}: expected lat_deg, lon_deg, alt_m, heading_deg and anchor_xy_m [x, y] ({exc})"
        ) from None
    return geo, str(data.get("source", GEOREF_FILE))
