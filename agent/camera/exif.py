"""What an image file says of itself: its pixels as RGB, and the GPS fix and exposure time a
camera wrote into it (either may be missing). The fix is EXIF's GPS IFD, or else the XMP packet's
(DJI's ``drone-dji:GpsLatitude``/``GpsLongitude``, the latter also under DJI's spelling
``GpsLongtitude``, or XMP-EXIF's ``exif:GPSLatitude`` as ``DD,MM.mmmmN``); DJI's XMP also gives
the vehicle's attitude at exposure."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from agent.camera.frame import FrameError

GPS_IFD = 0x8825
EXIF_IFD = 0x8769
DATETIME_ORIGINAL = 0x9003
OFFSET_TIME_ORIGINAL = 0x9011
SUBSEC_TIME_ORIGINAL = 0x9291


@dataclass(frozen=True)
class ImageFile:
    image: np.ndarray  # H x W x 3 uint8 RGB
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None  # EXIF GPSAltitude: above mean sea level
    exposure_wall_s: float | None = None  # POSIX time, where the file gives its time zone
    attitude_deg: tuple[float, float, float] | None = None  # roll, pitch, compass yaw (DJI's XMP)


def _dms(value: object) -> float:
    d, m, s = (float(v) for v in value)  # type: ignore[attr-defined]
    return d + m / 60.0 + s / 3600.0


def _exposure(exif_ifd: dict[int, object]) -> float | None:
    when, offset = exif_ifd.get(DATETIME_ORIGINAL), exif_ifd.get(OFFSET_TIME_ORIGINAL)
    if not isinstance(when, str) or not isinstance(offset, str):
        return None  # a time without a zone cannot be put on the telemetry's clock
    subsec = exif_ifd.get(SUBSEC_TIME_ORIGINAL)
    frac = f".{subsec.strip()}" if isinstance(subsec, str) and subsec.strip().isdigit() else ""
    fmt = "%Y:%m:%d %H:%M:%S" + (".%f" if frac else "") + "%z"
    try:
        return datetime.strptime(f"{when.strip()}{frac}{offset.strip()}", fmt).timestamp()
    except ValueError:
        return None


def _xmp_value(xmp: str, names: tuple[str, ...]) -> str | None:
    for name in names:
        m = re.search(rf'{name}\s*=\s*"([^"]+)"', xmp) or re.search(rf"<{name}>([^<]+)</{name}>", xmp)
        if m:
            return m.group(1).strip()
    return None


def _xmp_coordinate(text: str | None) -> float | None:
    """``47.4502``, ``+8.68`` or XMP-EXIF's ``47,27.0126N`` → signed degrees."""
    if text is None:
        return None
    m = re.fullmatch(r"(\d+),(\d+(?:\.\d+)?)(?:,(\d+(?:\.\d+)?))?([NSEW])", text)
    try:
        if m:
            deg = float(m.group(1)) + float(m.group(2)) / 60.0 + float(m.group(3) or 0.0) / 3600.0
            return -deg if m.group(4) in "SW" else deg
        return float(text)
    except ValueError:
        return None


def xmp_fix(xmp: str) -> tuple[float, float] | None:
    """The ``(lat_deg, lon_deg)`` an XMP packet holds; None without one (or an impossible one)."""
    lat = _xmp_coordinate(_xmp_value(xmp, ("drone-dji:GpsLatitude", "exif:GPSLatitude")))
    lon = _xmp_coordinate(_xmp_value(xmp, ("drone-dji:GpsLongitude", "drone-dji:GpsLongtitude", "exif:GPSLongitude")))
    if lat is None or lon is None or not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
        return None
    return lat, lon


def xmp_attitude(xmp: str) -> tuple[float, float, float] | None:
    """The vehicle's ``(roll, pitch, yaw)`` in degrees at exposure from DJI's XMP
    (``drone-dji:FlightRollDegree``, ``FlightPitchDegree``, ``FlightYawDegree``: yaw is the
    compass heading of the nose); None without all three."""
    names = ("drone-dji:FlightRollDegree", "drone-dji:FlightPitchDegree", "drone-dji:FlightYawDegree")
    values = [_xmp_value(xmp, (n,)) for n in names]
    try:
        roll, pitch, yaw = (float(v) for v in values)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (roll, pitch, yaw)):
        return None
    return roll, pitch, yaw


MAX_IMAGE_PX = 100_000_000  # a camera frame's pixels (a 61 Mpx sensor is among the largest made)


class ImageTooLargeError(FrameError):
    """An image file larger than any camera's frame (a decompression bomb, or not a frame)."""


def read_image_file(path: Path) -> ImageFile:
    """The file's RGB pixels and EXIF GPS and time; ``FrameError`` for a file that is not an
    image, ``ImageTooLargeError`` for one whose header declares more than ``MAX_IMAGE_PX`` pixels
    (refused before it is decoded)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            width_px, height_px = im.size
            if width_px * height_px > MAX_IMAGE_PX:
                raise ImageTooLargeError(
                    f"the image {path.name} is {width_px} x {height_px} px, more than the {MAX_IMAGE_PX} pixels "
                    "a camera frame may have: too large"
                )
            im.load()  # a PNG's eXIf chunk may follow its pixels
            exif = im.getexif()
            rgb = np.asarray(im.convert("RGB"), dtype=np.uint8)
            raw_xmp = im.info.get("xmp") or im.info.get("XML:com.adobe.xmp")
    except Image.DecompressionBombError as exc:  # what the header did not say: the decoder found out
        raise ImageTooLargeError(f"the image {path.name} is too large to decode: {exc}") from None
    except (OSError, UnidentifiedImageError, ValueError) as exc:  # ValueError: e.g. a mode PIL cannot convert
        if isinstance(exc, FrameError):
            raise
        raise FrameError(f"cannot read the image {path}: {exc}") from None
    gps = dict(exif.get_ifd(GPS_IFD))
    lat = lon = alt = None
    try:
        if 2 in gps and 4 in gps:
            lat = _dms(gps[2]) * (-1.0 if str(gps.get(1, "N")).upper().startswith("S") else 1.0)
            lon = _dms(gps[4]) * (-1.0 if str(gps.get(3, "E")).upper().startswith("W") else 1.0)
            if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
                lat = lon = None
        if 6 in gps:
            alt = float(gps[6]) * (-1.0 if gps.get(5) in (1, b"\x01") else 1.0)
            alt = alt if math.isfinite(alt) else None
    except (TypeError, ValueError, ZeroDivisionError):
        lat = lon = alt = None
    attitude = None
    if raw_xmp:
        text = raw_xmp.decode("utf-8", "replace") if isinstance(raw_xmp, bytes) else str(raw_xmp)
        fix = xmp_fix(text) if lat is None or lon is None else None
        if fix is not None:
            lat, lon = fix
        attitude = xmp_attitude(text)
    exif_ifd = dict(exif.get_ifd(EXIF_IFD)) or dict(exif)
    return ImageFile(rgb, lat, lon, alt, _exposure(exif_ifd), attitude)
