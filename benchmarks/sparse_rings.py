"""Two sparse 16-view rings from templeRing, as folders that ``gmsfm-lite compare`` reads.

    GMSFM_DATA=... python benchmarks/sparse_rings.py OUT

Writes ``OUT/temple_third`` (every third view, from the first) and ``OUT/temple_even``
(the 16 views nearest to 16 directions 22.5 degrees apart around the ring, the offset
chosen to make the largest gap smallest), each with the PNGs and their lines of
``templeR_par.txt``, and prints each ring's gaps: the angles between neighbouring
camera centres seen from the ring's centre. For the two widest gaps of every third view,
the pair of views on either side: the front end's SIFT matches (at its ratio 0.8 and at
0.9), how many lie within 2 px of the true epipolar lines, and whether the pair gets a
two-view geometry (``two_view_depths`` with the true intrinsics).

Every third view is not an even ring: templeRing's cameras are not evenly spread
(the full ring has a 32-degree gap), and every third view leaves gaps of 40 and 47
degrees beside ones of 5 (the script prints them).
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

import numpy as np

from gmsfm_lite.datasets import load_dataset
from gmsfm_lite.frontends.classical import ClassicalConfig, extract_features, match_pairs, two_view_depths


def ring_angles(cam_from_world: np.ndarray) -> np.ndarray:
    """(N,) angle (degrees) of each camera centre around the ring, in the centres' best-fit plane."""
    R, t = cam_from_world[:, :3, :3], cam_from_world[:, :3, 3]
    centres = -np.einsum("nji,nj->ni", R, t)
    offsets = centres - centres.mean(0)
    _, _, vt = np.linalg.svd(offsets)
    plane = offsets @ vt[:2].T
    return np.degrees(np.arctan2(plane[:, 1], plane[:, 0]))


def gaps(angles: np.ndarray) -> np.ndarray:
    """Angles between neighbours around the ring, in ring order."""
    a = np.sort(angles)
    return np.diff(np.concatenate([a, [a[0] + 360.0]]))


def even_subset(angles: np.ndarray, n: int) -> list[int]:
    """The n views nearest to n directions 360/n apart; the offset (0.5-degree steps) gives the smallest largest gap."""
    best = None
    for offset in np.arange(0.0, 360.0 / n, 0.5):
        targets = offset + (360.0 / n) * np.arange(n)
        pick = {int(np.argmin(np.abs((angles - a + 180.0) % 360.0 - 180.0))) for a in targets}
        if len(pick) == n and (best is None or gaps(angles[sorted(pick)]).max() < best[0]):
            best = (gaps(angles[sorted(pick)]).max(), sorted(pick))
    return best[1]


def write_ring(src: Path, out: Path, names: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    par = (src / "templeR_par.txt").read_text().splitlines()[1:]
    lines = [line for line in par if line.split(" ")[0] in names]
    (out / "templeR_par.txt").write_text(f"{len(lines)}\n" + "\n".join(lines) + "\n")
    for name in names:
        shutil.copy(src / name, out / name)


def epipolar_distance(xy_a: np.ndarray, xy_b: np.ndarray, K_a, K_b, b_from_a: np.ndarray) -> np.ndarray:
    """(m,) pixel distance of each xy_b from the true epipolar line of its xy_a (b_from_a: (4, 4))."""
    R, t = b_from_a[:3, :3], b_from_a[:3, 3]
    t_cross = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    F = np.linalg.inv(K_b).T @ t_cross @ R @ np.linalg.inv(K_a)
    lines = np.column_stack([xy_a, np.ones(len(xy_a))]) @ F.T
    return np.abs((lines * np.column_stack([xy_b, np.ones(len(xy_b))])).sum(1)) / np.linalg.norm(lines[:, :2], axis=1)


def across_gaps(images, views: list[int], angles: np.ndarray, n_gaps: int = 2) -> None:
    """SIFT across the ``n_gaps`` widest gaps of the ring ``views`` (module docstring)."""
    order = [views[k] for k in np.argsort(angles[views])]
    widths = gaps(angles[views])  # gap k lies between order[k] and order[k + 1]
    config = ClassicalConfig()
    ring = images.downscaled(config.max_side).subset(order)
    feats = extract_features(ring, config.max_keypoints, progress=False)
    T, K = ring.gt_cam_from_world, ring.gt_K
    for k in np.argsort(widths)[::-1][:n_gaps]:
        a, b = sorted((int(k), int(k + 1) % len(order)))
        for ratio in (config.ratio, 0.9):
            ka, kb, _ = match_pairs([feats[a], feats[b]], ratio=ratio, progress=False)[(0, 1)]
            xy_a, xy_b = feats[a][0][ka], feats[b][0][kb]
            on_line = int((epipolar_distance(xy_a, xy_b, K[a], K[b], T[b] @ np.linalg.inv(T[a])) < 2.0).sum())
            geometry = two_view_depths(xy_a, xy_b, K[a], K[b], config.ransac_px, config.min_geometry_inliers,
                                       config.min_triangulation_deg) if len(ka) >= config.min_geometry_matches else None
            print(f"  across the {widths[k]:.0f}° gap, {ring.names[a]}–{ring.names[b]}, ratio {ratio}: "
                  f"{len(ka)} matches, {on_line} within 2 px of the true epipolar lines, two-view geometry: "
                  f"{'yes' if geometry is not None else 'no'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    args = parser.parse_args()
    root = os.environ.get("GMSFM_DATA")
    if not root:
        raise SystemExit("set GMSFM_DATA to the folder holding middlebury/ (see the README)")
    src = Path(root) / "middlebury" / "templeRing"
    images = load_dataset(src)
    angles = ring_angles(images.gt_cam_from_world)
    print(f"templeRing, {images.n_views} views: largest gap {gaps(angles).max():.1f}°")
    for name, views in (("temple_third", list(range(0, images.n_views, 3))),
                        ("temple_even", even_subset(angles, 16))):
        write_ring(src, args.out / name, [str(images.names[v]) for v in views])
        g = gaps(angles[views])
        print(f"{args.out / name}: {len(views)} views, gaps {g.min():.1f}–{g.max():.1f}° "
              f"(sorted: {', '.join(f'{x:.0f}' for x in np.sort(g)[::-1])})")
        if name == "temple_third":
            across_gaps(images, views, angles)


if __name__ == "__main__":
    main()
