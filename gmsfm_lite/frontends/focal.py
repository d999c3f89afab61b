"""The focal length from the images alone: a sweep of starting focals, each scored by a short bundle adjustment.

The classical front end triangulates its pointmaps under an assumed camera, so it
must know the focal before it makes them. Without calibration or EXIF the focal
is unknown, and the guess (1.2 x the long side) can be 2x off (templeRing: 768 px
for 1520). This module estimates one focal shared by a set of views, from the
features and matches the front end has already computed:

1. **Views.** The ``max_views`` best-connected views: start from the pair with the
   most matches, then add the view with the most matches to the views chosen so far.
2. **Tracks.** Fundamental-matrix RANSAC on every pair among them (focal-free), and
   tracks by union-find over the inlier matches; a track that holds two keypoints of
   one view is dropped (it joins different points).
3. **Sweep.** For each starting focal ``f0 = prior x factor`` (9 log-spaced over 0.4x
   to 4x of the prior): an incremental reconstruction under ``f0`` held fixed
   (five-point essential matrix of a seed pair, PnP of the others, triangulation,
   bundle adjustments of poses and points, Huber loss, by the package's one
   Levenberg–Marquardt loop — ``levenberg_marquardt.py``, the loop of Eq. 1 and Eq. 2 —
   on :class:`PointBundleProblem`), the outliers removed, a last adjustment.
4. **Score.** A truncated reprojection cost over *every* track observation (one not
   reconstructed counts as the cap), comparable across focals. A golden-section
   search on log f between the best start's neighbours refines it, each fit warm-
   started from the best start's reconstruction, and one more fit at the vertex of a
   parabola through the best three goes below the search's resolution.
5. **Principal point.** Held at the image centre. ``principal_sigma`` frees focal and
   principal point in a last fit (a Gaussian prior holds the latter near the centre);
   measured on 12 views it moved the principal point *away* from the truth on both
   templeRing (25 px from the centre, 33 px from the truth) and lund_door (10 px),
   so it is off by default.

Why a sweep and a bundle adjustment rather than a formula: the pairwise
self-calibrations (Bougnoux, Kruppa, Mendonça–Cipolla) are degenerate when the
optical axes meet in one point, as on a turntable (``docs/real-images.md`` has the
measurements), while a reconstruction of several views is not; and a bundle
adjustment with the focal free, started 2x off, hardly moves it: the cost is flat
along a valley where focal, poses and points change together (docs/real-images.md
has the measurement), while a fit with the focal *held* at each candidate measures
the cost along that valley directly.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from .. import two_view
from ..errors import ConfigError
from ..geometry import axis_angle_to_rotmat_np, intrinsics_matrix
from ..levenberg_marquardt import LMConfig, levenberg_marquardt
from ..parallel import map_in_threads
from ..pointmaps import principal_point_centre

MIN_SWEEP_VIEWS = 3  # a focal shared by fewer views is not estimated: the prior is kept


@dataclass(frozen=True)
class FocalSearchConfig:
    """Settings of :func:`estimate_focal` (general defaults, not tuned to a scene).

    Attributes:
        max_views: views in the reconstruction that scores a focal.
        start_factors: starting focals as multiples of the prior.
        max_tracks: the longest tracks kept (time grows with the observations).
        min_matches: pairs with fewer matches are not used.
        ransac_px: fundamental-matrix RANSAC threshold (pixels).
        inlier_px: a reprojection within this counts as explained (pixels).
        min_pnp_inliers: a view is registered with at least this many PnP inliers.
        ba_iterations: Levenberg–Marquardt iterations per bundle adjustment.
        refine_steps: golden-section fits between the best start's neighbours.
        principal_sigma: a last fit frees the focal and the principal point, with a Gaussian prior
            of this width (a fraction of the long image side, e.g. 0.05) holding the latter near the
            image centre; None (default, see the module docstring): the principal point stays at the centre.
        focal_range: the estimate is clipped to this range of multiples of the long image side.
        seed: RANSAC seed.
    """

    max_views: int = 12
    start_factors: tuple[float, ...] = tuple(float(x) for x in np.geomspace(0.4, 4.0, 9))
    max_tracks: int = 3000
    min_matches: int = 30
    ransac_px: float = 1.0
    inlier_px: float = 2.0
    min_pnp_inliers: int = 15
    ba_iterations: int = 15
    refine_steps: int = 8
    principal_sigma: float | None = None
    focal_range: tuple[float, float] = (0.2, 20.0)
    seed: int = 0

    def __post_init__(self):
        if self.max_views < 3:
            raise ConfigError(f"max_views must be >= 3 (two views do not fix a focal), got {self.max_views}")
        if not self.start_factors or min(self.start_factors) <= 0:
            raise ConfigError(f"start_factors must be positive, got {self.start_factors}")
        if self.ransac_px <= 0 or self.inlier_px <= 0:
            raise ConfigError("ransac_px and inlier_px must be > 0")


@dataclass
class FocalEstimate:
    """What :func:`estimate_focal` found (all focals in working pixels).

    Attributes:
        focal: the estimate (the prior when the images could not decide, see ``decided``).
        prior: the focal the sweep was centred on.
        decided: whether the images decided it (False: too few views or tracks).
        views: (V,) views of the scoring reconstruction.
        starts: (S,) the sweep's focals.
        costs: (S,) truncated reprojection cost of each (see ``_Reconstruction.score``).
        explained: (S,) track observations explained within ``inlier_px``.
        n_observations: track observations in all.
        refined: (E, 2) every focal of the golden-section search and the sweep's best, with its cost.
        principal_point: (2,) the principal point of the final fit (None: held at the image centre).
        note: why the images could not decide, or "".
    """

    focal: float
    prior: float
    decided: bool
    views: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    starts: np.ndarray = field(default_factory=lambda: np.zeros(0))
    costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    explained: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    n_observations: int = 0
    refined: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    principal_point: np.ndarray | None = None
    note: str = ""


# ----------------------------------------------------------------------------- views and tracks


def select_views(n_views: int, match_counts: dict, max_views: int, min_matches: int) -> list[int]:
    """The best-connected views: the pair with most matches, then greedily the view with most matches to them.

    ``match_counts``: ``{(i, j): m}``. Pairs below ``min_matches`` do not count. Ties go to the lower index.
    """
    strong = {p: m for p, m in match_counts.items() if m >= min_matches}
    if not strong:
        return []
    i, j = max(sorted(strong), key=lambda p: strong[p])
    chosen = [i, j]
    link = np.zeros(n_views)
    for (a, b), m in strong.items():
        if a in chosen and b not in chosen:
            link[b] += m
        if b in chosen and a not in chosen:
            link[a] += m
    link[chosen] = -1
    while len(chosen) < max_views and link.max() > 0:
        v = int(np.argmax(link))
        chosen.append(v)
        link[v] = -1
        for (a, b), m in strong.items():
            if a == v and link[b] >= 0:
                link[b] += m
            if b == v and link[a] >= 0:
                link[a] += m
    return sorted(chosen)


def build_tracks(views: list[int], kp_xy: list[np.ndarray], matches: dict, config: FocalSearchConfig):
    """Tracks over ``views`` from the fundamental-matrix inliers of their pairs.

    Returns ``(obs_track (O,), obs_view (O,), obs_xy (O, 2))``: one row per observation,
    with track ids 0..T-1 and view positions 0..V-1 in ``views``; tracks of at least 2 views.
    """
    pos = {v: k for k, v in enumerate(views)}
    base = np.concatenate([[0], np.cumsum([len(kp_xy[v]) for v in views])])
    parent = np.arange(base[-1])

    def find(x):
        root = x
        while parent[root] != root:
            root = parent[root]
        while parent[x] != root:
            parent[x], x = root, parent[x]
        return root

    for (i, j), (a, b, _) in sorted(matches.items()):
        if i not in pos or j not in pos or len(a) < config.min_matches:
            continue
        fit = two_view.fundamental_ransac(kp_xy[i][a], kp_xy[j][b], config.ransac_px, 0.999, 10000, config.seed)
        if fit is None:
            continue
        for ka, kb in zip(a[fit[1]], b[fit[1]]):
            ra, rb = find(base[pos[i]] + ka), find(base[pos[j]] + kb)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(x) for x in range(base[-1])], dtype=np.int64)
    view_of = np.repeat(np.arange(len(views)), np.diff(base))
    size = np.bincount(roots, minlength=base[-1])
    # a track with two keypoints of one view joins different points: drop it
    per_view = np.unique(np.column_stack([roots, view_of]), axis=0)
    distinct = np.bincount(per_view[:, 0], minlength=base[-1])
    keep = (size[roots] >= 2) & (distinct[roots] == size[roots])
    _, track = np.unique(roots[keep], return_inverse=True)
    xy = np.concatenate([kp_xy[v] for v in views]).reshape(-1, 2)[keep]
    view_of = view_of[keep]
    length = np.bincount(track)
    if len(length) > config.max_tracks:  # the longest tracks constrain the focal most; the rest cost time
        chosen = np.sort(np.argsort(-length, kind="stable")[: config.max_tracks])
        remap = np.full(len(length), -1)
        remap[chosen] = np.arange(len(chosen))
        sel = remap[track] >= 0
        track, view_of, xy = remap[track[sel]], view_of[sel], xy[sel]
    return track.astype(np.int64), view_of, xy


# ----------------------------------------------------------------------------- one reconstruction


def _to_camera(rvec: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Camera-frame points (n, 3) of world points X (n, 3) for axis-angle rvec (n, 3), t (n, 3) (Rodrigues)."""
    theta = np.linalg.norm(rvec, axis=1, keepdims=True)
    k = rvec / np.maximum(theta, 1e-12)
    cos, sin = np.cos(theta), np.sin(theta)
    return X * cos + np.cross(k, X) * sin + k * (k * X).sum(1, keepdims=True) * (1 - cos) + t


