"""The GIS products of a finished run, opened with rasterio and GDAL's vector drivers (pyogrio)."""

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyogrio
import pyogrio.raw
import pytest
import rasterio
import shapely
import yaml
from pyproj import CRS, Transformer

from agent.cli import main
from agent.config import ExportConfig
from agent.export.placement import read_georef
from agent.export.raster import NODATA, utm_crs
from agent.export.run import ExportError, export_run
from agent.geo import GeoFrame
from agent.mapping.grid import Grid

ORIGIN = {"lat_deg": 52.0123, "lon_deg": 5.6543, "alt_m": 12.0}
HEADING_DEG = 30.0
MISSION = {
    "name": "gis",
    "budget_s": 90.0,
    "field": {"synthetic": {"seed": 3, "size_m": [30.0, 20.0], "n_patches": 4, "patch_radius_m": 2.5}},
    "gp": {"grid_cells": 32},
    "autopilot": {"placement": "origin", "origin": ORIGIN, "heading_deg": HEADING_DEG},
}
UTM = CRS.from_epsg(32631)  # 5.65° E, 52° N


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("gis")
    mission = tmp / "mission.yaml"
    mission.write_text(yaml.safe_dump(MISSION))
    assert main(["run", str(mission), "--output-dir", str(tmp / "runs"), "--quiet"]) == 0
    (run,) = (tmp / "runs").iterdir()
    return run


