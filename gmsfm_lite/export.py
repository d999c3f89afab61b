"""Writing results: an output folder with a COLMAP model, a PLY point cloud, a GLB scene and a report.

``write_outputs`` builds the whole folder under a temporary name beside the target
and renames it into place only when everything is written, so a crash never
leaves a half-written model where a reader would look.

The user's files are never replaced by accident: :func:`check_output_dir` and
:func:`check_output_file` run before any work and refuse an output whose parent
is a file or not writable, a folder that is not empty (without ``overwrite``), and,
even with ``overwrite``, a file where a folder goes, a folder that holds an input,
the current folder or one above it, and a folder without the marker file
:data:`MARKER` that every output folder written here carries. A name the file
system cannot hold (too long once the hidden temporary name is added, a NUL byte,
a broken symbolic link) is refused before any work too.

One process writes an output at a time: :func:`output_claim` takes a lock beside the
output (``.NAME.gmsfm-lite-lock``, ``flock``: the kernel drops it when its process dies) before
the checks and holds it until the output is in place, so a second run to the same
new folder stops at once instead of silently replacing the first one's result. While
it holds the lock a run also removes what dead runs left beside the output
(``.NAME.tmp-PID`` folders of processes that no longer exist).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no claim, one run per output folder is then up to the user
    fcntl = None

import numpy as np

from .colmap_io import write_colmap
from .errors import ConfigError, OutputExistsError, OutputPathError, SceneFormatError

#: written into every output folder; ``overwrite`` replaces only folders that hold it
MARKER = ".gmsfm-lite-output"


#: what a run creates beside an output NAME: ``.NAME.tmp-PID``, ``.NAME.old-PID`` (folders), :data:`LOCK_SUFFIX`
_SIBLING = re.compile(r"\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>[0-9]+)")
LOCK_SUFFIX = ".gmsfm-lite-lock"
#: bytes the longest hidden name beside an output adds to its name: ``.NAME.gmsfm-lite-lock``, ``.NAME.tmp-PID``,
#: a scene file's ``.NAME.XXXXXXXX.tmp``
_HIDDEN_EXTRA = 1 + len(LOCK_SUFFIX)


def check_output_name(path) -> None:
    """Raise OutputPathError unless ``path`` can name a file or folder here, with the hidden names made beside it.

    Refused: a NUL byte, characters the file system encoding cannot hold, and a
    name longer than the file system allows (``NAME_MAX`` bytes, 255 on most) once
    the hidden names beside it are added (``.NAME.tmp-PID``, ...): found at the start,
    not after the computation, when the temporary folder cannot be made.
    """
    text = str(path)
    if "\0" in text:
        raise OutputPathError(f"output path {text!r} holds a NUL byte, which no file name can")
    try:
        os.fsencode(text)
    except UnicodeEncodeError as exc:
        raise OutputPathError(f"output path {text!r} cannot be a file name here ({exc.reason})") from None
    absolute = Path(os.path.abspath(path))
    existing = absolute.parent
    while not existing.exists():
        existing = existing.parent
    try:
        limit = os.pathconf(existing, "PC_NAME_MAX")
    except (AttributeError, OSError, ValueError):  # no pathconf (Windows) or the file system does not say
        limit = 255
    for part in absolute.relative_to(existing).parts:
        size = len(os.fsencode(part)) + (_HIDDEN_EXTRA if part == absolute.name else 0)
        if size > limit:
            raise OutputPathError(f"output path {path}: the name {part[:40]}... is too long; with the hidden names "
                                  f"gmsfm-lite makes beside it ({_HIDDEN_EXTRA} bytes more) it needs {size} bytes, "
                                  f"and this file system allows {limit}: name a shorter one")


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
    check_output_name(path)
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise OutputPathError(f"output directory {path} is a broken symbolic link (to {os.readlink(path)}); "
                              "remove it or name another folder")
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

    check_output_name(path)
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


#: claims this process holds: output path -> [lock file descriptor, depth] (re-entrant: CLI, then the writer)
_claims: dict[str, list[int]] = {}


def _output_target(path) -> Path:
    """The absolute path an output is written to: a symbolic link to a folder is followed (the link stays valid)."""
    path = Path(os.path.abspath(path))
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process (PermissionError), or a platform without signal 0
        return True
    return True


def remove_stale_siblings(path) -> list[str]:
    """Remove what dead gmsfm-lite runs left beside ``path`` (``.NAME.tmp-PID``, ``.NAME.old-PID``); their names.

    A leftover counts as stale when its process no longer exists. A temporary folder
    goes only if it is empty or carries :data:`MARKER`; a ``.old`` folder (the previous
    output, moved aside while a run swapped in the new one) is put back when ``path``
    is missing, else removed. Call it while holding :func:`output_claim`.
    """
    path = _output_target(path)
    removed = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in entries:
        m = _SIBLING.fullmatch(entry.name)
        if not m or m["name"] != path.name or int(m["pid"]) == os.getpid() or _alive(int(m["pid"])):
            continue
        leftover = Path(entry.path)
        if entry.is_symlink() or not entry.is_dir():
            continue
        if m["kind"] == "old" and not path.exists():
            os.replace(leftover, path)  # a swap cut short: the previous output comes back
            continue
        if m["kind"] == "tmp" and any(leftover.iterdir()) and not (leftover / MARKER).is_file():
            continue  # not ours to remove
        shutil.rmtree(leftover, ignore_errors=True)
        removed.append(entry.name)
    return removed


@contextmanager
def output_claim(path):
    """Hold the right to write the output ``path`` (a folder or a file) for the block; one process at a time.

    A lock file ``.NAME`` + :data:`LOCK_SUFFIX` beside the output, locked with ``flock`` (released by
    the kernel if the process dies, removed when the block ends). Another process
    holding it: OutputPathError at once, naming its process id. Re-entrant within a
    process. Missing folders above ``path`` are created (and removed again if the
    block fails and they are still empty). Stale leftovers of dead runs are removed
    (:func:`remove_stale_siblings`).
    """
    path = _output_target(path)
    key = str(path)
    if key in _claims:
        _claims[key][1] += 1
        try:
            yield
        finally:
            _claims[key][1] -= 1
        return
    made = []
    for folder in reversed([path.parent, *path.parent.parents]):
        if not folder.exists():
            folder.mkdir()
            made.append(folder)
    lock = path.parent / f".{path.name}{LOCK_SUFFIX}"
    try:
        fd = _lock(lock, path) if fcntl is not None else -1
    except BaseException:
        _remove_empty(made)
        raise
    _claims[key] = [fd, 1]
    ok = False
    try:
        remove_stale_siblings(path)
        yield
        ok = True
    finally:
        del _claims[key]
        if fd >= 0:
            os.unlink(lock)  # before the lock goes: a run that opened the old file sees it gone and retries
            os.close(fd)
        if not ok:
            _remove_empty(made)


def _lock(lock: Path, path: Path) -> int:
    """An open, ``flock``-ed descriptor of ``lock`` holding our process id; OutputPathError if another holds it."""
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 32).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise OutputPathError(f"{path} is being written by another gmsfm-lite run (process {owner}); wait for it "
                                  "to finish or name another output") from None
        except OSError:  # a file system without locks: write unclaimed, as before
            os.close(fd)
            lock.unlink(missing_ok=True)
            return -1
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return fd
        os.close(fd)  # the holder removed this file as we opened it: take the new one


def _remove_empty(folders: list[Path]) -> None:
    for folder in reversed(folders):
        try:
            folder.rmdir()
        except OSError:
            break


@contextmanager
def claimed_output_dir(path, overwrite: bool = False, inputs=(), marker: str = MARKER):
    """For a command: refuse a bad output folder before any work, then hold it (:func:`output_claim`) for the block.

    The checks run again once the claim is held: another run may have written the folder since.
    """
    check_output_dir(path, overwrite, inputs, marker)
    with output_claim(path):
        check_output_dir(path, overwrite, inputs, marker)
        yield


@contextmanager
def claimed_output_file(path, overwrite: bool = False, suffix: str = ".npz"):
    """:func:`claimed_output_dir` for a scene file (:func:`check_output_file`)."""
    check_output_file(path, overwrite, suffix)
    with output_claim(path):
        check_output_file(path, overwrite, suffix)
        yield


@contextmanager
def atomic_output_dir(path, overwrite: bool = False, inputs=()):
    """Yield a temporary folder (with :data:`MARKER` in it) that becomes ``path`` when the block finishes.

    Runs :func:`check_output_dir` first (with ``overwrite`` and ``inputs``), holding
    :func:`output_claim`. An error or a signal at any point, the final renames
    included, removes the temporary folder and leaves the previous state.
    """
    check_output_dir(path, overwrite, inputs)
    path = _output_target(path)
    with output_claim(path):
        check_output_dir(path, overwrite, inputs)
        tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        old = None
        try:
            mark_output_dir(tmp)
            yield tmp
            if path.exists():
                old = path.parent / f".{path.name}.old-{os.getpid()}"
                os.replace(path, old)
            os.replace(tmp, path)
        except BaseException:
            if old is not None and not path.exists():
                os.replace(old, path)  # the previous output back where it was
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def check_view_names(scene, path=None) -> None:
    """SceneFormatError unless every view name can be written as an image name (COLMAP model, report.json).

    A name is written as UTF-8, a byte of a file name that is not UTF-8 as that byte
    (Python's ``surrogateescape``), so the model names the file on disk. Refused, before
    any work: a NUL byte (it ends a name in COLMAP's binary format) and other lone surrogates.
    """
    for view, name in enumerate(scene.view_names.tolist()):
        problem = "holds a NUL byte" if "\0" in name else None
        try:
            name.encode("utf-8", "surrogateescape")
        except UnicodeEncodeError as exc:
            problem = f"holds {exc.object[exc.start:exc.end]!r}, which no encoding can write"
        if problem:
            raise SceneFormatError("view_names", f"view {view}'s name {name!r} {problem}; the outputs name each "
                                                 "image by it: rename the view", path)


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
