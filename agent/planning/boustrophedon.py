"""Coverage of a field polygon with holes by boustrophedon cells.

Frames are north-up squares of side ``footprint_side_m`` centred at the waypoints (``Footprint``).
Lanes run along the region's long axis (the longer side of its minimum rotated rectangle, or
``along_deg`` from +x), spaced as ``lawnmower_waypoints`` spaces them: on a lane tilted by θ the
largest lane-aligned square inside a footprint has side ``step = side / (|cos θ| + |sin θ|)``,
lanes lie ``step · (1 − overlap)`` apart and frames along a lane at most ``step`` apart. As few
lanes as cover the region's extent across them are centred on it.

Each lane owns the band of the region halfway to its neighbours (the outermost lanes, the rest
of the region beyond them). Where that band is cut by a no-fly zone or a concavity, the lane
splits into segments, one per stretch of the band's projection on the lane, and each segment
takes frames from half a step inside one end to half a step inside the other: their
lane-aligned squares cover the band. Segments of neighbouring lanes that touch through the
region join into cells; a cell ends where the number of segments changes (a hole or a concavity
begins or ends: the boustrophedon cell decomposition), and is swept whole, lane by lane in
alternating directions.

A frame whose centre falls outside the region (or in a hole) moves across its lane, into the
region, by the least amount (on an edge slanted by less than 45° to the lane this loses none of
the band), else to the nearest point of the region within half a step, else is dropped. Any part
of the region no footprint then covers gets frames of its own, placed in it, until the union of
footprints covers the whole region. Waypoints keep a centimetre inside the region.

Cells are ordered, and each entered at one of its four corners, to minimise the transitions
between them, measured by ``FreeSpace.length_m`` (``free`` when given, else the region itself;
a pair that no path joins, as between the parts of a MultiPolygon, is measured straight):
exactly for up to six cells, else greedily from the nearest end and improved by 2-opt and
single-cell moves. The route starts at the cell corner (a lane end) nearest ``start_m``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.affinity import affine_transform
from shapely.geometry import LineString, MultiPolygon, Point, Polygon
from shapely.ops import nearest_points

from agent.planning.detour import FreeSpace, polygonal
from agent.planning.lawnmower import frame_offsets

INSET_M = 0.01  # [m] how far inside the region a waypoint that had to move is put
SLIVER_M = 1e-5  # [m] an uncovered sliver thinner than twice this is rounding, not a gap
EXACT_CELLS = 6  # cell orders searched exhaustively up to this many cells


@dataclass
class _Segment:
    """One stretch of a lane: its lane index, its extent ``[lo, hi]`` along the lane (metres in
    the lane frame), the part of the region it owns (lane frame) and its frames (field metres)."""

    lane: int
    lo: float
    hi: float
    piece: Polygon | MultiPolygon
    frames: list[np.ndarray] = field(default_factory=list)


def _axis(region: Polygon | MultiPolygon, along_deg: float | None) -> np.ndarray:
    """Unit vector the lanes run along, with a positive x (or, vertical, positive y) component."""
    if along_deg is not None:
        if not np.isfinite(along_deg):
            raise ValueError(f"expected a finite along_deg, got {along_deg}")
        t = np.radians(along_deg)
        axis = np.array([np.cos(t), np.sin(t)])
    else:
        rect = shapely.minimum_rotated_rectangle(region)
        xy = np.asarray(rect.exterior.coords, dtype=float) if isinstance(rect, Polygon) else np.zeros((3, 2))
        e1, e2 = xy[1] - xy[0], xy[2] - xy[1]
        edge = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
        norm = float(np.hypot(*edge))
        axis = edge / norm if norm > 0 else np.array([1.0, 0.0])
    if axis[0] < -1e-12 or (abs(axis[0]) <= 1e-12 and axis[1] < 0):
        axis = -axis
    return axis


def _lane_segments(lane_frame: Polygon | MultiPolygon, lane: int, v_lo: float, v_hi: float) -> list[_Segment]:
    """The stretches of the band ``v_lo ≤ v ≤ v_hi`` of the region (in the lane frame): its
    connected pieces, those whose extents along the lane overlap merged."""
    u0, _, u1, _ = lane_frame.bounds
    band = shapely.clip_by_rect(lane_frame, u0 - 1.0, v_lo, u1 + 1.0, v_hi)
    pieces = [p for p in shapely.get_parts(band) if isinstance(p, Polygon) and p.area > 0]
    pieces.sort(key=lambda p: p.bounds[0])
    out: list[_Segment] = []
    for p in pieces:
        lo, _, hi, _ = p.bounds
        if out and lo <= out[-1].hi:
            out[-1].hi = max(out[-1].hi, hi)
            out[-1].piece = shapely.union(out[-1].piece, p)
        else:
            out.append(_Segment(lane, lo, hi, p))
    return out


def _into_region(
    c: np.ndarray, inside: Polygon | MultiPolygon, region: Polygon | MultiPolygon, across: np.ndarray, reach_m: float
) -> np.ndarray | None:
    """``c`` if it lies in ``inside``; else the nearest point of ``inside`` on the line across the
    lane through ``c`` within ``reach_m``; else the nearest point of ``inside`` within ``reach_m``;
    else None."""
    pc = Point(c)
    if inside.contains(pc):
        return c
    line = LineString([c - reach_m * across, c + reach_m * across])
    on_line = shapely.intersection(inside, line)
    if not on_line.is_empty:
        return np.asarray(nearest_points(on_line, pc)[0].coords[0], dtype=float)
    q = np.asarray(nearest_points(inside, pc)[0].coords[0], dtype=float)
    if np.hypot(*(q - c)) <= reach_m and region.covers(Point(q)):
        return q
    return None


def _boxes(xy: np.ndarray, side_m: float) -> np.ndarray:
    h = side_m / 2.0
    return np.asarray(shapely.box(xy[:, 0] - h, xy[:, 1] - h, xy[:, 0] + h, xy[:, 1] + h))


def _gaps(region: Polygon | MultiPolygon, covered: Polygon | MultiPolygon) -> list[Polygon]:
    """The parts of ``region`` outside ``covered`` that are more than rounding slivers."""
    rest = shapely.difference(region, covered)
    parts = [p for p in shapely.get_parts(rest) if isinstance(p, Polygon) and p.area > 0]
    if not parts:
        return []
    thick = ~shapely.is_empty(shapely.buffer(np.asarray(parts, dtype=object), -SLIVER_M))
    return [p for p, t in zip(parts, thick) if t]


def _fill_gaps(
    region: Polygon | MultiPolygon,
    inside: Polygon | MultiPolygon,
    frames_xy: np.ndarray,
    side_m: float,
    reach_m: float,
) -> list[np.ndarray]:
    """Frames (field metres) placed in the parts of ``region`` that the footprints at
    ``frames_xy`` leave uncovered, until none is left."""
    covered = shapely.union_all(_boxes(frames_xy, side_m)) if frames_xy.shape[0] else Polygon()
    added: list[np.ndarray] = []
    for _ in range(1000):
        gaps = _gaps(region, covered)
        if not gaps:
            return added
        new = []
        for gap in gaps:
            x0, y0, x1, y1 = gap.bounds
            c = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
            if not (x1 - x0 <= side_m and y1 - y0 <= side_m and inside.contains(Point(c))):
                c = np.asarray(gap.representative_point().coords[0], dtype=float)
                if not inside.contains(Point(c)):
                    q = np.asarray(nearest_points(inside, Point(c))[0].coords[0], dtype=float)
                    c = q if np.hypot(*(q - c)) <= reach_m else c
            new.append(c)
        covered = shapely.union(covered, shapely.union_all(_boxes(np.asarray(new), side_m)))
        added.extend(new)
    raise RuntimeError("the coverage gaps did not close within 1000 rounds of added frames")


def _cells(lanes: list[list[_Segment]]) -> list[list[_Segment]]:
    """Runs of segments, one per lane, that continue each other one to one."""
    cells: list[list[_Segment]] = []
    cell_of: dict[int, int] = {}
    prev: list[_Segment] = []
    for segs in lanes:
        touch = [[bool(shapely.distance(p.piece, s.piece) <= 1e-7) for s in segs] for p in prev]
        for j, s in enumerate(segs):
            down = [i for i in range(len(prev)) if touch[i][j]]
            if len(down) == 1 and sum(touch[down[0]]) == 1:
                c = cell_of[id(prev[down[0]])]
            else:
                c = len(cells)
                cells.append([])
            cells[c].append(s)
            cell_of[id(s)] = c
        prev = segs
    return cells


def _sweep(lanes: list[np.ndarray], reverse_lanes: bool, first_ascending: bool) -> np.ndarray:
    """A cell's frames lane by lane, alternating direction."""
    order = lanes[::-1] if reverse_lanes else lanes
    return np.concatenate([lane if (k % 2 == 0) == first_ascending else lane[::-1] for k, lane in enumerate(order)])


