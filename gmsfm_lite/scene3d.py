"""A reconstruction you can turn in your hands: cameras as frusta and points in a ``trimesh.Scene``.

The 3D counterpart of :func:`figures.cameras_from_above` / :func:`figures.cameras_against_truth`,
at the "reconstruction -> figures, export" end of the data flow. Three layers:

* :func:`camera_scene` — arrays in, ``trimesh.Scene`` out; every pose given is drawn in the
  one world it is given in (plotting only, like ``figures``: nothing is aligned here);
* :func:`reconstruction_scene` — a :class:`~gmsfm_lite.reconstruction.Reconstruction`, optionally
  with its ground truth: the estimate (cameras and points) is moved onto the true world by the
  similarity the metrics use (:func:`~gmsfm_lite.metrics.align_to_ground_truth`);
* :func:`result_scene` — what :func:`gmsfm_lite.run` returns plus its scene: one call for a notebook.

:func:`show_scene` puts one scene (or several side by side) in a notebook through trimesh's
three.js viewer, which is bundled inside the trimesh wheel and works offline; :func:`legend_text`
says what the colours mean; :func:`write_scene_glb` is the ``scene.glb`` of ``gmsfm-lite run``.

Node names, so a test or a student can find things: ``camera_0007`` (estimated frustum of view 7),
``gt_camera_0007`` (its true frustum), ``anchor`` (a small sphere at the anchor's centre), ``points``.

Colours (all from :mod:`gmsfm_lite.figures.base`: ``COLORS``, ``COMMUNITY_COLORS_3D``, ``ERROR_CMAP``;
picked to stay apart for a colour-blind eye too, ``figures.colour_distance``):

* estimated frusta: solid lines, by community (:data:`COMMUNITY_COLORS`, cycled after 7; light grey
  for a view in none), by per-view error (``viridis`` cut to its blue-to-green part,
  ``ERROR_CMAP_RANGE``, from 0 to ``error_max``, clipped), or all blue;
* a planted view the method registered: vermillion;
* ground truth: black **dashed** lines; a pruned view has no estimate, so its *true* frustum is drawn
  in vermillion, dashed, with a cross over its image rectangle (struck out);
* points: like the view that saw them first, by confidence (the same cut ``viridis`` over the log
  confidence, 5th to 95th percentile), or grey.
"""

from __future__ import annotations

import html
from typing import Mapping, Sequence

import numpy as np

from .errors import ConfigError
from .figures.base import COLORS, COMMUNITY_COLORS_3D, ERROR_CMAP, ERROR_CMAP_RANGE
from .geometry import camera_centers, invert_rigid, rotation_angle_deg
from .metrics import align_to_ground_truth, transform_cameras

#: community c gets ``COMMUNITY_COLORS[c % 7]`` (``figures.base.COMMUNITY_COLORS_3D``: no amber, no yellow,
#: no black or grey — those are the planted views', the background's, the truth's and no community's).
COMMUNITY_COLORS = COMMUNITY_COLORS_3D
ESTIMATE_COLOR = COLORS["scene"]      # blue
NO_GROUP_COLOR = COLORS["ungrouped"]  # light grey: a registered view in no community (blue is community 0's)
TRUTH_COLOR = COLORS["truth"]         # black, drawn dashed
PLANTED_COLOR = COLORS["outlier"]     # vermillion
POINT_COLOR = COLORS["points"]        # grey
#: dashes per edge of a true frustum (the estimate's edges are solid)
TRUTH_DASHES = 5

#: Most points a scene holds: a seeded random subset above it keeps a GLB and a notebook small
#: (20,000 points are about 320 kB of GLB).
MAX_POINTS = 20_000


def _rgba(hex_color: str) -> np.ndarray:
    """'#RRGGBB' -> (4,) uint8 RGBA, opaque."""
    h = hex_color.lstrip("#")
    return np.array([int(h[i:i + 2], 16) for i in (0, 2, 4)] + [255], np.uint8)


