"""The pair graph (gmsfm_lite.pairing) and its use by the emulator, GVP and alignment (issue 29)."""

import math

import networkx as nx
import numpy as np
import pytest

from gmsfm_lite.alignment import _component_of_anchor
from gmsfm_lite.errors import ConfigError, SceneFormatError
from gmsfm_lite.gvp import gvp, layout_scale, separation_scores, spring_iterations, spring_positions
from gmsfm_lite.pairing import (PairGraph, complete_pairs, default_pair_graph, keyframes, parse_pair_graph,
                                retrieval_pairs, select_pairs, sliding_window_pairs)
from gmsfm_lite.synthetic import SynthConfig, synthesize


@pytest.mark.parametrize("spec, graph", [("complete", PairGraph("complete")), ("swin-3", PairGraph("swin", 3)),
                                         ("swin-2-cyclic", PairGraph("swin", 2, True)),
                                         (" retrieval-10", PairGraph("retrieval", 10))])
def test_parse_pair_graph_reads_each_kind_and_prints_it_back(spec, graph):
    assert parse_pair_graph(spec) == graph
    assert str(parse_pair_graph(spec)) == spec.strip()


@pytest.mark.parametrize("bad", ["", "all", "swin", "swin-0", "retrieval-", "retrieval--3", "retrieval-2.5",
                                 "swin-3-noncyclic", "complete-5"])
def test_parse_pair_graph_refuses_what_it_cannot_build_and_names_the_choices(bad):
    with pytest.raises(ConfigError, match="complete.*swin-W.*retrieval-K"):
        parse_pair_graph(bad)


def test_default_is_complete_up_to_the_threshold_then_retrieval():
    assert default_pair_graph(30) == "complete"
    assert default_pair_graph(31) == "retrieval-10"
    # focals left to Eq. 2 need more pairs: complete up to 60 views
    assert default_pair_graph(47, unknown_focals=True) == "complete"
    assert default_pair_graph(60, unknown_focals=True) == "complete"
    assert default_pair_graph(61, unknown_focals=True) == "retrieval-10"


def test_complete_and_window_pairs_are_what_they_say():
    assert len(complete_pairs(7)) == 21 and (complete_pairs(7)[:, 0] < complete_pairs(7)[:, 1]).all()
    swin = sliding_window_pairs(6, 2)
    assert swin.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3], [2, 4], [3, 4], [3, 5], [4, 5]]
    cyc = sliding_window_pairs(6, 2, cyclic=True)
    assert {(0, 5), (0, 4), (1, 5)} <= {tuple(p) for p in cyc.tolist()} and len(cyc) == 12
    # a window wider than the capture: every pair, once
    np.testing.assert_array_equal(select_pairs("swin-99999999999999999999", 6), complete_pairs(6))
    np.testing.assert_array_equal(select_pairs("swin-7-cyclic", 6), complete_pairs(6))
    assert parse_pair_graph("retrieval-010") == PairGraph("retrieval", 10)
    # the window follows the capture order, not the file order
    order = np.array([3, 0, 5, 1, 4, 2])  # the view taken k-th is order[k]
    chosen = {tuple(p) for p in select_pairs("swin-1", 6, capture_order=order).tolist()}
    assert chosen == {(0, 3), (0, 5), (1, 5), (1, 4), (2, 4)}


def _line_descriptors(n: int, rng) -> np.ndarray:
    """Views along a line, each seeing a window of 'words': neighbours share the most."""
    words = np.zeros((n, n + 20))
    for v in range(n):
        words[v, v:v + 20] = rng.uniform(0.5, 1.5, 20)
    return words[rng.permutation(n)]


def test_retrieval_keeps_each_views_nearest_and_stays_connected_with_linear_pair_count():
    rng = np.random.default_rng(0)
    n, k = 120, 4
    desc = _line_descriptors(n, rng)
    pairs = retrieval_pairs(desc, k)
    chosen = {tuple(p) for p in pairs.tolist()}
    sim = desc @ desc.T / np.outer(np.linalg.norm(desc, axis=1), np.linalg.norm(desc, axis=1))
    np.fill_diagonal(sim, -np.inf)
    for v in range(n):
        for u in np.argsort(-sim[v], kind="stable")[:k]:
            assert (min(u, v), max(u, v)) in chosen
    graph = nx.Graph(pairs.tolist())
    graph.add_nodes_from(range(n))
    assert nx.is_connected(graph)
    n_key = math.ceil(math.sqrt(n))
    assert len(pairs) <= n * (k + 1) + n_key * (n_key - 1) // 2
    assert len(pairs) < len(complete_pairs(n)) / 5
    np.testing.assert_array_equal(pairs, retrieval_pairs(desc, k))  # same input, same pairs


