"""``area.json`` in a run directory: the mission area's boundary and no-fly zones in field metres
(written at the start of a run over an ``area:``), so that the run's GIS products carry them and
clip to them from the run directory alone."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

AREA_FILE = "area.json"
MAX_AREA_FILE_BYTES = 2_000_000
MAX_RING_VERTICES = 20_000


class AreaRecordError(ValueError):
    """An ``area.json`` that cannot be read; the message names the file and what is wrong."""


@dataclass(frozen=True)
class AreaRecord:
    """The boundary (outer ring) and the no-fly zones (outer rings, grown by their margins) in
    field metres, and how the frame's x axis was chosen."""

    outline_m: tuple[tuple[float, float], ...]
    exclusions_m: tuple[tuple[tuple[float, float], ...], ...]
    x_axis: str = ""

    def mapped(self) -> Any:
        """The shapely region mapped: the boundary less the zones."""
        import shapely

        region = shapely.Polygon(self.outline_m)
        if self.exclusions_m:
            region = region.difference(shapely.union_all([shapely.Polygon(r) for r in self.exclusions_m]))
        return region


def write_area_record(run_dir: Path, record: AreaRecord) -> Path:
    path = run_dir / AREA_FILE
    tmp = path.with_suffix(".json.tmp")
    data = {
        "outline_m": [list(v) for v in record.outline_m],
        "exclusions_m": [[list(v) for v in ring] for ring in record.exclusions_m],
        "x_axis": record.x_axis,
    }
    tmp.write_text(json.dumps(data), encoding="utf-8")
    tmp.replace(path)
    return path


def _ring(value: Any, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or not 3 <= len(value) <= MAX_RING_VERTICES:
        raise AreaRecordError(f"{where}: expected a list of 3 to {MAX_RING_VERTICES} [x, y] vertices")
    out = []
    for v in value:
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(c, (int, float)) for c in v)):
            raise AreaRecordError(f"{where}: expected [x, y] pairs of numbers, got {v!r}")
        x, y = float(v[0]), float(v[1])
        if not (math.isfinite(x) and math.isfinite(y) and abs(x) <= 1e5 and abs(y) <= 1e5):
            raise AreaRecordError(f"{where}: expected finite field metres within 100 km, got {v!r}")
        out.append((x, y))
    return tuple(out)


def read_area_record(run_dir: Path) -> AreaRecord | None:
    """The run's ``area.json`` (None when the run has none: its area was a ``field:``)."""
    path = run_dir / AREA_FILE
    if not path.is_file():
        return None
    if path.stat().st_size > MAX_AREA_FILE_BYTES:
        raise AreaRecordError(f"{path}: larger than {MAX_AREA_FILE_BYTES} bytes; not an area record")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AreaRecordError(f"{path}: cannot be read ({exc})") from None
    if not isinstance(data, dict):
        raise AreaRecordError(f"{path}: expected a JSON object")
    zones = data.get("exclusions_m", [])
    if not isinstance(zones, list) or len(zones) > 1000:
        raise AreaRecordError(f"{path}: exclusions_m must be a list of at most 1000 rings")
    axis = data.get("x_axis", "")
    return AreaRecord(
        outline_m=_ring(data.get("outline_m"), f"{path}: outline_m"),
        exclusions_m=tuple(_ring(z, f"{path}: exclusions_m[{k}]") for k, z in enumerate(zones)),
        x_axis=axis if isinstance(axis, str) else "",
    )
