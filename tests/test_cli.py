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


def test_errors_are_one_clear_line(tmp_path, capsys):
    assert main(["synth", "--preset", "nope", "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gmsfm-lite: error:") and "unknown preset" in err
    assert not (tmp_path / "x.npz").exists()


def test_run_options_reach_the_pipeline_config():
    from gmsfm_lite.cli import _pipeline_config, build_parser

    args = build_parser().parse_args(["run", "s.npz", "--out", "o", "--ba-iterations", "120",
                                      "--conf-threshold", "250", "--separation-threshold", "2.5"])
    cfg = _pipeline_config(args)
    assert cfg.ba.iterations == 120 and cfg.mso.i_max == 120  # one budget for single-stage BA and MSO
    assert cfg.gvp.conf_threshold == 250 and cfg.gvp.separation_threshold == 2.5
    default = _pipeline_config(build_parser().parse_args(["run", "s.npz", "--out", "o"]))
    assert default.mso.i_max == 500 and default.gvp.conf_threshold == 1000


def test_bad_threshold_is_one_clear_line(tmp_path, capsys):
    scene_file = tmp_path / "s.npz"
    assert main(["synth", "--preset", "orbit-small", "--views", "6", "--out", str(scene_file)]) == 0
    assert main(["run", str(scene_file), "--out", str(tmp_path / "o"), "--conf-threshold", "-1", "--quiet"]) == 2
    assert "argument --conf-threshold: expected a finite number > 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
