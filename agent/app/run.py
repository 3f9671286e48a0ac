"""The ``run`` command's flight with its run directory: the mission's checks, the flight built,
the journal opened (a new run, or the next flight of one, ``--resume`` / ``--continue``), and
afterwards the summary, maps, plots and georeference written.

What the command says while it does this goes to ``Say``'s three voices; the text is plain (the
command line marks it up).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.app.autopilot import with_connection
from agent.app.camera import camera_ready
from agent.app.flight import Flight, build_flight
from agent.app.ground import field_preview, mission_ground, preflight
from agent.area import area_preview
from agent.autopilot.base import AutopilotError
from agent.camera.frame import footprint_side_m
from agent.config import ConfigError, MissionConfig, load_mission
from agent.export.area_record import AreaRecord, write_area_record
from agent.export.placement import mission_geoframe, write_georef
from agent.failsafe import MissionEvent
from agent.geo import GeoFrame
from agent.journal import Journal, LostRecords, read_journal
from agent.memory_estimate import EarlierFlights
from agent.metrics import StepMetrics
from agent.mission.driver import MissionResult
from agent.mission.resume import Resumed, earlier_flights, load_run
from agent.mission.settings import FlightSettings
from agent.preflight import FlightFigures, check_output_dir
from agent.report import all_flights, failed_summary, save_maps, summarize, write_outputs
from agent.signals import EndRequest, ending_on_signals

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Say:
    """Where the run's messages go: ``info`` (what it does), ``warn`` (what it only says),
    ``error`` (what went wrong but does not end it), ``autopilot`` (the MAVLink backend's
    progress)."""

    info: Callable[[str], None] = lambda _: None
    warn: Callable[[str], None] = lambda _: None
    error: Callable[[str], None] = lambda _: None
    autopilot: Callable[[str], None] = lambda _: None


def load_run_mission(
    mission_path: str | None,
    *,
    run_dir: Path | None = None,
    resume: bool = False,
    connect: str | None = None,
    backend: str | None = None,
    output_dir: str | None = None,
    max_memory_mb: float | None = None,
    loaded: MissionConfig | None = None,
) -> MissionConfig:
    """The mission a ``run`` flies: ``mission_path`` (None: the default mission; ``loaded``: that
    file as already read, not read again), or with ``resume`` the mission of ``run_dir``;
    ``connect`` / ``backend``, ``output_dir`` and ``max_memory_mb`` (``gp.max_memory_mb``)
    override the file's."""
    if resume and mission_path:
        raise ConfigError(
            [
                "--resume flies the mission of RUN_DIR (its mission.yaml); to fly another mission file "
                "as the next flight, use MISSION.yaml --continue RUN_DIR"
            ]
        )
    path = str(run_dir / "mission.yaml") if resume and run_dir is not None else mission_path
    if resume or loaded is None:
        loaded = load_mission(Path(path) if path else None)
    mission = with_connection(loaded, connect=connect, backend=backend)
    if output_dir:
        mission = mission.model_copy(update={"output_dir": Path(output_dir).resolve()})
    return with_memory_cap(mission, max_memory_mb)


def with_memory_cap(mission: MissionConfig, max_memory_mb: float | None) -> MissionConfig:
    """``mission`` with ``gp.max_memory_mb`` set to ``max_memory_mb`` (None: the file's)."""
    if max_memory_mb is None:
        return mission
    return mission.model_copy(update={"gp": mission.gp.model_copy(update={"max_memory_mb": float(max_memory_mb)})})


@dataclass
class Run:
    """A flight with its run directory: ``journal`` open, ``resumed`` the earlier flights'
    map (None: a new run), ``ending`` set by a signal that ends the mission early."""

    flight: Flight
    journal: Journal
    resumed: Resumed | None
    ending: EndRequest = field(default_factory=EndRequest)
    figures: FlightFigures | None = None  # what the checks before take-off found (the memory estimate)


def open_run(mission: MissionConfig, *, run_dir: Path | None = None, say: Say = Say()) -> Run:
    """Check ``mission``, build its flight, make sure its camera answers, and open its run
    directory: ``run_dir``'s next flight (``JournalError`` for a log that cannot be read), else a
    new one under ``output_dir``. ``ConfigError`` for what must not fly."""
    output_dir = run_dir if run_dir is not None else mission.output_dir
    earlier = EarlierFlights() if run_dir is None else earlier_flights(read_journal(run_dir))
    ground = preflight(mission, output_dir=output_dir, create=False, warn=say.warn, earlier=earlier)
    flight = build_flight(mission, area=ground.area, world=ground.world, on_status=say.autopilot)
    if mission.autopilot.connect is not None:
        say.info(f"flying over MAVLink ({mission.autopilot.backend}) on {mission.autopilot.connect}")
    camera_ready(flight.camera)
    check_output_dir(output_dir, ground.figures.run_dir_bytes, create=True)  # made only once the camera is there
    area = flight.area
    resumed = None
    if run_dir is not None:
        resumed = load_run(run_dir, mission, area, flight.settings)
        if resumed.journal.torn:
            say.warn("the log's last line was cut short (a crash mid-write): left out")
        journal = Journal.reopen(run_dir)
        (run_dir / f"mission-flight{resumed.flight}.yaml").write_text(mission.to_yaml(), encoding="utf-8")
        form = resumed.map.gp.form()
        loaded = ""
        if form["form"] == "sparse":
            loaded = f", loaded sparse on {form['inducing_points']:,} inducing points ({form['sparse_reason']})"
        say.info(
            f"flight {resumed.flight} of {run_dir}: {resumed.map.frames} frames, "
            f"{resumed.map.gp.n} observations from earlier flights{loaded}"
        )
    else:
        journal = Journal.create(mission.output_dir, name=mission.name)
        journal.write_mission(mission.to_yaml())
        if area.geometry is not None:  # the boundary and the no-fly zones, for the run's GIS products
            outline, zones = area.geometry.rings_m()
            write_area_record(journal.path, AreaRecord(outline, zones, area.geometry.x_axis))
    say.info(f"run directory: {journal.path}")
    return Run(flight, journal, resumed, figures=ground.figures)


