"""The oracle baseline: it knows the ground truth and flies greedily to the most unseen weed per
travel second. Simulator only (the composition root gives it to a mission flown over a world);
an optimistic reference for the time to reach a weed coverage.

The truth's pixels are binned into square cells of ``cell_px`` pixels (about a sixteenth of the
footprint's side), and the oracle keeps, per cell, the number of weed and of field pixels that no
frame has seen yet. It keeps its own pixel mask of what frames have seen, so these counts are
exact: a frame's footprint (``GroundTruth.footprint_px``, the same pixels ``CoverageTally``
counts) marks its pixels seen and recounts the cells it touches.

Candidates are windows of ``k × k`` cells (``k · cell_px`` pixels, at most the footprint's side
less one pixel, so a frame centred on a window sees all of it) on a lattice of ``stride`` cells
(a quarter of the footprint by default) whose centres lie in the field. A step scores every
candidate at once with a summed-area table over the unseen counts::

    score = unseen weed pixels in the window / (distance / speed + frame_s)

and picks the best. ``frame_s`` (1 s) keeps a zero-length move finite. With no unseen weed left
in any candidate it scores unseen field pixels the same way (the rest of the map); with none of
those either it is done (``next_waypoint`` returns None, "oracle complete"). A window is at most
the footprint less a pixel, so its score undercounts what a frame there sees by a thin border:
the decisions are approximate at cell borders, the coverage metrics are not.

A step costs two cumulative sums over the cell raster and a few vectorised passes over the
candidates: on WeedMap 000 (5995 × 5854 px at 1.04 cm, 250 × 244 cells of 24 px) about a
millisecond.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from agent.area import MissionArea
from agent.camera.frame import Footprint, footprint_side_m
from agent.config import MissionConfig
from agent.stop_reason import StopReason
from sim.truth import GroundTruth

FRAME_S = 1.0  # seconds added to every leg's travel time: a frame is never free
CELLS_PER_FOOTPRINT = 16


def _cell_counts(mask: np.ndarray, cell_px: int) -> np.ndarray:
    """``(ceil(rows / cell_px), ceil(cols / cell_px))`` int64: true pixels of ``mask`` per cell."""
    rows, cols = mask.shape
    table = cv2.integral(
        np.ascontiguousarray(mask, dtype=np.uint8), sdepth=cv2.CV_64F if rows * cols >= 2**31 else cv2.CV_32S
    )
    re = np.minimum(np.arange(-(-rows // cell_px) + 1) * cell_px, rows)
    ce = np.minimum(np.arange(-(-cols // cell_px) + 1) * cell_px, cols)
    corners = table[np.ix_(re, ce)].astype(np.int64)
    return np.diff(np.diff(corners, axis=0), axis=1)


def _lattice(n_cells: int, k: int, stride: int) -> np.ndarray:
    """Window starts ``0, stride, …`` up to ``n_cells − k``, the last one always included."""
    last = max(0, n_cells - k)
    starts = np.arange(0, last + 1, stride)
    if starts[-1] != last:
        starts = np.r_[starts, last]
    return starts


class OracleWaypoints:
    """The oracle's waypoint source: ``next_waypoint`` from where the vehicle is, ``observed``
    for every frame taken, ``leg_done`` after every leg (see the module docstring).

    ``gsd_m`` is the truth's pixel side (pixel ``(r, c)`` covers ``x ∈ [c, c+1)·gsd_m``,
    ``y ∈ [r, r+1)·gsd_m``). ``allowed`` maps ``(n, 2)`` field metres to ``(n,)`` bool (the
    mission area's ``contains``): candidate centres must be allowed and on a field pixel.
    ``stride_cells`` None: a quarter of the footprint.
    """

    stop_reason = StopReason.ORACLE_COMPLETE
    charges_compute = True

    def __init__(
        self,
        truth: GroundTruth,
        *,
        gsd_m: float,
        footprint_side_m: float,
        speed_m_s: float,
        allowed: Callable[[np.ndarray], np.ndarray] | None = None,
        frame_s: float = FRAME_S,
        stride_cells: int | None = None,
    ) -> None:
        if not gsd_m > 0 or not footprint_side_m > 0 or not speed_m_s > 0:
            raise ValueError(
                f"expected gsd_m, footprint_side_m and speed_m_s > 0, got {gsd_m}, {footprint_side_m}, {speed_m_s}"
            )
        if not frame_s > 0:
            raise ValueError(f"expected frame_s > 0, got {frame_s}")
        self._truth = truth
        self._weed = np.ascontiguousarray(truth.weed_px, dtype=bool)
        self._field = np.ascontiguousarray(truth.field_px, dtype=bool)
        if self._weed.ndim != 2 or self._weed.shape != self._field.shape:
            raise ValueError(
                f"expected weed and field masks of one 2-D shape, got {self._weed.shape} and {self._field.shape}"
            )
        rows, cols = self._weed.shape
        self.gsd_m = float(gsd_m)
        self.footprint_side_m = float(footprint_side_m)
        self.speed_m_s = float(speed_m_s)
        self.frame_s = float(frame_s)
        n = max(1, math.floor(footprint_side_m / gsd_m + 0.5))  # the footprint's side in truth pixels
        self.cell_px = max(1, (n - 1) // CELLS_PER_FOOTPRINT)
        k = max(1, min(CELLS_PER_FOOTPRINT, (n - 1) // self.cell_px))
        self._seen = np.zeros((rows, cols), dtype=bool)
        self._unseen_weed = _cell_counts(self._weed, self.cell_px)
        self._unseen_field = _cell_counts(self._field, self.cell_px)
        n_rows, n_cols = self._unseen_weed.shape
        self._kr, self._kc = min(k, n_rows), min(k, n_cols)
        stride = max(1, k // 4) if stride_cells is None else int(stride_cells)
        if stride < 1:
            raise ValueError(f"expected stride_cells >= 1, got {stride_cells}")
        self._ci = _lattice(n_rows, self._kr, stride)
        self._cj = _lattice(n_cols, self._kc, stride)
        cp = self.cell_px
        self._cy_m = (self._ci * cp + self._kr * cp / 2.0) * self.gsd_m
        self._cx_m = (self._cj * cp + self._kc * cp / 2.0) * self.gsd_m
        yy, xx = np.meshgrid(self._cy_m, self._cx_m, indexing="ij")
        r = np.clip(np.floor(yy / self.gsd_m).astype(np.int64), 0, rows - 1)
        c = np.clip(np.floor(xx / self.gsd_m).astype(np.int64), 0, cols - 1)
        valid = self._field[r, c]
        if allowed is not None:
            centres = np.stack([xx.ravel(), yy.ravel()], axis=1)
            valid &= np.asarray(allowed(centres), dtype=bool).reshape(valid.shape)
        self._valid = valid
        self._last: tuple[int, int] | None = None  # the candidate of the last waypoint

    # -- what the loop tells it --------------------------------------------------------------

    def observed(self, footprint: Footprint) -> None:
        """A frame was taken over ``footprint``: its pixels are seen; recount the cells it touches."""
        rs, cs = self._truth.footprint_px(footprint)
        if rs.stop <= rs.start or cs.stop <= cs.start:
            return
        self._seen[rs, cs] = True
        cp = self.cell_px
        i0, i1 = rs.start // cp, -(-rs.stop // cp)
        j0, j1 = cs.start // cp, -(-cs.stop // cp)
        r0, r1 = i0 * cp, min(i1 * cp, self._seen.shape[0])
        c0, c1 = j0 * cp, min(j1 * cp, self._seen.shape[1])
        fresh = ~self._seen[r0:r1, c0:c1]
        starts_r, starts_c = np.arange(0, r1 - r0, cp), np.arange(0, c1 - c0, cp)
        for mask, unseen in ((self._weed, self._unseen_weed), (self._field, self._unseen_field)):
            block = (mask[r0:r1, c0:c1] & fresh).view(np.uint8)
            sums = np.add.reduceat(np.add.reduceat(block, starts_r, axis=0, dtype=np.int64), starts_c, axis=1)
            unseen[i0:i1, j0:j1] = sums

    def leg_done(self, target_m: tuple[float, float], *, arrived: bool, moved: bool) -> None:
        """After a leg: the candidate flown to is done with; a blocked one takes its ground off."""
        if not moved:
            d = np.hypot(self._cy_m[:, None] - target_m[1], self._cx_m[None, :] - target_m[0])
            self._valid &= d > self.footprint_side_m / 2.0
        elif arrived and self._last is not None:
            self._valid[self._last] = False  # seen from right there: never again (a guard at cell borders)
        self._last = None

    # -- the decision ------------------------------------------------------------------------

    def window_sums(self, unseen: np.ndarray) -> np.ndarray:
        """Per candidate (``len(ci) × len(cj)``): the sum of ``unseen`` cells in its window."""
        table = np.zeros((unseen.shape[0] + 1, unseen.shape[1] + 1), dtype=np.int64)
        np.cumsum(np.cumsum(unseen, axis=0), axis=1, out=table[1:, 1:])
        top, bottom = self._ci, self._ci + self._kr
        left, right = self._cj, self._cj + self._kc
        return (
            table[np.ix_(bottom, right)]
            - table[np.ix_(top, right)]
            - table[np.ix_(bottom, left)]
            + table[np.ix_(top, left)]
        )

    def scores(self, here_m: tuple[float, float], unseen: np.ndarray) -> np.ndarray:
        """Unseen pixels per travel second of every candidate; −1 where not a candidate."""
        gain = self.window_sums(unseen)
        seconds = (
            np.hypot(self._cy_m[:, None] - here_m[1], self._cx_m[None, :] - here_m[0]) / self.speed_m_s + self.frame_s
        )
        return np.where(self._valid & (gain > 0), gain / seconds, -1.0)

    def next_waypoint(self, here_m: tuple[float, float]) -> tuple[float, float] | None:
        """The centre of the best candidate: most unseen weed per second, else most unseen field
        per second; None when no candidate offers anything unseen."""
        for unseen in (self._unseen_weed, self._unseen_field):
            score = self.scores(here_m, unseen)
            flat = int(np.argmax(score))
            if score.flat[flat] > 0:
                i, j = np.unravel_index(flat, score.shape)
                self._last = (int(i), int(j))
                return (float(self._cx_m[j]), float(self._cy_m[i]))
        self._last = None
        return None

    @property
    def unseen_weed_px(self) -> int:
        return int(self._unseen_weed.sum())

    @property
    def unseen_field_px(self) -> int:
        return int(self._unseen_field.sum())


def oracle_waypoints(mission: MissionConfig, area: MissionArea, truth: GroundTruth) -> OracleWaypoints:
    """The oracle of ``mission`` (``planner.kind: oracle``) over ``area`` and its world's ``truth``:
    frames at the mission's altitude and speed, candidates inside the area."""
    return OracleWaypoints(
        truth,
        gsd_m=area.width_m / truth.weed_px.shape[1],
        footprint_side_m=footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg),
        speed_m_s=mission.vehicle.speed_m_s,
        allowed=area.contains,
    )
