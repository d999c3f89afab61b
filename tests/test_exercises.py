"""The notebooks' "Try this" items: each states what a student should see; each test here makes
the change the item describes through the library and asserts that observation.

One test per item, named after its notebook and number (``test_01_3_...`` is notebook 01, item 3).
An item whose claim stops holding fails here, and is to be rewritten, not deleted.
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import numpy as np
import pytest

from gmsfm_lite import widgets as gw

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
CHECKED = ("01", "02", "03", "04", "05", "06", "07")  # notebooks whose every item has a test below


def try_this_items(path: Path) -> list[int]:
    """The item numbers of a notebook's "Try this" list."""
    cells = [c.source for c in nbformat.read(path, 4).cells if c.cell_type == "markdown" and "## Try this" in c.source]
    return [int(n) for cell in cells for n in re.findall(r"^(\d+)\. ", cell, flags=re.M)]


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p.name[:2] in CHECKED], ids=lambda p: p.name[:2])
def test_every_item_has_its_test_and_says_so(path):
    items = try_this_items(path)
    tests = {tuple(int(x) for x in name.split("_")[1:3]) for name in globals() if re.match(r"test_\d\d_\d+_", name)}
    assert items and not [n for n in items if (int(path.name[:2]), n) not in tests], "an item without its test"
    assert not [(nb, n) for nb, n in tests if nb == int(path.name[:2]) and n not in items], "a test without its item"
    cell = next(c.source for c in nbformat.read(path, 4).cells if "## Try this" in c.source)
    assert re.search(r"(Every|Each) item says what you should see", cell) and "tests/test_exercises.py" in cell


def memoised(callback):
    """``callback(**knobs)`` computed once per knob setting (several items read the same panel run)."""
    memo: dict = {}

    def at(**knobs):
        key = tuple(sorted(knobs.items()))
        if key not in memo:
            memo[key] = callback(**knobs)
        return memo[key]

    return at


# ----------------------------------------------------------------------------- notebook 01


@pytest.fixture(scope="module")
def panel01():
    """notebook 01's panel, memoised by knobs."""
    return memoised(gw.failure_modes_panel)


def test_01_1_without_hallucination_the_sky_views_are_not_placed(panel01):
    default, off = panel01(), panel01(hallucination=False)
    assert default["sky_views_placed"] == 2 and off["sky_views_placed"] == 0
    assert off["hallucinated_fraction"] == 0.0 and off["no_overlap_above"] == 0
    assert abs(off["rre_start_scene_views"] - default["rre_start_scene_views"]) < 0.2  # "hardly moves"


def test_01_2_four_sky_views_pass_together_and_leave_the_scene_views_alone(panel01):
    four = panel01(n_outlier_views=4)
    assert four["outlier_pairs_above"] >= 4 * 3 // 2                      # every sky-sky pair passes
    assert four["rre_start_scene_views"] < 2 < 10 < four["rre_start_sky_pairs"]


def test_01_3_depth_noise_hurts_the_scene_views_more_than_pixel_noise(panel01):
    pixel, depth = panel01(pixel_noise=3.0), panel01(depth_noise=0.05)
    assert depth["rre_start_scene_views"] > pixel["rre_start_scene_views"] > panel01()["rre_start_scene_views"]
    assert min(pixel["rre_start_sky_pairs"], depth["rre_start_sky_pairs"]) > 30   # "far off either way"


def test_01_4_the_scaled_threshold_keeps_the_same_pairs_above_it(panel01):
    counts = [panel01(keypoints_per_view=k)["pairs_above"] for k in (100, 300, 500)]
    thresholds = [panel01(keypoints_per_view=k)["threshold"] for k in (100, 300, 500)]
    # seeds 0-4 (claims.py): holds on 2 of 5 seeds, not every one; tested: the notebook's scene, seed 0, where it holds
    assert len(set(counts)) == 1 and thresholds[0] < thresholds[1] < thresholds[2]


def test_01_5_the_scene_views_are_stable_across_seeds_the_sky_pairs_are_luck(panel01):
    runs = [panel01(seed=s) for s in range(5)]
    scene = np.array([r["rre_start_scene_views"] for r in runs])
    sky = np.array([r["rre_start_sky_pairs"] for r in runs])
    assert scene.max() < 1.5 and np.ptp(sky) > 20 > np.ptp(scene)


# ----------------------------------------------------------------------------- notebook 04


