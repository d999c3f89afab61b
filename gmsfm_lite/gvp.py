"""Graph-based View Pruning (GVP), the paper's §3.2 and Eq. 3.

1. **Geometric verification** of every pair: focal lengths (and principal points) from the pointmaps,
   fundamental matrix by RANSAC on the matched pixels, relative pose from it,
   then a reprojection check. What survives are the pair's *inliers*.
2. **Scene graph**: one node per view, an edge where the summed confidence of a
   pair's inliers exceeds a threshold (paper: 1,000).
3. **Louvain communities** of that graph (resolution 1.0).
4. **Spring layout** of the graph (Fruchterman–Reingold, repulsion k = 0.8, edge
   weights as attraction).
5. **Separation score** of each community (Eq. 3) and removal of communities whose
   score exceeds 1.5:

       s_i = min_{u ∈ C_i, v ∉ C_i} dist(u, v) / Scale · 1 / log(1 + |C_i|)

6. **Loop check** (not in the paper): each edge between kept views, how far its verified rotation
   is off the consensus of the graph's loops (:mod:`gmsfm_lite.loops`); those more than
   ``loop_tolerance_deg`` (45°) off *break* the loops. They stay in the graph. Which of them the
   optimisers leave out, Eq. 1 decides (:func:`gmsfm_lite.folds.refuted_edges`, run by the pipeline
   and stored in ``GVPResult.loop_refuted``).

Decisions the paper leaves open (each is a parameter; docs/gvp.md has the measurements):

* **Which points are reprojected.** Triangulated RANSAC inliers always land near
  their own matches, so "keep reprojections inside the image" alone checks
  nothing. Here each view's *pointmap* is scaled to the estimated relative pose
  (median ratio of triangulated to pointmap depth over the RANSAC inliers) and
  moved into the other camera; a match is kept when, in both directions, the
  point lands in front of the camera, inside the image and within
  ``transfer_threshold`` (a fraction of the image diagonal) of its match. That
  tests the agreement of MASt3R's own 3D with the epipolar geometry. On pairs
  without overlap RANSAC still keeps the most coherent hallucinated patch (about
  half of the hallucinated matches); this check removes some 40 % of those — a
  locally planar patch can agree with some pose — and no such pair comes near
  the edge threshold (docs/gvp.md).
* **Scale in Eq. 3.** networkx rescales a layout into [-1, 1]², so with Scale = the
  layout's diagonal every ratio is ≤ 1 and ``s_i ≤ 1/ln 2 ≈ 1.44`` — the paper's
  1.5 could never fire. Here Scale is the **median length of the graph's edges in
  the layout**: the separation counts typical neighbour distances, and 1.5 keeps
  its meaning ("more than 1.5 · ln(1+|C|) neighbour steps from any other view").
  ``score_scale="diagonal"`` gives the literal reading, which notebook 4 shows failing.
* **Isolated views** (no verified edge) are singleton communities; the layout
  pushes them away and Eq. 3 prunes them like any other separated community.
* **A graph of one community** scores 0 (nothing to be separated from) and is kept.
* **Never everything**: if every community scores above the threshold, the largest
  (most views, then most internal edge weight) is kept.
* **No dead end**: if no pair passes the edge threshold, it is halved until the
  strongest pair does (``fallback_threshold``); the result's ``fallback`` says so.
* RANSAC: OpenCV's USAC_MAGSAC with a 2 px threshold. At 1 px, with keypoint noise
  of 0.7 px per image, a fifth of the true matches are lost (docs/gvp.md).
* **Relative pose** from F and the pointmap focals: both ``K_j^T F K_i`` and the
  five-point essential matrix on F's inliers are tried, and the one under which
  more matches pass the transfer check wins. Alone, the first gave a 9° rotation
  error on a near-planar pair with 678 inliers (F is ill-conditioned there), the
  second a 60° error on a pair whose pointmap focals were 3 % off.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace

import cv2
import networkx as nx
import numpy as np
from tqdm.auto import tqdm

from . import two_view
from .correspondences import Correspondences
from .errors import ConfigError, GmsfmWarning, ReconstructionError
from .loops import CAPTURE_ORDER_MODES, capture_chain, loop_consensus
from .parallel import map_in_threads
from .pointmaps import intrinsics_from_scene
from .scene import Scene, sum_per_pair

SCORE_SCALES = ("edge", "diagonal")


@dataclass(frozen=True)
class GVPConfig:
    """Every threshold of GVP, with the paper's defaults where the paper gives one."""

    conf_threshold: float = 1000.0  # paper: edge where summed inlier confidence > 1,000
    louvain_resolution: float = 1.0  # paper
    spring_k: float = 0.8  # paper
    separation_threshold: float = 1.5  # paper
    ransac_threshold: float = 2.0  # px, F-RANSAC (not in the paper)
    ransac_confidence: float = 0.999
    # 2000 samples find F for any pair with over ~45 % inliers at 0.999; those below are pairs that share
    # nothing, which ran to the cap (92 % of GVP's time on a 53-view street) and never carry an edge
    ransac_max_iters: int = 2000
    transfer_threshold: float | None = 0.05  # fraction of the image diagonal; None: in-image check only
    min_matches: int = 15  # fewer matches: the pair is not verified at all
    score_scale: str = "edge"  # "edge" (median edge length) or "diagonal" (literal Eq. 3)
    loop_tolerance_deg: float | None = 45.0  # this far off the loops' consensus, an edge breaks them (not in the paper)
    loop_trees: int = 300  # random spanning trees for that consensus (gmsfm_lite.loops)
    # the views' order as the capture's: "auto" where it looks like one (gmsfm_lite.loops.capture_chain),
    # "yes", "no"; an ordered capture's chain of successive views starts the consensus (not in the paper)
    capture_order: str = "auto"
    seed: int = 0  # Louvain, spring layout, RANSAC and the spanning trees

    def __post_init__(self):
        if self.score_scale not in SCORE_SCALES:
            raise ConfigError(f"score_scale must be one of {SCORE_SCALES}, got {self.score_scale!r}")
        for name in ("conf_threshold", "louvain_resolution", "spring_k", "separation_threshold", "ransac_threshold"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):  # NaN fails every comparison
                raise ConfigError(f"{name} must be finite and > 0, got {getattr(self, name)}")
        if self.transfer_threshold is not None and self.transfer_threshold <= 0:
            raise ConfigError(f"transfer_threshold must be > 0 or None, got {self.transfer_threshold}")
        if self.loop_tolerance_deg is not None and not (math.isfinite(self.loop_tolerance_deg)
                                                         and 0 < self.loop_tolerance_deg < 180):
            raise ConfigError(f"loop_tolerance_deg must be in (0, 180) degrees or None, got {self.loop_tolerance_deg}")
        if self.capture_order not in CAPTURE_ORDER_MODES:
            raise ConfigError(f"capture_order must be one of {CAPTURE_ORDER_MODES}, got {self.capture_order!r}")
        if self.loop_trees < 1:
            raise ConfigError(f"loop_trees must be >= 1, got {self.loop_trees}")
        if self.min_matches < 8:
            raise ConfigError(f"min_matches must be >= 8 (the eight-point minimum), got {self.min_matches}")


