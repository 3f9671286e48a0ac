"""``weedmap-agent``: fly a mission, check a mission file, run the MAVLink simulator.

The command line over the composition root (``agent.app``): it reads the arguments, has the app
build and fly the mission (the built-in simulator unless a MAVLink autopilot is named with
``--connect`` or ``autopilot.connect``), shows the progress and the summary.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from agent.autopilot.base import AutopilotError, FieldElsewhereError
from agent.camera.frame import footprint_side_m
from agent.config import MAX_MEMORY_MB, ConfigError, MissionConfig, load_mission
from agent.extras import MissingExtraError, missing, require
from agent.metrics import GOOD_RECALL_PCT, GOOD_SPRAY_RATIO, is_good_prescription
from agent.outdir import refuse_links

if TYPE_CHECKING:
    from agent.area import MissionArea
    from agent.preflight import FlightFigures

console = Console(stderr=True, soft_wrap=True)  # a message stays one line, whatever the terminal

EXIT_INCOMPLETE = 4  # the mission was flown to its end, but the run directory misses what the disk refused


def _load(path: str | None) -> MissionConfig:
    return load_mission(Path(path) if path else None)


def _warn(text: str) -> None:
    console.print(f"[yellow]warning[/yellow] {escape(text)}")


def cmd_validate(args: argparse.Namespace) -> int:
    loaded = _load(args.mission)  # a file refused before the mapping stack is imported

    from agent.app.autopilot import with_connection
    from agent.app.camera import camera_ready
    from agent.app.flight import desk_flight
    from agent.app.ground import preflight
    from agent.app.run import with_memory_cap
    from agent.journal import JournalError, read_journal
    from agent.memory_estimate import EarlierFlights
    from agent.mission.resume import earlier_flights
    from agent.preflight import straight_return_crossing_pct

    mission = with_memory_cap(with_connection(loaded, connect=args.connect, backend=args.backend), args.max_memory)
    earlier = EarlierFlights()
    if args.continue_dir is not None:
        run_dir = _given_run_dir(args.continue_dir, source="validate")
        try:
            earlier = earlier_flights(read_journal(run_dir))
        except JournalError as exc:
            raise ConfigError([f"--continue: {exc}"], source="validate") from None
    ground = preflight(mission, output_dir=mission.output_dir, create=False, warn=_warn, earlier=earlier)
    a, world, f = ground.area, ground.world, ground.figures
    camera = desk_flight(mission, area=a, world=world).camera  # the camera's folder, the model
    if mission.camera.kind != "simulated":  # a real camera is probed as run will: said, not refused, at a desk
        try:
            camera_ready(camera)
        except ConfigError as exc:
            _warn(f"{exc.problems[0]}: run refuses to fly until the camera answers")
        finally:
            camera.close()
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
        f"  memory about {_memory(f, earlier.observations)}; run directory about {f.run_dir_bytes / 2**20:.1f} MiB"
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


def _memory(f: FlightFigures, earlier_n: int) -> str:
    """The memory estimate as ``validate`` says it: the whole, the map's peak, the cap."""
    text = f"{f.memory_bytes / 1e6:,.0f} MB"
    p = f.map_peak
    if p is not None:
        form = f"{p.inducing:,} inducing points" if p.inducing else "exact"
        loaded = f", {earlier_n:,} of them from earlier flights" if earlier_n else ""
        sparse = "" if p.sparse_from is None or p.inducing else f", sparse from {p.sparse_from:,}"
        text += f" (the map {p.bytes / 1e6:,.0f} MB at its {p.phase}, {p.n:,} observations{loaded}, {form}{sparse})"
    if f.max_memory_bytes is not None:
        text += f", within the cap of {f.max_memory_bytes / 1e6:,.0f} MB"
    return text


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


def _good_zones_out_of_reach(summary: dict) -> str | None:
    """What the summary says where no map's zones can be good on the field: a perfect map's
    zones spray more than a good prescription may to hold its share of the weed."""
    recall, best = summary.get("perfect_map_good_recall_pct"), summary.get("perfect_map_good_sprayed_pct")
    oracle = summary.get("oracle_sprayed_pct")
    if recall is None or best is None or oracle is None or is_good_prescription(recall, best, oracle):
        return None
    return (
        f"out of reach on this field: a perfect map's zones spray {best:.1f} % to hold {GOOD_RECALL_PCT:.0f} % "
        f"of the weed, and a good prescription sprays at most {GOOD_SPRAY_RATIO:g} x the truth's "
        f"{oracle:.1f} %"
    )