def _geo() -> GeoFrame:
    return GeoFrame(ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"], HEADING_DEG)


def _maps(run_dir: Path):
    npz = np.load(run_dir / "maps.npz")
    grid = Grid(tuple(npz["grid_origin_m"]), float(npz["grid_cell_m"]), npz["posterior_mean"].shape)
    return grid, npz["posterior_mean"], npz["posterior_variance"], npz["field_mask"], npz["zones_mean"]


def _to_utm(geo: GeoFrame, xy_m: np.ndarray) -> np.ndarray:
    lat, lon = geo.field_to_wgs84(xy_m[:, 0], xy_m[:, 1])
    e, n = Transformer.from_crs(4326, UTM, always_xy=True).transform(lon, lat)
    return np.stack([e, n], axis=1)


def _read(path: Path, layer: str | None = None):
    meta, _, wkb, fields = pyogrio.raw.read(str(path), layer=layer)
    return meta, [shapely.from_wkb(g) for g in wkb], dict(zip(meta["fields"], fields))


def _utm_area_m2(geometry) -> float:
    t = Transformer.from_crs(4326, UTM, always_xy=True)
    return shapely.transform(geometry, lambda xy: np.stack(t.transform(xy[:, 0], xy[:, 1]), axis=1)).area


def test_utm_zone_of_a_point():
    assert utm_crs(52.0, 5.65).to_epsg() == 32631
    assert utm_crs(-35.36, 149.17).to_epsg() == 32755
    assert utm_crs(0.5, -179.9).to_epsg() == 32601
    assert utm_crs(-0.5, 179.9).to_epsg() == 32760


def test_the_run_writes_every_product_and_its_place(run_dir):
    for name in (
        "weed_mean.tif",
        "weed_std.tif",
        "weed_zones.tif",
        "treatment_zones.geojson",
        "treatment_zones.shp",
        "treatment_zones.shx",
        "treatment_zones.dbf",
        "treatment_zones.prj",
        "flight.geojson",
        "flight.kml",
        "zones.png",
        "georef.json",
    ):
        assert (run_dir / name).is_file(), name
    placed = read_georef(run_dir)
    assert placed is not None
    geo, source = placed
    assert geo == _geo() and source == "autopilot.origin"


@pytest.mark.parametrize("name", ["weed_mean.tif", "weed_std.tif", "weed_zones.tif"])
def test_rasters_are_cogs_in_utm_over_the_field(run_dir, name):
    grid, mean, var, mask, zones_mean = _maps(run_dir)
    geo = _geo()
    with rasterio.open(run_dir / name) as src:
        assert src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert src.crs.to_epsg() == 32631
        assert src.nodata == NODATA and src.count == 1 and src.dtypes == ("float32",)
        px = src.res[0]
        assert src.res == (px, px) and px == pytest.approx(grid.cell_m)
        band = src.read(1)
        transform = src.transform
        bounds = src.bounds
    # the bounds hold the field's corners, and lie within a pixel of them
    rows, cols = np.nonzero(mask)
    c = grid.cell_m
    x = (cols.min() * c, (cols.max() + 1) * c)
    y = (rows.min() * c, (rows.max() + 1) * c)
    corners = _to_utm(geo, np.array([[x[0], y[0]], [x[1], y[0]], [x[1], y[1]], [x[0], y[1]]]))
    assert bounds.left <= corners[:, 0].min() < bounds.left + px
    assert bounds.right - px < corners[:, 0].max() <= bounds.right
    assert bounds.bottom <= corners[:, 1].min() < bounds.bottom + px
    assert bounds.top - px < corners[:, 1].max() <= bounds.top
    # the field turned by 30° leaves the corners of its north-up box outside it: nodata
    for r, col in ((0, 0), (0, -1), (-1, 0), (-1, -1)):
        assert band[r, col] == NODATA
    valid = band != NODATA
    # as many field pixels as field cells (same size, turned): within the pixels the edge cuts
    edge_px = 2 * (band.shape[0] + band.shape[1])
    assert abs(int(valid.sum()) - int(mask.sum())) < edge_px
    # each valid pixel holds the value of the field cell under its centre
    truth = {
        "weed_mean.tif": np.clip(mean, 0.0, 1.0),
        "weed_std.tif": np.sqrt(np.maximum(var, 0.0)),
        "weed_zones.tif": np.clip(zones_mean, 0.0, 1.0),
    }[name]
    rr, cc = np.nonzero(valid)
    pick = np.linspace(0, len(rr) - 1, 25).astype(int)
    e, n = rasterio.transform.xy(transform, rr[pick], cc[pick])
    lon, lat = Transformer.from_crs(UTM, 4326, always_xy=True).transform(e, n)
    fx, fy = geo.wgs84_to_field(np.asarray(lat), np.asarray(lon))
    iy, ix = grid.cell_of(np.stack([fx, fy], axis=1))
    assert mask[iy, ix].all()
    np.testing.assert_allclose(band[rr[pick], cc[pick]], truth[iy, ix], rtol=1e-6, atol=1e-7)
    if name != "weed_std.tif":
        assert band[valid].min() >= 0.0 and band[valid].max() <= 1.0


def test_zones_read_back_with_their_area_and_fraction(run_dir):
    settings = ExportConfig()
    for name in ("treatment_zones.geojson", "treatment_zones.shp"):
        meta, geoms, fields = _read(run_dir / name)
        assert CRS.from_user_input(meta["crs"]).to_epsg() == 4326
        assert len(geoms) >= 1 and all(g.geom_type == "Polygon" and g.is_valid for g in geoms)
        areas = np.array([_utm_area_m2(g) for g in geoms])
        np.testing.assert_allclose(fields["area_m2"], areas, rtol=1e-3)
        assert (fields["area_m2"] >= settings.min_zone_area_m2).all()
        assert (fields["weed_frac"] > 0.0).all() and (fields["weed_frac"] <= 1.0).all()
        assert list(fields["zone"]) == list(range(1, len(geoms) + 1))


def test_unbuffered_zones_are_the_raster_pixels_above_the_threshold(run_dir, tmp_path):
    threshold = 0.05
    done = export_run(run_dir, ExportConfig(treat_above=threshold, buffer_m=0.0, min_zone_area_m2=0.0))
    with rasterio.open(run_dir / "weed_zones.tif") as src:
        band, px = src.read(1), src.res[0]
    above = (band != NODATA) & (band > threshold)
    _, geoms, fields = _read(run_dir / "treatment_zones.shp")
    total_m2 = sum(_utm_area_m2(g) for g in geoms)
    assert total_m2 == pytest.approx(above.sum() * px * px, rel=1e-4)
    assert sum(z.area_m2 for z in done.zones) == pytest.approx(above.sum() * px * px, rel=1e-9)
    # each zone's fraction is the mean of its pixels, all above the threshold
    assert (fields["weed_frac"] > threshold).all()
    # buffered zones (the mission's default 0.5 m) cover more ground than the bare pixels
    buffered = export_run(run_dir)
    assert sum(z.area_m2 for z in buffered.zones) > total_m2


def test_a_treat_share_lowers_the_threshold_until_the_zones_hold_that_share_of_the_mapped_weed(run_dir):
    _, _, _, mask, zones_mean = _maps(run_dir)
    cells = np.clip(zones_mean[mask], 0.0, 1.0)
    plain = export_run(run_dir, ExportConfig(buffer_m=0.0, min_zone_area_m2=0.0))
    held = cells[cells > plain.treat_above].sum() / cells.sum()
    assert plain.treat_above == 0.05 and held < 0.99  # the fixture's map has weed below the threshold
    shared = export_run(run_dir, ExportConfig(buffer_m=0.0, min_zone_area_m2=0.0, treat_share=0.99))
    assert shared.treat_above < 0.05
    assert cells[cells > shared.treat_above].sum() >= 0.99 * cells.sum()
    assert sum(z.area_m2 for z in shared.zones) > sum(z.area_m2 for z in plain.zones)
    export_run(run_dir)  # the mission's own zones back for the other tests


def test_zones_from_the_map_alone_are_the_means(run_dir):
    _, mean, _, mask, zones_mean = _maps(run_dir)
    assert not np.allclose(mean[mask], zones_mean[mask])  # the frames saw what the mean smooths
    from_map = export_run(run_dir, ExportConfig(zones_from="map"))
    with rasterio.open(run_dir / "weed_zones.tif") as src:
        zones_band = src.read(1)
    with rasterio.open(run_dir / "weed_mean.tif") as src:
        assert np.array_equal(zones_band, src.read(1))
    from_frames = export_run(run_dir)  # the mission's own zones back for the other tests
    assert [z.area_m2 for z in from_map.zones] != [z.area_m2 for z in from_frames.zones]


def _expected_weed_m2(run_dir: Path, key: str) -> float:
    grid, *_ = _maps(run_dir)
    npz = np.load(run_dir / "maps.npz")
    mask = npz["field_mask"]
    return float(np.clip(npz[key], 0.0, 1.0)[mask].sum()) * grid.cell_m**2


def test_the_summarys_weed_area_is_read_from_the_map_the_zones_are_drawn_from(run_dir, tmp_path):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["expected_weed_m2"] == pytest.approx(_expected_weed_m2(run_dir, "zones_mean"))
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({**MISSION, "export": {"zones_from": "map"}}))
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (from_map,) = (tmp_path / "runs").iterdir()
    summary = json.loads((from_map / "summary.json").read_text())
    assert summary["expected_weed_m2"] == pytest.approx(_expected_weed_m2(from_map, "posterior_mean"))
    assert summary["expected_weed_m2"] != pytest.approx(_expected_weed_m2(from_map, "zones_mean"))


