"""Wall time of whole methods on a 20 + 3-view scene with ~250k matches, per solver (not a test).

    python benchmarks/bench_pipeline.py [--methods g-mast3r-sfm mast3r-sfm] [--solvers adam lm lm+ga-adam] [--device cuda]

Solvers: ``adam`` (the paper's, both equations), ``lm`` (Levenberg–Marquardt for Eq. 1
and Eq. 2, i.e. GA, BA and MSO's stages: ``gmsfm-lite run --solver lm``), ``lm+ga-adam``
(LM for Eq. 2 only, GA by Adam: ``--solver lm --ga-solver adam``), ``lm-float64`` (``lm``
with Eq. 2's Jacobian in float64 instead of float32: what mixed precision costs or saves).

The scene: the orbit-outliers preset (20 views + 3 planted sky views, non-overlap
matches) at 5,000 keypoints per view, which gives ~250k matches. That is 3.3 times
the density the emulator is calibrated to (1,500 per view, docs/synthetic.md) — more
than MASt3R's 8-pixel grid has cells on a 512 x 384 image — so confidence sums
grow 3.3-fold and GVP's threshold is scaled the same way (1000 x 5000 / 1500):
at the paper's 1,000 hallucinated pairs reach verified sums of ~1,700 here and
get edges. The threshold is in MASt3R's units; calibrate it to the density.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from gmsfm_lite.alignment import AlignmentConfig
from gmsfm_lite.bundle_adjustment import BAConfig
from gmsfm_lite.gvp import GVPConfig, verify_pairs
from gmsfm_lite.levenberg_marquardt import LMConfig
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import preset, synthesize

KEYPOINTS = 5000
CALIBRATED = 1500


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=["g-mast3r-sfm", "mast3r-sfm"])
    parser.add_argument("--solvers", nargs="+", default=["adam", "lm", "lm+ga-adam", "lm-float64"],
                        choices=["adam", "lm", "lm+ga-adam", "lm-float64"])
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    t0 = time.perf_counter()
    scene, _ = synthesize(preset("orbit-outliers", keypoints_per_view=KEYPOINTS), seed=0)
    config = PipelineConfig(gvp=GVPConfig(conf_threshold=1000.0 * KEYPOINTS / CALIBRATED))
    print(f"scene: {scene.n_views} views, {scene.n_matches} matches (generated in {time.perf_counter() - t0:.1f} s); "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}; "
          f"GVP threshold {config.gvp.conf_threshold:.0f}")
    threads = torch.get_num_threads()
    seconds, results = {}, {}
    for n in sorted({1, threads}):
        t1 = time.perf_counter()
        results[n] = verify_pairs(scene, config.gvp, threads=n)
        seconds[n] = time.perf_counter() - t1
    same = all(np.array_equal(getattr(results[1], k), getattr(results[threads], k))
               for k in ("inlier", "inlier_conf", "n_inliers"))
    print("GVP's pair verification: " + ", ".join(f"{n} thread(s) {s:.2f} s" for n, s in seconds.items())
          + f" (the same result: {same})")
    print("| method | solver | total s | GVP s | GA s | BA/MSO s | final e_rep px | RRE ° (scene views) "
          "| RTE ° (scene views) | AUC@5 (paper) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for method in args.methods:
        for solver in args.solvers:
            lm = LMConfig(jacobian_precision="float64" if solver == "lm-float64" else "float32")
            ga_solver = "adam" if solver in ("adam", "lm+ga-adam") else "lm"
            cfg = dataclasses.replace(config, ba=BAConfig(solver="adam" if solver == "adam" else "lm", lm=lm),
                                      alignment=AlignmentConfig(solver=ga_solver))
            r = run(scene, method, cfg, device=args.device)
            t = r.timings
            refine = t.get("mso", t.get("bundle_adjustment", 0.0))
            m = r.metrics["scene_views"]
            print(f"| {method} | {solver} | {t['total']:.1f} | {t.get('gvp', 0.0):.1f} | {t['global_alignment']:.1f} "
                  f"| {refine:.1f} | {r.history['ba_final_error']:.4f} | {m['rre_mean']:.3f} | {m['rte_mean']:.3f} "
                  f"| {r.metrics['paper']['auc5']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
