"""A sweep on Ray: every mission one task, resumable, with the results table kept current.

Without an address a local Ray starts on this machine (all cores, or ``max_parallel``); an
address (``auto``, ``ray://host:10001``) joins a cluster. Each task pins BLAS, OpenMP and XLA to
one thread, so N tasks use N cores. The sweep directory holds::

    sweep.yaml          the resolved sweep: every run, its id, method, field and axis values
    results.csv         one row per finished or failed run (agent.lab.results)
    runs/<run id>/      mission.yaml, log.jsonl, summary.json, result.json

A run's directory is named by the hash of its resolved mission. A rerun of the same sweep skips
the runs whose ``result.json`` says ``ok`` and flies the failed and the missing ones. Ctrl-C
stops the sweep cleanly: the runs in flight are dropped (a Ray this sweep started or joined
ends its tasks when the sweep leaves it; in a Ray the caller started they are asked to stop), and
what finished is kept.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from agent.extras import require
from agent.lab.results import make_row, write_table
from agent.lab.run import ONE_THREAD_ENV, fly_run
from agent.lab.sweepfile import PlannedRun, SweepPlan

LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024
DRIVER_GRACE_S = 120.0  # past a run's own timeout, how long the driver waits before it kills the task


@dataclass(frozen=True)
class SweepProgress:
    total: int
    done: int
    failed: int
    running: int
    skipped: int


@dataclass(frozen=True)
class SweepOutcome:
    out_dir: Path
    total: int
    skipped: int
    done: int
    failed: int
    interrupted: bool


def run_dir(out_dir: Path, run: PlannedRun) -> Path:
    return out_dir / "runs" / run.run_id


def finished(out_dir: Path, run: PlannedRun) -> dict[str, Any] | None:
    """The row of a run that already finished well, or None (never run, failed, torn)."""
    path = run_dir(out_dir, run) / "result.json"
    try:
        row = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return row if row.get("status") == "ok" and row.get("run_id") == run.run_id else None


def _previous_row(out_dir: Path, run: PlannedRun) -> dict[str, Any] | None:
    try:
        return json.loads((run_dir(out_dir, run) / "result.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _existing(plan: SweepPlan, out_dir: Path) -> tuple[dict[str, dict[str, Any]], list[PlannedRun]]:
    """The rows already in ``out_dir`` (finished ones with the plan's labels, which may have
    changed since; failed ones as they were) and the runs still to fly."""
    rows: dict[str, dict[str, Any]] = {}
    todo: list[PlannedRun] = []
    for run in plan.runs:
        row = finished(out_dir, run)
        if row is not None:
            rows[run.run_id] = {**row, **run.axes, "method": run.method, "field": run.field_label}
            continue
        todo.append(run)
        previous = _previous_row(out_dir, run)
        if previous is not None:
            rows[run.run_id] = previous
    return rows, todo


def write_run(out_dir: Path, run: PlannedRun, outcome: dict[str, Any]) -> dict[str, Any]:
    """The run directory from a worker's outcome (replacing an earlier failed one), written
    whole under a temporary name and then renamed, ``result.json`` last; returns its row."""
    row = make_row(
        run_id=run.run_id,
        status=outcome["status"],
        error=outcome.get("error"),
        method=run.method,
        field=run.field_label,
        axes=run.axes,
        start_m=run.start_m,
        figures=outcome.get("figures"),
        wall_s=outcome.get("wall_s"),
        host=outcome.get("host"),
    )
    final = run_dir(out_dir, run)
    tmp = final.with_name(f".{run.run_id}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, data in outcome.get("files", {}).items():
        (tmp / name).write_bytes(data)
    (tmp / "result.json").write_text(json.dumps(row, indent=2, allow_nan=False, default=str), encoding="utf-8")
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    return row


def _start_ray(address: str | None, max_parallel: int | None) -> bool:
    """Start or join Ray; True when this call started it (and so must shut it down)."""
    require("ray", "a sweep")
    import ray

    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": dict(ONE_THREAD_ENV)}
    # Ray starts its processes with fork + exec, which is safe beside JAX's threads.
    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
    if address is None:  # "local": a new Ray of our own, even where `ray start` runs a cluster on this machine
        ray.init(
            address="local",
            num_cpus=max_parallel or os.cpu_count() or 1,
            include_dashboard=False,
            log_to_driver=False,
            object_store_memory=LOCAL_OBJECT_STORE_BYTES,
            runtime_env=runtime_env,
            logging_level=logging.WARNING,
        )
    else:
        ray.init(address=address, log_to_driver=False, runtime_env=runtime_env, logging_level=logging.WARNING)
    return True


def _failure(message: str) -> dict[str, Any]:
    return {"status": "failed", "error": message, "files": {}, "figures": None, "wall_s": None, "host": None}


def run_sweep(
    plan: SweepPlan,
    out_dir: Path,
    *,
    address: str | None = None,
    max_parallel: int | None = None,
    on_progress: Callable[[SweepProgress], None] | None = None,
) -> SweepOutcome:
    """Fly every run of ``plan`` not yet finished in ``out_dir``; see the module docstring."""
    require("ray", "a sweep")
    import ray
    from ray.exceptions import GetTimeoutError, RayError

    if max_parallel is not None and max_parallel < 1:
        raise ValueError(f"expected max_parallel >= 1, got {max_parallel}")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sweep.yaml").write_text(yaml.safe_dump(plan.describe(), sort_keys=False), encoding="utf-8")
    rows, todo = _existing(plan, out_dir)
    skipped = len(plan.runs) - len(todo)
    table = out_dir / "results.csv"

    def save_table() -> None:
        write_table(table, [rows[r.run_id] for r in plan.runs if r.run_id in rows])

    done = failed = 0
    interrupted = False
    in_flight: dict[Any, tuple[PlannedRun, float]] = {}

    def report() -> None:
        if on_progress is not None:
            on_progress(SweepProgress(len(plan.runs), skipped + done, failed, len(in_flight), skipped))

    def record(run: PlannedRun, outcome: dict[str, Any]) -> None:
        nonlocal done, failed
        rows[run.run_id] = write_run(out_dir, run, outcome)
        if outcome["status"] == "ok":
            done += 1
        else:
            failed += 1
        save_table()

    report()
    if not todo:
        save_table()
        return SweepOutcome(out_dir, len(plan.runs), skipped, 0, 0, False)
    started = _start_ray(address, max_parallel)
    try:
        task = ray.remote(fly_run).options(num_cpus=1, max_retries=0)
        parallel = max_parallel or max(1, int(ray.cluster_resources().get("CPU", 1)))
        queue = list(todo)
        while queue or in_flight:
            while queue and len(in_flight) < parallel:
                run = queue.pop(0)
                ref = task.remote(run.mission.to_yaml(), plan.run_timeout_s)
                in_flight[ref] = (run, time.monotonic())
            report()
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                run, _ = in_flight.pop(ref)
                try:
                    outcome = ray.get(ref, timeout=60.0)
                except (RayError, GetTimeoutError) as exc:  # the worker died, or the task never answered
                    first_line = (str(exc).strip().splitlines() or [""])[0]
                    outcome = _failure(f"{type(exc).__name__}: {first_line}")
                record(run, outcome)
            now = time.monotonic()
            for ref, (run, t0) in list(in_flight.items()):
                if now - t0 > plan.run_timeout_s + DRIVER_GRACE_S:
                    ray.cancel(ref, force=True)
                    in_flight.pop(ref)
                    record(
                        run,
                        _failure(
                            f"no answer from the worker {plan.run_timeout_s + DRIVER_GRACE_S:g} s "
                            "after the run was sent"
                        ),
                    )
    except KeyboardInterrupt:
        interrupted = True
        if not started:  # the caller's Ray outlives this sweep: ask its tasks to stop (ours ends them at shutdown)
            for ref in in_flight:
                with contextlib.suppress(RayError):
                    ray.cancel(ref)
        in_flight.clear()
    finally:
        save_table()
        report()
        if started:
            ray.shutdown()
    return SweepOutcome(out_dir, len(plan.runs), skipped, done, failed, interrupted)