def test_a_finer_pixel_is_the_same_map_on_more_pixels(run_dir):
    with rasterio.open(run_dir / "weed_mean.tif") as src:
        coarse, coarse_px = src.read(1), src.res[0]
    export_run(run_dir, ExportConfig(pixel_m=0.2))
    with rasterio.open(run_dir / "weed_mean.tif") as src:
        fine, bounds = src.read(1), src.bounds
        assert src.res == pytest.approx((0.2, 0.2))
    # the same ground: field area within the pixels the edge cuts, the same weed values
    area_fine, area_coarse = (fine != NODATA).sum() * 0.04, (coarse != NODATA).sum() * coarse_px**2
    assert area_fine == pytest.approx(area_coarse, rel=0.1)
    _, mean, _, mask, _ = _maps(run_dir)
    cells = np.clip(mean[mask], 0.0, 1.0).astype(np.float32)
    assert np.isin(fine[fine != NODATA], cells).all()  # each pixel a field cell's value, none made up
    assert bounds.right - bounds.left < coarse.shape[1] * coarse_px + 0.2
    export_run(run_dir)


def test_a_threshold_above_the_map_gives_no_zone_but_valid_files(run_dir):
    done = export_run(run_dir, ExportConfig(treat_above=0.99))
    assert done.zones == []
    for name in ("treatment_zones.geojson", "treatment_zones.shp"):
        meta, geoms, _ = _read(run_dir / name)
        assert geoms == [] and CRS.from_user_input(meta["crs"]).to_epsg() == 4326
    assert pyogrio.read_info(run_dir / "treatment_zones.shp")["geometry_type"] == "Polygon"  # a sprayer's import checks
    export_run(run_dir)  # the mission's own zones back for the other tests


