"""A synthetic MASt3R emulator: scenes with exact ground truth that fail like MASt3R.

The world is a set of textured rectangles (boxes, walls, a cloud layer). Feature
points are sampled on them; a feature is seen by a camera when it is in front,
inside the image, facing the camera (not too grazing) and not occluded by another
rectangle. From what each camera sees the emulator writes what MASt3R would give:

* **keypoints** = the projections of the visible features plus pixel noise;
* **pointmaps** at the keypoints, in the view's own camera frame, with an unknown
  per-view scale, relative depth noise, a smooth low-frequency depth warp and a
  pointmap focal that is a few percent off (MASt3R's pointmaps imply a focal);
* **pointmap confidences** ``1 + exp(·)``, i.e. >= 1 as in MASt3R;
* **matches** for every pair: the features both views see, kept with a probability
  that falls with the viewing-angle change (matching fails under large viewpoint
  changes), plus a few wrong matches; **match confidences** ``sqrt(Q_a Q_b)``.

Layouts: ``orbit`` (cameras on a circle round boxes), ``courtyard`` (a walk round the
inside of four walls, facing them) and ``street`` (the courtyard drawn out so that its
loop is ``n_views`` times ``walk_spacing`` long: a view sees about as much, and overlaps
as many others, whatever the number of views — the scene for measuring how costs grow —
from 47 views on; below, it is the courtyard, whose walk does not close and whose corners
weigh more: GVP's graph has 2.2 edges per view at 40 + 4, 3.4 at 160 + 16, ``docs/scaling.md``).

Pairs: ``pairs`` picks the pair graph (:mod:`gmsfm_lite.pairing`); only its pairs get
matches. Retrieval compares a bag of visual words per view: each feature carries a
word, drawn from a vocabulary of :data:`VOCABULARY` (so unrelated views share a few
words by chance), and a copy of failure mode (d) carries its original's word, as a
repeated facade looks the same to retrieval as to matching. Knowing exactly what each
view sees, this retrieval is kinder than a real one.

Failure modes, each switchable in :class:`SynthConfig`:

(a) ``nonoverlap_matches`` — MASt3R returns correspondences for every pair, even
    where the views share nothing. The emulator hallucinates them patch by patch:
    a few image discs of view i are mapped to discs of view j by random similarity
    warps and snapped to j's keypoints. Each patch is locally coherent (like
    repeated texture) but the patches disagree, so they pull a naive alignment off
    without being an epipolar geometry that RANSAC would confirm.
(b) ``n_outlier_views`` — a small group of views looking up into the sky
    (the views the paper's GVP removes). They overlap each other, see (almost)
    nothing of the scene, get weak hallucinated matches to it and noisy depth;
    they have true poses and are flagged in ``gt_outlier``.
(c) ``n_noisy_views`` — some views get ``noisy_factor`` times the depth noise and
    warp, with unchanged (over-confident) confidences.
(d) ``repeated_facade`` (courtyard only) — doppelgängers: the middle of the north wall
    (that share of its length) is a copy of the middle of the south wall, turned half
    round the courtyard's centre, feature for feature, as repeated facades are. A view of
    one wall and a view of the other see no common point, yet get confident matches
    between a feature and its copy, kept like true matches (by the viewing angle, as if
    the second camera stood where the copy maps it). Those matches are *geometrically
    consistent*: they are the two-view geometry of the first camera and the second camera
    turned half round, so RANSAC, the relative pose and the pointmap transfer all confirm
    them. Benches, paving and the rest of the walls are not copied. With enough views
    (``walk_spacing``) the walk closes its loop round the courtyard, so the true pairs
    alone connect every view.

Density calibration: features are thinned so that the median view sees
``keypoints_per_view`` of them (default 1500, about half of MASt3R's 8-pixel grid
on a 512 x 384 image). A well-overlapping pair then has 500-1500 matches of
confidence ~1.5-3 (sums of 1,000-4,000), so the paper's threshold of 1,000 on
summed inlier confidence separates good pairs from weak and hallucinated ones.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .errors import ConfigError
from .geometry import intrinsics_matrix, look_at_cam_from_world
from .pairing import select_pairs, parse_pair_graph
from .scene import Scene

LAYOUTS = ("orbit", "courtyard", "street")
MAX_VIEWS = 400
#: visual words of the emulator's retrieval: two views that share nothing still share about
#: 1500² / VOCABULARY = 225 of their words by chance
VOCABULARY = 10_000


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic scene (together with the seed).

    Noise levels are standard deviations; set them to 0 (see :meth:`noise_free`)
    for a scene whose pointmaps and keypoints are exact.
    """

    layout: str = "orbit"
    n_views: int = 20
    image_size: tuple[int, int] = (512, 384)
    focal: float = 420.0  # pixels; 62° horizontal field of view at 512 px
    keypoints_per_view: int = 1500
    pixel_noise: float = 0.7  # px, keypoint localisation
    depth_noise: float = 0.01  # relative, per keypoint
    depth_warp: float = 0.01  # relative, smooth per-view warp of the depth
    pointmap_focal_error: float = 0.02  # relative error of the focal the pointmap implies
    wrong_match_fraction: float = 0.03
    match_angle_deg: float = 45.0  # viewing-angle change at which ~1/3 of true matches survive
    nonoverlap_matches: bool = False
    hallucination_fraction: tuple[float, float] = (0.05, 0.3)
    hallucination_confidence: tuple[float, float] = (0.4, 0.9)
    confusing_pair_rate: float = 0.08  # pairs confused like repeated structure: many confident fake matches
    n_outlier_views: int = 0
    n_noisy_views: int = 0
    noisy_factor: float = 5.0
    repeated_facade: float = 0.0  # failure mode (d), courtyard only: the share of the south wall's length repeated
    walk_spacing: float = 1.2  # m between courtyard views; the walk closes its loop (56 m) when n_views allow
    pairs: str = "complete"  # the pair graph matched (gmsfm_lite.pairing): complete, swin-W[-cyclic], retrieval-K

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ConfigError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        if not 6 <= self.n_views <= MAX_VIEWS:
            raise ConfigError(f"n_views must lie in [6, {MAX_VIEWS}], got {self.n_views}")
        parse_pair_graph(self.pairs)
        if not 0 <= self.n_outlier_views <= MAX_VIEWS // 10:
            raise ConfigError(f"n_outlier_views must lie in [0, {MAX_VIEWS // 10}], got {self.n_outlier_views}")
        if not 0 <= self.n_noisy_views <= self.n_views:
            raise ConfigError(f"n_noisy_views must lie in [0, n_views], got {self.n_noisy_views}")
        for name in ("pixel_noise", "depth_noise", "depth_warp", "pointmap_focal_error", "wrong_match_fraction"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.walk_spacing > 0:
            raise ConfigError(f"walk_spacing must be > 0 (metres between courtyard views), got {self.walk_spacing}")
        if self.keypoints_per_view < 50:
            raise ConfigError(f"keypoints_per_view must be >= 50, got {self.keypoints_per_view}")
        if not 0 <= self.repeated_facade <= 1:
            raise ConfigError(f"repeated_facade is the share of the south wall repeated on the north wall: it must lie "
                              f"in [0, 1], got {self.repeated_facade}")
        if self.repeated_facade and self.layout != "courtyard":
            raise ConfigError(f"repeated_facade copies the courtyard's south wall onto its north wall: it needs "
                              f"layout 'courtyard', got {self.layout!r}")

    def noise_free(self) -> "SynthConfig":
        """The same scene with every noise source and failure mode switched off."""
        return dataclasses.replace(
            self, pixel_noise=0.0, depth_noise=0.0, depth_warp=0.0, pointmap_focal_error=0.0,
            wrong_match_fraction=0.0, nonoverlap_matches=False, n_outlier_views=0, n_noisy_views=0,
            repeated_facade=0.0,
        )

    def with_failures(self, n_outlier_views: int = 3) -> "SynthConfig":
        """The same scene with non-overlap matches and ``n_outlier_views`` sky views."""
        return dataclasses.replace(self, nonoverlap_matches=True, n_outlier_views=n_outlier_views)


PRESETS: dict[str, tuple[SynthConfig, str]] = {
    "orbit-clean": (SynthConfig(), "20-view orbit around boxes, default noise, no failure modes"),
    "orbit-noisefree": (SynthConfig().noise_free(), "20-view orbit, every noise source off"),
    "orbit-outliers": (SynthConfig().with_failures(3), "20-view orbit + 3 sky views + non-overlap matches"),
    "orbit-small": (SynthConfig(n_views=10), "10-view orbit arc for quick demos"),
    "orbit-small-outliers": (SynthConfig(n_views=10).with_failures(2),
                             "10-view orbit + 2 sky views + non-overlap matches"),
    "courtyard-clean": (SynthConfig(layout="courtyard"), "20-view walk facing the walls of a courtyard"),
    "courtyard-outliers": (SynthConfig(layout="courtyard").with_failures(3),
                           "20-view courtyard walk + 3 sky views + non-overlap matches"),
    "orbit-noisy-views": (dataclasses.replace(SynthConfig(), n_noisy_views=3, nonoverlap_matches=True),
                          "20-view orbit, 3 views with 5x noisier pointmaps, non-overlap matches"),
    "courtyard-doppelganger": (SynthConfig(layout="courtyard", n_views=32, walk_spacing=1.75, repeated_facade=0.5,
                                           nonoverlap_matches=True),
                               "32-view walk round a courtyard whose north wall repeats the middle half of the "
                               "south wall (doppelgangers) + non-overlap matches"),
    "street-outliers": (SynthConfig(layout="street", n_views=80, pairs="retrieval-10").with_failures(8),
                        "80-view walk down a street and back + 8 sky views + non-overlap matches; only the "
                        "retrieval-10 pairs are matched (--views scales the street)"),
}


def preset(name: str, **overrides) -> SynthConfig:
    """The configuration of a named preset, optionally with fields overridden."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name][0], **overrides)


@dataclass(frozen=True)
class SynthTruth:
    """What the emulator knows beyond the scene file (for tests and teaching).

    Attributes:
        true_matches_per_pair: (P,) matches of each pair that are real correspondences.
        match_is_true: (M,) bool, match is a correct correspondence.
        match_is_hallucinated: (M,) bool, match comes from failure mode (a).
        match_is_doppelganger: (M,) bool, match joins a feature and its copy, failure mode (d).
        covisible_per_pair: (P,) features both views see, before matching.
        noisy_view: (N,) bool, view got failure mode (c).
        pointmap_scale: (N,) the unknown scale of each view's pointmap.
        kp_true_depth: (K,) true depth (camera z) of every keypoint's feature.
        view_covisible: (N, N) features both views see, for every pair (chosen or not).
        view_descriptor: (N, VOCABULARY) the global descriptor retrieval compared.
        capture_order: (N,) the view taken k-th is ``capture_order[k]`` (what ``swin`` follows).
    """

    true_matches_per_pair: np.ndarray
    match_is_true: np.ndarray
    match_is_hallucinated: np.ndarray
    match_is_doppelganger: np.ndarray
    covisible_per_pair: np.ndarray
    noisy_view: np.ndarray
    pointmap_scale: np.ndarray
    kp_true_depth: np.ndarray
    view_covisible: np.ndarray
    view_descriptor: np.ndarray
    capture_order: np.ndarray

    def subset(self, scene: Scene, views) -> "SynthTruth":
        """The truth of ``scene.subset(views)`` (``scene``: the scene this truth is of)."""
        sizes = {"views": (len(self.noisy_view), scene.n_views),
                 "keypoints": (len(self.kp_true_depth), scene.n_keypoints),
                 "pairs": (len(self.covisible_per_pair), scene.n_pairs),
                 "matches": (len(self.match_is_true), scene.n_matches)}
        if any(mine != theirs for mine, theirs in sizes.values()):
            raise ConfigError("this truth is not of that scene: " + ", ".join(
                f"{name} {mine} against {theirs}" for name, (mine, theirs) in sizes.items() if mine != theirs))
        index = scene.subset_index(views)
        v = index.views
        position = np.full(scene.n_views, -1, np.int64)
        position[v] = np.arange(len(v))
        taken = position[self.capture_order]
        return SynthTruth(
            true_matches_per_pair=self.true_matches_per_pair[index.pairs],
            match_is_true=self.match_is_true[index.matches],
            match_is_hallucinated=self.match_is_hallucinated[index.matches],
            match_is_doppelganger=self.match_is_doppelganger[index.matches],
            covisible_per_pair=self.covisible_per_pair[index.pairs],
            noisy_view=self.noisy_view[v],
            pointmap_scale=self.pointmap_scale[v],
            kp_true_depth=self.kp_true_depth[index.keypoints],
            view_covisible=self.view_covisible[np.ix_(v, v)],
            view_descriptor=self.view_descriptor[v],
            capture_order=taken[taken >= 0],  # the kept views, still in the order they were taken
        )


def in_capture_order(scene: Scene, truth: SynthTruth) -> tuple[Scene, SynthTruth]:
    """The emulated scene with its views in the order they were taken, and its truth to match.

    The emulator shuffles its views (a scene file need not come in capture order); this is the walk as taken.
    """
    return scene.subset(truth.capture_order), truth.subset(scene, truth.capture_order)


@dataclass
class _World:
    origin: np.ndarray  # (R, 3)
    u: np.ndarray  # (R, 3) first edge
    v: np.ndarray  # (R, 3) second edge; normal = u x v points to the visible side
    density: np.ndarray  # (R,) relative feature density
    relief: np.ndarray  # (R,) max offset of features along the normal
    sky: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (R,) rectangle is the cloud layer
    copy_of: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (R,) rectangle it copies, or -1
    copy_transform: np.ndarray = field(default_factory=lambda: np.eye(4))  # original -> copy, for every copy
    copy_half_width: float = np.inf  # only features with |x| below this are copied (the rest stay the copy's own)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def _box_faces(center, size, yaw):
    """The five visible faces (no bottom) of a box as rectangles with outward normals."""
    c, s = np.cos(yaw), np.sin(yaw)
    ex = np.array([c, s, 0.0]) * size[0]
    ey = np.array([-s, c, 0.0]) * size[1]
    ez = np.array([0.0, 0.0, size[2]])
    o = np.asarray(center, float) - ex / 2 - ey / 2  # bottom corner, box stands on z = center z
    faces = [
        (o, ey, ez),  # -x face: normal = ey x ez -> +x, so flip
        (o + ex, ey, ez),
        (o, ez, ex),
        (o + ey, ez, ex),
        (o + ez, ex, ey),  # top
    ]
    out = []
    for k, (oo, a, b) in enumerate(faces):
        if k in (0, 3):  # make the normal point out of the box
            a, b = b, a
        out.append((oo, a, b))
    return out


def _make_world(cfg: SynthConfig, rng: np.random.Generator) -> tuple[_World, np.ndarray, np.ndarray]:
    """Rectangles of the world plus the scene cameras' true ``cam_from_world`` and focals."""
    rects: list[tuple] = []

    def add(o, u, v, density=1.0, relief=0.02, sky=False):
        rects.append((np.asarray(o, float), np.asarray(u, float), np.asarray(v, float), density, relief, sky))

    n = cfg.n_views
    poses = []
    if cfg.layout == "orbit":
        for _ in range(rng.integers(3, 6)):
            r, a = rng.uniform(0, 1.6), rng.uniform(0, 2 * np.pi)
            size = (rng.uniform(0.6, 1.6), rng.uniform(0.6, 1.6), rng.uniform(0.8, 2.5))
            for face in _box_faces((r * np.cos(a), r * np.sin(a), 0.0), size, rng.uniform(0, np.pi)):
                add(*face)
        add((-3.5, -3.5, 0.0), (7.0, 0, 0), (0, 7.0, 0), density=0.15)  # ground, little texture
        # Full circle from 20 views on; fewer views walk an arc with 15° steps: an arc has no loop
        # to route round one weak link, so it needs more overlap than a ring.
        span = 2 * np.pi if n >= 20 else n * np.radians(15.0)
        step = span / n
        start = rng.uniform(0, 2 * np.pi)
        for k in range(n):
            a = start + k * step + rng.normal(0, 0.03)
            radius, height = rng.uniform(6.0, 7.0), rng.uniform(1.5, 2.5)
            centre = np.array([radius * np.cos(a), radius * np.sin(a), height])
            target = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), rng.uniform(0.6, 1.2)])
            poses.append(look_at_cam_from_world(centre, target))
    else:  # courtyard: walls with relief, benches, cameras walking a loop and facing the walls
        W, D, H = 30.0, 26.0, 10.0
        n_benches = 6
        if cfg.layout == "street":  # the courtyard drawn out so that the loop is n views at walk_spacing long
            W = max(W, n * cfg.walk_spacing / 2 - (D - 14) + 14)
            n_benches = round(6 * W / 30.0)
        x0, y0 = -W / 2, -D / 2
        add((x0, y0, 0), (0, 0, H), (W, 0, 0), relief=0.4)  # south wall, normal +y
        add((x0, -y0, 0), (W, 0, 0), (0, 0, H), relief=0.4)  # north wall, normal -y
        add((x0, y0, 0), (0, D, 0), (0, 0, H), relief=0.4)  # west wall, normal +x
        add((-x0, y0, 0), (0, 0, H), (0, D, 0), relief=0.4)  # east wall, normal -x
        for _ in range(n_benches):
            side = rng.integers(4)
            t = rng.uniform(-0.35, 0.35)
            centre = [(t * W, y0 + 1.2, 0), (t * W, -y0 - 1.2, 0), (x0 + 1.2, t * D, 0), (-x0 - 1.2, t * D, 0)][side]
            for face in _box_faces(centre, (rng.uniform(1, 2.5), rng.uniform(0.5, 1.0), rng.uniform(0.5, 1.2)),
                                   (0.0 if side < 2 else np.pi / 2)):
                add(*face)
        add((x0, y0, 0), (W, 0, 0), (0, D, 0), density=0.15)  # paving
        # loop 7 m inside the walls; walk as far as n views at <= walk_spacing take you
        lw, ld = W - 14, D - 14
        perimeter = 2 * (lw + ld)
        spacing = min(cfg.walk_spacing, perimeter / n)
        s0 = rng.uniform(0, perimeter)
        corners = np.cumsum([0, lw, ld, lw, ld])
        for k in range(n):
            s = (s0 + k * spacing) % perimeter
            side = int(np.searchsorted(corners, s, side="right") - 1)
            along = s - corners[side]
            start_xy = [(-lw / 2, -ld / 2), (lw / 2, -ld / 2), (lw / 2, ld / 2), (-lw / 2, ld / 2)][side]
            direction = [(1, 0), (0, 1), (-1, 0), (0, -1)][side]
            p = np.add(start_xy, np.multiply(direction, along))
            out_yaw = np.arctan2(-direction[0], direction[1])  # outward normal of this side
            # turn gradually through corners, as a person walking round would
            length = corners[side + 1] - corners[side]
            turn_in = np.clip((6.0 - along) / 6.0, 0, 1)  # 1 at the corner we came round
            turn_out = np.clip((along - length + 6.0) / 6.0, 0, 1)  # 1 at the corner ahead
            blend = (turn_out - turn_in) * np.pi / 4  # diagonal into the corner at the corner itself
            yaw = out_yaw + blend + rng.normal(0, np.radians(5))
            centre = np.array([p[0], p[1], 1.6 + rng.normal(0, 0.1)])
            target = centre + np.array([np.cos(yaw), np.sin(yaw), rng.normal(0.05, 0.05)])
            poses.append(look_at_cam_from_world(centre, target))

    centres = np.array([-(T[:3, :3].T @ T[:3, 3]) for T in poses])
    if cfg.n_outlier_views:
        # Sky views: taken near one scene camera, tilted up at a cloud layer only they see.
        base = centres[rng.integers(n)]
        add(base + (-40, -40, 30.0), (0, 80.0, 0), (80.0, 0, 0), density=1.0, relief=1.0, sky=True)
        yaw0 = rng.uniform(0, 2 * np.pi)
        for _ in range(cfg.n_outlier_views):
            c = base + np.array([rng.normal(0, 1.0), rng.normal(0, 1.0), rng.normal(0, 0.1)])
            yaw, elev = yaw0 + rng.normal(0, np.radians(15)), np.radians(rng.uniform(65, 75))
            d = np.array([np.cos(elev) * np.cos(yaw), np.cos(elev) * np.sin(yaw), np.sin(elev)])
            poses.append(look_at_cam_from_world(c, c + d))
    copy_of = np.full(len(rects), -1, np.int64)
    half_width = np.inf
    if cfg.repeated_facade:  # the north wall (rectangle 1) repeats the middle of the south wall (0), turned half round
        copy_of[1] = 0
        half_width = cfg.repeated_facade * W / 2  # the walls run along x, centred on x = 0
    world = _World(
        origin=np.array([r[0] for r in rects]), u=np.array([r[1] for r in rects]), v=np.array([r[2] for r in rects]),
        density=np.array([r[3] for r in rects]), relief=np.array([r[4] for r in rects]),
        sky=np.array([r[5] for r in rects]), copy_of=copy_of, copy_transform=np.diag([-1.0, -1.0, 1.0, 1.0]),
        copy_half_width=half_width,
    )
    return world, np.array(poses), np.full(len(poses), cfg.focal)


