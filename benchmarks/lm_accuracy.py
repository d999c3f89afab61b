"""Where Adam stops short and LM does not: courtyard-clean and a focal 2x off (not a test).

    python benchmarks/lm_accuracy.py

* ``courtyard-clean`` (the focal/depth valley, docs/optimisation.md): GA, then BA by
  Adam for 500 and 2,000 iterations and by LM, from the same start.
* ``orbit-clean`` with every BA start focal set to half the true one: Adam-500 and LM.
* Eq. 1 alone on ``courtyard-clean``, Adam and LM, each with the anchor's and the smallest
  scale held.
* Whole G-MASt3R-SfM on ``courtyard-clean`` with Eq. 1 by Adam and by LM (Eq. 2 by LM), LM
  with each scale gauge: why Eq. 1 by LM holds the smallest scale (docs/optimisation.md).
"""

from __future__ import annotations

import time

import numpy as np

from gmsfm_lite.alignment import AlignmentConfig, global_alignment
from gmsfm_lite.bundle_adjustment import BAConfig, BundleAdjuster, start_from_alignment
from gmsfm_lite.correspondences import Correspondences
from gmsfm_lite.metrics import pose_metrics
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import make_scene


def alignment_gauges() -> None:
    """Eq. 1 alone on courtyard-clean: each solver with each scale gauge."""
    print("| GA on courtyard-clean | iterations | Eq. 1 at the end | smallest / largest scale | RRE ° | RTE ° |")
    print("|---|---|---|---|---|---|")
    scene = make_scene("courtyard-clean", seed=0)
    corr = Correspondences.from_scene(scene)
    for solver in ("adam", "lm"):
        for gauge in ("anchor", "smallest"):
            ga = global_alignment(scene, corr, AlignmentConfig(solver=solver, scale_gauge=gauge))
            m = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned)
            s = ga.scale[ga.aligned]
            print(f"| {solver}, scale gauge {gauge} | {len(ga.loss_history)} | {ga.loss_history[-1]:.5f} "
                  f"| {s.min() / s.max():.3f} | {m.rre_mean:.3f} | {m.rte_mean:.3f} |", flush=True)
    print()


def main() -> None:
    alignment_gauges()
    print("| scene | start | solver | iterations | s | final e_rep px | RRE ° | RTE ° | focal error max / mean % |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, start in (("courtyard-clean", "GA"), ("orbit-clean", "GA, focal 0.5x")):
        scene = make_scene(name, seed=0)
        corr = Correspondences.from_scene(scene)
        ga = global_alignment(scene, corr)
        c, K, d = start_from_alignment(scene, ga)
        if "0.5x" in start:
            K = K.copy()
            K[:, 0, 0] = K[:, 1, 1] = scene.gt_K[:, 0, 0] / 2
        views = np.flatnonzero(ga.aligned)
        runs = [("adam", 500), ("adam", 2000), ("lm", 500)] if name.startswith("courtyard") else [("adam", 500), ("lm", 500)]
        for solver, iterations in runs:
            t0 = time.perf_counter()
            ba = BundleAdjuster(scene, corr, c, K, d, views, BAConfig(solver=solver, iterations=iterations))
            done = len(ba.optimize(iterations, fixed_views=[ga.anchor]))
            seconds = time.perf_counter() - t0
            m = pose_metrics(ba.cam_from_world(), scene.gt_cam_from_world, ga.aligned)
            f_err = 100 * np.abs(ba.intrinsics()[views, 0, 0] / scene.gt_K[views, 0, 0] - 1)
            print(f"| {name} | {start} | {solver} | {done} | {seconds:.1f} | {ba.mean_error():.4f} | {m.rre_mean:.3f} "
                  f"| {m.rte_mean:.3f} | {f_err.max():.2f} / {f_err.mean():.2f} |", flush=True)

    print()
    print("| G-MASt3R-SfM on courtyard-clean | s | RRE ° | RTE ° | AUC@5 |")
    print("|---|---|---|---|---|")
    scene = make_scene("courtyard-clean", seed=0)
    for ba, ga, gauge in (("adam", "adam", None), ("lm", "adam", None), ("lm", "lm", None), ("lm", "lm", "anchor")):
        alignment = AlignmentConfig(solver=ga, scale_gauge=gauge)
        r = run(scene, "g-mast3r-sfm", PipelineConfig(ba=BAConfig(solver=ba), alignment=alignment))
        m = r.metrics["scene_views"]
        print(f"| Eq. 2 {ba}, Eq. 1 {ga} (scale gauge {alignment.gauge}) | {r.timings['total']:.1f} "
              f"| {m['rre_mean']:.3f} | {m['rte_mean']:.3f} | {r.metrics['paper']['auc5']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
