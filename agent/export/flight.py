"""The flight as geometry: the path flown and each frame's footprint with its weed fraction.

Read from a run's log: each step line with a frame holds its footprint (``corners_m``, the
projected image corners, where the camera gives them; else the north-up square of ``side_m``
about the centre) and its samples (the frame's weed fraction is their mean: the cells of a frame
have (nearly) equal pixel counts).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class FrameFootprint:
    """One frame's ground in field metres: ``corners_m`` ``(4, 2)``, in order around the frame."""

    corners_m: np.ndarray
    weed_fraction: float
    alt_m: float | None
    time_s: float
    flight: int
    step: int


def square_corners_m(x_m: float, y_m: float, side_m: float) -> np.ndarray:
    """``(4, 2)`` corners of the north-up square of ``side_m`` about ``(x_m, y_m)``: NW, NE, SE, SW."""
    h = side_m / 2.0
    return np.array([[x_m - h, y_m + h], [x_m + h, y_m + h], [x_m + h, y_m - h], [x_m - h, y_m - h]], dtype=float)


def footprints(steps: Sequence[dict[str, Any]]) -> list[FrameFootprint]:
    """The footprints of the log's step lines that hold a frame, in the order flown."""
    out = []
    for r in steps:
        fp, obs = r.get("footprint"), r.get("observations")
        if not fp or not obs:
            continue
        if fp.get("corners_m") is not None:
            corners = np.asarray(fp["corners_m"], dtype=float).reshape(4, 2)
        else:
            corners = square_corners_m(float(fp["x_m"]), float(fp["y_m"]), float(fp["side_m"]))
        weed = np.asarray(obs.get("weed_fraction", []), dtype=float)
        out.append(
            FrameFootprint(
                corners_m=corners,
                weed_fraction=float(weed.mean()) if weed.size else float("nan"),
                alt_m=None if fp.get("alt_m") is None else float(fp["alt_m"]),
                time_s=float(r.get("budget_used_s", r.get("time_s", 0.0))),
                flight=int(r.get("flight", 1)),
                step=int(r.get("step", 0)),
            )
        )
    return out


def path_m(steps: Sequence[dict[str, Any]]) -> np.ndarray:
    """``(n, 2)`` the positions of the log's steps, in the order flown (every flight), with the
    corners each leg turned at around no-fly zones (``via_m``) before its step."""
    xy: list[tuple[float, float]] = []
    for r in steps:
        if "x_m" not in r or "y_m" not in r:
            continue
        via = r.get("via_m")
        if isinstance(via, list):
            xy += [(float(p[0]), float(p[1])) for p in via if isinstance(p, list) and len(p) == 2]
        xy.append((float(r["x_m"]), float(r["y_m"])))
    return np.asarray(xy, dtype=float).reshape(-1, 2)
