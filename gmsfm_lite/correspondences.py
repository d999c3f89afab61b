"""The matches an optimisation uses: a selection of the scene's pairs and matches.

Global alignment and bundle adjustment minimise sums over ``(n, m) ∈ E`` and
``p ∈ M_{n,m}`` (Eq. 1 and 2). Which pairs ``E`` and which matches ``M`` depends on
the method: MASt3R-SfM uses every pair and every match; after GVP only the edges
of the verified scene graph and their verified matches remain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .scene import Scene, sum_per_pair


@dataclass(frozen=True)
class Correspondences:
    """A set of matches drawn from one scene.

    Attributes:
        kp_a, kp_b: (M,) int64 global keypoint rows (a in view ``view_a``, b in ``view_b``).
        view_a, view_b: (M,) int64 their views.
        conf: (M,) float64 match confidence ``c^p``.
        pair: (M,) int64 index of the match's pair in the scene.
    """

    kp_a: np.ndarray
    kp_b: np.ndarray
    view_a: np.ndarray
    view_b: np.ndarray
    conf: np.ndarray
    pair: np.ndarray

    @classmethod
    def from_scene(cls, scene: Scene, pair_mask: np.ndarray | None = None,
                   match_mask: np.ndarray | None = None, views=None) -> "Correspondences":
        """Matches of the scene, optionally restricted.

        Args:
            pair_mask: (P,) bool, pairs to keep (default all).
            match_mask: (M,) bool, matches to keep (default all), e.g. GVP's inliers.
            views: view indices; keep only pairs with both views among them.
        """
        keep = np.ones(scene.n_matches, bool) if match_mask is None else np.asarray(match_mask, bool).copy()
        if keep.shape != (scene.n_matches,):
            raise ConfigError(f"match_mask must have shape ({scene.n_matches},), got {keep.shape}")
        pair = scene.match_pair()
        if pair_mask is not None:
            pair_mask = np.asarray(pair_mask, bool)
            if pair_mask.shape != (scene.n_pairs,):
                raise ConfigError(f"pair_mask must have shape ({scene.n_pairs},), got {pair_mask.shape}")
            keep &= pair_mask[pair]
        if views is not None:
            inside = np.zeros(scene.n_views, bool)
            inside[np.asarray(views, dtype=np.int64)] = True
            keep &= inside[scene.pair_index[pair, 0]] & inside[scene.pair_index[pair, 1]]
        rows = np.flatnonzero(keep)
        return cls(
            kp_a=scene.match_kp[rows, 0], kp_b=scene.match_kp[rows, 1],
            view_a=scene.pair_index[pair[rows], 0], view_b=scene.pair_index[pair[rows], 1],
            conf=scene.match_conf[rows], pair=pair[rows],
        )

    def __len__(self) -> int:
        return len(self.kp_a)

    def select(self, rows) -> "Correspondences":
        """A subset by match rows or a boolean mask."""
        return Correspondences(*(getattr(self, f)[rows] for f in ("kp_a", "kp_b", "view_a", "view_b", "conf", "pair")))

    def _inside(self, views) -> np.ndarray:
        """A bool per view index up to the largest of the matches: True for ``views``."""
        inside = np.zeros(max(self.view_a.max(initial=-1), self.view_b.max(initial=-1)) + 1, bool)
        views = np.asarray(views, dtype=np.int64)
        inside[views[views < len(inside)]] = True
        return inside

    def within(self, views) -> np.ndarray:
        """(M,) bool: both views of the match are in ``views``."""
        inside = self._inside(views)
        return inside[self.view_a] & inside[self.view_b]

    def touching(self, views) -> np.ndarray:
        """(M,) bool: at least one view of the match is in ``views``."""
        inside = self._inside(views)
        return inside[self.view_a] | inside[self.view_b]

    def pair_weights(self, n_pairs: int) -> np.ndarray:
        """(P,) summed confidence per scene pair (0 for pairs without matches here)."""
        return sum_per_pair(self.pair, self.conf, n_pairs)

    def views(self) -> np.ndarray:
        """Sorted views that appear in at least one match."""
        return np.unique(np.concatenate([self.view_a, self.view_b]))
