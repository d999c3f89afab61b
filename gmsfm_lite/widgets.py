"""Widget callbacks for the notebooks: plain functions that compute, draw and return a result.

A notebook builds a panel with :func:`panel` (``ipywidgets.interactive`` that also
shows what the callback returns); it calls the callback once when it is built (so
``panel.result`` is filled even with no browser, as in CI) and again whenever a knob
moves. Each callback here

* takes only plain values (numbers, strings, booleans) plus, through
  ``ipywidgets.fixed(...)``, the scene or alignment it works on;
* prints nothing and leaves no pyplot figure open (its Figure comes from
  :func:`gmsfm_lite.figures.make_figure`, which pyplot does not track);
* returns a :class:`PanelResult`: the numbers that matter (``result["rre_mean"]``),
  a text table and the Figure. In a notebook the result displays as the table
  above the figure, with the knob values the callback received.

Because an exception inside a widget callback is easy to miss, every callback is
unit-tested directly (``tests/test_widgets.py``) and each notebook asserts on
``panel.result`` in the cell after the panel. To add a panel: write a function
that returns ``PanelResult(numbers=..., figure=..., table=...)``, test it, use it.
"""

from __future__ import annotations

import base64
import html
import io
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from . import figures
from .alignment import AlignmentConfig, AlignmentResult, global_alignment
from .bundle_adjustment import BAConfig, BundleAdjuster, bundle_adjust, start_from_alignment
from .correspondences import Correspondences
from .gvp import GVPConfig, Verification, gvp_from_verification
from .metrics import (PoseMetrics, align_to_ground_truth, auc, pair_errors, pose_metrics, pruning_precision_recall,
                      transform_cameras)
from .mso import MSOConfig, multi_stage_optimize, plan_stages
from .pairing import select_pairs
from .synthetic import preset, synthesize

#: Columns :func:`metrics_table` shows by default (names of :class:`~gmsfm_lite.metrics.PoseMetrics`).
METRIC_COLUMNS = ("rre_mean", "rre_median", "rte_mean", "rte_median", "auc5", "sfm_rate")

#: The density the paper's threshold of 1,000 is calibrated for (``docs/synthetic.md``).
CALIBRATED_KEYPOINTS_PER_VIEW = 1500


@dataclass(repr=False)
class PanelResult:
    """What a widget callback returns.

    Attributes:
        numbers: the values a notebook asserts on (plain floats and ints).
        figure: the panel's figure.
        table: the numbers as a small text table (what the panel shows above the figure).
    """

    numbers: dict = field(default_factory=dict)
    figure: Figure | None = None
    table: str = ""
    knobs: dict = field(default_factory=dict)

    def __getitem__(self, key: str):
        return self.numbers[key]

    def knobs_line(self) -> str:
        """``"called with: name = value, ..."``: the knob values this result was computed from."""
        shown = (f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}" for k, v in self.knobs.items())
        return "called with: " + ", ".join(shown)

    def __repr__(self) -> str:
        text = self.table or repr(self.numbers)
        return f"{text}\n{self.knobs_line()}" if self.knobs else text

    def _repr_html_(self) -> str:
        parts = [f"<pre style='font-size: 12px'>{html.escape(self.table)}</pre>"] if self.table else []
        if self.knobs:
            parts.append(f"<pre style='font-size: 11px; color: #555'>{html.escape(self.knobs_line())}</pre>")
        if self.figure is not None:
            buf = io.BytesIO()
            self.figure.savefig(buf, format="png")
            data = base64.b64encode(buf.getvalue()).decode("ascii")
            parts.append(f"<img src='data:image/png;base64,{data}' style='max-width: 100%'/>")
        return "\n".join(parts)


def panel(callback, **knobs):
    """A notebook panel: ``ipywidgets.interactive(callback, **knobs)`` that shows its result.

    ``interactive`` keeps the callback's return value in ``.result`` but displays it
    only with its ``auto_display`` option (``interact`` sets it, ``interactive`` does
    not), so a bare ``interactive`` panel shows knobs and nothing else in JupyterLab.
    This one displays each :class:`PanelResult` (table, figure) and records in
    ``result.knobs`` the values the callback received, which the panel prints under
    the table: what a reader sees on the sliders is what was computed.

    Args:
        callback: a function of this module returning a :class:`PanelResult`.
        **knobs: as for ``interactive``: ``(lo, hi[, step])`` tuples, option lists,
            booleans, widgets (e.g. :func:`log_knob`) or ``ipywidgets.fixed(value)``.

    Returns:
        The ``ipywidgets.interactive`` box; ``panel.result`` is the last result and
        ``panel.kwargs_widgets`` the knobs.
    """
    import functools

    import ipywidgets

    held = {name for name, knob in knobs.items() if isinstance(knob, ipywidgets.fixed)}

    @functools.wraps(callback)  # interactive reads the knobs' defaults from the callback's signature
    def compute_and_record(**kwargs):
        result = callback(**kwargs)
        result.knobs = {name: value for name, value in kwargs.items() if name not in held}
        return result

    box = _shown_interactive()(compute_and_record, {"auto_display": True}, **knobs)
    shown = [knob for knob in box.kwargs_widgets if not isinstance(knob, ipywidgets.fixed)]
    label_px = 8 * max((len(knob.description) for knob in shown), default=0) + 12
    for knob in shown:
        if isinstance(knob, ipywidgets.FloatSlider):  # ".2f" would show 0.015 as 0.01: as many decimals as the step
            knob.readout_format = f".{_decimals(knob.step)}f"
        if not isinstance(knob, ipywidgets.Checkbox):  # whole names ("keypoints_per_view", not "keypoints..."), aligned
            knob.style.description_width = f"{label_px}px"
            knob.layout.width = f"{label_px + 330}px"  # and the usual track beside them
    return box


