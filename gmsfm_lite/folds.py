"""Folds: repeated structure that put two views in one place (a check after Eq. 1).

Under repeated structure (doppelgängers: two facades that look alike), pairs of views that do not
overlap get confident, geometrically consistent matches. GVP's verification keeps them, and Eq. 1 then
folds one copy onto the other (docs/real-images.md, "Repeated structure"). The fold cannot be seen
in any one pair, but it leaves a trace in the reconstruction: views that it **stacks** — puts in
the same place, looking at the same surface from the same direction — while few of their matches
agree with that. Views that truly see one surface from nearly one viewpoint are the easiest pairs a
matcher gets; when they have nothing in common, the reconstruction is wrong about where one of them is.

For each matched pair ``(i, j)``, on the poses and pointmap scales of Eq. 1:

* **overlap**: of ``samples`` keypoints of view i (a fixed draw), the share whose pointmap point,
  moved into camera j, lands on the surface j sees (:func:`~gmsfm_lite.two_view.on_surface`: inside
  its image within ``radius``, a share of the diagonal, of one of j's keypoints at that keypoint's
  depth, ``|log|`` of the depth ratio below ``depth_tolerance``) — the smaller of both directions;
* **viewing angle**: the median, over those points, of the angle between the rays from the two
  camera centres (the larger of both directions);
* **support**: the summed confidence of the pair's matches (all of them, verified or not) that land
  on their partner under the placement: a pointmap point moved into the other camera (GVP's
  :func:`~gmsfm_lite.gvp.pointmap_transfer`) within ``radius`` of its match, one way or the other;
* the pair is **stacked** when the overlap exceeds ``min_overlap``, the viewing angle is below
  ``max_angle_deg`` and the support is below ``max_support``.

Why each part (measured in docs/real-images.md, "Seeing the fold"):

* the angle: views far apart round an object see one surface with no match at all, as any matcher
  past a large change of viewpoint (the orbit scenes: 49.5° and more; stacked pairs of folded
  courtyards: 1.9-15.3°);
* every match, not GVP's verified ones: two photos from one spot (templeRing's views 1 and 30) have
  hundreds of matches but no baseline, so verification keeps none, yet they agree with the placement;
* one way or the other: a view whose pointmap assumes a focal 60 % off (photos from many cameras,
  before Eq. 2) fails its half of the transfer;
* a support of 250, a quarter of GVP's edge threshold ("no match to speak of"), not the threshold
  itself: the emulator's clean close pairs have 1,218 or more, but templeRing's multi-camera set,
  reconstructed right, has close pairs of 560 and 956 (images a few hundred pixels wide).

**Edges the loops and Eq. 1 refute** (:func:`refuted_edges`, before the run's Eq. 1): where GVP's
loop check found edges that break the graph's loops (:mod:`gmsfm_lite.loops`), Eq. 1 is run without
them, and an edge whose two views that placement puts so that they share almost no surface (overlap
below ``min_shared``) is refuted twice, by the rotations round its loops and by the 3D, and left out
of the run. A single doppelgänger edge among true ones is such an edge (the consensus is the truth:
the run recovers); under a fold the refuted edges are its hinges (the consensus is the fold: the
run folds cleanly, and this check sees it: the emulator's doppelgänger courtyards, 4 of 6 folds
named with the hinges, 6 of 6 without). An edge whose views still overlap there is kept: on photos
from many cameras the pointmaps' focals bias every rotation alike, and the loops contradict a true
edge that the 3D confirms (docs/real-images.md, "Which edges the run leaves out").

**A fold hung on a bridge** (:func:`fold_bridge`, after the run's Eq. 1): where views are stacked
and exactly one *bridge* of the graph — an edge on no loop — has the two views of every stacked pair
on its two sides, that edge alone relates each stacked pair's views. Nothing else in the graph says
where one side lies against the other, no loop can refute it, and the placement it gives stacks
them: the run cuts it (``GVPResult.fold_cut``, a warning) and keeps the side Eq. 1 anchors in, as
an incremental SfM would make two models of a graph in two pieces. Where several bridges separate
them all (a chain), the check cannot say at which the placement goes wrong, and nothing is cut.

Otherwise the stacked pairs are a **check, not a fix**: they are named and warned of; which of the
verified pairs made the fold, they do not say (the fold is the majority of the edge weight there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import networkx as nx
import numpy as np

from . import two_view
from .alignment import AlignmentConfig, global_alignment
from .errors import ConfigError
from .gvp import GVPResult, pointmap_transfer
from .pointmaps import intrinsics_from_scene
from .scene import Scene


@dataclass(frozen=True)
class FoldCheckConfig:
    """The thresholds of :func:`stacked_pairs` (module docstring)."""

    min_overlap: float = 0.5
    max_angle_deg: float = 20.0
    max_support: float = 250.0  # a quarter of GVP's edge threshold: no match to speak of
    samples: int = 200
    radius: float = 0.02
    depth_tolerance: float = 0.1
    min_shared: float = 0.1  # a loop-breaking edge whose views share less, placed without it, is refuted
    seed: int = 0

    def __post_init__(self):
        for name in ("min_overlap", "max_angle_deg", "max_support", "radius", "depth_tolerance", "min_shared"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"FoldCheckConfig.{name} must be finite and > 0, got {value}")
        if self.min_overlap > 1:
            raise ConfigError(f"FoldCheckConfig.min_overlap is a share, at most 1, got {self.min_overlap}")
        if self.samples < 1:
            raise ConfigError(f"FoldCheckConfig.samples must be >= 1, got {self.samples}")


class StackedPair(NamedTuple):
    """Two views a reconstruction stacks: ``overlap`` (share), ``angle_deg`` and ``support`` (module docstring)."""

    view_a: int
    view_b: int
    overlap: float
    angle_deg: float
    support: float


def pair_overlaps(scene: Scene, world_from_cam: np.ndarray, scale: np.ndarray, placed: np.ndarray,
                  config: FoldCheckConfig = FoldCheckConfig(), intrinsics: np.ndarray | None = None,
                  pairs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overlap, viewing angle and support of every pair of the scene (``pair_index`` order), as placed.

    Args:
        scene: pointmaps, keypoints, pairs.
        world_from_cam: (N, 4, 4) camera poses; scale: (N,) world units per pointmap unit
            (:class:`~gmsfm_lite.alignment.AlignmentResult`); placed: (N,) bool, views with a pose.
        config: samples, radius, depth tolerance.
        intrinsics: (N, 3, 3) the pointmaps' intrinsics, where already computed (GVP's verification
            holds them); None: :func:`~gmsfm_lite.pointmaps.intrinsics_from_scene`.
        pairs: (P,) bool, the pairs to measure; None: every pair.

    Returns ``(overlap (P,), angle_deg (P,), support (P,))``; pairs not measured or with a view not placed
    get 0, 180, 0,
    and the support is computed only where the overlap is above 0 (elsewhere 0).
    """
    from scipy.spatial import cKDTree

    K = intrinsics_from_scene(scene) if intrinsics is None else intrinsics
    rng = np.random.default_rng(config.seed)
    surface, sample = {}, {}
    for v in np.flatnonzero(placed):
        rows = np.arange(scene.n_keypoints)[scene.keypoint_rows(v)]
        rows = rows[scene.kp_pts3d[rows, 2] > 0]
        if len(rows) == 0:
            continue
        surface[v] = (cKDTree(scene.kp_xy[rows]), scale[v] * scene.kp_pts3d[rows, 2])
        pick = rows if len(rows) <= config.samples else np.sort(rng.choice(rows, config.samples, replace=False))
        T = world_from_cam[v]
        sample[v] = (scale[v] * scene.kp_pts3d[pick]) @ T[:3, :3].T + T[:3, 3]

    def one_way(i, j):
        """(share of i's samples on j's surface, median viewing angle there)."""
        cam_from_world = np.linalg.inv(world_from_cam[j])
        X = sample[i]
        keypoints, depth = surface[j]
        on = two_view.on_surface(X @ cam_from_world[:3, :3].T + cam_from_world[:3, 3], K[j], scene.image_sizes[j],
                                 keypoints, depth, config.radius * float(np.hypot(*scene.image_sizes[j])),
                                 config.depth_tolerance)
        if not on.any():
            return 0.0, 180.0
        P = X[on]
        a, b = world_from_cam[i][:3, 3] - P, world_from_cam[j][:3, 3] - P
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        return float(on.sum()) / len(X), float(np.degrees(np.arccos(np.clip(np.median(cos), -1.0, 1.0))))

    def support_of(p, i, j):
        """Summed confidence of pair p's matches that land on their partner under the placement."""
        rows = scene.match_rows(p)
        ka, kb = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
        check = pointmap_transfer(scene.kp_pts3d[ka], scene.kp_pts3d[kb], scene.kp_xy[ka], scene.kp_xy[kb],
                                  np.linalg.inv(world_from_cam[j]) @ world_from_cam[i], scale[i], scale[j], K[i], K[j],
                                  scene.image_sizes[i], scene.image_sizes[j], None)
        tol_i, tol_j = (config.radius * float(np.hypot(*scene.image_sizes[v])) for v in (i, j))
        with np.errstate(invalid="ignore"):  # behind a camera: NaN, not near
            landed = (np.linalg.norm(check.uv_j - scene.kp_xy[kb], axis=1) < tol_j) | \
                     (np.linalg.norm(check.uv_i - scene.kp_xy[ka], axis=1) < tol_i)
        return float(scene.match_conf[rows][landed].sum())

    overlap = np.zeros(scene.n_pairs)
    angle = np.full(scene.n_pairs, 180.0)
    support = np.zeros(scene.n_pairs)
    for p, (i, j) in enumerate(scene.pair_index.tolist()):
        if i in sample and j in sample and (pairs is None or pairs[p]):
            (o_ij, a_ij), (o_ji, a_ji) = one_way(i, j), one_way(j, i)
            overlap[p], angle[p] = min(o_ij, o_ji), max(a_ij, a_ji)
            if overlap[p] > 0:
                support[p] = support_of(p, i, j)
    return overlap, angle, support


