"""The teaching figures: one function per figure, each returning a matplotlib Figure.

Conventions every function here follows (and new ones should too):

* **No global state.** Figures are built with :func:`make_figure`, i.e.
  ``matplotlib.figure.Figure`` objects that pyplot does not track: nothing has to be
  closed, nothing is shown behind the caller's back, and a widget callback that
  draws a new figure on every call does not leak memory. In a notebook a returned
  Figure displays when it is a cell's last value (``%matplotlib inline``).
* **Sizes are explicit**: every function takes ``figsize`` (inches at 100 dpi), so
  stored notebook outputs and PNGs do not change with matplotlib's defaults.
* **Composable**: a function that draws one panel takes ``ax=None``; given an axes
  it draws there and returns that axes' figure, so several panels can share one
  figure (``fig, axes = make_figure((12, 5), ncols=2)``).
* **Deterministic**: where a figure subsamples (points, match lines, arrows) it
  takes ``seed``.
* **Plotting only**: computations (aligning to the ground truth, running an
  optimiser) happen in the caller; the few helpers below only reshape data for a plot
  (:func:`pair_kinds`, :func:`reprojection_residuals_in_view`).

Artists carry a ``gid`` (e.g. ``"cameras"``, ``"outlier-cameras"``, ``"matches"``)
so tests and students can find them: ``[c for c in ax.collections if c.get_gid() == "cameras"]``.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .geometry import camera_centers, project_points

#: Colours used across the series (colour-blind friendly, Okabe–Ito).
COLORS = {
    "scene": "#0072B2",  # blue: scene views, estimates
    "outlier": "#D55E00",  # vermillion: planted outlier views
    "truth": "#000000",  # black: ground truth
    "true": "#009E73",  # green: correct matches
    "wrong": "#E69F00",  # orange: wrong matches of overlapping pairs
    "hallucinated": "#CC79A7",  # purple: matches of non-overlapping pairs
    "points": "#999999",  # grey: 3D points, keypoints
    "threshold": "#D55E00",
}

#: Pair kinds of :func:`pair_kinds`, in the order figures list them.
PAIR_KINDS = ("overlap", "no overlap", "outlier-scene", "outlier-outlier")
PAIR_KIND_COLORS = {"overlap": COLORS["true"], "no overlap": COLORS["hallucinated"],
                    "outlier-scene": "#56B4E9", "outlier-outlier": COLORS["outlier"]}


# ----------------------------------------------------------------------------- helpers


def make_figure(figsize: tuple[float, float], nrows: int = 1, ncols: int = 1, dpi: float = 100, **subplot_kw):
    """A Figure pyplot does not track, with a grid of axes: ``(fig, ax)`` or ``(fig, axes array)``."""
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=True, subplot_kw=subplot_kw or None)
    return fig, axes


def _axes(ax, figsize):
    if ax is None:
        return make_figure(figsize)
    return ax.figure, ax


def _subsample(n: int, k: int | None, seed: int) -> np.ndarray:
    """Sorted indices of at most ``k`` of ``n`` items (all when ``k`` is None or >= n)."""
    if k is None or n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


def pair_kinds(scene, match_is_true: np.ndarray | None = None) -> np.ndarray:
    """(P,) label of every pair: ``"overlap"``, ``"no overlap"``, ``"outlier-scene"``, ``"outlier-outlier"``.

    Outlier labels come from ``scene.gt_outlier``. Among pairs of scene views, a pair
    is ``"overlap"`` when at least half its matches are true correspondences
    (``match_is_true``, from :class:`~gmsfm_lite.synthetic.SynthTruth`), else
    ``"no overlap"`` (its matches are mostly hallucinated). Without
    ``match_is_true`` every scene pair is ``"overlap"``.
    """
    p = scene.n_pairs
    out = np.zeros(scene.n_views, bool) if scene.gt_outlier is None else scene.gt_outlier
    oi, oj = out[scene.pair_index[:, 0]], out[scene.pair_index[:, 1]]
    kinds = np.full(p, "overlap", dtype=object)
    if match_is_true is not None:
        pair = scene.match_pair()
        true = np.bincount(pair, weights=np.asarray(match_is_true, float), minlength=p)
        kinds[true < 0.5 * np.maximum(scene.matches_per_pair(), 1)] = "no overlap"
    kinds[oi != oj] = "outlier-scene"
    kinds[oi & oj] = "outlier-outlier"
    return kinds.astype(str)


def reprojection_residuals_in_view(scene, corr, cam_from_world: np.ndarray, K: np.ndarray,
                                   world_points: np.ndarray, view: int):
    """The Eq. 2 residuals that land in ``view``: ``(observed (R, 2), projected (R, 2), rows (R,))``.

    For every match ``p`` of ``corr`` with one keypoint in ``view`` (pixel ``x_n``) and
    the other in view m, the projection ``π_n(X_m)`` of the other keypoint's world
    point. ``world_points`` is (K, 3) per scene keypoint (NaN where unknown, e.g.
    :meth:`BundleAdjuster.world_points`); ``rows`` are the indices into ``corr``.
    """
    rows_a = np.flatnonzero(corr.view_a == view)  # view is the first view of the pair
    rows_b = np.flatnonzero(corr.view_b == view)
    observed = np.concatenate([scene.kp_xy[corr.kp_a[rows_a]], scene.kp_xy[corr.kp_b[rows_b]]])
    X = np.concatenate([world_points[corr.kp_b[rows_a]], world_points[corr.kp_a[rows_b]]])
    rows = np.concatenate([rows_a, rows_b])
    ok = np.isfinite(X).all(1)
    projected, depth = project_points(K[view], cam_from_world[view], X[ok])
    front = depth > 0
    return observed[ok][front], projected[front], rows[ok][front]


# ----------------------------------------------------------------------------- cameras


def _frusta(cam_from_world: np.ndarray, axes: tuple[int, int], size: float, half_fov: float):
    """Top-view triangles (centre, left and right edge of the field of view), one per camera."""
    R = cam_from_world[:, :3, :3]
    c = camera_centers(cam_from_world)
    fwd, right = R[:, 2, :], R[:, 0, :]  # camera z and x axes in world coordinates
    left_ray = fwd - np.tan(half_fov) * right
    right_ray = fwd + np.tan(half_fov) * right
    a, b = axes
    tri = np.stack([c, c + size * left_ray, c + size * right_ray], 1)[:, :, [a, b]]
    return tri


def cameras_from_above(cam_from_world: np.ndarray, *, points: np.ndarray | None = None,
                       outlier: np.ndarray | None = None, labels: bool | Sequence[str] = True,
                       title: str | None = "cameras and points, seen from above", axes: tuple[int, int] = (0, 1),
                       frustum_size: float | None = None, half_fov_deg: float = 31.4, max_points: int = 4000,
                       seed: int = 0, ax=None, figsize: tuple[float, float] = (6.0, 6.0)) -> Figure:
    """Camera centres, viewing directions and points projected on a world plane (default x-y: "from above").

    Each camera is a dot with a small triangle showing its horizontal field of view
    (a camera tilted up to the sky has a short triangle: its view points out of the
    plane). Planted outliers (``outlier``) are drawn as crosses in the outlier colour.

    Args:
        cam_from_world: (N, 4, 4) poses; rows with NaN are skipped.
        points: (Q, 3) world points (drawn grey, at most ``max_points``).
        outlier: (N,) bool views to mark as outliers.
        labels: True for view indices, a list of N strings, or False.
        axes: which two world axes to plot.
        frustum_size: triangle length in world units (default 6 % of the camera spread).
        half_fov_deg: half the horizontal field of view (31.4° = 512 px at f = 420).
    """
    fig, ax = _axes(ax, figsize)
    T = np.asarray(cam_from_world, float)
    n = len(T)
    ok = np.isfinite(T).reshape(n, -1).all(1)
    outlier = np.zeros(n, bool) if outlier is None else np.asarray(outlier, bool)
    a, b = axes
    centres = np.full((n, 3), np.nan)
    centres[ok] = camera_centers(T[ok])
    if points is not None and len(points):
        P = np.asarray(points, float)
        P = P[np.isfinite(P).all(1)]
        P = P[_subsample(len(P), max_points, seed)]
        ax.scatter(P[:, a], P[:, b], s=1.5, c=COLORS["points"], alpha=0.5, linewidths=0, gid="points",
                   label=f"points ({len(P)} shown)", rasterized=True)
    spread = np.nanmax(centres[ok][:, [a, b]], 0) - np.nanmin(centres[ok][:, [a, b]], 0) if ok.any() else np.ones(2)
    size = frustum_size if frustum_size is not None else 0.06 * max(float(np.max(spread)), 1e-6)
    for mask, name, colour, marker, gid in ((ok & ~outlier, "scene views", COLORS["scene"], "o", "cameras"),
                                            (ok & outlier, "outlier views", COLORS["outlier"], "X", "outlier-cameras")):
        if not mask.any():
            continue
        tri = _frusta(T[mask], axes, size, np.radians(half_fov_deg))
        ax.add_collection(PolyCollection(tri, facecolors=colour, edgecolors=colour, alpha=0.25, gid=gid + "-frusta"))
        ax.scatter(centres[mask, a], centres[mask, b], s=40 if marker == "o" else 70, c=colour, marker=marker,
                   edgecolors="white", linewidths=0.6, zorder=3, gid=gid, label=f"{name} ({int(mask.sum())})")
    if labels is not False:
        text = [str(v) for v in range(n)] if labels is True else list(labels)
        for v in np.flatnonzero(ok):
            ax.annotate(text[v], centres[v, [a, b]], xytext=(4, 4), textcoords="offset points", fontsize=7,
                        color=COLORS["outlier"] if outlier[v] else COLORS["scene"])
    names = "xyz"
    ax.set_xlabel(f"world {names[a]}")
    ax.set_ylabel(f"world {names[b]}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper right", fontsize=8, markerscale=1.0)
    if title:
        ax.set_title(title)
    return fig


def cameras_against_truth(est_cam_from_world: np.ndarray, gt_cam_from_world: np.ndarray,
                          registered: np.ndarray | None = None, *, est_points: np.ndarray | None = None,
                          title: str | None = "estimate (aligned) against ground truth", axes: tuple[int, int] = (0, 1),
                          max_points: int = 3000, seed: int = 0, ax=None,
                          figsize: tuple[float, float] = (6.0, 6.0)) -> Figure:
    """Estimated cameras (already moved onto the ground truth's frame) next to the true ones, from above.

    True centres are hollow black circles, estimates filled dots with their viewing
    triangle, and a red segment joins each estimate to its truth (the position error).
    Align first: ``s, R, t = metrics.align_to_ground_truth(...)`` then
    ``metrics.transform_cameras(est, s, R, t)`` (and ``points @ (s * R).T + t``).
    """
    fig, ax = _axes(ax, figsize)
    est = np.asarray(est_cam_from_world, float)
    gt = np.asarray(gt_cam_from_world, float)
    n = len(est)
    reg = np.ones(n, bool) if registered is None else np.asarray(registered, bool)
    ok = reg & np.isfinite(est).reshape(n, -1).all(1) & np.isfinite(gt).reshape(n, -1).all(1)
    a, b = axes
    ce, cg = camera_centers(est[ok]), camera_centers(gt[ok])
    if est_points is not None and len(est_points):
        P = np.asarray(est_points, float)
        P = P[np.isfinite(P).all(1)]
        P = P[_subsample(len(P), max_points, seed)]
        ax.scatter(P[:, a], P[:, b], s=1.5, c=COLORS["points"], alpha=0.5, linewidths=0, gid="points",
                   label="estimated points", rasterized=True)
    spread = np.ptp(cg[:, [a, b]], 0) if len(cg) else np.ones(2)
    size = 0.06 * max(float(np.max(spread)), 1e-6)
    if ok.any():
        ax.add_collection(PolyCollection(_frusta(est[ok], axes, size, np.radians(31.4)), facecolors=COLORS["scene"],
                                         edgecolors=COLORS["scene"], alpha=0.25, gid="estimate-frusta"))
    ax.add_collection(LineCollection(np.stack([ce[:, [a, b]], cg[:, [a, b]]], 1), colors="red", linewidths=1.5,
                                     gid="position-errors", label="position error"))
    ax.scatter(cg[:, a], cg[:, b], s=70, facecolors="none", edgecolors=COLORS["truth"], linewidths=1.2,
               gid="true-cameras", label=f"ground truth ({len(cg)})", zorder=3)
    ax.scatter(ce[:, a], ce[:, b], s=25, c=COLORS["scene"], gid="cameras", label=f"estimate ({len(ce)})", zorder=4)
    names = "xyz"
    ax.set_xlabel(f"world {names[a]}")
    ax.set_ylabel(f"world {names[b]}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    return fig


# ----------------------------------------------------------------------------- matches


def match_lines(scene, pair, *, match_is_true: np.ndarray | None = None,
                match_is_hallucinated: np.ndarray | None = None, max_lines: int = 200, seed: int = 0,
                title: str | None = None, ax=None, figsize: tuple[float, float] = (11.0, 4.2)) -> Figure:
    """The matches of one pair drawn between its two image planes, side by side.

    The two images are empty frames (synthetic scenes have no pixels) with every
    keypoint as a grey dot; each drawn match is a line from its keypoint in view i
    (left) to its keypoint in view j (right). With the emulator's truth
    (:class:`~gmsfm_lite.synthetic.SynthTruth`) lines are coloured: true (green),
    wrong (orange), hallucinated (purple); the legend counts *all* matches of the pair,
    the figure shows at most ``max_lines`` of them.

    Args:
        pair: pair index p, or a view tuple ``(i, j)`` with ``i < j``.
        match_is_true, match_is_hallucinated: (M,) bool over all the scene's matches.
    """
    fig, ax = _axes(ax, figsize)
    if isinstance(pair, (tuple, list)):
        lookup = scene.pair_lookup()
        key = (int(min(pair)), int(max(pair)))
        if key not in lookup:
            raise KeyError(f"views {key} have no matches in this scene")
        pair = lookup[key]
    pair = int(pair)
    i, j = (int(v) for v in scene.pair_index[pair])
    rows = np.arange(scene.n_matches)[scene.match_rows(pair)]
    wi, hi = scene.image_sizes[i]
    wj, hj = scene.image_sizes[j]
    gap = 0.08 * wi
    dx = wi + gap
    for off, (w, h), v in ((0.0, (wi, hi), i), (dx, (wj, hj), j)):
        ax.add_patch(Rectangle((off - 0.5, -0.5), w, h, fill=False, edgecolor="black", linewidth=1.0))
        xy = scene.kp_xy[scene.keypoint_rows(v)]
        ax.scatter(xy[:, 0] + off, xy[:, 1], s=2, c=COLORS["points"], linewidths=0, gid="keypoints", rasterized=True)
        ax.text(off + w / 2, -12, f"view {v}", ha="center", va="bottom", fontsize=10)
    if match_is_true is not None:
        true = np.asarray(match_is_true, bool)[rows]
        hall = np.zeros(len(rows), bool) if match_is_hallucinated is None else np.asarray(match_is_hallucinated, bool)[rows]
        cat = np.where(true, "true", np.where(hall, "hallucinated", "wrong"))
    else:
        cat = np.full(len(rows), "match")
    show = _subsample(len(rows), max_lines, seed)
    a = scene.kp_xy[scene.match_kp[rows[show], 0]]
    b = scene.kp_xy[scene.match_kp[rows[show], 1]] + [dx, 0.0]
    colours = {"true": COLORS["true"], "wrong": COLORS["wrong"], "hallucinated": COLORS["hallucinated"],
               "match": COLORS["scene"]}
    ax.add_collection(LineCollection(np.stack([a, b], 1), colors=[colours[c] for c in cat[show]],
                                     linewidths=0.7, alpha=0.7, gid="matches"))
    ax.scatter(np.r_[a[:, 0], b[:, 0]], np.r_[a[:, 1], b[:, 1]], s=6,
               c=[colours[c] for c in np.r_[cat[show], cat[show]]], linewidths=0, gid="matched-keypoints")
    for name in ("true", "wrong", "hallucinated", "match"):
        count = int((cat == name).sum())
        if count:
            ax.plot([], [], color=colours[name], label=f"{name}: {count}")
    ax.set_xlim(-0.5 - 0.02 * wi, dx + wj + 0.02 * wj)
    ax.set_ylim(max(hi, hj) + 0.04 * hi, -0.12 * hi)  # image y points down
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    conf = float(scene.match_conf[rows].sum())
    ax.set_title(title or f"pair {pair}: views {i}-{j}, {len(rows)} matches "
                 f"(confidence sum {conf:.0f}; {len(show)} lines drawn)", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4, fontsize=8, frameon=False)
    return fig


def pair_confidence_matrix(scene, *, threshold: float = 1000.0, order: Sequence[int] | None = None,
                           title: str | None = None, ax=None, figsize: tuple[float, float] = (5.5, 5.0)) -> Figure:
    """Heat map of the per-pair sum of match confidences (N x N, log colour scale).

    Cells above ``threshold`` get a white dot; planted outlier views get red tick
    labels. ``order`` lists the views in the order of the rows (e.g. sorted along the
    orbit, so that neighbours sit next to the diagonal); tick labels stay view indices.
    """
    from matplotlib.colors import LogNorm

    fig, ax = _axes(ax, figsize)
    n = scene.n_views
    order = np.arange(n) if order is None else np.asarray(order, dtype=np.int64)
    if sorted(order.tolist()) != list(range(n)):
        raise ValueError(f"order must be a permutation of the {n} views")
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    sums = scene.confidence_per_pair()
    M = np.full((n, n), np.nan)
    i, j = rank[scene.pair_index[:, 0]], rank[scene.pair_index[:, 1]]
    M[i, j] = M[j, i] = sums
    positive = sums[sums > 0]
    norm = LogNorm(vmin=max(positive.min(), 1.0), vmax=positive.max()) if len(positive) else None
    im = ax.imshow(M, cmap="viridis", norm=norm, interpolation="nearest", gid="confidence-matrix")
    above = sums > threshold
    ax.scatter(np.r_[i[above], j[above]], np.r_[j[above], i[above]], s=8, c="white", edgecolors="black",
               linewidths=0.4, gid="above-threshold", label=f"sum > {threshold:g}")
    fig.colorbar(im, ax=ax, shrink=0.8, label="sum of match confidences")
    ax.set_xticks(range(n), [str(v) for v in order])
    ax.set_yticks(range(n), [str(v) for v in order])
    ax.tick_params(labelsize=6)
    if scene.gt_outlier is not None:
        for labels in (ax.get_xticklabels(), ax.get_yticklabels()):
            for r, lab in enumerate(labels):
                if scene.gt_outlier[order[r]]:
                    lab.set_color(COLORS["outlier"])
                    lab.set_fontweight("bold")
    ax.set_xlabel("view")
    ax.set_ylabel("view")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_title(title or "pair confidence sums (outlier views in red)", fontsize=10)
    return fig


def pair_confidence_histogram(scene, *, kinds: np.ndarray | None = None, threshold: float = 1000.0,
                              threshold_label: str | None = None, bins: int = 30, title: str | None = None, ax=None,
                              figsize: tuple[float, float] = (6.0, 4.0)) -> Figure:
    """Histogram of per-pair confidence sums (log x), stacked by pair kind, with the threshold drawn.

    Args:
        kinds: (P,) labels from :func:`pair_kinds` (default: all one kind).
        threshold: the vertical line (the paper's 1,000 by default).
    """
    fig, ax = _axes(ax, figsize)
    sums = np.maximum(scene.confidence_per_pair(), 1e-3)
    kinds = np.full(len(sums), "pairs") if kinds is None else np.asarray(kinds, str)
    lo, hi = np.log10(max(sums.min(), 1.0)), np.log10(max(sums.max(), threshold * 1.5))
    edges = np.logspace(lo, hi, bins + 1)
    order = [k for k in PAIR_KINDS if k in set(kinds)] + sorted(set(kinds) - set(PAIR_KINDS))
    data = [sums[kinds == k] for k in order]
    labels = [f"{k} ({int((kinds == k).sum())}, {int((sums[kinds == k] > threshold).sum())} above)" for k in order]
    colours = [PAIR_KIND_COLORS.get(k, COLORS["scene"]) for k in order]
    ax.hist(data, bins=edges, stacked=True, color=colours, label=labels, gid="histogram")
    ax.axvline(threshold, color=COLORS["threshold"], linestyle="--", linewidth=1.5, gid="threshold",
               label=threshold_label or f"threshold {threshold:g}")
    ax.set_xscale("log")
    ax.set_xlabel("sum of match confidences of a pair")
    ax.set_ylabel("number of pairs")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or f"{len(sums)} pairs: {int((sums > threshold).sum())} above the threshold", fontsize=10)
    return fig


# ----------------------------------------------------------------------------- optimisation


def robust_kernel_curves(gs: Sequence[float] = (1.5, 0.5), *, r_max: float = 3.0,
                         figsize: tuple[float, float] = (10.0, 3.8)) -> Figure:
    """MASt3R-SfM's robust kernel ``ρ_g(r) = (r + o)^g − o^g`` (left) and its pull ``ρ'(r)`` (right).

    Drawn with :func:`gmsfm_lite.optim.robust_kernel` (the function the optimisers use)
    for each ``g``, beside L1 (``r``) and L2 (``r²/2``). Every ``ρ_g`` has slope 1 at
    ``r = 0``, like L1. The pull ``ρ'(r)`` is how hard a residual of length r drags
    its parameters: constant for L1, growing like r for L2, like ``sqrt(r)`` for
    g = 1.5 and falling like ``1/sqrt(r)`` for g = 0.5 (far outliers pull less and less).
    """
    import torch

    from .optim import robust_kernel

    fig, (ax, ax2) = make_figure(figsize, ncols=2)
    r = np.linspace(0.0, r_max, 301)
    rt = torch.tensor(r, dtype=torch.float64, requires_grad=True)
    ax.plot(r, r, color="0.5", linestyle=":", label="L1: r", gid="L1")
    ax.plot(r, 0.5 * r**2, color="0.5", linestyle="--", label="L2: r²/2", gid="L2")
    ax2.plot(r, np.ones_like(r), color="0.5", linestyle=":", label="L1", gid="L1")
    ax2.plot(r, r, color="0.5", linestyle="--", label="L2", gid="L2")
    palette = [COLORS["scene"], COLORS["outlier"], COLORS["true"], COLORS["hallucinated"]]
    for k, g in enumerate(gs):
        y = robust_kernel(rt, g)
        (grad,) = torch.autograd.grad(y.sum(), rt)
        colour = palette[k % len(palette)]
        ax.plot(r, y.detach().numpy(), color=colour, linewidth=2, label=f"ρ, g = {g:g}", gid=f"rho-{g:g}")
        ax2.plot(r, grad.numpy(), color=colour, linewidth=2, label=f"ρ', g = {g:g}", gid=f"rho-{g:g}")
    ax.set_xlabel("residual r")
    ax.set_ylabel("ρ(r)")
    ax.set_title("robust kernel: cost of a residual")
    ax.set_ylim(0, 0.5 * r_max**2 * 0.8)
    ax.legend(fontsize=8)
    ax2.set_xlabel("residual r")
    ax2.set_ylabel("ρ'(r)")
    ax2.set_title("pull of a residual on its parameters")
    ax2.set_ylim(0, max(r_max, 2.0))
    ax2.legend(fontsize=8)
    return fig


def convergence(histories: Mapping[str, Sequence[float]], *, ylabel: str = "loss", logy: bool | None = None,
                mark_iterations: int | None = None, mark_label: str | None = None, title: str | None = "convergence",
                ax=None, figsize: tuple[float, float] = (6.0, 4.0)) -> Figure:
    """One line per named history (loss or error per iteration).

    Args:
        histories: ``{label: values}``, e.g. ``{"spanning tree": ga.loss_history}``.
        logy: log y axis; default: when the values span more than a factor 10.
        mark_iterations: draw a vertical line there (e.g. the end of a warm-up), labelled ``mark_label``.
    """
    fig, ax = _axes(ax, figsize)
    palette = [COLORS["scene"], COLORS["outlier"], COLORS["true"], COLORS["hallucinated"], COLORS["wrong"], "black"]
    for k, (label, values) in enumerate(histories.items()):
        v = np.asarray(values, float)
        last = f"{v[-1]:.4g}" if len(v) else "-"
        ax.plot(np.arange(len(v)), v, color=palette[k % len(palette)], linewidth=1.6, label=f"{label} (last {last})",
                gid=f"history-{label}")
    if mark_iterations is not None:
        ax.axvline(mark_iterations, color="0.4", linestyle=":", linewidth=1, gid="mark",
                   label=mark_label or f"iteration {mark_iterations}")
    values = np.concatenate([np.asarray(v, float) for v in histories.values()] + [np.zeros(0)])
    values = values[np.isfinite(values)]
    if logy is None:
        logy = bool(len(values)) and values.min() > 0 and values.max() > 10 * values.min()
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def reprojection_arrows(panels: Mapping[str, tuple[np.ndarray, np.ndarray]], image_size, *, gain: float = 10.0,
                        max_arrows: int = 300, clip_px: float = 15.0, seed: int = 0,
                        figsize: tuple[float, float] | None = None) -> Figure:
    """Reprojection residuals on an image plane, one panel per entry, same arrow scale in all.

    Each arrow starts at an observed keypoint ``x_n`` and points to the projection
    ``π_n(X_m)`` of its match's world point, ``gain`` times longer than the residual so
    pixel-sized errors show. Residuals longer than ``clip_px`` (wrong matches) are
    drawn as short red ticks in their direction, each 2 % of the image's longer side
    whatever its length, so they do not cover the image.
    Panels with the same number of residuals (the same matches before and after an
    optimisation) show the same subsample of keypoints.

    Args:
        panels: ``{title: (observed (R, 2), projected (R, 2))}``.
        image_size: (W, H) of the view.
    """
    k = len(panels)
    fig, axes = make_figure(figsize or (5.6 * k, 4.8), ncols=k)
    axes = np.atleast_1d(axes)
    w, h = image_size
    for ax, (name, (obs, proj)) in zip(axes, panels.items()):
        obs, proj = np.asarray(obs, float), np.asarray(proj, float)
        res = proj - obs
        norm = np.linalg.norm(res, axis=1)
        show = _subsample(len(obs), max_arrows, seed)
        o, r, nr = obs[show], res[show], norm[show]
        big = nr > clip_px
        tick = 0.02 * max(w, h)
        r = np.where(big[:, None], r / np.maximum(nr, 1e-9)[:, None] * tick, r)
        ax.add_patch(Rectangle((-0.5, -0.5), w, h, fill=False, edgecolor="black"))
        ax.scatter(o[:, 0], o[:, 1], s=3, c="black", linewidths=0, gid="observed")
        q = ax.quiver(o[~big, 0], o[~big, 1], r[~big, 0] * gain, r[~big, 1] * gain, np.minimum(nr[~big], clip_px),
                      cmap="viridis", norm=None, angles="xy", scale_units="xy", scale=1.0, width=0.004,
                      gid="residuals")
        q.set_clim(0, 5)
        ax.quiver(o[big, 0], o[big, 1], r[big, 0], r[big, 1], color="red", angles="xy",
                  scale_units="xy", scale=1.0, width=0.0025, gid="large-residuals")
        med = float(np.median(norm)) if len(norm) else float("nan")
        ax.set_title(f"{name}\nmedian {med:.2f} px, mean {float(np.mean(norm)) if len(norm) else float('nan'):.2f} px, "
                     f"{int((norm > clip_px).sum())} > {clip_px:g} px (red)", fontsize=9)
        ax.set_xlim(-0.5 - 0.03 * w, w + 0.03 * w)
        ax.set_ylim(h + 0.03 * h, -0.5 - 0.03 * h)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(q, ax=list(axes), shrink=0.7, label="residual length (px)")
    fig.suptitle(f"arrows: observed keypoint → projection of its match, drawn {gain:g}x longer", fontsize=10)
    return fig


def focal_comparison(true_focal: np.ndarray, estimates: Mapping[str, np.ndarray], *, title: str | None = None,
                     ax=None, figsize: tuple[float, float] = (7.0, 3.8)) -> Figure:
    """Relative error (percent) of each focal estimate per view: one marker series per estimate."""
    fig, ax = _axes(ax, figsize)
    f_true = np.asarray(true_focal, float)
    views = np.arange(len(f_true))
    markers = ["o", "s", "^", "D"]
    palette = [COLORS["wrong"], COLORS["scene"], COLORS["true"], COLORS["hallucinated"]]
    for k, (name, f) in enumerate(estimates.items()):
        err = 100.0 * (np.asarray(f, float) / f_true - 1.0)
        ax.plot(views, err, marker=markers[k % 4], linestyle="-", linewidth=0.8, color=palette[k % 4],
                label=f"{name}: median |error| {np.nanmedian(np.abs(err)):.2f} %", gid=f"focal-{name}")
    ax.axhline(0.0, color=COLORS["truth"], linewidth=1, gid="truth")
    ax.set_xlabel("view")
    ax.set_ylabel("focal error (%)")
    ax.set_xticks(views)
    ax.tick_params(axis="x", labelsize=7)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    ax.set_title(title or "focal length against the truth (0 = exact)", fontsize=10)
    return fig


def depth_error_histograms(errors: Mapping[str, np.ndarray], *, bins: int = 60, limit: float = 6.0,
                           title: str | None = None, ax=None, figsize: tuple[float, float] = (6.5, 3.8)) -> Figure:
    """Histograms of relative depth errors in percent (one outline per named set), clipped to ±``limit``."""
    fig, ax = _axes(ax, figsize)
    edges = np.linspace(-limit, limit, bins + 1)
    palette = [COLORS["wrong"], COLORS["scene"], COLORS["true"], COLORS["hallucinated"]]
    for k, (name, e) in enumerate(errors.items()):
        e = 100.0 * np.asarray(e, float)
        e = e[np.isfinite(e)]
        ax.hist(np.clip(e, -limit, limit), bins=edges, histtype="step", linewidth=1.8, color=palette[k % 4],
                label=f"{name}: median |error| {np.median(np.abs(e)):.2f} %", gid=f"depth-{name}")
    ax.axvline(0.0, color=COLORS["truth"], linewidth=0.8)
    ax.set_xlabel(f"relative depth error (%), clipped to ±{limit:g} %")
    ax.set_ylabel("keypoints")
    ax.legend(fontsize=8)
    ax.set_title(title or "keypoint depths against the truth", fontsize=10)
    return fig


# ----------------------------------------------------------------------------- GVP and MSO

STAGE_COLORS = {"local": "#56B4E9", "neighbor": "#F0E442", "global": "#009E73"}


def scene_graph(gvp_result, *, labels: Sequence[str] | None = None, planted: np.ndarray | None = None,
                title: str | None = "scene graph (GVP)", ax=None, figsize: tuple[float, float] = (7.0, 6.0)) -> Figure:
    """The paper's Fig. 4: the verified scene graph in its spring layout.

    Nodes sit at the layout positions GVP used, coloured by Louvain community;
    pruned communities are drawn hollow with a cross; edge width grows with the
    edge weight (summed inlier confidence); each community is labelled with its
    Eq. 3 score. ``planted`` (N,) bool rings the views planted as outliers.
    """
    fig, ax = _axes(ax, figsize)
    pos = np.asarray(gvp_result.positions)
    graph = gvp_result.graph
    edges = list(graph.edges(data="weight"))
    if edges:
        w = np.array([e[2] for e in edges], float)
        widths = 0.5 + 3.5 * (w - w.min()) / max(w.max() - w.min(), 1e-9)
        segs = np.array([[pos[u], pos[v]] for u, v, _ in edges])
        ax.add_collection(LineCollection(segs, linewidths=widths, colors="0.6", alpha=0.7, zorder=1, gid="edges"))
    pruned = set(gvp_result.pruned_communities)
    extent = float(np.ptp(pos, axis=0).max()) if len(pos) else 1.0
    # a community whose nodes sit on top of each other gets its view names in its label, not on the nodes
    huddled = {c for c, views in enumerate(gvp_result.communities)
               if len(views) > 1 and np.ptp(pos[views], axis=0).max() < 0.04 * extent}
    for c, views in enumerate(gvp_result.communities):
        colour = GROUP_PALETTE[c % len(GROUP_PALETTE)]
        p = pos[views]
        if c in pruned:
            ax.scatter(p[:, 0], p[:, 1], s=120, facecolors="white", edgecolors=colour, linewidths=2, zorder=3,
                       gid="pruned-views")
            ax.scatter(p[:, 0], p[:, 1], s=60, marker="x", color=colour, zorder=4)
        else:
            ax.scatter(p[:, 0], p[:, 1], s=120, color=colour, edgecolors="white", zorder=3, gid="kept-views")
        # label the community beside its member furthest from the layout's centre, pushed outwards,
        # so that the label does not sit on the nodes of a ring
        away = p - pos.mean(0)
        far = int(np.argmax(np.linalg.norm(away, axis=1)))
        d = away[far] / max(float(np.linalg.norm(away[far])), 1e-12)
        text = f"C{c}: s={gvp_result.scores[c]:.2f}" + (" pruned" if c in pruned else "")
        if labels is not None and c in huddled:
            text += "\n(" + " ".join(str(labels[v]) for v in views) + ")"
        # above or below the node, centred on it: a label never runs sideways out of the frame
        ax.annotate(text, p[far], xytext=(0, 12 if d[1] >= 0 else -12), textcoords="offset points", fontsize=8,
                    color=colour, zorder=5, ha="center", va="bottom" if d[1] >= 0 else "top", fontweight="bold",
                    gid="community-label")
    if planted is not None and np.any(planted):
        p = pos[np.asarray(planted, bool)]
        ax.scatter(p[:, 0], p[:, 1], s=320, facecolors="none", edgecolors=COLORS["outlier"], linestyle="--",
                   linewidths=1.2, zorder=2, gid="planted", label="planted outlier")
        # below the frame, where it hides no node and no label
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.0), frameon=False)
    if labels is not None:
        pruned_views = {v for c in pruned for v in gvp_result.communities[c]}
        shown = [v for c, views in enumerate(gvp_result.communities) if c not in huddled for v in views]
        for v in shown:
            ax.annotate(str(labels[v]), pos[v], fontsize=6, ha="center", va="center", zorder=6,
                        color="0.15" if v in pruned_views else "white")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.3, 0.25)  # room for the community labels
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(f"{title}: threshold {gvp_result.config.separation_threshold:g}, "
                     f"Scale = {gvp_result.config.score_scale}")
    return fig


def mso_trace(mso_errors: Sequence[float], runs: Sequence[Sequence], single_stage: Sequence[float] | None = None, *,
              title: str | None = "e_rep: MSO vs single-stage BA", logy: bool = True, ax=None,
              figsize: tuple[float, float] = (8.0, 4.0)) -> Figure:
    """The paper's Fig. 5: e_rep (all views) per iteration, MSO's stages shaded.

    Args:
        mso_errors: MSO's e_rep over all matches after each iteration.
        runs: (stage, group, first iteration, length) of each sub-problem run.
        single_stage: single-stage BA's e_rep per iteration from the same start.
    """
    fig, ax = _axes(ax, figsize)
    seen = set()
    for stage, _group, start, length in runs:
        label = stage if stage not in seen else None
        seen.add(stage)
        ax.axvspan(start, start + length, color=STAGE_COLORS.get(stage, "0.9"), alpha=0.25, lw=0, label=label,
                   gid=f"stage-{stage}")
    starts = [start for _stage, _group, start, _length in runs][1:]
    if starts:
        ax.vlines(starts, 0, 1, transform=ax.get_xaxis_transform(), colors="0.5", linewidths=0.6, linestyles=":",
                  gid="run-starts")
    m = np.asarray(mso_errors, float)
    ax.plot(np.arange(len(m)), m, color=COLORS["scene"], lw=1.6, label=f"MSO (final {m[-1]:.3f} px)" if len(m) else "MSO",
            gid="mso")
    if single_stage is not None:
        b = np.asarray(single_stage, float)
        ax.plot(np.arange(len(b)), b, color="black", lw=1.2, ls="--",
                label=f"single-stage BA (final {b[-1]:.3f} px)" if len(b) else "single-stage BA", gid="single-stage")
    if logy:
        from matplotlib.ticker import FormatStrFormatter

        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))  # plain numbers: the range is often under 10x
        ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.set_xlabel("iteration i (all stages counted)")
    ax.set_ylabel("e_rep, mean px, all views")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncols=2)
    if title:
        ax.set_title(title)
    return fig


# ----------------------------------------------------------------------------- GVP step by step (notebook 04)

#: What happened to a match in GVP's verification (:func:`verification_lines`), in pipeline order.
VERIFICATION_STAGES = ("F-RANSAC outlier", "behind a camera", "transfer outside the image", "transfer off its match",
                       "inlier")
VERIFICATION_COLORS = dict(zip(VERIFICATION_STAGES, (COLORS["hallucinated"], COLORS["wrong"], "#56B4E9",
                                                     COLORS["outlier"], COLORS["true"])))
GROUP_PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#F0E442", "#D55E00", "#000000")


def verification_stage(check) -> np.ndarray:
    """(M_p,) index into :data:`VERIFICATION_STAGES` of how far each match of a ``gvp.PairCheck`` got.

    The check's masks are nested (ransac ⊇ cheirality ⊇ in_image ⊇ inlier), so the
    stage of a match is the number of masks it is in.
    """
    masks = [np.asarray(getattr(check, k), bool) for k in ("ransac", "cheirality", "in_image", "inlier")]
    return np.sum(masks, axis=0).astype(np.int64)


def _two_frames(ax, scene, i: int, j: int) -> float:
    """Views i and j as empty frames side by side with their keypoints; returns the x offset of view j."""
    wi, hi = scene.image_sizes[i]
    wj, hj = scene.image_sizes[j]
    dx = wi + 0.08 * wi
    for off, (w, h), v in ((0.0, (wi, hi), i), (dx, (wj, hj), j)):
        ax.add_patch(Rectangle((off - 0.5, -0.5), w, h, fill=False, edgecolor="black", linewidth=1.0))
        xy = scene.kp_xy[scene.keypoint_rows(v)]
        ax.scatter(xy[:, 0] + off, xy[:, 1], s=2, c=COLORS["points"], linewidths=0, gid="keypoints", rasterized=True)
        ax.text(off + w / 2, -12, f"view {v}", ha="center", va="bottom", fontsize=10)
    ax.set_xlim(-0.5 - 0.02 * wi, dx + wj + 0.02 * wj)
    ax.set_ylim(max(hi, hj) + 0.04 * hi, -0.12 * hi)  # image y points down
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    return dx


def _match_lines(ax, xy_i: np.ndarray, xy_j: np.ndarray, dx: float, category: np.ndarray, names, colours, *,
                 max_lines: int | None, seed: int, linewidth: float, alpha: float):
    """Lines from each match's pixel in view i to its pixel in view j (drawn ``dx`` to the right).

    One colour per ``category`` (index into ``names``/``colours``); at most
    ``max_lines`` drawn (a seeded subsample), the highest category on top; the legend
    counts *all* matches. Returns the drawn ends ``a``, ``b`` (shifted) and their categories.
    """
    show = _subsample(len(xy_i), max_lines, seed)
    show = show[np.argsort(category[show], kind="stable")]
    a, b = xy_i[show], xy_j[show] + [dx, 0.0]
    if len(show):
        ax.add_collection(LineCollection(np.stack([a, b], 1), colors=[colours[c] for c in category[show]],
                                         linewidths=linewidth, alpha=alpha, gid="matches"))
    for k, (name, colour) in enumerate(zip(names, colours)):
        ax.plot([], [], color=colour, linewidth=2, label=f"{name}: {int((category == k).sum())}")
    return a, b, category[show]


def verification_lines(scene, pair: int, check, *, max_lines: int = 300, seed: int = 0, title: str | None = None,
                       ax=None, figsize: tuple[float, float] = (11.0, 4.6)) -> Figure:
    """The matches of one pair coloured by the GVP stage that stopped them (:data:`VERIFICATION_STAGES`).

    Lines join a match's keypoint in view i (left) to its keypoint in view j (right);
    green ones passed every check (the pair's inliers, whose confidences sum to the
    edge weight). The legend counts *all* matches; at most ``max_lines`` are drawn,
    inliers on top.

    Args:
        pair: pair index p into ``scene.pair_index``.
        check: the ``gvp.PairCheck`` of that pair (``gvp.verify_pair``).
    """
    fig, ax = _axes(ax, figsize)
    pair = int(pair)
    i, j = (int(v) for v in scene.pair_index[pair])
    rows = np.arange(scene.n_matches)[scene.match_rows(pair)]
    stage = verification_stage(check)
    if len(stage) != len(rows):
        raise ValueError(f"check has {len(stage)} matches but pair {pair} has {len(rows)}")
    dx = _two_frames(ax, scene, i, j)
    a, _, _ = _match_lines(ax, scene.kp_xy[scene.match_kp[rows, 0]], scene.kp_xy[scene.match_kp[rows, 1]], dx, stage,
                           VERIFICATION_STAGES, [VERIFICATION_COLORS[n] for n in VERIFICATION_STAGES],
                           max_lines=max_lines, seed=seed, linewidth=0.7, alpha=0.75)  # inliers on top
    conf = scene.match_conf[rows]
    ax.set_title(title or f"pair {pair}: views {i}-{j}, {len(rows)} matches; confidence sum {conf.sum():.0f}, "
                 f"of the inliers {conf[stage == 4].sum():.0f} ({len(a)} lines drawn)", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=5, fontsize=8, frameon=False)
    return fig


def transfer_check(observed: np.ndarray, transferred: np.ndarray, image_size, *, passed: np.ndarray,
                   tolerance_px: float, max_points: int = 300, seed: int = 0, title: str | None = None, ax=None,
                   figsize: tuple[float, float] = (6.0, 5.0)) -> Figure:
    """GVP's pointmap transfer check in one image: each match's keypoint against where the other view's 3D lands.

    A dot is a matched keypoint in this view; a cross, joined to it, is the other
    view's pointmap point for the same match, scaled to the estimated relative pose
    and projected here. Green: the match passed (in front, inside the image and
    within ``tolerance_px`` in both directions); red: it did not. Crosses outside
    the frame fall off the drawing (the legend counts them). The bar in the corner
    is the tolerance.

    Args:
        observed, transferred: (M, 2) pixels; rows of ``transferred`` may be NaN (behind the camera).
        image_size: (W, H).
        passed: (M,) bool.
    """
    fig, ax = _axes(ax, figsize)
    obs, tr = np.asarray(observed, float), np.asarray(transferred, float)
    passed = np.asarray(passed, bool)
    w, h = image_size
    show = _subsample(len(obs), max_points, seed)
    ok = np.isfinite(tr[show]).all(1)
    inside = np.isfinite(tr).all(1) & (tr[:, 0] >= 0) & (tr[:, 0] <= w - 1) & (tr[:, 1] >= 0) & (tr[:, 1] <= h - 1)
    ax.add_patch(Rectangle((-0.5, -0.5), w, h, fill=False, edgecolor="black"))
    for mask, colour, name, gid in ((passed, COLORS["true"], "passed", "transfer-passed"),
                                    (~passed, "red", "failed", "transfer-failed")):
        sel = show[mask[show] & ok]
        ax.add_collection(LineCollection(np.stack([obs[sel], tr[sel]], 1), colors=colour, linewidths=0.8,
                                         alpha=0.7, gid=gid + "-segments"))
        ax.scatter(tr[sel, 0], tr[sel, 1], marker="x", s=16, c=colour, linewidths=0.9, gid=gid,
                   label=f"{name}: {int(mask.sum())} of {len(obs)}")
    ax.scatter(obs[show, 0], obs[show, 1], s=5, c="black", linewidths=0, gid="observed", label="matched keypoint")
    ax.plot([0.04 * w, 0.04 * w + tolerance_px], [0.95 * h] * 2, color="black", linewidth=3, gid="tolerance",
            label=f"tolerance {tolerance_px:.0f} px")
    ax.set_xlim(-0.12 * w, 1.12 * w)
    ax.set_ylim(1.12 * h, -0.12 * h)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=8, frameon=False)
    outside = int((~inside).sum())
    ax.set_title(title or f"pointmap transfer ({len(show)} of {len(obs)} drawn; {outside} land outside or behind)",
                 fontsize=10)
    return fig


def pair_weights(raw: np.ndarray, verified: np.ndarray, *, kinds: np.ndarray | None = None, threshold: float = 1000.0,
                 floor: float = 10.0, front_end: str | None = None, title: str | None = None, ax=None,
                 figsize: tuple[float, float] = (6.5, 5.5)) -> Figure:
    """Each pair's summed match confidence before (x) and after (y) verification, log-log, by pair kind.

    ``front_end`` names where the matches came from on the x axis (e.g. "MASt3R emulator",
    "classical front end").

    The dashed lines are the edge threshold on either axis: a pair above the
    horizontal one is an edge of the scene graph. Verification can only remove
    matches, so every pair lies on or below the diagonal. Sums below ``floor``
    (pairs with no inlier) are drawn at ``floor``.
    """
    fig, ax = _axes(ax, figsize)
    raw, ver = np.asarray(raw, float), np.asarray(verified, float)
    kinds = np.full(len(raw), "pairs") if kinds is None else np.asarray(kinds, str)
    order = [k for k in PAIR_KINDS if k in set(kinds)] + sorted(set(kinds) - set(PAIR_KINDS))
    for k in order:
        sel = kinds == k
        ax.scatter(np.maximum(raw[sel], floor), np.maximum(ver[sel], floor), s=18, alpha=0.75,
                   c=PAIR_KIND_COLORS.get(k, COLORS["scene"]), linewidths=0, gid=f"pairs-{k}",
                   label=f"{k}: {int(sel.sum())} pairs, {int((raw[sel] > threshold).sum())} -> "
                         f"{int((ver[sel] > threshold).sum())} above")
    hi = max(float(np.max(raw, initial=1.0)), threshold) * 1.5
    ax.plot([floor, hi], [floor, hi], color="0.6", linestyle=":", linewidth=1, gid="diagonal", label="no match removed")
    ax.axhline(threshold, color=COLORS["threshold"], linestyle="--", linewidth=1.3, gid="threshold",
               label=f"threshold {threshold:g} (edge above)")
    ax.axvline(threshold, color=COLORS["threshold"], linestyle="--", linewidth=0.8, alpha=0.6)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(floor * 0.8, hi)
    ax.set_ylim(floor * 0.8, hi)
    ax.set_xlabel("sum of confidences, all matches" + (f" ({front_end})" if front_end else ""))
    ax.set_ylabel("sum of confidences, verified inliers")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left")
    ax.set_title(title or f"pair weights before and after verification ({int((ver > threshold).sum())} edges)",
                 fontsize=10)
    return fig


def separation_scores(scores: Mapping[str, np.ndarray], communities: Sequence[Sequence[int]], *,
                      threshold: float = 1.5, planted: np.ndarray | None = None, bound: float | None = None,
                      title: str | None = None, ax=None, figsize: tuple[float, float] = (6.5, 4.0)) -> Figure:
    """Eq. 3 score of every community as bars, one bar group per community and one bar per named reading.

    Bars of communities holding a planted outlier view are hatched. The dashed line
    is the pruning threshold (prune where the score exceeds it); ``bound`` draws a
    dotted ceiling (e.g. ``1/ln 2``, the most the literal Eq. 3 can give). Log y.

    Args:
        scores: ``{reading: (C,) scores}``, e.g. ``{"Scale = median edge": ..., "Scale = diagonal": ...}``.
        communities: the C communities (for sizes and the planted flags).
        planted: (N,) bool views planted as outliers.
    """
    fig, ax = _axes(ax, figsize)
    names = list(scores)
    c_count = len(communities)
    width = 0.8 / max(len(names), 1)
    has_planted = np.array([bool(planted is not None and np.asarray(planted, bool)[list(c)].any())
                            for c in communities], bool)
    palette = [COLORS["scene"], COLORS["wrong"], COLORS["true"], COLORS["hallucinated"]]
    floor = 1e-3
    for k, name in enumerate(names):
        s = np.asarray(scores[name], float)
        x = np.arange(c_count) - 0.4 + width * (k + 0.5)
        bars = ax.bar(x, np.maximum(s, floor), width=width * 0.95, color=palette[k % 4], label=name,
                      gid=f"scores-{name}")
        for bar, p in zip(bars, has_planted):
            if p:
                bar.set_hatch("//")
                bar.set_edgecolor("black")
        for xi, si in zip(x, s):
            ax.annotate(f"{si:.2f}" if c_count * len(names) <= 16 else f"{si:.1f}", (xi, max(si, floor)),
                        xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                        fontsize=7 if c_count * len(names) <= 16 else 5.5)
    ax.axhline(threshold, color=COLORS["threshold"], linestyle="--", linewidth=1.3, gid="threshold",
               label=f"threshold {threshold:g} (prune above)")
    if bound is not None:
        ax.axhline(bound, color="0.3", linestyle=":", linewidth=1.2, gid="bound", label=f"ceiling {bound:.2f}")
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    values = np.concatenate([np.asarray(v, float) for v in scores.values()] + [[threshold]])
    values = values[values > 0]
    ax.set_yscale("log")
    ax.set_ylim(min(0.01, float(values.min()) / 2), max(float(values.max()), threshold) * 4)
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(NullFormatter())
    crowded = c_count > 8
    ax.set_xticks(range(c_count), [f"C{c}\n{len(v)}" + ("" if crowded else " views") + ("\nplanted" if p else "")
                                   for c, (v, p) in enumerate(zip(communities, has_planted))],
                  fontsize=6.5 if crowded else 8)
    if crowded:
        ax.set_xlabel("community, its number of views", fontsize=8)
    ax.set_ylabel("separation score s_i (Eq. 3)")
    ax.grid(True, axis="y", which="major", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", ncols=2, framealpha=0.9)
    ax.set_title(title or "Eq. 3 per community (hatched: holds a planted view)", fontsize=10)
    return fig


def graph_groups(graph, positions: np.ndarray, groups: Sequence[Sequence[int]], *,
                 active: Sequence[Sequence[int]] | None = None, fixed: Sequence[int] = (), labels: bool = True,
                 active_label: str = "edges in the sub-problem", ungrouped: bool = True, title: str | None = None,
                 legend: bool = True, group_ids: Sequence[int] | None = None, ax=None,
                 figsize: tuple[float, float] = (5.5, 5.0)) -> Figure:
    """A scene graph in its layout with the views coloured by group (communities, Random groups, ...).

    Views in no group (e.g. pruned) are small grey crosses. With ``active`` (the blocks
    of an MSO sub-problem) the edges whose two views lie in one block — the pairs
    whose matches enter that sub-problem's Eq. 2 — are drawn dark and the views outside
    every block faded; views in ``fixed`` (pose held) get a black square.

    Args:
        graph: networkx graph over the views (edges with ``weight``).
        positions: (N, 2) layout positions.
        groups: disjoint lists of views.
        active: lists of views (blocks), or None for "everything active".
        active_label: legend text of the dark edges.
        ungrouped: draw the views in no group (False: leave them and their edges out, zooming on the rest).
        group_ids: the colour index of each group (default 0, 1, ...): pass a GVP result's
            community indices (``GVPResult.kept_community_ids()``) so that a community keeps the
            colour :func:`scene_graph` gives it.
    """
    fig, ax = _axes(ax, figsize)
    pos = np.asarray(positions, float)
    n = len(pos)
    group_of = np.full(n, -1)
    for g, views in enumerate(groups):
        group_of[list(views)] = g
    block_of = np.full(n, -1)
    if active is not None:
        for b, views in enumerate(active):
            block_of[list(views)] = b
    in_scope = np.ones(n, bool) if active is None else block_of >= 0
    edges = list(graph.edges(data="weight"))
    if not ungrouped:
        edges = [(u, v, w) for u, v, w in edges if group_of[u] >= 0 and group_of[v] >= 0]
    on, off = [], []
    for u, v, _ in edges:
        inside = active is None or (block_of[u] >= 0 and block_of[u] == block_of[v])
        (on if inside else off).append([pos[u], pos[v]])
    if off:
        ax.add_collection(LineCollection(off, colors="0.75", linewidths=0.8, linestyles=":", zorder=1,
                                         gid="other-edges", label=f"other edges ({len(off)})"))
    if on:
        ax.add_collection(LineCollection(on, colors="0.25" if active is not None else "0.6", linewidths=1.4,
                                         zorder=1, gid="active-edges",
                                         label=f"{active_label} ({len(on)})" if active is not None
                                         else f"edges ({len(on)})"))
    for g in range(len(groups)):
        sel = (group_of == g)
        if not sel.any():
            continue
        colour = GROUP_PALETTE[(g if group_ids is None else group_ids[g]) % len(GROUP_PALETTE)]
        for mask, alpha, gid in ((sel & in_scope, 1.0, "views"), (sel & ~in_scope, 0.2, "faded-views")):
            if mask.any():
                ax.scatter(pos[mask, 0], pos[mask, 1], s=150, color=colour, alpha=alpha, edgecolors="white",
                           zorder=3, gid=gid)
    none = (group_of < 0) & ungrouped
    if none.any():
        ax.scatter(pos[none, 0], pos[none, 1], s=40, marker="x", color="0.5", zorder=3, gid="ungrouped-views",
                   label=f"in no group ({int(none.sum())})")
    fixed = [int(v) for v in fixed]
    if fixed:
        ax.scatter(pos[fixed, 0], pos[fixed, 1], s=330, marker="s", facecolors="none", edgecolors="black",
                   linewidths=1.5, zorder=4, gid="fixed-views", label="pose held")
    if labels:
        for v in range(n):
            if group_of[v] < 0 and not ungrouped:
                continue
            ax.annotate(str(v), pos[v], fontsize=6.5, ha="center", va="center", zorder=5,
                        color="white" if group_of[v] >= 0 and in_scope[v] else "0.3")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.08)
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])
    if legend and (edges or fixed or none.any()):
        ax.legend(fontsize=7, loc="best", markerscale=0.5)
    if title:
        ax.set_title(title, fontsize=10)
    return fig


# ----------------------------------------------------------------------------- MSO (notebook 05)


def mso_stages(graph, positions: np.ndarray, groups: Sequence[Sequence[int]], plan: Mapping[str, Sequence], *,
               group_ids: Sequence[int] | None = None, ncols: int = 3,
               figsize: tuple[float, float] | None = None) -> Figure:
    """One :func:`graph_groups` panel per MSO sub-problem, as in the paper's Fig. 2 (the MSO flow).

    Panels in order: the groups, then Local, each Neighbor, Global.

    The first panel shows the groups alone; each further panel highlights a
    sub-problem's blocks (dark edges: the pairs its Eq. 2 uses) and the views whose
    pose it holds.

    Args:
        plan: ``mso.plan_stages`` output: ``{"local": [SubProblem], "neighbor": [...], "global": [...]}``.
        group_ids: colour index of each group, as for :func:`graph_groups`.
    """
    subs = [s for stage in ("local", "neighbor", "global") for s in plan.get(stage, [])]
    k = 1 + len(subs)
    nrows = int(np.ceil(k / ncols))
    fig, axes = make_figure(figsize or (4.6 * ncols, 4.4 * nrows), nrows=nrows, ncols=ncols)
    axes = np.atleast_1d(axes).ravel()
    graph_groups(graph, positions, groups, ax=axes[0], ungrouped=False, group_ids=group_ids,
                 title=f"the {len(groups)} groups (views in no group left out)")
    for ax, sub in zip(axes[1:], subs):
        name = sub.stage.capitalize() + (f" of group {sub.group}" if sub.group >= 0 else "")
        blocks = "one block per group" if len(sub.blocks) > 1 else f"{len(sub.views)} views"
        graph_groups(graph, positions, groups, active=sub.blocks, fixed=sub.fixed, ax=ax, title=f"{name}: {blocks}",
                     ungrouped=False, legend=ax is axes[1], group_ids=group_ids)
    for ax in axes[k:]:
        ax.set_visible(False)
    return fig


def window_ratio(errors: Sequence[float], k: int = 5, l: int = 10) -> np.ndarray:
    """The paper's ``e^j`` after every iteration: mean of the last ``k`` errors over the mean of the ``l`` before.

    (T,) array; NaN until ``k + l`` errors exist. ``1 − e^j`` is the relative
    decrease that ``mso.converged`` compares with δ.
    """
    e = np.asarray(errors, float)
    out = np.full(len(e), np.nan)
    c = np.concatenate([[0.0], np.cumsum(e)])
    for t in range(k + l - 1, len(e)):
        last = (c[t + 1] - c[t + 1 - k]) / k
        before = (c[t + 1 - k] - c[t + 1 - k - l]) / l
        out[t] = last / before if before > 0 else np.nan
    return out


def convergence_rule(errors: Sequence[float], k: int = 5, l: int = 10, delta: float = 0.01, *,
                     title: str | None = None, figsize: tuple[float, float] = (12.0, 4.2)) -> Figure:
    """MSO's stopping rule on an error history: where it would stop, and the two readings of "e^j < δ".

    Left: the errors, with the ``l``-window (light) and the ``k``-window (dark) at the
    first iteration where the relative decrease ``1 − e^j`` falls below δ. Right, log y:
    ``e^j`` itself (the paper's literal "ratio < δ": it hovers near 1 and never gets near
    δ) and ``|1 − e^j|`` (hollow where the error rose), against the line δ.
    """
    e = np.asarray(errors, float)
    ratio = window_ratio(e, k, l)
    decrease = 1.0 - ratio
    hits = np.flatnonzero(decrease < delta)
    stop = int(hits[0]) if len(hits) else None
    fig, (ax, ax2) = make_figure(figsize, ncols=2)
    t = np.arange(len(e))
    ax.plot(t, e, color=COLORS["scene"], linewidth=1.5, gid="errors", label="e_rep per iteration")
    if stop is not None:
        ax.axvspan(stop - k - l + 0.5, stop - k + 0.5, color="0.85", gid="window-l", label=f"previous l = {l}")
        ax.axvspan(stop - k + 0.5, stop + 0.5, color="0.6", gid="window-k", label=f"last k = {k}")
        ax.axvline(stop, color=COLORS["threshold"], linewidth=1.2, gid="stop",
                   label=f"stops after iteration {stop} (1 − e^j = {decrease[stop]:.4f} < {delta:g})")
    ax.set_xlabel("iteration j")
    ax.set_ylabel("e_rep (mean px)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("where the rule stops", fontsize=10)
    valid = np.isfinite(ratio)
    ax2.plot(t[valid], ratio[valid], color=COLORS["scene"], linewidth=1.5, gid="ratio",
             label=f"e^j = mean(last k) / mean(previous l)  (min {np.nanmin(ratio) if valid.any() else np.nan:.3f})")
    rose = valid & (decrease < 0)
    fell = valid & (decrease >= 0)
    ax2.scatter(t[fell], np.maximum(decrease[fell], 1e-7), s=8, color=COLORS["wrong"], gid="decrease",
                label="1 − e^j (relative decrease)")
    ax2.scatter(t[rose], np.maximum(-decrease[rose], 1e-7), s=10, facecolors="none", edgecolors=COLORS["wrong"],
                gid="increase", label="e^j − 1 where the error rose")
    ax2.axhline(delta, color=COLORS["threshold"], linestyle="--", linewidth=1.3, gid="delta", label=f"δ = {delta:g}")
    ax2.set_yscale("log")
    ax2.set_xlim(ax.get_xlim())
    ax2.set_xlabel("iteration j")
    ax2.set_ylabel("ratio / relative change")
    ax2.grid(True, which="major", alpha=0.3)
    ax2.legend(fontsize=8, loc="lower right")
    ax2.set_title("\"e^j < δ\" read literally never fires; 1 − e^j < δ does", fontsize=10)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


# ----------------------------------------------------------------------------- evaluation (notebook 06)


def error_cdf(max_errors: Mapping[str, np.ndarray], threshold: int = 5, *, x_max: float | None = None,
              title: str | None = None, ax=None, figsize: tuple[float, float] = (7.0, 4.5)) -> Figure:
    """Cumulative curve of ``max(RRE, RTE)`` over *all* pairs, and the points AUC@δ averages.

    For each named set of per-pair errors (``inf`` where a view is unregistered: such
    a pair never counts as correct) the curve is the fraction of pairs with error
    below x. The markers sit at x = 1, 2, ..., δ degrees; AUC@δ (in the legend) is 100
    times their mean, the area under the staircase they define. A dotted line marks
    the ceiling of a curve whose pairs are not all registered.
    """
    fig, ax = _axes(ax, figsize)
    threshold = int(threshold)
    x_max = float(x_max if x_max is not None else max(2 * threshold, 10))
    palette = [COLORS["outlier"], COLORS["scene"], COLORS["true"], COLORS["hallucinated"], COLORS["wrong"], "black"]
    ks = np.arange(1, threshold + 1)
    for c, (name, errors) in enumerate(max_errors.items()):
        e = np.asarray(errors, float)
        colour = palette[c % len(palette)]
        n = max(len(e), 1)
        finite = np.sort(e[np.isfinite(e)])
        x = np.r_[0.0, finite[finite <= x_max], x_max]
        y = np.r_[0.0, np.arange(1, (finite <= x_max).sum() + 1) / n, (finite <= x_max).sum() / n]
        at_k = np.array([(e < k).mean() for k in ks]) if len(e) else np.zeros(len(ks))
        ax.step(x, y, where="post", color=colour, linewidth=1.6, gid=f"cdf-{name}",
                label=f"{name}: AUC@{threshold} = {100 * at_k.mean():.1f}")
        ax.plot(ks, at_k, "o", color=colour, markersize=5, gid=f"auc-points-{name}")
        ceiling = np.isfinite(e).mean() if len(e) else 0.0
        if ceiling < 1:
            ax.axhline(ceiling, color=colour, linestyle=":", linewidth=1, gid=f"ceiling-{name}")
            ax.annotate(f"registered pairs: {100 * ceiling:.0f} %", (x_max, ceiling), xytext=(-4, 3),
                        textcoords="offset points", ha="right", va="bottom", fontsize=7, color=colour)
    for k in ks:
        ax.axvline(k, color="0.8", linewidth=0.8, zorder=0)
    ax.axvspan(0, threshold, color="0.95", zorder=-1, gid="auc-range")
    ax.set_xlim(0, x_max)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("max(RRE, RTE) in degrees")
    ax.set_ylabel("fraction of all pairs below")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    ax.set_title(title or f"error CDF; AUC@{threshold} = mean of the markers at 1..{threshold}°", fontsize=10)
    return fig


# ----------------------------------------------------------------------------- real images (notebook 07)


def _show_image(ax, image, x_offset: float = 0.0, gid: str = "image"):
    """Draw an (H, W, 3) RGB or (H, W) grey image with pixel (0, 0) centred at ``(x_offset, 0)``."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0 if img.ndim == 2 else None,
              vmax=255 if img.ndim == 2 else None, extent=(x_offset - 0.5, x_offset + w - 0.5, h - 0.5, -0.5),
              interpolation="antialiased", gid=gid)
    return w, h


def image_keypoints(image: np.ndarray, xy: np.ndarray, values: np.ndarray | None = None, *,
                    value_label: str = "value", cmap: str = "viridis", vmin: float | None = None,
                    vmax: float | None = None, max_points: int | None = None, seed: int = 0,
                    title: str | None = None, ax=None, figsize: tuple[float, float] = (6.0, 4.8)) -> Figure:
    """Keypoints on a real image, optionally coloured by a value per keypoint (confidence, depth, ...).

    Args:
        image: (H, W, 3) RGB uint8 or (H, W) grey at the size the keypoints live in
            (``ImageSet.read_image`` returns BGR: pass ``img[..., ::-1]``).
        xy: (K, 2) pixels, (0, 0) the centre of the top-left pixel.
        values: (K,) a number per keypoint (colour bar labelled ``value_label``), or None.
        max_points: draw at most this many (a seeded subsample).
    """
    fig, ax = _axes(ax, figsize)
    w, h = _show_image(ax, image)
    xy = np.asarray(xy, float).reshape(-1, 2)
    show = _subsample(len(xy), max_points, seed)
    if values is None:
        ax.scatter(xy[show, 0], xy[show, 1], s=6, c=COLORS["wrong"], edgecolors="black", linewidths=0.2,
                   gid="keypoints")
    else:
        v = np.asarray(values, float).reshape(-1)
        if len(v) != len(xy):
            raise ValueError(f"values has {len(v)} entries for {len(xy)} keypoints")
        sc = ax.scatter(xy[show, 0], xy[show, 1], s=7, c=v[show], cmap=cmap, vmin=vmin, vmax=vmax,
                        edgecolors="black", linewidths=0.2, gid="keypoints")
        fig.colorbar(sc, ax=ax, shrink=0.8, label=value_label)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title or f"{len(xy)} keypoints ({len(show)} drawn)", fontsize=10)
    return fig