_SHOWN_INTERACTIVE = None


def _shown_interactive():
    """``ipywidgets.interactive`` whose update writes the result into its output area's state (made once).

    The stock update displays the result inside ``with self.out:``, which routes it through the
    front end: a headless runner (nbclient, under ``jupyter nbconvert --execute``) then echoes each
    output back to the kernel on the shell channel while it waits there for the cell's reply, and
    now and then never sees that reply (notebooks 02 and 07 hung, kernel idle). Setting
    ``out.outputs`` in the kernel shows the same in JupyterLab and sends nothing back.
    """
    global _SHOWN_INTERACTIVE
    if _SHOWN_INTERACTIVE is None:
        import ipywidgets
        from IPython import get_ipython
        from IPython.core.interactiveshell import InteractiveShell

        class ShownInteractive(ipywidgets.interactive):
            def update(self, *args):
                self.kwargs = {w._kwarg: w.get_interact_value() for w in self.kwargs_widgets}
                try:
                    self.result = self.f(**self.kwargs)
                except Exception as exc:
                    self.out.outputs = ()
                    shell = get_ipython()
                    if shell is None:
                        self.log.warning("Exception in interact callback: %s", exc, exc_info=True)
                    else:
                        with self.out:  # the traceback, as interactive shows it
                            shell.showtraceback()
                    return
                shown = ()
                if self.auto_display and self.result is not None:
                    data, metadata = InteractiveShell.instance().display_formatter.format(self.result)
                    shown = ({"output_type": "display_data", "data": data, "metadata": metadata},)
                self.out.outputs = shown

        _SHOWN_INTERACTIVE = ShownInteractive
    return _SHOWN_INTERACTIVE


def _decimals(step: float) -> int:
    """The decimals that write every multiple of ``step`` exactly (0.005 -> 3, 0.1 -> 1, 5 -> 0)."""
    text = f"{step:.10f}".rstrip("0")
    return len(text.split(".")[1])


#: The stops of a :func:`log_knob` in each decade (times a power of ten).
LOG_STOPS = (1, 1.5, 2, 3, 5, 7)


def log_stops(lo: float, hi: float) -> list[float]:
    """The values 1, 1.5, 2, 3, 5, 7 x 10^k in ``[lo, hi]``, each parsed from its decimal text (so 0.0015 is exact)."""
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"log_stops needs 0 < lo < hi < inf, got lo={lo}, hi={hi}")
    first, last = int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi)))
    values = (float(f"{m}e{k}") for k in range(first, last + 1) for m in LOG_STOPS)
    return [v for v in values if lo * (1 - 1e-12) <= v <= hi * (1 + 1e-12)]


def log_knob(value: float, lo: float, hi: float):
    """A slider over ``[lo, hi]`` on a log scale whose every position is an exact, readable value.

    A ``FloatLogSlider`` can only sit at ``base ** (min + n * step)``: JupyterLab snaps a
    default off that grid (the paper's 1.5 becomes 1.585) and sends the snapped value
    back to the callback. This knob is an ``ipywidgets.SelectionSlider`` over
    :func:`log_stops` (plus ``value`` if it is not one of them); its readout is the
    value itself. Setting ``knob.value`` from code needs one of ``knob.options``.
    """
    import ipywidgets

    stops = sorted(set(log_stops(lo, hi)) | {float(value)})
    return ipywidgets.SelectionSlider(options=[(f"{v:g}", v) for v in stops], value=float(value))


