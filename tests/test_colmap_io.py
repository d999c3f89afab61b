"""COLMAP models written and read back: text, binary, and pycolmap as the independent reader/writer."""

import dataclasses

import numpy as np
import pytest

from gmsfm_lite.alignment import AlignmentConfig
from gmsfm_lite.bundle_adjustment import BAConfig
from gmsfm_lite.colmap_io import read_colmap, read_colmap_binary, read_colmap_text, write_colmap, write_colmap_binary, write_colmap_text
from gmsfm_lite.errors import DatasetError, GmsfmError
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import load_saved_scene


@pytest.fixture(scope="module")
def small():
    scene = load_saved_scene("orbit-small")
    config = PipelineConfig(alignment=AlignmentConfig(iterations=60), ba=BAConfig(iterations=30))
    return scene, run(scene, "mast3r-sfm", config).reconstruction


def assert_same_model(a, b):
    assert sorted(a.image_by_name()) == sorted(b.image_by_name())
    for name, im in a.image_by_name().items():
        other = b.image_by_name()[name]
        np.testing.assert_allclose(im.cam_from_world, other.cam_from_world, atol=1e-9)
        np.testing.assert_allclose(a.cameras[im.camera_id].K, b.cameras[other.camera_id].K, atol=1e-6)
        np.testing.assert_allclose(im.xy, other.xy, atol=1e-5)
        np.testing.assert_array_equal(im.point3d_ids >= 0, other.point3d_ids >= 0)
    order_a, order_b = np.argsort(a.point_ids), np.argsort(b.point_ids)
    np.testing.assert_allclose(a.points3d[order_a], b.points3d[order_b], atol=1e-6)


def test_binary_and_text_models_hold_the_same_reconstruction(small, tmp_path):
    scene, recon = small
    write_colmap_text(recon, scene, tmp_path / "txt")
    write_colmap_binary(recon, scene, tmp_path / "bin")
    text, binary = read_colmap_text(tmp_path / "txt"), read_colmap_binary(tmp_path / "bin")
    assert len(binary.images) == scene.n_views and len(binary.points3d) == len(recon.points3d) > 100
    assert_same_model(text, binary)
    v = 2
    np.testing.assert_allclose(binary.image_by_name()[scene.view_names[v]].cam_from_world, recon.cam_from_world[v],
                               atol=1e-9)
    assert_same_model(read_colmap(tmp_path / "bin"), read_colmap(tmp_path / "txt"))


def test_names_with_white_space_go_to_the_binary_model(small, tmp_path):
    scene, recon = small
    names = np.array([f"IMG {k:04d}.jpg" for k in range(scene.n_views)])
    recon = dataclasses.replace(recon, view_names=names)
    with pytest.raises(GmsfmError, match="white space"):
        write_colmap_text(recon, scene, tmp_path / "refused")
    assert write_colmap(recon, scene, tmp_path / "m") == "binary"
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["cameras.bin", "images.bin", "points3D.bin"]
    assert sorted(read_colmap(tmp_path / "m").image_by_name()) == sorted(names.tolist())
    assert write_colmap(small[1], scene, tmp_path / "plain") == "text"


def test_truncated_binary_model_names_its_file(small, tmp_path):
    scene, recon = small
    write_colmap_binary(recon, scene, tmp_path)
    data = (tmp_path / "images.bin").read_bytes()
    (tmp_path / "images.bin").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="images.bin is truncated"):
        read_colmap_binary(tmp_path)
    (tmp_path / "cameras.bin").unlink()
    with pytest.raises(DatasetError, match="missing: .*cameras.bin"):
        read_colmap(tmp_path)


def test_pycolmap_reads_our_binary_and_we_read_its(small, tmp_path):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap not installed (pip install gmsfm-lite[colmap])")
    scene, recon = small
    recon = dataclasses.replace(recon, view_names=np.array([f"view {k}.png" for k in range(scene.n_views)]))
    write_colmap_binary(recon, scene, tmp_path / "ours")
    theirs = pycolmap.Reconstruction(str(tmp_path / "ours"))
    assert theirs.num_reg_images() == scene.n_views and theirs.num_points3D() == len(recon.points3d)
    image = next(im for im in theirs.images.values() if im.name == "view 3.png")
    np.testing.assert_allclose(image.cam_from_world().matrix(), recon.cam_from_world[3][:3], atol=1e-6)
    assert theirs.compute_mean_reprojection_error() < 5.0
    (tmp_path / "pycolmap").mkdir()
    theirs.write_binary(str(tmp_path / "pycolmap"))
    assert_same_model(read_colmap_binary(tmp_path / "pycolmap"), read_colmap_binary(tmp_path / "ours"))
