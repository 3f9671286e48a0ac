"""The checks a mission passes before take-off beyond its schema, and the figures of its flight.

The schema (``agent.config``) checks each value and what the values alone can tell; what needs
the field, the file system or another module is here, and ``validate`` and ``run`` both call it,
so a mission ``validate`` accepts is one ``run`` starts:

- an image field's size from its header, before it is decoded: at most ``MAX_FIELD_PX`` pixels,
  each side between one camera footprint and ``MAX_FIELD_SIDE_M`` metres;
- the fence: the start point inside it, and some of the field inside it;
- the camera's window (the label pixels under one frame, at the highest altitude) at most
  ``MAX_WINDOW_PX`` a side, and the mission's memory estimate at most ``MAX_MEMORY_BYTES`` and
  within ``gp.max_memory_mb`` (the map as sparse as the coarsest lattice allows);
- the signing key file readable; every ``representation.<kind>`` block, in use or not;
- the output directory writable, with room for the run directory's estimate.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agent.area import MissionArea
from agent.camera.frame import footprint_side_m
from agent.compute.map_memory import MapPeak
from agent.config import MAX_FIELD_SIDE_M, ConfigError, MissionConfig
from agent.failsafe import mission_fence
from agent.memory_estimate import (
    EarlierFlights,
    cap_bytes,
    check_memory_cap,
    map_budget_bytes,
    map_memory,
    memory_floor_bytes,
)

if TYPE_CHECKING:
    from agent.camera.segmenters import Segmenter

MAX_FIELD_PX = 64_000_000  # a label image's pixels (WeedMap's field 000 is 35 M)
MAX_WINDOW_PX = 4096  # the side of the label window under one frame, pixels
MAX_MEMORY_BYTES = 8 * 2**30  # the mission's estimated peak memory
MAX_KEY_FILE_BYTES = 4096  # a signing key is 32 bytes, 64 hex digits or a passphrase
# bytes the run directory takes: each log line (a frame's samples, the plan), and the plots and maps
LOG_LINE_BYTES = 2048  # field 000 with 2 x 2 samples a frame: 1.3 kB a line
LOG_SAMPLE_BYTES = 64
LOG_CELL_BYTES = 24  # a grid cell a frame saw: its weed and ground in m², 6 decimals each
OUTPUTS_BYTES = 4 * 2**20  # field 000: 0.6 MB of plots and maps
FREE_SPACE_FACTOR = 2.0  # room asked for beyond the estimate


@dataclass(frozen=True)
class FlightFigures:
    """What a mission will fly, resolved: the field (area of its mask, m²; its label image, px),
    the footprint side at the lowest altitude (m), the expected time of a lawnmower sweep of the
    field at that altitude (s: its flight at cruise speed plus ``planner.weed.frame_s`` a frame),
    the estimated peak memory and run-directory size (bytes), what the map takes of it at its
    peak (``map_peak``), the cap (``gp.max_memory_mb`` in bytes, None: none), and warnings."""

    field_area_m2: float
    field_px: tuple[int, int]
    footprint_side_m: float
    window_px: int
    lawnmower_s: float
    lawnmower_frames: int
    memory_bytes: int
    run_dir_bytes: int
    fence_field_pct: float
    map_peak: MapPeak | None = None
    max_memory_bytes: int | None = None
    warnings: tuple[str, ...] = ()


def image_size_px(path: Path, *, key: str = "field", source: str = "mission") -> tuple[int, int]:
    """(width, height) of an image from its header (nothing decoded); ``ConfigError`` when it is
    missing or not an image."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise ConfigError([f"{key}.image: label image {path}: no such file"], source=source)
    try:
        with Image.open(path) as img:
            width, height = img.size
    except Image.DecompressionBombError:
        raise ConfigError(
            [f"{key}.image: label image {path} has more than the {MAX_FIELD_PX} pixels allowed; downsample it"],
            source=source,
        ) from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ConfigError(
            [f"{key}.image: label image {path}: not a readable image (expected an RGB PNG): {exc}"], source=source
        ) from None
    return int(width), int(height)


def check_image_field(mission: MissionConfig) -> None:
    """An image field (or world) within the caps, from its header: refused before it is read."""
    f = mission.world if mission.world is not None else (mission.field if mission.area is None else None)
    if f is None or f.image is None:
        return
    key = "world" if mission.world is not None else "field"
    check_label_image(f.image, f.gsd_m, key=key, alt_m=mission.vehicle.inspect_alt_m, fov_deg=mission.camera.fov_deg)


