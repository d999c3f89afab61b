"""Evaluation: relative pose errors, AUC, SfM rate, pruning quality, point clouds.

Definitions follow ``docs/evaluation.md`` (the VGGSfM / MASt3R-SfM protocol the
paper uses on ETH3D):

* pair ``(i, j)``, ``i < j``: relative pose ``T_ij = T_i T_j^-1`` (camera i from
  camera j), which no similarity transform of the world changes;
* RRE = geodesic angle between estimated and true relative rotation (degrees);
* RTE = angle between relative translation directions, sign ignored (degrees);
* AUC@δ = 100 · mean over k = 1..δ of the fraction of *all* pairs with
  ``max(RRE, RTE) < k``; a pair with an unregistered view counts as a failure;
* mean / median RRE and RTE over pairs whose two views are both registered;
* SfM rate = registered views / evaluated views.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import ConfigError, GmsfmWarning
from .geometry import camera_centers, rotation_angle_deg, umeyama


def relative_cam_from_cam(cam_from_world: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``T_i T_j^-1`` for each pair. (N, 4, 4), (P, 2) -> (P, 4, 4)."""
    Ti, Tj = cam_from_world[pairs[:, 0]], cam_from_world[pairs[:, 1]]
    Rj, tj = Tj[:, :3, :3], Tj[:, :3, 3]
    Ri, ti = Ti[:, :3, :3], Ti[:, :3, 3]
    R = Ri @ np.swapaxes(Rj, 1, 2)
    t = ti - (R @ tj[:, :, None])[:, :, 0]
    out = np.zeros((len(pairs), 4, 4))
    out[:, :3, :3], out[:, :3, 3], out[:, 3, 3] = R, t, 1.0
    return out


