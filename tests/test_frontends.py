"""Front ends: the classical SIFT front end and the MASt3R-run adapter, and ``predict``.

The classical front end runs on images rendered here (two textured planes, exact
depths known) and, with ``shared_data``, on lund_door and a few templeRing views.
Images are small (320 px) and keypoints capped so the file stays well under a minute.
"""

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

from gmsfm_lite.datasets import ImageSet, load_dataset, scale_intrinsics
from gmsfm_lite.errors import ConfigError, DatasetError, GmsfmError
from gmsfm_lite.frontends import (ClassicalConfig, load_mast3r_folder, predict_scene, run_classical,
                                  save_mast3r_folder, scene_from_mast3r_arrays)
from gmsfm_lite.frontends.classical import (extract_features, fuse_view_depths, guess_intrinsics,
                                            match_pairs, view_overlap)
from gmsfm_lite.frontends.mast3r_adapter import intrinsics_for_run
from gmsfm_lite.geometry import intrinsics_matrix, look_at_cam_from_world
from gmsfm_lite.pointmaps import focals_from_scene
from gmsfm_lite.scene import read_scene, write_scene

FAST = ClassicalConfig(max_side=320, max_keypoints=1024)

# ----------------------------------------------------------------------------- rendered scene

W, H, F = 320, 240, 300.0
# two fronto-parallel textured planes: (centre z, half width, half height); the near one occludes
PLANES = ((8.0, 7.0, 5.5), (5.0, 1.6, 1.2))


def _texture(rng, w, h):
    small = rng.uniform(0, 255, (h // 5, w // 5)).astype(np.float32)
    return np.clip(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)


def test_focals_left_to_eq2_are_the_guessed_ones_of_cameras_too_small_to_sweep(planes):
    from gmsfm_lite.frontends.classical import _working_intrinsics, focals_left_to_eq2

    images, config = planes[0].subset([0, 1, 2, 3]), ClassicalConfig(intrinsics="auto")
    K, _ = _working_intrinsics(images, "auto", config)
    assert focals_left_to_eq2(images, K, config).tolist() == []  # one camera of 4 views: the sweep decides
    per_image = ClassicalConfig(intrinsics="auto", camera_mode="per-image")
    assert focals_left_to_eq2(images, K, per_image).tolist() == [0, 1, 2, 3]
    K_known = K.copy()
    K_known[1, 0, 0] = K_known[1, 1, 1] = 2 * K[1, 0, 0]  # e.g. an EXIF focal: not a guess
    assert focals_left_to_eq2(images, K_known, per_image).tolist() == [0, 2, 3]


def test_the_default_pair_graph_matches_every_pair_longer_where_focals_are_left_to_eq2(planes, monkeypatch):
    from gmsfm_lite import pairing
    from gmsfm_lite.frontends.classical import run_classical

    monkeypatch.setattr(pairing, "RETRIEVAL_ABOVE", 3)  # 4 views: "many" for the default
    monkeypatch.setattr(pairing, "RETRIEVAL_ABOVE_UNKNOWN_FOCALS", 4)
    images = planes[0].subset([0, 1, 2, 3])
    shared = run_classical(images, ClassicalConfig(intrinsics="auto"), progress=False)
    own = run_classical(images, ClassicalConfig(intrinsics="auto", camera_mode="per-image"), progress=False)
    given = run_classical(images, ClassicalConfig(intrinsics="gt", camera_mode="per-image"), progress=False)
    assert (shared.pair_graph, own.pair_graph, given.pair_graph) == ("retrieval-10", "complete", "retrieval-10")


def render_planes(folder, n_views=5, seed=0):
    """Images of the two planes from cameras on a short arc; returns the ImageSet with exact ground truth."""
    rng = np.random.default_rng(seed)
    K = intrinsics_matrix(F, F, (W - 1) / 2, (H - 1) / 2)
    textures = [_texture(rng, 700, 550), _texture(rng, 320, 240)]
    folder.mkdir(parents=True, exist_ok=True)
    poses, paths = [], []
    for k in range(n_views):
        centre = np.array([-0.8 + 1.6 * k / (n_views - 1), 0.1 * k, 0.0])
        T = look_at_cam_from_world(centre, np.array([0.0, 0.0, 6.5]), up=(0.0, -1.0, 0.0))
        img = np.zeros((H, W), np.float32)
        for tex, (z, hw, hh) in zip(textures, PLANES):
            th, tw = tex.shape
            # texture pixel (u, v) -> world (x, y, z): a homography onto the image
            A = np.array([[2 * hw / tw, 0, -hw + hw / tw], [0, 2 * hh / th, -hh + hh / th], [0, 0, 1.0]])
            M = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, :3] @ [0, 0, z] + T[:3, 3]]) @ A
            warped = cv2.warpPerspective(tex.astype(np.float32), M, (W, H), flags=cv2.INTER_LINEAR)
            mask = cv2.warpPerspective(np.ones_like(tex, np.float32), M, (W, H), flags=cv2.INTER_LINEAR)
            img = np.where(mask > 0.5, warped, img)
        path = folder / f"view{k}.png"
        cv2.imwrite(str(path), np.clip(img, 0, 255).astype(np.uint8))
        poses.append(T)
        paths.append(str(path))
    sizes = np.tile([W, H], (n_views, 1))
    return ImageSet(paths=np.array(paths), names=np.array([f"view{k}.png" for k in range(n_views)]),
                    image_sizes=sizes, original_sizes=sizes, gt_K=np.broadcast_to(K, (n_views, 3, 3)).copy(),
                    gt_cam_from_world=np.stack(poses), source="rendered planes")


