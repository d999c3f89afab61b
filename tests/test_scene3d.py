"""The 3D scene: frusta where the cameras are, colours that mean what the legend says, a GLB that loads back."""

import json
import re

import numpy as np
import pytest
import trimesh

from gmsfm_lite import scene3d
from gmsfm_lite.cli import main
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.geometry import camera_centers, project_points
from gmsfm_lite.metrics import transform_cameras
from gmsfm_lite.reconstruction import Reconstruction
from gmsfm_lite.synthetic import preset, synthesize


@pytest.fixture(scope="module")
def small():
    """6 scene views + 2 sky views, few keypoints: the true cameras are the test's cameras."""
    cfg = preset("orbit-small", n_views=6, keypoints_per_view=120, n_outlier_views=2)
    scene, _ = synthesize(cfg, seed=0)
    return scene


def frusta(scene, prefix="camera_"):
    """{view: (5, 3) world vertices, apex then image corners} of the frusta whose node name starts with ``prefix``.

    A true frustum is dashed: each edge ``TRUTH_DASHES`` dashes of two vertices, the edges from the apex
    first, then the rectangle's from corner 1; each edge's first dash starts at its first end.
    """
    out = {}
    two_d = 2 * scene3d.TRUTH_DASHES
    for node in scene.graph.nodes_geometry:
        if re.fullmatch(prefix + r"\d{4}", node):
            transform, geom = scene.graph[node]
            path = scene.geometry[geom]
            verts = path.vertices if len(path.vertices) == 5 else path.vertices[[0] + [k * two_d for k in (4, 5, 6, 7)]]
            out[int(node[-4:])] = trimesh.transform_points(verts, transform)
    return out


def entity_colors(scene, node):
    """The distinct RGBA colours of a frustum's lines."""
    return {tuple(c) for c in scene.geometry[scene.graph[node][1]].colors}


def test_frustum_apexes_sit_at_the_camera_centres_and_corners_at_the_image_corners(small):
    T, K, sizes = small.gt_cam_from_world, small.gt_K, small.image_sizes
    s = scene3d.camera_scene(T, K, sizes, frustum_depth=0.7)
    drawn = frusta(s)
    assert sorted(drawn) == list(range(small.n_views))
    for v, verts in drawn.items():
        assert np.allclose(verts[0], camera_centers(T[v]), atol=1e-9)
        uv, depth = project_points(K[v], T[v], verts[1:])
        w, h = sizes[v]
        assert np.allclose(uv, [[0, 0], [w, 0], [w, h], [0, h]], atol=1e-6)  # the image's own rectangle
        assert np.allclose(depth, 0.7)


def test_one_frustum_per_registered_view_and_none_for_the_others(small):
    T = small.gt_cam_from_world.copy()
    registered = np.ones(small.n_views, bool)
    registered[[2, 5]] = False
    T[2] = np.nan  # an unregistered view's pose is NaN, as in a Reconstruction
    s = scene3d.camera_scene(T, small.gt_K, small.image_sizes, registered)
    assert sorted(frusta(s)) == np.flatnonzero(registered).tolist()
    assert not frusta(s, "gt_camera_")


def test_frusta_share_a_colour_within_a_community_and_differ_across(small):
    groups = np.array([0, 0, 1, 1, 2, 2, 3, -1])
    s = scene3d.camera_scene(small.gt_cam_from_world, small.gt_K, small.image_sizes, groups=groups)
    colour = {v: entity_colors(s, f"camera_{v:04d}") for v in range(small.n_views)}
    assert all(len(c) == 1 for c in colour.values())  # one colour per frustum
    assert colour[0] == colour[1] and colour[2] == colour[3] and colour[4] == colour[5]
    assert len({next(iter(colour[v])) for v in (0, 2, 4, 6, 7)}) == 5
    assert "C0" in scene3d.legend_text(s) and "C3" in scene3d.legend_text(s)