@pytest.fixture(scope="module")
def panel04():
    """notebook 04's GVP panel on orbit-outliers' verification (verified once), memoised by knobs."""
    import gmsfm_lite as gm
    from gmsfm_lite.gvp import gvp

    scene = gm.load_saved_scene("orbit-outliers")
    verification = gvp(scene).verification
    return memoised(lambda **knobs: gw.gvp_panel(scene, verification, **knobs))


def test_04_1_the_sky_trio_is_pruned_at_every_threshold_the_ring_only_at_high_ones(panel04):
    # seeds 0-4 (claims.py): holds on 2 of 5 seeds, not every one; tested: the notebook's scene, seed 0, where it holds
    for threshold in (300, 1000):
        r = panel04(conf_threshold=threshold)
        assert r["precision"] == r["recall"] == 1.0 and r["n_pruned_views"] == 3
    for threshold in (2000, 3000):
        r = panel04(conf_threshold=threshold)
        assert r["recall"] == 1.0 and r["precision"] < 1.0          # scene pieces pruned with the trio
    assert panel04(conf_threshold=3000)["n_spared_communities"] == 1  # kept* by the keep-the-largest rule


def test_04_2_resolution_changes_the_count_not_what_is_pruned(panel04):
    low, paper, high = (panel04(louvain_resolution=r) for r in (0.3, 1.0, 2.5))
    assert low["n_communities"] < paper["n_communities"] < high["n_communities"]
    for r in (low, high):
        assert r["precision"] == r["recall"] == 1.0 and r["n_pruned_views"] == 3
    # seeds 0-4 (claims.py): margin min/median/max 0 / 0.20 / 0.26, a tie; tested: seed 0, margin 0.22
    assert paper["max_scene_score"] < high["max_scene_score"] < 1.5


def test_04_3_repulsion_moves_the_picture_not_the_verdict(panel04):
    for k in (0.1, 0.8, 2.0):
        edge = panel04(spring_k=k)
        # seeds 0-4 (claims.py): margin min/median/max -0.0020 / 0.65 / 0.88, a tie; tested: seed 0, margin 0.68
        assert edge["min_planted_score"] > 1.5 > edge["max_scene_score"]
        assert panel04(spring_k=k, score_scale="diagonal")["n_pruned_views"] == 0


def test_04_4_the_diagonal_window_of_one_scene_carries_over_to_the_next(panel04):
    import gmsfm_lite as gm
    from gmsfm_lite.gvp import gvp

    orbit = panel04(score_scale="diagonal")
    lo, hi = orbit["max_scene_score"], orbit["min_planted_score"]
    assert lo < hi                                           # a window of thresholds, not one value
    courtyard = gm.load_saved_scene("courtyard-outliers")
    r = gw.gvp_panel(courtyard, gvp(courtyard).verification, score_scale="diagonal",
                     separation_threshold=float(np.sqrt(lo * hi)))
    assert r["precision"] == r["recall"] == 1.0 and r["n_pruned_views"] == 3


def test_04_5_seeds_never_cross_the_margin(panel04):
    runs = [panel04(seed=s) for s in range(10)]
    assert min(r["min_planted_score"] for r in runs) > 3 * max(r["max_scene_score"] for r in runs)
    assert len({round(r["min_planted_score"], 3) for r in runs}) > 1  # the scores do move


def test_04_6_without_the_transfer_check_more_hallucinations_survive_but_the_graph_holds():
    import gmsfm_lite as gm
    from gmsfm_lite import figures as gf
    from gmsfm_lite.gvp import GVPConfig, gvp
    from gmsfm_lite.synthetic import synthesize

    scene, truth = synthesize(gm.preset("orbit-outliers"), seed=0)
    kinds = gf.pair_kinds(scene, truth.match_is_true)
    shares_nothing = (kinds == "no overlap") | (kinds == "outlier-scene")
    runs = [gvp(scene), gvp(scene, GVPConfig(transfer_threshold=None))]
    with_check, without = (r.verification.inlier[truth.match_is_hallucinated].mean() for r in runs)
    assert without > 1.3 * with_check                                  # more hallucinated matches survive
    for r in runs:
        assert not r.edge_pairs[shares_nothing].any()                  # yet none of those pairs is an edge
        assert set(np.flatnonzero(r.pruned)) == set(np.flatnonzero(scene.gt_outlier))


# ----------------------------------------------------------------------------- notebook 02


