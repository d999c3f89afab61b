"""The fold check (``gmsfm_lite.folds``) on the emulator: does it see every fold, and only folds?

    python benchmarks/folds.py [--seeds 0 1 2] [--shares 0 0.5 1.0] [--presets ...] [--solver adam|lm] [--oracle]
    python benchmarks/folds.py --in-order [--seeds ...] [--shares ...] [--presets] [--solver adam|lm] [--oracle]
    python benchmarks/folds.py --scene-files SCENE.npz ... [--solver adam|lm]

Runs G-MASt3R-SfM on the doppelgänger courtyard for each share of the south wall repeated on the
north wall (``SynthConfig.repeated_facade``) and on every other preset, each for each seed, and prints
per scene: RRE (a fold turns views half round: RRE far above 10°), the stacked pairs the check finds,
and two margins: among the *close* pairs (overlap above ``min_overlap``, viewing angle below
``max_angle_deg``, 20°) the smallest support (stacked below ``max_support``, 250), and among the
pairs that overlap without that support the smallest viewing angle. A fold is missed when RRE is
large and nothing is stacked; a false alarm is a stacked pair where RRE is small.

GVP's loop check (``gmsfm_lite.loops``) marks the edges whose verified rotation is more than
``GVPConfig.loop_tolerance_deg`` (45°) off the consensus of the graph's loops, and the run leaves out
those that Eq. 1 without them refutes (``gmsfm_lite.folds.refuted_edges``). Per scene: how many edges
break the loops (how many of them the run left out), the smallest of their residuals, and the largest
residual of the others (the margin on the other side). The totals at the end count folds named and
false alarms.

``--oracle`` adds, for each doppelgänger scene, what the emulator's truth says of it: how many of the
graph's edges are the copy's (most of their matches join a feature and its copy), how many of those
lie on no loop of the graph (a bridge: no loop can refute it), how many the run left out, which bridge
it cut (``folds.fold_bridge``), and the run on the same scene with every doppelgänger match dropped by hand (the most a fix that finds every wrong
match could give; the copy's features still stand where the north wall's would).

``--in-order`` puts each emulated scene's views in the order they were taken
(``synthetic.in_capture_order``: the same views and matches, one permutation, the truth following them), as photos taken walking along come in their file names'
order; GVP then takes that order as the capture's where it looks like one (``GVPConfig.capture_order``),
and the scene column says how many chain edges it used.

``--scene-files A.npz ...`` runs the same on scene files instead (real photos after ``gmsfm-lite
predict``); RRE and the totals only where a file holds the true cameras.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import networkx as nx
import numpy as np

from gmsfm_lite.folds import FoldCheckConfig, pair_overlaps
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.scene import read_scene
from gmsfm_lite.synthetic import PRESETS, in_capture_order, preset, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--shares", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    parser.add_argument("--presets", nargs="*", default=None,
                        help="other presets (default: every preset but the doppelgänger one)")
    parser.add_argument("--scene-files", nargs="*", default=[], metavar="NPZ",
                        help="only these scene files (e.g. real photos after gmsfm-lite predict), no presets")
    parser.add_argument("--solver", choices=("adam", "lm"), default="adam")
    parser.add_argument("--oracle", action="store_true",
                        help="also the copy's edges by the emulator's truth, and the run without the doppelgänger matches")
    parser.add_argument("--in-order", action="store_true",
                        help="each emulated scene's views in the order they were taken")
    args = parser.parse_args()
    if args.in_order and args.scene_files:
        parser.error("--in-order reorders emulated scenes: not with --scene-files")
    base = PipelineConfig()
    config = dataclasses.replace(base, ba=dataclasses.replace(base.ba, solver=args.solver),
                                 alignment=dataclasses.replace(base.alignment, solver=args.solver))
    if args.scene_files:
        jobs = [(Path(f).name, [(None, read_scene(f))]) for f in args.scene_files]
    else:
        jobs = [(f"courtyard-doppelganger, share {s:g}", preset("courtyard-doppelganger", repeated_facade=s))
                for s in args.shares]
        n_doppelganger = len(jobs)
        others = args.presets if args.presets is not None else [p for p in PRESETS if p != "courtyard-doppelganger"]
        jobs += [(name, preset(name)) for name in others]
        jobs = [(label, [(seed, cfg) for seed in args.seeds]) for label, cfg in jobs]
    print("| scene | seed | RRE ° | edges breaking the loops, left out (smallest residual) | largest residual of the others | "
          "stacked pairs | top pair: overlap / angle / support | smallest support of a close pair | smallest angle "
          "of an unsupported overlap |" + (" chain edges |" if args.in_order else "") +
          "\n|---|---|---|---|---|---|---|---|---|" + ("---|" if args.in_order else ""))
    t0 = time.perf_counter()
    folds = named = clean = alarms = 0
    oracle_rows = []
    for k, (label, runs) in enumerate(jobs):
        for seed, source in runs:
            scene, truth = synthesize(source, seed) if seed is not None else (source, None)
            if args.in_order:
                scene, truth = in_capture_order(scene, truth)
            result = run(scene, "g-mast3r-sfm", config)
            row, rre = table_row(scene, result, FoldCheckConfig())
            if args.in_order:
                row = f"{row} | {int(result.gvp.capture_chain.sum())} of {scene.n_views - 1}"
            if rre is not None:
                folds, named = folds + (rre > 10), named + (rre > 10 and bool(result.stacked))
                clean, alarms = clean + (rre <= 10), alarms + (rre <= 10 and bool(result.stacked))
            print(f"| {label} | {'' if seed is None else seed} | {row} |", flush=True)
            if args.oracle and truth is not None and k < n_doppelganger and truth.match_is_doppelganger.any():
                oracle_rows.append(f"| {label} | {seed} | {oracle_row(scene, truth, result, config)} |")
    print(f"\nfolds (RRE > 10°) named: {named} of {folds}; false alarms (RRE ≤ 10°, a pair stacked): {alarms} of "
          f"{clean}\n{time.perf_counter() - t0:.0f} s")
    if oracle_rows:
        print("\n| scene | seed | the copy's edges | of them on no loop | of them left out | bridge cut | RRE ° / AUC@5 | "
              "without the doppelgänger matches: RRE ° / AUC@5 |\n|---|---|---|---|---|---|---|---|")
        print("\n".join(oracle_rows))


def oracle_row(scene, truth, result, config) -> str:
    """The --oracle columns after the seed: the copy's edges by the truth, and the run without its matches."""
    g = result.gvp
    copied = np.bincount(scene.match_pair()[truth.match_is_doppelganger], minlength=scene.n_pairs) \
        > 0.5 * np.diff(scene.match_offsets)
    kept = g.kept[scene.pair_index].all(1)
    edges = np.flatnonzero(g.edge_pairs & kept)
    graph = nx.Graph([tuple(scene.pair_index[p]) for p in edges])
    bridges = {tuple(sorted(e)) for e in nx.bridges(graph)}
    copy_edges = [p for p in edges if copied[p]]
    on_no_loop = sum(tuple(scene.pair_index[p]) in bridges for p in copy_edges)
    left_out = int(g.loop_refuted[copy_edges].sum()) if copy_edges else 0
    cut = np.flatnonzero(g.fold_cut) if g.fold_cut is not None else []
    cut_text = ", ".join("the copy's" if copied[p] else "a true edge" for p in cut) or "none"
    oracle = run(scene.keep_matches(~truth.match_is_doppelganger), "g-mast3r-sfm", config).metrics["paper"]
    m = result.metrics["paper"]
    return (f"{len(copy_edges)} | {on_no_loop} | {left_out} | {cut_text} | {m['rre_mean']:.2f} / {m['auc5']:.1f} | "
            f"{oracle['rre_mean']:.2f} / {oracle['auc5']:.1f}")


