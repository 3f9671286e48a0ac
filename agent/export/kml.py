"""A KML of the flight for a quick look in Google Earth: the path, the frames' footprints coloured
by weed fraction, and the treatment zones. Written with the standard library (KML 2.2)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon

KML_NS = "http://www.opengis.net/kml/2.2"


def _colour(weed_fraction: float, *, alpha: int = 0x80) -> str:
    """KML's aabbggrr: green (no weed) through yellow to red (a weed fraction of 0.2 or more)."""
    t = 0.0 if not math.isfinite(weed_fraction) else min(max(weed_fraction / 0.2, 0.0), 1.0)
    r, g = (int(255 * min(1.0, 2 * t)), int(255 * min(1.0, 2 * (1 - t))))
    return f"{alpha:02x}00{g:02x}{r:02x}"


def _coords(xy: np.ndarray) -> str:
    return " ".join(f"{lon:.8f},{lat:.8f},0" for lon, lat in xy)


def _polygon(parent: ET.Element, polygon: Polygon) -> None:
    poly = ET.SubElement(parent, "Polygon")
    ET.SubElement(poly, "tessellate").text = "1"
    outer = ET.SubElement(ET.SubElement(poly, "outerBoundaryIs"), "LinearRing")
    ET.SubElement(outer, "coordinates").text = _coords(np.asarray(polygon.exterior.coords))
    for ring in polygon.interiors:
        inner = ET.SubElement(ET.SubElement(poly, "innerBoundaryIs"), "LinearRing")
        ET.SubElement(inner, "coordinates").text = _coords(np.asarray(ring.coords))


def _placemark(folder: ET.Element, name: str, description: str, line: str, fill: str | None) -> ET.Element:
    pm = ET.SubElement(folder, "Placemark")
    ET.SubElement(pm, "name").text = name
    ET.SubElement(pm, "description").text = description
    style = ET.SubElement(pm, "Style")
    ls = ET.SubElement(style, "LineStyle")
    ET.SubElement(ls, "color").text = line
    ET.SubElement(ls, "width").text = "2"
    ps = ET.SubElement(style, "PolyStyle")
    ET.SubElement(ps, "color").text = fill or "00000000"
    ET.SubElement(ps, "fill").text = "1" if fill else "0"
    return pm


def write_kml(
    path: Path,
    *,
    name: str,
    path_lonlat: LineString | None,
    footprints: Sequence[tuple[Polygon, float, str]],
    zones: Sequence[tuple[Polygon, float, float]],
    outlines: Sequence[tuple[Polygon, str]] = (),
) -> Path:
    """``footprints``: (lon/lat polygon, weed fraction, label); ``zones``: (lon/lat polygon, mean
    weed fraction, area m²); ``outlines``: (lon/lat polygon, label) of the area's boundary and
    no-fly zones."""
    kml = ET.Element("kml", xmlns=KML_NS)
    doc = ET.SubElement(kml, "Document")
    ET.SubElement(doc, "name").text = name
    if outlines:
        folder = ET.SubElement(doc, "Folder")
        ET.SubElement(folder, "name").text = "area"
        for polygon, label in outlines:
            no_fly = label != "boundary"
            pm = _placemark(folder, label, label, "ff0000ff" if no_fly else "ff00ff00", "400000ff" if no_fly else None)
            _polygon(pm, polygon)
    if path_lonlat is not None:
        folder = ET.SubElement(doc, "Folder")
        ET.SubElement(folder, "name").text = "path"
        pm = _placemark(folder, "path flown", f"{len(path_lonlat.coords)} steps", "ff3fd2ff", None)
        line = ET.SubElement(pm, "LineString")
        ET.SubElement(line, "tessellate").text = "1"
        ET.SubElement(line, "coordinates").text = _coords(np.asarray(path_lonlat.coords))
    folder = ET.SubElement(doc, "Folder")
    ET.SubElement(folder, "name").text = "footprints"
    for polygon, weed, label in footprints:
        pm = _placemark(folder, label, f"weed fraction {weed:.3f}", "ffffffff", _colour(weed))
        _polygon(pm, polygon)
    folder = ET.SubElement(doc, "Folder")
    ET.SubElement(folder, "name").text = "treatment zones"
    for i, (polygon, weed, area_m2) in enumerate(zones, start=1):
        pm = _placemark(
            folder, f"zone {i}", f"mean weed fraction {weed:.3f}, {area_m2:.1f} m²", "ff0000ff", _colour(weed)
        )
        _polygon(pm, polygon)
    ET.indent(kml)
    ET.ElementTree(kml).write(path, encoding="utf-8", xml_declaration=True)
    return path