def test_view_groups_are_the_groups_mso_optimised_else_the_gvp_communities():
    from types import SimpleNamespace

    recon = SimpleNamespace(n_views=5)
    mso = SimpleNamespace(reconstruction=recon, history={"groups": [[0, 3], [1]]}, gvp=None)
    assert scene3d.view_groups_of(mso).tolist() == [0, 1, -1, 0, -1]
    gvp = SimpleNamespace(community_of=np.array([1, 1, 0, 2, 2]))
    gvp_only = SimpleNamespace(reconstruction=recon, history={}, gvp=gvp)
    assert scene3d.view_groups_of(gvp_only).tolist() == [1, 1, 0, 2, 2]
    assert scene3d.view_groups_of(SimpleNamespace(reconstruction=recon, history={}, gvp=None)) is None


def test_pruned_views_are_struck_out_truths_and_planted_estimates_vermillion(small):
    gt = small.gt_cam_from_world
    planted = small.gt_outlier.copy()
    pruned = np.zeros(small.n_views, bool)
    pruned[np.flatnonzero(planted)[0]] = True  # one sky view pruned, the other registered
    T = np.where(pruned[:, None, None], np.nan, gt)
    s = scene3d.camera_scene(T, small.gt_K, small.image_sizes, ~pruned, pruned=pruned, planted=planted,
                             gt_cam_from_world=gt)
    vermillion = tuple(scene3d._rgba(scene3d.PLANTED_COLOR))
    black = tuple(scene3d._rgba(scene3d.TRUTH_COLOR))
    assert sorted(frusta(s, "gt_camera_")) == list(range(small.n_views))  # every true frustum, pruned ones too
    (p,) = np.flatnonzero(pruned)
    (kept_sky,) = np.flatnonzero(planted & ~pruned)
    assert f"camera_{p:04d}" not in s.graph.nodes_geometry
    assert entity_colors(s, f"gt_camera_{p:04d}") == {vermillion}
    n_lines = {v: len(s.geometry[f"gt_camera_{v:04d}"].entities) for v in range(small.n_views)}
    dashes = scene3d.TRUTH_DASHES  # the truth is dashed: every edge in dashes
    assert n_lines[p] == 10 * dashes and n_lines[kept_sky] == 8 * dashes  # struck out: the rectangle's two diagonals
    assert len(s.geometry[f"camera_{kept_sky:04d}"].entities) == 5        # an estimate is solid
    assert entity_colors(s, f"camera_{kept_sky:04d}") == {vermillion}
    assert entity_colors(s, f"gt_camera_{kept_sky:04d}") == {black}
    assert f"views [{p}]" in scene3d.legend_text(s)


def test_error_colours_run_from_the_bottom_to_the_top_of_the_colour_map(small):
    errors = np.array([0.0, 1.0, 2.5, 5.0, 50.0, 0.0, 0.0, 0.0])
    s = scene3d.camera_scene(small.gt_cam_from_world, small.gt_K, small.image_sizes, errors=errors, error_max=5.0)
    from matplotlib import colormaps

    def colour(v):
        (c,) = entity_colors(s, f"camera_{v:04d}")
        return np.array(c)

    lo, hi = scene3d.ERROR_CMAP_RANGE  # the map cut to its blue-to-green part
    assert np.allclose(colour(0), 255 * np.array(colormaps["viridis"](lo)), atol=1)
    assert np.allclose(colour(3), 255 * np.array(colormaps["viridis"](hi)), atol=1)
    assert np.array_equal(colour(3), colour(4))  # clipped at error_max
    assert not np.array_equal(colour(1), colour(2))


def test_the_colours_a_student_must_tell_apart_stay_apart_for_a_colour_blind_eye_too():
    """Issue 26: low-error frusta looked like the black truth, community amber like planted vermillion.

    ``colour_distance`` is the smallest CIELAB ΔE over normal vision and simulated protanopia,
    deuteranopia and tritanopia. The viridis bottom (0.0) sits 29 from black, amber 18 from vermillion.
    """
    from matplotlib import colormaps
    from gmsfm_lite.figures import colour_distance

    cmap = colormaps[scene3d.ERROR_CMAP]
    lo, hi = scene3d.ERROR_CMAP_RANGE
    error_colours = [cmap(lo + (hi - lo) * t)[:3] for t in np.linspace(0, 1, 11)]
    communities = list(scene3d.COMMUNITY_COLORS)
    reserved = {"truth": scene3d.TRUTH_COLOR, "planted": scene3d.PLANTED_COLOR, "background": "#FFFFFF"}
    for name, colour in reserved.items():
        assert min(colour_distance(c, colour) for c in communities) >= 30, name
        assert min(colour_distance(c, colour) for c in error_colours) >= 30, name
    assert colour_distance(scene3d.TRUTH_COLOR, scene3d.PLANTED_COLOR) >= 30
    assert colour_distance(scene3d.NO_GROUP_COLOR, scene3d.TRUTH_COLOR) >= 30
    assert colour_distance(scene3d.NO_GROUP_COLOR, scene3d.PLANTED_COLOR) >= 30
    pairs = [(a, b) for k, a in enumerate(communities) for b in communities[k + 1:]]
    assert min(colour_distance(a, b) for a, b in pairs) >= 14           # the communities from each other
    assert colour_distance(error_colours[0], error_colours[-1]) >= 30   # and the map's two ends
    # what the issue saw, as a check that the measure can fail
    assert colour_distance(cmap(0.0)[:3], "#000000") < 30 and colour_distance("#E69F00", "#D55E00") < 30


