"""``weedmap-agent export RUN_DIR``: the GIS products of a finished run, from its files alone.

Reads ``mission.yaml`` (the export settings and, without ``georef.json``, the field's place),
``maps.npz`` (the final posterior on the planner's grid) and ``log.jsonl`` (the path and each
frame's footprint), and writes beside them:

- ``weed_mean.tif``, ``weed_std.tif``: Cloud-Optimised GeoTIFFs in the field's UTM zone, the
  posterior mean weed fraction (clipped to [0, 1]) and its standard deviation, nodata outside
  the field; ``weed_zones.tif``, the weed fraction the treatment zones are drawn from: the
  frames' own weed share of each cell where they looked, the posterior mean elsewhere
  (``agent.compute.seen_shares``; ``export.zones_from: map``: the posterior mean);
- ``treatment_zones.geojson`` (WGS84) and ``treatment_zones.shp`` (with ``.shx``, ``.dbf``,
  ``.prj``, ``.cpg``; WGS84, as sprayer terminals import them): one polygon per zone with
  ``zone``, ``weed_frac`` (its mean weed fraction in ``weed_zones.tif``) and ``area_m2``;
- ``flight.geojson`` (WGS84): the path flown (a LineString) and each frame's footprint (a
  Polygon with ``weed_frac``, ``alt_m``, ``time_s``, ``flight``, ``step``), and ``flight.kml``
  of the same with the zones, for Google Earth;
- ``zones.png``: the zones drawn over the map they were drawn from.

A run over an ``area:`` has ``area.json`` (its boundary and no-fly zones in field metres): the
zones are clipped to the boundary less the zones, and both files of the flight carry them.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon

from agent.config import ConfigError, ExportConfig, load_mission
from agent.export.area_record import AreaRecordError, read_area_record
from agent.export.flight import footprints, path_m
from agent.export.kml import write_kml
from agent.export.placement import PlacementError, mission_geoframe, read_georef
from agent.export.raster import field_to_crs, utm_grid, write_cog
from agent.export.threshold import treatment_threshold
from agent.export.vectors import WGS84, to_wgs84, write_layer
from agent.export.zones import Zone, treatment_zones
from agent.geo import GeoFrame
from agent.journal import JournalError, read_journal
from agent.mapping.grid import Grid

OUTPUTS = (
    "weed_mean.tif",
    "weed_std.tif",
    "weed_zones.tif",
    "treatment_zones.geojson",
    "treatment_zones.shp",
    "flight.geojson",
    "flight.kml",
    "zones.png",
)


ZONES_MAP_DESCRIPTION = "weed fraction the treatment zones are drawn from: seen share where frames looked, else mean"
MAX_MAPS_BYTES = 200_000_000
MAX_GRID_CELLS = 4096  # gp.grid_cells is at most 256
MAX_CELL_M = 100.0  # a 2000 m field on the coarsest grid is 62.5 m a cell


class ExportError(ValueError):
    """A run directory that cannot be exported; the message says what is missing or wrong."""


@dataclass(frozen=True)
class Exported:
    """What ``export_run`` wrote: the files, the zones, the field's place and its source."""

    paths: list[Path]
    zones: list[Zone]
    geo: GeoFrame
    geo_source: str
    crs_epsg: int
    treat_above: float  # the weed fraction the zones were drawn above (``agent.export.threshold``)


