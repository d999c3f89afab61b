"""The methods, end to end: front-end scene -> [GVP] -> GA (Eq. 1) -> BA (Eq. 2) or MSO.

``run(scene, method)`` is the one library call behind ``gmsfm-lite run`` and the
notebooks. Methods:

=================  ====  =============  =========================================
method             GVP   optimiser      what it is
=================  ====  =============  =========================================
mast3r-sfm         no    single-stage   the baseline: every pair, every match
=================  ====  =============  =========================================
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .alignment import AlignmentConfig, AlignmentResult, global_alignment
from .bundle_adjustment import BAConfig, bundle_adjust
from .correspondences import Correspondences
from .errors import ConfigError
from .metrics import evaluate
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
}


@dataclass(frozen=True)
class PipelineConfig:
    """Every setting of a run (defaults: the paper's)."""

    alignment: AlignmentConfig = AlignmentConfig()
    ba: BAConfig = BAConfig()


@dataclass
class RunResult:
    """What :func:`run` returns.

    Attributes:
        method: the method's name.
        reconstruction: cameras, registered/pruned flags, points.
        history: ``ga_loss`` (Eq. 1 per iteration), ``ba_error`` (e_rep px per iteration).
        timings: seconds per step and ``total``.
        alignment: the GA result (for inspection).
        metrics: :func:`~gmsfm_lite.metrics.evaluate` when the scene has ground truth, else {}.
    """

    method: str
    reconstruction: Reconstruction
    history: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    alignment: AlignmentResult | None = None
    metrics: dict = field(default_factory=dict)


def run(scene: Scene, method: str = "mast3r-sfm", config: PipelineConfig = PipelineConfig(),
        device=None, progress: bool = False) -> RunResult:
    """Run ``method`` (see :data:`METHODS`) on ``scene``; evaluate if it has ground truth."""
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose from {sorted(METHODS)}")
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    corr = Correspondences.from_scene(scene)
    pruned = np.zeros(scene.n_views, bool)

    t0 = time.perf_counter()
    alignment = global_alignment(scene, corr, config.alignment, device=device, progress=progress)
    timings["global_alignment"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    ba_result, adjuster = bundle_adjust(scene, corr, alignment, config.ba, device=device, progress=progress)
    timings["bundle_adjustment"] = time.perf_counter() - t0
    history = {"ga_loss": alignment.loss_history, "ba_error": ba_result.error_history,
               "ba_final_error": ba_result.final_error}

    registered = alignment.aligned & ~pruned
    recon = build_reconstruction(scene, ba_result.cam_from_world, ba_result.K, registered, pruned,
                                 adjuster.world_points(), adjuster.corr.kp_a, adjuster.corr.kp_b)
    timings["total"] = time.perf_counter() - t_start
    return RunResult(method=method, reconstruction=recon, history=history, timings=timings,
                     alignment=alignment, metrics=evaluate(recon, scene))
