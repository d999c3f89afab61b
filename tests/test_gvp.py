"""GVP: verification, scene graph, Louvain, layout, Eq. 3, pruning rules, Random groups."""

import json

import networkx as nx
import numpy as np
import pytest

from gmsfm_lite.cli import main
from gmsfm_lite.errors import ConfigError, GmsfmWarning, ReconstructionError
from gmsfm_lite.gvp import (
    GVPConfig, communities_of, fallback_threshold, gvp, layout_scale, prune, random_groups, scene_graph, separation_scores,
    spring_positions, verify_pair, verify_pairs,
)
from gmsfm_lite.pointmaps import intrinsics_from_scene
from gmsfm_lite.synthetic import preset, synthesize


# ---- Eq. 3 on a hand-made layout


def test_eq3_hand_computed():
    # two communities on a line: A = {0, 1} at x = 0, 1; B = {2, 3, 4} at x = 5, 6, 7
    pos = np.array([[0.0, 0], [1, 0], [5, 0], [6, 0], [7, 0]])
    comms = [[0, 1], [2, 3, 4]]
    s = separation_scores(pos, comms, scale=2.0)
    # gap 4 (node 1 to node 2); 4 / 2 / ln(3) and 4 / 2 / ln(4)
    assert s == pytest.approx([4 / 2 / np.log(3), 4 / 2 / np.log(4)])


def test_eq3_single_community_scores_zero_and_scale_choices():
    g = nx.path_graph(3)
    nx.set_edge_attributes(g, 1.0, "weight")
    pos = np.array([[0.0, 0], [1, 0], [3, 0]])
    assert separation_scores(pos, [[0, 1, 2]], 1.0).tolist() == [0.0]
    assert layout_scale(g, pos, "edge") == pytest.approx(1.5)  # median of 1 and 2
    assert layout_scale(g, pos, "diagonal") == pytest.approx(3.0)
    with pytest.raises(ConfigError):
        layout_scale(g, pos, "area")