def translation_angle_deg(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """Sign-free angle between translation directions. (P, 3), (P, 3) -> (P,) degrees.

    A zero-length vector has no direction: its pair scores 90° (as bad as it gets).
    """
    ne = np.linalg.norm(t_est, axis=1)
    ng = np.linalg.norm(t_gt, axis=1)
    ok = (ne > 1e-12) & (ng > 1e-12)
    cos = np.zeros(len(t_est))
    cos[ok] = np.abs(np.einsum("ij,ij->i", t_est[ok], t_gt[ok]) / (ne[ok] * ng[ok]))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


@dataclass
class PairErrors:
    """Per-pair errors. ``rre``/``rte`` are ``inf`` where a view of the pair is not registered."""

    pairs: np.ndarray  # (P, 2) view indices
    rre: np.ndarray  # (P,) degrees
    rte: np.ndarray  # (P,) degrees
    registered: np.ndarray  # (P,) bool: both views registered

    @property
    def max_error(self) -> np.ndarray:
        return np.maximum(self.rre, self.rte)


def pair_errors(est_cam_from_world: np.ndarray, gt_cam_from_world: np.ndarray, registered: np.ndarray,
                views: np.ndarray | None = None) -> PairErrors:
    """RRE and RTE of all pairs ``i < j`` of ``views`` (default: every view with a true pose).

    Args:
        est_cam_from_world: (N, 4, 4) estimate; rows of unregistered views are ignored.
        gt_cam_from_world: (N, 4, 4) truth, NaN where unknown.
        registered: (N,) bool.
        views: (V,) indices of the views to evaluate.
    """
    est = np.asarray(est_cam_from_world, dtype=np.float64)
    gt = np.asarray(gt_cam_from_world, dtype=np.float64)
    registered = np.asarray(registered, dtype=bool)
    if est.shape != gt.shape or est.shape[1:] != (4, 4) or registered.shape != (len(gt),):
        raise ConfigError(f"pose arrays must be (N, 4, 4) and registered (N,); got {est.shape}, {gt.shape}, {registered.shape}")
    if views is None:
        views = np.flatnonzero(np.isfinite(gt).reshape(len(gt), -1).all(1))
    views = np.asarray(views, dtype=np.int64)
    iu, ju = np.triu_indices(len(views), k=1)
    pairs = np.stack([views[iu], views[ju]], 1).reshape(-1, 2)
    both = registered[pairs[:, 0]] & registered[pairs[:, 1]]
    rre = np.full(len(pairs), np.inf)
    rte = np.full(len(pairs), np.inf)
    if both.any():
        e = relative_cam_from_cam(est, pairs[both])
        g = relative_cam_from_cam(gt, pairs[both])
        rre[both] = rotation_angle_deg(np.swapaxes(e[:, :3, :3], 1, 2) @ g[:, :3, :3])
        rte[both] = translation_angle_deg(e[:, :3, 3], g[:, :3, 3])
    return PairErrors(pairs=pairs, rre=rre, rte=rte, registered=both)


def protocol_errors(reconstructions: dict, scene) -> dict:
    """``max(RRE, RTE)`` per pair under both protocols, for each method's reconstruction.

    Args:
        reconstructions: ``{method: Reconstruction}`` (``RunResult.reconstruction`` of each run).
        scene: the scene, with ground-truth poses and (if any) planted outliers.

    Returns:
        ``{"paper": {method: (P,)}, "scene views": {method: (P',)}}`` degrees, ``inf`` where a view is
        unregistered: "paper" over every pair of views with a true pose (pruned views count as
        unregistered), "scene views" with the planted outliers left out (``widgets.auc_panel``'s input).
    """
    gt = scene.gt_cam_from_world
    scene_views = np.flatnonzero(~np.asarray(scene.gt_outlier, dtype=bool))
    out: dict = {"paper": {}, "scene views": {}}
    for method, rec in reconstructions.items():
        out["paper"][method] = pair_errors(rec.cam_from_world, gt, rec.registered).max_error
        out["scene views"][method] = pair_errors(rec.cam_from_world, gt, rec.registered, scene_views).max_error
    return out


def auc(max_errors: np.ndarray, max_threshold: int = 5) -> float:
    """AUC@δ in percent: mean over k = 1..δ of the fraction of pairs with error < k degrees.

    ``max_errors`` holds ``max(RRE, RTE)`` per pair, ``inf`` for failures. An empty
    set of pairs has no AUC: returns NaN.
    """
    e = np.asarray(max_errors, dtype=np.float64)
    if max_threshold < 1:
        raise ConfigError(f"AUC threshold must be >= 1 degree, got {max_threshold}")
    if e.size == 0:
        return float("nan")
    ks = np.arange(1, int(max_threshold) + 1)
    return float(100.0 * np.mean([(e < k).mean() for k in ks]))


@dataclass
class PoseMetrics:
    """Camera-pose metrics over one set of views (see the module docstring)."""

    n_views: int
    n_registered: int
    n_pairs: int
    sfm_rate: float  # percent
    rre_mean: float
    rre_median: float
    rte_mean: float
    rte_median: float
    auc3: float
    auc5: float
    auc10: float

    def as_dict(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def _stat(f, x):
    return float(f(x)) if len(x) else float("nan")


def pose_metrics(est_cam_from_world, gt_cam_from_world, registered, views=None) -> PoseMetrics:
    """All pose metrics over ``views`` (default: every view with a true pose)."""
    pe = pair_errors(est_cam_from_world, gt_cam_from_world, registered, views)
    views_eval = np.unique(pe.pairs) if len(pe.pairs) else np.asarray(views if views is not None else [], int)
    registered = np.asarray(registered, bool)
    ok = pe.registered
    return PoseMetrics(
        n_views=len(views_eval),
        n_registered=int(registered[views_eval].sum()) if len(views_eval) else 0,
        n_pairs=len(pe.pairs),
        sfm_rate=float(100.0 * registered[views_eval].mean()) if len(views_eval) else float("nan"),
        rre_mean=_stat(np.mean, pe.rre[ok]),
        rre_median=_stat(np.median, pe.rre[ok]),
        rte_mean=_stat(np.mean, pe.rte[ok]),
        rte_median=_stat(np.median, pe.rte[ok]),
        auc3=auc(pe.max_error, 3),
        auc5=auc(pe.max_error, 5),
        auc10=auc(pe.max_error, 10),
    )


def pruning_precision_recall(pruned: np.ndarray, planted: np.ndarray) -> tuple[float, float]:
    """Precision and recall of the pruned views against the planted outliers.

    With nothing pruned, precision is 1 by convention (no false alarm); with nothing
    planted, recall is 1 (nothing was missed).
    """
    pruned = np.asarray(pruned, bool)
    planted = np.asarray(planted, bool)
    tp = int((pruned & planted).sum())
    precision = tp / pruned.sum() if pruned.any() else 1.0
    recall = tp / planted.sum() if planted.any() else 1.0
    return float(precision), float(recall)


def transform_cameras(cam_from_world: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Move cameras (N, 4, 4) by the world similarity ``x -> s R x + t``; keeps them rigid.

    The camera that saw ``x`` now sees ``s R x + t``: rotation ``R_c R^T``, centre
    ``s R C + t``.
    """
    Rc = cam_from_world[:, :3, :3] @ R.T
    C = camera_centers(cam_from_world) @ (s * R).T + t
    out = np.zeros_like(cam_from_world)
    out[:, :3, :3] = Rc
    out[:, :3, 3] = -(Rc @ C[:, :, None])[:, :, 0]
    out[:, 3, 3] = 1.0
    return out


def align_to_ground_truth(est_cam_from_world, gt_cam_from_world, registered):
    """Similarity ``(s, R, t)`` mapping the estimated world onto the true one.

    Umeyama on the camera centres of views registered and with a true pose
    (at least 3 needed).
    """
    gt = np.asarray(gt_cam_from_world)
    ok = np.asarray(registered, bool) & np.isfinite(gt).reshape(len(gt), -1).all(1)
    if ok.sum() < 3:
        raise ConfigError("need at least 3 registered views with ground truth to align a reconstruction")
    return umeyama(camera_centers(np.asarray(est_cam_from_world)[ok]), camera_centers(gt[ok]))


@dataclass
class PointCloudMetrics:
    tau: float
    accuracy: float
    completeness: float
    f1: float
    n_points: int


def point_cloud_metrics(points_est: np.ndarray, points_gt: np.ndarray, tau: float) -> PointCloudMetrics:
    """ETH3D-style accuracy / completeness / F1 at distance ``tau`` (clouds already aligned).

    accuracy: fraction of estimated points within ``tau`` of a true point;
    completeness: fraction of true points within ``tau`` of an estimated point.
    """
    if tau <= 0:
        raise ConfigError(f"tau must be > 0, got {tau}")
    pe, pg = np.asarray(points_est, float).reshape(-1, 3), np.asarray(points_gt, float).reshape(-1, 3)
    if len(pe) == 0 or len(pg) == 0:
        return PointCloudMetrics(tau, 0.0, 0.0, 0.0, len(pe))
    acc = float((cKDTree(pg).query(pe, k=1)[0] < tau).mean())
    comp = float((cKDTree(pe).query(pg, k=1)[0] < tau).mean())
    f1 = 2 * acc * comp / (acc + comp) if acc + comp > 0 else 0.0
    return PointCloudMetrics(tau, acc, comp, float(f1), len(pe))


def ground_truth_problem(scene) -> str | None:
    """Why the scene's true poses cannot evaluate a reconstruction, or None (also without true poses).

    The metrics compare pairs of views (at least two known poses) and align a
    reconstruction to the truth by a similarity of the camera centres, which centres
    that all coincide (every pose the identity, say) cannot define: relative
    translations have no direction, and the point-cloud threshold (1 % of the
    cameras' extent) would be 0.
    """
    gt = scene.gt_cam_from_world
    if gt is None:
        return None
    known = np.isfinite(gt).reshape(len(gt), -1).all(1)
    if known.sum() < 2:
        return (f"gt_cam_from_world holds {int(known.sum())} known pose(s) of {len(gt)} (the others are NaN); "
                "the metrics compare pairs of views with known poses")
    centres = camera_centers(gt[known])
    if np.linalg.norm(centres.max(0) - centres.min(0)) <= 1e-9 * max(1.0, float(np.abs(centres).max())):
        return (f"the {int(known.sum())} known poses in gt_cam_from_world share one camera centre (all the "
                "identity, say): relative translations have no direction and no similarity aligns a "
                "reconstruction to them")
    return None


def warn_unusable_ground_truth(scene) -> bool:
    """Warn (:class:`GmsfmWarning`) when the scene has true poses that cannot evaluate a run; True if so.

    Called before a run (:func:`gmsfm_lite.run`), so the user learns it at once; the run
    then goes ahead and :func:`evaluate` leaves out the pose and point metrics.
    """
    problem = ground_truth_problem(scene)
    if problem is not None:
        warnings.warn(f"ground truth: {problem}; the run is not evaluated against these poses (no pose or "
                      "point metrics)", GmsfmWarning, stacklevel=3)
    return problem is not None


def protocol_pose_metrics(cam_from_world: np.ndarray, registered: np.ndarray, gt_cam_from_world: np.ndarray,
                          gt_outlier: np.ndarray | None = None) -> dict:
    """The pose metrics under both protocols, as JSON-ready dicts (one code path for every caller).

    ``paper``: all views with a finite true pose (an unregistered or pruned one counts as
    failed); ``scene_views``, when ``gt_outlier`` is given: the same without the planted views.
    """
    gt = gt_cam_from_world
    known = np.isfinite(gt).reshape(len(gt), -1).all(1)
    out = {"paper": pose_metrics(cam_from_world, gt, registered, np.flatnonzero(known)).as_dict()}
    if gt_outlier is not None:
        views = np.flatnonzero(known & ~np.asarray(gt_outlier, bool))
        out["scene_views"] = pose_metrics(cam_from_world, gt, registered, views).as_dict()
    return out


def evaluate(recon, scene, tau: float | None = None) -> dict:
    """Every metric a scene's ground truth allows, as a JSON-ready dict.

    Keys: ``paper`` (all views with a true pose; pruned views count as unregistered),
    ``scene_views`` (the same, without views planted as outliers), ``pruning``
    (precision/recall, when the scene marks outliers) and ``points`` (when it has
    true points and at least 3 registered views have a true pose; ``tau`` defaults to
    1 % of the true cameras' extent). Empty without true poses; only ``pruning`` with
    true poses that cannot evaluate a reconstruction (:func:`ground_truth_problem`).
    """
    if scene.gt_cam_from_world is None:
        return {}
    gt = scene.gt_cam_from_world
    poses = ground_truth_problem(scene) is None
    known = np.isfinite(gt).reshape(len(gt), -1).all(1)
    out = protocol_pose_metrics(recon.cam_from_world, recon.registered, gt, scene.gt_outlier) if poses else {}
    if scene.gt_outlier is not None:
        p, r = pruning_precision_recall(recon.pruned, scene.gt_outlier)
        out["pruning"] = {"precision": p, "recall": r, "n_pruned": int(recon.pruned.sum()),
                          "n_planted": int(scene.gt_outlier.sum())}
    if poses and scene.gt_points3d is not None and len(recon.points3d) and (recon.registered & known).sum() >= 3:
        s, R, t = align_to_ground_truth(recon.cam_from_world, gt, recon.registered)
        if tau is None:
            centres = camera_centers(gt[known])
            tau = 0.01 * float(np.linalg.norm(centres.max(0) - centres.min(0)))
        pts = recon.points3d @ (s * R).T + t
        out["points"] = asdict(point_cloud_metrics(pts, scene.gt_points3d, tau))
    return out


