"""Loaders of real image sets (Middlebury, COLMAP, ETH3D, folders) and their pixel maths.

Every loader is tested on files the test writes itself; lund_door (through
``shared_data``) adds checks on real data and skips without it.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

from gmsfm_lite.datasets import (ETH3D_TRAINING_SCENES, ImageSet, detect_dataset, eth3d_subsample, load_colmap_dataset,
                                 load_dataset, load_eth3d_scene, load_images_folder, load_middlebury, list_eth3d_scenes,
                                 resized_size, scale_intrinsics, write_eth3d_layout)
from gmsfm_lite.errors import ConfigError, DatasetError
from gmsfm_lite.geometry import axis_angle_to_rotmat_np, intrinsics_matrix, rigid_matrix, rotmat_to_quat_wxyz


def texture(rng, w, h):
    """A random blob texture SIFT can find keypoints in. (h, w, 3) uint8."""
    small = rng.uniform(0, 255, (max(2, h // 6), max(2, w // 6))).astype(np.float32)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2)


def random_poses(rng, n):
    R = axis_angle_to_rotmat_np(rng.normal(0, 0.3, (n, 3)))
    return rigid_matrix(R, rng.normal(0, 1, (n, 3)))


def synthetic_imageset(tmp_path, rng, n=5, size=(64, 48), ext=".png"):
    folder = tmp_path / "src"
    folder.mkdir(parents=True, exist_ok=True)
    paths, names = [], []
    for k in range(n):
        name = f"img_{k:03d}{ext}"
        cv2.imwrite(str(folder / name), texture(rng, *size))
        paths.append(str(folder / name))
        names.append(name)
    w, h = size
    K = np.stack([intrinsics_matrix(60 + k, 61 + k, (w - 1) / 2 + 0.3, (h - 1) / 2 - 0.2) for k in range(n)])
    sizes = np.tile(size, (n, 1))
    return ImageSet(paths=np.array(paths), names=np.array(names), image_sizes=sizes, original_sizes=sizes,
                    gt_K=K, gt_cam_from_world=random_poses(rng, n), gt_points3d=rng.normal(0, 1, (7, 3)),
                    gt_distortion=np.zeros((n, 8)), source="test set")


# ----------------------------------------------------------------------------- pixel maths


def test_scale_intrinsics_moves_pixel_centres():
    K = intrinsics_matrix(500.0, 510.0, 319.5, 239.5)
    X = np.array([0.3, -0.2, 2.0])
    x = (K @ X)[:2] / X[2]
    sx, sy = 0.25, 0.3
    x2 = (scale_intrinsics(K, sx, sy) @ X)[:2] / X[2]
    np.testing.assert_allclose(x2, [(x[0] + 0.5) * sx - 0.5, (x[1] + 0.5) * sy - 0.5], atol=1e-12)
    # a centred principal point stays centred: ((W-1)/2 + 0.5) s - 0.5 = (W s - 1) / 2
    np.testing.assert_allclose(scale_intrinsics(K, 0.5, 0.5)[:2, 2], [(320 - 1) / 2, (240 - 1) / 2])
    # two steps compose to one
    np.testing.assert_allclose(scale_intrinsics(scale_intrinsics(K, 0.5, 0.4), 0.5, 0.5),
                               scale_intrinsics(K, 0.25, 0.2), atol=1e-12)


def test_resized_size_keeps_aspect_and_never_upscales():
    assert resized_size(6048, 4032, 640) == (640, 427)
    assert resized_size(1296, 1936, 640) == (428, 640)
    assert resized_size(640, 480, 640) == (640, 480)
    assert resized_size(320, 240, 640) == (320, 240)


def test_downscaled_intrinsics_follow_cv2_resize():
    """A blob drawn at a known sub-pixel spot lands where the scaled K says after cv2.resize."""
    w, h, x0, y0 = 400, 300, 123.3, 77.8
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 6.0**2))
    small = cv2.resize(img, (100, 75), interpolation=cv2.INTER_AREA)
    sy, sx = np.mgrid[0:75, 0:100]
    cx, cy = (small * sx).sum() / small.sum(), (small * sy).sum() / small.sum()
    K = scale_intrinsics(intrinsics_matrix(1.0, 1.0, x0, y0), 100 / w, 75 / h)  # the blob as a principal point
    assert abs(cx - K[0, 2]) < 0.02 and abs(cy - K[1, 2]) < 0.02
    assert abs(cx - (x0 / 4)) > 0.3  # the naive x * s would be 0.375 px off


def test_imageset_downscale_reads_images_at_the_working_size(tmp_path, rng):
    images = synthetic_imageset(tmp_path, rng, n=2, size=(64, 48))
    small = images.downscaled(32)
    assert small.image_sizes.tolist() == [[32, 24], [32, 24]]
    assert small.read_image(0).shape == (24, 32, 3) and small.read_image(1, gray=True).shape == (24, 32)
    np.testing.assert_allclose(small.gt_K[0], scale_intrinsics(images.gt_K[0], 0.5, 0.5))
    assert small.downscaled(32) is small and images.downscaled(None) is images
    assert small.downscaled(64).image_sizes.tolist() == [[32, 24], [32, 24]]  # never back up
    np.testing.assert_allclose(small.downscaled(16).gt_K[1], scale_intrinsics(images.gt_K[1], 0.25, 0.25))


def test_imageset_refuses_repeated_names(tmp_path, rng):
    images = synthetic_imageset(tmp_path, rng, n=2)
    with pytest.raises(DatasetError, match="unique"):
        ImageSet(paths=images.paths, names=np.array(["a", "a"]), image_sizes=images.image_sizes,
                 original_sizes=images.original_sizes)


def test_read_image_checks_the_size_the_calibration_claims(tmp_path, rng):
    images = synthetic_imageset(tmp_path, rng, n=1)
    wrong = ImageSet(paths=images.paths, names=images.names, image_sizes=[[80, 60]], original_sizes=[[80, 60]])
    with pytest.raises(DatasetError, match="64x48 but its calibration says 80x60"):
        wrong.read_image(0)


def test_foreign_views_are_flagged_and_have_unknown_poses(tmp_path, rng):
    ours = synthetic_imageset(tmp_path / "a", rng, n=4)
    theirs = synthetic_imageset(tmp_path / "b", rng, n=5)
    mixed = ours.with_foreign_views(theirs, 3)
    assert mixed.n_views == 7 and mixed.gt_outlier.tolist() == [False] * 4 + [True] * 3
    assert np.isnan(mixed.gt_cam_from_world[4:]).all() and np.isfinite(mixed.gt_cam_from_world[:4]).all()
    # picks spread over the other set; a name we already have gets a prefix, a new one does not
    assert mixed.names[4:].tolist() == ["mixin/img_000.png", "mixin/img_002.png", "img_004.png"]
    np.testing.assert_allclose(mixed.gt_K[4:], theirs.gt_K[[0, 2, 4]])
    with pytest.raises(ConfigError, match="mix-in count"):
        ours.with_foreign_views(theirs, 6)


def test_relative_paths_are_relative_to_the_scene_file(tmp_path, rng):
    images = synthetic_imageset(tmp_path, rng, n=2)
    rel = images.relative_paths(tmp_path / "out" / "scene.npz")
    assert rel[0] == "../src/img_000.png"
    assert (tmp_path / "out" / rel[1]).resolve() == Path(images.paths[1])


# ----------------------------------------------------------------------------- Middlebury


def write_par(folder, rng, n=3, count=None):
    folder.mkdir(exist_ok=True)
    K = intrinsics_matrix(1520.4, 1525.9, 302.32, 246.87)
    T = random_poses(rng, n)
    lines = [str(n if count is None else count)]
    for k in range(n):
        name = f"v{k:04d}.png"
        cv2.imwrite(str(folder / name), texture(rng, 40, 30))
        lines.append(" ".join([name] + [f"{x:.17g}" for x in (*K.ravel(), *T[k, :3, :3].ravel(), *T[k, :3, 3])]))
    (folder / "toy_par.txt").write_text("\n".join(lines) + "\n")
    return K, T


def test_load_middlebury_reads_calibration_without_shift(tmp_path, rng):
    K, T = write_par(tmp_path / "mb", rng)
    for path in (tmp_path / "mb", tmp_path / "mb" / "toy_par.txt"):
        images = load_middlebury(path)
        assert images.names.tolist() == ["v0000.png", "v0001.png", "v0002.png"]
        assert images.image_sizes.tolist() == [[40, 30]] * 3
        np.testing.assert_allclose(images.gt_K, np.broadcast_to(K, (3, 3, 3)))  # no 0.5 px shift
        np.testing.assert_allclose(images.gt_cam_from_world, T, atol=1e-12)
    assert detect_dataset(tmp_path / "mb") == "middlebury"
    half = load_middlebury(tmp_path / "mb", max_side=20)
    np.testing.assert_allclose(half.gt_K[0], scale_intrinsics(K, 0.5, 0.5))


def test_load_middlebury_names_what_is_wrong(tmp_path, rng):
    write_par(tmp_path / "mb", rng, n=2, count=3)
    with pytest.raises(DatasetError, match="announces 3 images but 2"):
        load_middlebury(tmp_path / "mb")
    write_par(tmp_path / "mb", rng, n=2)
    (tmp_path / "mb" / "v0001.png").unlink()
    with pytest.raises(DatasetError, match="missing"):
        load_middlebury(tmp_path / "mb")
    lines = (tmp_path / "mb" / "toy_par.txt").read_text().splitlines()
    tok = lines[1].split()
    tok[10] = "3.0"  # r11: no longer a rotation
    (tmp_path / "mb" / "toy_par.txt").write_text("\n".join([lines[0], " ".join(tok), lines[2]]) + "\n")
    cv2.imwrite(str(tmp_path / "mb" / "v0001.png"), texture(rng, 40, 30))
    with pytest.raises(DatasetError, match="not a rotation"):
        load_middlebury(tmp_path / "mb")


def test_templering_loads_47_calibrated_views(shared_data):
    images = load_middlebury(shared_data / "middlebury" / "templeRing")
    assert images.n_views == 47 and images.image_sizes.tolist() == [[640, 480]] * 47
    np.testing.assert_allclose(images.gt_K[0], intrinsics_matrix(1520.4, 1525.9, 302.32, 246.87))
    R = images.gt_cam_from_world[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


# ----------------------------------------------------------------------------- COLMAP


def write_colmap_model(folder, names, K_colmap, T, model="SIMPLE_RADIAL", extra="-0.03", points=None):
    folder.mkdir(parents=True, exist_ok=True)
    w, h = 64, 48
    f, cx, cy = K_colmap
    (folder / "cameras.txt").write_text(f"# cameras\n1 {model} {w} {h} {f} {cx} {cy} {extra}\n")
    rows = ["# images"]
    for k, name in enumerate(names):
        q = rotmat_to_quat_wxyz(T[k, :3, :3])
        rows.append(f"{k + 10} " + " ".join(f"{x:.17g}" for x in (*q, *T[k, :3, 3])) + f" 1 {name}")
        rows.append("10.5 20.5 -1 30 40 7")
    (folder / "images.txt").write_text("\n".join(rows) + "\n\n")  # a stray blank line at the end, too
    pts = points if points is not None else np.zeros((0, 3))
    (folder / "points3D.txt").write_text("# points\n" + "".join(
        f"{q + 1} {x} {y} {z} 1 2 3 0.5 10 1\n" for q, (x, y, z) in enumerate(pts)))


def test_load_colmap_dataset_shifts_the_principal_point_and_sorts_by_name(tmp_path, rng):
    (tmp_path / "images").mkdir()
    names = ["b.png", "a.png", "c.png"]
    for s in names:
        cv2.imwrite(str(tmp_path / "images" / s), texture(rng, 64, 48))
    T = random_poses(rng, 3)
    pts = rng.normal(size=(4, 3))
    write_colmap_model(tmp_path / "sparse" / "0", names, (70.0, 32.0, 24.0), T, points=pts)
    images = load_colmap_dataset(tmp_path / "images", tmp_path / "sparse" / "0")
    assert images.names.tolist() == ["a.png", "b.png", "c.png"]
    np.testing.assert_allclose(images.gt_K[0], intrinsics_matrix(70.0, 70.0, 31.5, 23.5))
    np.testing.assert_allclose(images.gt_cam_from_world, T[[1, 0, 2]], atol=1e-9)
    np.testing.assert_allclose(images.gt_distortion[0], [-0.03, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(images.gt_points3d, pts)
    assert detect_dataset(tmp_path) == "colmap"
    assert load_dataset(tmp_path).names.tolist() == images.names.tolist()
    (tmp_path / "images" / "c.png").unlink()
    with pytest.raises(DatasetError, match="c.png .* is not in"):
        load_colmap_dataset(tmp_path / "images", tmp_path / "sparse" / "0")


def test_colmap_dataset_with_a_binary_model_only(tmp_path, rng):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap not installed (pip install gmsfm-lite[colmap])")
    (tmp_path / "images").mkdir()
    names = ["b.png", "a.png", "c.png"]
    for s in names:
        cv2.imwrite(str(tmp_path / "images" / s), texture(rng, 64, 48))
    T = random_poses(rng, 3)
    write_colmap_model(tmp_path / "text", names, (70.0, 32.0, 24.0), T)
    images_txt = tmp_path / "text" / "images.txt"  # without the observations, whose tracks pycolmap would check
    images_txt.write_text("\n".join(line if k % 2 == 0 else "" for k, line in
                                    enumerate(images_txt.read_text().splitlines()[1:])) + "\n")
    (tmp_path / "sparse" / "0").mkdir(parents=True)
    pycolmap.Reconstruction(str(tmp_path / "text")).write_binary(str(tmp_path / "sparse" / "0"))
    assert not list((tmp_path / "sparse" / "0").glob("*.txt"))
    assert detect_dataset(tmp_path) == "colmap"
    images = load_dataset(tmp_path)
    expected = load_colmap_dataset(tmp_path / "images", tmp_path / "text")
    assert images.names.tolist() == ["a.png", "b.png", "c.png"]
    np.testing.assert_allclose(images.gt_cam_from_world, expected.gt_cam_from_world, atol=1e-9)
    np.testing.assert_allclose(images.gt_K, expected.gt_K)
    np.testing.assert_allclose(images.gt_distortion, expected.gt_distortion)


def test_lund_door_distortion_is_opencvs_k1(shared_data):
    """Projecting the true points with gt_K and gt_distortion through OpenCV hits COLMAP's observations."""
    from gmsfm_lite.colmap_io import read_colmap_text

    root = shared_data / "colmap" / "lund_door"
    images = load_dataset(root)
    model = read_colmap_text(root / "colmap_ground_truth")
    by_name = model.image_by_name()
    point_row = {int(i): r for r, i in enumerate(model.point_ids)}
    v = 0
    im = by_name[images.names[v]]
    seen = im.point3d_ids >= 0
    X = model.points3d[[point_row[int(i)] for i in im.point3d_ids[seen]]]
    T = images.gt_cam_from_world[v]
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    with_dist = cv2.projectPoints(X, rvec, T[:3, 3], images.gt_K[v], images.gt_distortion[v])[0].reshape(-1, 2)
    without = cv2.projectPoints(X, rvec, T[:3, 3], images.gt_K[v], np.zeros(5))[0].reshape(-1, 2)
    err = np.linalg.norm(with_dist - im.xy[seen], axis=1)
    err0 = np.linalg.norm(without - im.xy[seen], axis=1)
    assert np.median(err) < 0.5 and np.percentile(err0, 90) > 3.0  # the radial term matters at full size


