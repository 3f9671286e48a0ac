"""Variable-resolution hexagon map (after Birch et al. 2007): the coarsest hexagonal cell that fits.

Why a planar lattice and not H3: the field frame is metres on a local tangent plane, and a
field is tens to hundreds of metres across. H3 cells live on an icosahedral projection of the
globe; over one field they are rotated and sheared against the field frame by an amount that
depends on where on Earth the field lies, its resolutions step by √7 in area so only one or two
of them fall between a grid cell and the field, and using them would tie the core to WGS84,
which the design keeps at the autopilot edge. A hexagonal lattice laid in the field frame has
none of these problems and keeps what the paper uses H3 for: hexagonal cells at several nested
resolutions.

The hierarchy is H3's aperture 7, made exactly nested (generalised balanced ternary): level 0 is
a pointy-top hexagonal lattice with ``spacing_px`` between centres; the cells of level ``ℓ+1``
are the seven-cell rosettes (a cell and its six neighbours) of level ``ℓ``, centred on the
sublattice ``3q + r ≡ 0 (mod 7)`` of level ``ℓ``'s axial coordinates ``(q, r)``. Rosettes tile
the plane, so every level partitions the grid and each cell is exactly the union of seven
children; each level is √7 coarser and turned by atan(√3/5) ≈ 19.1°. A grid cell belongs to the
level-0 hexagon whose centre is nearest to its centre.

A grid cell's leaf is its coarsest ancestor that is homogeneous (``homogeneity.py``: mean, and
variance when given); where none is, its level-0 hexagon. This is the top-down rule "keep the
coarsest hexagon meeting the error threshold, else look at its children".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import (
    Partition,
    RepresentationError,
    check_maps,
    compact_labels,
)
from agent.mapping.representations.homogeneity import group_error, scaled_channels

_SQRT3 = float(np.sqrt(3.0))
# axial offset from a rosette centre to the member with residue (3q + r) mod 7 = k
_MEMBER_OFFSET = np.array([(0, 0), (0, 1), (1, -1), (1, 0), (-1, 0), (-1, 1), (0, -1)])


@dataclass(frozen=True)
class HexagonSettings:
    """Hexagon-map parameters (the paper gives none; these are documented defaults).

    ``spacing_px``: centre-to-centre distance of level-0 hexagons in grid cells (area
    ``√3/2 · spacing²`` cells). ``n_levels``: resolutions above level 0, each √7 coarser;
    ``None`` picks the fewest whose coarsest cell covers the grid. Thresholds as in
    ``homogeneity.py``.
    """

    spacing_px: float = 2.0
    n_levels: int | None = None
    mean_threshold: float = 2e-4
    var_threshold: float | None = 1e-3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.spacing_px) and self.spacing_px >= 1.0):
            raise RepresentationError(f"expected spacing_px >= 1, got {self.spacing_px}")
        if self.n_levels is not None and self.n_levels < 0:
            raise RepresentationError(f"expected n_levels >= 0, got {self.n_levels}")


def build_hexagon(
    grid: Grid,
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    settings: HexagonSettings = HexagonSettings(),
) -> Partition:
    """Hexagon map of ``mean_map`` (``grid.shape``).

    The descriptor holds per leaf ``cell`` = (level, q, r) in that level's axial coordinates
    (int16 level, int32 q and r): enough, with ``spacing_px``, to redraw it.
    """
    mean, var = check_maps(grid, mean_map, var_map)
    chans = scaled_channels(mean, var, settings.mean_threshold, settings.var_threshold)
    flat = chans.reshape(chans.shape[0], -1)
    ny, nx = grid.shape
    n_levels = settings.n_levels
    if n_levels is None:
        cell0_px = _SQRT3 / 2.0 * settings.spacing_px**2
        n_levels = max(int(np.ceil(np.log(4.0 * ny * nx / cell0_px) / np.log(7.0))), 0)
    iy, ix = np.indices(grid.shape)
    q, r = hex_round((ix.ravel() + 0.5) / settings.spacing_px, (iy.ravel() + 0.5) / settings.spacing_px)

    leaf = np.full(ny * nx, -1, dtype=np.int64)
    cells: list[tuple[int, np.ndarray, np.ndarray]] = []
    ids, first = _cell_ids(q, r)
    level_cells = [(ids, q[first], r[first])]
    for _ in range(n_levels):
        q, r = rosette_parent(q, r)
        ids, first = _cell_ids(q, r)
        level_cells.append((ids, q[first], r[first]))
    # coarsest first: a cell whose every ancestor failed and which passes is a leaf
    offset = 0
    for level in range(len(level_cells) - 1, -1, -1):
        ids, cq, cr = level_cells[level]
        n_cells = cq.size
        open_px = leaf < 0
        _, mse = group_error(flat[:, open_px], ids[open_px], n_cells)
        counts = np.bincount(ids[open_px], minlength=n_cells)
        take = (counts > 0) & ((mse <= 1.0) | (level == 0))
        chosen = open_px & take[ids]
        leaf[chosen] = offset + ids[chosen]
        kept = np.flatnonzero(take)
        cells.append((level, cq[kept], cr[kept]))
        offset += n_cells
    index_map = compact_labels(leaf.reshape(grid.shape))
    descriptor = {
        "level": np.concatenate([np.full(c[1].size, c[0], np.int16) for c in cells]),
        "qr": np.concatenate([np.stack([c[1], c[2]], axis=1) for c in cells]).astype(np.int32),
    }
    return Partition.from_index_map(grid, index_map, mean, var, snap_centroids=True, descriptor=descriptor)


def hex_round(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axial coordinates ``(q, r)`` of the pointy-top unit-spacing hexagon holding each point.

    Centres sit at ``x = q + r/2``, ``y = r·√3/2``; points are in units of the spacing.
    """
    rf = y * (2.0 / _SQRT3)
    qf = x - rf / 2.0
    sf = -qf - rf
    qi, ri, si = np.round(qf), np.round(rf), np.round(sf)
    dq, dr, ds = np.abs(qi - qf), np.abs(ri - rf), np.abs(si - sf)
    fix_q = (dq > dr) & (dq > ds)
    fix_r = ~fix_q & (dr > ds)
    qi = np.where(fix_q, -ri - si, qi)
    ri = np.where(fix_r, -qi - si, ri)
    return qi.astype(np.int64), ri.astype(np.int64)


