"""Levenberg–Marquardt (LM) for Eq. 1 and Eq. 2: the second-order solver beside the paper's Adam.

What Ceres (COLMAP), GTSAM and g2o do for bundle adjustment: linearise the
residuals, solve the damped normal equations ``(J^T W J + μ D) δ = −J^T W e``,
keep the step if the cost fell, and adapt μ (Triggs et al., "Bundle Adjustment —
A Modern Synthesis", 2000; Agarwal et al., "Bundle Adjustment in the Large", 2010).
The objective and the unknowns are exactly the Adam optimisers' (``alignment.py``,
``bundle_adjustment.py``); only the way to the minimum differs.

* **Robust kernel** by iteratively re-weighted least squares (IRLS): a residual of
  norm r and confidence weight w gets the weight ``W = w ρ'(r) / r``. The kernels here,
  ``ρ(√s)``, are concave in ``s = r²``, so the weighted quadratic majorises the
  robust cost and a step that lowers the model lowers Eq. 1 / Eq. 2 too (the gain
  ratio below is measured on the true robust cost). ``ρ'(0) = 1``, so W grows like
  1/r near 0: r is floored (``MIN_RESIDUAL_*``) far below the noise.
* **Damping** (Marquardt's scaling, Nielsen's update): ``D = diag(J^T W J)``; after a
  step with gain ratio ϱ > 0, ``μ ← μ max(1/3, 1 − (2ϱ − 1)³)``, after a rejected one
  (or a Cholesky that fails: the damped system was not positive definite),
  ``μ ← ν μ``, ``ν ← 2ν``. One *iteration* linearises once and re-solves with a larger μ
  until a step is accepted (at most ``max_retries`` solves), so every iteration lowers
  the cost. Stops: relative cost decrease < ``ftol``, step < ``xtol``, no acceptable
  step, or the iteration cap.
* **Eq. 2 and the Schur complement.** Unknowns per view: rotation increment (3,
  left-multiplied, as the Adam BA), translation (3), log focal (1) — 7 per view; per
  keypoint its log depth. Every residual touches one keypoint depth, so the depth
  block ``H_dd`` is diagonal and is eliminated: the reduced camera system
  ``S = H_cc − H_cd H_dd⁻¹ H_dc`` (7N x 7N) is solved with a dense Cholesky, then the
  depths by back-substitution. ``H_cd H_dd⁻¹ H_dc`` is summed keypoint by keypoint:
  keypoint s couples the cameras it is seen from (its own view and every view it is
  projected into), so each pair of its couplings adds one 7 x 7 block. A log depth moves by at
  most ``MAX_LOG_DEPTH_STEP`` per step (a depth with little parallax otherwise gets a Newton step
  through a camera), and the gain ratio uses the model's decrease at the bounded step.
* **Eq. 1** has no point block: 7 unknowns per view (rotation, centre, log scale),
  ``H`` is 7N x 7N and solved directly.

Parameters, residuals, costs and the solved systems are float64, on the adjuster's
device (CPU or CUDA). Eq. 2's Jacobian rows and the products summed from them — the
arrays with one column per residual, which an iteration mostly spends its time
reading and writing — are float32 by default: mixed precision, as GPU bundle
adjusters do. The step only has to lower the cost, and the gain ratio measures that
in float64, so the Jacobian's 7 significant digits need not cost accuracy, while they
halve the traffic. ``LMConfig(jacobian_precision="float64")`` runs it all in float64;
``benchmarks/bench_pipeline.py`` runs both (docs/benchmarks.md).
The 7 x 7 blocks are summed per (view, view) pair with a matrix product per pair,
never a loop over matches, and stored only for the pairs that occur (N² blocks would make
an iteration cost the square of the views). The rows pass through in chunks of
:data:`ROW_CHUNK`, so that what is computed for them is summed while still in the cache:
per row, a Global iteration on 417k matches (160 views) then costs what one on 73k does
(``docs/scaling.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple, Protocol

import numpy as np
import torch
from tqdm.auto import tqdm

from .errors import ConfigError
from .geometry import axis_angle_to_rotmat
from .optim import reported_residuals, robust_kernel, robust_offset

SOLVERS = ("adam", "lm")
SCALE_GAUGES = ("anchor", "smallest")  # Eq. 1: which pointmap scale is held (alignment.AlignmentConfig)
CAMERA_DOF = 7  # rotation 3, translation 3, log focal (Eq. 2) or log scale (Eq. 1)
CAMERA_DOF_PP = 9  # Eq. 2 with the principal point free: the 7, then its x and y (pixels)
# a free principal point stays within this share of the image's longer side of its centre (the box
# of ReprojectionProblem); a real camera's is within a few percent, and a weak scene lets it run off
PP_RANGE = 0.15
MIN_RESIDUAL_PX = 1e-3  # Eq. 2's IRLS floor, pixels: ρ'(r)/r ~ 1/r would blow up at exact matches
MIN_RESIDUAL_GA = 1e-7  # Eq. 1's floor, in median depths of the anchor
BOUND_TOL = 1e-6  # Eq. 1, scale gauge "smallest": a log scale this close to 0 is at its bound
# a point behind view b, or more than 10 focal lengths off its axis (84°), has no meaningful
# projection: the kernel is flat there, and its Jacobian (∝ 1/z²) would swamp the damping of its
# views (one such point froze a focal in a 2x-off start). It counts in the cost, not in the normal equations.
MAX_RAY_SLOPE = 10.0
LOG_DEPTH_RANGE = float(np.log(1e3))  # Eq. 2's depths stay within 1000x of their start, see ReprojectionProblem
# Eq. 2: a depth moves by at most a factor e per LM step (see _ReprojectionSystem.solve)
MAX_LOG_DEPTH_STEP = 1.0
F64 = torch.float64
# rows (or gathered columns) handled at a time where a pass over all of them would stream arrays larger than
# the cache: 32k rows of Eq. 2's Jacobian (16 float32 per component) are 4 MB, and their forward pass about as much
ROW_CHUNK = 1 << 15
JACOBIAN_PRECISIONS = {"float32": torch.float32, "float64": torch.float64}  # LMConfig.jacobian_precision


def check_solver(solver: str) -> None:
    """Raise :class:`ConfigError` unless ``solver`` is one of :data:`SOLVERS`."""
    if solver not in SOLVERS:
        raise ConfigError(f"solver must be one of {SOLVERS}, got {solver!r}")


def check_scale_gauge(scale_gauge: str) -> None:
    """Raise :class:`ConfigError` unless ``scale_gauge`` is one of :data:`SCALE_GAUGES`."""
    if scale_gauge not in SCALE_GAUGES:
        raise ConfigError(f"scale_gauge must be one of {SCALE_GAUGES}, got {scale_gauge!r}")


@dataclass(frozen=True)
class LMConfig:
    """Settings of the Levenberg–Marquardt loop.

    Attributes:
        damping: initial μ, relative to the diagonal of ``J^T W J`` (Marquardt scaling).
        ftol: stop once an accepted step lowers the robust cost by less than this fraction.
        xtol: stop once the largest component of a step is below this (radians, log units,
            world units).
        max_retries: damped solves per linearisation before giving up (μ doubles each time).
        jacobian_precision: "float32" (default) or "float64", the dtype of Eq. 2's Jacobian
            rows and of the products summed from them (module docstring: mixed precision).
    """

    damping: float = 1e-4
    ftol: float = 1e-5
    xtol: float = 1e-9
    max_retries: int = 12
    jacobian_precision: str = "float32"

    def __post_init__(self):
        if self.jacobian_precision not in JACOBIAN_PRECISIONS:
            raise ConfigError(f"LM jacobian_precision must be one of {tuple(JACOBIAN_PRECISIONS)}, "
                              f"got {self.jacobian_precision!r}")
        if self.damping <= 0:
            raise ConfigError(f"LM damping must be > 0, got {self.damping}")
        if self.ftol < 0 or self.xtol < 0:
            raise ConfigError(f"LM ftol and xtol must be >= 0, got {self.ftol}, {self.xtol}")
        if self.max_retries < 1:
            raise ConfigError(f"LM max_retries must be >= 1, got {self.max_retries}")


# ----------------------------------------------------------------------------- the loop


class Linearisation(Protocol):
    """A problem linearised at its current parameters."""

    cost: float  # robust cost there
    error: float  # the figure reported per iteration (e_rep in px for Eq. 2)

    def solve(self, mu: float) -> tuple[torch.Tensor, float] | None:
        """The step of the damped normal equations and the decrease the model predicts; None if not PD."""


class LeastSquaresProblem(Protocol):
    def linearise(self) -> Linearisation: ...

    def cost_at(self, step: torch.Tensor) -> float:
        """Robust cost at the parameters moved by ``step`` (nothing is committed)."""

    def accept(self, step: torch.Tensor) -> None:
        """Move the parameters by ``step``."""


def nielsen_decrease(mu: float, gain: float) -> float:
    """Nielsen's damping after an accepted step of gain ratio ``gain`` (> 0)."""
    return mu * max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)


