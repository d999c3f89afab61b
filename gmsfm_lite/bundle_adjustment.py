"""Bundle adjustment (BA): the paper's Eq. 2, MASt3R-SfM's refinement stage.

Unknowns: per view a pose ``cam_from_world`` (rotation, translation) and a focal
length, per keypoint a depth ``d`` along its pixel's ray — a sparse depth map.
A keypoint's world point is ``X = R^T (d K^-1 [x, 1] − t)``. Eq. 2 projects the
world point of each match's keypoint in view m into view n and vice versa:

    e_rep = Σ_(n,m)∈E Σ_p∈M_nm  c^p ( ρ(‖x_n^p − π_n(X_m^p)‖) + ρ(‖x_m^p − π_m(X_n^p)‖) )

with the robust kernel ``ρ`` (g = 0.5, as MASt3R-SfM) on pixel residuals and the
sum divided by ``Σ c^p``. Depths are optimised as logarithms, so they stay
positive. The principal point stays at the image centre unless asked otherwise.

:class:`BundleAdjuster` keeps the parameters between calls and can optimise any
subset of views with the rest held fixed — the engine of MSO (``mso.py``).
The reported error, e_rep in the figures, is the plain mean of the residual norms
in pixels over both directions (no weights, no kernel), which is what a reader
of "reprojection error" expects; a residual counts at most the image's diagonal, and a
point behind the camera it is projected into counts as that
(:func:`~gmsfm_lite.optim.reported_residuals`).

Two solvers minimise the same Eq. 2 over the same unknowns with the same gauge:
``BAConfig(solver="adam")``, the paper's first-order choice (the default), and
``solver="lm"``, Levenberg–Marquardt with the depths eliminated by the Schur
complement (``levenberg_marquardt.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
import torch
from tqdm.auto import tqdm

from .alignment import AlignmentResult
from .correspondences import Correspondences
from .errors import ConfigError
from .geometry import axis_angle_to_rotmat, intrinsics_matrix, nearest_rotation, rigid_matrix
from .levenberg_marquardt import (JACOBIAN_PRECISIONS, LMConfig, ReprojectionCameras, ReprojectionProblem,
                                  ReprojectionRows, SchurStructure, PP_RANGE, check_solver, jacobian_pattern,
                                  levenberg_marquardt, reduced_camera_pattern)
from .optim import (LazyAdam, ViewChunks, check_robust_exponent, cosine_lr, reported_residuals, resolve_device,
                    robust_kernel, robust_offset)
from .pointmaps import intrinsics_from_scene, principal_point_centre
from .scene import Scene


@dataclass(frozen=True)
class BAConfig:
    """Settings of the bundle adjustment.

    500 iterations as in the paper. MASt3R-SfM uses lr 0.01 for everything; here
    0.005 with a 20-step warm-up, and the focal at 0.2 x that rate, measured on the
    synthetic scenes: at 0.01 Adam's ±lr steps push an exact start off by ~0.1°
    and slide the focal along the focal/depth valley (``docs/optimisation.md``).

    ``solver="lm"``: Levenberg–Marquardt (``lm`` its settings; ``iterations`` is then its
    cap, and the learning-rate fields are unused). It optimises pose, focal and depths (and the
    principal point with ``optimize_principal_point``, within ``PP_RANGE`` of the image centre),
    not a shared focal.
    """

    iterations: int = 500
    lr: float = 0.005
    robust_g: float = 0.5
    shared_focal: bool = False
    optimize_focal: bool = True
    optimize_principal_point: bool = False
    betas: tuple[float, float] = (0.9, 0.9)
    warmup: int = 20
    focal_lr_scale: float = 0.2
    solver: str = "adam"
    lm: LMConfig = LMConfig()

    def __post_init__(self):
        if self.iterations < 0:
            raise ConfigError(f"iterations must be >= 0, got {self.iterations}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        check_robust_exponent(self.robust_g, "BAConfig.robust_g")
        check_solver(self.solver)
        if self.solver == "lm" and self.shared_focal:
            raise ConfigError("solver 'lm' optimises a focal per view: use solver 'adam' for shared_focal")


@dataclass
class BAResult:
    """Outcome of :func:`bundle_adjust`.

    Attributes:
        cam_from_world: (N, 4, 4) (NaN for views not adjusted).
        K: (N, 3, 3) intrinsics (NaN for views not adjusted).
        depth: (K,) keypoint depths in world units (NaN for keypoints in no match).
        error_history: e_rep (mean px) at each iteration, before its step.
        final_error: e_rep after the last step.
        seconds: wall time.
        step_seconds: wall time from the optimiser's start to the end of each step
            (with ``error_history``: e_rep against time, Adam vs LM).
        solver: "adam" or "lm".
    """

    cam_from_world: np.ndarray
    K: np.ndarray
    depth: np.ndarray
    error_history: list[float] = field(default_factory=list)
    final_error: float = float("nan")
    seconds: float = 0.0
    step_seconds: list[float] = field(default_factory=list)
    solver: str = "adam"


class _LMPlan(NamedTuple):
    """One LM sub-problem's rows and structure, in its own numbering: ``views`` (n,) and ``kps`` (k,) are the
    adjuster's views and keypoint columns it holds; ``kv`` (k,) each keypoint's view in that numbering."""

    rows: ReprojectionRows
    structure: SchurStructure
    views: torch.Tensor
    kps: torch.Tensor
    kv: torch.Tensor


class BundleAdjuster:
    """The parameters of Eq. 2 for the views ``views``, optimisable piece by piece.

    Args:
        scene: keypoints and image sizes.
        corr: the matches of Eq. 2 (only those between ``views`` are used).
        cam_from_world: (N, 4, 4) start poses (rows outside ``views`` ignored).
        K: (N, 3, 3) start intrinsics (focal ``K[0, 0]``, principal point ``K[:2, 2]``).
        depth: (K,) start depths of the keypoints (world units, > 0 where used).
        views: the views that take part.
        config: learning rate, kernel, focal options.
        device: torch device.
    """

    def __init__(self, scene: Scene, corr: Correspondences, cam_from_world: np.ndarray, K: np.ndarray,
                 depth: np.ndarray, views, config: BAConfig = BAConfig(), device=None):
        self.scene, self.config = scene, config
        self.dev = dev = resolve_device(device)
        n = scene.n_views
        self.views = np.asarray(sorted(set(np.asarray(views, dtype=np.int64).tolist())), dtype=np.int64)
        self.corr = corr.select(corr.within(self.views))
        ka, kb = self.corr.kp_a, self.corr.kp_b
        self.used_kp, inverse = np.unique(np.concatenate([ka, kb]), return_inverse=True)
        kv = scene.keypoint_view()[self.used_kp]
        if not (np.asarray(depth)[self.used_kp] > 0).all():
            raise ConfigError("every keypoint in a match needs a positive start depth")
        f32 = torch.float32
        self._ia, self._ib = inverse[: len(ka)], inverse[len(ka):]
        self._kv = torch.tensor(kv, device=dev)
        self._kp_chunks = ViewChunks(kv)  # used_kp is sorted, hence sorted by view
        self._xy = torch.tensor(scene.kp_xy[self.used_kp].T.copy(), dtype=f32, device=dev)  # (2, Ku)
        self._row_cache: dict = {}
        self._lm_cache: dict = {}

        safe = np.where(np.isfinite(cam_from_world).all((1, 2))[:, None, None], cam_from_world, np.eye(4))
        self._R_base = torch.tensor(safe[:, :3, :3], dtype=f32, device=dev)
        self._rotvec = torch.zeros((n, 3), dtype=f32, device=dev, requires_grad=True)
        self._t = torch.tensor(safe[:, :3, 3], dtype=f32, device=dev, requires_grad=True)
        K = np.asarray(K, dtype=np.float64)
        focal = K[:, 0, 0]
        f0 = np.where(np.isfinite(focal), focal, 1.0)
        if config.shared_focal:
            f0 = np.full(n, np.exp(np.mean(np.log(f0[self.views]))))
        self._logf = torch.tensor(np.log(f0), dtype=f32, device=dev, requires_grad=True)
        centre = np.array([principal_point_centre(size) for size in scene.image_sizes])
        pp = np.where(np.isfinite(K[:, :2, 2]), K[:, :2, 2], centre)  # (N, 2)
        # the principal point is optimised in units of the image's longer side, as MASt3R-SfM
        # normalises it: in pixels, a step of lr would move it by thousandths of a pixel
        self._pp_unit = torch.tensor(scene.image_sizes.max(1)[:, None], dtype=f32, device=dev)
        self._pp = torch.tensor(pp / scene.image_sizes.max(1)[:, None], dtype=f32, device=dev, requires_grad=True)
        self._pp_centre = torch.tensor(centre.T, dtype=torch.float64, device=dev)  # (2, N): LM's box is about it
        # (N,) what one residual counts at most in e_rep (optim.reported_residuals)
        self._diagonal = torch.tensor(np.hypot(*scene.image_sizes.T.astype(np.float64)), dtype=f32, device=dev)
        self._logd = torch.tensor(np.log(np.asarray(depth)[self.used_kp]), dtype=f32, device=dev, requires_grad=True)
        self._logd_start = torch.tensor(np.log(np.asarray(depth)[self.used_kp]), dtype=torch.float64, device=dev)
        # rows of _rotvec, _t, _logf, _pp are views; rows of _logd are keypoints
        self._adam = LazyAdam([self._rotvec, self._t, self._logf, self._logd, self._pp], config.betas,
                              warmup=config.warmup)
        self.iterations_done = 0

    # -- model -------------------------------------------------------------------------
    def _params(self):
        """Current R (N,3,3), t (N,3), f (N,), pp (2,N), log-depth (Ku,)."""
        R = axis_angle_to_rotmat(self._rotvec) @ self._R_base
        logf = self._logf
        if self.config.shared_focal:
            logf = logf[self.views].mean().expand(self.scene.n_views)
        return R, self._t, torch.exp(logf), (self._pp * self._pp_unit).T, self._logd

    def _world_points(self, params) -> torch.Tensor:
        """World point of every used keypoint, ``R^T (d K^-1 [x, 1] - t)``, as columns. (3, Ku)"""
        R, t, f, pp, logd = params
        kv = self._kv
        d_over_f = torch.exp(logd) / f.index_select(0, kv)
        pk = pp.index_select(1, kv)
        d = torch.exp(logd)
        X_cam = torch.stack([(self._xy[0] - pk[0]) * d_over_f, (self._xy[1] - pk[1]) * d_over_f, d])
        return self._kp_chunks.rigid(R, t, X_cam, inverse=True)

    def _plan(self, rows: np.ndarray):
        """Both residual directions of match ``rows`` as one list, sorted by the view projected into.

        Row r of the list projects the world point of keypoint ``src[r]`` into view
        ``chunks`` assigns it to and compares with pixel ``observed[r]``; ``weight[r]``
        is its ``c^p / Σ c^p``, ``max_residual[r]`` the diagonal of that view's image (what the
        row counts at most in e_rep). Sorting by view makes the projection one dense product
        per view. Cached for the last few row sets (MSO switches sets per stage, and its
        trace evaluates another set after every step).
        """
        key = rows.tobytes()
        if key not in self._row_cache:
            src, dst, view, conf = self._directions(rows)
            order = np.argsort(view, kind="stable")
            dev = self.dev
            chunks = ViewChunks(view[order])
            _make_room(self._row_cache)
            row_view = chunks.row_view(dev)
            self._row_cache[key] = (
                torch.tensor(src[order], device=dev),
                self._xy.index_select(1, torch.tensor(dst[order], device=dev)),
                chunks,
                torch.tensor(conf[order] / max(conf.sum() / 2, 1e-12), dtype=torch.float32, device=dev),
                row_view,
                self._diagonal.index_select(0, row_view),
            )
        return self._row_cache[key]

    def _directions(self, rows: np.ndarray):
        """Both directions of match ``rows``: source keypoint, observed keypoint (columns of the
        used keypoints), view projected into, confidence — each (2 len(rows),)."""
        src = np.concatenate([self._ib[rows], self._ia[rows]])
        dst = np.concatenate([self._ia[rows], self._ib[rows]])
        view = np.concatenate([self.corr.view_a[rows], self.corr.view_b[rows]])
        return src, dst, view, np.tile(self.corr.conf[rows], 2)

    def _lm_plan(self, rows: np.ndarray, compact: bool = True) -> "_LMPlan":
        """Match ``rows`` as LM's float64 :class:`ReprojectionRows` and their Schur structure (cached).

        ``compact``: the problem holds only the views and keypoints the rows touch, renumbered in
        order. A Neighbor run of MSO then costs what its own views and matches cost, not the whole
        scene's (the reduced camera system is dense in the views: N² blocks). The renumbering keeps
        the order, so a step is the one over every view up to rounding (a test holds it to 1e-9).
        """
        key = (rows.tobytes(), compact)
        if key not in self._lm_cache:
            src, dst, view, conf = self._directions(rows)
            kv_all = self.scene.keypoint_view()[self.used_kp]
            if compact:
                kps = np.unique(src)
                views = np.unique(np.concatenate([kv_all[kps], view]))
            else:
                kps, views = np.arange(len(self.used_kp)), np.arange(self.scene.n_views)
            kv = np.searchsorted(views, kv_all[kps])
            src_local, view_local = np.searchsorted(kps, src), np.searchsorted(views, view)
            n, dev = len(views), self.dev
            pair_keys = view_local * n + kv[src_local]
            order = np.argsort(pair_keys, kind="stable")
            observed = self.scene.kp_xy[self.used_kp[dst[order]]].T
            lm_rows = ReprojectionRows(
                src=torch.tensor(src_local[order], device=dev), view_src=torch.tensor(kv[src_local[order]], device=dev),
                view_dst=torch.tensor(view_local[order], device=dev),
                observed=torch.tensor(observed, dtype=torch.float64, device=dev),
                weight=torch.tensor(conf[order] / max(conf.sum() / 2, 1e-12), dtype=torch.float64, device=dev),
                pair=torch.tensor(pair_keys[order], device=dev), pair_keys=pair_keys[order],
                max_residual=self._diagonal.to(torch.float64)[torch.tensor(view[order], device=dev)])
            # room for the plans of about one whole problem's rows: keeping every sub-problem of an MSO
            # cycle (about 5 times the rows) saved 4 % of the time at 176 views and cost 25 % more memory
            while self._lm_cache and sum(len(c.rows.src) for c in self._lm_cache.values()) + 2 * len(rows) > \
                    2 * len(self.corr):
                self._lm_cache.pop(next(iter(self._lm_cache)))
            self._lm_cache[key] = _LMPlan(lm_rows, SchurStructure(lm_rows, kv, n, dev),
                                          torch.tensor(views, device=dev), torch.tensor(kps, device=dev),
                                          torch.tensor(kv, device=dev))
        return self._lm_cache[key]

    def _loss_and_residuals(self, plan, params):
        """Eq. 2 (normalised, robust) and the pixel residual norms (2R,) of both directions, for a ``_plan``,
        as e_rep counts them (:func:`~gmsfm_lite.optim.reported_residuals`)."""
        R, t, f, pp, _ = params
        src, observed, chunks, weight, row_view, max_residual = plan
        Y = chunks.rigid(R, t, self._world_points(params).index_select(1, src))  # index_select: backward is index_add
        loss, r = ReprojectionLoss.apply(Y, f, pp, observed, weight, row_view, chunks, self.config.robust_g)
        return loss, reported_residuals(r, Y[2].detach(), max_residual)

    def _masks(self, free_views, fixed_views):
        free = np.zeros(self.scene.n_views, bool)
        free[np.asarray(free_views, dtype=np.int64)] = True
        pose = free.copy()
        pose[np.asarray(fixed_views, dtype=np.int64)] = False
        return torch.tensor(free, device=self.dev), torch.tensor(pose, device=self.dev)

    def _step_rows(self, plan, free_views, fixed_views):
        """Which rows step: pose (N,), focal (N,), principal point (N,), depth (Ku,) bool.

        Only what a match of the plan uses steps: a parameter without a term there has zero
        gradient, and Adam would still drift it along its stale momentum. The plan lists every
        used keypoint (``src``, both directions) and every view projected into (``chunks``).
        """
        src, _, chunks, *_ = plan
        free, pose = self._masks(np.intersect1d(np.asarray(free_views, dtype=np.int64), chunks.views), fixed_views)
        kp_used = torch.zeros(len(self.used_kp), dtype=torch.bool, device=self.dev)
        kp_used[src] = True
        focal_rows = free if self.config.optimize_focal else torch.zeros_like(free)
        pp_rows = free if self.config.optimize_principal_point else torch.zeros_like(free)
        return pose, focal_rows, pp_rows, free[self._kv] & kp_used

    # -- public -----------------------------------------------------------------------
    @torch.no_grad()
    def cameras_float64(self) -> ReprojectionCameras:
        """The current cameras, depths and keypoints as float64 :class:`ReprojectionCameras` (what LM steps)."""
        f64 = torch.float64  # _rotvec is zero between calls (``_bake``), so the rotations are _R_base
        return ReprojectionCameras(
            R=self._R_base.to(f64), t=self._t.detach().to(f64), logf=self._logf.detach().to(f64),
            pp=(self._pp * self._pp_unit).T.detach().to(f64), logd=self._logd.detach().to(f64),
            xy=torch.tensor(self.scene.kp_xy[self.used_kp].T, dtype=f64, device=self.dev), kv=self._kv)

    def rows_within(self, views) -> np.ndarray:
        """Indices of this adjuster's matches whose two views are both in ``views``."""
        return np.flatnonzero(self.corr.within(views))

    def rows_touching(self, views) -> np.ndarray:
        """Indices of this adjuster's matches with at least one view in ``views``."""
        return np.flatnonzero(self.corr.touching(views))

    @torch.no_grad()
    def mean_error(self, rows=None) -> float:
        """e_rep in pixels (mean residual norm, both directions) over match ``rows`` (default all)."""
        rows = np.arange(len(self.corr)) if rows is None else np.asarray(rows, dtype=np.int64)
        if len(rows) == 0:
            return float("nan")
        return float(self._loss_and_residuals(self._plan(rows), self._params())[1].mean())

    def sparsity(self, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """What LM's linear algebra looks like over match ``rows`` (default all), for drawing.

        Returns ``(jacobian, reduced)``: the Jacobian's non-zeros as (2, nnz) (residual
        direction, parameter) coordinates — 7 columns per view, then one per keypoint
        depth (:func:`~gmsfm_lite.levenberg_marquardt.jacobian_pattern`) — and the (N, N)
        bool block pattern of the reduced camera system after the Schur complement.
        """
        rows = np.arange(len(self.corr)) if rows is None else np.asarray(rows, dtype=np.int64)
        plan = self._lm_plan(rows, compact=False)
        n = self.scene.n_views
        return jacobian_pattern(plan.rows, n), reduced_camera_pattern(plan.rows, plan.structure, n)

    @torch.no_grad()
    def cost(self, rows=None) -> float:
        """Eq. 2 itself (confidence-weighted robust kernel, normalised) over match ``rows`` (default all)."""
        rows = np.arange(len(self.corr)) if rows is None else np.asarray(rows, dtype=np.int64)
        return float(self._loss_and_residuals(self._plan(rows), self._params())[0]) if len(rows) else float("nan")

    def optimize(self, iterations: int, rows=None, free_views=None, fixed_views=(), lr: Callable[[int], float] | None = None,
                 stop: Callable[[list[float]], bool] | None = None, on_step: Callable[[float], None] | None = None,
                 progress: bool = False, desc: str = "bundle adjustment (Eq. 2)") -> list[float]:
        """Run the configured solver on Eq. 2 restricted to match ``rows``, moving only ``free_views``.

        With ``solver="lm"`` each step is one Levenberg–Marquardt iteration (at most
        ``iterations``, fewer once it converges; ``lr`` is unused) and moves the same rows
        as Adam would. With Adam, the optimiser is a :class:`~gmsfm_lite.optim.LazyAdam` kept for the adjuster's
        life: only the rows of this sub-problem step (the poses of ``free_views`` minus
        ``fixed_views``, their focals and their keypoints' depths, each only if a match of
        ``rows`` uses it), everything else stays bit-for-bit put, and each row keeps its
        moments from earlier calls.

        Args:
            iterations: at most this many steps.
            rows: match indices (see :meth:`rows_within`); default all.
            free_views: views whose pose, focal and depths move; default all views.
            fixed_views: views of ``free_views`` whose *pose* is held (the gauge).
            lr: learning rate per step index of this call; default cosine decay from ``config.lr``
                (each row also warms up over its own first ``config.warmup`` steps).
            stop: called with the error history after each step; True ends the call.
            on_step: called with e_rep after each step (e.g. to record a global trace).

        Returns:
            e_rep (mean px over ``rows``) before each step.
        """
        if rows is None:
            rows = np.arange(len(self.corr))
        if free_views is None:
            free_views = self.views
        rows = np.asarray(rows, dtype=np.int64)
        history: list[float] = []
        if len(rows) == 0:
            return history
        plan = self._plan(rows)
        pose, focal_rows, pp_rows, depth_rows = self._step_rows(plan, free_views, fixed_views)
        if self.config.solver == "lm":
            return self._optimize_lm(iterations, rows, pose, focal_rows, pp_rows, depth_rows, stop, on_step, progress,
                                     desc)
        step_rows = [pose, pose, focal_rows, depth_rows, pp_rows]
        schedule = lr or (lambda i: cosine_lr(self.config.lr, i, iterations))
        for it in tqdm(range(iterations), desc=desc, disable=not progress, leave=False):
            base = schedule(it)
            loss, r = self._loss_and_residuals(plan, self._params())
            for p in self._adam.params:
                p.grad = None
            loss.backward()
            self._adam.step([base, base, base * self.config.focal_lr_scale, base, base], step_rows)
            history.append(float(r.detach().mean()))
            self.iterations_done += 1
            if on_step is not None:
                on_step(history[-1])
            if stop is not None and stop(history):
                break
        self._bake(pose)
        return history

    def _optimize_lm(self, iterations, rows, pose, focal_rows, pp_rows, depth_rows, stop, on_step, progress, desc):
        """:meth:`optimize` with Levenberg–Marquardt: float64 copies of the parameters are
        stepped and written back after every step (so ``on_step`` sees the new state)."""
        plan = self._lm_plan(rows)
        v, k = plan.views, plan.kps
        full = self.cameras_float64()
        cams = ReprojectionCameras(R=full.R[v], t=full.t[v], logf=full.logf[v], pp=full.pp[:, v], logd=full.logd[k],
                                   xy=full.xy[:, k], kv=plan.kv)
        # (n, 7): rotation, translation, log focal; (n, 9) with the principal point's x and y
        camera_free = torch.stack([pose] * 6 + [focal_rows] + [pp_rows] * (2 * self.config.optimize_principal_point),
                                  1)[v]
        pp_box = None
        if self.config.optimize_principal_point:
            centre, half = self._pp_centre[:, v], PP_RANGE * self._pp_unit[v, 0].to(torch.float64)
            pp_box = (centre - half, centre + half)
        problem = ReprojectionProblem(cams, plan.rows, camera_free, depth_rows[k], self.config.robust_g,
                                      plan.structure, self._logd_start[k],
                                      JACOBIAN_PRECISIONS[self.config.lm.jacobian_precision], pp_box)

        def after_step(err):
            with torch.no_grad():
                c = problem.cams
                R = self._R_base.clone()
                R[v] = c.R.to(torch.float32)
                self._R_base = R
                self._t[v] = c.t.to(self._t.dtype)
                self._logf[v] = c.logf.to(self._logf.dtype)
                self._logd[k] = c.logd.to(self._logd.dtype)
                if self.config.optimize_principal_point:
                    self._pp[v] = (c.pp.T / self._pp_unit[v].to(torch.float64)).to(self._pp.dtype)
            self.iterations_done += 1
            if on_step is not None:
                on_step(err)

        return levenberg_marquardt(problem, iterations, self.config.lm, stop=stop, on_step=after_step,
                                   progress=progress, desc=desc.replace("bundle adjustment", "bundle adjustment, LM"))

    @torch.no_grad()
    def _bake(self, free_pose: torch.Tensor):
        """Fold the rotation increments of the moved views into their base rotations.

        Only those views are touched, so a fixed view stays bit-for-bit the same; a
        product of two rotations stays orthonormal to float precision.
        """
        R = axis_angle_to_rotmat(self._rotvec) @ self._R_base
        self._R_base = torch.where(free_pose[:, None, None], R, self._R_base)
        self._rotvec.zero_()

    # -- read out ----------------------------------------------------------------------
    @torch.no_grad()
    def cam_from_world(self) -> np.ndarray:
        """(N, 4, 4); NaN for views not in this adjuster."""
        R, t, *_ = self._params()
        out = np.full((self.scene.n_views, 4, 4), np.nan)
        out[self.views] = rigid_matrix(nearest_rotation(R.double().cpu().numpy()), t.double().cpu().numpy())[self.views]
        return out

    @torch.no_grad()
    def intrinsics(self) -> np.ndarray:
        """(N, 3, 3); NaN for views not in this adjuster."""
        f = self._params()[2].double().cpu().numpy()
        pp = (self._pp * self._pp_unit).double().cpu().numpy()
        K = np.full((self.scene.n_views, 3, 3), np.nan)
        K[self.views] = intrinsics_matrix(f, f, pp[:, 0], pp[:, 1])[self.views]
        return K

    @torch.no_grad()
    def depths(self) -> np.ndarray:
        """(K,) keypoint depths; NaN for keypoints in no match of this adjuster."""
        out = np.full(self.scene.n_keypoints, np.nan)
        out[self.used_kp] = torch.exp(self._logd).double().cpu().numpy()
        return out

    @torch.no_grad()
    def world_points(self) -> np.ndarray:
        """(K, 3) world point of every keypoint in a match (NaN elsewhere)."""
        out = np.full((self.scene.n_keypoints, 3), np.nan)
        out[self.used_kp] = self._world_points(self._params()).T.double().cpu().numpy()
        return out


class ReprojectionLoss(torch.autograd.Function):
    """``Σ_r w_r ρ(‖x_r − π(Y_r)‖)`` with its gradient written out (the BA hot spot).

    ``π(Y) = f · (Y_x, Y_y)/Y_z + pp`` is the pinhole projection of a point Y given
    in the camera frame of the view it is projected into. With ``e = x − π(Y)``,
    ``r = ‖e‖``, ``g_e = ∂L/∂π = −w ρ'(r) e / r`` and ρ the robust kernel, the chain rule gives

        ∂L/∂Y_x = g_ex f / Y_z        ∂L/∂Y_y = g_ey f / Y_z
        ∂L/∂Y_z = −(g_ex f Y_x + g_ey f Y_y) / Y_z²
        ∂L/∂f   = Σ (g_ex Y_x + g_ey Y_y) / Y_z     ∂L/∂pp = Σ g_e     (sums per view)

    Written by hand this is a dozen array operations instead of the many autograd
    would record; ``tests/test_bundle_adjustment.py`` checks it with ``gradcheck``.

    Inputs: Y (3, R) camera-frame points, f (N,), pp (2, N), observed (2, R), weight (R,),
    view (R,) int64, chunks (the :class:`~gmsfm_lite.optim.ViewChunks` the points are
    sorted by), g (kernel exponent).
    Returns: (loss, residual norms (R,) — not differentiable).
    """

    @staticmethod
    def forward(ctx, Y, f, pp, observed, weight, view, chunks, g):
        z = Y[2].clamp(min=1e-6)
        fr = f.index_select(0, view)
        px, py = Y[0] / z, Y[1] / z
        ppr = pp.index_select(1, view)
        ex = observed[0] - (fr * px + ppr[0])
        ey = observed[1] - (fr * py + ppr[1])
        r = torch.sqrt(ex * ex + ey * ey)
        o = robust_offset(g)   # kept for the backward pass
        loss = (weight * robust_kernel(r, g)).sum()
        ctx.save_for_backward(ex, ey, r, z, fr, px, py, weight)
        ctx.g, ctx.o, ctx.n_views, ctx.chunks = g, o, f.shape[0], chunks
        ctx.mark_non_differentiable(r)
        return loss, r

    @staticmethod
    def backward(ctx, grad_loss, _grad_r):
        ex, ey, r, z, fr, px, py, weight = ctx.saved_tensors
        g, o = ctx.g, ctx.o
        # ∂L/∂π = −w ρ'(r) e / r, with e / r := 0 at r = 0
        coef = -grad_loss * weight * g * (r + o) ** (g - 1.0) / r.clamp(min=1e-12)
        gx, gy = coef * ex, coef * ey
        f_over_z = fr / z
        dY = torch.stack([gx * f_over_z, gy * f_over_z, -(gx * px + gy * py) * f_over_z])
        df = ctx.chunks.sum_per_view(gx * px + gy * py, ctx.n_views)
        dpp = ctx.chunks.sum_per_view(torch.stack([gx, gy]), ctx.n_views)
        return dY, df, dpp, None, None, None, None, None


def _make_room(cache: dict, size: int = 3) -> None:
    """Drop the oldest entries of a per-row-set cache (a run's rows and MSO's trace rows: keep a few)."""
    while len(cache) >= size:
        cache.pop(next(iter(cache)))


def start_from_alignment(scene: Scene, alignment: AlignmentResult, intrinsics: np.ndarray | None = None):
    """BA start values from GA: poses, pointmap intrinsics, depths ``scale · z`` of the pointmaps.

    Returns ``(cam_from_world (N,4,4), K (N,3,3), depth (K,))``: intrinsics from the
    pointmaps (:func:`~gmsfm_lite.pointmaps.intrinsics_from_scene`; pass them as
    ``intrinsics`` (N, 3, 3) where already computed — GVP's verification holds them). A
    keypoint whose pointmap is invalid (z <= 0) starts at its view's median depth;
    keypoints of views GA did not align get NaN.
    """
    K = intrinsics_from_scene(scene) if intrinsics is None else intrinsics.copy()
    kv = scene.keypoint_view()
    z = scene.kp_pts3d[:, 2]
    depth = np.where(z > 0, z, np.nan) * alignment.scale[kv]
    for v in np.flatnonzero(alignment.aligned):
        rows = np.arange(scene.kp_offsets[v], scene.kp_offsets[v + 1])
        missing = rows[np.isnan(depth[rows])]
        if len(missing):
            valid = depth[rows][~np.isnan(depth[rows])]
            depth[missing] = np.median(valid) if len(valid) else alignment.scale[v]
    return alignment.cam_from_world, K, depth


def bundle_adjust(scene: Scene, corr: Correspondences, alignment: AlignmentResult, config: BAConfig = BAConfig(),
                  device=None, progress: bool = False,
                  intrinsics: np.ndarray | None = None) -> tuple[BAResult, BundleAdjuster]:
    """Single-stage BA of Eq. 2 over all aligned views (MASt3R-SfM's refinement).

    The GA anchor's pose is held to fix the gauge. Returns the result and the
    adjuster (for further stages or inspection). ``intrinsics``: as for
    :func:`start_from_alignment`.
    """
    t0 = time.perf_counter()
    views = np.flatnonzero(alignment.aligned)
    cam_from_world, K, depth = start_from_alignment(scene, alignment, intrinsics)
    ba = BundleAdjuster(scene, corr, cam_from_world, K, depth, views, config, device)
    step_seconds: list[float] = []
    history = ba.optimize(config.iterations, fixed_views=[alignment.anchor], progress=progress,
                          on_step=lambda _e: step_seconds.append(time.perf_counter() - t0))
    result = BAResult(cam_from_world=ba.cam_from_world(), K=ba.intrinsics(), depth=ba.depths(),
                      error_history=history, final_error=ba.mean_error(), seconds=time.perf_counter() - t0,
                      step_seconds=step_seconds, solver=config.solver)
    return result, ba
