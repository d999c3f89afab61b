"""Two sparse 16-view rings from templeRing, as folders that ``gmsfm-lite compare`` reads.

    GMSFM_DATA=... python benchmarks/sparse_rings.py OUT

Writes ``OUT/temple_third`` (every third view, from the first) and ``OUT/temple_even``
(the 16 views nearest to 16 directions 22.5 degrees apart around the ring, the offset
chosen to make the largest gap smallest), each with the PNGs and their lines of
``templeR_par.txt``, and prints each ring's gaps: the angles between neighbouring
camera centres seen from the ring's centre.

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


if __name__ == "__main__":
    main()