def levenberg_marquardt(problem: LeastSquaresProblem, iterations: int, config: LMConfig = LMConfig(),
                        stop: Callable[[list[float]], bool] | None = None,
                        on_step: Callable[[float], None] | None = None, progress: bool = False,
                        desc: str = "Levenberg-Marquardt") -> list[float]:
    """Run at most ``iterations`` LM iterations on ``problem``.

    Returns the reported error (``Linearisation.error``) before each accepted step, so
    it has one entry per step taken, like the Adam optimisers' histories. ``stop`` is
    called with that history after each step (True ends the run); ``on_step`` with the
    error before the step, once the step is applied.
    """
    history: list[float] = []
    mu, nu = config.damping, 2.0
    lin = problem.linearise() if iterations > 0 else None
    for _ in tqdm(range(iterations), desc=desc, disable=not progress, leave=False):
        step = None
        for _ in range(config.max_retries):
            solved = lin.solve(mu)
            if solved is not None:
                candidate, predicted = solved
                new_cost = problem.cost_at(candidate)
                gain = (lin.cost - new_cost) / predicted if predicted > 0 else -1.0
                if gain > 0 and np.isfinite(new_cost):
                    step = candidate
                    # floored: Eq. 2 leaves the scale free, and only μ keeps S definite along it
                    mu, nu = max(nielsen_decrease(mu, gain), 1e-12), 2.0
                    break
            mu, nu = mu * nu, nu * 2.0
        if step is None:
            break  # no damping gives a descent step: a minimum to the model's precision
        problem.accept(step)
        history.append(lin.error)
        if on_step is not None:
            on_step(lin.error)
        small_decrease = lin.cost - new_cost < config.ftol * abs(lin.cost)
        small_step = float(step.abs().max()) < config.xtol
        if small_decrease or small_step or (stop is not None and stop(history)):
            break
        lin = problem.linearise()
    return history


def irls_weight(r: torch.Tensor, weight: torch.Tensor, g: float, r_min: float) -> torch.Tensor:
    """``weight ρ_g'(r) / r`` (R,) for the kernel of :func:`~gmsfm_lite.optim.robust_kernel`, r floored at r_min."""
    o = robust_offset(g)
    r = r.clamp(min=r_min)
    return weight * g * (r + o) ** (g - 1.0) / r


def robust_cost(r: torch.Tensor, weight: torch.Tensor, g: float) -> float:
    """``Σ weight ρ_g(r)``, the objective of Eq. 1 / Eq. 2 (float)."""
    return float((weight * robust_kernel(r, g)).sum())


def cholesky_solve_damped(H: torch.Tensor, rhs: torch.Tensor, D: torch.Tensor, mu: float) -> torch.Tensor | None:
    """Solve ``(H + μ diag(D)) x = rhs`` (n, n), (n,), (n,) by Cholesky; None if it is not positive definite."""
    A = H + torch.diag(mu * D)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) != 0:
        return None
    x = torch.cholesky_solve(rhs[:, None], L)[:, 0]
    return x if bool(torch.isfinite(x).all()) else None


def marquardt_diagonal(diag: torch.Tensor) -> torch.Tensor:
    """``diag(J^T W J)`` floored, so a parameter without curvature is still damped."""
    return diag.clamp(min=1e-9 * float(diag.max()) if diag.numel() else 1.0)


