"""MASt3R's outputs (notebooks 01 and 07): matches, pair confidences, keypoints on images, pointmaps,
and which pairs get matched (the pair graph, notebook 04)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .base import COLORS, PAIR_KINDS, PAIR_KIND_COLORS, make_figure, _axes, _show_image, _subsample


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


def pair_graphs(chosen: dict, overlap: np.ndarray, *, order: Sequence[int] | None = None, min_overlap: int = 300,
                figsize: tuple[float, float] = (12.0, 4.2)) -> Figure:
    """Which pairs each pair graph matches, against which pairs truly overlap: one (N, N) panel per graph.

    A cell (i, j) is green where the pair is chosen and the views share at least ``min_overlap``
    features, purple where it is chosen but they share fewer (matches there are mostly
    hallucinated; GVP has to remove them), light grey where the views overlap but the pair is
    not chosen (what the graph misses), white otherwise. Each title counts the chosen pairs
    and the overlapping ones kept.

    Args:
        chosen: graph name -> (P, 2) chosen pairs (:func:`gmsfm_lite.pairing.select_pairs`).
        overlap: (N, N) features both views see (the emulator's ``SynthTruth.view_covisible``).
        order: views in this order along both axes (e.g. the capture order); default 0..N-1.
    """
    n = len(overlap)
    xlabel = "view" if order is None else "view (capture order)"
    order = np.arange(n) if order is None else np.asarray(order, dtype=np.int64)
    strong = (np.asarray(overlap) >= min_overlap) & ~np.eye(n, dtype=bool)
    fig, axes = make_figure(figsize, ncols=len(chosen))
    axes = np.atleast_1d(axes)
    rgb = {k: np.array(to_rgb(c)) for k, c in
           (("kept", COLORS["true"]), ("extra", COLORS["hallucinated"]), ("missed", "#DDDDDD"))}
    for ax, (name, pairs) in zip(axes, chosen.items()):
        pick = np.zeros((n, n), bool)
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        pick[pairs[:, 0], pairs[:, 1]] = pick[pairs[:, 1], pairs[:, 0]] = True
        image = np.ones((n, n, 3))
        image[strong & ~pick] = rgb["missed"]
        image[pick & strong] = rgb["kept"]
        image[pick & ~strong] = rgb["extra"]
        ax.imshow(image[np.ix_(order, order)], interpolation="nearest", gid=f"pairs-{name}")
        kept = int((pick & strong).sum() // 2)
        ax.set_title(f"{name}: {len(pairs)} pairs, {kept} of {int(strong.sum() // 2)} overlapping", fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_xticks([])
        ax.set_yticks([])
    handles = [Rectangle((0, 0), 1, 1, color=rgb[k]) for k in ("kept", "extra", "missed")]
    fig.legend(handles, ["chosen, overlapping", "chosen, no real overlap", "overlapping, not chosen"],
               loc="lower center", ncols=3, fontsize=8, frameon=False)
    fig.get_layout_engine().set(rect=(0, 0.06, 1, 0.94))
    return fig