def test_reconstruction_scene_aligns_the_estimate_onto_the_truth(small):
    """An estimate that is the truth in another world (scaled, turned, moved) lands on the truth."""
    gt = small.gt_cam_from_world
    R, t = trimesh.transformations.rotation_matrix(1.1, [0.2, 1, 0.5])[:3, :3], np.array([4.0, -2, 1])
    est = transform_cameras(gt, 0.3, R, t)
    points = small.gt_points3d @ (0.3 * R).T + t
    n = small.n_views
    recon = Reconstruction(view_names=small.view_names, image_sizes=small.image_sizes, K=small.gt_K,
                           cam_from_world=est, registered=np.ones(n, bool), pruned=np.zeros(n, bool),
                           points3d=points, point_conf=np.ones(len(points)),
                           track_offsets=np.arange(len(points) + 1), track_kp=np.zeros(len(points), np.int64))
    s = scene3d.reconstruction_scene(recon, gt_cam_from_world=gt, planted=small.gt_outlier, anchor=0,
                                     color_by="error", points_by="confidence")
    est_frusta, gt_frusta = frusta(s), frusta(s, "gt_camera_")
    assert sorted(est_frusta) == sorted(gt_frusta) == list(range(n))
    for v in range(n):
        assert np.allclose(est_frusta[v], gt_frusta[v], atol=1e-6)
    assert len(points) < scene3d.MAX_POINTS and np.allclose(s.geometry["points"].vertices, small.gt_points3d, atol=1e-6)
    assert np.allclose(s.geometry["anchor"].vertices.mean(0), camera_centers(gt[0]), atol=1e-6)
    with pytest.raises(ConfigError, match="needs gt_cam_from_world"):
        scene3d.reconstruction_scene(recon, color_by="error", points_by="none")


def test_the_default_frustum_depth_follows_the_camera_spacing_or_the_distance_to_the_points(small):
    centres = camera_centers(small.gt_cam_from_world)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    np.fill_diagonal(d, np.inf)
    spacing = 0.5 * np.median(d.min(1))
    assert np.isclose(scene3d.frustum_depth_rule(centres), spacing)
    near = centres.mean(0) + np.zeros((10, 3))  # points among the cameras: the spacing decides
    assert np.isclose(scene3d.frustum_depth_rule(centres, near), spacing)
    far = centres.mean(0) + np.array([0.0, 0.0, 1000.0]) + np.zeros((10, 3))  # a wall far away: its distance does
    assert np.isclose(scene3d.frustum_depth_rule(centres, far),
                      0.1 * np.median(np.linalg.norm(centres - far[0], axis=1)))
    # cameras collapsed onto the points' median (both lengths 0): 5 % of the points' box diagonal
    box = np.array([[0, 0, 0], [3.0, 4, 0]] * 50)
    assert np.isclose(scene3d.frustum_depth_rule(np.tile([1.5, 2.0, 0.0], (3, 1)), box), 0.05 * 5.0)
    assert scene3d.frustum_depth_rule(np.zeros((1, 3))) == 1.0


