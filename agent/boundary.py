"""A grower's field boundary and its no-fly zones: read from GIS files, checked, placed in field metres.

Reading (WGS84 longitude/latitude out, shapely geometries with x = longitude as GeoJSON has it):

* GeoJSON, KML, KMZ, Shapefile (``.shp`` or a zipped set) through GDAL (pyogrio); a zip is opened
  with GDAL's ``/vsizip/``. GeoJSON (RFC 7946) and KML are WGS84 by definition; a Shapefile's
  ``.prj`` (any declared CRS) is honoured by reprojecting with pyproj; a Shapefile without one is
  taken as WGS84 only when its coordinates fit longitude/latitude ranges, with a warning.
* QGroundControl ``.plan`` files (QGC's own JSON, read with ``json``): the survey polygons of its
  "survey" complex items, its geofence polygons (inclusion or exclusion) and circles, and its
  planned home. Vertices there are ``[lat, lon]``.

Every refusal is a ``BoundaryError`` of one line naming the file (and the feature), what was wrong
and what is allowed.

Placing (``place``): the outline and the no-fly zones go into a field frame (``agent.geo.GeoFrame``)
anchored at the outline's centroid, its +x axis along the outline's dominant edge direction (or a
given heading), shifted so that the outline's bounding box starts at (0, 0).
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from pyproj import CRS, Geod, Transformer
from shapely.geometry import Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from agent.extras import require
from agent.geo import GeoFrame

WGS84 = CRS.from_epsg(4326)
GEOD = Geod(ellps="WGS84")
MIN_AREA_M2 = 1.0  # a polygon smaller than this is refused
DOMINANT_EDGE_TOLERANCE_DEG = 5.0  # edges within this of each other count as one direction
CIRCLE_CHORD_EXCESS_M = 0.05  # a circle's circumscribed polygon lies at most this far outside it
MITRE_LIMIT = 2.0  # a grown no-fly polygon's corners: mitred, bevelled beyond twice the margin


class BoundaryError(ValueError):
    """A boundary or no-fly zone refused: one line naming the file (and feature), the fault and what is allowed.

    Line breaks in what is quoted (a library's message) are folded into spaces."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


@dataclass(frozen=True)
class NamedPolygon:
    """One polygon read from a file, in WGS84 (x = longitude, y = latitude).

    ``name`` is the feature's ``name``/``Name`` attribute (KML's ``<name>``), ``id`` its ``id``
    attribute (KML's Placemark id) or else its FID, ``index`` its position in the layer (0-based),
    ``part`` its part number when a MultiPolygon's parts were taken one by one. ``warnings`` says
    what was assumed on reading it (a CRS taken as WGS84, a polygon made valid)."""

    polygon: Polygon
    source: str
    name: str | None = None
    id: str | None = None
    index: int = 0
    layer: str | None = None
    part: int | None = None
    warnings: tuple[str, ...] = ()

    def describe(self) -> str:
        """``file: feature #i 'name' (id ...)`` for messages."""
        return f"{self.source}: {_feature_label(self.index, self.name, self.id, self.part)}"


@dataclass(frozen=True)
class Circle:
    """A circle on the ground: centre in WGS84 degrees, radius in metres, whether it is a fence
    inclusion (a no-fly circle has ``inclusion=False``)."""

    lon_deg: float
    lat_deg: float
    radius_m: float
    inclusion: bool = False
    name: str | None = None
    source: str = "inline circle"

    def __post_init__(self) -> None:
        where = f"{self.source}: circle {self.name!r}" if self.name else f"{self.source}: circle"
        if not all(math.isfinite(v) for v in (self.lon_deg, self.lat_deg, self.radius_m)):
            raise BoundaryError(
                f"{where}: centre ({self.lon_deg}, {self.lat_deg}) or radius {self.radius_m} m not finite; "
                "finite numbers are needed"
            )
        if not (-180.0 <= self.lon_deg <= 180.0 and -90.0 < self.lat_deg < 90.0):
            raise BoundaryError(
                f"{where}: centre lon {self.lon_deg}, lat {self.lat_deg} outside the ranges "
                "lon [-180, 180], lat (-90, 90)"
            )
        if self.radius_m <= 0.0:
            raise BoundaryError(f"{where}: radius {self.radius_m} m; a radius > 0 m is needed")


@dataclass(frozen=True)
class PlanFile:
    """What a QGroundControl ``.plan`` holds of areas (all WGS84, x = longitude).

    ``survey``: the polygons of its survey complex items, in mission order; ``inclusions`` and
    ``exclusions``: its geofence polygons; ``circles``: its geofence circles (inclusion or not);
    ``planned_home``: (lon, lat) of ``mission.plannedHomePosition`` when present."""

    source: str
    survey: list[NamedPolygon]
    inclusions: list[NamedPolygon]
    exclusions: list[NamedPolygon]
    circles: list[Circle]
    planned_home: tuple[float, float] | None = None

    def area(self, feature: int | None = None) -> NamedPolygon:
        """The polygon that becomes the mission area: the survey polygon when there is exactly one,
        else the single inclusion fence; ``feature`` picks one by its index among the survey
        polygons (or, when there are none, among the inclusion fences)."""
        pool, kind = (self.survey, "survey polygon") if self.survey else (self.inclusions, "inclusion fence polygon")
        if not pool:
            raise BoundaryError(
                f"{self.source}: no survey polygon and no inclusion fence polygon; the area comes from a "
                "survey complex item's polygon or a geofence polygon with inclusion true"
            )
        if feature is None:
            if len(pool) == 1:
                return pool[0]
            raise BoundaryError(
                f"{self.source}: {len(pool)} {kind}s, pass feature= (their index, 0..{len(pool) - 1}) to pick one"
            )
        if isinstance(feature, bool) or not isinstance(feature, int) or not 0 <= feature < len(pool):
            raise BoundaryError(
                f"{self.source}: feature {feature!r} is not an index among the {len(pool)} {kind}s (0..{len(pool) - 1})"
            )
        return pool[feature]

    def no_fly_zones(self) -> list[NamedPolygon | Circle]:
        """The fence's exclusion polygons and exclusion circles."""
        return [*self.exclusions, *(c for c in self.circles if not c.inclusion)]


@dataclass(frozen=True)
class PlacedArea:
    """The field in field metres.

    ``frame`` maps field metres <-> WGS84; ``outline_m`` is the outline (counter-clockwise, starting
    at the vertex nearest the bounding box's origin; holes kept); ``exclusions_m`` the no-fly zones
    grown by the margin, in the order given; ``size_m`` the bounding box's (width, height), which
    starts at (0, 0); ``area_ha`` the outline's area; ``x_axis`` how the +x axis was chosen;
    ``warnings`` what was assumed or is worth a look (a no-fly zone outside the outline);
    ``exclusion_names`` says which zone each of ``exclusions_m`` is (for messages)."""

    frame: GeoFrame
    outline_m: Polygon
    exclusions_m: list[Polygon]
    size_m: tuple[float, float]
    area_ha: float
    x_axis: str
    outline_lonlat: Polygon
    source: str = "outline"
    warnings: list[str] = field(default_factory=list)
    exclusion_names: list[str] = field(default_factory=list)


# ---- validity -------------------------------------------------------------------------------


def _feature_label(index: int | None, name: str | None, fid: str | None, part: int | None = None) -> str:
    label = "feature" if index is None else f"feature #{index}"
    if name:
        label += f" {name!r}"
    if fid is not None:
        label += f" (id {fid!r})"
    if part is not None:
        label += f" part {part}"
    return label


def _located(reason: str) -> tuple[str, tuple[float, float] | None]:
    """GEOS's validity reason ``"Self-intersection[x y]"`` -> (``"Self-intersection"``, (x, y))."""
    m = re.fullmatch(r"\s*(.*?)\s*\[\s*(\S+)\s+(\S+)\s*\]\s*", reason)
    if m is None:
        return reason, None
    try:
        return m.group(1), (float(m.group(2)), float(m.group(3)))
    except ValueError:
        return m.group(1), None


def _polygon_parts(geom: BaseGeometry) -> list[Polygon]:
    return [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and not p.is_empty]


def _canonical(poly: Polygon) -> Polygon:
    """Repeated vertices dropped, exterior counter-clockwise and holes clockwise."""
    return orient(shapely.remove_repeated_points(poly), 1.0)


def _checked(
    poly: Polygon,
    where: str,
    *,
    make_valid: bool,
    lonlat: bool,
    warnings: list[str],
) -> Polygon:
    """``poly`` checked (finite, in range when ``lonlat``, at least 1 m², valid), or ``BoundaryError``.

    With ``make_valid`` an invalid polygon is repaired by shapely's ``make_valid`` and its largest
    polygon part kept (said in ``warnings``)."""
    unit = "lon, lat" if lonlat else "x, y m"
    if poly.is_empty:
        raise BoundaryError(f"{where}: an empty polygon; a polygon of at least 3 vertices is needed")
    xy = shapely.get_coordinates(poly)
    bad = ~np.isfinite(xy).all(axis=1)
    if bad.any():
        raise BoundaryError(
            f"{where}: vertex {int(np.argmax(bad))} is not finite ({xy[bad][0][0]}, {xy[bad][0][1]}); "
            "finite coordinates are needed"
        )
    if lonlat:
        out = ~((np.abs(xy[:, 0]) <= 180.0) & (np.abs(xy[:, 1]) < 90.0))
        if out.any():
            k = int(np.argmax(out))
            raise BoundaryError(
                f"{where}: vertex {k} at lon {xy[k, 0]}, lat {xy[k, 1]} is outside the ranges lon [-180, 180], "
                "lat (-90, 90); WGS84 longitude/latitude in degrees is needed"
            )
        if np.ptp(xy[:, 0]) > 180.0:
            raise BoundaryError(
                f"{where}: longitudes span {np.ptp(xy[:, 0]):.1f}° (the polygon crosses the antimeridian); "
                "a field on one side of ±180° is needed"
            )
    n_vertices = len(shapely.get_coordinates(shapely.remove_repeated_points(poly.exterior))) - 1
    if n_vertices < 3:
        raise BoundaryError(f"{where}: {max(n_vertices, 0)} distinct vertices; at least 3 are needed")

    def area_m2(g: BaseGeometry) -> float:
        parts = _polygon_parts(g)
        if lonlat:
            return float(sum(abs(GEOD.geometry_area_perimeter(p)[0]) for p in parts))
        return float(sum(p.area for p in parts))

    repaired = shapely.make_valid(poly) if not poly.is_valid else poly
    area = area_m2(repaired)
    if area < MIN_AREA_M2:
        raise BoundaryError(
            f"{where}: area {area:.3g} m²; a polygon of at least {MIN_AREA_M2:g} m² is needed"
            + (" (all its vertices lie on one line)" if area == 0.0 else "")
        )
    if not poly.is_valid:
        reason, at = _located(shapely.is_valid_reason(poly))
        digits = 7 if lonlat else 3
        place_text = "" if at is None else f" at {at[0]:.{digits}f}, {at[1]:.{digits}f} ({unit})"
        what = "self-intersection" if "self-intersection" in reason.lower() else f"invalid polygon ({reason})"
        if not make_valid:
            raise BoundaryError(
                f"{where}: {what}{place_text}; a simple polygon is needed (or pass make_valid=True to keep the "
                "largest part of its repair)"
            )
        parts = _polygon_parts(repaired)
        largest = max(parts, key=area_m2)
        warnings.append(
            f"{where}: {what}{place_text}: made valid, kept the largest of {len(parts)} part(s) "
            f"({area_m2(largest):.1f} m² of {area:.1f} m²)"
        )
        poly = largest
        if area_m2(poly) < MIN_AREA_M2:
            raise BoundaryError(f"{where}: its largest valid part is under {MIN_AREA_M2:g} m²; a larger one is needed")
    return _canonical(poly)


def _as_vertices(vertices: Sequence[Sequence[float]], where: str) -> Polygon:
    try:
        xy = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BoundaryError(
            f"{where}: vertices are not pairs of numbers ({e}); a list of (x, y) pairs is needed"
        ) from e
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise BoundaryError(f"{where}: vertices of shape {xy.shape}; a list of (x, y) pairs is needed")
    if len(xy) < 3:
        raise BoundaryError(f"{where}: {len(xy)} vertices; at least 3 are needed")
    bad = ~np.isfinite(xy).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise BoundaryError(
            f"{where}: vertex {k} is not finite ({xy[k, 0]}, {xy[k, 1]}); finite coordinates are needed"
        )
    return Polygon(xy)


def polygon_from_lonlat(
    vertices: Sequence[Sequence[float]], *, where: str = "inline polygon", make_valid: bool = False
) -> Polygon:
    """An inline polygon of (lon, lat) vertices in degrees (x first, as GeoJSON has it), checked like a file's:
    finite, in range, at least 1 m², simple (``make_valid`` as in ``read_polygons``)."""
    return _checked(_as_vertices(vertices, where), where, make_valid=make_valid, lonlat=True, warnings=[])


def polygon_from_field_m(
    vertices: Sequence[Sequence[float]], *, where: str = "inline polygon", make_valid: bool = False
) -> Polygon:
    """An inline polygon of (x, y) vertices in field metres, checked: finite, at least 1 m², simple."""
    return _checked(_as_vertices(vertices, where), where, make_valid=make_valid, lonlat=False, warnings=[])


# ---- vector files (GDAL) ------------------------------------------------------------------------


@dataclass
class _Feature:
    index: int
    fid: str
    name: str | None
    id: str | None
    geometry: BaseGeometry | None
    radius_m: float | None
    layer: str


def _text(value: Any) -> str | None:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return None
    s = str(value).strip()
    return s or None


def _radius(path: Path, column: Any, k: int) -> float | None:
    """Feature ``k``'s ``radius_m`` attribute (metres), None where there is none."""
    if column is None or _text(column[k]) is None:
        return None
    try:
        return float(column[k])
    except (TypeError, ValueError) as e:
        raise BoundaryError(f"{path}: feature #{k}: radius_m {column[k]!r} is not a number of metres") from e


def _datasets(path: Path, layer: str | None) -> list[tuple[str, str | None]]:
    """(GDAL path, layer name or None) to read: a ``.zip`` is opened through ``/vsizip/``, each of its
    Shapefiles a layer named by its stem."""
    if path.suffix.lower() != ".zip":
        return [(str(path), layer)]
    try:
        with zipfile.ZipFile(path) as z:
            members = [n for n in z.namelist() if n.lower().endswith(".shp") and not n.startswith("__MACOSX/")]
    except (OSError, zipfile.BadZipFile) as e:
        raise BoundaryError(f"{path}: not a readable zip ({e}); a zipped Shapefile set is needed") from e
    if not members:
        raise BoundaryError(f"{path}: the zip holds no .shp; a zipped Shapefile set (.shp, .shx, .dbf, .prj) is needed")
    stems = {Path(m).stem: m for m in members}
    if layer is not None:
        if layer not in stems:
            raise BoundaryError(f"{path}: no Shapefile {layer!r} in the zip; it holds {', '.join(map(repr, stems))}")
        members = [stems[layer]]
    return [(f"/vsizip/{path.resolve()}/{m}", None) for m in members]


def _read_layers(path: Path, layer: str | None) -> list[tuple[list[_Feature], list[str]]]:
    """Every layer (or the one named) of the file: its features in WGS84 and what was assumed reading it."""
    require("pyogrio", f"reading a boundary file ({path.name})")
    import pyogrio
    import pyogrio.raw

    if not path.exists():
        raise BoundaryError(f"{path}: no such file")
    out: list[tuple[list[_Feature], list[str]]] = []
    for gdal_path, only in _datasets(path, layer):
        try:
            names = [str(n) for n, _ in pyogrio.list_layers(gdal_path)]
        except Exception as e:  # GDAL's DataSourceError and friends
            raise BoundaryError(
                f"{path}: GDAL cannot open it ({e}); GeoJSON, KML, KMZ, a Shapefile or a zipped Shapefile is needed"
            ) from e
        if only is not None and only not in names:
            raise BoundaryError(f"{path}: no layer {only!r}; it holds {', '.join(map(repr, names))}")
        for name in [only] if only is not None else names:
            try:
                meta, fids, wkb, values = pyogrio.raw.read(gdal_path, layer=name, force_2d=True, return_fids=True)
            except Exception as e:  # GDAL's errors reading a damaged layer
                raise BoundaryError(
                    f"{path}: layer {name!r} cannot be read ({e}); a readable vector file is needed"
                ) from e
            columns = {str(c): v for c, v in zip(meta["fields"], values)}
            by_lower = {c.lower(): c for c in columns}
            name_col = columns.get("name", columns.get("Name", columns.get(by_lower.get("name", ""))))
            id_col = columns.get("id", columns.get(by_lower.get("id", "")))
            radius_col = columns.get("radius_m")
            feats = [
                _Feature(
                    index=k,
                    fid=str(fids[k]),
                    name=_text(name_col[k]) if name_col is not None else None,
                    id=_text(id_col[k]) if id_col is not None else None,
                    geometry=None if wkb[k] is None else shapely.from_wkb(wkb[k]),
                    radius_m=_radius(path, radius_col, k),
                    layer=name,
                )
                for k in range(len(fids))
            ]
            out.append((feats, _to_wgs84(path, feats, meta.get("crs"))))
    return out


def _to_wgs84(path: Path, feats: list[_Feature], crs_text: str | None) -> list[str]:
    """Reprojects the features' geometries from the layer's declared CRS; an undeclared one is taken as
    WGS84 when every coordinate fits lon/lat ranges (a warning), else refused."""
    geoms = [f.geometry for f in feats if f.geometry is not None and not f.geometry.is_empty]
    if not geoms:
        return []
    if crs_text is None:
        xy = np.concatenate([shapely.get_coordinates(g) for g in geoms])
        finite = xy[np.isfinite(xy).all(axis=1)]
        if len(finite) and ((np.abs(finite[:, 0]) <= 180.0) & (np.abs(finite[:, 1]) <= 90.0)).all():
            return [f"{path}: no CRS declared (no .prj); its coordinates fit longitude/latitude, taken as WGS84"]
        k = int(np.argmax(~((np.abs(xy[:, 0]) <= 180.0) & (np.abs(xy[:, 1]) <= 90.0))))
        raise BoundaryError(
            f"{path}: a CRS that is not geographic and not declared (no .prj; coordinates reach {xy[k, 0]}, "
            f"{xy[k, 1]}); WGS84 lon/lat or a declared CRS (a .prj beside the .shp) is needed"
        )
    try:
        crs = CRS.from_user_input(crs_text)
    except Exception as e:  # pyproj's CRSError
        raise BoundaryError(f"{path}: its CRS is not understood ({e}); a CRS PROJ knows is needed") from e
    if crs.equals(WGS84, ignore_axis_order=True):
        return []
    t = Transformer.from_crs(crs, WGS84, always_xy=True)

    def reproject(xy: np.ndarray) -> np.ndarray:
        lon, lat = t.transform(xy[:, 0], xy[:, 1])
        return np.stack([lon, lat], axis=1)

    for f in feats:
        if f.geometry is not None and not f.geometry.is_empty:
            f.geometry = shapely.transform(f.geometry, reproject)
    return []


def _kinds(feats: list[_Feature]) -> str:
    kinds = sorted({f.geometry.geom_type for f in feats if f.geometry is not None and not f.geometry.is_empty})
    return ", ".join(kinds) if kinds else "no geometry"


def _is_polygonal(f: _Feature) -> bool:
    return f.geometry is not None and bool(_polygon_parts(f.geometry))


def _listing(feats: list[_Feature]) -> str:
    return ", ".join(_feature_label(f.index, f.name, f.id if f.id is not None else f.fid) for f in feats)


def _select(path: Path, feats: list[_Feature], feature: str | int) -> _Feature:
    """The feature ``feature`` names: an int is its index in the layer; a string its name, else its
    ``id`` attribute, else its FID."""
    if isinstance(feature, bool):
        raise BoundaryError(f"{path}: feature {feature!r}; a name, an id or an index (int) is needed")
    if isinstance(feature, int):
        if not 0 <= feature < len(feats):
            raise BoundaryError(
                f"{path}: feature index {feature} out of range; the layer holds {len(feats)} features "
                f"(0..{len(feats) - 1})"
            )
        return feats[feature]
    key = str(feature)
    for attr in ("name", "id", "fid"):
        hits = [f for f in feats if getattr(f, attr) == key]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise BoundaryError(
                f"{path}: {len(hits)} features with {attr} {key!r} ({_listing(hits)}); pick one by id or index"
            )
    polys = [f for f in feats if _is_polygonal(f)] or feats
    raise BoundaryError(f"{path}: no feature named {key!r} (by name, id or FID); it holds {_listing(polys)}")


def _parts_of(
    path: Path, f: _Feature, *, all_parts: bool, make_valid: bool, base_warnings: list[str]
) -> list[NamedPolygon]:
    label = f"{path}: {_feature_label(f.index, f.name, f.id)}"
    g = f.geometry
    if g is None or g.is_empty:
        raise BoundaryError(f"{label}: has no geometry; a Polygon is needed")
    parts = _polygon_parts(g)
    if not parts:
        raise BoundaryError(f"{label}: is a {g.geom_type}; a Polygon (or a one-part MultiPolygon) is needed")
    warnings = list(base_warnings)
    others = len(shapely.get_parts(g)) - len(parts)
    if others:
        warnings.append(f"{label}: {others} non-polygon part(s) of its {g.geom_type} ignored")
    if len(parts) > 1 and not all_parts:
        raise BoundaryError(
            f"{label}: a {g.geom_type} of {len(parts)} polygons; one polygon is needed (split the feature, or "
            "pass all_parts=True to take each part)"
        )
    out = []
    for k, p in enumerate(parts):
        part = k if len(parts) > 1 else None
        where = f"{path}: {_feature_label(f.index, f.name, f.id, part)}"
        w = list(warnings)
        poly = _checked(p, where, make_valid=make_valid, lonlat=True, warnings=w)
        out.append(NamedPolygon(poly, str(path), f.name, f.id or f.fid, f.index, f.layer, part, tuple(w)))
    return out


def _one_layer(
    path: Path, layers: list[tuple[list[_Feature], list[str]]], wanted: str
) -> tuple[list[_Feature], list[str]]:
    """The one layer holding features of the wanted kind ("polygon" or "no-fly") when no layer was named."""

    def holds(feats: list[_Feature]) -> bool:
        if wanted == "polygon":
            return any(_is_polygonal(f) for f in feats)
        return any(f.geometry is not None and not f.geometry.is_empty for f in feats)

    with_kind = [(feats, w) for feats, w in layers if holds(feats)]
    if len(with_kind) == 1:
        return with_kind[0]
    if not with_kind:
        found = ", ".join(_kinds(feats) for feats, _ in layers) or "no layer"
        needed = "polygon features are" if wanted == "polygon" else "polygons, or points with a radius, are"
        raise BoundaryError(f"{path}: no {wanted} features (it holds {found}); {needed} needed")
    names = ", ".join(repr(feats[0].layer) for feats, _ in with_kind)
    raise BoundaryError(f"{path}: {len(with_kind)} layers hold {wanted} features ({names}); pass layer= to pick one")


def read_polygons(
    path: str | Path,
    *,
    feature: str | int | None = None,
    layer: str | None = None,
    all_features: bool = False,
    all_parts: bool = False,
    make_valid: bool = False,
) -> list[NamedPolygon]:
    """The polygons of a GeoJSON, KML, KMZ, Shapefile or zipped Shapefile, in WGS84.

    ``feature`` picks one feature: a string matches its name (``name``/``Name``, KML's ``<name>``),
    else its ``id`` attribute, else its FID; an int is its index in the layer. Without ``feature`` the
    layer must hold exactly one polygon feature (else the error lists them), unless ``all_features``
    asks for every polygon feature. A MultiPolygon of one part is that polygon; of several, an error
    unless ``all_parts`` (then each part is returned). ``layer`` names the layer (for a zip: the
    Shapefile's stem) where the file holds several. ``make_valid``: repair an invalid polygon and keep
    its largest part (with a warning) instead of refusing it."""
    path = Path(path)
    if path.suffix.lower() == ".plan":
        raise BoundaryError(f"{path}: a QGroundControl plan; read it with read_plan (or read_area)")
    if all_features and feature is not None:
        raise BoundaryError(f"{path}: feature={feature!r} with all_features=True; give one or the other")
    layers = _read_layers(path, layer)
    feats, warnings = _one_layer(path, layers, "polygon")
    if feature is not None:
        chosen = [_select(path, feats, feature)]
    else:
        chosen = [f for f in feats if _is_polygonal(f)]
        if len(chosen) > 1 and not all_features:
            raise BoundaryError(
                f"{path}: {len(chosen)} polygon features, feature= needed (a name, id or index): {_listing(chosen)}"
            )
    return [
        p
        for f in chosen
        for p in _parts_of(path, f, all_parts=all_parts, make_valid=make_valid, base_warnings=warnings)
    ]


def read_no_fly(
    path: str | Path,
    *,
    layer: str | None = None,
    point_radius_m: float | None = None,
    make_valid: bool = False,
) -> list[NamedPolygon | Circle]:
    """Every no-fly zone of a file: a ``.plan``'s exclusion polygons and circles; a vector file's polygon
    features (each part of a MultiPolygon) and its points as circles of radius ``radius_m`` (the feature's
    attribute) or else ``point_radius_m``. Lines are refused."""
    path = Path(path)
    if path.suffix.lower() == ".plan":
        return read_plan(path, make_valid=make_valid).no_fly_zones()
    feats, warnings = _one_layer(path, _read_layers(path, layer), "no-fly")
    out: list[NamedPolygon | Circle] = []
    for f in feats:
        g = f.geometry
        if g is None or g.is_empty:
            continue
        label = f"{path}: {_feature_label(f.index, f.name, f.id)}"
        if isinstance(g, Point):
            radius = f.radius_m if f.radius_m is not None else point_radius_m
            if radius is None:
                raise BoundaryError(
                    f"{label}: a Point with no radius; a radius_m attribute or point_radius_m= is needed"
                )
            out.append(Circle(float(g.x), float(g.y), float(radius), False, f.name, str(path)))
        elif _is_polygonal(f):
            out.extend(_parts_of(path, f, all_parts=True, make_valid=make_valid, base_warnings=warnings))
        else:
            raise BoundaryError(f"{label}: a {g.geom_type}; a no-fly zone is a Polygon or a Point with a radius")
    return out


# ---- QGroundControl .plan ------------------------------------------------------------------------


def _plan_polygon(path: Path, vertices: Any, label: str, make_valid: bool, index: int) -> NamedPolygon:
    where = f"{path}: {label}"
    if not isinstance(vertices, list) or not all(
        isinstance(v, list) and len(v) >= 2 and all(isinstance(c, int | float) for c in v[:2]) for v in vertices
    ):
        raise BoundaryError(
            f"{where}: the polygon is not a list of [lat, lon] pairs; QGC's [lat, lon] vertices are needed"
        )
    if len(vertices) < 3:
        raise BoundaryError(f"{where}: {len(vertices)} vertices; at least 3 are needed")
    warnings: list[str] = []
    poly = Polygon([(float(v[1]), float(v[0])) for v in vertices])
    poly = _checked(poly, where, make_valid=make_valid, lonlat=True, warnings=warnings)
    return NamedPolygon(poly, str(path), label, None, index, None, None, tuple(warnings))


def read_plan(path: str | Path, *, make_valid: bool = False) -> PlanFile:
    """The areas of a QGroundControl ``.plan``: survey polygons (``mission.items[k].polygon`` of items
    with ``complexItemType`` "survey"), geofence polygons (``geoFence.polygons[k]``, ``inclusion``
    true/false) and circles (``geoFence.circles[k].circle`` with ``center`` [lat, lon] and ``radius``
    in metres), and ``mission.plannedHomePosition``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise BoundaryError(f"{path}: cannot be read ({e.strerror or e})") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BoundaryError(f"{path}: not JSON ({e}); a QGroundControl .plan (JSON) is needed") from e
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        kind = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
        raise BoundaryError(f"{path}: fileType {kind!r}; a QGroundControl plan has fileType 'Plan'")
    mission = doc.get("mission") or {}
    fence = doc.get("geoFence") or {}
    if not isinstance(mission, dict) or not isinstance(fence, dict):
        raise BoundaryError(f"{path}: 'mission' or 'geoFence' is not an object; QGC's plan layout is needed")

    survey: list[NamedPolygon] = []
    for k, item in enumerate(mission.get("items") or []):
        if (
            isinstance(item, dict)
            and item.get("type") == "ComplexItem"
            and str(item.get("complexItemType", "")).lower() == "survey"
        ):
            survey.append(
                _plan_polygon(path, item.get("polygon"), f"mission item {k} (survey)", make_valid, len(survey))
            )
    inclusions: list[NamedPolygon] = []
    exclusions: list[NamedPolygon] = []
    for k, entry in enumerate(fence.get("polygons") or []):
        if not isinstance(entry, dict) or not isinstance(entry.get("inclusion", True), bool):
            raise BoundaryError(f"{path}: geofence polygon {k}: not an object with a boolean 'inclusion'")
        inclusion = entry.get("inclusion", True)
        pool = inclusions if inclusion else exclusions
        kind = "inclusion" if inclusion else "exclusion"
        pool.append(_plan_polygon(path, entry.get("polygon"), f"geofence polygon {k} ({kind})", make_valid, len(pool)))
    circles: list[Circle] = []
    for k, entry in enumerate(fence.get("circles") or []):
        c = entry.get("circle") if isinstance(entry, dict) else None
        center = c.get("center") if isinstance(c, dict) else None
        radius = c.get("radius") if isinstance(c, dict) else None
        if (
            not isinstance(center, list)
            or len(center) < 2
            or not all(isinstance(v, int | float) for v in center[:2])
            or not isinstance(radius, int | float)
        ):
            raise BoundaryError(
                f"{path}: geofence circle {k}: needs circle.center [lat, lon] and circle.radius (metres)"
            )
        inclusion = entry.get("inclusion", True)
        kind = "inclusion" if inclusion else "exclusion"
        circles.append(
            Circle(
                float(center[1]),
                float(center[0]),
                float(radius),
                bool(inclusion),
                f"geofence circle {k} ({kind})",
                str(path),
            )
        )
    home = mission.get("plannedHomePosition")
    planned_home = None
    if isinstance(home, list) and len(home) >= 2 and all(isinstance(v, int | float) for v in home[:2]):
        lat, lon = float(home[0]), float(home[1])
        if math.isfinite(lat) and math.isfinite(lon) and -90 < lat < 90 and -180 <= lon <= 180:
            planned_home = (lon, lat)
    return PlanFile(str(path), survey, inclusions, exclusions, circles, planned_home)


def read_area(
    path: str | Path, *, feature: str | int | None = None, layer: str | None = None, make_valid: bool = False
) -> NamedPolygon:
    """The one polygon that becomes the mission area, from any of the files read here (``.plan``:
    ``PlanFile.area``; others: ``read_polygons`` with ``feature``/``layer``)."""
    path = Path(path)
    if path.suffix.lower() == ".plan":
        if feature is not None and (isinstance(feature, bool) or not isinstance(feature, int)):
            raise BoundaryError(f"{path}: feature {feature!r}; in a .plan a feature is an index (int)")
        return read_plan(path, make_valid=make_valid).area(feature)
    (polygon,) = read_polygons(path, feature=feature, layer=layer, make_valid=make_valid)
    return polygon


# ---- placing -------------------------------------------------------------------------------------


def _to_field(frame: GeoFrame, geom: Polygon) -> Polygon:
    def fwd(lonlat: np.ndarray) -> np.ndarray:
        x, y = frame.wgs84_to_field(lonlat[:, 1], lonlat[:, 0])
        return np.stack([x, y], axis=1)

    return shapely.transform(geom, fwd)


def dominant_direction_deg(ring_xy_m: np.ndarray) -> float:
    """The dominant edge direction of a closed ring (east/north metres), in degrees counter-clockwise
    from east, in (-90, 90].

    Each edge has a direction modulo 180°. An edge's support is the total length of the edges whose
    direction lies within ``DOMINANT_EDGE_TOLERANCE_DEG`` of its own; the edge of the largest support
    wins (supports and lengths compared to the millimetre; ties: the longer edge, then the direction
    nearer east, then the one north of east, so that neither the ring's start nor its winding matters),
    and the result is the length-weighted mean direction of the edges within the tolerance of it (a mean
    of doubled angles, so that 179° and 1° average to 0°)."""
    d = np.diff(ring_xy_m, axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 0
    d, length = d[keep], length[keep]
    theta = np.arctan2(d[:, 1], d[:, 0]) % math.pi  # [0, pi)
    gap = np.abs(theta[:, None] - theta[None, :]) % math.pi
    gap = np.minimum(gap, math.pi - gap)
    near = gap <= math.radians(DOMINANT_EDGE_TOLERANCE_DEG) + 1e-12
    support = near @ length
    alpha = np.where(theta > math.pi / 2, theta - math.pi, theta)  # (-pi/2, pi/2]
    best = max(
        range(len(length)),
        key=lambda i: (round(float(support[i]), 3), round(float(length[i]), 3), -abs(float(alpha[i])), float(alpha[i])),
    )
    members = near[best]
    w = length[members]
    doubled = 2.0 * theta[members]
    mean = 0.5 * math.atan2(float(np.sum(w * np.sin(doubled))), float(np.sum(w * np.cos(doubled))))
    deg = math.degrees(mean)
    if deg <= -90.0:
        deg += 180.0
    if deg > 90.0:
        deg -= 180.0
    return deg


def _circle_polygon(x_m: float, y_m: float, radius_m: float) -> Polygon:
    """A regular polygon circumscribing the circle (its edges touch it, its vertices lie outside),
    with enough edges that it lies at most ``CIRCLE_CHORD_EXCESS_M`` outside the circle."""
    n = 16
    while radius_m * (1.0 / math.cos(math.pi / n) - 1.0) > CIRCLE_CHORD_EXCESS_M and n < 1024:
        n *= 2
    return Point(x_m, y_m).buffer(radius_m / math.cos(math.pi / n), quad_segs=n // 4)


def _start_at_origin(poly: Polygon) -> Polygon:
    """The same polygon, its exterior starting at the vertex nearest (0, 0)."""
    ring = np.asarray(poly.exterior.coords)[:-1]
    k = int(np.argmin(np.hypot(ring[:, 0], ring[:, 1])))
    ring = np.roll(ring, -k, axis=0)
    return Polygon(ring, [np.asarray(h.coords) for h in poly.interiors])


def place(
    outline_lonlat: Polygon | NamedPolygon,
    exclusions_lonlat: Sequence[Polygon | NamedPolygon | Circle] = (),
    *,
    heading_deg: float | None = None,
    exclusion_margin_m: float = 0.0,
) -> PlacedArea:
    """The outline and its no-fly zones in field metres.

    The frame is a local tangent plane at the outline's centroid (the centroid on the plane). With
    ``heading_deg`` None, the +x axis lies along the outline's dominant edge direction
    (``dominant_direction_deg`` of its exterior ring on the plane), pointing to the eastern half
    (the direction's bearing in [0°, 180°)); with ``heading_deg`` given, it is ``GeoFrame``'s
    (the bearing of +y). ``anchor_xy_m`` puts the outline's bounding box at (0, 0).

    No-fly zones are grown by ``exclusion_margin_m`` (mitred corners, so the grown polygon holds every
    point within the margin); circles become circumscribed polygons of radius + margin. A zone
    covering the whole outline (alone or with the others) is refused; one wholly outside it is kept
    with a warning."""
    source = outline_lonlat.describe() if isinstance(outline_lonlat, NamedPolygon) else "outline"
    warnings: list[str] = list(outline_lonlat.warnings) if isinstance(outline_lonlat, NamedPolygon) else []
    outline = outline_lonlat.polygon if isinstance(outline_lonlat, NamedPolygon) else outline_lonlat
    outline = _checked(outline, source, make_valid=False, lonlat=True, warnings=warnings)
    if not math.isfinite(exclusion_margin_m) or exclusion_margin_m < 0.0:
        raise BoundaryError(f"{source}: exclusion_margin_m {exclusion_margin_m}; a finite margin >= 0 m is needed")
    if heading_deg is not None and not math.isfinite(heading_deg):
        raise BoundaryError(f"{source}: heading_deg {heading_deg}; a finite bearing in degrees (or None) is needed")

    # The centroid on the tangent plane at the lon/lat centroid (an affine map of it, to a fraction of a mm).
    c0 = outline.centroid
    plane = GeoFrame(float(c0.y), float(c0.x))
    c_m = _to_field(plane, outline).centroid
    lat, lon = (float(v) for v in plane.field_to_wgs84(c_m.x, c_m.y))
    enu = GeoFrame(lat, lon)
    outline_enu = _to_field(enu, outline)

    if heading_deg is None:
        alpha_deg = dominant_direction_deg(np.asarray(outline_enu.exterior.coords))
        heading = (-alpha_deg) % 360.0
        x_axis = f"x along the dominant edge, bearing {(90.0 - alpha_deg) % 360.0:.1f}°"
    else:
        heading = float(heading_deg) % 360.0
        x_axis = f"x along bearing {(heading + 90.0) % 360.0:.1f}° (heading_deg {float(heading_deg):g} given)"
    turned = GeoFrame(lat, lon, 0.0, heading)
    x0, y0, _, _ = _to_field(turned, outline).bounds
    frame = GeoFrame(lat, lon, 0.0, heading, (-x0, -y0))
    outline_m = _start_at_origin(_canonical(_to_field(frame, outline)))
    minx, miny, maxx, maxy = outline_m.bounds

    exclusions_m: list[Polygon] = []
    names: list[str] = []
    for k, z in enumerate(exclusions_lonlat):
        if isinstance(z, Circle):
            name = f"no-fly zone {k} ({z.source}: {z.name or 'circle'})"
            cx, cy = (float(v) for v in frame.wgs84_to_field(z.lat_deg, z.lon_deg))
            grown = _circle_polygon(cx, cy, z.radius_m + exclusion_margin_m)
        else:
            name = f"no-fly zone {k} ({z.describe()})" if isinstance(z, NamedPolygon) else f"no-fly zone {k}"
            poly = z.polygon if isinstance(z, NamedPolygon) else z
            poly = _checked(poly, name, make_valid=False, lonlat=True, warnings=warnings)
            grown = _to_field(frame, poly)
            if exclusion_margin_m > 0.0:
                grown = grown.buffer(exclusion_margin_m, join_style="mitre", mitre_limit=MITRE_LIMIT)
            grown = _canonical(grown)
        if grown.covers(outline_m):
            raise BoundaryError(
                f"{source}: {name} (grown by {exclusion_margin_m:g} m) covers the whole outline; a no-fly zone "
                "must leave some of the field to fly"
            )
        if not grown.intersects(outline_m):
            warnings.append(f"{source}: {name} lies wholly outside the outline (kept)")
        exclusions_m.append(grown)
        names.append(name)
    if len(exclusions_m) > 1 and shapely.union_all(exclusions_m).covers(outline_m):
        raise BoundaryError(
            f"{source}: the no-fly zones together cover the whole outline; they must leave some of the field to fly"
        )
    return PlacedArea(
        frame=frame,
        outline_m=outline_m,
        exclusions_m=exclusions_m,
        size_m=(float(maxx - minx), float(maxy - miny)),
        area_ha=float(outline_m.area) / 1e4,
        x_axis=x_axis,
        outline_lonlat=outline,
        source=source,
        warnings=warnings,
        exclusion_names=names,
    )


def distance_to_km(placed: PlacedArea, lat_deg: float, lon_deg: float) -> float:
    """Geodesic distance (WGS84) from the point to the nearest point of the outline, 0 inside it.

    The outline's boundary is sampled every metre and the distances taken on the ellipsoid (pyproj
    ``Geod``), so the answer holds for a point anywhere on Earth, to about a metre."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and -90 <= lat_deg <= 90 and -180 <= lon_deg <= 180):
        raise BoundaryError(
            f"{placed.source}: reference point lat {lat_deg}, lon {lon_deg}; finite lat [-90, 90], lon [-180, 180] "
            "is needed"
        )
    _, _, to_anchor_m = GEOD.inv(lon_deg, lat_deg, placed.frame.lon_deg, placed.frame.lat_deg)
    if to_anchor_m < 100e3:
        x, y = (float(v) for v in placed.frame.wgs84_to_field(lat_deg, lon_deg))
        if placed.outline_m.covers(Point(x, y)):
            return 0.0
    rings = [placed.outline_m.exterior, *placed.outline_m.interiors]
    xy = np.concatenate([shapely.get_coordinates(shapely.segmentize(r, 1.0)) for r in rings])
    lat, lon = placed.frame.field_to_wgs84(xy[:, 0], xy[:, 1])
    _, _, d_m = GEOD.inv(np.full(len(xy), lon_deg), np.full(len(xy), lat_deg), lon, lat)
    return float(np.min(d_m)) / 1e3


def check_near(placed: PlacedArea, lat_deg: float, lon_deg: float, max_km: float) -> None:
    """Refuses (``BoundaryError``) a boundary farther than ``max_km`` from the reference point (e.g. the
    vehicle's home)."""
    d_km = distance_to_km(placed, lat_deg, lon_deg)
    if d_km > max_km:
        raise BoundaryError(
            f"{placed.source}: the boundary is {d_km:.3f} km from the reference point (lat {lat_deg:.7f}, "
            f"lon {lon_deg:.7f}); at most {max_km:g} km is allowed"
        )