def image_matches(image_i: np.ndarray, image_j: np.ndarray, xy_i: np.ndarray, xy_j: np.ndarray, *,
                  stage: np.ndarray | None = None, max_lines: int = 200, seed: int = 0, title: str | None = None,
                  labels: tuple[str, str] | None = None, ax=None, figsize: tuple[float, float] = (11.0, 4.4)) -> Figure:
    """The matches of one pair drawn between two real images side by side (top-aligned).

    Without ``stage`` every line is a putative match (one colour). With ``stage``
    (``verification_stage(check)`` of the pair's ``gvp.PairCheck``) each line gets
    the colour of the GVP stage that stopped it (:data:`VERIFICATION_STAGES`;
    inliers green, drawn on top). The legend counts *all* matches; at most
    ``max_lines`` are drawn (a seeded subsample).

    Args:
        image_i, image_j: (H, W, 3) RGB uint8 or (H, W) grey, at the size of the pixels.
        xy_i, xy_j: (M, 2) matched pixels in view i and view j.
        labels: the two images' captions (default "view i" / "view j" left empty).
    """
    fig, ax = _axes(ax, figsize)
    a_all, b_all = np.asarray(xy_i, float).reshape(-1, 2), np.asarray(xy_j, float).reshape(-1, 2)
    if len(a_all) != len(b_all):
        raise ValueError(f"xy_i has {len(a_all)} rows but xy_j has {len(b_all)}")
    w0 = np.asarray(image_i).shape[1]
    dx = w0 + 0.06 * w0
    wi, hi = _show_image(ax, image_i, 0.0, gid="image-i")
    wj, hj = _show_image(ax, image_j, dx, gid="image-j")
    if stage is None:
        cat = np.zeros(len(a_all), np.int64)
        names, colours = ["putative match"], [COLORS["wrong"]]
    else:
        cat = np.asarray(stage, np.int64).reshape(-1)
        if len(cat) != len(a_all):
            raise ValueError(f"stage has {len(cat)} entries for {len(a_all)} matches")
        names = list(VERIFICATION_STAGES)
        colours = [VERIFICATION_COLORS[s] for s in names]
    a, b, drawn = _match_lines(ax, a_all, b_all, dx, cat, names, colours, max_lines=max_lines, seed=seed,
                               linewidth=0.8, alpha=0.8)
    if len(a):
        ax.scatter(np.r_[a[:, 0], b[:, 0]], np.r_[a[:, 1], b[:, 1]], s=5,
                   c=[colours[c] for c in np.r_[drawn, drawn]], linewidths=0, gid="matched-keypoints")
    if labels is not None:
        for off, w, text in ((0.0, wi, labels[0]), (dx, wj, labels[1])):
            ax.text(off + w / 2, -0.02 * max(hi, hj), text, ha="center", va="bottom", fontsize=9)
    ax.set_xlim(-0.5 - 0.01 * wi, dx + wj - 0.5 + 0.01 * wj)
    ax.set_ylim(max(hi, hj) - 0.5 + 0.01 * hi, -0.5 - 0.09 * max(hi, hj))
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=min(len(names), 5), fontsize=8, frameon=False)
    ax.set_title(title or f"{len(a_all)} matches ({len(a)} lines drawn)", fontsize=10)
    return fig


