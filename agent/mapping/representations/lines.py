"""Best straight cut of many pixel groups at once: the line search behind wedgelet and BSP-LSE.

A line with unit normal ``(cos θ, sin θ)`` and offset ``ρ`` (pixels) cuts a group of pixels into
``x cos θ + y sin θ < ρ`` and ``> ρ``. For one orientation, sorting a group's pixels by their
projection ``x cos θ + y sin θ`` turns every offset into a split position of the sorted list, so
prefix sums give the squared error of both halves at *every* offset in one pass: the offset
search is exhaustive, and only the orientations are sampled. Many groups are searched together
by sorting on (group, projection) and taking prefix sums over the concatenation.

Pixel coordinates are cell centres in grid pixels: ``x = ix + 0.5``, ``y = iy + 0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_GAP_PX = 1e-3  # projections closer than this count as equal: no line passes between them, so
# a line stored in float32 (error ~1e-5 px on a 1000 px grid) still puts every cell on its side


@dataclass(frozen=True)
class Cuts:
    """The best cut found per group; ``sse`` is ``inf`` where a group has no admissible cut.

    ``cos``, ``sin``: the line normal; ``rho_px``: its offset; shapes ``(G,)``.
    """

    sse: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    rho_px: np.ndarray

    def better(self, other: Cuts) -> Cuts:
        """Per group, whichever of ``self`` and ``other`` has the lower error."""
        take = other.sse < self.sse
        return Cuts(
            sse=np.where(take, other.sse, self.sse),
            cos=np.where(take, other.cos, self.cos),
            sin=np.where(take, other.sin, self.sin),
            rho_px=np.where(take, other.rho_px, self.rho_px),
        )


def pixel_xy(shape: tuple[int, int]) -> np.ndarray:
    """Cell centres ``(ny*nx, 2)`` as ``(x, y)`` in pixels, row-major over ``[iy, ix]``."""
    iy, ix = np.indices(shape)
    return np.stack([ix.ravel() + 0.5, iy.ravel() + 0.5], axis=1)


def far_side(xy_px: np.ndarray, cos: np.ndarray, sin: np.ndarray, rho_px: np.ndarray) -> np.ndarray:
    """Whether each point lies beyond its line (``x cos + y sin > rho``); all arrays ``(m,)``."""
    return xy_px[:, 0] * cos + xy_px[:, 1] * sin > rho_px


class LineSearch:
    """Exhaustive-offset line search over a fixed set of orientations for pixels ``xy_px``.

    ``channels`` is ``(C, n)`` (see ``homogeneity.scaled_channels``); the global sort order of
    every orientation is computed once and reused for any subset of pixels.
    """

    def __init__(self, xy_px: np.ndarray, channels: np.ndarray, angles_rad: np.ndarray) -> None:
        self.xy = xy_px
        self.channels = channels
        self.cos = np.cos(angles_rad)
        self.sin = np.sin(angles_rad)
        proj = xy_px[:, 0][None, :] * self.cos[:, None] + xy_px[:, 1][None, :] * self.sin[:, None]
        self.proj = proj
        self.order = np.argsort(proj, axis=1, kind="stable")

    def best(self, pix: np.ndarray, group: np.ndarray, n_groups: int, min_px: int = 1) -> Cuts:
        """Best cut per group over the sampled orientations.

        ``pix`` ``(m,)`` are pixel indices, ``group`` ``(m,)`` their group ids in ``0 … n_groups-1``.
        Each half must hold at least ``min_px`` pixels.
        """
        n = self.xy.shape[0]
        # small integer keys let numpy's stable sort use radix sort
        key_type = np.uint16 if n_groups < np.iinfo(np.uint16).max else np.int64
        gid = np.full(n, np.iinfo(key_type).max, dtype=key_type)
        gid[pix] = group
        counts = np.bincount(group, minlength=n_groups)
        best = _no_cuts(n_groups)
        for k in range(self.cos.size):
            seq = self.order[k][gid[self.order[k]] != np.iinfo(key_type).max]
            seq = seq[np.argsort(gid[seq], kind="stable")]
            cuts = _cuts_of_sorted(self.proj[k][seq], self.channels[:, seq], counts, min_px, self.cos[k], self.sin[k])
            best = best.better(cuts)
        return best

    def best_at(
        self, pix: np.ndarray, group: np.ndarray, n_groups: int, angle_rad: np.ndarray, min_px: int = 1
    ) -> Cuts:
        """Best cut per group at one orientation per group, ``angle_rad`` ``(n_groups,)``."""
        c = np.cos(angle_rad)
        s = np.sin(angle_rad)
        proj = self.xy[pix, 0] * c[group] + self.xy[pix, 1] * s[group]
        order = np.lexsort((proj, group))
        counts = np.bincount(group, minlength=n_groups)
        return _cuts_of_sorted(proj[order], self.channels[:, pix[order]], counts, min_px, c, s)


def two_piece_sse_bound(channels: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """A lower bound ``(n_groups,)`` on the squared error of any split of each group into two parts.

    ``channels`` ``(C, m)``, ``group`` ``(m,)`` in ``0 … n_groups-1``. Per channel, the best
    two-part split of a group's values ignoring where the pixels lie (sort the values, best
    split point of the sorted list: 1-D two-means) is no worse than any straight cut; the sum
    over channels bounds the multi-channel error of every cut from below. One sort per channel
    instead of one per orientation: a cheap test that no line can make a group homogeneous.
    """
    out = np.zeros(n_groups)
    counts = np.bincount(group, minlength=n_groups)
    nonempty = np.flatnonzero(counts)
    cnt = counts[nonempty]
    starts = np.cumsum(cnt) - cnt
    length = int(cnt.sum())
    if length == 0:
        return out
    n_left = (np.arange(length) - np.repeat(starts, cnt)).astype(float)
    n_right = np.repeat(cnt, cnt) - n_left
    for chan in channels:
        v = chan[np.lexsort((chan, group))]
        excl = np.cumsum(v) - v
        left = excl - np.repeat(excl[starts], cnt)
        total = np.add.reduceat(v, starts)
        right = np.repeat(total, cnt) - left
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = np.where(
                n_left > 0, left * left / n_left + right * right / n_right, np.repeat(total * total / cnt, cnt)
            )
        best = np.maximum.reduceat(gain, starts)
        out[nonempty] += np.maximum(np.add.reduceat(v * v, starts) - best, 0.0)
    return out


def _no_cuts(n: int) -> Cuts:
    return Cuts(sse=np.full(n, np.inf), cos=np.ones(n), sin=np.zeros(n), rho_px=np.zeros(n))


def _cuts_of_sorted(
    proj: np.ndarray,
    vals: np.ndarray,
    counts: np.ndarray,
    min_px: int,
    cos: float | np.ndarray,
    sin: float | np.ndarray,
) -> Cuts:
    """Best split position of each group in a (group, projection)-sorted sequence.

    ``proj`` ``(L,)``, ``vals`` ``(C, L)``; group ``g`` occupies ``counts[g]`` consecutive places
    (groups in id order, empty groups allowed). A split's squared error is the group's total
    sum of squares minus ``Σ_c (S_left² / n_left + S_right² / n_right)``, so only prefix sums of
    the values are needed, and the best split is the one with the largest such gain.
    """
    n_groups = counts.size
    length = proj.size
    out = _no_cuts(n_groups)
    if length == 0:
        return out
    nonempty = np.flatnonzero(counts)
    cnt = counts[nonempty]
    starts = np.cumsum(cnt) - cnt
    csum = np.cumsum(vals, axis=1)
    excl = csum - vals  # sum of everything before position i
    seg_total = np.add.reduceat(vals, starts, axis=1)  # (C, G')
    seg_sq = np.add.reduceat(vals * vals, starts, axis=1).sum(axis=0)
    n_left = (np.arange(length) - np.repeat(starts, cnt)).astype(float)
    n_right = np.repeat(cnt, cnt) - n_left
    left = excl - np.repeat(excl[:, starts], cnt, axis=1)
    right = np.repeat(seg_total, cnt, axis=1) - left
    ok = (n_left >= min_px) & (n_right >= min_px)
    ok[1:] &= proj[1:] - proj[:-1] > _GAP_PX
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.sum(left * left, axis=0) / n_left + np.sum(right * right, axis=0) / n_right
    gain = np.where(ok, gain, -np.inf)
    best_gain = np.maximum.reduceat(gain, starts)
    hit = np.flatnonzero(gain == np.repeat(best_gain, cnt))
    seg_hit = np.repeat(np.arange(cnt.size), cnt)[hit]
    first = np.ones(hit.size, dtype=bool)
    first[1:] = seg_hit[1:] != seg_hit[:-1]
    pos, seg = hit[first], seg_hit[first]
    finite = np.isfinite(best_gain[seg])
    pos, seg = pos[finite], seg[finite]
    groups = nonempty[seg]
    out.sse[groups] = np.maximum(seg_sq[seg] - best_gain[seg], 0.0)
    out.rho_px[groups] = 0.5 * (proj[pos - 1] + proj[pos])
    c = np.broadcast_to(np.asarray(cos, dtype=float), (n_groups,))
    s = np.broadcast_to(np.asarray(sin, dtype=float), (n_groups,))
    out.cos[groups] = c[groups]
    out.sin[groups] = s[groups]
    return out
