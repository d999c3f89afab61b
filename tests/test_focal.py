"""The focal length from the images alone (gmsfm_lite.frontends.focal)."""

import numpy as np
import pytest

from gmsfm_lite.errors import ConfigError
from gmsfm_lite.frontends import focal as focal_module
from gmsfm_lite.frontends.focal import (FocalSearchConfig, PointBundleProblem, bundle_adjust, build_tracks,
                                        estimate_focal, select_views)
from gmsfm_lite.geometry import look_at_cam_from_world

W, H = 640, 480


def _ring(focal: float, n_views: int = 6, arc_deg: float = 120.0, seed: int = 0, n_points: int = 250):
    """Keypoints and matches of random 3D points seen from an arc of cameras all looking at one point.

    The turntable geometry: every optical axis passes through the origin, the pairwise
    self-calibrations' degenerate case. Pixels carry 0.5 px of noise; 5 % of each pair's
    matches are wrong. Returns ``(kp_xy list, matches dict, sizes (N, 2))``.
    """
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n_points, 3))
    K = np.array([[focal, 0, (W - 1) / 2], [0, focal, (H - 1) / 2], [0, 0, 1.0]])
    kp_xy, index = [], []
    for k in range(n_views):
        a = np.radians(-arc_deg / 2 + arc_deg * k / (n_views - 1))
        centre = 6.0 * np.array([np.sin(a), 0.35, np.cos(a)])
        T = look_at_cam_from_world(centre, np.zeros(3), up=(0.0, -1.0, 0.0))
        Y = X @ T[:3, :3].T + T[:3, 3]
        uv = Y @ K.T
        uv = uv[:, :2] / uv[:, 2:3] + rng.normal(0, 0.5, (len(X), 2))
        seen = np.flatnonzero((Y[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H))
        kp_xy.append(uv[seen])
        lookup = np.full(len(X), -1)
        lookup[seen] = np.arange(len(seen))
        index.append(lookup)
    matches = {}
    for i in range(n_views):
        for j in range(i + 1, n_views):
            common = np.flatnonzero((index[i] >= 0) & (index[j] >= 0))
            a, b = index[i][common], index[j][common]
            wrong = rng.random(len(b)) < 0.05
            b = np.where(wrong, rng.integers(0, len(kp_xy[j]), len(b)), b)
            matches[(i, j)] = (a, b, np.full(len(a), 0.5))
    return kp_xy, matches, np.tile([W, H], (n_views, 1))


@pytest.mark.parametrize("start", [0.5, 2.0])
def test_focal_comes_back_from_a_prior_2x_off_on_a_turntable_arc(start):
    kp_xy, matches, sizes = _ring(800.0)
    est = estimate_focal(kp_xy, matches, sizes, prior=800.0 * start)
    assert est.decided and len(est.views) == 6
    assert abs(est.focal / 800.0 - 1) < 0.03, est.focal
    # the sweep spans the truth, and the truth's neighbourhood explains the most observations
    assert est.starts.min() < 800 < est.starts.max()
    assert est.explained[np.argmin(np.abs(np.log(est.starts / 800)))] >= 0.9 * est.explained.max()


def test_focal_estimate_is_reproducible():
    kp_xy, matches, sizes = _ring(500.0, n_views=4, seed=3)
    quick = FocalSearchConfig(start_factors=(0.5, 1.0, 2.0), refine_steps=3)
    a = estimate_focal(kp_xy, matches, sizes, prior=900.0, config=quick)
    b = estimate_focal(kp_xy, matches, sizes, prior=900.0, config=quick)
    assert a.focal == b.focal and np.array_equal(a.costs, b.costs)


def test_too_few_views_keep_the_prior_and_say_why():
    kp_xy, matches, sizes = _ring(800.0, n_views=2)
    est = estimate_focal(kp_xy, matches, sizes, prior=700.0)
    assert not est.decided and est.focal == 700.0 and "2 views" in est.note


def test_select_views_grows_from_the_strongest_pair():
    counts = {(0, 1): 40, (1, 2): 300, (2, 3): 200, (0, 3): 10, (3, 4): 35}
    assert select_views(5, counts, max_views=3, min_matches=30) == [1, 2, 3]
    assert select_views(5, counts, max_views=10, min_matches=30) == [0, 1, 2, 3, 4]
    assert select_views(5, {(0, 1): 5}, max_views=3, min_matches=30) == []


def test_tracks_join_views_and_drop_a_track_through_one_view_twice():
    kp_xy, matches, sizes = _ring(800.0, n_views=4)
    track, view, xy = build_tracks([0, 1, 2, 3], kp_xy, matches, FocalSearchConfig())
    assert len(track) and np.bincount(track).min() >= 2
    pairs = np.unique(np.column_stack([track, view]), axis=0)
    assert len(pairs) == len(track)  # no view twice in one track


def _three_view_problem(seed: int = 0):
    """Three cameras on an arc around 200 points, exact pixels; a start with the points and two poses perturbed."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (200, 3))
    Ts = [look_at_cam_from_world(np.array([np.sin(a), 0.2, np.cos(a)]) * 6, np.zeros(3), up=(0.0, -1.0, 0.0))
          for a in np.radians([-20, 0, 20])]
    f, c = 700.0, np.array([(W - 1) / 2, (H - 1) / 2])
    cam = np.repeat(np.arange(3), len(X))
    pt = np.tile(np.arange(len(X)), 3)
    Y = np.einsum("oij,oj->oi", np.stack(Ts)[cam, :3, :3], X[pt]) + np.stack(Ts)[cam, :3, 3]
    xy = f * Y[:, :2] / Y[:, 2:3] + c
    R0, t0 = np.stack(Ts)[:, :3, :3], np.stack(Ts)[:, :3, 3].copy()
    t0[1:] += rng.normal(0, 0.05, (2, 3))
    X0 = X + rng.normal(0, 0.02, X.shape)
    return R0, t0, X0, cam, pt, xy, f, c


def test_fixed_focal_bundle_adjustment_lowers_the_error():
    R0, t0, X0, cam, pt, xy, f, c = _three_view_problem()
    R, t, Xb, _, _ = bundle_adjust(R0, t0, X0, cam, pt, xy, f, np.tile(c, (len(cam), 1)), 2.0, 20)

    def error(R, t, X):
        Y = np.einsum("oij,oj->oi", R[cam], X[pt]) + t[cam]
        return np.median(np.linalg.norm(f * Y[:, :2] / Y[:, 2:3] + c - xy, axis=1))

    assert error(R0, t0, X0) > 2.0 and error(R, t, Xb) < 0.05


def test_focal_fits_run_the_one_lm_loop_and_its_model_predicts_the_decrease(monkeypatch):
    """The focal search has no damping of its own: its fits go through levenberg_marquardt.levenberg_marquardt,
    and the Schur-complement step it hands that loop is the damped Gauss-Newton step of the Huber-IRLS model."""
    R0, t0, X0, cam, pt, xy, f, c = _three_view_problem()
    calls = []
    loop = focal_module.levenberg_marquardt
    monkeypatch.setattr(focal_module, "levenberg_marquardt", lambda *a, **k: calls.append(a[2]) or loop(*a, **k))
    bundle_adjust(R0, t0, X0, cam, pt, xy, f, np.tile(c, (len(cam), 1)), 2.0, 3)
    assert calls == [focal_module.FOCAL_LM]
    # near the optimum every residual is inside Huber's threshold, the cost is a plain quadratic
    # to second order, and a lightly damped step lowers it by what the model predicts
    R, t, X, _, _ = bundle_adjust(R0, t0, X0, cam, pt, xy, f, np.tile(c, (len(cam), 1)), 2.0, 2)
    problem = PointBundleProblem(R, t, X + 1e-3, cam, pt, xy, f, np.tile(c, (len(cam), 1)), 50.0)
    system = problem.linearise()
    step, predicted = system.solve(1e-8)
    assert step.shape == (6 * 3 + 3 * len(X),) and (step[:6] == 0).all()        # camera 0 holds the gauge
    actual = system.cost - problem.cost_at(step)
    assert predicted > 0 and abs(actual - predicted) < 0.01 * predicted
    assert problem.cost_at(step) < 1e-3 * system.cost


def test_freed_intrinsics_come_back_and_the_model_still_predicts_the_decrease():
    """principal_sigma frees the shared focal and principal point (a weak prior holds the latter): from a
    focal 3 % off and a principal point 5 px off, exact pixels pull the focal back and the fit to the pixels'
    noise floor. The principal point is weakly constrained (a small tilt of each camera mimics its shift,
    the reason the search keeps it at the centre by default): it only has to come no further off. The
    step's predicted decrease, prior included, is what the cost does near the optimum."""
    R0, t0, X0, cam, pt, xy, f, c = _three_view_problem()
    c_start = np.tile(c + [4.0, -3.0], (len(cam), 1))
    R, t, X, f_est, c_est = bundle_adjust(R0, t0, X0, cam, pt, xy, 1.03 * f, c_start, 2.0, 60, principal_sigma=1e3)
    Y = np.einsum("oij,oj->oi", R[cam], X[pt]) + t[cam]
    assert np.median(np.linalg.norm(f_est * Y[:, :2] / Y[:, 2:3] + c_est - xy, axis=1)) < 0.05
    assert abs(f_est / f - 1) < 0.003 and np.linalg.norm(c_est - c) <= 5.0
    with pytest.raises(ConfigError, match="one principal point"):
        bundle_adjust(R0, t0, X0, cam, pt, xy, f, np.tile(c, (len(cam), 1)) + np.arange(len(cam))[:, None], 2.0, 2,
                      principal_sigma=10.0)
    problem = PointBundleProblem(R, t, X + 1e-3, cam, pt, xy, f_est, np.tile(c_est, (len(cam), 1)), 50.0, 1e3)
    system = problem.linearise()
    step, predicted = system.solve(1e-8)
    assert step.shape == (6 * 3 + 3 + 3 * len(X),)
    assert predicted > 0 and abs(system.cost - problem.cost_at(step) - predicted) < 0.01 * predicted


def test_focal_search_config_refuses_nonsense():
    with pytest.raises(ConfigError, match="max_views"):
        FocalSearchConfig(max_views=2)
    with pytest.raises(ConfigError, match="start_factors"):
        FocalSearchConfig(start_factors=(1.0, -2.0))


def test_cameras_of_one_view_each_are_swept_together_as_one_field_of_view():
    # every view its own camera: a different image size, the same field of view (f = 2 x the long
    # side). No view can sweep its own focal; swept together on images brought to one long side,
    # each view's focal comes back in its own pixels
    from types import SimpleNamespace

    from gmsfm_lite.frontends.classical import ClassicalConfig, _estimate_field_of_view

    shrink = np.array([1.0, 0.8, 0.6, 0.9, 0.7, 0.5])
    kp_full, matches, _ = _ring(2.0 * W)
    sizes = np.round(np.outer(shrink, [W, H])).astype(np.int64)
    # a view resized by s: its pixels about the centre scale by s, and so does its focal
    kp_xy = [(xy - [(W - 1) / 2, (H - 1) / 2]) * s + (size - 1) / 2 for xy, s, size in zip(kp_full, shrink, sizes)]
    feats = [(xy, None) for xy in kp_xy]
    guess = 1.2 * sizes.max(1).astype(float)
    K = np.zeros((6, 3, 3))
    K[:, 0, 0] = K[:, 1, 1] = guess
    K[:, :2, 2] = (sizes - 1) / 2
    K[:, 2, 2] = 1
    images = SimpleNamespace(image_sizes=sizes, n_views=6)
    K_out, label, est = _estimate_field_of_view(images, K, np.arange(6), feats, matches, ClassicalConfig(), False)
    ratio = K_out[:, 0, 0] / sizes.max(1)
    assert est.decided and "one field of view" in label
    assert np.all(np.abs(ratio / 2.0 - 1) < 0.03), ratio
    assert np.allclose(K_out[:, :2, 2], K[:, :2, 2])  # the principal points stay where they were
