"""Which pairs of views get matched: the pair graph, chosen before any matching.

MASt3R-SfM matches the pairs of a *pair graph* (its ``scene_graph`` option), and the
paper's experiments use every pair. Matching every pair costs the square of the number
of views in time and memory; past a few dozen views a graph that grows linearly is
what makes a reconstruction fit. This module names the choices and builds them:

* ``complete`` — every pair ``i < j``: ``N (N - 1) / 2`` pairs (the paper's setting).
* ``swin-W`` — a sliding window over the capture order: each view with the next ``W``
  (``swin-W-cyclic``: the window wraps round, for a capture that closes a loop).
  ``N W`` pairs at most; right only when the views were taken in order.
* ``retrieval-K`` — each view with its ``K`` most similar views by a global image
  descriptor (:func:`retrieval_pairs`), plus **keyframes**: about ``sqrt(N)`` views
  picked far apart by farthest-point sampling, paired with each other and each view
  with its most similar keyframe, so that the graph is connected whatever the
  descriptor says. ``N (K + 1) + N / 2`` pairs at most.

This is not GVP's *scene graph* (:mod:`gmsfm_lite.gvp`): that one is built *after*
matching, from the pairs that pass verification. A sparse pair graph leaves GVP fewer
non-overlapping pairs to prune, but a retrieval edge between look-alike views is matched
and verified like any other.

Only numpy here, so the command line can check a ``--pairs`` value without loading torch.
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

import numpy as np

from .errors import ConfigError

#: above this many views the front ends default to ``retrieval-DEFAULT_RETRIEVAL_K`` instead of
#: ``complete``: at 30 views the complete graph has 435 pairs, retrieval about 220 (docs/scaling.md)
RETRIEVAL_ABOVE = 30
DEFAULT_RETRIEVAL_K = 10
#: the same where most views have a camera of their own and no focal (the classical front end cannot
#: estimate one): Eq. 2 then recovers a focal per view from its pairs, and on templeRing's 47 views,
#: each cropped and resized (``benchmarks/multi_camera.py``), retrieval-10 left five focals 10-18 % off
#: and retrieval-20 two 5-7 % off: AUC@5 39.4 and 76.2 against 85.8 with every pair (LM; docs/real-images.md)
RETRIEVAL_ABOVE_UNKNOWN_FOCALS = 60

_SPEC = re.compile(r"^(complete|swin-(?P<w>[0-9]+)(?P<cyc>-cyclic)?|retrieval-(?P<k>[0-9]+))$")


class PairGraph(NamedTuple):
    """A parsed pair-graph choice: ``kind`` in {"complete", "swin", "retrieval"} and its size
    (``W`` of a window, ``K`` neighbours of retrieval; 0 for complete)."""

    kind: str
    size: int = 0
    cyclic: bool = False

    def __str__(self) -> str:
        if self.kind == "complete":
            return "complete"
        if self.kind == "swin":
            return f"swin-{self.size}" + ("-cyclic" if self.cyclic else "")
        return f"retrieval-{self.size}"


def parse_pair_graph(spec: str) -> PairGraph:
    """``"complete"``, ``"swin-W"``, ``"swin-W-cyclic"`` or ``"retrieval-K"`` (W, K >= 1) as a :class:`PairGraph`."""
    m = _SPEC.match(str(spec).strip())
    if m is None or int(m["w"] or m["k"] or 1) < 1:
        raise ConfigError(f"pair graph {spec!r} is not one of 'complete', 'swin-W', 'swin-W-cyclic', "
                          f"'retrieval-K' (W, K whole numbers >= 1, e.g. 'retrieval-10')")
    if m["w"] is not None:
        graph = PairGraph("swin", int(m["w"]), bool(m["cyc"]))
    elif m["k"] is not None:
        graph = PairGraph("retrieval", int(m["k"]))
    else:
        graph = PairGraph("complete")
    return graph


def default_pair_graph(n_views: int, unknown_focals: bool = False) -> str:
    """``complete`` up to :data:`RETRIEVAL_ABOVE` views, ``retrieval-10`` above.

    ``unknown_focals``: most views' focals are left to Eq. 2 (a camera of their own, no EXIF focal);
    then ``complete`` up to :data:`RETRIEVAL_ABOVE_UNKNOWN_FOCALS` views.
    """
    limit = RETRIEVAL_ABOVE_UNKNOWN_FOCALS if unknown_focals else RETRIEVAL_ABOVE
    return "complete" if n_views <= limit else f"retrieval-{DEFAULT_RETRIEVAL_K}"


def _as_pairs(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(P, 2) int64, each pair once as ``(min, max)``, sorted, no self-pairs."""
    a, b = np.minimum(i, j), np.maximum(i, j)
    keep = a != b
    pairs = np.stack([a[keep], b[keep]], 1).astype(np.int64).reshape(-1, 2)
    return np.unique(pairs, axis=0) if len(pairs) else pairs


def complete_pairs(n_views: int) -> np.ndarray:
    """Every pair ``i < j`` of ``n_views`` views: (N (N - 1) / 2, 2) int64."""
    i, j = np.triu_indices(int(n_views), k=1)
    return np.stack([i, j], 1).astype(np.int64)


