"""The focal estimate of ``--intrinsics auto`` on the real scenes, from priors 2x off: the numbers docs/real-images.md quotes.

    GMSFM_DATA=... python benchmarks/focal_estimate.py

For templeRing (47 views), every third templeRing view (16) and lund_door (12), at 640 px:
features and matches as the classical front end makes them, then
``frontends.focal.estimate_focal`` from the guess (1.2 x the long side) and from priors
0.5x and 2x the true focal. Prints each estimate, its error against the true focal,
the sweep's cost at each start and the time. The machine's load changes the times only.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from gmsfm_lite.datasets import load_dataset
from gmsfm_lite.frontends.classical import extract_features, match_all_pairs
from gmsfm_lite.frontends.focal import estimate_focal


def main() -> None:
    root = os.environ.get("GMSFM_DATA")
    if not root:
        sys.exit("set GMSFM_DATA to the folder holding middlebury/ and colmap/")
    sets = [("templeRing", Path(root) / "middlebury" / "templeRing", 1),
            ("templeRing, every third view", Path(root) / "middlebury" / "templeRing", 3),
            ("lund_door", Path(root) / "colmap" / "lund_door", 1)]
    for name, path, stride in sets:
        images = load_dataset(path, max_side=640).downscaled(640)
        images = images.subset(np.arange(0, images.n_views, stride))
        feats = extract_features(images, 2048, progress=False)
        matches = match_all_pairs(feats, progress=False)
        truth = float(np.median(0.5 * (images.gt_K[:, 0, 0] + images.gt_K[:, 1, 1])))
        print(f"== {name}: {images.n_views} views, true focal {truth:.1f} px at 640 px", flush=True)
        for label, prior in (("guess 1.2 x max side", 1.2 * float(images.image_sizes.max())),
                             ("0.5 x truth", 0.5 * truth), ("2 x truth", 2.0 * truth)):
            t0 = time.perf_counter()
            est = estimate_focal([f[0] for f in feats], matches, images.image_sizes, prior)
            seconds = time.perf_counter() - t0
            sweep = ", ".join(f"{f:.0f}: {c:.3f}" for f, c in zip(est.starts, est.costs))
            print(f"prior {prior:.0f} px ({label}): estimate {est.focal:.1f} px, error {100 * (est.focal / truth - 1):+.2f} %, "
                  f"{len(est.views)} views, {est.n_observations} observations, {seconds:.1f} s", flush=True)
            print(f"   sweep cost (px^2) by starting focal: {sweep}", flush=True)


if __name__ == "__main__":
    main()
