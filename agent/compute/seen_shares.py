"""The weed the frames themselves saw, cell by cell of the map's grid.

A frame sees its ground at centimetres; the GP takes from it a few samples of metres. Where a
frame has looked, the share of a cell's ground that its pixels show as weed is the best estimate
of that cell there is, and the treatment zones are drawn from it (``SeenShares.zones_map``):
each cell's seen share over the part of the cell the frames have covered, the GP's mean over the
rest. ``frame_cells`` bins one frame's pixels into the grid's cells (``CellBlock``: the weed and
the ground, in pixels, of the block of cells the frame touches), counting only ground no frame
before it covered, so each piece of ground is counted once; ``SeenShares`` adds the blocks up
over the mission, in square metres (frames from other heights have other pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.camera.frame import Footprint, Frame
from agent.camera.segmentation import frame_weed_mask
from agent.mapping.grid import Grid

SUBCELLS = 4  # the sub-cells a cell's side is split into to count the ground frames covered once
GEOREF_POINTS = 40_000  # a georeferenced frame's pixels are binned on a lattice of about this many


@dataclass(frozen=True, eq=False)
class CellBlock:
    """One frame's ground in the block of grid cells ``[row : row + rows, col : col + cols]``:
    ``weed_px`` the pixels that show weed, ``seen_px`` all the pixels on each cell's ground (both
    ``(rows, cols)`` integers; a cell the frame only partly covers has fewer), each pixel standing
    for ``px_m2`` of ground."""

    row: int
    col: int
    weed_px: np.ndarray
    seen_px: np.ndarray
    px_m2: float

    def __post_init__(self) -> None:
        w, s = np.asarray(self.weed_px), np.asarray(self.seen_px)
        if w.ndim != 2 or w.shape != s.shape:
            raise ValueError(f"expected weed_px and seen_px of one 2-D shape, got {w.shape} and {s.shape}")
        if w.dtype.kind not in "iu" or s.dtype.kind not in "iu":
            raise ValueError(f"expected pixel counts as integers, got {w.dtype} and {s.dtype}")
        if self.row < 0 or self.col < 0:
            raise ValueError(f"expected a block at row, col >= 0, got ({self.row}, {self.col})")
        if (w < 0).any() or (w > s).any():
            raise ValueError("expected 0 <= weed_px <= seen_px in every cell")
        if not (math.isfinite(self.px_m2) and self.px_m2 > 0):
            raise ValueError(f"expected a pixel's ground px_m2 > 0, got {self.px_m2}")

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.seen_px.shape[0]), int(self.seen_px.shape[1]))

    @property
    def weed_m2(self) -> np.ndarray:
        return self.weed_px * self.px_m2

    @property
    def seen_m2(self) -> np.ndarray:
        return self.seen_px * self.px_m2

    def fits(self, grid: Grid) -> bool:
        rows, cols = self.shape
        return self.row + rows <= grid.ny and self.col + cols <= grid.nx


def _groups(cell_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the monotone cell indices of a run of a frame's pixel rows (or columns): where each
    run of one cell starts, and that run's cell."""
    starts = np.flatnonzero(np.r_[True, cell_index[1:] != cell_index[:-1]])
    return starts, cell_index[starts]


