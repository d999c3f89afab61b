"""Global alignment (Eq. 1)."""

import numpy as np
import pytest
import torch

from gmsfm_lite.alignment import AlignmentConfig, global_alignment
from gmsfm_lite.correspondences import Correspondences
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.geometry import axis_angle_to_rotmat
from gmsfm_lite.metrics import pose_metrics
from gmsfm_lite.synthetic import make_scene


@pytest.fixture(scope="module")
def noisefree():
    scene = make_scene("orbit-noisefree", seed=1)
    return scene, Correspondences.from_scene(scene)


def test_spanning_tree_start_is_exact_without_noise(noisefree):
    scene, corr = noisefree
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=0))
    m = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned)
    assert ga.aligned.all() and m.rre_mean < 0.02 and m.rte_mean < 0.05
    # the anchor fixes the gauge: identity pose
    assert np.allclose(ga.world_from_cam[ga.anchor], np.eye(4))


def test_aligned_pointmaps_agree_in_the_world(noisefree):
    scene, corr = noisefree
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=50))
    X = ga.world_points(scene)
    d = np.linalg.norm(X[corr.kp_a] - X[corr.kp_b], axis=1)
    assert np.median(d) < 1e-3 * np.median(np.linalg.norm(X - X.mean(0), axis=1))


def test_optimisation_lowers_eq1():
    scene = make_scene("orbit-small", seed=0)
    corr = Correspondences.from_scene(scene)
    tree = global_alignment(scene, corr, AlignmentConfig(iterations=200))
    assert tree.loss_history[-1] < tree.loss_history[0]
    m = pose_metrics(tree.cam_from_world, scene.gt_cam_from_world, tree.aligned)
    assert m.rre_mean < 2.0
    # from the identity start Adam has to do all the work: the loss must fall a lot
    ident = global_alignment(scene, corr, AlignmentConfig(init="identity", iterations=200))
    assert ident.loss_history[-1] < 0.5 * ident.loss_history[0]


def test_identity_start_is_offered_and_differs(noisefree):
    scene, corr = noisefree
    ga = global_alignment(scene, corr, AlignmentConfig(init="identity", iterations=30))
    assert np.allclose(ga.init_world_from_cam[ga.aligned], np.eye(4))
    assert AlignmentConfig(init="identity").learning_rate == 0.07
    with pytest.raises(ConfigError, match="init"):
        AlignmentConfig(init="random")


def test_same_input_same_result():
    scene = make_scene("orbit-small", seed=2)
    corr = Correspondences.from_scene(scene)
    a = global_alignment(scene, corr, AlignmentConfig(iterations=40))
    b = global_alignment(scene, corr, AlignmentConfig(iterations=40))
    np.testing.assert_array_equal(a.world_from_cam, b.world_from_cam)
    assert a.loss_history == b.loss_history


def test_views_without_matches_are_not_aligned():
    scene = make_scene("orbit-small", seed=0)
    keep = scene.pair_index.min(1) > 0  # drop every pair of view 0
    corr = Correspondences.from_scene(scene, pair_mask=keep)
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=5))
    assert not ga.aligned[0] and ga.aligned[1:].all()
    assert np.isnan(ga.world_from_cam[0]).all()


def _tiny_alignment_problem(scale_gauge="anchor"):
    """4 views, 12 keypoints, 10 matches sorted by (view b, view a); view 0 the anchor."""
    from gmsfm_lite.levenberg_marquardt import AlignmentProblem, AlignmentRows

    g = torch.Generator().manual_seed(0)
    f64 = torch.float64
    n = 4
    kv = torch.arange(12) // 3
    a = torch.tensor([0, 1, 2, 3, 4, 5, 0, 3, 6, 1])
    b = torch.tensor([3, 6, 7, 9, 10, 11, 8, 10, 11, 9])
    keys = (kv[b] * n + kv[a]).numpy()
    order = torch.as_tensor(np.argsort(keys, kind="stable"))
    rows = AlignmentRows(ia=a[order], ib=b[order], view_a=kv[a][order], view_b=kv[b][order],
                         weight=torch.rand(10, generator=g, dtype=f64), pair_keys=keys[order.numpy()])
    R = axis_angle_to_rotmat(0.3 * torch.randn(n, 3, generator=g, dtype=f64))
    c, logs = torch.randn(n, 3, generator=g, dtype=f64), 0.2 * torch.randn(n, generator=g, dtype=f64)
    problem = AlignmentProblem(R, c, logs,
                               torch.randn(3, 12, generator=g, dtype=f64), kv, rows,
                               torch.tensor([False, True, True, True]), 1.5, scale_gauge)
    return problem


