"""One mission's flight, assembled once: ``build_flight`` and the ``Flight`` it returns.

The pieces are picked here and nowhere else: the autopilot (given, else a MAVLink backend when
the mission names ``autopilot.connect``, else the in-process kinematic vehicle), the camera
(given, else the one ``camera.kind`` names: in simulation the orthomosaic camera over the world,
posed by the vehicle or by the autopilot's telemetry), and, where there is a simulated world, the
figures against its truth (``sim.truth.TruthEvaluator``) and the oracle baseline (``sim.oracle``).
A real flight over an ``area:`` has no world and no truth: its summary has no truth figures.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agent.app.autopilot import mission_autopilot
from agent.app.camera import mission_camera
from agent.area import MissionArea
from agent.autopilot.base import Autopilot
from agent.autopilot.inprocess import InProcessAutopilot
from agent.autopilot.mavlink import MavlinkOptions
from agent.camera.frame import Camera
from agent.config import ConfigError, MissionConfig
from agent.failsafe import MissionEvent
from agent.journal import Journal
from agent.mapping.threads import compute_threads
from agent.memory_estimate import map_budget_bytes
from agent.metrics import Evaluator, StepMetrics
from agent.mission.driver import MissionDriver, MissionResult
from agent.mission.resume import Resumed
from agent.mission.settings import FlightSettings
from agent.planning.baselines import ORACLE_NEEDS_SIMULATOR, ORACLE_NEEDS_TRUTH, WaypointSource
from agent.signals import EndRequest
from sim.camera import SimulatedCamera
from sim.oracle import oracle_waypoints
from sim.prescription import ZoneRule
from sim.truth import TruthEvaluator
from sim.vehicle import KinematicVehicle
from sim.world import TelemetryCamera, World, camera_resolution_px, mission_ground, no_world_error


@dataclass
class Flight:
    """What one mission flies with: ``autopilot`` and ``camera`` over ``area``; in simulation the
    ``world`` under it, the ``evaluator`` of the truth's figures and, for the oracle baseline, its
    ``waypoints``; ``vehicle`` is the in-process simulator's kinematic vehicle (None over MAVLink);
    ``settings`` the mission's frozen settings over the area. ``fly`` flies it once."""

    mission: MissionConfig
    area: MissionArea
    settings: FlightSettings
    autopilot: Autopilot
    camera: Camera
    world: World | None = None
    vehicle: KinematicVehicle | None = None
    evaluator: Evaluator | None = None
    waypoints: WaypointSource | None = None

    async def fly(
        self,
        *,
        journal: Journal | None = None,
        on_step: Callable[[StepMetrics], None] | None = None,
        on_event: Callable[[MissionEvent], None] | None = None,
        resumed: Resumed | None = None,
        ending: EndRequest | None = None,
        on_connected: Callable[[], None] | None = None,
    ) -> MissionResult:
        """Fly the mission once and return its result: each step and failsafe event journaled
        and heard as it happens; ``resumed`` continues the map (and the journal's flights) of
        earlier flights; ``ending`` (set by a signal) ends it early, with the return and the
        summary as any end has. The map's compute runs under ``compute_threads`` (BLAS in one
        thread, grid passes over the cores)."""
        with compute_threads():
            return await MissionDriver(
                self.mission,
                autopilot=self.autopilot,
                camera=self.camera,
                area=self.area,
                evaluator=self.evaluator,
                waypoints=self.waypoints,
                journal=journal,
                on_step=on_step,
                on_event=on_event,
                resumed=resumed,
                ending=ending,
                settings=self.settings,
                on_connected=on_connected,
            ).run()


def build_flight(
    mission: MissionConfig,
    *,
    area: MissionArea | None = None,
    world: World | None = None,
    autopilot: Autopilot | None = None,
    camera: Camera | None = None,
    options: MavlinkOptions | None = None,
    on_status: Callable[[str], None] | None = None,
) -> Flight:
    """The flight of ``mission``.

    ``world`` (with its area) or ``area`` alone (a real flight's, no world) is what the checks
    before take-off found (``agent.app.ground.preflight``); neither: the mission's own, built here.
    ``autopilot`` (unconnected) replaces the one the mission names: the MAVLink backend of
    ``autopilot.connect`` (with ``options`` over the defaults of its waits and ``on_status``
    hearing its progress), else the in-process kinematic vehicle at the start point, which needs a
    world. ``camera`` replaces the one ``camera.kind`` names. ``ConfigError`` for what cannot fly:
    the simulator or its camera with no world, the oracle without the simulator's truth, a bad
    representation section."""
    if world is not None:
        area = world.area
    elif area is None:
        area, world = mission_ground(mission)
    shape_px, gsd_m = (world.field.labels.shape, world.field.gsd_m) if world is not None else (None, None)
    budget = map_budget_bytes(mission, area, shape_px, gsd_m)  # None without gp.max_memory_mb
    settings = FlightSettings.from_mission(mission, area, map_budget_bytes=budget)
    vehicle = None
    sim_camera: Camera | None = None
    if autopilot is None and mission.autopilot.connect is None:
        if world is None:
            raise no_world_error("the built-in simulator")
        vehicle = KinematicVehicle(
            start_xy_m=area.start_m, speed_m_s=mission.vehicle.speed_m_s, climb_m_s=mission.vehicle.climb_m_s
        )
        autopilot = InProcessAutopilot(vehicle)
        v = vehicle
        sim_camera = SimulatedCamera(
            world.field,
            lambda: (v.x_m, v.y_m, v.alt_m, v.time_s),
            fov_deg=mission.camera.fov_deg,
            resolution_px=camera_resolution_px(mission, world.field),
        )
    else:
        if autopilot is None:
            autopilot = mission_autopilot(mission, area, options=options, on_status=on_status)
        if world is not None:  # the simulated camera over the world, posed by the autopilot's telemetry
            sim_camera = TelemetryCamera(
                world.field,
                autopilot,
                fov_deg=mission.camera.fov_deg,
                resolution_px=camera_resolution_px(mission, world.field),
            )
    if camera is None:
        camera = mission_camera(mission, sim_camera, autopilot)
    waypoints = None
    if mission.planner.kind == "oracle":
        if mission.autopilot.connect is not None:
            raise ConfigError([ORACLE_NEEDS_SIMULATOR])
        if world is None:
            raise ConfigError([ORACLE_NEEDS_TRUTH])
        waypoints = oracle_waypoints(mission, area, world.truth)
    evaluator = None
    if world is not None:
        ex = mission.export
        evaluator = TruthEvaluator(
            world.truth,
            area.grid,
            detect_alt_m=mission.detect_alt_m,
            cells=area.field_mask,
            zones=ZoneRule(
                treat_above=ex.treat_above,
                buffer_m=ex.buffer_m,
                min_area_m2=ex.min_zone_area_m2,
                treat_share=ex.treat_share,
                from_frames=ex.zones_from_frames,
            ),
        )
    return Flight(mission, area, settings, autopilot, camera, world, vehicle, evaluator, waypoints)


def desk_flight(mission: MissionConfig, *, area: MissionArea, world: World | None) -> Flight:
    """The flight as ``validate`` builds it at a desk: nothing connects, the in-process vehicle
    stands at the start point and poses the camera (its folder and its model are built)."""
    vehicle = KinematicVehicle(start_xy_m=area.start_m)
    flight = build_flight(mission, area=area, world=world, autopilot=InProcessAutopilot(vehicle))
    flight.vehicle = vehicle
    return flight
