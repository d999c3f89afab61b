"""A classical MASt3R stand-in: SIFT, matching of the chosen pairs, pointmaps by triangulation.

What MASt3R hands to MASt3R-SfM — keypoints, a pointmap value in the view's own
camera frame at each keypoint with a confidence, and matches for every chosen pair with
a confidence each — is produced here from real images with OpenCV, so the whole
pipeline can run on real data on a CPU. How it differs from MASt3R, and how its
confidences were put on MASt3R's scale, is in ``docs/real-images.md``. In short:

1. **Features**: OpenCV SIFT (at most ``max_keypoints`` per view, strongest first)
   on the image at the working resolution (longest side ``max_side``), RootSIFT
   descriptors quantised to integers.
2. **Matching**: the pairs of the pair graph (``pairs``, :mod:`gmsfm_lite.pairing`: every
   pair ``i < j`` up to 30 images (60 where most focals are left to Eq. 2,
   :func:`focals_left_to_eq2`), like MASt3R-SfM's complete graph; above, each image with
   its 10 most similar by :func:`vlad_descriptors`, plus keyframes), nearest neighbour
   with Lowe's ratio test and a mutual check. Nothing else filters the matches: pairs
   that share nothing keep their (wrong) matches, as MASt3R's do — removing them is
   GVP's job downstream.
3. **Pointmaps**: for each pair with enough matches an essential matrix (OpenCV
   USAC) and relative pose, then triangulation of its inliers, which gives each keypoint
   a depth in *that pair's* scale. Per view, the per-pair depths are brought to one
   scale (iterated median ratios over shared keypoints) and to one slope across the
   image (a least-squares plane in log depth per pair), then fused by their median;
   the 3D point is that depth along the keypoint's ray. Keypoints no pair could
   triangulate take the median depth of their neighbours in the image, or the
   view's median depth, with low confidence (MASt3R regresses a depth everywhere).
4. **Confidences**: ``kp_conf = 1 + (number of agreeing pairs, at most 9)``
   (1.5 interpolated, 1 fallback); ``match_conf`` grows from 1 to 5 as the ratio-test
   distance ratio falls from the threshold to 0, times a per-pair factor: for a pair with
   two-view geometry, the one that makes its inliers sum to what the MASt3R emulator's
   pairs of the same overlap and triangulation angle sum to (one confidence scale for GVP's 1,000);
   for the others, a density weight that turns SIFT's texture-dependent match counts
   into MASt3R's grid-seeded ones.

The camera intrinsics the pointmaps assume are estimated from the images by default
(``intrinsics="auto"``, :mod:`.focal`: after matching, before triangulation), with a
guess as the prior (the EXIF 35 mm-equivalent focal where the file has one, else
``1.2 max(W, H)``; principal point at the image centre), unless calibration is given. Everything is
deterministic: descriptor distances are exact integers (the same matches whatever
order a BLAS sums in) and RANSAC runs with fixed seeds.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .. import two_view
from ..datasets import ImageSet, exif_camera, exif_focal_px, scale_intrinsics
from ..errors import ConfigError, DatasetError, GmsfmWarning
from ..geometry import intrinsics_matrix
from ..parallel import map_in_threads
from ..pairing import complete_pairs, default_pair_graph, parse_pair_graph, select_pairs
from ..scene import FOCAL_LEFT_TO_EQ2, Scene
from .focal import MIN_SWEEP_VIEWS, FocalEstimate, FocalSearchConfig, estimate_focal


INTRINSICS_MODES = ("auto", "guess", "gt")
#: which views share a camera, hence one focal (:func:`camera_groups`)
CAMERA_MODES = ("auto", "single", "per-image")
#: the least a pair with two-view geometry sums to after the pair-sum scaling (MASt3R units): one match at
#: MASt3R's lowest confidence (its confidences are >= 1), three orders below GVP's 1,000. A pair whose overlap
#: measures 0, or whose triangulation angle makes the model's sum vanish, keeps its verified matches at the
#: bottom of the scale instead of at 0, which would drop them from every weighted sum (and left a scene whose
#: pairs all measured 0 with no confidence at all)
MIN_PAIR_SUM = 1.0
#: a given focal length must lie within these multiples of the image diagonal: the range to which the focal
#: that GVP and the bundle adjustment's start read off the pointmaps is clipped (pointmaps.intrinsics_from_pointmap),
#: i.e. fields of view across the diagonal from about 127 degrees down to about 5.7 degrees
FOCAL_RANGE_DIAGONALS = (0.25, 10.0)


@dataclass(frozen=True)
class ClassicalConfig:
    """Settings of the classical front end (defaults are general, not tuned to a scene).

    Attributes:
        max_side: working resolution, longest image side in pixels (None: the image
            set's own size). 640 keeps SIFT on a CPU fast and is close to MASt3R's 512.
        max_keypoints: SIFT keypoints kept per view (strongest responses).
        ratio: Lowe's ratio-test threshold on descriptor distances.
        intrinsics: ``"auto"`` (the focal estimated from the images, :mod:`.focal`, with the
            guess below as its prior; one focal per camera that EXIF tells apart),
            ``"guess"`` (focal from the file's EXIF 35 mm-equivalent focal length
            where it has one, else ``focal_guess * max(W, H)``; centred principal point)
            or ``"gt"`` (the image set's true intrinsics). :func:`predict_scene`
            also takes an explicit focal or K.
        focal_search: settings of the focal estimate of ``"auto"``.
        pair_sum_model: ``(A, θ_0)``: a pair with two-view geometry has its match confidences
            scaled so that they sum, over its triangulated inliers, to
            :func:`emulator_pair_sum` of its overlap (:func:`pair_overlap`) and median
            triangulation angle — what the MASt3R emulator's verified pairs sum to (A fitted on
            the GVP suite's scenes, θ_0 the emulator's ``match_angle_deg``; docs/gvp.md), but at
            least :data:`MIN_PAIR_SUM`. None: no scaling.
        fuse_slopes: bring each pair's depths to one slope across the image before fusing
            (:func:`fuse_view_depths` with ``rays``); False: one scale per pair only.
        overlap_radius: :func:`view_overlap`'s search radius, a share of the longer image side.
        overlap_depth_tol: :func:`view_overlap`'s depth agreement, in log depth.
        focal_guess: the guess as a multiple of the longest image side (1.2 ≈ a 45°
            field of view across the longest side, a common default of SfM tools).
        min_geometry_matches: pairs with fewer matches are not used for depth.
        min_geometry_inliers: triangulated inliers a pair needs to give depths.
        ransac_px: RANSAC threshold (pixels, at the working resolution).
        min_triangulation_deg: points seen under a smaller angle give no depth
            (their depth is too uncertain).
        reference_keypoints: the keypoint count that makes the density weight 1
            (the emulator's 1,536, half of MASt3R's 3,072 grid cells); None: weight 1. The density
            weight stays on pairs without two-view geometry (``pair_sum_model`` sets the others).
        density_weight_range: bounds of the density weight.
        seed: base seed of the RANSAC runs.
        match_budget: similarity-matrix entries computed at once (memory bound).
        pairs: the pair graph matched (:mod:`gmsfm_lite.pairing`): ``"complete"``, ``"swin-W"``
            (over the images' sorted order), ``"retrieval-K"`` (by :func:`vlad_descriptors`);
            None: :func:`~gmsfm_lite.pairing.default_pair_graph` of the number of images.
    """

    max_side: int | None = 640
    max_keypoints: int = 2048
    ratio: float = 0.8
    intrinsics: str = "auto"
    camera_mode: str = "auto"
    focal_guess: float = 1.2
    min_geometry_matches: int = 30
    min_geometry_inliers: int = 20
    ransac_px: float = 1.0
    min_triangulation_deg: float = 1.0
    reference_keypoints: int | None = 1536
    density_weight_range: tuple[float, float] = (1.0 / 3.0, 3.0)
    seed: int = 0
    match_budget: int = 8_000_000
    focal_search: FocalSearchConfig = FocalSearchConfig()
    pair_sum_model: tuple[float, float] | None = (3474.0, 45.0)
    fuse_slopes: bool = True
    overlap_radius: float = 0.02
    overlap_depth_tol: float = 0.05
    pairs: str | None = None

    def __post_init__(self):
        if self.pairs is not None:
            parse_pair_graph(self.pairs)
        if self.max_side is not None and self.max_side < 32:
            raise ConfigError(f"max_side must be >= 32 px, got {self.max_side}")
        if self.max_keypoints < 8:
            raise ConfigError(f"max_keypoints must be >= 8, got {self.max_keypoints}")
        if not 0.0 < self.ratio < 1.0:
            raise ConfigError(f"ratio must lie in (0, 1), got {self.ratio}")
        if self.intrinsics not in INTRINSICS_MODES:
            raise ConfigError(f"intrinsics must be one of {INTRINSICS_MODES}, got {self.intrinsics!r}")
        if self.camera_mode not in CAMERA_MODES:
            raise ConfigError(f"camera_mode must be one of {CAMERA_MODES}, got {self.camera_mode!r}")
        if self.focal_guess <= 0:
            raise ConfigError(f"focal_guess must be > 0, got {self.focal_guess}")
        if self.min_geometry_inliers < 8 or self.min_geometry_matches < self.min_geometry_inliers:
            raise ConfigError("need 8 <= min_geometry_inliers <= min_geometry_matches")
        if self.ransac_px <= 0 or self.min_triangulation_deg < 0:
            raise ConfigError("ransac_px must be > 0 and min_triangulation_deg >= 0")
        lo, hi = self.density_weight_range
        if not 0 < lo <= 1 <= hi:
            raise ConfigError(f"density_weight_range must satisfy 0 < low <= 1 <= high, got {self.density_weight_range}")


@dataclass
class ClassicalResult:
    """What :func:`run_classical` returns.

    Attributes:
        scene: the scene (validated).
        K: (N, 3, 3) intrinsics the pointmaps assume (working resolution).
        intrinsics_source: where ``K`` came from (e.g. "EXIF 35 mm-equivalent focal for 8 of 10 views, ...").
        view_sources: (N,) str, the same per view.
        pair_overlap: (P,) how much the two views overlap (:func:`pair_overlap`; 0 without
            two-view geometry).
        pair_angle_deg: (P,) median triangulation angle of the pair's inliers (0 without).
        focal_estimates: with ``intrinsics="auto"``, one :class:`~.focal.FocalEstimate` per camera
            (``{camera label: estimate}``); else empty.
        n_features: (N,) SIFT keypoints detected per view.
        pair_geometry_inliers: (P,) triangulated inliers of each scene pair (0: no
            depth from that pair), aligned with ``scene.pair_index``.
        pair_inlier_confidence: (P,) sum of ``match_conf`` over those inliers — a
            proxy of what GVP's verification will sum (``pair_sum_model`` applied).
        timings: seconds per step (``features``, ``matching``, ``geometry``,
            ``fusion``, ``total``).
        pair_graph: the pair graph that was matched (e.g. ``"retrieval-10"``) and ``n_chosen``
            the pairs it chose (the scene keeps those with at least one match).
    """

    scene: Scene
    K: np.ndarray
    intrinsics_source: str
    view_sources: np.ndarray
    pair_overlap: np.ndarray
    pair_angle_deg: np.ndarray
    n_features: np.ndarray
    pair_geometry_inliers: np.ndarray
    pair_inlier_confidence: np.ndarray
    focal_estimates: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    pair_graph: str = "complete"
    n_chosen: int = 0


# ----------------------------------------------------------------------------- intrinsics


def guess_intrinsics(image_sizes: np.ndarray, focal_guess: float = 1.2) -> np.ndarray:
    """(N, 3, 3) guessed intrinsics: focal ``focal_guess * max(W, H)``, centred principal point."""
    sizes = np.asarray(image_sizes, dtype=np.float64).reshape(-1, 2)
    f = focal_guess * sizes.max(1)
    return intrinsics_matrix(f, f, (sizes[:, 0] - 1) / 2, (sizes[:, 1] - 1) / 2)


def _working_intrinsics(imageset: ImageSet, spec, config: ClassicalConfig) -> tuple[np.ndarray, str]:
    """(N, 3, 3) intrinsics at the working size and a label saying where they came from.

    ``spec``: None (use ``config.intrinsics``), ``"guess"``, ``"gt"``, a focal length
    (pixels of the image *files*), or K as (3, 3) or (N, 3, 3) in file pixels.
    ``"auto"`` gives the guess here: it is the prior of :func:`_estimate_intrinsics`.
    """
    n = imageset.n_views
    if spec is None:
        spec = config.intrinsics
    if isinstance(spec, str):
        if spec in ("guess", "auto"):
            K = guess_intrinsics(imageset.image_sizes, config.focal_guess)
            exif = np.array([exif_focal_px(path) or np.nan for path in imageset.paths], dtype=np.float64)
            has = np.isfinite(exif)
            K[has, 0, 0] = exif[has] * imageset.scales[has, 0]
            K[has, 1, 1] = exif[has] * imageset.scales[has, 1]
            label = f"guess ({config.focal_guess} x max side)"
            if has.any():
                label = f"EXIF 35 mm-equivalent focal for {int(has.sum())} of {n} views, else {label}"
            return K, label
        if spec == "gt":
            if imageset.gt_K is None:
                raise ConfigError(f"intrinsics='gt' but {imageset.source or 'the image set'} has no true intrinsics")
            return imageset.gt_K.copy(), "ground truth"
        raise ConfigError(f"intrinsics must be 'auto', 'guess', 'gt', a focal or K matrices, got {spec!r}")
    a = np.asarray(spec, dtype=np.float64)
    sx, sy = imageset.scales.T
    if a.ndim == 0:
        if not a > 0:
            raise ConfigError(f"focal length must be > 0, got {float(a)}")
        w, h = imageset.original_sizes.T.astype(np.float64)
        K_file = intrinsics_matrix(a, a, (w - 1) / 2, (h - 1) / 2)
        label = f"focal {float(a):g} px (files)"
    elif a.shape == (3, 3):
        K_file = np.broadcast_to(a, (n, 3, 3))
        label = "given K"
    elif a.shape == (n, 3, 3):
        K_file = a
        label = "given K per view"
    else:
        raise ConfigError(f"intrinsics array must be a focal, (3, 3) or ({n}, 3, 3), got shape {a.shape}")
    if not np.isfinite(K_file).all() or (K_file[:, 0, 0] <= 0).any() or (K_file[:, 1, 1] <= 0).any():
        raise ConfigError("given intrinsics must be finite with positive focal lengths")
    _check_focal_range(K_file, imageset)
    return np.stack([scale_intrinsics(K, x, y) for K, x, y in zip(K_file, sx, sy)]), label


def _check_focal_range(K_file: np.ndarray, imageset: ImageSet) -> None:
    """ConfigError unless every given focal (K_file (N, 3, 3), pixels of the files) is within
    :data:`FOCAL_RANGE_DIAGONALS` of its image's diagonal."""
    lo, hi = FOCAL_RANGE_DIAGONALS
    diag = np.hypot(*imageset.original_sizes.T.astype(np.float64))
    focal = K_file[:, [0, 1], [0, 1]]  # (N, 2) fx, fy
    bad = np.flatnonzero(((focal < lo * diag[:, None]) | (focal > hi * diag[:, None])).any(1))
    if len(bad):
        v = int(bad[0])
        w, h = (int(x) for x in imageset.original_sizes[v])
        f = focal[v, 0] if not lo * diag[v] <= focal[v, 0] <= hi * diag[v] else focal[v, 1]
        raise ConfigError(f"the given focal length {f:g} px (intrinsics) is outside {lo:g}-{hi:g} x the image diagonal "
                          f"for {imageset.names[v]} ({w}x{h}: {lo * diag[v]:.0f}-{hi * diag[v]:.0f} px, a field of "
                          f"view across the diagonal of {2 * math.degrees(math.atan(0.5 / lo)):.0f} down to "
                          f"{2 * math.degrees(math.atan(0.5 / hi)):.1f} degrees), the range of the focal that GVP and the "
                          "bundle adjustment's start read off the pointmaps")


def camera_groups(imageset: ImageSet, mode: str = "auto") -> dict[str, np.ndarray]:
    """Views that share one camera: ``{label: views (n,)}``.

    ``mode="auto"``: by file size and EXIF camera — views whose files have the same size and the
    same EXIF Make, Model and FocalLength (or no EXIF at all) form one group, labelled ``"WxH"`` or
    ``"WxH, camera"`` (:func:`_known_by_size_alone` reads that); EXIF saying the cameras differ
    splits them. ``"single"``: one camera for every view (e.g. one camera whose photos were resized
    differently). ``"per-image"``: every view its own camera (photos from
    many cameras: views without an EXIF focal are then swept together as one field of view,
    :func:`_estimate_field_of_view`, and Eq. 2 refines a focal per view).
    """
    if mode not in CAMERA_MODES:
        raise ConfigError(f"camera mode must be one of {CAMERA_MODES}, got {mode!r}")
    if mode == "single":
        return {"one camera": np.arange(imageset.n_views)}
    if mode == "per-image":
        return {str(name): np.array([v]) for v, name in enumerate(imageset.names)}
    keys = []
    for v, path in enumerate(imageset.paths):
        w, h = (int(x) for x in imageset.original_sizes[v])
        keys.append(f"{w}x{h}" + (f", {cam}" if (cam := exif_camera(path)) else ""))
    return {key: np.array([v for v, k in enumerate(keys) if k == key]) for key in dict.fromkeys(keys)}


def _known_by_size_alone(label: str, mode: str) -> bool:
    """Whether a :func:`camera_groups` group is known only by its files' size (``"auto"``, no EXIF camera)."""
    return mode == "auto" and ", " not in label


def focals_left_to_eq2(imageset: ImageSet, K: np.ndarray, config: ClassicalConfig,
                       groups: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """Views whose camera cannot sweep its own focal: (n,) int64.

    Those with no EXIF focal (``K`` is still the size guess) in a camera group of fewer than
    :data:`~gmsfm_lite.frontends.focal.MIN_SWEEP_VIEWS` views, which the focal sweep needs. With
    ``intrinsics="auto"`` they are swept together as one field of view (:func:`_estimate_field_of_view`)
    and Eq. 2 refines each focal from its pairs. ``groups``: :func:`camera_groups` where the caller
    has them (they read every file's EXIF).
    """
    guessed = np.isclose(K[:, 0, 0], guess_intrinsics(imageset.image_sizes, config.focal_guess)[:, 0, 0])
    small = np.zeros(imageset.n_views, bool)
    for views in (groups if groups is not None else camera_groups(imageset, config.camera_mode)).values():
        small[views] = len(views) < MIN_SWEEP_VIEWS
    return np.flatnonzero(guessed & small)


def _estimate_intrinsics(imageset: ImageSet, K_prior: np.ndarray, prior_label: str, feats, matches,
                         config: ClassicalConfig, progress: bool):
    """``intrinsics="auto"``: one focal per camera group, estimated from its views' matches.

    The prior (EXIF or the guess, ``K_prior``) centres each group's sweep; a group the
    images cannot decide (fewer than 3 views, too few tracks) keeps it. Views without an EXIF
    focal in groups too small to sweep are swept together as one field of view where they are
    3 or more; one or two (a portrait photo among landscapes) take the field of view of the groups
    that were decided, if any (focal per long side), marked as left to Eq. 2. A group known by its
    files' size alone (``camera_mode="auto"``, no EXIF camera) may be several cameras resized alike,
    so its views are marked too: the sweep gives them a start. The principal point stays at the image
    centre. Returns ``(K (N, 3, 3), label, view_sources (N,), {group: estimate})``.
    """
    K = K_prior.copy()
    sources = np.empty(imageset.n_views, dtype=object)
    estimates: dict[str, FocalEstimate] = {}
    labels = []
    groups = camera_groups(imageset, config.camera_mode)
    alone = focals_left_to_eq2(imageset, K_prior, config, groups)
    # cameras of too few views to sweep alone are swept together, as one field of view; one or two such
    # views (a portrait photo among landscapes, an odd size) are too few even so, and start from the field
    # of view of the cameras that are swept, if any decides (below)
    few = {k: v for k, v in groups.items() if np.isin(v, alone).all()}
    # a group known only by its files' size may hold several cameras (photos of many cameras resized alike):
    # its swept focal is a start, and each view's focal is Eq. 2's to find
    by_size_alone = {k for k in groups if _known_by_size_alone(k, config.camera_mode)}

    def sweep(key, views):
        prior = float(np.median(0.5 * (K_prior[views, 0, 0] + K_prior[views, 1, 1])))
        est = estimate_focal([f[0] for f in feats], matches, imageset.image_sizes, prior, config.focal_search,
                             views=views.tolist(), progress=progress)
        estimates[key] = est
        scale = float(np.median(imageset.scales[views].mean(1)))  # working size / the files' size
        file_focal = est.focal / scale
        if est.decided:
            K[views, 0, 0] = K[views, 1, 1] = est.focal
            text = (f"estimated from the images: {est.focal:.1f} px at the working size"
                    + (f" (= {file_focal:.1f} px in the full-size files: the working images are {scale:.3g} x "
                       "the files' size)" if abs(scale - 1) > 1e-6 else "")
                    + f"; sweep and bundle adjustment of {len(est.views)} views; prior {prior:.1f} px: {prior_label}")
        else:
            text = f"prior kept, {prior:.1f} px ({prior_label}): the images could not decide ({est.note})"
        if key in by_size_alone:
            text += f"; one size and no EXIF camera, so perhaps several cameras: {FOCAL_LEFT_TO_EQ2}"
        sources[views] = text
        labels.append(text if len(groups) == 1 else f"camera {key} ({len(views)} views): {text}")

    for key, views in groups.items():
        if key not in few:
            sweep(key, views)
    if len(alone) >= MIN_SWEEP_VIEWS:
        K, text, estimates["one field of view"] = _estimate_field_of_view(imageset, K, alone, feats, matches,
                                                                          config, progress)
        sources[alone] = text
        labels.append(f"{len(alone)} cameras of one view each: {text}")
    elif few:
        decided = [groups[key] for key, est in estimates.items() if est.decided]
        if decided:  # the same lens turned, or a like one: closer than the size guess, and Eq. 2 refines it
            long_side = imageset.image_sizes.max(1).astype(np.float64)
            swept = np.concatenate(decided)
            share = float(np.median(0.5 * (K[swept, 0, 0] + K[swept, 1, 1]) / long_side[swept]))
        for key, views in few.items():
            if not decided:
                sweep(key, views)  # it cannot decide either: the prior is kept, as it says
                continue
            K[views, 0, 0] = K[views, 1, 1] = share * long_side[views]
            text = (f"too few views to sweep: the field of view of the cameras swept, {share:.3f} x the long side; "
                    f"{FOCAL_LEFT_TO_EQ2}")
            sources[views] = text
            labels.append(f"camera {key} ({len(views)} views): {text}")
    return K, "; ".join(labels), sources.astype(str), estimates


def _estimate_field_of_view(imageset: ImageSet, K: np.ndarray, views: np.ndarray, feats, matches,
                            config: ClassicalConfig, progress: bool):
    """One focal per long side for ``views``, each a camera of its own: ``(K, label, estimate)``.

    A view alone cannot fix its focal, but views that share one field of view can: the sweep
    runs on their keypoints as though every image were resized to one long side (the largest),
    so that one focal there is ``f_v = m max(W_v, H_v)`` in each view's own pixels, the focal in
    units of the long side (the 35 mm-equivalent focal) shared. Where the cameras differ, that is
    the start Eq. 2 refines per view, closer than the size guess (``docs/real-images.md``).
    """
    sizes = imageset.image_sizes.astype(np.float64)
    long_side = sizes.max(1)
    reference = long_side[views].max()  # the one long side the sweep sees
    factor = np.ones(imageset.n_views)
    factor[views] = reference / long_side[views]
    centre = (sizes - 1) / 2
    kp_xy = [(f[0] - centre[v]) * factor[v] + (sizes[v] * factor[v] - 1) / 2 for v, f in enumerate(feats)]
    prior = float(np.median(0.5 * (K[views, 0, 0] + K[views, 1, 1]) * factor[views]))
    est = estimate_focal(kp_xy, matches, sizes * factor[:, None], prior, config.focal_search,
                         views=views.tolist(), progress=progress)
    K = K.copy()
    if not est.decided:
        return K, f"prior kept ({prior / reference:.2f} x the long side): the images could not decide " \
                  f"({est.note}); {FOCAL_LEFT_TO_EQ2}", est
    K[views, 0, 0] = K[views, 1, 1] = est.focal / factor[views]
    return K, (f"estimated from the images as one field of view: {est.focal / reference:.3f} x each "
               f"view's long side; sweep and bundle adjustment of {len(est.views)} views, the images resized to "
               f"one long side; {FOCAL_LEFT_TO_EQ2}"), est


# ----------------------------------------------------------------------------- features


def extract_features(imageset: ImageSet, max_keypoints: int = 2048, progress: bool = True):
    """SIFT per view at the working size.

    Returns a list of N ``(xy (K_n, 2) float64, desc (K_n, 128) float32)``: pixel
    positions (OpenCV's keypoint coordinates put (0, 0) at the centre of the first
    pixel, as this package does) and RootSIFT descriptors (L1-normalise, square
    root: Euclidean distance then compares like the Hellinger kernel, which matches
    SIFT better than plain L2), scaled to unit norm x 255 and rounded to integers.
    Keypoints are ordered by decreasing response (ties by y, x), so the order is
    reproducible.
    """
    import cv2
    from tqdm.auto import tqdm

    def one_view(v):
        gray = imageset.read_image(v, gray=True)
        sift = cv2.SIFT_create(nfeatures=int(max_keypoints))
        kps, desc = sift.detectAndCompute(gray, None)
        if not kps:
            return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
        xy = np.array([k.pt for k in kps], dtype=np.float64)
        response = np.array([k.response for k in kps])
        order = np.lexsort((xy[:, 0], xy[:, 1], -response))[:max_keypoints]
        d = desc[order].astype(np.float64)
        d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))
        # quantised to integers 0..255: every dot product and squared distance of two
        # descriptors is then an integer below 2^24, exact in float32 whatever order a
        # BLAS sums in, so matching gives the same matches on every run and machine
        return xy[order], np.rint(255.0 * d).astype(np.float32)

    views = map_in_threads(one_view, range(imageset.n_views))  # one image per thread (OpenCV releases the GIL)
    return list(tqdm(views, total=imageset.n_views, desc="SIFT", unit="view", disable=not progress))


def match_pairs(features, pairs: np.ndarray | None = None, ratio: float = 0.8, budget: int = 8_000_000,
                progress: bool = True):
    """Ratio test + mutual nearest neighbours for each chosen pair ``i < j``.

    Squared distances come out of one matrix product of augmented descriptors,
    ``[a, |a|^2, 1] . [-2 b, 1, |b|^2] = |a - b|^2``, all exact integers (see
    :func:`extract_features`). Each view is compared with a block of its partners at
    once (padded rows get a norm larger than any distance, so they never win). The
    mutual check computes the reverse distances only for the keypoints of j that
    some keypoint of i chose.

    Args:
        features: N ``(xy, desc)`` of :func:`extract_features`.
        pairs: (P, 2) the pairs to match, ``i < j`` (:mod:`gmsfm_lite.pairing`); None: every pair.

    Returns ``{(i, j): (a (m,), b (m,), r (m,))}``: local keypoint indices in i and j and
    the distance ratio ``d1 / d2`` of each match (pairs without a match are left out).
    """
    import torch
    from tqdm.auto import tqdm

    n = len(features)
    counts = [len(f[0]) for f in features]
    kmax = max(counts + [0])
    result = {}
    if kmax < 2:
        return result
    far = float(2 ** 23)  # > 128 * 255^2, the largest squared norm; sums stay below 2^24
    query = torch.zeros((n, kmax, 130), dtype=torch.float32)  # rows:    [a, |a|^2, 1]
    data = torch.zeros((n, kmax, 130), dtype=torch.float32)  # columns: [-2 b, 1, |b|^2]
    data[:, :, 128] = 1.0
    data[:, :, 129] = far
    for v, (_, desc) in enumerate(features):
        d = torch.from_numpy(desc)
        norm = (d * d).sum(1)
        query[v, : len(d), :128] = d
        query[v, : len(d), 128] = norm
        query[v, : len(d), 129] = 1.0
        data[v, : len(d), :128] = -2.0 * d
        data[v, : len(d), 129] = norm
    partners = [[] for _ in range(n)]
    chosen_pairs = complete_pairs(n) if pairs is None else np.asarray(pairs, np.int64).reshape(-1, 2)
    for i, j in chosen_pairs.tolist():
        partners[i].append(j)

    def match_row(i):
        """The matches of view i with its later partners: ``[(j, (a, b, r)), ...]``."""
        ki, row, later = counts[i], [], partners[i]
        if ki == 0:
            return row, len(later)
        block = max(1, budget // (ki * kmax))
        with torch.no_grad():
            for b0 in range(0, len(later), block):
                js = later[b0:b0 + block]
                D2 = torch.matmul(query[i, :ki], data[js].transpose(1, 2))  # (B, ki, kmax)
                top, idx = torch.topk(D2, 2, dim=2, largest=False)
                # the ratio in float64 numpy: in torch float32 it came out up to 3e-4 off in some fresh
                # processes (seen after OpenCV had run, never alone), so the same images matched differently
                t = top.double().numpy()
                r = torch.from_numpy(np.sqrt(t[..., 0] / np.maximum(t[..., 1], 1e-24)))
                for b, j in enumerate(js):
                    cand = torch.nonzero(r[b] < ratio).reshape(-1)
                    if counts[j] == 0 or len(cand) == 0:
                        continue
                    nn = idx[b, cand, 0]
                    chosen, inverse = torch.unique(nn, return_inverse=True)
                    back = torch.matmul(query[j, chosen], data[i, :ki].T).argmin(dim=1)
                    a = cand[back[inverse] == cand]
                    if len(a):
                        row.append((j, (a.numpy().astype(np.int64), idx[b, a, 0].numpy().astype(np.int64),
                                        r[b, a].numpy().astype(np.float64))))
        return row, len(later)

    bar = tqdm(total=len(chosen_pairs), desc="matching", unit="pair", disable=not progress)
    # one view's row of pairs per loop thread: the distances are exact integers, so any thread count
    # gives the same matches, and torch releases the GIL in its products
    for i, (row, done) in enumerate(map_in_threads(match_row, range(n))):
        result.update(((i, j), m) for j, m in row)
        bar.update(done)
    bar.close()
    return result


def vlad_descriptors(features, n_words: int = 64, seed: int = 0, max_samples: int = 50_000) -> np.ndarray:
    """One global descriptor per view for retrieval: VLAD over its RootSIFT descriptors, (N, n_words · 128).

    The vocabulary is learnt from the image set itself (k-means on at most ``max_samples``
    of its descriptors, drawn with ``seed``; no trained weights to download). Per view, each
    descriptor's residual to its nearest word is summed per word; each word's sum is
    normalised (intra-normalisation, so bursts of repeated texture do not dominate), then
    the vector is square-rooted with its sign and scaled to unit length. Views showing the
    same surfaces then have a large dot product (Arandjelović & Zisserman, "All about VLAD").
    """
    descs = [np.asarray(f[1], np.float64) / 255.0 for f in features]
    every = np.concatenate([d for d in descs if len(d)] or [np.zeros((0, 128))])
    out = np.zeros((len(descs), n_words * 128), np.float32)
    if len(every) < n_words:
        return out
    rng = np.random.default_rng(seed)
    sample = every[rng.choice(len(every), min(max_samples, len(every)), replace=False)]
    words = sample[rng.choice(len(sample), n_words, replace=False)]
    for _ in range(15):  # Lloyd's k-means; an empty word keeps its place
        members = _word_members(sample, words)
        count = members.sum(0)[:, None]
        words = np.where(count > 0, members.T @ sample / np.maximum(count, 1), words)
    for v, d in enumerate(descs):
        if not len(d):
            continue
        members = _word_members(d, words)
        vlad = members.T @ d - members.sum(0)[:, None] * words  # Σ (d - word) over each word's descriptors
        vlad /= np.maximum(np.linalg.norm(vlad, axis=1, keepdims=True), 1e-12)
        vlad = (np.sign(vlad) * np.sqrt(np.abs(vlad))).ravel()
        out[v] = vlad / max(np.linalg.norm(vlad), 1e-12)
    return out


def _word_members(x: np.ndarray, words: np.ndarray) -> np.ndarray:
    """(n, W) one-hot: which word (row of ``words``) is nearest to each row of ``x`` (sums become products)."""
    nearest = np.argmin((words * words).sum(1)[None, :] - 2.0 * x @ words.T, axis=1)
    out = np.zeros((len(x), len(words)))
    out[np.arange(len(x)), nearest] = 1.0
    return out


# ----------------------------------------------------------------------------- geometry


class TwoViewGeometry(NamedTuple):
    """One pair's two-view geometry (:func:`two_view_depths`), in the pair's own scale (unit baseline).

    Attributes:
        rows: (n,) rows of the pair's matches that were triangulated.
        z_a, z_b: (n,) their depths in views a and b.
        R, t: (3, 3), (3,) ``b_from_a``: ``X_b = R X_a + t``, ``|t| = 1``.
        angle_deg: (n,) the triangulation angle of each point.
    """

    rows: np.ndarray
    z_a: np.ndarray
    z_b: np.ndarray
    R: np.ndarray
    t: np.ndarray
    angle_deg: np.ndarray


def two_view_depths(xy_a: np.ndarray, xy_b: np.ndarray, K_a: np.ndarray, K_b: np.ndarray,
                    ransac_px: float = 1.0, min_inliers: int = 20, min_angle_deg: float = 1.0,
                    seed: int = 0):
    """Depths of matched points from the two-view geometry of one pair.

    Essential matrix by RANSAC (OpenCV's USAC, plain RANSAC as a fallback) on
    normalised coordinates, relative pose with the
    cheirality check, linear triangulation of the inliers; kept are points in front
    of both cameras, reprojecting within ``2 ransac_px`` in both views and seen under
    at least ``min_angle_deg``. Depths are in the pair's own scale (unit baseline).

    Args:
        xy_a, xy_b: (m, 2) matched pixels in views a and b.
        K_a, K_b: (3, 3) intrinsics.

    Returns:
        None when fewer than ``min_inliers`` points survive, else a :class:`TwoViewGeometry`.
    """
    import cv2

    m = len(xy_a)
    if m < max(min_inliers, 8):
        return None

    pa, pb = two_view.normalised_coordinates(xy_a, K_a), two_view.normalised_coordinates(xy_b, K_b)
    fa, fb = 0.5 * (K_a[0, 0] + K_a[1, 1]), 0.5 * (K_b[0, 0] + K_b[1, 1])
    thr = ransac_px / math.sqrt(fa * fb)
    best = None
    # USAC's LO-RANSAC first (fast, accurate); on a near-planar scene it can return an E
    # whose decompositions put the points behind the cameras, so plain RANSAC gets a try
    for method in (cv2.USAC_DEFAULT, cv2.RANSAC):
        cv2.setRNGSeed(int(seed))  # reproducible whichever random generator a method draws from
        try:
            E, mask = cv2.findEssentialMat(pa, pb, np.eye(3), method=method, prob=0.9999, threshold=thr)
        except cv2.error:  # OpenCV asserts on degenerate input (no parallax: the same image twice)
            continue
        if E is None or mask is None or E.shape[0] < 3 or int(mask.sum()) < min_inliers:
            continue
        pose = two_view.pose_from_essential(E[:3], pa, pb, mask.reshape(-1) > 0)
        if pose is None:
            continue
        R, t, front = pose
        rows = np.flatnonzero(front)
        if best is None or len(rows) > len(best[0]):
            best = (rows, R, t)
        if len(rows) >= min_inliers:
            break
    if best is None or len(best[0]) < min_inliers:
        return None
    rows, R, t = best
    X = two_view.triangulate(R, t, pa[rows], pb[rows])  # (n, 3) in camera a
    with np.errstate(divide="ignore", invalid="ignore"):
        Xb = X @ R.T + t.reshape(1, 3)
        err_a = np.linalg.norm(X[:, :2] / X[:, 2:3] - pa[rows], axis=1) * fa
        err_b = np.linalg.norm(Xb[:, :2] / Xb[:, 2:3] - pb[rows], axis=1) * fb
        centre_b = -R.T @ t.reshape(3)
        ray_b = X - centre_b
        cos = (X * ray_b).sum(1) / (np.linalg.norm(X, axis=1) * np.linalg.norm(ray_b, axis=1))
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    good = (np.isfinite(X).all(1) & (X[:, 2] > 0) & (Xb[:, 2] > 0) & (err_a < 2 * ransac_px)
            & (err_b < 2 * ransac_px) & (angle >= min_angle_deg))
    if good.sum() < min_inliers:
        return None
    return TwoViewGeometry(rows[good], X[good, 2], Xb[good, 2], R, t.reshape(3), angle[good])


def _group_median(keys: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Median of ``values`` per key in ``[0, n)`` (NaN where a key has none) and the counts. (n,), (n,)"""
    order = np.lexsort((values, keys))
    k, v = keys[order], values[order]
    counts = np.bincount(k, minlength=n)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    med = np.full(n, np.nan)
    has = counts > 0
    lo = starts[has] + (counts[has] - 1) // 2
    hi = starts[has] + counts[has] // 2
    med[has] = 0.5 * (v[lo] + v[hi])
    return med, counts


def _record_planes(keys, rec, residual, design, n_records, max_residual):
    """Per record, the least-squares plane ``design @ c`` through ``residual`` (its rows with
    ``|residual| < max_residual``; records with fewer than 10 such rows get 0). (R, d)"""
    use = np.abs(residual) < max_residual
    d = design.shape[1]
    normal = np.zeros((n_records, d, d))
    rhs = np.zeros((n_records, d))
    np.add.at(normal, rec[use], design[use, :, None] * design[use, None, :])
    np.add.at(rhs, rec[use], design[use] * residual[use, None])
    enough = np.bincount(rec[use], minlength=n_records) >= 10
    out = np.zeros((n_records, d))
    if enough.any():
        # a tiny ridge keeps a record whose points lie on a line solvable (its gradient along it stays 0)
        ridge = 1e-9 * np.trace(normal[enough], axis1=1, axis2=2)[:, None, None] * np.eye(d)
        out[enough] = np.linalg.solve(normal[enough] + ridge, rhs[enough][..., None])[..., 0]
    return out


def fuse_view_depths(n_keypoints: int, records: list[tuple[np.ndarray, np.ndarray]], iterations: int = 5,
                     reject_log: float = 0.2, rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One depth per keypoint of a view from per-pair depths in different scales.

    Works in log depth, where each pair's unknown scale is an offset. Offsets start
    at minus the pair's median log depth; then, ``iterations`` times, each keypoint's
    fused value is the median over its pairs, and each pair's offset moves by the
    median difference to the fused values on its keypoints that other pairs also
    see. With ``rays``, each pair then also gets a gradient across the image,
    ``iterations`` more times: its log depths are moved by the least-squares plane
    (in the normalised image coordinates) through their differences to the fused
    values. A principal point or a focal a little off acts on each pair like a small
    rotation of its cameras, and each pair's depths pick up a different slope from it;
    a median over pairs of different slopes is a patchwork that tilts the pointmap,
    and global alignment (Eq. 1) reads a tilted pointmap as a rotated camera.
    Finally values further than ``reject_log`` from the fused median (for keypoints
    with at least 3 pairs) are dropped and the median recomputed.

    Args:
        n_keypoints: K, keypoints of the view.
        records: per pair ``(kp (n_r,) local indices, z (n_r,) depths > 0)``.
        rays: (K, 2) the keypoints' normalised image coordinates ``K⁻¹ [x, 1]``; None: offsets only.

    Returns:
        ``(depth (K,), support (K,))``: fused depth (NaN without any record, median
        of the rest normalised to 1) and the number of agreeing pairs.
    """
    if not records:
        return np.full(n_keypoints, np.nan), np.zeros(n_keypoints, np.int64)
    keys = np.concatenate([r[0] for r in records])
    logz = np.concatenate([np.log(r[1]) for r in records])
    rec = np.repeat(np.arange(len(records)), [len(r[0]) for r in records])
    offset = np.array([-np.median(np.log(r[1])) for r in records])
    for _ in range(iterations):
        fused, counts = _group_median(keys, logz + offset[rec], n_keypoints)
        shared = counts[keys] >= 2
        diff = fused[keys] - (logz + offset[rec])
        for r in range(len(records)):
            sel = (rec == r) & shared
            if sel.any():
                offset[r] += np.median(diff[sel])
    values = logz + offset[rec]
    if rays is not None:
        design = np.column_stack([np.ones(len(keys)), np.asarray(rays, dtype=np.float64)[keys]])
        plane = np.zeros((len(records), 3))
        for _ in range(iterations):
            fused, counts = _group_median(keys, values, n_keypoints)
            diff = np.where(counts[keys] >= 2, fused[keys] - values, np.inf)  # shared keypoints only
            plane += _record_planes(keys, rec, diff, design, len(records), max_residual=0.05)
            values = logz + offset[rec] + (design * plane[rec]).sum(1)
    fused, counts = _group_median(keys, values, n_keypoints)
    keep = ~((counts[keys] >= 3) & (np.abs(values - fused[keys]) > reject_log))
    fused, counts = _group_median(keys[keep], values[keep], n_keypoints)
    if np.isfinite(fused).any():
        fused -= np.nanmedian(fused)
    return np.exp(fused), counts


def _fill_depths(xy: np.ndarray, depth: np.ndarray, support: np.ndarray, image_size) -> tuple[np.ndarray, np.ndarray]:
    """Depths for keypoints no pair triangulated, and every keypoint's confidence.

    A keypoint without a depth takes the median depth of up to 8 triangulated
    keypoints within 5 % of the image diagonal (a dense regressor such as MASt3R
    would give it a depth like its neighbours'), confidence 1.5; with no such
    neighbour, the view's median depth, confidence 1. Triangulated keypoints get
    ``1 + min(support, 9)``. Returns ``(depth (K,), conf (K,))``, depth > 0.
    """
    from scipy.spatial import cKDTree

    conf = np.where(support > 0, 1.0 + np.minimum(support, 9), 1.0)
    known = np.isfinite(depth)
    out = depth.copy()
    median = float(np.median(depth[known])) if known.any() else 1.0
    missing = np.flatnonzero(~known)
    if len(missing) and known.sum() >= 3:
        radius = 0.05 * float(np.hypot(*image_size))
        tree = cKDTree(xy[known])
        dist, idx = tree.query(xy[missing], k=min(8, int(known.sum())), distance_upper_bound=radius)
        dist, idx = dist.reshape(len(missing), -1), idx.reshape(len(missing), -1)
        zk = np.append(depth[known], np.nan)  # idx == n_known marks "no neighbour"
        near = zk[np.minimum(idx, len(zk) - 1)]
        has = np.isfinite(near).any(1)
        if has.any():
            out[missing[has]] = np.nanmedian(near[has], axis=1)
            conf[missing[has]] = 1.5
    out[~np.isfinite(out)] = median
    return out, conf


# ----------------------------------------------------------------------------- the front end


def _warn_featureless_and_duplicates(images: ImageSet, feats) -> None:
    """GmsfmWarnings for views without SIFT keypoints and for views whose features equal an earlier view's.

    The first cannot be matched at all (a blank or tiny image). The second is the
    same image twice: such a pair has no parallax, so it gives no depth (OpenCV's
    essential matrix fails on it); its matches stay, as MASt3R's would, and put
    both views at one pose.
    """
    empty = [str(images.names[v]) for v, (xy, _) in enumerate(feats) if not len(xy)]
    if empty:
        warnings.warn(f"{len(empty)} of {images.n_views} views have no SIFT keypoints ({', '.join(empty[:8])}"
                      f"{', ...' if len(empty) > 8 else ''}): they cannot be matched", GmsfmWarning, stacklevel=3)
    first: dict[bytes, int] = {}
    for v, (xy, desc) in enumerate(feats):
        key = xy.tobytes() + desc.tobytes()
        if len(xy) and key in first:
            u = first[key]
            files = images.paths[u] if images.paths[u] == images.paths[v] else f"{images.paths[u]} and {images.paths[v]}"
            warnings.warn(f"views {images.names[u]} and {images.names[v]} are the same picture ({files}, identical "
                          "features): their pair gives no depth", GmsfmWarning, stacklevel=3)
        first.setdefault(key, v)


def view_overlap(pts_a: np.ndarray, pts_b: np.ndarray, xy_b: np.ndarray, b_from_a: tuple[float, np.ndarray, np.ndarray],
                 K_b: np.ndarray, size_b, radius_px: float, depth_tol: float) -> float:
    """Share of view a's points that view b sees at the same depth.

    A point of a (its camera frame) counts when, moved into b's frame by the
    similarity ``X_b = s R X_a + t``, it is on the surface b sees there, not behind it
    (:func:`~gmsfm_lite.two_view.on_surface`: in front of b, inside its image, within
    ``radius_px`` of a keypoint of b whose own point has its depth, ``|log(z / z_b)| < depth_tol``).

    Args:
        pts_a: (n_a, 3) points of view a, camera a's frame.
        pts_b: (n_b, 3) points of view b, camera b's frame, at the keypoints ``xy_b`` (n_b, 2).
        b_from_a: ``(s, R (3, 3), t (3,))``.
        K_b: (3, 3) intrinsics of b; ``size_b``: (W, H).

    Returns:
        The share in [0, 1] (0 for an empty ``pts_a``).
    """
    from scipy.spatial import cKDTree

    if not len(pts_a) or not len(pts_b):
        return 0.0
    scale, R, t = b_from_a
    X = scale * pts_a @ np.asarray(R).T + np.asarray(t).reshape(1, 3)
    on = two_view.on_surface(X, K_b, size_b, cKDTree(xy_b), pts_b[:, 2], radius_px, depth_tol)
    return float(on.sum() / len(X))


def pair_overlap(pts_i: np.ndarray, pts_j: np.ndarray, xy_i: np.ndarray, xy_j: np.ndarray,
                 j_from_i: tuple[float, np.ndarray, np.ndarray], K_i: np.ndarray, K_j: np.ndarray, sizes,
                 config: "ClassicalConfig") -> float:
    """How much two views overlap: the mean over both directions of :func:`view_overlap`.

    Args:
        pts_i, pts_j: (n_i, 3), (n_j, 3) points of the two views in their camera frames,
            at the keypoints ``xy_i`` (n_i, 2), ``xy_j`` (n_j, 2).
        j_from_i: the similarity ``(s, R, t)``, ``X_j = s R X_i + t``.
        sizes: (2, 2) the views' (W, H).
    """
    scale, R, t = j_from_i
    i_from_j = (1.0 / scale, R.T, -(R.T @ np.asarray(t).reshape(3)) / scale)
    radius = config.overlap_radius * float(max(np.max(sizes), 1))
    o_ij = view_overlap(pts_i, pts_j, xy_j, j_from_i, K_j, sizes[1], radius, config.overlap_depth_tol)
    o_ji = view_overlap(pts_j, pts_i, xy_i, i_from_j, K_i, sizes[0], radius, config.overlap_depth_tol)
    return 0.5 * (o_ij + o_ji)


def _fused_j_from_i(pts_i: np.ndarray, pts_j: np.ndarray, kp_i: np.ndarray, kp_j: np.ndarray,
                    geometry: TwoViewGeometry) -> tuple[float, np.ndarray, np.ndarray]:
    """A pair's relative pose between the views' fused points: ``(s, R, t)``, ``X_j = s R X_i + t``.

    The pair's own pose (unit baseline) is put into the scales of the fused points by the
    median depth ratio over its triangulated inliers ``kp_i``, ``kp_j`` (keypoints of
    ``geometry.rows``).
    """
    s_i = float(np.median(pts_i[kp_i, 2] / geometry.z_a))  # fused depth of view i per pair-scale unit
    s_j = float(np.median(pts_j[kp_j, 2] / geometry.z_b))
    return s_j / s_i, geometry.R, s_j * np.asarray(geometry.t).reshape(3)


def emulator_pair_sum(overlap: float, angle_deg: float, model: tuple[float, float]) -> float:
    """The verified confidence sum of a MASt3R-emulator pair: ``A · overlap · exp(−1.5 (θ / θ_0)^4)``.

    The emulator keeps a covisible match with probability ``exp(−(θ / θ_0)^4)`` (θ its
    triangulation angle) and weighs it by the square root of that, hence the 1.5;
    ``model = (A, θ_0)``, fitted by ``benchmarks/confidence_scale.py``.
    """
    scale, angle0 = model
    return float(scale * overlap * math.exp(-1.5 * (angle_deg / angle0) ** 4))


def _emulator_scale_pair_sums(images, feats, matches, pairs, geometry_of, points, measured, K, angle, conf,
                              inlier_conf, config: ClassicalConfig) -> np.ndarray:
    """Put each pair with two-view geometry on the MASt3R emulator's confidence scale; returns its overlap (P,).

    SIFT's matches thin out with the viewpoint change far faster than MASt3R's, so a pair
    with two-view geometry gets the sum the MASt3R emulator's pairs of the same overlap and
    triangulation angle have (docs/gvp.md has the measurement). The overlap is the views'
    own points seen by the other view: it does not depend on how many SIFT matches survived.
    Scales ``conf`` (per pair) and ``inlier_conf`` (P,) in place.
    """
    overlap = np.zeros(len(pairs))
    seen_pts = [points[v][measured[v]] for v in range(images.n_views)]  # only triangulated points count
    seen_xy = [feats[v][0][measured[v]] for v in range(images.n_views)]
    for p, g in geometry_of.items():
        i, j = pairs[p]
        a, b, _ = matches[(i, j)]
        j_from_i = _fused_j_from_i(points[i], points[j], a[g.rows], b[g.rows], g)
        overlap[p] = pair_overlap(seen_pts[i], seen_pts[j], seen_xy[i], seen_xy[j], j_from_i, K[i], K[j],
                                  images.image_sizes[[i, j]], config)
        target = max(emulator_pair_sum(overlap[p], angle[p], config.pair_sum_model), MIN_PAIR_SUM)
        factor = target / inlier_conf[p]
        conf[(i, j)] = conf[(i, j)] * factor
        inlier_conf[p] *= factor
    return overlap


def _matched_keypoints(feats, points, kp_conf, matches, pairs, conf) -> tuple[dict, dict]:
    """The scene file's keypoint and match arrays, keeping only keypoints that take part in a match
    (the others carry nothing for the pipeline): ``({kp_offsets, kp_xy, kp_pts3d, kp_conf},
    {match_offsets, match_kp, match_conf})``."""
    used = [np.zeros(len(f[0]), bool) for f in feats]
    for (i, j) in pairs:
        used[i][matches[(i, j)][0]] = True
        used[j][matches[(i, j)][1]] = True
    new_index, offsets, kp_xy, kp_pts, kp_c = [], [0], [], [], []
    for v, (xy, _) in enumerate(feats):
        sel = np.flatnonzero(used[v])
        remap = np.full(len(xy), -1, np.int64)
        remap[sel] = offsets[-1] + np.arange(len(sel))
        new_index.append(remap)
        offsets.append(offsets[-1] + len(sel))
        kp_xy.append(xy[sel])
        kp_pts.append(points[v][sel])
        kp_c.append(kp_conf[v][sel])
    match_kp, match_conf, match_offsets = [], [], [0]
    for (i, j) in pairs:
        a, b, _ = matches[(i, j)]
        match_kp.append(np.column_stack([new_index[i][a], new_index[j][b]]))
        match_conf.append(conf[(i, j)])
        match_offsets.append(match_offsets[-1] + len(a))
    kp_arrays = {"kp_offsets": np.array(offsets, np.int64), "kp_xy": np.concatenate(kp_xy).reshape(-1, 2),
                 "kp_pts3d": np.concatenate(kp_pts).reshape(-1, 3), "kp_conf": np.concatenate(kp_c)}
    match_arrays = {"match_offsets": np.array(match_offsets, np.int64),
                    "match_kp": np.concatenate(match_kp).reshape(-1, 2) if match_kp else np.zeros((0, 2), np.int64),
                    "match_conf": np.concatenate(match_conf) if match_conf else np.zeros(0)}
    return kp_arrays, match_arrays


def run_classical(imageset: ImageSet, config: ClassicalConfig = ClassicalConfig(), *, intrinsics=None,
                  scene_path=None, progress: bool = True) -> ClassicalResult:
    """The classical front end on ``imageset``, with diagnostics (see :func:`predict_scene`)."""
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    if imageset.n_views < 2:
        raise DatasetError(f"the classical front end needs at least 2 images, got {imageset.n_views}")
    images = imageset.downscaled(config.max_side)
    K, intrinsics_source = _working_intrinsics(images, intrinsics, config)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    feats = extract_features(images, config.max_keypoints, progress)
    timings["features"] = time.perf_counter() - t0
    _warn_featureless_and_duplicates(images, feats)
    n_feat = np.array([len(f[0]) for f in feats], dtype=np.int64)

    t0 = time.perf_counter()
    spec = config.intrinsics if intrinsics is None else intrinsics
    estimating = isinstance(spec, str) and spec == "auto"
    pair_graph = config.pairs or default_pair_graph(
        images.n_views, estimating and 2 * len(focals_left_to_eq2(images, K, config)) > images.n_views)
    retrieval = parse_pair_graph(pair_graph).kind == "retrieval"
    chosen = select_pairs(pair_graph, images.n_views, vlad_descriptors(feats, seed=config.seed) if retrieval else None)
    matches = match_pairs(feats, chosen, config.ratio, config.match_budget, progress)
    timings["matching"] = time.perf_counter() - t0
    view_sources = np.full(images.n_views, intrinsics_source)
    focal_estimates: dict[str, FocalEstimate] = {}
    if estimating:
        # the pointmaps are triangulated below, after the estimate: they lie on its rays
        t0 = time.perf_counter()
        K, intrinsics_source, view_sources, focal_estimates = _estimate_intrinsics(
            images, K, intrinsics_source, feats, matches, config, progress)
        timings["focal"] = time.perf_counter() - t0

    # density weight per pair: SIFT finds more keypoints in richer texture, MASt3R seeds
    # a fixed grid; dividing by the keypoint count puts match counts on the grid's scale
    lo, hi = config.density_weight_range
    pairs = sorted(matches)
    if config.reference_keypoints is None:
        weight = {p: 1.0 for p in pairs}
    else:
        weight = {(i, j): float(np.clip(config.reference_keypoints / math.sqrt(max(n_feat[i] * n_feat[j], 1)), lo, hi))
                  for i, j in pairs}
    conf = {p: weight[p] * (1.0 + 4.0 * np.clip(1.0 - matches[p][2] / config.ratio, 0.0, 1.0)) for p in pairs}

    t0 = time.perf_counter()
    records: list[list] = [[] for _ in range(images.n_views)]
    inliers = np.zeros(len(pairs), np.int64)
    inlier_conf = np.zeros(len(pairs))
    angle = np.zeros(len(pairs))
    geometry_of: dict[int, TwoViewGeometry] = {}

    def geometry(p):
        (i, j), (a, b, _) = pairs[p], matches[pairs[p]]
        if len(a) < config.min_geometry_matches:
            return None
        return two_view_depths(feats[i][0][a], feats[j][0][b], K[i], K[j], config.ransac_px,
                               config.min_geometry_inliers, config.min_triangulation_deg, seed=config.seed + p)

    results = map_in_threads(geometry, range(len(pairs)))  # each pair seeds its own RANSAC
    for p, out in enumerate(tqdm(results, total=len(pairs), desc="two-view geometry", unit="pair",
                                 disable=not progress)):
        if out is None:
            continue
        i, j = pairs[p]
        a, b, _ = matches[(i, j)]
        records[i].append((a[out.rows], out.z_a))
        records[j].append((b[out.rows], out.z_b))
        inliers[p] = len(out.rows)
        geometry_of[p] = out
        angle[p] = float(np.median(out.angle_deg))
        inlier_conf[p] = conf[(i, j)][out.rows].sum()
    timings["geometry"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # per view: one depth per keypoint; pts (K, 3) in the camera frame, measured = from a pair
    points, measured, kp_conf_all = [], [], []
    for v, (xy, _) in enumerate(feats):
        rays = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(K[v]).T  # z = 1 on each ray
        depth, support = fuse_view_depths(len(xy), records[v], rays=rays[:, :2] if config.fuse_slopes else None)
        depth, c = _fill_depths(xy, depth, support, images.image_sizes[v])
        points.append(rays * depth[:, None])
        measured.append(support > 0)
        kp_conf_all.append(c)
    timings["fusion"] = time.perf_counter() - t0

    overlap = np.zeros(len(pairs))
    if config.pair_sum_model is not None:
        overlap = _emulator_scale_pair_sums(images, feats, matches, pairs, geometry_of, points, measured, K, angle,
                                            conf, inlier_conf, config)
    kp_arrays, match_arrays = _matched_keypoints(feats, points, kp_conf_all, matches, pairs, conf)
    image_paths = images.relative_paths(scene_path) if scene_path is not None else images.paths
    scene = Scene(
        view_names=images.names, image_sizes=images.image_sizes,
        **kp_arrays, pair_index=np.array(pairs, np.int64).reshape(-1, 2), **match_arrays,
        gt_K=images.gt_K, gt_cam_from_world=images.gt_cam_from_world, gt_points3d=images.gt_points3d,
        gt_outlier=images.gt_outlier, image_paths=image_paths, intrinsics_K=K,
        intrinsics_source=view_sources,
    )
    timings["total"] = time.perf_counter() - t_start
    return ClassicalResult(scene=scene, K=K, intrinsics_source=intrinsics_source, view_sources=view_sources,
                           pair_overlap=overlap, pair_angle_deg=angle, n_features=n_feat,
                           pair_geometry_inliers=inliers, pair_inlier_confidence=inlier_conf,
                           focal_estimates=focal_estimates, timings=timings, pair_graph=pair_graph,
                           n_chosen=len(chosen))


def predict_scene(imageset: ImageSet, config: ClassicalConfig = ClassicalConfig(), *, intrinsics=None,
                  scene_path=None, progress: bool = True) -> Scene:
    """Real images in, a MASt3R-like :class:`Scene` out (classical SIFT front end).

    Args:
        imageset: the images (:mod:`gmsfm_lite.datasets`); read at ``config.max_side``.
        config: :class:`ClassicalConfig`.
        intrinsics: what the pointmaps assume — None (``config.intrinsics``), ``"auto"``, ``"guess"``,
            ``"gt"``, a focal length in pixels of the image files, or K as (3, 3) or
            (N, 3, 3) in pixels of the files (rescaled to the working size).
        scene_path: the file the scene will be written to; ``image_paths`` are made
            relative to its folder (the scene format's rule). Without it they are
            absolute paths (which the format's "relative to the scene file" also
            resolves, as joining an absolute path keeps it).
        progress: tqdm bars for extraction, matching and geometry.

    Returns:
        The scene at the working resolution (``image_sizes``, ``kp_xy``, ``gt_K``),
        with the image set's ground truth (poses, intrinsics, points, outlier flags).
    """
    return run_classical(imageset, config, intrinsics=intrinsics, scene_path=scene_path, progress=progress).scene