def metrics_table(rows: Mapping[str, PoseMetrics | Mapping], columns=METRIC_COLUMNS, digits: int = 2) -> str:
    """A fixed-width text table: one row per named :class:`PoseMetrics` (or dict), chosen columns.

    RRE/RTE are in degrees, AUC and SfM rate in percent.
    """
    names = list(rows)
    values = [r.as_dict() if hasattr(r, "as_dict") else dict(r) for r in rows.values()]
    first = max([len("")] + [len(n) for n in names])
    widths = [max(len(c), digits + 6) for c in columns]
    lines = [" " * first + "  " + "  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    for name, v in zip(names, values):
        cells = []
        for c, w in zip(columns, widths):
            x = v.get(c, float("nan"))
            cells.append((f"{x:.{digits}f}" if isinstance(x, float) else str(x)).rjust(w))
        lines.append(name.ljust(first) + "  " + "  ".join(cells))
    return "\n".join(lines)


def _numbers_table(numbers: Mapping[str, object], digits: int = 3) -> str:
    width = max(len(k) for k in numbers)
    out = []
    for k, v in numbers.items():
        text = f"{v:.{digits}f}" if isinstance(v, float) else str(v)
        out.append(f"{k.ljust(width)}  {text}")
    return "\n".join(out)


# ----------------------------------------------------------------------------- notebook 01


def failure_modes_panel(pixel_noise: float = 0.7, depth_noise: float = 0.01, hallucination: bool = True,
                        n_outlier_views: int = 2, n_scene_views: int = 8, seed: int = 0,
                        keypoints_per_view: int = 300) -> PanelResult:
    """Notebook 01: regenerate a small orbit with the chosen noise and failure modes and look at it.

    Builds ``preset("orbit-small", ...)`` with the knobs below (``hallucination`` is the
    emulator's ``nonoverlap_matches``), then draws the cameras from above and the
    histogram of per-pair confidence sums by pair kind. The threshold line is the
    paper's 1,000 scaled to this density, ``1000 x keypoints_per_view / 1500``
    (1,000 is calibrated for 1,500 keypoints per view, ``docs/synthetic.md``).

    The start of global alignment (the spanning tree of Procrustes fits, no iteration;
    notebook 02) is a cheap first look at how much the matches mislead an alignment. It
    places only the views its tree reaches (``views_placed``): a sky view without
    matches into the scene is left out, not placed well. Its mean RRE (degrees) is split
    by pairs, so that views dropping out never pass for a better alignment:
    ``rre_start_scene_views`` over pairs of two scene views, ``rre_start_sky_pairs``
    over the pairs of placed views with a sky view in them (NaN when there is none).

    Numbers: ``n_views`` (scene + sky views), ``n_scene_views``, ``n_pairs``,
    ``n_matches``, ``hallucinated_fraction``, ``wrong_fraction``, ``threshold``,
    ``pairs_above``, ``no_overlap_above``, ``outlier_pairs_above`` (pairs with an
    outlier view above the threshold), ``views_placed``, ``sky_views_placed``,
    ``rre_start_scene_views``, ``rre_start_sky_pairs``.
    """
    cfg = preset("orbit-small", n_views=int(n_scene_views), keypoints_per_view=int(keypoints_per_view),
                 pixel_noise=float(pixel_noise), depth_noise=float(depth_noise),
                 nonoverlap_matches=bool(hallucination), n_outlier_views=int(n_outlier_views))
    scene, truth = synthesize(cfg, int(seed))
    kinds = figures.pair_kinds(scene, truth.match_is_true)
    sums = scene.confidence_per_pair()
    threshold = 1000.0 * keypoints_per_view / CALIBRATED_KEYPOINTS_PER_VIEW
    above = sums > threshold

    corr = Correspondences.from_scene(scene)
    start = global_alignment(scene, corr, AlignmentConfig(iterations=0))
    gt = scene.gt_cam_from_world
    m_scene = pose_metrics(start.cam_from_world, gt, start.aligned, np.flatnonzero(~scene.gt_outlier))
    errors = pair_errors(start.cam_from_world, gt, start.aligned)
    sky_pairs = errors.registered & scene.gt_outlier[errors.pairs].any(axis=1)
    wrong = ~truth.match_is_true & ~truth.match_is_hallucinated
    numbers = {
        "n_views": scene.n_views,
        "n_scene_views": int((~scene.gt_outlier).sum()),
        "n_pairs": scene.n_pairs,
        "n_matches": scene.n_matches,
        "hallucinated_fraction": float(truth.match_is_hallucinated.mean()) if scene.n_matches else 0.0,
        "wrong_fraction": float(wrong.mean()) if scene.n_matches else 0.0,
        "threshold": float(threshold),
        "pairs_above": int(above.sum()),
        "no_overlap_above": int((above & (kinds == "no overlap")).sum()),
        "outlier_pairs_above": int((above & np.char.startswith(kinds, "outlier")).sum()),
        "views_placed": int(start.aligned.sum()),
        "sky_views_placed": int((start.aligned & scene.gt_outlier).sum()),
        "rre_start_scene_views": float(m_scene.rre_mean),
        "rre_start_sky_pairs": float(errors.rre[sky_pairs].mean()) if sky_pairs.any() else float("nan"),
    }
    fig, (ax0, ax1) = figures.make_figure((12.0, 5.0), ncols=2)
    figures.cameras_from_above(gt, points=scene.gt_points3d, outlier=scene.gt_outlier, ax=ax0, max_points=2000,
                               title=f"{scene.n_views} views (seed {seed}), true poses from above")
    figures.pair_confidence_histogram(scene, kinds=kinds, threshold=threshold, ax=ax1, bins=25,
                                      threshold_label=f"1000 x {keypoints_per_view}/1500 = {threshold:.0f}")
    return PanelResult(numbers=numbers, figure=fig, table=_numbers_table(numbers))


# ----------------------------------------------------------------------------- notebook 02


def global_alignment_panel(scene, iterations: int = 100, init: str = "spanning-tree", lr: float = 0.01,
                           corr: Correspondences | None = None) -> PanelResult:
    """Notebook 02: run global alignment (Eq. 1) with these settings; convergence and cameras vs truth.

    Args:
        scene: a scene with true poses (at least 3).
        iterations: Adam steps (the paper: 500).
        init: ``"spanning-tree"`` or ``"identity"``.
        lr: Adam's learning rate (the library's defaults: 0.01 from the tree, 0.07 from identity).
        corr: the matches to use (default all of the scene's).

    Numbers: ``final_loss`` (Eq. 1, normalised; NaN at 0 iterations), ``start_loss``,
    ``rre_mean``, ``rre_median``, ``rte_mean``, ``auc5``, ``seconds``.
    """
    corr = Correspondences.from_scene(scene) if corr is None else corr
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=int(iterations), init=init, lr=float(lr)))
    gt = scene.gt_cam_from_world
    m = pose_metrics(ga.cam_from_world, gt, ga.aligned)
    history = ga.loss_history
    numbers = {
        "start_loss": float(history[0]) if history else float("nan"),
        "final_loss": float(history[-1]) if history else float("nan"),
        "rre_mean": m.rre_mean, "rre_median": m.rre_median, "rte_mean": m.rte_mean, "auc5": m.auc5,
        "seconds": round(ga.seconds, 2),
    }
    fig, (ax0, ax1) = figures.make_figure((12.0, 5.0), ncols=2)
    figures.convergence({f"{init}, lr {lr:g}": history}, ylabel="Eq. 1 loss (normalised)", ax=ax0,
                        title=f"global alignment, {iterations} iterations")
    s, R, t = align_to_ground_truth(ga.cam_from_world, gt, ga.aligned)
    est = np.full_like(ga.cam_from_world, np.nan)
    est[ga.aligned] = transform_cameras(ga.cam_from_world[ga.aligned], s, R, t)
    pts = ga.world_points(scene, np.arange(0, scene.n_keypoints, 5)) @ (s * R).T + t
    figures.cameras_against_truth(est, gt, ga.aligned, est_points=pts, ax=ax1, max_points=2500,
                                  title=f"aligned to the truth: RRE {m.rre_mean:.2f}°, AUC@5 {m.auc5:.1f}")
    loss = (f"Eq. 1 loss: start {numbers['start_loss']:.4g}, final {numbers['final_loss']:.4g}" if history
            else "Eq. 1 loss: not computed at 0 iterations (the table is the start alone)")
    table = metrics_table({f"GA {init}": m}) + f"\n\n{loss}  ({ga.seconds:.1f} s)"
    return PanelResult(numbers=numbers, figure=fig, table=table)