def test_literal_eq3_can_never_exceed_1_44():
    """With Scale = diagonal every ratio is <= 1, so s <= 1/ln 2 < 1.5 (docs/gvp.md)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        pos = rng.uniform(-1, 1, (12, 2))
        comms = [list(range(0, 3)), list(range(3, 12))]
        diag = np.linalg.norm(pos.max(0) - pos.min(0))
        assert separation_scores(pos, comms, diag).max() <= 1 / np.log(2) + 1e-12


def test_pruning_never_removes_everything():
    g = nx.Graph()
    g.add_weighted_edges_from([(0, 1, 5.0), (2, 3, 9.0), (3, 4, 9.0)])
    comms = [[0, 1], [2, 3, 4]]
    assert prune(g, comms, np.array([2.0, 3.0]), 1.5) == [0]  # the larger one stays
    assert prune(g, comms, np.array([2.0, 1.0]), 1.5) == [0]
    assert prune(g, comms, np.array([1.0, 1.0]), 1.5) == []


def test_graph_louvain_layout_are_deterministic_and_keep_isolated_views():
    weights = np.array([3000.0, 2500, 2000, 900, 4000])
    pairs = np.array([[0, 1], [1, 2], [0, 2], [2, 3], [4, 5]])
    g = scene_graph(7, pairs, weights, 1000)
    assert g.number_of_nodes() == 7 and g.number_of_edges() == 4 and not g.has_edge(2, 3)
    c1, c2 = communities_of(g, 1.0, 3), communities_of(g, 1.0, 3)
    assert c1 == c2 and [6] in c1 and [3] in c1  # isolated views are singleton communities
    np.testing.assert_array_equal(spring_positions(g, 0.8, 3), spring_positions(g, 0.8, 3))


# ---- verification


@pytest.fixture(scope="module")
def outlier_scene():
    return synthesize(preset("orbit-small-outliers"), seed=0)


def test_verification_stages_are_nested_and_keep_true_matches(outlier_scene):
    scene, truth = outlier_scene
    focals = intrinsics_from_scene(scene)
    best = int(np.argmax(truth.true_matches_per_pair))
    check = verify_pair(scene, best, focals)
    assert (check.inlier <= check.in_image).all() and (check.in_image <= check.cheirality).all()
    assert (check.cheirality <= check.ransac).all()
    rows = scene.match_rows(best)
    true = truth.match_is_true[rows]
    assert check.inlier[true].mean() > 0.85
    assert check.inlier[~true].mean() < 0.3


def test_transfer_check_is_what_rejects_hallucinations():
    """RANSAC + in-image alone let coherent hallucinated matches through; the pointmap transfer
    removes most of what is left, and no pair without overlap reaches the edge threshold."""
    scene, truth = synthesize(preset("orbit-outliers"), seed=0)
    focals = intrinsics_from_scene(scene)
    loose = GVPConfig(transfer_threshold=None)
    kept_loose = kept = n = 0
    best_sum = 0.0
    for p in np.flatnonzero(truth.true_matches_per_pair < 5):
        rows = scene.match_rows(p)
        hall = truth.match_is_hallucinated[rows]
        check = verify_pair(scene, p, focals)
        kept_loose += verify_pair(scene, p, focals, loose).inlier[hall].sum()
        kept += check.inlier[hall].sum()
        n += hall.sum()
        best_sum = max(best_sum, scene.match_conf[rows][check.inlier].sum())
    # measured on this scene: RANSAC keeps 53 %, + in-image 43 %, + transfer 28 %; best pair sum 456
    assert kept < 0.7 * kept_loose and kept < 0.35 * n
    assert best_sum < 1000


def test_gvp_prunes_the_planted_views_and_only_them(outlier_scene):
    scene, _ = outlier_scene
    r = gvp(scene)
    np.testing.assert_array_equal(r.pruned, scene.gt_outlier)
    assert (r.scores[r.pruned_communities] > 1.5).all()
    kept_scores = np.delete(r.scores, r.pruned_communities)
    assert (kept_scores <= 1.5).all()
    corr = r.correspondences(scene)
    assert not np.isin(corr.view_a, np.flatnonzero(r.pruned)).any()
    assert r.verification.inlier[scene.match_pair() == 0].sum() <= scene.matches_per_pair()[0]


def test_literal_scale_prunes_nothing(outlier_scene):
    scene, _ = outlier_scene
    r = gvp(scene, GVPConfig(score_scale="diagonal"))
    assert not r.pruned.any() and r.scores.max() < 1.45


def test_same_seed_same_gvp(outlier_scene):
    scene, _ = outlier_scene
    a, b = gvp(scene, GVPConfig(seed=4)), gvp(scene, GVPConfig(seed=4))
    assert a.communities == b.communities and a.pruned_communities == b.pruned_communities
    np.testing.assert_array_equal(a.verification.inlier, b.verification.inlier)
    np.testing.assert_array_equal(a.positions, b.positions)


def test_verification_is_the_same_on_any_number_of_threads(outlier_scene):
    scene, _ = outlier_scene
    one, three = verify_pairs(scene, threads=1), verify_pairs(scene, threads=3)
    for name in ("inlier", "inlier_conf", "n_ransac", "n_cheirality", "n_in_image", "n_inliers"):
        np.testing.assert_array_equal(getattr(one, name), getattr(three, name), err_msg=name)
    np.testing.assert_array_equal(one.cam_j_from_cam_i, three.cam_j_from_cam_i)
    with pytest.raises(ConfigError, match="threads"):
        verify_pairs(scene, threads=0)


def test_clean_scene_keeps_every_view():
    scene, _ = synthesize(preset("orbit-small", nonoverlap_matches=True), seed=1)
    assert not gvp(scene).pruned.any()


def test_no_edge_above_the_threshold_is_no_dead_end():
    """A clean scene whose pairs all sum below 1000 (confidences / 20): GVP halves the threshold and says so.

    The lowered threshold (125) keeps the graph of the strong pairs: 9 of the 10 views stay,
    the one pruned is the arc's end view with a single strong neighbour (docs/gvp.md, "Limits").
    """
    scene, _ = synthesize(preset("orbit-small"), seed=1)
    weak = scene.replace(match_conf=scene.match_conf / 20)
    with pytest.warns(GmsfmWarning, match="used the threshold"):
        result = gvp(weak)
    best = result.verification.inlier_conf.max()
    assert best < 1000 and result.config.conf_threshold < best <= 2 * result.config.conf_threshold
    assert result.fallback is not None and "1000" in result.fallback
    assert result.graph.number_of_edges() > 0 and result.pruned.sum() <= 1
    explicit = gvp(weak, GVPConfig(conf_threshold=result.config.conf_threshold))
    assert explicit.fallback is None and np.array_equal(explicit.pruned, result.pruned)
    assert gvp(scene).fallback is None  # the paper's threshold where something passes it
    assert fallback_threshold(np.array([0.0, 300.0]), 1000.0) == 250.0


def test_no_verified_match_at_all_is_one_clear_error():
    with pytest.raises(ReconstructionError, match="not a single geometrically verified match"):
        fallback_threshold(np.zeros(3), 1000.0)


def test_config_is_checked():
    with pytest.raises(ConfigError, match="score_scale"):
        GVPConfig(score_scale="bbox")
    with pytest.raises(ConfigError, match="conf_threshold"):
        GVPConfig(conf_threshold=0)


# ---- Random selection (ablation)


def test_random_groups_match_sizes_and_follow_confidence():
    pairs = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [2, 3], [3, 4], [4, 5]])
    conf = np.array([10.0, 9, 1, 5, 2, 8, 7])
    groups = random_groups([3, 3], np.arange(6), pairs, conf, seed=0)
    assert sorted(len(g) for g in groups) == [3, 3]
    assert sorted(v for g in groups for v in g) == list(range(6))
    assert groups == random_groups([3, 3], np.arange(6), pairs, conf, seed=0)
    with pytest.raises(ConfigError):
        random_groups([3, 2], np.arange(6), pairs, conf)


def test_why_pruned_tells_a_cut_off_community_from_one_with_edges(outlier_scene):
    scene, _ = outlier_scene
    r = gvp(scene)
    why = r.why_pruned(scene)
    assert sorted(v for w in why for v in w["views"]) == np.flatnonzero(scene.gt_outlier).tolist()
    for w in why:   # the sky views: no edge to the kept views, their best pair far below the threshold
        assert w["edges_to_kept"] == 0 and 0 < w["best_sum_to_kept"] < r.config.conf_threshold and w["score"] > 1.5
    strict = gvp(scene, GVPConfig(separation_threshold=0.3))   # now scene communities go too, edges and all
    joined = [w for w in strict.why_pruned(scene) if w["edges_to_kept"] > 0]
    assert joined and all(w["best_sum_to_kept"] > strict.config.conf_threshold for w in joined)


def test_cli_run_says_why_each_community_was_pruned(tmp_path, capsys):
    scene_file = tmp_path / "s.npz"
    assert main(["synth", "--preset", "orbit-small-outliers", "--seed", "0", "--out", str(scene_file)]) == 0
    out = tmp_path / "out"
    assert main(["run", str(scene_file), "--ga-iterations", "20", "--ba-iterations", "20", "--quiet",
                 "--out", str(out)]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if "GVP pruned" in l]
    assert len(lines) == 1 and "view_001, view_004" in lines[0] and "no edge to the kept views" in lines[0]
    why = json.loads((out / "report.json").read_text())["gvp"]["why_pruned"]
    assert [w["views"] for w in why] == [["view_001", "view_004"]] and why[0]["edges_to_kept"] == 0