def sliding_window_pairs(n_views: int, window: int, cyclic: bool = False) -> np.ndarray:
    """Each view with the next ``window`` views of the capture order, (P, 2) int64.

    ``cyclic`` wraps the window round the end (a capture that closes a loop)."""
    n = int(n_views)
    window = max(0, min(int(window), n - 1))  # a wider window adds no pair (and would not fit in memory)
    i = np.repeat(np.arange(n), window)
    j = i + np.tile(np.arange(1, window + 1), n)
    if cyclic:
        j %= n
    else:
        keep = j < n
        i, j = i[keep], j[keep]
    return _as_pairs(i, j)


def descriptor_similarity(descriptors: np.ndarray) -> np.ndarray:
    """Cosine similarity of global descriptors (N, D) → (N, N), the diagonal set to -inf."""
    d = np.asarray(descriptors, np.float64)
    if d.ndim != 2 or len(d) == 0:
        raise ConfigError(f"global descriptors must be an (N, D) array with N >= 1, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ConfigError("global descriptors contain NaN or inf")
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    unit = d / np.where(norm > 0, norm, 1.0)
    sim = unit @ unit.T
    np.fill_diagonal(sim, -np.inf)
    return sim


def keyframes(similarity: np.ndarray, n_keyframes: int) -> np.ndarray:
    """Farthest-point sampling on the similarity (N, N): ``n_keyframes`` view indices, far apart.

    The first is the view most similar to all others (the most central); each next one is
    the view least similar to the keyframes chosen so far. Ties go to the lower index, so
    the result depends on the similarities only."""
    n = len(similarity)
    s = np.where(np.isfinite(similarity), similarity, np.nan)
    chosen = [int(np.nanargmax(np.nansum(s, axis=1)))] if n else []
    closest = s[chosen[0]].copy() if n else np.zeros(0)
    while len(chosen) < min(n_keyframes, n):
        closest[chosen] = np.inf
        nxt = int(np.argmin(np.where(np.isnan(closest), np.inf, closest)))
        chosen.append(nxt)
        closest = np.fmax(closest, s[nxt])
    return np.array(sorted(chosen), np.int64)


def retrieval_pairs(descriptors: np.ndarray, k: int, n_keyframes: int | None = None) -> np.ndarray:
    """Each view with its ``k`` most similar views, plus keyframes (module docstring): (P, 2) int64.

    Args:
        descriptors: (N, D) one global descriptor per view; compared by cosine similarity.
        k: neighbours per view (a pair chosen by both views counts once).
        n_keyframes: keyframes paired with each other and with every view's most similar
            one; ``None``: ``ceil(sqrt(N))``, so their pairs grow like N.
    """
    sim = descriptor_similarity(descriptors)
    n = len(sim)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    k = min(int(k), n - 1)
    # the k largest per row; a stable sort on -sim gives ties to the lower index
    nearest = np.argsort(-sim, axis=1, kind="stable")[:, :k]
    i = [np.repeat(np.arange(n), k)]
    j = [nearest.ravel()]
    n_key = math.ceil(math.sqrt(n)) if n_keyframes is None else int(n_keyframes)
    key = keyframes(sim, max(1, min(n_key, n)))
    ki, kj = np.triu_indices(len(key), k=1)
    i.append(key[ki])
    j.append(key[kj])
    to_key = key[np.argmax(sim[:, key], axis=1)]  # a keyframe's own entry is -inf: it joins another keyframe
    i.append(np.arange(n))
    j.append(to_key)
    return _as_pairs(np.concatenate(i), np.concatenate(j))


def select_pairs(spec: str | PairGraph, n_views: int, descriptors: np.ndarray | None = None,
                 capture_order: np.ndarray | None = None) -> np.ndarray:
    """The pairs a pair graph chooses among ``n_views`` views: (P, 2) int64, ``i < j``, sorted.

    Args:
        spec: ``"complete"``, ``"swin-W"``, ``"swin-W-cyclic"`` or ``"retrieval-K"``.
        descriptors: (N, D) global descriptors, needed by ``retrieval``.
        capture_order: (N,) the view taken k-th is ``capture_order[k]``; the window runs over
            it (default: the views' own order).
    """
    graph = spec if isinstance(spec, PairGraph) else parse_pair_graph(spec)
    n = int(n_views)
    if graph.kind == "complete":
        return complete_pairs(n)
    if graph.kind == "swin":
        pairs = sliding_window_pairs(n, graph.size, graph.cyclic)
        if capture_order is not None:
            order = np.asarray(capture_order, np.int64)
            if sorted(order.tolist()) != list(range(n)):
                raise ConfigError(f"capture_order must be a permutation of the {n} views")
            pairs = _as_pairs(order[pairs[:, 0]], order[pairs[:, 1]])
        return pairs
    if descriptors is None:
        raise ConfigError(f"pair graph '{graph}' needs one global descriptor per view")
    if len(descriptors) != n:
        raise ConfigError(f"pair graph '{graph}': {len(descriptors)} descriptors for {n} views")
    return retrieval_pairs(descriptors, graph.size)