@pytest.mark.parametrize("scale_gauge", ["anchor", "smallest"])
def test_eq1_normal_equations_match_autograd(scale_gauge):
    # the LM system's gradient is the robust cost's, and H = J^T W J with the IRLS weights
    from gmsfm_lite.levenberg_marquardt import MIN_RESIDUAL_GA, irls_weight, robust_cost

    p = _tiny_alignment_problem(scale_gauge)
    system = p.linearise()

    def moved(step):  # the solver's own parametrisation, without the gauge's rescaling
        d = step.reshape(p.n, 7)
        return axis_angle_to_rotmat(d[:, :3]) @ p.R, p.c + d[:, 3:6], p.logs + d[:, 6]

    def cost(step):
        r, o = p.residuals(moved(step))[1], (1 / 1.5) ** 2  # o = (1/g)^(1/(g-1))
        return (p.rows.weight * ((r + o) ** 1.5 - o ** 1.5)).sum()

    zero = torch.zeros(7 * p.n, dtype=torch.float64)
    torch.testing.assert_close(system.grad, torch.autograd.functional.jacobian(cost, zero), rtol=1e-9, atol=1e-12)
    assert system.cost == pytest.approx(robust_cost(p.residuals(moved(zero))[1], p.rows.weight, 1.5))
    J = torch.autograd.functional.jacobian(lambda s: p.residuals(moved(s))[0], zero)  # (3, M, 7N)
    w = irls_weight(p.residuals(moved(zero))[1], p.rows.weight, 1.5, MIN_RESIDUAL_GA)
    torch.testing.assert_close(system.H, torch.einsum("cmi,m,cmj->ij", J, w, J), rtol=1e-9, atol=1e-12)


def test_the_smallest_scale_gauge_holds_the_smallest_scale_at_one():
    p = _tiny_alignment_problem("smallest")
    assert float(p.logs.min()) == 0.0  # the start is rescaled into the gauge
    smallest = int(p.logs.argmin())
    held = set(range(7 * p.n)) - set(p.linearise().free_index.tolist())
    assert held >= {0, 1, 2, 3, 4, 5} and 7 * smallest + 6 in held  # the anchor's pose, the smallest scale
    assert smallest == 0 or 6 not in held  # the anchor's scale moves unless it is the smallest
    step = torch.zeros(7 * p.n, dtype=torch.float64)
    step[7 * int(torch.argsort(p.logs)[1]) + 6] = -1.0  # shrink another view far below the smallest
    R, c, logs = p._state(step)
    assert float(logs.min()) == pytest.approx(0.0, abs=1e-15) and (logs >= 0).all()
    with pytest.raises(ConfigError, match="scale_gauge"):
        AlignmentConfig(scale_gauge="median")
    assert (AlignmentConfig().gauge, AlignmentConfig(solver="lm").gauge) == ("anchor", "smallest")
    assert AlignmentConfig(solver="lm", scale_gauge="anchor").gauge == "anchor"


def test_lm_on_eq1_ends_where_adam_does_and_the_smallest_scale_closes_the_shrinking_valley():
    # docs/optimisation.md: with only the anchor's scale held, Eq. 1 on courtyard-clean falls further as
    # far views shrink their pointmaps, and LM follows that valley to bad translations
    from gmsfm_lite.levenberg_marquardt import LMConfig

    scene = make_scene("orbit-small", seed=0)
    corr = Correspondences.from_scene(scene)
    adam = global_alignment(scene, corr, AlignmentConfig(scale_gauge="smallest"))
    lm = global_alignment(scene, corr, AlignmentConfig(solver="lm", lm=LMConfig(ftol=1e-9)))
    assert (lm.solver, lm.scale_gauge) == ("lm", "smallest")
    assert lm.loss_history[-1] == pytest.approx(adam.loss_history[-1], rel=1e-3)
    assert len(lm.loss_history) < 100
    from gmsfm_lite.pointmaps import median_depths

    normalised = (lm.scale * median_depths(scene))[lm.aligned]
    assert normalised.min() == pytest.approx(1.0, abs=1e-12)

    scene = make_scene("courtyard-clean", seed=0)
    corr = Correspondences.from_scene(scene)
    rte, spread = {}, {}
    for gauge in ("anchor", "smallest"):
        ga = global_alignment(scene, corr, AlignmentConfig(solver="lm", scale_gauge=gauge))
        rte[gauge] = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned).rte_mean
        spread[gauge] = ga.scale[ga.aligned].min() / ga.scale[ga.aligned].max()
    assert rte["anchor"] > 4 * rte["smallest"] and spread["anchor"] < 0.1 * spread["smallest"]
