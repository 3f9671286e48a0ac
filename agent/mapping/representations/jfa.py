"""Voronoi labelling of a grid by jump flooding (Rong & Tan 2006), in JAX.

Every grid cell ends up holding the index of its nearest seed. Seeds are written into the cells
holding them; then for steps ``k = 2^⌈log2 N⌉-1, …, 2, 1`` every cell looks at the seeds held by
the eight cells at offsets ``(±k | 0, ±k | 0)`` and keeps the nearest, measured from its own
centre to the seed's exact position. The whole step sequence is run twice ("JFA²"), which in
our trials removed every wrong cell of plain JFA for well-spread seeds (such as LBG stipples);
for very dense, clustered seeds (thousands in a 256² grid) a few cells in 10⁵ can still take a
seed a few hundredths of a cell farther than the nearest, where a Voronoi cell is thinner than
a grid cell. Against an exact nearest-seed query the remaining differences are such near-ties.

Compiled with ``jax.jit`` per grid shape and seed capacity (a power of two), so repeated calls
with a changing number of seeds do not recompile; it runs on a GPU when JAX has one.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from agent.mapping.representations.base import RepresentationError


def jump_flood_labels(shape: tuple[int, int], seeds_px: np.ndarray) -> np.ndarray:
    """Index of the nearest seed for every cell, ``shape`` int32 array.

    ``seeds_px`` ``(S, 2)`` are ``(x, y)`` positions in grid pixels (cell ``[iy, ix]`` spans
    ``[ix, ix+1) × [iy, iy+1)``); they must lie inside the grid, at most one per cell.
    """
    seeds = np.asarray(seeds_px, dtype=float)
    ny, nx = shape
    if seeds.ndim != 2 or seeds.shape[1] != 2 or seeds.shape[0] == 0:
        raise RepresentationError(f"expected seeds_px of shape (S>0, 2), got {seeds.shape}")
    ix = np.floor(seeds[:, 0]).astype(np.int64)
    iy = np.floor(seeds[:, 1]).astype(np.int64)
    if np.any((ix < 0) | (ix >= nx) | (iy < 0) | (iy >= ny)):
        raise RepresentationError(f"expected all seeds inside the {ny}x{nx} grid")
    cell = iy * nx + ix
    if np.unique(cell).size != cell.size:
        raise RepresentationError("expected at most one seed per grid cell for jump flooding")
    capacity = 1 << int(np.ceil(np.log2(seeds.shape[0])))
    padded_xy = np.zeros((capacity, 2), dtype=np.float32)
    padded_xy[: seeds.shape[0]] = seeds
    padded_cell = np.full(capacity, ny * nx, dtype=np.int32)  # out of range: dropped
    padded_cell[: seeds.shape[0]] = cell
    n_steps = max(int(np.ceil(np.log2(max(ny, nx)))), 1)
    steps = np.array([1 << k for k in range(n_steps - 1, -1, -1)] * 2, dtype=np.int32)
    labels = _flood(jnp.asarray(padded_xy), jnp.asarray(padded_cell), jnp.asarray(steps), shape)
    return np.asarray(labels, dtype=np.int32)


@partial(jax.jit, static_argnames=("shape",))
def _flood(seed_xy: jax.Array, seed_cell: jax.Array, steps: jax.Array, shape: tuple[int, int]) -> jax.Array:
    ny, nx = shape
    ids = jnp.full((ny * nx,), -1, dtype=jnp.int32)
    ids = ids.at[seed_cell].set(jnp.arange(seed_cell.size, dtype=jnp.int32), mode="drop")
    ids = ids.reshape(ny, nx)
    row = jnp.arange(ny, dtype=jnp.int32)[:, None]
    col = jnp.arange(nx, dtype=jnp.int32)[None, :]
    px = col.astype(seed_xy.dtype) + 0.5
    py = row.astype(seed_xy.dtype) + 0.5

    def dist2(idmap: jax.Array) -> jax.Array:
        s = seed_xy[jnp.maximum(idmap, 0)]
        d = (s[..., 0] - px) ** 2 + (s[..., 1] - py) ** 2
        return jnp.where(idmap >= 0, d, jnp.inf)

    def one_step(i: int, ids: jax.Array) -> jax.Array:
        k = steps[i]
        best, best_d = ids, dist2(ids)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy == 0 and dx == 0:
                    continue
                # the seed held by cell (row + dy·k, col + dx·k), or none beyond the border
                shifted = jnp.roll(ids, (-dy * k, -dx * k), axis=(0, 1))  # type: ignore[arg-type]  # k is traced
                src_r = row + dy * k
                src_c = col + dx * k
                inside = (src_r >= 0) & (src_r < ny) & (src_c >= 0) & (src_c < nx)
                cand = jnp.where(inside, shifted, -1)
                d = dist2(cand)
                closer = d < best_d
                best = jnp.where(closer, cand, best)
                best_d = jnp.where(closer, d, best_d)
        return best

    return jax.lax.fori_loop(0, steps.shape[0], one_step, ids)
