"""The teaching figures: one function per figure, each returning a matplotlib Figure.

Conventions every function here follows (and new ones should too):

* **No global state.** Figures are built with :func:`make_figure`, i.e.
  ``matplotlib.figure.Figure`` objects that pyplot does not track: nothing has to be
  closed, nothing is shown behind the caller's back, and a widget callback that
  draws a new figure on every call does not leak memory. In a notebook a returned
  Figure displays when it is a cell's last value (``%matplotlib inline``).
* **Sizes are explicit**: every function takes ``figsize`` (inches at 100 dpi), so
  stored notebook outputs and PNGs do not change with matplotlib's defaults.
* **Composable**: a function that draws one panel takes ``ax=None``; given an axes
  it draws there and returns that axes' figure, so several panels can share one
  figure (``fig, axes = make_figure((12, 5), ncols=2)``).
* **Deterministic**: where a figure subsamples (points, match lines, arrows) it
  takes ``seed``.
* **Plotting only**: computations (aligning to the ground truth, running an
  optimiser) happen in the caller; the few helpers below only reshape data for a plot
  (:func:`pair_kinds`, :func:`reprojection_residuals_in_view`).

Artists carry a ``gid`` (e.g. ``"cameras"``, ``"outlier-cameras"``, ``"matches"``)
so tests and students can find them: ``[c for c in ax.collections if c.get_gid() == "cameras"]``.

The figures live in one module per part of the paper — :mod:`.base` (shared),
:mod:`.frontend` (MASt3R's outputs), :mod:`.bundle_adjustment` (Eq. 2), :mod:`.gvp` (GVP, Eq. 3),
:mod:`.mso` (MSO, Fig. 5), :mod:`.evaluation` (AUC, metrics) — and are all importable from here.
"""

from .base import (  # noqa: F401
    COLORS,
    PAIR_KINDS,
    PAIR_KIND_COLORS,
    make_figure,
    pair_kinds,
    cameras_from_above,
    cameras_against_truth,
    convergence,
    GROUP_PALETTE,
    COMMUNITY_COLORS_3D,
    ERROR_CMAP,
    ERROR_CMAP_RANGE,
    colour_distance,
)
from .frontend import (  # noqa: F401
    match_lines,
    pair_confidence_matrix,
    pair_confidence_histogram,
    image_keypoints,
    image_grid,
    pointmap_from_above,
    pair_graphs,
)
from .bundle_adjustment import (  # noqa: F401
    reprojection_residuals_in_view,
    robust_kernel_curves,
    reprojection_arrows,
    focal_comparison,
    depth_error_histograms,
    error_against_time,
    sparsity_patterns,
)
from .gvp import (  # noqa: F401
    scene_graph,
    VERIFICATION_STAGES,
    VERIFICATION_COLORS,
    verification_stage,
    verification_lines,
    transfer_check,
    pair_weights,
    separation_scores,
    graph_groups,
    image_matches,
    stacked_views,
)
from .mso import (  # noqa: F401
    STAGE_COLORS,
    mso_trace,
    mso_stages,
    window_ratio,
    convergence_rule,
)
from .evaluation import (  # noqa: F401
    error_cdf,
    METHOD_BAR_LABELS,
    method_bars,
)
