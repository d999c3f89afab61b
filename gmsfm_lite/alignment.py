"""Global alignment (GA): the paper's Eq. 1, MASt3R-SfM's coarse stage.

Every view n gets a similarity ``world_from_cam``: rotation ``R_n``, centre ``c_n``
and a log scale of its pointmap, so a keypoint's pointmap point ``X`` lands at
``s_n R_n X + c_n`` in the world. Eq. 1 sums, over all pairs ``(n, m) ∈ E`` and their
matches ``p``, the confidence-weighted distance between the two world positions
of the same match:

    e_pos = Σ_(n,m)∈E Σ_p∈M_nm  c^p · ρ(‖X_n^p − X_m^p‖)

with MASt3R-SfM's robust kernel ``ρ`` (g = 1.5, :func:`~gmsfm_lite.optim.robust_kernel`)
and the sum divided by ``Σ c^p`` so the learning rate does not depend on the
number of matches. Only poses and scales move here; focal lengths and depths
are refined by bundle adjustment (Eq. 2).

Gauge: the anchor view (the best-connected one) is held at the identity pose, and
every pointmap is first divided by its median depth, so all parameters are of
order 1 and results repeat exactly. The scale gauge is a setting:
``scale_gauge="anchor"`` holds the anchor's scale at 1 (world units are "median
depths of the anchor"); ``"smallest"`` holds the smallest scale at 1, as the
public code does. With only the anchor's scale held, Eq. 1 falls further when a
group of views far from the anchor shrinks its pointmaps together, so its true
minimum can lie far from the right poses (``courtyard-clean``: docs/optimisation.md);
holding the smallest scale closes that valley, since shrinking any view then
enlarges all the others. Adam runs the paper's 500 small steps and keeps
``"anchor"`` by default (its numbers throughout the project); LM goes all the way
to the minimum and takes ``"smallest"`` by default.

Two starts: ``"spanning-tree"`` chains weighted Procrustes (Umeyama with scale)
along a maximum spanning tree of the pair weights — the classical start DUSt3R's
dense alignment uses; ``"identity"`` puts every camera at the origin, as the
public MASt3R-SfM code does, and leaves the registration to Adam.

Two solvers: ``AlignmentConfig(solver="adam")`` (the paper's, the default) and
``solver="lm"``, Levenberg–Marquardt on the same Eq. 1, with the smallest scale held
unless ``scale_gauge`` says otherwise (``levenberg_marquardt.AlignmentProblem``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import torch
from tqdm.auto import tqdm

from .correspondences import Correspondences
from .errors import ConfigError, ReconstructionError
from .geometry import axis_angle_to_rotmat, invert_rigid, nearest_rotation, rigid_matrix, umeyama
from .levenberg_marquardt import (AlignmentProblem, AlignmentRows, LMConfig, check_scale_gauge, check_solver,
                                  levenberg_marquardt)
from .optim import LazyAdam, ViewChunks, check_robust_exponent, cosine_lr, resolve_device, robust_kernel
from .pointmaps import median_depths
from .scene import Scene

INITS = ("spanning-tree", "identity")


@dataclass(frozen=True)
class AlignmentConfig:
    """Settings of the global alignment.

    ``lr=None`` picks 0.07 for the identity start (the public code's value: Adam
    has to travel far) and 0.01 for the spanning-tree start (it starts close, and
    Adam's first steps are about ``lr`` long whatever the gradient).

    ``solver="lm"``: Levenberg–Marquardt (``lm`` its settings, ``iterations`` its cap;
    the learning-rate fields are unused).

    ``scale_gauge``: ``"anchor"`` or ``"smallest"`` (module docstring); ``None`` picks
    ``"anchor"`` for Adam and ``"smallest"`` for LM (:attr:`gauge`).
    """

    iterations: int = 500  # the paper's experiments
    lr: float | None = None
    init: str = "spanning-tree"
    robust_g: float = 1.5
    betas: tuple[float, float] = (0.9, 0.9)
    warmup: int = 20  # linear warm-up: Adam's first steps are ~lr long and would kick a good start away
    solver: str = "adam"
    lm: LMConfig = LMConfig()
    scale_gauge: str | None = None

    def __post_init__(self):
        check_solver(self.solver)
        if self.scale_gauge is not None:
            check_scale_gauge(self.scale_gauge)
        if self.init not in INITS:
            raise ConfigError(f"init must be one of {INITS}, got {self.init!r}")
        if self.iterations < 0:
            raise ConfigError(f"iterations must be >= 0, got {self.iterations}")
        if self.lr is not None and self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        check_robust_exponent(self.robust_g, "AlignmentConfig.robust_g")

    @property
    def learning_rate(self) -> float:
        if self.lr is not None:
            return self.lr
        return 0.07 if self.init == "identity" else 0.01

    @property
    def gauge(self) -> str:
        """The scale gauge that runs: ``scale_gauge``, or the solver's default."""
        if self.scale_gauge is not None:
            return self.scale_gauge
        return "smallest" if self.solver == "lm" else "anchor"


@dataclass
class AlignmentResult:
    """Outcome of :func:`global_alignment`.

    Attributes:
        world_from_cam: (N, 4, 4) rigid camera poses in the world (NaN for views not aligned).
        scale: (N,) world units per unit of the view's raw pointmap (NaN if not aligned).
        aligned: (N,) bool, view took part (it is connected to the anchor by matches).
        anchor: the view that fixes the gauge.
        loss_history: Eq. 1 (normalised) at each iteration (before an LM step).
        init_world_from_cam, init_scale: the start, for comparison.
        seconds: wall time.
        solver: the solver that ran ("adam" or "lm").
        scale_gauge: the scale gauge it ran with ("anchor" or "smallest").
    """

    world_from_cam: np.ndarray
    scale: np.ndarray
    aligned: np.ndarray
    anchor: int
    loss_history: list[float] = field(default_factory=list)
    init_world_from_cam: np.ndarray | None = None
    init_scale: np.ndarray | None = None
    seconds: float = 0.0
    solver: str = "adam"
    scale_gauge: str = "anchor"

    @property
    def cam_from_world(self) -> np.ndarray:
        """(N, 4, 4) inverse poses (NaN where not aligned)."""
        out = np.full_like(self.world_from_cam, np.nan)
        out[self.aligned] = invert_rigid(self.world_from_cam[self.aligned])
        return out

    def world_points(self, scene: Scene, rows=None) -> np.ndarray:
        """World position of keypoints (default all) from their pointmaps. (R, 3)"""
        rows = np.arange(scene.n_keypoints) if rows is None else np.asarray(rows)
        v = scene.keypoint_view()[rows]
        T = self.world_from_cam[v]
        p = scene.kp_pts3d[rows] * self.scale[v][:, None]
        return np.einsum("kij,kj->ki", T[:, :3, :3], p) + T[:, :3, 3]


def _component_of_anchor(n_views: int, corr: Correspondences, weights: np.ndarray, scene: Scene):
    graph = nx.Graph()
    graph.add_nodes_from(range(n_views))
    for p in np.flatnonzero(weights > 0):
        i, j = scene.pair_index[p]
        graph.add_edge(int(i), int(j), weight=float(weights[p]))
    strength = np.array([graph.degree(v, weight="weight") for v in range(n_views)], dtype=float)
    if strength.max(initial=0) <= 0:
        raise ReconstructionError("no pair has any match to align views with")
    # the component with the most views (then the most weight), not the strongest view's: a small
    # tight cluster (views of something else, all matched to each other) can hold the strongest view
    largest = max(nx.connected_components(graph), key=lambda c: (len(c), strength[list(c)].sum(), -min(c)))
    component = np.zeros(n_views, bool)
    component[list(largest)] = True
    anchor = int(np.argmax(np.where(component, strength, -np.inf)))
    return graph, anchor, component


def _robust_procrustes(src, dst, w, rounds: int = 3):
    """Umeyama with scale, re-weighted a few times (Cauchy weights) against wrong matches."""
    s, R, t = umeyama(src, dst, w)
    for _ in range(rounds):
        r = np.linalg.norm(s * src @ R.T + t - dst, axis=1)
        scale = 2.0 * max(np.median(r), 1e-9)
        s, R, t = umeyama(src, dst, w / (1.0 + (r / scale) ** 2))
    return s, R, t


def spanning_tree_init(scene: Scene, corr: Correspondences, pts_norm: np.ndarray, graph: nx.Graph, anchor: int):
    """Chain weighted Procrustes along the maximum spanning tree, from the anchor.

    Returns ``(world_from_cam (N, 4, 4), scale (N,))`` for the normalised pointmaps
    ``pts_norm`` (K, 3); views outside the anchor's component stay NaN.
    """
    n = scene.n_views
    T = np.full((n, 4, 4), np.nan)
    s = np.full(n, np.nan)
    T[anchor], s[anchor] = np.eye(4), 1.0
    tree = nx.maximum_spanning_tree(graph.subgraph(nx.node_connected_component(graph, anchor)))
    for parent, child in nx.bfs_edges(tree, anchor):
        i, j = min(parent, child), max(parent, child)
        rows = np.flatnonzero((corr.view_a == i) & (corr.view_b == j))
        kp_parent, kp_child = (corr.kp_a[rows], corr.kp_b[rows]) if parent == i else (corr.kp_b[rows], corr.kp_a[rows])
        # child pointmap -> parent pointmap, then parent -> world
        sc, Rc, tc = _robust_procrustes(pts_norm[kp_child], pts_norm[kp_parent], corr.conf[rows])
        Rp, tp = T[parent, :3, :3], T[parent, :3, 3]
        T[child] = rigid_matrix(Rp @ Rc, s[parent] * (Rp @ tc) + tp)
        s[child] = s[parent] * sc
    return T, s


def eq1_terms(x_a: torch.Tensor, x_b: torch.Tensor, conf: torch.Tensor, g: float) -> torch.Tensor:
    """Eq. 1's term of each match: ``c^p ρ(‖X_n^p − X_m^p‖)``. (3, M), (3, M) world points, (M,) -> (M,).

    The columns of ``x_a`` and ``x_b`` are the world positions of a match's two keypoints (each
    view's pointmap moved by its ``world_from_cam`` similarity); ``conf`` their confidences.
    """
    diff = x_a - x_b
    dist = torch.sqrt((diff * diff).sum(0) + 1e-20)  # written out: norm(dim=0) is slow on CPU
    return conf * robust_kernel(dist, g)


def global_alignment(scene: Scene, corr: Correspondences, config: AlignmentConfig = AlignmentConfig(),
                     device: str | torch.device | None = None, progress: bool = False) -> AlignmentResult:
    """Minimise Eq. 1 over the poses and pointmap scales of the views ``corr`` connects.

    Args:
        scene: the scene (pointmaps at its keypoints).
        corr: the matches ``E``, ``M`` to align with.
        config: iterations, learning rate, start, robust kernel.
        device: torch device ("cpu" default, "cuda").
        progress: show a tqdm bar.
    """
    t0 = time.perf_counter()
    dev = resolve_device(device)
    n = scene.n_views
    weights = corr.pair_weights(scene.n_pairs)
    graph, anchor, aligned = _component_of_anchor(n, corr, weights, scene)
    depth = median_depths(scene)
    kp_view = scene.keypoint_view()
    pts_norm = scene.kp_pts3d / depth[kp_view][:, None]

    if config.init == "spanning-tree":
        T0, s0 = spanning_tree_init(scene, corr, pts_norm, graph, anchor)
    else:
        T0 = np.where(aligned[:, None, None], np.eye(4), np.nan)
        s0 = np.where(aligned, 1.0, np.nan)

    use = corr.within(np.flatnonzero(aligned))
    ka, kb, w = corr.kp_a[use], corr.kp_b[use], corr.conf[use]
    used_kp, inverse = np.unique(np.concatenate([ka, kb]), return_inverse=True)
    ia, ib = inverse[: len(ka)], inverse[len(ka):]

    dtype = torch.float32
    P = torch.tensor(pts_norm[used_kp].T.copy(), dtype=dtype, device=dev)  # (3, Ku) columns, see ViewChunks
    chunks = ViewChunks(kp_view[used_kp])  # used_kp is sorted, hence sorted by view
    ia_t, ib_t = torch.tensor(ia, device=dev), torch.tensor(ib, device=dev)
    w_t = torch.tensor(w / max(w.sum(), 1e-12), dtype=dtype, device=dev)
    safe_T0 = np.where(aligned[:, None, None], T0, np.eye(4))
    R0 = torch.tensor(safe_T0[:, :3, :3], dtype=dtype, device=dev)
    c0 = torch.tensor(safe_T0[:, :3, 3], dtype=dtype, device=dev)
    logs0 = torch.tensor(np.log(np.where(aligned, s0, 1.0)), dtype=dtype, device=dev)
    free = torch.tensor(aligned & (np.arange(n) != anchor), device=dev)[:, None]
    aligned_t = torch.tensor(aligned, device=dev)
    smallest = config.gauge == "smallest"
    scale_free = aligned_t[:, None] if smallest else free  # the normalisation in current() holds the smallest

    rotvec = torch.zeros((n, 3), dtype=dtype, device=dev, requires_grad=True)
    centre = torch.zeros((n, 3), dtype=dtype, device=dev, requires_grad=True)
    logs = torch.zeros((n, 1), dtype=dtype, device=dev, requires_grad=True)

    def current():
        # anchor and unaligned views keep their start: masked so their gradient is exactly 0
        R = R0 @ axis_angle_to_rotmat(rotvec * free)
        c = c0 + centre * free
        s = torch.exp(logs0 + logs[:, 0] * scale_free[:, 0])
        if smallest:  # rescale the world so that the smallest aligned scale is 1
            s_min = s[aligned_t].min()
            s, c = torch.where(aligned_t, s / s_min, s), c / s_min
        return R, c, s

    if config.solver == "lm":  # float64 from the numpy start, not from the float32 tensors above
        def f64(x):
            return torch.tensor(x, dtype=torch.float64, device=dev)

        pair_keys = corr.view_b[use] * n + corr.view_a[use]
        order = np.argsort(pair_keys, kind="stable")
        rows = AlignmentRows(ia=ia_t[order], ib=ib_t[order], view_a=torch.tensor(corr.view_a[use][order], device=dev),
                             view_b=torch.tensor(corr.view_b[use][order], device=dev),
                             weight=f64(w[order] / max(w.sum(), 1e-12)), pair_keys=pair_keys[order])
        problem = AlignmentProblem(f64(safe_T0[:, :3, :3]), f64(safe_T0[:, :3, 3]), f64(np.log(np.where(aligned, s0, 1.0))),
                                   f64(pts_norm[used_kp].T), torch.tensor(kp_view[used_kp], device=dev), rows,
                                   free[:, 0], config.robust_g, config.gauge, aligned_t)
        history = levenberg_marquardt(problem, config.iterations, config.lm, progress=progress,
                                      desc="global alignment (Eq. 1), LM")
        R, c, s = problem.R, problem.c, torch.exp(problem.logs)
        return _alignment_result(R, c, s, aligned, anchor, depth, history, T0, s0, t0, config)

    # the package's one Adam (every row steps here); torch.optim.Adam's first use imports torch._dynamo, 1.2-1.7 s
    params = [rotvec, centre, logs]
    opt, every_row = LazyAdam(params, config.betas), [torch.ones(n, dtype=torch.bool, device=dev)] * len(params)
    history = []
    for it in tqdm(range(config.iterations), desc="global alignment (Eq. 1)", disable=not progress, leave=False):
        R, c, s = current()
        X = chunks.rigid(R, c, P, scale=s)
        loss = eq1_terms(X.index_select(1, ia_t), X.index_select(1, ib_t), w_t, config.robust_g).sum()
        for p in params:
            p.grad = None
        loss.backward()
        opt.step([cosine_lr(config.learning_rate, it, config.iterations, config.warmup)] * len(params), every_row)
        history.append(float(loss.detach()))

    with torch.no_grad():
        R, c, s = current()
    return _alignment_result(R, c, s, aligned, anchor, depth, history, T0, s0, t0, config)


def _alignment_result(R, c, s, aligned, anchor, depth, history, T0, s0, t0, config) -> AlignmentResult:
    """The result from the optimised rotations (N, 3, 3), centres (N, 3) and normalised scales (N,)."""
    n = len(aligned)
    world_from_cam = np.full((n, 4, 4), np.nan)
    world_from_cam[aligned] = rigid_matrix(nearest_rotation(R.double().cpu().numpy()), c.double().cpu().numpy())[aligned]
    scale = np.where(aligned, s.double().cpu().numpy() / depth, np.nan)
    return AlignmentResult(
        world_from_cam=world_from_cam, scale=scale, aligned=aligned, anchor=anchor, loss_history=history,
        init_world_from_cam=T0, init_scale=s0 / depth, seconds=time.perf_counter() - t0,
        solver=config.solver, scale_gauge=config.gauge,
    )