def true_depth(T, K, xy):
    """(K,) depth along each pixel's ray to the first plane it hits (camera frame z)."""
    rays_cam = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(K).T  # z = 1
    R, t = T[:3, :3], T[:3, 3]
    centre = -R.T @ t
    rays_world = rays_cam @ R  # R^T d for each row
    best = np.full(len(xy), np.inf)
    for z, hw, hh in PLANES:
        s = (z - centre[2]) / rays_world[:, 2]  # world ray hits the plane at parameter s (= camera depth)
        hit = centre + s[:, None] * rays_world
        inside = (s > 0) & (np.abs(hit[:, 0]) <= hw) & (np.abs(hit[:, 1]) <= hh)
        best = np.where(inside & (s < best), s, best)
    return best


@pytest.fixture(scope="module")
def planes(tmp_path_factory):
    images = render_planes(tmp_path_factory.mktemp("planes"))
    return images, run_classical(images, ClassicalConfig(max_side=None, max_keypoints=1024), intrinsics="gt",
                                 progress=False)


def test_classical_pointmaps_follow_the_true_depths(planes):
    images, result = planes
    scene = result.scene
    assert scene.n_pairs == 10 and (scene.matches_per_pair() > 50).all()
    for v in range(scene.n_views):
        rows = scene.keypoint_rows(v)
        z = scene.kp_pts3d[rows, 2]
        truth = true_depth(images.gt_cam_from_world[v], images.gt_K[v], scene.kp_xy[rows])
        triangulated = scene.kp_conf[rows] >= 2  # depth from at least one pair
        assert triangulated.mean() > 0.6
        log_ratio = np.log(z[triangulated] / truth[triangulated])
        log_ratio -= np.median(log_ratio)  # pointmaps are known up to one scale per view
        assert np.mean(np.abs(log_ratio) < 0.03) > 0.9, v  # both planes: depths 5 and 8 told apart
    # points lie on the rays of the intrinsics they assume: the focal read back is the true one
    np.testing.assert_allclose(focals_from_scene(scene), F, rtol=1e-6)
    assert scene.kp_conf.min() >= 1.0 and scene.match_conf.min() > 0


def test_classical_scene_feeds_the_pipeline(planes):
    """Rendered images -> classical front end -> MASt3R-SfM: the true cameras come back.

    Short optimisations (150 + 150 iterations) keep the test quick; with exact
    calibration and no wrong matches between the planes' views that is plenty.
    """
    from gmsfm_lite.alignment import AlignmentConfig
    from gmsfm_lite.bundle_adjustment import BAConfig
    from gmsfm_lite.pipeline import PipelineConfig, run

    images, _ = planes
    scene = predict_scene(images.subset([0, 2, 4]), ClassicalConfig(max_side=None, max_keypoints=400),
                          intrinsics="gt", progress=False)
    cfg = PipelineConfig(alignment=AlignmentConfig(iterations=150), ba=BAConfig(iterations=150))
    result = run(scene, "mast3r-sfm", config=cfg)
    paper = result.metrics["paper"]
    assert paper["n_registered"] == 3 and paper["rre_mean"] < 0.5 and paper["rte_mean"] < 1.0


def test_classical_scene_keeps_ground_truth_and_paths(planes, tmp_path):
    images, _ = planes
    out = tmp_path / "out" / "scene.npz"
    scene = predict_scene(images.subset([0, 1, 2]), ClassicalConfig(max_side=None, max_keypoints=300),
                          scene_path=out, progress=False)
    write_scene(scene, out)
    back = read_scene(out)
    assert back.n_views == 3 and back.gt_points3d is None and back.gt_outlier is None
    np.testing.assert_allclose(back.gt_cam_from_world, images.gt_cam_from_world[:3])
    assert (out.parent / back.image_paths[0]).resolve() == Path(images.paths[0]).resolve()
    # without intrinsics the focal is estimated from the images, from the guess 1.2 W = 384 px (28 % off);
    # the pointmaps lie on its rays and the scene file records it
    f = focals_from_scene(back)
    assert np.all(np.abs(f / F - 1) < 0.03), f
    np.testing.assert_allclose(back.intrinsics_K[:, 0, 0], f, rtol=1e-6)
    assert back.intrinsics_source[0].startswith("estimated from the images")
    # run's report.json: the focal, its source and its error against the ground truth
    from gmsfm_lite.report import intrinsics_report

    report = intrinsics_report(back)
    assert report["source"] == [back.intrinsics_source[0]]
    assert report["focal_rel_error_median"] == pytest.approx(np.median(f) / F - 1)
    # with the reconstruction's intrinsics: each view's focal after Eq. 2 (None where not registered)
    refined = back.gt_K.copy()
    refined[:, [0, 1], [0, 1]] *= np.array([1.0, 1.02, np.nan])[:, None]
    per_view = intrinsics_report(back, refined)
    assert [row["view"] for row in per_view["per_view"]] == back.view_names.tolist()
    assert per_view["per_view"][2]["refined_focal_px"] is None
    assert per_view["refined_rel_error_max_abs"] == pytest.approx(0.02)