@pytest.fixture(scope="module")
def panel02():
    """notebook 02's GA panel on orbit-clean, memoised by knobs."""
    import gmsfm_lite as gm

    scene = gm.load_saved_scene("orbit-clean")
    corr = gm.Correspondences.from_scene(scene)
    return memoised(lambda **knobs: gw.global_alignment_panel(scene, corr=corr, **knobs))


def test_02_1_no_learning_rate_carries_the_identity_start_onto_the_circle(panel02):
    runs = [panel02(iterations=500, init="identity", lr=lr) for lr in (0.02, 0.07, 0.2)]
    rre, rte, auc = ([r[k] for r in runs] for k in ("rre_mean", "rte_mean", "auc5"))
    # at seed 0 (lr 0.02 / 0.07 / 0.2): RRE 76.7 / 65.5 / 50.1°, RTE 28.8 / 29.0 / 36.7°, AUC@5 9.6 / 13.2 / 3.2.
    # Margins over seeds 0-4 (claims.py, one thread) min/median/max, and at seed 0, tested:
    # 19.7 / 29.9 / 37.2, seed 0: 30.1
    assert min(rre) > 20                                  # none finds the circle: tens of degrees for all three
    # 4.3 / 11.2 / 17.6, seed 0: 11.2
    assert rre[0] > rre[1] > rre[2]                       # a larger rate lowers the RRE
    # 8.3 / 12.8 / 15.7, seed 0: 8.8
    assert min(rte) > 20                                  # but not the RTE: tens of degrees whatever the rate
    # -4.3 / 2.4 / 7.9, a tie over seeds ("on this scene"); seed 0: 7.8
    assert rte[2] > max(rte[0], rte[1])                   # on this scene even the highest at 0.2
    # 0.42 / 1.05 / 6.4 (AUC@5 points), seed 0: 6.4
    assert auc[2] < min(auc[0], auc[1])                   # and the AUC@5 the lowest at 0.2


def test_02_2_iterations_lower_rre_and_a_large_rate_spoils_a_good_start(panel02):
    start, full = panel02(iterations=0), panel02(iterations=500)
    # seeds 0-4 (claims.py): margin min/median/max -0.16 / 0.0020 / 0.14, a tie; tested: seed 0, margin 0.14
    assert 0.5 * start["rre_mean"] < full["rre_mean"] < 0.8 * start["rre_mean"]   # "about a third" lower
    assert full["rte_mean"] > start["rte_mean"]
    calm, rough = panel02(iterations=100, lr=0.01), panel02(iterations=100, lr=0.1)
    assert rough["rre_mean"] > calm["rre_mean"] and rough["rte_mean"] > calm["rte_mean"]


def test_02_3_fifty_iterations_do_most_of_the_work(panel02):
    start, fifty, full = panel02(iterations=0), panel02(iterations=50), panel02(iterations=500)
    # 50 / 500 iterations' loss at seed 0 (benchmarks/claims.py): 1.0099 — a hair inside 1 %, so the item says
    # "a percent or two"
    assert fifty["final_loss"] <= 1.02 * full["final_loss"]
    assert start["rre_mean"] - fifty["rre_mean"] > 0.8 * (start["rre_mean"] - full["rre_mean"])


def test_02_4_on_orbit_outliers_the_sky_views_land_furthest_from_the_truth():
    import gmsfm_lite as gm
    from gmsfm_lite.geometry import camera_centers
    from gmsfm_lite.metrics import align_to_ground_truth, transform_cameras

    clean = gm.load_saved_scene("orbit-clean")
    scene = gm.load_saved_scene("orbit-outliers")
    corr = gm.Correspondences.from_scene(scene)
    panel = gw.global_alignment_panel(scene, corr=corr)
    clean_panel = gw.global_alignment_panel(clean, corr=gm.Correspondences.from_scene(clean))
    assert panel["final_loss"] > 3 * clean_panel["final_loss"] and panel["rre_mean"] > 10
    ga = gm.global_alignment(scene, corr, gm.AlignmentConfig(iterations=100))   # what the panel ran
    s, R, t = align_to_ground_truth(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned & ~scene.gt_outlier)
    off = np.linalg.norm(camera_centers(transform_cameras(ga.cam_from_world, s, R, t))
                         - camera_centers(scene.gt_cam_from_world), axis=1)
    assert set(np.argsort(-off)[:3]) == set(np.flatnonzero(scene.gt_outlier))


# ----------------------------------------------------------------------------- notebook 03


