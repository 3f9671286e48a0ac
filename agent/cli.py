"""``weedmap-agent``: fly a mission, check a mission file, run the MAVLink simulator.

This is the composition root: it reads the mission, builds the world it flies in (the built-in
simulator unless a MAVLink autopilot is named with ``--connect`` or ``autopilot.connect``), runs
the loop and writes the run directory.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from agent.autopilot.base import AutopilotError, FieldElsewhereError
from agent.camera.frame import footprint_side_m
from agent.config import ConfigError, MissionConfig, load_mission
from agent.extras import MissingExtraError, missing, require
from agent.outdir import refuse_links

if TYPE_CHECKING:
    from agent.area import MissionArea
    from agent.autopilot.base import Autopilot
    from agent.autopilot.mavlink import MavlinkOptions
    from agent.camera.frame import Camera
    from agent.geo import AtHome, GeoFrame
    from agent.preflight import FlightFigures
    from sim.world import World

console = Console(stderr=True, soft_wrap=True)  # a message stays one line, whatever the terminal

EXIT_INCOMPLETE = 4  # the mission was flown to its end, but the run directory misses what the disk refused


def _load(path: str | None) -> MissionConfig:
    return load_mission(Path(path) if path else None)


def placement(mission: MissionConfig, area: MissionArea) -> GeoFrame | AtHome:
    """Where the mission's field is on Earth: at the vehicle's home (the start point is home) or
    with field (0, 0) at ``autopilot.origin``."""
    from agent.geo import AtHome, GeoFrame

    a = mission.autopilot
    if area.geo is not None:  # a boundary in WGS84 is where it is
        return area.geo
    if a.placement == "origin":
        assert a.origin is not None
        return GeoFrame(a.origin.lat_deg, a.origin.lon_deg, a.origin.alt_m, a.heading_deg)
    return AtHome(area.start_m, a.heading_deg)


NEIGHBOURHOOD_SLACK_M = 200.0  # beyond the fence, positions are believed up to this far (an RTL climbs, drifts)


def mission_options(mission: MissionConfig, area: MissionArea, options: MavlinkOptions | None = None) -> MavlinkOptions:
    """The MAVLink backend's options for ``mission``: ``options`` (default: the defaults of the
    waits) with the mission's ids, pin, speed, end action, heartbeat timeout, and the field's
    neighbourhood (positions farther than the fence plus ``NEIGHBOURHOOD_SLACK_M`` are dropped)."""
    import math

    from agent.autopilot.mavlink import MavlinkOptions
    from agent.failsafe import mission_fence

    a = mission.autopilot
    fence = mission_fence(mission, area)
    cx, cy = area.start_m
    reach_m = max(math.dist((cx, cy), v) for v in fence.polygon_xy_m) + fence.margin_m + NEIGHBOURHOOD_SLACK_M
    return dataclasses.replace(
        options if options is not None else MavlinkOptions(),
        system_id=a.system_id,
        component_id=a.component_id,
        target_system=a.target_system,
        target_component=a.target_component,
        speed_m_s=mission.vehicle.speed_m_s,
        finish=a.end_action,
        heartbeat_timeout_s=mission.failsafe.heartbeat_timeout_s,
        neighbourhood_m=(float(cx), float(cy), float(reach_m)),
    )


def mission_autopilot(
    mission: MissionConfig,
    area: MissionArea,
    *,
    options: MavlinkOptions | None = None,
    on_status: Callable[[str], None] | None = None,
) -> Autopilot:
    """The (unconnected) MAVLink backend the mission's ``autopilot`` section names; ``options``
    overrides the defaults of the waits (``mission_options``: the section's ids, speed, end
    action and heartbeat timeout always apply). The geofence is the loop's, not the backend's:
    one check, in one place."""
    from agent.autopilot.connect_string import open_autopilot

    a = mission.autopilot
    if a.connect is None:
        raise ConfigError(["autopilot.connect: no connection string (give one, or --connect)"])
    opts = mission_options(mission, area, options)
    return open_autopilot(
        a.connect,
        placement=placement(mission, area),
        backend=a.backend,
        signing_key_file=a.signing_key_file,
        options=opts,
        on_status=on_status,
    )


def mission_camera(mission: MissionConfig, camera: Camera | None, autopilot: Autopilot) -> Camera:
    """The camera ``camera.kind`` names (``simulated``: ``camera``, the simulator's; a real one
    posed by ``autopilot``'s telemetry), with the mission's segmentation applied at capture
    (``labels``: none, the frames are folded by their colours). A camera folder that is not
    there or a model that cannot be loaded is a ``ConfigError``."""
    from agent.camera.adapters import real_camera
    from agent.camera.onnx_seg import SegmentationModelError
    from agent.camera.segmenters import SegmentedCamera, make_segmenter

    c = mission.camera
    if c.kind == "folder" and c.folder is not None and not c.folder.is_dir():
        raise ConfigError([f"camera.folder: {c.folder} is not a directory (the camera writes its images there)"])
    if c.kind == "mavlink" and c.mavlink is not None:
        from agent.autopilot.endpoint import EndpointError, parse_endpoint

        try:
            parse_endpoint(c.mavlink.connect)
        except EndpointError as exc:
            raise ConfigError([f"camera.mavlink.connect: {exc}"]) from None
    if c.kind != "simulated":
        camera = real_camera(c, autopilot)
    if camera is None:
        from sim.world import no_world_error

        raise no_world_error("camera.kind 'simulated'")
    if mission.camera.segmentation == "labels":
        return camera
    from agent.preflight import check_segmentation

    try:
        segmenter = make_segmenter(mission.camera)
    except SegmentationModelError as exc:
        raise ConfigError([f"camera.onnx: {exc}"]) from None
    check_segmentation(mission, segmenter)  # the one model the flight runs, on a frame of the camera's size
    return SegmentedCamera(camera, segmenter)


def _with_connection(mission: MissionConfig, args: argparse.Namespace) -> MissionConfig:
    """The mission with ``--connect`` / ``--backend`` folded into its ``autopilot`` section.

    Refused (``ConfigError``) before anything connects: a bad connection string, and the oracle
    baseline over MAVLink (it needs the simulator's ground truth)."""
    from agent.autopilot.endpoint import EndpointError, parse_endpoint
    from agent.planning.oracle import ORACLE_NEEDS_SIMULATOR

    update = {}
    if getattr(args, "connect", None):
        update["connect"] = args.connect
    if getattr(args, "backend", None):
        update["backend"] = args.backend
    if update:
        mission = mission.model_copy(update={"autopilot": mission.autopilot.model_copy(update=update)})
    if mission.autopilot.connect is not None:
        problems = []
        try:
            parse_endpoint(mission.autopilot.connect)
        except EndpointError as exc:
            problems.append(f"autopilot.connect: {exc}")
        if mission.planner.kind == "oracle":
            problems.append(ORACLE_NEEDS_SIMULATOR)
        if problems:
            raise ConfigError(problems)
    return mission


def preflight(
    mission: MissionConfig, *, output_dir: Path, create: bool
) -> tuple[MissionArea, World | None, FlightFigures]:
    """Every check ``run`` makes before take-off (``agent.preflight``): the area and the world
    under it (none for a real flight over an ``area:``), the signing key, every representation
    block, the fence, the memory and the output directory (``create``: made and written to, else
    only looked at). ``ConfigError`` names what is wrong."""
    from agent.preflight import (
        check_image_field,
        check_output_dir,
        check_representations,
        check_signing_key,
        flight_figures,
    )
    from sim.world import load_field, mission_ground

    check_signing_key(mission)
    check_representations(mission)
    check_image_field(mission)
    if mission.area is None:
        field = load_field(mission)
        for warning in field.warnings:  # before the checks that a wrong mask can fail
            console.print(f"[yellow]warning[/yellow] field: {escape(warning)}")
        area, world = mission_ground(mission, field)
    else:
        area, world = mission_ground(mission)
        geometry = area.geometry
        for warning in (geometry.warnings if geometry is not None else ()) + (
            world.field.warnings if world is not None else ()
        ):
            console.print(f"[yellow]warning[/yellow] {escape(warning)}")
    if world is None:
        figures = flight_figures(mission, area, None, None)
    else:
        figures = flight_figures(mission, area, world.field.labels.shape, world.field.gsd_m)
    for warning in figures.warnings:
        console.print(f"[yellow]warning[/yellow] failsafe: {escape(warning)}")
    check_output_dir(output_dir, figures.run_dir_bytes, create=create)
    return area, world, figures


def cmd_validate(args: argparse.Namespace) -> int:
    mission = _with_connection(_load(args.mission), args)
    a, world, f = preflight(mission, output_dir=mission.output_dir, create=False)
    from agent.preflight import straight_return_crossing_pct
    from sim.world import simulated_flight

    if world is not None:
        sim_flight = simulated_flight(mission, world)
        camera = mission_camera(mission, sim_flight.camera, sim_flight.autopilot)  # the camera's folder, the model
    else:
        from agent.autopilot.inprocess import InProcessAutopilot
        from sim.vehicle import KinematicVehicle

        # the camera is built (its folder, its model), posed by a vehicle that never flies
        camera = mission_camera(mission, None, InProcessAutopilot(KinematicVehicle(start_xy_m=a.start_m)))
    if mission.camera.kind != "simulated":  # a real camera is probed as run will: said, not refused, at a desk
        try:
            _camera_ready(camera)
        except ConfigError as exc:
            console.print(
                f"[yellow]warning[/yellow] {escape(exc.problems[0])}: run refuses to fly until the camera answers"
            )
        finally:
            close = getattr(camera, "close", None)
            if close is not None:
                close()
    console.print(
        f"[green]ok[/green] {escape(args.mission or 'default mission')}: field {a.width_m:.1f} x {a.height_m:.1f} m, "
        f"{int(a.field_mask.sum())} of {a.grid.size} grid cells in the field, start at "
        f"({a.start_m[0]:.1f}, {a.start_m[1]:.1f}) m, planner {mission.planner.kind}, "
        f"budget {mission.budget_s:.0f} s ({mission.accounting})"
        + (
            f", autopilot {escape(mission.autopilot.connect)} ({mission.autopilot.backend})"
            if mission.autopilot.connect
            else ""
        )
    )
    top_m = max(mission.vehicle.levels_m)
    pixels = (
        f"({f.field_px[0]} x {f.field_px[1]} px)" if world is not None else "(no world under it: a real flight's area)"
    )
    window = f" ({f.window_px} px a side from {top_m:g} m)" if world is not None else ""
    console.print(
        f"  field area {f.field_area_m2:.0f} m² {pixels}; footprint "
        f"{f.footprint_side_m:.2f} m at {mission.vehicle.inspect_alt_m:g} m{window}\n"
        f"  lawnmower sweep {f.lawnmower_s:.0f} s ({f.lawnmower_frames} frames at {mission.vehicle.speed_m_s:g} m/s) "
        f"against a budget of {mission.budget_s:.0f} s; the fence admits {f.fence_field_pct:.0f} % of the field\n"
        f"  memory about {f.memory_bytes / 2**20:.0f} MiB; run directory about {f.run_dir_bytes / 2**20:.1f} MiB"
    )
    batteries = max(1, math.ceil(f.lawnmower_s / mission.budget_s))
    g = a.geometry
    if g is not None:
        console.print(
            f"  area {g.area_ha:.3f} ha to map ({g.outline_m.area / 10_000:.3f} ha within the boundary, "
            f"{len(g.exclusions_m)} no-fly zone(s) with their margins); {escape(g.x_axis)}; a full coverage at "
            f"{mission.vehicle.inspect_alt_m:g} m takes {f.lawnmower_frames} frames and {f.lawnmower_s:.0f} s: "
            f"{batteries} battery(ies) of {mission.budget_s:.0f} s"
        )
        crossing = straight_return_crossing_pct(mission, a)
        if crossing > 0:
            console.print(
                f"[yellow]warning[/yellow] from {crossing:.0f} % of the area a straight return to launch crosses a "
                "no-fly zone: the agent flies around it before it commands RTL, the autopilot's own failsafe RTL "
                "does not (raise RTL_ALT / RTL_RETURN_ALT above the obstacle, or take off where home is in sight)"
            )
    else:
        console.print(f"  a full coverage takes {batteries} battery(ies) of {mission.budget_s:.0f} s")
    if g is not None and args.mission:
        figure = _plan_figure(mission, a, Path(args.mission))
        if figure is not None:
            console.print(f"  plan: {escape(str(figure))}")
    return 0


def _plan_figure(mission: MissionConfig, area: MissionArea, mission_path: Path) -> Path | None:
    """``<mission>-plan.png`` beside the mission: the area, its zones, the fence, the lawnmower;
    a folder that cannot be written is said, not an error."""
    import numpy as np

    from agent.failsafe import mission_fence
    from agent.planning.lawnmower import area_lawnmower_waypoints
    from agent.plots import plot_area_plan

    g = area.geometry
    assert g is not None
    side_m = footprint_side_m(mission.vehicle.inspect_alt_m, mission.camera.fov_deg)
    margin_m = mission.failsafe.geofence_margin_m
    lanes = area_lawnmower_waypoints(
        area, footprint_side_m=side_m, overlap=mission.planner.lawnmower.overlap, flyable_margin_m=margin_m
    )
    frames = len(lanes)
    if len(lanes) > 1:  # the route as flown: each transition around the no-fly zones
        from agent.planning.detour import NoPathError

        free = g.free_space(margin_m)
        legs = [lanes[:1]]
        for a_m, b_m in zip(lanes[:-1], lanes[1:]):
            try:
                legs.append(free.path(a_m, b_m)[1:])
            except NoPathError:
                legs.append(b_m[None, :])
        lanes = np.concatenate(legs)
    path = mission_path.with_name(f"{mission_path.stem}-plan.png")
    title = f"{mission.name}: {g.area_ha:.3f} ha to map, {frames} lawnmower frames; {g.x_axis}"
    try:
        plot_area_plan(
            g.outline_m, g.exclusions_m, mission_fence(mission, area).flyable_region(), lanes, area.start_m, path,
            title=title,
        )  # fmt: skip
    except OSError as exc:
        console.print(f"[yellow]warning[/yellow] the plan's figure could not be written to {path}: {exc.strerror}")
        return None
    return path


def _summary_table(summary: dict) -> Table:
    table = Table(title="mission summary", show_header=False)
    fmt = lambda v, unit="": "n/a" if v is None else f"{v:.2f}{unit}"  # noqa: E731
    flights = summary.get("flights", [])
    if len(flights) > 1:
        table.add_row("flight", f"{summary['flight']} of {len(flights)} in this run directory")
    table.add_row("stopped because", summary["stop_reason"])
    table.add_row("steps / observations", f"{summary['steps']} / {summary['observations']}")
    table.add_row(
        "budget used",
        f"{summary['budget_used_s']:.0f} of {summary['budget_s']:.0f} s ({summary['budget_left_s']:.0f} s left)",
    )
    table.add_row("compute charged", fmt(summary["compute_share_of_budget_pct"], " % of budget"))
    table.add_row("distance flown", fmt(summary["distance_m"], " m"))
    if "weed_coverage_pct" in summary:  # figures against the simulator's ground truth
        table.add_row("weed coverage", fmt(summary["weed_coverage_pct"], " %"))
        table.add_row("map coverage", fmt(summary["map_coverage_pct"], " %"))
        table.add_row("RMSE", fmt(summary["rmse"]))
    if "area_seen_pct" in summary:
        table.add_row(
            "area seen",
            f"{summary['area_seen_pct']:.1f} % of {summary['area_m2']:.0f} m²; the map expects "
            f"{summary['expected_weed_m2']:.1f} m² of weed",
        )
    table.add_row("mean posterior variance", fmt(summary["mean_variance"]))
    table.add_row("wall time", fmt(summary["wall_s"], " s"))
    t = summary.get("telemetry") or {}
    if t:
        table.add_row(
            "telemetry kept out",
            f"{t['implausible_dropped']} implausible, {t['foreign_messages']} foreign, "
            f"{t['mode_flaps_debounced']} mode flaps",
        )
    events = summary.get("events") or {}
    if events:
        table.add_row("failsafe events", ", ".join(f"{k} x{n}" for k, n in sorted(events.items())))
    return table


def cmd_run(args: argparse.Namespace) -> int:
    from agent.area import area_preview
    from agent.journal import Journal, JournalError, read_journal
    from agent.mission.driver import MissionResult, fly_mission
    from agent.mission.resume import load_run
    from agent.preflight import check_output_dir
    from agent.report import all_flights, failed_summary, summarize, write_outputs
    from agent.signals import EndRequest, deferred_signals, ending_on_signals
    from sim.world import autopilot_flight, field_preview, no_world_error, simulated_flight

    run_dir = _run_dir(args)
    if args.resume and args.mission:
        raise ConfigError(
            [
                "--resume flies the mission of RUN_DIR (its mission.yaml); to fly another mission file "
                "as the next flight, use MISSION.yaml --continue RUN_DIR"
            ]
        )
    mission = _with_connection(_load(str(run_dir / "mission.yaml") if args.resume and run_dir else args.mission), args)
    if args.output_dir:
        mission = mission.model_copy(update={"output_dir": Path(args.output_dir).resolve()})
    output_dir = run_dir if run_dir is not None else mission.output_dir
    area, world, figures = preflight(mission, output_dir=output_dir, create=False)
    autopilot: Autopilot
    sim_camera: Camera | None = None
    if mission.autopilot.connect is not None:

        def on_status(text: str) -> None:
            console.print(f"[cyan]autopilot[/cyan] {escape(text)}")

        autopilot = mission_autopilot(mission, area, on_status=on_status)
        if world is not None:
            sim_camera = autopilot_flight(mission, world, autopilot).camera
        console.print(f"flying over MAVLink ({mission.autopilot.backend}) on {escape(mission.autopilot.connect)}")
    else:
        if world is None:
            raise no_world_error("the built-in simulator")
        flight = simulated_flight(mission, world)
        autopilot, sim_camera = flight.autopilot, flight.camera
    camera = mission_camera(mission, sim_camera, autopilot)
    _camera_ready(camera)
    check_output_dir(output_dir, figures.run_dir_bytes, create=True)  # made only once the camera is there
    resumed = None
    if run_dir is not None:
        try:
            resumed = load_run(run_dir, mission, area)
        except JournalError as exc:
            console.print(f"[red]error[/red] {escape(str(exc))}")
            return 2
        if resumed.journal.torn:
            console.print("[yellow]warning[/yellow] the log's last line was cut short (a crash mid-write): left out")
        journal = Journal.reopen(run_dir)
        (run_dir / f"mission-flight{resumed.flight}.yaml").write_text(mission.to_yaml(), encoding="utf-8")
        console.print(
            f"flight {resumed.flight} of {escape(str(run_dir))}: {resumed.map.frames} frames, "
            f"{resumed.map.gp.n} observations from earlier flights"
        )
    else:
        journal = Journal.create(mission.output_dir, name=mission.name)
        journal.write_mission(mission.to_yaml())
        if area.geometry is not None:  # the boundary and the no-fly zones, for the run's GIS products
            from agent.export.area_record import AreaRecord, write_area_record

            outline, zones = area.geometry.rings_m()
            write_area_record(journal.path, AreaRecord(outline, zones, area.geometry.x_axis))
    console.print(f"run directory: {escape(str(journal.path))}")
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
        TextColumn("weed {task.fields[weed]}"),
        TimeElapsedColumn(),
        console=console,
        disable=args.quiet,
    )
    task = progress.add_task("budget", total=mission.budget_s, weed="-")

    def on_step(m) -> None:
        weed = "-" if m.weed_coverage_pct is None else f"{m.weed_coverage_pct:5.1f} %"
        progress.update(task, completed=min(m.budget_used_s, mission.budget_s), weed=weed)

    def on_event(event) -> None:
        console.print(f"[yellow]{escape(event.kind)}[/yellow] at {event.time_s:.0f} s: {escape(event.message)}")

    ending = EndRequest()

    async def fly() -> MissionResult:
        # SIGTERM and SIGINT end the mission as its own end does (agent.signals), not the process
        with ending_on_signals(ending):
            return await fly_mission(
                mission,
                autopilot=autopilot,
                camera=camera,
                area=area,
                truth=world.truth if world is not None else None,
                journal=journal,
                on_step=on_step,
                on_event=on_event,
                resumed=resumed,
                ending=ending,
            )

    try:
        with progress:
            result = asyncio.run(fly())
    except (AutopilotError, BaseExceptionGroup) as exc:  # the summary is written whatever ended the flight
        journal.close()
        try:
            journal.write_summary(failed_summary(exc, mission.budget_s, read_journal(journal.path)))
            console.print(f"wrote {escape(str(journal.path / 'summary.json'))} (the flight ended in an error)")
        except OSError as disk:  # a full disk: the flight's own error still reaches the operator
            console.print(
                f"[red]error[/red] {escape(str(journal.path))}: the summary could not be written "
                f"({escape(disk.strerror or str(disk))})"
            )
        raise
    finally:
        journal.close()
        close_camera = getattr(camera, "close", None)
        if close_camera is not None:
            close_camera()
    with deferred_signals(ending):  # the run directory is finished before a signal takes effect
        contents = read_journal(journal.path)
        summary = summarize(result, mission.budget_s, contents, area=area)
        lost = journal.lost
        if lost is not None:
            summary["journal_lost"] = {"error": lost.error, "lines_kept": lost.lines_kept, "not_written": lost.by_kind}
        written = True
        try:
            write_outputs(
                journal,
                all_flights(result, contents),
                area,
                summary,
                background_rgb=field_preview(world.field) if world is not None else area_preview(area),
                footprint_m=footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg),
                name=mission.name,
            )
            _write_georef(journal.path, mission, area, autopilot)
            _export(journal.path, after_flight=True)
        except OSError as exc:
            written = False
            console.print(
                f"[red]error[/red] {escape(str(journal.path))}: the summary, maps and plots could not all be written "
                f"({escape(exc.strerror or str(exc))}); the summary is printed below"
            )
    Console().print(_summary_table(summary))
    if lost is not None:
        console.print(f"[red]error[/red] {escape(str(journal.path))}: {escape(lost.describe())}")
    if lost is not None or not written:
        return EXIT_INCOMPLETE
    console.print(f"wrote {escape(str(journal.path))}")
    code = ending.exit_code
    if code is not None:
        console.print(f"ended by {ending.reason}: {escape(result.stop_reason)}; summary written")
        return code
    return 0


