"""MSO: the convergence rule, the stage plan, the staged loop and the full method."""

import networkx as nx
import numpy as np
import pytest

from gmsfm_lite.errors import ConfigError
from gmsfm_lite.mso import MSOConfig, converged, plan_stages
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import load_saved_scene


def test_convergence_rule_is_the_relative_decrease():
    assert not converged([10.0] * 14)  # needs k + l = 15 values
    flat = [10.0] * 15
    assert converged(flat)  # 1 - 1 = 0 < 0.01
    falling = [10.0] * 10 + [9.0] * 5  # fell by 10 %
    assert not converged(falling)
    slow = [10.0] * 10 + [9.95] * 5  # fell by 0.5 %
    assert converged(slow)
    rising = [10.0] * 10 + [11.0] * 5  # an increase ends the stage too
    assert converged(rising)
    assert not converged(slow, delta=0.001)
    assert converged([10.0] * 10 + [9.0] * 5, k=5, l=10, delta=0.2)


def test_config_is_checked():
    with pytest.raises(ConfigError):
        MSOConfig(delta=0)
    with pytest.raises(ConfigError):
        MSOConfig(neighbor_fraction=0)


def _graph(groups, links):
    g = nx.Graph()
    for views in groups:
        for a in views:
            for b in views:
                if a < b:
                    g.add_edge(a, b, weight=5000.0)
    for a, b in links:
        g.add_edge(a, b, weight=1500.0)
    return g


def test_plan_local_neighbor_global():
    groups = [[0, 1, 2], [3, 4], [5, 6, 7]]
    g = _graph(groups, [(2, 3), (4, 5)])
    plan = plan_stages(groups, g, anchor=4, n_views=12)  # cap round(12/2) = 6: no sampling needed
    (local,) = plan["local"]
    assert local.blocks == groups
    assert local.fixed[1] == 4 and local.fixed[0] in groups[0] and local.fixed[2] in groups[2]
    neighbor = {sub.group: sub for sub in plan["neighbor"]}
    assert neighbor[0].views == [0, 1, 2, 3, 4]  # community 0 + adjacent community 1
    assert len(neighbor[1].views) == 6 and {3, 4} <= set(neighbor[1].views)  # 2 + 6 > 6: sampled
    assert neighbor[2].views == [3, 4, 5, 6, 7]
    (glob,) = plan["global"]
    assert glob.views == list(range(8)) and glob.fixed == [4]


def test_neighbor_groups_are_capped_at_half_the_views():
    groups = [[0, 1, 2], [3, 4], [5, 6, 7]]
    g = _graph(groups, [(2, 3), (4, 5)])
    plan = plan_stages(groups, g, anchor=4, n_views=8)  # cap round(8/2) = 4
    for sub in plan["neighbor"]:
        assert len(sub.views) == 4
        assert set(groups[sub.group]) <= set(sub.views)  # a community keeps its own views
    again = plan_stages(groups, g, anchor=4, n_views=8)
    assert [s.views for s in again["neighbor"]] == [s.views for s in plan["neighbor"]]


@pytest.mark.parametrize("links", [[(14, 15)], [(14, 15), (13, 16), (2, 19)]])
def test_a_community_of_half_the_views_or_more_still_meets_its_neighbours(links):
    # 15 + 5 views, cap round(20/2) = 10: community 0 alone fills the cap, and its Neighbor
    # sub-problem must still hold neighbour views and a pair across (an earlier version sampled
    # 10 of its own views and nothing else)
    groups = [list(range(15)), list(range(15, 20))]
    g = _graph(groups, links)
    for seed in range(10):
        plan = plan_stages(groups, g, anchor=0, n_views=20, config=MSOConfig(seed=seed))
        for sub in plan["neighbor"]:
            views = set(sub.views)
            assert len(views) <= 10
            assert views & set(groups[0]) and views & set(groups[1]), (seed, sub.group, sub.views)
            across = [(a, b) for a, b in links if a in views and b in views]
            assert across, f"seed {seed}: the Neighbor sub-problem of community {sub.group} holds no pair across"
        big = next(sub for sub in plan["neighbor"] if sub.group == 0)
        assert len(big.views) == 10 and len(set(big.views) & set(groups[1])) == 2  # round(10 * 5 / 20): their share


def test_neighbor_views_can_be_only_those_that_touch_the_community():
    groups = [[0, 1, 2], [3, 4, 5], [6, 7]]
    g = _graph(groups, [(2, 3), (5, 6)])  # 4 and 5 do not touch community 0; 3 and 4 do not touch 2
    paper = {sub.group: sub.views for sub in plan_stages(groups, g, anchor=0, n_views=40)["neighbor"]}
    touching = plan_stages(groups, g, anchor=0, n_views=40, config=MSOConfig(neighbor_views="touching"))
    assert paper == {0: [0, 1, 2, 3, 4, 5], 1: list(range(8)), 2: [3, 4, 5, 6, 7]}  # the whole Adj(C_i)
    assert {sub.group: sub.views for sub in touching["neighbor"]} == {0: [0, 1, 2, 3], 1: [2, 3, 4, 5, 6],
                                                                       2: [5, 6, 7]}
    with pytest.raises(ConfigError, match="neighbor_views"):
        MSOConfig(neighbor_views="all")