# ----------------------------------------------------------------------------- notebook 03


def bundle_adjustment_panel(scene, alignment: AlignmentResult, iterations: int = 100, lr: float = 0.005,
                            shared_focal: bool = False, solver: str = "adam",
                            corr: Correspondences | None = None) -> PanelResult:
    """Notebook 03: bundle adjustment (Eq. 2) from a global alignment; e_rep per iteration and focals.

    Args:
        scene: a scene with true poses and intrinsics.
        alignment: the GA result BA starts from (fixed while the knobs move).
        iterations: Adam steps (the paper: 500); with LM, the most LM iterations (it usually
            stops sooner, on its own convergence test).
        lr: learning rate (this library's default 0.005; MASt3R-SfM's code uses 0.01); unused by LM.
        shared_focal: one focal for all views (Adam only: LM adjusts a focal per view, and
            the table says when the knob is ignored).
        solver: "adam" (the paper's) or "lm" (Levenberg–Marquardt, ``docs/optimisation.md``).
        corr: the matches (default all of the scene's).

    Numbers: ``e_rep_start``, ``e_rep_final`` (mean px, both directions, wrong matches
    included), ``rre_ga``, ``rre_ba`` (mean RRE, degrees), ``auc5_ba``,
    ``focal_error_start``, ``focal_error_ba`` (median |relative error| in percent),
    ``focal_spread`` (largest minus smallest BA focal in px: 0 with ``shared_focal``),
    ``steps`` (optimiser steps taken), ``seconds``.
    """
    corr = Correspondences.from_scene(scene) if corr is None else corr
    shared = bool(shared_focal) and solver == "adam"
    cfg = BAConfig(iterations=int(iterations), lr=float(lr), shared_focal=shared, solver=solver)
    cam_start, K_start, depth_start = start_from_alignment(scene, alignment)
    # BA's own start: with shared_focal, one focal for all views (their pointmap focals' geometric mean)
    f_start = BundleAdjuster(scene, corr, cam_start, K_start, depth_start, np.flatnonzero(alignment.aligned),
                             cfg).intrinsics()[:, 0, 0]
    result, _ = bundle_adjust(scene, corr, alignment, cfg)
    gt = scene.gt_cam_from_world
    views = alignment.aligned
    m_ga = pose_metrics(alignment.cam_from_world, gt, views)
    m_ba = pose_metrics(result.cam_from_world, gt, views)
    f_true = scene.gt_K[:, 0, 0]
    f_ba = result.K[:, 0, 0]
    history = result.error_history
    numbers = {
        "e_rep_start": float(history[0]) if history else float(result.final_error),
        "e_rep_final": float(result.final_error),
        "rre_ga": m_ga.rre_mean, "rre_ba": m_ba.rre_mean, "auc5_ba": m_ba.auc5,
        "focal_error_start": float(100 * np.nanmedian(np.abs(f_start[views] / f_true[views] - 1))),
        "focal_error_ba": float(100 * np.nanmedian(np.abs(f_ba[views] / f_true[views] - 1))),
        "focal_spread": float(np.ptp(f_ba[views])),
        "steps": len(history),
        "seconds": round(result.seconds, 2),
    }
    fig, (ax0, ax1) = figures.make_figure((12.0, 4.5), ncols=2)
    label = (f"lr {lr:g}" + (", shared focal" if shared else "")) if solver == "adam" else "Levenberg–Marquardt"
    figures.convergence({label: history}, ylabel="e_rep (mean px)", ax=ax0,
                        title=f"bundle adjustment ({solver}), {len(history)} of at most {iterations} iterations")
    figures.focal_comparison(f_true, {("shared start" if shared else "pointmap (start)"): f_start,
                                      "after BA": f_ba}, ax=ax1)
    table = metrics_table({"GA (start)": m_ga, "GA + BA": m_ba}) + (
        f"\n\ne_rep {numbers['e_rep_start']:.3f} -> {numbers['e_rep_final']:.3f} px; median focal error "
        f"{numbers['focal_error_start']:.2f} % -> {numbers['focal_error_ba']:.2f} %  "
        f"({solver}: {len(history)} steps, {result.seconds:.1f} s)"
        + ("\nshared_focal is ignored: LM adjusts one focal per view" if shared_focal and not shared else ""))
    return PanelResult(numbers=numbers, figure=fig, table=table)


