"""The six representations on WeedMap field 000 beside the paper's Tables 2 and 3.

1. Build time of each representation on the GP grid map of field 000 at 128² and 256² cells,
   from the mean alone (the fidelity study) and from mean + variance (the planner), median of
   ``--repeats`` builds (the issue's targets on 2 cores are at 128²).
2. The fidelity evaluation (``sim/fidelity.py``) on ``../shared/data/weedmap/000_gt.png`` over
   ``--trials`` trials, with the paper's map-000 row of Table 2 and its Table 3 beside ours.
3. With ``--regimes``: synthetic fields of the guidance regimes (one dominant patch, many small
   patches, high coverage, sparse, the generator's default): their features, the Table 5
   recommendation, and the paper's composite score per method (each metric min–max normalised
   across the six methods, 1 = best, then averaged), to see whether the recommended family
   scores best; then Spearman correlations of features and scores across the regime fields
   (the paper's Table 4, which used its five maps).

    python bench/representations.py [--trials 3] [--repeats 3] [--regimes] [--out bench/out/representations]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from agent.mapping.representations.registry import NAMES, build_representation
from sim.features import field_features, recommend_for_features
from sim.fidelity import (
    FidelitySettings,
    evaluate,
    grid_maps,
    markdown_table,
    summarise,
    to_255,
    write_outputs,
)
from sim.field import Field

ROOT = Path(__file__).resolve().parents[1]
FIELD_000 = ROOT / ".." / "shared" / "data" / "weedmap" / "000_gt.png"
TARGETS_S = {"quadtree": 0.02, "bsp_region": 0.05, "voronoi": 0.5, "wedgelet": 1.0, "hexagon": 0.5, "bsp_lse": 15.0}
REGIMES = {
    "one dominant patch": dict(n_patches=1, patch_radius_m=8.0, weed_density=0.5),
    "many small patches": dict(n_patches=80, patch_radius_m=0.8, weed_density=0.3),
    "high coverage": dict(n_patches=25, patch_radius_m=5.0, weed_density=0.7),
    "sparse": dict(n_patches=6, patch_radius_m=2.0, weed_density=0.15),
    "generator default": dict(),
    "many medium patches": dict(n_patches=40, patch_radius_m=1.5, weed_density=0.5),
}
FEATURES = ("weed_coverage_pct", "n_patches", "largest_patch_pct", "mean_patch_px",
            "std_patch_px", "dbscan_n_clusters", "dbscan_mean_cluster_px")


def timing_table(field: Field, repeats: int) -> str:
    lines = ["### build time [ms], median of %d, this machine" % repeats, "",
             "| representation | 128² mean | 128² mean+var | 256² mean | 256² mean+var | target (128²) | paper |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    maps = {}
    for cells in (128, 256):
        grid, mean, var = grid_maps(field, FidelitySettings(grid_cells=cells), seed=0)
        maps[cells] = (grid, to_255(mean, float(mean.min()), float(mean.max())) / 255.0, var)
    from sim.fidelity import PAPER_TABLE3

    for name in NAMES:
        cols = []
        for cells in (128, 256):
            grid, mean, var = maps[cells]
            for v in (None, var):
                build_representation(name, grid, mean, v)  # warm-up (imports, JIT)
                times = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    part = build_representation(name, grid, mean, v)
                    times.append(time.perf_counter() - t0)
                cols.append(f"{1e3 * statistics.median(times):.0f} ({part.n_leaves} leaves)")
        lines.append(f"| {name} | {' | '.join(cols)} | ≤ {1e3 * TARGETS_S[name]:.0f} | {1e3 * PAPER_TABLE3[name][0]:.0f} |")
    return "\n".join(lines) + "\n"


def composite_scores(summary: dict) -> dict[str, float]:
    """The paper's composite: per metric min–max over the methods (1 = best), then the mean."""
    names = [n for n in summary if n != "grid_map"]
    score = {n: 0.0 for n in names}
    for metric in ("one_minus_ssim", "hamming", "mse"):
        vals = np.array([summary[n][metric][0] for n in names])
        span = vals.max() - vals.min()
        norm = (vals.max() - vals) / span if span > 0 else np.ones_like(vals)
        for n, v in zip(names, norm):
            score[n] += v / 3.0
    return score