# A cell's way through: (reverse_lanes, first_ascending) and the corners it enters and leaves by,
# corners numbered first lane's first frame 0, its last 1, last lane's first frame 2, its last 3.
def _variants(n_lanes: int) -> list[tuple[bool, bool, int, int]]:
    out: list[tuple[bool, bool, int, int]] = []
    for reverse in (False, True):
        for ascending in (True, False):
            last_ascending = ascending == (n_lanes % 2 == 1)
            if not reverse:
                out.append((reverse, ascending, 0 if ascending else 1, 3 if last_ascending else 2))
            else:
                out.append((reverse, ascending, 2 if ascending else 3, 1 if last_ascending else 0))
    return out


def _order_cost(
    order: list[int], entry: np.ndarray, leave: np.ndarray, dist: np.ndarray, start: np.ndarray
) -> tuple[float, list[int]]:
    """The least total transition length of visiting the cells in ``order`` and the variant of
    each that gives it (``entry``/``leave``: ``(cells, 4)`` corner indices; ``start``: ``(cells, 4)``
    cost of starting at each variant)."""
    cost = start[order[0]].copy()
    back = []
    for a, b in itertools.pairwise(order):
        step = cost[:, None] + dist[leave[a][:, None], entry[b][None, :]]
        back.append(np.argmin(step, axis=0))
        cost = step.min(axis=0)
    v = int(np.argmin(cost))
    total = float(cost[v])
    chosen = [v]
    for arg in back[::-1]:
        v = int(arg[v])
        chosen.append(v)
    return total, chosen[::-1]