# ----------------------------------------------------------------------------- notebook 04


def gvp_panel(scene, verification: Verification, conf_threshold: float = 1000.0, louvain_resolution: float = 1.0,
              spring_k: float = 0.8, separation_threshold: float = 1.5, score_scale: str = "edge",
              loop_tolerance_deg: float = 45.0, seed: int = 0) -> PanelResult:
    """Notebook 04: re-run the graph half of GVP with these knobs on a fixed verification.

    Draws the scene graph (``figures.scene_graph``: communities, layout, Eq. 3 scores,
    pruned communities hollow, planted views ringed) and the scores per community
    against the threshold. The paper's values are the defaults: edge threshold 1,000,
    Louvain resolution 1.0, spring repulsion 0.8, separation threshold 1.5;
    ``score_scale`` is this library's "edge" (Scale = median edge length in the layout)
    or the literal "diagonal" (Scale = the layout's diagonal; scores then never exceed
    1/ln 2). ``loop_tolerance_deg``: the loop check's (this library's 45°), which marks
    the edges whose rotation the graph's loops contradict by more.

    Numbers: ``n_edges``, ``n_loop_breaking``, ``max_loop_residual_deg`` (of any edge between kept
    views; 0 without one), ``n_communities``, ``n_pruned_communities``, ``n_pruned_views``, ``scale``,
    ``max_score``, ``max_scene_score`` (highest score of a community without a planted view),
    ``min_planted_score`` (lowest score of a community holding one; NaN when none does),
    ``precision``, ``recall`` (pruned views against the planted ones; NaN without ground truth;
    precision is 1 by convention when nothing is pruned, which the table says instead),
    ``n_spared_communities`` (scored above the threshold but kept, because GVP never prunes every
    community), ``seconds``.
    """
    t0 = time.perf_counter()
    config = GVPConfig(conf_threshold=float(conf_threshold), louvain_resolution=float(louvain_resolution),
                       spring_k=float(spring_k), separation_threshold=float(separation_threshold),
                       score_scale=str(score_scale), loop_tolerance_deg=float(loop_tolerance_deg), seed=int(seed))
    result = gvp_from_verification(scene, verification, config)
    seconds = time.perf_counter() - t0
    planted = scene.gt_outlier
    holds = [bool(planted is not None and planted[c].any()) for c in result.communities]
    scene_scores = [s for s, h in zip(result.scores, holds) if not h]
    planted_scores = [s for s, h in zip(result.scores, holds) if h]
    precision, recall = (pruning_precision_recall(result.pruned, planted) if planted is not None
                         else (float("nan"), float("nan")))
    numbers = {
        "n_edges": int(result.graph.number_of_edges()),
        "n_loop_breaking": int(result.loop_breaking.sum()),
        "max_loop_residual_deg": float(np.nanmax(result.loop_residual_deg, initial=0.0)),
        "n_communities": len(result.communities),
        "n_pruned_communities": len(result.pruned_communities),
        "n_pruned_views": int(result.pruned.sum()),
        "scale": float(result.scale),
        "max_score": float(np.max(result.scores, initial=0.0)),
        "max_scene_score": float(max(scene_scores)) if scene_scores else float("nan"),
        "min_planted_score": float(min(planted_scores)) if planted_scores else float("nan"),
        "precision": float(precision),
        "recall": float(recall),
        "seconds": round(seconds, 3),
    }
    # the graph is framed on its nodes (wider than tall on a ring with a far-off cluster): the wider panel
    fig, (ax0, ax1) = figures.make_figure((13.0, 5.6), ncols=2, gridspec_kw={"width_ratios": [1.7, 1.0]})
    figures.scene_graph(result, labels=[str(v) for v in range(scene.n_views)], planted=planted, ax=ax0)
    name = "Scale = median edge" if score_scale == "edge" else "Scale = diagonal"
    figures.separation_scores({name: result.scores}, result.communities, threshold=config.separation_threshold,
                              planted=planted, bound=1 / np.log(2) if score_scale == "diagonal" else None, ax=ax1)
    # above the threshold but kept: GVP never prunes every community and keeps the largest (gvp.prune)
    spared = [c for c, score in enumerate(result.scores)
              if score > config.separation_threshold and c not in result.pruned_communities]
    numbers["n_spared_communities"] = len(spared)
    # with nothing pruned, precision is 1 only by convention: say so rather than print it
    quality = (f"precision {precision:.2f}, recall {recall:.2f}" if result.pruned.any()
               else f"precision - (nothing pruned), recall {recall:.2f}")
    lines = [f"edges {numbers['n_edges']} (inlier confidence > {conf_threshold:g}), "
             f"{numbers['n_communities']} communities, Scale = {result.scale:.4g} ({score_scale})",
             f"loop check: {numbers['n_loop_breaking']} edge(s) more than {loop_tolerance_deg:g} deg off the loops' "
             f"consensus (largest residual {numbers['max_loop_residual_deg']:.1f} deg)",
             f"pruned: {numbers['n_pruned_views']} views in {numbers['n_pruned_communities']} communities; "
             f"{quality}  ({seconds:.2f} s)", "",
             "community  size  score    pruned  planted  views"]
    for c, views in enumerate(result.communities):
        n_planted = int(planted[views].sum()) if planted is not None else 0
        state = "yes" if c in result.pruned_communities else ("kept*" if c in spared else "")
        lines.append(f"C{c:<8d}  {len(views):4d}  {result.scores[c]:7.3f}  {state:6s}  {n_planted:7d}  "
                     + " ".join(str(v) for v in views))
    if spared:
        lines += ["", "* above the threshold, but every community was: GVP never prunes them all and keeps "
                      "the largest (gvp.prune)"]
    return PanelResult(numbers=numbers, figure=fig, table="\n".join(lines))


