"""The homogeneity test shared by the top-down representations (wedgelet, BSP-LSE, hexagon, BSP-region).

A leaf is homogeneous when the within-leaf variance of the mean map is at most ``mean_threshold``
and, when a variance map is given and ``var_threshold`` is set, the within-leaf variance of the
variance map divided by its largest value is at most ``var_threshold`` (relative, like the
quadtree's ``var_tol``: the GP's variance scale changes with its hyperparameters, and a map with
zero variance everywhere never splits on variance). To test both at once the maps are stacked as channels,
each divided by the square root of its threshold: a leaf is then homogeneous when the sum over
channels of its within-leaf variance is at most 1, and the squared error of a split is the sum of
the channels' squared errors. (The sum makes the joint test slightly stricter than each alone.)
"""

from __future__ import annotations

import numpy as np

from agent.mapping.representations.base import RepresentationError


def scaled_channels(
    mean_map: np.ndarray,
    var_map: np.ndarray | None,
    mean_threshold: float,
    var_threshold: float | None,
) -> np.ndarray:
    """Channels ``(C, ny, nx)``, each map centred and divided by ``sqrt(threshold)``.

    ``C`` is 1 (mean only) or 2 (mean and variance). Centring keeps the running sums of squares
    used by the line searches well conditioned; it changes no variance.
    """
    check_threshold("mean_threshold", mean_threshold)
    chans = [(mean_map - float(np.mean(mean_map))) / np.sqrt(mean_threshold)]
    if var_map is not None and var_threshold is not None:
        check_threshold("var_threshold", var_threshold)
        chans.append(relative(var_map) / np.sqrt(var_threshold))
    return np.stack(chans, axis=0)


def relative(var_map: np.ndarray) -> np.ndarray:
    """``var_map`` centred and divided by its largest value (zeros when that is not positive)."""
    top = float(np.max(var_map))
    if not top > 0:
        return np.zeros_like(var_map, dtype=float)
    return (var_map - float(np.mean(var_map))) / top


def check_threshold(name: str, value: float) -> None:
    """``RepresentationError`` unless ``value`` is a finite positive number."""
    if not (np.isfinite(value) and value > 0):
        raise RepresentationError(f"expected {name} > 0, got {value}")


def group_error(channels_flat: np.ndarray, labels_flat: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-group ``(count, mean squared error)`` of ``channels_flat`` ``(C, m)`` over ``labels_flat``.

    The error is the within-group variance summed over channels (1 = at the threshold).
    """
    counts = np.bincount(labels_flat, minlength=n).astype(float)
    safe = np.maximum(counts, 1.0)
    mse = np.zeros(n)
    for chan in channels_flat:
        s = np.bincount(labels_flat, weights=chan, minlength=n)
        ss = np.bincount(labels_flat, weights=chan * chan, minlength=n)
        mse += np.maximum(ss - s * s / safe, 0.0) / safe
    return counts, mse


def dyadic_leaf_count(channels: np.ndarray, min_side_px: int = 2) -> int:
    """Leaves of the quadtree that splits a dyadic square while it is not homogeneous.

    ``channels`` ``(C, ny, nx)`` as ``scaled_channels`` makes them (homogeneous: summed
    within-square variance ≤ 1). The root is the smallest power-of-two square holding the grid;
    squares are clipped to the grid, and no square is split below ``min_side_px``. Only the
    count is formed (from block sums, without building the tree): it measures how many
    homogeneous leaves the map needs, for representations that take a leaf count.
    """
    n_chan, ny, nx = channels.shape
    side = 1 << int(np.ceil(np.log2(max(ny, nx, 1))))
    pad = ((0, side - ny), (0, side - nx))
    s = np.stack([np.pad(c, pad) for c in channels])
    ss = s * s
    n = np.pad(np.ones((ny, nx)), pad)
    levels: list[tuple[np.ndarray, np.ndarray]] = []
    k = 1
    while side // k >= max(min_side_px, 1):
        b = side // k
        cnt = n.reshape(k, b, k, b).sum(axis=(1, 3))
        tot = s.reshape(n_chan, k, b, k, b).sum(axis=(2, 4))
        sq = ss.reshape(n_chan, k, b, k, b).sum(axis=(2, 4))
        safe = np.maximum(cnt, 1.0)
        levels.append((cnt, np.maximum(sq - tot * tot / safe, 0.0).sum(axis=0) / safe))
        k *= 2
    active = np.ones((1, 1), dtype=bool)
    leaves = 0
    for i, (cnt, var) in enumerate(levels):
        split = active & (var > 1.0) if i + 1 < len(levels) else np.zeros_like(active)
        leaves += int(np.count_nonzero(active & ~split & (cnt > 0)))
        active = split.repeat(2, axis=0).repeat(2, axis=1)
    return max(leaves, 1)
