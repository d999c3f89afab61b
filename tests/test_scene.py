"""The scene file: a numpy-only writer following docs/scene-format.md, and every rule."""

import zipfile

import numpy as np
import pytest

from gmsfm_lite.errors import SceneFormatError
from gmsfm_lite.scene import Scene, read_scene, write_scene
from gmsfm_lite.synthetic import make_scene


def numpy_only_scene_arrays():
    """Three views, two pairs, written with plain numpy exactly as the documentation says."""
    rng = np.random.default_rng(0)
    counts = [4, 5, 3]
    K = sum(counts)
    kp_xy = rng.uniform(0, 79, (K, 2))  # inside every image (the smallest is 100 x 80)
    kp_pts3d = np.column_stack([rng.normal(size=(K, 2)), rng.uniform(1, 5, K)])
    return {
        "format": np.array("gmsfm-scene"),
        "version": np.array(1),
        "view_names": np.array(["a.jpg", "b.jpg", "c.jpg"]),
        "image_sizes": np.array([[100, 80], [100, 80], [120, 90]]),
        "kp_offsets": np.array([0, 4, 9, 12], dtype=np.int64),
        "kp_xy": kp_xy,
        "kp_pts3d": kp_pts3d,
        "kp_conf": rng.uniform(1, 10, K),
        "pair_index": np.array([[0, 1], [1, 2]]),
        "match_offsets": np.array([0, 3, 5], dtype=np.int64),
        "match_kp": np.array([[0, 4], [1, 5], [2, 8], [6, 9], [7, 11]], dtype=np.int64),
        "match_conf": np.array([1.5, 2.0, 3.0, 1.0, 0.5]),
        "gt_cam_from_world": np.stack([np.eye(4)] * 3),
        "gt_outlier": np.array([False, False, True]),
    }


def save(tmp_path, arrays, name="scene.npz"):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def test_numpy_written_scene_loads(tmp_path):
    arrays = numpy_only_scene_arrays()
    scene = read_scene(save(tmp_path, arrays))
    assert scene.n_views == 3 and scene.n_keypoints == 12 and scene.n_pairs == 2 and scene.n_matches == 5
    np.testing.assert_array_equal(scene.match_kp, arrays["match_kp"])
    assert scene.keypoint_rows(1) == slice(4, 9)
    assert list(scene.gt_outlier) == [False, False, True]
    assert scene.gt_K is None


def test_intrinsics_keys_round_trip_and_are_checked(tmp_path):
    """The optional intrinsics_K / intrinsics_source (what the pointmaps assume); files without them still load."""
    arrays = numpy_only_scene_arrays()
    K = np.tile(np.array([[500.0, 0, 31.5], [0, 500.0, 23.5], [0, 0, 1]]), (3, 1, 1))
    scene = read_scene(save(tmp_path, {**arrays, "intrinsics_K": K,
                                       "intrinsics_source": np.array(["estimated from the images"] * 3)}))
    np.testing.assert_array_equal(scene.intrinsics_K, K)
    back = read_scene(save(tmp_path, scene.to_arrays()))
    assert back.intrinsics_source.tolist() == ["estimated from the images"] * 3
    assert read_scene(save(tmp_path, arrays)).intrinsics_K is None
    with pytest.raises(SceneFormatError, match="intrinsics_K"):
        read_scene(save(tmp_path, {**arrays, "intrinsics_K": K[:2]}))
    with pytest.raises(SceneFormatError, match="intrinsics_K"):
        read_scene(save(tmp_path, {**arrays, "intrinsics_K": -K}))


