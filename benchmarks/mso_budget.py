"""MSO against single-stage BA at 500 iterations, and where single-stage BA levels off (not a test).

    python benchmarks/mso_budget.py                 # orbit-outliers and courtyard-outliers, seed 0
    python benchmarks/mso_budget.py temple.npz ...  # any scene file, e.g. from `gmsfm-lite predict`
    python benchmarks/mso_budget.py --solver lm --suite  # MSO vs single-stage with LM, the 10 ablation scenes
    python benchmarks/mso_budget.py --solver lm --neighbor-views touching s.npz  # Neighbor: touching views only

Both start from the same GVP and GA. Single-stage BA is also run for 1,000 and
3,000 iterations: how far its 500-iteration result is from where it levels off
says how much room a better schedule has (docs/mso.md). With ``--solver lm`` both
run Levenberg–Marquardt until it converges (i_max = 500 is only a cap), so only
MSO and single-stage are compared.
"""

from __future__ import annotations

import argparse
import dataclasses

from gmsfm_lite.ablation import SUITE_FULL
from gmsfm_lite.alignment import global_alignment
from gmsfm_lite.mso import MSOConfig
from gmsfm_lite.pipeline import METHODS, PipelineConfig, finish, prepare, refine
from gmsfm_lite.metrics import evaluate
from gmsfm_lite.scene import read_scene
from gmsfm_lite.synthetic import preset, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*", help="scene files (default: two synthetic suite scenes)")
    parser.add_argument("--solver", choices=["adam", "lm"], default="adam")
    parser.add_argument("--suite", action="store_true", help="the 10 scenes of the ablation suite")
    parser.add_argument("--neighbor-views", choices=["adjacent", "touching"], default="adjacent",
                        help="which views of the adjacent communities a Neighbor sub-problem holds (MSOConfig)")
    args = parser.parse_args()
    suite = SUITE_FULL if args.suite else [(name, 0) for name in ("orbit-outliers", "courtyard-outliers")]
    scenes = [(path, read_scene(path)) for path in args.scenes] or [
        (f"{name} seed {seed}", synthesize(preset(name), seed)[0]) for name, seed in suite]
    print("| scene | optimiser | iterations | final e_rep px | RRE ° (scene views) |")
    print("|---|---|---|---|---|")
    base = PipelineConfig(mso=MSOConfig(record_global_error=False, neighbor_views=args.neighbor_views))
    base = dataclasses.replace(base, ba=dataclasses.replace(base.ba, solver=args.solver))
    wins = []
    for label, scene in scenes:
        gvp_result, corr, pruned, _ = prepare(scene, METHODS["g-mast3r-sfm"], base)
        alignment = global_alignment(scene, corr, base.alignment)
        lengths = (500,) if args.solver == "lm" else (500, 1000, 3000)
        runs = [("MSO", "g-mast3r-sfm", 500)] + [("single-stage", "mast3r-sfm+gvp", n) for n in lengths]
        finals = []
        for name, method, iterations in runs:
            config = dataclasses.replace(base, ba=dataclasses.replace(base.ba, iterations=iterations))
            adjuster, history = refine(scene, METHODS[method], config, gvp_result, corr, alignment)
            metrics = evaluate(finish(scene, alignment, adjuster, pruned), scene)
            rre = (metrics.get("scene_views") or metrics.get("paper") or {}).get("rre_mean", float("nan"))
            done = len(history["mso"]["stage"]) if "mso" in history else len(history["ba_error"])
            print(f"| {label} | {name} | {done} | {history['ba_final_error']:.4f} | {rre:.3f} |", flush=True)
            finals.append(history["ba_final_error"])
        wins.append(finals[0] <= finals[1])
    print(f"\nMSO's final e_rep <= single-stage's (both {args.solver}, 500 iterations at most): "
          f"{sum(wins)} of {len(wins)} scenes")


if __name__ == "__main__":
    main()