def _sample_features(world: _World, base_density: float, rng: np.random.Generator):
    """Feature points on the rectangles: positions (F, 3), normals (F, 3), rectangle id (F,) and
    the feature each one copies (F,), -1 for an original (failure mode (d))."""
    area = np.linalg.norm(np.cross(world.u, world.v), axis=1)
    copies = world.copy_of >= 0
    counts = rng.poisson(area * world.density * base_density * np.where(world.sky, 0.02, 1.0))
    rid = np.repeat(np.arange(len(area)), counts)
    a, b = rng.uniform(size=(2, len(rid)))
    normals = world.normal[rid]
    pts = world.origin[rid] + a[:, None] * world.u[rid] + b[:, None] * world.v[rid]
    pts += normals * (rng.uniform(size=len(rid)) * world.relief[rid] + 1e-3)[:, None]
    copy_of = np.full(len(rid), -1, np.int64)
    if copies.any():  # within the repeated stretch a copy's features are the originals', moved by the transform
        A = world.copy_transform
        stretch = np.abs(pts[:, 0]) < world.copy_half_width
        own = ~(stretch & copies[rid])
        pts, normals, rid, stretch = pts[own], normals[own], rid[own], stretch[own]
        copy_of = copy_of[own]
        src = np.flatnonzero(np.isin(rid, world.copy_of[copies]) & stretch)
        to_copy = {int(o): int(c) for c, o in enumerate(world.copy_of) if o >= 0}
        pts = np.concatenate([pts, pts[src] @ A[:3, :3].T + A[:3, 3]])
        normals = np.concatenate([normals, normals[src] @ A[:3, :3].T])
        rid = np.concatenate([rid, [to_copy[int(r)] for r in rid[src]]]).astype(np.int64)
        copy_of = np.concatenate([copy_of, src])
    return pts, normals, rid, copy_of


