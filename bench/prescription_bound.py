"""Where a good prescription is possible at all: for WeedMap 000 and the paper-size synthetic
fields of every regime (10 generator seeds each), the truth's own zones at ``export.treat_above``
and the least a perfect map's zones spray to hold 95 % of the weed (drawn as ``export`` draws,
buffer included: ``Yardstick.oracle_holding``), against the good prescription's bound (at most
1.2 times what the truth's zones spray). No map's zones can be good on a field where a perfect
map's are not.

    python bench/prescription_bound.py [--seeds 10]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from agent.app.ground import build_world
from agent.config import load_mission, parse_mission
from agent.metrics import GOOD_RECALL_PCT, GOOD_SPRAY_RATIO, is_good_prescription
from sim.prescription import EXPORT_ZONES, Yardstick

ROOT = Path(__file__).resolve().parents[1]
REGIMES = ("patchy", "one_dominant", "dispersed", "sparse", "uniform")


def figures(mission) -> tuple[float, float, float, float]:
    """The truth's zones (weed %, sprayed %) and a perfect map's good zones (weed %, sprayed %)."""
    world = build_world(mission)
    t, area = world.truth, world.area
    assert t.gsd_m is not None  # a simulated field: its labels' ground sample distance
    ys = Yardstick.build(t.weed_px, t.field_px, t.gsd_m, area.grid, area.field_mask)
    z = EXPORT_ZONES
    oracle = ys.oracle(treat_above=z.treat_above, buffer_m=z.buffer_m, min_area_m2=z.min_area_m2)
    best = ys.oracle_holding(GOOD_RECALL_PCT, treat_above=z.treat_above, buffer_m=z.buffer_m, min_area_m2=z.min_area_m2)
    return oracle.recall_pct, oracle.sprayed_pct, best.recall_pct, best.sprayed_pct


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    rows: dict[str, list[tuple[float, float, float, float]]] = {
        "WeedMap 000": [figures(load_mission(ROOT / "examples" / "missions" / "weedmap000.yaml"))]
    }
    for regime in REGIMES:
        for seed in range(1, args.seeds + 1):
            data = {"name": "bound", "field": {"synthetic": {"size_m": [60, 40], "regime": regime, "seed": seed}}}
            rows.setdefault(regime.replace("_", " "), []).append(figures(parse_mission(data, source="bound")))

    def ms(x: np.ndarray) -> str:
        return f"{x.mean():.1f} ± {x.std():.1f}" if x.size > 1 else f"{x[0]:.1f}"

    print(
        f"| field | fields | the truth's zones: weed % / sprayed % | a good prescription sprays at most "
        f"({GOOD_SPRAY_RATIO:g} x) | a perfect map's zones holding {GOOD_RECALL_PCT:.0f} %: weed % / sprayed % "
        "| fields where good zones are possible |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for name, values in rows.items():
        a = np.array(values)
        possible = sum(is_good_prescription(r[2], r[3], r[1]) for r in values)
        print(
            f"| {name} | {len(a)} | {ms(a[:, 0])} / {ms(a[:, 1])} | {ms(GOOD_SPRAY_RATIO * a[:, 1])} | "
            f"{ms(a[:, 2])} / {ms(a[:, 3])} | {possible} of {len(a)} |"
        )


if __name__ == "__main__":
    main()
