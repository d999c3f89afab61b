"""Loop consistency: the verified edges whose relative rotation the graph's loops contradict.

Round any cycle of the scene graph the verified relative rotations ``R_j R_i^T`` must compose
to the identity. A **consensus** gives every view one rotation so that as much edge weight as
possible agrees with it: each of ``trees`` random maximum spanning trees (each edge's weight times
a uniform draw) fixes the view rotations by chaining its edges, the tree whose rotations explain
the largest summed weight (edges within ``tolerance_deg``) wins, and robust rotation averaging
from it spreads each loop's drift over its edges (:func:`robust_rotation_averaging`). An edge off that
consensus by more than ``tolerance_deg`` **breaks its loops** (GVP's step 6,
:func:`gmsfm_lite.gvp.loop_check`).

In an **ordered capture** (photos taken walking along, their order the file names') the consensus
starts instead from the chain of successive views (:func:`capture_chain`, which also decides whether
the order is a capture's) and is averaged over the edges that agree with it. The walk says which
views are neighbours; the random trees only say which edges weigh most, and a copy's edges can
outweigh the true ones that hold the views seeing it (below).

Why 45°: verification gets some rotations wrong by tens of degrees (near-planar pairs: the 88-view
street has an edge 32° off the truth, the consensus puts it at 28.2°), while repeated structure
turns views by the turn between the copies: the emulator's doppelgänger edges, and the true
edges a fold contradicts, are half a turn off; four alike walls of a courtyard would be a
quarter turn off, and 45° is half of that (docs/real-images.md, "Which edges the run leaves out").

Why the loops alone never remove an edge (Eq. 1 must refute it too, :func:`gmsfm_lite.folds.refuted_edges`):

* where every rotation is wrong the same way, the loops add the errors up. On templeRing's
  multi-camera set the pointmaps' focals, before Eq. 2, bias the verified rotations alike; round
  the ring that adds up to one true edge 163° off the consensus (19° off the truth). Leaving it
  out of the optimisation cost AUC@5 85.8 → 68.4; Eq. 1 without it still places its two views on
  one surface, so it stays (docs/real-images.md, "Which edges the run leaves out");
* where wrong edges outnumber the true ones they contradict, the consensus is the wrong one.
  Repeated structure is that case: a fold contradicts only the few true edges at its hinges, the
  truth every doppelgänger edge, so the edges that break the loops are the hinges. Leaving them out
  does not undo the fold, but makes it clean, and the fold check after Eq. 1 sees it.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.sparse.linalg import spsolve

from .errors import ConfigError
from .geometry import nearest_rotation, rotation_angle_deg


def edge_rotation_residuals(pairs: np.ndarray, R_j_from_i: np.ndarray, R_cam_from_world: np.ndarray) -> np.ndarray:
    """Angle (°) between each edge's relative rotation and the one the view rotations imply.

    Args:
        pairs: (E, 2) view indices ``(i, j)``; R_j_from_i: (E, 3, 3) the edges' ``R_j R_i^T``;
        R_cam_from_world: (N, 3, 3) view rotations.

    Returns (E,) degrees in [0, 180].
    """
    implied = R_cam_from_world[pairs[:, 1]] @ np.transpose(R_cam_from_world[pairs[:, 0]], (0, 2, 1))
    return rotation_angle_deg(np.transpose(R_j_from_i, (0, 2, 1)) @ implied)


def tree_rotations(n_views: int, pairs: np.ndarray, R_j_from_i: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """View rotations (N, 3, 3) chained along the maximum spanning tree of the edges under ``keys`` (E,) > 0.

    Each connected component starts from the identity at its lowest view; views on no edge keep it.
    """
    R = np.tile(np.eye(3), (n_views, 1, 1))
    # a spanning tree depends only on the order of the weights: the minimum of 1/key is the maximum of key
    graph = coo_matrix((1.0 / keys, (pairs[:, 0], pairs[:, 1])), shape=(n_views, n_views)).tocsr()
    tree = minimum_spanning_tree(graph)
    tree = (tree + tree.T).tocsr()
    edge_of = {(int(i), int(j)): e for e, (i, j) in enumerate(pairs.tolist())}
    _, component = connected_components(tree, directed=False)
    for c in np.unique(component):
        root = int(np.flatnonzero(component == c)[0])
        order, parent = breadth_first_order(tree, root, directed=False)
        for b in order[1:]:
            a = int(parent[b])
            e = edge_of.get((a, int(b)))
            R[b] = R_j_from_i[e] @ R[a] if e is not None else R_j_from_i[edge_of[(int(b), a)]].T @ R[a]
    return R


CAPTURE_ORDER_MODES = ("auto", "yes", "no")


def capture_chain(n_views: int, pairs: np.ndarray, views: np.ndarray | None = None, mode: str = "auto") -> np.ndarray:
    """(E,) bool: the edges ``pairs`` (E, 2) between views taken one after the other, if the views'
    order looks like the order they were taken in; all False otherwise.

    ``views`` (default all) are the views in play, in their order (the file names' order, for
    photos); each with the next is a *successive pair*. The order looks like a capture's when at
    least half of the successive pairs are edges, and at least twice as often as pairs at random
    (the edges' share of all pairs): photos taken walking along overlap their neighbours in time,
    while views in an arbitrary order share an edge with their index neighbour only as often as
    with any view (6–32 % of the time on the emulator's shuffled scenes, docs/gvp.md). ``mode`` "yes" takes the order as the
    capture's without asking, "no" never does.
    """
    if mode not in CAPTURE_ORDER_MODES:
        raise ConfigError(f"the capture order mode must be one of {CAPTURE_ORDER_MODES}, got {mode!r}")
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    views = np.arange(n_views) if views is None else np.asarray(views, np.int64)
    chain = np.zeros(len(pairs), bool)
    if mode == "no" or len(views) < 3 or len(pairs) == 0:
        return chain
    step = np.full(n_views, -1)
    step[views] = np.arange(len(views))
    a, b = step[pairs.min(1)], step[pairs.max(1)]
    successive = (a >= 0) & (b == a + 1)
    share = successive.sum() / (len(views) - 1)
    density = len(pairs) / (len(views) * (len(views) - 1) / 2)
    if mode == "yes" or (share >= 0.5 and share >= 2 * density):
        chain = successive
    return chain


def loop_consensus(n_views: int, pairs: np.ndarray, R_j_from_i: np.ndarray, weights: np.ndarray,
                   tolerance_deg: float = 45.0, trees: int = 300, seed: int = 0,
                   chain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The view rotations that most edge weight agrees with, and each edge's residual against them.

    Args:
        n_views: N; pairs: (E, 2) the edges; R_j_from_i: (E, 3, 3) their verified relative rotations;
        weights: (E,) > 0 (GVP's summed inlier confidences); tolerance_deg: an edge agrees within it;
        trees: random spanning trees tried; seed: their draw.
        chain: (E,) bool, the edges between views taken one after the other (:func:`capture_chain`).
            Where any is set, the consensus starts instead from the spanning tree that takes every
            chain edge first: in an ordered capture the walk itself says which views are
            neighbours, and that outvotes any weight of edges between look-alike places far apart
            in time, which the random trees follow once they outweigh the true ones.

    Returns ``(R_cam_from_world (N, 3, 3), residual_deg (E,))``. Deterministic in ``seed``.
    """
    if not (np.isfinite(tolerance_deg) and 0 < tolerance_deg < 180):
        raise ConfigError(f"the loop tolerance must be in (0, 180) degrees, got {tolerance_deg}")
    if trees < 1:
        raise ConfigError(f"the loop consensus needs at least 1 spanning tree, got {trees}")
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    weights = np.asarray(weights, np.float64)
    R_j_from_i = np.asarray(R_j_from_i, np.float64)
    if R_j_from_i.shape != (len(pairs), 3, 3) or weights.shape != (len(pairs),):
        raise ConfigError(f"the loop consensus needs one 3x3 rotation and one weight per edge: {len(pairs)} edges, "
                          f"rotations {R_j_from_i.shape}, weights {weights.shape}")
    if not (np.isfinite(R_j_from_i).all() and np.isfinite(weights).all() and (weights > 0).all()):
        raise ConfigError("the loop consensus needs finite rotations and finite weights > 0 on every edge")
    if chain is not None and np.shape(chain) != (len(pairs),):
        raise ConfigError(f"the loop consensus needs one chain flag per edge: {len(pairs)} edges, chain {np.shape(chain)}")
    if len(pairs) == 0:
        return np.tile(np.eye(3), (n_views, 1, 1)), np.zeros(0)
    n_components = connected_components(
        coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_views, n_views)), directed=False)[0]
    if len(pairs) == n_views - n_components:  # a forest: no loop, every edge is a tree edge
        R = tree_rotations(n_views, pairs, R_j_from_i, weights)
        return R, edge_rotation_residuals(pairs, R_j_from_i, R)
    chain = np.zeros(len(pairs), bool) if chain is None else np.asarray(chain, bool)
    if chain.any():
        # keys above every weight: the tree holds the chain wherever it can, then the strongest edges
        start = tree_rotations(n_views, pairs, R_j_from_i, weights + chain * (2 * weights.max()))
        # averaged over the edges that agree with the walk only: a segment that sees nothing but a copy
        # hangs on two true edges and on many wrong ones, and even down-weighted those pull it over
        agree = edge_rotation_residuals(pairs, R_j_from_i, start) < tolerance_deg
        R = robust_rotation_averaging(n_views, pairs[agree], R_j_from_i[agree], weights[agree], start,
                                      scale_deg=tolerance_deg / 2)
        return R, edge_rotation_residuals(pairs, R_j_from_i, R)
    rng = np.random.default_rng(seed)
    best, best_score = None, -1.0
    for _ in range(trees):
        R = tree_rotations(n_views, pairs, R_j_from_i, weights * rng.uniform(0.05, 1.0, len(weights)))
        score = float(weights[edge_rotation_residuals(pairs, R_j_from_i, R) < tolerance_deg].sum())
        if score > best_score:
            best, best_score = R, score
    R = robust_rotation_averaging(n_views, pairs, R_j_from_i, weights, best, scale_deg=tolerance_deg / 2)
    return R, edge_rotation_residuals(pairs, R_j_from_i, R)