def _visibility(world: _World, pts, normals, rid, K, cam_from_world, image_size, min_cos=0.2):
    """(F,) bool: feature visible from the camera (in front, in image, facing, unoccluded)."""
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    c = -R.T @ t
    X = pts @ R.T + t
    z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (X @ K.T)[:, :2] / z[:, None]
    w, h = image_size
    vis = (z > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    ray = c - pts
    dist = np.linalg.norm(ray, axis=1)
    vis &= (np.einsum("ij,ij->i", ray, normals) / np.maximum(dist, 1e-9)) > min_cos
    idx = np.flatnonzero(vis)
    if len(idx) == 0:
        return vis
    P = pts[idx]
    d = P - c  # segment camera -> point, parameter s in (0, 1)
    occluded = np.zeros(len(idx), bool)
    for r in range(len(world.origin)):
        n = np.cross(world.u[r], world.v[r])
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((world.origin[r] - c) @ n) / denom
        hit = c + s[:, None] * d - world.origin[r]
        uu = hit @ world.u[r] / (world.u[r] @ world.u[r])
        vv = hit @ world.v[r] / (world.v[r] @ world.v[r])
        occluded |= (s > 1e-6) & (s < 1 - 1e-6) & (uu >= 0) & (uu <= 1) & (vv >= 0) & (vv <= 1) & (rid[idx] != r)
    vis[idx[occluded]] = False
    return vis


def _visible_features(world, poses: np.ndarray, K: np.ndarray, is_outlier: np.ndarray, cfg: SynthConfig, rng):
    """Surface features and which views see them, ``(pts, normals, region ids, copy_of, vis (N, F) bool)``
    (``copy_of``: the feature each copies, -1 for originals).

    A sparse first pass measures how much surface the cameras see; the second samples
    densely enough that thinning can hit the target count exactly: the median scene view
    sees ``keypoints_per_view``, and the sky gets its own rate.
    """
    n_all = len(poses)

    def sample(density):
        p, nrm, r, c = _sample_features(world, density, rng)
        vis = np.stack([_visibility(world, p, nrm, r, K[v], poses[v], cfg.image_size) for v in range(n_all)])
        return p, nrm, r, c, vis

    base = 20.0
    *_, vis = sample(base)
    median = max(np.median(vis[~is_outlier].sum(1)), 1.0)
    pts, normals, rid, copy_of, vis = sample(base * 1.5 * cfg.keypoints_per_view / median)
    copies = np.flatnonzero(copy_of >= 0)
    for sky in (False, True):
        cols = world.sky[rid] == sky
        rows = is_outlier if sky else ~is_outlier
        if not cols.any() or not rows.any():
            continue
        median = np.median(vis[np.ix_(rows, cols)].sum(1))
        keep_p = min(1.0, cfg.keypoints_per_view / max(median, 1.0))
        drop = cols & (rng.uniform(size=len(rid)) > keep_p)
        drop[copies] = drop[copy_of[copies]]  # a copy is detected where its original is, as repeated texture is
        vis[:, drop] = False
    used = vis.any(0)
    new_index = np.cumsum(used) - 1
    copy_of = np.where((copy_of >= 0) & used[np.maximum(copy_of, 0)], new_index[np.maximum(copy_of, 0)], -1)
    return pts[used], normals[used], rid[used], copy_of[used], vis[:, used]


def _observe_views(cfg: SynthConfig, pts, normals, vis, poses, K, noisy, is_outlier, scale, rng) -> dict:
    """Per view: keypoints (noisy pixels), pointmaps (warped, noisy depths, a focal a little off), confidences.

    Returns lists per view (``xy``, ``pts``, ``conf``, ``z`` true depths, ``q`` descriptor confidences),
    ``offsets`` (N+1,) and ``kp_of`` (N, F): each view's keypoint row of each feature, -1 where unseen.
    """
    w, h = cfg.image_size
    n_all, n_feat = vis.shape
    out = {"kp_of": np.full((n_all, n_feat), -1, dtype=np.int64), "xy": [], "pts": [], "conf": [], "q": [], "z": [],
           "offsets": [0]}
    for v in range(n_all):
        f_ids = np.flatnonzero(vis[v])
        R, t = poses[v][:3, :3], poses[v][:3, 3]
        X = pts[f_ids] @ R.T + t
        uv = (X @ K[v].T)[:, :2] / X[:, 2:3]
        obs = uv + rng.normal(0, 1, uv.shape) * cfg.pixel_noise
        obs = np.clip(obs, 0, [w - 1, h - 1])
        boost = cfg.noisy_factor if noisy[v] else (3.0 if is_outlier[v] else 1.0)
        f_pm = K[v][0, 0] * (1 + rng.normal() * cfg.pointmap_focal_error * (2 if noisy[v] else 1))
        un, vn = (obs[:, 0] - K[v][0, 2]) / w, (obs[:, 1] - K[v][1, 2]) / h
        warp = 1 + cfg.depth_warp * boost * (rng.normal() * un + rng.normal() * vn + rng.normal() * un * vn * 4)
        depth = X[:, 2] * warp * (1 + rng.normal(0, 1, len(f_ids)) * cfg.depth_noise * boost)
        depth = np.maximum(depth, 1e-3)
        P = np.stack([(obs[:, 0] - K[v][0, 2]) / f_pm * depth, (obs[:, 1] - K[v][1, 2]) / f_pm * depth, depth], 1)
        cosang = np.einsum("ij,ij->i", normals[f_ids], (-(R.T @ t) - pts[f_ids]))
        cosang /= np.linalg.norm(-(R.T @ t) - pts[f_ids], axis=1)
        conf = 1 + np.exp(rng.normal(1.2, 0.4, len(f_ids))) * cosang
        out["kp_of"][v, f_ids] = out["offsets"][-1] + np.arange(len(f_ids))
        out["xy"].append(obs)
        out["pts"].append(P * scale[v])
        out["conf"].append(conf)
        out["z"].append(X[:, 2])
        out["q"].append(1 + np.exp(rng.normal(np.log(1.5), 0.4, len(f_ids))))  # descriptor confidence Q
        out["offsets"].append(out["offsets"][-1] + len(f_ids))
    return out


def view_descriptors(vis: np.ndarray, copy_of: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The emulator's global descriptors: per view, the counts of the visual words it sees, (N, VOCABULARY).

    Each feature draws a word; a copy (failure mode (d), ``copy_of >= 0``) takes its original's.
    ``vis`` (N, F) bool: which views see which features."""
    words = rng.integers(0, VOCABULARY, vis.shape[1])
    words = np.where(copy_of >= 0, words[np.maximum(copy_of, 0)], words)
    out = np.zeros((len(vis), VOCABULARY), np.float32)
    for v in range(len(vis)):
        out[v] = np.bincount(words[vis[v]], minlength=VOCABULARY)
    return out


def _covisible(vis: np.ndarray) -> np.ndarray:
    """(N, N) int64: how many features each two views both see (the diagonal: each view's own count)."""
    v = vis.astype(np.float32)
    return np.rint(v @ v.T).astype(np.int64)  # counts < 2**24: exact in float32


def _viewing_angle(centre_a, centre_b, points):
    """The viewing-angle change between two camera centres at each of ``points`` (P, 3): (P,) degrees."""
    ra, rb = centre_a - points, centre_b - points
    cosa = np.einsum("ij,ij->i", ra, rb) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1))
    return np.degrees(np.arccos(np.clip(cosa, -1, 1)))


def _doppelganger_matches(i: int, j: int, cfg: SynthConfig, pts, vis, copy_of, copy_transform, kp_of, centres, rng):
    """Failure mode (d): a feature of view i matched to its copy in view j, or the other way round.

    A copy seen from camera j looks like its original seen from camera j moved back by the
    copy transform, so each such match is kept like a true one, by the viewing angle between
    camera i and that moved camera j. Returns global keypoint rows ``(a, b)`` and ``survive`` (each (D,)).
    """
    A_inv = np.linalg.inv(copy_transform)
    copies = np.flatnonzero(copy_of >= 0)
    originals = copy_of[copies]
    a_rows, b_rows, survive = [], [], []
    for seen_i, seen_j, copy_in_j in ((originals, copies, True), (copies, originals, False)):
        both = vis[i, seen_i] & vis[j, seen_j]
        if not both.any():
            continue
        # the camera that sees the copies, moved back to where it would see their originals
        ci, cj = centres[i], centres[j]
        if copy_in_j:
            cj, points = A_inv[:3, :3] @ cj + A_inv[:3, 3], pts[seen_i[both]]
        else:
            ci, points = A_inv[:3, :3] @ ci + A_inv[:3, 3], pts[seen_j[both]]
        p = np.exp(-((_viewing_angle(ci, cj, points) / cfg.match_angle_deg) ** 4))
        keep = rng.uniform(size=len(p)) < p
        a_rows.append(kp_of[i, seen_i[both][keep]])
        b_rows.append(kp_of[j, seen_j[both][keep]])
        survive.append(p[keep])
    if not a_rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(a_rows), np.concatenate(b_rows), np.concatenate(survive)


def _match_pair(i: int, j: int, cfg: SynthConfig, pts, vis, views: dict, trees, centres, is_outlier, rng,
                copies=None):
    """One pair's matches ``(a, b, conf, is_true, is_hallucinated, is_doppelganger, n_covisible)``, shuffled,
    one per keypoint pair.

    True matches survive with a probability that falls with the viewing angle; a few
    become wrong (half a local confusion, half anywhere in view j); with
    ``nonoverlap_matches`` hallucinated matches join them (:func:`_hallucinate`); with
    ``repeated_facade``, matches between features and their copies (``copies``:
    ``(copy_of, copy_transform)``, :func:`_doppelganger_matches`).
    """
    kp_of, offsets, kp_xy = views["kp_of"], views["offsets"], views["xy"]
    kp_xy_all, kp_q_all = views["xy_all"], views["q_all"]
    shared = np.flatnonzero(vis[i] & vis[j])
    angle = _viewing_angle(centres[i], centres[j], pts[shared])
    survive = np.exp(-((angle / cfg.match_angle_deg) ** 4))
    keep = rng.uniform(size=len(shared)) < survive
    a, b = kp_of[i, shared[keep]], kp_of[j, shared[keep]]
    conf = np.sqrt(kp_q_all[a] * kp_q_all[b]) * np.sqrt(survive[keep])
    is_true = np.ones(len(a), bool)
    n_wrong = rng.binomial(len(a), cfg.wrong_match_fraction) if len(a) else 0
    if n_wrong:
        sel = rng.choice(len(a), n_wrong, replace=False)
        nj = offsets[j + 1] - offsets[j]
        local = rng.uniform(size=n_wrong) < 0.5
        _, near = trees[j].query(kp_xy_all[b[sel]] + rng.normal(0, 25, (n_wrong, 2)), k=1)
        b = b.copy()
        b[sel] = np.where(local, offsets[j] + near, offsets[j] + rng.integers(0, nj, n_wrong))
        conf[sel] *= rng.uniform(0.5, 1.0, n_wrong)
        is_true[sel] = b[sel] == kp_of[j, shared[keep]][sel]
    hall_a = hall_b = np.zeros(0, np.int64)
    confusing = False
    if cfg.nonoverlap_matches:
        weak = is_outlier[i] != is_outlier[j]
        hall_a, hall_b, confusing = _hallucinate(i, j, vis, kp_of, kp_xy, offsets, trees, weak, cfg, rng)
    lo, hi = (0.8, 1.0) if confusing else cfg.hallucination_confidence
    conf_h = np.sqrt(kp_q_all[hall_a] * kp_q_all[hall_b]) * rng.uniform(lo, hi) * (
        0.5 if is_outlier[i] != is_outlier[j] else 1.0)
    dop_a = dop_b = np.zeros(0, np.int64)
    conf_d = np.zeros(0)
    if copies is not None:
        dop_a, dop_b, survive_d = _doppelganger_matches(i, j, cfg, pts, vis, *copies, kp_of, centres, rng)
        conf_d = np.sqrt(kp_q_all[dop_a] * kp_q_all[dop_b]) * np.sqrt(survive_d)  # as confident as true matches
    n_real = len(a)
    a = np.concatenate([a, hall_a, dop_a])
    b = np.concatenate([b, hall_b, dop_b])
    conf = np.concatenate([conf, conf_h, conf_d])
    is_true = np.concatenate([is_true, np.zeros(len(hall_a) + len(dop_a), bool)])
    is_hall = np.concatenate([np.zeros(n_real, bool), np.ones(len(hall_a), bool), np.zeros(len(dop_a), bool)])
    is_dop = np.concatenate([np.zeros(n_real + len(hall_a), bool), np.ones(len(dop_a), bool)])
    # one match per keypoint pair, shuffled so that match order carries no information
    _, first = np.unique(a * (offsets[-1] + 1) + b, return_index=True)
    perm = rng.permutation(first)
    return a[perm], b[perm], conf[perm], is_true[perm], is_hall[perm], is_dop[perm], len(shared)


def synthesize(cfg: SynthConfig, seed: int = 0) -> tuple[Scene, SynthTruth]:
    """Generate a scene and the emulator's own truth. Deterministic in ``(cfg, seed)``.

    The steps draw from one generator in a fixed order: the world and cameras, the view
    order, the features (:func:`_visible_features`), the noisy views and pointmap scales,
    each view's observations (:func:`_observe_views`), then each pair's matches
    (:func:`_match_pair`, pairs in order).
    """
    rng = np.random.default_rng(seed)
    world, poses, focals = _make_world(cfg, rng)
    n_scene = cfg.n_views
    n_all = len(poses)
    w, h = cfg.image_size
    K = intrinsics_matrix(focals, focals, (w - 1) / 2, (h - 1) / 2)

    # Views in a shuffled order so that outliers are not simply the last ones.
    order = rng.permutation(n_all)
    poses, K = poses[order], K[order]
    is_outlier = order >= n_scene
    pts, normals, rid, copy_of, vis = _visible_features(world, poses, K, is_outlier, cfg, rng)

    noisy = np.zeros(n_all, bool)
    if cfg.n_noisy_views:
        noisy[rng.choice(np.flatnonzero(~is_outlier), cfg.n_noisy_views, replace=False)] = True
    scale = np.exp(rng.uniform(np.log(0.5), np.log(2.0), n_all))

    views = _observe_views(cfg, pts, normals, vis, poses, K, noisy, is_outlier, scale, rng)
    offsets = views["offsets"]
    views["xy_all"], views["q_all"] = np.concatenate(views["xy"]), np.concatenate(views["q"])
    kp_view = np.repeat(np.arange(n_all), np.diff(offsets))
    trees = [cKDTree(xy) if len(xy) else None for xy in views["xy"]]
    centres = np.array([-(T[:3, :3].T @ T[:3, 3]) for T in poses])

    copies = (copy_of, world.copy_transform) if (copy_of >= 0).any() else None
    # retrieval's words come from their own generator: the complete graph's scenes stay what they were
    descriptors = view_descriptors(vis, copy_of, np.random.default_rng([seed, 29]))
    capture_order = np.argsort(order)  # the view taken k-th: views were shuffled by ``order``
    chosen = select_pairs(cfg.pairs, n_all, descriptors, capture_order=capture_order)
    pair_index, match_kp, match_conf, m_true, m_hall, m_dop = [], [], [], [], [], []
    true_per_pair, covis_per_pair = [], []
    complete = parse_pair_graph(cfg.pairs).kind == "complete"
    for i, j in chosen.tolist():
        # a sparse graph draws each pair from its own generator, so a pair gets the same matches whatever
        # else is chosen, as a matcher would give; the complete graph keeps the one stream it always had
        pair_rng = rng if complete else np.random.default_rng([seed, 29, i, j])
        a, b, conf, is_true, is_hall, is_dop, n_covisible = _match_pair(i, j, cfg, pts, vis, views, trees,
                                                                        centres, is_outlier, pair_rng, copies)
        if len(a) == 0:
            continue
        pair_index.append((i, j))
        match_kp.append(np.stack([a, b], 1))
        match_conf.append(conf)
        m_true.append(is_true)
        m_hall.append(is_hall)
        m_dop.append(is_dop)
        true_per_pair.append(int(is_true.sum()))
        covis_per_pair.append(n_covisible)

    names = np.array([f"view_{v:03d}" for v in range(n_all)])
    scene_pts = vis[~is_outlier].sum(0) >= 2
    scene = Scene(
        view_names=names,
        image_sizes=np.tile(np.array([w, h], np.int64), (n_all, 1)),
        kp_offsets=np.array(offsets, np.int64),
        kp_xy=views["xy_all"],
        kp_pts3d=np.concatenate(views["pts"]),
        kp_conf=np.concatenate(views["conf"]),
        pair_index=np.array(pair_index, np.int64).reshape(-1, 2),
        match_offsets=np.concatenate([[0], np.cumsum([len(m) for m in match_kp])]).astype(np.int64),
        match_kp=np.concatenate(match_kp) if match_kp else np.zeros((0, 2), np.int64),
        match_conf=np.concatenate(match_conf) if match_conf else np.zeros(0),
        gt_K=K,
        gt_cam_from_world=poses,
        gt_points3d=pts[scene_pts & ~world.sky[rid]],
        gt_outlier=is_outlier,
    )
    assert (kp_view >= 0).all()
    truth = SynthTruth(
        true_matches_per_pair=np.array(true_per_pair, np.int64),
        match_is_true=np.concatenate(m_true) if m_true else np.zeros(0, bool),
        match_is_hallucinated=np.concatenate(m_hall) if m_hall else np.zeros(0, bool),
        match_is_doppelganger=np.concatenate(m_dop) if m_dop else np.zeros(0, bool),
        covisible_per_pair=np.array(covis_per_pair, np.int64),
        noisy_view=noisy,
        pointmap_scale=scale,
        kp_true_depth=np.concatenate(views["z"]),
        view_covisible=_covisible(vis),
        view_descriptor=descriptors,
        capture_order=capture_order,
    )
    return scene, truth


def _hallucinate(i, j, vis, kp_of, kp_xy, offsets, trees, weak, cfg, rng):
    """Failure mode (a): patch-wise coherent matches between regions that do not correspond.

    Candidates are view i's keypoints whose feature view j does not see. A few discs
    of them are warped into view j by random similarities and snapped to j's
    nearest keypoint (within 8 px). Returns global keypoint rows (a in i, b in j).
    """
    cand = kp_of[i, vis[i] & ~vis[j]] - offsets[i]
    confusing = rng.uniform() < cfg.confusing_pair_rate and not weak
    lo, hi = (0.4, 0.7) if confusing else cfg.hallucination_fraction
    frac = rng.uniform(lo, hi) * (0.3 if weak else 1.0)
    n_target = int(frac * len(cand))
    if n_target < 8 or len(kp_xy[j]) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), False
    xy_i, xy_j = kp_xy[i][cand], kp_xy[j]
    got_a, got_b = [], []
    free = np.ones(len(cand), bool)  # patches are disjoint in view i
    for _ in range(rng.integers(3, 7)):
        if not free.any():
            break
        c_i = xy_i[rng.choice(np.flatnonzero(free))]
        radius = rng.uniform(50, 110)
        inside = np.flatnonzero(free & (np.linalg.norm(xy_i - c_i, axis=1) < radius))
        free[inside] = False
        ang, s = rng.normal(0, np.radians(15)), np.exp(rng.normal(0, 0.15))
        Rm = s * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        c_j = xy_j[rng.integers(len(xy_j))]
        mapped = (xy_i[inside] - c_i) @ Rm.T + c_j
        d, nn = trees[j].query(mapped, k=1)
        ok = d < 8.0
        got_a.append(cand[inside[ok]])
        got_b.append(nn[ok])
    a, b = np.concatenate(got_a), np.concatenate(got_b)
    _, first_b = np.unique(b, return_index=True)  # mutual: each keypoint of j used once
    keep = np.sort(first_b)
    _, first_a = np.unique(a[keep], return_index=True)
    keep = keep[np.sort(first_a)]
    if len(keep) > n_target:
        keep = rng.choice(keep, n_target, replace=False)
    return offsets[i] + a[keep], offsets[j] + b[keep], confusing