def stacked_pairs(scene: Scene, world_from_cam: np.ndarray, scale: np.ndarray, placed: np.ndarray,
                  config: FoldCheckConfig = FoldCheckConfig(), intrinsics: np.ndarray | None = None) -> list[StackedPair]:
    """The pairs a reconstruction stacks without the matches to show for it (module docstring), most
    overlapping first.

    Arguments as :func:`pair_overlaps`.
    """
    overlap, angle, support = pair_overlaps(scene, world_from_cam, scale, placed, config, intrinsics)
    hit = np.flatnonzero((overlap > config.min_overlap) & (angle < config.max_angle_deg)
                         & (support < config.max_support))
    hit = hit[np.argsort(-overlap[hit], kind="stable")]
    return [StackedPair(int(scene.pair_index[p, 0]), int(scene.pair_index[p, 1]), float(overlap[p]),
                        float(angle[p]), float(support[p])) for p in hit]


def refuted_edges(scene: Scene, gvp_result: GVPResult, alignment_config: AlignmentConfig = AlignmentConfig(),
                  config: FoldCheckConfig = FoldCheckConfig(), device=None, progress: bool = False) -> np.ndarray:
    """(P,) bool: the edges that break the graph's loops and that Eq. 1 without them refutes (module docstring).

    Eq. 1 (``alignment_config``) on GVP's edges without the loop-breaking ones; an edge is refuted where
    both its views are placed and their overlap (:func:`pair_overlaps`) is below ``config.min_shared``.
    All False, and no Eq. 1, where no edge breaks the loops.
    """
    refuted = np.zeros(scene.n_pairs, bool)
    if not gvp_result.loop_breaking.any():
        return refuted
    placement = global_alignment(scene, gvp_result.correspondences(scene, without_loop_breaking=True),
                                 alignment_config, device=device, progress=progress)
    placed = placement.aligned & gvp_result.kept
    overlap, _, _ = pair_overlaps(scene, placement.world_from_cam, placement.scale, placed, config,
                                  gvp_result.verification.intrinsics, pairs=gvp_result.loop_breaking)
    both = placed[scene.pair_index].all(1)  # a view it could not place says nothing about its edges
    return gvp_result.loop_breaking & both & (overlap < config.min_shared)


