"""Loop consistency (gmsfm_lite.loops) and GVP's loop check: an edge its loops contradict is named; drift
along a long loop and clean scenes break nothing."""

import numpy as np
import pytest

from gmsfm_lite.errors import ConfigError
from gmsfm_lite.geometry import rotation_angle_deg
from gmsfm_lite.gvp import GVPConfig, gvp, gvp_from_verification
from gmsfm_lite.pipeline import optimiser_inputs
from gmsfm_lite.loops import (capture_chain, edge_rotation_residuals, loop_consensus, robust_rotation_averaging,
                              tree_rotations)
from gmsfm_lite.report import gvp_report
from gmsfm_lite.synthetic import in_capture_order, preset, synthesize


def _rotation(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _ring(n, chords=(), noise_deg=0.0, seed=0):
    """Views round a ring (each to its next two) plus ``chords``; edge rotations from the truth, each turned
    by ``noise_deg`` about a random axis. Returns ``(R_true (N, 3, 3), pairs (E, 2), R_rel (E, 3, 3))``."""
    rng = np.random.default_rng(seed)
    R_true = np.stack([_rotation(rng.normal(size=3), rng.uniform(0, 180)) for _ in range(n)])
    pairs = sorted({tuple(sorted((i, (i + k) % n))) for i in range(n) for k in (1, 2)} | set(chords))
    pairs = np.array(pairs)
    R_rel = R_true[pairs[:, 1]] @ np.transpose(R_true[pairs[:, 0]], (0, 2, 1))
    if noise_deg:
        R_rel = np.stack([_rotation(rng.normal(size=3), noise_deg) @ R for R in R_rel])
    return R_true, pairs, R_rel


def test_exact_edges_chain_to_the_true_rotations_up_to_one_turn_of_the_whole():
    R_true, pairs, R_rel = _ring(10)
    R = tree_rotations(10, pairs, R_rel, np.linspace(1, 2, len(pairs)))
    assert edge_rotation_residuals(pairs, R_rel, R).max() < 1e-6
    offset = np.transpose(R_true, (0, 2, 1)) @ R  # R = R_true G for one G
    assert rotation_angle_deg(np.transpose(offset[0]) @ offset).max() < 1e-6


def test_an_edge_turned_half_round_breaks_its_loops_and_only_it():
    R_true, pairs, R_rel = _ring(16, chords=[(0, 8), (4, 12)], noise_deg=1.0)
    bad = 5
    R_rel[bad] = _rotation([0, 1, 0], 180) @ R_rel[bad]
    weights = np.full(len(pairs), 1500.0)
    weights[bad] = 3000.0  # the strongest edge of all: weight alone would keep it
    _, residual = loop_consensus(16, pairs, R_rel, weights)
    assert residual[bad] > 150
    assert np.delete(residual, bad).max() < 5


def test_drift_round_a_long_loop_is_spread_over_it_not_left_on_one_edge():
    R_true, pairs, R_rel = _ring(80, noise_deg=2.0, seed=3)
    weights = np.full(len(pairs), 1000.0)
    tree = tree_rotations(80, pairs, R_rel, weights * np.random.default_rng(0).uniform(0.05, 1, len(pairs)))
    on_tree = edge_rotation_residuals(pairs, R_rel, tree)
    averaged = edge_rotation_residuals(pairs, R_rel, robust_rotation_averaging(80, pairs, R_rel, weights, tree))
    assert on_tree.max() > 2 * averaged.max()   # the tree leaves the loop's drift on the edges that close it
    assert averaged.max() < 10
    _, residual = loop_consensus(80, pairs, R_rel, weights)
    assert residual.max() < 45   # nothing breaks


def test_a_tree_has_no_loop_to_break():
    R_true, pairs, R_rel = _ring(6)
    path = pairs[np.abs(pairs[:, 1] - pairs[:, 0]) == 1]  # 0-1-2-3-4-5
    R_rel = R_true[path[:, 1]] @ np.transpose(R_true[path[:, 0]], (0, 2, 1))
    R_rel[2] = _rotation([1, 0, 0], 170) @ R_rel[2]   # wrong, but nothing can tell
    _, residual = loop_consensus(6, path, R_rel, np.ones(len(path)))
    assert residual.max() < 1e-6


def test_each_connected_part_gets_its_own_consensus_and_a_view_on_no_edge_keeps_the_identity():
    R_a, pairs_a, rel_a = _ring(8, noise_deg=1.0, seed=1)
    R_b, pairs_b, rel_b = _ring(7, noise_deg=1.0, seed=2)
    rel_b[3] = _rotation([0, 0, 1], 120) @ rel_b[3]      # one wrong edge in the second part
    pairs = np.vstack([pairs_a, pairs_b + 8])             # views 0-7, 8-14; view 15 on no edge
    R, residual = loop_consensus(16, pairs, np.concatenate([rel_a, rel_b]), np.ones(len(pairs)))
    assert residual[len(pairs_a) + 3] > 100 and np.delete(residual, len(pairs_a) + 3).max() < 5
    np.testing.assert_allclose(R[15], np.eye(3))


def test_bad_edges_are_refused_by_name():
    R_true, pairs, R_rel = _ring(5)
    with pytest.raises(ConfigError, match="finite"):
        loop_consensus(5, pairs, np.where(np.arange(len(pairs))[:, None, None] == 0, np.nan, R_rel), np.ones(len(pairs)))
    with pytest.raises(ConfigError, match="finite"):
        loop_consensus(5, pairs, R_rel, np.zeros(len(pairs)))
    with pytest.raises(ConfigError, match="one 3x3 rotation"):
        loop_consensus(5, pairs, R_rel[:-1], np.ones(len(pairs)))


def test_the_consensus_is_the_same_for_the_same_seed():
    R_true, pairs, R_rel = _ring(20, chords=[(0, 10)], noise_deg=3.0)
    a = loop_consensus(20, pairs, R_rel, np.ones(len(pairs)), seed=4)
    b = loop_consensus(20, pairs, R_rel, np.ones(len(pairs)), seed=4)
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("kwargs", [{"tolerance_deg": 0.0}, {"tolerance_deg": 180.0}, {"tolerance_deg": np.nan},
                                    {"trees": 0}])
def test_bad_consensus_settings_are_refused(kwargs):
    R_true, pairs, R_rel = _ring(5)
    with pytest.raises(ConfigError):
        loop_consensus(5, pairs, R_rel, np.ones(len(pairs)), **kwargs)


@pytest.mark.parametrize("field, value", [("loop_tolerance_deg", 0.0), ("loop_tolerance_deg", 200.0),
                                          ("loop_trees", 0)])
def test_bad_loop_settings_of_gvp_are_refused_by_name(field, value):
    with pytest.raises(ConfigError, match=field):
        GVPConfig(**{field: value})


@pytest.fixture(scope="module")
def doppelganger():
    scene, truth = synthesize(preset("courtyard-doppelganger"), 0)
    return scene, truth, gvp(scene)


def test_the_doppelganger_walk_breaks_loops_and_the_breaking_edges_are_named(doppelganger):
    scene, truth, result = doppelganger
    broken = np.flatnonzero(result.loop_breaking)
    assert len(broken) >= 1 and result.edge_pairs[broken].all()   # edges of the graph, turned about half round
    assert (result.loop_residual_deg[broken] > 150).all()
    kept = result.edge_pairs & ~result.loop_breaking
    assert np.nanmax(result.loop_residual_deg[kept]) < 45
    assert np.isnan(result.loop_residual_deg[~result.edge_pairs]).all()
    assert result.loop_refuted is None   # GVP marks them; whether the run leaves them out, Eq. 1 decides (test_folds)
    assert np.isin(broken, optimiser_inputs(scene, result)[0].pair).all()
    assert not np.isin(broken, result.correspondences(scene, without_loop_breaking=True).pair).any()
    listed = gvp_report(result, np.asarray(scene.view_names), scene)["loop_breaking"]
    assert len(listed) == len(broken) and all(item["residual_deg"] > 150 for item in listed)


def test_the_walk_without_the_copy_and_a_scene_with_outliers_break_no_loop():
    for name, overrides in (("courtyard-doppelganger", {"repeated_facade": 0.0}), ("orbit-outliers", {})):
        scene, _ = synthesize(preset(name, **overrides), 0)
        result = gvp(scene)
        assert not result.loop_breaking.any()
        assert np.nanmax(result.loop_residual_deg) < 20


def test_the_loop_check_can_be_switched_off(doppelganger):
    scene, _, on = doppelganger
    off = gvp_from_verification(scene, on.verification, GVPConfig(loop_tolerance_deg=None))
    assert not off.loop_breaking.any() and np.isnan(off.loop_residual_deg).all()
    np.testing.assert_array_equal(off.edge_pairs, on.edge_pairs)   # the paper's graph either way


def _walk_with_a_copy(n=24, copy=range(8, 14), seen_at=range(16, 22)):
    """A walk whose views ``copy`` see only a copy of what ``seen_at`` see: each with the next two (true),
    the walk closed, and edges between each copy view and the two views it mimics that place the copy
    turned half round, all alike (doppelganger edges, stronger than the true ones). Returns ``(pairs, R_rel, weights, wrong (E,) bool)``."""
    R_true, pairs, R_rel = _ring(n, noise_deg=1.0, seed=2)
    wrong_pairs = [tuple(sorted((a, b))) for a, b in zip(copy, seen_at)]
    wrong_pairs += [tuple(sorted((a, b + 1))) for a, b in zip(copy, seen_at)]
    # the copy views placed as if the world were turned half round for them: R_a G, G the same for all
    turn = _rotation([0, 1, 0], 180)
    wrong_rel = np.stack([R_true[b] @ turn.T @ R_true[a].T for a, b in wrong_pairs])
    pairs = np.concatenate([pairs, np.array(wrong_pairs)])
    R_rel = np.concatenate([R_rel, wrong_rel])
    wrong = np.arange(len(pairs)) >= len(pairs) - len(wrong_pairs)
    return pairs, R_rel, np.where(wrong, 3000.0, 1500.0), wrong


def test_the_order_of_the_capture_is_seen_and_an_arbitrary_order_is_not():
    pairs, _, _, _ = _walk_with_a_copy()
    chain = capture_chain(24, pairs)
    assert chain.sum() == 23 and (np.abs(np.diff(pairs[chain], axis=1)) == 1).all()  # each view with the next
    shuffled = np.random.default_rng(0).permutation(24)[pairs]
    assert not capture_chain(24, shuffled).any()                                      # views in no order
    assert capture_chain(24, shuffled, mode="yes").sum() == (np.abs(np.diff(shuffled, axis=1)) == 1).sum()
    assert not capture_chain(24, pairs, mode="no").any()
    complete = np.array([(i, j) for i in range(6) for j in range(i + 1, 6)])
    assert not capture_chain(6, complete).any()       # every pair an edge: the order says nothing
    kept = np.delete(np.arange(24), [5])              # a view pruned: its two neighbours are successive
    assert capture_chain(24, np.array([(4, 6), (6, 7)] + [(i, i + 1) for i in range(7, 23)]), kept).sum() == 18
    with pytest.raises(ConfigError, match="capture order"):
        capture_chain(24, pairs, mode="sometimes")
    with pytest.raises(ConfigError, match="capture_order"):
        GVPConfig(capture_order="sometimes")


def test_in_an_ordered_capture_the_walk_outvotes_the_edges_of_a_copy():
    # six views see only a copy; their twelve wrong edges outweigh the true ones that hold them
    pairs, R_rel, weights, wrong = _walk_with_a_copy()
    _, blind = loop_consensus(24, pairs, R_rel, weights)
    assert (blind[wrong] < 45).all()                                   # without the order, the copy wins
    _, ordered = loop_consensus(24, pairs, R_rel, weights, chain=capture_chain(24, pairs))
    assert (ordered[wrong] > 150).all() and ordered[~wrong].max() < 10  # with it, the copy's edges break
    with pytest.raises(ConfigError, match="chain"):
        loop_consensus(24, pairs, R_rel, weights, chain=np.ones(3, bool))


def test_the_doppelganger_walk_taken_in_order_breaks_the_copys_edges_and_only_them():
    scene, truth = synthesize(preset("courtyard-doppelganger"), 0)
    ordered, ordered_truth = in_capture_order(scene, truth)        # the views in the order they were taken
    result = gvp(ordered)
    assert result.capture_chain.sum() >= 0.9 * (scene.n_views - 1)
    assert not gvp(scene).capture_chain.any()                      # the emulator's shuffled order: none
    shares = ordered_truth.covisible_per_pair
    broken = result.loop_breaking
    assert broken.sum() >= 5 and (shares[broken] == 0).all()      # the copy's edges, no true one
    assert (result.edge_pairs & (shares == 0) & ~broken).sum() <= 2   # and nearly all of them
    report = gvp_report(result, np.asarray(ordered.view_names), ordered)
    assert report["capture_chain_edges"] == result.capture_chain.sum() and report["config"]["capture_order"] == "auto"