def check_label_image(
    path: Path, gsd_m: float, *, key: str, alt_m: float, fov_deg: float, source: str = "mission"
) -> None:
    """A label image within the caps, from its header alone: at most ``MAX_FIELD_PX`` pixels, each
    side between one camera footprint (from ``alt_m`` with ``fov_deg``) and ``MAX_FIELD_SIDE_M``
    at ``gsd_m``; ``ConfigError`` naming ``key`` (``field``, ``world``, a command's argument)."""
    width_px, height_px = image_size_px(path, key=key, source=source)
    problems = []
    if width_px * height_px > MAX_FIELD_PX:
        problems.append(
            f"{key}.image: {width_px} x {height_px} px is more than the {MAX_FIELD_PX} pixels allowed; "
            "downsample the image and raise its gsd_m to match"
        )
    width_m, height_m = width_px * gsd_m, height_px * gsd_m
    side_m = footprint_side_m(alt_m, fov_deg)
    if max(width_m, height_m) > MAX_FIELD_SIDE_M:
        problems.append(
            f"{key}.gsd_m: {gsd_m} m a pixel makes the {width_px} x {height_px} px image "
            f"{width_m:.0f} x {height_m:.0f} m, over the {MAX_FIELD_SIDE_M:g} m allowed a side: check gsd_m"
        )
    if min(width_m, height_m) < side_m:
        problems.append(
            f"{key}.gsd_m: {gsd_m} m a pixel makes the {width_px} x {height_px} px image "
            f"{width_m:.2f} x {height_m:.2f} m, smaller than one camera footprint ({side_m:.2f} m at "
            f"{alt_m:g} m): check gsd_m"
        )
    if problems:
        raise ConfigError(problems, source=source)


def check_signing_key(mission: MissionConfig) -> None:
    """The signing key file, when one is named, readable and of a key's size."""
    from agent.autopilot.base import AutopilotError
    from agent.autopilot.connect_string import read_signing_key

    path = mission.autopilot.signing_key_file
    if path is None:
        return
    if not path.is_file():
        raise ConfigError([f"autopilot.signing_key_file: {path}: no such file"])
    size = path.stat().st_size
    if size > MAX_KEY_FILE_BYTES:
        raise ConfigError(
            [f"autopilot.signing_key_file: {path} holds {size} bytes; a key is 32 bytes, 64 hex digits or a passphrase"]
        )
    try:
        read_signing_key(path)
    except AutopilotError as exc:
        raise ConfigError([f"autopilot.signing_key_file: {exc}"]) from None


def _settings_problems(kind: str, block: dict[str, Any]) -> list[str]:
    from agent.mapping.representations.registry import settings_class

    defaults = {
        f.name: f.default for f in dataclasses.fields(settings_class(kind)) if f.default is not dataclasses.MISSING
    }
    problems = []
    for key, value in block.items():
        if isinstance(value, float) and not math.isfinite(value):
            problems.append(f"representation.{kind}.{key}: {value!r} is not allowed: expected a finite number")
        elif isinstance(value, bool) and not isinstance(defaults.get(key), bool):
            problems.append(f"representation.{kind}.{key}: {value!r} is not allowed: expected a number, not a boolean")
    return problems


def check_representations(mission: MissionConfig) -> None:
    """Every ``representation.<kind>`` block a valid settings object of its kind, in use or not."""
    from agent.mapping.representations.base import RepresentationError
    from agent.mapping.representations.registry import NAMES, make_settings

    problems = []
    rep = mission.representation
    for kind in NAMES:
        if kind == "quadtree":  # a schema section of its own
            continue
        block = getattr(rep, kind)
        found = _settings_problems(kind, block)
        if not found:
            try:
                make_settings(kind, block)
            except (RepresentationError, ValueError, TypeError) as exc:
                found = [f"representation.{kind}: {exc}"]
        problems += found
    if problems:
        raise ConfigError(problems)


def _fence_field_pct(mission: MissionConfig, area: MissionArea) -> float:
    """The share of the field's cells whose centres the fence admits at the take-off altitude."""
    fence = mission_fence(mission, area)
    centres = area.grid.centers_m()[area.field_mask.ravel()]
    if not fence.min_alt_m <= mission.vehicle.alt_m <= fence.max_alt_m:
        return 0.0
    inside = np.count_nonzero(fence.distances_outside_m(centres) <= fence.margin_m)
    return 100.0 * inside / max(1, len(centres))