def fold_bridge(scene: Scene, pairs: np.ndarray, stacked: list[StackedPair]) -> int | None:
    """The pair index of the one bridge that every stacked pair straddles (module docstring), or None.

    Args:
        pairs: (E,) int64, the pairs whose matches made the placement (the graph's edges).
        stacked: :func:`stacked_pairs` of that placement.

    None when nothing is stacked, and when no bridge, or more than one, has every stacked pair's two
    views on its two sides.
    """
    if not stacked:
        return None
    graph = nx.Graph()
    graph.add_edges_from(map(tuple, scene.pair_index[np.asarray(pairs, dtype=np.int64)].tolist()))
    straddled = []
    for u, v in nx.bridges(graph):
        graph.remove_edge(u, v)
        side = nx.node_connected_component(graph, u)
        graph.add_edge(u, v)
        if all((s.view_a in side) != (s.view_b in side) for s in stacked):
            straddled.append((min(u, v), max(u, v)))
    return scene.pair_lookup()[straddled[0]] if len(straddled) == 1 else None


def fold_cut_warning(scene: Scene, pair: int, n_stacked: int) -> str:
    """One line naming the bridge the run cut (:func:`fold_bridge`) and why."""
    i, j = scene.pair_index[pair]
    return (f"GVP: edge {scene.view_names[i]}-{scene.view_names[j]} cut: Eq. 1 stacked {n_stacked} pair(s) of views "
            "that share no matches across it, and it is the only edge between their two sides (no loop can check "
            "it); the run keeps one side (repeated structure: docs/real-images.md, 'Repeated structure')")


