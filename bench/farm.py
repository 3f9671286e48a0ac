"""A whole farm, one battery after another: N flights of B seconds on one map, each flown as a
user flies it (``weedmap-agent run M.yaml``, then ``run M.yaml --continue RUN_DIR`` for every
next battery), on the 4 ha patchy field (200 x 200 m) and on a 16 ha one (400 x 400 m).

Prints one table per field, one row per flight: the observations in the map after it, its wall
time (the whole process: start, loading the earlier flights, the flight, the outputs), its step
compute median and p95, the share of the battery charged to compute (serial accounting), the
peak resident memory of its process (``wait4``'s ``ru_maxrss``), its frames, and the distance it
flew (with the metres flown a frame: where later flights must cross seen ground to reach unseen
ground, they fly further a frame and take fewer); with each figure's ratio to the first flight's,
and the whole job's wall time.

    python bench/farm.py [--field 4ha|16ha ...] [--batteries 6] [--battery-s 1200]
                         [--work DIR] [--json FILE] [--max-memory MB]

``--max-memory MB`` flies every battery with ``weedmap-agent run --max-memory MB``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from mission import machine  # noqa: E402

BASE = ROOT / "examples" / "missions" / "large_patchy.yaml"
FIELDS_M = {"4ha": 200.0, "16ha": 400.0}  # the side of the square patchy field


def fly(args: list[str], log: Path) -> tuple[float, int, int]:
    """Run ``weedmap-agent`` with ``args`` from this checkout: its wall time in s, its peak
    resident memory in bytes and its exit status."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    with open(log, "ab") as out:
        proc = subprocess.Popen([sys.executable, "-m", "agent.cli", *args], cwd=ROOT, env=env, stdout=out, stderr=out)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_maxrss * 1024, proc.returncode  # ru_maxrss: KiB on Linux


def farm(
    field: str, batteries: int, battery_s: float, work: Path, max_memory_mb: float | None = None
) -> list[dict[str, Any]]:
    """Fly ``batteries`` flights of ``battery_s`` on ``field`` (each within ``max_memory_mb``,
    None: no cap); one dict of figures a flight."""
    data = yaml.safe_load(BASE.read_text())
    side = FIELDS_M[field]
    data["name"] = f"farm_{field}"
    data["budget_s"] = battery_s
    data["field"]["synthetic"]["size_m"] = [side, side]
    folder = work / field
    folder.mkdir(parents=True, exist_ok=True)
    mission = folder / "mission.yaml"
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    out = folder / "runs"
    log = folder / "cli.log"
    rows: list[dict[str, Any]] = []
    run_dir: Path | None = None
    for flight in range(1, batteries + 1):
        if run_dir is None:
            cli = ["run", str(mission), "--output-dir", str(out), "--quiet"]
        else:
            cli = ["run", str(mission), "--continue", str(run_dir), "--quiet"]
        if max_memory_mb is not None:
            cli += ["--max-memory", f"{max_memory_mb:g}"]
        wall, peak, rc = fly(cli, log)
        if rc != 0:
            raise SystemExit(f"{field} flight {flight}: weedmap-agent exited {rc}; see {log}")
        if run_dir is None:
            (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["flight"] == flight, (summary["flight"], flight)
        step = summary["stage_times_s"]["step_compute_s"]
        row = {
            "flight": flight,
            "observations": summary["observations"],
            "wall_s": wall,
            "step_median_ms": step["median"] * 1e3,
            "step_p95_ms": step["p95"] * 1e3,
            "compute_pct": summary["compute_share_of_budget_pct"],
            "peak_rss_mb": peak / 1e6,
            "frames": summary["flights"][-1]["frames"],
            "distance_m": summary["flights"][-1]["distance_m"],
            "rmse": summary.get("rmse"),
            "map_coverage_pct": summary.get("map_coverage_pct"),
            "weed_coverage_pct": summary.get("weed_coverage_pct"),
            "map": summary.get("map"),
            "estimate_mb": (summary.get("memory_estimate_bytes") or 0) / 1e6,
        }
        rows.append(row)
        print(
            f"  {field} flight {flight}: {row['wall_s']:.1f} s, {row['observations']} observations, "
            f"{row['frames']} frames, {row['compute_pct']:.1f} %, {row['peak_rss_mb']:.0f} MB "
            f"(estimate {row['estimate_mb']:.0f} MB), map {_form(row['map'])}",
            flush=True,
        )
    return rows


def _form(form: dict[str, Any] | None) -> str:
    """The map's form as a table cell: exact, or sparse with its inducing points and spacing."""
    if not form or form.get("form") != "sparse":
        return "exact"
    apart = form["spacing_per_lengthscale"]
    return f"sparse, m = {form['inducing_points']:,}" + ("" if apart is None else f" at {apart:.2f} ℓ")


def table(field: str, battery_s: float, rows: list[dict[str, Any]]) -> str:
    first = rows[0]

    def ratio(row: dict[str, Any], key: str) -> str:
        return f"{row[key] / first[key]:.2f}×" if first[key] else "–"

    lines = [
        f"{field} ({FIELDS_M[field]:.0f} x {FIELDS_M[field]:.0f} m), {len(rows)} batteries of {battery_s:.0f} s; "
        f"whole job {sum(r['wall_s'] for r in rows):.0f} s of wall time",
        "",
        "| flight | observations in the map | wall time | step median / p95 | compute share | "
        "peak resident memory (estimate) | frames this flight | distance flown (a frame) | "
        "RMSE / map coverage | map |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        quality = "–" if r["rmse"] is None else f"{r['rmse']:.4f} / {r['map_coverage_pct']:.1f} %"
        per_frame = f"{r['distance_m'] / r['frames']:.2f} m" if r["frames"] else "–"
        lines.append(
            f"| {r['flight']} | {r['observations']:,} | {r['wall_s']:.1f} s ({ratio(r, 'wall_s')}) | "
            f"{r['step_median_ms']:.1f} / {r['step_p95_ms']:.0f} ms | {r['compute_pct']:.1f} % | "
            f"{r['peak_rss_mb']:,.0f} MB ({ratio(r, 'peak_rss_mb')}; {r['estimate_mb']:,.0f} MB) | "
            f"{r['frames']} ({ratio(r, 'frames')}) | {r['distance_m']:,.0f} m ({per_frame}) | "
            f"{quality} | {_form(r['map'])} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--field", action="append", choices=list(FIELDS_M), help="repeatable (default 4ha)")
    parser.add_argument("--batteries", type=int, default=6, help="flights on one map (default 6)")
    parser.add_argument("--battery-s", type=float, default=1200.0, help="each flight's budget_s (default 1200)")
    parser.add_argument("--work", type=Path, help="keep the missions and run directories here (default: a temp dir)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--max-memory", type=float, metavar="MB", help="fly every battery within this cap (MB)")
    args = parser.parse_args()
    if args.batteries < 1 or not args.battery_s > 0:
        parser.error("--batteries must be >= 1 and --battery-s > 0")
    if args.max_memory is not None and not args.max_memory > 0:
        parser.error("--max-memory must be > 0 (MB)")
    print(f"# machine: {machine()}", flush=True)
    results: dict[str, list[dict[str, Any]]] = {}
    with tempfile.TemporaryDirectory(prefix="weedmap-farm-") as tmp:
        work = args.work or Path(tmp)
        for field in args.field or ["4ha"]:
            results[field] = farm(field, args.batteries, args.battery_s, work, args.max_memory)
    print(f"# load after: {os.getloadavg()[0]:.1f}")
    for field, rows in results.items():
        print()
        print(table(field, args.battery_s, rows))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