# ----------------------------------------------------------------------------- ETH3D


def test_eth3d_protocol_keeps_every_second_image_above_50():
    assert len(eth3d_subsample(50)) == 50
    assert eth3d_subsample(51).tolist() == list(range(0, 51, 2))
    assert len(eth3d_subsample(76)) == 38  # the largest ETH3D training scene
    assert len(eth3d_subsample(300, 50)) <= 50
    assert len(ETH3D_TRAINING_SCENES) == 13 and "relief_2" in ETH3D_TRAINING_SCENES


def test_eth3d_layout_round_trip_with_the_protocol(tmp_path, rng):
    images = synthetic_imageset(tmp_path, rng, n=53, size=(32, 24))
    scene_dir = write_eth3d_layout(images, tmp_path / "eth3d", "delivery_area")
    assert (scene_dir / "images" / "dslr_images_undistorted" / "img_000.JPG").is_file()
    assert (scene_dir / "dslr_calibration_undistorted" / "cameras.txt").read_text().count("PINHOLE") == 53
    write_eth3d_layout(images.subset(range(3)), tmp_path / "eth3d", "my_scene")
    (tmp_path / "eth3d" / "not_a_scene").mkdir()
    assert list_eth3d_scenes(tmp_path / "eth3d") == ["delivery_area", "my_scene"]
    assert detect_dataset(scene_dir) == "eth3d"
    with pytest.raises(DatasetError, match="several ETH3D scenes"):
        detect_dataset(tmp_path / "eth3d")

    loaded = load_eth3d_scene(scene_dir)
    keep = np.arange(0, 53, 2)
    assert loaded.n_views == 27
    assert loaded.names[0] == "dslr_images_undistorted/img_000.JPG"
    np.testing.assert_allclose(loaded.gt_K, images.gt_K[keep], atol=1e-9)
    np.testing.assert_allclose(loaded.gt_cam_from_world, images.gt_cam_from_world[keep], atol=1e-9)
    np.testing.assert_allclose(loaded.gt_points3d, images.gt_points3d, atol=1e-8)
    assert load_eth3d_scene(scene_dir, max_images=None).n_views == 53
    small = load_eth3d_scene(scene_dir, max_side=16)
    assert small.image_sizes[0].tolist() == [16, 12] and small.read_image(0).shape == (12, 16, 3)


