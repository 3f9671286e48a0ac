"""The mission's memory: the estimate of a flight's peak (the process less its map, and the map
at its peak by the rules the agent applies, ``agent.compute.map_memory``), the budget a cap
(``gp.max_memory_mb``) leaves the map, and the check that the cap can hold it.

The process less its map (``memory_floor_bytes``): the interpreter and its libraries, and per
label pixel the labels, masks, weed raster, its summed-area table, the preview and the decoding
(field 000, 35 M px: a short flight peaks at 704 MiB resident), the grid's maps and the
evaluation points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.area import MissionArea
from agent.camera.frame import footprint_side_m
from agent.compute.map_memory import MAX_INDUCING, ROWS_FOR, MapLimits, MapPeak, map_limits, map_peak_bytes
from agent.config import ConfigError, MissionConfig

BASE_MEMORY_BYTES = 200 * 2**20
FIELD_BYTES_PER_PX = 16
# the coarsest inducing lattice a memory cap may push the sparse map to, in lengthscales
COARSEST_SPACING_PER_LENGTHSCALE = 1.0
# the share of a cap kept back for what the estimate does not count (Python's objects, the fit's
# buffers, the heap's fragments): continued 4 ha and 16 ha flights peaked up to 10 % over it, and
# with 5 % kept back a continued 4 ha flight passed a 1,030 MB cap by 27 MB (docs/performance.md)
CAP_HEADROOM = 0.12


@dataclass(frozen=True)
class EarlierFlights:
    """What a run directory's flights leave in the map a ``--continue`` loads: ``observations``
    in ``frames`` frames, the last hyperparameters' ``lengthscale`` (unit frame; None: none
    journaled)."""

    observations: int = 0
    frames: int = 0
    lengthscale: float | None = None


def _window_px(mission: MissionConfig, gsd_m: float | None) -> int:
    """The label pixels a side of one frame from the highest altitude (0 without a world)."""
    if gsd_m is None:
        return 0
    return math.ceil(footprint_side_m(max(mission.vehicle.levels_m), mission.camera.fov_deg) / gsd_m)


def memory_floor_bytes(
    mission: MissionConfig, area: MissionArea, field_shape_px: tuple[int, int] | None, gsd_m: float | None
) -> int:
    """What the process holds besides the GP map: the interpreter and its libraries, the world's
    label image (``field_shape_px`` = (rows, columns) at ``gsd_m``; None: a real flight's, no
    world) and a frame of it, the maps on the grid and the evaluation points."""
    rows, cols = field_shape_px if field_shape_px is not None else (0, 0)
    shown_px = min(_window_px(mission, gsd_m), max(rows, cols)) ** 2
    return (
        BASE_MEMORY_BYTES
        + rows * cols * FIELD_BYTES_PER_PX
        + shown_px * 24  # a frame: its labels window and its float weed fraction
        + area.grid.size * 8 * 64  # maps on the grid, the weed objective's finer raster
        + mission.metrics.rmse_points * 64
    )


def map_budget_bytes(
    mission: MissionConfig, area: MissionArea, field_shape_px: tuple[int, int] | None, gsd_m: float | None
) -> int | None:
    """The memory the map may take under ``gp.max_memory_mb``: the cap less what the rest of the
    process holds (``memory_floor_bytes``) and less ``CAP_HEADROOM`` of the cap; None without a
    cap."""
    cap = cap_bytes(mission)
    if cap is None:
        return None
    return int(cap * (1.0 - CAP_HEADROOM)) - memory_floor_bytes(mission, area, field_shape_px, gsd_m)


def cap_bytes(mission: MissionConfig) -> int | None:
    """``gp.max_memory_mb`` in bytes (None: no cap)."""
    return None if mission.gp.max_memory_mb is None else int(mission.gp.max_memory_mb * 1e6)


def inducing_points(
    mission: MissionConfig, area: MissionArea, lengthscale: float, spacing: float, max_points: int
) -> int:
    """The inducing points the sparse map takes on ``area``'s grid at ``lengthscale`` (unit
    frame), at most ``spacing`` lengthscales apart and at most ``max_points``."""
    from scipy.ndimage import binary_dilation

    from agent.compute.map_state import INDUCING_MARGIN_CELLS
    from agent.mapping.sparse import lattice_inducing
    from agent.mapping.units import UnitFrame

    unit = UnitFrame.for_extent(area.width_m, area.height_m)
    region = binary_dilation(area.field_mask, iterations=INDUCING_MARGIN_CELLS)
    z = lattice_inducing(
        unit.to_unit(area.grid.centers_m()),
        area.grid.shape,
        lengthscale,
        spacing_per_lengthscale=spacing,
        max_points=max_points,
        region=region,
    )
    return int(z.shape[0])


def map_memory(
    mission: MissionConfig,
    area: MissionArea,
    frames: int,
    *,
    budget_bytes: int | None = None,
    earlier: EarlierFlights | None = None,
) -> tuple[MapPeak, MapLimits | None]:
    """The map's peak over a flight of at most ``frames`` frames after ``earlier`` flights, by
    the rules the agent applies (``agent.compute.map_memory``), within ``budget_bytes`` (None: no
    cap), and the limits that budget sets."""
    from agent.compute.map_state import GRID_BYTES
    from agent.mapping.gp import Hyperparameters
    from agent.mission.settings import refit_schedule, samples_per_frame_max

    earlier = earlier if earlier is not None else EarlierFlights()
    g = mission.gp
    cells = area.grid.size
    limits = None if budget_bytes is None else map_limits(budget_bytes, cells=cells, grid_bytes=GRID_BYTES)
    ell = Hyperparameters.prior_median().lengthscale
    if earlier.lengthscale is not None:
        ell = min(ell, earlier.lengthscale)
    cap = MAX_INDUCING if limits is None else max(1, limits.max_inducing)
    peak = map_peak_bytes(
        n0=earlier.observations,
        frames0=earlier.frames,
        frames=frames,
        per_frame=samples_per_frame_max(mission),
        cells=cells,
        grid_bytes=GRID_BYTES,
        inducing=inducing_points(mission, area, ell, g.sparse_spacing_per_lengthscale, cap),
        schedule=refit_schedule(g),
        sparse_above=g.sparse_above,
        by_cost=g.sparse_by_cost,
        limits=limits,
    )
    return peak, limits


def check_memory_cap(
    mission: MissionConfig, area: MissionArea, floor: int, limits: MapLimits, earlier: EarlierFlights
) -> None:
    """``ConfigError`` where the cap cannot hold the map, which goes sparse under it, on the
    coarsest lattice (``COARSEST_SPACING_PER_LENGTHSCALE``) at the lengthscale it starts with."""
    from agent.compute.map_state import GRID_BYTES
    from agent.mapping.gp import Hyperparameters
    from agent.mapping.memory import sparse_refit_bytes

    ell = earlier.lengthscale if earlier.lengthscale is not None else Hyperparameters.prior_median().lengthscale
    spacing = max(COARSEST_SPACING_PER_LENGTHSCALE, mission.gp.sparse_spacing_per_lengthscale)
    coarsest = inducing_points(mission, area, ell, spacing, MAX_INDUCING)
    if limits.max_inducing >= coarsest:
        return
    cap = mission.gp.max_memory_mb
    assert cap is not None
    need = floor + sparse_refit_bytes(coarsest, coarsest, ROWS_FOR, area.grid.size, GRID_BYTES)  # as map_limits
    raise ConfigError(
        [
            f"gp.max_memory_mb: {cap:g} MB cannot hold this mission: the rest of the process needs about "
            f"{floor / 1e6:.0f} MB and the map, even sparse on the coarsest lattice ({coarsest} inducing points "
            f"{spacing:g} lengthscale(s) apart, {area.grid.size} grid cells), about {(need - floor) / 1e6:.0f} MB "
            f"at a refit, {need / 1e6:.0f} MB in all, and the cap keeps {CAP_HEADROOM:.0%} of itself back: raise "
            f"it to at least {math.ceil(need / (1.0 - CAP_HEADROOM) / 1e6)} MB (--max-memory) or lower gp.grid_cells"
        ]
    )
