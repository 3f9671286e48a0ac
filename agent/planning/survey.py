"""How much a survey frame is worth against the frames that find weed: ``survey_share``, the
share of the survey's weight kept while the battery cannot frame the unseen ground from the
lowest altitude."""

from __future__ import annotations

import numpy as np


def survey_share(
    unseen_m2: float, left_s: float | None, footprint_side_m: float, speed_m_s: float, frame_s: float
) -> float:
    """The share of the survey's weight a survey frame keeps: ``1 − C / U``, clipped to [0, 1],
    with ``U`` the ground no frame has seen (m²) and ``C`` what the budget left (``left_s``)
    frames from the lowest altitude, flown frame beside frame (``side² / (side / v + frame_s)``
    m² a second). Where the battery can see the unseen ground from low, a survey only delays the
    frames that find weed (0); where it sees a small part of it, the survey is weighed fully (→ 1).
    ``left_s`` None: 1 (the weight alone decides)."""
    if left_s is None:
        return 1.0
    if unseen_m2 <= 0.0:
        return 0.0
    rate_m2_s = footprint_side_m**2 / (footprint_side_m / speed_m_s + frame_s)
    capacity_m2 = max(0.0, left_s) * rate_m2_s
    return float(np.clip(1.0 - capacity_m2 / unseen_m2, 0.0, 1.0))
