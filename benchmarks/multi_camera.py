"""Several cameras (issue 27): a test set where every view has its own focal and size, with the true K known.

    python benchmarks/multi_camera.py [DATASET] [--out DIR] [--seed 0] [--no-compare] [--about centre|principal-point]

Each view of a calibrated dataset (default ``$GMSFM_DATA/middlebury/templeRing``; undistorted first where it
has lens distortion, e.g. ``$GMSFM_DATA/colmap/lund_door``; ``gmsfm_lite.datasets.multi_camera_set``) is cropped about its
centre to a random share of its size (0.6-1.0, a different field of view, as a zoom or another sensor
gives) and resized so that its long side is a random 320-640 px (a different focal in pixels). The true
intrinsics follow exactly (pixel centres at integers: ``x' = (x - x0 + 0.5) s - 0.5``), the poses are
the dataset's. The set is written as an ETH3D scene (``DIR/multicam_<name>``, one PINHOLE camera per
image), so ``gmsfm-lite predict`` / ``compare`` read it like any other. Then, unless ``--no-compare``,
``compare`` runs G-MASt3R-SfM with the true K and with the focal from the images (``--intrinsics auto``),
with either solver of Eq. 1 and Eq. 2 (Adam, the paper's, and LM: ``compare --solver lm``), COLMAP beside
the Adam runs, and once more with LM and the principal point free in Eq. 2; the script prints each view's
focal against the truth: the one the front end's pointmaps assume, and the one Eq. 2 ends with (it refines a
focal per view), and how far the principal point ends from the true one.

``--about principal-point`` crops each view about its true principal point instead (the largest window of
the drawn share that fits, centred on it to the pixel), so that every view's principal point lies at its
image centre, where the front end and Eq. 2 hold it: the focal per view is then the only intrinsic left
unknown, and the set measures several cameras apart from the principal point (templeRing's is 19 px off
its image centre, which costs the single-camera uncalibrated run too; docs/real-images.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np

from gmsfm_lite.compare import compare_imageset, table
from gmsfm_lite.datasets import load_dataset, load_eth3d_scene, multi_camera_set, write_eth3d_layout
from gmsfm_lite.pipeline import PipelineConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    data = os.environ.get("GMSFM_DATA")
    parser.add_argument("dataset", nargs="?", default=f"{data}/middlebury/templeRing" if data else None)
    parser.add_argument("--out", default=None, help="where the ETH3D scene goes (default: a temporary folder)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-compare", action="store_true", help="only write the set")
    parser.add_argument("--about", choices=("centre", "principal-point"), default="centre",
                        help="crop each view about its image centre (default) or its true principal point")
    args = parser.parse_args()
    if args.dataset is None:
        parser.error("no dataset given and GMSFM_DATA is not set (the real scenes live in ../shared/data)")
    source = load_dataset(args.dataset)
    root = Path(args.out or tempfile.mkdtemp(prefix="multicam-"))
    name = f"multicam_{Path(args.dataset).resolve().name}"
    cropped = multi_camera_set(source, root / "cropped", args.seed, about=args.about)
    scene_dir = write_eth3d_layout(cropped, root, name)
    f = 0.5 * (cropped.gt_K[:, 0, 0] + cropped.gt_K[:, 1, 1])
    off = np.linalg.norm(cropped.gt_K[:, :2, 2] - (cropped.image_sizes - 1) / 2, axis=1)
    print(f"{scene_dir}: {cropped.n_views} views, sizes {cropped.image_sizes[:, 0].min()}-"
          f"{cropped.image_sizes[:, 0].max()} px wide, true focal {f.min():.0f}-{f.max():.0f} px, principal point "
          f"{off.min():.1f}-{off.max():.1f} px from the image centre")
    if args.no_compare:
        return
    images = load_eth3d_scene(scene_dir, max_images=None)

    def focal_errors(K):
        err = np.abs(100 * (0.5 * (K[:, 0, 0] + K[:, 1, 1]) / f - 1))
        return f"median |error| {np.nanmedian(err):.1f} %, max {np.nanmax(err):.1f} %, {np.sum(err <= 3)} of {len(err)} within 3 %"

    def pp_errors(K):
        err = np.linalg.norm(K[:, :2, 2] - cropped.gt_K[:, :2, 2], axis=1)
        return f"median {np.nanmedian(err):.1f} px, max {np.nanmax(err):.1f} px"

    runs = [(solver, intrinsics, False) for solver in ("adam", "lm") for intrinsics in ("gt", "auto")]
    runs.append(("lm", "auto", True))  # Eq. 2 moves the principal point too (MASt3R-SfM's parameters)
    for solver, intrinsics, free_pp in runs:
        base = PipelineConfig()
        config = dataclasses.replace(base, ba=dataclasses.replace(base.ba, solver=solver,
                                                                  optimize_principal_point=free_pp),
                                     alignment=dataclasses.replace(base.alignment, solver=solver))
        rows = compare_imageset(images, methods=("g-mast3r-sfm",), intrinsics=intrinsics, config=config,
                                colmap=solver == "adam", workdir=root / "colmap", keep_results=True)
        ours = rows["g-mast3r-sfm"]
        print(f"\nsolver {solver}, intrinsics {intrinsics}" + (", principal point free" if free_pp else "")
              + f"\n{table(rows)}")
        K_end = ours["result"].reconstruction.K
        print(f"focal per view against the truth: the front end's {focal_errors(ours['scene'].intrinsics_K)}; "
              f"after Eq. 2 {focal_errors(K_end)}; principal point after Eq. 2 {pp_errors(K_end)}")


if __name__ == "__main__":
    main()
