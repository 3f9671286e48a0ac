"""The built-in simulated world of a mission: the field, its ground truth, the cameras over it.

``build_world`` turns a validated mission into the world it flies over (the field, the mission
area on it, the truth the metrics use), and checks what only the field can tell (the start
inside the field). A world is flown through any ``Autopilot`` (the in-process vehicle, the
MAVLink simulator, ArduPilot or PX4 SITL): the camera is the simulated orthomosaic camera over
the field, posed by the vehicle itself or by the autopilot's latest telemetry
(``TelemetryCamera``). The composition root (``agent.app``) puts these together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from agent.area import AreaGeometry, MissionArea
from agent.area_source import resolve_area
from agent.autopilot.base import Autopilot, VehicleState
from agent.camera.frame import Frame, FrameError, footprint_side_m
from agent.config import MIN_FIELD_SIDE_M, ConfigError, MissionConfig, SyntheticFieldConfig
from agent.extras import require
from agent.mapping.grid import Grid
from agent.planning.weed_gain import fine_factor, fine_grid
from sim.camera import SimulatedCamera
from sim.field import Field, FieldError
from sim.synthetic import MAX_PIXELS
from sim.truth import GroundTruth


@dataclass(frozen=True)
class World:
    """What a simulated mission flies over: its ``area``, the ``field`` under it (the ground
    truth) and the ``truth`` the metrics use."""

    field: Field
    area: MissionArea
    truth: GroundTruth


def load_field(mission: MissionConfig) -> Field:
    """The mission's field; a bad image or generator setting becomes a ``ConfigError``.

    A synthetic ``regime`` supplies the weed settings, and the ones the mission gives beside
    it replace the regime's. What the field warns about is in ``Field.warnings``.
    """
    f = mission.field
    try:
        if f.image is not None:
            return Field.from_label_image(f.image, f.gsd_m, closing_m=f.closing_m)
        assert f.synthetic is not None
        return _synthetic(f.synthetic, f.synthetic.size_m)
    except FieldError as exc:
        raise ConfigError([f"field: {exc}"]) from None


def _synthetic(s: SyntheticFieldConfig, size_m: tuple[float, float]) -> Field:
    return Field.synthetic(
        seed=s.seed,
        size_m=size_m,
        gsd_m=s.gsd_m,
        regime=s.regime,
        row_spacing_m=s.row_spacing_m,
        row_heading_deg=s.row_heading_deg,
        **s.weed_overrides(),
    )


def mapped_on_pixels(geometry: AreaGeometry, shape_px: tuple[int, int], gsd_m: float) -> np.ndarray:
    """``shape_px`` bool (row 0 south): the pixel's centre lies in the mapped area."""
    require("rasterio", "a simulated world under a mission area")
    from affine import Affine
    from rasterio.features import rasterize

    out = rasterize(
        [(geometry.mapped_m, 1)], out_shape=shape_px, transform=Affine(gsd_m, 0.0, 0.0, 0.0, gsd_m, 0.0), fill=0
    )
    return out.astype(bool)


