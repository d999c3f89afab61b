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
    # and holds what it was given
    (above, against, lines, matrix, histogram, kernel, conv, arrows, focal, depth) = figs
    assert [len(f.axes) for f in figs] == [1, 1, 1, 2, 1, 2, 1, 2, 1, 1]  # the 2s: a colour bar, a length histogram
    ax = above.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("world x", "world y")
    centres = invert_rigid(scene.gt_cam_from_world)[:, :3, 3]
    np.testing.assert_allclose(np.sort(offsets(ax, "outlier-cameras")[:, 1]), np.sort(centres[scene.gt_outlier, 1]))
    pts = offsets(ax, "points")
    assert len(pts) > 0 and (pts.min(0) >= scene.gt_points3d[:, :2].min(0) - 1e-9).all()
    assert (pts.max(0) <= scene.gt_points3d[:, :2].max(0) + 1e-9).all()
    (errors,) = by_gid(against.axes[0], "position-errors")
    assert len(errors.get_segments()) == scene.n_views
    n0 = int(scene.matches_per_pair()[0])
    assert len(by_gid(lines.axes[0], "matches")[0].get_segments()) == n0 and f"{n0} matches" in lines.axes[0].get_title()
    (image,) = by_gid(matrix.axes[0], "confidence-matrix")
    M = np.asarray(image.get_array())
    assert M.shape == (scene.n_views,) * 2 and np.nanmax(M) == pytest.approx(scene.confidence_per_pair().max())
    assert histogram.axes[0].get_title().startswith(f"{scene.n_pairs} pairs")
    assert [len(a.get_lines()) for a in kernel.axes] == [4, 4]
    np.testing.assert_allclose(by_gid(conv.axes[0], "history-a")[0].get_ydata(), [3.0, 2.0, 1.0])
    (quiver,) = by_gid(arrows.axes[0], "residuals")
    assert quiver.N == 3 and "median 1.41 px" in arrows.axes[0].get_title()  # |(1, 1) - (0, 0)| = sqrt 2
    np.testing.assert_allclose(by_gid(focal.axes[0], "focal-a")[0].get_ydata(), 100 * (430 / 420 - 1))
    (outline,) = by_gid(depth.axes[0], "depth-a")  # a step outline over ±limit (6 %): 1 %, -2 %, 0 % in bins of one
    assert outline.get_xy()[:, 1].max() == 1 and np.ptp(outline.get_xy()[:, 0]) == 12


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
    # the wrong match is a short tick in its direction (2 % of the longer side), shorter than the good arrows
    assert np.allclose([big_q.U[0], big_q.V[0]], [0.02 * 512, 0.0])
    assert np.hypot(big_q.U[0], big_q.V[0]) < np.hypot(small_q.U, small_q.V).max() * 2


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


# ----------------------------------------------------------------------------- GVP, MSO and evaluation figures


@pytest.fixture(scope="module")
def small_gvp(small):
    """GVP on the small scene, with an edge threshold scaled to its low match density."""
    from gmsfm_lite import widgets as gw
    from gmsfm_lite.gvp import GVPConfig, verify_pairs

    scene, _ = small
    verification = verify_pairs(scene, GVPConfig())
    return gw.gvp_from_verification(scene, verification, GVPConfig(conf_threshold=50.0))


def fake_check(n, counts):
    """A PairCheck-like object whose nested masks keep the first counts[0], counts[1], ... matches."""
    from types import SimpleNamespace

    masks = [np.arange(n) < c for c in counts]
    return SimpleNamespace(ransac=masks[0], cheirality=masks[1], in_image=masks[2], inlier=masks[3])


