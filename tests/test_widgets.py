"""Widget callbacks, called directly (as the notebooks' panels call them) and through ipywidgets headless."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from gmsfm_lite import widgets as gw  # noqa: E402
from gmsfm_lite.alignment import AlignmentConfig, global_alignment  # noqa: E402
from gmsfm_lite.correspondences import Correspondences  # noqa: E402
from gmsfm_lite.metrics import pose_metrics  # noqa: E402
from gmsfm_lite.synthetic import preset, synthesize  # noqa: E402

SMALL = dict(n_views=6, keypoints_per_view=150)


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
    assert with_sky["rre_start"] > with_sky["rre_start_scene_views"]

    without = gw.failure_modes_panel(n_outlier_views=0, **SMALL)
    assert without["n_views"] == 6 and without["outlier_pairs_above"] == 0
    assert without["rre_start"] < with_sky["rre_start"]

    no_hallucination = gw.failure_modes_panel(hallucination=False, n_outlier_views=0, **SMALL)
    assert no_hallucination["hallucinated_fraction"] == 0.0
    assert no_hallucination["n_matches"] < without["n_matches"]

    noisy = gw.failure_modes_panel(n_outlier_views=0, depth_noise=0.05, **SMALL)
    assert noisy["rre_start"] != without["rre_start"]
    other_seed = gw.failure_modes_panel(n_outlier_views=0, seed=1, **SMALL)
    assert other_seed["n_matches"] != without["n_matches"]
    # same knobs, same numbers
    assert gw.failure_modes_panel(n_outlier_views=0, **SMALL).numbers == without.numbers


def test_failure_modes_panel_threshold_scales_with_the_density():
    dense = gw.failure_modes_panel(n_outlier_views=0, n_views=6, keypoints_per_view=300)
    assert np.isclose(dense["threshold"], 200.0)
    assert "1000 x 300/1500 = 200" in [t.get_text() for t in dense.figure.axes[1].get_legend().get_texts()][-1]


def test_global_alignment_panel(orbit_small):
    scene, corr, _ = orbit_small
    short = gw.global_alignment_panel(scene, iterations=25, corr=corr)
    check_result(short)
    assert short["final_loss"] <= short["start_loss"] * 1.05
    assert 0 <= short["rre_mean"] < 3 and 0 <= short["auc5"] <= 100
    none = gw.global_alignment_panel(scene, iterations=0, corr=corr)
    assert np.isnan(none["final_loss"]) and none["rre_mean"] != short["rre_mean"]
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
    faster = gw.bundle_adjustment_panel(scene, ga, iterations=25, lr=0.02, corr=corr)
    assert faster["e_rep_final"] != result["e_rep_final"]


def test_metrics_table_formats_rows_and_columns(orbit_small):
    scene, _, ga = orbit_small
    m = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned)
    text = gw.metrics_table({"GA": m, "other": {"rre_mean": 1.23456, "auc5": 50.0}}, columns=("rre_mean", "auc5"))
    lines = text.splitlines()
    assert len(lines) == 3 and lines[0].split() == ["rre_mean", "auc5"]
    assert lines[1].split() == ["GA", f"{m.rre_mean:.2f}", f"{m.auc5:.2f}"]
    assert lines[2].split() == ["other", "1.23", "50.00"]


def test_a_headless_interactive_panel_fills_result_and_reruns_on_a_change():
    ipywidgets = pytest.importorskip("ipywidgets")
    panel = ipywidgets.interactive(gw.failure_modes_panel, n_outlier_views=(0, 4), n_views=(6, 10),
                                   keypoints_per_view=ipywidgets.fixed(150))
    assert isinstance(panel.result, gw.PanelResult)  # built headless: the callback ran once
    assert panel.result["n_views"] == 8 + 2
    knobs = {w.description: w for w in panel.kwargs_widgets}
    knobs["n_outlier_views"].value = 0
    assert panel.result["n_views"] == 8
