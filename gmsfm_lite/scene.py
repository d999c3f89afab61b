"""The scene: what a MASt3R-like front end hands to the pipeline, and its file.

A :class:`Scene` holds, for N views, per-view keypoints with their pointmap points
and confidences, and for P view pairs the matches between those keypoints, plus
optional ground truth. It is the only thing the pipeline reads, so any front end
(the synthetic MASt3R emulator, the classical image matcher, an adapter for a real
MASt3R run) plugs in by writing one ``.npz`` file of version 1 (``docs/scene-format.md``).

Every Scene is validated when it is built, from a file or from arrays: a scene that
breaks a rule raises :class:`~gmsfm_lite.errors.SceneFormatError` naming the key and
the problem, and nothing half-valid is ever returned.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from .errors import SceneFormatError

FORMAT_NAME = "gmsfm-scene"
FORMAT_VERSION = 1
#: How an ``intrinsics_source`` entry ends where the front end could only start that view's focal (a camera of
#: one view, no EXIF focal: one field of view swept for all such views, or the guess where that sweep could
#: not decide) and leaves the focal itself to Eq. 2
FOCAL_LEFT_TO_EQ2 = "Eq. 2 refines each focal"

REQUIRED_KEYS = (
    "view_names",
    "image_sizes",
    "kp_offsets",
    "kp_xy",
    "kp_pts3d",
    "kp_conf",
    "pair_index",
    "match_offsets",
    "match_kp",
    "match_conf",
)
#: bounds of a non-zero kp_conf or match_conf, far outside MASt3R's (1 to hundreds): beyond them, sums of
#: squared weights in the graph analysis overflow, or vanish and divide by zero (Louvain's modularity)
MAX_CONFIDENCE = 1e12
MIN_CONFIDENCE = 1e-12
OPTIONAL_KEYS = ("gt_K", "gt_cam_from_world", "gt_points3d", "gt_outlier", "image_paths", "frontend_warnings",
                 "intrinsics_K", "intrinsics_source")



def sum_per_pair(match_pair: np.ndarray, values: np.ndarray, n_pairs: int) -> np.ndarray:
    """Sum of a per-match value over each pair's matches. (M,), (M,) -> (P,); 0 for a pair with no match.

    With the match confidences this is MASt3R's raw pair score; with the confidences of the verified
    inliers only, the weight GVP compares with its threshold of 1,000 (``gvp.py``).
    """
    return np.bincount(np.asarray(match_pair, dtype=np.int64), weights=np.asarray(values, dtype=np.float64),
                       minlength=int(n_pairs)).astype(np.float64)


def _offsets(counts) -> np.ndarray:
    """(K + 1,) int64 run starts of K consecutive runs of ``counts`` rows (the scene's offset arrays)."""
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


class SubsetIndex(NamedTuple):
    """Rows of a scene that :meth:`Scene.subset` keeps, in the subset's order (all (·,) int64 but ``flipped``).

    views: the views kept; keypoints, pairs, matches: the scene's keypoint, pair and match rows;
    flipped: (M',) bool, the match's pair has its views in the other order in the subset (its columns swap);
    pair_index: (P', 2) the subset's own ``pair_index``.
    """

    views: np.ndarray
    keypoints: np.ndarray
    pairs: np.ndarray
    matches: np.ndarray
    flipped: np.ndarray
    pair_index: np.ndarray


@dataclass(frozen=True, eq=False)
class Scene:
    """MASt3R-like front-end output for one scene (validated on construction).

    Shapes: N views, K keypoints in all, P pairs, M matches in all, Q true points.

    Attributes:
        view_names: (N,) str, unique.
        image_sizes: (N, 2) int64, width and height in pixels.
        kp_offsets: (N+1,) int64; view n's keypoints are rows ``kp_offsets[n]:kp_offsets[n+1]``.
        kp_xy: (K, 2) float64 pixel coordinates.
        kp_pts3d: (K, 3) float64 pointmap at the keypoint, in the view's own camera
            frame, up to one unknown positive scale per view.
        kp_conf: (K,) float64 pointmap confidence >= 0.
        pair_index: (P, 2) int64 view indices ``i < j``, each pair once.
        match_offsets: (P+1,) int64; pair p's matches are rows ``match_offsets[p]:match_offsets[p+1]``.
        match_kp: (M, 2) int64 global keypoint rows (first in view i, second in view j).
        match_conf: (M,) float64 match confidence >= 0.
        gt_K: (N, 3, 3) true intrinsics, or None.
        gt_cam_from_world: (N, 4, 4) true poses (NaN where unknown), or None.
        gt_points3d: (Q, 3) true world points, or None.
        gt_outlier: (N,) bool, views planted as outliers, or None.
        image_paths: (N,) str image files relative to the scene file, or None.
        frontend_warnings: (W,) str, what the front end warned about (a truncated
            image, a skipped file), carried into a run's ``report.json``; or None.
    """

    view_names: np.ndarray
    image_sizes: np.ndarray
    kp_offsets: np.ndarray
    kp_xy: np.ndarray
    kp_pts3d: np.ndarray
    kp_conf: np.ndarray
    pair_index: np.ndarray
    match_offsets: np.ndarray
    match_kp: np.ndarray
    match_conf: np.ndarray
    gt_K: np.ndarray | None = None
    gt_cam_from_world: np.ndarray | None = None
    gt_points3d: np.ndarray | None = None
    gt_outlier: np.ndarray | None = None
    image_paths: np.ndarray | None = None
    frontend_warnings: np.ndarray | None = None
    intrinsics_K: np.ndarray | None = None
    intrinsics_source: np.ndarray | None = None

    def __post_init__(self):
        arrays = validate_scene_arrays({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})
        for name, value in arrays.items():
            object.__setattr__(self, name, value)

    # -- sizes ------------------------------------------------------------------
    @property
    def n_views(self) -> int:
        return len(self.view_names)

    @property
    def n_keypoints(self) -> int:
        return len(self.kp_xy)

    @property
    def n_pairs(self) -> int:
        return len(self.pair_index)

    @property
    def n_matches(self) -> int:
        return len(self.match_kp)

    # -- access -----------------------------------------------------------------
    def keypoint_rows(self, view: int) -> slice:
        """Rows of ``kp_*`` that belong to ``view``."""
        return slice(int(self.kp_offsets[view]), int(self.kp_offsets[view + 1]))

    def match_rows(self, pair: int) -> slice:
        """Rows of ``match_*`` that belong to pair ``pair``."""
        return slice(int(self.match_offsets[pair]), int(self.match_offsets[pair + 1]))

    def keypoint_view(self) -> np.ndarray:
        """(K,) int64 view index of every keypoint."""
        return np.repeat(np.arange(self.n_views), np.diff(self.kp_offsets))

    def match_pair(self) -> np.ndarray:
        """(M,) int64 pair index of every match."""
        return np.repeat(np.arange(self.n_pairs), np.diff(self.match_offsets))

    def matches_per_pair(self) -> np.ndarray:
        """(P,) int64 number of matches of each pair."""
        return np.diff(self.match_offsets)

    def confidence_per_pair(self) -> np.ndarray:
        """(P,) float64 sum of match confidences of each pair (MASt3R's raw pair score)."""
        return sum_per_pair(self.match_pair(), self.match_conf, self.n_pairs)

    def pair_lookup(self) -> dict[tuple[int, int], int]:
        """``{(i, j): p}`` for every pair, with ``i < j``."""
        return {(int(i), int(j)): p for p, (i, j) in enumerate(self.pair_index)}

    def to_arrays(self) -> dict[str, np.ndarray]:
        """All keys of the scene file, ``format`` and ``version`` included (optional ones only if set)."""
        out: dict[str, np.ndarray] = {"format": np.array(FORMAT_NAME), "version": np.array(FORMAT_VERSION)}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value
        return out

    def replace(self, **changes: Any) -> "Scene":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def pairs_mask(self, pairs) -> np.ndarray:
        """(P,) bool: which of the scene's pairs are among ``pairs`` ((Q, 2) view indices ``i < j``)."""
        lookup = self.pair_lookup()
        mask = np.zeros(self.n_pairs, dtype=bool)
        mask[[lookup[p] for p in map(tuple, np.asarray(pairs, dtype=np.int64).reshape(-1, 2).tolist())
              if p in lookup]] = True
        return mask

    def keep_matches(self, keep) -> "Scene":
        """The scene with only the matches where ``keep`` (M,) bool is True; pairs, views and keypoints
        unchanged (a pair may be left with none)."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (self.n_matches,):
            raise SceneFormatError("match_kp", f"keep_matches needs one bool per match, shape ({self.n_matches},), "
                                               f"got {keep.shape}")
        counts = np.bincount(self.match_pair()[keep], minlength=self.n_pairs)
        return self.replace(match_offsets=_offsets(counts), match_kp=self.match_kp[keep],
                            match_conf=self.match_conf[keep])

    def keep_pairs(self, keep) -> "Scene":
        """The scene with only the pairs where ``keep`` (P,) bool is True, and their matches; views and
        keypoints unchanged. A sparser pair graph over the same matches (``gmsfm_lite.pairing``)."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (self.n_pairs,):
            raise SceneFormatError("pair_index", f"keep_pairs needs one bool per pair, shape ({self.n_pairs},), "
                                                 f"got {keep.shape}")
        thinned = self.keep_matches(keep[self.match_pair()])
        return thinned.replace(pair_index=self.pair_index[keep],
                               match_offsets=_offsets(np.diff(thinned.match_offsets)[keep]))

    def focal_left_to_eq2(self) -> np.ndarray:
        """(N,) bool: the view's focal is only a start, for Eq. 2 to find (``intrinsics_source``, :data:`FOCAL_LEFT_TO_EQ2`)."""
        if self.intrinsics_source is None:
            return np.zeros(self.n_views, bool)
        return np.char.endswith(self.intrinsics_source.astype(str), FOCAL_LEFT_TO_EQ2)

    def subset_index(self, views) -> "SubsetIndex":
        """Where :meth:`subset` takes each of its keypoints, pairs and matches from (its rows of this scene).

        For arrays that follow a scene's keypoints, pairs or matches (the emulator's truth) to follow a subset too.
        """
        views = np.asarray(views, dtype=np.int64)
        if len(np.unique(views)) != len(views) or views.min(initial=0) < 0 or views.max(initial=0) >= self.n_views:
            raise SceneFormatError("view_names", f"subset needs distinct view indices in [0, {self.n_views})")
        kp_rows = (np.concatenate([np.arange(self.kp_offsets[v], self.kp_offsets[v + 1]) for v in views])
                   if len(views) else np.zeros(0, np.int64))
        new_view = np.full(self.n_views, -1, dtype=np.int64)
        new_view[views] = np.arange(len(views))
        a, b = new_view[self.pair_index[:, 0]], new_view[self.pair_index[:, 1]]
        kept = np.flatnonzero((a >= 0) & (b >= 0))
        low, high = np.minimum(a[kept], b[kept]), np.maximum(a[kept], b[kept])
        order = np.lexsort((high, low))  # the subset's pairs sorted by (view, view), as every scene's are
        pairs = kept[order]
        lengths = np.diff(self.match_offsets)[pairs]
        matches = (np.concatenate([np.arange(self.match_offsets[p], self.match_offsets[p + 1]) for p in pairs])
                   if len(pairs) else np.zeros(0, np.int64))
        return SubsetIndex(views, kp_rows, pairs, matches, np.repeat(a[pairs] > b[pairs], lengths),
                           np.stack([low[order], high[order]], 1).reshape(-1, 2))

    def subset(self, views) -> "Scene":
        """The scene restricted to ``views`` (in that order), keypoints and matches re-indexed."""
        index = self.subset_index(views)
        views = index.views
        new_kp = np.full(self.n_keypoints, -1, dtype=np.int64)
        new_kp[index.keypoints] = np.arange(len(index.keypoints))
        match_kp = new_kp[self.match_kp[index.matches]].reshape(-1, 2)
        match_kp[index.flipped] = match_kp[index.flipped, ::-1]  # a pair whose views swap order swaps its columns

        def pick(a):
            return None if a is None else a[views]

        return Scene(
            view_names=self.view_names[views],
            image_sizes=self.image_sizes[views],
            kp_offsets=_offsets(np.diff(self.kp_offsets)[views]),
            kp_xy=self.kp_xy[index.keypoints],
            kp_pts3d=self.kp_pts3d[index.keypoints],
            kp_conf=self.kp_conf[index.keypoints],
            pair_index=index.pair_index,
            match_offsets=_offsets(np.diff(self.match_offsets)[index.pairs]),
            match_kp=match_kp,
            match_conf=self.match_conf[index.matches],
            gt_K=pick(self.gt_K),
            gt_cam_from_world=pick(self.gt_cam_from_world),
            gt_points3d=self.gt_points3d,
            gt_outlier=pick(self.gt_outlier),
            image_paths=pick(self.image_paths),
            frontend_warnings=self.frontend_warnings,
            intrinsics_K=pick(self.intrinsics_K),
            intrinsics_source=pick(self.intrinsics_source),
        )

    def summary(self) -> str:
        """A few lines a person can read: sizes, match statistics, ground truth present."""
        per_pair = self.matches_per_pair()
        lines = [
            f"{self.n_views} views, {self.n_keypoints} keypoints, {self.n_pairs} pairs, {self.n_matches} matches",
            f"matches per pair: median {np.median(per_pair) if len(per_pair) else 0:.0f}, max {per_pair.max(initial=0)}",
        ]
        if len(self.match_conf):
            lines.append(f"match confidence: median {np.median(self.match_conf):.2f}, "
                         f"pair sums median {np.median(self.confidence_per_pair()):.0f}")
        gt = [k for k in OPTIONAL_KEYS if getattr(self, k) is not None]
        lines.append("optional keys: " + (", ".join(gt) if gt else "none"))
        if self.gt_outlier is not None and self.gt_outlier.any():
            lines.append("planted outlier views: " + ", ".join(self.view_names[self.gt_outlier]))
        return "\n".join(lines)


# ----------------------------------------------------------------------------- file


def write_scene(scene: Scene, path: str | os.PathLike) -> Path:
    """Write ``scene`` to ``path`` (.npz, version 1), atomically.

    The arrays go to a temporary file in the same folder that is renamed into place
    only once complete, so a crash never leaves a half-written scene file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **scene.to_arrays())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file ordinary permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_scene(path: str | os.PathLike) -> Scene:
    """Read and validate a scene file. Raises SceneFormatError naming the file and the bad key.

    Only the scene's own keys are read (others are ignored unread), and each array's
    header — shape and dtype — is checked before its data is decompressed
    (:func:`read_npz_members`), so a member that would expand to gigabytes is refused first.
    """
    path = Path(path)
    if not path.is_file():
        raise SceneFormatError(None, "does not exist or is not a file", path)
    try:
        arrays = read_npz_members(path, ("format", "version") + REQUIRED_KEYS + OPTIONAL_KEYS, SCENE_SHAPES)
    except ArchiveProblem as exc:
        raise SceneFormatError(exc.key, exc.problem, path) from exc
    try:
        return scene_from_arrays(arrays)
    except SceneFormatError as exc:
        raise SceneFormatError(exc.key, exc.problem, path) from exc


def is_scene_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a .npz archive whose ``format`` key says gmsfm-scene (the data is not checked)."""
    try:
        arrays = read_npz_members(Path(path), ("format",), {"format": ()})
    except (ArchiveProblem, OSError):  # unreadable, not an archive: not a scene file of this package
        return False
    return "format" in arrays and str(arrays["format"]) == FORMAT_NAME


# ----------------------------------------------------------------------------- archives

#: the shape of every scene key, for the check of the archive's array headers before any data is read:
#: an int is a fixed length, None any length, a name (N, K, P, M) one length shared by every key that names it
SCENE_SHAPES: dict[str, tuple] = {
    "format": (), "version": (),
    "view_names": ("N",), "image_sizes": ("N", 2), "kp_offsets": ("N+1",),
    "kp_xy": ("K", 2), "kp_pts3d": ("K", 3), "kp_conf": ("K",),
    "pair_index": ("P", 2), "match_offsets": ("P+1",), "match_kp": ("M", 2), "match_conf": ("M",),
    "gt_K": ("N", 3, 3), "gt_cam_from_world": ("N", 4, 4), "gt_points3d": (None, 3), "gt_outlier": ("N",),
    "image_paths": ("N",), "frontend_warnings": (None,), "intrinsics_K": ("N", 3, 3),
    "intrinsics_source": ("N",),
}
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header; an empty archive's end record


class ArchiveProblem(Exception):
    """What :func:`read_npz_members` found wrong: ``key`` (None: the whole file) and ``problem``."""

    def __init__(self, key: str | None, problem: str):
        super().__init__(problem)
        self.key, self.problem = key, problem


def memory_bytes() -> int | None:
    """This machine's physical memory in bytes (None where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def _not_an_archive(head: bytes) -> str:
    """Why a file that starts with ``head`` is not a .npz archive, in words (its bytes are never printed)."""
    if head.startswith(b"\x93NUMPY"):
        return "holds a single array (.npy), not a .npz archive of named arrays"
    if not head:
        what = "it is empty"
    elif not head.strip(b"\0"):
        what = "it begins with zero bytes"
    elif all(32 <= c < 127 or c in b"\t\r\n" for c in head):
        what = "it holds text"
    else:
        what = "it is some other kind of file"
    return f"is not a .npz archive (a scene file is a zip of .npy arrays): {what}"


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _expected_shape(spec: tuple, sizes: dict[str, int], shape: tuple) -> tuple:
    """``spec`` (see :data:`SCENE_SHAPES`) with the lengths known so far filled in; names not yet
    known are bound from ``shape`` when it has as many dimensions (else they stay names)."""
    out = []
    for k, s in enumerate(spec):
        if isinstance(s, str):
            name, plus = (s.split("+") + ["0"])[:2]
            if name not in sizes and len(shape) == len(spec):
                sizes[name] = shape[k] - int(plus)
            s = sizes[name] + int(plus) if name in sizes else s
        out.append(shape[k] if s is None and len(shape) == len(spec) else s)
    return tuple(out)


def read_npz_members(path: Path, keys, shapes: dict[str, tuple] | None = None,
                     limit_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of the .npz archive ``path`` that are present, read safely.

    Before any data is decompressed: the file must begin as a zip archive (else the
    reason says what it is instead — a pickle is never opened); each wanted member's .npy
    header is read (a few hundred bytes) and must hold no Python objects; its declared
    uncompressed size must be what that header needs (an archive whose sizes lie is
    corrupt); where ``shapes`` gives the key's shape (:data:`SCENE_SHAPES`' notation),
    the header must have it; and the wanted arrays together must fit in ``limit_bytes``
    (default: the machine's memory, :func:`memory_bytes`). Members not in ``keys``
    are never read.

    Raises:
        ArchiveProblem: naming the key (or None for the whole file) and the problem.
    """
    import zipfile

    with open(path, "rb") as fh:
        head = fh.read(512)
    if not head.startswith(_ZIP_MAGIC):
        raise ArchiveProblem(None, _not_an_archive(head))
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ArchiveProblem(None, f"cannot be opened as a .npz archive (truncated or corrupt?): {exc}") from exc
    with archive:
        members = {(name[:-4] if name.endswith(".npy") else name): name for name in archive.namelist()}
        wanted = [k for k in keys if k in members]
        sizes: dict[str, int] = {}
        total = 0
        for key in wanted:
            info = archive.getinfo(members[key])
            try:
                with archive.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise ArchiveProblem(key, f"is a .npy array of format version {version}, not 1.0 or 2.0")
                    header_bytes = fh.tell()
            except ArchiveProblem:
                raise
            except Exception as exc:  # zipfile, zlib, numpy's header parser: damaged bytes raise many types
                raise ArchiveProblem(key, f"cannot be read (truncated or corrupt data): {exc}") from exc
            if dtype.hasobject:
                raise ArchiveProblem(key, "holds Python objects (needs pickle); the format allows only plain arrays")
            need = header_bytes + math.prod(shape) * dtype.itemsize
            if info.file_size != need:
                raise ArchiveProblem(key, f"is corrupt: the archive says it expands to {info.file_size} bytes, its "
                                          f"array header ({dtype}, shape {shape}) needs {need}")
            spec = (shapes or {}).get(key)
            if spec == () and math.prod(shape) != 1:
                raise ArchiveProblem(key, f"must be a single value, got shape {tuple(shape)}")
            if spec and math.prod(shape) > 0:  # an empty array has nothing to expand
                want = _expected_shape(spec, sizes, tuple(shape))
                if want != tuple(shape):
                    raise ArchiveProblem(key, f"must have shape {_shape_text(want)}, got {tuple(shape)}")
            total += need
        limit = memory_bytes() if limit_bytes is None else limit_bytes
        if limit is not None and total > limit:
            raise ArchiveProblem(None, f"its arrays expand to {total / 1e9:.1f} GB, more than this machine's "
                                       f"{limit / 1e9:.1f} GB of memory")
        arrays: dict[str, np.ndarray] = {}
        for key in wanted:
            try:
                with archive.open(members[key]) as fh:
                    arrays[key] = np.lib.format.read_array(fh, allow_pickle=False)
            except Exception as exc:  # zipfile, zlib, EOFError, OSError...: damaged bytes raise many types
                raise ArchiveProblem(key, f"cannot be read (truncated or corrupt data): {exc}") from exc
    return arrays


def scene_from_arrays(arrays: Mapping[str, Any]) -> Scene:
    """Build a Scene from a mapping of scene-file keys (``format`` and ``version`` required)."""
    _check_header(arrays)
    fields = {k: arrays[k] for k in REQUIRED_KEYS + OPTIONAL_KEYS if k in arrays}
    for key in REQUIRED_KEYS:
        if key not in fields:
            raise SceneFormatError(key, "is required but missing")
    return Scene(**fields)


def _check_header(arrays: Mapping[str, Any]) -> None:
    for key in ("format", "version"):
        if key not in arrays:
            raise SceneFormatError(key, "is required but missing")
    fmt = np.asarray(arrays["format"])
    if fmt.size != 1 or fmt.dtype.kind not in "US" or str(_as_str("format", fmt).reshape(-1)[0]) != FORMAT_NAME:
        raise SceneFormatError("format", f"must be the string '{FORMAT_NAME}', got {fmt!r}")
    ver = np.asarray(arrays["version"])
    if ver.size != 1 or ver.dtype.kind not in "iu" or int(ver.reshape(-1)[0]) != FORMAT_VERSION:
        raise SceneFormatError("version", f"must be the integer {FORMAT_VERSION}, got {ver!r}")


# ----------------------------------------------------------------------------- validation


def _as_int(key: str, value: Any) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "iu":
        raise SceneFormatError(key, f"must hold integers, got dtype {a.dtype}")
    if a.dtype.kind == "u" and a.size and a.max() > np.iinfo(np.int64).max:
        raise SceneFormatError(key, "holds integers too large for int64")
    return a.astype(np.int64, copy=False)


def _as_float(key: str, value: Any, allow_nan: bool = False) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "fiu":
        raise SceneFormatError(key, f"must hold real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64, copy=False)
    bad = ~np.isfinite(a) if not allow_nan else np.isinf(a)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise SceneFormatError(key, f"holds a non-finite value ({a[first]}) at index {first}")
    return a


def _as_str(key: str, value: Any) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind == "S":
        try:
            a = np.char.decode(a, "utf-8")
        except UnicodeDecodeError as exc:
            raise SceneFormatError(key, "holds bytes that are not UTF-8 text") from exc
    if a.dtype.kind != "U":
        raise SceneFormatError(key, f"must hold strings, got dtype {a.dtype}")
    return a


def _check_shape(key: str, a: np.ndarray, shape: tuple) -> None:
    """``shape`` entries are ints or None (any length)."""
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise SceneFormatError(key, f"must have shape {want}, got {a.shape}")


def _check_offsets(key: str, offsets: np.ndarray, n: int, total: int, total_key: str) -> None:
    _check_shape(key, offsets, (n + 1,))
    if offsets[0] != 0:
        raise SceneFormatError(key, f"must start at 0, got {offsets[0]}")
    if np.any(np.diff(offsets) < 0):
        raise SceneFormatError(key, "must be non-decreasing")
    if offsets[-1] != total:
        raise SceneFormatError(key, f"must end at the number of rows of '{total_key}' ({total}), got {offsets[-1]}")


def _check_confidences(key: str, conf: np.ndarray) -> None:
    if (conf < 0).any():
        raise SceneFormatError(key, "confidences must be >= 0")
    if (conf > MAX_CONFIDENCE).any():  # sums of squares of such weights overflow in the graph analysis
        raise SceneFormatError(key, f"confidences must be <= {MAX_CONFIDENCE:g}, got {conf.max():g}")
    tiny = (conf > 0) & (conf < MIN_CONFIDENCE)
    if tiny.any():  # their squares underflow to 0 in the graph analysis (Louvain divides by them)
        raise SceneFormatError(key, f"confidences must be 0 or at least {MIN_CONFIDENCE:g}, got {conf[tiny].min():g} "
                                    f"({int(tiny.sum())} of {len(conf)})")


def _check_keypoints(names: np.ndarray, sizes: np.ndarray, offsets: np.ndarray, xy: np.ndarray,
                     pts3d: np.ndarray, conf: np.ndarray) -> None:
    """Keypoints lie in their image; a view with keypoints has a pointmap value to work with.

    GVP and the optimisers would otherwise fail far downstream with a message about
    something else ("the views share nothing").
    """
    view = np.repeat(np.arange(len(names)), np.diff(offsets))
    w, h = sizes[view, 0], sizes[view, 1]
    # pixel centres are integers, so the image covers [-0.5, W - 0.5] x [-0.5, H - 0.5]
    outside = (xy[:, 0] < -0.5) | (xy[:, 0] > w - 0.5) | (xy[:, 1] < -0.5) | (xy[:, 1] > h - 0.5)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise SceneFormatError("kp_xy", f"{int(outside.sum())} of {len(xy)} keypoints lie outside their image; the "
                                        f"first, row {k} ({xy[k, 0]:g}, {xy[k, 1]:g}), outside view {view[k]} "
                                        f"('{names[view[k]]}', {w[k]}x{h[k]}: x and y in [-0.5, W - 0.5] x "
                                        "[-0.5, H - 0.5])")
    count = np.diff(offsets)
    for key, usable, what in (
            ("kp_pts3d", pts3d[:, 2] > 0, "no keypoint whose point lies in front of the camera (z > 0): the "
                                          "pointmap gives no focal length and no depth"),
            ("kp_conf", conf > 0, "a confidence of 0 at every keypoint: the pointmap carries no weight (the focal "
                                  "fit and the alignment weigh points by confidence)")):
        bad = np.flatnonzero((np.bincount(view[usable], minlength=len(names)) == 0) & (count > 0))
        if len(bad):
            raise SceneFormatError(key, f"{len(bad)} view(s) with keypoints have {what}; the first is view {bad[0]} "
                                        f"('{names[bad[0]]}', {count[bad[0]]} keypoints)")


def validate_scene_arrays(arrays: Mapping[str, Any]) -> dict[str, np.ndarray | None]:
    """Check every rule of the scene format; return the arrays in canonical dtypes.

    Raises SceneFormatError for the first broken rule (naming the key).

    One function of about 120 lines on purpose: it is the format's checklist, in the order of
    ``scene-format.md``, each rule a few lines that use the counts the rules above it have
    validated (N from ``view_names``, K from ``kp_offsets``, P from ``pair_index``). Split into
    helpers, a reader would have to chase that order through them.
    """
    out: dict[str, np.ndarray | None] = {}
    names = _as_str("view_names", arrays["view_names"])
    _check_shape("view_names", names, (None,))
    n = len(names)
    if n == 0:
        raise SceneFormatError("view_names", "must name at least one view")
    if any(len(s) == 0 or "\n" in s or "\r" in s for s in names):
        raise SceneFormatError("view_names", "names must be non-empty single-line strings")
    uniq, counts = np.unique(names, return_counts=True)
    if (counts > 1).any():
        raise SceneFormatError("view_names", f"names must be unique; '{uniq[counts > 1][0]}' repeats")
    out["view_names"] = names

    sizes = _as_int("image_sizes", arrays["image_sizes"])
    _check_shape("image_sizes", sizes, (n, 2))
    if (sizes <= 0).any():
        raise SceneFormatError("image_sizes", "widths and heights must be positive")
    out["image_sizes"] = sizes

    kp_xy = _as_float("kp_xy", arrays["kp_xy"])
    _check_shape("kp_xy", kp_xy, (None, 2))
    k = len(kp_xy)
    kp_offsets = _as_int("kp_offsets", arrays["kp_offsets"])
    _check_offsets("kp_offsets", kp_offsets, n, k, "kp_xy")
    kp_pts3d = _as_float("kp_pts3d", arrays["kp_pts3d"])
    _check_shape("kp_pts3d", kp_pts3d, (k, 3))
    kp_conf = _as_float("kp_conf", arrays["kp_conf"])
    _check_shape("kp_conf", kp_conf, (k,))
    _check_confidences("kp_conf", kp_conf)
    _check_keypoints(names, sizes, kp_offsets, kp_xy, kp_pts3d, kp_conf)
    out.update(kp_xy=kp_xy, kp_offsets=kp_offsets, kp_pts3d=kp_pts3d, kp_conf=kp_conf)

    pairs = _as_int("pair_index", arrays["pair_index"])
    if pairs.size == 0:
        pairs = pairs.reshape(0, 2)
    _check_shape("pair_index", pairs, (None, 2))
    if ((pairs < 0) | (pairs >= n)).any():
        raise SceneFormatError("pair_index", f"view indices must lie in [0, {n})")
    if (pairs[:, 0] >= pairs[:, 1]).any():
        raise SceneFormatError("pair_index", "every pair must have i < j")
    if len(np.unique(pairs, axis=0)) != len(pairs):
        raise SceneFormatError("pair_index", "a pair (i, j) appears more than once")
    p = len(pairs)
    out["pair_index"] = pairs

    match_kp = _as_int("match_kp", arrays["match_kp"])
    if match_kp.size == 0:
        match_kp = match_kp.reshape(0, 2)
    _check_shape("match_kp", match_kp, (None, 2))
    m = len(match_kp)
    match_offsets = _as_int("match_offsets", arrays["match_offsets"])
    _check_offsets("match_offsets", match_offsets, p, m, "match_kp")
    if ((match_kp < 0) | (match_kp >= k)).any():
        raise SceneFormatError("match_kp", f"keypoint rows must lie in [0, {k})")
    pair_of_match = np.repeat(np.arange(p), np.diff(match_offsets))
    for col in (0, 1):
        view = pairs[pair_of_match, col]
        rows = match_kp[:, col]
        inside = (rows >= kp_offsets[view]) & (rows < kp_offsets[view + 1])
        if not inside.all():
            bad = int(np.flatnonzero(~inside)[0])
            raise SceneFormatError(
                "match_kp",
                f"match {bad} (pair {pair_of_match[bad]}) column {col} is keypoint {rows[bad]}, "
                f"which is not a keypoint of view {view[bad]}",
            )
    match_conf = _as_float("match_conf", arrays["match_conf"])
    _check_shape("match_conf", match_conf, (m,))
    _check_confidences("match_conf", match_conf)
    out.update(match_kp=match_kp, match_offsets=match_offsets, match_conf=match_conf)

    out.update({key: None for key in OPTIONAL_KEYS})
    if arrays.get("gt_K") is not None:
        gt_K = _as_float("gt_K", arrays["gt_K"])
        _check_shape("gt_K", gt_K, (n, 3, 3))
        out["gt_K"] = gt_K
    if arrays.get("gt_cam_from_world") is not None:
        T = _as_float("gt_cam_from_world", arrays["gt_cam_from_world"], allow_nan=True)
        _check_shape("gt_cam_from_world", T, (n, 4, 4))
        nan = np.isnan(T).reshape(n, -1)
        if (nan.any(1) & ~nan.all(1)).any():
            raise SceneFormatError("gt_cam_from_world", "a pose must be all finite or all NaN (unknown)")
        known = ~nan.any(1)
        R = T[known, :3, :3]
        if known.any():
            ortho = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max()
            if ortho > 1e-3 or (np.linalg.det(R) < 0).any():
                raise SceneFormatError("gt_cam_from_world", "rotation blocks must be proper rotations (R R^T = I, det R = 1)")
            if np.abs(T[known, 3] - [0, 0, 0, 1]).max() > 1e-6:
                raise SceneFormatError("gt_cam_from_world", "the last row of each pose must be [0, 0, 0, 1]")
        out["gt_cam_from_world"] = T
    if arrays.get("gt_points3d") is not None:
        gp = _as_float("gt_points3d", arrays["gt_points3d"])
        _check_shape("gt_points3d", gp, (None, 3))
        out["gt_points3d"] = gp
    if arrays.get("gt_outlier") is not None:
        go = np.asarray(arrays["gt_outlier"])
        if go.dtype.kind != "b":
            raise SceneFormatError("gt_outlier", f"must hold booleans, got dtype {go.dtype}")
        _check_shape("gt_outlier", go, (n,))
        out["gt_outlier"] = go
    if arrays.get("image_paths") is not None:
        ip = _as_str("image_paths", arrays["image_paths"])
        _check_shape("image_paths", ip, (n,))
        out["image_paths"] = ip
    if arrays.get("frontend_warnings") is not None:
        fw = _as_str("frontend_warnings", arrays["frontend_warnings"])
        _check_shape("frontend_warnings", fw, (None,))
        out["frontend_warnings"] = fw
    if arrays.get("intrinsics_K") is not None:
        iK = _as_float("intrinsics_K", arrays["intrinsics_K"])
        _check_shape("intrinsics_K", iK, (n, 3, 3))
        if (iK[:, 0, 0] <= 0).any() or (iK[:, 1, 1] <= 0).any():
            raise SceneFormatError("intrinsics_K", "focal lengths must be > 0")
        out["intrinsics_K"] = iK
    if arrays.get("intrinsics_source") is not None:
        src = _as_str("intrinsics_source", arrays["intrinsics_source"])
        _check_shape("intrinsics_source", src, (n,))
        out["intrinsics_source"] = src
    return out
