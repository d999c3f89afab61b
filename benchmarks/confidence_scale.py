"""What GVP's 1,000 means for MASt3R: the emulator's verified pair sums against the coverage of the views.

    python benchmarks/confidence_scale.py [--seeds 5]

On the GVP suite's scenes (orbit and courtyard with planted outliers, seeds 0..S-1),
every pair of scene views with at least 20 verified inliers (``gvp.verify_pairs``):
its verified confidence sum, and the share of the two views its verified matches
cover (``frontends.classical.pair_coverage``, the definition the classical front end
uses). Prints the table of docs/gvp.md and the least-squares fit
``sum = A * coverage^gamma`` (log-log, pairs with coverage >= 0.2) that
``ClassicalConfig.coverage_sum`` holds.
"""

from __future__ import annotations

import argparse

import numpy as np

from gmsfm_lite.frontends.classical import ClassicalConfig, grid_cells, pair_coverage
from gmsfm_lite.gvp import verify_pairs
from gmsfm_lite.synthetic import preset, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per layout")
    args = parser.parse_args()
    grid = ClassicalConfig().coverage_grid
    coverage, sums = [], []
    for layout in ("orbit", "courtyard"):
        for seed in range(args.seeds):
            scene, _ = synthesize(preset(f"{layout}-outliers"), seed)
            v = verify_pairs(scene)
            cells = [len(grid_cells(scene.kp_xy[scene.keypoint_rows(k)], scene.image_sizes[k], grid))
                     for k in range(scene.n_views)]
            for p, (i, j) in enumerate(scene.pair_index):
                if scene.gt_outlier[i] or scene.gt_outlier[j] or v.n_inliers[p] < 20:
                    continue
                rows = scene.match_rows(p)
                a, b = scene.match_kp[rows][v.inlier[rows]].T
                coverage.append(pair_coverage(scene.kp_xy[a], scene.kp_xy[b], cells[i], cells[j],
                                              scene.image_sizes[[i, j]], grid))
                sums.append(v.inlier_conf[p])
            print(f"{layout} seed {seed}: {len(sums)} pairs so far", flush=True)
    c, s = np.array(coverage), np.array(sums)
    print("\n| coverage | pairs | median verified sum | share > 1,000 |\n|---|---|---|---|")
    edges = [0, .1, .2, .3, .4, .5, .6, .7, .8, 1.01]
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (c >= lo) & (c < hi)
        if sel.any():
            print(f"| {lo:.1f}–{min(hi, 1):.1f} | {sel.sum()} | {np.median(s[sel]):,.0f} | {100 * np.mean(s[sel] > 1000):.0f} % |")
    fit = c >= 0.2
    gamma, log_a = np.polyfit(np.log(c[fit]), np.log(s[fit]), 1)
    print(f"\nfit over {fit.sum()} pairs with coverage >= 0.2: sum = {np.exp(log_a):.0f} * coverage^{gamma:.2f}; "
          f"1000 at coverage {(1000 / np.exp(log_a)) ** (1 / gamma):.3f}")


if __name__ == "__main__":
    main()