def robust_rotation_averaging(n_views: int, pairs: np.ndarray, R_j_from_i: np.ndarray, weights: np.ndarray,
                              R_start: np.ndarray, scale_deg: float = 15.0, rounds: int = 10) -> np.ndarray:
    """View rotations (N, 3, 3) that spread each loop's drift over its edges, from ``R_start``.

    A tree leaves all of a long loop's drift on the one edge that closes it. Here every edge
    pulls: chordal averaging (least squares on ``||R_j - R_ji R_i||_F``, the lowest view of each
    connected component held at its start) re-weighted ``rounds`` times by the Cauchy weight
    ``1 / (1 + (r / scale_deg)^2)`` of each edge's residual ``r``, so that an edge half a turn off
    pulls with 1/65 of its weight at the 22.5° :func:`loop_consensus` uses. Each solution is projected
    onto the rotations (:func:`~gmsfm_lite.geometry.nearest_rotation`).
    """
    n_edges = len(pairs)
    _, component = connected_components(
        coo_matrix((np.ones(n_edges), (pairs[:, 0], pairs[:, 1])), shape=(n_views, n_views)), directed=False)
    fixed = np.zeros(n_views, bool)
    fixed[[int(np.flatnonzero(component == c)[0]) for c in np.unique(component)]] = True
    free = np.flatnonzero(~fixed)
    column = np.full(n_views, -1)
    column[free] = np.arange(len(free))
    eye = np.eye(3)
    R = np.array(R_start, float)
    for _ in range(rounds):
        residual = edge_rotation_residuals(pairs, R_j_from_i, R)
        sw = np.sqrt(weights / (1.0 + (residual / scale_deg) ** 2))
        # one 3-row block per edge: sqrt(w) (X_j - M X_i) = 0, X the stacked 3x3 view blocks
        rows, cols, vals = [], [], []
        rhs = np.zeros((3 * n_edges, 3))
        for side, block in ((1, np.broadcast_to(eye, R_j_from_i.shape)), (0, -R_j_from_i)):
            v = pairs[:, side]
            scaled = block * sw[:, None, None]
            on = ~fixed[v]
            e_idx, a, b = np.nonzero(np.broadcast_to(on[:, None, None], scaled.shape))
            rows.append(3 * e_idx + a)
            cols.append(3 * column[v[e_idx]] + b)
            vals.append(scaled[e_idx, a, b])
            held = np.flatnonzero(~on)
            rhs[(3 * held[:, None] + np.arange(3)).ravel()] -= (scaled[held] @ R[v[held]]).reshape(-1, 3)
        A = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(3 * n_edges, 3 * len(free))).tocsr()
        R[free] = nearest_rotation(spsolve((A.T @ A).tocsc(), A.T @ rhs).reshape(len(free), 3, 3))
    return R
