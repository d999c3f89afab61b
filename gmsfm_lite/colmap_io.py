"""COLMAP's text model format: ``cameras.txt``, ``images.txt``, ``points3D.txt``.

COLMAP stores ``cam_from_world`` as a quaternion ``(qw, qx, qy, qz)`` and a
translation, and puts pixel (0, 0) at the *corner* of the top-left pixel; this
package puts it at the pixel's centre, so 0.5 px is added on writing and removed
on reading. The reader also understands the other camera models ETH3D and
lund_door use (their distortion parameters are returned, not applied).
"""

from __future__ import annotations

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


def _lines(path: Path):
    if not path.is_file():
        raise DatasetError(f"COLMAP model file missing: {path}")
    for number, line in enumerate(path.read_text().splitlines(), 1):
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


def _lines_keep_empty(path: Path):
    """Non-comment lines of images.txt, keeping empty POINTS2D lines (they pair with a header)."""
    if not path.is_file():
        raise DatasetError(f"COLMAP model file missing: {path}")
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith("#"):
            continue
        yield number, line.strip()


def write_colmap_text(recon, scene, folder) -> None:
    """Write a reconstruction as a COLMAP text model (PINHOLE camera per registered view).

    Image names are the view names; views not registered are left out. Every
    keypoint of a registered view is listed in POINTS2D (index = its row within the
    view), with the id of the 3D point whose track holds it, or -1.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    reg = np.flatnonzero(recon.registered)
    for v in reg:
        if any(c.isspace() for c in recon.view_names[v]):
            raise GmsfmError(f"view name {recon.view_names[v]!r} contains white space; COLMAP text models cannot hold it")
    point_of_kp = np.full(scene.n_keypoints, -1, dtype=np.int64)
    sizes = np.diff(recon.track_offsets)
    point_of_kp[recon.track_kp] = np.repeat(np.arange(len(sizes)), sizes) + 1  # COLMAP ids start at 1
    with open(folder / "cameras.txt", "w") as fh:
        fh.write("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n")
        fh.write(f"# Number of cameras: {len(reg)}\n")
        for v in reg:
            K = recon.K[v]
            w, h = recon.image_sizes[v]
            fh.write(f"{v + 1} PINHOLE {w} {h} {K[0, 0]:.10g} {K[1, 1]:.10g} {K[0, 2] + 0.5:.10g} {K[1, 2] + 0.5:.10g}\n")
    kv = scene.keypoint_view()
    with open(folder / "images.txt", "w") as fh:
        fh.write("# Image list with two lines of data per image:\n"
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n")
        fh.write(f"# Number of images: {len(reg)}\n")
        for v in reg:
            T = recon.cam_from_world[v]
            q = rotmat_to_quat_wxyz(T[:3, :3])
            t = T[:3, 3]
            fh.write(f"{v + 1} " + " ".join(f"{x:.12g}" for x in (*q, *t)) + f" {v + 1} {recon.view_names[v]}\n")
            rows = scene.keypoint_rows(v)
            xy = scene.kp_xy[rows] + 0.5
            fh.write(" ".join(f"{x:.6f} {y:.6f} {p}" for (x, y), p in zip(xy, point_of_kp[rows])) + "\n")
    with open(folder / "points3D.txt", "w") as fh:
        fh.write("# 3D point list with one line of data per point:\n"
                 "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n")
        fh.write(f"# Number of points: {len(sizes)}\n")
        errors = point_reprojection_errors(recon, scene)
        for q in range(len(sizes)):
            track = recon.track_kp[recon.track_offsets[q]:recon.track_offsets[q + 1]]
            X = recon.points3d[q]
            items = " ".join(f"{kv[k] + 1} {k - scene.kp_offsets[kv[k]]}" for k in track)
            fh.write(f"{q + 1} {X[0]:.10g} {X[1]:.10g} {X[2]:.10g} 200 200 200 {errors[q]:.6g} {items}\n")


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