@pytest.fixture(scope="module")
def panel03():
    """notebook 03's BA panel on orbit-clean from its GA (500 iterations), memoised by GA start and knobs."""
    import gmsfm_lite as gm
    from gmsfm_lite.synthetic import synthesize

    scene, truth = synthesize(gm.preset("orbit-clean"), seed=0)
    corr = gm.Correspondences.from_scene(scene)
    start = memoised(lambda init: gm.global_alignment(scene, corr, gm.AlignmentConfig(init=init)))
    panel = memoised(lambda init="spanning-tree", **knobs:
                     gw.bundle_adjustment_panel(scene, start(init=init), corr=corr, **knobs))
    panel.scene, panel.truth, panel.corr, panel.start = scene, truth, corr, start   # for items beyond the panel
    return panel


def test_03_1_the_first_hundred_steps_drop_e_rep_not_yet_rre_and_focal(panel03):
    start, hundred, full = panel03(iterations=0), panel03(iterations=100), panel03(iterations=500)

    def share(key):  # the fraction of the 500-step gain made in the first 100 steps
        return (start[key] - hundred[key]) / (start[key] - full[key])

    # benchmarks/claims.py, seed 0, 2 torch threads (docs/determinism.md): e_rep share 0.936, RRE 0.624, focal 0.462
    assert share("e_rep_final") > 0.9
    # seeds 0-4 (claims.py): focal margin min/median/max -0.13 / -0.088 / 0.16, a tie; tested: seed 0, margin 0.16
    assert share("rre_ba") < 0.8 and 0.3 < share("focal_error_ba") < 0.7


def test_03_2_a_large_rate_overshoots_and_the_decay_cannot_take_it_back(panel03):
    paper, public, large = (panel03(iterations=500, lr=lr) for lr in (0.005, 0.01, 0.03))
    # seeds 0-4 (claims.py): margin min/median/max -0.048 / 0.0042 / 0.091, a tie; tested: seed 0, margin 0.091
    assert abs(public["rre_ba"] - paper["rre_ba"]) < 0.1 * paper["rre_ba"]   # 0.01 ends where 0.005 does (1 %)
    # benchmarks/claims.py, seed 0, 1 and 2 torch threads alike: RRE 2.14x lr 0.005's, focal error 9.7x
    # seeds 0-4 (claims.py): RRE margin min/median/max -0.36 / -0.25 / 0.99, a tie; tested: seed 0, margin 0.64
    # seeds 0-4 (claims.py): focal margin min/median/max -0.23 / 1.4 / 6.7, a tie; tested: seed 0, margin 6.7
    assert large["rre_ba"] > 1.5 * paper["rre_ba"] and large["focal_error_ba"] > 3 * paper["focal_error_ba"]


def test_03_3_a_shared_focal_lands_closer_to_the_one_true_focal(panel03):
    per_view, shared = panel03(iterations=500), panel03(iterations=500, shared_focal=True)
    # per-view / shared focal error 5.6, AUC@5 1.3 points higher (benchmarks/claims.py, seed 0, 2 torch threads)
    # seeds 0-4 (claims.py): focal margin min/median/max -1.5 / 2.6 / 19.6, a tie; tested: seed 0, margin 2.6
    assert shared["focal_error_ba"] < per_view["focal_error_ba"] / 3 and shared["auc5_ba"] >= per_view["auc5_ba"]


def test_03_4_the_wrong_matches_stay_wrong_the_true_ones_fall_to_the_noise(panel03):
    import gmsfm_lite as gm

    scene, truth, corr, ga = panel03.scene, panel03.truth, panel03.corr, panel03.start(init="spanning-tree")
    _, after = gm.bundle_adjust(scene, corr, ga)
    cam, K, depth = gm.start_from_alignment(scene, ga)
    before = gm.BundleAdjuster(scene, corr, cam, K, depth, np.flatnonzero(ga.aligned))
    wrong, true = np.flatnonzero(~truth.match_is_true), np.flatnonzero(truth.match_is_true)  # corr: the scene's rows
    assert after.mean_error(wrong) > max(0.9 * before.mean_error(wrong), 30)    # tens of px, hardly moved
    assert after.mean_error(true) < 0.5 * before.mean_error(true)


def test_03_6_lm_stops_early_and_ends_below_adam(panel03):
    adam, lm = panel03(iterations=500), panel03(iterations=500, solver="lm")
    assert lm["steps"] < 100 <= adam["steps"]
    # Adam / LM at seed 0 (benchmarks/claims.py, 2 torch threads): RRE 2.45, focal error 2.88, e_rep 1.0014 —
    # "just below": LM sits at the minimum that Adam's 500 steps approach
    assert lm["rre_ba"] < adam["rre_ba"] / 2 and lm["focal_error_ba"] < adam["focal_error_ba"] / 2
    assert lm["e_rep_final"] < adam["e_rep_final"]