def _camera_ready(camera: Camera) -> None:
    """A real camera is there before anything flies (opened, a first frame, a heartbeat);
    ``ConfigError`` saying why not."""
    from agent.camera.frame import FrameError

    ready = getattr(camera, "ready", None)
    if ready is None:
        return
    try:
        asyncio.run(ready())
    except FrameError as exc:
        raise ConfigError([f"camera: {exc}"], source="run") from None


def _write_georef(run_dir: Path, mission: MissionConfig, area: MissionArea, autopilot: object) -> None:
    """``georef.json``: where the run's field lay on Earth (the autopilot's resolved placement over
    MAVLink, else the mission's origin, else the default home of a simulated run)."""
    from agent.export.placement import mission_geoframe, write_georef
    from agent.geo import GeoFrame

    geo = getattr(autopilot, "geo", None)
    if area.geo is not None:
        write_georef(run_dir, area.geo, "the area's boundary")
    elif isinstance(geo, GeoFrame):
        source = "autopilot.origin" if mission.autopilot.placement == "origin" else "the vehicle's home"
        write_georef(run_dir, geo, source)
    else:
        write_georef(run_dir, *mission_geoframe(mission, area.start_m))


def _export(run_dir: Path, *, after_flight: bool = False) -> int:
    """The run's GIS products; a failure is reported and leaves the run directory as it was. After a
    flight, an install without the ``gis`` extra skips them with a line saying how to get them."""
    from rich.markup import escape

    absent = missing("gis")
    if absent and after_flight:
        console.print(
            escape(
                f"GIS export skipped: {', '.join(absent)} not installed (pip install 'weedmap-agent[gis]', "
                f"then weedmap-agent export {run_dir})"
            )
        )
        return 0
    for module in absent:
        require(module, "the GIS export")
    from agent.export.run import ExportError, export_run

    try:
        done = export_run(run_dir)
    except (ExportError, ValueError, OSError) as exc:
        console.print(f"[red]export failed[/red] {escape(str(exc))}")
        return 2
    console.print(
        f"GIS export: {len(done.zones)} treatment zone(s), {sum(z.area_m2 for z in done.zones):.1f} m², "
        f"EPSG:{done.crs_epsg}, field placed by {done.geo_source}"
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir).resolve()
    if not (run_dir / "mission.yaml").is_file():
        raise ConfigError([f"{args.run_dir} is not a run directory (it needs mission.yaml)"], source="export")
    refuse_links(run_dir, source="export")
    rc = _export(run_dir)
    if rc == 0:
        console.print(f"wrote the GIS products into {run_dir}")
    return rc


