"""Writing results: an output folder with a COLMAP model, a PLY point cloud, a GLB scene and a report.

``write_outputs`` builds the whole folder under a temporary name beside the target
and renames it into place only when everything is written, so a crash never
leaves a half-written model where a reader would look.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .colmap_io import write_colmap
from .errors import OutputExistsError


def check_output_dir(path, overwrite: bool = False) -> None:
    """Raise OutputExistsError if ``path`` exists and is not an empty folder (unless ``overwrite``)."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())) and not overwrite:
        raise OutputExistsError(f"output directory {path} exists and is not empty; pass --overwrite to replace it")


@contextmanager
def atomic_output_dir(path, overwrite: bool = False):
    """Yield a temporary folder that becomes ``path`` when the block finishes without error.

    Raises OutputExistsError if ``path`` exists and is not empty, unless ``overwrite``.
    """
    path = Path(path)
    check_output_dir(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if path.exists():
        old = path.parent / f".{path.name}.old-{os.getpid()}"
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink()


def to_jsonable(value):
    """numpy scalars/arrays -> Python; NaN and inf -> None (strict JSON has neither)."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def write_ply(points: np.ndarray, path, colors: np.ndarray | None = None) -> None:
    """A point cloud (Q, 3) as a binary PLY file through trimesh."""
    import trimesh

    cloud = trimesh.PointCloud(np.asarray(points, dtype=np.float64).reshape(-1, 3), colors=colors)
    cloud.export(str(path), file_type="ply")


def write_outputs(result, scene, out_dir, overwrite: bool = False, extra_report: dict | None = None) -> Path:
    """``out_dir/colmap/`` (text, or binary for names with white space), ``points.ply``, ``scene.glb``,
    ``report.json``."""
    from .report import run_report
    from .scene3d import write_scene_glb

    out_dir = Path(out_dir)
    with atomic_output_dir(out_dir, overwrite) as tmp:
        colmap_format = write_colmap(result.reconstruction, scene, tmp / "colmap")
        write_ply(result.reconstruction.points3d, tmp / "points.ply")
        write_scene_glb(result, scene, tmp / "scene.glb")  # the same cameras and points, for any glTF viewer
        report = run_report(result, scene)
        report["colmap_model"] = colmap_format
        if extra_report:
            report.update(extra_report)
        (tmp / "report.json").write_text(json.dumps(to_jsonable(report), indent=2, allow_nan=False) + "\n")
    return out_dir