def check_fence(mission: MissionConfig, area: MissionArea) -> float:
    """The start point inside the fence and some of the field inside it; the percentage of the
    field's cells the fence admits."""
    fence = mission_fence(mission, area)
    x, y = area.start_m
    why = fence.violation(x, y, mission.vehicle.alt_m)
    if why is not None:
        raise ConfigError(
            [f"failsafe.fence_polygon_m: the start point ({x:.1f}, {y:.1f}) m is outside the fence: {why}"]
        )
    pct = _fence_field_pct(mission, area)
    if pct == 0.0:
        raise ConfigError(
            [
                "failsafe.fence_polygon_m: the fence (plus geofence_margin_m) admits none of the field's cells: "
                "every waypoint would be blocked"
            ]
        )
    return pct


def _lawnmower(mission: MissionConfig, area: MissionArea, side_m: float) -> tuple[float, int]:
    from agent.planning.lawnmower import area_lawnmower_waypoints

    margin_m = mission.failsafe.geofence_margin_m
    waypoints = area_lawnmower_waypoints(
        area, footprint_side_m=side_m, overlap=mission.planner.lawnmower.overlap, flyable_margin_m=margin_m
    )
    path = np.vstack([np.asarray(area.start_m)[None, :], waypoints])
    if area.geometry is not None:  # each transition around the no-fly zones
        distance_m = area.geometry.free_space(margin_m).route_length_m(path)
    else:
        distance_m = float(np.hypot(*np.diff(path, axis=0).T).sum())
    frames = len(waypoints)
    return distance_m / mission.vehicle.speed_m_s + frames * mission.planner.weed.frame_s, frames


def flight_figures(
    mission: MissionConfig,
    area: MissionArea,
    field_shape_px: tuple[int, int] | None,
    gsd_m: float | None,
    *,
    earlier: EarlierFlights | None = None,
) -> FlightFigures:
    """The figures of a flight of ``mission`` over ``area`` (the world's label image
    ``field_shape_px`` = (rows, columns) at ``gsd_m``; None without a world), after the
    ``earlier`` flights of a run it continues; ``ConfigError`` when the camera window or the
    memory estimate is over its cap (``MAX_MEMORY_BYTES``, ``gp.max_memory_mb``), or the fence
    leaves out the start or the whole field."""
    earlier = earlier if earlier is not None else EarlierFlights()
    pct = check_fence(mission, area)
    side_m = footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg)
    top_m = footprint_side_m(max(mission.vehicle.levels_m), mission.camera.fov_deg)
    if field_shape_px is None or gsd_m is None:
        field_shape_px, gsd_m = None, top_m
    window_px = math.ceil(top_m / gsd_m)
    if window_px > MAX_WINDOW_PX:
        raise ConfigError(
            [
                f"camera.fov_deg: a frame from {max(mission.vehicle.levels_m)} m sees {top_m:.1f} m a side, "
                f"{window_px} label pixels at {gsd_m} m a pixel, over the {MAX_WINDOW_PX} allowed: "
                "narrow the camera, fly lower or coarsen the field's gsd_m"
            ]
        )
    rows, cols = field_shape_px if field_shape_px is not None else (0, 0)
    cells = mission.cells_per_side**2
    min_step_s = mission.planner.weed.frame_s + side_m / 2.0 / mission.vehicle.speed_m_s
    steps = math.ceil(mission.budget_s / min_step_s) + 1
    floor = memory_floor_bytes(mission, area, field_shape_px, gsd_m if field_shape_px is not None else None)
    budget = map_budget_bytes(mission, area, field_shape_px, gsd_m if field_shape_px is not None else None)
    peak, limits = map_memory(mission, area, steps, budget_bytes=budget, earlier=earlier)
    memory = floor + peak.bytes
    if memory > MAX_MEMORY_BYTES:
        raise ConfigError(
            [
                f"field: the mission needs about {memory / 2**30:.1f} GiB of memory, over the "
                f"{MAX_MEMORY_BYTES / 2**30:.0f} GiB allowed: coarsen field.gsd_m or fly a smaller field"
            ]
        )
    cap = cap_bytes(mission)
    if limits is not None and cap is not None and (peak.sparse_from is not None or memory > cap):
        check_memory_cap(mission, area, floor, limits, earlier)
    lawnmower_s, frames = _lawnmower(mission, area, side_m)
    grid_cells = (math.ceil(side_m / area.grid.cell_m) + 1) ** 2  # the block of grid cells a frame touches
    run_dir = steps * (LOG_LINE_BYTES + cells * LOG_SAMPLE_BYTES + grid_cells * LOG_CELL_BYTES) + OUTPUTS_BYTES
    warnings = []
    if pct < 100.0:
        warnings.append(f"the fence admits {pct:.0f} % of the field's cells: waypoints over the rest will be blocked")
    field_area_m2 = float(area.field_mask.sum()) * area.grid.cell_m**2
    return FlightFigures(
        field_area_m2=field_area_m2,
        field_px=(cols, rows),
        footprint_side_m=side_m,
        window_px=window_px,
        lawnmower_s=lawnmower_s,
        lawnmower_frames=frames,
        memory_bytes=int(memory),
        run_dir_bytes=int(run_dir),
        fence_field_pct=pct,
        map_peak=peak,
        max_memory_bytes=cap,
        warnings=tuple(warnings),
    )


