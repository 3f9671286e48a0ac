"""How much noisier a frame from higher up is: the scale r(h) on the GP's noise variance σn².

A frame at altitude h covers a footprint of side 2·h·tan(FOV/2) with the camera's fixed number of
pixels, so its ground sample distance grows with h and small weeds blur into their surroundings.
The GP takes each observation with noise variance σn²·r(h); r(h₀) = 1 at the reference altitude
h₀ (the paper's 7 m), so a mission at one altitude is the paper's model exactly.

- ``linear``: r(h) = 1 + a·(h/h₀ − 1)
- ``saturating`` (the sensor model of Popović et al., σ²(h) = A·(1 − e^{−b·h}), taken relative to
  h₀): r(h) = (1 − e^{−b·h}) / (1 − e^{−b·h₀})
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class NoiseModel:
    kind: Literal["linear", "saturating"] = "linear"
    ref_alt_m: float = 7.0
    slope: float = 1.0
    rate_per_m: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in ("linear", "saturating"):
            raise ValueError(f"expected kind 'linear' or 'saturating', got {self.kind!r}")
        if not (self.ref_alt_m > 0 and self.rate_per_m > 0 and self.slope >= 0):
            raise ValueError(f"expected ref_alt_m > 0, rate_per_m > 0 and slope >= 0, got {self}")

    def scale(self, alt_m: float) -> float:
        """r(h) for a frame taken at ``alt_m`` (> 0): the factor on σn². Raises ``ValueError`` for
        an altitude where the model gives no positive scale."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"expected alt_m > 0, got {alt_m!r}")
        if self.kind == "linear":
            r = 1.0 + self.slope * (alt_m / self.ref_alt_m - 1.0)
        else:
            r = -math.expm1(-self.rate_per_m * alt_m) / -math.expm1(-self.rate_per_m * self.ref_alt_m)
        if not r > 0:
            raise ValueError(f"the {self.kind} noise model gives scale {r:.3g} <= 0 at {alt_m} m")
        return r