def test_camera_modes_group_the_views_as_asked(planes):
    from gmsfm_lite.frontends.classical import camera_groups

    images = planes[0].subset([0, 1, 2, 3])
    assert [v.tolist() for v in camera_groups(images).values()] == [[0, 1, 2, 3]]  # one size, no EXIF
    assert [v.tolist() for v in camera_groups(images, "single").values()] == [[0, 1, 2, 3]]
    assert [v.tolist() for v in camera_groups(images, "per-image").values()] == [[0], [1], [2], [3]]
    with pytest.raises(ConfigError, match="camera mode"):
        camera_groups(images, "per-camera")
    with pytest.raises(ConfigError, match="camera_mode"):
        ClassicalConfig(camera_mode="each")
    from gmsfm_lite import cli_args
    from gmsfm_lite.frontends.classical import CAMERA_MODES

    assert cli_args.CAMERA_MODES == CAMERA_MODES  # the CLI spells them out so that --help imports no torch


def test_classical_front_end_is_deterministic(planes):
    images, _ = planes
    cfg = ClassicalConfig(max_side=None, max_keypoints=300)
    a = predict_scene(images.subset([0, 2, 4]), cfg, progress=False)
    b = predict_scene(images.subset([0, 2, 4]), cfg, progress=False)
    for key in ("kp_xy", "kp_pts3d", "kp_conf", "pair_index", "match_kp", "match_conf"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def test_classical_front_end_is_the_same_on_one_thread_and_two(planes):
    from gmsfm_lite import parallel

    images, _ = planes
    cfg = ClassicalConfig(max_side=None, max_keypoints=300)
    before = parallel.thread_policy()
    try:
        # SIFT, two-view geometry and the focal sweep run on the policy's loop threads
        assert parallel.apply_thread_policy(torch_threads=1, loop_threads=1)["loop"] == 1
        one = predict_scene(images.subset([0, 1, 2, 3, 4]), cfg, progress=False)
        assert parallel.apply_thread_policy(torch_threads=2, loop_threads=2)["loop"] == 2
        two = predict_scene(images.subset([0, 1, 2, 3, 4]), cfg, progress=False)
    finally:
        parallel.apply_thread_policy(torch_threads=before["torch"], loop_threads=before["loop"])
    for key in ("kp_xy", "kp_pts3d", "kp_conf", "match_kp", "match_conf", "intrinsics_K"):
        np.testing.assert_array_equal(getattr(one, key), getattr(two, key), err_msg=key)


def test_ratio_test_ratios_are_exact(planes):
    images, _ = planes
    feats = extract_features(images.subset([0, 1]), max_keypoints=300, progress=False)
    a, b, r = match_pairs(feats, progress=False)[(0, 1)]
    da, db = feats[0][1].astype(np.int64), feats[1][1].astype(np.int64)  # integer descriptors: exact distances
    d2 = (da[a] ** 2).sum(1)[:, None] + (db ** 2).sum(1)[None] - 2 * da[a] @ db.T
    two = np.sort(d2, axis=1)[:, :2].astype(np.float64)
    np.testing.assert_array_equal(r, np.sqrt(two[:, 0] / two[:, 1]))
    assert (r < 0.8).all() and len(r) > 20


def test_matching_chosen_pairs_gives_those_pairs_matches_of_every_pair(planes):
    images, _ = planes
    feats = extract_features(images, max_keypoints=300, progress=False)
    every = match_pairs(feats, progress=False)
    chosen = np.array([[0, 2], [1, 4], [3, 4]])
    some = match_pairs(feats, chosen, progress=False, budget=300 * 300)  # a small budget: one partner per block
    assert set(some) == {(0, 2), (1, 4), (3, 4)} <= set(every)
    for pair, (a, b, r) in some.items():
        for got, want in zip((a, b, r), every[pair]):
            np.testing.assert_array_equal(got, want)


def test_classical_front_end_matches_only_the_pair_graph_it_is_given(planes):
    images, _ = planes
    result = run_classical(images, ClassicalConfig(max_side=320, max_keypoints=512, pairs="swin-1"),
                           intrinsics="gt", progress=False)
    assert result.scene.pair_index.tolist() == [[0, 1], [1, 2], [2, 3], [3, 4]]
    assert (result.pair_graph, result.n_chosen) == ("swin-1", 4)
    with pytest.raises(ConfigError, match="pair graph 'all'"):
        ClassicalConfig(pairs="all")


def test_vlad_retrieval_pairs_most_templering_views_with_their_ring_neighbours(shared_data):
    """Retrieval on real images: VLAD over each view's own SIFT descriptors, ``retrieval-10``.

    templeRing's 47 views go round the temple in file order, so a view's ring neighbours see the
    most of the same surface. Measured (320 px, 1024 keypoints): 87 % of the neighbouring pairs are
    chosen (91 % at 640 px); the temple looks alike from opposite sides, and for 10 of the 47 views
    the most similar view is 13-18 places round the ring.
    """
    from gmsfm_lite.frontends.classical import vlad_descriptors
    from gmsfm_lite.pairing import retrieval_pairs

    temple = load_dataset(shared_data / "middlebury" / "templeRing", max_side=320)
    feats = extract_features(temple, max_keypoints=1024, progress=False)
    desc = vlad_descriptors(feats)
    np.testing.assert_array_equal(desc, vlad_descriptors(feats))  # seeded vocabulary: same input, same output
    n = len(feats)
    chosen = {tuple(p) for p in retrieval_pairs(desc, 10).tolist()}
    ring = [(v, v + 1) for v in range(n - 1)] + [(0, n - 1)]
    assert np.mean([p in chosen for p in ring]) > 0.8
    assert len(chosen) < n * (n - 1) / 2 / 3


def test_given_intrinsics_are_rescaled_to_the_working_size(planes):
    images, _ = planes
    from gmsfm_lite.frontends.classical import _working_intrinsics

    cfg = ClassicalConfig(max_side=160)
    small = images.downscaled(160)
    K, _ = _working_intrinsics(small, 300.0, cfg)
    np.testing.assert_allclose(K[0], scale_intrinsics(intrinsics_matrix(300, 300, 159.5, 119.5), 0.5, 0.5))
    K, _ = _working_intrinsics(small, "gt", cfg)
    np.testing.assert_allclose(K, small.gt_K)
    np.testing.assert_allclose(_working_intrinsics(small, None, cfg)[0], guess_intrinsics(small.image_sizes))
    with pytest.raises(ConfigError, match="no true intrinsics"):
        bare = ImageSet(paths=small.paths, names=small.names, image_sizes=small.image_sizes,
                        original_sizes=small.original_sizes)
        _working_intrinsics(bare, "gt", cfg)
    with pytest.raises(ConfigError, match="intrinsics array"):
        _working_intrinsics(small, np.eye(4), cfg)


def test_guess_takes_the_exif_35mm_focal_where_the_file_has_one(planes, tmp_path):
    from PIL import Image

    from gmsfm_lite.datasets import exif_focal_px, load_images_folder
    from gmsfm_lite.frontends.classical import _working_intrinsics

    images, _ = planes
    for k in range(3):  # views 0 and 1 as JPEGs with FocalLengthIn35mmFilm = 32 mm, view 2 a PNG without EXIF
        pixels = Image.open(images.paths[k])
        if k < 2:
            exif = Image.Exif()
            exif[0x8769] = {0xA405: 32}
            pixels.save(tmp_path / f"v{k}.jpg", exif=exif, quality=95)
        else:
            pixels.save(tmp_path / f"v{k}.png")
    f_file = 32 * np.hypot(W, H) / np.hypot(36, 24)  # 295.8 px: the 35 mm rule on the frame diagonal
    assert exif_focal_px(tmp_path / "v0.jpg") == pytest.approx(f_file)
    assert exif_focal_px(tmp_path / "v2.png") is None
    folder = load_images_folder(tmp_path, max_side=160)
    K, label = _working_intrinsics(folder, "guess", ClassicalConfig(max_side=160))
    np.testing.assert_allclose(K[:2, 0, 0], f_file / 2)
    np.testing.assert_allclose(K[2], guess_intrinsics(folder.image_sizes[2:])[0])
    assert "EXIF" in label and "2 of 3" in label


def test_fusion_brings_pairs_to_one_scale():
    """Three pairs see overlapping keypoints at scales 1, 3 and 0.5: one depth per keypoint comes out."""
    rng = np.random.default_rng(0)
    z = rng.uniform(2, 6, 30)
    records = [(np.arange(0, 20), 1.0 * z[:20]), (np.arange(10, 30), 3.0 * z[10:30]), (np.arange(5, 25), 0.5 * z[5:25])]
    records.append((np.array([12, 13, 15]), np.array([100.0, 0.01, 9.0])))  # a wrong pair on 3 keypoints
    depth, support = fuse_view_depths(32, records)
    assert np.isnan(depth[30:]).all() and (support[30:] == 0).all()
    np.testing.assert_allclose(depth[:30] / depth[0], z / z[0], rtol=1e-9)
    assert support[3] == 1 and support[7] == 2 and support[17] == 3
    assert support[12] == 3 and support[13] == 3  # the wrong values were rejected



def test_fusion_with_rays_removes_each_pair_s_slope():
    """Pairs that see a view at different scales *and* with different log-depth slopes across the
    image fuse, given the rays, into one map with the slope of the consensus; without the rays
    the median of the tilted records stays a patchwork."""
    rng = np.random.default_rng(1)
    n = 400
    rays = rng.uniform(-0.2, 0.2, (n, 2))
    z = rng.uniform(2, 6, n)
    slopes = [(0.0, 0.0), (0.03, -0.02), (-0.02, 0.04), (0.01, 0.01), (-0.01, -0.03)]
    records = []
    for k, (gx, gy) in enumerate(slopes):
        kp = np.sort(rng.choice(n, 250, replace=False))
        tilt = np.exp(gx * rays[kp, 0] + gy * rays[kp, 1])
        records.append((kp, (0.5 + k) * z[kp] * tilt))
    fused, support = fuse_view_depths(n, records, rays=rays)
    plain, _ = fuse_view_depths(n, records)
    seen = support > 0
    design = np.column_stack([np.ones(seen.sum()), rays[seen]])

    def off_plane(depth):  # how far the fused map is from the truth times one smooth tilt
        r = np.log(depth[seen] / z[seen])
        return np.abs(r - design @ np.linalg.lstsq(design, r, rcond=None)[0]).max()

    assert off_plane(fused) < 1e-4 < 1e-3 < off_plane(plain)



def test_view_overlap_counts_what_the_other_view_sees_at_the_same_depth():
    """A wall seen by a camera and by one moved sideways by half the wall's width: half of a's points
    land on b's points (overlap 0.5); moved into b's frame 20 % deeper, none agree in depth."""
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 49.5], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(0, 100, 2.0), np.arange(0, 100, 2.0))
    xy = np.column_stack([u.ravel(), v.ravel()])
    pts = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(K).T * 4.0  # a wall 4 units away, 4 wide
    R = np.eye(3)
    shifted = (1.0, R, np.array([-2.0, 0.0, 0.0]))  # b sits 2 units to the right: X_b = X_a - (2, 0, 0)
    half = view_overlap(pts, pts, xy, shifted, K, (100, 100), radius_px=2.0, depth_tol=0.05)
    assert abs(half - 0.5) < 0.03
    assert view_overlap(pts, pts, xy, (1.0, R, np.zeros(3)), K, (100, 100), 2.0, 0.05) == 1.0
    deeper = (1.2, R, np.zeros(3))  # same rays, every depth 20 % off: the points are not on b's surface
    assert view_overlap(pts, pts, xy, deeper, K, (100, 100), 2.0, 0.05) == 0.0
    behind = (1.0, R, np.array([0.0, 0.0, -10.0]))  # b looks away: everything behind it
    assert view_overlap(pts, pts, xy, behind, K, (100, 100), 2.0, 0.05) == 0.0


