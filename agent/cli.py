"""``weedmap-agent``: fly a mission, check a mission file.

This is the composition root: it reads the mission, builds the world it flies in (the built-in
simulator unless told otherwise), runs the loop and writes the run directory.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from agent.camera.frame import footprint_side_m
from agent.config import ConfigError, MissionConfig, load_mission

console = Console(stderr=True)


def _load(path: str | None) -> MissionConfig:
    return load_mission(Path(path) if path else None)


def cmd_validate(args: argparse.Namespace) -> int:
    from sim.world import build_world

    mission = _load(args.mission)
    world = build_world(mission)
    a = world.area
    console.print(
        f"[green]ok[/green] {args.mission or 'default mission'}: field {a.width_m:.1f} x {a.height_m:.1f} m, "
        f"{int(a.field_mask.sum())} of {a.grid.size} grid cells in the field, start at "
        f"({a.start_m[0]:.1f}, {a.start_m[1]:.1f}) m, planner {mission.planner.kind}, "
        f"budget {mission.budget_s:.0f} s ({mission.accounting})"
    )
    return 0


def _summary_table(summary: dict) -> Table:
    table = Table(title="mission summary", show_header=False)
    fmt = lambda v, unit="": "n/a" if v is None else f"{v:.2f}{unit}"  # noqa: E731
    table.add_row("stopped because", summary["stop_reason"])
    table.add_row("steps / observations", f"{summary['steps']} / {summary['observations']}")
    table.add_row("budget used", f"{summary['budget_used_s']:.0f} of {summary['budget_s']:.0f} s")
    table.add_row("compute charged", fmt(summary["compute_share_of_budget_pct"], " % of budget"))
    table.add_row("distance flown", fmt(summary["distance_m"], " m"))
    table.add_row("weed coverage", fmt(summary["weed_coverage_pct"], " %"))
    table.add_row("map coverage", fmt(summary["map_coverage_pct"], " %"))
    table.add_row("RMSE", fmt(summary["rmse"]))
    table.add_row("mean posterior variance", fmt(summary["mean_variance"]))
    table.add_row("wall time", fmt(summary["wall_s"], " s"))
    return table


def cmd_run(args: argparse.Namespace) -> int:
    from agent.journal import Journal
    from agent.loop import fly_mission
    from agent.report import summarize, write_outputs
    from sim.world import build_world, field_preview, simulated_flight

    mission = _load(args.mission)
    if args.output_dir:
        mission = mission.model_copy(update={"output_dir": Path(args.output_dir).resolve()})
    world = build_world(mission)
    flight = simulated_flight(mission, world)
    journal = Journal.create(mission.output_dir, name=mission.name)
    journal.write_mission(mission.to_yaml())
    console.print(f"run directory: {journal.path}")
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

    try:
        with progress:
            result = asyncio.run(fly_mission(
                mission, autopilot=flight.autopilot, camera=flight.camera, area=world.area,
                truth=world.truth, journal=journal, on_step=on_step,
            ))
    finally:
        journal.close()
    summary = summarize(result, mission.budget_s)
    write_outputs(
        journal, result, world.area, summary,
        background_rgb=field_preview(world.field),
        footprint_m=footprint_side_m(mission.vehicle.alt_m, mission.camera.fov_deg),
        name=mission.name,
    )
    Console().print(_summary_table(summary))
    console.print(f"wrote {journal.path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="weedmap-agent", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly a mission (the default mission if no file is given)")
    run.add_argument("mission", nargs="?", help="mission YAML file")
    run.add_argument("--output-dir", help="where run directories go (overrides output_dir)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)
    val = sub.add_parser("validate", help="check a mission file without flying")
    val.add_argument("mission", help="mission YAML file")
    val.set_defaults(func=cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        console.print(f"[red]error[/red] {exc}")
        return 2
    except KeyboardInterrupt:
        console.print("interrupted; the run directory keeps every step logged so far")
        return 130


if __name__ == "__main__":
    sys.exit(main())
