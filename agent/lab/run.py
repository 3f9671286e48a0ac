"""One mission of a sweep, as a worker runs it: fly on the simulator, hand back the run's files.

``fly_run`` is what a Ray task executes. It never raises for a mission that goes wrong: the
error comes back in the outcome with the files written so far, so the sweep records the failure
and goes on. The files travel back to the driver (a cluster's workers need not share its disk),
and the driver writes the run directory.
"""

from __future__ import annotations

import asyncio
import os
import socket
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

import yaml

from agent.config import ConfigError, parse_mission
from agent.journal import Journal
from agent.lab.results import run_figures
from agent.mapping.threads import compute_threads

RUN_FILES = ("mission.yaml", "log.jsonl", "summary.json")

# Set in every worker before numpy, BLAS or XLA start their thread pools: one thread each,
# so that N tasks use N cores.
ONE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


class RunTimeout(Exception):
    """A run still flying when its time ran out."""


def fly_run(mission_yaml: str, timeout_s: float) -> dict[str, Any]:
    """Fly the mission in ``mission_yaml`` on the built-in simulator within ``timeout_s`` of
    wall time. Returns ``{"status": "ok" | "failed", "error", "files", "figures", "wall_s",
    "host"}``; ``files`` maps each run file's name to its bytes."""
    from agent.app import build_flight
    from agent.report import summarize

    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="weedmap-run-") as tmp:
        folder = Path(tmp) / "run"
        status, error, figures = "ok", None, None
        journal = None
        try:
            mission = parse_mission(yaml.safe_load(mission_yaml), source="run")
            journal = Journal(folder)
            journal.write_mission(mission_yaml)
            flight = build_flight(mission)

            async def fly() -> Any:
                try:
                    async with asyncio.timeout(timeout_s - (time.perf_counter() - wall0)):
                        return await flight.fly(journal=journal)
                except TimeoutError:
                    raise RunTimeout(f"the run was still flying after {timeout_s:g} s of wall time") from None

            with compute_threads(cores=1):
                result = asyncio.run(fly())
            truth_figures = flight.evaluator.figures() if flight.evaluator is not None else None
            summary = summarize(result, mission.budget_s, truth_figures=truth_figures)
            journal.write_summary(summary)
            figures = run_figures(result.steps, summary)
        except (ConfigError, RunTimeout) as exc:
            status, error = "failed", str(exc)
        except Exception as exc:  # a mission that crashed: recorded with its traceback, the sweep goes on
            status, error = "failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=8)}"
        finally:
            if journal is not None:
                journal.close()
        files = {name: (folder / name).read_bytes() for name in RUN_FILES if (folder / name).is_file()}
    return {
        "status": status,
        "error": error,
        "files": files,
        "figures": figures,
        "wall_s": time.perf_counter() - wall0,
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }
