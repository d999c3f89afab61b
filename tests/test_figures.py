"""The teaching figures: each returns a Figure with the expected artists, and pyplot never sees it."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from gmsfm_lite import figures as gf  # noqa: E402
from gmsfm_lite.correspondences import Correspondences  # noqa: E402
from gmsfm_lite.geometry import invert_rigid  # noqa: E402
from gmsfm_lite.synthetic import preset, synthesize  # noqa: E402


@pytest.fixture(scope="module")
def small():
    """6 scene views + 2 sky views, hallucinated matches on, few keypoints: fast."""
    cfg = preset("orbit-small", n_views=6, keypoints_per_view=120, nonoverlap_matches=True, n_outlier_views=2)
    return synthesize(cfg, seed=0)


def by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def offsets(ax, gid):
    (coll,) = by_gid(ax, gid)
    return coll.get_offsets()


def test_figures_are_plain_figures_that_pyplot_does_not_track(small):
    scene, truth = small
    before = plt.get_fignums()
    figs = [
        gf.cameras_from_above(scene.gt_cam_from_world, points=scene.gt_points3d, outlier=scene.gt_outlier),
        gf.cameras_against_truth(scene.gt_cam_from_world, scene.gt_cam_from_world),
        gf.match_lines(scene, 0),
        gf.pair_confidence_matrix(scene),
        gf.pair_confidence_histogram(scene),
        gf.robust_kernel_curves(),
        gf.convergence({"a": [3.0, 2.0, 1.0]}),
        gf.reprojection_arrows({"x": (np.zeros((3, 2)), np.ones((3, 2)))}, (512, 384)),
        gf.focal_comparison(np.full(4, 420.0), {"a": np.full(4, 430.0)}),
        gf.depth_error_histograms({"a": np.array([0.01, -0.02, 0.0])}),
    ]
    assert all(isinstance(f, Figure) for f in figs)
    assert plt.get_fignums() == before
    for f in figs:  # every figure renders
        f.canvas.draw()


def test_cameras_from_above_marks_scene_and_outlier_views(small):
    scene, _ = small
    fig = gf.cameras_from_above(scene.gt_cam_from_world, points=scene.gt_points3d, outlier=scene.gt_outlier)
    (ax,) = fig.axes
    assert len(offsets(ax, "cameras")) == 6
    assert len(offsets(ax, "outlier-cameras")) == 2
    (frusta,) = by_gid(ax, "cameras-frusta")
    assert len(frusta.get_paths()) == 6
    assert len(ax.texts) == scene.n_views  # one index label per view
    # the markers sit at the true camera centres (x, y)
    centres = -np.einsum("nji,nj->ni", scene.gt_cam_from_world[:, :3, :3], scene.gt_cam_from_world[:, :3, 3])
    assert np.allclose(np.sort(offsets(ax, "cameras")[:, 0]), np.sort(centres[~scene.gt_outlier, 0]))


def test_cameras_from_above_skips_unknown_poses_and_draws_into_a_given_axes(small):
    scene, _ = small
    T = scene.gt_cam_from_world.copy()
    T[0] = np.nan
    fig, (a0, a1) = gf.make_figure((8, 4), ncols=2)
    out = gf.cameras_from_above(T, labels=False, ax=a1)
    assert out is fig
    assert len(offsets(a1, "cameras")) == scene.n_views - 1
    assert not by_gid(a0, "cameras")


def test_cameras_against_truth_draws_one_error_segment_per_registered_view(small):
    scene, _ = small
    gt = scene.gt_cam_from_world
    registered = np.ones(scene.n_views, bool)
    registered[1] = False
    fig = gf.cameras_against_truth(gt, gt, registered)
    (ax,) = fig.axes
    (seg,) = by_gid(ax, "position-errors")
    segments = np.array(seg.get_segments())
    assert len(segments) == scene.n_views - 1
    assert np.allclose(segments[:, 0], segments[:, 1])  # estimate == truth: zero-length errors
    assert len(offsets(ax, "true-cameras")) == len(offsets(ax, "cameras")) == scene.n_views - 1


def test_match_lines_draws_at_most_max_lines_coloured_by_truth(small):
    scene, truth = small
    p = int(np.argmax(scene.matches_per_pair()))
    n = int(scene.matches_per_pair()[p])
    fig = gf.match_lines(scene, p, match_is_true=truth.match_is_true,
                         match_is_hallucinated=truth.match_is_hallucinated, max_lines=25)
    (ax,) = fig.axes
    (lines,) = by_gid(ax, "matches")
    assert len(lines.get_segments()) == min(n, 25)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    counted = sum(int(t.split(": ")[1]) for t in legend)
    assert counted == n  # the legend counts every match of the pair
    # a segment starts in the left image and ends in the right one
    seg = np.array(lines.get_segments())
    w = scene.image_sizes[0, 0]
    assert (seg[:, 0, 0] < w).all() and (seg[:, 1, 0] > w).all()
    # the same pair named by its views
    i, j = scene.pair_index[p]
    fig2 = gf.match_lines(scene, (int(j), int(i)), max_lines=25)
    assert len(by_gid(fig2.axes[0], "matches")[0].get_segments()) == min(n, 25)


def test_match_lines_refuses_a_pair_without_matches():
    scene, _ = synthesize(preset("orbit-small", n_views=10, keypoints_per_view=60), seed=0)
    all_pairs = {(i, j) for i in range(scene.n_views) for j in range(i + 1, scene.n_views)}
    missing = sorted(all_pairs - set(scene.pair_lookup()))
    assert missing, "this scene was expected to have pairs without matches"
    with pytest.raises(KeyError):
        gf.match_lines(scene, missing[0])


def test_pair_kinds_uses_the_outlier_flags_and_the_truth(small):
    scene, truth = small
    kinds = gf.pair_kinds(scene, truth.match_is_true)
    oi, oj = scene.gt_outlier[scene.pair_index].T
    assert (kinds[oi & oj] == "outlier-outlier").all()
    assert (kinds[oi ^ oj] == "outlier-scene").all()
    assert set(kinds[~oi & ~oj]) <= {"overlap", "no overlap"}
    assert set(gf.pair_kinds(scene)[~oi & ~oj]) == {"overlap"}


def test_pair_confidence_matrix_is_symmetric_and_follows_the_order(small):
    scene, _ = small
    fig = gf.pair_confidence_matrix(scene, threshold=50)
    (image,) = by_gid(fig.axes[0], "confidence-matrix")
    M = np.asarray(image.get_array(), float)
    assert M.shape == (scene.n_views, scene.n_views)
    assert np.allclose(np.nan_to_num(M), np.nan_to_num(M.T))
    i, j = scene.pair_index[0]
    assert np.isclose(M[i, j], scene.confidence_per_pair()[0])
    order = np.arange(scene.n_views)[::-1]
    M2 = np.asarray(by_gid(gf.pair_confidence_matrix(scene, order=order).axes[0], "confidence-matrix")[0].get_array())
    assert np.allclose(np.nan_to_num(M2), np.nan_to_num(M[::-1, ::-1]))
    above = offsets(fig.axes[0], "above-threshold")
    assert len(above) == 2 * int((scene.confidence_per_pair() > 50).sum())
    with pytest.raises(ValueError):
        gf.pair_confidence_matrix(scene, order=[0, 0, 1])


def test_pair_confidence_histogram_draws_the_threshold_and_counts_every_pair(small):
    scene, truth = small
    kinds = gf.pair_kinds(scene, truth.match_is_true)
    fig = gf.pair_confidence_histogram(scene, kinds=kinds, threshold=1000)
    (ax,) = fig.axes
    (line,) = by_gid(ax, "threshold")
    assert np.allclose(line.get_xdata(), 1000)
    bars = [p for p in ax.patches if p.get_height() > 0]
    assert sum(p.get_height() for p in bars) == scene.n_pairs  # stacked bars hold every pair once


def test_robust_kernel_curves_show_the_optimisers_kernel():
    fig = gf.robust_kernel_curves((1.5, 0.5), r_max=2.0)
    ax, ax2 = fig.axes[:2]
    (rho,) = by_gid(ax, "rho-1.5")
    r, y = rho.get_data()
    o = (1 / 1.5) ** 2
    assert np.allclose(y, (r + o) ** 1.5 - o**1.5)
    (slope,) = by_gid(ax2, "rho-0.5")
    assert np.isclose(slope.get_ydata()[0], 1.0)  # rho'(0) = 1 for every g


def test_convergence_draws_one_line_per_history_and_picks_the_scale():
    fig = gf.convergence({"a": [1.0, 0.5, 0.01], "b": [1.0, 0.9]}, mark_iterations=1)
    (ax,) = fig.axes
    assert len(by_gid(ax, "history-a")) == len(by_gid(ax, "history-b")) == 1
    assert ax.get_yscale() == "log"
    assert len(by_gid(ax, "mark")) == 1
    assert gf.convergence({"a": [5.0, 4.0]}).axes[0].get_yscale() == "linear"


def test_reprojection_residuals_vanish_at_the_truth_of_a_noise_free_scene():
    scene, truth = synthesize(preset("orbit-small", n_views=6, keypoints_per_view=120).noise_free(), seed=0)
    corr = Correspondences.from_scene(scene)
    T, K = scene.gt_cam_from_world, scene.gt_K
    kv = scene.keypoint_view()
    rays = np.c_[scene.kp_xy, np.ones(scene.n_keypoints)] @ np.linalg.inv(K[0]).T  # one K for all views here
    X_cam = rays * truth.kp_true_depth[:, None]
    W = invert_rigid(T)
    X = np.einsum("kij,kj->ki", W[kv, :3, :3], X_cam) + W[kv, :3, 3]
    total = 0
    for v in range(scene.n_views):
        observed, projected, rows = gf.reprojection_residuals_in_view(scene, corr, T, K, X, v)
        assert np.allclose(observed, projected, atol=1e-6)
        assert ((corr.view_a[rows] == v) | (corr.view_b[rows] == v)).all()
        total += len(rows)
    assert total == 2 * len(corr)  # every match lands in both its views


def test_reprojection_arrows_one_panel_each_and_clipped_outliers():
    obs = np.array([[10.0, 10.0], [100.0, 50.0], [200.0, 200.0]])
    proj = obs + [[1.0, 0.0], [0.0, 2.0], [40.0, 0.0]]  # the last is a "wrong match"
    fig = gf.reprojection_arrows({"before": (obs, proj), "after": (obs, obs)}, (512, 384), gain=10, clip_px=15)
    panels = [a for a in fig.axes if by_gid(a, "residuals")]
    assert len(panels) == 2
    small_q = by_gid(panels[0], "residuals")[0]
    big_q = by_gid(panels[0], "large-residuals")[0]
    assert small_q.N == 2 and big_q.N == 1
    assert np.allclose(small_q.U, [10.0, 0.0])  # drawn `gain` times longer


def test_focal_and_depth_figures_report_the_errors():
    f_true = np.full(5, 400.0)
    fig = gf.focal_comparison(f_true, {"start": f_true * 1.02, "after": f_true * 0.999})
    (ax,) = fig.axes
    (start,) = by_gid(ax, "focal-start")
    assert np.allclose(start.get_ydata(), 2.0)
    assert "2.00 %" in ax.get_legend().get_texts()[0].get_text()
    fig = gf.depth_error_histograms({"a": np.array([0.01, -0.01, 0.5, np.nan])}, limit=6)
    (ax,) = fig.axes
    assert len(by_gid(ax, "depth-a")) == 1
    assert "1.00 %" in ax.get_legend().get_texts()[0].get_text()


def test_figure_sizes_are_the_ones_asked_for(small):
    scene, _ = small
    fig = gf.cameras_from_above(scene.gt_cam_from_world, figsize=(5.0, 4.0))
    assert tuple(fig.get_size_inches()) == (5.0, 4.0)
    assert fig.dpi == 100
