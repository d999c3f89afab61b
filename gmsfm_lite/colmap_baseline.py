"""The tool users would otherwise pick: COLMAP (through pycolmap) on the same images.

``run_colmap`` writes the images at the working resolution into a work folder,
extracts SIFT, matches every pair, runs COLMAP's incremental mapper and reads the
largest model back as a :class:`~gmsfm_lite.reconstruction.Reconstruction` over the
image set's views (views COLMAP did not register are unregistered).

pycolmap is an optional extra (``pip install gmsfm-lite[colmap]``); importing this
module works without it, calling :func:`run_colmap` then raises a clear error.
"""

from __future__ import annotations

import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .datasets import ImageSet
from .errors import ConfigError, GmsfmError
from .export import check_output_dir, mark_output_dir
from .reconstruction import Reconstruction


@dataclass
class ColmapRun:
    reconstruction: Reconstruction
    seconds: dict


def _pycolmap():
    try:
        import pycolmap
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise GmsfmError("the COLMAP baseline needs pycolmap: pip install 'gmsfm-lite[colmap]'") from exc
    return pycolmap


def run_colmap(images: ImageSet, workdir, *, intrinsics: str = "auto", max_features: int = 8192,
               num_threads: int = -1, seed: int = 0, log: bool = True) -> ColmapRun:
    """COLMAP SfM (SIFT, exhaustive matching, incremental mapping) on ``images``.

    Args:
        images: the views (already at the working resolution).
        workdir: scratch folder, replaced if gmsfm-lite made it (its marker file), else refused.
        intrinsics: "auto" — one SIMPLE_RADIAL camera that COLMAP calibrates itself;
            "gt" — the image set's true pinhole intrinsics, held fixed.
        max_features: SIFT features per image.
        num_threads: COLMAP threads (-1: all cores).
        seed: COLMAP's random seed.
        log: False silences COLMAP's own log (thousands of lines on a large set) but its errors.
    """
    pycolmap = _pycolmap()
    if intrinsics not in ("auto", "gt"):
        raise ConfigError(f"intrinsics must be 'auto' or 'gt', got {intrinsics!r}")
    if intrinsics == "gt" and images.gt_K is None:
        raise ConfigError("intrinsics='gt' needs an image set with ground-truth intrinsics")
    work = Path(workdir)
    check_output_dir(work, overwrite=True)  # never delete a folder of the user's
    if work.exists():
        shutil.rmtree(work)
    image_dir = work / "images"
    image_dir.mkdir(parents=True)
    mark_output_dir(work)
    files = []
    for v in range(images.n_views):
        name = f"{v:05d}.png"  # COLMAP keys images by file name: ours are unique and safe
        cv2.imwrite(str(image_dir / name), images.read_image(v))
        files.append(name)
    with _colmap_log(pycolmap, log):
        seconds = {}
        t0 = time.perf_counter()
        reader = pycolmap.ImageReaderOptions()
        # its own prior: one camera when every image has one size, else one camera per image (the images
        # written here carry no EXIF; COLMAP's AUTO mode gave every same-size templeRing view its own camera)
        one_size = bool((images.image_sizes == images.image_sizes[0]).all())
        mode = pycolmap.CameraMode.SINGLE if one_size else pycolmap.CameraMode.PER_IMAGE
        if intrinsics == "gt":
            # one camera per image: views may differ in size or calibration
            mode = pycolmap.CameraMode.PER_IMAGE
            reader.camera_model = "PINHOLE"
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = num_threads
        extraction.sift.max_num_features = max_features
        db = work / "database.db"
        pycolmap.extract_features(db, image_dir, image_names=files, camera_mode=mode, reader_options=reader,
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
        if intrinsics == "gt":
            _write_known_cameras(pycolmap, db, images, files)
        seconds["features"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads = num_threads
        pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
        seconds["matching"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = num_threads
        options.random_seed = seed
        if intrinsics == "gt":
            options.ba_refine_focal_length = False
            options.ba_refine_principal_point = False
            options.ba_refine_extra_params = False
        models = pycolmap.incremental_mapping(db, image_dir, work / "sparse", options)
        seconds["mapping"] = time.perf_counter() - t0
        seconds["total"] = sum(seconds.values())
        return ColmapRun(_to_reconstruction(models, images, files), seconds)


@contextmanager
def _colmap_log(pycolmap, log: bool):
    """COLMAP's own log as it is (``log``) or errors only, restored afterwards."""
    before = pycolmap.logging.minloglevel
    if not log:
        pycolmap.logging.minloglevel = 2  # glog: errors only
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = before


def _write_known_cameras(pycolmap, db_path, images: ImageSet, files):
    """Replace the extracted cameras by the true pinhole intrinsics (COLMAP's corner pixel convention)."""
    db = pycolmap.Database.open(str(db_path))
    try:
        for image in db.read_all_images():
            v = files.index(image.name)
            K = images.gt_K[v]
            camera = db.read_camera(image.camera_id)
            camera.params = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
            camera.has_prior_focal_length = True
            db.update_camera(camera)
    finally:
        db.close()


def _to_reconstruction(models: dict, images: ImageSet, files) -> Reconstruction:
    n = images.n_views
    T = np.full((n, 4, 4), np.nan)
    K = np.full((n, 3, 3), np.nan)
    registered = np.zeros(n, bool)
    points = np.zeros((0, 3))
    if models:
        rec = max(models.values(), key=lambda r: r.num_reg_images())
        index = {name: v for v, name in enumerate(files)}
        for image in rec.images.values():
            if not image.has_pose or image.name not in index:
                continue
            v = index[image.name]
            T[v] = np.vstack([image.cam_from_world().matrix(), [0, 0, 0, 1]])
            Kc = np.array(rec.cameras[image.camera_id].calibration_matrix(), dtype=np.float64)
            Kc[0, 2] -= 0.5
            Kc[1, 2] -= 0.5
            K[v] = Kc
            registered[v] = True
        points = np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)
    return Reconstruction(view_names=np.asarray(images.names), image_sizes=np.asarray(images.image_sizes),
                          K=K, cam_from_world=T, registered=registered, pruned=np.zeros(n, bool),
                          points3d=points, track_offsets=np.zeros(len(points) + 1, np.int64))