def test_isolated_group_has_no_neighbor_stage():
    groups = [[0, 1], [2, 3]]
    plan = plan_stages(groups, _graph(groups, []), anchor=0, n_views=4)
    assert plan["neighbor"] == []


@pytest.fixture(scope="module")
def g_run():
    return load_saved_scene("orbit-small-outliers"), run(load_saved_scene("orbit-small-outliers"), "g-mast3r-sfm")


def test_g_mast3r_sfm_spends_the_budget_in_stages(g_run):
    scene, result = g_run
    trace = result.history["mso"]
    assert len(trace["stage"]) == 500 == len(result.history["ba_error"])
    assert {"local", "neighbor", "global"} <= set(trace["stage"])
    starts = [r[2] for r in trace["runs"]]
    lengths = [r[3] for r in trace["runs"]]
    assert starts == list(np.cumsum([0] + lengths[:-1]))
    # every run but the closing Global stage ended at the first iteration where the rule says converged,
    # or (Local, Neighbor) where the budget kept for the closing Global stage began, not converged before
    errors, reserve = trace["stage_error"], 15  # the reserve: the last Global stage's length, at least k + l
    for stage, group, start, n in trace["runs"][:-1]:
        h = errors[start:start + n]
        first = next((m for m in range(1, n + 1) if converged(h[:m])), None)
        cut = stage != "global" and start + n == 500 - reserve and first is None
        assert first == n or cut, f"the {stage} run of group {group} at {start} ran {n} iterations, converged at {first}"
        if stage == "global":
            reserve = max(n, 15)
    assert any(n > 15 for n in lengths[:-1])  # a run that went on past k + l: the rule, not a count, ended it
    assert result.metrics["pruning"]["recall"] == 1.0
    assert result.metrics["scene_views"]["rre_mean"] < 1.0


def test_same_seed_same_numbers(g_run):
    scene, first = g_run
    second = run(scene, "g-mast3r-sfm")
    assert first.history["ba_error"] == second.history["ba_error"]
    assert first.metrics == second.metrics


def test_random_selection_uses_groups_of_the_community_sizes():
    scene = load_saved_scene("orbit-small-outliers")
    cfg = PipelineConfig(mso=MSOConfig(i_max=60))
    ours = run(scene, "g-mast3r-sfm", cfg)
    rnd = run(scene, "g-mast3r-sfm-random", cfg)
    assert sorted(map(len, ours.history["groups"])) == sorted(map(len, rnd.history["groups"]))
    assert sorted(v for g in rnd.history["groups"] for v in g) == sorted(v for g in ours.history["groups"] for v in g)
    assert len(rnd.history["ba_error"]) == 60


def test_all_view_trace_equals_a_full_evaluation_after_every_step(monkeypatch):
    # the trace skips the matches a run cannot change; it must still be e_rep over all matches
    from gmsfm_lite.bundle_adjustment import BundleAdjuster

    direct = []
    original = BundleAdjuster.optimize

    def optimize(self, iterations, *args, on_step=None, **kwargs):
        def both(err):
            on_step(err)
            direct.append(self.mean_error())
        return original(self, iterations, *args, on_step=both, **kwargs)

    monkeypatch.setattr(BundleAdjuster, "optimize", optimize)
    config = PipelineConfig(mso=MSOConfig(i_max=120))
    result = run(load_saved_scene("orbit-small-outliers"), "g-mast3r-sfm", config)
    stages = result.history["mso"]["stage"]
    assert {"local", "neighbor", "global"} <= set(stages) and len(direct) == 120
    np.testing.assert_allclose(result.history["ba_error"], direct, rtol=1e-5)
    assert result.history["ba_error"][-1] == pytest.approx(result.history["ba_final_error"], rel=1e-5)