def test_new_figures_are_plain_figures_that_pyplot_does_not_track(small, small_gvp):
    from gmsfm_lite.mso import MSOConfig, plan_stages

    scene, _ = small
    before = plt.get_fignums()
    n = int(scene.matches_per_pair()[0])
    groups = [c for c in small_gvp.communities if len(c) > 1] or small_gvp.communities
    plan = plan_stages(groups, small_gvp.graph, groups[0][0], scene.n_views, MSOConfig())
    figs = [
        gf.verification_lines(scene, 0, fake_check(n, [n, n, n, n])),
        gf.transfer_check(np.zeros((3, 2)), np.ones((3, 2)), (512, 384), passed=np.ones(3, bool), tolerance_px=30),
        gf.pair_weights(np.array([10.0, 2000.0]), np.array([0.0, 1500.0])),
        gf.separation_scores({"a": np.array([0.5, 3.0])}, [[0, 1], [2]]),
        gf.graph_groups(small_gvp.graph, small_gvp.positions, small_gvp.communities),
        gf.mso_stages(small_gvp.graph, small_gvp.positions, groups, plan),
        gf.convergence_rule(np.linspace(3.0, 1.0, 40)),
        gf.error_cdf({"a": np.array([0.5, 2.0, np.inf])}),
        gf.scene_graph(small_gvp, labels=[str(v) for v in range(scene.n_views)], planted=scene.gt_outlier),
        gf.mso_trace([3.0, 2.0, 1.5, 1.2], [("local", -1, 0, 2), ("global", -1, 2, 2)], [3.0, 2.5, 2.0, 1.0]),
    ]
    assert all(isinstance(f, Figure) for f in figs)
    assert plt.get_fignums() == before
    for f in figs:
        f.canvas.draw()
    # and holds what it was given
    (verification, transfer, weights, scores, graph, stages, rule, cdf, scene_graph, trace) = figs
    n_sub = sum(len(subs) for subs in plan.values())
    assert [sum(a.get_visible() for a in f.axes) for f in figs] == [1, 1, 1, 1, 1, 1 + n_sub, 2, 1, 1, 1]
    assert len(by_gid(verification.axes[0], "matches")[0].get_segments()) == n
    assert len(offsets(transfer.axes[0], "transfer-passed")) == 3
    np.testing.assert_allclose(offsets(weights.axes[0], "pairs-pairs"), [[10.0, 10.0], [2000.0, 1500.0]])  # 0 at the floor
    assert weights.axes[0].get_ylabel() == "sum of confidences, verified inliers"
    np.testing.assert_allclose([b.get_height() for b in by_gid(scores.axes[0], "scores-a")], [0.5, 3.0])
    assert sum(len(c.get_offsets()) for c in by_gid(graph.axes[0], "views")) == scene.n_views  # one per group
    np.testing.assert_allclose(by_gid(rule.axes[0], "errors")[0].get_ydata(), np.linspace(3.0, 1.0, 40))
    np.testing.assert_allclose(by_gid(cdf.axes[0], "auc-points-a")[0].get_ydata(),
                               [np.mean(np.array([0.5, 2.0, np.inf]) < k) for k in range(1, 6)])  # below k degrees
    assert scene_graph.axes[0].get_title().startswith("scene graph (GVP)")
    np.testing.assert_allclose(by_gid(trace.axes[0], "mso")[0].get_ydata(), [3.0, 2.0, 1.5, 1.2])
    np.testing.assert_allclose(by_gid(trace.axes[0], "single-stage")[0].get_ydata(), [3.0, 2.5, 2.0, 1.0])
    assert trace.axes[0].get_xlabel() == "iteration i (all stages counted)"


def test_verification_stage_counts_the_nested_masks():
    check = fake_check(10, [8, 6, 5, 3])
    stage = gf.verification_stage(check)
    assert np.bincount(stage, minlength=5).tolist() == [2, 2, 1, 2, 3]
    assert gf.VERIFICATION_STAGES[stage[0]] == "inlier" and gf.VERIFICATION_STAGES[stage[-1]] == "F-RANSAC outlier"