def pair_graph_panel(descriptors: np.ndarray, overlap: np.ndarray, capture_order: np.ndarray, window: int = 5,
                     neighbours: int = 8, min_overlap: int = 300) -> PanelResult:
    """Notebook 04: which pairs ``swin-W`` and ``retrieval-K`` would match, against the complete graph.

    Nothing is matched here: the pairs are chosen (:func:`gmsfm_lite.pairing.select_pairs`) from
    the views' global descriptors and capture order, and compared with the true overlap
    (``figures.pair_graphs``). ``min_overlap``: features two views must share to count as
    overlapping.

    Numbers, per graph ``g`` in ``complete``, ``swin``, ``retrieval``: ``{g}_pairs`` (pairs chosen),
    ``{g}_kept`` (overlapping pairs among them), ``{g}_extra`` (chosen pairs that do not overlap);
    ``overlapping`` (pairs that overlap).
    """
    n = len(overlap)
    chosen = {"complete": select_pairs("complete", n),
              f"swin-{int(window)}": select_pairs(f"swin-{int(window)}", n, capture_order=capture_order),
              f"retrieval-{int(neighbours)}": select_pairs(f"retrieval-{int(neighbours)}", n, descriptors)}
    strong = np.asarray(overlap) >= int(min_overlap)
    numbers = {"overlapping": int(np.triu(strong, 1).sum())}
    lines = [f"{numbers['overlapping']} of {n * (n - 1) // 2} pairs share at least {int(min_overlap)} features", "",
             "graph          pairs  overlapping kept  not overlapping"]
    for name, pairs in chosen.items():
        key = name.split("-")[0]
        hit = strong[pairs[:, 0], pairs[:, 1]]
        numbers.update({f"{key}_pairs": len(pairs), f"{key}_kept": int(hit.sum()), f"{key}_extra": int((~hit).sum())})
        lines.append(f"{name:13s}  {len(pairs):5d}  {int(hit.sum()):16d}  {int((~hit).sum()):15d}")
    fig = figures.pair_graphs(chosen, overlap, order=capture_order, min_overlap=int(min_overlap))
    return PanelResult(numbers=numbers, figure=fig, table="\n".join(lines))


# ----------------------------------------------------------------------------- notebook 05


_SINGLE_STAGE: dict = {}


def _single_stage(scene, corr: Correspondences, alignment: AlignmentResult, iterations: int):
    """Single-stage BA from ``alignment``, remembered per (scene, matches, start, iterations).

    It does not depend on MSO's k, l and delta, so the MSO panel computes it once per i_max,
    not on every move of those knobs. Entries hold weak references to the inputs, so a new
    object that reuses a dead one's id never meets its result.
    """
    import weakref

    key = (id(scene), id(corr), id(alignment), iterations)
    hit = _SINGLE_STAGE.get(key)
    if hit is not None and all(ref() is obj for ref, obj in zip(hit[0], (scene, corr, alignment))):
        return hit[1]
    result, _ = bundle_adjust(scene, corr, alignment, BAConfig(iterations=iterations))
    if len(_SINGLE_STAGE) >= 8:  # a few settings of one notebook
        _SINGLE_STAGE.pop(next(iter(_SINGLE_STAGE)))
    _SINGLE_STAGE[key] = (tuple(weakref.ref(obj) for obj in (scene, corr, alignment)), result)
    return result


