"""The map scored against the ground truth on one yardstick, whatever the planner: the RMSE of the
posterior mean over the map's own grid cells, and the prescription its treatment zones make.

**The yardstick.** Every planner's map lives on the same posterior grid (``gp.grid_cells`` over the
field), so the grid's cells are the evaluation cells: the truth of a cell is the share of its pixels
that are weed (pixels assigned to the cell holding their centre; the denominator is every pixel of
the cell, as a frame's samples count background as no weed), and the RMSE is taken over the cells
whose centre is in the field. It does not depend on how many samples a frame gives, so the weed
objective's 2 × 2 and the baselines' 1 × 1 compare.

**The prescription.** The treatment zones are drawn as ``export`` draws them: the cells whose mean is
above ``treat_above``, grown by ``buffer_m`` with mitred corners (for the grid's axis-aligned cells a
square dilation), kept inside the field's cells, pieces under ``min_area_m2`` dropped. They are laid
on a scoring raster of blocks of whole truth pixels (about a quarter of a cell, never below one
pixel), and scored: ``recall_pct`` is the share of the weed pixels inside a zone, ``sprayed_pct`` the
zones' field area as a share of the field's. The oracle prescription is the same drawing from the
truth's own cell fractions at ``treat_above``: what a perfect map of that grid would spray. With
``treat_share`` a map's zones are drawn at the threshold that map gives (``ZoneRule.threshold``);
the oracle's stay at ``treat_above``, the agronomic reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from agent.export.threshold import treatment_threshold
from agent.mapping.grid import Grid

BLOCKS_PER_CELL = 4  # the scoring raster's blocks along a cell's side


@dataclass(frozen=True)
class ZoneRule:
    """How treatment zones are drawn from a map (the mission's ``export`` section)."""

    treat_above: float = 0.05
    buffer_m: float = 0.5
    min_area_m2: float = 1.0
    treat_share: float | None = None  # see agent.export.threshold
    from_frames: bool = True  # the zones of the frames' own shares where they looked (export.zones_from)

    def threshold(self, cell_fractions: np.ndarray) -> float:
        """The weed fraction the zones of a map with these field cells are drawn above."""
        return treatment_threshold(cell_fractions, treat_above=self.treat_above, treat_share=self.treat_share)


EXPORT_ZONES = ZoneRule()  # the export section's defaults


@dataclass(frozen=True)
class Prescription:
    """A set of treatment zones scored against the truth."""

    recall_pct: float  # weed pixels inside a zone, % of all weed pixels
    sprayed_pct: float  # the zones' field area, % of the field's


@dataclass(frozen=True)
class Yardstick:
    """The truth on the posterior grid and on the scoring raster, built once per mission.

    ``cell_truth`` is ``grid.shape``: each cell's weed share; ``cells`` the cells that count (centre
    in the field). ``block_weed`` / ``block_field`` count the weed and field pixels of each scoring
    block; ``block_cell`` is each block's (row, col) in the grid (-1 outside it); ``block_m`` the
    block's side."""

    grid: Grid
    cells: np.ndarray
    cell_truth: np.ndarray
    block_m: float
    block_weed: np.ndarray
    block_field: np.ndarray
    block_row: np.ndarray
    block_col: np.ndarray

    @classmethod
    def build(cls, weed_px: np.ndarray, field_px: np.ndarray, gsd_m: float, grid: Grid, cells: np.ndarray) -> Yardstick:
        """``weed_px``/``field_px``: the truth's bool pixel masks (row 0 south, pixel (r, c) centred at
        ((c + ½)·gsd, (r + ½)·gsd)); ``cells``: ``grid.shape`` bool, the cells that count."""
        weed = np.asarray(weed_px, dtype=bool)
        fld = np.asarray(field_px, dtype=bool)
        if weed.shape != fld.shape or weed.ndim != 2:
            raise ValueError(f"expected two masks of one 2-D shape, got {weed.shape} and {fld.shape}")
        if not (math.isfinite(gsd_m) and gsd_m > 0):
            raise ValueError(f"expected gsd_m > 0, got {gsd_m}")
        if cells.shape != grid.shape:
            raise ValueError(f"expected cells of shape {grid.shape}, got {cells.shape}")
        rows, cols = weed.shape
        ox, oy = grid.origin_m
        # each pixel's cell, by its centre (-1: outside the grid)
        col_cell = _index((np.arange(cols) + 0.5) * gsd_m - ox, grid.cell_m, grid.nx)
        row_cell = _index((np.arange(rows) + 0.5) * gsd_m - oy, grid.cell_m, grid.ny)
        weed_in = _cell_sum(weed, row_cell, col_cell, grid.shape)
        all_in = np.outer(_counts(row_cell, grid.ny), _counts(col_cell, grid.nx)).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            truth = np.where(all_in > 0, weed_in / np.maximum(all_in, 1.0), 0.0)
        block_px = max(1, round(grid.cell_m / BLOCKS_PER_CELL / gsd_m))
        block_weed = _block_sum(weed, block_px)
        block_field = _block_sum(fld, block_px)
        block_m = block_px * gsd_m
        n_rows, n_cols = block_weed.shape
        block_col = _index((np.arange(n_cols) + 0.5) * block_m - ox, grid.cell_m, grid.nx)
        block_row = _index((np.arange(n_rows) + 0.5) * block_m - oy, grid.cell_m, grid.ny)
        return cls(
            grid=grid,
            cells=np.asarray(cells, dtype=bool),
            cell_truth=truth,
            block_m=block_m,
            block_weed=block_weed,
            block_field=block_field,
            block_row=block_row,
            block_col=block_col,
        )

    def rmse(self, mean_map: np.ndarray) -> float:
        """The posterior mean's RMSE against the cells' weed share, over the cells that count."""
        if mean_map.shape != self.grid.shape:
            raise ValueError(f"expected a map of shape {self.grid.shape}, got {mean_map.shape}")
        d = np.asarray(mean_map, dtype=float)[self.cells] - self.cell_truth[self.cells]
        return float(np.sqrt(np.mean(d * d))) if d.size else 0.0

    def zones(self, cell_values: np.ndarray, *, treat_above: float, buffer_m: float, min_area_m2: float) -> np.ndarray:
        """The scoring raster's blocks inside a treatment zone of ``cell_values`` (``grid.shape``)."""
        if cell_values.shape != self.grid.shape:
            raise ValueError(f"expected values of shape {self.grid.shape}, got {cell_values.shape}")
        above = self.cells & (np.asarray(cell_values, dtype=float) > treat_above)
        inside = (self.block_row[:, None] >= 0) & (self.block_col[None, :] >= 0)
        r = np.clip(self.block_row, 0, None)[:, None]
        c = np.clip(self.block_col, 0, None)[None, :]
        zone = above[r, c] & inside
        if buffer_m > 0 and zone.any():
            reach = round(buffer_m / self.block_m)
            if reach > 0:  # the square dilation: a running maximum along the rows, then the columns
                grown = ndimage.maximum_filter1d(zone.view(np.uint8), 2 * reach + 1, axis=1, mode="constant", cval=0)
                zone = ndimage.maximum_filter1d(grown, 2 * reach + 1, axis=0, mode="constant", cval=0).astype(bool)
        zone &= self.cells[r, c] & inside
        if min_area_m2 > 0 and zone.any():
            labels, n = ndimage.label(zone)
            sizes = np.bincount(labels.ravel(), minlength=n + 1) * self.block_m**2
            small = sizes < min_area_m2
            small[0] = False
            zone &= ~small[labels]
        return zone

    def score(self, zone: np.ndarray) -> Prescription:
        """Recall and sprayed share of a zone raster from :meth:`zones`."""
        weed_total = float(self.block_weed.sum())
        field_total = float(self.block_field.sum())
        recall = 100.0 * float(self.block_weed[zone].sum()) / weed_total if weed_total else 100.0
        sprayed = 100.0 * float(self.block_field[zone].sum()) / field_total if field_total else 0.0
        return Prescription(recall_pct=recall, sprayed_pct=sprayed)

    def prescription(
        self, mean_map: np.ndarray, *, treat_above: float, buffer_m: float, min_area_m2: float
    ) -> Prescription:
        """The zones ``mean_map`` gives, scored."""
        zone = self.zones(mean_map, treat_above=treat_above, buffer_m=buffer_m, min_area_m2=min_area_m2)
        return self.score(zone)

    def oracle(self, *, treat_above: float, buffer_m: float, min_area_m2: float) -> Prescription:
        """The zones the truth's own cell shares give: a perfect map's prescription on this grid."""
        return self.prescription(self.cell_truth, treat_above=treat_above, buffer_m=buffer_m, min_area_m2=min_area_m2)

    def oracle_holding(
        self, recall_pct: float, *, treat_above: float, buffer_m: float, min_area_m2: float
    ) -> Prescription:
        """The least a perfect map of this grid sprays to hold ``recall_pct`` of the weed, drawn as
        ``export`` draws: the truth's own cell shares at the highest threshold (at most
        ``treat_above``) whose zones, buffer included, hold that share (found by bisection over
        the cells' values: a lower threshold's zones contain a higher one's). Where even these
        spray more than a good prescription may, no map's zones are good."""
        values = np.unique(self.cell_truth[self.cells])
        candidates = np.concatenate([[0.0], np.nextafter(values[values > 0.0], -np.inf)])
        candidates = np.unique(np.clip(candidates, 0.0, treat_above))

        def drawn(i: int) -> Prescription:
            return self.oracle(treat_above=float(candidates[i]), buffer_m=buffer_m, min_area_m2=min_area_m2)

        best = drawn(0)  # every cell with weed: if even these do not hold the share, nothing does
        lo, hi = 0, candidates.size - 1  # the answer's index: the last candidate that holds the share
        if best.recall_pct < recall_pct:
            return best
        while lo < hi:
            mid = (lo + hi + 1) // 2
            at_mid = drawn(mid)
            if at_mid.recall_pct >= recall_pct:
                lo, best = mid, at_mid
            else:
                hi = mid - 1
        return best


def _index(coord_m: np.ndarray, cell_m: float, n: int) -> np.ndarray:
    """The cell of each coordinate along one axis, -1 outside ``[0, n)``."""
    idx = np.floor(coord_m / cell_m).astype(np.int64)
    return np.where((idx >= 0) & (idx < n), idx, -1)


def _runs_sum(values: np.ndarray, index: np.ndarray, n: int, axis: int) -> np.ndarray:
    """Sum ``values`` along ``axis`` into ``n`` bins; ``index`` non-decreasing where >= 0 (one run of
    pixels per bin, -1 before and after the grid left out)."""
    keep = np.flatnonzero(index >= 0)
    shape = list(values.shape)
    shape[axis] = n
    out = np.zeros(shape)
    if keep.size == 0:
        return out
    lo, hi = int(keep[0]), int(keep[-1]) + 1
    idx = index[lo:hi]
    kept = values[lo:hi] if axis == 0 else values[:, lo:hi]
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
    sums = np.add.reduceat(kept, starts, axis=axis, dtype=np.int64)
    if axis == 0:
        out[idx[starts]] = sums
    else:
        out[:, idx[starts]] = sums
    return out


def _counts(index: np.ndarray, n: int) -> np.ndarray:
    """How many pixels fall in each of ``n`` bins (``index`` -1: none)."""
    return np.bincount(index[index >= 0], minlength=n)[:n]


def _cell_sum(mask: np.ndarray, row_cell: np.ndarray, col_cell: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixel counts of ``mask`` in each grid cell (pixels assigned by their centre)."""
    by_col = _runs_sum(mask.view(np.uint8), col_cell, shape[1], axis=1)
    return _runs_sum(by_col, row_cell, shape[0], axis=0)


def _block_sum(mask: np.ndarray, block_px: int) -> np.ndarray:
    """Pixel counts of ``mask`` in blocks of ``block_px`` × ``block_px`` (the last ones partial)."""
    rows, cols = mask.shape
    pr = -rows % block_px
    pc = -cols % block_px
    padded = np.pad(np.asarray(mask, dtype=bool).view(np.uint8), ((0, pr), (0, pc)))
    r, c = padded.shape
    by_col = padded.reshape(r, c // block_px, block_px).sum(axis=2, dtype=np.int32)
    return by_col.reshape(r // block_px, block_px, c // block_px).sum(axis=1, dtype=np.int64).astype(float)