def world_field(mission: MissionConfig, geometry: AreaGeometry) -> Field:
    """The mission's ``world`` placed under its area: a label image or the generator, its centre
    at ``world.centre_m`` (the area's bounding-box centre by default) and turned by
    ``world.rotation_deg``, resampled (nearest label) onto the area's bounding box at the world's
    own ground sampling; bare ground where the world has no pixels. Its field mask is the mapped
    area (the boundary less the no-fly zones): the truth counts that ground and no other."""
    w = mission.world
    assert w is not None
    width_m, height_m = geometry.size_m
    try:
        if w.image is not None:
            source = Field.from_label_image(w.image, w.gsd_m, closing_m=w.closing_m)
        else:
            assert w.synthetic is not None
            size = w.synthetic.size_m if w.synthetic.size_m is not None else (width_m, height_m)
            source = _synthetic(w.synthetic, (max(size[0], MIN_FIELD_SIDE_M), max(size[1], MIN_FIELD_SIDE_M)))
    except FieldError as exc:
        raise ConfigError([f"world: {exc}"]) from None
    gsd = source.gsd_m
    shape = (max(1, math.ceil(height_m / gsd)), max(1, math.ceil(width_m / gsd)))
    if shape[0] * shape[1] > MAX_PIXELS:
        raise ConfigError(
            [
                f"world: the area's {width_m:.0f} x {height_m:.0f} m at the world's {gsd:g} m a pixel is "
                f"{shape[1]} x {shape[0]} px, more than the {MAX_PIXELS} pixels allowed: give a coarser gsd_m"
            ]
        )
    centre = w.centre_m if w.centre_m is not None else (width_m / 2.0, height_m / 2.0)
    identity = w.rotation_deg % 360.0 == 0.0 and source.labels.shape == shape and centre == (width_m / 2, height_m / 2)
    if identity:
        labels = np.array(source.labels)
    else:
        # area pixel p (metres (p + 0.5)·gsd) comes from world point R(−θ)(p_m − centre) + the world's centre
        t = math.radians(w.rotation_deg)
        rot = np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
        half_world_px = np.array([source.labels.shape[1], source.labels.shape[0]]) / 2.0
        offset = rot @ (np.array([0.5, 0.5]) - np.asarray(centre) / gsd) + half_world_px - 0.5
        m = np.hstack([rot, offset[:, None]]).astype(np.float64)
        labels = cv2.warpAffine(
            source.labels,
            m,
            (shape[1], shape[0]),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
    mask = mapped_on_pixels(geometry, shape, gsd)
    if w.synthetic is not None:  # the generator fills the area's polygon: bare ground elsewhere
        labels[~mask] = 0
    if not mask.any():
        raise ConfigError(["area: the mapped area (the boundary less its no-fly zones) covers no pixel of the world"])
    return Field(labels=labels, field_mask=mask, gsd_m=gsd, name=source.name, warnings=source.warnings)


def _area_world(mission: MissionConfig) -> tuple[MissionArea, World | None]:
    resolved = resolve_area(mission)
    geometry = resolved.geometry
    grid = Grid.covering(*geometry.size_m, cells=mission.gp.grid_cells)
    mask = geometry.on_grid(grid)
    if not mask.any():
        raise ConfigError([f"area: the mapped area covers no cell centre of the {grid.nx}x{grid.ny} planner grid"])
    k = fine_factor(grid, footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg))
    field = world_field(mission, geometry) if mission.world is not None else None
    fine = fine_grid(grid, k)
    ground = geometry.touching_grid(fine) if field is None else field.ground_on_grid(fine)
    ground |= np.repeat(np.repeat(mask, k, axis=0), k, axis=1)
    probe = MissionArea(*geometry.size_m, grid, mask, (0.0, 0.0))
    start = resolved.start_m if resolved.start_m is not None else probe.field_centre_m()
    area = MissionArea(*geometry.size_m, grid, mask, start, ground_mask=ground, geometry=geometry, geo=resolved.geo)
    if field is None:
        return area, None
    return area, World(field=field, area=area, truth=_truth(mission, field, mapped_only=True))


def _truth(mission: MissionConfig, field: Field, *, mapped_only: bool = False) -> GroundTruth:
    """The metrics' truth over ``field``; ``mapped_only``: the weed of the mapped ground alone
    (an area's world has weed under its no-fly zones and beyond its boundary too)."""
    points = field.random_points(mission.metrics.rmse_points, seed=mission.seed)
    window_m = footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg) / mission.cells_per_side
    weed = field.weed_mask & field.field_mask if mapped_only else field.weed_mask
    return GroundTruth(
        weed_px=weed,
        field_px=field.field_mask,
        footprint_px=field.footprint_slices,
        eval_points_m=points,
        eval_truth=field.truth_fraction(points, window_m),
        gsd_m=field.gsd_m,
    )


def mission_ground(mission: MissionConfig, field: Field | None = None) -> tuple[MissionArea, World | None]:
    """The mission's area and the world under it: a ``field:`` is both; an ``area:`` has a world
    only where the mission gives a ``world:`` (a real flight's has none, and no truth)."""
    if mission.area is not None:
        return _area_world(mission)
    world = _field_world(mission, field)
    return world.area, world


def build_world(mission: MissionConfig, field: Field | None = None) -> World:
    """Field, mission area (grid, mask, start) and ground truth for metrics; ``ConfigError`` for
    an area with no world under it."""
    _, world = mission_ground(mission, field)
    if world is None:
        raise no_world_error("the simulator")
    return world


