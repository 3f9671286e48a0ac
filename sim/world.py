"""The built-in simulated world of a mission: the field, the vehicle, the camera, the ground truth.

``build_world`` turns a validated mission into everything the loop needs to fly it on the
in-process simulator, and checks what only the field can tell (the start inside the field).
``autopilot_flight`` flies the same world through any ``Autopilot`` (the MAVLink simulator,
ArduPilot or PX4 SITL): the camera is still the simulated orthomosaic camera over the field, posed
by the autopilot's latest telemetry (already in the field frame), and the ground truth for the
metrics still comes from the field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.area import MissionArea
from agent.autopilot.base import Autopilot, VehicleState
from agent.autopilot.inprocess import InProcessAutopilot
from agent.camera.frame import Frame, FrameError, footprint_side_m
from agent.config import ConfigError, MissionConfig
from agent.mapping.grid import Grid
from agent.metrics import GroundTruth
from agent.planning.weed_gain import fine_factor, fine_grid
from sim.camera import SimulatedCamera
from sim.field import Field, FieldError
from sim.vehicle import KinematicVehicle


@dataclass(frozen=True)
class World:
    field: Field
    area: MissionArea
    truth: GroundTruth


@dataclass(frozen=True)
class SimulatedFlight:
    world: World
    vehicle: KinematicVehicle
    autopilot: InProcessAutopilot
    camera: SimulatedCamera


def load_field(mission: MissionConfig) -> Field:
    """The mission's field; a bad image or generator setting becomes a ``ConfigError``.

    A synthetic ``regime`` supplies the weed settings, and the ones the mission gives beside
    it replace the regime's. What the field warns about is in ``Field.warnings``.
    """
    f = mission.field
    try:
        if f.image is not None:
            return Field.from_label_image(f.image, f.gsd_m, closing_m=f.closing_m)
        s = f.synthetic
        assert s is not None
        return Field.synthetic(
            seed=s.seed,
            size_m=s.size_m,
            gsd_m=s.gsd_m,
            regime=s.regime,
            row_spacing_m=s.row_spacing_m,
            row_heading_deg=s.row_heading_deg,
            **s.weed_overrides(),
        )
    except FieldError as exc:
        raise ConfigError([f"field: {exc}"]) from None


def build_world(mission: MissionConfig, field: Field | None = None) -> World:
    """Field, mission area (grid, mask, start) and ground truth for metrics."""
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
    points = field.random_points(mission.metrics.rmse_points, seed=mission.seed)
    window_m = footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg) / mission.cells_per_side
    truth = GroundTruth(
        weed_px=field.weed_mask,
        field_px=field.field_mask,
        footprint_px=field.footprint_slices,
        eval_points_m=points,
        eval_truth=field.truth_fraction(points, window_m),
    )
    return World(field=field, area=area, truth=truth)


def camera_resolution_px(mission: MissionConfig, field: Field) -> int | None:
    """The simulated camera's frame side in pixels: ``camera.resolution_px``, or one pixel per
    label pixel at the lowest altitude when the mission flies at several (None at one altitude:
    one pixel per label pixel, whatever the altitude)."""
    if mission.camera.resolution_px is not None or len(mission.vehicle.levels_m) == 1:
        return mission.camera.resolution_px
    return max(8, round(footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg) / field.gsd_m))


def simulated_flight(mission: MissionConfig, world: World) -> SimulatedFlight:
    """The in-process kinematic vehicle at the start point, its autopilot and its camera."""
    vehicle = KinematicVehicle(
        start_xy_m=world.area.start_m,
        speed_m_s=mission.vehicle.speed_m_s,
        climb_m_s=mission.vehicle.climb_m_s,
    )
    camera = SimulatedCamera(
        world.field,
        lambda: (vehicle.x_m, vehicle.y_m, vehicle.alt_m, vehicle.time_s),
        fov_deg=mission.camera.fov_deg,
        resolution_px=camera_resolution_px(mission, world.field),
    )
    return SimulatedFlight(world=world, vehicle=vehicle, autopilot=InProcessAutopilot(vehicle), camera=camera)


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

    async def capture(self) -> Frame:
        state = await self._autopilot.state()
        if not state.link_ok:
            raise FrameError("no telemetry from the autopilot: the camera's pose is unknown")
        self._state = state
        frame = await self._camera.capture()
        self.frames_captured += 1
        return frame


@dataclass(frozen=True)
class AutopilotFlight:
    world: World
    autopilot: Autopilot
    camera: TelemetryCamera


def autopilot_flight(mission: MissionConfig, world: World, autopilot: Autopilot) -> AutopilotFlight:
    """The mission's world flown through ``autopilot``, with the telemetry-posed camera."""
    camera = TelemetryCamera(
        world.field, autopilot, fov_deg=mission.camera.fov_deg, resolution_px=camera_resolution_px(mission, world.field)
    )
    return AutopilotFlight(world=world, autopilot=autopilot, camera=camera)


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
