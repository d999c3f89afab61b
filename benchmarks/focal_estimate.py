"""The focal estimate of ``--intrinsics auto`` from priors 2x off: the numbers docs/real-images.md quotes.

    python benchmarks/focal_estimate.py [--emulator-only] [--ba-iterations N]

First three of the emulator's saved scenes (``data/synthetic``; their keypoints and matches, the
wrong and hallucinated matches included, handed to the focal search as a front end's would
be), then, with ``GMSFM_DATA`` set, templeRing (47 views), every third templeRing view (16)
and lund_door (12) at 640 px: features and matches as the classical front end makes them.
Each set gets ``frontends.focal.estimate_focal`` from the guess (1.2 x the long side) and
from priors 0.5x and 2x the true focal. Prints each estimate, its error against the true
focal, the sweep's cost at each start and the time. The machine's load changes the times only.
``--ba-iterations N``: the fits' iteration cap (``FocalSearchConfig.ba_iterations``, default 15).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from gmsfm_lite.datasets import load_dataset
from gmsfm_lite.frontends.classical import extract_features, match_pairs
from gmsfm_lite.frontends.focal import FocalSearchConfig, estimate_focal
from gmsfm_lite.synthetic import load_saved_scene

#: one orbit without and one with planted views, and the courtyard (the 20-view orbits add time, not news)
EMULATOR_SCENES = ("orbit-small", "orbit-small-outliers", "courtyard-outliers")


def emulator_inputs(name: str):
    """A saved scene's keypoints (per view) and matches (local indices), as the focal search takes them."""
    scene = load_saved_scene(name)
    off = scene.kp_offsets
    kp_xy = [scene.kp_xy[off[v]:off[v + 1]] for v in range(scene.n_views)]
    matches = {}
    for p, (i, j) in enumerate(scene.pair_index):
        kp = scene.match_kp[scene.match_offsets[p]:scene.match_offsets[p + 1]]
        matches[(int(i), int(j))] = (kp[:, 0] - off[i], kp[:, 1] - off[j], np.zeros(len(kp)))
    return kp_xy, matches, scene.image_sizes, float(np.median(scene.gt_K[:, 0, 0]))


def report(name: str, kp_xy, matches, sizes, truth: float, config: FocalSearchConfig) -> None:
    print(f"== {name}: {len(kp_xy)} views, true focal {truth:.1f} px", flush=True)
    for label, prior in (("guess 1.2 x max side", 1.2 * float(np.max(sizes))),
                         ("0.5 x truth", 0.5 * truth), ("2 x truth", 2.0 * truth)):
        t0 = time.perf_counter()
        est = estimate_focal(kp_xy, matches, sizes, prior, config)
        seconds = time.perf_counter() - t0
        sweep = ", ".join(f"{f:.0f}: {c:.3f}" for f, c in zip(est.starts, est.costs))
        error = 100 * (est.focal / truth - 1)
        print(f"prior {prior:.0f} px ({label}): estimate {est.focal:.1f} px, error {error:+.2f} %, "
              f"{len(est.views)} views, {est.n_observations} observations, {seconds:.1f} s", flush=True)
        print(f"   sweep cost (px^2) by starting focal: {sweep}", flush=True)


def main() -> None:
    args = sys.argv[1:]
    config = FocalSearchConfig()
    if "--ba-iterations" in args:
        config = FocalSearchConfig(ba_iterations=int(args[args.index("--ba-iterations") + 1]))
    for name in EMULATOR_SCENES:
        report(f"emulator: {name}", *emulator_inputs(name), config)
    root = os.environ.get("GMSFM_DATA")
    if "--emulator-only" in args:
        return
    if not root:
        sys.exit("set GMSFM_DATA to the folder holding middlebury/ and colmap/ for the real scenes")
    sets = [("templeRing", Path(root) / "middlebury" / "templeRing", 1),
            ("templeRing, every third view", Path(root) / "middlebury" / "templeRing", 3),
            ("lund_door", Path(root) / "colmap" / "lund_door", 1)]
    for name, path, stride in sets:
        images = load_dataset(path, max_side=640).downscaled(640)
        images = images.subset(np.arange(0, images.n_views, stride))
        feats = extract_features(images, 2048, progress=False)
        matches = match_pairs(feats, progress=False)
        truth = float(np.median(0.5 * (images.gt_K[:, 0, 0] + images.gt_K[:, 1, 1])))
        report(f"{name} at 640 px", [f[0] for f in feats], matches, images.image_sizes, truth, config)


if __name__ == "__main__":
    main()