def _best_order(
    n: int, entry: np.ndarray, leave: np.ndarray, dist: np.ndarray, start: np.ndarray, first: int | None
) -> tuple[list[int], list[int]]:
    """A cell order (``first`` fixed at its head when given) and variants of least transition length."""
    if n <= EXACT_CELLS:
        best: tuple[float, list[int], list[int]] | None = None
        heads = [first] if first is not None else list(range(n))
        for head in heads:
            others = [c for c in range(n) if c != head]
            for perm in itertools.permutations(others):
                order = [head, *perm]
                total, chosen = _order_cost(order, entry, leave, dist, start)
                if best is None or total < best[0]:
                    best = (total, order, chosen)
        assert best is not None
        return best[1], best[2]
    # Greedy from each admissible head, then 2-opt and single-cell moves.
    candidates = []
    for head in [first] if first is not None else list(range(n)):
        for v in range(4):
            if not np.isfinite(start[head, v]):
                continue
            order, at, left = [head], leave[head, v], set(range(n)) - {head}
            while left:
                c, w = min(((c, w) for c in left for w in range(4)), key=lambda cw: dist[at, entry[cw[0], cw[1]]])
                order.append(c)
                at = leave[c, w]
                left.remove(c)
            candidates.append(order)
    scored = [(_order_cost(o, entry, leave, dist, start)[0], o) for o in candidates]
    total, order = min(scored, key=lambda s: s[0])
    lo = 1 if first is not None else 0
    for _ in range(50):
        improved = False
        for i in range(lo, n - 1):
            for j in range(i + 1, n):
                moves = [order[:i] + order[i : j + 1][::-1] + order[j + 1 :]]
                cell = order[i]
                without = order[:i] + order[i + 1 :]
                moves.append(without[:j] + [cell] + without[j:])
                cell = order[j]
                without = order[:j] + order[j + 1 :]
                moves.append(without[:i] + [cell] + without[i:])
                for trial in moves:
                    if first is not None and trial[0] != first:
                        continue
                    t, _ = _order_cost(trial, entry, leave, dist, start)
                    if t < total - 1e-9:
                        total, order, improved = t, trial, True
        if not improved:
            break
    return order, _order_cost(order, entry, leave, dist, start)[1]