def _axis(
    first_m: float, pixel_m: float, n_px: int, origin_m: float, step_m: float, n_sub: int, lo_m: float, hi_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Along one axis of the frame: the pixels (in image order) that lie in a sub-cell of the grid
    whose centre is in ``[lo_m, hi_m]`` (the footprint's extent), and those sub-cells."""
    pos = first_m + (np.arange(n_px) + 0.5) * pixel_m
    sub = np.floor((pos - origin_m) / step_m).astype(np.int64)
    centre = origin_m + (sub + 0.5) * step_m
    keep = np.flatnonzero((sub >= 0) & (sub < n_sub) & (centre >= lo_m) & (centre <= hi_m))
    return keep, sub[keep]


def frame_cells(frame: Frame, grid: Grid, covered: np.ndarray | None = None) -> CellBlock | None:
    """The frame's weed and ground per cell of ``grid`` (None: it covers no sub-cell of the grid).

    A frame covers the sub-cells (``SUBCELLS`` a cell's side) whose centre lies in its footprint;
    it counts its pixels on those of them not ``covered`` already (``(ny·SUBCELLS, nx·SUBCELLS)``
    bool; None: none), a pixel in the sub-cell holding its centre's ground point. Ground two frames
    saw is counted once, from the first."""
    mask = frame_weed_mask(frame)
    if frame.footprint.corners_m is not None:
        return _georef_cells(frame, mask, grid, covered)
    h_px, w_px = mask.shape
    fp = frame.footprint
    x_min, x_max, y_min, y_max = fp.bounds_m
    side = float(fp.side_m)
    ox, oy = grid.origin_m
    step = grid.cell_m / SUBCELLS
    cols, sub_c = _axis(x_min, side / w_px, w_px, ox, step, grid.nx * SUBCELLS, x_min, x_max)
    rows, sub_r = _axis(y_max, -side / h_px, h_px, oy, step, grid.ny * SUBCELLS, y_min, y_max)
    if cols.size == 0 or rows.size == 0:
        return None
    # the pixels summed per sub-cell (the kept pixels are contiguous runs), the covered sub-cells
    # dropped, then the sub-cells summed per cell
    window = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1].view(np.uint8)
    sr_starts, sr_ids = _groups(sub_r)
    sc_starts, sc_ids = _groups(sub_c)
    weed_sub = np.add.reduceat(np.add.reduceat(window, sr_starts, axis=0, dtype=np.int64), sc_starts, axis=1)
    seen_sub = np.outer(np.diff(np.r_[sr_starts, rows.size]), np.diff(np.r_[sc_starts, cols.size]))
    if covered is not None:
        new = ~covered[np.ix_(sr_ids, sc_ids)]
        weed_sub *= new
        seen_sub *= new
    row_starts, row_ids = _groups(sr_ids // SUBCELLS)
    col_starts, col_ids = _groups(sc_ids // SUBCELLS)

    def per_cell(sub: np.ndarray) -> np.ndarray:
        return np.add.reduceat(np.add.reduceat(sub, row_starts, axis=0), col_starts, axis=1)

    r0, c0 = int(row_ids.min()), int(col_ids.min())
    shape = (int(row_ids.max()) - r0 + 1, int(col_ids.max()) - c0 + 1)
    weed_px = np.zeros(shape, dtype=np.int64)
    seen_px = np.zeros(shape, dtype=np.int64)
    weed_px[np.ix_(row_ids - r0, col_ids - c0)] = per_cell(weed_sub)
    seen_px[np.ix_(row_ids - r0, col_ids - c0)] = per_cell(seen_sub)
    return CellBlock(r0, c0, weed_px, seen_px, (side / w_px) * (side / h_px))


def _georef_cells(frame: Frame, mask: np.ndarray, grid: Grid, covered: np.ndarray | None) -> CellBlock | None:
    """A georeferenced frame: a lattice of its pixels carried to the ground, each standing for an
    equal share of the ground the frame's corners enclose."""
    from agent.camera.georef import apply_homography, image_to_ground

    corners = frame.footprint.corners_m
    assert corners is not None
    h_px, w_px = mask.shape
    stride = max(1, math.ceil(math.sqrt(h_px * w_px / GEOREF_POINTS)))
    v = np.arange(stride / 2.0, h_px, stride)
    u = np.arange(stride / 2.0, w_px, stride)
    gu, gv = np.meshgrid(u, v)
    xy = apply_homography(image_to_ground(corners, w_px, h_px), np.stack([gu.ravel(), gv.ravel()], axis=1))
    c = np.asarray(corners, dtype=float)
    area_m2 = 0.5 * abs(float(np.dot(c[:, 0], np.roll(c[:, 1], -1)) - np.dot(c[:, 1], np.roll(c[:, 0], -1))))
    weed = mask[np.floor(gv.ravel()).astype(np.int64), np.floor(gu.ravel()).astype(np.int64)]
    ox, oy = grid.origin_m
    step = grid.cell_m / SUBCELLS
    sx = np.floor((xy[:, 0] - ox) / step).astype(np.int64)
    sy = np.floor((xy[:, 1] - oy) / step).astype(np.int64)
    ok = (sx >= 0) & (sx < grid.nx * SUBCELLS) & (sy >= 0) & (sy < grid.ny * SUBCELLS)
    ok[ok] = _in_quad(c, ox + (sx[ok] + 0.5) * step, oy + (sy[ok] + 0.5) * step)
    if not ok.any():
        return None
    sx, sy, weed = sx[ok], sy[ok], weed[ok]
    ix, iy = sx // SUBCELLS, sy // SUBCELLS
    r0, c0 = int(iy.min()), int(ix.min())
    shape = (int(iy.max()) - r0 + 1, int(ix.max()) - c0 + 1)
    new = np.ones(sx.shape, dtype=bool) if covered is None else ~covered[sy, sx]
    flat = ((iy - r0) * shape[1] + (ix - c0))[new]
    n = shape[0] * shape[1]
    seen_px = np.bincount(flat, minlength=n).reshape(shape)
    weed_px = np.bincount(flat[weed[new]], minlength=n).reshape(shape)
    return CellBlock(r0, c0, weed_px, seen_px, area_m2 / xy.shape[0])


def _in_quad(corners: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Whether each point lies in the convex quadrilateral ``corners`` (``(4, 2)``, either turn)."""
    cross = [
        (corners[(i + 1) % 4, 0] - corners[i, 0]) * (y - corners[i, 1])
        - (corners[(i + 1) % 4, 1] - corners[i, 1]) * (x - corners[i, 0])
        for i in range(4)
    ]
    return np.logical_and.reduce([v >= 0 for v in cross]) | np.logical_and.reduce([v <= 0 for v in cross])


@dataclass(frozen=True, eq=False)
class SeenShares:
    """The frames' weed and ground summed per cell of the grid (``grid.shape`` each), and the
    part of each cell some frame covered: ``covered`` marks the sub-cells (``SUBCELLS`` a cell's
    side) whose centre lies in a footprint, ``cover`` their share of each cell."""

    grid: Grid
    weed_m2: np.ndarray
    seen_m2: np.ndarray
    covered: np.ndarray
    cover: np.ndarray

    @classmethod
    def empty(cls, grid: Grid) -> SeenShares:
        fine = (grid.ny * SUBCELLS, grid.nx * SUBCELLS)
        return cls(grid, np.zeros(grid.shape), np.zeros(grid.shape), np.zeros(fine, dtype=bool), np.zeros(grid.shape))

    def add(self, block: CellBlock, footprint: Footprint) -> SeenShares:
        """These shares with one more frame's block of cells added, seen over ``footprint``."""
        rows, cols = block.shape
        if not block.fits(self.grid):
            raise ValueError(
                f"a block of {rows} x {cols} cells at ({block.row}, {block.col}) does not fit a grid of "
                f"{self.grid.ny} x {self.grid.nx} cells"
            )
        box = (slice(block.row, block.row + rows), slice(block.col, block.col + cols))
        weed, seen = self.weed_m2.copy(), self.seen_m2.copy()
        weed[box] += block.weed_m2
        seen[box] += block.seen_m2
        covered, cover = self.covered.copy(), self.cover.copy()
        k = SUBCELLS
        fine_box = (slice(block.row * k, (block.row + rows) * k), slice(block.col * k, (block.col + cols) * k))
        covered[fine_box] |= _footprint_subcells(footprint, self.grid, block)
        cover[box] = covered[fine_box].reshape(rows, k, cols, k).mean(axis=(1, 3))
        return SeenShares(self.grid, weed, seen, covered, cover)

    @property
    def share(self) -> np.ndarray:
        """Each cell's seen weed share (0 where no frame has looked)."""
        return np.divide(self.weed_m2, self.seen_m2, out=np.zeros_like(self.weed_m2), where=self.seen_m2 > 0)

    def zones_map(self, mean_map: np.ndarray) -> np.ndarray:
        """The weed fraction the treatment zones are drawn from: each cell's seen share over the
        part the frames covered, ``mean_map`` (the GP's mean) over the rest."""
        c = self.cover
        return c * self.share + (1.0 - c) * np.asarray(mean_map, dtype=float)


def _footprint_subcells(footprint: Footprint, grid: Grid, block: CellBlock) -> np.ndarray:
    """The sub-cells of ``block``'s cells whose centres lie in ``footprint`` (its square, or the
    quadrilateral its corners make), ``(rows·SUBCELLS, cols·SUBCELLS)`` bool."""
    rows, cols = block.shape
    k = SUBCELLS
    step = grid.cell_m / k
    ox, oy = grid.origin_m
    x = ox + (block.col * k + np.arange(cols * k) + 0.5) * step
    y = oy + (block.row * k + np.arange(rows * k) + 0.5) * step
    if footprint.corners_m is None:
        x_min, x_max, y_min, y_max = footprint.bounds_m
        return ((y >= y_min) & (y <= y_max))[:, None] & ((x >= x_min) & (x <= x_max))[None, :]
    px, py = np.meshgrid(x, y)
    return _in_quad(np.asarray(footprint.corners_m, dtype=float), px, py)


def cells_record(block: CellBlock) -> dict[str, object]:
    """A block as the journal keeps it: its first cell, its width, a pixel's ground, and its
    pixel counts row by row."""
    return {
        "row": block.row,
        "col": block.col,
        "cols": block.shape[1],
        "px_m2": block.px_m2,
        "weed_px": block.weed_px.ravel().tolist(),
        "seen_px": block.seen_px.ravel().tolist(),
    }


def cells_from_record(record: dict[str, Any]) -> CellBlock:
    """The block of a journal's ``cells`` (checked by ``agent.journal_records``); ``ValueError``
    for one that does not hold together."""
    cols = int(record["cols"])
    weed = np.asarray(record["weed_px"], dtype=np.int64).reshape(-1, cols)
    seen = np.asarray(record["seen_px"], dtype=np.int64).reshape(-1, cols)
    return CellBlock(int(record["row"]), int(record["col"]), weed, seen, float(record["px_m2"]))
