"""Field metres ↔ the GP's normalised coordinates.

The paper states its GP priors in a normalised frame where the field spans [0, 1]. The frame is
isotropic (one scale for both axes) so that distances, and hence the Matérn lengthscale, mean
the same in every direction: a length of ``d_m`` metres is ``d_m / scale_m`` units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class UnitFrame:
    """Maps field metres to unit coordinates: ``xy_unit = (xy_m - origin_m) / scale_m``."""

    origin_m: tuple[float, float]
    scale_m: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale_m) and self.scale_m > 0):
            raise ValueError(f"expected a finite scale_m > 0, got {self.scale_m!r}")
        if len(self.origin_m) != 2 or not np.all(np.isfinite(self.origin_m)):
            raise ValueError(f"expected origin_m as two finite numbers, got {self.origin_m!r}")

    @classmethod
    def for_extent(cls, width_m: float, height_m: float, *, origin_m: tuple[float, float] = (0.0, 0.0)) -> UnitFrame:
        """The frame whose unit square holds a ``width_m × height_m`` field; scale = larger side."""
        if not (width_m > 0 and height_m > 0):
            raise ValueError(f"expected a field extent > 0 in both axes, got {width_m!r} × {height_m!r} m")
        return cls(origin_m=(float(origin_m[0]), float(origin_m[1])), scale_m=float(max(width_m, height_m)))

    def to_unit(self, xy_m: np.ndarray) -> np.ndarray:
        """Field points ``(n, 2)`` [m] → unit coordinates ``(n, 2)`` (a single ``(2,)`` stays 1-D)."""
        xy = np.asarray(xy_m, dtype=float)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"expected points of shape (n, 2) or (2,), got {xy.shape}")
        return (xy - np.asarray(self.origin_m)) / self.scale_m

    def to_m(self, xy_unit: np.ndarray) -> np.ndarray:
        """Unit coordinates ``(n, 2)`` → field points ``(n, 2)`` [m]; the inverse of ``to_unit``."""
        xy = np.asarray(xy_unit, dtype=float)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"expected points of shape (n, 2) or (2,), got {xy.shape}")
        return xy * self.scale_m + np.asarray(self.origin_m)

    def length_to_m(self, length_unit: float) -> float:
        """A length in unit coordinates (e.g. the GP lengthscale) in metres."""
        return float(length_unit) * self.scale_m

    def length_to_unit(self, length_m: float) -> float:
        """A length in metres in unit coordinates."""
        return float(length_m) / self.scale_m
