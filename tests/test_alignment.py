"""Global alignment (Eq. 1)."""

import numpy as np
import pytest

from gmsfm_lite.alignment import AlignmentConfig, global_alignment
from gmsfm_lite.correspondences import Correspondences
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.metrics import pose_metrics
from gmsfm_lite.synthetic import make_scene


@pytest.fixture(scope="module")
def noisefree():
    scene = make_scene("orbit-noisefree", seed=1)
    return scene, Correspondences.from_scene(scene)


def test_spanning_tree_start_is_exact_without_noise(noisefree):
    scene, corr = noisefree
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=0))
    m = pose_metrics(ga.cam_from_world, scene.gt_cam_from_world, ga.aligned)
    assert ga.aligned.all() and m.rre_mean < 0.02 and m.rte_mean < 0.05
    # the anchor fixes the gauge: identity pose
    assert np.allclose(ga.world_from_cam[ga.anchor], np.eye(4))


def test_aligned_pointmaps_agree_in_the_world(noisefree):
    scene, corr = noisefree
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=50))
    X = ga.world_points(scene)
    d = np.linalg.norm(X[corr.kp_a] - X[corr.kp_b], axis=1)
    assert np.median(d) < 1e-3 * np.median(np.linalg.norm(X - X.mean(0), axis=1))


def test_optimisation_lowers_eq1():
    scene = make_scene("orbit-small", seed=0)
    corr = Correspondences.from_scene(scene)
    tree = global_alignment(scene, corr, AlignmentConfig(iterations=200))
    assert tree.loss_history[-1] < tree.loss_history[0]
    m = pose_metrics(tree.cam_from_world, scene.gt_cam_from_world, tree.aligned)
    assert m.rre_mean < 2.0
    # from the identity start Adam has to do all the work: the loss must fall a lot
    ident = global_alignment(scene, corr, AlignmentConfig(init="identity", iterations=200))
    assert ident.loss_history[-1] < 0.5 * ident.loss_history[0]


def test_identity_start_is_offered_and_differs(noisefree):
    scene, corr = noisefree
    ga = global_alignment(scene, corr, AlignmentConfig(init="identity", iterations=30))
    assert np.allclose(ga.init_world_from_cam[ga.aligned], np.eye(4))
    assert AlignmentConfig(init="identity").learning_rate == 0.07
    with pytest.raises(ConfigError, match="init"):
        AlignmentConfig(init="random")


def test_same_input_same_result():
    scene = make_scene("orbit-small", seed=2)
    corr = Correspondences.from_scene(scene)
    a = global_alignment(scene, corr, AlignmentConfig(iterations=40))
    b = global_alignment(scene, corr, AlignmentConfig(iterations=40))
    np.testing.assert_array_equal(a.world_from_cam, b.world_from_cam)
    assert a.loss_history == b.loss_history


def test_views_without_matches_are_not_aligned():
    scene = make_scene("orbit-small", seed=0)
    keep = scene.pair_index.min(1) > 0  # drop every pair of view 0
    corr = Correspondences.from_scene(scene, pair_mask=keep)
    ga = global_alignment(scene, corr, AlignmentConfig(iterations=5))
    assert not ga.aligned[0] and ga.aligned[1:].all()
    assert np.isnan(ga.world_from_cam[0]).all()
