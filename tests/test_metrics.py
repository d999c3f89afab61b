"""Metrics: hand-computed cases and properties (docs/evaluation.md)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gmsfm_lite.geometry import axis_angle_to_rotmat_np, look_at_cam_from_world, rigid_matrix
from gmsfm_lite.metrics import (
    auc, pair_errors, point_cloud_metrics, pose_metrics, pruning_precision_recall, transform_cameras,
)


def ring(n=6, seed=0):
    rng = np.random.default_rng(seed)
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = np.array([5 * np.cos(a), 5 * np.sin(a), rng.uniform(0, 1)])
        poses.append(look_at_cam_from_world(c, rng.normal(0, 0.2, 3)))
    return np.array(poses)


def test_hand_computed_rre_rte():
    gt = np.stack([np.eye(4), rigid_matrix(np.eye(3), [1.0, 0, 0])])
    # estimate: second camera rotated by 10° about z and translated along (1, 1, 0)
    est = np.stack([np.eye(4), rigid_matrix(axis_angle_to_rotmat_np([0, 0, np.radians(10)]), [1.0, 1.0, 0])])
    pe = pair_errors(est, gt, np.array([True, True]))
    assert pe.pairs.tolist() == [[0, 1]]
    assert np.isclose(pe.rre[0], 10.0)
    # T_01 = T_0 T_1^-1 = T_1^-1 has translation -R_1^T t_1; the true one is -(1, 0, 0)
    R1 = axis_angle_to_rotmat_np([0, 0, np.radians(10)])
    t_est = -(R1.T @ [1.0, 1.0, 0])
    assert np.isclose(pe.rte[0], np.degrees(np.arccos(abs(t_est @ [-1, 0, 0]) / np.linalg.norm(t_est))))


def test_rte_ignores_sign():
    gt = np.stack([np.eye(4), rigid_matrix(np.eye(3), [1.0, 0, 0])])
    est = np.stack([np.eye(4), rigid_matrix(np.eye(3), [-3.0, 0, 0])])
    assert pair_errors(est, gt, np.ones(2, bool)).rte[0] == 0.0


def test_auc_hand_computed_and_unregistered_views_fail():
    # errors 0.5, 1.5, 2.5, inf: fractions below 1..5 are 1/4, 2/4, 3/4, 3/4, 3/4
    assert np.isclose(auc(np.array([0.5, 1.5, 2.5, np.inf]), 5), 100 * np.mean([0.25, 0.5, 0.75, 0.75, 0.75]))
    assert auc(np.array([1.0]), 1) == 0.0  # strict "<"
    gt = ring(5)
    m = pose_metrics(gt, gt, np.array([True, True, True, True, False]))
    assert m.n_pairs == 10 and m.sfm_rate == 80.0
    assert np.isclose(m.auc5, 60.0)  # 6 of 10 pairs have both views registered, all perfect
    assert m.rre_mean < 1e-6 and np.isfinite(m.rre_mean)


def test_views_selection_and_nan_ground_truth():
    gt = ring(6)
    gt_nan = gt.copy()
    gt_nan[2] = np.nan
    m = pose_metrics(gt, gt_nan, np.ones(6, bool))
    assert m.n_views == 5 and m.n_pairs == 10
    m = pose_metrics(gt, gt, np.ones(6, bool), views=np.array([0, 1, 2]))
    assert m.n_pairs == 3


def test_pruning_precision_recall():
    planted = np.array([0, 0, 1, 1, 0], bool)
    assert pruning_precision_recall(np.array([0, 0, 1, 0, 1], bool), planted) == (0.5, 0.5)
    assert pruning_precision_recall(np.zeros(5, bool), planted) == (1.0, 0.0)
    assert pruning_precision_recall(np.zeros(5, bool), np.zeros(5, bool)) == (1.0, 1.0)


def test_point_cloud_metrics_hand_computed():
    gt = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]])
    est = np.array([[0.05, 0, 0], [1.0, 0.5, 0]])
    m = point_cloud_metrics(est, gt, tau=0.1)
    assert m.accuracy == 0.5 and m.completeness == 0.25 and np.isclose(m.f1, 2 * 0.5 * 0.25 / 0.75)
    with pytest.raises(ValueError):
        point_cloud_metrics(est, gt, tau=0)


similarity = st.tuples(
    st.floats(0.05, 20.0),
    st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    st.lists(st.floats(-100, 100), min_size=3, max_size=3),
)


@given(similarity, st.integers(0, 1000))
@settings(max_examples=60, deadline=None)
def test_errors_unchanged_by_any_similarity_of_the_estimate(sim, seed):
    s, rv, t = sim
    rng = np.random.default_rng(seed)
    gt = ring(6, seed)
    est = gt.copy()
    for k in range(1, 6):  # perturb the estimate a little
        est[k, :3, :3] = axis_angle_to_rotmat_np(rng.normal(0, 0.05, 3)) @ est[k, :3, :3]
        est[k, :3, 3] += rng.normal(0, 0.1, 3)
    moved = transform_cameras(est, s, axis_angle_to_rotmat_np(np.array(rv)), np.array(t))
    a = pair_errors(est, gt, np.ones(6, bool))
    b = pair_errors(moved, gt, np.ones(6, bool))
    np.testing.assert_allclose(a.rre, b.rre, atol=1e-5)
    np.testing.assert_allclose(a.rte, b.rte, atol=1e-5)


@given(similarity, st.integers(0, 1000))
@settings(max_examples=40, deadline=None)
def test_true_poses_score_perfectly_in_any_frame(sim, seed):
    s, rv, t = sim
    gt = ring(7, seed)
    moved = transform_cameras(gt, s, axis_angle_to_rotmat_np(np.array(rv)), np.array(t))
    m = pose_metrics(moved, gt, np.ones(7, bool))
    assert m.rre_mean < 1e-4 and m.rte_mean < 1e-4 and m.auc5 == 100.0 and m.sfm_rate == 100.0


@given(st.lists(st.one_of(st.floats(0, 180), st.just(np.inf)), min_size=1, max_size=50), st.integers(1, 30))
def test_auc_lies_in_0_100(errors, delta):
    value = auc(np.array(errors), delta)
    assert 0.0 <= value <= 100.0


def test_protocol_errors_are_pair_errors_with_and_without_the_planted_views():
    from types import SimpleNamespace

    from gmsfm_lite.metrics import pair_errors, protocol_errors

    rng = np.random.default_rng(3)
    gt = np.stack([np.eye(4)] * 5)
    gt[:, :3, 3] = rng.normal(size=(5, 3))
    est = gt.copy()
    est[:, :3, 3] += rng.normal(scale=0.1, size=(5, 3))
    registered = np.array([True, True, True, False, True])
    scene = SimpleNamespace(gt_cam_from_world=gt, gt_outlier=np.array([False, False, False, False, True]))
    out = protocol_errors({"a": SimpleNamespace(cam_from_world=est, registered=registered)}, scene)
    np.testing.assert_array_equal(out["paper"]["a"], pair_errors(est, gt, registered).max_error)
    assert len(out["paper"]["a"]) == 10 and len(out["scene views"]["a"]) == 6  # 5 views, then 4 without the planted one
    np.testing.assert_array_equal(out["scene views"]["a"], pair_errors(est, gt, registered, [0, 1, 2, 3]).max_error)
    assert np.isinf(out["scene views"]["a"]).sum() == 3  # the pairs of unregistered view 3