def _project(rvec: np.ndarray, t: np.ndarray, X: np.ndarray, f: float, c: np.ndarray) -> np.ndarray:
    """Pixels (n, 2) of world points X (n, 3) in cameras with axis-angle rvec (n, 3), t (n, 3)."""
    Y = _to_camera(rvec, t, X)
    z = np.where(np.abs(Y[:, 2:3]) < 1e-9, 1e-9, Y[:, 2:3])
    return f * Y[:, :2] / z + c


def _triangulate(P: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of T points, each from its pixels ``xy`` (T, n, 2) in cameras ``P`` (T, n, 3, 4).

    Returns (T, 3); NaN for a point at infinity.
    """
    rows = np.stack([xy[..., 0:1] * P[..., 2, :] - P[..., 0, :], xy[..., 1:2] * P[..., 2, :] - P[..., 1, :]], axis=2)
    A = rows.reshape(len(P), -1, 4)  # per point: x and y rows of each view in turn, (T, 2n, 4)
    _, _, vt = np.linalg.svd(A)
    h = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(h[:, 3:4]) > 1e-12, h[:, :3] / h[:, 3:4], np.nan)


#: the one LM loop's settings for these small fits: the start damping and the 1e-6 relative stop the
#: focal search has always used, and few retries (a fit that cannot descend is not worth pressing)
FOCAL_LM = LMConfig(damping=1e-3, ftol=1e-6, max_retries=8)


class PointBundleProblem:
    """The focal search's bundle adjustment as a :class:`~gmsfm_lite.levenberg_marquardt.LeastSquaresProblem`.

    The damping, the gain ratio and the stops are the one Levenberg–Marquardt loop of
    Eq. 1 and Eq. 2 (:func:`~gmsfm_lite.levenberg_marquardt.levenberg_marquardt`); this class
    holds only what differs here: the unknowns are poses and 3D points (tracks, not depths
    along rays), the loss is Huber's (IRLS), and with ``principal_sigma`` a focal and a
    principal point shared by every view join them.

    Unknowns per camera: a rotation increment (left-multiplied) and the translation;
    per point its 3 coordinates; with ``principal_sigma`` also the shared focal and
    principal point (one camera: ``obs_c`` must then be the same for every observation),
    the principal point held near its start by a Gaussian prior of that width (px) — it is
    weakly constrained, and the prior keeps it from wandering where the views cannot tell.
    Every residual touches one point, so the 3 x 3 point blocks are eliminated and the
    reduced camera system is solved densely. Camera 0 is held fixed (the gauge's pose);
    the damping takes up the scale gauge. Steps are float64 torch vectors, the loop's
    currency: ``6 C`` camera entries, then 3 intrinsics (only with ``principal_sigma``), then ``3 T`` point entries.

    Args:
        R: (C, 3, 3), t: (C, 3) cam_from_world; X: (T, 3) world points.
        obs_cam, obs_pt: (O,) camera and point of each observation; obs_xy: (O, 2) its pixel.
        f: focal (px); obs_c: (O, 2) principal point of each observation's camera.
        huber_px: Huber threshold (px).
        principal_sigma: None (intrinsics fixed) or the prior's width on the principal point (px).
    """

    def __init__(self, R, t, X, obs_cam, obs_pt, obs_xy, f: float, obs_c, huber_px: float,
                 principal_sigma: float | None = None):
        self.free = principal_sigma is not None
        if self.free and not np.allclose(obs_c, obs_c[0]):
            raise ConfigError("refining the intrinsics needs one camera (one principal point) for every observation")
        self.obs_cam, self.obs_pt, self.obs_xy, self.obs_c = obs_cam, obs_pt, obs_xy, obs_c
        self.huber_px, self.principal_sigma = huber_px, principal_sigma
        self.c0 = obs_c[0].copy()
        self.n_cam, self.n_pt = len(R), len(X)
        self.n_c = 6 * self.n_cam + (3 if self.free else 0)  # focal, cx, cy after the cameras' unknowns
        self.state = (R, t, X, float(f), self.c0.copy())
        self.fit = self._residuals(self.state)
        self._trial = None
        from scipy.sparse import csr_matrix

        # sums over each point's / camera's observations as one sparse product (np.add.at is slow)
        ones, o = np.ones(len(obs_pt)), np.arange(len(obs_pt))
        self._per_point = csr_matrix((ones, (obs_pt, o)), shape=(self.n_pt, len(o)))
        self._per_camera = csr_matrix((ones, (obs_cam, o)), shape=(self.n_cam, len(o)))
        # where each observation's (camera, point) block and each point's 3 x 3 block sit: fixed for the problem
        self.coupling_rows = (6 * obs_cam[:, None, None] + np.arange(6)[None, :, None]).repeat(3, 2).ravel()
        self.coupling_cols = (3 * obs_pt[:, None, None] + np.arange(3)[None, None, :]).repeat(6, 1).ravel()
        prow = (3 * np.arange(self.n_pt)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
        self.point_block_rows, self.point_block_cols = prow.ravel(), prow.transpose(0, 2, 1).ravel()
        # the coupling matrix's compressed rows: with the intrinsics fixed no two observations share an
        # entry (a track holds one keypoint per view), so each linearisation only reorders its values
        order = np.lexsort((self.coupling_cols, self.coupling_rows))
        self.coupling_csr = (order, self.coupling_cols[order],
                             np.searchsorted(self.coupling_rows[order], np.arange(self.n_c + 1)))

    def sum_per_point(self, values: np.ndarray) -> np.ndarray:
        """Sums of per-observation ``values`` (O, ...) over each point's observations: (T, ...)."""
        return (self._per_point @ values.reshape(len(values), -1)).reshape((self.n_pt,) + values.shape[1:])

    def sum_per_camera(self, values: np.ndarray) -> np.ndarray:
        """Sums of per-observation ``values`` (O, ...) over each camera's observations: (C, ...)."""
        return (self._per_camera @ values.reshape(len(values), -1)).reshape((self.n_cam,) + values.shape[1:])

    def _residuals(self, state):
        """``(r (O, 2) pixel residuals, Y (O, 3) camera-frame points, z (O,) their safe depths)``."""
        R, t, X, f, c = state
        Y = np.einsum("oij,oj->oi", R[self.obs_cam], X[self.obs_pt]) + t[self.obs_cam]
        z = np.where(np.abs(Y[:, 2]) < 1e-9, 1e-9, Y[:, 2])
        r = f * Y[:, :2] / z[:, None] + (c if self.free else self.obs_c) - self.obs_xy
        return r, Y, z

    def _cost(self, r, c) -> float:
        err, k = np.linalg.norm(r, axis=1), self.huber_px
        prior = 0.5 * float(((c - self.c0) ** 2).sum()) / self.principal_sigma ** 2 if self.free else 0.0
        return float(np.where(err <= k, 0.5 * err ** 2, k * err - 0.5 * k * k).sum()) + prior

    def _moved(self, step: torch.Tensor):
        s = step.numpy()
        R, t, X, f, c = self.state
        dc = s[:6 * self.n_cam].reshape(self.n_cam, 6)
        dk = s[6 * self.n_cam:self.n_c]
        moved = (axis_angle_to_rotmat_np(dc[:, :3]) @ R, t + dc[:, 3:], X + s[self.n_c:].reshape(self.n_pt, 3),
                 (f + dk[0], c + dk[1:]) if self.free else (f, c))
        return moved[:3] + moved[3]

    def cost_at(self, step: torch.Tensor) -> float:
        moved = self._moved(step)
        fit = self._residuals(moved)
        self._trial = (step, moved, fit)
        return self._cost(fit[0], moved[4]) if moved[3] > 0 else float("inf")  # a focal must stay positive

    def accept(self, step: torch.Tensor) -> None:
        if self._trial is not None and self._trial[0] is step:
            _, self.state, self.fit = self._trial
        else:
            self.state = self._moved(step)
            self.fit = self._residuals(self.state)
        self._trial = None

    def linearise(self) -> "_PointBundleSystem":
        return _PointBundleSystem(self)


def _products(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A_o^T B_o`` for every observation o: (O, 2, p), (O, 2, q) -> (O, p, q)."""
    return np.matmul(A.transpose(0, 2, 1), B)


class _PointBundleSystem:
    """The Huber-IRLS normal equations of a :class:`PointBundleProblem`, solved by the Schur complement."""

    def __init__(self, p: PointBundleProblem):
        from scipy.sparse import csr_matrix

        R, t, X, f, c = p.state
        r, Y, z = p.fit
        cam, pt, n_cam, n_pt, n_c = p.obs_cam, p.obs_pt, p.n_cam, p.n_pt, p.n_c
        self.cost, self.error = p._cost(r, c), float(np.linalg.norm(r, axis=1).mean())
        err = np.linalg.norm(r, axis=1)
        w = np.where(err <= p.huber_px, 1.0, p.huber_px / np.maximum(err, 1e-12))  # Huber's IRLS weights
        A = np.zeros((len(r), 2, 3))  # d pixel / d camera-frame point
        A[:, 0, 0] = A[:, 1, 1] = f / z
        A[:, 0, 2] = -f * Y[:, 0] / z ** 2
        A[:, 1, 2] = -f * Y[:, 1] / z ** 2
        RX = Y - t[cam]
        skew = np.zeros((len(r), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -RX[:, 2], RX[:, 1], -RX[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = RX[:, 2], -RX[:, 1], RX[:, 0]
        Jc = np.concatenate([-A @ skew, A], axis=2)  # (O, 2, 6): d r / d (rotation increment, t)
        Jp = A @ R[cam]  # (O, 2, 3)
        wJc, wJp = Jc * w[:, None, None], Jp * w[:, None, None]
        self.Hpp = p.sum_per_point(_products(Jp, wJp))
        Hcc = p.sum_per_camera(_products(Jc, wJc))
        gc = p.sum_per_camera(np.matmul(wJc.transpose(0, 2, 1), r[:, :, None])[:, :, 0])
        self.gp = p.sum_per_point(np.matmul(wJp.transpose(0, 2, 1), r[:, :, None])[:, :, 0])
        self.H_cam = np.zeros((n_c, n_c))
        for k in range(n_cam):
            self.H_cam[6 * k:6 * k + 6, 6 * k:6 * k + 6] = Hcc[k]
        self.g_cam = np.concatenate([gc.ravel(), np.zeros(n_c - 6 * n_cam)])
        # the (camera, point) block of each observation in the n_c x 3T coupling matrix
        coupling = [(_products(wJc, Jp).ravel(), p.coupling_rows, p.coupling_cols)]
        if p.free:
            coupling.append(self._intrinsics_rows(p, Y, z, w, r, c, Jc, Jp))
        if p.free:  # the intrinsics' rows repeat entries: summed by the conversion
            data, rows_, cols_ = (np.concatenate(x) for x in zip(*coupling))
            self.Hcp = csr_matrix((data, (rows_, cols_)), shape=(n_c, 3 * n_pt))
        else:
            order, indices, indptr = p.coupling_csr
            self.Hcp = csr_matrix((coupling[0][0][order], indices, indptr), shape=(n_c, 3 * n_pt))
        self.D_cam = np.diag(self.H_cam).copy()
        self.D_pt = np.einsum("pii->pi", self.Hpp) + 1e-9
        self.problem = p

    def _intrinsics_rows(self, p, Y, z, w, r, c, Jc, Jp):
        """Fill the (f, cx, cy) rows and columns of the camera system (the prior included); return their coupling."""
        n_cam, n_c, cam, pt = p.n_cam, p.n_c, p.obs_cam, p.obs_pt
        Jk = np.zeros((len(r), 2, 3))  # d r / d (f, cx, cy)
        Jk[:, :, 0] = Y[:, :2] / z[:, None]
        Jk[:, 0, 1] = Jk[:, 1, 2] = 1.0
        kk = slice(6 * n_cam, n_c)
        wJk = Jk * w[:, None, None]
        self.H_cam[kk, kk] = _products(wJk, Jk).sum(0) + np.diag([0.0, 1.0, 1.0]) / p.principal_sigma ** 2
        cross = p.sum_per_camera(_products(Jc, wJk))
        self.H_cam[:6 * n_cam, kk] = cross.reshape(6 * n_cam, 3)
        self.H_cam[kk, :6 * n_cam] = self.H_cam[:6 * n_cam, kk].T
        prior = np.concatenate([[0.0], (c - p.c0) / p.principal_sigma ** 2])  # the focal has no prior
        self.g_cam[kk] = (wJk * r[:, :, None]).sum((0, 1)) + prior
        rows_k = np.broadcast_to(6 * n_cam + np.arange(3)[None, :, None], (len(pt), 3, 3))
        cols_k = (3 * pt[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
        return _products(wJk, Jp).ravel(), rows_k.ravel(), cols_k.ravel()

    def solve(self, mu: float):
        """The step of ``(H + μ D) δ = −g`` with camera 0 held, and the model's decrease; None if singular."""
        from scipy.sparse import csr_matrix

        p, n_c, n_pt = self.problem, self.problem.n_c, self.problem.n_pt
        Hpp_d = self.Hpp + mu * self.D_pt[:, :, None] * np.eye(3)
        Hpp_inv = csr_matrix((np.linalg.inv(Hpp_d).ravel(), (p.point_block_rows, p.point_block_cols)),
                             shape=(3 * n_pt, 3 * n_pt))
        HcpHi = self.Hcp @ Hpp_inv
        S = self.H_cam + mu * np.diag(self.D_cam) - (HcpHi @ self.Hcp.T).toarray()
        rhs = -self.g_cam + HcpHi @ self.gp.ravel()
        try:  # camera 0 fixed: the gauge's pose
            dc = np.concatenate([np.zeros(6), np.linalg.solve(S[6:, 6:] + 1e-12 * np.eye(n_c - 6), rhs[6:])])
        except np.linalg.LinAlgError:
            return None
        dp = Hpp_inv @ (-self.gp.ravel() - self.Hcp.T @ dc)
        step = np.concatenate([dc, dp])
        if not np.isfinite(step).all():
            return None
        # the model's decrease, −g^T δ − ½ δ^T H δ = ½ δ^T (μ D δ − g) at the damped solution
        D = np.concatenate([np.r_[np.zeros(6), self.D_cam[6:]], self.D_pt.ravel()])
        g = np.concatenate([self.g_cam, self.gp.ravel()])
        return torch.from_numpy(step), 0.5 * float((step * (mu * D * step - g)).sum())


def bundle_adjust(R: np.ndarray, t: np.ndarray, X: np.ndarray, obs_cam: np.ndarray, obs_pt: np.ndarray,
                  obs_xy: np.ndarray, f: float, obs_c: np.ndarray, huber_px: float, iterations: int,
                  principal_sigma: float | None = None):
    """At most ``iterations`` Levenberg–Marquardt iterations of a :class:`PointBundleProblem` (its Args).

    Returns:
        ``(R, t, X, f, c (2,) or None)`` refined.
    """
    problem = PointBundleProblem(R, t, X, obs_cam, obs_pt, obs_xy, f, obs_c, huber_px, principal_sigma)
    levenberg_marquardt(problem, iterations, FOCAL_LM)
    R, t, X, f, c = problem.state
    return R, t, X, f, (c if problem.free else None)


class _Reconstruction:
    """An incremental reconstruction of the sweep's views under one starting focal."""

    def __init__(self, f0: float, sizes: np.ndarray, obs_track, obs_view, obs_xy, config: FocalSearchConfig):
        self.f, self.sizes, self.config = f0, sizes, config
        self.track, self.view, self.xy = obs_track, obs_view, obs_xy
        self.n_tracks, self.n_views = int(obs_track.max()) + 1, len(sizes)
        self.centre = np.array([principal_point_centre(size) for size in sizes]).reshape(-1, 2)
        self.rvec = np.full((self.n_views, 3), np.nan)
        self.tvec = np.full((self.n_views, 3), np.nan)
        self.X = np.full((self.n_tracks, 3), np.nan)
        self.use = np.ones(len(obs_track), bool)  # observations not rejected as outliers

    def _K(self, v: int) -> np.ndarray:
        """Intrinsics (3, 3) of view ``v`` under the focal held: ``f``, principal point at the image centre."""
        return intrinsics_matrix(self.f, self.f, *principal_point_centre(self.sizes[v]))

    def registered(self) -> np.ndarray:
        return np.isfinite(self.rvec).all(1)

    def _P(self, v: int) -> np.ndarray:
        import cv2

        R, _ = cv2.Rodrigues(self.rvec[v])
        return self._K(v) @ np.column_stack([R, self.tvec[v]])

    def seed(self) -> bool:
        """Five-point pose of the pair with the most shared tracks (and some parallax), and its points."""
        import cv2

        pairs = {}
        by_track = {}
        for o in range(len(self.track)):
            by_track.setdefault(int(self.track[o]), []).append(o)
        for obs in by_track.values():
            for a in range(len(obs)):
                for b in range(a + 1, len(obs)):
                    key = tuple(sorted((int(self.view[obs[a]]), int(self.view[obs[b]]))))
                    pairs.setdefault(key, []).append((obs[a], obs[b]) if self.view[obs[a]] == key[0] else (obs[b], obs[a]))
        best = None
        for (i, j), rows in sorted(pairs.items(), key=lambda kv: -len(kv[1]))[:6]:
            rows = np.array(rows)
            if len(rows) < 30:
                continue
            Ki, Kj = self._K(i), self._K(j)
            na = two_view.normalised_coordinates(self.xy[rows[:, 0]], Ki)
            nb = two_view.normalised_coordinates(self.xy[rows[:, 1]], Kj)
            cv2.setRNGSeed(self.config.seed)
            try:
                E, mask = cv2.findEssentialMat(na, nb, np.eye(3), cv2.RANSAC, 0.999, self.config.ransac_px / self.f)
            except cv2.error:  # OpenCV asserts on degenerate pairs (the same picture twice: no parallax)
                continue
            pose = None if E is None or E.shape != (3, 3) else two_view.pose_from_essential(E, na, nb, mask.ravel() > 0)
            if pose is None:
                continue
            R, t, inl = pose
            n_in = int(inl.sum())
            # median parallax angle of the inlier rays: a pair without parallax cannot seed
            if n_in < 5:
                continue
            ra = np.column_stack([na[inl], np.ones(inl.sum())])
            rb = np.column_stack([nb[inl], np.ones(inl.sum())]) @ R  # rays of j in i's frame
            cos = (ra * rb).sum(1) / np.linalg.norm(ra, axis=1) / np.linalg.norm(rb, axis=1)
            angle = float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))
            score = n_in * min(1.0, angle / 4.0)
            if best is None or score > best[0]:
                best = (score, i, j, R, t)
        if best is None:
            return False
        _, i, j, R, t = best
        self.rvec[i], self.tvec[i] = 0.0, 0.0
        self.rvec[j], self.tvec[j] = cv2.Rodrigues(R)[0].ravel(), t.ravel()
        self.triangulate()
        return np.isfinite(self.X).all(1).sum() >= 20

    def triangulate(self) -> None:
        """Points for tracks with at least 2 registered observations and none yet.

        Linear (DLT) triangulation, kept where every observation reprojects within
        ``4 inlier_px``. Tracks of one length are solved together (one batched SVD), which
        gives each track the same point as solving it alone, in a fraction of the time.
        """
        reg = self.registered()
        P = np.full((self.n_views, 3, 4), np.nan)
        for v in np.flatnonzero(reg):
            P[v] = self._P(v)
        ok = self.use & reg[self.view]
        counts = np.bincount(self.track[ok], minlength=self.n_tracks)
        todo = (counts >= 2) & ~np.isfinite(self.X).all(1)
        rows = np.flatnonzero(ok & todo[self.track])
        rows = rows[np.argsort(self.track[rows], kind="stable")]  # grouped by track, each in observation order
        tracks, first, length = np.unique(self.track[rows], return_index=True, return_counts=True)
        for n_obs in np.unique(length):
            pick = length == n_obs
            obs = rows[first[pick][:, None] + np.arange(n_obs)]  # (T_n, n_obs) observations of each track
            X = _triangulate(P[self.view[obs]], self.xy[obs])
            err = self.errors(obs.ravel(), np.repeat(X, n_obs, axis=0)).reshape(obs.shape)
            good = np.isfinite(X).all(1) & (err < 4 * self.config.inlier_px).all(1)
            self.X[tracks[pick][good]] = X[good]

    def errors(self, rows: np.ndarray, X: np.ndarray | None = None) -> np.ndarray:
        """Reprojection errors (px) of observations ``rows`` (inf where a view or point is missing)."""
        X = self.X[self.track[rows]] if X is None else X
        v = self.view[rows]
        uv = _project(self.rvec[v], self.tvec[v], X, self.f, self.centre[v])
        depth = _to_camera(self.rvec[v], self.tvec[v], X)[:, 2]
        err = np.linalg.norm(uv - self.xy[rows], axis=1)
        with np.errstate(invalid="ignore"):  # NaN: a view or point not reconstructed
            # a point behind its camera is not explained, however close its projection
            return np.where(np.isfinite(err) & (depth > 0), err, np.inf)

    def register_next(self) -> bool:
        """PnP of the unregistered view that sees the most reconstructed points."""
        import cv2

        reg = self.registered()
        has_X = np.isfinite(self.X).all(1)
        cand = self.use & ~reg[self.view] & has_X[self.track]
        if not cand.any():
            return False
        counts = np.bincount(self.view[cand], minlength=self.n_views)
        v = int(np.argmax(counts))
        if counts[v] < self.config.min_pnp_inliers:
            return False
        rows = np.flatnonzero(cand & (self.view == v))
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(self.X[self.track[rows]], self.xy[rows], self._K(v),
                                                     None, iterationsCount=500,
                                                     reprojectionError=2 * self.config.inlier_px, confidence=0.999,
                                                     flags=cv2.SOLVEPNP_EPNP)
        except cv2.error:  # degenerate point configurations
            ok, inl = False, None
        if not ok or inl is None or len(inl) < self.config.min_pnp_inliers:
            self.use[rows] = False  # this view cannot be placed under this focal; do not try it again
            return True
        self.rvec[v], self.tvec[v] = rvec.ravel(), tvec.ravel()
        self.triangulate()
        return True

    def bundle_adjust(self, iterations: int | None = None, principal_sigma: float | None = None) -> None:
        """:func:`bundle_adjust` on the current state: poses and points, with ``principal_sigma`` the intrinsics too."""
        reg = self.registered()
        has_X = np.isfinite(self.X).all(1)
        rows = np.flatnonzero(self.use & reg[self.view] & has_X[self.track])
        if len(rows) < 20:
            return
        import cv2

        views = np.flatnonzero(reg)
        R = np.stack([cv2.Rodrigues(self.rvec[v])[0] for v in views])
        vpos = np.full(self.n_views, -1)
        vpos[views] = np.arange(len(views))
        tracks, tpos = np.unique(self.track[rows], return_inverse=True)
        R, t, X, f, c = bundle_adjust(R, self.tvec[views].copy(), self.X[tracks].copy(), vpos[self.view[rows]], tpos,
                                      self.xy[rows], self.f, self.centre[self.view[rows]], self.config.inlier_px,
                                      iterations or self.config.ba_iterations, principal_sigma)
        self.rvec[views] = np.stack([cv2.Rodrigues(r)[0].ravel() for r in R])
        self.tvec[views], self.X[tracks], self.f = t, X, f
        if c is not None:
            self.centre[:] = c

    def reject_outliers(self) -> None:
        """Drop observations reprojecting beyond ``4 inlier_px``, and the points left with fewer than 2."""
        rows = np.flatnonzero(self.use & np.isfinite(self.X[self.track]).all(1) & self.registered()[self.view])
        bad = rows[self.errors(rows) > 4 * self.config.inlier_px]
        self.use[bad] = False
        counts = np.bincount(self.track[self.use & self.registered()[self.view]], minlength=self.n_tracks)
        self.X[counts < 2] = np.nan

    def run(self) -> None:
        if not self.seed():
            return
        while self.register_next():
            if self.registered().sum() % 3 == 0:  # intermediate adjustments keep PnP on track
                self.bundle_adjust(5)
        self.bundle_adjust()
        self.reject_outliers()
        self.triangulate()
        self.bundle_adjust()

    def score(self) -> tuple[float, int]:
        """(truncated cost, observations explained within ``inlier_px``) over every track observation.

        The cost is the mean of ``min(e, 2 inlier_px)²`` over all observations, an observation of
        a view or point this reconstruction lacks counting as the cap: so reconstructions
        under different focals, which register different views and points, stay comparable.
        """
        err = self.errors(np.arange(len(self.track)))
        cap = 2 * self.config.inlier_px
        return float(np.mean(np.minimum(err, cap) ** 2)), int((err < self.config.inlier_px).sum())

    def refocus(self, f: float) -> "_Reconstruction":
        """A copy under focal ``f``, bundle-adjusted from this reconstruction's poses and points."""
        out = copy.copy(self)
        out.f = float(f)
        out.rvec, out.tvec, out.X, out.use = self.rvec.copy(), self.tvec.copy(), self.X.copy(), self.use.copy()
        out.bundle_adjust()
        return out


# ----------------------------------------------------------------------------- the estimator


def estimate_focal(kp_xy: list[np.ndarray], matches: dict, image_sizes: np.ndarray, prior: float,
                   config: FocalSearchConfig = FocalSearchConfig(), views: list[int] | None = None,
                   progress: bool = False) -> FocalEstimate:
    """One focal (working pixels) shared by the views, from their matches (see the module docstring).

    Args:
        kp_xy: per view (K_v, 2) keypoint pixels.
        matches: ``{(i, j): (a (m,), b (m,), r (m,))}`` local keypoint indices (as
            :func:`~gmsfm_lite.frontends.classical.match_pairs` returns).
        image_sizes: (N, 2) working sizes (W, H).
        prior: the focal the sweep is centred on (EXIF, or the guess), working pixels.
        views: restrict to these views (e.g. one camera of several); None: all.
        progress: a tqdm bar over the starts.
    """
    from tqdm.auto import tqdm

    sizes = np.asarray(image_sizes, dtype=np.float64).reshape(-1, 2)
    allowed = set(range(len(kp_xy)) if views is None else (int(v) for v in views))
    counts = {p: len(m[0]) for p, m in matches.items() if p[0] in allowed and p[1] in allowed}
    chosen = select_views(len(kp_xy), counts, config.max_views, config.min_matches)
    if len(chosen) < MIN_SWEEP_VIEWS:
        return FocalEstimate(prior, prior, False, note=f"only {len(chosen)} views are matched well enough")
    track, view, xy = build_tracks(chosen, kp_xy, matches, config)
    if len(track) == 0 or track.max() < 50:
        return FocalEstimate(prior, prior, False, views=np.array(chosen),
                             note=f"too few tracks ({0 if len(track) == 0 else int(track.max()) + 1})")
    starts = np.array([prior * s for s in config.start_factors])
    costs, explained = np.zeros(len(starts)), np.zeros(len(starts), np.int64)
    recs = []
    bar = tqdm(total=len(starts) + config.refine_steps + 1, desc="focal sweep", unit="fit", disable=not progress)

    def reconstruct(f0):
        rec = _Reconstruction(float(f0), sizes[chosen], track, view, xy, config)
        rec.run()
        return rec

    for s, rec in enumerate(map_in_threads(reconstruct, starts)):  # the starts share nothing
        recs.append(rec)
        costs[s], explained[s] = rec.score()
        bar.update()
    best = int(np.argmin(costs))
    # golden-section search on log f between the best start's neighbours, each fit warm-started
    # from the best start's reconstruction (the cost of a fixed-focal fit is smooth in f)
    lo_f = math.log(starts[max(best - 1, 0)])
    hi_f = math.log(starts[min(best + 1, len(starts) - 1)])
    base = recs[best]
    tried = {float(starts[best]): costs[best]}

    def cost_at(logf: float) -> float:
        value = base.refocus(math.exp(logf)).score()[0]
        tried[math.exp(logf)] = value
        bar.update()
        return value

    golden = (math.sqrt(5) - 1) / 2
    a, b = lo_f, hi_f
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = cost_at(c), cost_at(d)
    for _ in range(max(config.refine_steps - 2, 0)):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = cost_at(c)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = cost_at(d)
    # a parabola in log f through the best fit and its two neighbours: below the search's resolution
    logs = np.log(np.array(sorted(tried)))
    values = np.array([tried[f] for f in sorted(tried)])
    k = int(np.argmin(values))
    if 0 < k < len(logs) - 1:
        x, y = logs[k - 1:k + 2], values[k - 1:k + 2]
        curve = np.polyfit(x, y, 2)
        if curve[0] > 0 and x[0] < -curve[1] / (2 * curve[0]) < x[2]:
            cost_at(-curve[1] / (2 * curve[0]))
    bar.close()
    long_side = float(sizes[chosen].max())
    focal, principal = min(tried, key=tried.get), None
    if config.principal_sigma is not None and np.allclose(sizes[chosen], sizes[chosen][0]):
        # last, the focal and the principal point free, from the best fixed-focal fit
        final = base.refocus(focal)
        final.bundle_adjust(2 * config.ba_iterations, principal_sigma=config.principal_sigma * long_side)
        focal, principal = final.f, final.centre[0].copy()
    lo, hi = config.focal_range
    focal = float(np.clip(focal, lo * long_side, hi * long_side))
    return FocalEstimate(focal, prior, bool(explained[best] > 0), np.array(chosen), starts, costs, explained,
                         len(track), refined=np.array(sorted(tried.items())), principal_point=principal)