# ----------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def lund(shared_data):
    images = load_dataset(shared_data / "colmap" / "lund_door")
    return images, run_classical(images, FAST, intrinsics="guess", progress=False)


def test_lund_door_gives_a_valid_scene_with_matches_for_every_pair(lund):
    images, result = lund
    scene = result.scene
    assert scene.n_views == 12 and scene.image_sizes[0].tolist() == [214, 320]
    assert scene.n_pairs == 66 and (scene.matches_per_pair() >= 100).all()  # a sweep: every pair overlaps
    assert (result.pair_geometry_inliers > 0).all()
    np.testing.assert_allclose(scene.gt_K[0], images.downscaled(320).gt_K[0])
    assert scene.gt_points3d is not None and len(scene.gt_points3d) == 11384


def test_lund_door_pointmap_focal_is_plausible(lund):
    """With ``intrinsics="guess"``, the EXIF focal (382 px) is within 10 % of the true 402 px focal.

    The pointmaps lie on the rays of the assumed camera, so focals_from_scene reads the
    guess back (``"auto"``, the default, estimates it: tests/test_focal.py). 1.2 x the long side is right within ~5 % for lund_door's lens; 10 %
    leaves room, while a pointmap built on wrong rays (e.g. the pixel offsets lost)
    would be off by far more.
    """
    _, result = lund
    f = focals_from_scene(result.scene)
    true_f = result.scene.gt_K[:, 0, 0]
    assert np.all(np.abs(f / true_f - 1) < 0.10)


