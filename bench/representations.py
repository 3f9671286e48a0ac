"""The six representations on WeedMap field 000 beside the paper's Tables 2 and 3.

1. Build time of each representation on the evaluation image of field 000 (``sim/fidelity.py``:
   the GP mean, field only, [0, 1]) at 128² and 256² cells, from the image alone (the fidelity
   study) and with the posterior variance (the planner), median of ``--repeats`` warm builds,
   beside the issue's targets on 2 cores (at 256², the evaluation resolution).
2. The fidelity evaluation on ``../shared/data/weedmap/000_gt.png`` over ``--trials`` trials
   under the documented protocol (``FidelitySettings()``), with the paper's map-000 row of
   Table 2 and its Table 3 beside ours; with ``--unmasked`` also the earlier protocol.
3. With ``--regimes``: synthetic fields of the guidance regimes (one dominant patch, many small
   patches, high coverage, …), each laid as a strip turned 42° inside a black background like
   the WeedMap orthomosaics: their features, the Table 5 recommendation, and the paper's
   composite score per method (each metric min–max normalised across the six methods, 1 = best,
   then averaged), to see whether the recommended family scores best; then Spearman
   correlations of features and scores across the regime fields (the paper's Table 4, which
   used its five maps).

    python bench/representations.py [--trials 7] [--repeats 5] [--unmasked] [--regimes]
        [--out bench/out/representations]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.stats import spearmanr

from agent.mapping.representations.registry import NAMES, build_representation
from sim.features import field_features, recommend_for_features
from sim.fidelity import (
    PAPER_TABLE3,
    FidelitySettings,
    evaluate,
    evaluation_image,
    grid_maps,
    markdown_table,
    summarise,
    worse_than_paper,
    write_outputs,
)
from sim.field import Field

ROOT = Path(__file__).resolve().parents[1]
FIELD_000 = ROOT / ".." / "shared" / "data" / "weedmap" / "000_gt.png"
TARGETS_S = {"quadtree": 0.02, "bsp_region": 0.05, "voronoi": 0.5, "wedgelet": 1.0, "hexagon": 0.5, "bsp_lse": 15.0}
STRIP_M = (48.0, 20.0)  # regime fields: a strip this size, turned like WeedMap 000's
STRIP_TURN_DEG = 42.0
REGIMES: dict[str, dict[str, float] | list[dict[str, float]]] = {
    "one dominant patch": dict(n_patches=1, patch_radius_m=6.0, weed_density=0.5),
    "many small patches": dict(n_patches=80, patch_radius_m=0.6, weed_density=0.3),
    "high coverage": dict(n_patches=30, patch_radius_m=2.0, weed_density=0.9),
    "sparse": dict(n_patches=6, patch_radius_m=1.5, weed_density=0.15),
    "generator default": dict(),
    "many medium patches": dict(n_patches=40, patch_radius_m=1.2, weed_density=0.5),
    # one large patch among many small ones: two generated layers, weed where either has it
    "variable patch sizes": [
        dict(n_patches=1, patch_radius_m=5.0, weed_density=0.5),
        dict(n_patches=60, patch_radius_m=0.5, weed_density=0.4),
    ],
}
FEATURES = (
    "weed_coverage_pct",
    "n_patches",
    "largest_patch_pct",
    "mean_patch_px",
    "std_patch_px",
    "dbscan_n_clusters",
    "dbscan_mean_cluster_px",
)
FAMILY = {"quadtree": "tree", "wedgelet": "tree", "voronoi": "region", "bsp_region": "region"}  # Table 5


def timing_table(field: Field, repeats: int) -> str:
    lines = [
        f"### build time [ms], median of {repeats} warm builds: wall / CPU of this process "
        "(the machine is shared; CPU time is what the build itself used)",
        "",
        "| representation | 128² image | 128² image+var | 256² image | 256² image+var | target | paper |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    maps = {}
    for cells in (128, 256):
        grid, mean, var = grid_maps(field, FidelitySettings(grid_cells=cells), seed=0)
        maps[cells] = (grid, evaluation_image(mean, field.mask_on_grid(grid)), var)
    for name in NAMES:
        cols = []
        for cells in (128, 256):
            grid, image, var = maps[cells]
            for v in (None, var):
                build_representation(name, grid, image, v)  # warm-up (imports, JIT)
                wall, cpu = [], []
                for _ in range(repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    part = build_representation(name, grid, image, v)
                    wall.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
                cols.append(
                    f"{1e3 * statistics.median(wall):.0f} / {1e3 * statistics.median(cpu):.0f} ({part.n_leaves} leaves)"
                )
        lines.append(
            f"| {name} | {' | '.join(cols)} | ≤ {1e3 * TARGETS_S[name]:.0f} | {1e3 * PAPER_TABLE3[name][0]:.0f} |"
        )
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


def tilted_strip(field: Field, turn_deg: float) -> Field:
    """``field`` turned by ``turn_deg`` inside a black canvas that holds it; the strip is the mask."""
    rows, cols = field.labels.shape
    rot = cv2.getRotationMatrix2D((cols / 2.0, rows / 2.0), turn_deg, 1.0)
    c, s = abs(rot[0, 0]), abs(rot[0, 1])
    out_w, out_h = int(np.ceil(cols * c + rows * s)), int(np.ceil(cols * s + rows * c))
    rot[0, 2] += out_w / 2.0 - cols / 2.0
    rot[1, 2] += out_h / 2.0 - rows / 2.0
    labels = cv2.warpAffine(np.ascontiguousarray(field.labels), rot, (out_w, out_h), flags=cv2.INTER_NEAREST)
    mask = cv2.warpAffine(np.ones((rows, cols), np.uint8), rot, (out_w, out_h), flags=cv2.INTER_NEAREST)
    return Field(labels=labels, field_mask=mask.astype(bool), gsd_m=field.gsd_m, name=f"{field.name}-strip")


def regime_field(seed: int, layers: dict | list[dict]) -> Field:
    """A synthetic regime field (``layers``: ``Field.synthetic`` keywords, or several merged)."""
    fields = [
        Field.synthetic(seed=seed + 100 * k, size_m=STRIP_M, **kw)
        for k, kw in enumerate(layers if isinstance(layers, list) else [layers])
    ]
    labels = np.maximum.reduce([f.labels for f in fields])  # weed (2) over crop (1) over soil
    merged = Field(labels=labels, field_mask=np.ones(labels.shape, bool), gsd_m=fields[0].gsd_m, name=fields[0].name)
    return tilted_strip(merged, STRIP_TURN_DEG)


def regimes(trials: int, out: Path) -> str:
    rows, feats, scores = [], [], []
    settings = FidelitySettings()
    for i, (regime, kw) in enumerate(REGIMES.items()):
        field = regime_field(10 + i, kw)
        f = field_features(field)
        rec = recommend_for_features(f)
        result, first = evaluate(field, settings, trials=trials, seed=100)
        write_outputs(result, first, out / f"regime{i}", title=f"{regime} ({field.name})")
        score = composite_scores(summarise(result))
        best = max(score, key=lambda n: score[n])
        # Table 5 chooses between two families: does the recommended one score above the other?
        fam = {f: max(score[n] for n in NAMES if FAMILY.get(n) == f) for f in ("tree", "region")}
        better = max(fam, key=lambda f: fam[f])
        agree = better == FAMILY[rec.representation]
        avoided = (
            ", ".join(f"{a} {'worst' if score[a] == min(score.values()) else 'not worst'}" for a in rec.avoid) or "—"
        )
        rows.append(
            f"| {regime} | {f.weed_coverage_pct:.1f} | {f.n_patches} | {f.largest_patch_pct:.0f} | "
            f"{f.patch_cv:.1f} | {f.dbscan_n_clusters} | {rec.representation} "
            f"({', '.join(rec.conditions) or 'no condition'}) | "
            + " | ".join(f"{score[n]:.2f}" for n in NAMES)
            + f" | {best} | {better} ({fam['tree']:.2f} vs {fam['region']:.2f}) | "
            f"{'yes' if agree else 'no'} | {avoided} |"
        )
        feats.append([getattr(f, k) for k in FEATURES])
        scores.append([score[n] for n in NAMES])
    head = (
        "| regime | coverage % | patches | largest % | size CV | DBSCAN clusters | recommended | "
        + " | ".join(NAMES)
        + " | best | better family (tree vs region) | recommendation right | avoided |"
    )
    lines = [
        "### guidance regimes: composite score (1 = best of the six)",
        "",
        "tree = quadtree or wedgelet, region = BSP region or Voronoi (Table 5's two choices); "
        "'recommendation right': the recommended family's best member scores above the other's.",
        "",
        head,
        "| " + " | ".join(["---"] * (head.count("|") - 1)) + " |",
        *rows,
        "",
        "### Spearman ρ between features and composite scores",
        "",
        "Our score: higher = better. The paper's Table 4 reads lower = better, so its signs",
        "compare with ours flipped (its −0.9 for BSP region on largest_patch_fraction is our +0.9).",
        "",
        "| feature | " + " | ".join(NAMES) + " |",
        "| " + " | ".join(["---"] * (len(NAMES) + 1)) + " |",
    ]
    fa, sa = np.array(feats), np.array(scores)
    for j, k in enumerate(FEATURES):
        rho = [spearmanr(fa[:, j], sa[:, m]).statistic for m in range(len(NAMES))]
        lines.append(f"| {k} | " + " | ".join(f"{r:+.2f}" for r in rho) + " |")
    return "\n".join(lines) + "\n"


def fidelity(field: Field, settings: FidelitySettings, trials: int, out: Path, label: str) -> None:
    t0 = time.perf_counter()
    rows, first = evaluate(field, settings, trials=trials, seed=0)
    write_outputs(rows, first, out, title=f"000_gt, {label}")
    summary = summarise(rows)
    print(
        markdown_table(
            summary,
            title=f"fidelity on 000_gt, {trials} trials, {settings.describe()} "
            f"(ours | the paper's Table 2 map-000 row and Table 3)",
        )
    )
    worse = {n: m for n, m in worse_than_paper(summary).items() if m}
    print(
        "worse than the paper's map-000 row: "
        + (", ".join(f"{n} ({', '.join(m)})" for n, m in worse.items()) if worse else "none")
    )
    print(f"(evaluation wall time {time.perf_counter() - t0:.0f} s; outputs in {out})\n")
    score = composite_scores(summary)
    print(
        "000_gt composite score (1 = best of the six): "
        + ", ".join(f"{n} {v:.2f}" for n, v in sorted(score.items(), key=lambda kv: -kv[1]))
        + "\n"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=7)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--unmasked", action="store_true", help="also the earlier protocol (no field mask)")
    ap.add_argument("--regimes", action="store_true")
    ap.add_argument("--regime-trials", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "representations")
    args = ap.parse_args()
    if not FIELD_000.is_file():
        raise SystemExit(f"needs the WeedMap label image at {FIELD_000.resolve()}")
    field = Field.from_label_image(FIELD_000, 0.0104)
    print(timing_table(field, args.repeats))
    fidelity(field, FidelitySettings(), args.trials, args.out / "000", "documented protocol")
    if args.unmasked:
        fidelity(field, FidelitySettings.unmasked(), args.trials, args.out / "000-unmasked", "unmasked")
    print(f"000_gt features and guidance: {recommend_for_features(field_features(field)).reason}\n")
    if args.regimes:
        print(regimes(args.regime_trials, args.out))


if __name__ == "__main__":
    main()
