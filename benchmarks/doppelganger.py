"""Repeated structure (issue 27): where the emulator's doppelgänger failure enters, and what loop consistency sees.

    python benchmarks/doppelganger.py [--shares 0 0.5 1.0] [--seed 0] [--trees 2000] [--skip-methods]

For each share of the courtyard's south wall repeated on its north wall (``SynthConfig.repeated_facade``,
the preset ``courtyard-doppelganger`` otherwise), it prints:

* **verification**: the scene-graph edges GVP's verification gives (summed inlier confidence over the
  threshold), split into true edges (more true than doppelgänger inliers) and doppelgänger edges (views of
  opposite walls, whose inliers join a feature to its copy), with the range of their weights;
* **loop consistency of rotations**: each edge's relative rotation (from verification) against the
  rotations of the ground truth, and against the best of ``--trees`` random spanning trees of the graph
  (each edge's weight times a uniform draw, then the maximum spanning tree; the tree fixes every view's
  rotation; an edge agrees when it is within 5° of it). This is the consensus that "loop consistency
  over cycles of the pair graph" can reach: the largest total weight of edges that one set of view
  rotations explains. If the best tree explains more weight than the truth does, no rule that keeps the
  most consistent edges can remove the doppelgängers;
* **depth agreement beyond the matches**: for each edge, every keypoint of one view (matched or not)
  is moved by its pointmap, scaled to the verified pose, into the other camera; of those that land
  inside its image next to one of its keypoints (within 1 % of the diagonal), the share whose depth
  agrees with that keypoint's (within 10 %), the smaller of the two directions. A free-space test would
  flag the pairs where it is low;
* **the methods** (unless ``--skip-methods``): MASt3R-SfM and G-MASt3R-SfM, paper protocol: RRE, RTE,
  AUC@5 and the views pruned.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from gmsfm_lite import two_view

from gmsfm_lite.gvp import GVPConfig, verify_pairs
from gmsfm_lite.loops import edge_rotation_residuals, tree_rotations
from gmsfm_lite.pipeline import run
from gmsfm_lite.synthetic import preset, synthesize

AGREE_DEG = 5.0


def depth_agreement(scene, ver, pair: int, tau: float = 0.1) -> float:
    """The smaller, over both directions, of the share of transferred keypoints whose depth agrees (see above)."""
    i, j = (int(v) for v in scene.pair_index[pair])
    rows = np.arange(scene.n_matches)[scene.match_rows(pair)][ver.inlier[scene.match_rows(pair)]]
    ka, kb = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
    T, K = ver.cam_j_from_cam_i[pair], ver.intrinsics
    X = two_view.triangulate(T[:3, :3], T[:3, 3], two_view.normalised_coordinates(scene.kp_xy[ka], K[i]),
                             two_view.normalised_coordinates(scene.kp_xy[kb], K[j]))
    s_i = np.median(X[:, 2] / scene.kp_pts3d[ka, 2])
    s_j = np.median((X @ T[:3, :3].T + T[:3, 3])[:, 2] / scene.kp_pts3d[kb, 2])
    shares = []
    for a, b, A, s_a, s_b in ((i, j, T, s_i, s_j), (j, i, np.linalg.inv(T), s_j, s_i)):
        Y = (s_a * scene.kp_pts3d[scene.keypoint_rows(a)]) @ A[:3, :3].T + A[:3, 3]
        uv, ok = two_view.project(K[b], Y, scene.image_sizes[b])
        rows_b = np.arange(scene.n_keypoints)[scene.keypoint_rows(b)]
        dist, nn = cKDTree(scene.kp_xy[rows_b]).query(uv[ok], k=1)
        near = dist < 0.01 * np.hypot(*scene.image_sizes[b])
        z_b = s_b * scene.kp_pts3d[rows_b[nn[near]], 2]
        shares.append(float(np.mean(np.abs(Y[ok][near, 2] - z_b) < tau * z_b)) if near.any() else float("nan"))
    return min(shares)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shares", type=float, nargs="+", default=[0.0, 0.5, 1.0],
                        help="shares of the south wall repeated on the north wall")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trees", type=int, default=2000, help="random spanning trees for the consensus")
    parser.add_argument("--skip-methods", action="store_true", help="no GA/BA runs")
    args = parser.parse_args()
    threshold = GVPConfig().conf_threshold
    t0 = time.perf_counter()
    for share in args.shares:
        scene, truth = synthesize(preset("courtyard-doppelganger", repeated_facade=share), args.seed)
        ver = verify_pairs(scene)
        pair_of = scene.match_pair()
        n_dop = np.bincount(pair_of, truth.match_is_doppelganger & ver.inlier, scene.n_pairs)
        n_true = np.bincount(pair_of, truth.match_is_true & ver.inlier, scene.n_pairs)
        edges = np.flatnonzero(ver.inlier_conf > threshold)
        w, dop = ver.inlier_conf[edges], n_dop[edges] > n_true[edges]
        pairs, R_rel = scene.pair_index[edges], ver.cam_j_from_cam_i[edges, :3, :3]
        print(f"\nrepeated share {share:g} (seed {args.seed}): {scene.n_views} views, {scene.n_pairs} pairs, "
              f"{truth.match_is_doppelganger.sum()} doppelganger matches")
        for name, mask in (("true", ~dop), ("doppelganger", dop)):
            span = f", weights {w[mask].min():.0f}-{w[mask].max():.0f}, total {w[mask].sum():.0f}" if mask.any() else ""
            print(f"  {name:12s} edges: {mask.sum():3d}{span}")
        agree_truth = edge_rotation_residuals(pairs, R_rel, scene.gt_cam_from_world[:, :3, :3]) < AGREE_DEG
        # the trees' own rotations at 5°, as measured on 2026-12-23 (docs/real-images.md), not
        # loops.loop_consensus, which averages the best tree's rotations before it judges an edge
        rng = np.random.default_rng(args.seed)
        best = None
        for _ in range(args.trees):
            agree = edge_rotation_residuals(pairs, R_rel, tree_rotations(scene.n_views, pairs, R_rel,
                                                                         w * rng.uniform(size=len(w)))) < AGREE_DEG
            if best is None or w[agree].sum() > w[best].sum():
                best = agree
        for name, agree in (("ground truth", agree_truth), (f"best of {args.trees} trees", best)):
            print(f"  rotations of the {name:18s} explain {w[agree].sum():7.0f} of {w.sum():.0f} "
                  f"({100 * w[agree].sum() / w.sum():4.1f} %): true edges {np.sum(agree & ~dop)}/{np.sum(~dop)}, "
                  f"doppelganger edges {np.sum(agree & dop)}/{np.sum(dop)}")
        agreement = np.array([depth_agreement(scene, ver, p) for p in edges])
        for name, mask in (("true", ~dop), ("doppelganger", dop)):
            if mask.any():
                a = agreement[mask]
                print(f"  depth agreement beyond the matches, {name:12s} edges: min {np.nanmin(a):.2f}, median "
                      f"{np.nanmedian(a):.2f}, {np.sum(a >= 0.95)} of {mask.sum()} at 0.95 or more")
        if not args.skip_methods:
            for method in ("mast3r-sfm", "g-mast3r-sfm"):
                t = time.perf_counter()
                result = run(scene, method)
                m = result.metrics["paper"]
                print(f"  {method:13s} RRE {m['rre_mean']:6.2f}°  RTE {m['rte_mean']:6.2f}°  AUC@5 {m['auc5']:5.1f}  "
                      f"pruned {result.metrics['pruning']['n_pruned']}  ({time.perf_counter() - t:.1f} s)")
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
