"""Real image sets and their ground truth: Middlebury, COLMAP, ETH3D, plain folders.

Every loader returns an :class:`ImageSet`: the image files, a view name per image,
the *working* image size and, where the dataset has them, true intrinsics, true
``cam_from_world`` poses and true 3D points — all in this package's conventions
(OpenCV camera; pixel (0, 0) at the centre of the top-left pixel; poses
``cam_from_world``). A front end (``gmsfm_lite.frontends``) turns an ImageSet into a
:class:`~gmsfm_lite.scene.Scene`.

Pixel conventions of the sources:

* **COLMAP / ETH3D** put (0, 0) at the corner of the top-left pixel;
  :mod:`gmsfm_lite.colmap_io` subtracts 0.5 px from principal points on reading.
* **Middlebury** (``*_par.txt``) says only "image origin top-left". Its
  calibration is taken as it is, with no 0.5 px shift: the effect is a 0.5 px
  offset of the principal point at most, far below what any front end here
  resolves, and the shift would be a guess about a convention the data does not
  state.

Downscaling (``max_side``) resizes so the longest side is at most ``max_side``
pixels (never upscales). The image is resampled by ``cv2.resize``, which maps
pixel centres to pixel centres, so a pixel coordinate transforms as
``x' = (x + 0.5) s_x - 0.5`` with ``s_x = W' / W`` (and the same in y), and the
intrinsics as ``K' = A K`` with ``A = [[s_x, 0, 0.5 s_x - 0.5], [0, s_y, 0.5 s_y - 0.5], [0, 0, 1]]``
(:func:`scale_intrinsics`). ``s_x`` and ``s_y`` differ slightly because sizes are
rounded to whole pixels; both are used exactly.

The ETH3D protocol of the paper (and of VGGSfM / MASt3R-SfM): a scene with more
than 50 images is evaluated on every second image (:func:`load_eth3d_scene`).
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .colmap_io import ColmapCamera, read_colmap
from .errors import ConfigError, DatasetError, GmsfmWarning
from .geometry import nearest_rotation, rigid_matrix, rotmat_to_quat_wxyz

# The 13 scenes of ETH3D's high-resolution multi-view *training* set (the ones with
# public ground truth), in the order of the paper's tables.
ETH3D_TRAINING_SCENES = (
    "courtyard", "delivery_area", "electro", "facade", "kicker", "meadow", "office",
    "pipes", "playground", "relief", "relief_2", "terrace", "terrains",
)
ETH3D_IMAGES = Path("images") / "dslr_images_undistorted"
ETH3D_CALIBRATION = Path("dslr_calibration_undistorted")

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")

# OpenCV's standard distortion vector (k1, k2, p1, p2, k3, k4, k5, k6): where each
# COLMAP model's parameters beyond the pinhole ones go. Fisheye models cannot be
# written in it and get a NaN row (see ImageSet.gt_distortion).
_OPENCV_DISTORTION_SLOTS = {
    "SIMPLE_PINHOLE": (), "PINHOLE": (),
    "SIMPLE_RADIAL": (0,), "RADIAL": (0, 1),
    "OPENCV": (0, 1, 2, 3), "FULL_OPENCV": (0, 1, 2, 3, 4, 5, 6, 7),
}


@dataclass(frozen=True, eq=False)
class ImageSet:
    """N images of one scene with optional ground truth, at a working resolution.

    All pixel quantities (``image_sizes``, ``gt_K``) are at the *working* size, the
    size the images are read at by :meth:`read_image`; ``original_sizes`` is the
    size of the files. Validated on construction (raises DatasetError).

    Attributes:
        paths: (N,) str, absolute paths of the image files.
        names: (N,) str, unique view names without white space at the ends (for a
            COLMAP dataset: the image NAME in its model, relative to the images folder).
        image_sizes: (N, 2) int64, working width and height.
        original_sizes: (N, 2) int64, width and height of the files.
        gt_K: (N, 3, 3) float64 true intrinsics at the working size, or None.
        gt_cam_from_world: (N, 4, 4) float64 true poses, all-NaN where unknown, or None.
        gt_points3d: (Q, 3) float64 true world points, or None.
        gt_outlier: (N,) bool, views that do not belong to the scene (mixed in), or None.
        gt_distortion: (N, 8) float64 true lens distortion as OpenCV's
            ``(k1, k2, p1, p2, k3, k4, k5, k6)`` (zeros: none; a NaN row: a model OpenCV's
            standard model cannot express, e.g. fisheye), or None. Resolution-independent.
        source: a short description (kind and path) used in messages.
    """

    paths: np.ndarray
    names: np.ndarray
    image_sizes: np.ndarray
    original_sizes: np.ndarray
    gt_K: np.ndarray | None = None
    gt_cam_from_world: np.ndarray | None = None
    gt_points3d: np.ndarray | None = None
    gt_outlier: np.ndarray | None = None
    gt_distortion: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        paths = np.asarray([str(p) for p in np.asarray(self.paths).reshape(-1)], dtype=str)
        n = len(paths)
        names = np.asarray([str(s) for s in np.asarray(self.names).reshape(-1)], dtype=str)
        if len(names) != n:
            raise DatasetError(f"ImageSet: {len(names)} names for {n} images")
        if n and len(set(names.tolist())) != n:
            dup = sorted({s for s in names.tolist() if names.tolist().count(s) > 1})[:3]
            raise DatasetError(f"ImageSet: view names must be unique; repeated: {dup}")
        if any((not s) or s != s.strip() or "\n" in s for s in names.tolist()):
            raise DatasetError("ImageSet: view names must be non-empty single lines without surrounding white space")

        def sizes(key, value):
            a = np.asarray(value)
            if a.shape != (n, 2) or a.dtype.kind not in "iu" or (a <= 0).any():
                raise DatasetError(f"ImageSet: {key} must be (N, 2) positive integers, got shape {a.shape}")
            return a.astype(np.int64)

        object.__setattr__(self, "paths", paths)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "image_sizes", sizes("image_sizes", self.image_sizes))
        object.__setattr__(self, "original_sizes", sizes("original_sizes", self.original_sizes))
        for key, shape in (("gt_K", (n, 3, 3)), ("gt_cam_from_world", (n, 4, 4)), ("gt_distortion", (n, 8))):
            value = getattr(self, key)
            if value is not None:
                a = np.asarray(value, dtype=np.float64)
                if a.shape != shape:
                    raise DatasetError(f"ImageSet: {key} must have shape {shape}, got {a.shape}")
                object.__setattr__(self, key, a)
        if self.gt_K is not None and not np.isfinite(self.gt_K).all():
            raise DatasetError("ImageSet: gt_K must be finite")
        if self.gt_points3d is not None:
            a = np.asarray(self.gt_points3d, dtype=np.float64).reshape(-1, 3)
            object.__setattr__(self, "gt_points3d", a)
        if self.gt_outlier is not None:
            a = np.asarray(self.gt_outlier)
            if a.shape != (n,) or a.dtype.kind != "b":
                raise DatasetError(f"ImageSet: gt_outlier must be (N,) bool, got {a.shape} {a.dtype}")
            object.__setattr__(self, "gt_outlier", a)

    # -- sizes and access -----------------------------------------------------------
    @property
    def n_views(self) -> int:
        return len(self.paths)

    def __len__(self) -> int:
        return self.n_views

    @property
    def scales(self) -> np.ndarray:
        """(N, 2) float64 ``(s_x, s_y)`` = working size / file size."""
        return self.image_sizes / self.original_sizes

    def read_image(self, view: int, gray: bool = False) -> np.ndarray:
        """Image ``view`` at its working size: (H, W, 3) uint8 BGR, or (H, W) uint8 if ``gray``.

        EXIF orientation tags are ignored, as COLMAP ignores them, so pixels match
        the calibration. Raises DatasetError if the file is unreadable or its size is
        not the expected ``original_sizes[view]``.
        """
        import cv2

        flags = (cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR) | cv2.IMREAD_IGNORE_ORIENTATION
        path = self.paths[view]
        img = _decode_image(path, flags)
        problem = truncation_of(path)
        if problem:
            warnings.warn(f"{path}: {problem} (Pillow); its view keeps only the part that could be decoded",
                          GmsfmWarning, stacklevel=2)
        h, w = img.shape[:2]
        if (w, h) != tuple(self.original_sizes[view]):
            raise DatasetError(f"image {path} is {w}x{h} but its calibration says "
                               f"{self.original_sizes[view][0]}x{self.original_sizes[view][1]}")
        tw, th = (int(x) for x in self.image_sizes[view])
        if (tw, th) != (w, h):
            # INTER_AREA averages the source pixels each output pixel covers: no aliasing
            # when shrinking, which matters for feature detection.
            img = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        return img

    # -- derived sets ------------------------------------------------------------------
    def downscaled(self, max_side: int | None) -> "ImageSet":
        """The same images read with the longest side at most ``max_side`` px (None: as is).

        Sizes are computed from the *file* size, so downscaling twice to the same
        ``max_side`` is a no-op; intrinsics are rescaled exactly (module docstring).
        Never upscales beyond the files.
        """
        if max_side is None:
            return self
        if int(max_side) < 8:
            raise ConfigError(f"max_side must be at least 8 pixels, got {max_side}")
        new = np.array([resized_size(w, h, max_side) for w, h in self.original_sizes], dtype=np.int64).reshape(-1, 2)
        new = np.minimum(new, self.image_sizes)  # never go back up above a previous downscale
        if np.array_equal(new, self.image_sizes):
            return self
        gt_K = None
        if self.gt_K is not None:
            step = new / self.image_sizes  # from the current working size to the new one
            gt_K = np.stack([scale_intrinsics(K, sx, sy) for K, (sx, sy) in zip(self.gt_K, step)])
        return replace(self, image_sizes=new, gt_K=gt_K)

    def subset(self, views: Sequence[int]) -> "ImageSet":
        """The images ``views`` (in that order), ground truth kept (true points whole)."""
        views = np.asarray(views, dtype=np.int64).reshape(-1)
        if len(np.unique(views)) != len(views) or (len(views) and (views.min() < 0 or views.max() >= self.n_views)):
            raise ConfigError(f"subset needs distinct view indices in [0, {self.n_views})")
        changes = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("gt_points3d", "source") or value is None:
                continue
            changes[f.name] = value[views]
        return replace(self, **changes)

    def with_foreign_views(self, other: "ImageSet", count: int) -> "ImageSet":
        """This set with ``count`` views of ``other`` appended, flagged in ``gt_outlier``.

        The views taken from ``other`` are spread evenly over it (deterministic). Their
        true poses live in ``other``'s world, which has no relation to this one, so
        they are stored as unknown (NaN): the pose metrics skip them, the pruning
        metrics count them. True intrinsics are kept only if both sets have them;
        true points are this set's. A foreign name that collides with one of ours
        gets the prefix ``mixin/``.
        """
        if count < 1 or count > other.n_views:
            raise ConfigError(f"mix-in count must lie in [1, {other.n_views}] (views of {other.source}), got {count}")
        pick = np.unique(np.round(np.linspace(0, other.n_views - 1, count)).astype(np.int64))
        foreign = other.subset(pick)
        ours = set(self.names.tolist())
        names = [f"mixin/{s}" if s in ours else s for s in foreign.names.tolist()]
        n, m = self.n_views, foreign.n_views
        gt_K = None
        if self.gt_K is not None and foreign.gt_K is not None:
            gt_K = np.concatenate([self.gt_K, foreign.gt_K])
        gt_T = None
        if self.gt_cam_from_world is not None:
            gt_T = np.concatenate([self.gt_cam_from_world, np.full((m, 4, 4), np.nan)])
        dist = None
        if self.gt_distortion is not None and foreign.gt_distortion is not None:
            dist = np.concatenate([self.gt_distortion, foreign.gt_distortion])
        outlier = np.zeros(n, bool) if self.gt_outlier is None else self.gt_outlier
        return ImageSet(
            paths=np.concatenate([self.paths, foreign.paths]),
            names=np.array(self.names.tolist() + names),
            image_sizes=np.concatenate([self.image_sizes, foreign.image_sizes]),
            original_sizes=np.concatenate([self.original_sizes, foreign.original_sizes]),
            gt_K=gt_K, gt_cam_from_world=gt_T, gt_points3d=self.gt_points3d,
            gt_outlier=np.concatenate([outlier, np.ones(m, bool)]), gt_distortion=dist,
            source=f"{self.source} + {m} views of {other.source}",
        )

    def relative_paths(self, scene_file: str | os.PathLike) -> np.ndarray:
        """(N,) str image paths relative to the folder of ``scene_file`` (the scene format's rule)."""
        folder = Path(scene_file).resolve().parent
        return np.array([os.path.relpath(p, folder) for p in self.paths.tolist()], dtype=str)


# ----------------------------------------------------------------------------- pixel maths


def resized_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """(W', H') with the longest side at most ``max_side``, aspect kept, rounded to whole pixels."""
    s = float(max_side) / max(width, height)
    if s >= 1.0:
        return int(width), int(height)
    return max(1, int(round(width * s))), max(1, int(round(height * s)))


#: the 35 mm film frame (36 x 24 mm) whose diagonal "35 mm-equivalent" focal lengths refer to
FILM_DIAGONAL_MM = math.hypot(36.0, 24.0)


def exif_focal_px(path: str | os.PathLike) -> float | None:
    """Focal length in pixels of an image file from its EXIF ``FocalLengthIn35mmFilm``, or None.

    The 35 mm-equivalent focal scales with the frame's diagonal, so in pixels it is
    ``f35 * hypot(W, H) / hypot(36, 24)`` for the file's W x H (orientation ignored,
    as everywhere here). None when the file has no such tag (PNGs, most rendered or
    edited images) or Pillow cannot read it: the caller then falls back to a guess.
    """
    try:
        from PIL import Image

        with Image.open(str(path)) as im:
            f35 = im.getexif().get_ifd(0x8769).get(0xA405)  # Exif IFD, FocalLengthIn35mmFilm
            w, h = im.size
    except Exception:  # no Pillow, or a file it cannot parse: no EXIF focal, not an error
        return None
    try:
        f35 = float(f35)
    except (TypeError, ValueError):
        return None
    return f35 * math.hypot(w, h) / FILM_DIAGONAL_MM if f35 > 0 else None


def exif_camera(path: str | os.PathLike) -> str | None:
    """The camera an image file says took it — EXIF Make, Model and FocalLength — or None.

    Two files with different answers may have different focal lengths (another
    camera, or a zoom setting); files with the same answer are taken to share one.
    """
    try:
        from PIL import Image

        with Image.open(str(path)) as im:
            exif = im.getexif()
            make, model = exif.get(0x010F), exif.get(0x0110)
            focal = exif.get_ifd(0x8769).get(0x920A)  # Exif IFD, FocalLength (mm)
    except Exception:  # no Pillow, or a file it cannot parse: no camera known
        return None
    parts = [str(x).strip() for x in (make, model) if x]
    if focal is not None:
        try:
            parts.append(f"{float(focal):g} mm")
        except (TypeError, ValueError, ZeroDivisionError):
            pass
    return " ".join(parts) or None


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics (3, 3) of an image resized by ``(sx, sy)``, centre-of-pixel origin.

    A pixel coordinate maps as ``x' = (x + 0.5) sx - 0.5``, so ``K' = A K`` with
    ``A = [[sx, 0, 0.5 sx - 0.5], [0, sy, 0.5 sy - 0.5], [0, 0, 1]]`` (focal and skew
    scale, the principal point moves with the pixel centres).
    """
    A = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return A @ np.asarray(K, dtype=np.float64)


def image_size_of(path: str | os.PathLike) -> tuple[int, int]:
    """(W, H) of an image file, read from its header where possible (EXIF orientation ignored)."""
    path = str(path)
    try:
        from PIL import Image  # header only: much faster than decoding a 24-megapixel JPEG

        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except ImportError:
        pass
    except Exception as exc:  # PIL raises many types for a damaged or unknown file
        raise DatasetError(f"cannot read image {path}: {exc}") from exc
    import cv2

    img = _decode_image(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION)
    return int(img.shape[1]), int(img.shape[0])


def _decode_image(path: str | os.PathLike, flags: int) -> np.ndarray:
    """The image file ``path`` decoded by OpenCV with ``flags``; DatasetError if it cannot be read.

    OpenCV's ``imread`` takes the name as UTF-8 text. A name that is not UTF-8
    (bytes such as ``b"\\xff.png"``, or any non-ASCII name under ``LC_ALL=C``) is a
    Python string with lone surrogates, which crashed the process (SIGSEGV): such a
    file is read by Python and decoded from memory (``cv2.imdecode``; unlike
    ``imread`` it refuses a truncated JPEG instead of keeping its first part).
    """
    import cv2

    path = os.fspath(path)
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:
            raise DatasetError(f"cannot read image {path}: {exc.strerror or exc}") from exc
        img = cv2.imdecode(data, flags) if data.size else None
    else:
        img = cv2.imread(path, flags)
    if img is None:
        raise DatasetError(f"cannot read image {path}")
    return img


def truncation_of(path: str | os.PathLike) -> str | None:
    """Why an image file ends before its pixel data does (Pillow's words), or None.

    OpenCV decodes a truncated JPEG or PNG without an error (libjpeg prints only
    "Premature end of JPEG file", without the file's name, and the rest of the image
    is grey); Pillow refuses it. A JPEG is decoded at 1/8 scale (``draft``), which
    still reads every byte, so the check costs little. None also when Pillow is
    missing or does not know the format: OpenCV's reading then decides alone.
    """
    try:
        from PIL import Image
    except ImportError:
        return None
    try:
        with Image.open(str(path)) as im:
            im.draft("L", (max(1, im.size[0] // 8), max(1, im.size[1] // 8)))
            im.load()
    except OSError as exc:
        return str(exc) if "truncated" in str(exc) else None
    except Exception:  # Pillow raises many types for formats it reads differently from OpenCV
        return None
    return None


def _opencv_distortion(camera: ColmapCamera) -> np.ndarray:
    """(8,) the camera's distortion as OpenCV's standard vector (NaN if it has no such form)."""
    out = np.zeros(8)
    slots = _OPENCV_DISTORTION_SLOTS.get(camera.model)
    if slots is None:
        return np.full(8, np.nan)
    extra = camera.distortion
    out[list(slots)] = extra[: len(slots)]
    return out


def _is_image(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in IMAGE_EXTENSIONS and not path.name.startswith(".")


# ----------------------------------------------------------------------------- loaders


def require_folder(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path if it is a folder; else DatasetError saying what it is instead.

    A file, a broken link, a file on the way (``FILE/scene``), or nothing at all: each
    gets its own message (``what`` names the role, e.g. "ETH3D root").
    """
    path = Path(path)
    if path.is_dir():
        return path
    if path.is_symlink() and not path.exists():
        raise DatasetError(f"{what} {path} is a broken link (to {os.readlink(path)})")
    if path.exists():
        raise DatasetError(f"{what} {path} is a file, not a folder")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise DatasetError(f"{what} {path}: {parent} is a file, not a folder")
            break
    raise DatasetError(f"{what} {path} does not exist")


def load_images_folder(folder: str | os.PathLike, max_side: int | None = None) -> ImageSet:
    """Every image file directly in ``folder`` (sorted by name), no ground truth."""
    folder = require_folder(folder, "image folder")
    entries = sorted(folder.iterdir(), key=lambda p: p.name)
    for p in entries:
        if p.is_symlink() and not p.exists() and p.suffix.lower() in IMAGE_EXTENSIONS:
            warnings.warn(f"skipping {p}: a broken link (to {os.readlink(p)})", GmsfmWarning, stacklevel=2)
    files = [p for p in entries if _is_image(p)]
    if not files:
        raise DatasetError(f"{folder} holds no image files (looked for {', '.join(IMAGE_EXTENSIONS)})")
    sizes = np.array([image_size_of(p) for p in files], dtype=np.int64)
    return ImageSet(paths=np.array([str(p.resolve()) for p in files]), names=np.array([p.name for p in files]),
                    image_sizes=sizes, original_sizes=sizes, source=f"image folder {folder}").downscaled(max_side)


def _find_par_file(path: Path) -> Path:
    if path.is_file():
        return path
    require_folder(path, "Middlebury dataset")
    found = sorted(path.glob("*_par.txt"))
    if len(found) != 1:
        raise DatasetError(f"{path} must hold exactly one Middlebury camera file *_par.txt, found "
                           f"{[p.name for p in found] or 'none'}")
    return found[0]


def load_middlebury(par_file_or_folder: str | os.PathLike, max_side: int | None = None) -> ImageSet:
    """A Middlebury multi-view set from its ``*_par.txt`` (or the folder holding it).

    The file's first line is the number of images, then one line per image:
    ``name k11 .. k33 r11 .. r33 t1 t2 t3`` with ``P = K [R | t]`` and ``R, t`` the
    cam_from_world pose. Images lie beside the par file. Intrinsics are used as
    given (no 0.5 px shift; see the module docstring); rotations are snapped to
    the nearest rotation (the file's have ~1e-8 rounding) and refused if they are
    not rotations. Views keep the file's order.
    """
    par = _find_par_file(Path(par_file_or_folder))
    lines = [ln.strip() for ln in par.read_text().splitlines() if ln.strip()]
    if not lines:
        raise DatasetError(f"{par} is empty")
    try:
        count = int(lines[0].split()[0])
    except ValueError as exc:
        raise DatasetError(f"{par} line 1: expected the number of images, got '{lines[0]}'") from exc
    rows = lines[1:]
    if len(rows) != count:
        raise DatasetError(f"{par}: line 1 announces {count} images but {len(rows)} camera lines follow")
    names, Ks, Ts = [], [], []
    for number, line in enumerate(rows, 2):
        tok = line.split()
        if len(tok) != 22:
            raise DatasetError(f"{par} line {number}: expected a name and 21 numbers, got {len(tok)} fields")
        try:
            values = np.array([float(x) for x in tok[1:]])
        except ValueError as exc:
            raise DatasetError(f"{par} line {number}: cannot parse the numbers of '{tok[0]}'") from exc
        K, R, t = values[:9].reshape(3, 3), values[9:18].reshape(3, 3), values[18:21]
        if not np.isfinite(values).all() or abs(K[2, 2]) < 1e-12:
            raise DatasetError(f"{par} line {number}: intrinsics of '{tok[0]}' are not a camera matrix")
        K = K / K[2, 2]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
            raise DatasetError(f"{par} line {number}: the matrix R of '{tok[0]}' is not a rotation")
        names.append(tok[0])
        Ks.append(K)
        Ts.append(rigid_matrix(nearest_rotation(R), t))
    folder = par.parent
    paths = [folder / s for s in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"{par}: {len(missing)} image file(s) missing, e.g. {missing[0]}")
    sizes = np.array([image_size_of(p) for p in paths], dtype=np.int64)
    return ImageSet(paths=np.array([str(p.resolve()) for p in paths]), names=np.array(names),
                    image_sizes=sizes, original_sizes=sizes, gt_K=np.stack(Ks), gt_cam_from_world=np.stack(Ts),
                    gt_distortion=np.zeros((len(names), 8)), source=f"Middlebury {par}").downscaled(max_side)


def load_colmap_dataset(images_dir: str | os.PathLike, model_dir: str | os.PathLike,
                        max_side: int | None = None) -> ImageSet:
    """Images with a COLMAP model as ground truth (text ``*.txt`` or binary ``*.bin``).

    Every image of the model is a view, sorted by its NAME, which is a path relative
    to ``images_dir`` and becomes the view name. Intrinsics are the pinhole part of
    each camera in this package's pixel convention; distortion parameters go to
    ``gt_distortion`` (they are not applied). Image sizes come from the cameras and
    are checked against the files when the images are read.
    """
    images_dir, model_dir = require_folder(images_dir, "images folder"), require_folder(model_dir, "COLMAP model folder")
    model = read_colmap(model_dir)
    if not model.images:
        raise DatasetError(f"the COLMAP model in {model_dir} lists no images")
    images = sorted(model.images.values(), key=lambda im: im.name)
    paths, Ks, Ts, sizes, dist = [], [], [], [], []
    for im in images:
        if im.camera_id not in model.cameras:
            raise DatasetError(f"COLMAP model {model_dir}: image {im.name} uses camera {im.camera_id}, "
                               f"which its cameras do not define")
        cam = model.cameras[im.camera_id]
        path = images_dir / im.name
        if not path.is_file():
            raise DatasetError(f"image {im.name} of the COLMAP model in {model_dir} is not in {images_dir}")
        paths.append(str(path.resolve()))
        Ks.append(cam.K)
        Ts.append(im.cam_from_world)
        sizes.append((cam.width, cam.height))
        dist.append(_opencv_distortion(cam))
    sizes = np.array(sizes, dtype=np.int64)
    return ImageSet(paths=np.array(paths), names=np.array([im.name for im in images]), image_sizes=sizes,
                    original_sizes=sizes, gt_K=np.stack(Ks), gt_cam_from_world=np.stack(Ts),
                    gt_points3d=model.points3d if len(model.points3d) else None, gt_distortion=np.stack(dist),
                    source=f"COLMAP model {model_dir}").downscaled(max_side)


def eth3d_subsample(n_images: int, max_images: int = 50) -> np.ndarray:
    """Indices (into the name-sorted images) the paper's ETH3D protocol evaluates.

    Up to ``max_images`` images: all. More: every second image (stride 2 from the
    first), which is the paper's rule for ETH3D (at most 76 images, so at most 38
    remain). For a set so large that every second image still exceeds
    ``max_images`` — not the case for ETH3D — the stride grows to
    ``ceil(n / max_images)`` so the promise "at most ``max_images``" holds.
    """
    if max_images < 1:
        raise ConfigError(f"max_images must be >= 1, got {max_images}")
    if n_images <= max_images:
        return np.arange(n_images)
    stride = max(2, math.ceil(n_images / max_images))
    return np.arange(0, n_images, stride)


def load_eth3d_scene(scene_dir: str | os.PathLike, max_images: int | None = 50,
                     max_side: int | None = None) -> ImageSet:
    """One ETH3D high-resolution scene, with the paper's image selection.

    Layout: ``SCENE/images/dslr_images_undistorted/*.JPG`` and
    ``SCENE/dslr_calibration_undistorted/{cameras,images,points3D}.txt`` (COLMAP text,
    PINHOLE cameras). NAMEs in images.txt are relative to ``SCENE/images/`` (e.g.
    ``dslr_images_undistorted/DSC_0286.JPG``) and are the view names. Images are
    sorted by name and subsampled by :func:`eth3d_subsample` (``max_images=None``:
    all). ETH3D's originals are 6048 x 4032, so pass ``max_side`` (e.g. 640) to
    work at a size a CPU can handle; intrinsics are rescaled exactly.
    """
    scene_dir = require_folder(scene_dir, "ETH3D scene")
    calib = scene_dir / ETH3D_CALIBRATION
    if not (calib / "cameras.txt").is_file() or not (scene_dir / ETH3D_IMAGES).is_dir():
        raise DatasetError(f"{scene_dir} is not an ETH3D scene: expected {ETH3D_IMAGES}/ and "
                           f"{ETH3D_CALIBRATION}/cameras.txt inside it")
    full = load_colmap_dataset(scene_dir / "images", calib)
    if max_images is not None:
        full = full.subset(eth3d_subsample(full.n_views, max_images))
    return replace(full, source=f"ETH3D scene {scene_dir.name} ({scene_dir})").downscaled(max_side)


def is_eth3d_scene(path: str | os.PathLike) -> bool:
    path = Path(path)
    return (path / ETH3D_CALIBRATION / "cameras.txt").is_file() and (path / ETH3D_IMAGES).is_dir()


def list_eth3d_scenes(root: str | os.PathLike) -> list[str]:
    """Names of the ETH3D scenes present under ``root``.

    The 13 training scenes (:data:`ETH3D_TRAINING_SCENES`) come first, in their
    order, then any other folder in the ETH3D layout (sorted), so a partial
    download or a test scene works the same way.
    """
    root = require_folder(root, "ETH3D root")
    present = {p.name for p in root.iterdir() if p.is_dir() and is_eth3d_scene(p)}
    known = [s for s in ETH3D_TRAINING_SCENES if s in present]
    return known + sorted(present - set(known))


def write_eth3d_layout(imageset: ImageSet, root: str | os.PathLike, scene_name: str,
                       jpeg_quality: int = 95) -> Path:
    """Write ``imageset`` as an ETH3D scene ``root/scene_name`` (what real ETH3D looks like).

    Writes ``images/dslr_images_undistorted/<stem>.JPG`` at the set's working size and
    ``dslr_calibration_undistorted/{cameras,images,points3D}.txt`` with one PINHOLE
    camera per image (COLMAP's pixel convention: +0.5 px on the principal point).

    ETH3D's images are *undistorted*, so distorted sources are undistorted here with
    OpenCV (``cv2.undistort``, same K, so the pinhole camera of the written file is
    exact). Dropping the radial term instead is not good enough for lund_door:
    its ``k = -0.034`` moves the image corners by about 9 px at full size (3 px at
    640 px), more than the matching noise. A source whose distortion cannot be
    expressed in OpenCV's standard model (fisheye) is refused.

    POINTS2D lines are left empty and points3D.txt lists the true points with
    empty tracks: the loaders read poses, intrinsics and points only.
    Needs true intrinsics and a known pose for every view. Returns the scene folder.
    """
    import cv2

    if imageset.gt_K is None or imageset.gt_cam_from_world is None:
        raise DatasetError("write_eth3d_layout needs true intrinsics and poses (gt_K, gt_cam_from_world)")
    if not np.isfinite(imageset.gt_cam_from_world).all():
        raise DatasetError("write_eth3d_layout needs a known pose for every view; some are unknown (NaN)")
    if imageset.gt_distortion is not None and np.isnan(imageset.gt_distortion).any():
        raise DatasetError("write_eth3d_layout cannot undistort a fisheye camera model")
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", scene_name):
        raise ConfigError(f"scene name {scene_name!r} must be a plain folder name")
    scene_dir = Path(root) / scene_name
    out_images = scene_dir / ETH3D_IMAGES
    calib = scene_dir / ETH3D_CALIBRATION
    out_images.mkdir(parents=True, exist_ok=True)
    calib.mkdir(parents=True, exist_ok=True)
    stems = [Path(s).stem for s in imageset.names.tolist()]
    if len(set(stems)) != len(stems):
        raise DatasetError("write_eth3d_layout: two views would get the same file name (same stem)")
    cam_lines, image_lines = [], []
    for v in range(imageset.n_views):
        img = imageset.read_image(v)
        K = imageset.gt_K[v]
        if imageset.gt_distortion is not None and np.any(imageset.gt_distortion[v] != 0):
            # OpenCV's remap samples at pixel centres, this package's convention: K is used as is.
            img = cv2.undistort(img, K, imageset.gt_distortion[v], None, K)
        rel = f"{ETH3D_IMAGES.name}/{stems[v]}.JPG"
        if not cv2.imwrite(str(scene_dir / "images" / rel), img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]):
            raise DatasetError(f"cannot write {scene_dir / 'images' / rel}")
        w, h = imageset.image_sizes[v]
        cam_lines.append(f"{v + 1} PINHOLE {w} {h} {K[0, 0]:.12g} {K[1, 1]:.12g} "
                         f"{K[0, 2] + 0.5:.12g} {K[1, 2] + 0.5:.12g}")
        T = imageset.gt_cam_from_world[v]
        q = rotmat_to_quat_wxyz(T[:3, :3])
        image_lines.append(f"{v + 1} " + " ".join(f"{x:.15g}" for x in (*q, *T[:3, 3])) + f" {v + 1} {rel}")
    (calib / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(cam_lines)}\n" + "\n".join(cam_lines) + "\n")
    (calib / "images.txt").write_text(
        "# Image list with two lines of data per image:\n"
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        f"# Number of images: {len(image_lines)}, mean observations per image: 0\n"
        + "".join(line + "\n\n" for line in image_lines))
    pts = imageset.gt_points3d if imageset.gt_points3d is not None else np.zeros((0, 3))
    (calib / "points3D.txt").write_text(
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        f"# Number of points: {len(pts)}, mean track length: 0\n"
        + "".join(f"{q + 1} {x:.10g} {y:.10g} {z:.10g} 128 128 128 0\n" for q, (x, y, z) in enumerate(pts)))
    return scene_dir


# ----------------------------------------------------------------------------- detection


def multi_camera_set(images: ImageSet, folder: str | os.PathLike, seed: int = 0, crop=(0.6, 1.0), long_side=(320, 640),
                     about: str = "centre") -> ImageSet:
    """A test set of several cameras with the true K known: every view of ``images`` its own crop and size.

    Each view (undistorted first where it has lens distortion) is cropped to a random share
    ``crop`` of its size (a different field of view, as a zoom or another sensor gives) and
    resized so that its long side is a random ``long_side`` px (a different focal in pixels);
    the files go to ``folder``. The crop is centred on the image centre (``about="centre"``) or
    on the true principal point (``"principal-point"``: the largest window of the drawn share
    that fits, so that every view's principal point lies at its image centre, where the front
    end and Eq. 2 hold it). The true intrinsics follow exactly (pixel centres at integers:
    ``x' = (x - x0 + 0.5) s - 0.5``), the poses are the dataset's. ``benchmarks/multi_camera.py``
    and ``docs/real-images.md`` use it.

    Args:
        images: views with ``gt_K`` (and ``gt_cam_from_world``, carried over).
        seed: the draws of the crops and sizes.
    """
    if images.gt_K is None:
        raise ConfigError("a multi-camera set needs the true intrinsics (gt_K) of the views it crops")
    if about not in ("centre", "principal-point"):
        raise ConfigError(f"about must be 'centre' or 'principal-point', got {about!r}")
    import cv2

    rng = np.random.default_rng(seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths, sizes, K = [], [], []
    for v in range(images.n_views):
        img = images.read_image(v)
        if images.gt_distortion is not None and np.any(images.gt_distortion[v] != 0):
            img = cv2.undistort(img, images.gt_K[v], images.gt_distortion[v], None, images.gt_K[v])  # pinhole out
        h, w = img.shape[:2]
        c = rng.uniform(*crop)
        cw, ch = int(round(c * w)), int(round(c * h))
        x0, y0 = (w - cw) // 2, (h - ch) // 2
        if about == "principal-point":  # a window centred on it: pixel centre (cw - 1) / 2 lands on it
            cx, cy = images.gt_K[v][0, 2], images.gt_K[v][1, 2]
            cw = min(cw, 2 * int(min(cx + 0.5, w - 0.5 - cx)))
            ch = min(ch, 2 * int(min(cy + 0.5, h - 0.5 - cy)))
            x0, y0 = int(round(cx - (cw - 1) / 2)), int(round(cy - (ch - 1) / 2))
        target = rng.uniform(*long_side)
        out_w, out_h = int(round(cw * target / max(cw, ch))), int(round(ch * target / max(cw, ch)))
        out = cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (out_w, out_h), interpolation=cv2.INTER_AREA)
        sx, sy = out_w / cw, out_h / ch
        k = images.gt_K[v].copy()
        k[0, 0], k[0, 1], k[1, 1] = k[0, 0] * sx, k[0, 1] * sx, k[1, 1] * sy
        k[0, 2], k[1, 2] = (k[0, 2] - x0 + 0.5) * sx - 0.5, (k[1, 2] - y0 + 0.5) * sy - 0.5
        path = folder / f"{Path(images.names[v]).stem}.png"
        cv2.imwrite(str(path), out)
        paths.append(str(path))
        sizes.append((out_w, out_h))
        K.append(k)
    sizes = np.array(sizes, dtype=np.int64)
    return ImageSet(paths=np.array(paths), names=images.names, image_sizes=sizes, original_sizes=sizes,
                    gt_K=np.array(K), gt_cam_from_world=images.gt_cam_from_world, gt_points3d=images.gt_points3d,
                    source=f"{images.source}, cropped and resized per view (seed {seed})")


def _colmap_model_dir(folder: Path) -> Path | None:
    """Where a COLMAP dataset folder keeps its model (text or binary), if it has one."""
    for cand in (folder / "colmap_ground_truth", folder / "sparse" / "0", folder / "sparse", folder / "colmap"):
        if any(all((cand / f"{name}.{ext}").is_file() for name in ("cameras", "images")) for ext in ("txt", "bin")):
            return cand
    return None


def detect_dataset(path: str | os.PathLike) -> str:
    """What kind of dataset ``path`` is: ``middlebury``, ``eth3d``, ``colmap`` or ``images``.

    * ``middlebury``: a ``*_par.txt`` file, or a folder holding one;
    * ``eth3d``: a folder in the ETH3D layout (:func:`load_eth3d_scene`);
    * ``colmap``: a folder with ``images/`` and a model (text or binary) in ``colmap_ground_truth/``,
      ``sparse/0/``, ``sparse/`` or ``colmap/``;
    * ``images``: a folder with image files and none of the above.

    Raises DatasetError naming what was looked for when nothing fits (and names the
    scenes when ``path`` is a root of several ETH3D scenes).
    """
    path = Path(path)
    if path.is_file():
        if path.name.endswith("_par.txt"):
            return "middlebury"
        raise DatasetError(f"{path} is a file but not a Middlebury *_par.txt camera file")
    require_folder(path, "dataset")
    if is_eth3d_scene(path):
        return "eth3d"
    if (path / "images").is_dir() and _colmap_model_dir(path) is not None:
        return "colmap"
    if list(path.glob("*_par.txt")):
        return "middlebury"
    if any(_is_image(p) for p in path.iterdir()):
        return "images"
    scenes = list_eth3d_scenes(path)
    if scenes:
        raise DatasetError(f"{path} holds several ETH3D scenes ({', '.join(scenes)}); pass one scene folder")
    raise DatasetError(f"{path}: not a Middlebury par file/folder, an ETH3D scene, a COLMAP dataset "
                       f"(images/ + colmap_ground_truth/ or sparse/) or a folder of images")


def load_dataset(path: str | os.PathLike, max_side: int | None = None, max_images: int | None = 50) -> ImageSet:
    """Load ``path`` with the loader :func:`detect_dataset` picks.

    ``max_images`` applies the ETH3D protocol to ETH3D scenes only (other datasets
    are loaded whole).
    """
    kind = detect_dataset(path)
    path = Path(path)
    if kind == "middlebury":
        return load_middlebury(path, max_side=max_side)
    if kind == "eth3d":
        return load_eth3d_scene(path, max_images=max_images, max_side=max_side)
    if kind == "colmap":
        return load_colmap_dataset(path / "images", _colmap_model_dir(path), max_side=max_side)
    return load_images_folder(path, max_side=max_side)
