"""Receding-horizon informative path planning over the leaves of a discrete representation.

One planning step (the paper's §"Planning Algorithm"):

1. Candidates: one per leaf that holds field cells: its centroid when that lies inside the
   field mask, else the in-field cell centre nearest to the centroid of its in-field cells.
2. Graph: a Delaunay graph over the candidates. The UAV's leaf is found through
   ``partition.index_map``; its candidate is the start node. When the UAV's leaf has no
   candidate, the UAV position itself is added to the triangulation as the start node, so it is
   joined to its Delaunay neighbours among the candidates.
3. Paths: every simple path of ``horizon`` steps from the start node.
4. Utility of each path, in one batched computation over all paths:

       U = ½ log det(I + Σ_f / σ_n²) − λ_cost · length_m − λ_visit · v̄

   ``Σ_f`` is the posterior covariance of f at the waypoints after the start node; the length is
   that of the polyline UAV position → waypoints (what the vehicle would fly); ``v̄`` is the
   mean coverage-mask value under the waypoints.
5. The best path's first waypoint is the one to fly to (ties go to the first path).

With the weed-seeking objective (``WeedObjective``, ``weed_plan``) the waypoints are tile centres
and the local step is, by default, the least-latency route over the open tiles
(``agent.planning.route``) instead of the graph's paths.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from agent.mapping.grid import Grid
from agent.mapping.representations.base import Partition
from agent.planning.coverage import CoverageMask
from agent.planning.graph import CandidateGraph
from agent.planning.legs import along_legs
from agent.planning.paths import enumerate_paths
from agent.planning.route import improve, nearest_first
from agent.planning.utility import mutual_information, path_length_m, revisit_fraction
from agent.planning.weed_gain import (
    GainMap,
    Pitch,
    WeedGainSettings,
    admissible_frames,
    in_tile,
    rate,
    snap_to_tiles,
    tile_centres,
    tile_index,
)

WEED_GRAPH_RADIUS_FOOTPRINTS = 8.0  # the weed objective's graph: candidates this many footprints away
WEED_GRAPH_MIN_NODES = 16  # ... and at least this many
ROUTE_MAX_TILES = 192  # the weed objective's route: over at most this many open tiles, the nearest
ROUTE_MOVES_PER_STEP = 48  # ... improved by at most this many moves a step (warm from the last)


class PlanningError(RuntimeError):
    """No plan can be made (e.g. the field mask holds no cell to fly to)."""


class NothingLeftToSee(PlanningError):
    """The weed objective's plan: every field cell has been seen, the map is complete."""


@dataclass(frozen=True)
class PlannerSettings:
    """The paper's planner parameters: horizon (steps), λ_cost (per metre), λ_visit, path cap."""

    horizon: int = 4
    lambda_cost: float = 0.15
    lambda_visit: float = 400.0
    max_paths: int = 20000
    candidate_spacing_m: float | None = None

    def __post_init__(self) -> None:
        if self.candidate_spacing_m is not None and not self.candidate_spacing_m > 0:
            raise ValueError(f"expected candidate_spacing_m > 0 or None, got {self.candidate_spacing_m}")
        if self.horizon < 1:
            raise ValueError(f"expected horizon >= 1, got {self.horizon}")
        if not self.lambda_cost >= 0:
            raise ValueError(f"expected lambda_cost >= 0, got {self.lambda_cost}")
        if not self.lambda_visit >= 0:
            raise ValueError(f"expected lambda_visit >= 0, got {self.lambda_visit}")
        if self.max_paths < 1:
            raise ValueError(f"expected max_paths >= 1, got {self.max_paths}")


