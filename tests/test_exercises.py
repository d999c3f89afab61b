"""The notebooks' "Try this" items: each states what a student should see; each test here makes
the change the item describes through the library and asserts that observation.

One test per item, named after its notebook and number (``test_01_3_...`` is notebook 01, item 3).
An item whose claim stops holding fails here, and is to be rewritten, not deleted.
"""

from __future__ import annotations

import numpy as np
import pytest

from gmsfm_lite import widgets as gw


# ----------------------------------------------------------------------------- notebook 01


@pytest.fixture(scope="module")
def panel01():
    """notebook 01's panel at its defaults, and a memo of the other knob settings the items use."""
    memo: dict = {}

    def at(**knobs):
        key = tuple(sorted(knobs.items()))
        if key not in memo:
            memo[key] = gw.failure_modes_panel(**knobs)
        return memo[key]

    return at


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
    memo: dict = {}

    def at(**knobs):
        key = tuple(sorted(knobs.items()))
        if key not in memo:
            memo[key] = gw.gvp_panel(scene, verification, **knobs)
        return memo[key]

    return at


def test_04_1_the_sky_trio_is_pruned_at_every_threshold_the_ring_only_at_high_ones(panel04):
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
    assert paper["max_scene_score"] < high["max_scene_score"] < 1.5


def test_04_3_repulsion_moves_the_picture_not_the_verdict(panel04):
    for k in (0.1, 0.8, 2.0):
        edge = panel04(spring_k=k)
        assert edge["min_planted_score"] > 1.5 > edge["max_scene_score"]
        assert panel04(spring_k=k, score_scale="diagonal")["n_pruned_views"] == 0


def test_04_5_seeds_never_cross_the_margin(panel04):
    runs = [panel04(seed=s) for s in range(10)]
    assert min(r["min_planted_score"] for r in runs) > 3 * max(r["max_scene_score"] for r in runs)
    assert len({round(r["min_planted_score"], 3) for r in runs}) > 1  # the scores do move