def test_keyframes_are_spread_out():
    rng = np.random.default_rng(1)
    desc = _line_descriptors(100, rng)
    sim = desc @ desc.T
    np.fill_diagonal(sim, -np.inf)
    key = keyframes(sim, 5)
    assert len(set(key.tolist())) == 5
    # no two keyframes share a word: farthest-point sampling picked views far apart
    assert (sim[np.ix_(key, key)][~np.eye(5, dtype=bool)] == 0).all()


def test_select_pairs_checks_its_inputs():
    with pytest.raises(ConfigError, match="needs one global descriptor"):
        select_pairs("retrieval-3", 10)
    with pytest.raises(ConfigError, match="4 descriptors for 10 views"):
        select_pairs("retrieval-3", 10, np.ones((4, 8)))
    with pytest.raises(ConfigError, match="permutation"):
        select_pairs("swin-2", 4, capture_order=np.array([0, 0, 1, 2]))
    with pytest.raises(ConfigError, match="NaN"):
        retrieval_pairs(np.full((3, 2), np.nan), 1)


# ----------------------------------------------------------------------------- the emulator


@pytest.fixture(scope="module")
def street_retrieval():
    return synthesize(SynthConfig(layout="street", n_views=60, pairs="retrieval-8").with_failures(6), 0)


def test_emulator_matches_only_the_chosen_pairs_and_retrieval_finds_the_overlapping_ones(street_retrieval):
    scene, truth = street_retrieval
    n = scene.n_views
    assert scene.n_pairs < len(complete_pairs(n)) / 4
    chosen = np.zeros((n, n), bool)
    chosen[scene.pair_index[:, 0], scene.pair_index[:, 1]] = True
    cov = np.triu(truth.view_covisible, 1)
    strong = cov >= 300  # pairs sharing a fifth of a view's features
    assert strong.sum() > n
    assert chosen[strong].mean() > 0.9  # retrieval keeps nearly every strongly overlapping pair


def test_emulator_window_follows_the_capture_order():
    scene, truth = synthesize(SynthConfig(layout="street", n_views=40, pairs="swin-3"), 0)
    rank = np.argsort(truth.capture_order)  # when each view was taken
    gap = np.abs(rank[scene.pair_index[:, 0]] - rank[scene.pair_index[:, 1]])
    assert gap.max() <= 3 and scene.n_pairs <= 3 * 40


def test_emulator_gives_a_pair_the_same_matches_whatever_else_is_chosen():
    window, _ = synthesize(SynthConfig(layout="street", n_views=30, pairs="swin-3"), 0)
    retrieval, _ = synthesize(SynthConfig(layout="street", n_views=30, pairs="retrieval-5"), 0)
    a, b = window.pair_lookup(), retrieval.pair_lookup()
    common = sorted(set(a) & set(b))
    assert len(common) > 20
    for p in common:
        np.testing.assert_array_equal(window.match_kp[window.match_rows(a[p])], retrieval.match_kp[retrieval.match_rows(b[p])])
        np.testing.assert_array_equal(window.match_conf[window.match_rows(a[p])],
                                      retrieval.match_conf[retrieval.match_rows(b[p])])


def test_keep_pairs_keeps_those_pairs_and_their_matches_only():
    scene, _ = synthesize(SynthConfig(n_views=8, keypoints_per_view=80), 0)
    keep = np.arange(scene.n_pairs) % 3 == 0
    sparse = scene.keep_pairs(keep)
    np.testing.assert_array_equal(sparse.pair_index, scene.pair_index[keep])
    for q, p in enumerate(np.flatnonzero(keep)):
        np.testing.assert_array_equal(sparse.match_kp[sparse.match_rows(q)], scene.match_kp[scene.match_rows(p)])
    np.testing.assert_array_equal(sparse.kp_xy, scene.kp_xy)
    with pytest.raises(SceneFormatError, match="one bool per pair"):
        scene.keep_pairs(keep[:-1])
    np.testing.assert_array_equal(scene.pairs_mask(sparse.pair_index), keep)
    assert not scene.pairs_mask(np.zeros((0, 2))).any()


def test_emulator_refuses_an_unknown_pair_graph():
    with pytest.raises(ConfigError, match="pair graph 'nearest-5'"):
        SynthConfig(pairs="nearest-5")


