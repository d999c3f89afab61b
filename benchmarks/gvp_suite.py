"""GVP on a suite of synthetic scenes: the numbers issue 4 asks for.

    python benchmarks/gvp_suite.py [--seeds 5] [--skip-baseline] [--pairs GRAPH] [--views N] [--doppelganger]

* pruned views vs planted outliers on scenes with outliers (orbit and courtyard,
  seeds 0..S-1): precision and recall over all scenes together;
* views pruned on the same layouts without outliers;
* edges: share of non-overlapping pairs (< 30 true matches) without an edge, and of
  well-overlapping pairs (true matches summing to >= 1.5 x the threshold) with one;
* MASt3R-SfM with and without GVP on the outlier scenes: mean RRE / RTE of the
  scene views (the views not planted as outliers).

``--pairs`` matches only that pair graph (``retrieval-10``, ``swin-5``; default every pair) and
``--views`` changes the number of scene views of every preset (default theirs, 20), so the suite
measures GVP on sparse graphs too (docs/scaling.md).

``--doppelganger`` adds the repeated-structure courtyard (``courtyard-doppelganger``, shares 0.5 and 1
of the south wall copied on the north wall), with 3 planted sky views each: the same pruning and edge
figures over those scenes alone, the edges whose verified matches are mostly feature-to-copy
(doppelgänger edges), and MASt3R-SfM and G-MASt3R-SfM's RRE with the folds the check after Eq. 1 names
(``gmsfm_lite.folds``; docs/real-images.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gmsfm_lite.gvp import GVPConfig, gvp
from gmsfm_lite.pipeline import run
from gmsfm_lite.synthetic import preset, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per layout")
    parser.add_argument("--skip-baseline", action="store_true", help="only GVP, no GA/BA runs")
    parser.add_argument("--pairs", default="complete", help="pair graph matched (gmsfm_lite.pairing)")
    parser.add_argument("--views", type=int, help="scene views per scene (default: the presets' 20)")
    parser.add_argument("--doppelganger", action="store_true", help="add the repeated-structure courtyard")
    args = parser.parse_args()
    overrides = {"pairs": args.pairs, **({"n_views": args.views} if args.views else {})}
    t_start = time.perf_counter()
    threshold = GVPConfig().conf_threshold
    tp = fp = fn = 0
    non = non_edge = well = well_edge = 0
    rows = []
    for layout in ("orbit", "courtyard"):
        for seed in range(args.seeds):
            scene, truth = synthesize(preset(f"{layout}-outliers", **overrides), seed)
            g = gvp(scene)
            o = scene.gt_outlier
            tp += int((g.pruned & o).sum())
            fp += int((g.pruned & ~o).sum())
            fn += int((~g.pruned & o).sum())
            true_conf = np.bincount(scene.match_pair(), weights=scene.match_conf * truth.match_is_true,
                                    minlength=scene.n_pairs)
            nonoverlap = truth.true_matches_per_pair < 30
            welloverlap = true_conf >= 1.5 * threshold
            non += int(nonoverlap.sum())
            non_edge += int((nonoverlap & g.edge_pairs).sum())
            well += int(welloverlap.sum())
            well_edge += int((welloverlap & g.edge_pairs).sum())
            line = {"scene": f"{layout}-outliers seed {seed}", "pairs": scene.n_pairs, "pruned": int(g.pruned.sum()),
                    "planted": int(o.sum())}
            if not args.skip_baseline:
                for method in ("mast3r-sfm", "mast3r-sfm+gvp"):
                    m = run(scene, method).metrics["scene_views"]
                    line[method] = (m["rre_mean"], m["rte_mean"])
            rows.append(line)
            print(line, flush=True)
    clean_pruned = 0
    for layout in ("orbit", "courtyard"):
        for seed in range(args.seeds):
            scene, _ = synthesize(preset(f"{layout}-clean", **overrides), seed)
            clean_pruned += int(gvp(scene).pruned.sum())

    n_scenes = 2 * args.seeds
    print(f"\n## GVP on {n_scenes} scenes with planted outliers, {n_scenes} without (pairs: {args.pairs})")
    print(f"- pruned vs planted: TP {tp}, FP {fp}, FN {fn}: precision {tp / max(tp + fp, 1):.3f}, "
          f"recall {tp / max(tp + fn, 1):.3f}")
    print(f"- views pruned on the {n_scenes} scenes without outliers: {clean_pruned}")
    print(f"- non-overlapping pairs without an edge: {non - non_edge}/{non} ({100 * (non - non_edge) / max(non, 1):.1f} %)")
    print(f"- well-overlapping pairs with an edge: {well_edge}/{well} ({100 * well_edge / max(well, 1):.1f} %)")
    if not args.skip_baseline:
        base = np.array([r["mast3r-sfm"] for r in rows])
        with_gvp = np.array([r["mast3r-sfm+gvp"] for r in rows])
        print("\n| scene views, mean over scenes | RRE ° | RTE ° |\n|---|---|---|")
        print(f"| MASt3R-SfM | {base[:, 0].mean():.3f} | {base[:, 1].mean():.3f} |")
        print(f"| MASt3R-SfM + GVP | {with_gvp[:, 0].mean():.3f} | {with_gvp[:, 1].mean():.3f} |")
        better = int(((with_gvp[:, 0] < base[:, 0]) & (with_gvp[:, 1] < base[:, 1])).sum())
        print(f"\nGVP + baseline better on both RRE and RTE in {better}/{n_scenes} scenes")
    if args.doppelganger:
        doppelganger_suite(args.seeds, overrides, threshold, args.skip_baseline)
    print(f"\n({time.perf_counter() - t_start:.0f} s)")


def edge_counts(scene, truth, g, threshold: float) -> tuple[int, int, int, int]:
    """(non-overlapping pairs, those with an edge, well-overlapping pairs, those with an edge) of one scene."""
    true_conf = np.bincount(scene.match_pair(), weights=scene.match_conf * truth.match_is_true, minlength=scene.n_pairs)
    nonoverlap = truth.true_matches_per_pair < 30
    welloverlap = true_conf >= 1.5 * threshold
    return (int(nonoverlap.sum()), int((nonoverlap & g.edge_pairs).sum()), int(welloverlap.sum()),
            int((welloverlap & g.edge_pairs).sum()))


def doppelganger_suite(seeds: int, overrides: dict, threshold: float, skip_baseline: bool) -> None:
    """``--doppelganger``: GVP's figures on the repeated-structure courtyard with 3 planted sky views."""
    tp = fp = fn = 0
    counts = np.zeros(4, np.int64)
    print("\n| share | seed | pruned / planted | doppelgänger edges | MASt3R-SfM RRE ° | G-MASt3R-SfM RRE ° | "
          "stacked pairs named |\n|---|---|---|---|---|---|---|")
    n_scenes = folded = named = doppel = 0
    for share in (0.5, 1.0):
        for seed in range(seeds):
            cfg = preset("courtyard-doppelganger", repeated_facade=share, **overrides).with_failures(3)
            scene, truth = synthesize(cfg, seed)
            g = gvp(scene)
            o = scene.gt_outlier
            tp, fp, fn = tp + int((g.pruned & o).sum()), fp + int((g.pruned & ~o).sum()), fn + int((~g.pruned & o).sum())
            c = edge_counts(scene, truth, g, threshold)
            counts += c
            pair_of, inlier = scene.match_pair(), g.verification.inlier
            n_copy = np.bincount(pair_of, truth.match_is_doppelganger & inlier, scene.n_pairs)
            n_real = np.bincount(pair_of, truth.match_is_true & inlier, scene.n_pairs)
            copy_edges = int((g.edge_pairs & (n_copy > n_real)).sum())
            doppel += copy_edges
            rre = ("", "", "")
            if not skip_baseline:
                base, ours = run(scene, "mast3r-sfm"), run(scene, "g-mast3r-sfm")
                rre_ours = ours.metrics["scene_views"]["rre_mean"]
                folded += rre_ours > 10
                named += rre_ours > 10 and bool(ours.stacked)
                rre = (f"{base.metrics['scene_views']['rre_mean']:.1f}", f"{rre_ours:.1f}", str(len(ours.stacked)))
            n_scenes += 1
            print(f"| {share:g} | {seed} | {int(g.pruned.sum())} / {int(o.sum())} | {copy_edges} | {rre[0]} | {rre[1]} | "
                  f"{rre[2]} |", flush=True)
    print(f"\n## GVP on {n_scenes} doppelgänger courtyards with 3 planted views each")
    print(f"- pruned vs planted: TP {tp}, FP {fp}, FN {fn}: precision {tp / max(tp + fp, 1):.3f}, "
          f"recall {tp / max(tp + fn, 1):.3f}")
    print(f"- non-overlapping pairs without an edge: {counts[0] - counts[1]}/{counts[0]} "
          f"({100 * (counts[0] - counts[1]) / max(counts[0], 1):.1f} %); edges whose verified matches are mostly "
          f"feature-to-copy: {doppel}")
    print(f"- well-overlapping pairs with an edge: {counts[3]}/{counts[2]} ({100 * counts[3] / max(counts[2], 1):.1f} %)")
    if not skip_baseline:
        print(f"- G-MASt3R-SfM folded (RRE > 10°) in {folded} of {n_scenes}; the fold check named {named} of those")


if __name__ == "__main__":
    main()
