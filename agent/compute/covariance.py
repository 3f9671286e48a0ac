"""The planner's covariance of the exact map at a step's points, solved incrementally."""

from __future__ import annotations

import numpy as np

from agent.mapping.gp import CrossSolve, GPMap, UnitFrame
from agent.mapping.scalable import ScalableGP

POINTS_KEPT = 4  # a cross solve holding this many times the points asked for starts afresh


class PointCovariance:
    """The planner's ``covariance(points_m)`` of the exact map, from the cross solve the last
    step left (``MapState.cross``): extended by the observations added since, with the points it
    lacks solved and added (the planner's points change by a few a step), so a step costs
    O(k·N·q) for the solve instead of O(N²·q). ``cross`` is what the next step starts from.
    The sparse map's covariance is asked directly."""

    def __init__(self, gp: ScalableGP, unit: UnitFrame, last: CrossSolve | None) -> None:
        self.gp, self.unit, self.cross = gp, unit, last

    def __call__(self, points_m: np.ndarray) -> np.ndarray:
        q = self.unit.to_unit(np.asarray(points_m, dtype=float))
        exact = self.gp.impl
        if not isinstance(exact, GPMap):
            return self.gp.covariance(q)
        last = self.cross
        if last is None or not exact.extends(last) or last.q_unit.shape[0] > POINTS_KEPT * max(1, q.shape[0]):
            self.cross = exact.cross_solve(q)
            return exact.covariance_of(self.cross, np.arange(q.shape[0]))
        cross = exact.cross_solve(last.q_unit, last)
        held = {row.tobytes(): i for i, row in enumerate(cross.q_unit)}
        idx = np.array([held.get(row.tobytes(), -1) for row in q], dtype=np.intp)
        missing = np.flatnonzero(idx < 0)
        if missing.size:
            fresh = np.unique(q[missing], axis=0)
            base = cross.q_unit.shape[0]
            cross = cross.with_points(exact.cross_solve(fresh))
            held.update({row.tobytes(): base + i for i, row in enumerate(fresh)})
            idx = np.array([held[row.tobytes()] for row in q], dtype=np.intp)
        self.cross = cross
        return exact.covariance_of(cross, idx)
