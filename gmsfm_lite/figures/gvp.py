"""Geometric verification and pruning, GVP and Eq. 3 (notebooks 04 and 07): the verification stages
of a pair's matches (synthetic and on real images), the transfer check, the scene graph, the separation
scores."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .base import COLORS, GROUP_PALETTE, PAIR_KINDS, PAIR_KIND_COLORS, _axes, _show_image, _subsample


#: Sizes of :func:`scene_graph`: node disc (points², about 17 pt across: room for a three-character label
#: at :data:`GRAPH_LABEL_PT`), the dashed ring of a planted view, the label font sizes (points).
GRAPH_NODE_S = 290.0
GRAPH_PLANTED_S = 760.0
GRAPH_LABEL_PT = 8.0
GRAPH_COMMUNITY_PT = 9.0
#: A community whose nodes span less than this share of the layout is drawn as a huddle: its views are
#: named in its label (the nodes would hide each other's labels).
HUDDLE = 0.07


def _disc_radius_px(s: float, dpi: float) -> float:
    """Display radius (pixels) of a scatter marker of area ``s`` points²."""
    return 0.5 * np.sqrt(s) * dpi / 72.0


def _overlaps(box: np.ndarray, boxes: Sequence[np.ndarray]) -> bool:
    """Whether the display box ``[[x0, y0], [x1, y1]]`` overlaps any of ``boxes``."""
    return any(box[0, 0] < b[1, 0] and b[0, 0] < box[1, 0] and box[0, 1] < b[1, 1] and b[0, 1] < box[1, 1]
               for b in boxes)


def _text_box_px(text, pad_px: float = 0.0) -> np.ndarray:
    """The display box of a drawn text, grown by ``pad_px`` (its white box's padding)."""
    b = text.get_window_extent().get_points().copy()
    b[0] -= pad_px
    b[1] += pad_px
    return b


def _frame_on_nodes(ax, pos: np.ndarray, texts: Sequence, directions: Sequence[np.ndarray], node_r_px: float,
                    pad: float = 0.04) -> None:
    """Axis limits from the node positions, grown just enough to hold every node disc and label.

    Each label in ``texts`` sits some points away from its node along its direction; a label that
    overlaps a node disc or a label placed before it is moved further out along that direction. The
    limits are the nodes' bounding box (with ``pad`` of its extent, and room for the discs), grown
    to contain the labels. Texts are measured in a draw; with an equal-aspect box the scale moves
    with the limits, so the rounds repeat until the limits settle.
    """
    fig = ax.get_figure(root=True)
    lo, hi = pos.min(0), pos.max(0)
    extent = max(float((hi - lo).max()), 1e-9)
    base = np.array([lo - pad * extent, hi + pad * extent])
    ax.set_xlim(base[:, 0])
    ax.set_ylim(base[:, 1])
    step = 5.0  # points a colliding label moves outwards per try
    box_pad = 3.0 * fig.dpi / 72.0
    previous = base
    for round_ in range(8):
        fig.draw_without_rendering()
        renderer = fig._get_renderer()
        xy = ax.transData.transform(pos)
        discs = [np.array([p - node_r_px, p + node_r_px]) for p in xy]
        placed: list[np.ndarray] = []
        for text, d in zip(texts, directions):
            for _ in range(16):
                box = _text_box_px(text, box_pad)
                if not (_overlaps(box, discs) or _overlaps(box, placed)):
                    break
                text.xyann = (text.xyann[0] + step * d[0], text.xyann[1] + step * d[1])
                text.update_positions(renderer)
            placed.append(_text_box_px(text, box_pad))
        inv = ax.transData.inverted()
        corners = [xy.min(0) - node_r_px, xy.max(0) + node_r_px] + placed
        data = inv.transform(np.concatenate([np.reshape(c, (-1, 2)) for c in corners]))
        want = np.array([np.minimum(base[0], data.min(0)), np.maximum(base[1], data.max(0))])
        # grow only: a shrinking frame would undo a collision just resolved
        want = np.array([np.minimum(want[0], previous[0]), np.maximum(want[1], previous[1])]) if round_ else want
        ax.set_xlim(want[:, 0])
        ax.set_ylim(want[:, 1])
        if round_ and np.allclose(want, previous, rtol=0, atol=0.005 * extent):
            break
        previous = want


def scene_graph(gvp_result, *, labels: Sequence[str] | None = None, planted: np.ndarray | None = None,
                title: str | None = "scene graph (GVP)", ax=None, figsize: tuple[float, float] = (7.0, 6.0)) -> Figure:
    """The paper's Fig. 4: the verified scene graph in its spring layout.

    Nodes sit at the layout positions GVP used, coloured by Louvain community;
    pruned communities are drawn hollow with a cross; edge width grows with the
    edge weight (summed inlier confidence); each community is labelled with its
    Eq. 3 score. ``planted`` (N,) bool rings the views planted as outliers.

    The axes are framed on the nodes (the limits are the nodes' bounding box, grown just
    enough for the discs and the labels; equal aspect, so the layout's distances — those of
    Eq. 3 — are not distorted). Node labels are :data:`GRAPH_LABEL_PT` points; a community's
    label sits outside the node cloud, beyond the member furthest out in the direction of the
    community from the layout's centre, in a white box, and moves further out where it would
    touch a node or an earlier label.
    """
    fig, ax = _axes(ax, figsize)
    pos = np.asarray(gvp_result.positions, float)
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
               if len(views) > 1 and np.ptp(pos[views], axis=0).max() < HUDDLE * extent}
    centre = np.median(pos, axis=0) if len(pos) else np.zeros(2)
    is_planted = np.zeros(len(pos), bool) if planted is None else np.asarray(planted, bool)
    ring = is_planted.any()
    node_r_pt = 0.5 * np.sqrt(GRAPH_PLANTED_S if ring else GRAPH_NODE_S)
    texts, directions = [], []
    for c, views in enumerate(gvp_result.communities):
        colour = GROUP_PALETTE[c % len(GROUP_PALETTE)]
        p = pos[views]
        if c in pruned:
            ax.scatter(p[:, 0], p[:, 1], s=GRAPH_NODE_S, facecolors="white", edgecolors=colour, linewidths=2,
                       zorder=3, gid="pruned-views")
            if labels is None or c in huddled:
                ax.scatter(p[:, 0], p[:, 1], s=0.5 * GRAPH_NODE_S, marker="x", color=colour, zorder=4)
        else:
            ax.scatter(p[:, 0], p[:, 1], s=GRAPH_NODE_S, color=colour, edgecolors="white", zorder=3,
                       gid="kept-views")
        # outwards: from the layout's centre towards the community (straight up when it is the centre)
        away = p.mean(0) - centre
        norm = float(np.linalg.norm(away))
        d = away / norm if norm > 1e-6 * max(extent, 1e-12) else np.array([0.0, 1.0])
        far = int(np.argmax((p - p.mean(0)) @ d))
        text = f"C{c}: s={gvp_result.scores[c]:.2f}" + (" pruned" if c in pruned else "")
        if labels is not None and c in huddled:
            text += "\n(" + " ".join(str(labels[v]) for v in views) + ")"
        off = node_r_pt + 4.0
        ha = "left" if d[0] > 0.38 else "right" if d[0] < -0.38 else "center"
        va = "bottom" if d[1] > 0.38 else "top" if d[1] < -0.38 else "center"
        t = ax.annotate(text, p[far], xytext=(off * d[0], off * d[1]), textcoords="offset points",
                        fontsize=GRAPH_COMMUNITY_PT, color=colour, zorder=7, ha=ha, va=va, fontweight="bold",
                        gid="community-label", annotation_clip=False,
                        bbox=dict(boxstyle="round,pad=0.25", facecolor="white", edgecolor=colour, linewidth=0.8,
                                  alpha=0.92))
        texts.append(t)
        directions.append(d)
    if ring:
        p = pos[is_planted]
        ax.scatter(p[:, 0], p[:, 1], s=GRAPH_PLANTED_S, facecolors="none", edgecolors=COLORS["outlier"],
                   linestyle="--", linewidths=1.2, zorder=2, gid="planted", label="planted outlier")
        # below the frame, where it hides no node and no label
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.0), frameon=False, markerscale=0.5)
    if labels is not None:
        pruned_views = {v for c in pruned for v in gvp_result.communities[c]}
        shown = [v for c, views in enumerate(gvp_result.communities) if c not in huddled for v in views]
        for v in shown:
            ax.annotate(str(labels[v]), pos[v], fontsize=GRAPH_LABEL_PT, ha="center", va="center_baseline",
                        zorder=6, gid="node-label", fontweight="bold" if v in pruned_views else "normal",
                        color="0.15" if v in pruned_views else "white")
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(f"{title}: threshold {gvp_result.config.separation_threshold:g}, "
                     f"Scale = {gvp_result.config.score_scale}")
    if len(pos):
        _frame_on_nodes(ax, pos, texts, directions, _disc_radius_px(GRAPH_PLANTED_S if ring else GRAPH_NODE_S,
                                                                     fig.dpi))
    return fig