def test_street_grows_with_the_views_so_each_view_overlaps_about_as_many():
    counts = []
    for n in (80, 160):
        _, truth = synthesize(SynthConfig(layout="street", n_views=n, pairs="swin-1"), 0)  # the overlap, not the matches
        cov = truth.view_covisible
        counts.append(np.median(((cov >= 100) & ~np.eye(n, dtype=bool)).sum(1)))
    assert counts[1] < 1.5 * counts[0]


def test_gvp_prunes_the_planted_views_on_a_sparse_graph(street_retrieval):
    scene, _ = street_retrieval
    result = gvp(scene)
    np.testing.assert_array_equal(result.pruned, scene.gt_outlier)


def test_retrieval_keeps_every_edge_gvp_finds_among_all_pairs():
    """On the same matches, retrieval-10 loses none of the complete graph's GVP edges, so the optimisers
    (which use edges only) see the same problem: the reconstruction is the same (docs/scaling.md)."""
    scene, truth = synthesize(SynthConfig(layout="street", n_views=40).with_failures(4), 0)
    chosen = select_pairs("retrieval-10", scene.n_views, truth.view_descriptor)
    sparse = scene.keep_pairs(scene.pairs_mask(chosen))
    full_gvp, sparse_gvp = gvp(scene), gvp(sparse)
    edges = {tuple(scene.pair_index[p]) for p in np.flatnonzero(full_gvp.edge_pairs)}
    assert edges == {tuple(sparse.pair_index[p]) for p in np.flatnonzero(sparse_gvp.edge_pairs)}
    assert sparse.n_pairs < scene.n_pairs / 2
    np.testing.assert_array_equal(sparse_gvp.pruned, full_gvp.pruned)


# ----------------------------------------------------------------------------- GVP and alignment on large graphs


def test_spring_layout_separates_a_foreign_cluster_from_a_long_chain():
    """A 160-view chain and a disconnected 16-view clique: networkx's 50 iterations leave the clique
    inside the chain's folds; :func:`spring_iterations` lets it spread, over several layout seeds."""
    graph = nx.Graph()
    graph.add_nodes_from(range(176))
    graph.add_weighted_edges_from((i, j, 2000.0) for i in range(160) for j in range(i + 1, min(160, i + 4)))
    graph.add_weighted_edges_from((i, j, 3000.0) for i in range(160, 176) for j in range(i + 1, 176))
    communities = [list(range(s, s + 16)) for s in range(0, 176, 16)]
    assert spring_iterations(40) == spring_iterations(50) == 50  # the paper's sizes: networkx's default
    for seed in range(3):
        pos = spring_positions(graph, 0.8, seed)
        scores = separation_scores(pos, communities, layout_scale(graph, pos))
        assert scores[-1] > 1.5 > scores[:-1].max(), (seed, scores)


class _Pairs:
    def __init__(self, pair_index):
        self.pair_index = np.asarray(pair_index)


def test_alignment_anchors_in_the_largest_component_not_at_the_strongest_view():
    # views 0-9: a chain of weak pairs; 10-12: a tight cluster whose views are the strongest
    pairs = [(i, i + 1) for i in range(9)] + [(10, 11), (10, 12), (11, 12)]
    weights = np.array([100.0] * 9 + [5000.0] * 3)
    _, anchor, component = _component_of_anchor(13, None, weights, _Pairs(pairs))
    assert component[:10].all() and not component[10:].any()
    assert 0 < anchor < 9


def test_keep_matches_keeps_every_pair_and_those_matches_only():
    scene, _ = synthesize(SynthConfig(n_views=6, keypoints_per_view=60), 0)
    keep = np.random.default_rng(0).random(scene.n_matches) < 0.5
    keep[scene.match_rows(1)] = False  # a pair left with no match stays a pair
    thinned = scene.keep_matches(keep)
    np.testing.assert_array_equal(thinned.pair_index, scene.pair_index)
    assert thinned.match_offsets[2] == thinned.match_offsets[1]
    for p in range(scene.n_pairs):
        rows = scene.match_rows(p)
        np.testing.assert_array_equal(thinned.match_kp[thinned.match_rows(p)], scene.match_kp[rows][keep[rows]])
        np.testing.assert_array_equal(thinned.match_conf[thinned.match_rows(p)], scene.match_conf[rows][keep[rows]])
    with pytest.raises(SceneFormatError, match="one bool per match"):
        scene.keep_matches(keep[:-1])
