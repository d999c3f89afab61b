"""End to end: run a method, write the output folder, read it back."""

import json

import numpy as np
import pytest

from gmsfm_lite import export
from gmsfm_lite.cli import main
from gmsfm_lite.colmap_io import read_colmap_text
from gmsfm_lite.errors import ConfigError, OutputExistsError, ReconstructionError
from gmsfm_lite.export import write_outputs
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import load_saved_scene


@pytest.fixture(scope="module")
def small_run():
    scene = load_saved_scene("orbit-small")
    return scene, run(scene, "mast3r-sfm")


def test_run_returns_reconstruction_history_timings_metrics(small_run):
    scene, result = small_run
    assert result.reconstruction.registered.all()
    assert len(result.history["ga_loss"]) == 500 and len(result.history["ba_error"]) == 500
    assert set(result.timings) >= {"global_alignment", "bundle_adjustment", "total"}
    assert result.metrics["paper"]["auc5"] > 90
    assert len(result.reconstruction.points3d) > 100


def test_outputs_folder_and_colmap_model_round_trip(small_run, tmp_path):
    scene, result = small_run
    out = write_outputs(result, scene, tmp_path / "out")
    assert sorted(p.name for p in out.iterdir()) == [".gmsfm-lite-output", "colmap", "points.ply", "report.json",
                                                     "scene.glb"]
    report = json.loads((out / "report.json").read_text())
    assert report["method"] == "mast3r-sfm" and report["registered"] == list(scene.view_names)
    assert report["metrics"]["paper"]["rre_mean"] == pytest.approx(result.metrics["paper"]["rre_mean"])
    model = read_colmap_text(out / "colmap")
    by_name = model.image_by_name()
    for v, name in enumerate(scene.view_names):
        np.testing.assert_allclose(by_name[name].cam_from_world, result.reconstruction.cam_from_world[v], atol=1e-9)
        np.testing.assert_allclose(model.cameras[by_name[name].camera_id].K, result.reconstruction.K[v], atol=1e-6)
    assert len(model.points3d) == len(result.reconstruction.points3d)


def test_pycolmap_reads_the_exported_model(small_run, tmp_path):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap not installed (pip install gmsfm-lite[colmap])")
    scene, result = small_run
    out = write_outputs(result, scene, tmp_path / "out")
    rec = pycolmap.Reconstruction(str(out / "colmap"))
    assert rec.num_reg_images() == scene.n_views
    assert rec.num_points3D() == len(result.reconstruction.points3d)
    image = next(iter(rec.images.values()))
    v = list(scene.view_names).index(image.name)
    M = image.cam_from_world().matrix()
    np.testing.assert_allclose(M, result.reconstruction.cam_from_world[v][:3], atol=1e-6)
    assert rec.compute_mean_reprojection_error() < 3.0


def test_refuses_to_overwrite_and_crash_leaves_nothing(small_run, tmp_path, monkeypatch):
    scene, result = small_run
    out = tmp_path / "out"
    write_outputs(result, scene, out)
    with pytest.raises(OutputExistsError):
        write_outputs(result, scene, out)
    before = (out / "report.json").read_text()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(export, "write_ply", boom)
    with pytest.raises(RuntimeError):
        write_outputs(result, scene, out, overwrite=True)
    assert (out / "report.json").read_text() == before, "a failed overwrite must leave the old output intact"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"], "no temporary folder may be left behind"
    with pytest.raises(RuntimeError):
        write_outputs(result, scene, tmp_path / "fresh")
    assert not (tmp_path / "fresh").exists()


def test_unknown_method_is_refused():
    with pytest.raises(ConfigError, match="unknown method"):
        run(load_saved_scene("orbit-small"), "colmap-magic")


@pytest.mark.parametrize("method", ["mast3r-sfm", "g-mast3r-sfm"])
def test_a_scene_without_matches_is_refused_in_words(method):
    one_view = load_saved_scene("orbit-small").subset([0])
    with pytest.raises(ReconstructionError, match="1 view.* no match between any two"):
        run(one_view, method)


def test_cli_run_and_same_result_twice(tmp_path, capsys):
    scene_file = tmp_path / "s.npz"
    assert main(["synth", "--preset", "orbit-small", "--seed", "1", "--views", "6", "--out", str(scene_file)]) == 0
    args = ["run", str(scene_file), "--method", "mast3r-sfm", "--ga-iterations", "60", "--ba-iterations", "60", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "a")]) == 2  # exists
    assert "--overwrite" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "report.json").read_text())
    b = json.loads((tmp_path / "b" / "report.json").read_text())
    a.pop("timings_s"), b.pop("timings_s")
    assert a == b


def test_lm_for_eq2_only_where_most_focals_are_left_to_it_and_the_config_asks():
    from dataclasses import replace

    from gmsfm_lite.pipeline import solver_for
    from gmsfm_lite.scene import FOCAL_LEFT_TO_EQ2

    scene = load_saved_scene("orbit-small")
    assert not scene.focal_left_to_eq2().any()                       # no intrinsics_source: nothing left
    marked = np.array([f"prior kept (1.20 x the long side): the images could not decide (few tracks); "
                       f"{FOCAL_LEFT_TO_EQ2}"] * 5 + ["exif"] * 5)
    half = scene.replace(intrinsics_K=scene.gt_K.copy(), intrinsics_source=marked)
    assert half.focal_left_to_eq2().tolist() == [True] * 5 + [False] * 5
    auto = PipelineConfig(lm_where_focals_unknown=True)
    chosen, why = solver_for(half, auto)
    assert chosen.ba.solver == "lm" and chosen.alignment.solver == auto.alignment.solver and "5 of 10" in why
    assert solver_for(half, PipelineConfig()) == (PipelineConfig(), None)          # the library: as told
    assert solver_for(scene, auto) == (auto, None)                                 # focals known: Adam
    shared = replace(auto, ba=replace(auto.ba, shared_focal=True))                 # LM has no shared focal
    assert solver_for(half, shared) == (shared, None)
    fewer = half.replace(intrinsics_source=np.where(np.arange(10) < 4, marked, "exif"))
    assert solver_for(fewer, auto)[1] is None                                      # 4 of 10: under half
