"""The fold check (``gmsfm_lite.folds``) on the emulator: does it see every fold, and only folds?

    python benchmarks/folds.py [--seeds 0 1 2] [--shares 0 0.5 1.0] [--presets ...] [--solver adam|lm]

Runs G-MASt3R-SfM on the doppelgänger courtyard for each share of the south wall repeated on the
north wall (``SynthConfig.repeated_facade``) and on every other preset, each for each seed, and prints
per scene: RRE (a fold turns views half round: RRE far above 10°), the stacked pairs the check finds,
and two margins: among the *close* pairs (overlap above ``min_overlap``, viewing angle below
``max_angle_deg``, 20°) the smallest support (stacked below ``max_support``, 250), and among the
pairs that overlap without that support the smallest viewing angle. A fold is missed when RRE is
large and nothing is stacked; a false alarm is a stacked pair where RRE is small.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from gmsfm_lite.folds import FoldCheckConfig, pair_overlaps
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import PRESETS, preset, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--shares", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    parser.add_argument("--presets", nargs="*", default=None,
                        help="other presets (default: every preset but the doppelgänger one)")
    parser.add_argument("--solver", choices=("adam", "lm"), default="adam")
    args = parser.parse_args()
    base = PipelineConfig()
    config = dataclasses.replace(base, ba=dataclasses.replace(base.ba, solver=args.solver),
                                 alignment=dataclasses.replace(base.alignment, solver=args.solver))
    check = FoldCheckConfig()
    jobs = [(f"courtyard-doppelganger, share {s:g}", preset("courtyard-doppelganger", repeated_facade=s))
            for s in args.shares]
    others = args.presets if args.presets is not None else [p for p in PRESETS if p != "courtyard-doppelganger"]
    jobs += [(name, preset(name)) for name in others]
    print("| scene | seed | RRE ° | stacked pairs | top pair: overlap / angle / support | smallest support of a "
          "close pair | smallest angle of an unsupported overlap |\n|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for label, cfg in jobs:
        for seed in args.seeds:
            scene, _ = synthesize(cfg, seed)
            result = run(scene, "g-mast3r-sfm", config)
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
            print(f"| {label} | {seed} | {result.metrics['paper']['rre_mean']:.2f} | {len(result.stacked)} | "
                  f"{top_text} | {weakest} | {margin} |", flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
