"""Bundle adjustment (Eq. 2): gradient, subsets, accuracy on synthetic orbits."""

import numpy as np
import pytest
import torch

from gmsfm_lite.alignment import global_alignment
from gmsfm_lite.bundle_adjustment import BAConfig, BundleAdjuster, ReprojectionLoss, bundle_adjust, start_from_alignment
from gmsfm_lite.correspondences import Correspondences
from gmsfm_lite.metrics import pose_metrics
from gmsfm_lite.optim import ViewChunks, reported_residuals
from gmsfm_lite.synthetic import make_scene


def test_hand_written_gradient_matches_autograd():
    torch.manual_seed(0)
    view = np.array([0, 0, 1, 1, 1, 2])
    chunks = ViewChunks(view)
    Y = torch.randn(3, 6, dtype=torch.float64)
    Y[2] = Y[2].abs() + 2
    f = torch.tensor([300.0, 350.0, 400.0], dtype=torch.float64)
    pp = torch.randn(2, 3, dtype=torch.float64) * 5 + 100
    obs = torch.randn(2, 6, dtype=torch.float64) * 30 + 100
    w = torch.rand(6, dtype=torch.float64)
    view_t = torch.tensor(view)

    def fn(Y, f, pp):
        return ReprojectionLoss.apply(Y, f, pp, obs, w, view_t, chunks, 0.5)[0]

    assert torch.autograd.gradcheck(fn, (Y.requires_grad_(), f.requires_grad_(), pp.requires_grad_()))


@pytest.fixture(scope="module")
def orbit_clean():
    scene = make_scene("orbit-clean", seed=0)
    corr = Correspondences.from_scene(scene)
    return scene, corr, global_alignment(scene, corr)


def test_clean_orbit_meets_the_accuracy_targets(orbit_clean):
    """Issue 3: 20-view clean orbit, GA + BA: RRE < 0.5°, RTE < 1°, AUC@5 > 90."""
    scene, corr, ga = orbit_clean
    result, _ = bundle_adjust(scene, corr, ga)
    m = pose_metrics(result.cam_from_world, scene.gt_cam_from_world, ga.aligned)
    print(f"clean orbit GA+BA: RRE {m.rre_mean:.3f} RTE {m.rte_mean:.3f} AUC@5 {m.auc5:.1f}")
    assert m.rre_mean < 0.5 and m.rte_mean < 1.0 and m.auc5 > 90
    assert result.final_error < result.error_history[0]
    assert len(result.error_history) == 500


def test_noise_free_orbit_is_nearly_exact():
    scene = make_scene("orbit-noisefree", seed=0)
    corr = Correspondences.from_scene(scene)
    result, _ = bundle_adjust(scene, corr, global_alignment(scene, corr))
    m = pose_metrics(result.cam_from_world, scene.gt_cam_from_world, np.ones(scene.n_views, bool))
    print(f"noise-free orbit GA+BA: RRE {m.rre_mean:.4f}")
    assert m.rre_mean < 0.05
    assert np.allclose(result.K[:, 0, 0], scene.gt_K[:, 0, 0], rtol=0.01)


def test_subset_moves_only_its_views(orbit_clean):
    scene, corr, ga = orbit_clean
    c, f, d = start_from_alignment(scene, ga)
    ba = BundleAdjuster(scene, corr, c, f, d, np.arange(scene.n_views), BAConfig())
    before_T, before_d = ba.cam_from_world(), ba.depths()
    group = [1, 2, 3, 4]
    rows = ba.rows_within(group)
    history = ba.optimize(30, rows=rows, free_views=group, fixed_views=[2])
    after_T, after_d = ba.cam_from_world(), ba.depths()
    moved = np.abs(after_T - before_T).max((1, 2)) > 0
    assert moved[[1, 3, 4]].all()
    assert not moved[[0, 2] + list(range(5, scene.n_views))].any(), "views outside the group or fixed must not move"
    kv = scene.keypoint_view()
    outside = ~np.isin(kv, group) & np.isfinite(before_d)
    np.testing.assert_array_equal(after_d[outside], before_d[outside])
    assert history[-1] < history[0]
    assert ba.mean_error(rows) == pytest.approx(_reprojection_error(scene, ba, rows), rel=1e-4)  # float32 inside


