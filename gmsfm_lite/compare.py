"""Side by side on real images: MASt3R-SfM, G-MASt3R-SfM (classical front end) and COLMAP.

``gmsfm-lite compare DATASET`` loads a dataset with ground truth, builds the scene
with the classical front end once, runs the chosen methods on it, runs COLMAP on
the same images at the same resolution, and prints one table: RRE, RTE, AUC@5,
SfM rate and wall time per method (for our methods the front end's time is
included). ``gmsfm-lite eth3d --root DIR`` does it for every ETH3D scene found,
with the paper's protocol, and averages over scenes as the paper's Table 1 does.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from .datasets import ImageSet, list_eth3d_scenes, load_dataset, load_eth3d_scene
from .errors import ConfigError
from .frontends.classical import ClassicalConfig, run_classical
from .metrics import protocol_pose_metrics, pruning_precision_recall
from .parallel import check_count
from .pipeline import PipelineConfig, run

METRIC_KEYS = ("rre_mean", "rte_mean", "auc5", "sfm_rate")
COMPARE_INTRINSICS = ("gt", "auto", "guess", "both")


def _focal_row(K: np.ndarray, images: ImageSet, source: str) -> dict:
    """The median focal (working px) a run assumed, its source and, with ground truth, its relative error."""
    f = float(np.median(0.5 * (K[:, 0, 0] + K[:, 1, 1])))
    out = {"focal_px": f, "source": source}
    if images.gt_K is not None:
        gt = float(np.median(0.5 * (images.gt_K[:, 0, 0] + images.gt_K[:, 1, 1])))
        out.update(gt_focal_px=gt, rel_error=f / gt - 1)
    return out


def _metrics(cam_from_world, registered, images: ImageSet) -> dict:
    # scene views only where some view is foreign (mixed-in views have no true pose here)
    outlier = images.gt_outlier if images.gt_outlier is not None and images.gt_outlier.any() else None
    return protocol_pose_metrics(cam_from_world, registered, images.gt_cam_from_world, outlier)


def compare_imageset(images: ImageSet, *, methods=("mast3r-sfm", "g-mast3r-sfm"), colmap: bool = True,
                     intrinsics: str = "gt", frontend: ClassicalConfig = ClassicalConfig(),
                     config: PipelineConfig = PipelineConfig(), workdir=None, device=None,
                     progress: bool = False, keep_results: bool = False, workers: int = 1) -> dict:
    """Every method on one image set with ground truth. Returns ``{method: row}``.

    Args:
        images: views with ``gt_cam_from_world`` (and ``gt_K`` for ``intrinsics="gt"``).
        methods: pipeline methods to run on the classical scene.
        colmap: also run COLMAP (needs pycolmap).
        intrinsics: "gt" — the front end and COLMAP both use the true intrinsics;
            "auto" — the front end estimates the focal from the images, COLMAP calibrates
            itself from its own default prior (the uncalibrated case);
            "guess" — the front end assumes the guess, COLMAP calibrates itself;
            "both" — "gt" and then "auto", rows named ``"METHOD (gt K)"`` and ``"METHOD (auto)"``
            (COLMAP's: ``"colmap (gt K)"``, ``"colmap (own prior)"``).
        keep_results: also keep each method's ``RunResult`` (``row["result"]``) and the classical
            scene (``row["scene"]``), and COLMAP's ``Reconstruction`` (``row["reconstruction"]``), e.g.
            for :mod:`~gmsfm_lite.scene3d`; such rows are not JSON (reports leave it off).
        workers: 1 — one run after another, COLMAP on every core; 2 or more — COLMAP runs on a
            thread beside our methods with ``workers - 1`` threads of its own. Our rows do not
            change (COLMAP's may, with its thread count); each row's ``seconds`` is then wall time
            while the other runs share the CPU.
    """
    if images.gt_cam_from_world is None:
        raise ConfigError("comparing methods needs a dataset with ground-truth poses")
    if intrinsics not in COMPARE_INTRINSICS:
        raise ConfigError(f"intrinsics must be one of {COMPARE_INTRINSICS}, got {intrinsics!r}")
    if intrinsics == "both":
        args = dict(methods=methods, colmap=colmap, frontend=frontend, config=config, workdir=workdir, device=device,
                    progress=progress, keep_results=keep_results, workers=workers)
        rows = {}
        for mode, ours, theirs in (("gt", "gt K", "gt K"), ("auto", "auto", "own prior")):
            for name, row in compare_imageset(images, intrinsics=mode, **args).items():
                rows[f"{name} ({theirs if name == 'colmap' else ours})"] = row
        return rows
    check_count(workers)
    images = images.downscaled(frontend.max_side)
    with ThreadPoolExecutor(max_workers=1) as pool:
        # pycolmap releases the GIL, so a thread is enough to put COLMAP on the other core
        beside = pool.submit(_colmap_row, images, intrinsics, workdir, workers - 1, keep_results, progress) \
            if colmap and workers > 1 else None
        rows = _our_rows(images, methods, intrinsics, frontend, config, device, progress, keep_results)
        if colmap:
            rows["colmap"] = beside.result() if beside is not None else \
                _colmap_row(images, intrinsics, workdir, -1, keep_results, progress)
    return rows


def _our_rows(images, methods, intrinsics, frontend, config, device, progress, keep_results) -> dict:
    """The classical front end once, then each method on its scene."""
    rows = {}
    t0 = time.perf_counter()
    front = run_classical(images, replace(frontend, max_side=None), intrinsics=intrinsics, progress=progress)
    front_seconds = time.perf_counter() - t0
    for method in methods:
        result = run(front.scene, method, config, device=device, progress=progress)
        recon = result.reconstruction
        row = {"metrics": _metrics(recon.cam_from_world, recon.registered, images),
               "registered": int(recon.n_registered), "n_views": images.n_views,
               "seconds": front_seconds + result.timings["total"], "frontend_seconds": front_seconds,
               "solver": result.solver}
        if images.gt_outlier is not None and images.gt_outlier.any():
            p, r = pruning_precision_recall(recon.pruned, images.gt_outlier)
            row["pruning"] = {"precision": p, "recall": r, "pruned": int(recon.pruned.sum())}
        row["focal"] = _focal_row(front.K, images, front.intrinsics_source)
        if keep_results:
            row.update(result=result, scene=front.scene)
        rows[method] = row
    return rows


def _colmap_row(images, intrinsics, workdir, num_threads, keep_results, log) -> dict:
    """COLMAP on the same images: its true pinhole cameras held ("gt") or its own default prior, refined."""
    from .colmap_baseline import run_colmap

    work = Path(workdir) if workdir is not None else Path.cwd() / ".colmap-work"
    c = run_colmap(images, work, intrinsics="gt" if intrinsics == "gt" else "auto", num_threads=num_threads, log=log)
    row = {"metrics": _metrics(c.reconstruction.cam_from_world, c.reconstruction.registered, images),
           "registered": int(c.reconstruction.n_registered), "n_views": images.n_views,
           "seconds": c.seconds["total"]}
    reg = c.reconstruction.registered
    if reg.any():
        row["focal"] = _focal_row(c.reconstruction.K[reg], images.subset(np.flatnonzero(reg)),
                                  "ground truth" if intrinsics == "gt" else "COLMAP's own prior, refined")
    if keep_results:
        row["reconstruction"] = c.reconstruction
    return row


def table(rows: dict, protocol: str = "paper") -> str:
    """A markdown table of RRE, RTE, AUC@5, SfM rate, registered views, the focal used and wall time."""
    lines = ["| method | RRE ° (median) | RTE ° (median) | AUC@5 | SfM rate % | registered | focal px (error) | time s |",
             "|---|---|---|---|---|---|---|---|"]
    for method, row in rows.items():
        m = row["metrics"].get(protocol, row["metrics"]["paper"])
        focal = row.get("focal")
        ftext = "" if focal is None else f"{focal['focal_px']:.0f}" + (
            f" ({100 * focal['rel_error']:+.1f} %)" if "rel_error" in focal else "")
        lines.append(f"| {method} | {m['rre_mean']:.3f} ({m['rre_median']:.3f}) | {m['rte_mean']:.3f} "
                     f"({m['rte_median']:.3f}) | {m['auc5']:.1f} | {m['sfm_rate']:.0f} | "
                     f"{row['registered']}/{row['n_views']} | {ftext} | {row['seconds']:.1f} |")
    return "\n".join(lines)


def compare_dataset(path, *, max_side: int = 640, max_images: int | None = 50, mix_in=None, mix_count: int = 3,
                    camera_mode: str = "auto", pairs: str | None = None, **kwargs) -> dict:
    """:func:`compare_imageset` on a dataset folder (any layout ``datasets.load_dataset`` knows).

    ``mix_in``: another dataset whose first ``mix_count`` views are appended as planted
    outliers (e.g. lund_door views into templeRing). ``camera_mode``: the front end's
    (:func:`~gmsfm_lite.frontends.classical.camera_groups`). ``pairs``: the pair graph our front
    end matches (:mod:`gmsfm_lite.pairing`; None: its default for the number of views).
    """
    images = load_dataset(path, max_side=max_side, max_images=max_images)
    if mix_in is not None:
        images = images.with_foreign_views(load_dataset(mix_in, max_side=max_side), mix_count)
    return compare_imageset(images, frontend=ClassicalConfig(max_side=max_side, camera_mode=camera_mode, pairs=pairs),
                            **kwargs)


def eth3d(root, scenes=None, *, max_side: int = 640, out_dir=None, **kwargs) -> dict:
    """The paper's ETH3D protocol on every scene under ``root`` (or ``scenes``): Table 1 style.

    Each scene: at most 50 images (more: every second one), images downscaled to
    ``max_side``, every pair matched (the paper: "we estimate correspondences for all pairs
    of input images in all methods"), every method of :func:`compare_imageset`. Means over scenes.
    """
    names = list(scenes) if scenes else list_eth3d_scenes(root)
    if not names:
        raise ConfigError(f"no ETH3D scene (SCENE/images/dslr_images_undistorted + dslr_calibration_undistorted) under {root}")
    per_scene = {}
    for name in names:
        images = load_eth3d_scene(Path(root) / name, max_images=50, max_side=max_side)
        per_scene[name] = compare_imageset(images, frontend=ClassicalConfig(max_side=max_side, pairs="complete"),
                                           **kwargs)
    methods = list(next(iter(per_scene.values())))
    mean = {}
    for method in methods:
        rows = [per_scene[s][method] for s in names]
        metrics = {k: float(np.nanmean([r["metrics"]["paper"][k] if r["metrics"]["paper"][k] is not None else np.nan
                                         for r in rows])) for k in METRIC_KEYS}
        metrics.update(rre_median=float("nan"), rte_median=float("nan"))
        mean[method] = {"metrics": {"paper": metrics}, "registered": sum(r["registered"] for r in rows),
                        "n_views": sum(r["n_views"] for r in rows), "seconds": sum(r["seconds"] for r in rows)}
    report = {"scenes": names, "per_scene": per_scene, "mean": mean}
    if out_dir is not None:
        from .export import atomic_output_dir, to_jsonable

        with atomic_output_dir(out_dir, overwrite=True) as tmp:
            text = [f"# ETH3D protocol on {len(names)} scene(s): {', '.join(names)}", "",
                    "Mean over scenes (paper protocol):", "", table(mean), ""]
            for name in names:
                text += [f"## {name}", "", table(per_scene[name]), ""]
            (tmp / "eth3d.md").write_text("\n".join(text))
            (tmp / "eth3d.json").write_text(json.dumps(to_jsonable(report), indent=1) + "\n")
    return report