def test_verification_lines_colour_every_match_by_its_stage(small):
    scene, _ = small
    p = int(np.argmax(scene.matches_per_pair()))
    n = int(scene.matches_per_pair()[p])
    counts = [n - 1, n - 3, n - 4, n // 2]
    fig = gf.verification_lines(scene, p, fake_check(n, counts), max_lines=20)
    (ax,) = fig.axes
    (lines,) = by_gid(ax, "matches")
    assert len(lines.get_segments()) == min(n, 20)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[-1] == f"inlier: {n // 2}" and legend[0] == "F-RANSAC outlier: 1"
    assert sum(int(t.split(": ")[1]) for t in legend) == n  # the legend counts every match
    with pytest.raises(ValueError):
        gf.verification_lines(scene, p, fake_check(n + 1, counts))


def test_transfer_check_splits_passed_and_failed():
    obs = np.array([[10.0, 10.0], [100.0, 100.0], [200.0, 50.0], [300.0, 300.0]])
    tr = obs + [[1.0, 0.0], [50.0, 0.0], [0.0, 2.0], [np.nan, np.nan]]
    passed = np.array([True, False, True, False])
    fig = gf.transfer_check(obs, tr, (512, 384), passed=passed, tolerance_px=25.6)
    (ax,) = fig.axes
    assert len(offsets(ax, "transfer-passed")) == 2
    assert len(offsets(ax, "transfer-failed")) == 1  # the NaN (behind the camera) is counted, not drawn
    (bar,) = by_gid(ax, "tolerance")
    assert np.isclose(np.ptp(bar.get_xdata()), 25.6)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "passed: 2 of 4" in labels and "failed: 2 of 4" in labels
    assert "1 land outside or behind" in ax.get_title()


def test_pair_weights_counts_pairs_above_the_threshold_per_kind():
    raw = np.array([500.0, 1200.0, 3000.0, 2500.0])
    ver = np.array([0.0, 800.0, 2900.0, 2400.0])
    kinds = np.array(["no overlap", "overlap", "overlap", "outlier-outlier"])
    fig = gf.pair_weights(raw, ver, kinds=kinds, threshold=1000, floor=10)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "sum of confidences, all matches"  # no front end named unless told
    named = gf.pair_weights(raw, ver, front_end="classical front end").axes[0]
    assert named.get_xlabel().endswith("(classical front end)")
    assert np.allclose(offsets(ax, "pairs-no overlap"), [[500.0, 10.0]])  # a zero sum drawn at the floor
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0] == "overlap: 2 pairs, 2 -> 1 above"
    assert "2 edges" in ax.get_title()
    (line,) = by_gid(ax, "threshold")
    assert np.allclose(line.get_ydata(), 1000)


def test_separation_scores_one_bar_per_community_and_reading():
    scores = {"edge": np.array([0.5, 6.0, 0.0]), "diagonal": np.array([0.03, 0.4, 0.0])}
    planted = np.array([False, False, True, True, False])
    fig = gf.separation_scores(scores, [[0, 1], [2, 3], [4]], threshold=1.5, planted=planted, bound=1 / np.log(2))
    (ax,) = fig.axes
    for name, s in scores.items():
        bars = by_gid(ax, f"scores-{name}")  # one Rectangle per community
        heights = [b.get_height() for b in bars]
        assert np.allclose(heights, np.maximum(s, 1e-3))  # a score of 0 still shows, at the floor
        assert [bool(b.get_hatch()) for b in bars] == [False, True, False]  # C1 holds the planted views
    assert len(by_gid(ax, "threshold")) == len(by_gid(ax, "bound")) == 1


def test_graph_groups_darkens_the_edges_inside_a_block():
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(range(6))
    g.add_weighted_edges_from([(0, 1, 2000), (1, 2, 1500), (2, 3, 1200), (3, 4, 3000), (4, 5, 1100)])
    pos = np.c_[np.arange(6.0), np.zeros(6)]
    fig = gf.graph_groups(g, pos, [[0, 1, 2], [3, 4]], active=[[0, 1], [3, 4, 5]], fixed=[0, 3])
    (ax,) = fig.axes
    (on,) = by_gid(ax, "active-edges")
    (off,) = by_gid(ax, "other-edges")
    assert len(on.get_segments()) == 3 and len(off.get_segments()) == 2  # 0-1, 3-4, 4-5 lie inside one block
    assert len(offsets(ax, "fixed-views")) == 2
    assert len(offsets(ax, "ungrouped-views")) == 1  # view 5 is in no group
    assert len(offsets(ax, "faded-views")) == 1  # view 2 is in a group but in no block
    zoomed = gf.graph_groups(g, pos, [[0, 1, 2], [3, 4]], ungrouped=False).axes[0]
    assert not by_gid(zoomed, "ungrouped-views")
    assert len(by_gid(zoomed, "active-edges")[0].get_segments()) == 4  # 4-5 is left out with view 5