# ----------------------------------------------------------------------------- 1. verification


@dataclass
class PairCheck:
    """Geometric verification of one pair (matches in the scene's order for that pair).

    Attributes:
        ransac, cheirality, in_image, inlier: (M_p,) bool, each stage's survivors
            (every mask implies the one before it).
        cam_j_from_cam_i: (4, 4) relative pose with a unit translation, NaN if none.
    """

    ransac: np.ndarray
    cheirality: np.ndarray
    in_image: np.ndarray
    inlier: np.ndarray
    cam_j_from_cam_i: np.ndarray


def _failed(n: int) -> PairCheck:
    z = np.zeros(n, bool)
    return PairCheck(z, z.copy(), z.copy(), z.copy(), np.full((4, 4), np.nan))


def verify_pair(scene: Scene, pair: int, intrinsics: np.ndarray, config: GVPConfig = GVPConfig()) -> PairCheck:
    """Geometric verification of pair ``pair`` (see the module docstring for the steps).

    Two relative-pose hypotheses are tried — ``K_j^T F K_i`` decomposed, and the
    five-point essential matrix on F's inliers — and the one under which more
    matches pass the pointmap transfer check is kept. Each fails on its own kind of
    pair (F on near-planar views, the calibrated fit where the pointmap focals are a
    few percent off), and the transfer check is GVP's own final criterion.

    Args:
        scene: the scene.
        pair: index into ``scene.pair_index``.
        intrinsics: (N, 3, 3) intrinsics of every view from its pointmap
            (:func:`~gmsfm_lite.pointmaps.intrinsics_from_scene`).
        config: thresholds.
    """
    i, j = (int(v) for v in scene.pair_index[pair])
    rows = scene.match_rows(pair)
    ka, kb = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
    n = len(ka)
    if n < config.min_matches or not np.isfinite(intrinsics[[i, j]]).all():
        return _failed(n)
    xa, xb = scene.kp_xy[ka], scene.kp_xy[kb]
    fit = two_view.fundamental_ransac(xa, xb, config.ransac_threshold, config.ransac_confidence,
                                      config.ransac_max_iters, config.seed)
    if fit is None:
        return _failed(n)
    F, ransac = fit
    if ransac.sum() < 8:
        return _failed(n)
    Ki, Kj = intrinsics[i], intrinsics[j]
    na, nb = two_view.normalised_coordinates(xa, Ki), two_view.normalised_coordinates(xb, Kj)
    idx = np.flatnonzero(ransac)
    hypotheses = [Kj.T @ F @ Ki]
    sub = idx[:: max(1, len(idx) // 200)]  # a few hundred F-inliers pin E down
    tol = 4.0 * config.ransac_threshold / float(np.sqrt(Ki[0, 0] * Kj[0, 0]))  # focals are a few % off
    try:
        E, _ = cv2.findEssentialMat(na[sub], nb[sub], np.eye(3), cv2.USAC_MAGSAC, config.ransac_confidence, tol, 1000)
        if E is not None and E.shape == (3, 3):
            hypotheses.append(E)
    except cv2.error:
        pass
    geometry = (xa, xb, na, nb, scene.kp_pts3d[ka], scene.kp_pts3d[kb], Ki, Kj,
                scene.image_sizes[i], scene.image_sizes[j])
    best = None
    for E in hypotheses:
        check = _check_pose(E, ransac, idx, geometry, config)
        if check is not None and (best is None or check.inlier.sum() > best.inlier.sum()):
            best = check
    return best if best is not None else _failed(n)


def _check_pose(E, ransac, idx, geometry, config) -> PairCheck | None:
    """Cheirality and the pointmap transfer check under the pose decomposed from ``E``."""
    xa, xb, na, nb, pa, pb, Ki, Kj, size_i, size_j = geometry
    n = len(xa)
    pose = two_view.pose_from_essential(E, na[idx], nb[idx])
    if pose is None:
        return None
    R, t, front = pose
    cheirality = np.zeros(n, bool)
    cheirality[idx] = front
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    nothing = np.zeros(n, bool)
    if cheirality.sum() < 5:
        return PairCheck(ransac, cheirality, nothing, nothing.copy(), T)

    # Triangulate the surviving inliers to learn each pointmap's scale for this pose.
    X_i = two_view.triangulate(R, t, na[cheirality], nb[cheirality])
    z_i, z_j = X_i[:, 2], (X_i @ R.T + t)[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio_i = z_i / pa[cheirality, 2]
        ratio_j = z_j / pb[cheirality, 2]
    ratio_i, ratio_j = ratio_i[np.isfinite(ratio_i) & (ratio_i > 0)], ratio_j[np.isfinite(ratio_j) & (ratio_j > 0)]
    if len(ratio_i) < 5 or len(ratio_j) < 5:
        return PairCheck(ransac, cheirality, nothing, nothing.copy(), T)
    s_i, s_j = np.median(ratio_i), np.median(ratio_j)

    transfer = pointmap_transfer(pa, pb, xa, xb, T, s_i, s_j, Ki, Kj, size_i, size_j, config.transfer_threshold)
    in_image = cheirality & transfer.in_image
    return PairCheck(ransac, cheirality, in_image, in_image & transfer.near, T)


@dataclass
class Transfer:
    """The pointmap transfer check of one pair's matches (:func:`pointmap_transfer`).

    Attributes:
        uv_i, uv_j: (M, 2) view j's pointmap projected into camera i, and view i's into camera j.
        in_image: (M,) both transferred points in front of their camera and inside its image.
        near: (M,) both within the threshold of their match's pixel.
    """

    uv_i: np.ndarray
    uv_j: np.ndarray
    in_image: np.ndarray
    near: np.ndarray


def pointmap_transfer(points_i: np.ndarray, points_j: np.ndarray, x_i: np.ndarray, x_j: np.ndarray,
                      cam_j_from_cam_i: np.ndarray, s_i: float, s_j: float, K_i: np.ndarray, K_j: np.ndarray,
                      size_i, size_j, threshold: float | None = 0.05) -> Transfer:
    """GVP's last check: does each view's pointmap, moved into the other camera, land on its match?

    With ``cam_j_from_cam_i = [R | t]``, view i's pointmap scaled by ``s_i`` goes to camera j as
    ``s_i R P_i + t`` and view j's to camera i as ``R^T (s_j P_j − t)``; each is projected there.

    Args:
        points_i, points_j: (M, 3) the two pointmaps at the matched keypoints (each in its camera).
        x_i, x_j: (M, 2) the matched pixels.
        cam_j_from_cam_i: (4, 4) relative pose (unit translation).
        s_i, s_j: each pointmap's scale for that pose.
        K_i, K_j: (3, 3) intrinsics; size_i, size_j: (W, H).
        threshold: the largest transfer distance, as a fraction of the image diagonal (None: no limit).

    Returns:
        the transferred pixels and the two masks (:class:`Transfer`); a match passes when both hold.
    """
    R, t = cam_j_from_cam_i[:3, :3], cam_j_from_cam_i[:3, 3]
    Y_j, Y_i = (s_i * points_i) @ R.T + t, (s_j * points_j - t) @ R
    uv_j, ok_j = two_view.project(K_j, Y_j, size_j)  # behind the camera: NaN, and not in the image
    uv_i, ok_i = two_view.project(K_i, Y_i, size_i)
    near = np.ones(len(x_i), bool)
    if threshold is not None:
        tol_j, tol_i = threshold * float(np.hypot(*size_j)), threshold * float(np.hypot(*size_i))
        with np.errstate(invalid="ignore"):
            near = (np.linalg.norm(uv_j - x_j, axis=1) < tol_j) & (np.linalg.norm(uv_i - x_i, axis=1) < tol_i)
    return Transfer(uv_i, uv_j, ok_i & ok_j, near)


@dataclass
class Verification:
    """Verification of every pair of a scene.

    Attributes:
        focals: (N,) pointmap focal of each view.
        intrinsics: (N, 3, 3) pointmap intrinsics of each view.
        inlier: (M,) bool over all the scene's matches.
        raw_conf: (P,) summed confidence of all matches (MASt3R's own pair score).
        inlier_conf: (P,) summed confidence of the inliers (the edge weight candidate).
        n_matches, n_ransac, n_cheirality, n_in_image, n_inliers: (P,) counts per stage.
        cam_j_from_cam_i: (P, 4, 4) relative poses (unit translation; NaN where none).
        seconds: wall time.
    """

    focals: np.ndarray
    intrinsics: np.ndarray
    inlier: np.ndarray
    raw_conf: np.ndarray
    inlier_conf: np.ndarray
    n_matches: np.ndarray
    n_ransac: np.ndarray
    n_cheirality: np.ndarray
    n_in_image: np.ndarray
    n_inliers: np.ndarray
    cam_j_from_cam_i: np.ndarray
    seconds: float = 0.0


def verify_pairs(scene: Scene, config: GVPConfig = GVPConfig(), progress: bool = False,
                 threads: int | None = None) -> Verification:
    """:func:`verify_pair` for every pair of the scene.

    Pairs are verified on ``threads`` threads (:func:`~gmsfm_lite.parallel.map_in_threads`;
    default: the cores this process may use). Every pair seeds its own RANSAC, so the result is
    the same for any number of threads.
    """
    t0 = time.perf_counter()
    intrinsics = intrinsics_from_scene(scene)
    p_count = scene.n_pairs
    inlier = np.zeros(scene.n_matches, bool)
    counts = {k: np.zeros(p_count, np.int64) for k in ("n_ransac", "n_cheirality", "n_in_image", "n_inliers")}
    poses = np.full((p_count, 4, 4), np.nan)

    def verify(p):
        return verify_pair(scene, p, intrinsics, config)

    checks = map_in_threads(verify, range(p_count), threads)
    for p, check in enumerate(tqdm(checks, total=p_count, desc="GVP: verifying pairs", disable=not progress,
                                   leave=False)):
        inlier[scene.match_rows(p)] = check.inlier
        counts["n_ransac"][p] = check.ransac.sum()
        counts["n_cheirality"][p] = check.cheirality.sum()
        counts["n_in_image"][p] = check.in_image.sum()
        counts["n_inliers"][p] = check.inlier.sum()
        poses[p] = check.cam_j_from_cam_i
    pair_of = scene.match_pair()
    inlier_conf = sum_per_pair(pair_of, scene.match_conf * inlier, p_count)  # the weight GVP thresholds
    return Verification(focals=intrinsics[:, 0, 0], intrinsics=intrinsics, inlier=inlier, raw_conf=scene.confidence_per_pair(), inlier_conf=inlier_conf,
                        n_matches=scene.matches_per_pair(), cam_j_from_cam_i=poses,
                        seconds=time.perf_counter() - t0, **counts)


# ----------------------------------------------------------------------------- 2.-5. graph


def scene_graph(n_views: int, pair_index: np.ndarray, weights: np.ndarray, threshold: float) -> nx.Graph:
    """Graph over all ``n_views`` views with an edge (attribute ``weight``) where ``weights > threshold``."""
    graph = nx.Graph()
    graph.add_nodes_from(range(n_views))
    for p in np.flatnonzero(np.asarray(weights) > threshold):
        i, j = pair_index[p]
        graph.add_edge(int(i), int(j), weight=float(weights[p]), pair=int(p))
    return graph


def communities_of(graph: nx.Graph, resolution: float = 1.0, seed: int = 0) -> list[list[int]]:
    """Louvain communities (weighted), each sorted, ordered by their smallest view."""
    found = nx.community.louvain_communities(graph, weight="weight", resolution=resolution, seed=seed)
    return sorted((sorted(int(v) for v in c) for c in found), key=lambda c: c[0])


def spring_iterations(n_views: int) -> int:
    """Fruchterman–Reingold iterations for a graph of ``n_views`` nodes: ``max(50, 2 n_views - 50)``.

    networkx's 50 (what the paper's graphs of a few dozen views get, and unchanged up to 50
    views) cools a larger layout before it has spread out: each node travels a bounded distance
    per iteration while the rested layout keeps growing with the views. Measured on a 176-view
    street with 16 planted views (docs/scaling.md): the planted community's Eq. 3 score was 0.44
    after 50 iterations, 2.4-6.2 after 300 (layout seeds 0-2), the other communities' at most 1.04."""
    return max(50, 2 * int(n_views) - 50)


def spring_positions(graph: nx.Graph, k: float = 0.8, seed: int = 0) -> np.ndarray:
    """Spring-layout positions (N, 2) of the nodes 0..N-1 (edge weights attract), after
    :func:`spring_iterations` iterations."""
    pos = nx.spring_layout(graph, k=k, seed=seed, weight="weight",
                           iterations=spring_iterations(graph.number_of_nodes()))
    return np.array([pos[v] for v in range(graph.number_of_nodes())], dtype=np.float64).reshape(-1, 2)


def layout_scale(graph: nx.Graph, positions: np.ndarray, score_scale: str = "edge") -> float:
    """``Scale`` of Eq. 3: median edge length in the layout ("edge"), or its bounding-box diagonal."""
    if score_scale not in SCORE_SCALES:
        raise ConfigError(f"score_scale must be one of {SCORE_SCALES}, got {score_scale!r}")
    if score_scale == "edge" and graph.number_of_edges():
        lengths = [np.linalg.norm(positions[u] - positions[v]) for u, v in graph.edges]
        scale = float(np.median(lengths))
    else:
        scale = float(np.linalg.norm(positions.max(0) - positions.min(0))) if len(positions) else 0.0
    return max(scale, 1e-12)


def separation_scores(positions: np.ndarray, communities: list[list[int]], scale: float) -> np.ndarray:
    """Eq. 3 for each community: ``min_{u∈C, v∉C} ‖p_u − p_v‖ / scale / ln(1 + |C|)``.

    Args:
        positions: (N, 2) layout positions of every view.
        communities: lists of view indices (a partition of the views in the layout).
        scale: ``Scale`` (see :func:`layout_scale`).

    Returns:
        (C,) scores; a community with no view outside it scores 0.
    """
    positions = np.asarray(positions, dtype=np.float64)
    members = np.zeros(len(positions), dtype=np.int64)
    for c, views in enumerate(communities):
        members[views] = c
    out = np.zeros(len(communities))
    for c, views in enumerate(communities):
        others = np.flatnonzero(members != c)
        if len(others) == 0:
            continue
        gap = np.linalg.norm(positions[views][:, None, :] - positions[others][None, :, :], axis=-1).min()
        out[c] = gap / scale / np.log(1 + len(views))
    return out


# ----------------------------------------------------------------------------- result


@dataclass
class GVPResult:
    """Everything GVP computed, for the pipeline and for the notebooks.

    Attributes:
        config: the settings used.
        verification: per-pair verification.
        graph: the scene graph (all views as nodes; edges with ``weight`` and ``pair``).
        edge_pairs: (P,) bool, pair is an edge of the graph.
        loop_residual_deg: (P,) each edge between kept views: how far its verified rotation is off
            the consensus of the graph's loops (:func:`~gmsfm_lite.loops.loop_consensus`); NaN elsewhere.
        loop_breaking: (P,) bool, edges off it by more than ``config.loop_tolerance_deg``.
        capture_chain: (P,) bool, the edges between views taken one after the other, where the views'
            order was taken as the capture's (:func:`~gmsfm_lite.loops.capture_chain`); all False otherwise.
        loop_refuted: (P,) bool, the loop-breaking edges that Eq. 1 without them refutes in 3D
            (:func:`gmsfm_lite.folds.refuted_edges`; set by the pipeline, None until then): left out
            of :meth:`correspondences`.
        fold_cut: (P,) bool, the bridge the run's Eq. 1 stacked views across (:func:`gmsfm_lite.folds.fold_bridge`;
            set by the pipeline after Eq. 1, None until then): left out of :meth:`correspondences` too.
        communities: Louvain communities (sorted lists of views).
        community_of: (N,) community index of every view.
        positions: (N, 2) spring-layout positions.
        scale: ``Scale`` of Eq. 3.
        scores: (C,) separation scores.
        pruned_communities: indices of the removed communities.
        kept, pruned: (N,) bool.
        fallback: what :func:`gvp` did because no pair passed the threshold, or None.
    """

    config: GVPConfig
    verification: Verification
    graph: nx.Graph
    edge_pairs: np.ndarray
    communities: list[list[int]]
    community_of: np.ndarray
    positions: np.ndarray
    scale: float
    scores: np.ndarray
    pruned_communities: list[int]
    kept: np.ndarray
    pruned: np.ndarray
    loop_residual_deg: np.ndarray
    loop_breaking: np.ndarray
    capture_chain: np.ndarray
    seconds: dict = field(default_factory=dict)
    fallback: str | None = None
    loop_refuted: np.ndarray | None = None
    fold_cut: np.ndarray | None = None

    def correspondences(self, scene: Scene, without_loop_breaking: bool = False) -> Correspondences:
        """The matches the optimisers use after GVP: inliers of graph edges between kept views, without
        the ``loop_refuted`` and ``fold_cut`` edges (``without_loop_breaking``: without every edge that breaks
        the loops, as :func:`~gmsfm_lite.folds.refuted_edges` aligns to test them)."""
        none = np.zeros_like(self.edge_pairs)
        edges = self.edge_pairs & ~(self.loop_breaking if without_loop_breaking
                                    else self.loop_refuted if self.loop_refuted is not None else none)
        edges &= ~(self.fold_cut if self.fold_cut is not None else none)
        return Correspondences.from_scene(scene, pair_mask=edges, match_mask=self.verification.inlier,
                                          views=np.flatnonzero(self.kept))

    def kept_communities(self) -> list[list[int]]:
        """The communities that were not pruned (MSO's Local groups)."""
        return [self.communities[k] for k in self.kept_community_ids()]

    def kept_community_ids(self) -> list[int]:
        """The indices in ``communities`` of :meth:`kept_communities` (e.g. to colour them as Fig. 4 does)."""
        return [k for k in range(len(self.communities)) if k not in self.pruned_communities]

    def why_pruned(self, scene: Scene) -> list[dict]:
        """For each pruned community: its views, its Eq. 3 score, and how it hangs on the kept views.

        ``edges_to_kept`` counts graph edges between the community and the kept views;
        ``best_sum_to_kept`` is the largest verified confidence sum of any pair between them
        (0 if no such pair has matches). A community with no edge to the kept views is cut
        off by the threshold itself: foreign views look like that, and so do views of the
        scene across a gap in the coverage, which no edge can join either.
        """
        i, j = scene.pair_index.T
        out = []
        for c in self.pruned_communities:
            inside = np.zeros(scene.n_views, bool)
            inside[self.communities[c]] = True
            between = (inside[i] & self.kept[j]) | (inside[j] & self.kept[i])
            out.append({"views": [int(v) for v in self.communities[c]], "score": float(self.scores[c]),
                        "edges_to_kept": int((between & self.edge_pairs).sum()),
                        "best_sum_to_kept": float(self.verification.inlier_conf[between].max(initial=0.0))})
        return out


def prune(graph: nx.Graph, communities: list[list[int]], scores: np.ndarray, threshold: float) -> list[int]:
    """Indices of the communities with score > threshold — never all of them.

    If every community would go, the largest (most views, then most internal edge
    weight) is kept.
    """
    pruned = [c for c, s in enumerate(scores) if s > threshold]
    if len(pruned) == len(communities) and communities:
        def size(c):
            sub = graph.subgraph(communities[c])
            return (len(communities[c]), sub.size(weight="weight"))
        keep = max(range(len(communities)), key=size)
        pruned.remove(keep)
    return pruned


def graph_analysis(n_views: int, pair_index: np.ndarray, weights: np.ndarray, config: GVPConfig):
    """Steps 2–5 on given edge weights: graph, communities, layout, Eq. 3, pruning.

    Returns ``(graph, communities, community_of, positions, scale, scores, pruned_communities)``.
    Used by :func:`gvp` with verified weights and by MSO without GVP on raw weights.
    """
    graph = scene_graph(n_views, pair_index, weights, config.conf_threshold)
    communities = communities_of(graph, config.louvain_resolution, config.seed)
    community_of = np.zeros(n_views, dtype=np.int64)
    for c, views in enumerate(communities):
        community_of[views] = c
    positions = spring_positions(graph, config.spring_k, config.seed)
    scale = layout_scale(graph, positions, config.score_scale)
    scores = separation_scores(positions, communities, scale)
    pruned_communities = prune(graph, communities, scores, config.separation_threshold)
    return graph, communities, community_of, positions, scale, scores, pruned_communities


def gvp_from_verification(scene: Scene, verification: Verification, config: GVPConfig = GVPConfig()) -> GVPResult:
    """GVP's steps 2-6 (graph, Louvain, layout, Eq. 3, pruning, loop check) on an existing pair verification.

    The verification does not depend on the graph's knobs, so a notebook can move
    the thresholds and re-run this in milliseconds. A threshold that leaves no edge
    is allowed here (every view is then its own community); :func:`gvp` refuses it.
    """
    t0 = time.perf_counter()
    graph, communities, community_of, positions, scale, scores, pruned_c = graph_analysis(
        scene.n_views, scene.pair_index, verification.inlier_conf, config)
    pruned = np.zeros(scene.n_views, bool)
    for c in pruned_c:
        pruned[communities[c]] = True
    edge_pairs = np.zeros(scene.n_pairs, bool)
    edge_pairs[[d["pair"] for _, _, d in graph.edges(data=True)]] = True
    t_graph = time.perf_counter() - t0
    t0 = time.perf_counter()
    residual, breaking, chain = loop_check(scene, verification, edge_pairs & ~pruned[scene.pair_index].any(1),
                                           config, np.flatnonzero(~pruned))
    return GVPResult(config=config, verification=verification, graph=graph, edge_pairs=edge_pairs,
                     communities=communities, community_of=community_of, positions=positions, scale=scale,
                     scores=scores, pruned_communities=pruned_c, kept=~pruned, pruned=pruned,
                     loop_residual_deg=residual, loop_breaking=breaking, capture_chain=chain,
                     seconds={"verification": verification.seconds, "graph": t_graph,
                              "loops": time.perf_counter() - t0})


def loop_check(scene: Scene, verification: Verification, edges: np.ndarray, config: GVPConfig,
               views: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop consistency of the ``edges`` (P,) bool among ``views`` (default all; :mod:`gmsfm_lite.loops`):
    ``(residual_deg (P,), breaking (P,) bool, chain (P,) bool)``, NaN and False off the edges; nothing
    breaks when ``config.loop_tolerance_deg`` is None. ``chain``: the edges of an ordered capture's
    successive views, which start the consensus (``config.capture_order``)."""
    residual = np.full(scene.n_pairs, np.nan)
    breaking = np.zeros(scene.n_pairs, bool)
    chain = np.zeros(scene.n_pairs, bool)
    e = np.flatnonzero(edges & np.isfinite(verification.cam_j_from_cam_i).all((1, 2)))  # an edge has a pose; be sure
    if config.loop_tolerance_deg is None or len(e) == 0:
        return residual, breaking, chain
    chain[e] = capture_chain(scene.n_views, scene.pair_index[e], views, config.capture_order)
    _, residual[e] = loop_consensus(scene.n_views, scene.pair_index[e], verification.cam_j_from_cam_i[e, :3, :3],
                                    verification.inlier_conf[e], config.loop_tolerance_deg, config.loop_trees,
                                    config.seed, chain[e])
    breaking[e] = residual[e] > config.loop_tolerance_deg
    return residual, breaking, chain


def fallback_threshold(pair_sums: np.ndarray, threshold: float) -> float:
    """The edge threshold when no pair sums above ``threshold``: halved until the strongest pair is an edge.

    Halving keeps the threshold a simple fraction of the paper's (1/2, 1/4, ...), so that the
    pairs that become edges are the strongest few, not every pair with a verified match.
    Raises :class:`ReconstructionError` when no pair has a verified match at all.
    """
    best = float(np.max(pair_sums, initial=0.0))
    if best <= 0:
        raise ReconstructionError("GVP: not a single geometrically verified match in any pair: the views share "
                                  "nothing the front end could match; check the images or the front end")
    while not best > threshold:
        threshold /= 2
    return threshold


def no_edge_reason(verification: Verification, config: GVPConfig) -> str:
    """Why no pair of a verification can be an edge at any threshold (every verified sum is 0), in words.

    Names the stage that stopped the matches: too few matches to verify a pair, each
    step of the verification (RANSAC, cheirality, image bounds, the pointmap transfer
    check), or verified matches whose confidences are all 0.
    """
    n_verified = int(verification.n_inliers.sum())
    if n_verified:
        return (f"{n_verified} matches pass the geometric verification, but every one has confidence 0 "
                "(match_conf), so no pair's verified sum can make an edge; a front end must put its "
                "confidences on MASt3R's scale (docs/scene-format.md)")
    checked = verification.n_matches >= config.min_matches
    if not checked.any():
        return (f"no pair has the {config.min_matches} matches GVP needs to verify it (the most: "
                f"{int(verification.n_matches.max(initial=0))}): the views share too little for the front end "
                "to match")
    return (f"not a single geometrically verified match in any pair: of the {int(checked.sum())} pairs with at "
            f"least {config.min_matches} matches ({int(verification.n_matches[checked].sum())} matches), "
            f"F-RANSAC kept {int(verification.n_ransac.sum())}, {int(verification.n_cheirality.sum())} lie in front "
            f"of both cameras, {int(verification.n_in_image.sum())} inside both images, 0 pass the pointmap transfer "
            "check: the views share nothing the front end could match, or its pointmaps disagree with its matches")


def gvp(scene: Scene, config: GVPConfig = GVPConfig(), progress: bool = False) -> GVPResult:
    """Graph-based View Pruning of a scene (verification, graph, Louvain, layout, Eq. 3, loop check).

    No dead end: when no pair's verified sum exceeds ``conf_threshold``, the threshold
    is lowered (:func:`fallback_threshold`), a :class:`GmsfmWarning` says so, and the
    result's ``fallback`` names it (``report.json`` repeats it).
    """
    verification = verify_pairs(scene, config, progress)
    fallback = None
    if not (verification.inlier_conf > 0).any():
        raise ReconstructionError(f"GVP: {no_edge_reason(verification, config)}")
    if not (verification.inlier_conf > config.conf_threshold).any():
        lowered = fallback_threshold(verification.inlier_conf, config.conf_threshold)
        fallback = (f"no pair's verified matches sum to more than {config.conf_threshold:g} (best: "
                    f"{verification.inlier_conf.max():.0f}); GVP used the threshold {lowered:g} instead "
                    "(halved until the strongest pair is an edge)")
        warnings.warn(f"GVP: {fallback}", GmsfmWarning, stacklevel=2)
        config = replace(config, conf_threshold=lowered)
    result = gvp_from_verification(scene, verification, config)
    result.fallback = fallback
    return result


def random_groups(sizes: list[int], views: np.ndarray, pair_index: np.ndarray, pair_conf: np.ndarray,
                  seed: int = 0) -> list[list[int]]:
    """The ablation's "Random" view selection.

    For each group size in turn: a random anchor among the views not yet grouped,
    then the remaining views with the highest summed match confidence to it, until
    the group has that size. Groups therefore match the communities in number and
    size, but ignore the graph's structure.

    Args:
        sizes: group sizes (e.g. the community sizes).
        views: the views to group (sum of sizes must equal their number).
        pair_index: (P, 2) the scene's pairs; pair_conf: (P,) their summed confidence.
        seed: random seed.
    """
    views = [int(v) for v in views]
    if sum(sizes) != len(views):
        raise ConfigError(f"group sizes sum to {sum(sizes)} but there are {len(views)} views")
    conf = {}
    for (i, j), c in zip(pair_index.tolist(), np.asarray(pair_conf, dtype=float)):
        conf[(i, j)] = conf[(j, i)] = c
    rng = np.random.default_rng(seed)
    remaining = list(views)
    groups = []
    for size in sizes:
        anchor = remaining[int(rng.integers(len(remaining)))]
        others = sorted((v for v in remaining if v != anchor), key=lambda v: (-conf.get((anchor, v), 0.0), v))
        group = sorted([anchor] + others[: size - 1])
        groups.append(group)
        remaining = [v for v in remaining if v not in group]
    return groups
