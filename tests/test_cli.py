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
