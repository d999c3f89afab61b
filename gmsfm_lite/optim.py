"""Small pieces both optimisers share: the robust kernel, the learning-rate schedule, devices."""

from __future__ import annotations

import math
import numbers

import numpy as np

import torch

from .errors import ConfigError


def check_robust_exponent(g: float, name: str = "robust_g") -> None:
    """ConfigError unless ``g`` suits the optimisers' :func:`robust_kernel`: finite, 0 < g <= 2, g != 1.

    ``name`` is the setting, for the message (e.g. ``BAConfig.robust_g``).

    * ``g <= 0``: ``1/g`` is infinite or negative, so the offset ``o = (1/g)^(1/(g-1))`` is
      not a positive real number.
    * ``g = 1``: ``o`` divides by ``g - 1 = 0`` (its limit is 1/e, where ``rho(r) = r``);
      refused rather than special-cased, as values next to it work.
    * ``g > 2``: the Levenberg–Marquardt solver weighs residuals by IRLS, which needs
      ``rho(sqrt(s))`` concave in ``s = r^2``, i.e. ``rho'(r) / r`` non-increasing. Here
      ``d/dr [rho'(r) / r] = g (r + o)^(g-2) ((g - 2) r - o) / r^2``, which is <= 0 for every
      r >= 0 exactly when g <= 2; beyond 2 the weighted quadratic no longer majorises the
      cost, so an accepted step need not lower Eq. 1 / Eq. 2. Such a kernel also grows
      faster than least squares: outliers would weigh more, not less.
    """
    valid = "a finite number with 0 < g <= 2 and g != 1"
    if isinstance(g, bool) or not isinstance(g, numbers.Real) or not math.isfinite(g):
        raise ConfigError(f"{name}: the robust kernel's exponent g must be {valid}, got {g!r}")
    if g <= 0:
        raise ConfigError(f"{name}: the robust kernel's exponent g must be {valid}, got {g!r}: for g <= 0, 1/g is "
                          "infinite or negative and the kernel's offset o = (1/g)^(1/(g-1)) is not a positive number")
    if g == 1:
        raise ConfigError(f"{name}: the robust kernel's exponent g must be {valid}, got {g!r}: the kernel's offset "
                          "o = (1/g)^(1/(g-1)) divides by g - 1 = 0 (its limit is the L1 norm rho(r) = r; use e.g. "
                          "0.999 or 1.001)")
    if g > 2:
        raise ConfigError(f"{name}: the robust kernel's exponent g must be {valid}, got {g!r}: for g > 2, "
                          "rho(sqrt(s)) is not concave in s = r^2, so the LM solver's IRLS weights no longer bound "
                          "the cost from above and a step may raise it (and rho grows faster than least squares, "
                          "weighing outliers more, not less)")


def robust_kernel(r: torch.Tensor, g: float) -> torch.Tensor:
    """``rho_g(r) = (r + o)^g - o^g`` with ``o = (1/g)^(1/(g-1))``, so ``rho(0) = 0``, ``rho'(0) = 1``.

    ``g = 1`` would be plain ``r``; ``g < 1`` grows slower than ``r`` (robust to outliers,
    MASt3R-SfM uses 0.5 for reprojection errors), ``1 < g < 2`` lies between L1 and L2
    (1.5 for 3D distances); beyond 2 it grows faster than least squares. The optimisers'
    configs accept 0 < g <= 2 (:func:`check_robust_exponent`). ``r``: (...) non-negative residual norms.
    """
    o = robust_offset(g)
    return (r + o) ** g - o**g


def reported_residuals(r: torch.Tensor, depth: torch.Tensor, cap: torch.Tensor) -> torch.Tensor:
    """The residual norms that e_rep averages (R,): ``r`` at most ``cap``, and ``cap`` where the
    point lies behind the camera it is projected into.

    Args:
        r: (R,) residual norms in pixels, as the cost sees them.
        depth: (R,) the point's z in that camera (before the projection's clamp).
        cap: (R,) that image's diagonal in pixels: no match is more wrong than across the whole image.

    A point behind a camera has no pixel there; the projection clamps its depth, which puts it
    about 10^7 px away, and a handful of such rows would make e_rep, and MSO's stopping rules
    that read it, a measure of them alone (``docs/mso.md``). The cost (Eq. 2) is not capped.
    """
    return torch.where(depth > 0, torch.minimum(r, cap), cap)


def robust_offset(g: float) -> float:
    """The offset ``o = (1/g)^(1/(g-1))`` of :func:`robust_kernel`: where ``rho'`` equals 1 at ``r = 0``."""
    if not g > 0 or g == 1:
        raise ConfigError(f"robust kernel exponent g must be > 0 and != 1, got {g}")
    return (1.0 / g) ** (1.0 / (g - 1.0))


