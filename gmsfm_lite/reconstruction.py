"""What the pipeline returns: cameras, which views made it, and a point cloud."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ReconstructionError


@dataclass
class Reconstruction:
    """A reconstruction of N views (same order as the scene's views).

    Attributes:
        view_names: (N,) str.
        image_sizes: (N, 2) int64 width, height.
        K: (N, 3, 3) estimated intrinsics (NaN for views not registered).
        cam_from_world: (N, 4, 4) estimated poses (NaN for views not registered).
        registered: (N,) bool, view has a pose.
        pruned: (N,) bool, view removed by GVP (never registered).
        points3d: (Q, 3) world points.
        point_conf: (Q,) confidence of each point (sum over its track).
        track_offsets: (Q+1,) int64; point q's track is ``track_kp[track_offsets[q]:track_offsets[q+1]]``.
        track_kp: (T,) int64 global keypoint rows of the scene that observe the points.
    """

    view_names: np.ndarray
    image_sizes: np.ndarray
    K: np.ndarray
    cam_from_world: np.ndarray
    registered: np.ndarray
    pruned: np.ndarray
    points3d: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_conf: np.ndarray = field(default_factory=lambda: np.zeros(0))
    track_offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))
    track_kp: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self):
        n = len(self.view_names)
        for name, shape in (("image_sizes", (n, 2)), ("K", (n, 3, 3)), ("cam_from_world", (n, 4, 4)),
                            ("registered", (n,)), ("pruned", (n,))):
            if np.shape(getattr(self, name)) != shape:
                raise ReconstructionError(f"Reconstruction.{name} must have shape {shape}, got {np.shape(getattr(self, name))}")
        if (self.registered & self.pruned).any():
            raise ReconstructionError("a view cannot be both registered and pruned")
        if not np.isfinite(self.cam_from_world[self.registered]).all():
            raise ReconstructionError("every registered view needs a finite cam_from_world")
        if len(self.track_offsets) != len(self.points3d) + 1:
            raise ReconstructionError("track_offsets must have one entry more than points3d")

    @property
    def n_views(self) -> int:
        return len(self.view_names)

    @property
    def n_registered(self) -> int:
        return int(self.registered.sum())


def tracks_from_matches(kp_a: np.ndarray, kp_b: np.ndarray, kp_view: np.ndarray):
    """Group matched keypoints into tracks (connected components of the match graph).

    A track that holds two keypoints of the same view is inconsistent and dropped,
    as is any track of fewer than two keypoints.

    Args:
        kp_a, kp_b: (M,) matched global keypoint rows.
        kp_view: (K,) view of every keypoint.

    Returns:
        ``(track_offsets (Q+1,), track_kp (T,))``: track q holds keypoints
        ``track_kp[track_offsets[q]:track_offsets[q+1]]``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k = len(kp_view)
    graph = coo_matrix((np.ones(len(kp_a)), (kp_a, kp_b)), shape=(k, k))
    _, label = connected_components(graph, directed=False)
    used = np.zeros(k, bool)
    used[kp_a] = used[kp_b] = True
    rows = np.flatnonzero(used)
    lab = label[rows]
    order = np.lexsort((rows, lab))
    rows, lab = rows[order], lab[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    sizes = np.diff(np.r_[starts, len(rows)])
    # a track is consistent when its views are all different
    view_count = np.array([len(np.unique(kp_view[rows[s:s + n]])) for s, n in zip(starts, sizes)], dtype=np.int64)
    good = (sizes >= 2) & (view_count == sizes)
    keep = np.repeat(good, sizes)
    track_kp = rows[keep]
    track_offsets = np.concatenate([[0], np.cumsum(sizes[good])]).astype(np.int64)
    return track_offsets, track_kp


def build_reconstruction(scene, cam_from_world: np.ndarray, K: np.ndarray, registered: np.ndarray,
                         pruned: np.ndarray, keypoint_world: np.ndarray, kp_a: np.ndarray, kp_b: np.ndarray,
                         ) -> Reconstruction:
    """Assemble a :class:`Reconstruction`: cameras of registered views and track points.

    Points are the means of the world positions of their track's keypoints
    (``keypoint_world`` (K, 3), NaN where unknown), over tracks whose keypoints all
    lie in registered views.
    """
    registered = np.asarray(registered, bool)
    kv = scene.keypoint_view()
    ok = registered[kv[kp_a]] & registered[kv[kp_b]]
    offsets, track_kp = tracks_from_matches(kp_a[ok], kp_b[ok], kv)
    sizes = np.diff(offsets)
    label = np.repeat(np.arange(len(sizes)), sizes)
    pts = np.zeros((len(sizes), 3))
    np.add.at(pts, label, keypoint_world[track_kp])
    pts /= np.maximum(sizes, 1)[:, None]
    conf = np.bincount(label, weights=scene.kp_conf[track_kp], minlength=len(sizes))
    finite = np.isfinite(pts).all(1)
    if not finite.all():  # drop tracks touching a keypoint without a position
        keep = np.repeat(finite, sizes)
        track_kp = track_kp[keep]
        offsets = np.concatenate([[0], np.cumsum(sizes[finite])]).astype(np.int64)
        pts, conf = pts[finite], conf[finite]
    T = np.where(registered[:, None, None], cam_from_world, np.nan)
    KK = np.where(registered[:, None, None], K, np.nan)
    return Reconstruction(view_names=scene.view_names, image_sizes=scene.image_sizes, K=KK, cam_from_world=T,
                          registered=registered, pruned=np.asarray(pruned, bool), points3d=pts, point_conf=conf,
                          track_offsets=offsets, track_kp=track_kp)
