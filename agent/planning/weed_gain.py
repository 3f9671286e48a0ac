"""The weed-seeking objective: the weed a path is expected to find, per second it takes.

The gain density of a planner-grid cell c is

    g(c) = A_c · (max(μ_c, 0) + κ·σ_c + β)   if c is in the field and not yet seen, else 0,

with μ the posterior mean weed fraction, σ the posterior standard deviation of f, A_c the
cell's area (m²), κ the weight of what the map does not know yet and β a floor that values
unseen ground for itself (a flat posterior still pulls the vehicle to ground it has not seen).
So g counts expected weed area (m²) on ground no frame has covered, and a footprint entirely
seen gains exactly 0. A waypoint w gains G(w) = Σ g over the cells whose centres lie in its
footprint; a path P = (w₁ … w_d) gains

    G(P) = Σ_k G(w_k) − Σ_{i<j} G(w_i ∩ w_j)

(inclusion–exclusion to pairs: ground two footprints share counts once), and its utility is
the rate

    U(P) = G(P) / (L(P) / v + d · t_frame),

L the polyline length from the vehicle through the waypoints, v the speed and t_frame the time a
frame costs beyond the flight (capture, compute). Every box sum is one lookup in a summed-area
table of g, so all paths are scored at once. Frames are taken at the centres of tiles a little
smaller than the footprint (``tile_centres``, sides from ``fitted_pitch_m``), so neighbouring
footprints overlap and leave no sliver between them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agent.mapping import threads
from agent.mapping.grid import Grid

FINE_CELLS_PER_FOOTPRINT = 24  # the weed objective's coverage raster: cells per footprint side
MAX_FINE_FACTOR = 6  # ... at most this many per planner cell and axis
GAIN_BAND_CELLS = 1 << 16  # the gain table is summed along its rows in bands of about this many cells


def fine_factor(grid: Grid, footprint_side_m: float) -> int:
    """Raster cells per planner cell and axis of the weed objective's coverage raster: cells of
    about a 24th of the footprint side, at most 6 per planner cell (a 4 ha field's raster is then
    768 x 768 cells, not 1024 x 1024)."""
    return int(np.clip(np.ceil(grid.cell_m / (footprint_side_m / FINE_CELLS_PER_FOOTPRINT)), 1, MAX_FINE_FACTOR))


def fine_grid(grid: Grid, factor: int) -> Grid:
    """``grid`` split into ``factor × factor`` cells each."""
    return Grid(origin_m=grid.origin_m, cell_m=grid.cell_m / factor, shape=(grid.ny * factor, grid.nx * factor))


@dataclass(frozen=True)
class WeedGainSettings:
    """κ (weight of the posterior std), β (floor per m² of unseen ground), t_frame (s)."""

    kappa: float = 0.1
    floor: float = 0.01
    frame_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("kappa", "floor"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"expected {name} >= 0, got {getattr(self, name)}")
        if not self.frame_s > 0:
            raise ValueError(f"expected frame_s > 0, got {self.frame_s}")


@dataclass(frozen=True, eq=False)
class GainMap:
    """The summed-area table of the gain density on ``grid`` (``(ny + 1, nx + 1)``)."""

    grid: Grid
    table: np.ndarray

    @classmethod
    def build(
        cls, grid: Grid, mean: np.ndarray, var: np.ndarray, unseen: np.ndarray, settings: WeedGainSettings
    ) -> GainMap:
        """``mean``, ``var`` (posterior of f) and ``unseen`` (field cells no frame has covered)
        are ``grid.shape`` arrays."""
        for name, a in (("mean", mean), ("var", var), ("unseen", unseen)):
            if np.shape(a) != grid.shape:
                raise ValueError(f"expected {name} of shape {grid.shape}, got {np.shape(a)}")
        density = np.maximum(np.asarray(mean, float), 0.0) + settings.kappa * np.sqrt(np.maximum(var, 0.0))
        g = np.where(np.asarray(unseen, bool), (density + settings.floor) * grid.cell_m**2, 0.0)
        table = np.zeros((grid.ny + 1, grid.nx + 1))
        table[1:, 1:] = g.cumsum(axis=0).cumsum(axis=1)
        return cls(grid=grid, table=table)

    @classmethod
    def from_blocks(
        cls,
        grid: Grid,
        factor: int,
        mean: np.ndarray,
        var: np.ndarray,
        ground: np.ndarray,
        seen: np.ndarray,
        settings: WeedGainSettings,
    ) -> GainMap:
        """The same table as ``build`` on the fine ``grid``, from a posterior given on a grid
        ``factor`` times coarser: ``mean`` and ``var`` are ``(ny/factor, nx/factor)``, ``seen``
        is the fine raster's, ``ground`` (the cells to be seen) either. The density is formed on
        the coarse cells and spread over their fine cells in one pass."""
        k = int(factor)
        cy, cx = grid.ny // k, grid.nx // k
        if cy * k != grid.ny or cx * k != grid.nx:
            raise ValueError(f"expected a fine grid of whole {k} x {k} blocks, got shape {grid.shape}")
        for name, a in (("mean", mean), ("var", var)):
            if np.shape(a) != (cy, cx):
                raise ValueError(f"expected {name} of shape {(cy, cx)}, got {np.shape(a)}")
        if np.shape(seen) != grid.shape:
            raise ValueError(f"expected seen of shape {grid.shape}, got {np.shape(seen)}")
        if np.shape(ground) not in ((cy, cx), grid.shape):
            raise ValueError(f"expected ground of shape {(cy, cx)} or {grid.shape}, got {np.shape(ground)}")
        density = np.maximum(np.asarray(mean, float), 0.0) + settings.kappa * np.sqrt(np.maximum(var, 0.0))
        block = (density + settings.floor) * grid.cell_m**2
        open_fine = ~np.asarray(seen, bool)
        if np.shape(ground) == (cy, cx):
            block = np.where(np.asarray(ground, bool), block, 0.0)
        else:
            open_fine = open_fine & np.asarray(ground, bool)
        open_blocks = open_fine.reshape(cy, k, cx, k)
        table = np.empty((grid.ny + 1, grid.nx + 1))
        table[0], table[1:, 0] = 0.0, 0.0  # the rest is written below

        def along_rows(coarse: slice) -> None:  # g on these coarse rows' fine rows, summed along each
            rows = coarse.stop - coarse.start
            g = np.empty((rows, k, cx, k))
            np.multiply(block[coarse, None, :, None], open_blocks[coarse], out=g)
            np.cumsum(g.reshape(rows * k, grid.nx), axis=1, out=table[1 + coarse.start * k : 1 + coarse.stop * k, 1:])

        # by bands of rows (each band's g stays in the cache), over the grid workers
        bands = np.linspace(0, cy, max(1, min(cy, -(-grid.ny * grid.nx // GAIN_BAND_CELLS))) + 1).astype(int)
        threads.parallel_map(along_rows, [slice(int(a), int(b)) for a, b in zip(bands[:-1], bands[1:]) if b > a])
        for i in range(1, grid.ny + 1):  # row by row: contiguous adds, 2-3x faster than cumsum down columns
            np.add(table[i - 1, 1:], table[i, 1:], out=table[i, 1:])
        return cls(grid=grid, table=table)

    def box_sum(self, x0_m: np.ndarray, x1_m: np.ndarray, y0_m: np.ndarray, y1_m: np.ndarray) -> np.ndarray:
        """Gain of the cells whose centres lie inside each box ``[x0, x1] × [y0, y1]`` (the rule of
        ``Grid.box_slices``), for arrays of boxes of any shape; empty boxes gain 0."""
        g = self.grid
        ox, oy = g.origin_m
        c0 = np.clip(np.ceil((np.asarray(x0_m) - ox) / g.cell_m - 0.5), 0, g.nx).astype(np.intp)
        c1 = np.clip(np.floor((np.asarray(x1_m) - ox) / g.cell_m - 0.5) + 1, 0, g.nx).astype(np.intp)
        r0 = np.clip(np.ceil((np.asarray(y0_m) - oy) / g.cell_m - 0.5), 0, g.ny).astype(np.intp)
        r1 = np.clip(np.floor((np.asarray(y1_m) - oy) / g.cell_m - 0.5) + 1, 0, g.ny).astype(np.intp)
        c1, r1 = np.maximum(c1, c0), np.maximum(r1, r0)
        t = self.table
        return t[r1, c1] - t[r0, c1] - t[r1, c0] + t[r0, c0]

    def footprint_gain(self, centres_m: np.ndarray, side_m: float) -> np.ndarray:
        """``(...)`` gain of north-up square footprints of ``side_m`` at ``centres_m`` (``(..., 2)``)."""
        c = np.asarray(centres_m, dtype=float)
        h = side_m / 2.0
        return self.box_sum(c[..., 0] - h, c[..., 0] + h, c[..., 1] - h, c[..., 1] + h)

    def path_gain(self, points_m: np.ndarray, side_m: float) -> np.ndarray:
        """``(P,)`` gain of paths of waypoints ``points_m`` (``(P, d, 2)``), shared ground once
        (to pairs)."""
        pts = np.asarray(points_m, dtype=float)
        if pts.ndim != 3 or pts.shape[2] != 2:
            raise ValueError(f"expected points_m of shape (P, d, 2), got {pts.shape}")
        total = self.footprint_gain(pts, side_m).sum(axis=1)
        d = pts.shape[1]
        h = side_m / 2.0
        for i in range(d):
            for j in range(i + 1, d):
                a, b = pts[:, i], pts[:, j]
                x0 = np.maximum(a[:, 0], b[:, 0]) - h
                x1 = np.minimum(a[:, 0], b[:, 0]) + h
                y0 = np.maximum(a[:, 1], b[:, 1]) - h
                y1 = np.minimum(a[:, 1], b[:, 1]) + h
                overlap = (x0 < x1) & (y0 < y1)
                total -= np.where(overlap, self.box_sum(x0, np.maximum(x1, x0), y0, np.maximum(y1, y0)), 0.0)
        return np.maximum(total, 0.0)


def rate(
    gain: np.ndarray | float, length_m: np.ndarray | float, n_frames: int | np.ndarray, speed_m_s: float, frame_s: float
) -> np.ndarray:
    """Gain per second: ``gain / (length / speed + frames · frame_s)``."""
    return np.asarray(gain) / (np.asarray(length_m) / speed_m_s + np.asarray(n_frames) * frame_s)


Pitch = float | tuple[float, float]  # a tile's side, or its (east, north) sides


def _pitch(pitch_m: Pitch) -> np.ndarray:
    p = np.broadcast_to(np.asarray(pitch_m, dtype=float), (2,))
    if not np.all(p > 0):
        raise ValueError(f"expected pitch_m > 0, got {pitch_m}")
    return p


def fitted_pitch_m(extent_m: tuple[float, float], side_m: float, overlap_m: float) -> tuple[float, float]:
    """Tile sides that split each extent into whole tiles at most ``side_m − overlap_m`` long:
    as few tiles as a lawnmower's frames, and neighbouring footprints of ``side_m`` overlap by at
    least ``overlap_m``."""
    most = side_m - overlap_m
    if not most > 0:
        raise ValueError(f"expected overlap_m below the footprint side {side_m}, got {overlap_m}")
    return tuple(e / max(1, int(np.ceil(e / most - 1e-9))) for e in extent_m)  # type: ignore[return-value]


def tile_centres(grid: Grid, pitch_m: Pitch) -> np.ndarray:
    """``(T, 2)`` centres of the tiles of ``pitch_m`` that cover the grid, from its south-west
    corner: the only places the weed objective takes frames, so that footprints (a little larger
    than a tile) overlap their neighbours and leave no sliver between them."""
    px, py = _pitch(pitch_m)
    ox, oy = grid.origin_m
    nx, ny = tile_counts(grid, pitch_m)
    gx, gy = np.meshgrid(ox + (np.arange(nx) + 0.5) * px, oy + (np.arange(ny) + 0.5) * py)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def tile_counts(grid: Grid, pitch_m: Pitch) -> tuple[int, int]:
    """Tiles of ``pitch_m`` along x and y that cover the grid (``tile_centres`` holds ``nx · ny``,
    row by row from the south)."""
    pitch = _pitch(pitch_m)
    return int(np.ceil(grid.nx * grid.cell_m / pitch[0] - 1e-9)), int(np.ceil(grid.ny * grid.cell_m / pitch[1] - 1e-9))


def _tile_col_row(points_m: np.ndarray, grid: Grid, pitch: np.ndarray) -> np.ndarray:
    """``(..., 2)`` column and row of the tile holding each point (unclipped)."""
    return np.floor((np.asarray(points_m, dtype=float) - np.asarray(grid.origin_m, dtype=float)) / pitch)


def snap_to_tiles(points_m: np.ndarray, grid: Grid, pitch_m: Pitch) -> np.ndarray:
    """The centre of the tile (``tile_centres``) holding each point, same shape as ``points_m``."""
    p = _pitch(pitch_m)
    return np.asarray(grid.origin_m, dtype=float) + (_tile_col_row(points_m, grid, p) + 0.5) * p


def tile_index(points_m: np.ndarray, grid: Grid, pitch_m: Pitch) -> np.ndarray:
    """``(...)`` index into ``tile_centres`` of the tile holding each point ``(..., 2)``, −1 for a
    point beyond the tiles."""
    p = _pitch(pitch_m)
    nx, ny = tile_counts(grid, pitch_m)
    cr = _tile_col_row(points_m, grid, p).astype(np.intp)
    inside = (cr[..., 0] >= 0) & (cr[..., 0] < nx) & (cr[..., 1] >= 0) & (cr[..., 1] < ny)
    return np.where(inside, cr[..., 1] * nx + cr[..., 0], -1)


def in_tile(points_m: np.ndarray, centre_m: np.ndarray, pitch_m: Pitch) -> np.ndarray:
    """Whether each point ``(..., 2)`` lies in the tile of ``pitch_m`` centred at ``centre_m``."""
    d = np.abs(np.asarray(points_m, dtype=float) - np.asarray(centre_m, dtype=float))
    p = _pitch(pitch_m)
    return (d[..., 0] < p[0] / 2.0) & (d[..., 1] < p[1] / 2.0)


AXIS_STEP_M = 0.05  # how finely a barred tile's frame is slid along its row or column


def admissible_frames(
    tiles_m: np.ndarray,
    pitch_m: Pitch,
    gain: GainMap,
    side_m: float,
    admits: Callable[[np.ndarray], np.ndarray],
    *,
    per_side: int = 7,
) -> tuple[np.ndarray, np.ndarray]:
    """Where each tile's frame may be taken: its centre where ``admits`` it; else, for a tile
    whose footprint still gains, the admitted point nearest its centre slid along its row or
    along its column (the footprint then keeps the tile's extent across the slide, so it meets
    its neighbours' with no sliver between), the shorter slide of the two; failing both,
    the admitted point of a ``per_side × per_side`` lattice around the tile (as far out as a
    footprint that still overlaps it) that gains the most. So the ground beside a no-fly zone is
    still seen, from outside it. Returns the positions ``(T, 2)`` and whether each tile has one."""
    tiles = np.asarray(tiles_m, dtype=float)
    usable = np.asarray(admits(tiles), dtype=bool)
    out = tiles.copy()
    moved = np.flatnonzero(~usable & (gain.footprint_gain(tiles, side_m) > 0))
    if not moved.size:
        return out, usable
    reach = 0.9 * (_pitch(pitch_m) + side_m) / 2.0
    centres = tiles[moved]
    # slid along each axis: the admitted point nearest the centre on the row and on the column
    best_pos = np.full((moved.size, 2), np.nan)
    best_gain = np.full(moved.size, -np.inf)
    best_shift = np.full(moved.size, np.inf)
    for axis in (0, 1):
        n = int(np.ceil(reach[axis] / AXIS_STEP_M))
        shifts = np.arange(-n, n + 1) * AXIS_STEP_M
        shifts = shifts[np.argsort(np.abs(shifts), kind="stable")]  # nearest first
        line = np.repeat(centres[:, None, :], shifts.size, axis=1)
        line[:, :, axis] += shifts[None, :]
        ok = np.asarray(admits(line.reshape(-1, 2)), dtype=bool).reshape(moved.size, -1)
        first = np.argmax(ok, axis=1)
        found = ok[np.arange(moved.size), first]
        pos = line[np.arange(moved.size), first]
        g = np.where(found, gain.footprint_gain(pos, side_m), -np.inf)
        shift = np.abs(shifts[first])
        # the shorter slide (out across the nearest edge of the zone: the other axis's extent kept
        # where the neighbours' frames meet it), the more gaining one when both are as short
        better = (g > 0) & ((shift < best_shift) | ((shift == best_shift) & (g > best_gain)))
        best_pos[better], best_gain[better], best_shift[better] = pos[better], g[better], shift[better]
    slid = np.isfinite(best_gain)
    out[moved[slid]] = best_pos[slid]
    usable[moved[slid]] = True
    rest = moved[~slid]
    if rest.size:  # neither slide is admitted (or gains): the best admitted point around the tile
        f = np.linspace(-1.0, 1.0, per_side)
        offsets = np.stack(np.meshgrid(f * reach[0], f * reach[1]), axis=-1).reshape(-1, 2)
        lattice = tiles[rest][:, None, :] + offsets[None, :, :]
        flat = lattice.reshape(-1, 2)
        ok = np.asarray(admits(flat), dtype=bool).reshape(rest.size, -1)
        g = np.where(ok, gain.footprint_gain(flat, side_m).reshape(rest.size, -1), -np.inf)
        best = np.argmax(g, axis=1)
        out[rest] = lattice[np.arange(rest.size), best]
        usable[rest] = ok.any(axis=1)
    return out, usable