def cosine_lr(base: float, i: int, total: int, warmup: int = 0) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay from ``base`` to 0 at ``i = total``.

    The warm-up matters for Adam: its bias correction makes the first steps about
    ``lr`` long whatever the gradient, which would kick an already good start away.
    """
    ramp = min(1.0, (i + 1) / warmup) if warmup > 0 else 1.0
    return ramp * base * 0.5 * (1.0 + math.cos(math.pi * min(i, total) / max(total, 1)))


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``None``/"cpu" -> CPU; "cuda" or "cuda:N" must exist. Anything else raises ConfigError naming it."""
    try:
        dev = torch.device(device or "cpu")
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"{device!r} is not a torch device; use cpu, cuda or cuda:N") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device {device!r} was asked for but torch sees no CUDA GPU; use --device cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"device {device!r}: torch sees only {torch.cuda.device_count()} CUDA GPU(s)")
    elif dev.type != "cpu":  # the optimisers are written and tested for these two only
        raise ConfigError(f"device {device!r} is not supported; use cpu, cuda or cuda:N")
    return dev


class ViewChunks:
    """Points sorted by view, cut into one contiguous chunk per view.

    Optimisers move many points by the pose of the view each belongs to. Gathering
    a 3x3 matrix per point and scattering its gradient back is slow on a CPU; one
    dense ``(3, 3) @ (3, n_v)`` product per view is fast forward and backward.
    Points are stored as columns, ``(3, R)``: x, y and z are then contiguous rows,
    which keeps the element-wise arithmetic around these products fast too.

    Args:
        view_of_row: (R,) int64 view of each point; points must be sorted by view.
    """

    def __init__(self, view_of_row: np.ndarray):
        view_of_row = np.asarray(view_of_row, dtype=np.int64)
        if len(view_of_row) and np.any(np.diff(view_of_row) < 0):
            raise ConfigError("ViewChunks needs points sorted by view")
        views, counts = np.unique(view_of_row, return_counts=True)
        self.views = views.tolist()
        self.counts = counts.tolist()

    def rigid(self, R: torch.Tensor, t: torch.Tensor, X: torch.Tensor, scale: torch.Tensor | None = None,
              inverse: bool = False) -> torch.Tensor:
        """``s_v R_v x + t_v`` for every column x. R: (N, 3, 3), t: (N, 3), X: (3, R) -> (3, R).

        ``inverse=True`` computes ``R_v^T (x - t_v)`` instead (no scale).
        """
        out = []
        for v, chunk in zip(self.views, torch.split(X, self.counts, dim=1)):
            if inverse:
                out.append(R[v].T @ (chunk - t[v][:, None]))
            else:
                y = R[v] @ chunk
                if scale is not None:
                    y = y * scale[v]
                out.append(y + t[v][:, None])
        return torch.cat(out, 1) if out else X[:, :0]

    def row_view(self, device=None) -> torch.Tensor:
        """(R,) int64 view of each point."""
        return torch.repeat_interleave(torch.tensor(self.views, device=device), torch.tensor(self.counts, device=device))

    def sum_per_view(self, values: torch.Tensor, n_views: int) -> torch.Tensor:
        """Sum ``values`` (..., R) over each view's points into (..., n_views): chunk sums, no scatter."""
        out = values.new_zeros(values.shape[:-1] + (n_views,))
        for v, chunk in zip(self.views, torch.split(values, self.counts, dim=-1)):
            out[..., v] = chunk.sum(-1)
        return out


class LazyAdam:
    """Adam whose moments persist across calls and that steps only selected rows.

    MSO optimises one sub-problem after another. A fresh Adam for each would forget
    the per-parameter step sizes it has learnt and, with its bias correction, kick
    every parameter by about ``lr`` at each restart; a warm-up against that kick
    would then eat most of a short stage. Here every row (a view's pose, a
    keypoint's depth) keeps its own moments and step count, steps only while its
    sub-problem is active, and is warmed up once, over its own first ``warmup`` steps.

    Args:
        params: tensors (rows first) to optimise; their ``.grad`` is read.
        betas, eps: Adam's constants.
        warmup: steps over which a row's learning rate ramps up linearly.
    """

    def __init__(self, params: list[torch.Tensor], betas=(0.9, 0.9), eps: float = 1e-8, warmup: int = 0):
        self.params = list(params)
        self.betas, self.eps, self.warmup = betas, eps, warmup
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = [torch.zeros(p.shape[0], dtype=p.dtype, device=p.device) for p in self.params]

    @torch.no_grad()
    def step(self, lrs: list[float], rows: list[torch.Tensor]) -> None:
        """One step of each parameter with learning rate ``lrs[k]`` on its boolean ``rows[k]``."""
        b1, b2 = self.betas
        for p, m, v, t, lr, mask in zip(self.params, self.m, self.v, self.t, lrs, rows):
            if p.grad is None or not bool(mask.any()):
                continue
            # every row active (single-stage BA, Global): a slice, so no gather/scatter
            sel = slice(None) if bool(mask.all()) else torch.nonzero(mask).squeeze(1)
            g = p.grad[sel]
            t_rows = t[sel] + 1
            m_rows = b1 * m[sel] + (1 - b1) * g
            v_rows = b2 * v[sel] + (1 - b2) * g * g
            shape = (-1,) + (1,) * (p.dim() - 1)
            m_hat = m_rows / (1 - b1 ** t_rows).view(shape)
            v_hat = v_rows / (1 - b2 ** t_rows).view(shape)
            ramp = torch.clamp(t_rows / self.warmup, max=1.0).view(shape) if self.warmup > 0 else 1.0
            p[sel] = p[sel] - lr * ramp * m_hat / (v_hat.sqrt() + self.eps)
            m[sel], v[sel], t[sel] = m_rows, v_rows, t_rows