def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_dir(output_dir: Path, need_bytes: int, *, create: bool = False) -> None:
    """``output_dir`` a directory (or one that can be made) where files can be written, with
    ``FREE_SPACE_FACTOR`` times ``need_bytes`` free. ``create``: make it and write a probe file
    (the real check, before take-off); else only look."""
    key = "output_dir"
    if output_dir.exists() and not output_dir.is_dir():
        raise ConfigError([f"{key}: {output_dir} is a file, not a directory"])
    base = _existing_ancestor(output_dir)
    if not base.is_dir():
        raise ConfigError([f"{key}: {output_dir} cannot be made: {base} is a file, not a directory"])
    if create:
        try:
            output_dir.mkdir(parents=True, exist_ok=True)
            probe = output_dir / f".write-probe-{os.getpid()}"
            probe.write_bytes(b"\n")
            probe.unlink()
        except OSError as exc:
            raise ConfigError([f"{key}: {output_dir} is not writable: {exc.strerror or exc}"]) from None
        base = output_dir
    elif not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError([f"{key}: {output_dir} is not writable (nothing may be made in {base})"])
    free = shutil.disk_usage(base).free
    if free < FREE_SPACE_FACTOR * need_bytes:
        raise ConfigError(
            [
                f"{key}: {output_dir} has {free / 2**20:.1f} MiB free; the run directory needs about "
                f"{need_bytes / 2**20:.1f} MiB ({FREE_SPACE_FACTOR:g} times that asked for)"
            ]
        )


def straight_return_crossing_pct(mission: MissionConfig, area: MissionArea) -> float:
    """The share of the mapped ground (grid cells) from which a straight line home (the
    autopilot's own RTL) crosses a no-fly zone, %."""
    if area.geometry is None or not area.geometry.exclusions_m:
        return 0.0
    import shapely

    centres = area.grid.centers_m()[area.field_mask.ravel()]
    if centres.size == 0:
        return 0.0
    home = np.broadcast_to(np.asarray(area.start_m, dtype=float), centres.shape)
    legs = shapely.linestrings(np.stack([centres, home], axis=1))
    zones = shapely.union_all([z.buffer(-1e-6) for z in area.geometry.exclusions_m])
    return 100.0 * float(np.count_nonzero(shapely.intersects(legs, zones))) / len(centres)


PROBE_SIDE_PX = 399  # the paper's frame (4.15 m at 1.04 cm a pixel) where the mission gives no size


def check_segmentation(mission: MissionConfig, segmenter: Segmenter) -> None:
    """``segmenter`` (the mission's, as the flight will run it) on a frame of the size the camera
    gives (``camera.intrinsics``, or ``camera.resolution_px``, or the paper's 399 px) before
    anything flies: a model that loads but cannot give a weed mask for it (a ``weed_class`` it
    does not have, an output of the wrong shape) is a ``ConfigError`` naming the key, not an abort
    at the first frame."""
    c = mission.camera
    from agent.camera.frame import FrameError
    from agent.camera.onnx_seg import SegmentationModelError

    if c.intrinsics is not None:
        height_px, width_px = c.intrinsics.height_px, c.intrinsics.width_px
    else:
        height_px = width_px = c.resolution_px if c.resolution_px is not None else PROBE_SIDE_PX
    key = "camera.onnx" if c.segmentation == "onnx" else "camera.exg"
    try:
        gsd_m = footprint_side_m(mission.vehicle.inspect_alt_m, c.fov_deg) / width_px
        mask = segmenter.weed_mask(np.zeros((height_px, width_px, 3), dtype=np.uint8), gsd_m)
    except (SegmentationModelError, FrameError) as exc:
        raise ConfigError([f"{key}: {exc} (run on a {width_px} x {height_px} px frame before the flight)"]) from None
    except Exception as exc:  # the runtime's own error for a model that loads but does not run
        raise ConfigError(
            [f"{key}: the model fails on a {width_px} x {height_px} px frame: {type(exc).__name__}: {exc}"]
        ) from None
    if np.shape(mask) != (height_px, width_px):
        raise ConfigError([f"{key}: gives a mask of shape {np.shape(mask)} for a {width_px} x {height_px} px frame"])
