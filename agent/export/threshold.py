"""The weed fraction a map's treatment zones are drawn above.

``treat_above`` is the agronomic threshold: ground whose mapped weed fraction is above it is
sprayed. A map of samples a frame wide is smoother than the weed under it, so part of the weed
lies in cells it maps below the threshold. ``treat_share`` asks instead for zones that hold a
share of the weed the map itself holds: the threshold drops to the largest value whose cells
above it hold at least ``treat_share`` of the map's weed (the sum of its cells' weed
fractions), and never rises above ``treat_above``.
"""

from __future__ import annotations

import numpy as np


def treatment_threshold(cell_fractions: np.ndarray, *, treat_above: float, treat_share: float | None) -> float:
    """The threshold zones are drawn above, for a map whose field cells hold ``cell_fractions``
    (weed fractions, any shape, clipped to [0, 1]; non-finite and subnormal values count as no
    weed).

    ``treat_share`` None: ``treat_above``. Else the largest ``t <= treat_above`` for which the
    cells above ``t`` hold at least ``treat_share`` of the cells' summed weed fraction; a map with
    no weed keeps ``treat_above``."""
    if not 0.0 <= treat_above < 1.0:
        raise ValueError(f"expected treat_above in [0, 1), got {treat_above}")
    if treat_share is None:
        return treat_above
    if not 0.0 < treat_share <= 1.0:
        raise ValueError(f"expected treat_share in (0, 1], got {treat_share}")
    values = np.asarray(cell_fractions, dtype=float).ravel()
    values = np.clip(np.where(np.isfinite(values), values, 0.0), 0.0, 1.0)
    values[values < np.finfo(float).tiny] = 0.0  # subnormal fractions: no weed (a share of them underflows)
    total = float(values.sum())
    if total <= 0.0:
        return treat_above
    order = np.sort(values)[::-1]
    cum = np.cumsum(order)
    k = min(int(np.searchsorted(cum, treat_share * total * (1.0 - 1e-12))), order.size - 1)
    # just below the k-th largest value, so that it (and any value tied with it) is above
    threshold = float(np.nextafter(order[k], -np.inf)) if order[k] > 0.0 else 0.0
    return max(0.0, min(treat_above, threshold))
