"""What the compute of a mission needs to know of it, frozen: built once per flight (by
``agent.mission.settings.FlightSettings.from_mission``) and handed to every step as it is."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from agent.camera.frame import footprint_side_m
from agent.compute.schedule import RefitSchedule
from agent.planning.ipp import PlannerSettings
from agent.planning.weed_gain import WeedGainSettings


@dataclass(frozen=True)
class NutsFit:
    """The NUTS sampler's numbers (``gp.hyper.nuts``)."""

    num_warmup: int = 200
    num_samples: int = 8
    warm_warmup: int = 0
    summary: Literal["mean", "median"] = "mean"
    max_tree_depth: int = 8
    max_points: int | None = 150
    subset: Literal["time", "spread"] = "time"
    pool_lag: float = 0.2
    pool_max: int = 200
    hold_tol: float = 0.05


@dataclass(frozen=True)
class HyperFit:
    """How the hyperparameters are fitted (``gp.hyper``): ``map`` on at most ``max_points``
    observations in ``max_iter`` iterations, or ``nuts``."""

    method: Literal["map", "nuts"] = "map"
    max_iter: int = 100
    max_points: int | None = 1000
    nuts: NutsFit = NutsFit()


@dataclass(frozen=True)
class GPSettings:
    """The map's GP: its jitter, and when it turns sparse (``gp``). ``max_map_bytes``: the
    memory the map may take (``gp.max_memory_mb`` less the rest of the process; None: no cap),
    ``refit_lookahead_n`` the observations a refit interval adds at most (``agent.compute.map_memory``)."""

    jitter: float = 1e-6
    sparse_above: int | None = 1500
    sparse_update_budget_s: float | None = None
    sparse_by_cost: bool = False
    sparse_spacing_per_lengthscale: float = 0.5
    max_map_bytes: int | None = None
    refit_lookahead_n: int = 0


@dataclass(frozen=True)
class RepresentationChoice:
    """The representation built each step: ``kind`` with its ``settings`` object, and the
    sparse grid of ``fallback_cells_per_side`` while the map has fewer than ``fallback_samples``
    frames."""

    kind: str
    settings: Any
    fallback_samples: int = 10
    fallback_cells_per_side: int = 8


@dataclass(frozen=True)
class WeedSeeking:
    """The weed objective's numbers (``planner.weed``) beside its gain settings."""

    gain: WeedGainSettings
    survey_weight: float = 1.0
    tile_overlap_m: float = 0.1
    local: str = "route"
    hop_margin: float | None = 1.25


@dataclass(frozen=True)
class ComputeSettings:
    """Everything ``think``, ``refit`` and ``MapState.initial`` read, and nothing else.

    ``levels_m``: the altitudes the vehicle may fly at, lowest first; ``takeoff_alt_m`` the one
    it climbs to first; frames from ``detect_alt_m`` or lower find weed. ``weed`` is None when
    the planner uses the paper's objective. ``fence_margin_m``: how far beyond the area's
    boundary legs may go around its no-fly zones."""

    seed: int
    refit: RefitSchedule
    hyper: HyperFit
    gp: GPSettings
    representation: RepresentationChoice
    planner: PlannerSettings
    weed: WeedSeeking | None
    levels_m: tuple[float, ...]
    takeoff_alt_m: float
    detect_alt_m: float
    fov_deg: float
    speed_m_s: float
    climb_m_s: float
    fence_margin_m: float

    @property
    def inspect_alt_m(self) -> float:
        """The lowest altitude: the frames that see the most detail."""
        return self.levels_m[0]

    @property
    def footprint_m(self) -> float:
        """The side of a frame's footprint from the lowest altitude (m)."""
        return footprint_side_m(self.inspect_alt_m, self.fov_deg)

    def side_m(self, alt_m: float) -> float:
        """The side of a frame's footprint from ``alt_m`` (m)."""
        return footprint_side_m(alt_m, self.fov_deg)