def test_other_writers_dtypes_are_accepted(tmp_path):
    # programs in other languages write bytes strings, 32-bit integers and float32
    arrays = numpy_only_scene_arrays()
    arrays.update(format=np.array(b"gmsfm-scene"), version=np.array(1, np.int32),
                  view_names=arrays["view_names"].astype("S"), image_sizes=arrays["image_sizes"].astype(np.uint16),
                  kp_offsets=arrays["kp_offsets"].astype(np.int32), match_offsets=arrays["match_offsets"].astype(np.int32),
                  match_kp=arrays["match_kp"].astype(np.int32), kp_xy=arrays["kp_xy"].astype(np.float32))
    scene = read_scene(save(tmp_path, arrays))
    assert list(scene.view_names) == ["a.jpg", "b.jpg", "c.jpg"] and scene.match_kp.dtype == np.int64
    np.testing.assert_allclose(scene.kp_xy, numpy_only_scene_arrays()["kp_xy"], rtol=1e-6)


def test_round_trip_is_exact(tmp_path):
    scene = make_scene("orbit-small", seed=3)
    path = write_scene(scene, tmp_path / "s.npz")
    again = read_scene(path)
    for key, value in scene.to_arrays().items():
        np.testing.assert_array_equal(value, again.to_arrays()[key], err_msg=key)
    assert not list(tmp_path.glob("*.tmp")), "atomic write left a temporary file"


# one corruption per rule: (key, how to break it, words the message must contain)
CORRUPTIONS = [
    ("format", lambda a: a.update(format=np.array("other")), "gmsfm-scene"),
    ("version", lambda a: a.update(version=np.array(2)), "integer 1"),
    ("view_names", lambda a: a.update(view_names=np.array(["a", "a", "c"])), "unique"),
    ("view_names", lambda a: a.update(view_names=np.array([1, 2, 3])), "strings"),
    ("image_sizes", lambda a: a.update(image_sizes=np.array([[100, 80], [0, 80], [1, 1]])), "positive"),
    ("image_sizes", lambda a: a.update(image_sizes=np.ones((3, 3), int)), "shape"),
    ("kp_offsets", lambda a: a.update(kp_offsets=np.array([0, 4, 9], np.int64)), "shape"),
    ("kp_offsets", lambda a: a.update(kp_offsets=np.array([0, 9, 4, 12], np.int64)), "non-decreasing"),
    ("kp_offsets", lambda a: a.update(kp_offsets=np.array([0, 4, 9, 11], np.int64)), "end"),
    ("kp_offsets", lambda a: a.update(kp_offsets=np.array([1, 4, 9, 12], np.int64)), "start at 0"),
    ("kp_offsets", lambda a: a.update(kp_offsets=np.array([0.0, 4, 9, 12])), "integers"),
    ("kp_xy", lambda a: a["kp_xy"].__setitem__((3, 1), np.nan), "non-finite"),
    ("kp_xy", lambda a: a.update(kp_xy=a["kp_xy"][:, :1]), "shape"),
    ("kp_pts3d", lambda a: a["kp_pts3d"].__setitem__((0, 2), np.inf), "non-finite"),
    ("kp_pts3d", lambda a: a.update(kp_pts3d=a["kp_pts3d"][:-1]), "shape"),
    ("kp_conf", lambda a: a["kp_conf"].__setitem__(2, -1.0), ">= 0"),
    ("pair_index", lambda a: a.update(pair_index=np.array([[0, 1], [1, 3]])), "[0, 3)"),
    ("pair_index", lambda a: a.update(pair_index=np.array([[1, 0], [1, 2]])), "i < j"),
    ("pair_index", lambda a: a.update(pair_index=np.array([[0, 1], [0, 1]])), "more than once"),
    ("match_offsets", lambda a: a.update(match_offsets=np.array([0, 3, 4], np.int64)), "end"),
    ("match_kp", lambda a: a["match_kp"].__setitem__((0, 1), 99), "[0, 12)"),
    ("match_kp", lambda a: a["match_kp"].__setitem__((0, 1), 0), "not a keypoint of view 1"),
    ("match_kp", lambda a: a["match_kp"].__setitem__((3, 0), 0), "not a keypoint of view 1"),
    ("match_conf", lambda a: a["match_conf"].__setitem__(4, np.nan), "non-finite"),
    ("match_conf", lambda a: a["match_conf"].__setitem__(4, -0.1), ">= 0"),
    ("match_conf", lambda a: a["match_conf"].__setitem__(4, 1e300), "<= 1e+12"),
    ("match_conf", lambda a: a.update(match_conf=np.ones(4)), "shape"),
    ("gt_cam_from_world", lambda a: a["gt_cam_from_world"].__setitem__((1, 0, 0), np.nan), "all NaN"),
    ("gt_cam_from_world", lambda a: a["gt_cam_from_world"].__setitem__((1, 0, 0), 2.0), "rotation"),
    ("gt_outlier", lambda a: a.update(gt_outlier=np.array([0, 1, 0])), "booleans"),
    ("match_kp", lambda a: a.pop("match_kp"), "missing"),
]