def table_row(scene, result, check: FoldCheckConfig) -> tuple[str, float | None]:
    """One scene's columns after the seed, and its RRE (None without ground truth)."""
    ga = result.alignment
    placed = ga.aligned & ~result.reconstruction.pruned
    overlap, angle, support = pair_overlaps(scene, ga.world_from_cam, ga.scale, placed, check,
                                            result.gvp.verification.intrinsics)
    loose = (overlap > check.min_overlap) & (support < check.max_support)
    close = (overlap > check.min_overlap) & (angle < check.max_angle_deg)
    margin = f"{angle[loose].min():.1f}°" if loose.any() else "none"
    weakest = f"{support[close].min():.0f}" if close.any() else "none"
    top = result.stacked[0] if result.stacked else None
    top_text = f"{top.overlap:.2f} / {top.angle_deg:.1f}° / {top.support:.0f}" if top else ""
    g = result.gvp
    breaking = g.loop_residual_deg[g.loop_breaking]
    others = g.loop_residual_deg[~g.loop_breaking & np.isfinite(g.loop_residual_deg)]
    left_out = int(g.loop_refuted.sum())
    breaking_text = f"{len(breaking)}, left out {left_out} ({breaking.min():.0f}°)" if len(breaking) else "0"
    rre = result.metrics["paper"]["rre_mean"] if result.metrics else None
    return (f"{'—' if rre is None else f'{rre:.2f}'} | {breaking_text} | {others.max(initial=0.0):.1f}° | "
            f"{len(result.stacked)} | {top_text} | {weakest} | {margin}"), rre


if __name__ == "__main__":
    main()
