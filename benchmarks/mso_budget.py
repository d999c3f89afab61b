"""MSO against single-stage BA at 500 iterations, and where single-stage BA levels off (not a test).

    python benchmarks/mso_budget.py                 # orbit-outliers and courtyard-outliers, seed 0
    python benchmarks/mso_budget.py temple.npz ...  # any scene file, e.g. from `gmsfm-lite predict`

Both start from the same GVP and GA. Single-stage BA is also run for 1,000 and
3,000 iterations: how far its 500-iteration result is from where it levels off
says how much room a better schedule has (docs/mso.md).
"""

from __future__ import annotations

import argparse
import dataclasses

from gmsfm_lite.alignment import global_alignment
from gmsfm_lite.mso import MSOConfig
from gmsfm_lite.pipeline import METHODS, PipelineConfig, finish, prepare, refine
from gmsfm_lite.metrics import evaluate
from gmsfm_lite.scene import read_scene
from gmsfm_lite.synthetic import preset, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*", help="scene files (default: two synthetic suite scenes)")
    args = parser.parse_args()
    scenes = [(path, read_scene(path)) for path in args.scenes] or [
        (f"{name} seed 0", synthesize(preset(name), 0)[0]) for name in ("orbit-outliers", "courtyard-outliers")]
    print("| scene | optimiser | iterations | final e_rep px | RRE ° (scene views) |")
    print("|---|---|---|---|---|")
    base = PipelineConfig(mso=MSOConfig(record_global_error=False))
    for label, scene in scenes:
        gvp_result, corr, pruned, _ = prepare(scene, METHODS["g-mast3r-sfm"], base)
        alignment = global_alignment(scene, corr, base.alignment)
        runs = [("MSO", "g-mast3r-sfm", 500)] + [("single-stage", "mast3r-sfm+gvp", n) for n in (500, 1000, 3000)]
        for name, method, iterations in runs:
            config = dataclasses.replace(base, ba=dataclasses.replace(base.ba, iterations=iterations))
            adjuster, history = refine(scene, METHODS[method], config, gvp_result, corr, alignment)
            metrics = evaluate(finish(scene, alignment, adjuster, pruned), scene)
            rre = (metrics.get("scene_views") or metrics.get("paper") or {}).get("rre_mean", float("nan"))
            print(f"| {label} | {name} | {iterations} | {history['ba_final_error']:.4f} | {rre:.3f} |", flush=True)


if __name__ == "__main__":
    main()