def test_lund_door_pointmaps_agree_with_the_true_geometry(lund):
    """Depths of view 0 against depths triangulated with the true cameras (up to scale)."""
    images, result = lund
    scene = result.scene
    K, T = scene.gt_K, scene.gt_cam_from_world
    rows = scene.match_rows(0)  # pair (0, 1)
    assert tuple(scene.pair_index[0]) == (0, 1)
    a, b = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
    X = cv2.triangulatePoints(K[0] @ T[0, :3], K[1] @ T[1, :3], scene.kp_xy[a].T, scene.kp_xy[b].T)
    X = (X[:3] / X[3]).T
    z_true = (X @ T[0, :3, :3].T + T[0, :3, 3])[:, 2]
    z = scene.kp_pts3d[a, 2]
    good = (scene.kp_conf[a] >= 2) & (z_true > 0)
    r = np.log(z[good] / z_true[good])
    r -= np.median(r)
    assert good.sum() > 200 and np.mean(np.abs(r) < 0.05) > 0.8


def test_threshold_1000_keeps_overlap_and_drops_foreign_views(shared_data):
    """The confidence calibration puts the 1000 of GVP between good pairs and pairs that share nothing.

    Five lund_door views with two templeRing views mixed in: pairs inside lund_door
    (3-17 degrees apart) sum far above 1000 over their geometric inliers, every pair
    of a lund_door and a templeRing view far below; on five neighbouring templeRing views,
    every pair sums to the emulator's sum at its overlap and triangulation angle
    (``emulator_pair_sum``), and the overlap falls as the views move apart (7.6 to 30 degrees).
    """
    lund = load_dataset(shared_data / "colmap" / "lund_door").subset(range(5))
    temple = load_dataset(shared_data / "middlebury" / "templeRing")
    mixed = lund.with_foreign_views(temple, 2)
    r = run_classical(mixed, FAST, intrinsics="guess", progress=False)
    s = r.scene
    assert s.gt_outlier.tolist() == [False] * 5 + [True] * 2 and np.isnan(s.gt_cam_from_world[5:]).all()
    flags = s.gt_outlier[s.pair_index]
    inside, foreign = ~flags.any(1), flags[:, 0] != flags[:, 1]  # lund-lund pairs; lund-temple pairs
    assert np.min(r.pair_inlier_confidence[inside]) > 1000
    assert np.max(r.pair_inlier_confidence[foreign]) < 200
    assert s.matches_per_pair()[foreign].min() >= 1  # wrong matches are kept, as MASt3R keeps them

    ring = run_classical(temple.subset(range(5)), ClassicalConfig(max_keypoints=1024), intrinsics="guess",
                         progress=False)
    lookup = ring.scene.pair_lookup()
    conf, cover = ring.pair_inlier_confidence, ring.pair_overlap
    assert (ring.pair_geometry_inliers > 0).all() and (cover > 0).all()
    scale, angle0 = ClassicalConfig().pair_sum_model
    target = scale * cover * np.exp(-1.5 * (ring.pair_angle_deg / angle0) ** 4)  # the emulator's sum, written out
    np.testing.assert_allclose(conf, target, rtol=1e-9)
    # what GVP reads is the scene's confidences: the same run without the scaling has the same matches,
    # and each pair's confidences must be those times target / their inlier sum there
    plain = run_classical(temple.subset(range(5)), ClassicalConfig(max_keypoints=1024, pair_sum_model=None),
                          intrinsics="guess", progress=False)
    np.testing.assert_array_equal(plain.scene.match_kp, ring.scene.match_kp)
    np.testing.assert_allclose(plain.pair_angle_deg, ring.pair_angle_deg, rtol=1e-12)
    factor = target / plain.pair_inlier_confidence
    np.testing.assert_allclose(ring.scene.match_conf, plain.scene.match_conf * factor[ring.scene.match_pair()],
                               rtol=1e-9)
    assert np.ptp(factor) > 0.1 * factor.mean()  # pairs are scaled by different factors: not one global rescale
    assert min(conf[lookup[(k, k + 1)]] for k in range(4)) > 1000  # 7.6 degrees apart
    by_step = [np.mean([cover[lookup[(k, k + d)]] for k in range(5 - d)]) for d in range(1, 5)]
    assert by_step == sorted(by_step, reverse=True) and by_step[0] > 0.8 > by_step[-1]  # less overlap further apart