def test_eth3d_layout_from_lund_door_undistorts(shared_data, tmp_path):
    lund = load_dataset(shared_data / "colmap" / "lund_door", max_side=320).subset([0, 5])
    scene_dir = write_eth3d_layout(lund, tmp_path, "lund_door")
    loaded = load_eth3d_scene(scene_dir)
    assert loaded.names.tolist() == ["dslr_images_undistorted/DSC_0001.JPG", "dslr_images_undistorted/DSC_0006.JPG"]
    assert loaded.image_sizes.tolist() == lund.image_sizes.tolist() == [[214, 320]] * 2
    np.testing.assert_allclose(loaded.gt_K, lund.gt_K, atol=1e-9)
    np.testing.assert_allclose(loaded.gt_distortion, 0.0)
    # barrel distortion (k < 0) undone: the written image differs from the plain resize near the corners
    diff = np.abs(loaded.read_image(0).astype(float) - lund.read_image(0).astype(float)).mean(2)
    assert diff[:20, :20].mean() > diff[150:170, 97:117].mean() + 5


def test_eth3d_layout_needs_ground_truth(tmp_path, rng):
    images = synthetic_imageset(tmp_path, rng, n=2)
    bare = ImageSet(paths=images.paths, names=images.names, image_sizes=images.image_sizes,
                    original_sizes=images.original_sizes)
    with pytest.raises(DatasetError, match="needs true intrinsics"):
        write_eth3d_layout(bare, tmp_path, "x")


