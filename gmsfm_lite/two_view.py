"""Two-view geometry: the pieces both GVP (``gvp.py``) and the classical front end use.

One pixel convention for the whole package: pixel centres sit at integer coordinates, so
the principal point of a centred camera is ``((W-1)/2, (H-1)/2)``
(:func:`~gmsfm_lite.pointmaps.principal_point_centre`) and an image of W x H pixels covers
``[-0.5, W-0.5] x [-0.5, H-0.5]``. "Inside the image" means inside that area
(:func:`inside_image`), whoever asks.

Relative poses are ``cam_b_from_cam_a = [R | t]`` with ``X_b = R X_a + t`` and ``|t| = 1``
(the pair's own scale); points are in camera a's frame.
"""

from __future__ import annotations

import cv2
import numpy as np


def normalised_coordinates(xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (M, 2) -> ``K^-1 [x, 1]`` without its 1, (M, 2) contiguous (what OpenCV's pose functions take)."""
    h = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(K).T
    return np.ascontiguousarray(h[:, :2] / h[:, 2:3])


def inside_image(uv: np.ndarray, size) -> np.ndarray:
    """(M,) whether pixels ``uv`` (M, 2) fall inside a ``size = (W, H)`` image (module docstring); NaN: no."""
    w, h = (float(v) for v in size)
    with np.errstate(invalid="ignore"):
        return (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)


def project(K: np.ndarray, Y: np.ndarray, size) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (M, 2) of camera-frame points Y (M, 3) and whether each is in front (z > 0) and inside the image.

    A point behind the camera gets NaN pixels.
    """
    front = Y[:, 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (Y @ K.T)[:, :2] / Y[:, 2:3]
    uv[~front] = np.nan
    return uv, front & inside_image(uv, size)


def on_surface(Y: np.ndarray, K: np.ndarray, size, keypoints, depth: np.ndarray, radius_px: float,
               depth_tol: float) -> np.ndarray:
    """Which points lie on the surface a camera sees: (M,) bool.

    A point ``Y`` (M, 3), in the camera's frame, counts when it is in front of the camera, projects
    inside the image and one of the (up to 8) keypoints nearest its pixel within ``radius_px`` has
    its depth: ``|log(z / depth)| < depth_tol``, with ``keypoints`` a ``scipy.spatial.cKDTree`` of the
    camera's keypoint pixels (K, 2) and ``depth`` (K,) their own depths, in the tree's order. The
    classical front end measures a pair's overlap with it, the fold check the views a reconstruction
    stacks.
    """
    on = np.zeros(len(Y), bool)
    n_kp = keypoints.n
    if not len(Y) or n_kp == 0:
        return on
    uv, inside = project(np.asarray(K, float), Y, size)
    if not inside.any():
        return on
    z = np.append(np.asarray(depth, float), np.nan)  # index K: no keypoint near
    _, idx = keypoints.query(uv[inside], k=min(8, n_kp), distance_upper_bound=radius_px)
    near = z[np.minimum(idx.reshape(int(inside.sum()), -1), n_kp)]
    with np.errstate(divide="ignore", invalid="ignore"):
        on[inside] = (np.abs(np.log(near / Y[inside, 2:3])) < depth_tol).any(1)
    return on


def fundamental_ransac(xa: np.ndarray, xb: np.ndarray, threshold_px: float, confidence: float, max_iters: int,
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """The fundamental matrix of matched pixels ``xa``, ``xb`` (M, 2) by MAGSAC++ (OpenCV's USAC), seeded.

    Needs no intrinsics. Returns ``(F (3, 3), inlier (M,) bool)``, or None where OpenCV finds no
    model or asserts on degenerate input (such a pair verifies nothing).
    """
    cv2.setRNGSeed(int(seed))
    try:
        F, mask = cv2.findFundamentalMat(xa, xb, cv2.USAC_MAGSAC, threshold_px, confidence, max_iters)
    except cv2.error:
        return None
    if F is None or F.shape[0] < 3 or mask is None:
        return None
    return F[:3], mask.ravel().astype(bool)


def pose_from_essential(E: np.ndarray, na: np.ndarray, nb: np.ndarray,
                        mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The decomposition of ``E`` that puts most points in front of both cameras (OpenCV's cheirality test).

    Args:
        E: (3, 3) essential matrix; na, nb: (M, 2) normalised coordinates (:func:`normalised_coordinates`).
        mask: (M,) points to count (default all).

    Returns:
        ``(R (3, 3), t (3,), front (M,) bool)`` with ``|t| = 1``, or None where OpenCV refuses the input
        (degenerate: no parallax, too few points).
    """
    try:
        if mask is None:
            _, R, t, front = cv2.recoverPose(E, na, nb, np.eye(3))
        else:
            _, R, t, front = cv2.recoverPose(E, na, nb, np.eye(3), mask=mask.astype(np.uint8).reshape(-1, 1))
    except cv2.error:
        return None
    return R, t.reshape(3), front.reshape(-1) > 0


def triangulate(R: np.ndarray, t: np.ndarray, na: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of matches ``na``, ``nb`` (M, 2, normalised) under ``cam_b_from_cam_a = [R | t]``.

    Returns (M, 3) points in camera a's frame (non-finite where a point is at infinity).
    """
    P_a = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_b = np.hstack([R, np.asarray(t).reshape(3, 1)])
    Xh = cv2.triangulatePoints(P_a, P_b, na.T, nb.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (Xh[:3] / Xh[3]).T