# ----------------------------------------------------------------------------- MASt3R adapter


def _mast3r_arrays(rng):
    sizes = np.array([[8, 6], [8, 6], [10, 4]])
    pms = [np.concatenate([rng.normal(0, 1, (h, w, 2)), rng.uniform(1, 3, (h, w, 1))], axis=2) for w, h in sizes]
    confs = [rng.uniform(1, 10, (h, w)) for w, h in sizes]
    matches = {
        (0, 1): (np.array([[2, 3], [5.4, 1.2], [2.2, 2.8]]), np.array([[1, 1], [7, 5], [1, 1]]), np.array([2., 3., 5.])),
        (2, 0): (np.array([[9, 3], [0, 0]]), np.array([[2, 3], [7, 5]]), np.array([1.5, 2.5])),  # flipped key
        (1, 2): (np.array([[1, 1]]), np.array([[4, 2]]), np.array([4.0])),
    }
    return sizes, pms, confs, matches


def test_adapter_merges_pixels_across_pairs(rng):
    sizes, pms, confs, matches = _mast3r_arrays(rng)
    scene = scene_from_mast3r_arrays(["a", "b", "c"], sizes, pms, confs, matches)
    assert scene.pair_index.tolist() == [[0, 1], [0, 2], [1, 2]]
    # view 0: pixel (2, 3) is in pairs (0, 1) twice (2.2, 2.8 rounds to it) and in (2, 0): one keypoint
    kp0 = scene.kp_xy[scene.keypoint_rows(0)].tolist()
    assert kp0 == [[5.0, 1.0], [2.0, 3.0], [7.0, 5.0]]  # raster order (row, then column)
    rows = scene.match_rows(0)
    assert len(range(*rows.indices(scene.n_matches))) == 2  # the duplicate (2,3)-(1,1) kept once
    np.testing.assert_allclose(sorted(scene.match_conf[rows]), [3.0, 5.0])  # ... with its larger confidence
    # pair (0, 2) came as (2, 0): columns swapped so column 0 is a keypoint of view 0
    m = scene.match_kp[scene.match_rows(1)]
    np.testing.assert_array_equal(scene.kp_xy[m[:, 0]], [[2, 3], [7, 5]])
    np.testing.assert_array_equal(scene.kp_xy[m[:, 1]], [[9, 3], [0, 0]])
    # the pointmap and confidence at the keypoint's pixel
    k = scene.kp_offsets[2] + scene.kp_xy[scene.keypoint_rows(2)].tolist().index([9.0, 3.0])
    np.testing.assert_allclose(scene.kp_pts3d[k], pms[2][3, 9])
    np.testing.assert_allclose(scene.kp_conf[k], confs[2][3, 9])
    # view 1 pixel (1, 1) is shared by pairs (0, 1) and (1, 2)
    assert scene.kp_xy[scene.keypoint_rows(1)].tolist().count([1.0, 1.0]) == 1


def test_adapter_refuses_what_it_cannot_use(rng):
    sizes, pms, confs, matches = _mast3r_arrays(rng)
    bad = dict(matches)
    bad[(0, 1)] = (np.array([[8, 0]]), np.array([[0, 0]]), np.array([1.0]))
    with pytest.raises(DatasetError, match=r"pair \(0, 1\) xy_i .* outside the 8x6 image"):
        scene_from_mast3r_arrays(["a", "b", "c"], sizes, pms, confs, bad)
    with pytest.raises(DatasetError, match="view 2 .* pointmap must be"):
        scene_from_mast3r_arrays(["a", "b", "c"], sizes, pms[:2] + [pms[0]], confs, matches)
    with pytest.raises(DatasetError, match="distinct"):
        scene_from_mast3r_arrays(["a", "b", "c"], sizes, pms, confs, {(1, 1): matches[(1, 2)]})
    nan = [p.copy() for p in pms]
    nan[1][1, 1] = np.nan  # an invalid pixel: its matches are dropped, the rest kept
    scene = scene_from_mast3r_arrays(["a", "b", "c"], sizes, nan, confs, matches)
    assert scene.n_matches == 3 and scene.n_pairs == 2 and np.isfinite(scene.kp_pts3d).all()


