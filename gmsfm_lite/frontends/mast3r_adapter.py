"""The outputs of a real MASt3R run, made elsewhere, as a scene file.

MASt3R-SfM's sparse global alignment keeps, per image, a *canonical* pointmap
(H, W, 3) in that image's own camera frame with a per-pixel confidence (H, W), and
per image pair the matched pixels of both images with a confidence per match.
This module turns exactly that into a :class:`~gmsfm_lite.scene.Scene`:

* every matched pixel becomes a keypoint of its view; the same pixel matched in
  several pairs is **one** keypoint, so matches of different pairs share per-view
  keypoints (what the alignment's tracks need);
* the keypoint's 3D point and confidence are the canonical pointmap and its
  confidence map at that pixel (coordinates rounded to the nearest pixel).

Input layout (``load_mast3r_folder`` / ``save_mast3r_folder``; NumPy only, no pickle)::

    RUN/
      views.npz                 names (N,) str, image_sizes (N, 2) int (W, H of the run's images)
                                optional: image_paths (N,) str relative to RUN/,
                                gt_K (N, 3, 3), gt_cam_from_world (N, 4, 4),
                                gt_points3d (Q, 3), gt_outlier (N,) bool
      pointmap_0000.npz         pts3d (H, W, 3) float, conf (H, W) float  -- view 0
      pointmap_0001.npz         ...
      matches_0000_0001.npz     xy_i (M, 2), xy_j (M, 2), conf (M,)       -- pair (0, 1)
      ...

Pixel coordinates are ``(x, y) = (column, row)`` in the run's image (the one the
pointmaps belong to, e.g. 512 x 384), with (0, 0) the centre of the top-left pixel
— a pixel index, which is how MASt3R's grid-seeded matches come out. ``docs/real-images.md``
shows how to write this layout from a MASt3R run.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..datasets import ImageSet, require_folder, scale_intrinsics
from ..errors import ConfigError, DatasetError
from ..scene import ArchiveProblem, Scene, read_npz_members

#: the optional arrays of views.npz
VIEW_OPTIONAL = ("image_paths", "gt_K", "gt_cam_from_world", "gt_points3d", "gt_outlier")
_MATCH_FILE = re.compile(r"matches_(\d+)_(\d+)\.npz")


def _pair_pixel_indices(pair_matches: Mapping, names: list[str], sizes: np.ndarray) -> dict[tuple[int, int], list]:
    """Every pair's matches as linear pixel indices, oriented ``i < j``: ``{(i, j): [(lin_i, lin_j, conf), ...]}``
    (a pair given twice, once each way round, has two entries). Raises DatasetError naming the pair at fault."""
    n = len(names)
    merged: dict[tuple[int, int], list] = {}
    for key, value in pair_matches.items():
        try:
            i, j = (int(x) for x in key)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"pair key {key!r} must be two view indices") from exc
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise DatasetError(f"pair ({i}, {j}): view indices must be distinct and lie in [0, {n})")
        if len(value) != 3:
            raise DatasetError(f"pair ({i}, {j}): expected (xy_i, xy_j, conf)")
        xy_i, xy_j, c = (np.asarray(a, dtype=np.float64) for a in value)
        m = len(c)
        if xy_i.shape != (m, 2) or xy_j.shape != (m, 2) or c.shape != (m,):
            raise DatasetError(f"pair ({i}, {j}): xy_i, xy_j must be (M, 2) and conf (M,) with one M, got "
                               f"{xy_i.shape}, {xy_j.shape}, {c.shape}")
        if not (np.isfinite(xy_i).all() and np.isfinite(xy_j).all() and np.isfinite(c).all()):
            raise DatasetError(f"pair ({i}, {j}): matches must be finite")
        if (c < 0).any():
            raise DatasetError(f"pair ({i}, {j}): match confidences must be >= 0")
        lin_i = _pixel_index(xy_i, sizes[i], f"pair ({i}, {j}) xy_i (view {names[i]})")
        lin_j = _pixel_index(xy_j, sizes[j], f"pair ({i}, {j}) xy_j (view {names[j]})")
        if i > j:
            i, j, lin_i, lin_j = j, i, lin_j, lin_i
        merged.setdefault((i, j), []).append((lin_i, lin_j, c))

    return merged


def scene_from_mast3r_arrays(
    view_names: Sequence[str],
    image_sizes: np.ndarray,
    pointmaps: Sequence[np.ndarray],
    pointmap_conf: Sequence[np.ndarray],
    pair_matches: Mapping[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]],
    *,
    gt_K: np.ndarray | None = None,
    gt_cam_from_world: np.ndarray | None = None,
    gt_points3d: np.ndarray | None = None,
    gt_outlier: np.ndarray | None = None,
    image_paths: Sequence[str] | None = None,
) -> Scene:
    """Build a scene from a MASt3R run's canonical pointmaps and pairwise matches.

    Args:
        view_names: (N,) unique names.
        image_sizes: (N, 2) width and height of the run's images; pointmap n must be
            (H_n, W_n, 3).
        pointmaps: N arrays (H, W, 3), each in its view's own camera frame.
        pointmap_conf: N arrays (H, W), confidences >= 0 (MASt3R's are >= 1).
        pair_matches: ``{(i, j): (xy_i (M, 2), xy_j (M, 2), conf (M,))}``. A key with
            ``i > j`` is flipped; if both (i, j) and (j, i) are given they are merged.
            Two matches of a pair that land on the same two pixels are kept once
            (the larger confidence).
        gt_*, image_paths: optional ground truth and image files (scene-format keys).

    Matches touching a pointmap value that is not finite (a writer may mark invalid
    pixels with NaN) are dropped. Raises DatasetError naming the view or pair at
    fault for shapes, out-of-image pixels or negative confidences.
    """
    names = [str(s) for s in view_names]
    n = len(names)
    sizes = np.asarray(image_sizes)
    if sizes.shape != (n, 2) or sizes.dtype.kind not in "iu" or (sizes <= 0).any():
        raise DatasetError(f"image_sizes must be ({n}, 2) positive integers, got shape {sizes.shape}")
    if len(pointmaps) != n or len(pointmap_conf) != n:
        raise DatasetError(f"need one pointmap and one confidence map per view ({n}), got "
                           f"{len(pointmaps)} and {len(pointmap_conf)}")
    pts, confs = [], []
    for v in range(n):
        w, h = (int(x) for x in sizes[v])
        P = np.asarray(pointmaps[v], dtype=np.float64)
        C = np.asarray(pointmap_conf[v], dtype=np.float64)
        if P.shape != (h, w, 3):
            raise DatasetError(f"view {v} ({names[v]}): pointmap must be ({h}, {w}, 3) for a {w}x{h} image, got {P.shape}")
        if C.shape != (h, w):
            raise DatasetError(f"view {v} ({names[v]}): confidence map must be ({h}, {w}), got {C.shape}")
        if (C[np.isfinite(C)] < 0).any():
            raise DatasetError(f"view {v} ({names[v]}): confidences must be >= 0")
        pts.append(P)
        confs.append(C)

    merged = _pair_pixel_indices(pair_matches, names, sizes)
    pairs = sorted(merged)
    per_pair = {}
    for p in pairs:
        li = np.concatenate([x[0] for x in merged[p]])
        lj = np.concatenate([x[1] for x in merged[p]])
        c = np.concatenate([x[2] for x in merged[p]])
        i, j = p
        ok = np.isfinite(pts[i].reshape(-1, 3)[li]).all(1) & np.isfinite(pts[j].reshape(-1, 3)[lj]).all(1)
        ok &= np.isfinite(confs[i].reshape(-1)[li]) & np.isfinite(confs[j].reshape(-1)[lj])
        li, lj, c = li[ok], lj[ok], c[ok]
        # one match per (pixel in i, pixel in j): keep the most confident
        order = np.lexsort((-c, lj, li))
        li, lj, c = li[order], lj[order], c[order]
        first = np.ones(len(li), bool)
        first[1:] = (li[1:] != li[:-1]) | (lj[1:] != lj[:-1])
        if first.any():
            per_pair[p] = (li[first], lj[first], c[first])
    pairs = [p for p in pairs if p in per_pair]

    # per-view keypoints: the distinct matched pixels, in raster order
    pixels = [[] for _ in range(n)]
    for (i, j), (li, lj, _) in per_pair.items():
        pixels[i].append(li)
        pixels[j].append(lj)
    kp_pixels = [np.unique(np.concatenate(p)) if p else np.zeros(0, np.int64) for p in pixels]
    offsets = np.concatenate([[0], np.cumsum([len(k) for k in kp_pixels])]).astype(np.int64)
    kp_xy, kp_pts, kp_conf = [], [], []
    for v in range(n):
        w = int(sizes[v][0])
        lin = kp_pixels[v]
        kp_xy.append(np.column_stack([lin % w, lin // w]).astype(np.float64))
        kp_pts.append(pts[v].reshape(-1, 3)[lin])
        kp_conf.append(confs[v].reshape(-1)[lin])
    match_kp, match_conf, match_offsets = [], [], [0]
    for (i, j) in pairs:
        li, lj, c = per_pair[(i, j)]
        match_kp.append(np.column_stack([offsets[i] + np.searchsorted(kp_pixels[i], li),
                                         offsets[j] + np.searchsorted(kp_pixels[j], lj)]))
        match_conf.append(c)
        match_offsets.append(match_offsets[-1] + len(c))
    return Scene(
        view_names=np.array(names), image_sizes=sizes.astype(np.int64), kp_offsets=offsets,
        kp_xy=np.concatenate(kp_xy).reshape(-1, 2), kp_pts3d=np.concatenate(kp_pts).reshape(-1, 3),
        kp_conf=np.concatenate(kp_conf), pair_index=np.array(pairs, np.int64).reshape(-1, 2),
        match_offsets=np.array(match_offsets, np.int64),
        match_kp=np.concatenate(match_kp).reshape(-1, 2) if match_kp else np.zeros((0, 2), np.int64),
        match_conf=np.concatenate(match_conf) if match_conf else np.zeros(0),
        gt_K=gt_K, gt_cam_from_world=gt_cam_from_world, gt_points3d=gt_points3d, gt_outlier=gt_outlier,
        image_paths=None if image_paths is None else np.array([str(s) for s in image_paths]),
    )


def _pixel_index(xy: np.ndarray, size, what: str) -> np.ndarray:
    """(M,) linear index ``row * W + col`` of the nearest pixel; refuses pixels outside the image."""
    w, h = int(size[0]), int(size[1])
    col = np.rint(xy[:, 0]).astype(np.int64)
    row = np.rint(xy[:, 1]).astype(np.int64)
    bad = (col < 0) | (col >= w) | (row < 0) | (row >= h)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise DatasetError(f"{what}: pixel {tuple(xy[k])} lies outside the {w}x{h} image")
    return row * w + col


def intrinsics_for_run(imageset: ImageSet, run_sizes: np.ndarray) -> np.ndarray:
    """(N, 3, 3) true intrinsics of ``imageset`` in the pixel frame of a MASt3R run.

    Assumes the run resized each image so its long side became the run image's
    long side (aspect kept, sizes rounded) and then cropped the centre to the run's
    size, which is what MASt3R's image loader does at 512 px (the long side, 512, is
    a multiple of 16 and is not cropped). The crop offset is ``(resized - run) // 2``
    per axis. Needs ``imageset.gt_K`` at the files' size or any downscale of it.
    """
    if imageset.gt_K is None:
        raise ConfigError(f"{imageset.source or 'the image set'} has no true intrinsics")
    run_sizes = np.asarray(run_sizes, dtype=np.int64).reshape(-1, 2)
    out = []
    for v in range(imageset.n_views):
        w0, h0 = imageset.image_sizes[v]
        long_run = int(run_sizes[v].max())
        s = long_run / max(w0, h0)
        rw, rh = max(1, int(round(w0 * s))), max(1, int(round(h0 * s)))
        K = scale_intrinsics(imageset.gt_K[v], rw / w0, rh / h0)
        dx, dy = (rw - int(run_sizes[v][0])) // 2, (rh - int(run_sizes[v][1])) // 2
        if dx < 0 or dy < 0:
            raise ConfigError(f"view {imageset.names[v]}: run size {tuple(run_sizes[v])} is not a centre crop "
                              f"of the resized {rw}x{rh} image")
        K[0, 2] -= dx
        K[1, 2] -= dy
        out.append(K)
    return np.stack(out)


def save_mast3r_folder(folder: str | os.PathLike, view_names: Sequence[str], image_sizes: np.ndarray,
                       pointmaps: Sequence[np.ndarray], pointmap_conf: Sequence[np.ndarray],
                       pair_matches: Mapping[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]],
                       **optional: np.ndarray) -> Path:
    """Write the layout :func:`load_mast3r_folder` reads (module docstring). Returns the folder.

    ``optional``: image_paths, gt_K, gt_cam_from_world, gt_points3d, gt_outlier.
    """
    allowed = set(VIEW_OPTIONAL)
    unknown = set(optional) - allowed
    if unknown:
        raise ConfigError(f"unknown optional arrays {sorted(unknown)}; allowed: {sorted(allowed)}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    extra = {k: np.asarray(v) for k, v in optional.items() if v is not None}
    np.savez(folder / "views.npz", names=np.array([str(s) for s in view_names]),
             image_sizes=np.asarray(image_sizes, dtype=np.int64), **extra)
    for v, (P, C) in enumerate(zip(pointmaps, pointmap_conf)):
        np.savez(folder / f"pointmap_{v:04d}.npz", pts3d=np.asarray(P), conf=np.asarray(C))
    for (i, j), (xy_i, xy_j, c) in pair_matches.items():
        np.savez(folder / f"matches_{int(i):04d}_{int(j):04d}.npz", xy_i=np.asarray(xy_i), xy_j=np.asarray(xy_j),
                 conf=np.asarray(c))
    return folder


def _load_npz(path: Path, keys: Sequence[str], optional: Sequence[str] = (),
              shapes: dict[str, tuple] | None = None) -> dict[str, np.ndarray]:
    """The arrays ``keys`` (required) and ``optional`` of one run file, read safely (headers and
    sizes checked before any data, :func:`~gmsfm_lite.scene.read_npz_members`); others are not read."""
    if not path.is_file():
        raise DatasetError(f"MASt3R run file missing: {path}")
    try:
        arrays = read_npz_members(path, tuple(keys) + tuple(optional), shapes)
    except ArchiveProblem as exc:
        where = f"array '{exc.key}'" if exc.key is not None else "file"
        raise DatasetError(f"{path}: {where}: {exc.problem}") from exc
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise DatasetError(f"{path} lacks the arrays {missing}")
    return arrays


def load_mast3r_folder(folder: str | os.PathLike, imageset: ImageSet | None = None,
                       scene_path: str | os.PathLike | None = None) -> Scene:
    """Read a MASt3R run in the documented folder layout and build its scene.

    Args:
        folder: the run folder (module docstring).
        imageset: optional dataset of the same images (matched by view name) whose
            ground truth is attached: poses and points as they are, intrinsics moved
            into the run's pixel frame by :func:`intrinsics_for_run`, image paths from it.
            Without it, ground truth and image paths come from ``views.npz`` if present.
        scene_path: the file the scene will be written to (image paths are made
            relative to its folder).
    """
    folder = require_folder(folder, "MASt3R run folder")
    views = _load_npz(folder / "views.npz", ("names", "image_sizes"), VIEW_OPTIONAL)
    names = [str(s) for s in views["names"].reshape(-1)]
    n = len(names)
    sizes = views["image_sizes"].reshape(-1, 2) if views["image_sizes"].size == 2 * n else None
    known = sizes is not None and sizes.dtype.kind in "iu" and bool((sizes > 0).all())  # else refused below
    pms, cms = [], []
    for v in range(n):
        hw = (int(sizes[v, 1]), int(sizes[v, 0])) if known else (None, None)
        z = _load_npz(folder / f"pointmap_{v:04d}.npz", ("pts3d", "conf"), (),
                      {"pts3d": hw + (3,), "conf": hw})  # a pointmap is as large as its image, no larger
        pms.append(z["pts3d"])
        cms.append(z["conf"])
    matches = {}
    for path in sorted(folder.glob("matches_*.npz")):
        hit = _MATCH_FILE.fullmatch(path.name)
        if not hit:
            raise DatasetError(f"{path.name}: match files must be named matches_IIII_JJJJ.npz")
        z = _load_npz(path, ("xy_i", "xy_j", "conf"), (), {"xy_i": ("M", 2), "xy_j": ("M", 2), "conf": ("M",)})
        key = (int(hit.group(1)), int(hit.group(2)))
        if key in matches:
            raise DatasetError(f"pair {key} appears in two match files")
        matches[key] = (z["xy_i"], z["xy_j"], z["conf"])
    if not matches:
        raise DatasetError(f"{folder} holds no matches_IIII_JJJJ.npz files")

    gt = {k: views[k] for k in ("gt_K", "gt_cam_from_world", "gt_points3d", "gt_outlier") if k in views}
    image_paths = None
    if "image_paths" in views:
        absolute = [(folder / str(p)).resolve() for p in views["image_paths"].reshape(-1)]
        base = Path(scene_path).resolve().parent if scene_path is not None else None
        image_paths = [os.path.relpath(p, base) if base is not None else str(p) for p in absolute]
    if imageset is not None:
        index = {s: k for k, s in enumerate(imageset.names.tolist())}
        missing = [s for s in names if s not in index]
        if missing:
            raise DatasetError(f"views {missing[:3]} of the run are not in {imageset.source or 'the image set'}")
        sub = imageset.subset([index[s] for s in names])
        gt = {"gt_cam_from_world": sub.gt_cam_from_world, "gt_points3d": sub.gt_points3d,
              "gt_outlier": sub.gt_outlier,
              "gt_K": intrinsics_for_run(sub, views["image_sizes"]) if sub.gt_K is not None else None}
        image_paths = sub.relative_paths(scene_path) if scene_path is not None else sub.paths
    return scene_from_mast3r_arrays(names, views["image_sizes"], pms, cms, matches, image_paths=image_paths, **gt)