def _flapped(shown: list[str]) -> str:
    """`` (LOITER x7)``: the modes that flapped, by name, or nothing."""
    if not shown:
        return ""
    counts = Counter(shown)
    return " (" + ", ".join(f"{mode} x{n}" for mode, n in sorted(counts.items())) + ")"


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
    if summary.get("cell_rmse") is not None:
        table.add_row("RMSE on the grid's cells", f"{summary['cell_rmse']:.4f}")
    if summary.get("zone_recall_pct") is not None:
        truth = ""
        if summary.get("oracle_zone_recall_pct") is not None:
            truth = (
                f" (the truth's own zones: {summary['oracle_zone_recall_pct']:.1f} % of the weed, "
                f"{summary['oracle_sprayed_pct']:.1f} % sprayed)"
            )
        zones = f"{summary['zone_recall_pct']:.1f} % of the weed, {summary['sprayed_pct']:.1f} % of the field sprayed"
        table.add_row("treatment zones", zones + truth)
        out_of_reach = _good_zones_out_of_reach(summary)
        if out_of_reach:
            table.add_row("good zones", out_of_reach)
    if "area_seen_pct" in summary:
        table.add_row(
            "area seen",
            f"{summary['area_seen_pct']:.1f} % of {summary['area_m2']:.0f} m²; the map expects "
            f"{summary['expected_weed_m2']:.1f} m² of weed",
        )
    form = summary.get("map")
    if form is not None and form.get("form") == "sparse":
        apart = form["spacing_per_lengthscale"]
        spacing = "" if apart is None else f"{apart:.2f} ℓ apart"
        if apart is not None and apart > form["asked_spacing_per_lengthscale"] + 1e-9:
            spacing += (
                f", coarser than the {form['asked_spacing_per_lengthscale']:g} ℓ asked "
                f"(at most {form['max_inducing']:,} points)"
            )
        since = ""
        if form.get("sparse_reason") is not None:
            since = f", since {form['sparse_at_observations']:,} observations ({form['sparse_reason']})"
        table.add_row("map", f"sparse: {form['inducing_points']:,} inducing points {spacing}{since}")
    table.add_row("mean posterior variance", fmt(summary["mean_variance"]))
    table.add_row("wall time", fmt(summary["wall_s"], " s"))
    t = summary.get("telemetry") or {}
    if t:
        table.add_row(
            "telemetry kept out",
            f"{t['implausible_dropped']} implausible, {t['foreign_messages']} foreign, "
            f"{t['mode_flaps_debounced']} mode flaps{_flapped(t.get('mode_flaps_shown') or [])}",
        )
    events = summary.get("events") or {}
    if events:
        table.add_row("failsafe events", ", ".join(f"{k} x{n}" for k, n in sorted(events.items())))
    return table


def cmd_run(args: argparse.Namespace) -> int:
    from agent.app.heap import return_freed_memory

    return_freed_memory()  # resident memory follows what the map holds (agent.app.heap)

    run_dir = _run_dir(args)
    # the file read (and a bad one refused) before the mapping stack is imported
    loaded = None if args.resume else _load(args.mission)

    from agent.app.run import Say, fly_run, load_run_mission, open_run, write_run
    from agent.journal import JournalError
    from agent.signals import deferred_signals

    mission = load_run_mission(
        args.mission,
        run_dir=run_dir,
        resume=bool(args.resume),
        connect=args.connect,
        backend=args.backend,
        output_dir=args.output_dir,
        max_memory_mb=args.max_memory,
        loaded=loaded,
    )
    say = Say(
        info=lambda text: console.print(escape(text)),
        warn=_warn,
        error=lambda text: console.print(f"[red]error[/red] {escape(text)}"),
        autopilot=lambda text: console.print(f"[cyan]autopilot[/cyan] {escape(text)}"),
    )
    try:
        run = open_run(mission, run_dir=run_dir, say=say)
    except JournalError as exc:
        console.print(f"[red]error[/red] {escape(str(exc))}")
        return 2
    progress, on_step = _progress(mission.budget_s, quiet=args.quiet)

    def on_event(event) -> None:
        console.print(f"[yellow]{escape(event.kind)}[/yellow] at {event.time_s:.0f} s: {escape(event.message)}")

    with progress:
        result = fly_run(run, on_step=on_step, on_event=on_event, say=say)
    ending = run.ending
    with deferred_signals(ending):  # the run directory is finished before a signal takes effect
        written = write_run(run, result)
        if written.error is None:
            _export(run.journal.path, after_flight=True)
        else:
            console.print(
                f"[red]error[/red] {escape(str(run.journal.path))}: the summary, maps and plots could not all be "
                f"written ({escape(written.error.strerror or str(written.error))}); the summary is printed below"
            )
    Console().print(_summary_table(written.summary))
    if written.lost is not None:
        console.print(f"[red]error[/red] {escape(str(run.journal.path))}: {escape(written.lost.describe())}")
    if written.lost is not None or written.error is not None:
        return EXIT_INCOMPLETE
    console.print(f"wrote {escape(str(run.journal.path))}")
    code = ending.exit_code
    if code is not None:
        console.print(f"ended by {ending.reason}: {escape(result.stop_reason)}; summary written")
        return code
    return 0