def test_03_5_bundle_adjustment_does_not_repair_the_identity_start(panel03):
    assert panel03(init="identity", iterations=500)["rre_ba"] > 20


# ----------------------------------------------------------------------------- notebook 05


def mso_start(scene):
    """Notebook 05 §1: GVP, GA on the kept views and verified matches, the kept communities' aligned views.

    Returns ``(gvp_result, corr, alignment, groups)``.
    """
    import gmsfm_lite as gm
    from gmsfm_lite.gvp import gvp

    result = gvp(scene)
    corr = result.correspondences(scene)
    ga = gm.global_alignment(scene, corr)
    return result, corr, ga, [[v for v in c if ga.aligned[v]] for c in result.kept_communities()]


@pytest.fixture(scope="module")
def mso05():
    """notebook 05's start on orbit-outliers (GVP, GA on the kept views, the kept communities) and its
    MSO panel, memoised by knobs; ``compare=False`` unless asked (single-stage BA depends on i_max only)."""
    import gmsfm_lite as gm

    scene = gm.load_saved_scene("orbit-outliers")
    result, corr, ga, groups = mso_start(scene)
    panel = memoised(lambda groups=None, compare=False, **knobs: gw.mso_panel(
        scene, corr, ga, groups if groups is not None else panel.groups, result.graph, compare=compare, **knobs))
    panel.scene, panel.result, panel.corr, panel.ga, panel.groups = scene, result, corr, ga, groups
    return panel


def test_05_1_a_strict_delta_fits_fewer_cycles_and_ends_worse(mso05):
    strict, paper, loose = (mso05(delta=d) for d in (0.001, 0.01, 0.05))
    assert strict["n_cycles"] < paper["n_cycles"] < loose["n_cycles"]
    for r in (strict, paper, loose):   # Neighbor stages get the most iterations at every delta
        assert r["neighbor_iterations"] > max(r["local_iterations"], r["global_iterations"])
    assert strict["mso_final"] > max(paper["mso_final"], loose["mso_final"])


def test_05_2_a_nervous_rule_runs_many_short_stages_a_patient_one_few(mso05):
    nervous, patient = mso05(k=2, l=4), mso05(k=10, l=20)
    assert nervous["n_runs"] > 3 * patient["n_runs"] and nervous["n_cycles"] > patient["n_cycles"]
    assert patient["mso_final"] > nervous["mso_final"]


#: MSO's gap to single-stage BA (final e_rep, px), i_max 300 against 500: level below this, while 100 -> 300
#: closes more than this. benchmarks/claims.py, 05_3, seeds 0-4 on the second machine (2026-12-23): 100 -> 300
#: 0.159, 0.171, 0.124, 0.133, 0.200 px; 300 -> 500 0.009, 0.008, 0.052, 0.048, 0.049 px, and 0.032 px at seed 0
#: on the first machine: the machine moves that step by 0.02 px at the notebook's seed, as much as the step.
TIE_05_3 = 0.08


def test_05_3_a_bigger_budget_buys_cycles_and_closes_the_gap(mso05):
    runs = [mso05(i_max=i, compare=True) for i in (100, 300, 500)]
    gaps = [r["mso_final"] - r["single_final"] for r in runs]
    assert gaps[0] - gaps[1] > TIE_05_3 > abs(gaps[1] - gaps[2])         # most of it closes by 300, then level
    assert gaps[2] > 0                                                     # never closed
    # seeds 0-4 (claims.py): holds on 2 of 5 seeds, not every one; tested: the notebook's scene, seed 0, where it holds
    assert runs[0]["n_cycles"] < runs[1]["n_cycles"] < runs[2]["n_cycles"]
    assert runs[0]["neighbor_iterations"] == 0                          # 100: no room for a Neighbor stage


def test_05_4_on_a_noisier_scene_e_rep_and_rre_disagree_on_who_wins():
    import gmsfm_lite as gm

    scene, _ = gm.synthesize(gm.preset("orbit-outliers", pixel_noise=2.0), seed=0)
    result, corr, ga, groups = mso_start(scene)
    r = gw.mso_panel(scene, corr, ga, groups, result.graph, i_max=500)
    # seeds 0-4 (claims.py): RRE margin min/median/max -0.010 / 0.017 / 0.26, a tie; tested: seed 0, margin 0.26
    assert r["mso_final"] > r["single_final"] and r["rre_mso"] < r["rre_single"]


