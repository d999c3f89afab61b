"""The fold check after Eq. 1 (gmsfm_lite.folds): it names the views a doppelgänger fold stacks, and only those."""

import warnings

import numpy as np
import pytest

from gmsfm_lite.errors import ConfigError, GmsfmWarning
from gmsfm_lite.folds import FoldCheckConfig, StackedPair, fold_bridge, fold_warning, pair_overlaps, stacked_pairs
from gmsfm_lite.gvp import GVPConfig
from gmsfm_lite.pipeline import PipelineConfig, optimiser_inputs, run
from gmsfm_lite.scene import Scene
from gmsfm_lite.synthetic import SynthConfig, in_capture_order, preset, synthesize


def _run(name, seed, config=PipelineConfig(), about="folded", **overrides):
    """The scene, its truth, G-MASt3R-SfM's result and the package's warnings that mention ``about``."""
    scene, truth = synthesize(preset(name, **overrides), seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run(scene, "g-mast3r-sfm", config)
    notes = [str(w.message) for w in caught if issubclass(w.category, GmsfmWarning) and about in str(w.message)]
    return scene, truth, result, notes


@pytest.fixture(scope="module")
def folded():
    return _run("courtyard-doppelganger", 1)  # share 0.5 (the preset)


def test_a_doppelganger_fold_is_named_and_every_pair_it_names_truly_shares_nothing(folded):
    scene, truth, result, notes = folded
    assert result.metrics["paper"]["rre_mean"] > 10  # the fold: views of one wall turned half round
    assert len(result.stacked) >= 3
    for pair in result.stacked:
        assert truth.view_covisible[pair.view_a, pair.view_b] == 0  # placed together, in truth apart
        assert pair.overlap > 0.5 and pair.angle_deg < 20 and pair.support < 250
    assert [p.overlap for p in result.stacked] == sorted((p.overlap for p in result.stacked), reverse=True)
    assert len(notes) == 1 and scene.view_names[result.stacked[0].view_a] in notes[0]


def test_a_fold_its_hinges_hide_is_named_once_the_loops_and_eq1_refute_them():
    # seed 2: with the fold's hinges Eq. 1 strikes a compromise in which no pair is stacked cleanly
    off = PipelineConfig(gvp=GVPConfig(loop_tolerance_deg=None))
    scene, truth, hidden, hidden_notes = _run("courtyard-doppelganger", 2, config=off)
    assert hidden.metrics["paper"]["rre_mean"] > 10 and hidden.stacked == [] and hidden_notes == []
    _, _, result, notes = _run("courtyard-doppelganger", 2)
    refuted = np.flatnonzero(result.gvp.loop_refuted)
    assert len(refuted) >= 1 and result.gvp.loop_breaking[refuted].all()
    assert not np.isin(refuted, optimiser_inputs(scene, result.gvp)[0].pair).any()   # the run left them out
    assert result.metrics["paper"]["rre_mean"] > 10 and len(result.stacked) >= 3     # a clean fold, and it is seen
    assert all(truth.view_covisible[p.view_a, p.view_b] == 0 for p in result.stacked)
    assert len(notes) == 1 and f"without the {len(refuted)} edge(s)" in notes[0]


def test_one_doppelganger_edge_among_true_ones_is_refuted_and_the_walk_recovers():
    # a tenth of the wall repeated: one doppelganger edge, which the loops and Eq. 1 refute
    off = PipelineConfig(gvp=GVPConfig(loop_tolerance_deg=None))
    scene, truth, before, _ = _run("courtyard-doppelganger", 0, config=off, repeated_facade=0.1)
    _, _, after, _ = _run("courtyard-doppelganger", 0, repeated_facade=0.1)
    assert before.metrics["paper"]["rre_mean"] > 20   # one wrong edge folds the walk
    assert after.metrics["paper"]["rre_mean"] < 10 and after.stacked == []
    pair_of, inlier = scene.match_pair(), after.gvp.verification.inlier
    n_copy = np.bincount(pair_of, truth.match_is_doppelganger & inlier, scene.n_pairs)
    n_real = np.bincount(pair_of, truth.match_is_true & inlier, scene.n_pairs)
    refuted = np.flatnonzero(after.gvp.loop_refuted)
    assert len(refuted) == 1 and n_copy[refuted[0]] > 0 == n_real[refuted[0]]   # the doppelganger edge, only it
    from gmsfm_lite.report import run_report
    listed = run_report(after, scene)["gvp"]["loop_breaking"]
    assert [item["left_out"] for item in listed] == [True]


def test_a_fold_hung_on_a_bridge_is_cut_and_the_side_kept_recovers():
    # seed 3, a tenth of the wall repeated: one doppelganger edge, and it is the only edge between two
    # parts of the walk (a bridge): no loop refutes it, and the placement it gives stacks views across it
    scene, truth, result, cut_notes = _run("courtyard-doppelganger", 3, about="cut", repeated_facade=0.1)
    assert result.gvp.fold_cut is not None and result.gvp.fold_cut.sum() == 1
    cut = int(np.flatnonzero(result.gvp.fold_cut)[0])
    pair_of, inlier = scene.match_pair(), result.gvp.verification.inlier
    assert np.bincount(pair_of, truth.match_is_doppelganger & inlier, scene.n_pairs)[cut] > 0
    assert np.bincount(pair_of, truth.match_is_true, scene.n_pairs)[cut] == 0     # the copy's edge, no true match
    assert cut not in optimiser_inputs(scene, result.gvp)[0].pair                   # left out of Eq. 1 and Eq. 2
    assert result.stacked == [] and result.metrics["paper"]["rre_mean"] < 10       # folded at 80 degrees without it
    assert result.reconstruction.registered.sum() < scene.n_views                  # one side kept, not both
    assert len(cut_notes) == 1 and all(str(scene.view_names[v]) in cut_notes[0] for v in scene.pair_index[cut])
    from gmsfm_lite.report import run_report
    assert run_report(result, scene)["gvp"]["fold_cut"] == [[str(v) for v in scene.view_names[scene.pair_index[cut]]]]


def test_a_fold_is_cut_only_at_the_one_bridge_every_stacked_pair_straddles():
    scene, _ = synthesize(SynthConfig(n_views=7, keypoints_per_view=50), seed=0)
    lookup = scene.pair_lookup()

    def bridge(edges, stacked):
        found = fold_bridge(scene, np.array([lookup[e] for e in edges]),
                            [StackedPair(a, b, 0.9, 1.0, 0.0) for a, b in stacked])
        return None if found is None else tuple(int(v) for v in scene.pair_index[found])

    triangles = [(0, 1), (1, 2), (0, 2), (3, 4), (4, 6), (3, 6)]  # pairs the emulator matched
    assert bridge(triangles + [(2, 3)], [(0, 4), (1, 6)]) == (2, 3)   # both stacked pairs across the one bridge
    assert bridge(triangles + [(2, 3)], [(0, 4), (0, 1)]) is None     # a stacked pair on one side: not it
    assert bridge(triangles + [(2, 3)], []) is None                   # nothing stacked, nothing cut
    assert bridge(triangles + [(2, 3), (1, 3)], [(0, 4)]) is None     # a loop through both sides: no bridge
    chain = [(0, 1), (1, 2), (0, 2), (2, 5), (5, 6), (3, 6), (4, 6), (3, 4)]
    assert bridge(chain, [(0, 4)]) is None                            # two bridges in a row: which, it cannot say
    assert bridge(chain, [(0, 5)]) == (2, 5)                          # only one of them has the pair on its two sides


def test_the_doppelganger_walk_taken_in_order_is_not_folded():
    # the preset (half the wall repeated) whose shuffled views fold (above), in the order they were taken:
    # the walk's chain starts GVP's loop consensus, every edge of the copy breaks the loops, Eq. 1 refutes it
    from dataclasses import replace

    scene, truth = synthesize(preset("courtyard-doppelganger"), 0)
    ordered, ordered_truth = in_capture_order(scene, truth)
    lm = replace(PipelineConfig(), ba=replace(PipelineConfig().ba, solver="lm"),
                 alignment=replace(PipelineConfig().alignment, solver="lm"))
    with pytest.warns(GmsfmWarning, match=r"edge\(s\) left out of the optimisation"):
        result = run(ordered, "g-mast3r-sfm", lm)
    refuted = np.flatnonzero(result.gvp.loop_refuted)
    assert len(refuted) >= 10 and (ordered_truth.covisible_per_pair[refuted] == 0).all()
    assert result.stacked == [] and result.metrics["paper"]["rre_mean"] < 1.0


def test_the_same_walk_without_the_copy_stacks_nothing():
    _, _, result, notes = _run("courtyard-doppelganger", 1, repeated_facade=0.0)
    assert result.metrics["paper"]["rre_mean"] < 10
    assert result.stacked == [] and notes == []


def test_views_far_apart_round_an_object_overlap_unmatched_and_are_not_stacked_for_it():
    # on the orbit the alignment is right, yet pairs across the circle see one surface with no match
    # at all (no matcher follows a 40-60 degree change of viewpoint): the viewing angle keeps them out
    scene, _, result, notes = _run("orbit-clean", 0)
    assert result.stacked == [] and notes == []
    ga = result.alignment
    placed = ga.aligned & ~result.reconstruction.pruned
    blind = stacked_pairs(scene, ga.world_from_cam, ga.scale, placed, FoldCheckConfig(max_angle_deg=180.0))
    assert len(blind) > 0 and min(p.angle_deg for p in blind) > 20


def _two_views(shuffle: bool, conf: float = 5.0) -> Scene:
    """Two photos from one spot (same keypoints, same pointmap); matches joined right, or shuffled."""
    rng = np.random.default_rng(0)
    k, f, size = 300, 500.0, np.array([640, 480])
    xy = rng.uniform([0, 0], size - 1, (k, 2))
    depth = rng.uniform(5, 10, k)
    pts = np.column_stack([(xy - (size - 1) / 2) / f, np.ones(k)]) * depth[:, None]
    b = rng.permutation(k) if shuffle else np.arange(k)
    return Scene(view_names=np.array(["a", "b"]), image_sizes=np.tile(size, (2, 1)),
                 kp_offsets=np.array([0, k, 2 * k]), kp_xy=np.vstack([xy, xy]), kp_pts3d=np.vstack([pts, pts]),
                 kp_conf=np.ones(2 * k), pair_index=np.array([[0, 1]]), match_offsets=np.array([0, k]),
                 match_kp=np.column_stack([np.arange(k), k + b]), match_conf=np.full(k, conf))


@pytest.mark.parametrize("shuffle", [False, True], ids=["matched", "matches-elsewhere"])
def test_two_photos_from_one_spot_are_stacked_only_when_their_matches_disagree(shuffle):
    # no baseline: GVP's relative pose keeps none of these matches (templeRing's views 1 and 30), so the
    # support counts every match that lands on its partner under the placement, verified or not
    scene = _two_views(shuffle)
    placement = np.tile(np.eye(4), (2, 1, 1))
    overlap, angle, support = pair_overlaps(scene, placement, np.ones(2), np.ones(2, bool))
    assert overlap[0] == pytest.approx(1.0) and angle[0] < 1e-3
    assert support[0] == pytest.approx(0.0 if shuffle else 1500.0, abs=30.0)
    stacked = stacked_pairs(scene, placement, np.ones(2), np.ones(2, bool))
    assert len(stacked) == (1 if shuffle else 0)
    assert (fold_warning(scene, stacked) is None) == (not shuffle)


@pytest.mark.parametrize("field, value", [("min_overlap", 0.0), ("min_overlap", 1.5), ("max_angle_deg", float("nan")),
                                          ("max_support", -1.0), ("samples", 0), ("radius", 0.0)])
def test_bad_thresholds_are_refused_by_name(field, value):
    with pytest.raises(ConfigError, match=field):
        FoldCheckConfig(**{field: value})


def test_report_json_lists_the_stacked_pairs_by_view_name(folded):
    import json

    from gmsfm_lite.report import run_report

    scene, _, result, _ = folded
    report = json.loads(json.dumps(run_report(result, scene)))  # what report.json holds
    assert len(report["stacked"]) == len(result.stacked)
    first, pair = report["stacked"][0], result.stacked[0]
    assert first["views"] == [scene.view_names[pair.view_a], scene.view_names[pair.view_b]]
    assert first["overlap"] == pytest.approx(pair.overlap, abs=1e-4) and first["support"] < 250
    assert "fold_check" in report["timings_s"]


def test_the_warning_says_when_the_run_left_edges_out():
    scene = _two_views(shuffle=True)
    stacked = stacked_pairs(scene, np.tile(np.eye(4), (2, 1, 1)), np.ones(2), np.ones(2, bool))
    assert fold_warning(scene, stacked).startswith("the reconstruction puts views a and b")
    note = fold_warning(scene, stacked, n_left_out=2)
    assert note.startswith("the reconstruction (without the 2 edge(s) that the graph's loops and Eq. 1 refute) puts")
