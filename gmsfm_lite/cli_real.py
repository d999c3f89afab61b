"""The ``predict`` command: real images (or a real MASt3R run) in, a scene file out.

``gmsfm_lite.cli.build_parser`` adds it with ``cli_real.add_commands(sub)``::

    gmsfm-lite predict IMAGES_OR_DATASET --frontend classical --out scene.npz [--max-side 640]
                       [--intrinsics auto|guess|gt|FOCAL] [--mix-in OTHER_DATASET --mix-count 3]
    gmsfm-lite predict MAST3R_RUN --frontend mast3r --out scene.npz [--gt-dataset DATASET]

The dataset kind is detected (:func:`gmsfm_lite.datasets.detect_dataset`): a
Middlebury ``*_par.txt`` or its folder, an ETH3D scene folder, a COLMAP dataset
folder (``images/`` + ``colmap_ground_truth/`` or ``sparse/``) or a plain folder of
images. ``docs/real-images.md`` explains the front ends.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .cli_args import add_camera_mode, add_pairs, number, say, warnings_to_stderr
from .errors import ConfigError


def _intrinsics_arg(text: str):
    """``--intrinsics``: 'auto', 'guess', 'gt' or a focal length in pixels (finite, > 0)."""
    if text in ("auto", "guess", "gt"):
        return text
    try:
        return number(float, 0, low_open=True)(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"'auto', 'guess', 'gt' or a focal length in pixels: {exc}") from None


def _cmd_predict(args) -> int:
    import dataclasses

    from .datasets import load_dataset
    from .export import check_output_file
    from .scene import write_scene

    out = Path(args.out)
    check_output_file(out, args.overwrite)
    if args.frontend == "mast3r":
        from .frontends.mast3r_adapter import load_mast3r_folder

        if args.mix_in:
            raise ConfigError("--mix-in needs the classical front end (a MASt3R run fixes its views)")
        with warnings_to_stderr() as notes:  # kept in the scene file as well
            gt = load_dataset(args.gt_dataset, max_images=None) if args.gt_dataset else None
            scene = load_mast3r_folder(args.input, imageset=gt, scene_path=out)
        write_scene(_with_warnings(scene, notes), out)
        say(f"wrote {out} (MASt3R run {args.input})")
        say(scene.summary())
        return 0

    from .frontends.classical import ClassicalConfig, run_classical

    if args.gt_dataset:
        raise ConfigError("--gt-dataset is for --frontend mast3r; the classical front end reads the dataset itself")
    with warnings_to_stderr() as notes:  # kept in the scene file as well
        images = load_dataset(args.input, max_side=args.max_side, max_images=args.max_images)
        if args.mix_in:
            other = load_dataset(args.mix_in, max_side=args.max_side, max_images=args.max_images)
            images = images.with_foreign_views(other, args.mix_count)
        cfg = ClassicalConfig()
        cfg = dataclasses.replace(cfg, max_side=args.max_side, max_keypoints=args.max_keypoints,
                                  camera_mode=args.camera_mode, pairs=args.pairs)
        say(f"{images.source}: {images.n_views} views")
        result = run_classical(images, cfg, intrinsics=args.intrinsics, scene_path=out, progress=not args.quiet)
    write_scene(_with_warnings(result.scene, notes), out)
    t = result.timings
    say(f"wrote {out}: features {t['features']:.1f} s, matching {t['matching']:.1f} s, "
        f"{'focal ' + format(t['focal'], '.1f') + ' s, ' if 'focal' in t else ''}geometry {t['geometry']:.1f} s, "
        f"total {t['total']:.1f} s")
    n = result.scene.n_views
    say(f"pairs matched: {result.pair_graph}, {result.n_chosen} of the {n * (n - 1) // 2} pairs")
    say(f"intrinsics the pointmaps assume: {result.intrinsics_source}")
    say(result.scene.summary())
    return 0


def _with_warnings(scene, notes: list[str]):
    """The scene carrying the front end's warnings, so that ``run`` repeats them in its report.json."""
    return scene.replace(frontend_warnings=np.array(notes, dtype=str)) if notes else scene


def add_commands(subparsers) -> None:
    """Add ``predict`` to the ``gmsfm-lite`` sub-command parsers (``argparse`` subparsers)."""
    p = subparsers.add_parser(
        "predict", help="real images or a MASt3R run -> scene file",
        description="Build a scene file from real images with the classical SIFT front end, or from the "
                    "saved outputs of a real MASt3R run (docs/real-images.md).")
    p.add_argument("input", metavar="IMAGES_OR_DATASET",
                   help="Middlebury *_par.txt or folder, ETH3D scene folder, COLMAP dataset folder "
                        "(images/ + colmap_ground_truth/ or sparse/), a folder of images, "
                        "or (with --frontend mast3r) a MASt3R run folder")
    p.add_argument("--frontend", choices=["classical", "mast3r"], default="classical",
                   help="classical: SIFT + matching of the chosen pairs (--pairs) + triangulated pointmaps (default); "
                        "mast3r: convert a saved MASt3R run")
    p.add_argument("--out", required=True, help="output scene file (.npz)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--max-side", type=number(int, 32), default=640,
                   help="working resolution: longest image side in pixels (default 640)")
    p.add_argument("--max-keypoints", type=number(int, 8), default=2048, help="SIFT keypoints per view (default 2048)")
    p.add_argument("--intrinsics", type=_intrinsics_arg, default="auto",
                   help="what the pointmaps assume: 'auto' (focal estimated from the images, with the guess as "
                        "prior; default), 'guess' (EXIF 35 mm-equivalent focal, else 1.2 x longest side), "
                        "'gt' (the dataset's calibration) or a focal length in pixels of the image files")
    add_camera_mode(p, "which views share a camera (one focal) with --intrinsics auto: 'auto' (same file size and "
                       "EXIF camera; default), 'single' (all views), 'per-image' (each view its own: photos from "
                       "many cameras; those without EXIF are swept as one field of view and Eq. 2 refines a focal "
                       "per view, with LM: run's default --solver auto takes it there, docs/real-images.md)")
    add_pairs(p, "which pairs get matched: 'complete' (every pair), 'swin-W' (each image with the next W in "
                 "name order: ordered captures; 'swin-W-cyclic' closes the loop), 'retrieval-K' (each image with "
                 "its K most similar by a VLAD descriptor, plus keyframes); default: complete up to 30 images "
                 "(60 where most focals are left to Eq. 2: each image its own camera, no EXIF focal), retrieval-10 "
                 "above (docs/scaling.md)")
    p.add_argument("--max-images", type=number(int, 1), default=50,
                   help="ETH3D protocol: a scene with more images keeps every second one (default 50)")
    p.add_argument("--mix-in", metavar="OTHER_DATASET",
                   help="append views of another dataset, flagged as planted outliers (gt_outlier)")
    p.add_argument("--mix-count", type=number(int, 1), default=3, help="how many views to mix in (default 3)")
    p.add_argument("--gt-dataset", metavar="DATASET",
                   help="with --frontend mast3r: dataset of the same images whose ground truth to attach")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_predict)
