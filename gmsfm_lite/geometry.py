"""Rigid and similarity transforms, rotations and pinhole projection.

Conventions used across the package (the same as the scene file):

* OpenCV camera: x right, y down, z forward.
* Pixel (0, 0) is the centre of the top-left pixel.
* Poses are ``cam_from_world`` 4x4 matrices: ``x_cam = R @ x_world + t``.
  Their inverses are called ``world_from_cam``; a bare "pose" is never used.

NumPy functions work in float64 and accept leading batch dimensions where the
docstring shows ``(..., )``. The torch functions are used inside the optimisers.
"""

from __future__ import annotations

import numpy as np
import torch

# ----------------------------------------------------------------------------- numpy


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix. ``v``: (..., 3) -> (..., 3, 3) with ``skew(v) @ w = v x w``."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def axis_angle_to_rotmat_np(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula. ``rotvec``: (..., 3) radians -> (..., 3, 3).

    Uses Taylor expansions of sin(θ)/θ and (1-cos θ)/θ² below θ = 1e-4 so the
    result stays accurate (and finite) at the identity.
    """
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = skew(rotvec)
    return np.eye(3) + a * k + b * (k @ k)


def rotmat_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (w, x, y, z), w >= 0.

    Shepperd's method: pick the largest of the four squared components as the pivot,
    which avoids dividing by a small number near 180° rotations.
    """
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    sq = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    pivot = np.argmax(sq, axis=-1)
    q = np.empty((R.shape[0], 4))
    for n in range(R.shape[0]):
        r = R[n]
        p = pivot[n]
        s = 2.0 * np.sqrt(max(sq[n, p], 1e-300))
        if p == 0:
            q[n] = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif p == 1:
            q[n] = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif p == 2:
            q[n] = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
        else:
            q[n] = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(*batch, 4)


def quat_wxyz_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as (w, x, y, z), any norm > 0 -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest (Frobenius) to each matrix (..., 3, 3): ``U diag(1, 1, det) V^T``.

    Used to clean float32 optimiser output before it is stored or exported.
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(U.shape)
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    return U @ D @ Vt


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Geodesic angle of rotation matrices (..., 3, 3) in degrees, in [0, 180].

    ``arccos((trace(R) - 1) / 2)`` with the argument clipped to [-1, 1].
    """
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def rigid_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Stack ``R`` (..., 3, 3) and ``t`` (..., 3) into 4x4 matrices (..., 4, 4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms (..., 4, 4), using R^T rather than a general inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return rigid_matrix(Rt, -(Rt @ t[..., None])[..., 0])


def camera_centers(cam_from_world: np.ndarray) -> np.ndarray:
    """Camera centres in the world, ``-R^T t``. (..., 4, 4) -> (..., 3)."""
    R = cam_from_world[..., :3, :3]
    t = cam_from_world[..., :3, 3]
    return -(np.swapaxes(R, -1, -2) @ t[..., None])[..., 0]


def look_at_cam_from_world(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``cam_from_world`` (4, 4) of an OpenCV camera at ``center`` looking at ``target``.

    ``up`` is the world direction that should point up in the image (image y points
    down, so the camera's y axis is minus the projected ``up``).
    """
    center = np.asarray(center, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - center
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`: any horizontal x will do
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates
    return rigid_matrix(R, -R @ center)


def intrinsics_matrix(fx, fy, cx, cy) -> np.ndarray:
    """Pinhole intrinsics (..., 3, 3) from broadcastable fx, fy, cx, cy."""
    fx, fy, cx, cy = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (fx, fy, cx, cy)))
    K = np.zeros(fx.shape + (3, 3))
    K[..., 0, 0] = fx
    K[..., 1, 1] = fy
    K[..., 0, 2] = cx
    K[..., 1, 2] = cy
    K[..., 2, 2] = 1.0
    return K


def transform_points(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform (4, 4) to points (M, 3) -> (M, 3)."""
    return X @ T[:3, :3].T + T[:3, 3]


def project_points(K: np.ndarray, cam_from_world: np.ndarray, X_world: np.ndarray):
    """Project world points (M, 3) with one camera -> (pixels (M, 2), depths (M,))."""
    X_cam = transform_points(cam_from_world, X_world)
    z = X_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (X_cam @ K.T)[:, :2] / z[:, None]
    return uv, z


def umeyama(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None, with_scale: bool = True):
    """Weighted least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991).

    Args:
        src, dst: (M, 3) corresponding points, M >= 3 not all collinear.
        weights: (M,) non-negative weights, or ``None`` for uniform.
        with_scale: estimate ``s``; otherwise ``s = 1`` (weighted Kabsch).

    Returns:
        ``(s, R, t)``: float, (3, 3) proper rotation, (3,).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / max(w.sum(), 1e-300)
    mu_s = w @ src
    mu_d = w @ dst
    a = src - mu_s
    b = dst - mu_d
    cov = (b * w[:, None]).T @ a
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    R = U @ D @ Vt
    var_s = float(w @ (a * a).sum(1))
    s = float(np.trace(np.diag(S) @ D) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


# ----------------------------------------------------------------------------- torch


def axis_angle_to_rotmat(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula in torch. ``rotvec``: (..., 3) radians -> (..., 3, 3).

    Differentiable everywhere, including θ = 0: below θ = 1e-3 the coefficients are
    their Taylor series, so neither the value nor the gradient divides by ~0.
    """
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)
    small = theta2 < 1e-6
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(rotvec.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)
