"""gmsfm_lite.ablation: one scene's methods, reusing runs made beforehand, and the summary."""

from __future__ import annotations

import pytest

import gmsfm_lite as gm
from gmsfm_lite import ablation
from gmsfm_lite.alignment import AlignmentConfig
from gmsfm_lite.bundle_adjustment import BAConfig
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.mso import MSOConfig

SCENE = ("orbit-small-outliers", 0)
# short runs: what is tested is the bookkeeping, not the optimum
CONFIG = gm.PipelineConfig(alignment=AlignmentConfig(iterations=40), ba=BAConfig(iterations=40),
                           mso=MSOConfig(i_max=40))
METHODS = ablation.ALL_METHODS


@pytest.fixture(scope="module")
def fresh():
    return ablation.run_scene(*SCENE, CONFIG, methods=METHODS)


def test_done_runs_are_taken_as_they_are_and_lend_their_gvp_and_ga(fresh):
    scene = gm.load_saved_scene(SCENE[0])
    done = {m: gm.run(scene, m, CONFIG) for m in ("mast3r-sfm", "g-mast3r-sfm")}
    reused = ablation.run_scene(*SCENE, CONFIG, methods=METHODS, done=done)
    for m in METHODS:  # the methods run afterwards, on the lent GVP and GA, too
        assert reused.metrics[m] == fresh.metrics[m], m
        assert reused.final_error[m] == fresh.final_error[m], m
    assert reused.seconds["g-mast3r-sfm"] == done["g-mast3r-sfm"].timings["total"]
    assert reused.mso_runs == fresh.mso_runs


def test_a_run_of_another_scene_or_method_is_refused():
    scene = gm.load_saved_scene("orbit-outliers")   # 23 views, not the 12 of orbit-small-outliers
    other = gm.run(scene, "mast3r-sfm", gm.PipelineConfig(alignment=AlignmentConfig(iterations=5),
                                                          ba=BAConfig(iterations=5)))
    with pytest.raises(ConfigError, match="not a 'mast3r-sfm' run of orbit-small-outliers"):
        ablation.run_scene(*SCENE, CONFIG, methods=METHODS, done={"mast3r-sfm": other})
    with pytest.raises(ConfigError, match="not a 'g-mast3r-sfm' run"):
        ablation.run_scene(*SCENE, CONFIG, methods=METHODS, done={"g-mast3r-sfm": other})


def _scene_runs(seed: int, mso_px: float, single_px: float, rre: dict[str, float]) -> ablation.SceneRuns:
    """A scene's runs with chosen numbers: RRE per method (RTE twice it), final e_rep of MSO and single-stage."""
    metrics = {m: {protocol: {"rre_mean": rre.get(m, 1.0), "rte_mean": 2 * rre.get(m, 1.0), "auc5": 50.0,
                              "sfm_rate": 1.0} for protocol in ("paper", "scene_views")} for m in METHODS}
    final = {m: 9.0 for m in METHODS} | {"g-mast3r-sfm": mso_px, "mast3r-sfm+gvp": single_px}
    return ablation.SceneRuns("made-up", seed, metrics, final, {m: 1.0 for m in METHODS}, {}, [])


def test_summary_counts_scenes_and_the_mso_check(fresh):
    summary = ablation.summarise([fresh])
    assert summary["scenes"] == ["orbit-small-outliers seed 0"]
    assert set(summary["paper_protocol"]) == set(METHODS)
    assert summary["mso_final_error_le_single_stage"]["of"] == 1
    # numbers whose summary is known: MSO below, equal to (a tie counts) and above single-stage BA;
    # the third scene's G-MASt3R-SfM RRE is NaN (a failed metric), left out of the mean
    runs = [_scene_runs(0, 1.0, 1.1, {"g-mast3r-sfm": 0.5, "mast3r-sfm+mso": 40.0}),
            _scene_runs(1, 1.2, 1.2, {"g-mast3r-sfm": 1.0, "mast3r-sfm+mso": 60.0}),
            _scene_runs(2, 1.3, 1.25, {"g-mast3r-sfm": float("nan"), "mast3r-sfm+mso": 50.0})]
    summary = ablation.summarise(runs)
    assert summary["scenes"] == ["made-up seed 0", "made-up seed 1", "made-up seed 2"]
    assert summary["mso_final_error_le_single_stage"] == {"count": 2, "of": 3, "fraction": pytest.approx(2 / 3)}
    assert summary["paper_protocol"]["g-mast3r-sfm"]["rre_mean"] == pytest.approx(0.75)
    assert summary["scene_views"]["mast3r-sfm+mso"]["rte_mean"] == pytest.approx(100.0)
    assert summary["gvp_factor"] == {"rre": pytest.approx(50 / 0.75), "rte": pytest.approx(100 / 1.5)}
    assert summary["final_error_px"]["g-mast3r-sfm"] == [1.0, 1.2, 1.3]


def test_the_written_report_names_the_solvers(fresh, tmp_path):
    import json
    from dataclasses import replace

    # what `ablation --solver lm` passes on
    lm = replace(CONFIG, ba=replace(CONFIG.ba, solver="lm"), alignment=replace(CONFIG.alignment, solver="lm"))
    out = ablation.write_ablation([fresh], tmp_path / "abl", 1.0, config=lm)
    payload = json.loads((out / "ablation.json").read_text())
    assert payload["solver"] == {"global_alignment": "lm", "bundle_adjustment": "lm", "scale_gauge": "smallest"}
    assert "bundle adjustment (Eq. 2) lm; Eq. 1's scale gauge smallest" in (out / "ablation.md").read_text()
    assert (out / "fig5_mso_vs_ba.png").stat().st_size > 0


def test_worker_processes_give_the_same_numbers(fresh):
    scene = gm.load_saved_scene(SCENE[0])
    done = {SCENE: {"mast3r-sfm": gm.run(scene, "mast3r-sfm", CONFIG)}}
    other = ("orbit-small-outliers", 1)
    two = ("mast3r-sfm", "mast3r-sfm+gvp")   # a half without GVP and one with it, each in a worker
    here = ablation.run_scene(*other, CONFIG, methods=two)
    runs = ablation.run_ablation([SCENE, other], CONFIG, progress=False, done=done, workers=2, methods=two)
    assert [(r.name, r.seed) for r in runs] == [SCENE, other]                # the suite's order
    assert runs[0].metrics == {m: fresh.metrics[m] for m in two}             # seed 0: here, from the done run
    assert runs[1].metrics == here.metrics and runs[1].final_error == here.final_error   # seed 1: two workers
    assert list(runs[1].metrics) == list(two)
    with pytest.raises(ConfigError, match="workers must be at least 1"):
        ablation.run_ablation([SCENE], CONFIG, workers=0)