def test_mso_stages_draws_one_panel_per_sub_problem(small_gvp):
    from gmsfm_lite.mso import MSOConfig, plan_stages

    groups = [[0, 1, 2], [3, 4, 5]]
    g = small_gvp.graph.subgraph(range(6)).copy()
    g.add_edge(2, 3, weight=2000.0)  # make the groups adjacent
    plan = plan_stages(groups, g, 0, 6, MSOConfig())
    n_sub = sum(len(v) for v in plan.values())
    fig = gf.mso_stages(g, small_gvp.positions, groups, plan, ncols=3)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 1 + n_sub
    assert visible[1].get_title().startswith("Local") and visible[-1].get_title().startswith("Global")


def test_window_ratio_is_the_paper_ratio_and_matches_mso_converged():
    from gmsfm_lite.mso import converged

    rng = np.random.default_rng(0)
    e = 1.0 + 2.0 * np.exp(-np.arange(120) / 15.0) + 0.01 * rng.standard_normal(120)
    r = gf.window_ratio(e, 5, 10)
    assert np.isnan(r[:14]).all() and np.isfinite(r[14:]).all()
    assert np.isclose(r[20], e[16:21].mean() / e[6:16].mean())
    for t in range(len(e)):
        assert converged(e[: t + 1], 5, 10, 0.01) == bool(1 - r[t] < 0.01)


def test_convergence_rule_marks_the_first_stop():
    e = np.r_[np.linspace(5.0, 1.0, 30), np.full(20, 1.0)]
    fig = gf.convergence_rule(e, 5, 10, 0.01)
    ax, ax2 = fig.axes[:2]
    (stop,) = by_gid(ax, "stop")
    r = gf.window_ratio(e, 5, 10)
    assert stop.get_xdata()[0] == np.flatnonzero(1 - r < 0.01)[0]
    (ratio,) = by_gid(ax2, "ratio")
    assert np.nanmin(ratio.get_ydata()) > 0.5  # the ratio itself never approaches delta
    assert len(by_gid(ax2, "delta")) == 1


def test_error_cdf_markers_average_to_the_auc():
    from gmsfm_lite.metrics import auc

    e = np.array([0.2, 0.7, 1.5, 2.5, 4.9, 7.0, np.inf, np.inf])
    fig = gf.error_cdf({"m": e}, threshold=5)
    (ax,) = fig.axes
    (points,) = by_gid(ax, "auc-points-m")
    assert np.allclose(points.get_xdata(), [1, 2, 3, 4, 5])
    assert np.allclose(points.get_ydata(), [(e < k).mean() for k in range(1, 6)])
    assert np.isclose(100 * np.mean(points.get_ydata()), auc(e, 5))
    assert f"AUC@5 = {auc(e, 5):.1f}" in ax.get_legend().get_texts()[0].get_text()
    (ceiling,) = by_gid(ax, "ceiling-m")
    assert np.allclose(ceiling.get_ydata(), 0.75)  # 2 of 8 pairs failed
    (cdf,) = by_gid(ax, "cdf-m")
    assert cdf.get_ydata().max() <= 0.75 + 1e-12


def test_scene_graph_marks_pruned_and_planted_views(small, small_gvp):
    scene, _ = small
    fig = gf.scene_graph(small_gvp, labels=[str(v) for v in range(scene.n_views)], planted=scene.gt_outlier)
    (ax,) = fig.axes
    n_pruned = sum(len(small_gvp.communities[c]) for c in small_gvp.pruned_communities)
    kept = by_gid(ax, "kept-views")
    assert sum(len(c.get_offsets()) for c in kept) == scene.n_views - n_pruned
    assert len(offsets(ax, "planted")) == int(scene.gt_outlier.sum())
    texts = [t.get_text() for t in ax.texts]
    assert sum(t.startswith("C") and ": s=" in t for t in texts) == len(small_gvp.communities)
    # a huddled community (its views on top of each other) names its views in its label, not on the nodes
    labels = [t for t in ax.texts if t.get_gid() == "community-label"]
    for c, text in zip(range(len(small_gvp.communities)), labels):
        spread = np.ptp(small_gvp.positions[small_gvp.communities[c]], axis=0).max()
        named = "(" in text.get_text()
        assert named == (len(small_gvp.communities[c]) > 1
                         and spread < gf.gvp.HUDDLE * np.ptp(small_gvp.positions, axis=0).max())


