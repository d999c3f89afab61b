"""Why the classical front end brings its pairs to one slope: Eq. 1 reads a depth slope as a rotation.

    GMSFM_DATA=... python benchmarks/pointmap_slope.py

templeRing (47 views) with the focal estimated from the images (``intrinsics="auto"``,
principal point at the image centre, as a user's own photos get it) and with the true
intrinsics; lund_door with its true intrinsics. For each, the classical front end with
``ClassicalConfig(fuse_slopes=False)`` (one scale per pair, the old fusion) and with the
default (one scale and one slope per pair), then G-MASt3R-SfM with the defaults: the
poses after global alignment (Eq. 1, Adam) and after MSO with Adam (the default) and
with Levenberg-Marquardt (``BAConfig(solver="lm")``). Last, on templeRing ``auto``
with the old fusion, a check of how little the pointmaps must move: each keypoint's
depth moved to the depth of the Eq. 2 optimum (LM, focal held, scaled per view to the
pointmap's median) where the two differ by at most 0.3 %, then the default pipeline.
Prints RRE / RTE (mean, degrees) and AUC@5 per row.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from gmsfm_lite import BAConfig, PipelineConfig, run
from gmsfm_lite.alignment import global_alignment
from gmsfm_lite.bundle_adjustment import bundle_adjust
from gmsfm_lite.datasets import load_dataset
from gmsfm_lite.frontends.classical import ClassicalConfig, run_classical
from gmsfm_lite.metrics import pose_metrics
from gmsfm_lite.pipeline import METHODS, prepare


def poses(scene) -> str:
    """'GA | Adam | LM' columns for ``scene``."""
    config = PipelineConfig()
    gvp_result, corr, pruned, _ = prepare(scene, METHODS["g-mast3r-sfm"], config)
    alignment = global_alignment(scene, corr, config.alignment)
    ga = pose_metrics(alignment.cam_from_world, scene.gt_cam_from_world, alignment.aligned & ~pruned)
    cells = [f"{ga.rre_mean:.3f} / {ga.rte_mean:.3f} / {ga.auc5:.1f}"]
    for ba in (BAConfig(), BAConfig(solver="lm")):
        m = run(scene, "g-mast3r-sfm", PipelineConfig(ba=ba)).metrics["paper"]
        cells.append(f"{m['rre_mean']:.3f} / {m['rte_mean']:.3f} / {m['auc5']:.1f}")
    return " | ".join(cells)


def depths_moved_to_the_optimum(scene, limit: float = 0.003):
    """``scene`` with each keypoint depth moved to the Eq. 2 optimum's where they differ by <= ``limit``."""
    config = PipelineConfig()
    gvp_result, corr, _, _ = prepare(scene, METHODS["mast3r-sfm+gvp"], config)
    alignment = global_alignment(scene, corr, config.alignment)
    _, adjuster = bundle_adjust(scene, corr, alignment, BAConfig(solver="lm", optimize_focal=False),
                                intrinsics=gvp_result.verification.intrinsics)
    optimum, z, view = adjuster.depths(), scene.kp_pts3d[:, 2], scene.keypoint_view()
    ok = np.isfinite(optimum) & (optimum > 0) & (z > 0)
    ratio = np.zeros(len(z))
    for v in range(scene.n_views):
        rows = ok & (view == v)
        if rows.any():
            ratio[rows] = np.log(optimum[rows] * np.median(z[rows] / optimum[rows]) / z[rows])
    move = ok & (np.abs(ratio) <= limit)
    pts = scene.kp_pts3d.copy()
    pts[move] *= np.exp(ratio[move])[:, None]
    return scene.replace(kp_pts3d=pts), int(move.sum())


def main() -> None:
    root = os.environ.get("GMSFM_DATA")
    if not root:
        raise SystemExit("set GMSFM_DATA to the folder holding middlebury/ and colmap/ (see the README)")
    temple = load_dataset(Path(root) / "middlebury" / "templeRing")
    lund = load_dataset(Path(root) / "colmap" / "lund_door")
    print("| images | intrinsics | fusion | GA (Eq. 1) | MSO, Adam (default) | MSO, LM |\n|---|---|---|---|---|---|")
    old_auto = None
    for name, images, intrinsics in (("templeRing", temple, "auto"), ("templeRing", temple, "gt"),
                                     ("lund_door", lund, "gt")):
        for slopes in (False, True):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                scene = run_classical(images, ClassicalConfig(fuse_slopes=slopes), intrinsics=intrinsics,
                                      progress=False).scene
                row = poses(scene)
            print(f"| {name} | {intrinsics} | {'scale and slope' if slopes else 'scale only'} | {row} |", flush=True)
            if name == "templeRing" and intrinsics == "auto" and not slopes:
                old_auto = scene
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        moved, count = depths_moved_to_the_optimum(old_auto)
        m = run(moved, "g-mast3r-sfm").metrics["paper"]
    print(f"\ntempleRing auto, scale-only fusion, {count} of {moved.n_keypoints} keypoint depths moved by "
          f"<= 0.3 % to the Eq. 2 optimum's: G-MASt3R-SfM (Adam) RRE {m['rre_mean']:.3f} / RTE "
          f"{m['rte_mean']:.3f} / AUC@5 {m['auc5']:.1f}")


if __name__ == "__main__":
    main()