def test_load_eth3d_refuses_a_folder_in_another_layout(tmp_path):
    with pytest.raises(DatasetError, match="not an ETH3D scene"):
        load_eth3d_scene(tmp_path)


# ----------------------------------------------------------------------------- folders and detection


def test_load_images_folder_sorted_without_ground_truth(tmp_path, rng):
    for name in ("b.jpg", "a.PNG", "notes.txt"):
        if name.endswith(".txt"):
            (tmp_path / name).write_text("x")
        else:
            cv2.imwrite(str(tmp_path / name), texture(rng, 50, 40))
    images = load_images_folder(tmp_path)
    assert images.names.tolist() == ["a.PNG", "b.jpg"] and images.gt_K is None
    assert images.image_sizes.tolist() == [[50, 40], [50, 40]]
    assert detect_dataset(tmp_path) == "images"


def test_detection_names_what_it_looked_for(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        detect_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not a Middlebury par file/folder, an ETH3D scene"):
        detect_dataset(tmp_path / "empty")
    with pytest.raises(DatasetError, match="no image files"):
        load_images_folder(tmp_path / "empty")


def test_real_datasets_are_detected(shared_data):
    assert detect_dataset(shared_data / "middlebury" / "templeRing") == "middlebury"
    assert detect_dataset(shared_data / "middlebury" / "templeRing" / "templeR_par.txt") == "middlebury"
    assert detect_dataset(shared_data / "colmap" / "lund_door") == "colmap"
    lund = load_dataset(shared_data / "colmap" / "lund_door", max_side=640)
    assert lund.n_views == 12 and lund.image_sizes[0].tolist() == [428, 640]
    assert len(lund.gt_points3d) == 11384
