"""Multi-stage optimisation, MSO (notebook 05): the stages on the graph, the k/l/δ stopping rule,
Fig. 5's trace."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from .base import COLORS, make_figure, _axes
from .gvp import graph_groups


STAGE_COLORS = {"local": "#56B4E9", "neighbor": "#F0E442", "global": "#009E73"}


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
