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


def focal_from_pointmap(xy: np.ndarray, pts3d: np.ndarray, image_size, weights: np.ndarray | None = None,
                        weiszfeld_iterations: int = 10) -> float:
    """Focal length (pixels) that best explains a pointmap, principal point at the centre.

    A weighted least-squares fit of ``u = f a`` with ``u = x - c`` and ``a = (X/Z, Y/Z)``,
    then Weiszfeld re-weightings (weights ``1 / |u - f a|``) that turn it into a
    robust L1 fit, as MASt3R-SfM does. Clipped to [0.25, 10] x the image diagonal.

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
    if valid.sum() < 2:
        raise ConfigError("focal_from_pointmap needs at least 2 keypoints with positive depth")
    u = xy[valid] - principal_point_centre(image_size)
    a = pts3d[valid, :2] / pts3d[valid, 2:3]
    w = w0[valid]
    aa = (a * a).sum(1)
    ua = (u * a).sum(1)
    f = (w * ua).sum() / max((w * aa).sum(), 1e-300)
    for _ in range(weiszfeld_iterations):
        r = np.linalg.norm(u - f * a, axis=1)
        ww = w / np.maximum(r, 1e-6 * diag)
        f = (ww * ua).sum() / max((ww * aa).sum(), 1e-300)
    return float(np.clip(f, 0.25 * diag, 10.0 * diag))


def focals_from_scene(scene) -> np.ndarray:
    """(N,) pointmap focal of every view (``nan`` for a view with < 2 valid keypoints)."""
    out = np.full(scene.n_views, np.nan)
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        if (scene.kp_pts3d[rows, 2] > 0).sum() >= 2:
            out[v] = focal_from_pointmap(scene.kp_xy[rows], scene.kp_pts3d[rows], scene.image_sizes[v],
                                         scene.kp_conf[rows])
    return out


def median_depths(scene) -> np.ndarray:
    """(N,) median pointmap depth of each view's valid keypoints (1 where it has none)."""
    out = np.ones(scene.n_views)
    for v in range(scene.n_views):
        z = scene.kp_pts3d[scene.keypoint_rows(v), 2]
        z = z[z > 0]
        if len(z):
            out[v] = float(np.median(z))
    return out