def _progress(budget_s: float, *, quiet: bool):
    """The budget's progress bar and the step callback that moves it."""
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
        TextColumn("weed {task.fields[weed]}"),
        TimeElapsedColumn(),
        console=console,
        disable=quiet,
    )
    task = progress.add_task("budget", total=budget_s, weed="-")

    def on_step(m) -> None:
        weed = "-" if m.weed_coverage_pct is None else f"{m.weed_coverage_pct:5.1f} %"
        progress.update(task, completed=min(m.budget_used_s, budget_s), weed=weed)

    return progress, on_step


def _require_gis() -> None:
    """``MissingExtraError`` naming the ``gis`` extra when a library of it is not installed."""
    for module in missing("gis"):
        require(module, "the GIS export")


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
    _require_gis()
    from agent.export.run import ExportError, export_run

    try:
        done = export_run(run_dir)
    except (ExportError, ValueError, OSError) as exc:
        console.print(f"[red]export failed[/red] {escape(str(exc))}")
        return 2
    console.print(
        f"GIS export: {len(done.zones)} treatment zone(s) above a weed fraction of {done.treat_above:.3g}, "
        f"{sum(z.area_m2 for z in done.zones):.1f} m², EPSG:{done.crs_epsg}, field placed by {done.geo_source}"
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir).resolve()
    if not (run_dir / "mission.yaml").is_file():
        raise ConfigError([f"{args.run_dir} is not a run directory (it needs mission.yaml)"], source="export")
    refuse_links(run_dir, source="export")
    if not (run_dir / "maps.npz").exists() and (run_dir / "log.jsonl").is_file():
        from agent.app.run import rebuild_maps
        from agent.journal import JournalError

        _require_gis()  # before the map is rebuilt for nothing
        try:
            frames = rebuild_maps(run_dir)
        except JournalError as exc:
            raise ConfigError([f"export: {exc}"], source="export") from None
        console.print(
            f"{escape(str(run_dir))} did not finish (no maps.npz): its map rebuilt from log.jsonl ({frames} frames)"
        )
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
    return _given_run_dir(given, source="run")


def _given_run_dir(given: str, *, source: str) -> Path:
    run_dir = Path(given).resolve()
    if not (run_dir / "log.jsonl").is_file() or not (run_dir / "mission.yaml").is_file():
        raise ConfigError([f"{given} is not a run directory (it needs mission.yaml and log.jsonl)"], source=source)
    refuse_links(run_dir, source=source)
    return run_dir


def _in_range(text: str, upper: float, what: str) -> float:
    """``text`` as a number in (0, ``upper``], or the argument's error naming ``what`` it is."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= upper:  # NaN fails this too
        raise argparse.ArgumentTypeError(f"expected {what} in (0, {upper:g}], got {text!r}")
    return value


def _megabytes(text: str) -> float:
    """A ``--max-memory`` value: MB (10⁶ bytes), a number in (0, ``MAX_MEMORY_MB``]."""
    return _in_range(text, MAX_MEMORY_MB, "megabytes, a number")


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
    return _in_range(text, MAX_SPEEDUP, "a number")


def cmd_sim(args: argparse.Namespace) -> int:
    from agent.app.simulator import serve, simulator_home
    from agent.autopilot.endpoint import EndpointError, parse_endpoint

    listen = args.listen or ["udpout:127.0.0.1:14550"]
    try:
        for url in listen:
            parse_endpoint(url)
    except EndpointError as exc:
        raise ConfigError([f"--listen: {exc}"]) from None
    (lat, lon, alt), where = simulator_home(args.home, args.field)
    console.print(
        f"MAVLink simulator ({args.flavour} conventions) on {', '.join(listen)} at x{args.speedup:g}, home "
        f"{lat:.7f}, {lon:.7f}, {alt:.1f} m AMSL ({escape(where)}); Ctrl-C to stop"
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
    run.add_argument(
        "--max-memory",
        type=_megabytes,
        metavar="MB",
        help="the memory to keep to, MB: the map goes sparse sooner, on a coarser lattice if need be "
        "(overrides gp.max_memory_mb)",
    )
    run.set_defaults(func=cmd_run)
    val = sub.add_parser("validate", help="check a mission file without flying")
    val.add_argument("mission", help="mission YAML file")
    val.add_argument("--connect", metavar="URL", help="check this connection string too (overrides autopilot.connect)")
    val.add_argument("--backend", choices=["pymavlink", "mavsdk"], help="MAVLink backend (overrides autopilot.backend)")
    val.add_argument(
        "--continue",
        dest="continue_dir",
        metavar="RUN_DIR",
        help="check the mission as the next flight of RUN_DIR: the memory estimate counts the map its flights made",
    )
    val.add_argument("--max-memory", type=_megabytes, metavar="MB", help="check this cap (overrides gp.max_memory_mb)")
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
    from agent.app.simulator import register
    from agent.lab.cli import register as register_lab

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
