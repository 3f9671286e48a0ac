"""``weedmap-agent sweep`` and ``weedmap-agent report``: many missions on Ray, and their figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from agent.config import ConfigError
from agent.extras import require
from agent.lab.sweepfile import SweepPlan
from agent.outdir import output_directory

console = Console(stderr=True)


def _plan_table(plan: SweepPlan, out_dir: Path) -> Table:
    from agent.lab.sweep import finished

    table = Table(title=f"sweep {plan.name}: {len(plan.runs)} runs", show_lines=False)
    for column in ("#", "run id", "method", "field", "axes", "state"):
        table.add_column(column)
    for i, run in enumerate(plan.runs, 1):
        state = "done" if finished(out_dir, run) is not None else "to fly"
        axes = ", ".join(f"{k}={v}" for k, v in run.axes.items() if not k.startswith("field"))
        table.add_row(str(i), run.run_id, run.method, run.field_label, axes, state)
    return table


def cmd_sweep(args: argparse.Namespace) -> int:
    from agent.lab.sweep import SweepProgress, finished, run_sweep
    from agent.lab.sweepfile import load_sweep

    if args.max_parallel is not None and args.max_parallel < 1:
        raise ConfigError([f"--max-parallel: expected a whole number >= 1, got {args.max_parallel}"], source="sweep")
    plan = load_sweep(args.sweep)
    out_dir = output_directory(args.out, "--out") if args.out else Path("sweeps") / plan.name
    if args.plan:
        Console().print(_plan_table(plan, out_dir))
        left = sum(1 for r in plan.runs if finished(out_dir, r) is None)
        console.print(f"{len(plan.runs)} runs, {len(plan.runs) - left} finished in {out_dir}, {left} to fly")
        return 0
    require("ray", "a sweep")
    progress = Progress(
        TextColumn("[bold]sweep {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("failed {task.fields[failed]} · running {task.fields[running]}"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        disable=args.quiet,
    )
    bar = progress.add_task(plan.name, total=len(plan.runs), failed=0, running=0)

    def on_progress(p: SweepProgress) -> None:
        progress.update(bar, completed=p.done + p.failed, failed=p.failed, running=p.running)

    console.print(f"sweep {plan.name}: {len(plan.runs)} runs into {out_dir}")
    with progress:
        outcome = run_sweep(
            plan, out_dir, address=args.address, max_parallel=args.max_parallel, on_progress=on_progress
        )
    console.print(
        f"{outcome.done} flown, {outcome.failed} failed, {outcome.skipped} already finished, of {outcome.total}; "
        f"table: {out_dir / 'results.csv'}"
    )
    if outcome.interrupted:
        console.print("interrupted: the runs in flight were dropped; run the same command again to fly what is left")
        return 130
    return 1 if outcome.failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from agent.lab.report import write_report

    sweep_dir = Path(args.sweep_dir)
    if not (sweep_dir / "results.csv").is_file():
        raise ConfigError([f"no results.csv in {sweep_dir}: is it a sweep directory?"], source="report")
    from agent.journal import JournalError
    from agent.lab.results import ResultsError

    try:
        written = write_report(sweep_dir, output_directory(args.out, "--out") if args.out else sweep_dir / "report")
    except (ResultsError, JournalError) as exc:
        raise ConfigError([str(exc)], source="report") from None
    for path in written:
        console.print(f"wrote {path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sweep`` and ``report`` to the ``weedmap-agent`` parser."""
    sweep = sub.add_parser("sweep", help="fly many missions (fields x planners x starts x seeds) on Ray, resumable")
    sweep.add_argument("sweep", help="sweep YAML file")
    sweep.add_argument("--plan", action="store_true", help="list the runs and their count without flying")
    sweep.add_argument("--address", help="join a Ray cluster (auto, ray://host:10001); default: a local Ray")
    sweep.add_argument("--out", help="sweep directory (default sweeps/<name>)")
    sweep.add_argument("--max-parallel", type=int, help="missions at once (default: every CPU Ray has)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=cmd_sweep)
    report = sub.add_parser("report", help="the figures and tables of a sweep directory")
    report.add_argument("sweep_dir", help="a directory written by 'weedmap-agent sweep'")
    report.add_argument("--out", help="where the report goes (default SWEEP_DIR/report)")
    report.set_defaults(func=cmd_report)