@dataclass(frozen=True, eq=False)
class Plan:
    """The chosen path and its utility terms.

    ``waypoint_m`` (``(2,)``) is where to fly next; ``path_m`` (``(d+1, 2)``) is the UAV position
    followed by the best path's ``d`` waypoints; ``utility = information − λ_cost·cost_m −
    λ_visit·revisit``; ``n_candidates`` counts the in-field candidates (not the UAV's own node)
    and ``n_paths`` the paths scored.
    """

    waypoint_m: np.ndarray
    path_m: np.ndarray
    utility: float
    information: float
    cost_m: float
    revisit: float
    n_candidates: int
    n_paths: int
    gain_m2: float | None = None  # the weed objective's expected weed area newly seen (m²)
    alt_m: float | None = None  # the altitude to fly at there (None: the mission's one altitude)
    route_m: np.ndarray | None = None  # the weed objective's route over the open tiles ((n, 2), in order)
    candidates: Candidates | None = None  # the candidates and graph this plan was made on, for the next


@dataclass(frozen=True, eq=False)
class Candidates:
    """What one step's planning derived from the partition alone, kept for the next step: the
    candidates of a partition over a field mask (``candidate_positions``), and the graph over the
    nodes last planned on. A representation changes its leaves only now and then (on field 000
    the quadtree keeps them from one step to the next 19 times in 20), so the next step takes
    both from here when its partition and mask, or its nodes, are the same."""

    index_map: np.ndarray
    centroids_m: np.ndarray
    field_mask: np.ndarray
    points_m: np.ndarray
    leaves: np.ndarray
    graph: CandidateGraph

    def positions(self, partition: Partition, field_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``candidate_positions(partition, field_mask)`` if it is the one held, else None."""
        same = (
            np.array_equal(self.index_map, partition.index_map)
            and np.array_equal(self.centroids_m, partition.centroids_m)
            and (field_mask is self.field_mask or np.array_equal(self.field_mask, field_mask))
        )
        return (self.points_m, self.leaves) if same else None


def candidates_of(
    partition: Partition, field_mask: np.ndarray, last: Candidates | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``candidate_positions``, taken from ``last`` where it holds them."""
    held = last.positions(partition, field_mask) if last is not None else None
    return held if held is not None else candidate_positions(partition, field_mask)


def graph_of(nodes: np.ndarray, last: Candidates | None = None) -> CandidateGraph:
    """``CandidateGraph.build(nodes)``, taken from ``last`` where it was built on these nodes."""
    if last is not None and np.array_equal(last.graph.nodes_m, nodes):
        return last.graph
    return CandidateGraph.build(nodes)


@dataclass(frozen=True, eq=False)
class AltitudeLevel:
    """One more altitude the weed objective may take a frame from: its footprint, its tiles and
    its gain map (the detection gain where its frames find weed, else the survey gain)."""

    alt_m: float
    footprint_side_m: float
    tile_m: Pitch
    gain: GainMap


@dataclass(frozen=True, eq=False)
class WeedObjective:
    """What the weed-seeking objective needs beside the graph (``agent.planning.weed_gain``):
    the gain map, the footprint side, the speed, its settings and the cells still unseen, all at
    the lowest altitude ``alt_m``; ``levels`` are the other altitudes (climbs and descents at
    ``climb_m_s``), ``here_alt_m`` is the vehicle's."""

    gain: GainMap
    footprint_side_m: float
    speed_m_s: float
    settings: WeedGainSettings
    grid: Grid
    tile_m: Pitch  # frames are taken at the centres of tiles of this size (weed_gain.tile_centres)
    alt_m: float | None = None
    here_alt_m: float | None = None
    climb_m_s: float = 1.0
    levels: tuple[AltitudeLevel, ...] = ()
    local: str = "route"  # route: the least-latency route over the open tiles; paths: the graph's paths
    route_m: np.ndarray | None = None  # the last step's route (``Plan.route_m``), to start from
    # a hop to a tile the route holds is taken when it gains hop_margin times the route's rate
    # (None: never; the route decides)
    hop_margin: float | None = None
    # which tile centres ``(n, 2)`` may be flown to (outside every no-fly zone); None: all of them
    admits: Callable[[np.ndarray], np.ndarray] | None = None
    # the flown length from a point to each of ``(n, 2)`` points (around no-fly zones, inf where
    # none); None: straight
    lengths_m: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        if self.local not in ("route", "paths"):
            raise ValueError(f"expected local 'route' or 'paths', got {self.local!r}")
        if self.hop_margin is not None and not self.hop_margin >= 1.0:
            raise ValueError(f"expected hop_margin >= 1 or None, got {self.hop_margin}")

    def climb_s(self, alt_m: float | None) -> float:
        """Seconds from the vehicle's altitude to ``alt_m`` (0 with no altitudes given)."""
        if alt_m is None or self.here_alt_m is None:
            return 0.0
        return abs(alt_m - self.here_alt_m) / self.climb_m_s


def candidate_positions(partition: Partition, field_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Candidate viewpoints ``(C, 2)`` in field metres and the leaf id of each ``(C,)``.

    Every leaf with a cell in the field gives one candidate: its centroid when that lies in the
    field, else its in-field cell nearest the centroid of its in-field cells (so the field's edges,
    where leaves straddle the boundary, get viewpoints too). Raises ``PlanningError`` when the mask
    has no cell.
    """
    grid = partition.grid
    mask = np.asarray(field_mask, dtype=bool)
    if mask.shape != grid.shape:
        raise ValueError(f"expected field_mask of shape {grid.shape}, got {mask.shape}")
    cells = np.flatnonzero(mask.ravel())
    if cells.size == 0:
        raise PlanningError("no candidate viewpoint: the field mask has no cell inside the field")
    iy, ix = grid.cell_of(partition.centroids_m)
    centroid_inside = mask[iy, ix]
    labels = partition.index_map.ravel()[cells]
    centres = grid.centers_m()[cells]
    n = partition.n_leaves
    counts = np.bincount(labels, minlength=n)
    cx = np.bincount(labels, weights=centres[:, 0], minlength=n)
    cy = np.bincount(labels, weights=centres[:, 1], minlength=n)
    centroid = np.stack([cx, cy], axis=1)[labels] / counts[labels, None]
    dist2 = np.sum((centres - centroid) ** 2, axis=1)
    order = np.lexsort((dist2, labels))
    first = order[np.r_[True, labels[order][1:] != labels[order][:-1]]]
    leaves = labels[first]
    points = centres[first].copy()
    keep = centroid_inside[leaves]
    points[keep] = partition.centroids_m[leaves[keep]]
    return points, leaves


def thin_candidates(points_m: np.ndarray, priority: np.ndarray, spacing_m: float) -> np.ndarray:
    """Indices of the candidates kept when at most one may stand in each ``spacing_m`` square.

    Representations with many small leaves (BSP region, hexagons, …) put candidates closer than
    a footprint: every short path then stays over ground already seen. Per square of a lattice
    of side ``spacing_m`` the candidate of highest ``priority`` (e.g. leaf variance) is kept.
    """
    cells = np.floor(np.asarray(points_m) / spacing_m).astype(np.int64)
    order = np.lexsort((-np.asarray(priority, dtype=float), cells[:, 1], cells[:, 0]))
    sorted_cells = cells[order]
    first = np.r_[True, np.any(sorted_cells[1:] != sorted_cells[:-1], axis=1)]
    return np.sort(order[first])


def plan_next(
    position_m: np.ndarray,
    partition: Partition,
    field_mask: np.ndarray,
    covariance: Callable[[np.ndarray], np.ndarray],
    noise_var: float,
    coverage: CoverageMask,
    settings: PlannerSettings = PlannerSettings(),
    weed: WeedObjective | None = None,
    last: Candidates | None = None,
    admits: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Plan:
    """The next waypoint from UAV position ``position_m`` (``(2,)`` field metres).

    ``field_mask`` is ``partition.grid.shape`` bool; ``covariance(points_m)`` maps ``(k, 2)``
    field-metre points to their ``(k, k)`` posterior covariance of f and is called once;
    ``noise_var`` is σ_n² in the same units. With ``weed`` the paths are scored by the
    weed-seeking objective instead of the paper's utility (``weed_plan``). ``last`` is the last
    plan's ``Plan.candidates``: what of it still holds is not computed again. Raises
    ``PlanningError`` when there is no candidate.
    """
    position = np.asarray(position_m, dtype=float).reshape(2)
    if not np.isfinite(position).all():
        raise ValueError(f"expected a finite position_m, got {position}")
    if weed is not None and weed.local == "route":  # the route's points are the tiles: no candidates, no graph
        return weed_plan(position, np.zeros((0, 2)), np.zeros((0, settings.horizon), dtype=np.intp), 0, weed)
    all_points, all_leaves = candidates_of(partition, field_mask, last)
    candidates, leaves = all_points, all_leaves
    if admits is not None:  # no candidate in a no-fly zone
        ok = admits(candidates)
        candidates, leaves = candidates[ok], leaves[ok]
        if candidates.shape[0] == 0 and weed is None:
            raise PlanningError("no candidate viewpoint outside the no-fly zones")
    if settings.candidate_spacing_m is not None:
        priority = partition.variance[leaves] if partition.variance is not None else partition.areas_m2[leaves]
        keep = thin_candidates(candidates, priority, settings.candidate_spacing_m)
        candidates, leaves = candidates[keep], leaves[keep]
    if weed is not None and candidates.shape[0] > WEED_GRAPH_MIN_NODES:
        # The weed objective's paths are the local step (its hops reach the whole field): a graph
        # over the candidates near the vehicle is all its paths can use.
        d = np.hypot(*(candidates - position).T)
        near = d <= max(WEED_GRAPH_RADIUS_FOOTPRINTS * weed.footprint_side_m, np.sort(d)[WEED_GRAPH_MIN_NODES - 1])
        candidates, leaves = candidates[near], leaves[near]
    n_candidates = candidates.shape[0]
    iy, ix = partition.grid.cell_of(position[None, :])
    own = np.flatnonzero(leaves == partition.index_map[iy[0], ix[0]])
    if own.size:
        nodes, start = candidates, int(own[0])
    else:
        nodes, start = np.vstack([candidates, position]), n_candidates
    graph = graph_of(nodes, last)
    held = Candidates(partition.index_map, partition.centroids_m, field_mask, all_points, all_leaves, graph)
    paths = enumerate_paths(graph, start, settings.horizon, max_paths=settings.max_paths)
    # Waypoints after the start; a lone candidate that is the UAV's own leaf is the only target.
    waypoints = paths[:, 1:] if paths.shape[1] > 1 else paths
    if weed is not None:
        return replace(weed_plan(position, nodes, waypoints, n_candidates, weed), candidates=held)

    used, local = np.unique(waypoints, return_inverse=True)
    local = local.reshape(waypoints.shape)
    cov = np.asarray(covariance(nodes[used]), dtype=float)
    if cov.shape != (used.size, used.size):
        raise ValueError(f"expected covariance() to return shape {(used.size, used.size)}, got {cov.shape}")
    information = mutual_information(cov, local, noise_var)
    flown = np.concatenate([np.broadcast_to(position, (waypoints.shape[0], 1, 2)), nodes[waypoints]], axis=1)
    cost_m = path_length_m(flown)
    revisit = revisit_fraction(coverage, nodes[waypoints])
    utility = information - settings.lambda_cost * cost_m - settings.lambda_visit * revisit
    best = int(np.argmax(utility))
    return Plan(
        waypoint_m=flown[best, 1].copy(),
        path_m=flown[best].copy(),
        utility=float(utility[best]),
        information=float(information[best]),
        cost_m=float(cost_m[best]),
        revisit=float(revisit[best]),
        n_candidates=int(n_candidates),
        n_paths=int(paths.shape[0]),
        candidates=held,
    )


def weed_plan(
    position: np.ndarray, nodes: np.ndarray, waypoints: np.ndarray, n_candidates: int, weed: WeedObjective
) -> Plan:
    """The next waypoint under the weed objective. With ``weed.local == "route"`` (the default)
    it is the first tile of the least-latency route over the open tiles (``_route_plan``); with
    ``"paths"`` it is the best of the receding-horizon paths over the graph and of single hops to
    any tile on the field with ground still unseen, all scored as expected weed newly seen per
    second. Every
    waypoint is a tile centre (the graph's candidates snapped to their tiles), so the frames tile
    the field with a little overlap. The hops let the vehicle leave a neighbourhood it has
    finished for the best ground anywhere, and no unseen ground is ever without a goal. With
    ``weed.levels`` the hops go to the tiles of every altitude too, each scored with its own
    footprint and gain map, and every hop's time (and the paths', which stay at the lowest
    altitude) adds the climb or descent from the vehicle's altitude; the plan says which altitude
    (``Plan.alt_m``). Raises ``NothingLeftToSee`` when nothing is left unseen."""
    side, s = weed.footprint_side_m, weed.settings
    level_climb_s = weed.climb_s(weed.alt_m)  # to the lowest altitude, where the paths fly
    tiles = tile_centres(weed.grid, weed.tile_m)
    usable = None
    if weed.admits is not None:  # frames outside the no-fly zones, the fence's ground seen from its edge
        tiles, usable = admissible_frames(tiles, weed.tile_m, weed.gain, side, weed.admits)
    tile_gain = weed.gain.footprint_gain(tiles, side)
    # The vehicle's own tile has had its frame: what is left there no frame from there can see.
    here = in_tile(tiles, position, weed.tile_m) & (level_climb_s == 0.0)
    open_tiles = (tile_gain > 0) & ~here
    if usable is not None:
        open_tiles &= usable
    goals, goal_gain = tiles[open_tiles], tile_gain[open_tiles]
    goal_alt = np.full(goals.shape[0], np.nan if weed.alt_m is None else weed.alt_m)
    climb_s = np.full(goals.shape[0], level_climb_s)
    for level in weed.levels:  # hops to the tiles of the other altitudes
        lt = tile_centres(weed.grid, level.tile_m)
        level_usable = None
        if weed.admits is not None:
            lt, level_usable = admissible_frames(lt, level.tile_m, level.gain, level.footprint_side_m, weed.admits)
        lg = level.gain.footprint_gain(lt, level.footprint_side_m)
        own = in_tile(lt, position, level.tile_m) & (weed.climb_s(level.alt_m) == 0.0)
        keep = (lg > 0) & ~own
        if level_usable is not None:
            keep &= level_usable
        goals, goal_gain = np.vstack([goals, lt[keep]]), np.concatenate([goal_gain, lg[keep]])
        goal_alt = np.concatenate([goal_alt, np.full(int(keep.sum()), level.alt_m)])
        climb_s = np.concatenate([climb_s, np.full(int(keep.sum()), weed.climb_s(level.alt_m))])
    if goals.shape[0] == 0:
        raise NothingLeftToSee("nothing left to see: every field cell has been seen")
    hop_m = np.hypot(*(goals - position).T)
    if weed.lengths_m is not None and goals.shape[0]:  # a hop around a no-fly zone is longer
        around = weed.lengths_m(position, goals)
        hop_m = np.where(np.isfinite(around), np.maximum(around, hop_m), hop_m)
    hop_rate = rate(goal_gain, hop_m + climb_s * weed.speed_m_s, 1, weed.speed_m_s, s.frame_s)
    if weed.local == "route":
        return _route_plan(
            position,
            tiles,
            tile_gain,
            open_tiles,
            goals,
            goal_gain,
            goal_alt,
            hop_m,
            hop_rate,
            n_candidates,
            level_climb_s,
            horizon=max(1, waypoints.shape[1]),
            weed=weed,
        )
    nodes = snap_to_tiles(nodes, weed.grid, weed.tile_m)
    flown = np.concatenate([np.broadcast_to(position, (waypoints.shape[0], 1, 2)), nodes[waypoints]], axis=1)
    cost_m = path_length_m(flown)
    gain = weed.gain.path_gain(nodes[waypoints], side)
    path_rate = rate(gain, cost_m + level_climb_s * weed.speed_m_s, waypoints.shape[1], weed.speed_m_s, s.frame_s)
    if level_climb_s == 0.0:
        path_rate[in_tile(flown[:, 1], position, weed.tile_m)] = -np.inf  # a path must move
    # ... and its first frame must see something new: a path that only crosses seen ground to
    # reach unseen ground is a hop (scored above), and re-planned from its first waypoint it
    # could lead straight back, over and over
    path_rate[weed.gain.footprint_gain(flown[:, 1], side) <= 0.0] = -np.inf
    best_path = int(np.argmax(path_rate))
    return _best_of(
        position,
        goals,
        goal_gain,
        goal_alt,
        hop_m,
        hop_rate,
        local_m=flown[best_path].copy(),
        local_rate=float(path_rate[best_path]),
        local_gain=float(gain[best_path]),
        local_alt_m=weed.alt_m,
        n_candidates=int(n_candidates),
        n_paths=int(waypoints.shape[0] + goals.shape[0]),
    )


def _best_of(
    position: np.ndarray,
    goals: np.ndarray,
    goal_gain: np.ndarray,
    goal_alt: np.ndarray,
    hop_m: np.ndarray,
    hop_rate: np.ndarray,
    *,
    local_m: np.ndarray,
    local_rate: float,
    local_gain: float,
    local_alt_m: float | None,
    n_candidates: int,
    n_paths: int,
    route_m: np.ndarray | None = None,
    via_m: np.ndarray | None = None,
) -> Plan:
    """The plan of the best hop when it gains more per second than the local step (``local_m``,
    the vehicle followed by its waypoints), else of the local step. ``via_m`` (``(G, 2)``, NaN
    where none) is where a hop flown as a leg (``agent.planning.legs``) goes first; its goal's
    gain is then the leg's."""
    best = int(np.argmax(hop_rate)) if hop_rate.size else -1
    if best >= 0 and hop_rate[best] > local_rate:
        path_m = np.stack([position, goals[best]])
        if via_m is not None and np.isfinite(via_m[best]).all() and not np.allclose(via_m[best], goals[best]):
            path_m = np.stack([position, via_m[best], goals[best]])
        alt = None if np.isnan(goal_alt[best]) else float(goal_alt[best])
        utility, g = float(hop_rate[best]), float(goal_gain[best])
    else:
        path_m, alt, utility, g = local_m, local_alt_m, local_rate, local_gain
    return Plan(
        waypoint_m=path_m[1].copy(),
        path_m=path_m,
        utility=utility,
        information=0.0,
        cost_m=float(path_length_m(path_m[None])[0]),
        revisit=0.0,
        n_candidates=n_candidates,
        n_paths=n_paths,
        gain_m2=g,
        alt_m=alt,
        route_m=route_m,
    )


def _route_plan(
    position: np.ndarray,
    tiles: np.ndarray,
    tile_gain: np.ndarray,
    open_tiles: np.ndarray,
    goals: np.ndarray,
    goal_gain: np.ndarray,
    goal_alt: np.ndarray,
    hop_m: np.ndarray,
    hop_rate: np.ndarray,
    n_candidates: int,
    level_climb_s: float,
    *,
    horizon: int,
    weed: WeedObjective,
) -> Plan:
    """``weed_plan`` with the least-latency route (``agent.planning.route``) as the local step:
    a route over the open tiles of the lowest altitude (the ``ROUTE_MAX_TILES`` nearest), started
    from the last step's route and improved by a few moves; its first tile is the next waypoint,
    unless a hop beyond the route's tiles, or to another altitude, gains more per second than the
    route's first ``horizon`` tiles."""
    s = weed.settings
    open_idx = np.flatnonzero(open_tiles)
    n_low = open_idx.size
    # where each open tile stood in the last route (-1: not in it)
    last_at = np.full(n_low, -1, dtype=np.intp)
    if weed.route_m is not None and len(weed.route_m):
        slot_of_tile = np.full(tiles.shape[0], -1, dtype=np.intp)
        slot_of_tile[open_idx] = np.arange(n_low)
        k = tile_index(weed.route_m, weed.grid, weed.tile_m)
        slot = np.where(k >= 0, slot_of_tile[k], -1)
        placed = np.flatnonzero(slot >= 0)
        last_at[slot[placed][::-1]] = placed[::-1]  # the first place, if twice
    chosen = np.arange(n_low)
    if n_low > ROUTE_MAX_TILES:
        # the last route's tiles stay (unless the vehicle has gone far from them), then the
        # nearest: as the vehicle moves, a tile or two a step joins the route, not a ring of them
        d = np.hypot(*(tiles[open_idx] - position).T)
        reach_m = 2.0 * np.partition(d, ROUTE_MAX_TILES - 1)[ROUTE_MAX_TILES - 1]
        key = np.where((last_at >= 0) & (d <= reach_m), -1.0, d)
        chosen = np.sort(np.argpartition(key, ROUTE_MAX_TILES - 1)[:ROUTE_MAX_TILES])
    in_route = open_idx[chosen]
    # the hops left to compete with the route: the open tiles it does not hold, the other altitudes'
    routed = np.zeros(goals.shape[0], dtype=bool)  # goals start with the lowest altitude's open tiles
    routed[chosen] = True
    margin = weed.hop_margin
    hop_rate = np.where(routed, -np.inf if margin is None else hop_rate / margin, hop_rate)
    via_m = None
    beyond = np.flatnonzero(~routed[:n_low])
    if beyond.size and weed.lengths_m is None:  # a hop beyond the route, flown as a leg over the tiles between
        leg = along_legs(position, goals[beyond], tile_gain, open_tiles, weed.grid, weed.tile_m)
        leg_rate = rate(
            leg.gain,
            hop_m[beyond] + level_climb_s * weed.speed_m_s,
            np.maximum(leg.n_tiles, 1),
            weed.speed_m_s,
            s.frame_s,
        )
        better = (leg_rate > hop_rate[beyond]) & (leg.first >= 0)
        chosen_legs = beyond[better]
        via_m = np.full(goals.shape, np.nan)
        via_m[chosen_legs] = tiles[leg.first[better]]
        hop_rate = hop_rate.copy()
        hop_rate[chosen_legs] = leg_rate[better]
        goal_gain = goal_gain.copy()
        goal_gain[chosen_legs] = leg.gain[better]
    pts, w = tiles[in_route], tile_gain[in_route]
    was = last_at[chosen]
    start = np.flatnonzero(was >= 0)[np.argsort(was[was >= 0], kind="stable")]  # the last route's order
    order = nearest_first(position, pts, start)
    order = improve(position, pts, w, order, weed.speed_m_s, s.frame_s, max_moves=ROUTE_MOVES_PER_STEP)
    route = pts[order]
    route_rate = -np.inf
    if route.shape[0]:
        head = route[:horizon]
        head_m = float(path_length_m(np.vstack([position, head])[None])[0])
        if weed.lengths_m is not None:  # each leg of the head around the no-fly zones
            legs = np.vstack([position, head])
            around = [float(weed.lengths_m(a, b[None, :])[0]) for a, b in zip(legs[:-1], legs[1:])]
            if all(np.isfinite(around)):
                head_m = max(head_m, float(sum(around)))
        route_rate = float(
            rate(
                np.sum(w[order][:horizon]),
                head_m + level_climb_s * weed.speed_m_s,
                head.shape[0],
                weed.speed_m_s,
                s.frame_s,
            )
        )
    return _best_of(
        position,
        goals,
        goal_gain,
        goal_alt,
        hop_m,
        hop_rate,
        local_m=np.vstack([position, route[:horizon]]),
        local_rate=route_rate,
        local_gain=float(w[order][0]) if route.shape[0] else 0.0,
        local_alt_m=weed.alt_m,
        n_candidates=int(route.shape[0]),
        n_paths=int(route.shape[0] + goals.shape[0]),
        route_m=route,
        via_m=via_m,
    )
