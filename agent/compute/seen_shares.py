"""The weed the frames themselves saw, cell by cell of the map's grid.

A frame sees its ground at centimetres; the GP takes from it a few samples of metres. Where a
frame has looked, the share of a cell's ground that its pixels show as weed is the best estimate
of that cell there is, and the treatment zones are drawn from it (``SeenShares.zones_map``):
each cell's seen share over the part of the cell the frames have covered, the GP's mean over the
rest. ``frame_cells`` bins one frame's pixels into the grid's cells (``CellBlock``: the weed and
the ground, in pixels, of the block of cells the frame touches); ``SeenShares`` adds the blocks
up over the mission, in square metres (frames from other heights have other pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.camera.frame import Frame
from agent.camera.segmentation import frame_weed_mask
from agent.mapping.grid import Grid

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


def _groups(cell_index: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the monotone cell indices of a frame's pixel rows (or columns): the pixels inside the
    grid, where each run of one cell starts among them, and that run's cell."""
    inside = np.flatnonzero((cell_index >= 0) & (cell_index < limit))
    idx = cell_index[inside]
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]]) if idx.size else np.zeros(0, dtype=np.int64)
    return inside, starts, idx[starts] if idx.size else idx


def frame_cells(frame: Frame, grid: Grid) -> CellBlock | None:
    """The frame's weed and ground per cell of ``grid`` (None: it shows no ground of the grid).
    A pixel counts in the cell holding its centre's ground point."""
    mask = frame_weed_mask(frame)
    h_px, w_px = mask.shape
    if frame.footprint.corners_m is not None:
        return _georef_cells(frame, mask, grid)
    fp = frame.footprint
    x_min, _, _, y_max = fp.bounds_m
    side = float(fp.side_m)
    ox, oy = grid.origin_m
    col_cell = np.floor((x_min + (np.arange(w_px) + 0.5) * (side / w_px) - ox) / grid.cell_m).astype(np.int64)
    row_cell = np.floor((y_max - (np.arange(h_px) + 0.5) * (side / h_px) - oy) / grid.cell_m).astype(np.int64)
    cols, col_starts, col_ids = _groups(col_cell, grid.nx)
    rows, row_starts, row_ids = _groups(row_cell, grid.ny)
    if cols.size == 0 or rows.size == 0:
        return None
    inside = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]  # rows and cols are contiguous runs
    weed_px = np.add.reduceat(np.add.reduceat(inside.astype(np.int64), row_starts, axis=0), col_starts, axis=1)
    row_px = np.diff(np.r_[row_starts, rows.size])
    col_px = np.diff(np.r_[col_starts, cols.size])
    r0, c0 = int(row_ids.min()), int(col_ids.min())
    shape = (int(row_ids.max()) - r0 + 1, int(col_ids.max()) - c0 + 1)
    weed = np.zeros(shape, dtype=np.int64)
    seen = np.zeros(shape, dtype=np.int64)
    weed[np.ix_(row_ids - r0, col_ids - c0)] = weed_px
    seen[np.ix_(row_ids - r0, col_ids - c0)] = np.outer(row_px, col_px)
    return CellBlock(r0, c0, weed, seen, (side / w_px) * (side / h_px))


def _georef_cells(frame: Frame, mask: np.ndarray, grid: Grid) -> CellBlock | None:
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
    ix = np.floor((xy[:, 0] - ox) / grid.cell_m).astype(np.int64)
    iy = np.floor((xy[:, 1] - oy) / grid.cell_m).astype(np.int64)
    ok = (ix >= 0) & (ix < grid.nx) & (iy >= 0) & (iy < grid.ny)
    if not ok.any():
        return None
    ix, iy, weed = ix[ok], iy[ok], weed[ok]
    r0, c0 = int(iy.min()), int(ix.min())
    shape = (int(iy.max()) - r0 + 1, int(ix.max()) - c0 + 1)
    flat = (iy - r0) * shape[1] + (ix - c0)
    n = shape[0] * shape[1]
    seen = np.bincount(flat, minlength=n).reshape(shape)
    weed_px = np.bincount(flat[weed], minlength=n).reshape(shape)
    return CellBlock(r0, c0, weed_px, seen, area_m2 / xy.shape[0])


@dataclass(frozen=True, eq=False)
class SeenShares:
    """The frames' weed and ground summed per cell of the grid (``grid.shape`` each)."""

    weed_m2: np.ndarray
    seen_m2: np.ndarray
    cell_m2: float

    @classmethod
    def empty(cls, grid: Grid) -> SeenShares:
        return cls(np.zeros(grid.shape), np.zeros(grid.shape), float(grid.cell_m) ** 2)

    def add(self, block: CellBlock) -> SeenShares:
        """These shares with one more frame's block of cells added."""
        rows, cols = block.shape
        if block.row + rows > self.seen_m2.shape[0] or block.col + cols > self.seen_m2.shape[1]:
            raise ValueError(
                f"a block of {rows} x {cols} cells at ({block.row}, {block.col}) does not fit a grid of "
                f"{self.seen_m2.shape[0]} x {self.seen_m2.shape[1]} cells"
            )
        box = (slice(block.row, block.row + rows), slice(block.col, block.col + cols))
        weed, seen = self.weed_m2.copy(), self.seen_m2.copy()
        weed[box] += block.weed_m2
        seen[box] += block.seen_m2
        return SeenShares(weed, seen, self.cell_m2)

    @property
    def cover(self) -> np.ndarray:
        """The share of each cell the frames have covered (overlapping frames count once a cell is full)."""
        return np.minimum(self.seen_m2 / self.cell_m2, 1.0)

    @property
    def share(self) -> np.ndarray:
        """Each cell's seen weed share (0 where no frame has looked)."""
        return np.divide(self.weed_m2, self.seen_m2, out=np.zeros_like(self.weed_m2), where=self.seen_m2 > 0)

    def zones_map(self, mean_map: np.ndarray) -> np.ndarray:
        """The weed fraction the treatment zones are drawn from: each cell's seen share over the
        part the frames covered, ``mean_map`` (the GP's mean) over the rest."""
        c = self.cover
        return c * self.share + (1.0 - c) * np.asarray(mean_map, dtype=float)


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