#: Axis labels of :func:`method_bars` per metric key of ``compare_imageset`` rows.
METHOD_BAR_LABELS = {"rre_mean": "RRE mean (°)", "rte_mean": "RTE mean (°)", "rre_median": "RRE median (°)",
                     "rte_median": "RTE median (°)", "auc5": "AUC@5 (%)", "sfm_rate": "SfM rate (%)"}


def method_bars(rows: Mapping[str, Mapping], *, protocol: str = "paper",
                metrics: Sequence[str] = ("rre_mean", "rte_mean", "auc5"), title: str | None = None,
                figsize: tuple[float, float] = (12.0, 3.6)) -> Figure:
    """The rows of ``gmsfm_lite.compare.compare_imageset`` as bars: one panel per metric, one bar per method.

    Each bar is labelled with its value; the x labels give the registered views
    (``registered/n_views``) and the wall time. A row without ``protocol`` (e.g.
    ``"scene_views"`` on a set without mixed-in views) falls back to ``"paper"``,
    as :func:`gmsfm_lite.compare.table` does.
    """
    metrics = list(metrics)
    fig, axes = make_figure(figsize, ncols=len(metrics))
    axes = np.atleast_1d(axes)
    names = list(rows)
    palette = [COLORS["scene"], COLORS["true"], COLORS["wrong"], COLORS["hallucinated"], COLORS["outlier"], "0.4"]
    ticks = [f"{m}\n{rows[m].get('registered', '?')}/{rows[m].get('n_views', '?')} views"
             + (f", {rows[m]['seconds']:.0f} s" if "seconds" in rows[m] else "") for m in names]
    for ax, key in zip(axes, metrics):
        values = []
        for m in names:
            table = rows[m]["metrics"].get(protocol, rows[m]["metrics"]["paper"])
            v = table.get(key)
            values.append(np.nan if v is None else float(v))
        x = np.arange(len(names))
        bars = ax.bar(x, np.nan_to_num(values), color=[palette[k % len(palette)] for k in range(len(names))],
                      gid=f"bars-{key}")
        for bar, v in zip(bars, values):
            ax.annotate("n/a" if not np.isfinite(v) else (f"{v:.1f}" if abs(v) >= 10 else f"{v:.3f}"),
                        (bar.get_x() + bar.get_width() / 2, 0 if not np.isfinite(v) else v), xytext=(0, 2),
                        textcoords="offset points", ha="center", va="bottom", fontsize=8)
        finite = [v for v in values if np.isfinite(v)]
        top = max(finite) if finite else 1.0
        ax.set_ylim(0, (105 if key in ("auc5", "sfm_rate") and top > 50 else top * 1.25) or 1.0)
        ax.set_xticks(x, ticks, fontsize=7)
        ax.set_ylabel(METHOD_BAR_LABELS.get(key, key))
        ax.grid(True, axis="y", alpha=0.3)
        ax.set_title(METHOD_BAR_LABELS.get(key, key) + (" (lower is better)" if key.startswith(("rre", "rte"))
                                                        else " (higher is better)"), fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def image_grid(images: Sequence[np.ndarray], *, titles: Sequence[str] | None = None,
               outlier: np.ndarray | None = None, ncols: int = 5, title: str | None = None,
               figsize: tuple[float, float] | None = None) -> Figure:
    """Thumbnails of an image set in a grid; views flagged in ``outlier`` get a thick frame in the outlier colour.

    Args:
        images: N images, (H, W, 3) RGB uint8 or (H, W) grey (sizes may differ).
        titles: N captions (default the view index).
        outlier: (N,) bool, e.g. ``ImageSet.gt_outlier`` (mixed-in views).
    """
    n = len(images)
    ncols = max(1, min(int(ncols), n))
    nrows = int(np.ceil(n / ncols)) if n else 1
    fig, axes = make_figure(figsize or (2.4 * ncols, 2.1 * nrows), nrows=nrows, ncols=ncols)
    axes = np.atleast_1d(axes).ravel()
    flags = np.zeros(n, bool) if outlier is None else np.asarray(outlier, bool)
    for v, ax in enumerate(axes):
        if v >= n:
            ax.set_visible(False)
            continue
        _show_image(ax, images[v], gid="thumbnail")
        ax.set_xticks([])
        ax.set_yticks([])
        colour = COLORS["outlier"] if flags[v] else "0.7"
        for spine in ax.spines.values():
            spine.set_edgecolor(colour)
            spine.set_linewidth(3.0 if flags[v] else 0.8)
        ax.set_title(str(v) if titles is None else f"{v}: {titles[v]}", fontsize=7.5,
                     color=COLORS["outlier"] if flags[v] else "black")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def pointmap_from_above(pts3d: np.ndarray, values: np.ndarray | None = None, *, value_label: str = "value",
                        cmap: str = "viridis", vmin: float | None = None, vmax: float | None = None,
                        title: str | None = None, ax=None, figsize: tuple[float, float] = (5.0, 4.5)) -> Figure:
    """One view's pointmap in its own camera frame, seen from above: X (right) against Z (depth, away from the camera).

    The camera is below the drawing, at Z = 0, looking up the page. Shows what a
    sparse, triangulated pointmap holds next to MASt3R's dense one: one point per
    keypoint, at the depth its pairs agreed on.

    Args:
        pts3d: (K, 3) camera-frame points (any scale).
        values: (K,) a number per point for the colour (e.g. ``kp_conf``), or None.
    """
    fig, ax = _axes(ax, figsize)
    P = np.asarray(pts3d, float).reshape(-1, 3)
    ok = np.isfinite(P).all(1)
    P = P[ok]
    if values is None:
        ax.scatter(P[:, 0], P[:, 2], s=4, c=COLORS["scene"], linewidths=0, gid="pointmap")
    else:
        v = np.asarray(values, float).reshape(-1)[ok]
        sc = ax.scatter(P[:, 0], P[:, 2], s=5, c=v, cmap=cmap, vmin=vmin, vmax=vmax, linewidths=0, gid="pointmap")
        fig.colorbar(sc, ax=ax, shrink=0.8, label=value_label)
    ax.set_xlabel("X (camera right)")
    ax.set_ylabel("Z (depth)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or f"pointmap from above: {len(P)} points", fontsize=10)
    return fig