def _reprojection_error(scene, ba, rows) -> float:
    """e_rep over match ``rows`` from the adjuster's read-out poses, focals and depths, in numpy:
    each keypoint lifted along its pixel's ray to its depth, projected into the other view."""
    T, K, depth = ba.cam_from_world(), ba.intrinsics(), ba.depths()
    kv, xy = scene.keypoint_view(), scene.kp_xy
    a, b = ba.corr.kp_a[rows], ba.corr.kp_b[rows]

    def lifted(kp):  # (n, 3) world points
        v = kv[kp]
        ray = np.einsum("nij,nj->ni", np.linalg.inv(K[v]), np.c_[xy[kp], np.ones(len(kp))])
        X_cam = ray * depth[kp, None]
        return np.einsum("nji,nj->ni", T[v, :3, :3], X_cam - T[v, :3, 3])

    def projected(X, v):  # (n, 2) pixels
        x = np.einsum("nij,nj->ni", K[v], np.einsum("nij,nj->ni", T[v, :3, :3], X) + T[v, :3, 3])
        return x[:, :2] / x[:, 2:]

    into_a = np.linalg.norm(projected(lifted(b), kv[a]) - xy[a], axis=1)
    into_b = np.linalg.norm(projected(lifted(a), kv[b]) - xy[b], axis=1)
    return float(np.concatenate([into_a, into_b]).mean())


def test_reported_residuals_cap_at_the_diagonal_and_count_points_behind_as_it():
    r = torch.tensor([0.5, 900.0, 3.0, 2e7])
    depth = torch.tensor([1.0, 2.0, -0.1, 1e-9])
    cap = torch.tensor([800.0, 800.0, 800.0, 500.0])
    assert reported_residuals(r, depth, cap).tolist() == [0.5, 800.0, 800.0, 500.0]


@pytest.mark.parametrize("solver", ["adam", "lm"])
def test_e_rep_counts_a_point_behind_a_camera_as_the_image_diagonal(orbit_clean, solver):
    # a view moved along its axis to the middle of the orbit has about half the scene behind it:
    # the projection's clamp would put each such point 10^6-10^7 px away, e_rep counts each as the
    # image's diagonal, and the solver's own figure (the error before its first step) is the adjuster's
    scene, corr, ga = orbit_clean
    c, f, d = start_from_alignment(scene, ga)
    c = c.copy()
    centre_in_view = c[3, :3, :3] @ np.nanmean(ga.world_from_cam[:, :3, 3], 0) + c[3, :3, 3]
    c[3, 2, 3] -= centre_in_view[2]
    ba = BundleAdjuster(scene, corr, c, f, d, np.arange(scene.n_views), BAConfig(solver=solver))
    rows = ba.rows_within([2, 3])
    before = ba.mean_error(rows)
    assert 0.1 * np.hypot(*scene.image_sizes[3]) < before < np.hypot(*scene.image_sizes[3])
    history = ba.optimize(1, rows=rows, free_views=[2, 3], fixed_views=[2])
    assert history[0] == pytest.approx(before, rel=1e-4)


def test_parameters_without_a_term_do_not_drift_on_momentum(orbit_clean):
    # after a run over every match, a run over pairs inside [1..4] must leave the depths of
    # keypoints those pairs do not use where they were, though the views are free and Adam has momentum
    scene, corr, ga = orbit_clean
    c, f, d = start_from_alignment(scene, ga)
    ba = BundleAdjuster(scene, corr, c, f, d, np.arange(scene.n_views), BAConfig())
    ba.optimize(10)
    group = [1, 2, 3, 4]
    rows = ba.rows_within(group)
    used = np.zeros(scene.n_keypoints, bool)
    used[ba.corr.kp_a[rows]] = used[ba.corr.kp_b[rows]] = True
    before = ba.depths()
    ba.optimize(10, rows=rows, free_views=group, fixed_views=[2])
    after = ba.depths()
    idle = np.isin(scene.keypoint_view(), group) & ~used & np.isfinite(before)
    assert idle.sum() > 0 and (np.isin(scene.keypoint_view(), group) & used).sum() > 0
    np.testing.assert_array_equal(after[idle], before[idle])
    assert not np.array_equal(after[used], before[used])


def test_depths_stay_positive(orbit_clean):
    scene, corr, ga = orbit_clean
    result, _ = bundle_adjust(scene, corr, ga, BAConfig(iterations=20))
    d = result.depth[np.isfinite(result.depth)]
    assert (d > 0).all()


def test_error_before_a_step_is_the_error_after_the_previous_one(orbit_clean):
    # MSO's all-view trace relies on this to skip a forward pass per Global iteration
    scene, corr, ga = orbit_clean
    c, f, d = start_from_alignment(scene, ga)
    ba = BundleAdjuster(scene, corr, c, f, d, np.arange(scene.n_views), BAConfig())
    after = []
    history = ba.optimize(12, on_step=lambda _e: after.append(ba.mean_error()))
    assert history[1:] + [ba.mean_error()] == pytest.approx(after, rel=1e-6)
    assert len(set(after)) > 1