def _field_world(mission: MissionConfig, field: Field | None = None) -> World:
    field = field if field is not None else load_field(mission)
    grid = Grid.covering(field.width_m, field.height_m, cells=mission.gp.grid_cells)
    mask = field.mask_on_grid(grid)
    if not mask.any():
        raise ConfigError([f"field: the field mask covers no cell of the {grid.nx}x{grid.ny} grid"])
    probe = MissionArea(field.width_m, field.height_m, grid, mask, (0.0, 0.0))
    if mission.vehicle.start_m is None:
        start = probe.field_centre_m()
    else:
        start = (float(mission.vehicle.start_m[0]), float(mission.vehicle.start_m[1]))
        if not bool(field.contains(np.asarray([start]))[0]):
            raise ConfigError(
                [
                    f"vehicle.start_m: {list(start)} is outside the field; the field spans x 0..{field.width_m:.1f} m, "
                    f"y 0..{field.height_m:.1f} m and only its labelled region counts"
                ]
            )
    # The field's ground on the weed objective's raster: what a mission must see to have seen it all.
    k = fine_factor(grid, footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg))
    ground = field.ground_on_grid(fine_grid(grid, k)) | np.repeat(np.repeat(mask, k, axis=0), k, axis=1)
    area = MissionArea(field.width_m, field.height_m, grid, mask, start, ground_mask=ground)
    return World(field=field, area=area, truth=_truth(mission, field))


def camera_resolution_px(mission: MissionConfig, field: Field) -> int | None:
    """The simulated camera's frame side in pixels: ``camera.resolution_px``, or one pixel per
    label pixel at the lowest altitude when the mission flies at several (None at one altitude:
    one pixel per label pixel, whatever the altitude)."""
    if mission.camera.resolution_px is not None or len(mission.vehicle.levels_m) == 1:
        return mission.camera.resolution_px
    return max(8, round(footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg) / field.gsd_m))


def no_world_error(what: str) -> ConfigError:
    return ConfigError(
        [
            f"{what} flies over the simulator's ground truth: give the area a 'world:' (a label image or "
            "synthetic), or fly a real camera (camera.kind) over MAVLink"
        ]
    )


class TelemetryCamera:
    """The simulated camera over ``field``, posed at each capture by ``autopilot.state()``.

    A frame needs a fresh pose: while the autopilot's link is down the capture raises
    ``FrameError`` (the loop skips the frame). ``frames_captured`` counts the frames returned.
    """

    def __init__(self, field: Field, autopilot: Autopilot, *, fov_deg: float, resolution_px: int | None = None) -> None:
        self._autopilot = autopilot
        self._state: VehicleState | None = None
        self._camera = SimulatedCamera(field, self._pose, fov_deg=fov_deg, resolution_px=resolution_px)
        self.frames_captured = 0

    def _pose(self) -> tuple[float, float, float, float]:
        s = self._state
        if s is None:
            raise FrameError("no pose yet: capture() asks the autopilot first")
        return (s.x_m, s.y_m, s.alt_m, s.time_s)

    @property
    def fov_deg(self) -> float:
        return self._camera.fov_deg

    async def ready(self) -> None:
        """Always there (its pose is asked for at each capture)."""

    def close(self) -> None:
        """Nothing to let go of."""

    async def capture(self) -> Frame:
        state = await self._autopilot.state()
        if not state.link_ok:
            raise FrameError("no telemetry from the autopilot: the camera's pose is unknown")
        self._state = state
        frame = await self._camera.capture()
        self.frames_captured += 1
        return frame


def field_preview(field: Field, *, max_px: int = 900) -> np.ndarray:
    """A small RGB picture of the field (row 0 south): weed red, crop green, outside the field grey."""
    import cv2

    rows, cols = field.labels.shape
    scale = min(1.0, max_px / max(rows, cols))
    size = (max(1, round(cols * scale)), max(1, round(rows * scale)))
    weed = cv2.resize((field.labels == 2).astype(np.uint8) * 255, size, interpolation=cv2.INTER_AREA)
    crop = cv2.resize((field.labels == 1).astype(np.uint8) * 255, size, interpolation=cv2.INTER_AREA)
    inside = cv2.resize(field.field_mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    rgb = np.full((size[1], size[0], 3), 60, dtype=np.uint8)
    rgb[inside] = (25, 18, 12)
    boost = lambda a: np.clip(a.astype(np.int32) * 4, 0, 255).astype(np.uint8)  # noqa: E731
    rgb[..., 0] = np.maximum(rgb[..., 0], boost(weed))
    rgb[..., 1] = np.maximum(rgb[..., 1], (boost(crop) * 0.6).astype(np.uint8))
    return rgb