def regimes(trials: int, out: Path) -> str:
    rows, feats, scores = [], [], []
    settings = FidelitySettings()
    for i, (regime, kw) in enumerate(REGIMES.items()):
        field = Field.synthetic(seed=10 + i, size_m=(40.0, 40.0), **kw)
        f = field_features(field)
        rec = recommend_for_features(f)
        result, first = evaluate(field, settings, trials=trials, seed=100)
        write_outputs(result, first, out / f"regime{i}", title=f"{regime} ({field.name})")
        score = composite_scores(summarise(result))
        best = max(score, key=score.get)
        family = {"quadtree": "tree", "wedgelet": "tree", "voronoi": "region", "bsp_region": "region"}
        agree = family.get(best) == family.get(rec.representation)
        rows.append(f"| {regime} | {f.weed_coverage_pct:.1f} | {f.n_patches} | {f.largest_patch_pct:.0f} | "
                    f"{f.dbscan_n_clusters} | {rec.representation} ({', '.join(rec.conditions) or 'no condition'}) | "
                    + " | ".join(f"{score[n]:.2f}" for n in NAMES) + f" | {best} | {'yes' if agree else 'no'} |")
        feats.append([getattr(f, k) for k in FEATURES])
        scores.append([score[n] for n in NAMES])
    head = ("| regime | coverage % | patches | largest % | DBSCAN clusters | recommended | "
            + " | ".join(NAMES) + " | best | same family |")
    lines = ["### guidance regimes: composite score (1 = best of the six)", "", head,
             "| " + " | ".join(["---"] * (head.count("|") - 1)) + " |", *rows, "",
             "### Spearman ρ between features and composite scores", "",
             "Our score: higher = better. The paper's Table 4 reads lower = better, so its signs",
             "compare with ours flipped (its −0.9 for BSP region on largest_patch_fraction is our +0.9).", "",
             "| feature | " + " | ".join(NAMES) + " |", "| " + " | ".join(["---"] * (len(NAMES) + 1)) + " |"]
    fa, sa = np.array(feats), np.array(scores)
    for j, k in enumerate(FEATURES):
        rho = [spearmanr(fa[:, j], sa[:, m]).statistic for m in range(len(NAMES))]
        lines.append(f"| {k} | " + " | ".join(f"{r:+.2f}" for r in rho) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--regimes", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "representations")
    args = ap.parse_args()
    if not FIELD_000.is_file():
        raise SystemExit(f"needs the WeedMap label image at {FIELD_000.resolve()}")
    field = Field.from_label_image(FIELD_000, 0.0104)
    print(timing_table(field, args.repeats))
    t0 = time.perf_counter()
    rows, first = evaluate(field, FidelitySettings(), trials=args.trials, seed=0)
    write_outputs(rows, first, args.out / "000", title="000_gt")
    print(markdown_table(summarise(rows), title=f"fidelity on 000_gt, {args.trials} trials, 256² grid map "
                         f"(ours | the paper's Table 2 map-000 row and Table 3)"))
    print(f"(evaluation wall time {time.perf_counter() - t0:.0f} s; outputs in {args.out / '000'})\n")
    score = composite_scores(summarise(rows))
    print("000_gt composite score (1 = best of the six): "
          + ", ".join(f"{n} {v:.2f}" for n, v in sorted(score.items(), key=lambda kv: -kv[1])) + "\n")
    print(f"000_gt features and guidance: {recommend_for_features(field_features(field)).reason}\n")
    if args.regimes:
        print(regimes(args.trials, args.out))


if __name__ == "__main__":
    main()
