"""The classical front end's pair sums on real images, by the angle between the views.

    GMSFM_DATA=... python benchmarks/real_pair_sums.py

templeRing and lund_door at 640 px with their true intrinsics
(``run_classical(images, ClassicalConfig(), intrinsics="gt")``). For every pair: the
angle between the true viewing directions, the sum of ``match_conf`` over its
triangulated inliers (``pair_inlier_confidence``, the proxy of what GVP's verification
sums) and the views' overlap (``pair_overlap``). Prints the table of
docs/real-images.md: per angle bin the pairs, the median sum, the median overlap and
the share above GVP's 1,000.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from gmsfm_lite.datasets import load_dataset
from gmsfm_lite.frontends.classical import ClassicalConfig, run_classical

BINS = ((0, 10), (10, 20), (20, 30), (30, 45), (45, 180))


def main() -> None:
    root = os.environ.get("GMSFM_DATA")
    if not root:
        raise SystemExit("set GMSFM_DATA to the folder holding middlebury/ and colmap/ (see the README)")
    print("| scene | angle | pairs | median sum | median overlap | share > 1,000 |\n|---|---|---|---|---|---|")
    for name, path in (("templeRing", Path(root) / "middlebury" / "templeRing"),
                       ("lund_door", Path(root) / "colmap" / "lund_door")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = run_classical(load_dataset(path), ClassicalConfig(), intrinsics="gt", progress=False)
        scene = result.scene
        axis = scene.gt_cam_from_world[:, 2, :3]  # viewing direction of each camera in the world
        i, j = scene.pair_index.T
        angle = np.degrees(np.arccos(np.clip((axis[i] * axis[j]).sum(1), -1.0, 1.0)))
        sums, overlap = result.pair_inlier_confidence, result.pair_overlap
        for k, (lo, hi) in enumerate(BINS):
            sel = (angle >= lo) & (angle < hi)
            if sel.any():
                label = name if k == 0 else ""
                print(f"| {label} | {lo}–{hi}° | {sel.sum()} | {np.median(sums[sel]):,.0f} | "
                      f"{np.median(overlap[sel]):.2f} | {100 * np.mean(sums[sel] > 1000):.0f} % |", flush=True)


if __name__ == "__main__":
    main()
