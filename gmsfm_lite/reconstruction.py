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
