"""What GVP's 1,000 means for MASt3R: the emulator's verified pair sums against overlap and viewpoint change.

    python benchmarks/confidence_scale.py [--seeds 5]

On the GVP suite's scenes (orbit and courtyard with planted outliers, seeds 0..S-1),
every pair of scene views with at least 20 verified inliers (``gvp.verify_pairs``):
its verified confidence sum, how much the two views overlap (the mean over both
directions of ``frontends.classical.view_overlap``, ``pair_overlap``: the share of a view's keypoints
whose points the other view sees at the same depth, the measure the classical front
end applies to its own points; here on the true depths and poses) and the median
triangulation angle θ of its verified matches. The emulator keeps a covisible match
with probability ``exp(-(θ/θ_0)^4)`` and weighs it by the square root of that, so a
pair sums to about ``A · overlap · exp(-1.5 (θ/θ_0)^4)``
(``frontends.classical.emulator_pair_sum``). Prints the table of docs/gvp.md and A, the
median of ``sum / (overlap · exp(...))`` over pairs with overlap >= 0.2 and θ < θ_0,
which ``ClassicalConfig.pair_sum_model`` holds with θ_0.
"""

from __future__ import annotations

import argparse

import numpy as np

from gmsfm_lite.frontends.classical import ClassicalConfig, pair_overlap
from gmsfm_lite.gvp import verify_pairs
from gmsfm_lite.synthetic import SynthConfig, preset, synthesize


def true_overlap(scene, truth, i: int, j: int, config: ClassicalConfig) -> float:
    """:func:`pair_overlap` of views i and j on the true depths and relative pose."""
    pts = []
    for v in (i, j):
        xy = scene.kp_xy[scene.keypoint_rows(v)]
        rays = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(scene.gt_K[v]).T
        pts.append(rays * truth.kp_true_depth[scene.keypoint_rows(v), None])
    T = scene.gt_cam_from_world
    j_from_i = T[j] @ np.linalg.inv(T[i])
    return pair_overlap(pts[0], pts[1], scene.kp_xy[scene.keypoint_rows(i)], scene.kp_xy[scene.keypoint_rows(j)],
                        (1.0, j_from_i[:3, :3], j_from_i[:3, 3]), scene.gt_K[i], scene.gt_K[j],
                        scene.image_sizes[[i, j]], config)


def triangulation_angle(scene, truth, p: int, inlier: np.ndarray) -> float:
    """Median triangulation angle (degrees) of pair p's verified matches, on the true geometry."""
    i, j = scene.pair_index[p]
    T = scene.gt_cam_from_world
    rows = scene.match_rows(p)
    a = scene.match_kp[rows][inlier[rows], 0]
    cam = np.column_stack([scene.kp_xy[a], np.ones(len(a))]) @ np.linalg.inv(scene.gt_K[i]).T
    world = (cam * truth.kp_true_depth[a, None] - T[i][:3, 3]) @ T[i][:3, :3]
    ray_i = -(T[i][:3, :3].T @ T[i][:3, 3]) - world
    ray_j = -(T[j][:3, :3].T @ T[j][:3, 3]) - world
    cos = (ray_i * ray_j).sum(1) / (np.linalg.norm(ray_i, axis=1) * np.linalg.norm(ray_j, axis=1))
    return float(np.median(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per layout")
    args = parser.parse_args()
    config = ClassicalConfig()
    angle0 = SynthConfig().match_angle_deg
    overlap, angle, sums = [], [], []
    for layout in ("orbit", "courtyard"):
        for seed in range(args.seeds):
            scene, truth = synthesize(preset(f"{layout}-outliers"), seed)
            v = verify_pairs(scene)
            for p, (i, j) in enumerate(scene.pair_index):
                if scene.gt_outlier[i] or scene.gt_outlier[j] or v.n_inliers[p] < 20:
                    continue
                overlap.append(true_overlap(scene, truth, i, j, config))
                angle.append(triangulation_angle(scene, truth, p, v.inlier))
                sums.append(v.inlier_conf[p])
            print(f"{layout} seed {seed}: {len(sums)} pairs so far", flush=True)
    c, th, s = np.array(overlap), np.array(angle), np.array(sums)
    shape = c * np.exp(-1.5 * (th / angle0) ** 4)
    print("\n| triangulation angle | pairs | median overlap | median verified sum | share > 1,000 |")
    print("|---|---|---|---|---|")
    for lo, hi in ((0, 10), (10, 20), (20, 30), (30, 45), (45, 180)):
        sel = (th >= lo) & (th < hi)
        if sel.any():
            print(f"| {lo}–{hi}° | {sel.sum()} | {np.median(c[sel]):.2f} | {np.median(s[sel]):,.0f} | "
                  f"{100 * np.mean(s[sel] > 1000):.0f} % |")
    fit = (c >= 0.2) & (th < angle0)
    scale = float(np.median(s[fit] / shape[fit]))
    resid = np.log(s[fit] / (scale * shape[fit]))
    print(f"\nA = {scale:.0f} (median over {fit.sum()} pairs with overlap >= 0.2 and angle < {angle0:g}°; "
          f"log residual median absolute {np.median(np.abs(resid)):.2f}); "
          f"1000 at overlap · exp(...) = {1000 / scale:.3f}")


if __name__ == "__main__":
    main()