def _box(artist):
    return artist.get_window_extent().get_points()


def test_scene_graph_is_framed_on_its_nodes_with_readable_labels_clear_of_the_nodes(small, small_gvp):
    """Issue 26: the ring filled a corner, node labels were about 5 px tall, a community label hid under nodes."""
    scene, _ = small
    fig = gf.scene_graph(small_gvp, labels=[str(v) for v in range(scene.n_views)], planted=scene.gt_outlier)
    (ax,) = fig.axes
    fig.draw_without_rendering()
    pos = np.asarray(small_gvp.positions)
    lo, hi = pos.min(0), pos.max(0)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < lo[0] and hi[0] < x1 and y0 < lo[1] and hi[1] < y1            # every node inside
    # framed on them: the nodes' box spans most of the frame (labels and discs take the rest)
    assert (hi[0] - lo[0]) / (x1 - x0) > 0.5 and (hi[1] - lo[1]) / (y1 - y0) > 0.3
    node_labels = [t for t in ax.texts if t.get_gid() == "node-label"]
    community = [t for t in ax.texts if t.get_gid() == "community-label"]
    assert node_labels and min(t.get_fontsize() for t in node_labels) >= 8
    assert community and min(t.get_fontsize() for t in community) >= 8
    frame = ax.get_window_extent().get_points()
    centres = ax.transData.transform(pos)
    r = 0.5 * np.sqrt(gf.gvp.GRAPH_NODE_S) * fig.dpi / 72
    for t in community:
        (bx0, by0), (bx1, by1) = _box(t)
        assert frame[0, 0] - 1 <= bx0 and bx1 <= frame[1, 0] + 1 and frame[0, 1] - 1 <= by0 and by1 <= frame[1, 1] + 1
        # no node disc reaches into a community label
        nearest_x = np.clip(centres[:, 0], bx0, bx1)
        nearest_y = np.clip(centres[:, 1], by0, by1)
        assert np.hypot(centres[:, 0] - nearest_x, centres[:, 1] - nearest_y).min() >= r - 0.5, t.get_text()
        assert t.get_bbox_patch() is not None and t.get_zorder() > 6             # a white box, above the nodes
    boxes = [_box(t) for t in community]
    for k, a in enumerate(boxes):                                                 # and the labels apart
        for b in boxes[k + 1:]:
            assert not (a[0, 0] < b[1, 0] and b[0, 0] < a[1, 0] and a[0, 1] < b[1, 1] and b[0, 1] < a[1, 1])


def test_cameras_from_above_labels_do_not_collide(small):
    scene, _ = small
    fig = gf.cameras_from_above(scene.gt_cam_from_world, outlier=scene.gt_outlier)
    (ax,) = fig.axes
    fig.draw_without_rendering()
    labels = [t for t in ax.texts if t.get_gid() == "camera-label"]
    assert len(labels) == scene.n_views and min(t.get_fontsize() for t in labels) >= 8
    boxes = [_box(t) for t in labels]
    overlapping = [(i, j) for i, a in enumerate(boxes) for j, b in enumerate(boxes[i + 1:], i + 1)
                   if a[0, 0] < b[1, 0] and b[0, 0] < a[1, 0] and a[0, 1] < b[1, 1] and b[0, 1] < a[1, 1]]
    assert not overlapping