def mso_panel(scene, corr: Correspondences, alignment: AlignmentResult, groups, graph, k: int = 5, l: int = 10,
              delta: float = 0.01, i_max: int = 300, compare: bool = True) -> PanelResult:
    """Notebook 05: MSO (Local, Neighbor, Global) with these stopping knobs, against single-stage BA.

    Both start from the same ``alignment`` (GA on the kept views) with the same
    matches ``corr``, and both get ``i_max`` iterations: MSO across all its stages,
    single-stage BA (``BAConfig(iterations=i_max)``) in one run over all views. The
    paper's values are k = 5, l = 10, δ = 0.01, i_max = 500; the panel's default i_max is
    300 so that it redraws in a few seconds.

    Args:
        groups: MSO's view groups (the kept communities, restricted to aligned views).
        graph: the scene graph whose edges define adjacent groups.
        compare: also run single-stage BA (doubles the time).

    Numbers: ``mso_final``, ``single_final`` (e_rep in px over all matches; NaN without
    ``compare``), ``iterations``, ``n_runs`` (sub-problem runs), ``n_cycles`` (Global
    runs), ``local_iterations``, ``neighbor_iterations``, ``global_iterations``,
    ``rre_mso``, ``rte_mso``, ``rre_single``, ``rte_single`` (mean degrees over the
    aligned views; NaN without ground truth), ``seconds``.
    """
    t0 = time.perf_counter()
    config = MSOConfig(k=int(k), l=int(l), delta=float(delta), i_max=int(i_max))
    views = np.flatnonzero(alignment.aligned)
    plan = plan_stages([list(g) for g in groups], graph, alignment.anchor, len(views), config)
    cam_from_world, K, depth = start_from_alignment(scene, alignment)
    adjuster = BundleAdjuster(scene, corr, cam_from_world, K, depth, views)
    trace = multi_stage_optimize(adjuster, plan, config)
    single = _single_stage(scene, corr, alignment, int(i_max)) if compare else None
    seconds = time.perf_counter() - t0
    gt = scene.gt_cam_from_world
    nan = float("nan")

    def poses(cam_from_world):
        if gt is None:
            return nan, nan
        m = pose_metrics(cam_from_world, gt, alignment.aligned, views)
        return m.rre_mean, m.rte_mean

    rre_mso, rte_mso = poses(adjuster.cam_from_world())
    rre_single, rte_single = poses(single.cam_from_world) if single is not None else (nan, nan)
    per_stage = {s: sum(n for st, _g, _start, n in trace.runs if st == s) for s in ("local", "neighbor", "global")}
    numbers = {
        "mso_final": float(adjuster.mean_error()),
        "single_final": float(single.final_error) if single is not None else nan,
        "iterations": len(trace.stage),
        "n_runs": len(trace.runs),
        "n_cycles": sum(1 for r in trace.runs if r[0] == "global"),
        "local_iterations": per_stage["local"],
        "neighbor_iterations": per_stage["neighbor"],
        "global_iterations": per_stage["global"],
        "rre_mso": float(rre_mso), "rte_mso": float(rte_mso),
        "rre_single": float(rre_single), "rte_single": float(rte_single),
        "seconds": round(seconds, 2),
    }
    fig = figures.mso_trace(trace.global_error, trace.runs, single.error_history if single is not None else None,
                            title=f"k = {k}, l = {l}, δ = {delta:g}, i_max = {i_max}", figsize=(11.0, 4.5))
    lines = [f"{'':22s}{'MSO':>10s}{'single-stage':>14s}",
             f"{'final e_rep (px)':22s}{numbers['mso_final']:10.3f}{numbers['single_final']:14.3f}",
             f"{'RRE mean (deg)':22s}{rre_mso:10.3f}{rre_single:14.3f}",
             f"{'RTE mean (deg)':22s}{rte_mso:10.3f}{rte_single:14.3f}", "",
             f"{numbers['iterations']} iterations in {numbers['n_runs']} sub-problem runs, "
             f"{numbers['n_cycles']} cycles: "
             f"Local {per_stage['local']}, Neighbor {per_stage['neighbor']}, Global {per_stage['global']}  "
             f"({seconds:.1f} s)",
             "runs: " + ", ".join(f"{st[0].upper()}{'' if g < 0 else g}:{n}" for st, g, _s, n in trace.runs)]
    return PanelResult(numbers=numbers, figure=fig, table="\n".join(lines))


# ----------------------------------------------------------------------------- notebook 06


def auc_panel(errors, threshold: int = 5, protocol: str = "paper") -> PanelResult:
    """Notebook 06: the error CDF of max(RRE, RTE) and AUC@δ for a chosen δ and evaluation protocol.

    Args:
        errors: ``{protocol: {method: (P,) max(RRE, RTE) per pair, inf where a view is unregistered}}``,
            e.g. protocols ``"paper"`` (every view; pruned views count as unregistered) and
            ``"scene views"`` (planted outliers left out).
        threshold: δ in whole degrees (the paper: 5).
        protocol: which entry of ``errors`` to draw.

    Numbers: ``threshold``, ``n_pairs``, and per method ``"auc <method>"`` (percent) and
    ``"failed <method>"`` (fraction of pairs with an unregistered view).
    """
    threshold = int(threshold)
    chosen = errors[protocol]
    numbers: dict = {"threshold": threshold, "n_pairs": int(max((len(e) for e in chosen.values()), default=0))}
    lines = [f"protocol {protocol!r}, AUC@{threshold} = 100 · mean over k = 1..{threshold} of "
             f"(fraction of pairs with max(RRE, RTE) < k°)", ""]
    ks = np.arange(1, threshold + 1)
    header = "method".ljust(24) + f"{'AUC':>7s}{'failed':>8s}  " + " ".join(f"<{k}°".rjust(5) for k in ks[:10])
    lines.append(header + (" ..." if threshold > 10 else ""))
    for name, e in chosen.items():
        e = np.asarray(e, float)
        value = auc(e, threshold)
        failed = float(np.mean(~np.isfinite(e))) if len(e) else float("nan")
        numbers[f"auc {name}"] = float(value)
        numbers[f"failed {name}"] = failed
        fractions = " ".join(f"{(e < k).mean():5.2f}" for k in ks[:10])
        lines.append(f"{name:24s}{value:7.1f}{failed:8.2f}  {fractions}")
    fig = figures.error_cdf(chosen, threshold, title=f"{protocol}: error CDF and AUC@{threshold}", figsize=(8.0, 4.6))
    return PanelResult(numbers=numbers, figure=fig, table="\n".join(lines))


# ----------------------------------------------------------------------------- notebook 07


def _blank_figure(title: str, figsize: tuple[float, float] = (11.0, 4.6)) -> Figure:
    """A figure with only a title: what a panel draws when there is nothing to draw."""
    fig, ax = figures.make_figure(figsize)
    ax.set_axis_off()
    ax.set_title(title, fontsize=10)
    return fig


def _viewing_angle_deg(cam_from_world: np.ndarray | None, i: int, j: int) -> float:
    """Angle (degrees) between the optical axes of views i and j from true poses; NaN when unknown."""
    if cam_from_world is None:
        return float("nan")
    Ri, Rj = cam_from_world[i, :3, :3], cam_from_world[j, :3, :3]
    if not (np.isfinite(Ri).all() and np.isfinite(Rj).all()):
        return float("nan")
    cos = float(np.clip(Ri[2] @ Rj[2], -1.0, 1.0))  # third rows: the optical axes in world coordinates
    return float(np.degrees(np.arccos(cos)))