@pytest.mark.parametrize("key,breaker,words", CORRUPTIONS, ids=[f"{c[0]}-{i}" for i, c in enumerate(CORRUPTIONS)])
def test_each_broken_rule_names_its_key(tmp_path, key, breaker, words):
    arrays = numpy_only_scene_arrays()
    breaker(arrays)
    with pytest.raises(SceneFormatError) as info:
        read_scene(save(tmp_path, arrays))
    assert info.value.key == key
    assert f"'{key}'" in str(info.value) and words in str(info.value)


def test_pickled_key_is_refused_by_name(tmp_path):
    arrays = numpy_only_scene_arrays()
    arrays["view_names"] = np.array(["a", "b", {"not": "an array"}], dtype=object)
    with pytest.raises(SceneFormatError) as info:
        read_scene(save(tmp_path, arrays))
    assert info.value.key == "view_names" and "pickle" in str(info.value)


def test_truncated_file_is_refused(tmp_path):
    path = save(tmp_path, numpy_only_scene_arrays())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SceneFormatError) as info:
        read_scene(path)
    assert "truncated" in str(info.value)


def test_truncated_member_names_its_key(tmp_path):
    """A damaged array inside an intact archive is reported with that array's key."""
    arrays = numpy_only_scene_arrays()
    good = save(tmp_path, arrays)
    bad = tmp_path / "bad.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            payload = src.read(item.filename)
            if item.filename == "kp_xy.npy":
                payload = payload[: len(payload) - 40]
            dst.writestr(item, payload)
    with pytest.raises(SceneFormatError) as info:
        read_scene(bad)
    assert info.value.key == "kp_xy"


def test_missing_file_and_non_archive(tmp_path):
    with pytest.raises(SceneFormatError, match="does not exist"):
        read_scene(tmp_path / "nope.npz")
    np.save(tmp_path / "one.npy", np.zeros(3))
    (tmp_path / "one.npz").write_bytes((tmp_path / "one.npy").read_bytes())
    with pytest.raises(SceneFormatError, match="single array"):
        read_scene(tmp_path / "one.npz")


def test_in_memory_scene_is_validated_too():
    arrays = numpy_only_scene_arrays()
    arrays.pop("format"), arrays.pop("version")
    arrays["match_conf"] = -arrays["match_conf"]
    with pytest.raises(SceneFormatError, match="match_conf"):
        Scene(**arrays)


def test_subset_reindexes_views_keypoints_and_matches():
    scene = make_scene("orbit-small", seed=0)
    views = [7, 2, 5]
    sub = scene.subset(views)
    assert list(sub.view_names) == [scene.view_names[v] for v in views]
    # pair (2, 5) of the original is pair (1, 2) of the subset, with the same matched pixels
    p_old = scene.pair_lookup()[(2, 5)]
    p_new = sub.pair_lookup()[(1, 2)]
    np.testing.assert_array_equal(scene.kp_xy[scene.match_kp[scene.match_rows(p_old)]],
                                  sub.kp_xy[sub.match_kp[sub.match_rows(p_new)]])
    # pair (5, 7) becomes (0, 2) with its columns swapped
    p_old = scene.pair_lookup()[(5, 7)]
    p_new = sub.pair_lookup()[(0, 2)]
    np.testing.assert_array_equal(scene.kp_xy[scene.match_kp[scene.match_rows(p_old)][:, ::-1]],
                                  sub.kp_xy[sub.match_kp[sub.match_rows(p_new)]])