def take_columns(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[:, index]``: (c, M), (R,) int64 -> (c, R).

    ``torch.gather`` with the index broadcast over the rows: on CPU it is 4–8 times as fast as
    ``index_select`` along dim 1, which gathers element by element (measured at R = 200k).
    """
    return torch.gather(x, 1, index.expand(x.shape[0], -1))


class Segments(NamedTuple):
    """The runs of equal values of a sorted key array, for :func:`_block_sums` (built once per
    set of rows: the keys do not change between iterations).

    keys: (K,) int64 numpy, the distinct keys in order; slots, starts, ends: per run, the index
    of its key in ``keys`` and its row range.
    """

    keys: np.ndarray
    slots: list[int]
    starts: list[int]
    ends: list[int]


def _segments(keys: np.ndarray) -> Segments:
    """:class:`Segments` of ``keys`` (R,): a key may come in more than one run."""
    if len(keys) == 0:
        return Segments(np.zeros(0, np.int64), [], [], [])
    cut = np.flatnonzero(np.diff(keys)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(keys)]])
    distinct, slots = np.unique(keys[starts], return_inverse=True)
    return Segments(distinct.astype(np.int64), slots.tolist(), starts.tolist(), ends.tolist())


def _add_runs(out: torch.Tensor, segments: Segments, j: int, c0: int, c1: int, A: torch.Tensor,
              B: torch.Tensor) -> int:
    """Add ``Σ_r A_r B_r^T`` of the rows ``[c0, c1)`` into ``out`` (K, p, q), run by run of ``segments``.

    A, B: (c, p, c1 − c0), (c, q, c1 − c0), those rows (c summed). j: the first run not yet
    finished; returns the first one still unfinished after these rows (a run may span windows).
    """
    Bt = B.transpose(1, 2)
    while j < len(segments.slots) and segments.starts[j] < c1:
        s, e = max(segments.starts[j], c0) - c0, min(segments.ends[j], c1) - c0
        block = out[segments.slots[j]]
        for c in range(A.shape[0]):  # in place: no temporaries, which cost more than the products of short runs
            block.addmm_(A[c, :, s:e], Bt[c, s:e])
        if segments.ends[j] > c1:
            break
        j += 1
    return j


def _block_sums(segments: Segments, A: torch.Tensor, B: torch.Tensor, a_columns: torch.Tensor | None = None,
                b_columns: torch.Tensor | None = None) -> torch.Tensor:
    """``Σ_r A_r B_r^T`` per key of ``segments``: ([c,] p, R), ([c,] q, R) -> (K, p, q), K distinct keys.

    The leading dimension c is summed too; A and B may be strided views (row slices of a
    larger array). One matrix product per run (per view pair) and component, never a loop
    over rows. Only the keys that occur are stored: at N views the (view, view) keys number N²,
    and a dense (N², p, q) array would cost the square of the views to fill and read.

    With ``a_columns`` and ``b_columns`` ((R,) int64; A and B then (p, M) and (q, M')), the
    products are of ``A[:, a_columns]`` and ``B[:, b_columns]``, gathered :data:`ROW_CHUNK`
    columns at a time and summed while they are still in the cache: at 2M columns that is 4x as
    fast as gathering them all first, which writes and then reads back arrays larger than the cache.
    """
    out = A.new_zeros((len(segments.keys), A.shape[-2], B.shape[-2]))
    if a_columns is None:
        if A.dim() == 2:
            A, B = A[None], B[None]
        _add_runs(out, segments, 0, 0, A.shape[-1], A, B)
        return out
    j = 0
    for c0 in range(0, len(a_columns), ROW_CHUNK):
        c1 = min(c0 + ROW_CHUNK, len(a_columns))
        j = _add_runs(out, segments, j, c0, c1, take_columns(A, a_columns[c0:c1])[None],
                      take_columns(B, b_columns[c0:c1])[None])
    return out


def _block_index(rows: torch.Tensor, cols: torch.Tensor, size: int) -> torch.Tensor:
    """Flat indices into a (size, size) matrix of the blocks ``rows x cols``: (K, p), (K, q) -> (K, p, q)."""
    return rows[:, :, None] * size + cols[:, None, :]


def _parameters(views: torch.Tensor, k: int) -> torch.Tensor:
    """(K,) views -> (K, k) their parameter indices, view-major (``k v + j``)."""
    return views[:, None] * k + torch.arange(k, device=views.device)


def add_blocks(S: torch.Tensor, views_a: torch.Tensor, views_b: torch.Tensor, blocks: torch.Tensor) -> None:
    """``S[block (a, b)] += block`` for each (K, k, k) block, in place; S (kN, kN), views (K,) int64."""
    k, size = blocks.shape[-1], S.shape[0]
    index = _block_index(_parameters(views_a, k), _parameters(views_b, k), size)
    S.view(-1).index_add_(0, index.reshape(-1), blocks.reshape(-1).to(S.dtype))


def camera_normal_equations(A: torch.Tensor, view_a: torch.Tensor, view_b: torch.Tensor, pair_segments: Segments,
                            n: int, k: int = CAMERA_DOF) -> tuple[torch.Tensor, torch.Tensor]:
    """``J^T W J`` and ``J^T W e`` of residuals that each touch two views' k camera parameters.

    Args:
        A: (c, 2k + 1 or more, R) per residual component: rows 0 to 2k − 1 ``√W J`` (the first k
            of view ``view_a``, the next k of ``view_b``), row 2k ``√W e``; further rows are ignored.
        view_a, view_b: (R,) int64; pair_segments: :func:`_segments` of the sorted keys ``view_b N + view_a``.
        k: camera parameters per view (7, or 9 with the principal point).

    Returns ``H`` (kN, kN) and the gradient (kN,), view-major, float64 (:func:`camera_system`).
    """
    return camera_system(_block_sums(pair_segments, A[:, :2 * k + 1], A[:, :2 * k]), pair_segments.keys, n, k)


def camera_system(blocks: torch.Tensor, pair_keys: np.ndarray, n: int, k: int = CAMERA_DOF
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """``H`` (kN, kN) and the gradient (kN,), float64, from the per-pair sums ``[√W J, √W e]^T √W J``.

    blocks: (P, 2k + 1, 2k), one per key ``b N + a`` of ``pair_keys`` (P,): the first k columns
    are view a's parameters, the next k view b's; row 2k holds the gradient. The gradient comes
    out of the same per-pair products as H, so the rows are read once.
    """
    blocks = blocks.to(F64)
    key = torch.as_tensor(pair_keys, device=blocks.device)
    both = torch.cat([_parameters(key % n, k), _parameters(key // n, k)], 1)  # (P, 2k): view a's, then b's
    H = torch.zeros((k * n, k * n), dtype=F64, device=blocks.device)
    H.view(-1).index_add_(0, _block_index(both, both, k * n).reshape(-1), blocks[:, :2 * k].reshape(-1))
    grad = torch.zeros(k * n, dtype=F64, device=blocks.device).index_add_(0, both.reshape(-1), blocks[:, 2 * k].reshape(-1))
    return H, grad


def _solve_free(H: torch.Tensor, rhs: torch.Tensor, D: torch.Tensor, mu: float, free_index: torch.Tensor):
    """The damped solve restricted to the free parameters; held ones get 0. None if not PD."""
    x_free = cholesky_solve_damped(H[free_index][:, free_index], rhs[free_index], D[free_index], mu)
    if x_free is None:
        return None
    x = rhs.new_zeros(rhs.shape[0])
    x[free_index] = x_free
    return x


# ----------------------------------------------------------------------------- Eq. 1


class AlignmentRows(NamedTuple):
    """Eq. 1's matches, sorted by (view b, view a).

    ia, ib: (M,) int64 columns of the two keypoints in the point arrays; view_a, view_b: (M,) int64;
    weight: (M,) ``c^p / Σ c^p``; pair_keys: (M,) numpy ``view_b N + view_a``.
    """

    ia: torch.Tensor
    ib: torch.Tensor
    view_a: torch.Tensor
    view_b: torch.Tensor
    weight: torch.Tensor
    pair_keys: np.ndarray


class AlignmentProblem:
    """Eq. 1 as a :class:`LeastSquaresProblem`: per view a similarity ``X = s R P + c``.

    Args:
        R: (N, 3, 3) ``world_from_cam`` rotations, c: (N, 3) centres, logs: (N,) log scales (float64).
        points: (3, Ku) normalised pointmap points of the used keypoints; kv: (Ku,) their views.
        rows: the matches. free: (N,) bool, views that move (all 7 parameters; the anchor's pose is held).
        g: the robust kernel's exponent (1.5).
        scale_gauge: ``"anchor"`` holds the anchor's scale (the views with ``free`` False
            keep theirs); ``"smallest"`` (the public code's) holds the smallest scale of the
            ``aligned`` views at 1: after every step the world is rescaled so, each
            linearisation holds the scales at that bound by an active set (:meth:`free_index`),
            and the anchor's scale moves.
        aligned: (N,) bool, the views whose scales count for ``"smallest"`` (default: all).

    Residual ``e = X_a − X_b`` (3, M); rotations perturbed on the left, so with ``U = X − c``:
    ``∂X/∂ω = −[U]x``, ``∂X/∂c = I``, ``∂X/∂log s = U``.
    """

    def __init__(self, R, c, logs, points, kv, rows: AlignmentRows, free: torch.Tensor, g: float,
                 scale_gauge: str = "anchor", aligned: torch.Tensor | None = None):
        check_scale_gauge(scale_gauge)
        self.points, self.kv, self.rows, self.g = points, kv, rows, g
        self.n = R.shape[0]
        self.pair_segments = _segments(rows.pair_keys)
        self.free, self.scale_gauge = free, scale_gauge
        self.aligned = torch.ones_like(free) if aligned is None else aligned
        self.R, self.c, self.logs = self._gauged((R, c, logs))

    def _gauged(self, state):
        """``state`` in the scale gauge: for ``"smallest"``, the world rescaled so that min s = 1."""
        if self.scale_gauge == "anchor":
            return state
        R, c, logs = state
        m = logs[self.aligned].min()
        return R, c * torch.exp(-m), torch.where(self.aligned, logs - m, logs)

    def free_index(self, gradient: torch.Tensor) -> torch.Tensor:
        """(F,) int64, the parameters that move in the next step (view-major, 7 per view).

        ``"smallest"`` makes Eq. 1 a problem with bounds, ``s ≥ 1`` for every aligned view
        (the world shrinks, lowering Eq. 1, until the smallest scales meet the bound), and its
        minimum has several views at the bound. An active set holds them: a view at the
        bound whose ``gradient`` (7N,) would shrink it keeps its scale, and so does the smallest.
        """
        free = self.free[:, None].expand(self.n, CAMERA_DOF).clone()
        if self.scale_gauge == "smallest":
            shrinking = (self.logs <= BOUND_TOL) & (gradient.view(self.n, CAMERA_DOF)[:, 6] > 0)
            free[:, 6] = self.aligned & ~shrinking
            free[int(torch.where(self.aligned, self.logs, torch.inf).argmin()), 6] = False
        return torch.nonzero(free.reshape(-1)).squeeze(1)

    def _state(self, step=None):
        R, c, logs = self.R, self.c, self.logs
        if step is not None:
            d = step.reshape(self.n, CAMERA_DOF)
            R, c, logs = self._gauged((axis_angle_to_rotmat(d[:, :3]) @ R, c + d[:, 3:6], logs + d[:, 6]))
        return R, c, logs

    def residuals(self, state):
        """``(e (3, M), r (M,), U_a (3, M), U_b (3, M))`` at ``state = (R, c, logs)``."""
        R, c, logs = state
        rot = torch.exp(logs).index_select(0, self.kv) * R.index_select(0, self.kv).permute(1, 2, 0)  # (3, 3, Ku)
        U = (rot * self.points[None]).sum(1)  # s R P, (3, Ku)
        X = U + take_columns(c.T, self.kv)
        e = take_columns(X, self.rows.ia) - take_columns(X, self.rows.ib)
        r = torch.sqrt((e * e).sum(0) + 1e-20)  # as the Adam path: finite gradient at r = 0
        return e, r, take_columns(U, self.rows.ia), take_columns(U, self.rows.ib)

    def cost_at(self, step):
        return robust_cost(self.residuals(self._state(step))[1], self.rows.weight, self.g)

    def accept(self, step):
        self.R, self.c, self.logs = self._state(step)

    def linearise(self):
        return _AlignmentSystem(self)


class _AlignmentSystem:
    """The IRLS normal equations of Eq. 1 (7N x 7N, no point block)."""

    def __init__(self, p: AlignmentProblem):
        e, r, Ua, Ub = p.residuals(p._state())
        self.cost = self.error = robust_cost(r, p.rows.weight, p.g)
        w = irls_weight(r, p.rows.weight, p.g, MIN_RESIDUAL_GA).sqrt()
        A = e.new_zeros((3, 2 * CAMERA_DOF + 1, e.shape[1]))  # per component: √W J (14 columns), √W e
        for side, U, sign in ((0, Ua, 1.0), (1, Ub, -1.0)):
            c0, sU = side * CAMERA_DOF, (sign * w) * U
            for i, j, u, minus in ((0, 1, 2, False), (0, 2, 1, True), (1, 0, 2, True), (1, 2, 0, False),
                                   (2, 0, 1, False), (2, 1, 0, True)):  # −[U]x: (i, j) holds ±U_u
                A[i, c0 + j] = -sU[u] if minus else sU[u]
            for i in range(3):
                A[i, c0 + 3 + i] = sign * w  # ∂X/∂c = I
                A[i, c0 + 6] = sU[i]  # ∂X/∂log s = U
        A[:, 2 * CAMERA_DOF] = w * e
        self.H, self.grad = camera_normal_equations(A, p.rows.view_a, p.rows.view_b, p.pair_segments, p.n)
        self.D = marquardt_diagonal(torch.diagonal(self.H))
        self.free_index = p.free_index(self.grad)

    def solve(self, mu: float):
        step = _solve_free(self.H, -self.grad, self.D, mu, self.free_index)
        if step is None:
            return None
        return step, 0.5 * float((step * (mu * self.D * step - self.grad)).sum())


# ----------------------------------------------------------------------------- Eq. 2


class ReprojectionRows(NamedTuple):
    """Both directions of Eq. 2's matches, sorted by (projecting view, source view).

    Attributes:
        src: (R,) int64 keypoint (column of the keypoint arrays) whose depth makes the point.
        view_src: (R,) int64 the keypoint's own view ``a``.
        view_dst: (R,) int64 the view ``b`` it is projected into.
        observed: (2, R) the matched pixel in view b.
        weight: (R,) ``c^p / Σ c^p``.
        pair: (R,) int64 ``b N + a`` (sorted); pair_keys: the same in numpy, for the block sums.
        max_residual: (R,) the diagonal of image b in pixels, what a row counts at most in e_rep
            (:func:`~gmsfm_lite.optim.reported_residuals`).
    """

    src: torch.Tensor
    view_src: torch.Tensor
    view_dst: torch.Tensor
    observed: torch.Tensor
    weight: torch.Tensor
    pair: torch.Tensor
    pair_keys: np.ndarray
    max_residual: torch.Tensor


class ReprojectionCameras(NamedTuple):
    """The parameters of Eq. 2 (float64).

    R: (N, 3, 3) ``cam_from_world`` rotations; t: (N, 3) translations; logf: (N,) log focals;
    pp: (2, N) principal points (held); logd: (Ku,) keypoint log depths;
    xy: (2, Ku) keypoint pixels (constant); kv: (Ku,) int64 keypoint views (constant).
    """

    R: torch.Tensor
    t: torch.Tensor
    logf: torch.Tensor
    pp: torch.Tensor
    logd: torch.Tensor
    xy: torch.Tensor
    kv: torch.Tensor


class _Projection(NamedTuple):
    """Eq. 2's forward pass over the rows (see :func:`reprojection_residuals`), kept for the Jacobian."""

    e: torch.Tensor
    r: torch.Tensor
    q: torch.Tensor
    dr: torch.Tensor
    Z: list
    M: torch.Tensor
    V: list
    Y: list
    z: torch.Tensor
    fb: torch.Tensor
    p_xy: tuple


class _Shared(NamedTuple):
    """What every chunk of rows reads, computed once per parameter state (:func:`shared_terms`).

    f: (N,) focals; q_kp: (2, Ku) the keypoints' rays' x, y (z = 1); depth: (Ku,);
    tT: (3, N) translations; M_pairs: (9, N²), column ``b N + a`` holds ``R_b R_a^T`` row by row.
    """

    f: torch.Tensor
    q_kp: torch.Tensor
    depth: torch.Tensor
    tT: torch.Tensor
    M_pairs: torch.Tensor


def shared_terms(cams: ReprojectionCameras) -> _Shared:
    """:class:`_Shared` at ``cams``."""
    R, t, logf, pp, logd, xy, kv = cams
    n = R.shape[0]
    f = torch.exp(logf)
    q_kp = (xy - take_columns(pp, kv)) / f.index_select(0, kv)
    M_pairs = (R[:, None] @ R.transpose(1, 2)[None]).permute(2, 3, 0, 1).reshape(9, n * n)
    return _Shared(f, q_kp, torch.exp(logd), t.T.contiguous(), M_pairs)


def row_chunks(rows: ReprojectionRows):
    """``(start, end, rows[start:end])`` over the rows, :data:`ROW_CHUNK` at a time."""
    total = rows.src.shape[0]
    for start in range(0, total, ROW_CHUNK):
        end = min(start + ROW_CHUNK, total)
        yield start, end, ReprojectionRows(*(x[..., start:end] for x in rows))


def project_rows(cams: ReprojectionCameras, rows: ReprojectionRows, shared: _Shared | None = None) -> _Projection:
    """The forward pass of :func:`reprojection_residuals`, with what its Jacobian reuses.

    ``shared``: :func:`shared_terms` of ``cams``, if already computed (once for all chunks of rows).
    """
    a, b, src, pp = rows.view_src, rows.view_dst, rows.src, cams.pp
    f, q_kp, depth, tT, M_pairs = shared_terms(cams) if shared is None else shared
    q = take_columns(q_kp, src)  # (2, R)
    dr = depth.index_select(0, src)
    ta = take_columns(tT, a)
    Z = [dr * q[0] - ta[0], dr * q[1] - ta[1], dr - ta[2]]  # the point in view a, minus t_a
    M = take_columns(M_pairs, rows.pair)  # (9, R): M[3 i + j] = (R_b R_a^T)_ij
    V = [torch.addcmul(torch.addcmul(M[3 * i] * Z[0], M[3 * i + 1], Z[1]), M[3 * i + 2], Z[2])
         for i in range(3)]  # R_b X_a
    tb = take_columns(tT, b)
    Y = [V[i] + tb[i] for i in range(3)]
    z = Y[2].clamp(min=1e-6)
    fb = f.index_select(0, b)
    p_xy = (Y[0] / z, Y[1] / z)
    ppb = take_columns(pp, b)
    e = torch.stack([rows.observed[0] - (fb * p_xy[0] + ppb[0]), rows.observed[1] - (fb * p_xy[1] + ppb[1])])
    r = torch.sqrt(e[0] * e[0] + e[1] * e[1])
    return _Projection(e, r, q, dr, Z, M, V, Y, z, fb, p_xy)


def reprojection_residuals(cams: ReprojectionCameras, rows: ReprojectionRows, jacobian: bool = False,
                           row_weight: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                           projection: _Projection | None = None, out: torch.Tensor | None = None,
                           principal_point: bool = False):
    """Eq. 2's residuals ``e = x_obs − π_b(X_a)`` (2, R) and, if asked, their analytic Jacobians.

    ``X_a = R_a^T (d q − t_a)`` is the world point of keypoint src (pixel x, depth
    ``d = exp(logd)``, ray ``q = [(x − pp_a)/f_a, 1]``); ``Y = R_b X_a + t_b``,
    ``π_b = f_b Y_xy / Y_z + pp_b``. Rotations are perturbed on the left, ``R ← exp([ω]x) R``,
    as the Adam BA does. With ``M = R_b R_a^T``, ``Z = d q − t_a``, ``P = ∂π/∂Y``:

        ∂e/∂ω_b = P [M Z]x      ∂e/∂t_b = −P     ∂e/∂logf_b = −(π − pp_b)     ∂e/∂pp_b = −I
        ∂e/∂ω_a = −P M [Z]x     ∂e/∂t_a = P M    ∂e/∂logf_a = d P M [q_x, q_y, 0]
        ∂e/∂pp_a = (d / f_a) P M [I; 0]           ∂e/∂logd = −P M d q

    Returns ``(e, r)`` — r (R,) the residual norms — or, with ``jacobian=True``,
    ``(e, r, A, usable)``: usable (R,) bool, the point lies in front of view b and within
    ``MAX_RAY_SLOPE`` focal lengths of its axis (see below); A (2, 2k + 2, R), per residual
    component the rows the normal equations are made of, each times ``√W``: rows 0 to 2k − 1
    the camera Jacobian ``[ω_a, t_a, logf_a, ω_b, t_b, logf_b]`` (k = 7) or, with
    ``principal_point``, ``[ω_a, t_a, logf_a, pp_a, ω_b, t_b, logf_b, pp_b]`` (k = 9); row 2k the
    residual, row 2k + 1 the log-depth Jacobian. ``W = row_weight(r, usable)`` (R,), default 1.
    Every entry but ∂e/∂pp_b carries f_b / z or f_b, so the weight is applied once, to
    those factors, not in a pass over A. ``tests/test_levenberg_marquardt.py`` checks A
    against autograd. ``projection``: :func:`project_rows` at ``cams``, if already computed;
    ``out``: a (2, 2k + 2, R) array to write A into, of the cameras' dtype or a lower one (LM keeps
    one chunk's per problem, in ``LMConfig.jacobian_precision``, and runs the rows through it
    :data:`ROW_CHUNK` at a time).
    """
    fwd = project_rows(cams, rows) if projection is None else projection
    e, r, q, dr, Z, M, V, Y, z, fb, p_xy = fwd
    if not jacobian:
        return e, r
    k = CAMERA_DOF_PP if principal_point else CAMERA_DOF
    usable = (Y[2] > 0) & (p_xy[0].abs() < MAX_RAY_SLOPE) & (p_xy[1].abs() < MAX_RAY_SLOPE)
    w = None
    if row_weight is not None:
        w = row_weight(r, usable).sqrt()
        fb = fb * w
    fz = fb / z
    A = e.new_empty((2, 2 * k + 2, e.shape[1])) if out is None else out
    if principal_point:
        d_over_fa = dr / torch.exp(cams.logf).index_select(0, rows.view_src)
        minus_w = -w if w is not None else torch.full_like(fz, -1.0)
    for i in range(2):  # each entry is written in place into its row of A: A is the big array here
        Ai = A[i]
        Pz = -fz * p_xy[i]  # row i of ∂π/∂Y: (fz, 0, Pz) for x, (0, fz, Pz) for y
        for j in range(3):  # ∂/∂t_a = row i of P M
            torch.mul(fz, torch.addcmul(M[3 * i + j], p_xy[i], M[6 + j], value=-1.0), out=Ai[3 + j])
        PM = Ai[3:6]
        _cross_into(Z, PM, Ai[0:3])  # ∂/∂ω_a: −(P M)_i [Z]x = Z x (P M)_i
        PMq = torch.addcmul(PM[0] * q[0], PM[1], q[1])
        torch.mul(PMq, dr, out=Ai[6])  # ∂/∂logf_a
        _cross_into([fz, None, Pz] if i == 0 else [None, fz, Pz], V, Ai[k:k + 3])  # ∂/∂ω_b: P_i [V]x = P_i x V
        torch.mul(fz, -1.0, out=Ai[k + 3 + i])  # ∂/∂t_b = −P_i (mul, not neg: neg needs out of its own dtype)
        Ai[k + 4 - i].zero_()
        torch.mul(Pz, -1.0, out=Ai[k + 5])
        torch.mul(fb, p_xy[i], out=Ai[k + 6]).neg_()  # ∂/∂logf_b
        if principal_point:
            torch.mul(PM[0], d_over_fa, out=Ai[7])  # ∂/∂pp_a
            torch.mul(PM[1], d_over_fa, out=Ai[8])
            Ai[k + 7 + i].copy_(minus_w)  # ∂/∂pp_b = −√W on its own component
            Ai[k + 8 - i].zero_()
        if w is None:
            Ai[2 * k].copy_(e[i])
        else:
            torch.mul(e[i], w, out=Ai[2 * k])
        torch.add(PMq, PM[2], out=Ai[2 * k + 1]).mul_(dr).neg_()  # ∂/∂logd
    return e, r, A, usable


def _cross_into(u: list, v, out: torch.Tensor) -> None:
    """``out`` (3, R) = u x v row-wise; an entry of ``u`` may be None (zero), which skips its products."""
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3  # out_k = u_i v_j − u_j v_i
        if u[i] is None:
            torch.mul(u[j], v[i], out=out[k]).neg_()
        else:
            torch.mul(u[i], v[j], out=out[k])
            if u[j] is not None:
                out[k].addcmul_(u[j], v[i], value=-1.0)


class SchurStructure:
    """What the reduced camera system's sparsity needs, built once per set of rows.

    The couplings ``H_cd`` of keypoint s are "entries": one for its own view (the sum
    over its rows) and one per row (the view it is projected into). ``H_cd H_dd⁻¹ H_dc``
    sums, per keypoint, the products of every two of its entries; those pairs are
    listed here, sorted by their (view, view) key, so each key's sum is one matrix product.
    """

    def __init__(self, rows: ReprojectionRows, kv: np.ndarray, n_views: int, device):
        src = rows.src.cpu().numpy()
        kv = np.asarray(kv, dtype=np.int64)
        ku = len(kv)
        ent_kp = np.concatenate([np.arange(ku), src])
        ent_view = np.concatenate([kv, rows.view_dst.cpu().numpy()])
        by_kp = np.argsort(ent_kp, kind="stable")
        kp_sorted = ent_kp[by_kp]
        first, second = [], []
        for k in range(1, len(kp_sorted)):  # entries k apart in the same keypoint's run; ends when no run is that long
            same = np.flatnonzero(kp_sorted[k:] == kp_sorted[:-k])
            if len(same) == 0:
                break
            first.append(by_kp[same])
            second.append(by_kp[same + k])
        first = np.concatenate(first) if first else np.zeros(0, np.int64)
        second = np.concatenate(second) if second else np.zeros(0, np.int64)
        keys = ent_view[first] * n_views + ent_view[second]
        order = np.argsort(keys, kind="stable")
        self.cross_first = torch.tensor(first[order], device=device)
        self.cross_second = torch.tensor(second[order], device=device)
        self.cross_segments = _segments(keys[order])
        # an entry with itself lands on the diagonal block (v, v); entries come in runs of one view
        # (own entries follow the keypoints, sorted by view; row entries the rows, sorted by b)
        self.self_segments = _segments(ent_view * (n_views + 1))
        self.pair_segments = _segments(rows.pair_keys)
        self.ent_kp = torch.tensor(ent_kp, device=device)
        self.ent_view = torch.tensor(ent_view, device=device)


class ReprojectionProblem:
    """Eq. 2 as a :class:`LeastSquaresProblem`: LM with the depth block eliminated.

    Args:
        cams: start parameters (float64, on the device).
        rows: the residual rows (both directions of each match).
        camera_free: (N, 7) bool, which camera parameters move (the held pose of the gauge
            view, views outside the sub-problem, focals when they are not optimised: False);
            (N, 9) to make the principal point a parameter too (:data:`CAMERA_DOF_PP`).
        depth_free: (Ku,) bool, which keypoint depths move.
        g: the robust kernel's exponent (0.5).
        structure: the rows' :class:`SchurStructure` (cached by the caller).
        logd_start: (Ku,) log depths the box ``± LOG_DEPTH_RANGE`` is centred on.
        jacobian_dtype: the dtype of the Jacobian rows (:class:`LMConfig`'s ``jacobian_precision``).
        pp_box: with a free principal point, ``(low, high)`` (2, N) pixels it is clamped to.

    The box: a wrong match can lower Eq. 2 by sliding its keypoint's depth towards
    infinity (the projection tends to the vanishing point of the ray, the residual to a
    constant). Adam's small steps never get far; LM's do, and ``exp(log d)`` would
    overflow the adjuster's float32. A depth 1000x from its start is that case, and
    nowhere near a real solution, so log depths are clamped to the box.
    """

    def __init__(self, cams: ReprojectionCameras, rows: ReprojectionRows, camera_free: torch.Tensor,
                 depth_free: torch.Tensor, g: float, structure: SchurStructure, logd_start: torch.Tensor,
                 jacobian_dtype: torch.dtype = torch.float32, pp_box: tuple[torch.Tensor, torch.Tensor] | None = None):
        self.cams, self.rows, self.g, self.structure = cams, rows, g, structure
        self.logd_low, self.logd_high = logd_start - LOG_DEPTH_RANGE, logd_start + LOG_DEPTH_RANGE
        self.n, self.k = cams.R.shape[0], camera_free.shape[1]
        if self.k not in (CAMERA_DOF, CAMERA_DOF_PP):
            raise ConfigError(f"camera_free must have {CAMERA_DOF} or {CAMERA_DOF_PP} columns, got {self.k}")
        self.principal_point = self.k == CAMERA_DOF_PP
        self.pp_box = pp_box
        self.camera_free = camera_free.reshape(-1)
        self.free_index = torch.nonzero(self.camera_free).squeeze(1)
        self.depth_free = depth_free.to(F64)
        self._trial = None
        self.jacobian_dtype = jacobian_dtype
        # the arrays each linearisation fills, kept: a fresh array of that size is mapped page by page,
        # which costs about as much as filling it
        self.rows_buffer: torch.Tensor | None = None  # A of one chunk of rows, see reprojection_residuals
        self.entries_buffer: torch.Tensor | None = None  # the Schur entries, see _ReprojectionSystem

    def _moved(self, step: torch.Tensor) -> ReprojectionCameras:
        n, k, c = self.n, self.k, self.cams
        dc = step[: n * k].reshape(n, k)
        R = axis_angle_to_rotmat(dc[:, :3]) @ c.R
        logd = torch.minimum(torch.maximum(c.logd + step[n * k:], self.logd_low), self.logd_high)
        pp = c.pp
        if self.principal_point:
            pp = pp + dc[:, 7:9].T
            if self.pp_box is not None:
                pp = torch.minimum(torch.maximum(pp, self.pp_box[0]), self.pp_box[1])
        return c._replace(R=R, t=c.t + dc[:, 3:6], logf=c.logf + dc[:, 6], pp=pp, logd=logd)

    def cost_at(self, step: torch.Tensor) -> float:
        moved = self._moved(step)
        self._trial = (step, moved)
        shared = shared_terms(moved)
        return sum(robust_cost(project_rows(moved, chunk, shared).r, chunk.weight, self.g)
                   for _, _, chunk in row_chunks(self.rows))

    def accept(self, step: torch.Tensor) -> None:
        self.cams = self._trial[1] if self._trial is not None and self._trial[0] is step else self._moved(step)
        self._trial = None

    def linearise(self) -> "_ReprojectionSystem":
        return _ReprojectionSystem(self)


class _ReprojectionSystem:
    """The IRLS normal equations of Eq. 2 at the problem's parameters, solved by the Schur complement.

    Camera quantities are stored view-major: index ``k v + j`` is parameter j of view v (k = 7 or 9).
    """

    def __init__(self, problem: ReprojectionProblem):
        p, rows = problem, problem.rows
        n, ku, k = p.n, p.cams.logd.shape[0], p.k
        total = rows.src.shape[0]
        if p.rows_buffer is None:
            p.rows_buffer = p.cams.R.new_empty((2, 2 * k + 2, min(ROW_CHUNK, total)), dtype=p.jacobian_dtype)
            p.entries_buffer = p.cams.R.new_empty((k + 1, ku + total), dtype=p.jacobian_dtype)
        # the entries (see SchurStructure), with g_d of their keypoint as row k: the products that
        # sum H_cd H_dd⁻¹ H_dc's diagonal blocks then also sum the reduced right-hand side
        ent, dtype = p.entries_buffer, p.jacobian_dtype
        own = ent.new_zeros((k, ku))
        H_dd, g_d = ent.new_zeros(ku), ent.new_zeros(ku)
        pair_blocks = ent.new_zeros((len(p.structure.pair_segments.keys), 2 * k + 1, 2 * k))
        cost, error, run = 0.0, 0.0, 0
        shared = shared_terms(p.cams)
        depth_free = p.depth_free.to(dtype)
        # chunk by chunk, so that the Jacobian rows are summed while they are still in the cache
        for start, end, chunk in row_chunks(rows):
            fwd = project_rows(p.cams, chunk, shared)

            def weight(r, usable, w=chunk.weight):
                return irls_weight(r, w, p.g, MIN_RESIDUAL_PX) * usable

            e, r, A, _ = reprojection_residuals(p.cams, chunk, jacobian=True, row_weight=weight, projection=fwd,
                                                out=p.rows_buffer[:, :, :end - start], principal_point=p.principal_point)
            cost += robust_cost(r, chunk.weight, p.g)
            error += float(reported_residuals(r, fwd.Y[2], chunk.max_residual).sum())
            A[:, 2 * k + 1] *= depth_free.index_select(0, chunk.src)  # a held depth has no column
            run = _add_runs(pair_blocks, p.structure.pair_segments, run, start, end, A[:, :2 * k + 1], A[:, :2 * k])
            # the depth block (diagonal) and the couplings Σ_i J_i^T W J_d,i of each row
            e_w, Jd_w = A[:, 2 * k], A[:, 2 * k + 1]  # √W e, √W J_d
            H_dd.index_add_(0, chunk.src, (Jd_w * Jd_w).sum(0))
            g_d.index_add_(0, chunk.src, (Jd_w * e_w).sum(0))
            torch.addcmul(A[0, k:2 * k] * Jd_w[0], A[1, k:2 * k], Jd_w[1], out=ent[:k, ku + start:ku + end])  # view b's
            own.index_add_(1, chunk.src, torch.addcmul(A[0, :k] * Jd_w[0], A[1, :k], Jd_w[1]))  # view a's, per keypoint
        self.cost, self.error = cost, error / max(total, 1)
        self.H, self.g_cam = camera_system(pair_blocks, p.structure.pair_segments.keys, n, k)
        self.H_dd, self.g_d = H_dd.to(F64), g_d.to(F64)
        ent[:k, :ku] = own
        ent[k] = self.g_d.index_select(0, p.structure.ent_kp)
        self.entries_and_g, self.entries = ent, ent[:k]  # (k + 1, Ku + R), (k, Ku + R)
        self.D_cam = marquardt_diagonal(torch.diagonal(self.H))
        self.D_d = marquardt_diagonal(self.H_dd)
        self.problem, self.n, self.ku = problem, n, ku

    def reduced_system(self, mu: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``S`` (kN, kN), its right-hand side (kN,) and ``1 / (H_dd + μ D_d)`` (Ku,) at damping μ.

        ``S`` holds the damping of the depths, not that of the cameras (:meth:`solve` adds it).
        """
        n, k, st = self.n, self.problem.k, self.problem.structure
        inv_dd = self.problem.depth_free / (self.H_dd + mu * self.D_d)
        scaled = self.entries * inv_dd.index_select(0, st.ent_kp).to(self.entries.dtype)  # (k, E): H_cd H_dd⁻¹
        own = _block_sums(st.self_segments, scaled, self.entries_and_g).to(F64)  # (V, k, k + 1), per view
        cross = _block_sums(st.cross_segments, scaled, self.entries, st.cross_first, st.cross_second)  # (C, k, k)
        own_views = torch.as_tensor(st.self_segments.keys // (n + 1), device=self.H.device)
        cross_keys = torch.as_tensor(st.cross_segments.keys, device=self.H.device)
        S = self.H.clone()
        add_blocks(S, own_views, own_views, -own[:, :, :k])
        add_blocks(S, cross_keys // n, cross_keys % n, -cross)
        add_blocks(S, cross_keys % n, cross_keys // n, -cross.transpose(1, 2))
        rhs = self.H.new_zeros((n, k)).index_copy_(0, own_views, own[:, :, k])  # H_cd H_dd⁻¹ g_d, view by view
        return S, rhs.reshape(-1) - self.g_cam, inv_dd

    def solve(self, mu: float):
        p, n, k, st = self.problem, self.n, self.problem.k, self.problem.structure
        S, rhs, inv_dd = self.reduced_system(mu)
        dc = _solve_free(S, rhs, self.D_cam, mu, p.free_index)
        if dc is None:
            return None
        dc_rows = take_columns(dc.reshape(n, k).T.to(self.entries.dtype), st.ent_view)
        coupled = (self.entries * dc_rows).sum(0).to(F64)  # H_dc δc, entry by entry
        dd = -inv_dd * (self.g_d + S.new_zeros(self.ku).index_add_(0, st.ent_kp, coupled))
        step = torch.cat([dc, dd])
        # the model's decrease, −g^T δ − ½ δ^T H δ = ½ δ^T (μ D δ − g) at the damped solution
        grad = torch.cat([self.g_cam, self.g_d])
        D = torch.cat([self.D_cam * p.camera_free, self.D_d * p.depth_free])
        predicted = 0.5 * float((step * (mu * D * step - grad)).sum())
        # A depth the residuals hardly see (little parallax) gets a huge Newton step that sends
        # its point through a camera: millions of pixels, a rejected step and a larger μ for all
        # views. Its step is bounded (and kept inside the depth box); the others are untouched.
        logd = p.cams.logd
        bounded = torch.minimum(torch.maximum(dd, (p.logd_low - logd).clamp(min=-MAX_LOG_DEPTH_STEP)),
                                (p.logd_high - logd).clamp(max=MAX_LOG_DEPTH_STEP))
        cut = bounded - dd
        # the model's decrease at δ + Δ (Δ on depths only): the depth rows of (H + μD) δ = −g and the
        # diagonal depth block give m(δ + Δ) = m(δ) + Σ_s (μ D_s δ_s Δ_s − ½ H_ss Δ_s²)
        predicted += float((mu * self.D_d * dd * cut - 0.5 * self.H_dd * cut * cut).sum())
        step[n * k:] = bounded
        return step, predicted


def jacobian_pattern(rows: ReprojectionRows, n_views: int) -> np.ndarray:
    """Where Eq. 2's Jacobian is non-zero: (2, nnz) int64 (residual row, parameter column).

    One row per residual direction (its x and y share the pattern); columns ``7 v + j``
    for camera parameter j of view v (rotation 3, translation 3, log focal), then
    ``7 N + s`` for the log depth of keypoint s. For drawing (notebook 3).
    """
    r = np.arange(len(rows.src))
    a, b, src = rows.view_src.cpu().numpy(), rows.view_dst.cpu().numpy(), rows.src.cpu().numpy()
    j = np.arange(CAMERA_DOF)
    cols = np.concatenate([(a[:, None] * CAMERA_DOF + j), (b[:, None] * CAMERA_DOF + j),
                           (n_views * CAMERA_DOF + src)[:, None]], 1)
    return np.stack([np.repeat(r, cols.shape[1]), cols.ravel()])


def reduced_camera_pattern(rows: ReprojectionRows, structure: SchurStructure, n_views: int) -> np.ndarray:
    """(N, N) bool: the 7 x 7 blocks of the reduced camera system ``S`` that are not zero.

    Block (v, w) is filled when a residual touches both views, or when one keypoint
    couples them (seen from v, projected into w, or projected into both).
    """
    out = np.eye(n_views, dtype=bool)
    a, b = rows.view_src.cpu().numpy(), rows.view_dst.cpu().numpy()
    view = structure.ent_view.cpu().numpy()
    v, w = view[structure.cross_first.cpu().numpy()], view[structure.cross_second.cpu().numpy()]
    for p, q in ((a, b), (v, w)):
        out[p, q] = out[q, p] = True
    return out