#: What happened to a match in GVP's verification (:func:`verification_lines`), in pipeline order.
VERIFICATION_STAGES = ("F-RANSAC outlier", "behind a camera", "transfer outside the image", "transfer off its match",
                       "inlier")


VERIFICATION_COLORS = dict(zip(VERIFICATION_STAGES, (COLORS["hallucinated"], COLORS["wrong"], "#56B4E9",
                                                     COLORS["outlier"], COLORS["true"])))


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


def stacked_views(gt_cam_from_world: np.ndarray, est_cam_from_world: np.ndarray, stacked: Sequence, *,
                  labels: Sequence[str] | None = None, est_axes: tuple[int, int] = (0, 2),
                  figsize: tuple[float, float] = (12.0, 5.5)) -> Figure:
    """A fold, from above: the true cameras (left) and where Eq. 1 put them (right), the stacked pairs
    (:func:`gmsfm_lite.folds.stacked_pairs`) joined by a line in both panels (gid ``"stacked"``).

    On the left the lines join views far apart that share nothing; on the right the same views sit
    on top of each other. ``est_axes``: the estimate's ground plane (Eq. 1's world is the anchor's
    camera frame, y down, so x-z); the truth is drawn on x-y.
    """
    from ..geometry import camera_centers
    from .base import cameras_from_above, make_figure

    fig, (left, right) = make_figure(figsize, ncols=2)
    est_cam_from_world = np.asarray(est_cam_from_world, float)
    for ax, T, axes, title in ((left, gt_cam_from_world, (0, 1), "the truth"),
                               (right, est_cam_from_world, est_axes, "where Eq. 1 put them")):
        cameras_from_above(T, labels=labels if labels is not None else True, axes=axes, title=title, ax=ax)
        ok = np.isfinite(T).reshape(len(T), -1).all(1)
        centres = np.full((len(T), 3), np.nan)
        centres[ok] = camera_centers(T[ok])
        segments = [centres[[s.view_a, s.view_b]][:, list(axes)] for s in stacked]
        ax.add_collection(LineCollection(segments, colors=COLORS["outlier"], linewidths=1.6, gid="stacked",
                                         label=f"stacked without matches ({len(segments)})", zorder=4))
        ax.legend(loc="upper right", fontsize=8)
    return fig
