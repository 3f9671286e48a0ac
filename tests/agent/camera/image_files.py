"""Image files as a camera's own software writes them: PNG with EXIF GPS and exposure time,
written under a temporary name and renamed into place (or written in two halves, slowly)."""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from PIL import Image


def _dms(value_deg: float) -> tuple[float, float, float]:
    v = abs(value_deg)
    d = int(v)
    m = int((v - d) * 60)
    s = round(((v - d) * 60 - m) * 60, 6)
    return (float(d), float(m), s)


def exif_of(*, lat_deg: float | None = None, lon_deg: float | None = None, exposure_wall_s: float | None = None):
    exif = Image.Exif()
    if lat_deg is not None and lon_deg is not None:
        gps = exif.get_ifd(0x8825)
        gps[1] = "N" if lat_deg >= 0 else "S"
        gps[2] = _dms(lat_deg)
        gps[3] = "E" if lon_deg >= 0 else "W"
        gps[4] = _dms(lon_deg)
    if exposure_wall_s is not None:
        when = datetime.fromtimestamp(exposure_wall_s, tz=UTC)
        ifd = exif.get_ifd(0x8769)
        ifd[0x9003] = when.strftime("%Y:%m:%d %H:%M:%S")
        ifd[0x9291] = f"{when.microsecond:06d}"
        ifd[0x9011] = "+00:00"
    return exif


def write_png(path: Path, image: np.ndarray, **exif) -> Path:
    """``image`` to ``path`` as PNG, atomically (a temporary name, then a rename)."""
    tmp = path.with_name(path.name + ".part")
    Image.fromarray(image).save(tmp, format="PNG", exif=exif_of(**exif).tobytes())
    os.replace(tmp, path)
    return path