def left_out_warning(scene: Scene, gvp_result: GVPResult) -> str | None:
    """One line naming the edges the run leaves out (:func:`refuted_edges`, ``gvp_result.loop_refuted``);
    None if none."""
    out = np.flatnonzero(gvp_result.loop_refuted)
    if len(out) == 0:
        return None
    out = out[np.argsort(-gvp_result.loop_residual_deg[out], kind="stable")]
    names = ", ".join(f"{scene.view_names[i]}-{scene.view_names[j]} ({gvp_result.loop_residual_deg[p]:.0f} deg)"
                      for p, (i, j) in zip(out[:3], scene.pair_index[out[:3]]))
    more = f" and {len(out) - 3} more" if len(out) > 3 else ""
    return (f"GVP: {len(out)} verified edge(s) left out of the optimisation: {names}{more}. Each turns its views "
            f"against the rest of the graph's loops by more than {gvp_result.config.loop_tolerance_deg:g} deg, and "
            "Eq. 1 without them places the two views so that they share no surface (repeated structure or a wrong "
            "pair: docs/real-images.md, 'Repeated structure')")


def fold_warning(scene: Scene, stacked: list[StackedPair], limit: float = FoldCheckConfig.max_support,
                 n_left_out: int = 0) -> str | None:
    """One line for the user when a reconstruction stacks views (None when it does not); ``limit``: the
    check's ``max_support``; ``n_left_out``: the edges the run left out (:func:`refuted_edges`)."""
    if not stacked:
        return None
    s = stacked[0]
    more = f" and {len(stacked) - 1} more pair(s)" if len(stacked) > 1 else ""
    which = "the reconstruction" + (f" (without the {n_left_out} edge(s) that the graph's loops and Eq. 1 refute)"
                                    if n_left_out else "")
    return (f"{which} puts views {scene.view_names[s.view_a]} and {scene.view_names[s.view_b]}{more} "
            f"in one place, looking at one surface ({100 * s.overlap:.0f} % overlap, {s.angle_deg:.0f} deg apart), "
            f"yet few of their matches agree with that (support {s.support:.0f}, below {limit:g}): repeated "
            "structure may have folded the scene (docs/real-images.md, 'Repeated structure')")