def rosette_parent(q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axial coordinates one level up of the rosettes holding cells ``(q, r)``.

    The rosette centres are the cells with ``3q + r ≡ 0 (mod 7)``; in the basis
    ``(2, 1), (-1, 3)`` of that sublattice they are the next level's axial coordinates.
    """
    k = np.mod(3 * q + r, 7)
    cq = q - _MEMBER_OFFSET[k, 0]
    cr = r - _MEMBER_OFFSET[k, 1]
    return (3 * cq + cr) // 7, (2 * cr - cq) // 7


def _cell_ids(q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compact ids ``0 … m-1`` of the distinct cells ``(q, r)`` and one member index of each."""
    qq = q - q.min()
    rr = r - r.min()
    key = qq * (int(rr.max()) + 1) + rr
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return inverse.astype(np.int64), first


def leaves_from_cells(shape: tuple[int, int], spacing_px: float, level: np.ndarray, qr: np.ndarray) -> np.ndarray:
    """The index map ``shape`` that a hexagon descriptor draws (leaf ``i`` = row ``i``); -1 where none."""
    iy, ix = np.indices(shape)
    q, r = hex_round((ix.ravel() + 0.5) / spacing_px, (iy.ravel() + 0.5) / spacing_px)
    labels = np.full(q.size, -1, dtype=np.int32)
    for lv in range(int(np.max(level)) + 1):
        rows = np.flatnonzero(level == lv)
        if rows.size:
            lookup = {(int(a), int(b)): int(i) for i, (a, b) in zip(rows, qr[rows])}
            hit = np.array([lookup.get((int(a), int(b)), -1) for a, b in zip(q, r)])
            labels = np.where(hit >= 0, hit, labels)
        q, r = rosette_parent(q, r)
    return labels.reshape(shape)