def real_pair_panel(scene, verification: Verification, images=None, view_i: int = 0, view_j: int = 1,
                    max_lines: int = 200, conf_threshold: float = 1000.0) -> PanelResult:
    """Notebook 07: one pair of a real scene through GVP's verification, drawn on the images.

    Re-runs ``gvp.verify_pair`` for the pair (a few milliseconds) with the intrinsics of
    ``verification`` and ``GVPConfig``'s RANSAC and transfer settings, so for a verification
    made with those (``gvp.gvp(scene)``) it gives exactly ``verification``'s inliers
    and draws its matches coloured by the stage that stopped them: on the real images
    (``figures.image_matches``) when ``images`` is given, else on empty frames
    (``figures.verification_lines``, for scenes without pixels such as the synthetic ones).

    Args:
        scene: the scene (e.g. from the classical front end).
        verification: ``gvp.verify_pairs(scene)`` (or ``gvp.gvp(scene).verification``).
        images: N images at the scene's working size, (H, W, 3) RGB or (H, W) grey, or None.
        view_i, view_j: the two views (any order).
        max_lines: matches drawn at most.
        conf_threshold: the edge threshold ``is_edge`` compares with (the paper: 1,000).

    Numbers: ``view_i``, ``view_j`` (sorted), ``n_matches``, ``n_ransac``, ``n_cheirality``,
    ``n_in_image``, ``n_inliers``, ``raw_sum`` (summed confidence of all matches),
    ``inlier_sum`` (of the inliers: the edge weight), ``is_edge`` (1 if ``inlier_sum`` exceeds
    ``conf_threshold``), ``n_foreign`` (views of the pair flagged in ``gt_outlier``) and
    ``angle_deg`` (between the true optical axes; NaN where a pose is unknown).
    """
    from .gvp import verify_pair

    config = GVPConfig(conf_threshold=float(conf_threshold))
    i, j = sorted((int(view_i), int(view_j)))
    numbers = {"view_i": i, "view_j": j, "n_matches": 0, "n_ransac": 0, "n_cheirality": 0, "n_in_image": 0,
               "n_inliers": 0, "raw_sum": 0.0, "inlier_sum": 0.0, "is_edge": 0, "n_foreign": 0,
               "angle_deg": float("nan")}
    if i == j or not (0 <= i < scene.n_views and 0 <= j < scene.n_views):
        return PanelResult(numbers=numbers, figure=_blank_figure(f"pick two different views in [0, {scene.n_views})"),
                           table=f"views {i} and {j}: pick two different views")
    numbers.update(n_foreign=int(scene.gt_outlier[[i, j]].sum()) if scene.gt_outlier is not None else 0,
                   angle_deg=_viewing_angle_deg(scene.gt_cam_from_world, i, j))
    names = [str(s) for s in scene.view_names]
    pair = scene.pair_lookup().get((i, j))
    check, rows = None, np.zeros(0, np.int64)
    if pair is not None:
        rows = np.arange(scene.n_matches)[scene.match_rows(pair)]
        check = verify_pair(scene, pair, verification.intrinsics, config)
        conf = scene.match_conf[rows]
        numbers.update(n_matches=len(rows), n_ransac=int(check.ransac.sum()),
                       n_cheirality=int(check.cheirality.sum()), n_in_image=int(check.in_image.sum()),
                       n_inliers=int(check.inlier.sum()), raw_sum=float(conf.sum()),
                       inlier_sum=float(conf[check.inlier].sum()))
        numbers["is_edge"] = int(numbers["inlier_sum"] > config.conf_threshold)
    angle = numbers["angle_deg"]
    kind = "foreign view" if numbers["n_foreign"] == 1 else ("both foreign" if numbers["n_foreign"] == 2 else
                                                             (f"{angle:.0f}° apart" if np.isfinite(angle) else ""))
    title = (f"views {i} ({names[i]}) and {j} ({names[j]}), {kind}: {numbers['n_matches']} matches, "
             f"sum {numbers['raw_sum']:.0f} -> inliers {numbers['inlier_sum']:.0f} "
             f"({'edge' if numbers['is_edge'] else 'no edge'} at {config.conf_threshold:g})")
    stage = figures.verification_stage(check) if check is not None else np.zeros(0, np.int64)
    if images is not None:
        xy_i = scene.kp_xy[scene.match_kp[rows, 0]]
        xy_j = scene.kp_xy[scene.match_kp[rows, 1]]
        fig = figures.image_matches(images[i], images[j], xy_i, xy_j, stage=stage, max_lines=int(max_lines),
                                    labels=(names[i], names[j]), title=title, figsize=(11.0, 4.6))
    elif pair is not None:
        fig = figures.verification_lines(scene, pair, check, max_lines=int(max_lines), title=title,
                                         figsize=(11.0, 4.6))
    else:
        fig = _blank_figure(title)
    lines = [title, "",
             "stage        matches  (each keeps a subset of the one before)",
             f"all          {numbers['n_matches']:7d}",
             f"F-RANSAC     {numbers['n_ransac']:7d}",
             f"cheirality   {numbers['n_cheirality']:7d}",
             f"in image     {numbers['n_in_image']:7d}",
             f"inliers      {numbers['n_inliers']:7d}   confidence sum {numbers['inlier_sum']:.0f}"]
    return PanelResult(numbers=numbers, figure=fig, table="\n".join(lines))