def test_graph_groups_colours_follow_the_community_ids(small, small_gvp):
    """notebook 05's groups keep the colours Fig. 4 gave their communities."""
    ids = small_gvp.kept_community_ids()
    assert [small_gvp.communities[k] for k in ids] == small_gvp.kept_communities()
    fig = gf.graph_groups(small_gvp.graph, small_gvp.positions, small_gvp.kept_communities(), group_ids=ids)
    colours = [tuple(c.get_facecolor()[0][:3]) for c in by_gid(fig.axes[0], "views")]
    expected = [matplotlib.colors.to_rgb(gf.GROUP_PALETTE[k % len(gf.GROUP_PALETTE)]) for k in ids]
    assert np.allclose(colours, expected)


def test_mso_trace_shades_every_stage_run_and_marks_run_starts():
    runs = [("local", -1, 0, 3), ("neighbor", 0, 3, 2), ("neighbor", 1, 5, 2), ("global", -1, 7, 3)]
    fig = gf.mso_trace(np.linspace(3, 1, 10), runs, np.linspace(3, 0.9, 10))
    (ax,) = fig.axes
    assert len(by_gid(ax, "stage-neighbor")) == 2 and len(by_gid(ax, "stage-global")) == 1
    (starts,) = by_gid(ax, "run-starts")
    assert len(starts.get_segments()) == 3
    assert "final 1.000 px" in by_gid(ax, "mso")[0].get_label()


# ----------------------------------------------------------------------------- real images (notebook 07)


def test_real_image_figures_are_plain_figures_with_their_artists():
    rng = np.random.default_rng(0)
    img_a = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    img_b = rng.integers(0, 255, (90, 50), dtype=np.uint8)  # grey, another size
    xy_a = rng.uniform(0, 50, (30, 2))
    xy_b = rng.uniform(0, 50, (30, 2))
    before = plt.get_fignums()
    kp = gf.image_keypoints(img_a, xy_a, np.arange(30.0), value_label="conf", max_points=20)
    plain = gf.image_keypoints(img_b, xy_b)
    stage = np.repeat(np.arange(5), 6)
    matches = gf.image_matches(img_a, img_b, xy_a, xy_b, stage=stage, max_lines=12, labels=("a", "b"))
    putative = gf.image_matches(img_a, img_b, xy_a[:0], xy_b[:0])
    grid = gf.image_grid([img_a, img_b, img_a], titles=["x", "y", "z"], outlier=np.array([False, True, False]),
                         ncols=2)
    above = gf.pointmap_from_above(np.c_[xy_a, np.ones(30)], np.arange(30.0))
    assert plt.get_fignums() == before
    for f in (kp, plain, matches, putative, grid, above):
        assert isinstance(f, Figure)
        f.canvas.draw()
    ax = kp.axes[0]
    assert len(offsets(ax, "keypoints")) == 20 and len(kp.axes) == 2  # the subsample, and a colour bar
    assert len(offsets(plain.axes[0], "keypoints")) == 30 and len(plain.axes) == 1
    ax = matches.axes[0]
    (lines,) = by_gid(ax, "matches")
    assert len(lines.get_segments()) == 12
    # image j sits to the right of image i; every segment ends there
    assert all(seg[1, 0] >= 80 for seg in lines.get_segments())
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == [f"{name}: 6" for name in gf.VERIFICATION_STAGES]  # counts of all matches, not of the drawn
    assert [t.get_text() for t in putative.axes[0].get_legend().get_texts()] == ["putative match: 0"]
    visible = [a for a in grid.axes if a.get_visible()]
    assert len(visible) == 3 and visible[1].title.get_text() == "1: y"
    assert visible[1].spines["left"].get_linewidth() > visible[0].spines["left"].get_linewidth()
    with pytest.raises(ValueError):
        gf.image_matches(img_a, img_b, xy_a, xy_b[:5])
    with pytest.raises(ValueError):
        gf.image_keypoints(img_a, xy_a, np.ones(3))


