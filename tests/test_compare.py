"""Real images end to end: our methods beside COLMAP, and the ETH3D protocol on an ETH3D-layout scene."""

import json
from dataclasses import replace

import pytest

from gmsfm_lite.cli import main
from gmsfm_lite.compare import compare_imageset, table
from gmsfm_lite.datasets import load_dataset, multi_camera_set, write_eth3d_layout
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.frontends.classical import ClassicalConfig
from gmsfm_lite.pipeline import PipelineConfig


@pytest.fixture(scope="module")
def lund(shared_data):
    return load_dataset(shared_data / "colmap" / "lund_door", max_side=480)


def test_compare_lists_every_method_with_its_metrics(lund, tmp_path):
    pytest.importorskip("pycolmap", reason="pycolmap not installed (pip install gmsfm-lite[colmap])")
    rows = compare_imageset(lund, methods=("g-mast3r-sfm",), workdir=tmp_path / "colmap", keep_results=True)
    assert set(rows) == {"g-mast3r-sfm", "colmap"}
    # lund_door at 480 px, true K. Measured (torch threads 1 and 2, ClassicalConfig and MSOConfig seeds 0-2):
    # ours AUC@5 97.88 and RRE 0.025° in every run; COLMAP 99.7-100.0 and 0.038-0.050°. At 12 views (66 pairs)
    # one pair crossing a 1° step of the AUC moves it by 0.3 points: the bounds leave three such pairs each
    # (COLMAP's own spread, 0.3, once more), and 4x the RRE
    bounds = {"g-mast3r-sfm": (97.0, 0.1), "colmap": (98.5, 0.2)}
    for name, row in rows.items():
        m = row["metrics"]["paper"]
        assert row["registered"] == 12 and row["seconds"] > 0
        auc_min, rre_max = bounds[name]
        assert m["auc5"] > auc_min and m["rre_mean"] < rre_max, (name, m)
    assert "| colmap |" in table(rows)
    ours = rows["g-mast3r-sfm"]  # keep_results: what a 3D view of each method needs
    assert ours["result"].reconstruction.n_registered == 12 and ours["scene"].n_views == 12
    assert rows["colmap"]["reconstruction"].n_registered == 12


def test_colmap_beside_our_methods_changes_none_of_our_numbers(lund, tmp_path, capfd):
    pytest.importorskip("pycolmap", reason="pycolmap not installed (pip install gmsfm-lite[colmap])")
    few = lund.subset(range(0, 12, 2))
    args = dict(methods=("mast3r-sfm",), frontend=ClassicalConfig(max_side=240, max_keypoints=512))
    one = compare_imageset(few, workdir=tmp_path / "one", **args)
    two = compare_imageset(few, workdir=tmp_path / "two", workers=2, **args)
    assert list(two) == ["mast3r-sfm", "colmap"]
    assert two["mast3r-sfm"]["metrics"] == one["mast3r-sfm"]["metrics"]
    assert two["colmap"]["registered"] == 6 and two["colmap"]["metrics"]["paper"]["auc5"] > 80
    assert "Registering image" not in capfd.readouterr().err   # no progress asked: COLMAP's own log is off too
    with pytest.raises(ConfigError, match="workers"):
        compare_imageset(few, workers=0, **args)


def test_eth3d_layout_runs_end_to_end_through_the_cli(lund, tmp_path, capsys):
    root = tmp_path / "eth3d"
    write_eth3d_layout(lund.subset(range(8)), root, "lund_door_eth3d")
    out = tmp_path / "report"
    assert main(["eth3d", "--root", str(root), "--out", str(out), "--no-colmap", "--methods", "mast3r-sfm+gvp",
                 "--max-side", "480", "--quiet"]) == 0
    report = json.loads((out / "eth3d.json").read_text())
    assert report["scenes"] == ["lund_door_eth3d"]
    row = report["per_scene"]["lund_door_eth3d"]["mast3r-sfm+gvp"]
    assert row["registered"] == 8 and row["metrics"]["paper"]["auc5"] > 80
    assert "lund_door_eth3d" in (out / "eth3d.md").read_text()
    assert "mast3r-sfm+gvp" in capsys.readouterr().out


def test_several_cameras_from_the_images_end_within_five_points_of_the_calibrated_run(shared_data, tmp_path):
    # issue 27: every templeRing view its own camera (cropped about its true principal point to 0.6-1.0 of
    # its size and resized to a long side of 320-640 px, seed 0), G-MASt3R-SfM with LM. No view can sweep
    # its own focal: the front end sweeps one field of view for them all, Eq. 2 refines a focal per view.
    # Measured this way (1 and 2 torch threads alike): AUC@5 96.1 from the images, every focal within 1.9 %
    # after Eq. 2 (the start: -18 % to +28 %); the same draw through its ETH3D layout, 95.2 against 96.1
    # calibrated, within 2.6 % (docs/real-images.md, 'Several cameras')
    import numpy as np

    images = multi_camera_set(load_dataset(shared_data / "middlebury" / "templeRing"), tmp_path, seed=0,
                              about="principal-point")
    base = PipelineConfig()
    lm = replace(base, ba=replace(base.ba, solver="lm"), alignment=replace(base.alignment, solver="lm"))
    rows = {mode: compare_imageset(images, methods=("g-mast3r-sfm",), intrinsics=mode, config=lm, colmap=False,
                                   keep_results=True)["g-mast3r-sfm"] for mode in ("gt", "auto")}
    auc = {mode: row["metrics"]["paper"]["auc5"] for mode, row in rows.items()}
    truth = images.gt_K[:, 0, 0]
    start = rows["auto"]["scene"].intrinsics_K[:, 0, 0] / truth - 1
    end = rows["auto"]["result"].reconstruction.K[:, 0, 0] / truth - 1
    assert auc["gt"] > 90 and auc["auto"] >= auc["gt"] - 5, auc
    assert np.abs(start).max() > 0.1  # the start is far off: Eq. 2 found the focals
    assert np.abs(end).max() < 0.03, np.round(100 * end, 1)


def test_compare_says_which_solver_ran_each_equation(lund, tmp_path, capsys):
    # lund_door re-written without EXIF: a camera known only by its files' size, so --solver auto takes LM
    # for Eq. 2 (docs/real-images.md); the line after the table says so, and --solver adam is obeyed
    write_eth3d_layout(lund.subset(range(6)), tmp_path, "lund6")
    args = ["compare", str(tmp_path / "lund6"), "--no-colmap", "--methods", "mast3r-sfm", "--intrinsics", "auto",
            "--max-side", "240", "--quiet"]
    assert main(args) == 0
    assert "solver, Eq. 1 / Eq. 2: mast3r-sfm adam / lm" in capsys.readouterr().out
    assert main(args + ["--solver", "adam"]) == 0
    assert "solver, Eq. 1 / Eq. 2: mast3r-sfm adam / adam" in capsys.readouterr().out