def _colormap(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """(M,) values -> (M, 4) uint8 RGBA through :data:`ERROR_CMAP` cut to ``ERROR_CMAP_RANGE``, clipped to
    [vmin, vmax]: vmin is the cut's bottom (blue), vmax its top (green)."""
    from matplotlib import colormaps

    t = np.clip((np.asarray(values, float) - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    lo, hi = ERROR_CMAP_RANGE
    return (255 * colormaps[ERROR_CMAP](lo + (hi - lo) * t)).round().astype(np.uint8)


def _finite_poses(T: np.ndarray) -> np.ndarray:
    return np.isfinite(T).reshape(len(T), -1).all(1)


def _robust_box(points3d: np.ndarray) -> np.ndarray:
    """(2, 3) the 2nd and 98th percentile of the points per axis: their extent without stray points."""
    return np.percentile(points3d, [2, 98], axis=0)


def _inside_widened_box(points3d: np.ndarray) -> np.ndarray:
    """(Q,) bool: inside the points' 2nd–98th percentile box widened by half its size on every side.

    The few points outside are strays: the three.js viewer aims at the centre of everything drawn,
    so one stray point far off would turn the view away from the scene.
    """
    if not len(points3d):
        return np.zeros(0, bool)
    lo, hi = _robust_box(points3d)
    margin = 0.5 * (hi - lo)
    return ((points3d >= lo - margin) & (points3d <= hi + margin)).all(1)


def frustum_depth_rule(centres: np.ndarray, points3d: np.ndarray | None = None) -> float:
    """The default frustum depth: the larger of two lengths, so frusta neither overlap nor vanish.

    * half the median distance from a camera to its nearest other camera (``centres`` (M, 3)):
      on a ring of cameras, neighbouring frusta just about touch;
    * a tenth of the median distance from a camera to the median of the points (``points3d``
      (Q, 3)): on a short sweep of cameras in front of a wall, the frusta still show.

    When both are 0 (one camera, or cameras collapsed onto one spot, without points), 5 % of the
    diagonal of the points' 2nd–98th percentile box, else 1.0.
    """
    from scipy.spatial import cKDTree

    lengths = [0.0]
    if len(centres) >= 2:
        lengths.append(0.5 * float(np.median(cKDTree(centres).query(centres, k=2)[0][:, 1])))
    if points3d is not None and len(points3d) and len(centres):
        lengths.append(0.1 * float(np.median(np.linalg.norm(centres - np.median(points3d, axis=0), axis=1))))
    d = max(lengths)
    if d > 0:
        return d
    if points3d is not None and len(points3d):
        d = 0.05 * float(np.linalg.norm(np.diff(_robust_box(points3d), axis=0)))
        if d > 0:
            return d
    return 1.0


def frustum_corners(cam_from_world: np.ndarray, K: np.ndarray, image_size, depth: float) -> np.ndarray:
    """A camera's frustum: (5, 3) world points, the apex (camera centre) then the image corners at ``depth``.

    ``cam_from_world`` (4, 4), ``K`` (3, 3), ``image_size`` (width, height) px. The corners are the
    rays ``K^-1 (u, v, 1)`` of the pixel corners (0, 0), (W, 0), (W, H), (0, H) scaled to depth
    ``depth`` along the camera's z axis, so the rectangle has the image's aspect and the focal's
    field of view (an off-centre principal point tilts the pyramid, as it should).
    """
    w, h = float(image_size[0]), float(image_size[1])
    pixels = np.array([[0.0, 0.0, 1.0], [w, 0.0, 1.0], [w, h, 1.0], [0.0, h, 1.0]])
    in_cam = depth * (np.linalg.solve(K, pixels.T).T)
    in_cam = np.vstack([np.zeros(3), in_cam])
    world_from_cam = invert_rigid(cam_from_world)
    return in_cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]


def _frustum_path(corners: np.ndarray, color: np.ndarray, struck_out: bool, dashed: bool = False):
    """A Path3D of the 4 edges from the apex, the image rectangle and (struck out) its two diagonals.

    Solid: 5 entities (4 apex edges, the rectangle as one closed line), 7 struck out. ``dashed`` (the
    truth): every edge as :data:`TRUTH_DASHES` separate dashes, half the edge drawn.
    """
    import trimesh
    from trimesh.path.entities import Line

    if not dashed:
        lines = [Line([0, 1]), Line([0, 2]), Line([0, 3]), Line([0, 4]), Line([1, 2, 3, 4, 1])]
        if struck_out:
            lines += [Line([1, 3]), Line([2, 4])]
        return trimesh.path.Path3D(entities=lines, vertices=corners, colors=np.tile(color, (len(lines), 1)),
                                   process=False)
    edges = [(0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1)] + ([(1, 3), (2, 4)] if struck_out else [])
    # dash k covers [k, k + 0.5] / TRUTH_DASHES of the edge, so each edge starts with a dash at its first end
    starts = np.arange(TRUTH_DASHES) / TRUTH_DASHES
    t = np.stack([starts, starts + 0.5 / TRUTH_DASHES], 1).reshape(-1)
    vertices = np.concatenate([corners[a] + t[:, None] * (corners[b] - corners[a]) for a, b in edges])
    lines = [Line([2 * k, 2 * k + 1]) for k in range(len(edges) * TRUTH_DASHES)]
    return trimesh.path.Path3D(entities=lines, vertices=vertices, colors=np.tile(color, (len(lines), 1)),
                               process=False)


def _frustum_colors(groups, errors, error_max: float, planted: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 colour of each estimated frustum: community or error colour, planted views vermillion."""
    colors = _view_colors(len(planted), groups, errors, error_max)
    colors[planted] = _rgba(PLANTED_COLOR)
    return colors


def _view_colors(n: int, groups, errors, error_max: float) -> np.ndarray:
    """(N, 4) uint8 colour of each view, from community labels or per-view errors (all blue without)."""
    if groups is not None and errors is not None:
        raise ConfigError("colour the cameras by groups or by errors, not both")
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != (n,):
            raise ConfigError(f"groups must have shape ({n},) (a community label per view), got {groups.shape}")
        palette = np.stack([_rgba(c) for c in COMMUNITY_COLORS])
        colors = palette[np.mod(groups, len(COMMUNITY_COLORS))]
        colors[groups < 0] = _rgba(NO_GROUP_COLOR)
        return colors
    if errors is not None:
        errors = np.asarray(errors, float)
        if errors.shape != (n,):
            raise ConfigError(f"errors must have shape ({n},) (one error per view), got {errors.shape}")
        if not error_max > 0:
            raise ConfigError(f"error_max must be > 0, got {error_max}")
        return _colormap(np.nan_to_num(errors, nan=error_max), 0.0, error_max)
    return np.tile(_rgba(ESTIMATE_COLOR), (n, 1))


def _bool_mask(mask, n: int, name: str) -> np.ndarray:
    if mask is None:
        return np.zeros(n, bool)
    mask = np.asarray(mask, bool)
    if mask.shape != (n,):
        raise ConfigError(f"{name} must have shape ({n},) (one flag per view), got {mask.shape}")
    return mask


def _subsample(n: int, k: int, seed: int) -> np.ndarray:
    """Sorted indices of at most ``k`` of ``n`` items (all of them when n <= k)."""
    if n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


def camera_scene(cam_from_world: np.ndarray, K: np.ndarray, image_sizes: np.ndarray,
                 registered: np.ndarray | None = None, *, points3d: np.ndarray | None = None,
                 point_colors: np.ndarray | None = None, groups: np.ndarray | None = None,
                 errors: np.ndarray | None = None, error_max: float = 5.0, anchor: int | None = None,
                 pruned: np.ndarray | None = None, planted: np.ndarray | None = None,
                 gt_cam_from_world: np.ndarray | None = None, gt_K: np.ndarray | None = None,
                 frustum_depth: float | None = None, max_points: int = MAX_POINTS, seed: int = 0,
                 legend_extra: Sequence[str] = ()):
    """Cameras as frusta (and points) in a ``trimesh.Scene``; every array in one world, nothing aligned.

    Args:
        cam_from_world: (N, 4, 4) estimated poses (rows of unregistered views are ignored).
        K: (N, 3, 3) estimated intrinsics.
        image_sizes: (N, 2) width, height in px.
        registered: (N,) bool, views with an estimate to draw (default: every finite pose).
        points3d: (Q, 3) world points; at most ``max_points`` of them, a seeded random subset, after
            leaving out strays outside the 2nd–98th percentile box widened by half its size per side.
        point_colors: (Q, 3 or 4) uint8 colours of the points (default grey).
        groups: (N,) int community label per view (-1: none); colours the estimated frusta.
        errors: (N,) non-negative per-view error (NaN: unknown, drawn as the worst); colours the
            estimated frusta through the cut ``viridis`` (blue to green) from 0 to ``error_max`` (clipped).
        anchor: the view that fixed the gauge: a small black sphere at its estimated centre.
        pruned: (N,) bool, views removed by GVP: drawn as their true frustum, vermillion, dashed, struck out.
        planted: (N,) bool, views planted as outliers: an estimate of one is drawn vermillion.
        gt_cam_from_world: (N, 4, 4) true poses in the same world (NaN where unknown): black dashed frusta.
        gt_K: (N, 3, 3) true intrinsics for the true frusta (default ``K``; where that is not
            finite, e.g. a pruned view, the median focal with the principal point at the centre).
        frustum_depth: the frustum's depth in world units; default :func:`frustum_depth_rule` on
            the true centres when given, else on the estimated ones.
        legend_extra: lines appended to the legend (:func:`legend_text`).

    Returns:
        ``trimesh.Scene`` with nodes ``camera_NNNN`` (one per registered view), ``gt_camera_NNNN``
        (one per finite true pose), ``anchor`` and ``points`` where given; ``scene.metadata["legend"]``
        holds the legend lines.

    Raises:
        ConfigError: an array of the wrong shape, a registered view without a finite pose, or an
            anchor that is not a registered view.
    """
    import trimesh

    T = np.asarray(cam_from_world, float)
    n = len(T)
    K = np.asarray(K, float)
    sizes = np.asarray(image_sizes)
    for name, arr, shape in (("cam_from_world", T, (n, 4, 4)), ("K", K, (n, 3, 3)), ("image_sizes", sizes, (n, 2))):
        if arr.shape != shape:
            raise ConfigError(f"{name} must have shape {shape}, got {arr.shape}")
    finite = _finite_poses(T) & np.isfinite(K).reshape(n, -1).all(1)
    registered = finite if registered is None else _bool_mask(registered, n, "registered")
    if not finite[registered].all():
        raise ConfigError(f"registered views {np.flatnonzero(registered & ~finite).tolist()} have no finite pose or K")
    if anchor is not None and not (0 <= anchor < n and registered[anchor]):
        raise ConfigError(f"anchor {anchor} is not a registered view")
    pruned = _bool_mask(pruned, n, "pruned")
    planted = _bool_mask(planted, n, "planted")
    colors = _frustum_colors(groups, errors, error_max, planted)
    gt = None
    if gt_cam_from_world is not None:
        gt = np.asarray(gt_cam_from_world, float)
        if gt.shape != (n, 4, 4):
            raise ConfigError(f"gt_cam_from_world must have shape {(n, 4, 4)}, got {gt.shape}")
    P, n_stray = None, 0
    if points3d is not None:
        P = np.asarray(points3d, float).reshape(-1, 3)
        if point_colors is not None and len(point_colors) != len(P):
            raise ConfigError(f"point_colors must have one row per point ({len(P)}), got {len(point_colors)}")
        keep = np.flatnonzero(np.isfinite(P).all(1))
        keep = keep[_inside_widened_box(P[keep])]
        n_stray = len(P) - len(keep)
        keep = keep[_subsample(len(keep), max_points, seed)]
        P = P[keep]
        point_colors = None if point_colors is None else np.asarray(point_colors, np.uint8)[keep]

    # sized on the truth when there is one: the same frusta for every estimate of one scene
    reference = T[registered]
    if gt is not None and _finite_poses(gt).sum() >= 2:
        reference = gt[_finite_poses(gt)]
    depth = frustum_depth if frustum_depth is not None else frustum_depth_rule(camera_centers(reference), P)
    if not depth > 0:
        raise ConfigError(f"frustum_depth must be > 0, got {depth}")

    scene = trimesh.Scene()
    for v in np.flatnonzero(registered):
        scene.add_geometry(_frustum_path(frustum_corners(T[v], K[v], sizes[v], depth), colors[v], False),
                           node_name=f"camera_{v:04d}", geom_name=f"camera_{v:04d}")
    if gt is not None:
        gK = K.copy() if gt_K is None else np.asarray(gt_K, float)
        if gK.shape != (n, 3, 3):
            raise ConfigError(f"gt_K must have shape {(n, 3, 3)}, got {gK.shape}")
        no_k = ~np.isfinite(gK).reshape(n, -1).all(1)
        if no_k.any():  # a view without intrinsics still gets a plausible pyramid
            known = ~no_k
            f = float(np.median(gK[known][:, [0, 1], [0, 1]])) if known.any() else float(sizes.max()) * 1.2
            for v in np.flatnonzero(no_k):
                gK[v] = [[f, 0, sizes[v, 0] / 2], [0, f, sizes[v, 1] / 2], [0, 0, 1]]
        for v in np.flatnonzero(_finite_poses(gt)):
            color = _rgba(PLANTED_COLOR) if pruned[v] else _rgba(TRUTH_COLOR)
            scene.add_geometry(_frustum_path(frustum_corners(gt[v], gK[v], sizes[v], depth), color, pruned[v],
                                             dashed=True),
                               node_name=f"gt_camera_{v:04d}", geom_name=f"gt_camera_{v:04d}")
    if anchor is not None:
        sphere = trimesh.creation.icosphere(subdivisions=1, radius=0.12 * depth)
        sphere.apply_translation(camera_centers(T[anchor]))
        sphere.visual.face_colors = _rgba(TRUTH_COLOR)
        scene.add_geometry(sphere, node_name="anchor", geom_name="anchor")
    if P is not None and len(P):
        pc = np.tile(_rgba(POINT_COLOR), (len(P), 1)) if point_colors is None else point_colors
        scene.add_geometry(trimesh.PointCloud(P, colors=pc), node_name="points", geom_name="points")

    scene.metadata["legend"] = _legend(n, registered, groups, errors, error_max, anchor, pruned, planted, gt,
                                       P, n_stray, depth) + list(legend_extra)
    _oblique_view(scene)
    return scene


def _legend(n, registered, groups, errors, error_max, anchor, pruned, planted, gt, P, n_stray, depth) -> list[str]:
    """The legend lines of :func:`camera_scene`: what each colour and mark means, with counts."""
    lines = [f"{int(registered.sum())} of {n} views registered: one frustum each (apex at the camera centre, "
             f"image rectangle at depth {depth:.3g})"]
    if groups is not None:
        labels = sorted({int(g) for g in np.asarray(groups)[registered] if g >= 0})
        lines.append("frustum colour = community: " + ", ".join(
            f"C{g} {COMMUNITY_COLORS[g % len(COMMUNITY_COLORS)]}" for g in labels)
            + (f"; light grey {NO_GROUP_COLOR}: in no community" if (np.asarray(groups)[registered] < 0).any() else ""))
    elif errors is not None:
        lines.append(f"frustum colour = error, viridis cut to blue-green: blue 0 -> green {error_max:g} and above")
    else:
        lines.append(f"frustum colour: blue {ESTIMATE_COLOR} (estimate)")
    if (planted & registered).any():
        lines.append(f"vermillion {PLANTED_COLOR} frustum: a planted outlier view the method registered "
                     f"(views {np.flatnonzero(planted & registered).tolist()})")
    if gt is not None:
        lines.append(f"black {TRUTH_COLOR} dashed frusta: ground truth ({int(_finite_poses(gt).sum())} views; "
                     "estimates are solid)")
    if pruned.any():
        drawn = gt is not None and _finite_poses(gt)[pruned].any()
        lines.append(f"pruned by GVP: views {np.flatnonzero(pruned).tolist()}"
                     + (f"; their true frusta in vermillion {PLANTED_COLOR}, dashed, struck out" if drawn
                        else " (not drawn: no true pose given)"))
    if anchor is not None:
        lines.append(f"black sphere: the anchor, view {anchor} (it fixes the gauge)")
    if P is not None:
        stray = f" (left out: {n_stray} non-finite or far outside the cloud)" if n_stray else ""
        lines.append(f"{len(P)} points{stray}")
    return lines


def _oblique_view(scene) -> None:
    """Start the viewer tilted 55° off the world z axis (trimesh's default looks straight down z).

    Aimed at the centre of the scene's bounding box, the point trimesh's three.js page turns the view
    about, from a distance that fits the box's sphere into the vertical field of view (trimesh's own
    fit crops a wide scene in a short notebook frame; the box's sphere is loose, hence 0.9).
    """
    radius = max(0.5 * float(np.linalg.norm(scene.extents)), 1e-9)
    distance = 0.9 * radius / np.tan(np.radians(scene.camera.fov[1]) / 2)
    scene.set_camera(angles=(np.radians(55.0), 0.0, np.radians(30.0)), distance=distance,
                     center=scene.bounds.mean(axis=0))


def legend_text(scene) -> str:
    """What the colours of a scene from :func:`camera_scene` mean, one line each (for print or markdown)."""
    lines = scene.metadata.get("legend")
    if lines is None:
        raise ConfigError("this trimesh.Scene has no legend: build it with gmsfm_lite.scene3d.camera_scene")
    return "\n".join(f"- {line}" for line in lines)


def rotation_errors_deg(cam_from_world: np.ndarray, gt_cam_from_world: np.ndarray) -> np.ndarray:
    """(N,) angle in degrees between each estimated and true camera rotation (same world; NaN if unknown)."""
    R = np.asarray(cam_from_world, float)[:, :3, :3]
    Rg = np.asarray(gt_cam_from_world, float)[:, :3, :3]
    return rotation_angle_deg(R @ np.swapaxes(Rg, 1, 2))


def point_colors_by_view(recon, keypoint_view: np.ndarray, view_colors: np.ndarray) -> np.ndarray:
    """(Q, 4) uint8: each point in the colour of the first view of its track.

    ``keypoint_view`` (K,) is the view of every scene keypoint (``Scene.keypoint_view()``),
    ``view_colors`` (N, 4) the frusta's colours.
    """
    first = recon.track_kp[recon.track_offsets[:-1]]
    return view_colors[np.asarray(keypoint_view)[first]]


def point_colors_by_confidence(conf: np.ndarray) -> np.ndarray:
    """(Q, 4) uint8 the cut ``viridis`` over log confidence, from its 5th (blue) to its 95th percentile (green)."""
    logc = np.log(np.maximum(np.asarray(conf, float), 1e-12))
    if not len(logc):
        return np.zeros((0, 4), np.uint8)
    lo, hi = np.percentile(logc, [5, 95])
    return _colormap(logc, lo, hi)


def reconstruction_scene(recon, *, gt_cam_from_world: np.ndarray | None = None, gt_K: np.ndarray | None = None,
                         planted: np.ndarray | None = None, groups: np.ndarray | None = None,
                         anchor: int | None = None, color_by: str = "community", points_by: str = "view",
                         keypoint_view: np.ndarray | None = None, error_max: float = 5.0,
                         frustum_depth: float | None = None, max_points: int = MAX_POINTS, seed: int = 0):
    """A :class:`~gmsfm_lite.reconstruction.Reconstruction` as a ``trimesh.Scene`` (see :func:`camera_scene`).

    With ``gt_cam_from_world`` (N, 4, 4) the estimate is **aligned here**: the similarity
    ``(s, R, t)`` of :func:`~gmsfm_lite.metrics.align_to_ground_truth`, fitted on the registered views
    with a true pose that are not ``planted`` (so a misplaced outlier view does not bend the fit;
    on all registered views when fewer than 3 remain), moves the cameras and points onto the true
    world, where the true cameras are drawn. Without it the scene is in the reconstruction's own
    world (the frame of ``points.ply`` and the COLMAP model).

    Args:
        planted: (N,) bool views planted as outliers (``Scene.gt_outlier``).
        groups: (N,) int community per view (-1: none), for ``color_by="community"``.
        color_by: "community" (``groups``; all blue without them), "error" (rotation error in
            degrees against the truth after the alignment, the cut ``viridis`` from 0° (blue) to ``error_max``,
            default 5°, the AUC@5 threshold) or "none".
        points_by: "view" (the colour of the first view of the point's track; needs
            ``keypoint_view`` (K,)), "confidence" (``Reconstruction.point_conf``) or "none" (grey).

    Raises:
        ConfigError: an unknown ``color_by`` / ``points_by``, "error" without the truth, "view"
            without ``keypoint_view``, fewer than 3 registered views with a true pose to align.
    """
    if color_by not in ("community", "error", "none"):
        raise ConfigError(f"color_by must be 'community', 'error' or 'none', got {color_by!r}")
    if points_by not in ("view", "confidence", "none"):
        raise ConfigError(f"points_by must be 'view', 'confidence' or 'none', got {points_by!r}")
    if color_by == "error" and gt_cam_from_world is None:
        raise ConfigError("color_by='error' needs gt_cam_from_world")
    if points_by == "view" and keypoint_view is None:
        raise ConfigError("points_by='view' needs keypoint_view (Scene.keypoint_view())")
    n = recon.n_views
    planted_mask = _bool_mask(planted, n, "planted")
    T, P = recon.cam_from_world, recon.points3d
    legend_extra = []
    if gt_cam_from_world is not None:
        gt = np.asarray(gt_cam_from_world, float)
        fit = recon.registered & ~planted_mask & _finite_poses(gt)
        if fit.sum() < 3:
            fit = recon.registered
        s, R, t = align_to_ground_truth(recon.cam_from_world, gt, fit)
        T = np.full_like(recon.cam_from_world, np.nan)
        T[recon.registered] = transform_cameras(recon.cam_from_world[recon.registered], s, R, t)
        P = P @ (s * R).T + t
        legend_extra.append(f"estimate moved onto the ground truth by the similarity fitted on {int(fit.sum())} "
                            "registered views (metrics.align_to_ground_truth)")
    view_groups = groups if color_by == "community" else None
    errors = rotation_errors_deg(T, gt_cam_from_world) if color_by == "error" else None
    if color_by == "error":
        legend_extra.append("error = rotation error in degrees against the truth, after the alignment")
    view_colors = _frustum_colors(view_groups, errors, error_max, planted_mask)
    point_colors = None
    if points_by == "view":
        point_colors = point_colors_by_view(recon, keypoint_view, view_colors)
        legend_extra.append("points coloured like the first view of their track")
    elif points_by == "confidence":
        point_colors = point_colors_by_confidence(recon.point_conf)
        legend_extra.append("points coloured by confidence: viridis cut to blue-green, 5th (blue) to 95th (green) "
                            "percentile")
    return camera_scene(T, recon.K, recon.image_sizes, recon.registered, points3d=P, point_colors=point_colors,
                        groups=view_groups, errors=errors, error_max=error_max, anchor=anchor, pruned=recon.pruned,
                        planted=planted_mask, gt_cam_from_world=gt_cam_from_world, gt_K=gt_K,
                        frustum_depth=frustum_depth, max_points=max_points, seed=seed, legend_extra=legend_extra)


def view_groups_of(result) -> np.ndarray | None:
    """(N,) community label per view of a :class:`~gmsfm_lite.pipeline.RunResult`, -1 for none.

    The groups MSO optimised over (``history["groups"]``: communities or Random groups), else GVP's
    communities (``gvp.community_of``), else None (a method without either: MASt3R-SfM).
    """
    n = result.reconstruction.n_views
    if "groups" in result.history:
        labels = np.full(n, -1)
        for g, views in enumerate(result.history["groups"]):
            labels[views] = g
        return labels
    if result.gvp is not None:
        return np.asarray(result.gvp.community_of)
    return None


def result_scene(result, scene, *, truth: bool = True, color_by: str = "community", points_by: str = "view",
                 **kwargs):
    """What :func:`gmsfm_lite.run` returned, on its scene, as a ``trimesh.Scene``: one call for a notebook.

    Communities from :func:`view_groups_of`, the anchor from the global alignment, planted views from
    ``scene.gt_outlier``; with ``truth`` and a scene with true poses the estimate is aligned onto them
    and the true frusta drawn (:func:`reconstruction_scene`, which takes the other keyword arguments).
    """
    recon = result.reconstruction
    with_truth = truth and scene.gt_cam_from_world is not None
    anchor = result.alignment.anchor if result.alignment is not None else None
    if anchor is not None and not recon.registered[anchor]:
        anchor = None
    return reconstruction_scene(recon, gt_cam_from_world=scene.gt_cam_from_world if with_truth else None,
                                gt_K=scene.gt_K if with_truth else None, planted=scene.gt_outlier,
                                groups=view_groups_of(result), anchor=anchor, color_by=color_by, points_by=points_by,
                                keypoint_view=scene.keypoint_view(), **kwargs)


def scene_html(scene) -> str:
    """The scene as a stand-alone HTML page: the GLB in base64 and three.js, both inline (no network)."""
    from trimesh.viewer.notebook import scene_to_html

    return scene_to_html(scene)


def show_scene(scenes, height: int = 480, legend: bool = True):
    """One scene, or several side by side (``{"title": scene}``), as an ``IPython.display.HTML`` viewer.

    Each viewer is an ``<iframe srcdoc=...>`` holding trimesh's three.js page, which draws into one
    ``<canvas>`` (WebGL; drag to turn, scroll to zoom, right-drag to pan). Everything is inline, so it
    works offline. With ``legend`` the legend lines (:func:`legend_text`) follow each viewer.
    """
    from IPython.display import HTML

    if not isinstance(scenes, Mapping):
        scenes = {"": scenes}
    if not scenes:
        raise ConfigError("show_scene needs at least one scene")
    width = 100.0 / len(scenes)
    cells = []
    for title, scene in scenes.items():
        frame = (f'<iframe class="gmsfm-scene3d" srcdoc="{html.escape(scene_html(scene), quote=True)}" '
                 f'width="100%" height="{int(height)}px" style="border:1px solid #ddd;"></iframe>')
        head = f"<b>{html.escape(title)}</b>" if title else ""
        notes = ""
        if legend and scene.metadata.get("legend"):
            notes = "<ul style='font-size:85%;margin:0.3em 0'>" + "".join(
                f"<li>{html.escape(line)}</li>" for line in scene.metadata["legend"]) + "</ul>"
        style = f"flex:0 0 {width:.3f}%;padding:0 4px;box-sizing:border-box"
        cells.append(f'<div style="{style}">{head}{frame}{notes}</div>')
    return HTML('<div style="display:flex;width:100%">' + "".join(cells) + "</div>")


def write_scene_glb(result, scene, path, max_points: int = MAX_POINTS) -> int:
    """``scene.glb`` of ``gmsfm-lite run``: the estimated cameras and points in the reconstruction's world.

    The frame of ``points.ply`` and the COLMAP model (no ground truth, nothing aligned), frusta by
    community, at most ``max_points`` points (a seeded random subset). Returns the file's size in bytes.
    """
    glb = result_scene(result, scene, truth=False, max_points=max_points).export(file_type="glb")
    with open(path, "wb") as f:
        f.write(glb)
    return len(glb)
