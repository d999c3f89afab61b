"""The two-view geometry both GVP and the classical front end use (gmsfm_lite.two_view), tested once here."""

import numpy as np
import pytest

from scipy.spatial import cKDTree

from gmsfm_lite import two_view
from gmsfm_lite.geometry import axis_angle_to_rotmat_np, intrinsics_matrix

W, H = 320, 240
K = intrinsics_matrix(300.0, 300.0, (W - 1) / 2, (H - 1) / 2)


def _pair(n: int = 300, seed: int = 0):
    """Points in front of two cameras a unit baseline apart, their exact pixels, and b_from_a."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(4, 8, n)])
    R = axis_angle_to_rotmat_np(np.array([0.02, -0.15, 0.01]))
    t = np.array([1.0, 0.05, 0.1])
    t /= np.linalg.norm(t)
    Xb = X @ R.T + t
    xa, xb = (X @ K.T)[:, :2] / X[:, 2:3], (Xb @ K.T)[:, :2] / Xb[:, 2:3]
    return X, R, t, xa, xb


def test_inside_is_the_image_area_with_pixel_centres_at_integers():
    uv = np.array([[-0.5, -0.5], [W - 0.5, H - 0.5], [(W - 1) / 2, (H - 1) / 2],
                   [-0.51, 10], [10, H - 0.49], [np.nan, 5.0]])
    assert two_view.inside_image(uv, (W, H)).tolist() == [True, True, True, False, False, False]


def test_project_gives_no_pixel_behind_the_camera():
    Y = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [10.0, 0.0, 1.0]])
    uv, ok = two_view.project(K, Y, (W, H))
    np.testing.assert_allclose(uv[0], K[:2, 2])
    assert np.isnan(uv[1]).all() and ok.tolist() == [True, False, False]  # the third lands far right of the image


def test_essential_pose_and_triangulation_recover_the_pair():
    X, R, t, xa, xb = _pair()
    na, nb = two_view.normalised_coordinates(xa, K), two_view.normalised_coordinates(xb, K)
    np.testing.assert_allclose(na, X[:, :2] / X[:, 2:3], atol=1e-12)
    import cv2

    E, mask = cv2.findEssentialMat(na, nb, np.eye(3), cv2.RANSAC, 0.999, 1e-4)
    R_est, t_est, front = two_view.pose_from_essential(E[:3], na, nb, mask.ravel() > 0)
    assert front.mean() > 0.95
    np.testing.assert_allclose(R_est, R, atol=1e-6)
    np.testing.assert_allclose(t_est, t, atol=1e-6)
    np.testing.assert_allclose(two_view.triangulate(R_est, t_est, na, nb), X, rtol=1e-5)


def test_fundamental_ransac_separates_planted_outliers_and_refuses_degenerate_input():
    _, _, _, xa, xb = _pair(seed=1)
    rng = np.random.default_rng(1)
    wrong = rng.random(len(xa)) < 0.2
    xb = np.where(wrong[:, None], rng.uniform(0, [W, H], xb.shape), xb)
    F, inlier = two_view.fundamental_ransac(xa, xb, 1.0, 0.999, 10000, seed=0)
    assert F.shape == (3, 3)
    assert inlier[~wrong].mean() > 0.98 and inlier[wrong].mean() < 0.1
    again = two_view.fundamental_ransac(xa, xb, 1.0, 0.999, 10000, seed=0)
    assert np.array_equal(again[1], inlier)                                  # seeded: the same inliers
    assert two_view.fundamental_ransac(xa[:5], xb[:5], 1.0, 0.999, 10000) is None  # too few for any model


@pytest.mark.parametrize("module", ["gmsfm_lite.gvp", "gmsfm_lite.frontends.classical", "gmsfm_lite.frontends.focal"])
def test_the_users_of_two_view_geometry_call_no_opencv_pose_function_of_their_own(module):
    import importlib
    import inspect

    source = inspect.getsource(importlib.import_module(module))
    for call in ("findFundamentalMat", "recoverPose", "triangulatePoints", "undistortPoints"):
        assert f"cv2.{call}" not in source, f"{module} calls cv2.{call} itself instead of gmsfm_lite.two_view"


def test_on_surface_keeps_points_where_a_keypoint_sees_their_depth_and_nothing_else():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    xy = np.array([[50.0, 50.0], [20.0, 20.0]])
    depth = np.array([4.0, 8.0])
    Y = np.array([[0.0, 0, 4.0],             # on the first keypoint's surface
                  [0.0, 0, 6.0],             # behind it
                  [-0.3 * 8, -0.3 * 8, 8.0],   # on the second
                  [0.0, 0, -4.0],            # behind the camera
                  [10.0, 0, 4.0]])           # outside the image
    on = two_view.on_surface(Y, K, (100, 100), cKDTree(xy), depth, radius_px=2.0, depth_tol=0.1)
    assert on.tolist() == [True, False, True, False, False]
    far = two_view.on_surface(Y + [0.1, 0, 0], K, (100, 100), cKDTree(xy), depth, radius_px=2.0, depth_tol=0.1)
    assert not far[0]                        # 2.5 px from the keypoint: off its surface
    assert not two_view.on_surface(Y, K, (100, 100), cKDTree(xy[:0]), depth[:0], 2.0, 0.1).any()
    # not only the nearest keypoint: a second one within the radius at the point's depth counts too
    crowded = np.array([[50.0, 50.0], [51.0, 50.0]])
    assert two_view.on_surface(Y[:1], K, (100, 100), cKDTree(crowded), np.array([9.0, 4.0]), 2.0, 0.1)[0]
    assert not two_view.on_surface(Y[:1], K, (100, 100), cKDTree(crowded), np.array([9.0, 9.0]), 2.0, 0.1)[0]