#: Random groups against the communities, final e_rep (px): a tie below this. benchmarks/claims.py, 05_5,
#: |Random - communities| over seeds 0-4 on two machines of the project's kind (1 thread; 2 threads gives the
#: same): 0.0009, 0.042, 0.024, 0.070, 0.058 px on one (issue 25's), 0.027, 0.029, 0.040, 0.085, 0.031 px on
#: the other (2026-12-23): even at seed 0 the machine moves it by 0.03 px. The bound sits above that whole
#: spread, and below what the strict delta costs (0.20-0.41 px on seeds 0-4, both machines).
TIE_05_5 = 0.1


def test_05_5_random_groups_end_level_with_the_communities_far_below_a_strict_delta_cost(mso05):
    from gmsfm_lite.gvp import random_groups

    views = np.array(sorted(v for g in mso05.groups for v in g))
    groups = random_groups([len(g) for g in mso05.groups], views, mso05.scene.pair_index,
                           mso05.corr.pair_weights(mso05.scene.n_pairs), seed=0)
    communities, random, strict = mso05(), mso05(groups=tuple(map(tuple, groups))), mso05(delta=0.001)
    assert sorted(map(sorted, groups)) != sorted(map(sorted, mso05.groups))  # two groupings, not one run twice
    tie = abs(random["mso_final"] - communities["mso_final"])
    # seeds 0-4 (claims.py, two machines): tie margin min 0.015, seed 0 0.073-0.099; strict cost margin min 0.10
    assert tie < TIE_05_5 < strict["mso_final"] - communities["mso_final"]


def test_05_6_without_the_cap_neighbor_holds_every_cross_group_match(mso05):
    import gmsfm_lite as gm
    from gmsfm_lite.mso import MSOConfig, plan_stages

    scene, ga, corr, groups = mso05.scene, mso05.ga, mso05.corr, mso05.groups
    views = np.flatnonzero(ga.aligned)
    adjuster = gm.BundleAdjuster(scene, corr, *gm.start_from_alignment(scene, ga), views)
    group_of = np.full(scene.n_views, -1)
    for g, members in enumerate(groups):
        group_of[members] = g
    cross = group_of[adjuster.corr.view_a] != group_of[adjuster.corr.view_b]

    def held(config):
        plan = plan_stages(groups, mso05.result.graph, ga.anchor, len(views), config)
        return [int(cross[sub.rows(adjuster)].sum()) for sub in plan["neighbor"]]

    # exact, from GVP's communities and the plan alone (no optimiser): seeds 0-1 hold, 2-4 have 4-5 communities,
    # not all neighbours. The item's second half (rises without the cap) is taught as seed- and machine-dependent:
    # switching Eq. 1's Adam to the package's own changed the rounding and turned 0 of 15 rising runs into 5
    assert len(groups) == 3 and held(MSOConfig(neighbor_fraction=1.0)) == [cross.sum()] * 3
    assert min(held(MSOConfig())) < cross.sum()   # with the cap, a sampled sub-problem leaves some out


# ----------------------------------------------------------------------------- notebook 06


@pytest.fixture(scope="module")
def runs06():
    """notebook 06 section 1: both methods on orbit-small-outliers, and the pair errors of both protocols."""
    import gmsfm_lite as gm
    from gmsfm_lite.mso import MSOConfig

    scene = gm.load_saved_scene("orbit-small-outliers")
    config = gm.PipelineConfig(mso=MSOConfig(record_global_error=False))
    runs = {m: gm.run(scene, m, config) for m in ("mast3r-sfm", "g-mast3r-sfm")}
    return scene, config, runs, gm.metrics.protocol_errors({m: r.reconstruction for m, r in runs.items()}, scene)


def test_06_1_a_loose_threshold_rewards_roughly_right_poses(runs06):
    *_, errors = runs06
    auc = {d: gw.auc_panel(errors, threshold=d) for d in (1, 5, 30)}
    # seeds 0-4 (claims.py): holds on 3 of 5 seeds, not every one; tested: the notebook's scene, seed 0, where it holds
    assert auc[1]["auc mast3r-sfm"] == 0 and auc[30]["auc mast3r-sfm"] > 10 * auc[5]["auc mast3r-sfm"] > 0
    ceiling = 100 * np.isfinite(errors["paper"]["g-mast3r-sfm"]).mean()
    assert auc[1]["auc g-mast3r-sfm"] < auc[30]["auc g-mast3r-sfm"] <= ceiling