def test_flight_geojson_and_kml_hold_the_path_and_the_footprints(run_dir):
    steps = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    steps = [r for r in steps if r.get("kind") == "step"]
    frames = [r for r in steps if r.get("observations") and r.get("footprint")]
    meta, geoms, fields = _read(run_dir / "flight.geojson")
    assert CRS.from_user_input(meta["crs"]).to_epsg() == 4326
    kinds = list(fields["kind"])
    assert kinds.count("path") == 1 and kinds.count("footprint") == len(frames) > 0
    path = geoms[kinds.index("path")]
    assert path.geom_type == "LineString" and len(path.coords) == len(steps)
    geo = _geo()
    first = _to_utm(geo, np.array([[steps[0]["x_m"], steps[0]["y_m"]]]))[0]
    t = Transformer.from_crs(4326, UTM, always_xy=True)
    assert np.hypot(*(np.array(t.transform(*path.coords[0])) - first)) < 0.01
    polys = [g for g, k in zip(geoms, kinds) if k == "footprint"]
    for poly, frame in zip(polys, frames):
        side = frame["footprint"]["side_m"]
        assert _utm_area_m2(poly) == pytest.approx(side * side, rel=0.01)
        centre = _to_utm(geo, np.array([[frame["footprint"]["x_m"], frame["footprint"]["y_m"]]]))[0]
        c = shapely.transform(poly, lambda xy: np.stack(t.transform(xy[:, 0], xy[:, 1]), axis=1)).centroid
        assert math.hypot(c.x - centre[0], c.y - centre[1]) < 0.01
    weed = [f for f, k in zip(fields["weed_frac"], kinds) if k == "footprint"]
    np.testing.assert_allclose(weed, [np.mean(f["observations"]["weed_fraction"]) for f in frames], atol=1e-9)

    # the KML: GDAL reads its three folders, and its footprints sit where the GeoJSON's do
    _, kml_path, _ = _read(run_dir / "flight.kml", layer="path")
    assert len(kml_path) == 1 and len(kml_path[0].coords) == len(steps)
    _, kml_frames, _ = _read(run_dir / "flight.kml", layer="footprints")
    assert len(kml_frames) == len(frames)
    assert kml_frames[0].centroid.distance(polys[0].centroid) < 1e-6
    _, kml_zones, _ = _read(run_dir / "flight.kml", layer="treatment zones")
    _, zones, _ = _read(run_dir / "treatment_zones.geojson")
    assert len(kml_zones) == len(zones)
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(run_dir / "flight.kml").getroot()
    assert len(root.findall(".//k:Placemark", ns)) == 1 + len(frames) + len(zones)


def test_export_command_on_a_finished_run(run_dir, capsys):
    (run_dir / "weed_mean.tif").unlink()
    assert main(["export", str(run_dir)]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "treatment zone(s) above a weed fraction of 0.05" in err and "EPSG:32631" in err
    with rasterio.open(run_dir / "weed_mean.tif") as src:
        assert src.crs.to_epsg() == 32631


def test_export_refuses_what_is_not_a_finished_run(tmp_path, run_dir, capsys):
    assert main(["export", str(tmp_path)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "not a run directory" in err and "Traceback" not in err
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    for name in ("mission.yaml", "log.jsonl"):
        (unfinished / name).write_bytes((run_dir / name).read_bytes())
    with pytest.raises(ExportError, match="no maps.npz"):
        export_run(unfinished)  # the files alone: a run that did not finish has no map to export
    # the command rebuilds the map of a run that died from its log, as --resume would, and exports it
    assert main(["export", str(unfinished)]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "did not finish (no maps.npz): its map rebuilt from log.jsonl" in said
    assert (unfinished / "maps.npz").is_file()
    nothing = tmp_path / "nothing"  # neither maps nor a log: refused, saying what is missing
    nothing.mkdir()
    (nothing / "mission.yaml").write_bytes((run_dir / "mission.yaml").read_bytes())
    assert main(["export", str(nothing)]) == 2
    assert "log.jsonl: No such file or directory" in " ".join(capsys.readouterr().err.split())
    (unfinished / "maps.npz").write_bytes((run_dir / "maps.npz").read_bytes())
    (unfinished / "georef.json").write_text('{"lat_deg": "north"}')
    with pytest.raises(ExportError, match="expected lat_deg, lon_deg"):
        export_run(unfinished)


def test_a_simulated_run_at_home_is_placed_at_the_default_home(tmp_path):
    at_home = {k: v for k, v in MISSION.items() if k != "autopilot"}
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({**at_home, "budget_s": 20.0}))
    assert main(["run", str(mission), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    placed = read_georef(run)
    assert placed is not None and placed[1].startswith("default home")
    with rasterio.open(run / "weed_mean.tif") as src:
        assert src.crs.to_epsg() == 32755  # ArduPilot SITL's home, Canberra


@pytest.mark.parametrize(
    ("section", "needle"),
    [
        ({"treat_above": 1.5}, "export.treat_above"),
        ({"buffer_m": -1}, "export.buffer_m"),
        ({"min_zone_area_m2": -3}, "export.min_zone_area_m2"),
        ({"pixel_m": 0}, "export.pixel_m"),
        ({"treat_share": 0}, "export.treat_share"),
        ({"treat_share": 1.5}, "export.treat_share"),
        ({"sprayer": "x"}, "unknown key 'sprayer' in 'export'"),
    ],
)
def test_bad_export_settings_are_named(tmp_path, capsys, section, needle):
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({**MISSION, "export": section}))
    assert main(["validate", str(mission)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "Traceback" not in err, err
