"""What a pointmap tells about its camera: focal length and depth scale.

MASt3R's pointmap ``X`` of a view lives in that view's camera frame, so each
keypoint satisfies ``x - c ≈ f · (X/Z, Y/Z)`` for the view's focal ``f`` and
principal point ``c``. Both the global alignment and GVP's verification start
from this.
"""

from __future__ import annotations

import numpy as np

from .errors import ConfigError


def principal_point_centre(image_size) -> np.ndarray:
    """The image centre in this package's pixel convention, ``((W-1)/2, (H-1)/2)``. (2,)"""
    w, h = np.asarray(image_size, dtype=np.float64)
    return np.array([(w - 1) / 2, (h - 1) / 2])


def intrinsics_from_pointmap(xy: np.ndarray, pts3d: np.ndarray, image_size, weights: np.ndarray | None = None,
                             weiszfeld_iterations: int = 10, principal_point: bool = True) -> np.ndarray:
    """Pinhole intrinsics (3, 3) that best explain a pointmap: ``x = f X/Z + c_x``, ``y = f Y/Z + c_y``.

    A weighted linear least-squares fit of (f, c_x, c_y), then Weiszfeld
    re-weightings (weights ``1 / |residual|``) that turn it into a robust L1 fit, as
    MASt3R-SfM does for the focal. MASt3R's own pointmaps put the principal point at
    the image centre (it is trained on centred crops), so the fit returns about that;
    a front end that knows an off-centre camera (the classical one on real images)
    gets it back. ``principal_point=False`` holds it at the centre and fits f only.
    The focal is clipped to [0.25, 10] x the image diagonal, the principal point to the image.

    Args:
        xy: (K, 2) keypoint pixels.
        pts3d: (K, 3) pointmap at those keypoints (camera frame, any scale).
        image_size: (W, H).
        weights: (K,) confidences, or None.
    """
    xy = np.asarray(xy, np.float64)
    pts3d = np.asarray(pts3d, np.float64)
    w0 = np.ones(len(xy)) if weights is None else np.asarray(weights, np.float64)
    valid = pts3d[:, 2] > 1e-9
    diag = float(np.hypot(*image_size))
    if valid.sum() < 3:
        raise ConfigError("intrinsics_from_pointmap needs at least 3 keypoints with positive depth")
    centre = principal_point_centre(image_size)
    a = pts3d[valid, :2] / pts3d[valid, 2:3]  # (n, 2) normalised coordinates
    u = xy[valid]
    n = len(a)
    # unknowns (f, cx, cy): rows for x and for y
    A = np.zeros((2 * n, 3))
    A[:n, 0], A[n:, 0] = a[:, 0], a[:, 1]
    if principal_point:
        A[:n, 1] = 1.0
        A[n:, 2] = 1.0
        b = np.concatenate([u[:, 0], u[:, 1]])
    else:
        A = A[:, :1]
        b = np.concatenate([u[:, 0] - centre[0], u[:, 1] - centre[1]])
    point_w = w0[valid]
    for it in range(weiszfeld_iterations + 1):
        sw = np.sqrt(np.concatenate([point_w, point_w]))
        sol, *_ = np.linalg.lstsq(A * sw[:, None], b * sw, rcond=None)
        r = (A @ sol - b).reshape(2, n)
        point_w = w0[valid] / np.maximum(np.hypot(r[0], r[1]), 1e-6 * diag)
    f = float(np.clip(sol[0], 0.25 * diag, 10.0 * diag))
    cx, cy = (sol[1], sol[2]) if principal_point else centre
    w, h = image_size
    cx, cy = float(np.clip(cx, 0, w - 1)), float(np.clip(cy, 0, h - 1))
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def focal_from_pointmap(xy: np.ndarray, pts3d: np.ndarray, image_size, weights: np.ndarray | None = None,
                        weiszfeld_iterations: int = 10) -> float:
    """The focal length (pixels) of :func:`intrinsics_from_pointmap`."""
    return float(intrinsics_from_pointmap(xy, pts3d, image_size, weights, weiszfeld_iterations)[0, 0])


def intrinsics_from_scene(scene) -> np.ndarray:
    """(N, 3, 3) pointmap intrinsics of every view (NaN for a view with < 3 valid keypoints)."""
    out = np.full((scene.n_views, 3, 3), np.nan)
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        if (scene.kp_pts3d[rows, 2] > 0).sum() >= 3:
            out[v] = intrinsics_from_pointmap(scene.kp_xy[rows], scene.kp_pts3d[rows], scene.image_sizes[v],
                                              scene.kp_conf[rows])
    return out


def focals_from_scene(scene) -> np.ndarray:
    """(N,) pointmap focal of every view (NaN for a view with < 3 valid keypoints)."""
    return intrinsics_from_scene(scene)[:, 0, 0]


def median_depths(scene) -> np.ndarray:
    """(N,) median pointmap depth of each view's valid keypoints (1 where it has none)."""
    out = np.ones(scene.n_views)
    for v in range(scene.n_views):
        z = scene.kp_pts3d[scene.keypoint_rows(v), 2]
        z = z[z > 0]
        if len(z):
            out[v] = float(np.median(z))
    return out