def fly_run(
    run: Run,
    *,
    on_step: Callable[[StepMetrics], None] | None = None,
    on_event: Callable[[MissionEvent], None] | None = None,
    say: Say = Say(),
) -> MissionResult:
    """Fly ``run`` on its own event loop, SIGTERM and SIGINT ending the mission as its own end
    does (``agent.signals``: ``run.ending``); the journal and the camera are closed after it. A
    flight that ends in an autopilot's error has its summary written before the error is raised."""

    async def fly() -> MissionResult:
        with ending_on_signals(run.ending):
            return await run.flight.fly(
                journal=run.journal,
                on_step=on_step,
                on_event=on_event,
                resumed=run.resumed,
                ending=run.ending,
                # where the field lies, on disk once the autopilot placed it: a run that dies in flight keeps it
                on_connected=lambda: _georef_at_connect(run),
            )

    journal = run.journal
    try:
        return asyncio.run(fly())
    except (AutopilotError, BaseExceptionGroup) as exc:  # the summary is written whatever ended the flight
        try:
            journal.close()
            journal.write_summary(failed_summary(exc, run.flight.mission.budget_s, read_journal(journal.path)))
            say.info(f"wrote {journal.path / 'summary.json'} (the flight ended in an error)")
        except OSError as disk:  # a full disk: the flight's own error still reaches the operator
            say.error(f"{journal.path}: the summary could not be written ({disk.strerror or disk})")
        raise
    finally:
        journal.close()
        run.flight.camera.close()


@dataclass(frozen=True)
class Written:
    """The flight's summary, what the journal lost (None: nothing), and the ``OSError`` that kept
    the summary, maps or plots from the disk (None: all written)."""

    summary: dict[str, Any]
    lost: LostRecords | None
    error: OSError | None


def write_run(run: Run, result: MissionResult) -> Written:
    """The run directory's summary, maps, plots and georeference for ``result``."""
    flight, journal = run.flight, run.journal
    mission, area, world = flight.mission, flight.area, flight.world
    contents = read_journal(journal.path)
    truth_figures = flight.evaluator.figures() if flight.evaluator is not None else None
    summary = summarize(
        result,
        mission.budget_s,
        contents,
        area=area,
        truth_figures=truth_figures,
        zones_from_frames=mission.export.zones_from_frames,
    )
    if run.figures is not None:  # the estimate before take-off, beside what the flight then did
        summary["memory_estimate_bytes"] = run.figures.memory_bytes
        summary["max_memory_bytes"] = run.figures.max_memory_bytes
    lost = journal.lost
    if lost is not None:
        summary["journal_lost"] = {"error": lost.error, "lines_kept": lost.lines_kept, "not_written": lost.by_kind}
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
        _write_georef(journal.path, flight)
    except OSError as exc:
        return Written(summary, lost, exc)
    return Written(summary, lost, None)


def _georef_at_connect(run: Run) -> None:
    """``georef.json`` as soon as the autopilot has placed the field, so a run that dies in flight
    (a crash, ``kill -9``) still says where its map lies; a disk that refuses it is said, not fatal."""
    try:
        _write_georef(run.journal.path, run.flight)
    except OSError as exc:
        log.warning("%s: georef.json not written at connect (%s); it is written at the end", run.journal.path, exc)


def rebuild_maps(run_dir: Path) -> int:
    """``maps.npz`` of a run that did not finish (its process died: no summary, no maps), rebuilt
    from its log as ``--resume`` rebuilds it: every journaled frame under the last hyperparameters.
    Returns the frames. ``ConfigError`` / ``JournalError`` for a run directory that cannot be read."""
    mission = load_mission(run_dir / "mission.yaml")
    area, _ = mission_ground(mission)
    settings = FlightSettings.from_mission(mission, area)
    resumed = load_run(run_dir, mission, area, settings)
    path = [(float(r["x_m"]), float(r["y_m"])) for r in resumed.journal.steps]
    save_maps(run_dir, resumed.map, area, np.asarray(path, dtype=float).reshape(-1, 2))
    return len(resumed.footprints)


def _write_georef(run_dir: Path, flight: Flight) -> None:
    """``georef.json``: where the run's field lay on Earth (the autopilot's resolved placement over
    MAVLink, else the mission's origin, else the default home of a simulated run)."""
    mission, area, geo = flight.mission, flight.area, flight.autopilot.geo
    if area.geo is not None:
        write_georef(run_dir, area.geo, "the area's boundary")
    elif isinstance(geo, GeoFrame):
        source = "autopilot.origin" if mission.autopilot.placement == "origin" else "the vehicle's home"
        write_georef(run_dir, geo, source)
    else:
        write_georef(run_dir, *mission_geoframe(mission, area.start_m))