def test_06_2_the_staircase_overstates_the_area_most_at_small_delta(runs06):
    e = runs06[3]["paper"]["g-mast3r-sfm"]

    def gap(delta):  # staircase at whole degrees minus the exact area, in AUC points
        stair = 100 * np.mean([(e < k).mean() for k in range(1, delta + 1)])
        exact = 100 * np.mean([(e < x).mean() for x in np.linspace(0, delta, 4001)])
        return stair - exact

    assert gap(1) > 3 * gap(5) > 0 and gap(1) <= 100 and gap(5) <= 100 / 5


#: Ours against Random with GVP, mean RTE (degrees) over seeds 0-1 and 0-2: a tie below this (twice the
#: largest gap measured). benchmarks/claims.py, 06_3 (Random - Ours): RRE +0.049° / +0.039°, RTE -0.048° /
#: -0.031° on 1 torch thread, the same to every digit on 2; issue 25's machine: RRE +0.049°, RTE -0.048°
#: (seeds 0-2); seeds 1-2 / 1-3: RRE +0.037° / +0.070°, RTE -0.042° / -0.10°. The machine the item was
#: written on had Random's RTE lower: that sign is the machine's (the item once taught it). Seeds 0-4: both a tie.
TIE_06_3 = 0.1


def test_06_3_a_third_seed_keeps_the_rre_order_and_leaves_the_rte_level_within_noise(runs06):
    from gmsfm_lite import ablation

    scene, config, runs, _ = runs06
    methods = ("g-mast3r-sfm", "g-mast3r-sfm-random")
    suite = [("orbit-small-outliers", s) for s in (0, 1, 2)]
    scene_runs = ablation.run_ablation(suite, config, progress=False, methods=methods,
                                       done={suite[0]: {"g-mast3r-sfm": runs["g-mast3r-sfm"]}})
    for n in (1, 2, 3):   # the notebook's suite (seed 0), with seed 1, and with seed 2
        t = ablation.summarise(scene_runs[:n])["paper_protocol"]
        ours, rand = t["g-mast3r-sfm"], t["g-mast3r-sfm-random"]
        # seeds 0-4 (claims.py): RRE margin min/median/max -0.017 / 0.049 / 0.077 (two seeds),
        # -0.0025 / 0.039 / 0.070 (three): a tie; tested: seeds 0, 0-1, 0-2, margins (two seeds) 0.049 / (three) 0.039; seed 0 alone (the
        # notebook's suite since 2026-12-23): claims.py --only 06_3 gives its spread
        assert ours["rre_mean"] < rand["rre_mean"], n                 # Ours keeps the lower RRE
        # seeds 0-4 (claims.py): RTE margin min/median/max -0.010 / 0.052 / 0.099 (two seeds),
        # -0.0015 / 0.027 / 0.071 (three): a tie; tested: seeds 0, 0-1, 0-2, margins (two seeds) 0.052 / (three) 0.069
        assert abs(ours["rte_mean"] - rand["rte_mean"]) < TIE_06_3, n  # the RTE: level within noise


def test_06_4_on_the_courtyard_gvp_is_again_the_big_effect(runs06):
    from gmsfm_lite import ablation

    r = ablation.run_scene("courtyard-outliers", 0, runs06[1], methods=("mast3r-sfm+mso", "g-mast3r-sfm"))
    without, with_gvp = r.metrics["mast3r-sfm+mso"]["paper"], r.metrics["g-mast3r-sfm"]["paper"]
    assert without["rre_mean"] > 10 and with_gvp["rre_mean"] < without["rre_mean"] / 10
    assert with_gvp["rte_mean"] < without["rte_mean"] / 10


def test_06_5_each_protocol_can_be_gamed_its_own_way(runs06):
    scene, _, runs, _ = runs06
    base, ours = runs["mast3r-sfm"].metrics, runs["g-mast3r-sfm"].metrics
    # seeds 0-4 (claims.py): holds on 2 of 5 seeds, not every one; tested: the notebook's scene, seed 0, where it holds
    assert base["paper"]["sfm_rate"] == 100 and base["paper"]["auc5"] < 5   # registering everything: full SfM rate
    assert ours["paper"]["sfm_rate"] < 100 == ours["scene_views"]["sfm_rate"]  # pruning costs only the paper's
    assert ours["scene_views"]["auc5"] > ours["paper"]["auc5"]