def boustrophedon_waypoints(
    region: Polygon | MultiPolygon,
    *,
    footprint_side_m: float,
    overlap: float = 0.0,
    start_m: np.ndarray | None = None,
    along_deg: float | None = None,
    free: FreeSpace | None = None,
) -> np.ndarray:
    """Waypoints ``(n, 2)`` in field metres whose north-up square footprints of side
    ``footprint_side_m`` cover ``region`` (a shapely Polygon or MultiPolygon in field metres, its
    holes the no-fly zones), in boustrophedon order cell by cell.

    ``overlap`` in ``[0, 1)`` is the side overlap between neighbouring lanes; ``along_deg`` (None:
    the long axis) the lanes' direction from +x; ``start_m`` (field metres) where the vehicle
    starts; ``free`` the flyable region the transitions between cells are measured in (None: the
    region). Every waypoint lies inside the region, outside its holes. Raises ``ValueError`` for an
    empty region, a bad footprint side or overlap.
    """
    if not (np.isfinite(footprint_side_m) and footprint_side_m > 0):
        raise ValueError(f"expected footprint_side_m > 0, got {footprint_side_m}")
    if not (np.isfinite(overlap) and 0.0 <= overlap < 1.0):
        raise ValueError(f"expected overlap in [0, 1), got {overlap}")
    area = polygonal(region)
    start = None
    if start_m is not None:
        start = np.asarray(start_m, dtype=float).reshape(2)
        if not np.all(np.isfinite(start)):
            raise ValueError(f"expected a finite start_m, got {start}")

    along = _axis(area, along_deg)
    across = np.array([-along[1], along[0]])
    tilt = abs(along[0]) + abs(along[1])
    step = footprint_side_m / tilt
    gap = step * (1.0 - overlap)

    # The lane frame: u along the lanes, v across.
    lane_frame = affine_transform(area, [along[0], along[1], across[0], across[1], 0.0, 0.0])
    _, v_min, _, v_max = lane_frame.bounds
    width = v_max - v_min
    n_lanes = 1 if width <= step else int(np.ceil((width - step) / gap - 1e-9)) + 1
    lane_v = (v_min + v_max) / 2.0 + (np.arange(n_lanes) - (n_lanes - 1) / 2.0) * gap
    edges = np.r_[v_min - 1.0, (lane_v[:-1] + lane_v[1:]) / 2.0, v_max + 1.0]

    inset = min(INSET_M, step / 8.0)
    inside = shapely.buffer(area, -inset)
    if inside.is_empty:
        inside = area
    shapely.prepare(inside)
    reach = step / 2.0

    lanes: list[list[_Segment]] = []
    for k in range(n_lanes):
        segs = _lane_segments(lane_frame, k, float(edges[k]), float(edges[k + 1]))
        for s in segs:
            for u in frame_offsets(s.lo, s.hi, step):
                c = _into_region(u * along + lane_v[k] * across, inside, area, across, reach)
                if c is not None:
                    s.frames.append(c)
        lanes.append(segs)

    placed = [c for segs in lanes for s in segs for c in s.frames]
    extra = _fill_gaps(area, inside, np.asarray(placed).reshape(-1, 2), footprint_side_m, reach)
    for c in extra:
        u, v = float(c @ along), float(c @ across)
        k = int(np.clip(np.searchsorted(edges, v) - 1, 0, n_lanes - 1))
        near = list(lanes[k]) or [s for segs in lanes for s in segs]
        owner = min(near, key=lambda s: (abs(s.lane - k), max(s.lo - u, u - s.hi, 0.0)))
        owner.frames.append(c)

    for segs in lanes:
        for s in segs:
            s.frames.sort(key=lambda c: float(c @ along))
        segs[:] = [s for s in segs if s.frames]
    cells = [[np.asarray(s.frames) for s in cell] for cell in _cells(lanes)]
    return _route(cells, start, free if free is not None else FreeSpace(area))


def _route(cells: list[list[np.ndarray]], start: np.ndarray | None, free: FreeSpace) -> np.ndarray:
    """The cells' sweeps joined in the order of least transition length, from the corner nearest ``start``."""
    n = len(cells)
    corners = np.asarray([[cell[0][0], cell[0][-1], cell[-1][0], cell[-1][-1]] for cell in cells]).reshape(-1, 2)
    variants = [_variants(len(cell)) for cell in cells]
    entry = np.asarray([[4 * c + v[2] for v in variants[c]] for c in range(n)])
    leave = np.asarray([[4 * c + v[3] for v in variants[c]] for c in range(n)])
    dist = np.zeros((4 * n, 4 * n))
    if n > 1:
        for i in range(4 * n - 1):
            d = free.lengths_m(corners[i], corners[i + 1 :], unreachable=np.nan)
            straight = np.hypot(*(corners[i + 1 :] - corners[i]).T)
            d = np.where(np.isfinite(d), d, straight)
            dist[i, i + 1 :] = d
            dist[i + 1 :, i] = d
    start_cost = np.zeros((n, 4))
    first = None
    if start is not None:
        d = free.lengths_m(start, corners, unreachable=np.nan)
        d = np.where(np.isfinite(d), d, np.hypot(*(corners - start).T))
        nearest = int(np.argmin(d))
        first = nearest // 4
        start_cost = np.where(entry == nearest, 0.0, np.inf)
    order, chosen = _best_order(n, entry, leave, dist, start_cost, first)
    parts = [_sweep(cells[c], variants[c][v][0], variants[c][v][1]) for c, v in zip(order, chosen)]
    route = np.concatenate(parts, axis=0)
    fresh = np.r_[True, np.any(np.diff(route, axis=0) != 0, axis=1)]
    return route[fresh]