def test_points_are_subsampled_to_max_points_with_a_seed(small):
    P = np.random.default_rng(0).normal(size=(500, 3))
    a = scene3d.camera_scene(small.gt_cam_from_world, small.gt_K, small.image_sizes, points3d=P, max_points=100)
    b = scene3d.camera_scene(small.gt_cam_from_world, small.gt_K, small.image_sizes, points3d=P, max_points=100)
    assert len(a.geometry["points"].vertices) == 100
    assert np.array_equal(a.geometry["points"].vertices, b.geometry["points"].vertices)


def test_a_stray_point_is_left_out_so_the_viewer_keeps_aiming_at_the_scene(small):
    P = np.random.default_rng(0).uniform(-1, 1, size=(500, 3))  # a cloud with no tail
    P[7] = [1e4, 0, 0]
    P[8] = np.nan
    s = scene3d.camera_scene(small.gt_cam_from_world, small.gt_K, small.image_sizes, points3d=P)
    assert len(s.geometry["points"].vertices) == 498
    assert np.abs(s.geometry["points"].vertices).max() < 10
    assert "left out: 2" in scene3d.legend_text(s)


def test_bad_input_is_a_config_error_naming_the_array(small):
    T, K, sizes = small.gt_cam_from_world, small.gt_K, small.image_sizes
    with pytest.raises(ConfigError, match="K must have shape"):
        scene3d.camera_scene(T, K[:3], sizes)
    with pytest.raises(ConfigError, match="groups must have shape"):
        scene3d.camera_scene(T, K, sizes, groups=np.zeros(3, int))
    with pytest.raises(ConfigError, match="not both"):
        scene3d.camera_scene(T, K, sizes, groups=np.zeros(8, int), errors=np.zeros(8))
    with pytest.raises(ConfigError, match="anchor 99"):
        scene3d.camera_scene(T, K, sizes, anchor=99)
    with pytest.raises(ConfigError, match=r"registered views \[1\]"):
        scene3d.camera_scene(np.where(np.arange(8)[:, None, None] == 1, np.nan, T), K, sizes, np.ones(8, bool))
    with pytest.raises(ConfigError, match="no legend"):
        scene3d.legend_text(trimesh.Scene())


def test_the_html_viewer_loads_nothing_from_the_network(small):
    s = scene3d.camera_scene(small.gt_cam_from_world, small.gt_K, small.image_sizes, points3d=small.gt_points3d)
    page = scene3d.scene_html(s)
    assert "THREE.WebGLRenderer" in page and "data:text/plain;base64," in page  # three.js and the GLB, inline
    assert not re.search(r"""<script[^>]*\ssrc\s*=""", page)
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page)
    assert not re.search(r"""(import\s*\(|fetch\s*\(|\.load\s*\(|url\s*\()\s*["']?(https?:)?//""", page)
    both = scene3d.show_scene({"one": s, "two": s}, height=300).data
    assert both.count("<iframe") == 2 and both.count('height="300px"') == 2
    assert "estimate" in both and "&lt;/script&gt;" in both  # the legend, and each page escaped into srcdoc


def test_run_writes_a_glb_with_one_camera_per_registered_view_and_the_points(tmp_path, capsys):
    scene_file, out = tmp_path / "s.npz", tmp_path / "out"
    assert main(["synth", "--preset", "orbit-small", "--views", "6", "--outliers", "1", "--out", str(scene_file)]) == 0
    assert main(["run", str(scene_file), "--out", str(out), "--ga-iterations", "30", "--ba-iterations", "20",
                 "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    loaded = trimesh.load(out / "scene.glb")
    assert isinstance(loaded, trimesh.Scene)
    names = set(loaded.graph.nodes_geometry)
    cameras = sorted(n for n in names if re.fullmatch(r"camera_\d{4}", n))
    assert len(cameras) == len(report["registered"]) > 0
    ply = trimesh.load(out / "points.ply").vertices
    assert len(ply) == report["n_points"]
    glb_points = loaded.geometry["points"].vertices
    assert "points" in names and len(glb_points) == min(int(scene3d._inside_widened_box(ply).sum()), scene3d.MAX_POINTS)
    assert np.isin(glb_points.round(4).view([("", float)] * 3), ply.round(4).view([("", float)] * 3)).all()
    assert not any(n.startswith("gt_camera_") for n in names)  # the PLY's world: no truth drawn
    assert (out / "points.ply").exists() and not list(tmp_path.glob(".out.tmp-*"))
