"""The methods, end to end: front-end scene -> [GVP] -> GA (Eq. 1) -> BA (Eq. 2) or MSO.

``run(scene, method)`` is the one library call behind ``gmsfm-lite run`` and the
notebooks. Methods:

=======================  ====  =============  =========================================
method                   GVP   optimiser      what it is
=======================  ====  =============  =========================================
mast3r-sfm               no    single-stage   the baseline: every pair, every match
mast3r-sfm+gvp           yes   single-stage   GVP's effect alone: kept views, verified edges
g-mast3r-sfm             yes   MSO            the paper's method (communities)
mast3r-sfm+mso           no    MSO            Table 2, "Ours" without GVP
mast3r-sfm+mso-random    no    MSO            Table 2, "Random" without GVP
g-mast3r-sfm-random      yes   MSO            Table 2, "Random" with GVP
=======================  ====  =============  =========================================

Without GVP, MSO's communities come from the same graph analysis on MASt3R's raw
pair confidences (edge where the sum exceeds the threshold), nothing pruned.
"Random" groups have the communities' sizes (``gvp.random_groups``).

After GVP the optimisers see only the kept views, the pairs that are edges of
the verified scene graph, and those pairs' verified matches: "rather than using
MASt3R outputs directly, we filter for geometrically consistent correspondences".

After Eq. 1, :mod:`~gmsfm_lite.folds` checks for views the alignment stacks though few of their
matches agree (repeated structure folding the scene) and warns (:func:`align`). With GVP, where one
bridge of the graph (an edge on no loop) has every stacked pair's two views on its two sides, that
edge is cut and Eq. 1 runs again without it; otherwise the check changes nothing.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .alignment import AlignmentConfig, AlignmentResult, global_alignment
from .bundle_adjustment import BAConfig, BundleAdjuster, bundle_adjust, start_from_alignment
from .correspondences import Correspondences
from .errors import ConfigError, GmsfmWarning, ReconstructionError
from .folds import (FoldCheckConfig, fold_bridge, fold_cut_warning, fold_warning, left_out_warning, refuted_edges,
                    stacked_pairs)
from .gvp import GVPConfig, GVPResult, graph_analysis, gvp, random_groups
from .mso import MSOConfig, multi_stage_optimize, plan_stages
from .metrics import evaluate, warn_unusable_ground_truth
from .optim import resolve_device
from .reconstruction import Reconstruction, build_reconstruction
from .scene import Scene


@dataclass(frozen=True)
class MethodSpec:
    gvp: bool
    optimizer: str  # "single" or "mso"
    selection: str | None = None  # "communities" or "random" (MSO view groups)
    description: str = ""


METHODS: dict[str, MethodSpec] = {
    "mast3r-sfm": MethodSpec(False, "single", None, "MASt3R-SfM: GA + BA on every pair and match"),
    "mast3r-sfm+gvp": MethodSpec(True, "single", None, "GVP, then MASt3R-SfM's GA + BA on the verified graph"),
    "g-mast3r-sfm": MethodSpec(True, "mso", "communities", "G-MASt3R-SfM: GVP, GA, MSO over the communities"),
    "mast3r-sfm+mso": MethodSpec(False, "mso", "communities", "MSO over raw-confidence communities, no GVP"),
    "mast3r-sfm+mso-random": MethodSpec(False, "mso", "random", "MSO over Random groups, no GVP"),
    "g-mast3r-sfm-random": MethodSpec(True, "mso", "random", "GVP, GA, MSO over Random groups"),
}


@dataclass(frozen=True)
class PipelineConfig:
    """Every setting of a run (defaults: the paper's).

    ``lm_where_focals_unknown``: where at least half of the views' focals are only a start that the front
    end left to Eq. 2 (:meth:`~gmsfm_lite.scene.Scene.focal_left_to_eq2`: photos without EXIF, perhaps of
    many cameras), Eq. 2 runs with LM whatever ``ba.solver`` says (:func:`solver_for`; Eq. 1 has no focal and
    keeps its solver). The command line's ``--solver auto``, its default; off here, so the library runs what it is told.
    """

    gvp: GVPConfig = GVPConfig()
    alignment: AlignmentConfig = AlignmentConfig()
    ba: BAConfig = BAConfig()
    mso: MSOConfig = MSOConfig()
    folds: FoldCheckConfig = FoldCheckConfig()
    lm_where_focals_unknown: bool = False


def solver_for(scene: Scene, config: PipelineConfig) -> tuple[PipelineConfig, str | None]:
    """``config`` with LM for Eq. 2 where ``config.lm_where_focals_unknown`` and the scene asks for it, and why
    (None where nothing changes).

    Why LM: Adam's small steps move a focal by a few per cent in 500 iterations, while the focals left to Eq. 2
    start 20–40 % off; on the multi-camera crops of templeRing and lund_door, from the images, Adam ends at
    AUC@5 1.7 and 8.2, LM at 85.7 and 97.0; on templeRing's crops all resized to one size, Adam 1.8, LM 88.4
    (``docs/real-images.md``, *Several cameras*).
    """
    left = int(scene.focal_left_to_eq2().sum())
    if not config.lm_where_focals_unknown or config.ba.solver == "lm" or config.ba.shared_focal \
            or 2 * left < scene.n_views:
        return config, None
    return replace(config, ba=replace(config.ba, solver="lm")), (
        f"{left} of {scene.n_views} views' focals are left to Eq. 2 by the front end (no EXIF focal, and a camera "
        "of their own or one known only by its files' size): Eq. 2 runs with LM, whose steps take a focal as far "
        "as it must go (--solver adam to keep Adam)")


@dataclass
class RunResult:
    """What :func:`run` returns.

    Attributes:
        method: the method's name.
        reconstruction: cameras, registered/pruned flags, points.
        history: ``ga_loss`` (Eq. 1 per iteration), ``ba_error`` (e_rep px over all matches after
            each iteration), ``ba_final_error``; for MSO also ``mso`` (the staged trace) and ``groups``.
        timings: seconds per step and ``total``.
        alignment: the GA result (for inspection).
        gvp: the GVP result (None for methods without GVP).
        metrics: :func:`~gmsfm_lite.metrics.evaluate` when the scene has ground truth, else {}.
        solver: the solver that ran each equation, ``{"global_alignment": ..., "bundle_adjustment": ...}``
            ("adam" or "lm"; for MSO the inner optimiser of its stages), and Eq. 1's ``"scale_gauge"``.
        stacked: the pairs Eq. 1 put in one place though few of their matches agree (:mod:`~gmsfm_lite.folds`;
            a fold by repeated structure), most overlapping first; empty when none.
    """

    method: str
    reconstruction: Reconstruction
    history: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    alignment: AlignmentResult | None = None
    gvp: GVPResult | None = None
    metrics: dict = field(default_factory=dict)
    solver: dict = field(default_factory=dict)
    stacked: list = field(default_factory=list)


def _view_groups(scene: Scene, spec: MethodSpec, config: PipelineConfig, gvp_result, corr, alignment):
    """MSO's view groups and the graph that defines their adjacency.

    With GVP: the kept communities of the verified graph. Without: Louvain on the
    graph of raw pair confidences (same threshold, resolution and seed), nothing
    pruned. "Random": groups of the same sizes by :func:`~gmsfm_lite.gvp.random_groups`
    on the pair confidences of the matches being optimised. Only aligned views count.
    """
    if gvp_result is not None:
        graph, communities = gvp_result.graph, gvp_result.kept_communities()
    else:
        graph, communities, *_ = graph_analysis(scene.n_views, scene.pair_index, scene.confidence_per_pair(), config.gvp)
    aligned = alignment.aligned
    groups = [[v for v in c if aligned[v]] for c in communities]
    groups = [g for g in groups if g]
    if spec.selection == "random":
        views = sorted(v for g in groups for v in g)
        groups = random_groups([len(g) for g in groups], np.array(views), scene.pair_index,
                               corr.pair_weights(scene.n_pairs), seed=config.mso.seed)
    return groups, graph


def prepare(scene: Scene, spec: MethodSpec, config: PipelineConfig, progress: bool = False, device=None):
    """Step 1: GVP (if the method has it) and the correspondences the optimisers will use.

    With GVP, where edges break the graph's loops, Eq. 1 without them decides which the optimisers
    leave out (:func:`~gmsfm_lite.folds.refuted_edges`; ``gvp_result.loop_refuted``, and a warning).

    Returns ``(gvp_result or None, correspondences, pruned (N,) bool, seconds)``.
    """
    t0 = time.perf_counter()
    gvp_result = gvp(scene, config.gvp, progress=progress) if spec.gvp else None
    if gvp_result is not None:
        gvp_result = replace(gvp_result, loop_refuted=refuted_edges(scene, gvp_result, config.alignment, config.folds,
                                                                    device, progress))
        if (note := left_out_warning(scene, gvp_result)) is not None:
            warnings.warn(note, GmsfmWarning, stacklevel=3)
    seconds = time.perf_counter() - t0 if spec.gvp else 0.0
    return (gvp_result, *optimiser_inputs(scene, gvp_result), seconds)


def align(scene: Scene, config: PipelineConfig, gvp_result: GVPResult | None, corr: Correspondences,
          pruned: np.ndarray, device=None, progress: bool = False, warn: bool = True):
    """Step 2: Eq. 1 (global alignment), and the fold check on its placement (:mod:`~gmsfm_lite.folds`).

    With GVP, where the check finds views stacked across the one bridge of the graph that relates them
    (:func:`~gmsfm_lite.folds.fold_bridge`), that edge is cut (``gvp_result.fold_cut``, a warning) and
    Eq. 1 runs again without it. Views still stacked are warned of. ``warn=False`` (the ablation's
    tables): no warning, and without GVP no check (it would change nothing).

    Returns ``(alignment, gvp_result, correspondences, stacked pairs, seconds)``; seconds:
    ``{"global_alignment": ..., "fold_check": ...}`` (a second Eq. 1 counts as alignment).
    """
    known = gvp_result.verification.intrinsics if gvp_result is not None else None  # GVP computed them
    seconds = {"global_alignment": 0.0, "fold_check": 0.0}

    def aligned_and_checked(corr):
        t0 = time.perf_counter()
        alignment = global_alignment(scene, corr, config.alignment, device=device, progress=progress)
        t1 = time.perf_counter()
        stacked = stacked_pairs(scene, alignment.world_from_cam, alignment.scale, alignment.aligned & ~pruned,
                                config.folds, known) if warn or gvp_result is not None else []
        seconds["global_alignment"] += t1 - t0
        seconds["fold_check"] += time.perf_counter() - t1
        return alignment, stacked

    alignment, stacked = aligned_and_checked(corr)
    if gvp_result is not None and (cut := fold_bridge(scene, np.unique(corr.pair), stacked)) is not None:
        if warn:
            warnings.warn(fold_cut_warning(scene, cut, len(stacked)), GmsfmWarning, stacklevel=3)
        mask = np.zeros(scene.n_pairs, bool)
        mask[cut] = True
        gvp_result = replace(gvp_result, fold_cut=mask)
        corr = gvp_result.correspondences(scene)
        alignment, stacked = aligned_and_checked(corr)
    n_left_out = int(gvp_result.loop_refuted.sum()) if gvp_result is not None else 0
    if warn and (note := fold_warning(scene, stacked, config.folds.max_support, n_left_out)) is not None:
        warnings.warn(note, GmsfmWarning, stacklevel=3)
    return alignment, gvp_result, corr, stacked, seconds


def optimiser_inputs(scene: Scene, gvp_result: GVPResult | None) -> tuple[Correspondences, np.ndarray]:
    """What the optimisers see after GVP (or without it): ``(correspondences, pruned (N,) bool)``.

    With GVP: the verified matches of the graph's edges and the pruned views; without:
    every match, nothing pruned.
    """
    if gvp_result is not None:
        return gvp_result.correspondences(scene), gvp_result.pruned
    return Correspondences.from_scene(scene), np.zeros(scene.n_views, bool)


def refine(scene: Scene, spec: MethodSpec, config: PipelineConfig, gvp_result, corr, alignment,
           device=None, progress: bool = False):
    """Step 3: bundle adjustment (Eq. 2), single-stage or MSO, from the GA result.

    Returns ``(adjuster, history)``; ``history`` holds ``ba_error`` and, for MSO,
    ``mso`` (the staged trace) and ``groups``.
    """
    history: dict = {}
    known = gvp_result.verification.intrinsics if gvp_result is not None else None  # GVP computed them
    if spec.optimizer == "single":
        ba_result, adjuster = bundle_adjust(scene, corr, alignment, config.ba, device=device, progress=progress,
                                            intrinsics=known)
        # e_rep after each step, as MSO's trace records it (error_history holds it before each step)
        history["ba_error"] = ba_result.error_history[1:] + [ba_result.final_error]
    else:
        groups, graph = _view_groups(scene, spec, config, gvp_result, corr, alignment)
        plan = plan_stages(groups, graph, alignment.anchor, len(np.flatnonzero(alignment.aligned)), config.mso)
        cam_from_world, K, depth = start_from_alignment(scene, alignment, known)
        adjuster = BundleAdjuster(scene, corr, cam_from_world, K, depth, np.flatnonzero(alignment.aligned),
                                  config.ba, device)
        trace = multi_stage_optimize(adjuster, plan, config.mso, progress=progress)
        history["ba_error"] = trace.global_error
        history["mso"] = trace.as_dict()
        history["groups"] = [[int(v) for v in g] for g in groups]
    history["ba_final_error"] = adjuster.mean_error()
    return adjuster, history


def check_method(method: str) -> None:
    """ConfigError unless ``method`` is one of :data:`METHODS`."""
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose from {sorted(METHODS)}")


def run(scene: Scene, method: str = "g-mast3r-sfm", config: PipelineConfig = PipelineConfig(),
        device=None, progress: bool = False) -> RunResult:
    """Run ``method`` (see :data:`METHODS`) on ``scene``; evaluate if it has ground truth."""
    check_method(method)
    spec = METHODS[method]
    device = resolve_device(device)  # a bad device string fails here, not after GVP
    if scene.n_matches == 0:
        raise ReconstructionError(f"the scene has {scene.n_views} view(s) and no match between any two: "
                                  "nothing to reconstruct")
    if not scene.match_conf.any():  # every step weighs matches by confidence: zero weight is no match
        raise ReconstructionError(f"every match confidence in the scene is 0 (match_conf, {scene.n_matches} "
                                  "matches): the optimisers weigh matches by confidence, so nothing can be aligned")
    warn_unusable_ground_truth(scene)  # before the work: the run goes ahead, without metrics
    config, _ = solver_for(scene, config)
    t_start = time.perf_counter()
    gvp_result, corr, pruned, gvp_seconds = prepare(scene, spec, config, progress, device)
    timings = {"gvp": gvp_seconds} if spec.gvp else {}
    alignment, gvp_result, corr, stacked, align_seconds = align(scene, config, gvp_result, corr, pruned, device, progress)
    timings.update(align_seconds)
    t0 = time.perf_counter()
    adjuster, history = refine(scene, spec, config, gvp_result, corr, alignment, device, progress)
    timings["mso" if spec.optimizer == "mso" else "bundle_adjustment"] = time.perf_counter() - t0
    history = {"ga_loss": alignment.loss_history, **history}
    recon = finish(scene, alignment, adjuster, pruned)
    _warn_unregistered(scene, corr, recon)
    timings["total"] = time.perf_counter() - t_start
    return RunResult(method=method, reconstruction=recon, history=history, timings=timings,
                     alignment=alignment, gvp=gvp_result, metrics=evaluate(recon, scene),
                     solver={"global_alignment": alignment.solver, "bundle_adjustment": adjuster.config.solver,
                             "scale_gauge": alignment.scale_gauge}, stacked=stacked)


def run_methods(scene: Scene, methods, config: PipelineConfig = PipelineConfig(), device=None,
                workers: int = 1) -> dict[str, RunResult]:
    """:func:`run` for each of ``methods`` on ``scene``: ``{method: RunResult}``, in the order given.

    ``workers`` >= 2 runs the methods at once in the session's worker processes
    (:mod:`~gmsfm_lite.parallel`: as many as the cores can run on this process's torch threads,
    :func:`~gmsfm_lite.parallel.worker_processes`); the results are the same as one after another,
    and each run's ``timings`` are its own wall time.
    """
    from .parallel import map_in_workers, worker_processes

    methods = list(methods)
    for method in methods:  # before any worker starts
        check_method(method)
    workers = worker_processes(workers)   # never more processes than the cores can run on torch's threads
    if workers == 1 or len(methods) == 1:
        return {m: run(scene, m, config, device) for m in methods}

    return dict(zip(methods, map_in_workers(run, [(scene, m, config, device) for m in methods], workers)))


def finish(scene: Scene, alignment: AlignmentResult, adjuster: BundleAdjuster, pruned: np.ndarray) -> Reconstruction:
    """Step 4: the reconstruction — registered = aligned and not pruned; points from tracks."""
    registered = alignment.aligned & ~pruned
    return build_reconstruction(scene, adjuster.cam_from_world(), adjuster.intrinsics(), registered, pruned,
                                adjuster.world_points(), adjuster.corr.kp_a, adjuster.corr.kp_b)


def _warn_unregistered(scene: Scene, corr: Correspondences, recon: Reconstruction) -> None:
    """A GmsfmWarning naming the views that are neither registered nor pruned, and why.

    Global alignment reconstructs only the views connected to its anchor through
    matched pairs; the others are counted here in groups (connected components of the
    pairs with matches among the views GVP kept).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    left = np.flatnonzero(~recon.registered & ~recon.pruned)
    if not len(left):
        return
    kept = ~recon.pruned
    i, j = scene.pair_index[corr.pair_weights(scene.n_pairs) > 0].T
    use = kept[i] & kept[j]
    graph = coo_matrix((np.ones(use.sum()), (i[use], j[use])), shape=(scene.n_views, scene.n_views))
    _, label = connected_components(graph, directed=False)
    groups = len(np.unique(label[kept]))
    names = ", ".join(str(n) for n in scene.view_names[left[:8]]) + (", ..." if len(left) > 8 else "")
    why = (f"the graph of matched pairs falls apart into {groups} disconnected groups and only the anchor's "
           f"group ({recon.n_registered} views) was reconstructed" if groups > 1 else "they could not be aligned")
    warnings.warn(f"{len(left)} of {scene.n_views} views left unregistered ({names}): {why}", GmsfmWarning,
                  stacklevel=3)
