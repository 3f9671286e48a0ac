"""What an image file says of itself: its pixels as RGB, and the EXIF GPS fix and exposure time
a camera wrote into it (either may be missing)."""

from __future__ import annotations

import math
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


def read_image_file(path: Path) -> ImageFile:
    """The file's RGB pixels and EXIF GPS and time; ``FrameError`` for a file that is not an image."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()  # a PNG's eXIf chunk may follow its pixels
            exif = im.getexif()
            rgb = np.asarray(im.convert("RGB"), dtype=np.uint8)
    except (OSError, UnidentifiedImageError) as exc:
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
    exif_ifd = dict(exif.get_ifd(EXIF_IFD)) or dict(exif)
    return ImageFile(rgb, lat, lon, alt, _exposure(exif_ifd))
