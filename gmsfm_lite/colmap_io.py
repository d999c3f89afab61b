"""COLMAP models: the text format (``cameras.txt``, ``images.txt``, ``points3D.txt``) and the binary one (``*.bin``).

COLMAP stores ``cam_from_world`` as a quaternion ``(qw, qx, qy, qz)`` and a
translation, and puts pixel (0, 0) at the *corner* of the top-left pixel; this
package puts it at the pixel's centre, so 0.5 px is added on writing and removed
on reading. The reader also understands the other camera models ETH3D and
lund_door use (their distortion parameters are returned, not applied).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DatasetError, GmsfmError
from .geometry import quat_wxyz_to_rotmat, rigid_matrix, rotmat_to_quat_wxyz

# model name -> (number of params, index of fx, fy, cx, cy in the params; fy None: same as fx)
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": (3, 0, None, 1, 2),
    "PINHOLE": (4, 0, 1, 2, 3),
    "SIMPLE_RADIAL": (4, 0, None, 1, 2),
    "RADIAL": (5, 0, None, 1, 2),
    "OPENCV": (8, 0, 1, 2, 3),
    "FULL_OPENCV": (12, 0, 1, 2, 3),
    "SIMPLE_RADIAL_FISHEYE": (4, 0, None, 1, 2),
    "RADIAL_FISHEYE": (5, 0, None, 1, 2),
    "OPENCV_FISHEYE": (8, 0, 1, 2, 3),
    "THIN_PRISM_FISHEYE": (12, 0, 1, 2, 3),
}


@dataclass
class ColmapCamera:
    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    @property
    def K(self) -> np.ndarray:
        """(3, 3) pinhole part, principal point in this package's convention (centre of pixel 0 at 0)."""
        _, fx, fy, cx, cy = CAMERA_MODELS[self.model]
        p = self.params
        f_x = p[fx]
        f_y = p[fy] if fy is not None else p[fx]
        return np.array([[f_x, 0, p[cx] - 0.5], [0, f_y, p[cy] - 0.5], [0, 0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """The parameters beyond the pinhole ones (empty for PINHOLE / SIMPLE_PINHOLE)."""
        n_pinhole = 3 if CAMERA_MODELS[self.model][2] is None else 4
        return self.params[n_pinhole:]


@dataclass
class ColmapImage:
    image_id: int
    camera_id: int
    name: str
    cam_from_world: np.ndarray  # (4, 4)
    xy: np.ndarray  # (n, 2) observations, this package's pixel convention
    point3d_ids: np.ndarray  # (n,) -1 for none


@dataclass
class ColmapModel:
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points3d: np.ndarray  # (Q, 3)
    point_ids: np.ndarray  # (Q,)

    def image_by_name(self) -> dict[str, ColmapImage]:
        return {im.name: im for im in self.images.values()}


def _text_of(path: Path) -> str:
    """The text of a model file; DatasetError naming it when it is missing or not UTF-8 text."""
    if not path.is_file():
        raise DatasetError(f"COLMAP model file missing: {path}")
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise DatasetError(f"{path} line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                           "a COLMAP text model is plain text") from None


def _lines(path: Path):
    for number, line in enumerate(_text_of(path).splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield number, line


def read_colmap_text(folder) -> ColmapModel:
    """Read a COLMAP text model from ``folder`` (cameras.txt, images.txt, points3D.txt)."""
    folder = Path(folder)
    cameras = {}
    for number, line in _lines(folder / "cameras.txt"):
        tok = line.split()
        try:
            cid, model, w, h = int(tok[0]), tok[1], int(tok[2]), int(tok[3])
            params = np.array([float(x) for x in tok[4:]])
        except (ValueError, IndexError) as exc:
            raise DatasetError(f"{folder / 'cameras.txt'} line {number}: cannot parse '{line}'") from exc
        if model not in CAMERA_MODELS:
            raise DatasetError(f"{folder / 'cameras.txt'} line {number}: unsupported camera model {model}")
        if len(params) != CAMERA_MODELS[model][0]:
            raise DatasetError(f"{folder / 'cameras.txt'} line {number}: {model} needs {CAMERA_MODELS[model][0]} params")
        cameras[cid] = ColmapCamera(cid, model, w, h, params)
    images = {}
    rows = list(_lines_keep_empty(folder / "images.txt"))
    while rows and not rows[-1][1]:
        rows.pop()  # trailing blank lines are no image (a last image without POINTS2D line reads as empty)
    k = 0
    while k < len(rows):
        number, line = rows[k]
        tok = line.split()
        try:
            iid = int(tok[0])
            q = np.array([float(x) for x in tok[1:5]])
            t = np.array([float(x) for x in tok[5:8]])
            cid = int(tok[8])
            name = " ".join(tok[9:])
        except (ValueError, IndexError) as exc:
            raise DatasetError(f"{folder / 'images.txt'} line {number}: cannot parse '{line}'") from exc
        obs = rows[k + 1][1].split() if k + 1 < len(rows) else []
        try:
            arr = np.array([float(x) for x in obs]).reshape(-1, 3) if obs else np.zeros((0, 3))
        except ValueError as exc:
            raise DatasetError(f"{folder / 'images.txt'} line {rows[k + 1][0]}: POINTS2D of image {iid} must be "
                               f"triples X Y POINT3D_ID") from exc
        images[iid] = ColmapImage(iid, cid, name, rigid_matrix(quat_wxyz_to_rotmat(q), t),
                                  arr[:, :2] - 0.5, arr[:, 2].astype(np.int64))
        k += 2
    pts, ids = [], []
    p3d = folder / "points3D.txt"
    if p3d.is_file():
        for number, line in _lines(p3d):
            tok = line.split()
            try:
                ids.append(int(tok[0]))
                pts.append([float(x) for x in tok[1:4]])
            except (ValueError, IndexError) as exc:
                raise DatasetError(f"{p3d} line {number}: cannot parse '{line[:80]}'") from exc
            if len(pts[-1]) != 3:
                raise DatasetError(f"{p3d} line {number}: a point needs an id and X Y Z")
    return ColmapModel(cameras, images, np.array(pts).reshape(-1, 3), np.array(ids, dtype=np.int64))


def read_colmap(folder) -> ColmapModel:
    """Read the COLMAP model in ``folder``: text if ``cameras.txt`` or ``images.txt`` is there, else binary.

    A folder with either text file holds a text model, so a broken or missing one is
    reported as such (the line at fault, or which file is missing), not as a missing
    ``cameras.bin``.
    """
    folder = Path(folder)
    if any((folder / name).exists() for name in ("cameras.txt", "images.txt")):
        return read_colmap_text(folder)
    if not any((folder / name).exists() for name in ("cameras.bin", "images.bin")):
        raise DatasetError(f"no COLMAP model in {folder}: expected cameras.txt and images.txt (text) or "
                           "cameras.bin and images.bin (binary)")
    return read_colmap_binary(folder)


class _Bytes:
    """A cursor over one binary model file; a short read is an error that names the file."""

    def __init__(self, path: Path):
        if not path.is_file():
            raise DatasetError(f"COLMAP model file missing: {path}")
        self.path, self.data, self.at = path, path.read_bytes(), 0

    def _advance(self, size: int) -> int:
        if self.at + size > len(self.data):
            raise DatasetError(f"{self.path} is truncated at byte {self.at} (or is not a COLMAP binary model)")
        self.at += size
        return self.at - size

    def take(self, fmt: str) -> tuple:
        return struct.unpack_from(fmt, self.data, self._advance(struct.calcsize(fmt)))

    def array(self, dtype, count: int) -> np.ndarray:
        dtype = np.dtype(dtype)
        return np.frombuffer(self.data, dtype, count, self._advance(dtype.itemsize * count))

    def name(self) -> str:
        end = self.data.find(b"\0", self.at)
        if end < 0:
            raise DatasetError(f"{self.path}: an image name has no terminating NUL byte")
        text = self.data[self.at:end].decode("utf-8", errors="replace")
        self.at = end + 1
        return text


def read_colmap_binary(folder) -> ColmapModel:
    """Read a COLMAP binary model from ``folder`` (cameras.bin, images.bin, optional points3D.bin)."""
    folder = Path(folder)
    f = _Bytes(folder / "cameras.bin")
    cameras = {}
    for _ in range(f.take("<Q")[0]):
        cid, model_id, w, h = f.take("<IiQQ")
        if model_id not in MODEL_NAMES:
            raise DatasetError(f"{f.path}: camera {cid} has unsupported model number {model_id}")
        model = MODEL_NAMES[model_id]
        cameras[cid] = ColmapCamera(cid, model, w, h, f.array("<f8", CAMERA_MODELS[model][0]).astype(float))
    f = _Bytes(folder / "images.bin")
    images = {}
    for _ in range(f.take("<Q")[0]):
        iid, *qt, cid = f.take("<I7dI")
        name = f.name()
        n_obs = f.take("<Q")[0]
        obs = f.array([("xy", "<f8", 2), ("id", "<u8")], n_obs)
        ids = np.where(obs["id"] == _NO_POINT, -1, obs["id"].astype(np.int64))
        images[iid] = ColmapImage(iid, cid, name, rigid_matrix(quat_wxyz_to_rotmat(np.array(qt[:4])), np.array(qt[4:])),
                                  obs["xy"].astype(float) - 0.5, ids)
    pts, ids = [], []
    if (folder / "points3D.bin").is_file():
        f = _Bytes(folder / "points3D.bin")
        for _ in range(f.take("<Q")[0]):
            pid, x, y, z, _r, _g, _b, _err, n_track = f.take("<Q3d3BdQ")
            f.array("<u4", 2 * n_track)
            ids.append(pid)
            pts.append([x, y, z])
    return ColmapModel(cameras, images, np.array(pts, dtype=float).reshape(-1, 3), np.array(ids, dtype=np.int64))


def _lines_keep_empty(path: Path):
    """Non-comment lines of images.txt, keeping empty POINTS2D lines (they pair with a header)."""
    for number, line in enumerate(_text_of(path).splitlines(), 1):
        if line.startswith("#"):
            continue
        yield number, line.strip()


@dataclass
class _Records:
    """What a COLMAP model holds, in COLMAP's conventions (ids from 1, pixel origin at the corner)."""

    cameras: list  # (camera_id, model, width, height, params)
    images: list  # (image_id, q_wxyz, t, camera_id, name, xy (n, 2), point3d_ids (n,))
    points: list  # (point3d_id, xyz, error, image_ids (m,), point2d_idx (m,))


def _records(recon, scene) -> _Records:
    """A reconstruction as COLMAP records: a PINHOLE camera per registered view.

    Image names are the view names; views not registered are left out. Every
    keypoint of a registered view is a POINTS2D entry (index = its row within the
    view), with the id of the 3D point whose track holds it, or -1.
    """
    reg = np.flatnonzero(recon.registered)
    point_of_kp = np.full(scene.n_keypoints, -1, dtype=np.int64)
    sizes = np.diff(recon.track_offsets)
    point_of_kp[recon.track_kp] = np.repeat(np.arange(len(sizes)), sizes) + 1  # COLMAP ids start at 1
    cameras, images = [], []
    for v in reg:
        K = recon.K[v]
        w, h = (int(x) for x in recon.image_sizes[v])
        cameras.append((v + 1, "PINHOLE", w, h, np.array([K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5])))
        T = recon.cam_from_world[v]
        rows = scene.keypoint_rows(v)
        images.append((v + 1, rotmat_to_quat_wxyz(T[:3, :3]), T[:3, 3], v + 1, str(recon.view_names[v]),
                       scene.kp_xy[rows] + 0.5, point_of_kp[rows]))
    kv = scene.keypoint_view()
    errors = point_reprojection_errors(recon, scene)
    points = []
    for q in range(len(sizes)):
        track = recon.track_kp[recon.track_offsets[q]:recon.track_offsets[q + 1]]
        points.append((q + 1, recon.points3d[q], float(errors[q]), kv[track] + 1, track - scene.kp_offsets[kv[track]]))
    return _Records(cameras, images, points)


def write_colmap(recon, scene, folder) -> str:
    """Write a reconstruction as a COLMAP model; returns ``"text"`` or ``"binary"``.

    Text (``cameras.txt``, ``images.txt``, ``points3D.txt``) unless a registered
    view's name contains white space: COLMAP's text reader splits a line at spaces,
    so such a name only survives in the binary format (``*.bin``), which is written then.
    """
    if _name_with_space(recon) is not None:
        write_colmap_binary(recon, scene, folder)
        return "binary"
    write_colmap_text(recon, scene, folder)
    return "text"


def _name_with_space(recon) -> str | None:
    """The first registered view name holding white space, or None."""
    return next((str(recon.view_names[v]) for v in np.flatnonzero(recon.registered)
                 if any(c.isspace() for c in str(recon.view_names[v]))), None)


def write_colmap_text(recon, scene, folder) -> None:
    """Write a reconstruction as a COLMAP text model (see :func:`_records`); names must hold no white space."""
    name = _name_with_space(recon)
    if name is not None:
        raise GmsfmError(f"view name {name!r} contains white space; COLMAP text models cannot hold it "
                         "(write_colmap writes the binary format then)")
    rec = _records(recon, scene)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "cameras.txt", "w") as fh:
        fh.write("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n")
        fh.write(f"# Number of cameras: {len(rec.cameras)}\n")
        for cid, model, w, h, params in rec.cameras:
            fh.write(f"{cid} {model} {w} {h} " + " ".join(f"{x:.10g}" for x in params) + "\n")
    with open(folder / "images.txt", "w", encoding="utf-8", errors="surrogateescape") as fh:  # names: file's bytes
        fh.write("# Image list with two lines of data per image:\n"
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n")
        fh.write(f"# Number of images: {len(rec.images)}\n")
        for iid, q, t, cid, name, xy, pids in rec.images:
            fh.write(f"{iid} " + " ".join(f"{x:.12g}" for x in (*q, *t)) + f" {cid} {name}\n")
            fh.write(" ".join(f"{x:.6f} {y:.6f} {p}" for (x, y), p in zip(xy, pids)) + "\n")
    with open(folder / "points3D.txt", "w") as fh:
        fh.write("# 3D point list with one line of data per point:\n"
                 "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n")
        fh.write(f"# Number of points: {len(rec.points)}\n")
        for pid, X, err, image_ids, idx in rec.points:
            items = " ".join(f"{i} {k}" for i, k in zip(image_ids, idx))
            fh.write(f"{pid} {X[0]:.10g} {X[1]:.10g} {X[2]:.10g} 200 200 200 {err:.6g} {items}\n")


# COLMAP's binary format: little-endian; camera models by number; an unset POINT3D_ID is 2^64 - 1
MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4, "OPENCV_FISHEYE": 5,
             "FULL_OPENCV": 6, "SIMPLE_RADIAL_FISHEYE": 8, "RADIAL_FISHEYE": 9, "THIN_PRISM_FISHEYE": 10}
MODEL_NAMES = {i: name for name, i in MODEL_IDS.items()}
_NO_POINT = np.uint64(2**64 - 1)


def write_colmap_binary(recon, scene, folder) -> None:
    """Write a reconstruction as a COLMAP binary model (``cameras.bin``, ``images.bin``, ``points3D.bin``)."""
    rec = _records(recon, scene)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "cameras.bin", "wb") as fh:
        fh.write(struct.pack("<Q", len(rec.cameras)))
        for cid, model, w, h, params in rec.cameras:
            fh.write(struct.pack("<IiQQ", cid, MODEL_IDS[model], w, h) + np.asarray(params, "<f8").tobytes())
    with open(folder / "images.bin", "wb") as fh:
        fh.write(struct.pack("<Q", len(rec.images)))
        for iid, q, t, cid, name, xy, pids in rec.images:
            fh.write(struct.pack("<I7dI", iid, *q, *t, cid) + name.encode("utf-8", "surrogateescape")  # file's bytes
                     + b"\0" + struct.pack("<Q", len(xy)))
            obs = np.zeros(len(xy), dtype=[("xy", "<f8", 2), ("id", "<u8")])
            obs["xy"] = xy
            obs["id"] = np.where(pids > 0, pids.astype(np.uint64), _NO_POINT)
            fh.write(obs.tobytes())
    with open(folder / "points3D.bin", "wb") as fh:
        fh.write(struct.pack("<Q", len(rec.points)))
        for pid, X, err, image_ids, idx in rec.points:
            fh.write(struct.pack("<Q3d3BdQ", pid, *X, 200, 200, 200, err, len(image_ids)))
            fh.write(np.stack([image_ids, idx], 1).astype("<u4").tobytes())


def point_reprojection_errors(recon, scene) -> np.ndarray:
    """(Q,) mean pixel distance between each point's projections and its track's keypoints."""
    sizes = np.diff(recon.track_offsets)
    if len(sizes) == 0:
        return np.zeros(0)
    label = np.repeat(np.arange(len(sizes)), sizes)
    kv = scene.keypoint_view()[recon.track_kp]
    T = recon.cam_from_world[kv]
    K = recon.K[kv]
    Y = np.einsum("kij,kj->ki", T[:, :3, :3], recon.points3d[label]) + T[:, :3, 3]
    uv = np.einsum("kij,kj->ki", K, Y)
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(uv[:, :2] / uv[:, 2:3] - scene.kp_xy[recon.track_kp], axis=1)
    err = np.where(np.isfinite(err), err, 1e6)
    return np.bincount(label, weights=err) / sizes