# ----------------------------------------------------------------------------- notebook 07 (real images)

SIDE07 = 480  # notebook 07's working size
GVP_THRESHOLD = 1000.0  # the paper's edge threshold


@pytest.fixture(scope="module")
def real07(shared_data):
    from gmsfm_lite import datasets

    temple_all = datasets.load_dataset(shared_data / "middlebury" / "templeRing", max_side=SIDE07)
    lund = datasets.load_dataset(shared_data / "colmap" / "lund_door", max_side=SIDE07)
    return temple_all, lund


def _gvp_on(images, **config):
    from gmsfm_lite.frontends.classical import ClassicalConfig, run_classical
    from gmsfm_lite.gvp import gvp

    front = run_classical(images, ClassicalConfig(max_side=SIDE07, **config), intrinsics="gt", progress=False)
    return front.scene, gvp(front.scene)


def test_07_1_the_guess_is_half_of_templering_and_close_on_lund_door_from_exif(real07):
    import gmsfm_lite as gm
    from gmsfm_lite.frontends.classical import ClassicalConfig, run_classical

    temple_all, lund = real07
    ratio = {}
    for name, images in (("temple", temple_all.subset(range(12, 16))), ("lund", lund.subset(range(4)))):
        front = run_classical(images, ClassicalConfig(max_side=SIDE07), intrinsics="guess", progress=False)
        ratio[name] = gm.intrinsics_from_scene(front.scene)[:, 0, 0].mean() / images.gt_K[:, 0, 0].mean()
        ratio[name + " source"] = front.intrinsics_source
    assert 0.45 < ratio["temple"] < 0.55 and "EXIF" not in ratio["temple source"]
    assert 0.9 < ratio["lund"] < 1.1 and "EXIF" in ratio["lund source"]


def test_07_2_another_slice_prunes_five_temple_views_with_the_door(real07):
    import gmsfm_lite as gm

    temple_all, lund = real07
    images = temple_all.subset(range(12)).with_foreign_views(lund, 3)
    scene, result = _gvp_on(images)
    sums = np.array([result.verification.inlier_conf[scene.pair_lookup()[(v, v + 1)]] for v in range(11)])
    weak = int(np.argmin(sums))                        # the ring's one weak link: templeR0005-templeR0006
    assert weak == 4 and sums[weak] < GVP_THRESHOLD / 10 < GVP_THRESHOLD < np.delete(sums, weak).min()
    # the five views are the shorter piece the weak link leaves (views 1-5 against 6-12), not a count
    # read off one run: GVP prunes that piece's community, with the door, and keeps the longer one
    shorter = set(range(weak + 1)) if weak + 1 < 12 - (weak + 1) else set(range(weak + 1, 12))
    assert shorter in [set(c) for c in result.communities]
    assert set(np.flatnonzero(result.pruned & ~images.gt_outlier)) == shorter
    assert gm.pruning_precision_recall(result.pruned, images.gt_outlier)[1] == 1.0


def test_07_3_the_keypoint_budget_hardly_moves_the_calibrated_sums(real07):
    temple_all, lund = real07
    images = temple_all.subset(range(12, 24)).with_foreign_views(lund, 3)
    sums, pruned = {}, {}
    for k in (2048, 512):
        scene, result = _gvp_on(images, max_keypoints=k)
        neighbours = [scene.pair_lookup()[(v, v + 1)] for v in range(11)]
        sums[k] = np.median(result.verification.inlier_conf[neighbours])
        pruned[k] = np.flatnonzero(result.pruned).tolist()
    assert abs(sums[512] / sums[2048] - 1) < 0.1                    # "hardly change"
    assert pruned[512] == pruned[2048] == np.flatnonzero(images.gt_outlier).tolist()


def test_07_4_six_door_views_form_one_community_and_are_all_pruned(real07):
    import gmsfm_lite as gm

    temple_all, lund = real07
    images = temple_all.subset(range(12, 24)).with_foreign_views(lund, 6)
    _, result = _gvp_on(images)
    door = set(np.flatnonzero(images.gt_outlier))
    assert any(set(c) == door for c in result.communities)
    assert gm.pruning_precision_recall(result.pruned, images.gt_outlier) == (1.0, 1.0)


def test_07_5_five_images_at_most_keeps_every_third():
    from gmsfm_lite import datasets

    kept = datasets.eth3d_subsample(12, 5)
    assert kept.tolist() == [0, 3, 6, 9] and len(datasets.eth3d_subsample(12, 6)) == 6
