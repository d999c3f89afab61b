"""The MASt3R emulator: determinism, saved scenes, calibration and each failure mode."""

import json

import numpy as np
import pytest

from gmsfm_lite.errors import ConfigError
from gmsfm_lite.geometry import transform_points
from gmsfm_lite.scene import read_scene
from gmsfm_lite.synthetic import (
    PRESETS, SAVED_SCENES, SynthConfig, in_capture_order, preset, saved_scene_dir, synthesize,
)


def test_same_seed_same_scene_other_seed_other_scene():
    a, _ = synthesize(preset("orbit-small"), seed=5)
    b, _ = synthesize(preset("orbit-small"), seed=5)
    c, _ = synthesize(preset("orbit-small"), seed=6)
    for key, value in a.to_arrays().items():
        np.testing.assert_array_equal(value, b.to_arrays()[key], err_msg=key)
    assert a.n_keypoints != c.n_keypoints or not np.array_equal(a.kp_xy, c.kp_xy)


@pytest.mark.parametrize("name,seed", SAVED_SCENES)
def test_saved_scenes_are_what_the_manifest_regenerates(name, seed):
    folder = saved_scene_dir()
    assert folder is not None, "data/synthetic is missing from the checkout"
    manifest = {e["file"]: e for e in json.loads((folder / "manifest.json").read_text())["scenes"]}
    entry = manifest[f"{name}.npz"]
    assert entry["preset"] == name and entry["seed"] == seed
    saved = read_scene(folder / entry["file"])
    fresh, _ = synthesize(preset(name), seed)
    for key, value in fresh.to_arrays().items():
        other = saved.to_arrays()[key]
        if value.dtype.kind == "f":
            np.testing.assert_allclose(other, value, rtol=0, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(other, value, err_msg=key)


@pytest.mark.parametrize("layout", ["orbit", "courtyard"])
@pytest.mark.parametrize("n", [6, 30])
def test_layouts_and_view_counts(layout, n):
    scene, _ = synthesize(SynthConfig(layout=layout, n_views=n, keypoints_per_view=300), seed=1)
    assert scene.n_views == n
    assert scene.gt_outlier is not None and not scene.gt_outlier.any()


def test_config_is_checked():
    with pytest.raises(ConfigError, match="n_views"):
        SynthConfig(n_views=5)
    with pytest.raises(ConfigError, match="layout"):
        SynthConfig(layout="moon")
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("nope")


def test_noise_free_pointmaps_are_the_true_camera_points_up_to_scale():
    scene, truth = synthesize(preset("orbit-noisefree"), seed=2)
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        X = scene.kp_pts3d[rows] / truth.pointmap_scale[v]
        uv = X @ scene.gt_K[v].T
        np.testing.assert_allclose(uv[:, :2] / uv[:, 2:], scene.kp_xy[rows], atol=1e-6)
    assert truth.match_is_true.all()


def test_true_matches_are_the_same_world_point():
    scene, truth = synthesize(preset("orbit-noisefree"), seed=2)
    world = np.empty((scene.n_keypoints, 3))
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        world[rows] = transform_points(np.linalg.inv(scene.gt_cam_from_world[v]),
                                       scene.kp_pts3d[rows] / truth.pointmap_scale[v])
    a, b = scene.match_kp.T
    np.testing.assert_allclose(world[a], world[b], atol=1e-6)


def test_density_makes_the_threshold_of_1000_meaningful():
    scene, truth = synthesize(preset("orbit-clean"), seed=0)
    sums = scene.confidence_per_pair()
    strong = truth.true_matches_per_pair >= 500
    weak = truth.true_matches_per_pair < 100
    assert 300 <= np.median(scene.matches_per_pair()[strong]) <= 3000
    assert np.median(sums[strong]) > 1000 > np.median(sums[weak])
    assert (scene.kp_conf >= 1).all() and (scene.match_conf > 0).all()


def test_failure_a_nonoverlapping_pairs_get_coherent_matches():
    off, _ = synthesize(preset("orbit-clean"), seed=0)
    on, truth = synthesize(preset("orbit-clean", nonoverlap_matches=True), seed=0)
    assert on.n_matches > off.n_matches
    hall = truth.match_is_hallucinated
    assert hall.sum() > 0.1 * on.n_matches
    # hallucinated matches come in patches: neighbours in view i map to neighbours in view j
    pair_of = on.match_pair()
    p = np.bincount(pair_of[hall]).argmax()
    rows = np.flatnonzero((pair_of == p) & hall)
    xa, xb = on.kp_xy[on.match_kp[rows, 0]], on.kp_xy[on.match_kp[rows, 1]]
    da = np.linalg.norm(xa[:, None] - xa[None], axis=-1)
    db = np.linalg.norm(xb[:, None] - xb[None], axis=-1)
    close = (da < 20) & (da > 0)
    assert np.median(db[close]) < 40, "hallucinated matches should be locally coherent, not uniform noise"


def test_failure_b_outlier_views_overlap_each_other_not_the_scene():
    scene, truth = synthesize(preset("orbit-outliers"), seed=0)
    o = scene.gt_outlier
    assert o.sum() == 3 and scene.n_views == 23
    i, j = scene.pair_index.T
    sums = scene.confidence_per_pair()
    assert (sums[o[i] & o[j]] > 1000).all()
    assert (truth.true_matches_per_pair[o[i] != o[j]] < 30).all()
    assert np.median(sums[o[i] != o[j]]) < 300
    assert np.isfinite(scene.gt_cam_from_world[o]).all()


def test_failure_c_noisy_views_have_worse_pointmaps():
    scene, truth = synthesize(preset("orbit-clean", n_noisy_views=3), seed=0)
    assert truth.noisy_view.sum() == 3
    rel_err = np.empty(scene.n_views)
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        z = scene.kp_pts3d[rows, 2] / truth.pointmap_scale[v]
        rel_err[v] = np.median(np.abs(z / truth.kp_true_depth[rows] - 1))
    assert rel_err[truth.noisy_view].min() > 2 * rel_err[~truth.noisy_view].max()


def test_failure_d_doppelgangers_match_a_feature_to_its_copy_and_pass_verification():
    import dataclasses

    from gmsfm_lite.gvp import GVPConfig, verify_pairs

    exact = dataclasses.replace(preset("courtyard-doppelganger").noise_free(), repeated_facade=0.5)
    scene, truth = synthesize(exact, seed=0)
    dop = truth.match_is_doppelganger
    assert dop.sum() > 1000 and not (dop & (truth.match_is_true | truth.match_is_hallucinated)).any()
    world = np.empty((scene.n_keypoints, 3))
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        world[rows] = transform_points(np.linalg.inv(scene.gt_cam_from_world[v]),
                                       scene.kp_pts3d[rows] / truth.pointmap_scale[v])
    a, b = scene.match_kp[dop].T
    # the copy transform, half a turn round the courtyard's vertical axis, is its own inverse: either way round
    np.testing.assert_allclose(world[b], world[a] * [-1, -1, 1], atol=1e-6)
    assert np.abs(world[b] - world[a]).max(1).min() > 1.0, "a feature and its copy are metres apart"
    # pairs joined only by doppelgangers see nothing in common, yet pass verification as graph edges
    pair_of = scene.match_pair()
    n_dop = np.bincount(pair_of, dop, scene.n_pairs)
    only = (n_dop > 0) & (truth.covisible_per_pair == 0)
    verification = verify_pairs(scene)
    assert (verification.inlier_conf[only] > GVPConfig().conf_threshold).sum() >= 5
    with pytest.raises(ConfigError, match="courtyard"):
        SynthConfig(repeated_facade=0.5)
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        SynthConfig(layout="courtyard", repeated_facade=1.5)


def test_the_truth_follows_the_scene_into_a_subset_and_into_capture_order():
    scene, truth = synthesize(preset("courtyard-doppelganger"), seed=1)
    views = np.array([9, 3, 14, 0, 7, 21, 5])            # reordered: some pairs' views swap
    sub, sub_truth = scene.subset(views), truth.subset(scene, views)
    old_pair = scene.pair_lookup()
    for p, (a, b) in enumerate(sub.pair_index):
        q = old_pair[tuple(sorted((views[a], views[b])))]
        assert sub_truth.true_matches_per_pair[p] == truth.true_matches_per_pair[q]
        assert sub_truth.covisible_per_pair[p] == sub_truth.view_covisible[a, b] \
            == truth.view_covisible[views[a], views[b]]
        # the same matches, flags and all, whichever way round the pair's views now come
        old_rows, new_rows = scene.match_rows(q), sub.match_rows(p)
        old_xy = scene.kp_xy[scene.match_kp[old_rows]]
        new_xy = sub.kp_xy[sub.match_kp[new_rows]]
        np.testing.assert_array_equal(new_xy, old_xy if views[a] < views[b] else old_xy[:, ::-1])
        np.testing.assert_array_equal(sub_truth.match_is_doppelganger[new_rows], truth.match_is_doppelganger[old_rows])
        np.testing.assert_array_equal(sub_truth.match_is_true[new_rows], truth.match_is_true[old_rows])
    np.testing.assert_array_equal(sub_truth.pointmap_scale, truth.pointmap_scale[views])
    np.testing.assert_array_equal(sub_truth.kp_true_depth[sub.keypoint_rows(2)],
                                  truth.kp_true_depth[scene.keypoint_rows(14)])
    # the kept views in the order they were taken, as indices of the subset
    taken = [v for v in truth.capture_order if v in views]
    assert [views[i] for i in sub_truth.capture_order] == taken
    walk, walk_truth = in_capture_order(scene, truth)
    np.testing.assert_array_equal(walk.view_names, scene.view_names[truth.capture_order])
    np.testing.assert_array_equal(walk_truth.capture_order, np.arange(scene.n_views))
    assert walk_truth.match_is_doppelganger.sum() == truth.match_is_doppelganger.sum()
    with pytest.raises(ConfigError, match="not of that scene: views 7 against 32"):
        sub_truth.subset(scene, [0, 1])


def test_every_preset_builds():
    for name in PRESETS:
        cfg = preset(name, n_views=6, keypoints_per_view=100)
        scene, _ = synthesize(cfg, seed=0)
        assert scene.n_views == 6 + cfg.n_outlier_views
