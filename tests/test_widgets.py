"""Widget callbacks, called directly (as the notebooks' panels call them) and through ipywidgets headless."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from gmsfm_lite import widgets as gw  # noqa: E402
from gmsfm_lite.alignment import AlignmentConfig, global_alignment  # noqa: E402
from gmsfm_lite.bundle_adjustment import BAConfig, bundle_adjust  # noqa: E402
from gmsfm_lite.correspondences import Correspondences  # noqa: E402
from gmsfm_lite.metrics import pose_metrics  # noqa: E402
from gmsfm_lite.pointmaps import focals_from_scene as gm_focals  # noqa: E402
from gmsfm_lite.synthetic import preset, synthesize  # noqa: E402

SMALL = dict(n_scene_views=6, keypoints_per_view=150)


@pytest.fixture(scope="module")
def orbit_small():
    """A 10-view orbit arc with few keypoints (generated: independent of the saved files, and fast)."""
    scene, _ = synthesize(preset("orbit-small", keypoints_per_view=300), seed=0)
    corr = Correspondences.from_scene(scene)
    return scene, corr, global_alignment(scene, corr, AlignmentConfig(iterations=60))


def check_result(result):
    assert isinstance(result, gw.PanelResult)
    assert isinstance(result.figure, Figure)
    assert result.table and result.table == repr(result)
    assert all(isinstance(v, (int, float)) for v in result.numbers.values())
    html = result._repr_html_()
    assert "<pre" in html and "data:image/png;base64," in html


def test_failure_modes_panel_numbers_follow_the_knobs(capsys):
    before = plt.get_fignums()
    with_sky = gw.failure_modes_panel(n_outlier_views=2, **SMALL)
    check_result(with_sky)
    assert capsys.readouterr().out == ""  # callbacks print nothing
    assert plt.get_fignums() == before  # and leave no pyplot figure behind
    assert with_sky["n_views"] == 8 and with_sky["n_pairs"] > 0 and with_sky["n_matches"] > 0
    assert 0 < with_sky["hallucinated_fraction"] < 1 and 0 <= with_sky["wrong_fraction"] < 0.1
    assert np.isclose(with_sky["threshold"], 1000 * 150 / 1500)
    assert with_sky["pairs_above"] >= with_sky["no_overlap_above"] + with_sky["outlier_pairs_above"]
    assert with_sky["n_scene_views"] == 6 and with_sky["views_placed"] <= 8
    assert with_sky["rre_start_sky_pairs"] > with_sky["rre_start_scene_views"]

    without = gw.failure_modes_panel(n_outlier_views=0, **SMALL)
    assert without["n_views"] == without["n_scene_views"] == 6 and without["outlier_pairs_above"] == 0
    assert np.isnan(without["rre_start_sky_pairs"]) and without["sky_views_placed"] == 0

    no_hallucination = gw.failure_modes_panel(hallucination=False, n_outlier_views=0, **SMALL)
    assert no_hallucination["hallucinated_fraction"] == 0.0
    assert no_hallucination["n_matches"] < without["n_matches"]

    noisy = gw.failure_modes_panel(n_outlier_views=0, depth_noise=0.05, **SMALL)
    # noisier pointmaps, a worse start: 2.1-3.4 x the start RRE on seeds 0-4 (0.38-0.62° -> 1.04-1.77°)
    assert noisy["rre_start_scene_views"] > 1.5 * without["rre_start_scene_views"]
    other_seed = gw.failure_modes_panel(n_outlier_views=0, seed=1, **SMALL)
    seed_1, _ = synthesize(preset("orbit-small", n_views=6, keypoints_per_view=150, n_outlier_views=0, pixel_noise=0.7,
                                  depth_noise=0.01, nonoverlap_matches=True), 1)  # the panel's defaults
    assert other_seed["n_matches"] == seed_1.n_matches and other_seed["n_views"] == seed_1.n_views == 6
    # same knobs, same numbers
    np.testing.assert_equal(gw.failure_modes_panel(n_outlier_views=0, **SMALL).numbers, without.numbers)  # NaN == NaN here


def test_failure_modes_panel_threshold_scales_with_the_density():
    dense = gw.failure_modes_panel(n_outlier_views=0, n_scene_views=6, keypoints_per_view=300)
    assert np.isclose(dense["threshold"], 200.0)
    assert "1000 x 300/1500 = 200" in [t.get_text() for t in dense.figure.axes[1].get_legend().get_texts()][-1]


def test_global_alignment_panel(orbit_small):
    scene, corr, _ = orbit_small
    short = gw.global_alignment_panel(scene, iterations=25, corr=corr)
    check_result(short)
    # the panel is the library's run with its knobs: the same loss history and the same cameras
    library = global_alignment(scene, corr, AlignmentConfig(iterations=25))
    assert (short["start_loss"], short["final_loss"]) == (library.loss_history[0], library.loss_history[-1])
    assert short["final_loss"] < short["start_loss"]  # 0.01869 -> 0.01861 (Adam's warm-up first raises it)
    assert short["rre_mean"] == pose_metrics(library.cam_from_world, scene.gt_cam_from_world, library.aligned).rre_mean
    assert 0 <= short["rre_mean"] < 3 and 0 <= short["auc5"] <= 100
    none = gw.global_alignment_panel(scene, iterations=0, corr=corr)
    start = global_alignment(scene, corr, AlignmentConfig(iterations=0))  # the spanning-tree start alone
    assert np.isnan(none["final_loss"])
    assert none["rre_mean"] == pose_metrics(start.cam_from_world, scene.gt_cam_from_world, start.aligned).rre_mean
    assert "nan" not in none.table and "the start alone" in none.table  # says why there is no loss
    ident = gw.global_alignment_panel(scene, iterations=25, init="identity", lr=0.07, corr=corr)
    assert ident["rre_mean"] > short["rre_mean"]
    assert ident["start_loss"] > short["start_loss"]  # the identity start is far from the optimum
    # the convergence axes hold one line of `iterations` points
    (line,) = [a for a in short.figure.axes[0].get_lines() if (a.get_gid() or "").startswith("history-")]
    assert len(line.get_xdata()) == 25


def test_bundle_adjustment_panel(orbit_small):
    scene, corr, ga = orbit_small
    result = gw.bundle_adjustment_panel(scene, ga, iterations=25, corr=corr)
    check_result(result)
    assert result["e_rep_final"] < result["e_rep_start"]
    m_ga = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned)
    assert np.isclose(result["rre_ga"], m_ga.rre_mean)
    assert result["focal_error_start"] > 0 and result["focal_spread"] > 0
    none = gw.bundle_adjustment_panel(scene, ga, iterations=0, corr=corr)
    assert np.isclose(none["e_rep_final"], result["e_rep_start"], rtol=1e-4)
    assert np.isclose(none["focal_error_ba"], none["focal_error_start"], rtol=1e-3)
    shared = gw.bundle_adjustment_panel(scene, ga, iterations=25, shared_focal=True, corr=corr)
    assert shared["focal_spread"] < 1e-3
    # its start is BA's shared start (the pointmap focals' geometric mean), not the per-view focals
    f0 = np.exp(np.mean(np.log(gm_focals(scene)[ga.aligned])))
    f_true = scene.gt_K[ga.aligned, 0, 0]
    assert np.isclose(shared["focal_error_start"], 100 * np.median(np.abs(f0 / f_true - 1)), rtol=1e-4)
    faster = gw.bundle_adjustment_panel(scene, ga, iterations=25, lr=0.02, corr=corr)
    # the lr knob reaches the optimiser: the panel's run is the library's with that lr
    library, _ = bundle_adjust(scene, corr, ga, BAConfig(iterations=25, lr=0.02))
    assert faster["e_rep_final"] == library.final_error and faster["e_rep_start"] == library.error_history[0]
    assert faster["steps"] == 25


def test_metrics_table_formats_rows_and_columns(orbit_small):
    scene, _, ga = orbit_small
    m = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned)
    text = gw.metrics_table({"GA": m, "other": {"rre_mean": 1.23456, "auc5": 50.0}}, columns=("rre_mean", "auc5"))
    lines = text.splitlines()
    assert len(lines) == 3 and lines[0].split() == ["rre_mean", "auc5"]
    assert lines[1].split() == ["GA", f"{m.rre_mean:.2f}", f"{m.auc5:.2f}"]
    assert lines[2].split() == ["other", "1.23", "50.00"]


def test_a_headless_panel_fills_result_records_its_knobs_and_reruns_on_a_change():
    ipywidgets = pytest.importorskip("ipywidgets")
    panel = gw.panel(gw.failure_modes_panel, n_outlier_views=(0, 4), n_scene_views=(6, 10),
                     keypoints_per_view=ipywidgets.fixed(150))
    assert isinstance(panel, ipywidgets.interactive) and panel.auto_display  # shows its result in a browser
    assert isinstance(panel.result, gw.PanelResult)  # built headless: the callback ran once
    assert panel.result["n_views"] == 8 + 2
    knobs = {w.description: w for w in panel.kwargs_widgets}
    # the callback's defaults are the knobs' start values; fixed arguments are not knobs
    assert panel.result.knobs == {name: w.value for name, w in knobs.items() if not isinstance(w, ipywidgets.fixed)}
    assert panel.result.knobs["n_outlier_views"] == 2 and "keypoints_per_view" not in panel.result.knobs
    knobs["n_outlier_views"].value = 0
    assert panel.result["n_views"] == 8 and panel.result.knobs["n_outlier_views"] == 0
    html = panel.result._repr_html_()
    assert "<img src='data:image/png;base64," in html and "called with: " in html and "n_outlier_views = 0" in html


def test_panel_float_readouts_show_as_many_decimals_as_their_step():
    ipywidgets = pytest.importorskip("ipywidgets")
    box = gw.panel(gw.failure_modes_panel, pixel_noise=(0.0, 3.0, 0.1), depth_noise=(0.0, 0.05, 0.005),
                   n_scene_views=ipywidgets.fixed(6), keypoints_per_view=ipywidgets.fixed(100), n_outlier_views=(0, 4))
    knobs = {w.description: w for w in box.kwargs_widgets}
    assert knobs["pixel_noise"].readout_format == ".1f" and knobs["depth_noise"].readout_format == ".3f"
    assert knobs["n_outlier_views"].readout_format == "d"  # integer sliders untouched
    assert [gw._decimals(s) for s in (0.005, 0.1, 0.05, 5.0, 1.0, 0.25)] == [3, 1, 2, 0, 0, 2]


def test_a_bare_interactive_does_not_display_which_is_why_panel_exists():
    ipywidgets = pytest.importorskip("ipywidgets")
    errors = {"paper": {"a": np.array([1.0, 2.0, 50.0])}}
    bare = ipywidgets.interactive(gw.auc_panel, errors=ipywidgets.fixed(errors), threshold=(1, 30))
    assert not bare.auto_display and bare.result.knobs == {}  # called directly: nothing recorded


def test_log_stops_are_exact_decimals_in_range():
    assert gw.log_stops(100, 10000) == [100, 150, 200, 300, 500, 700, 1000, 1500, 2000, 3000, 5000, 7000, 10000]
    stops = gw.log_stops(0.0003, 0.03)
    assert stops[0] == 0.0003 and stops[-1] == 0.03 and 0.0015 in stops and 0.005 in stops
    assert all(float(f"{v:g}") == v for v in stops)  # each prints as it is
    with pytest.raises(ValueError, match="0 < lo < hi"):
        gw.log_stops(0, 1)


@pytest.mark.parametrize("value, lo, hi", [(1.5, 0.1, 30), (1000, 100, 10000), (0.01, 0.0001, 0.3),
                                           (0.005, 0.0003, 0.03), (0.004, 0.001, 0.1)])
def test_log_knob_sits_exactly_on_its_default_and_reads_out_its_value(value, lo, hi):
    pytest.importorskip("ipywidgets")
    knob = gw.log_knob(value, lo, hi)
    assert knob.value == value and knob.label == f"{value:g}"  # a FloatLogSlider would sit at 1.585 for 1.5
    assert all(float(label) == v for label, v in knob.options)
    values = [v for _, v in knob.options]
    assert values == sorted(values) and values[0] == min(value, gw.log_stops(lo, hi)[0])


# ----------------------------------------------------------------------------- notebooks 04-06


@pytest.fixture(scope="module")
def small_outliers():
    """The saved 10 + 2 sky-view orbit: GVP once, and a short GA on the kept views."""
    from gmsfm_lite import load_saved_scene
    from gmsfm_lite.gvp import gvp

    scene = load_saved_scene("orbit-small-outliers")
    result = gvp(scene)
    corr = result.correspondences(scene)
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=60))
    groups = [[v for v in c if ga.aligned[v]] for c in result.kept_communities()]
    return scene, result, corr, ga, groups


def test_gvp_from_verification_reproduces_gvp(small_outliers):
    from gmsfm_lite.gvp import GVPConfig

    scene, result, *_ = small_outliers
    again = gw.gvp_from_verification(scene, result.verification, result.config)
    assert again.communities == result.communities and again.pruned_communities == result.pruned_communities
    assert np.allclose(again.scores, result.scores) and np.allclose(again.positions, result.positions)
    assert np.array_equal(again.edge_pairs, result.edge_pairs) and np.array_equal(again.kept, result.kept)
    # no edge at all: every view its own community, and no exception (gvp.gvp refuses this case)
    none = gw.gvp_from_verification(scene, result.verification, GVPConfig(conf_threshold=1e9))
    assert none.graph.number_of_edges() == 0 and len(none.communities) == scene.n_views
    assert not none.edge_pairs.any()


def test_gvp_panel_numbers_follow_the_knobs(small_outliers, capsys):
    scene, result, *_ = small_outliers
    before = plt.get_fignums()
    default = gw.gvp_panel(scene, result.verification)
    check_result(default)
    assert capsys.readouterr().out == "" and plt.get_fignums() == before
    assert default["precision"] == default["recall"] == 1.0
    assert default["n_pruned_views"] == int(scene.gt_outlier.sum()) == 2
    assert default["min_planted_score"] > 1.5 > default["max_scene_score"]
    assert default["n_edges"] == result.graph.number_of_edges()
    assert np.isclose(default["scale"], result.scale)
    assert "C0" in default.table and "pruned" in default.table

    literal = gw.gvp_panel(scene, result.verification, score_scale="diagonal")
    assert literal["n_pruned_views"] == 0 and literal["max_score"] <= 1 / np.log(2)
    assert literal["recall"] == 0.0 and literal["precision"] == 1.0
    assert "precision - (nothing pruned)" in literal.table and "precision 1.00" not in literal.table
    assert literal["n_spared_communities"] == 0 and default["n_spared_communities"] == 0
    calibrated = gw.gvp_panel(scene, result.verification, score_scale="diagonal", separation_threshold=0.2)
    assert calibrated["recall"] == 1.0
    strict = gw.gvp_panel(scene, result.verification, conf_threshold=1e9)
    assert strict["n_edges"] == 0 and strict["n_communities"] == scene.n_views
    # at 3,000 the arc breaks up and every community scores above 1.5: GVP keeps the largest, and says so
    broken = gw.gvp_panel(scene, result.verification, conf_threshold=3000)
    assert broken["n_spared_communities"] == 1 and broken["n_pruned_communities"] == broken["n_communities"] - 1
    assert "kept*" in broken.table and "never prunes them all" in broken.table
    # the loop check: nothing breaks the arc's loops at 45 degrees; a tolerance below the largest residual marks edges
    assert default["n_loop_breaking"] == 0 and 0 < default["max_loop_residual_deg"] < 45
    tight = gw.gvp_panel(scene, result.verification, loop_tolerance_deg=default["max_loop_residual_deg"] / 2)
    assert tight["n_loop_breaking"] >= 1 and tight["n_edges"] == default["n_edges"]
    assert "loop check: 0 edge(s)" in default.table
    finer = gw.gvp_panel(scene, result.verification, louvain_resolution=3.0)
    assert finer["n_communities"] >= default["n_communities"]
    assert gw.gvp_panel(scene, result.verification).numbers.keys() == default.numbers.keys()


def test_gvp_panel_without_ground_truth_reports_nan(small_outliers):
    import dataclasses

    scene, result, *_ = small_outliers
    blind = dataclasses.replace(scene, gt_outlier=None)
    out = gw.gvp_panel(blind, result.verification)
    assert np.isnan(out["precision"]) and np.isnan(out["recall"]) and np.isnan(out["min_planted_score"])


def test_mso_panel_spends_the_budget_and_compares(small_outliers, capsys):
    scene, result, corr, ga, groups = small_outliers
    before = plt.get_fignums()
    out = gw.mso_panel(scene, corr, ga, groups, result.graph, i_max=60)
    check_result(out)
    assert capsys.readouterr().out == "" and plt.get_fignums() == before
    assert out["iterations"] == 60
    assert out["local_iterations"] + out["neighbor_iterations"] + out["global_iterations"] == 60
    assert out["global_iterations"] > 0 and out["n_cycles"] >= 1
    assert np.isfinite(out["single_final"]) and 0 < out["mso_final"] < 5
    assert 0 <= out["rre_mso"] < 5 and 0 <= out["rre_single"] < 5
    lines = {a.get_gid() for a in out.figure.axes[0].get_children()}
    assert {"mso", "single-stage", "stage-local", "stage-global"} <= lines

    alone = gw.mso_panel(scene, corr, ga, groups, result.graph, i_max=60, compare=False)
    assert np.isnan(alone["single_final"]) and np.isnan(alone["rre_single"])
    assert np.isclose(alone["mso_final"], out["mso_final"])  # same start, same knobs: the same run
    nervous = gw.mso_panel(scene, corr, ga, groups, result.graph, k=2, l=3, delta=0.05, i_max=60, compare=False)
    assert nervous["n_runs"] > alone["n_runs"]


def test_mso_panel_runs_single_stage_ba_once_per_budget(small_outliers, monkeypatch):
    import dataclasses

    import gmsfm_lite.widgets as widgets

    scene, result, corr, ga, groups = small_outliers
    calls = []
    real = widgets.bundle_adjust
    monkeypatch.setattr(widgets, "bundle_adjust", lambda *a, **k: calls.append(k) or real(*a, **k))
    first = gw.mso_panel(scene, corr, ga, groups, result.graph, i_max=40)
    again = gw.mso_panel(scene, corr, ga, groups, result.graph, k=3, delta=0.05, i_max=40)   # k, l, delta: reused
    assert len(calls) == 1 and again["single_final"] == first["single_final"]
    gw.mso_panel(scene, corr, ga, groups, result.graph, i_max=50)                   # another budget: run
    other_start = dataclasses.replace(ga)                                            # another start object: run
    gw.mso_panel(scene, corr, other_start, groups, result.graph, i_max=40)
    assert len(calls) == 3


def test_auc_panel_is_the_metric_and_follows_the_protocol():
    from gmsfm_lite.metrics import auc

    errors = {"paper": {"a": np.array([0.5, 1.5, 3.0, np.inf]), "b": np.array([6.0, 8.0, 2.0, 0.1])},
              "scene views": {"a": np.array([0.5, 1.5, 3.0]), "b": np.array([6.0, 8.0, 2.0])}}
    out = gw.auc_panel(errors)
    check_result(out)
    assert out["threshold"] == 5 and out["n_pairs"] == 4
    assert np.isclose(out["auc a"], auc(errors["paper"]["a"], 5)) and np.isclose(out["failed a"], 0.25)
    assert np.isclose(out["auc b"], auc(errors["paper"]["b"], 5)) and out["failed b"] == 0.0
    at1 = gw.auc_panel(errors, threshold=1)
    assert np.isclose(at1["auc a"], 25.0)  # AUC@1 is the fraction below 1 degree
    scene_only = gw.auc_panel(errors, protocol="scene views")
    assert scene_only["failed a"] == 0.0 and scene_only["auc a"] > out["auc a"]
    wide = gw.auc_panel(errors, threshold=30)
    assert "..." in wide.table.splitlines()[2]  # more than ten thresholds: the table is cut


def test_auc_panel_headless_interactive():
    ipywidgets = pytest.importorskip("ipywidgets")
    errors = {"paper": {"a": np.array([0.5, 1.5, 3.0, np.inf])}}
    panel = ipywidgets.interactive(gw.auc_panel, errors=ipywidgets.fixed(errors), threshold=(1, 30),
                                   protocol=["paper"])
    assert np.isclose(panel.result["auc a"], 100 * np.mean([0.25, 0.5, 0.5, 0.75, 0.75]))
    {w.description: w for w in panel.kwargs_widgets}["threshold"].value = 1
    assert np.isclose(panel.result["auc a"], 25.0)


# ----------------------------------------------------------------------------- notebook 07


def test_real_pair_panel_re_runs_the_verification_of_one_pair(small_outliers, capsys):
    scene, result, *_ = small_outliers
    v = result.verification
    before = plt.get_fignums()
    p = int(np.argmax(v.inlier_conf))
    i, j = (int(x) for x in scene.pair_index[p])
    out = gw.real_pair_panel(scene, v, None, j, i)  # either order
    check_result(out)
    assert capsys.readouterr().out == "" and plt.get_fignums() == before
    rows = scene.match_rows(p)
    assert (out["view_i"], out["view_j"]) == (i, j)
    assert out["n_matches"] == v.n_matches[p] and out["n_inliers"] == v.n_inliers[p] == int(v.inlier[rows].sum())
    assert out["n_matches"] >= out["n_ransac"] >= out["n_cheirality"] >= out["n_in_image"] >= out["n_inliers"]
    assert np.isclose(out["inlier_sum"], v.inlier_conf[p]) and np.isclose(out["raw_sum"], v.raw_conf[p])
    assert out["is_edge"] == 1 and out["n_foreign"] == 0 and 0 < out["angle_deg"] < 90

    sky = int(np.flatnonzero(scene.gt_outlier)[0])
    other = int(np.flatnonzero(~scene.gt_outlier)[0])
    foreign = gw.real_pair_panel(scene, v, None, other, sky)
    assert foreign["n_foreign"] == 1 and foreign["is_edge"] == 0
    strict = gw.real_pair_panel(scene, v, None, i, j, conf_threshold=1e9)
    assert strict["is_edge"] == 0 and strict["n_inliers"] == out["n_inliers"]

    same = gw.real_pair_panel(scene, v, None, 3, 3)  # no exception inside a widget: a message instead
    assert same["n_matches"] == 0 and "different" in same.table and np.isnan(same["angle_deg"])
    assert same.numbers.keys() == out.numbers.keys()
    beyond = gw.real_pair_panel(scene, v, None, 0, scene.n_views)  # a slider past the last view: a message too
    assert beyond["n_foreign"] == 0 and "pick two different views" in beyond.table
    assert beyond.figure.axes[0].get_title() == f"pick two different views in [0, {scene.n_views})"


def test_real_pair_panel_draws_on_images_and_headless(small_outliers):
    ipywidgets = pytest.importorskip("ipywidgets")
    scene, result, *_ = small_outliers
    images = [np.full((h, w, 3), 40 * (v % 5), np.uint8) for v, (w, h) in enumerate(scene.image_sizes)]
    out = gw.real_pair_panel(scene, result.verification, images, 0, 2, max_lines=30)
    check_result(out)
    ax = out.figure.axes[0]
    assert {a.get_gid() for a in ax.get_images()} == {"image-i", "image-j"}
    (lines,) = [c for c in ax.collections if c.get_gid() == "matches"]
    assert len(lines.get_segments()) == min(30, out["n_matches"])
    panel = ipywidgets.interactive(gw.real_pair_panel, scene=ipywidgets.fixed(scene),
                                   verification=ipywidgets.fixed(result.verification), images=ipywidgets.fixed(None),
                                   view_i=(0, scene.n_views - 1), view_j=(0, scene.n_views - 1))
    first = panel.result
    {w.description: w for w in panel.kwargs_widgets}["view_j"].value = 5
    direct = gw.real_pair_panel(scene, result.verification, None, first["view_i"], 5)
    assert panel.result["view_j"] == 5
    np.testing.assert_equal(panel.result.numbers, direct.numbers)  # the slider reran the callback with view_j = 5


# ----------------------------------------------------------------------------- panels that only redraw


def test_panels_that_only_redraw_run_no_optimiser_and_verify_at_most_one_pair(small_outliers, monkeypatch):
    # what the panels of notebooks 01, 04, 06 and 07 promise, checked by counting (the browser test only times them):
    # a move recomputes and redraws, it never runs Adam, LM or bundle adjustment, nor GVP's verification of all pairs
    from gmsfm_lite import alignment, bundle_adjustment, gvp, optim

    scene, result, *_ = small_outliers
    v = result.verification

    def forbidden(name):
        def call(*args, **kwargs):
            raise AssertionError(f"a panel that only redraws called {name}")
        return call

    monkeypatch.setattr(optim.LazyAdam, "step", forbidden("LazyAdam.step"))     # the one Adam, Eq. 1's and Eq. 2's
    monkeypatch.setattr(alignment, "levenberg_marquardt", forbidden("levenberg_marquardt (alignment)"))
    monkeypatch.setattr(bundle_adjustment, "levenberg_marquardt", forbidden("levenberg_marquardt (BA)"))
    monkeypatch.setattr(bundle_adjustment.BundleAdjuster, "__init__", forbidden("BundleAdjuster"))
    verified = []
    real_verify_pair = gvp.verify_pair
    monkeypatch.setattr(gvp, "verify_pair", lambda *a, **k: verified.append(a[1]) or real_verify_pair(*a, **k))
    monkeypatch.setattr(gvp, "verify_pairs", forbidden("verify_pairs"))

    moves = [(gw.failure_modes_panel, {"pixel_noise": 0.8, **SMALL}),                          # 01
             (gw.gvp_panel, {"scene": scene, "verification": v, "conf_threshold": 1500.0}),    # 04 and 07
             (gw.auc_panel, {"errors": {"paper": {"a": np.array([0.5, 3.0])}}, "threshold": 6}),   # 06
             (gw.real_pair_panel, {"scene": scene, "verification": v, "view_i": 0, "view_j": 2})]  # 07
    for callback, knobs in moves:
        verified.clear()
        check_result(callback(**knobs))
        assert len(verified) <= (callback is gw.real_pair_panel), (callback.__name__, verified)
        plt.close("all")
    assert len(verified) == 1   # the pair panel does re-verify its pair: the counting sees a call
    with pytest.raises(AssertionError, match="only redraws called LazyAdam.step"):
        gw.global_alignment_panel(scene, iterations=2)   # notebook 02's panel optimises, and the guard sees it


def test_pair_graph_panel_counts_follow_the_knobs():
    from gmsfm_lite.synthetic import SynthConfig

    _, truth = synthesize(SynthConfig(layout="street", n_views=48, pairs="swin-1"), 0)
    args = (truth.view_descriptor, truth.view_covisible, truth.capture_order)
    base = gw.pair_graph_panel(*args)
    n = 48
    assert base["complete_pairs"] == n * (n - 1) // 2 and base["complete_kept"] == base["overlapping"]
    assert base["retrieval_kept"] <= base["overlapping"] and base["swin_kept"] < base["overlapping"]  # the loop
    wider = gw.pair_graph_panel(*args, window=12, neighbours=16)
    assert wider["swin_pairs"] > base["swin_pairs"] and wider["retrieval_pairs"] > base["retrieval_pairs"]
    assert wider["retrieval_kept"] >= base["retrieval_kept"]
    looser = gw.pair_graph_panel(*args, min_overlap=50)
    assert looser["overlapping"] > base["overlapping"]
    assert "retrieval-8" in base.table and base.figure is not None