def _run_dir(args: argparse.Namespace) -> Path | None:
    """The run directory a ``--resume`` or ``--continue`` flies on in (None: a new run)."""
    if args.resume and args.continue_dir:
        raise ConfigError(["give --resume RUN_DIR or --continue RUN_DIR, not both"])
    given = args.resume or args.continue_dir
    if given is None:
        return None
    run_dir = Path(given).resolve()
    if not (run_dir / "log.jsonl").is_file() or not (run_dir / "mission.yaml").is_file():
        raise ConfigError([f"{given} is not a run directory (it needs mission.yaml and log.jsonl)"], source="run")
    refuse_links(run_dir, source="run")
    return run_dir


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected LAT,LON,ALT (degrees, degrees, metres AMSL), got {text!r}"
        ) from None
    if not (-90 < lat < 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"latitude must be in (-90, 90) and longitude in [-180, 180], got {text!r}")
    if not -500.0 <= alt <= 9000.0:  # NaN fails this too
        raise argparse.ArgumentTypeError(f"altitude must be a finite number in [-500, 9000] m AMSL, got {text!r}")
    return lat, lon, alt


MAX_SPEEDUP = 100.0  # a vehicle clock this many times the wall clock (SITL itself is run at up to 10)


def _speedup(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= MAX_SPEEDUP:  # NaN fails this too
        raise argparse.ArgumentTypeError(f"expected a number in (0, {MAX_SPEEDUP:g}], got {text!r}")
    return value


def cmd_sim(args: argparse.Namespace) -> int:
    from agent.autopilot.endpoint import EndpointError, parse_endpoint
    from agent.geo import GeoFrame
    from sim.mavlink_vehicle import serve
    from sim.world import mission_ground

    listen = args.listen or ["udpout:127.0.0.1:14550"]
    try:
        for url in listen:
            parse_endpoint(url)
    except EndpointError as exc:
        raise ConfigError([f"--listen: {exc}"]) from None
    lat, lon, alt = args.home if args.home else (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's CMAC
    where = "--home" if args.home else "ArduPilot SITL's default home"
    if args.field:
        mission = _load(args.field)
        area, _ = mission_ground(mission)
        if area.geo is not None:  # boot at the take-off point of the mission's boundary
            lat, lon = (float(v) for v in area.geo.field_to_wgs84(*area.start_m))
            alt, where = area.geo.alt_m, f"the take-off point of {args.field}"
        elif mission.autopilot.placement == "origin":  # boot at the mission's start point on Earth
            o = mission.autopilot.origin
            assert o is not None
            geo = GeoFrame(o.lat_deg, o.lon_deg, o.alt_m, mission.autopilot.heading_deg)
            lat, lon = (float(v) for v in geo.field_to_wgs84(*area.start_m))
            alt, where = o.alt_m, f"the start point of {args.field}"
    console.print(
        f"MAVLink simulator ({args.flavour} conventions) on {', '.join(listen)} at x{args.speedup:g}, home "
        f"{lat:.7f}, {lon:.7f}, {alt:.1f} m AMSL ({where}); Ctrl-C to stop"
    )
    try:
        asyncio.run(
            serve(
                listen, speedup=args.speedup, home_lat_deg=lat, home_lon_deg=lon, home_alt_m=alt, flavour=args.flavour
            )
        )
    except KeyboardInterrupt:
        console.print("simulator stopped")
    except OSError as exc:  # a port in use, a host that does not resolve
        raise ConfigError(
            [f"--listen {', '.join(listen)}: cannot open it ({exc.strerror or exc})"], source="sim"
        ) from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="weedmap-agent", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly a mission (the default mission if no file is given)")
    run.add_argument("mission", nargs="?", help="mission YAML file")
    run.add_argument("--output-dir", help="where run directories go (overrides output_dir)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--connect",
        metavar="URL",
        help="fly a MAVLink autopilot: udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
        "serial:/dev/ttyACM0:921600 (overrides autopilot.connect)",
    )
    run.add_argument("--backend", choices=["pymavlink", "mavsdk"], help="MAVLink backend (overrides autopilot.backend)")
    run.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue a run that stopped (a crash): its mission and its map, as a new flight with a new budget",
    )
    run.add_argument(
        "--continue",
        dest="continue_dir",
        metavar="RUN_DIR",
        help="fly the mission as the next flight of RUN_DIR (the next battery), on the map its flights made",
    )
    run.set_defaults(func=cmd_run)
    val = sub.add_parser("validate", help="check a mission file without flying")
    val.add_argument("mission", help="mission YAML file")
    val.add_argument("--connect", metavar="URL", help="check this connection string too (overrides autopilot.connect)")
    val.add_argument("--backend", choices=["pymavlink", "mavsdk"], help="MAVLink backend (overrides autopilot.backend)")
    val.set_defaults(func=cmd_validate)
    sim = sub.add_parser(
        "sim", help="run the MAVLink simulator (the kinematic vehicle behind a MAVLink endpoint) until Ctrl-C"
    )
    sim.add_argument(
        "--listen",
        action="append",
        metavar="URL",
        help="endpoint to serve, repeatable (default udpout:127.0.0.1:14550, where the agent listens)",
    )
    sim.add_argument("--speedup", type=_speedup, default=1.0, help="vehicle clock / wall clock, (0, 100] (default 1)")
    sim.add_argument("--home", type=_home, metavar="LAT,LON,ALT", help="home position (default ArduPilot SITL's)")
    sim.add_argument(
        "--field",
        metavar="MISSION.yaml",
        help="boot at that mission's start point (when it places its field by origin)",
    )
    sim.add_argument(
        "--flavour", choices=["ardupilot", "px4"], default="ardupilot", help="autopilot conventions (default ardupilot)"
    )
    sim.set_defaults(func=cmd_sim)
    export = sub.add_parser(
        "export",
        help="write a run's GIS products: COG GeoTIFFs of the map, treatment zones (GeoJSON, Shapefile), "
        "the flight (GeoJSON, KML)",
    )
    export.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (mission.yaml, log.jsonl, maps.npz)")
    export.set_defaults(func=cmd_export)
    from agent.lab.cli import register as register_lab
    from sim.evaluation_cli import register

    register(sub)
    register_lab(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, MissingExtraError) as exc:
        console.print(f"[red]error[/red] {escape(str(exc))}")
        return 2
    except AutopilotError as exc:
        if isinstance(exc, FieldElsewhereError):  # the mission's field, not the autopilot, is wrong
            console.print(f"[red]error[/red] {escape(str(exc))}")
            return 2
        console.print(f"[red]autopilot error[/red] {escape(str(exc))}")
        return 3
    except BaseExceptionGroup as group:  # from the mission's task group
        leaves = _leaves(group)
        if not all(isinstance(e, AutopilotError) for e in leaves):
            raise
        for leaf in leaves:
            console.print(f"[red]autopilot error[/red] {escape(str(leaf))}")
        return 2 if all(isinstance(e, FieldElsewhereError) for e in leaves) else 3
    except KeyboardInterrupt:
        console.print("interrupted; the run directory keeps every step logged so far")
        return 130


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


if __name__ == "__main__":
    sys.exit(main())