def test_mso_with_lm_counts_lm_iterations_and_ends_when_a_cycle_stops_paying():
    # docs/mso.md: one LM iteration = one iteration of i_max, k = l = 1, the cycles end once a
    # Global stage ends less than δ below the previous cycle's Global stage, and that Global stage
    # then goes on to LM's own stop (the run ends converged, as Adam's closing Global does)
    from gmsfm_lite.bundle_adjustment import BAConfig

    from gmsfm_lite.report import run_report

    scene = load_saved_scene("orbit-small-outliers")
    result = run(scene, "g-mast3r-sfm", PipelineConfig(ba=BAConfig(solver="lm")))
    trace, errors = result.history["mso"], result.history["ba_error"]
    runs = trace["runs"]
    assert run_report(result, scene)["solver"] == {"global_alignment": "adam", "bundle_adjustment": "lm",
                                                  "scale_gauge": "anchor"}
    assert {"local", "neighbor", "global"} <= set(trace["stage"]) and runs[-1][0] == runs[-2][0] == "global"
    assert len(errors) == len(trace["stage"]) == sum(r[3] for r in runs) < MSOConfig().i_max
    cycles, closing = runs[:-1], runs[-1]
    global_ends = [errors[start + length - 1] for stage, _, start, length in cycles if stage == "global"]
    assert len(global_ends) >= 2 and 1 - global_ends[-1] / global_ends[-2] < MSOConfig().delta
    assert all(1 - b / a >= MSOConfig().delta for a, b in zip(global_ends[:-2], global_ends[1:-1]))
    assert closing[2] == cycles[-1][2] + cycles[-1][3] and closing[3] >= 1  # it goes on where the cycles ended
    assert errors[-1] <= global_ends[-1]
    assert errors[-1] == pytest.approx(result.history["ba_final_error"], rel=1e-5)
    assert result.metrics["scene_views"]["rre_mean"] < 0.5


@pytest.mark.parametrize("context", [True, False])
def test_with_lm_a_local_or_neighbor_run_held_in_its_context_never_raises_eq2_over_all_matches(context, monkeypatch):
    # docs/mso.md: solved to its minimum by LM, a sub-problem without its pairs to the views outside
    # it moves its boundary views wherever its pairs inside allow, raising Eq. 2 over all matches;
    # with those pairs in and those views held, every run is a descent step on the whole. In context,
    # Local runs one community at a time (without, its communities run together, every view free)
    from gmsfm_lite.bundle_adjustment import BAConfig, BundleAdjuster

    changes = []
    optimize = BundleAdjuster.optimize

    def recorded(self, iterations, rows=None, free_views=None, fixed_views=(), **kwargs):
        before = self.cost()
        history = optimize(self, iterations, rows=rows, free_views=free_views, fixed_views=fixed_views, **kwargs)
        part = rows is not None and 0 < len(free_views) < len(self.views)
        if part:  # Global frees every view, and so does Local when its communities run together
            touching = set(self.rows_touching(free_views).tolist())
            changes.append((self.cost() / before - 1, set(rows.tolist()) == touching))
        return history

    monkeypatch.setattr(BundleAdjuster, "optimize", recorded)
    scene = load_saved_scene("courtyard-outliers")
    result = run(scene, "g-mast3r-sfm", PipelineConfig(ba=BAConfig(solver="lm"), mso=MSOConfig(lm_context=context)))
    local_groups = {group for stage, group, *_ in result.history["mso"]["runs"] if stage == "local"}
    n_groups = len(result.history["groups"])
    assert local_groups == (set(range(n_groups)) if context else {-1}) and n_groups >= 3
    assert len(changes) >= 5
    assert all(with_context == context for _, with_context in changes)
    if context:
        assert max(change for change, _ in changes) <= 1e-6, changes
    else:
        assert max(change for change, _ in changes) > 0.01, changes  # what the context prevents


def test_a_sub_problem_in_context_holds_the_rows_that_touch_its_views():
    from gmsfm_lite.mso import SubProblem

    class Adjuster:
        def rows_within(self, views):
            return np.array([r for r, (a, b) in enumerate(pairs) if a in views and b in views])

        def rows_touching(self, views):
            return np.array([r for r, (a, b) in enumerate(pairs) if a in views or b in views])

    pairs = [(0, 1), (1, 2), (2, 3), (3, 4)]
    sub = SubProblem("neighbor", 0, [[1, 2]], [1])
    assert sub.rows(Adjuster()).tolist() == [1] and sub.rows(Adjuster(), context=True).tolist() == [0, 1, 2]
    with pytest.raises(ConfigError, match="one block"):
        SubProblem("local", -1, [[0, 1], [3, 4]], [0, 3]).rows(Adjuster(), context=True)


@pytest.mark.parametrize("seed", [0, 1])
def test_mso_with_lm_ends_as_close_to_the_truth_as_single_stage_ba(seed):
    # docs/mso.md: ending where one Global iteration lowered e_rep by under 1 %, MSO with LM left
    # the poses drifting (RRE 1.85x and 2.29x single-stage BA's on these scenes); the closing Global
    # stage, run to LM's own stop, brings it to 1.11x and 1.02x
    from gmsfm_lite.alignment import AlignmentConfig
    from gmsfm_lite.bundle_adjustment import BAConfig
    from gmsfm_lite.synthetic import preset, synthesize

    scene, _ = synthesize(preset("courtyard-outliers"), seed)
    config = PipelineConfig(ba=BAConfig(solver="lm"), alignment=AlignmentConfig(solver="lm"))
    staged, single = (run(scene, method, config).metrics["scene_views"]["rre_mean"]
                      for method in ("g-mast3r-sfm", "mast3r-sfm+gvp"))
    assert staged < 1.4 * single, (staged, single)
