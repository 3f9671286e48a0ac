"""The flown trajectory of reference missions, saved and compared: a change that should leave
behaviour alone must leave the waypoints where they were, to the metre.

    python bench/trajectory.py --save before.json            # fly the references, keep their paths
    python bench/trajectory.py --compare before.json         # fly them again, print the differences

The references: WeedMap 000 for 2400 s with the weed objective and with the paper's objective, and
the 4 ha patchy field for 300 s. Each is flown by ``python -m agent.cli run`` from this checkout;
the trajectory is the (x_m, y_m, alt_m) of every step in the run's journal. Under serial accounting
the measured compute time is charged, so the last step or two may differ with the machine's load:
the comparison reports the common prefix's largest deviation and both step counts.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "examples" / "missions"
REFERENCES: dict[str, tuple[Path, float]] = {
    "weedmap000_weed": (MISSIONS / "weedmap000.yaml", 2400.0),
    "weedmap000_paper": (MISSIONS / "paper.yaml", 2400.0),
    "large_patchy_300s": (MISSIONS / "large_patchy.yaml", 300.0),
}


def fly(mission: Path, budget_s: float, work: Path) -> list[list[float]]:
    """Fly ``mission`` with ``budget_s`` from this checkout and return its steps' positions."""
    import yaml

    data = yaml.safe_load(mission.read_text())
    data["budget_s"] = budget_s
    field = data.get("field", {})
    if "image" in field:
        field["image"] = str((mission.parent / field["image"]).resolve())
    path = work / mission.name
    path.write_text(yaml.safe_dump(data))
    out = work / "runs"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run(
        [sys.executable, "-m", "agent.cli", "run", str(path), "--output-dir", str(out), "--quiet"],
        check=True,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    steps = []
    for line in (run_dir / "log.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("kind") == "step":
            steps.append([record["x_m"], record["y_m"], record["alt_m"]])
    return steps


def deviation(a: list[list[float]], b: list[list[float]]) -> float:
    n = min(len(a), len(b))
    if n == 0:
        return 0.0
    return max(max(abs(p - q) for p, q in zip(a[i], b[i], strict=True)) for i in range(n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--save", type=Path, help="write the references' trajectories here")
    action.add_argument("--compare", type=Path, help="compare against trajectories saved by --save")
    parser.add_argument("--only", choices=sorted(REFERENCES), action="append", help="fly only these references")
    args = parser.parse_args()
    names = args.only or list(REFERENCES)
    flown: dict[str, list[list[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            mission, budget_s = REFERENCES[name]
            work = Path(tmp) / name
            work.mkdir()
            flown[name] = fly(mission, budget_s, work)
            print(f"{name}: {len(flown[name])} steps", flush=True)
    if args.save:
        args.save.write_text(json.dumps(flown))
        print(f"saved {args.save}")
        return 0
    saved = json.loads(args.compare.read_text())
    worst = 0.0
    for name in names:
        before, after = saved[name], flown[name]
        d = deviation(before, after)
        worst = max(worst, d)
        print(
            f"{name}: steps {len(before)} before, {len(after)} after; "
            f"largest deviation over the common prefix {d:.3f} m"
        )
    return 0 if worst < 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
