"""Writing results: an output folder with a COLMAP model, a PLY point cloud, a GLB scene and a report.

``write_outputs`` builds the whole folder under a temporary name beside the target
and renames it into place only when everything is written, so a crash never
leaves a half-written model where a reader would look.

The user's files are never replaced by accident: :func:`check_output_dir` and
:func:`check_output_file` run before any work and refuse an output whose parent
is a file or not writable, a folder that is not empty (without ``overwrite``), and,
even with ``overwrite``, a file where a folder goes, a folder that holds an input,
the current folder or one above it, and a folder without the marker file
:data:`MARKER` that every output folder written here carries.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .colmap_io import write_colmap
from .errors import ConfigError, OutputExistsError, OutputPathError

#: written into every output folder; ``overwrite`` replaces only folders that hold it
MARKER = ".gmsfm-lite-output"


def check_writable_parent(path) -> None:
    """Raise OutputPathError unless ``path`` can be created: the nearest existing folder above it is writable."""
    parent = Path(os.path.abspath(path)).parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputPathError(f"cannot create {path}: {parent} is a file, not a folder")
    try:  # a real write: os.access misjudges read-only mounts, network file systems and ACLs
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".gmsfm-lite-probe-")
    except OSError as exc:
        raise OutputPathError(f"cannot write {path}: no write access to {parent} ({exc.strerror})") from exc
    os.close(fd)
    os.unlink(probe)


def check_output_dir(path, overwrite: bool = False, inputs=(), marker: str = MARKER) -> None:
    """Refuse, before any work, an output folder that cannot or must not be written.

    Raises OutputExistsError for a non-empty folder without ``overwrite``, and
    OutputPathError for a path that is a file, the current folder or above it, a
    parent that is a file or not writable, and (with ``overwrite``) a folder that
    holds one of ``inputs`` or lacks the file ``marker``.
    """
    path = Path(path)
    target = path.resolve()
    cwd = Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        raise OutputPathError(f"output directory {path} is the current folder or one above it; name a new folder")
    check_writable_parent(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise OutputPathError(f"output directory {path} is a file; name a folder (--overwrite never replaces a file)")
    if not any(path.iterdir()):
        return
    if not overwrite:
        raise OutputExistsError(f"output directory {path} exists and is not empty; pass --overwrite to replace it")
    for item in inputs:
        if target in Path(item).resolve().parents:
            raise OutputPathError(f"output directory {path} holds the input {item}; --overwrite would delete it")
    if not (path / marker).is_file():
        raise OutputPathError(f"output directory {path} was not written by gmsfm-lite (it has no {marker}); "
                              "--overwrite replaces only gmsfm-lite's own output, so remove it yourself or "
                              "name another folder")


def check_output_file(path, overwrite: bool = False, suffix: str = ".npz") -> None:
    """Refuse, before any work, a scene file that cannot or must not be written.

    ``path`` must end in ``suffix`` and must not be a folder; an existing file is
    replaced only with ``overwrite`` and only if it is a gmsfm-lite scene file.
    """
    from .scene import is_scene_file

    path = Path(path)
    if path.suffix != suffix:
        raise ConfigError(f"--out must name a {suffix} scene file, got {path}")
    check_writable_parent(path)
    if path.is_dir():
        raise OutputPathError(f"output file {path} is a folder")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise OutputExistsError(f"{path} exists; pass --overwrite to replace it")
        if not is_scene_file(path):
            raise OutputPathError(f"{path} is not a gmsfm-lite scene file; --overwrite replaces only those, "
                                  "so remove it yourself or name another file")


def mark_output_dir(folder) -> None:
    """Write :data:`MARKER` into ``folder``: gmsfm-lite may replace it later."""
    (Path(folder) / MARKER).write_text("written by gmsfm-lite; --overwrite may replace this folder\n")


@contextmanager
def atomic_output_dir(path, overwrite: bool = False, inputs=()):
    """Yield a temporary folder (with :data:`MARKER` in it) that becomes ``path`` when the block finishes.

    Runs :func:`check_output_dir` first (with ``overwrite`` and ``inputs``).
    """
    path = Path(path)
    check_output_dir(path, overwrite, inputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        mark_output_dir(tmp)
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
        shutil.rmtree(old, ignore_errors=True)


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


def write_outputs(result, scene, out_dir, overwrite: bool = False, extra_report: dict | None = None,
                  inputs=()) -> Path:
    """``out_dir/colmap/`` (text, or binary for names with white space), ``points.ply``, ``scene.glb``,
    ``report.json``.

    ``inputs``: files the run read, which ``overwrite`` must not delete.
    """
    from .report import run_report
    from .scene3d import write_scene_glb

    out_dir = Path(out_dir)
    with atomic_output_dir(out_dir, overwrite, inputs) as tmp:
        colmap_format = write_colmap(result.reconstruction, scene, tmp / "colmap")
        write_ply(result.reconstruction.points3d, tmp / "points.ply")
        write_scene_glb(result, scene, tmp / "scene.glb")  # the same cameras and points, for any glTF viewer
        report = run_report(result, scene)
        report["colmap_model"] = colmap_format
        if extra_report:
            report.update(extra_report)
        (tmp / "report.json").write_text(json.dumps(to_jsonable(report), indent=2, allow_nan=False) + "\n")
    return out_dir
