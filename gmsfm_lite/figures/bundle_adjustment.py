"""Bundle adjustment, Eq. 2 (notebook 03): the robust kernel, reprojection residuals, focal and
depth errors."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..geometry import project_points
from .base import COLORS, make_figure, _axes, _subsample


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

    from ..optim import robust_kernel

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


def error_against_time(runs: Mapping[str, object], *, title: str | None = "e_rep against wall time", ax=None,
                       figsize: tuple[float, float] = (7.0, 4.2)) -> Figure:
    """e_rep of each solver against the seconds it had run: first order (Adam) vs second order (LM).

    Args:
        runs: ``{label: BAResult}`` — each with ``error_history`` (e_rep before each step),
            ``step_seconds`` (time at the end of each step) and ``final_error``. A run is
            drawn from (0 s, its start e_rep) through one point per step; LM's points are marked.
    """
    fig, ax = _axes(ax, figsize)
    palette = [COLORS["scene"], COLORS["outlier"], COLORS["true"], "black"]
    for k, (label, run) in enumerate(runs.items()):
        t = np.r_[0.0, np.asarray(run.step_seconds, float)]
        e = np.r_[np.asarray(run.error_history, float), run.final_error]   # before each step, then the end
        few = len(t) <= 60
        ax.plot(t, e, color=palette[k % len(palette)], linewidth=1.6, marker="o" if few else None, markersize=3,
                label=f"{label}: {len(t) - 1} steps, {t[-1]:.1f} s, last {e[-1]:.4g} px", gid=f"time-{label}")
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("e_rep (mean px)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def sparsity_patterns(jacobian: np.ndarray, reduced: np.ndarray, *, max_rows: int = 240, seed: int = 0,
                      figsize: tuple[float, float] = (12.0, 4.8)) -> Figure:
    """Where LM's linear algebra is non-zero: Eq. 2's Jacobian, and the reduced camera system.

    Args:
        jacobian: (2, nnz) (residual row, parameter column) of
            ``BundleAdjuster.sparsity()``: 7 columns per view (rotation, translation,
            log focal), then one per keypoint depth.
        reduced: (N, N) bool, the non-zero 7 x 7 blocks of the reduced camera system
            ``S = A - B C^-1 B^T`` after the depths are eliminated.
        max_rows: residual rows drawn (evenly spaced, sorted); the depth columns are
            those of the drawn rows, in order of first use, so the depth block's one
            entry per row shows.
    """
    rows, cols = np.asarray(jacobian)
    n = len(reduced)
    n_rows = int(rows.max()) + 1 if len(rows) else 0
    pick = np.unique(np.linspace(0, max(n_rows - 1, 0), min(max_rows, n_rows)).round().astype(np.int64))
    keep = np.isin(rows, pick)
    r, c = np.searchsorted(pick, rows[keep]), cols[keep]
    camera = c < 7 * n
    # depth columns renumbered by first use (the rows are in order), so each row's one entry steps right
    depth_cols, first = np.unique(c[~camera], return_index=True)
    rank = np.empty(len(depth_cols), np.int64)
    rank[np.argsort(first)] = np.arange(len(depth_cols))
    x = c.copy()
    x[~camera] = 7 * n + 1 + rank[np.searchsorted(depth_cols, c[~camera])]
    fig, (ax0, ax1) = make_figure(figsize, ncols=2, gridspec_kw={"width_ratios": [1.6, 1.0]})
    ax0.scatter(x[camera], r[camera], s=1.5, marker="s", color=COLORS["scene"], linewidths=0, gid="camera-block",
                label=f"camera block: 7 per view ({7 * n} columns)")
    ax0.scatter(x[~camera], r[~camera], s=1.5, marker="s", color=COLORS["outlier"], linewidths=0, gid="depth-block",
                label=f"depth block: one per keypoint ({len(depth_cols)} of these rows)")
    ax0.axvline(7 * n + 0.5, color="0.4", linewidth=0.8)
    ax0.set_ylim(len(pick), -1)
    ax0.set_xlabel("parameter (column)")
    ax0.set_ylabel(f"residual (row; {len(pick)} of {n_rows} drawn)")
    ax0.set_title("Jacobian of Eq. 2: each row touches two views and one depth")
    # below the axes: inside, it would hide the rows it explains
    ax0.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncols=2, markerscale=6, frameon=False)
    filled = np.asarray(reduced, bool)
    ax1.imshow(filled, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest", gid="reduced")
    # one tick per view up to 12 views, else every 2nd / 5th: whole view numbers only
    step = 1 if n <= 12 else 2 if n <= 24 else 5 * int(np.ceil(n / 60))
    ticks = np.arange(0, n, step)
    ax1.set_xticks(ticks)
    ax1.set_yticks(ticks)
    ax1.set_xticks(np.arange(-0.5, n, 1), minor=True)
    ax1.set_yticks(np.arange(-0.5, n, 1), minor=True)
    ax1.tick_params(which="minor", length=0)
    ax1.tick_params(labelsize=8)
    ax1.grid(which="minor", color="white", linewidth=0.4)
    ax1.set_xlabel("view")
    ax1.set_ylabel("view")
    ax1.set_title(f"reduced camera system: {int(filled.sum())} of {n * n} 7x7 blocks")
    from matplotlib import colormaps
    from matplotlib.patches import Patch

    shade = colormaps["Greys"]
    ax1.legend(handles=[Patch(facecolor=shade(1 / 1.4), edgecolor="0.3", label=f"non-zero block ({int(filled.sum())}): "
                              "views v, w coupled by a match or a shared keypoint"),
                        Patch(facecolor=shade(0.0), edgecolor="0.3", label=f"zero block ({int((~filled).sum())}): "
                              "no term of Eq. 2 links them")],
               fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), frameon=False)
    return fig