def _maps(run_dir: Path) -> tuple[Grid, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid, the posterior mean and variance, the field mask, and the map the zones are drawn
    from (the frames' own weed share where they looked; a run that kept none: the mean)."""
    path = run_dir / "maps.npz"
    if not path.is_file():
        raise ExportError(f"{run_dir} has no maps.npz: the run did not finish (fly it on with --resume RUN_DIR)")
    if path.stat().st_size > MAX_MAPS_BYTES:
        raise ExportError(f"{path}: more than {MAX_MAPS_BYTES} bytes, larger than any run's maps")
    try:
        with np.load(path, allow_pickle=False) as npz:
            mean = np.asarray(npz["posterior_mean"], dtype=float)
            var = np.asarray(npz["posterior_variance"], dtype=float)
            mask = np.asarray(npz["field_mask"], dtype=bool)
            origin = tuple(float(v) for v in np.asarray(npz["grid_origin_m"], dtype=float).reshape(-1))
            cell_m = float(np.asarray(npz["grid_cell_m"], dtype=float).reshape(-1)[0])
            zones_mean = np.asarray(npz["zones_mean"], dtype=float) if "zones_mean" in npz.files else mean
    except KeyError as exc:
        raise ExportError(f"{path} lacks {exc}: written by an agent without GIS export; fly the run again") from None
    except (OSError, ValueError, EOFError, IndexError, zipfile.BadZipFile) as exc:  # truncated, not an npz
        raise ExportError(f"{path} cannot be read: {exc}") from None
    if not (mean.shape == var.shape == mask.shape == zones_mean.shape and mean.ndim == 2 and mask.any()):
        raise ExportError(
            f"{path}: expected mean, variance, zones map and field mask on one grid, got {mean.shape}, "
            f"{var.shape}, {zones_mean.shape}, {mask.shape}"
        )
    if max(mean.shape) > MAX_GRID_CELLS:
        raise ExportError(f"{path}: a grid of {mean.shape} cells, more than the {MAX_GRID_CELLS} a side a run uses")
    if len(origin) != 2 or not all(math.isfinite(v) and abs(v) <= 1e6 for v in origin):
        raise ExportError(f"{path}: grid_origin_m {origin} is not two finite field-metre coordinates")
    if not (math.isfinite(cell_m) and 1e-3 <= cell_m <= MAX_CELL_M):
        raise ExportError(f"{path}: grid_cell_m {cell_m} is not a cell side in [0.001, {MAX_CELL_M:g}] m")
    finite = np.isfinite(mean[mask]).all() and np.isfinite(var[mask]).all() and np.isfinite(zones_mean[mask]).all()
    if not (finite and (var[mask] >= 0).all()):
        raise ExportError(f"{path}: the map holds a value that is not a finite number (or a negative variance)")
    return Grid((origin[0], origin[1]), cell_m, (mean.shape[0], mean.shape[1])), mean, var, mask, zones_mean


def export_run(run_dir: Path, settings: ExportConfig | None = None) -> Exported:
    """Write the GIS products of ``run_dir`` (see the module's docstring); ``settings`` overrides
    the mission's ``export`` section. ``ExportError`` for a run directory that cannot be exported."""
    run_dir = Path(run_dir)
    if not (run_dir / "mission.yaml").is_file():
        raise ExportError(f"{run_dir} is not a run directory: it has no mission.yaml")
    try:
        mission = load_mission(run_dir / "mission.yaml")
        contents = read_journal(run_dir)
    except (ConfigError, JournalError) as exc:
        raise ExportError(f"{run_dir}: {exc}") from None
    cfg = settings if settings is not None else mission.export
    grid, mean, var, mask, zones_mean = _maps(run_dir)
    steps = contents.steps
    try:
        placed = read_georef(run_dir)
    except PlacementError as exc:
        raise ExportError(str(exc)) from None
    if placed is None:
        start = mission.vehicle.start_m
        first = path_m(steps)
        start_xy = tuple(start) if start is not None else (tuple(first[0]) if len(first) else (0.0, 0.0))
        placed = mission_geoframe(mission, (float(start_xy[0]), float(start_xy[1])))
    geo, source = placed

    ugrid = utm_grid(geo, grid, mask, pixel_m=cfg.pixel_m)
    mean_px = ugrid.sample(np.clip(mean, 0.0, 1.0))
    std_px = ugrid.sample(np.sqrt(np.maximum(var, 0.0)))
    paths = [
        write_cog(run_dir / "weed_mean.tif", mean_px, ugrid, description="posterior mean weed fraction"),
        write_cog(run_dir / "weed_std.tif", std_px, ugrid, description="posterior std of the weed fraction"),
    ]
    if not cfg.zones_from_frames:
        zones_mean = mean
    threshold = treatment_threshold(
        np.clip(zones_mean[mask], 0.0, 1.0), treat_above=cfg.treat_above, treat_share=cfg.treat_share
    )
    zones_px = ugrid.sample(np.clip(zones_mean, 0.0, 1.0))
    paths.append(write_cog(run_dir / "weed_zones.tif", zones_px, ugrid, description=ZONES_MAP_DESCRIPTION))
    zones = treatment_zones(
        np.where(ugrid.valid, zones_px, 0.0),
        ugrid,
        treat_above=threshold,
        buffer_m=cfg.buffer_m,
        min_area_m2=cfg.min_zone_area_m2,
    )
    try:
        area = read_area_record(run_dir)
    except AreaRecordError as exc:
        raise ExportError(str(exc)) from None
    outlines_ll: list[tuple[Polygon, str]] = []
    if area is not None:  # zones only where the grower asked for a map: the boundary less the no-fly zones
        mapped_utm = _to_crs(area.mapped(), geo, ugrid.crs)
        clipped = []
        for z in zones:
            part = z.polygon.intersection(mapped_utm)
            for piece in getattr(part, "geoms", [part]):
                if isinstance(piece, Polygon) and piece.area >= cfg.min_zone_area_m2:
                    clipped.append(Zone(piece, z.weed_fraction, float(piece.area)))
        zones = clipped
        rings = [(area.outline_m, "boundary")] + [(r, f"no-fly zone {k}") for k, r in enumerate(area.exclusions_m)]
        outlines_utm = [Polygon(field_to_crs(geo, ugrid.crs, np.asarray(r))) for r, _ in rings]
        outlines_ll = list(zip(to_wgs84(outlines_utm, ugrid.crs), [label for _, label in rings]))
    zone_ll = to_wgs84([z.polygon for z in zones], ugrid.crs)
    zone_attrs = {
        "zone": np.arange(1, len(zones) + 1, dtype=np.int32),
        "weed_frac": np.array([z.weed_fraction for z in zones], dtype=float),
        "area_m2": np.array([z.area_m2 for z in zones], dtype=float),
    }
    for name, driver in (("treatment_zones.geojson", "GeoJSON"), ("treatment_zones.shp", "ESRI Shapefile")):
        paths.append(
            write_layer(
                run_dir / name,
                zone_ll,
                zone_attrs,
                crs=WGS84,
                driver=driver,
                layer="treatment_zones",
                geometry_type="Polygon",
            )
        )

    frames = footprints(steps)
    flown = path_m(steps)
    utm_frames = [Polygon(field_to_crs(geo, ugrid.crs, f.corners_m)) for f in frames]
    frames_ll = to_wgs84(utm_frames, ugrid.crs)
    path_ll = to_wgs84([LineString(field_to_crs(geo, ugrid.crs, flown))], ugrid.crs)[0] if len(flown) > 1 else None
    lead = ([path_ll] if path_ll is not None else []) + [p for p, _ in outlines_ll]
    lead_kinds = (["path"] if path_ll is not None else []) + [label for _, label in outlines_ll]
    geoms = lead + frames_ll
    flight_attrs = {
        "kind": np.array(lead_kinds + ["footprint"] * len(frames), dtype=object),
        "weed_frac": np.array([np.nan] * len(lead) + [f.weed_fraction for f in frames], dtype=float),
        "alt_m": np.array([np.nan] * len(lead) + [np.nan if f.alt_m is None else f.alt_m for f in frames], dtype=float),
        "time_s": np.array([np.nan] * len(lead) + [f.time_s for f in frames], dtype=float),
        "flight": np.array([0] * len(lead) + [f.flight for f in frames], dtype=np.int32),
        "step": np.array([0] * len(lead) + [f.step for f in frames], dtype=np.int32),
    }
    paths.append(write_layer(run_dir / "flight.geojson", geoms, flight_attrs, crs=WGS84, driver="GeoJSON",
                             layer="flight"))  # fmt: skip
    paths.append(
        write_kml(
            run_dir / "flight.kml",
            name=mission.name,
            path_lonlat=path_ll,
            footprints=[(p, f.weed_fraction, f"flight {f.flight} step {f.step}") for p, f in zip(frames_ll, frames)],
            zones=[(p, z.weed_fraction, z.area_m2) for p, z in zip(zone_ll, zones)],
            outlines=outlines_ll,
        )
    )
    from agent.export.figure import plot_zones

    paths.append(plot_zones(run_dir / "zones.png", zones_px, ugrid, zones, treat_above=threshold))
    epsg = ugrid.crs.to_epsg()
    assert epsg is not None
    return Exported(paths, zones, geo, source, int(epsg), threshold)


def _to_crs(region: object, geo: GeoFrame, crs: object) -> object:
    """A shapely region in field metres, its every vertex carried into ``crs``."""
    import shapely

    return shapely.transform(region, lambda xy: field_to_crs(geo, crs, xy))  # type: ignore[arg-type]