def test_adapter_folder_round_trip_with_ground_truth(tmp_path, rng):
    sizes, pms, confs, matches = _mast3r_arrays(rng)
    T = np.stack([np.eye(4)] * 3)
    save_mast3r_folder(tmp_path / "run", ["a", "b", "c"], sizes, pms, confs, matches, gt_cam_from_world=T,
                       image_paths=np.array(["../imgs/a.png", "../imgs/b.png", "../imgs/c.png"]))
    scene = load_mast3r_folder(tmp_path / "run", scene_path=tmp_path / "scenes" / "s.npz")
    direct = scene_from_mast3r_arrays(["a", "b", "c"], sizes, pms, confs, matches)
    np.testing.assert_array_equal(scene.match_kp, direct.match_kp)
    np.testing.assert_allclose(scene.kp_pts3d, direct.kp_pts3d)
    np.testing.assert_allclose(scene.gt_cam_from_world, T)
    assert scene.image_paths.tolist() == ["../imgs/a.png", "../imgs/b.png", "../imgs/c.png"]
    (tmp_path / "run" / "matches_0007_0001.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="matches_0007_0001.npz"):
        load_mast3r_folder(tmp_path / "run")


def test_adapter_takes_ground_truth_from_a_dataset(tmp_path, rng):
    """Views matched by name; intrinsics moved from the files' 16 x 12 pixels to the run's 8 x 6."""
    sizes, pms, confs, matches = _mast3r_arrays(rng)
    sizes[2] = [8, 6]
    pms[2], confs[2] = pms[0].copy(), confs[0].copy()
    matches = {k: v for k, v in matches.items() if k != (2, 0)}
    save_mast3r_folder(tmp_path / "run", ["b.png", "a.png", "c.png"], sizes, pms, confs, matches)
    K = intrinsics_matrix(20.0, 20.0, 7.5, 5.5)
    T = np.stack([np.eye(4)] * 3)
    T[:, 0, 3] = [1.0, 2.0, 3.0]
    images = ImageSet(paths=[str(tmp_path / "imgs" / s) for s in ("a.png", "b.png", "c.png")],
                      names=["a.png", "b.png", "c.png"], image_sizes=[[16, 12]] * 3, original_sizes=[[16, 12]] * 3,
                      gt_K=np.stack([K] * 3), gt_cam_from_world=T)
    scene = load_mast3r_folder(tmp_path / "run", imageset=images, scene_path=tmp_path / "s.npz")
    np.testing.assert_allclose(scene.gt_cam_from_world[:, 0, 3], [2.0, 1.0, 3.0])  # run order b, a, c
    np.testing.assert_allclose(scene.gt_K[0], scale_intrinsics(K, 0.5, 0.5))
    assert scene.image_paths.tolist() == ["imgs/b.png", "imgs/a.png", "imgs/c.png"]
    other = ImageSet(paths=["/x/q.png"], names=["q.png"], image_sizes=[[16, 12]], original_sizes=[[16, 12]])
    with pytest.raises(DatasetError, match="not in"):
        load_mast3r_folder(tmp_path / "run", imageset=other)


def test_run_intrinsics_follow_mast3r_resize_and_crop(tmp_path):
    K = intrinsics_matrix(2435.0, 2435.0, 647.5, 967.5)
    images = ImageSet(paths=["/x/a.jpg", "/x/b.jpg"], names=["a", "b"], image_sizes=[[1296, 1936], [640, 480]],
                      original_sizes=[[1296, 1936], [640, 480]], gt_K=np.stack([K, K]))
    run = intrinsics_for_run(images, [[336, 512], [512, 384]])
    s = 512 / 1936
    expected = scale_intrinsics(K, 343 / 1296, 512 / 1936)  # resized to 343 x 512, then 3 px cropped left
    expected[0, 2] -= 3
    np.testing.assert_allclose(run[0], expected)
    np.testing.assert_allclose(run[1], scale_intrinsics(K, 0.8, 0.8))  # 640 x 480 -> 512 x 384: no crop
    assert abs(run[0][0, 0] - 2435 * s) < 2


# ----------------------------------------------------------------------------- predict command


def _parser():
    from gmsfm_lite import cli_real

    parser = argparse.ArgumentParser(prog="gmsfm-lite")
    cli_real.add_commands(parser.add_subparsers(dest="command", required=True))
    return parser


def test_predict_command_writes_a_scene(planes, tmp_path, capsys):
    images, _ = planes
    folder = tmp_path / "imgs"
    folder.mkdir()
    for p in images.paths[:3]:
        (folder / p.split("/")[-1]).write_bytes(open(p, "rb").read())
    out = tmp_path / "scene.npz"
    args = _parser().parse_args(["predict", str(folder), "--out", str(out), "--max-keypoints", "300", "--quiet"])
    assert args.func(args) == 0
    scene = read_scene(out)
    assert scene.n_views == 3 and scene.gt_K is None and scene.image_paths.tolist()[0] == "imgs/view0.png"
    printed = capsys.readouterr().out
    # the default is --intrinsics auto: the focal estimated from the images, its source printed
    assert "wrote" in printed and "intrinsics the pointmaps assume: estimated from the images" in printed
    assert "prior 384.0 px: guess (1.2 x max side)" in printed
    assert read_scene(out).intrinsics_source[0].startswith("estimated from the images")
    with pytest.raises(GmsfmError, match="exists"):
        args.func(args)


def test_predict_command_converts_a_mast3r_run(tmp_path, rng):
    sizes, pms, confs, matches = _mast3r_arrays(rng)
    save_mast3r_folder(tmp_path / "run", ["a", "b", "c"], sizes, pms, confs, matches)
    out = tmp_path / "m.npz"
    args = _parser().parse_args(["predict", str(tmp_path / "run"), "--frontend", "mast3r", "--out", str(out)])
    assert args.func(args) == 0 and read_scene(out).n_matches == 5
    args = _parser().parse_args(["predict", str(tmp_path / "run"), "--frontend", "mast3r", "--out", str(out),
                                 "--overwrite", "--mix-in", str(tmp_path)])
    with pytest.raises(ConfigError, match="mix-in"):
        args.func(args)


def _turned(images: ImageSet, views, folder: Path) -> ImageSet:
    """``images`` with ``views`` turned a quarter clockwise (portrait photos of the same camera), K and pose following."""
    M = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # x' = H - 1 - y, y' = x: the camera turns about its axis
    paths, sizes, Ks, poses = [], [], images.gt_K.copy(), images.gt_cam_from_world.copy()
    for v in range(images.n_views):
        img = images.read_image(v)
        if v in views:
            h = img.shape[0]
            img = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
            k = Ks[v].copy()
            Ks[v] = [[k[1, 1], 0, h - 1 - k[1, 2]], [0, k[0, 0], k[0, 2]], [0, 0, 1]]
            poses[v, :3] = M @ poses[v, :3]
        paths.append(str(folder / f"{v:02d}.png"))
        cv2.imwrite(paths[-1], img)
        sizes.append((img.shape[1], img.shape[0]))
    return ImageSet(paths=np.array(paths), names=images.names, image_sizes=np.array(sizes), original_sizes=np.array(sizes),
                    gt_K=Ks, gt_cam_from_world=poses, source="turned")


def test_a_portrait_view_among_landscapes_starts_from_their_field_of_view(shared_data, tmp_path):
    # one templeRing view turned: a camera of its own size, too small to sweep, no EXIF. It used to keep the
    # size guess (1.2 x the long side, half the truth), which Adam's steps do not take back
    # (docs/real-images.md, 'Several cameras'); the other views' sweep gives it their focal per long side
    from gmsfm_lite.scene import FOCAL_LEFT_TO_EQ2

    temple = load_dataset(shared_data / "middlebury" / "templeRing").subset(range(8))
    images = _turned(temple, [3], tmp_path)
    result = run_classical(images, FAST, progress=False)
    f = result.K[:, 0, 0] / images.downscaled(FAST.max_side).scales[:, 0]  # in the files' pixels, as gt_K
    assert result.focal_estimates["640x480"].decided
    assert f[3] == pytest.approx(f[0]) and abs(f[3] / images.gt_K[3, 0, 0] - 1) < 0.05, (f[3], images.gt_K[3, 0, 0])
    assert "too few views to sweep" in result.view_sources[3] and result.view_sources[3].endswith(FOCAL_LEFT_TO_EQ2)
    alone = run_classical(images.subset([2, 3]), FAST, progress=False)  # nothing swept: the guess stays, as it says
    assert "prior kept" in alone.view_sources[1] and alone.K[1, 0, 0] == pytest.approx(FAST.focal_guess * FAST.max_side)


def test_a_camera_known_only_by_its_files_size_leaves_each_focal_to_eq2(planes, tmp_path):
    # photos of several cameras resized alike and without EXIF are one group by size: the sweep's one focal is
    # a start (templeRing's crops resized to one size: Adam 1.8, LM 88.4, docs/real-images.md); where EXIF
    # names the camera, or the user says "single", the group is one camera and its swept focal stands
    from PIL import Image

    from gmsfm_lite.datasets import load_images_folder
    from gmsfm_lite.scene import FOCAL_LEFT_TO_EQ2

    images = planes[0].subset([0, 1, 2, 3])
    bare = run_classical(images, ClassicalConfig(intrinsics="auto"), progress=False)
    assert all(s.endswith(FOCAL_LEFT_TO_EQ2) and "no EXIF camera" in s for s in bare.view_sources)
    single = run_classical(images, ClassicalConfig(intrinsics="auto", camera_mode="single"), progress=False)
    assert not any(s.endswith(FOCAL_LEFT_TO_EQ2) for s in single.view_sources)
    np.testing.assert_allclose(single.K, bare.K)  # the same sweep: only the mark differs
    for k in range(4):
        exif = Image.Exif()
        exif[0x010F], exif[0x0110] = "Maker", "Model 1"
        Image.open(images.paths[k]).save(tmp_path / f"v{k}.jpg", exif=exif, quality=95)
    named = run_classical(load_images_folder(tmp_path, max_side=W), ClassicalConfig(intrinsics="auto"), progress=False)
    assert not any(s.endswith(FOCAL_LEFT_TO_EQ2) for s in named.view_sources), named.view_sources[0]