def make_scene(name_or_cfg: str | SynthConfig, seed: int = 0) -> Scene:
    """A synthetic scene from a preset name or a config (the truth is dropped)."""
    cfg = preset(name_or_cfg) if isinstance(name_or_cfg, str) else name_or_cfg
    return synthesize(cfg, seed)[0]


# ----------------------------------------------------------------------------- saved scenes

#: The scenes kept in ``data/synthetic/`` (preset, seed); notebooks and tests use them.
SAVED_SCENES: tuple[tuple[str, int], ...] = (
    ("orbit-small", 0),
    ("orbit-small-outliers", 0),
    ("orbit-clean", 0),
    ("orbit-outliers", 0),
    ("courtyard-outliers", 0),
)


def saved_scene_dir():
    """``data/synthetic`` of a source checkout (None when the package is installed elsewhere)."""
    from pathlib import Path

    folder = Path(__file__).resolve().parent.parent / "data" / "synthetic"
    return folder if folder.is_dir() else None


def load_saved_scene(name: str) -> Scene:
    """A saved synthetic scene by preset name: read from ``data/synthetic`` when present,
    otherwise regenerated from its preset and seed (identical by construction)."""
    from .scene import read_scene

    seeds = dict(SAVED_SCENES)
    if name not in seeds:
        raise ConfigError(f"no saved scene {name!r}; saved ones are {sorted(seeds)}")
    folder = saved_scene_dir()
    if folder is not None and (folder / f"{name}.npz").is_file():
        return read_scene(folder / f"{name}.npz")
    return make_scene(name, seeds[name])


def write_saved_scenes(folder) -> list[dict]:
    """(Re)write every scene of :data:`SAVED_SCENES` into ``folder`` plus ``manifest.json``."""
    import json
    from pathlib import Path

    from . import __version__
    from .scene import write_scene

    folder = Path(folder)
    entries = []
    for name, seed in SAVED_SCENES:
        scene = make_scene(name, seed)
        write_scene(scene, folder / f"{name}.npz")
        entries.append({
            "file": f"{name}.npz", "preset": name, "seed": seed, "description": PRESETS[name][1],
            "views": scene.n_views, "pairs": scene.n_pairs, "matches": scene.n_matches,
            "config": dataclasses.asdict(PRESETS[name][0]),
        })
    manifest = {
        "generated_by": f"gmsfm-lite {__version__}: gmsfm-lite synth --saved {folder}",
        "scenes": entries,
    }
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return entries
