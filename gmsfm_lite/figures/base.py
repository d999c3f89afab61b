"""What every figure shares: the colours, :func:`make_figure`, convergence curves and cameras
seen from above."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from ..geometry import camera_centers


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
    "ungrouped": "#AAAAAA",  # light grey: a view in no community (3D views)
}


#: Community colours of the 3D views (:mod:`gmsfm_lite.scene3d`), community c gets ``[c % 7]``: drawn as
#: 1-px lines on the viewer's white background, so no yellow; no amber or orange, which a colour-blind
#: eye (and a quick look) takes for the vermillion of planted views; no black or grey (the truth, no
#: community). Okabe–Ito blue, bluish green, reddish purple, sky blue, then Tol's indigo and wine and a
#: brown. Each differs from vermillion, black and white by ΔE >= 30 and from each other by ΔE >= 14 under
#: normal vision and simulated protanopia, deuteranopia and tritanopia (:func:`colour_distance`).
COMMUNITY_COLORS_3D = ("#0072B2", "#009E73", "#CC79A7", "#56B4E9", "#332288", "#882255", "#8C564B")

#: The 3D views' error colours: matplotlib's ``viridis`` cut to ``ERROR_CMAP_RANGE``, blue (0) to green
#: (the top): the full map starts at a near-black purple that looks like the black truth, and its
#: yellow-green top is what a deuteranope sees in vermillion.
ERROR_CMAP = "viridis"
ERROR_CMAP_RANGE = (0.25, 0.65)


# Machado, Oliveira & Fernandes (2009), full severity, on linear RGB
_DICHROMACY = {
    "protanopia": ((0.152286, 1.052583, -0.204868), (0.114503, 0.786281, 0.099216), (-0.003882, -0.048116, 1.051998)),
    "deuteranopia": ((0.367322, 0.860646, -0.227968), (0.280085, 0.672501, 0.047413), (-0.011820, 0.042940, 0.968881)),
    "tritanopia": ((1.255528, -0.076749, -0.178779), (-0.078411, 0.930809, 0.147602), (0.004733, 0.691367, 0.303900)),
}


def _to_lab(rgb_linear: np.ndarray) -> np.ndarray:
    """(..., 3) linear sRGB -> CIELAB (D65)."""
    xyz = rgb_linear @ np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]).T
    xyz = xyz / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def colour_distance(a, b) -> float:
    """The smallest CIELAB ΔE (1976) between two colours, over normal vision and the three simulated
    dichromacies (protanopia, deuteranopia, tritanopia; Machado et al. 2009): how far apart the two look
    to the viewer who finds them most alike. ``a``, ``b``: anything matplotlib reads ("#D55E00", RGB in
    [0, 1]). Around 10 is hard to tell apart in a thin line, 30 plainly different.
    """
    from matplotlib.colors import to_rgb

    def linear(c):
        c = np.asarray(to_rgb(c), float)
        return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)

    def srgb_linear_clipped(c):  # a simulated colour outside the gamut, clipped as a screen would
        c = np.clip(c, 0.0, 1.0)
        g = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
        return np.where(g <= 0.04045, g / 12.92, ((g + 0.055) / 1.055) ** 2.4)

    la, lb = linear(a), linear(b)
    views = [(la, lb)] + [(srgb_linear_clipped(la @ np.array(m).T), srgb_linear_clipped(lb @ np.array(m).T))
                          for m in _DICHROMACY.values()]
    return float(min(np.linalg.norm(_to_lab(x) - _to_lab(y)) for x, y in views))


#: Pair kinds of :func:`pair_kinds`, in the order figures list them.
PAIR_KINDS = ("overlap", "no overlap", "outlier-scene", "outlier-outlier")


PAIR_KIND_COLORS = {"overlap": COLORS["true"], "no overlap": COLORS["hallucinated"],
                    "outlier-scene": "#56B4E9", "outlier-outlier": COLORS["outlier"]}


def make_figure(figsize: tuple[float, float], nrows: int = 1, ncols: int = 1, dpi: float = 100,
                gridspec_kw: dict | None = None, **subplot_kw):
    """A Figure pyplot does not track, with a grid of axes: ``(fig, ax)`` or ``(fig, axes array)``.

    ``gridspec_kw`` (e.g. ``{"width_ratios": [2, 1]}``) shapes the grid; other keywords go to every axes.
    """
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=True, subplot_kw=subplot_kw or None, gridspec_kw=gridspec_kw)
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
    names = "xyz"
    ax.set_xlabel(f"world {names[a]}")
    ax.set_ylabel(f"world {names[b]}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.07)  # room for the labels outside the ring
    ax.legend(loc="upper right", fontsize=8, markerscale=1.0)
    if title:
        ax.set_title(title)
    if labels is not False and ok.any():
        text = [str(v) for v in range(n)] if labels is True else list(labels)
        xy = centres[:, [a, b]]
        middle = np.median(xy[ok], axis=0)
        texts, directions = [], []
        for v in np.flatnonzero(ok):
            # outwards from the middle of the cameras: on an orbit, away from the frustum (it looks inwards)
            d = xy[v] - middle
            d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else np.array([0.0, 1.0])
            texts.append(ax.annotate(text[v], xy[v], xytext=(9 * d[0], 9 * d[1]), textcoords="offset points",
                                     fontsize=8, ha="center", va="center", gid="camera-label",
                                     color=COLORS["outlier"] if outlier[v] else COLORS["scene"]))
            directions.append(d)
        _push_labels_apart(ax, texts, directions, xy[ok], marker_r_pt=5.0)
    return fig


def _text_box_px(text, pad_px: float = 0.0) -> np.ndarray:
    """The display box ``[[x0, y0], [x1, y1]]`` of a drawn text, grown by ``pad_px``."""
    box = text.get_window_extent().get_points().copy()
    box[0] -= pad_px
    box[1] += pad_px
    return box


def _overlaps(box: np.ndarray, boxes: Sequence[np.ndarray]) -> bool:
    """Whether the display box ``box`` overlaps any of ``boxes``."""
    return any(box[0, 0] < o[1, 0] and o[0, 0] < box[1, 0] and box[0, 1] < o[1, 1] and o[0, 1] < box[1, 1]
               for o in boxes)


def _push_labels_apart(ax, texts: Sequence, directions: Sequence[np.ndarray], markers: np.ndarray,
                       marker_r_pt: float) -> None:
    """Put each label (an offset-points annotation, offset along its direction) where it overlaps neither a
    marker (discs of ``marker_r_pt`` at the data points ``markers``) nor a label placed before it.

    The first free place among: its own offset, that offset turned by ±35°, ±70°, ±110°, then the same at
    1.5, 2.2 and 3 times the distance (the label stays beside its marker). Measures the texts in a draw
    (``Figure.draw_without_rendering``); the axes' limits are left alone.
    """
    fig = ax.get_figure(root=True)
    fig.draw_without_rendering()
    renderer = fig._get_renderer()
    r = marker_r_pt * fig.dpi / 72.0
    discs = [np.array([p - r, p + r]) for p in ax.transData.transform(np.asarray(markers, float))]
    placed: list[np.ndarray] = []
    for text, d in zip(texts, directions):
        radius = float(np.hypot(*text.xyann))
        first = text.xyann
        for scale in (1.0, 1.5, 2.2, 3.0):
            for turn in (0, 35, -35, 70, -70, 110, -110):
                c, s_ = np.cos(np.radians(turn)), np.sin(np.radians(turn))
                text.xyann = (scale * radius * (c * d[0] - s_ * d[1]), scale * radius * (s_ * d[0] + c * d[1]))
                text.update_positions(renderer)
                box = _text_box_px(text, 1.0)
                if not (_overlaps(box, placed) or _overlaps(box, discs)):
                    break
            else:
                continue
            break
        else:  # nowhere free: back where it started
            text.xyann = first
            text.update_positions(renderer)
        placed.append(_text_box_px(text, 1.0))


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


GROUP_PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#F0E442", "#D55E00", "#000000")


def _show_image(ax, image, x_offset: float = 0.0, gid: str = "image"):
    """Draw an (H, W, 3) RGB or (H, W) grey image with pixel (0, 0) centred at ``(x_offset, 0)``."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0 if img.ndim == 2 else None,
              vmax=255 if img.ndim == 2 else None, extent=(x_offset - 0.5, x_offset + w - 0.5, h - 0.5, -0.5),
              interpolation="antialiased", gid=gid)
    return w, h
