import subprocess
import sys

import numpy as np

from gmsfm_lite.cli import main
from gmsfm_lite.scene import read_scene


def test_console_script_help_runs():
    out = subprocess.run([sys.executable, "-m", "gmsfm_lite.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "synth" in out.stdout


def test_synth_list_names_every_preset(capsys):
    assert main(["synth", "--list"]) == 0
    text = capsys.readouterr().out
    assert "orbit-outliers" in text and "courtyard-clean" in text


def test_synth_writes_a_valid_scene(tmp_path, capsys):
    out = tmp_path / "s.npz"
    assert main(["synth", "--preset", "orbit-small", "--seed", "4", "--views", "8", "--out", str(out)]) == 0
    scene = read_scene(out)
    assert scene.n_views == 8 and np.isfinite(scene.gt_cam_from_world).all()


def test_synth_matches_only_the_pair_graph_asked_for(tmp_path, capsys):
    out = tmp_path / "s.npz"
    assert main(["synth", "--preset", "street-outliers", "--views", "40", "--outliers", "4", "--pairs",
                 "retrieval-6", "--out", str(out)]) == 0
    scene = read_scene(out)
    assert scene.n_views == 44 and 0 < scene.n_pairs <= 44 * 7 + 7 * 6 // 2
    # the same scene with every pair: the same views, many more pairs
    assert main(["synth", "--preset", "street-outliers", "--views", "40", "--outliers", "4", "--pairs",
                 "complete", "--out", str(tmp_path / "c.npz")]) == 0
    full = read_scene(tmp_path / "c.npz")
    np.testing.assert_array_equal(full.gt_cam_from_world, scene.gt_cam_from_world)
    assert full.n_pairs > 2 * scene.n_pairs


def test_errors_are_one_clear_line(tmp_path, capsys):
    assert main(["synth", "--preset", "nope", "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gmsfm-lite: error:") and "unknown preset" in err
    assert not (tmp_path / "x.npz").exists()


def test_run_options_reach_the_pipeline_config():
    from gmsfm_lite.cli import _pipeline_config, build_parser

    args = build_parser().parse_args(["run", "s.npz", "--out", "o", "--ba-iterations", "120",
                                      "--conf-threshold", "250", "--separation-threshold", "2.5",
                                      "--capture-order", "yes"])
    cfg = _pipeline_config(args)
    assert cfg.ba.iterations == 120 and cfg.mso.i_max == 120  # one budget for single-stage BA and MSO
    assert cfg.gvp.conf_threshold == 250 and cfg.gvp.separation_threshold == 2.5 and cfg.gvp.capture_order == "yes"
    default = _pipeline_config(build_parser().parse_args(["run", "s.npz", "--out", "o"]))
    assert default.mso.i_max == 500 and default.gvp.conf_threshold == 1000 and default.gvp.capture_order == "auto"
    # --solver auto (the default): the paper's Adam, LM for Eq. 2 only where the scene leaves its focals to it
    assert default.ba.solver == default.alignment.solver == "adam" and default.lm_where_focals_unknown
    adam = _pipeline_config(build_parser().parse_args(["run", "s.npz", "--out", "o", "--solver", "adam"]))
    assert adam.ba.solver == "adam" and not adam.lm_where_focals_unknown


def test_run_takes_lm_for_eq2_where_the_front_end_left_the_focals_to_it(tmp_path, capsys):
    import json

    from gmsfm_lite.scene import FOCAL_LEFT_TO_EQ2, write_scene
    from gmsfm_lite.synthetic import load_saved_scene

    scene = load_saved_scene("orbit-small")
    K = scene.gt_K.copy()
    source = np.array([f"estimated from the images as one field of view: 1.2 x each view's long side; "
                       f"{FOCAL_LEFT_TO_EQ2}"] * 6 + ["exif"] * (scene.n_views - 6))
    write_scene(scene.replace(intrinsics_K=K, intrinsics_source=source), tmp_path / "many.npz")
    few = np.where(np.arange(scene.n_views) < 4, source, "exif")    # 4 of 10: under half, Adam stays
    write_scene(scene.replace(intrinsics_K=K, intrinsics_source=few), tmp_path / "few.npz")
    for name, solver in (("many", "lm"), ("few", "adam")):
        assert main(["run", str(tmp_path / f"{name}.npz"), "--out", str(tmp_path / name), "--quiet",
                     "--ba-iterations", "30", "--ga-iterations", "30"]) == 0
        out = capsys.readouterr().out
        report = json.loads((tmp_path / name / "report.json").read_text())
        assert report["solver"]["bundle_adjustment"] == solver and report["solver"]["global_alignment"] == "adam"
        assert ("solver: 6 of 10 views' focals are left to Eq. 2" in out) == (solver == "lm")
        assert (report["solver_choice"] is not None) == (solver == "lm")
    assert main(["run", str(tmp_path / "many.npz"), "--out", str(tmp_path / "kept"), "--quiet", "--solver", "adam",
                 "--ba-iterations", "30", "--ga-iterations", "30"]) == 0
    assert json.loads((tmp_path / "kept" / "report.json").read_text())["solver"]["bundle_adjustment"] == "adam"


def test_bad_threshold_is_one_clear_line(tmp_path, capsys):
    scene_file = tmp_path / "s.npz"
    assert main(["synth", "--preset", "orbit-small", "--views", "6", "--out", str(scene_file)]) == 0
    assert main(["run", str(scene_file), "--out", str(tmp_path / "o"), "--conf-threshold", "-1", "--quiet"]) == 2
    assert "argument --conf-threshold: expected a finite number > 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_pruning_words_say_n_a_where_precision_or_recall_is_0_over_0():
    """Issue 26: the demo printed "precision 1.00, recall 0.00" for a method that pruned nothing."""
    from gmsfm_lite.cli import pruning_words
    from gmsfm_lite.metrics import pruning_precision_recall

    def words(pruned, planted):
        pruned, planted = np.array(pruned, bool), np.array(planted, bool)
        p, r = pruning_precision_recall(pruned, planted)
        return pruning_words({"precision": p, "recall": r, "n_pruned": int(pruned.sum()),
                              "n_planted": int(planted.sum())})

    assert words([0, 0, 0], [0, 0, 0]) == "nothing planted, nothing pruned"
    assert words([0, 0, 0], [1, 1, 0]) == "nothing pruned, 2 planted views kept (precision n/a, recall 0.00)"
    assert words([1, 0, 0], [0, 0, 0]).startswith("1 pruned, nothing planted (precision 0.00")
    assert words([1, 1, 0], [1, 0, 1]) == "2 pruned, 2 planted, precision 0.50, recall 0.50"


def test_the_demo_says_why_g_mast3r_sfm_ends_above_on_a_clean_scene():
    from types import SimpleNamespace

    from gmsfm_lite.cli import _demo_clean_scene_note

    def run(rre, pruned=0, gvp=None):
        recon = SimpleNamespace(pruned=np.arange(4) < pruned)
        return SimpleNamespace(reconstruction=recon, metrics={"paper": {"rre_mean": rre}}, gvp=gvp)

    gvp = SimpleNamespace(edge_pairs=np.array([True, False, True]), config=SimpleNamespace(conf_threshold=1000.0))
    scene = SimpleNamespace(n_pairs=3)
    note = _demo_clean_scene_note({"mast3r-sfm": run(0.191), "g-mast3r-sfm": run(0.366, gvp=gvp)}, scene)
    assert "2 of 3 pairs" in note and "0.37° against 0.19°" in note and "not a failure of GVP" in note
    assert _demo_clean_scene_note({"mast3r-sfm": run(0.5), "g-mast3r-sfm": run(0.366, gvp=gvp)}, scene) is None
    assert _demo_clean_scene_note({"mast3r-sfm": run(0.1), "g-mast3r-sfm": run(0.4, 3, gvp)}, scene) is None
