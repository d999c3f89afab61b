"""Evaluation (notebooks 06 and 07): the error CDF behind AUC@δ, metrics per method."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from .base import COLORS, make_figure, _axes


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