def test_method_bars_draw_one_bar_per_method_and_metric():
    def row(rre, auc, registered=12, protocol="paper"):
        m = {"rre_mean": rre, "rte_mean": 2 * rre, "auc5": auc, "sfm_rate": 100.0}
        return {"metrics": {protocol: m, "paper": m}, "registered": registered, "n_views": 12, "seconds": 3.0}

    rows = {"a": row(0.1, 95.0), "b": row(0.5, 80.0, registered=11, protocol="scene_views"), "c": row(0.2, 90.0)}
    before = plt.get_fignums()
    fig = gf.method_bars(rows, title="t")
    assert plt.get_fignums() == before
    axes = fig.axes
    assert len(axes) == 3
    heights = [b.get_height() for b in by_gid(axes[0], "bars-rre_mean")]
    assert np.allclose(heights, [0.1, 0.5, 0.2])
    assert np.allclose([b.get_height() for b in by_gid(axes[2], "bars-auc5")], [95.0, 80.0, 90.0])
    assert "11/12 views" in axes[0].get_xticklabels()[1].get_text()
    # a protocol a row does not have falls back to the paper protocol
    fig2 = gf.method_bars(rows, protocol="scene_views", metrics=("auc5",))
    assert np.allclose([b.get_height() for b in by_gid(fig2.axes[0], "bars-auc5")], [95.0, 80.0, 90.0])


def test_error_against_time_draws_one_point_per_step_from_the_start():
    from types import SimpleNamespace

    run = SimpleNamespace(error_history=[5.0, 4.0, 3.5], step_seconds=[0.1, 0.2, 0.3], final_error=3.4)
    fig = gf.error_against_time({"LM": run})
    (line,) = [l for l in fig.axes[0].lines if l.get_gid() == "time-LM"]
    np.testing.assert_allclose(line.get_xdata(), [0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(line.get_ydata(), [5.0, 4.0, 3.5, 3.4])


def test_sparsity_patterns_keeps_the_depth_block_one_entry_per_row():
    # 3 views; rows 0..3, each: 7 columns of view a, 7 of view b, one depth column 21 + s
    n, rows = 3, [(0, 1, 5), (1, 2, 9), (0, 2, 5), (2, 0, 7)]
    r, c = [], []
    for k, (a, b, s) in enumerate(rows):
        cols = [7 * a + j for j in range(7)] + [7 * b + j for j in range(7)] + [7 * n + s]
        r += [k] * len(cols)
        c += cols
    reduced = np.ones((n, n), bool)
    fig = gf.sparsity_patterns(np.array([r, c]), reduced)
    depth = [c for c in fig.axes[0].collections if c.get_gid() == "depth-block"][0].get_offsets()
    # depth columns renumbered by first use: 5 -> first, 9 -> second, 7 -> third, right of the camera block
    np.testing.assert_allclose(depth, [[22, 0], [23, 1], [22, 2], [24, 3]])
    camera = [c for c in fig.axes[0].collections if c.get_gid() == "camera-block"][0].get_offsets()
    assert len(camera) == 14 * len(rows) and camera[:, 0].max() < 7 * n


def test_sparsity_patterns_has_whole_view_ticks_a_key_for_the_shades_and_legends_off_the_plots():
    n = 20
    reduced = np.eye(n, dtype=bool) | np.eye(n, k=1, dtype=bool) | np.eye(n, k=-1, dtype=bool)
    r = np.repeat(np.arange(4), 15)
    c = np.concatenate([[7 * a + j for j in range(7)] + [7 * b + j for j in range(7)] + [7 * n + k]
                        for k, (a, b) in enumerate([(0, 1), (1, 2), (2, 3), (3, 4)])])
    fig = gf.sparsity_patterns(np.array([r, c]), reduced)
    ax0, ax1 = fig.axes
    fig.draw_without_rendering()
    for ticks in (ax1.get_xticks(), ax1.get_yticks()):
        assert len(ticks) >= 5 and np.allclose(ticks, np.round(ticks)) and ticks.min() >= 0 and ticks.max() < n
    texts = [t.get_text() for t in ax1.get_legend().get_texts()]
    assert any(t.startswith("non-zero block") for t in texts) and any(t.startswith("zero block") for t in texts)
    for ax in (ax0, ax1):  # each legend below its plot, not over it
        legend, frame = ax.get_legend().get_window_extent().get_points(), ax.get_window_extent().get_points()
        assert legend[1, 1] <= frame[0, 1] + 1
