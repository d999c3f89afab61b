"""The seeded claims of the notebooks' *Try this* items, re-run on several seeds and torch thread counts (not a test).

    python benchmarks/claims.py                          # scene seeds 0-4, torch threads 1 and 2
    python benchmarks/claims.py --seeds 5 --threads 1 2  # the same, said out loud
    python benchmarks/claims.py --only 05_5 06_3         # some claims only
    python benchmarks/claims.py --determinism            # the demo's runs twice per thread count, bit for bit

Each claim is one check of ``tests/test_exercises.py`` (the item's number, e.g. ``05_5``), made through
the same library calls. A claim's *margin* is how far it holds, in its own unit: for ``a < b`` it is
``b - a``, for ``a > 3 b`` it is ``a / b - 3`` (so 0 is the edge and a negative margin fails). Checks
that are counts or sets (``n_pruned_views == 3``) are *exact*: they hold or they do not.

The notebook's seed is seed 0 (every notebook's scene is its preset at seed 0; notebook 06's suite is
seed 0, and its item 3 adds 1 and 2): seed ``s`` replaces it by ``s`` (06's item 3 by ``s, s + 1, s + 2``).
Notebook 01's panel has its own seed knob; item 5, a sweep of five such seeds, starts at ``s``.
Notebook 07's items are not seeded (real images, RANSAC seeded per pair): they are not here.

Verdicts, over every seed and thread count run:

* ``holds with margin``: the margin is positive on every run;
* ``tie within noise``: positive at the notebook's seed, but zero or negative on another run — the
  difference is inside its spread and may be taught only as a tie;
* ``fails``: zero or negative at the notebook's seed on some thread count.

The thread counts run in this process one after the other (``torch.set_num_threads``), each computing
every result itself. The full run takes over an hour on a loaded 2-core machine; progress (every margin)
goes to stderr. The ties' bounds are the tests' own (``TIE_05_3``, ``TIE_05_5``, ``TIE_06_3`` in ``tests/test_exercises.py``).

``--determinism`` runs what ``gmsfm-lite demo`` runs (MASt3R-SfM on orbit-clean, G-MASt3R-SfM on
orbit-outliers; not MASt3R-SfM on orbit-outliers, a failed reconstruction) and the noise-free orbit's
GA + BA (``tests/test_bundle_adjustment.py``), each in a fresh process, twice per thread count, and says which arrays are bit-identical between the
two runs and how far the figures move between thread counts (``docs/determinism.md``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import sys
import time
from dataclasses import dataclass
from typing import Callable

os.environ.setdefault("MPLBACKEND", "Agg")  # the panels draw figures nobody looks at here

import numpy as np
import torch

import gmsfm_lite as gm
from gmsfm_lite import ablation, widgets as gw
from gmsfm_lite.geometry import camera_centers
from gmsfm_lite.gvp import GVPConfig, gvp, random_groups
from gmsfm_lite.metrics import align_to_ground_truth, transform_cameras
from gmsfm_lite.mso import MSOConfig, plan_stages
from gmsfm_lite.synthetic import synthesize

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from test_exercises import TIE_05_3, TIE_05_5, TIE_06_3  # noqa: E402  the bounds the tests assert, not copies

_memo: dict = {}


def memo(key, compute: Callable):
    """``compute()`` once per key and torch thread count (each thread count computes everything itself)."""
    key = (torch.get_num_threads(), key)
    if key not in _memo:
        _memo[key] = compute()
    return _memo[key]


def knobs(kw: dict) -> tuple:
    return tuple(sorted(kw.items()))


# ----------------------------------------------------------------------------- the notebooks' set-ups


def scene(name: str, seed: int):
    """``synthesize(preset(name), seed)``: the scene and its truth (seed 0 is the saved scene)."""
    return memo(("scene", name, seed), lambda: synthesize(gm.preset(name), seed=seed))


def panel01(seed: int, **kw):
    return memo(("01", seed, knobs(kw)), lambda: gw.failure_modes_panel(seed=seed, **kw))


def panel02(seed: int, name: str = "orbit-clean", **kw):
    s = scene(name, seed)[0]
    corr = memo(("corr", name, seed), lambda: gm.Correspondences.from_scene(s))
    return memo(("02", name, seed, knobs(kw)), lambda: gw.global_alignment_panel(s, corr=corr, **kw))


def ident02(seed: int, lr: float, number: str) -> float:
    """Notebook 02 item 1: one number of the identity start's 500 iterations at rate ``lr``."""
    return panel02(seed, iterations=500, init="identity", lr=lr)[number]


def ga03(seed: int, init: str = "spanning-tree"):
    s = scene("orbit-clean", seed)[0]
    corr = memo(("corr", "orbit-clean", seed), lambda: gm.Correspondences.from_scene(s))
    return s, corr, memo(("ga03", seed, init), lambda: gm.global_alignment(s, corr, gm.AlignmentConfig(init=init)))


def panel03(seed: int, init: str = "spanning-tree", **kw):
    s, corr, ga = ga03(seed, init)
    return memo(("03", seed, init, knobs(kw)), lambda: gw.bundle_adjustment_panel(s, ga, corr=corr, **kw))


def panel04(seed: int, name: str = "orbit-outliers", /, **kw):  # kw may hold the panel's own seed
    s = scene(name, seed)[0]
    verification = memo(("gvp", name, seed), lambda: gvp(s)).verification
    return memo(("04", name, seed, knobs(kw)), lambda: gw.gvp_panel(s, verification, **kw))


def mso_start(name: str, seed: int, **preset_kw):
    """Notebook 05 §1: GVP, GA on the kept views and verified matches, the kept communities' aligned views."""

    def compute():
        s, truth = synthesize(gm.preset(name, **preset_kw), seed=seed)
        result = gvp(s)
        corr = result.correspondences(s)
        ga = gm.global_alignment(s, corr)
        return s, result, corr, ga, [[v for v in c if ga.aligned[v]] for c in result.kept_communities()]

    return memo(("mso_start", name, seed, knobs(preset_kw)), compute)


def mso05(seed: int, groups=None, compare: bool = False, **kw):
    s, result, corr, ga, communities = mso_start("orbit-outliers", seed)
    chosen = communities if groups is None else [list(g) for g in groups]
    return memo(("05", seed, groups, compare, knobs(kw)),
                lambda: gw.mso_panel(s, corr, ga, chosen, result.graph, compare=compare, **kw))


CONFIG06 = gm.PipelineConfig(mso=MSOConfig(record_global_error=False))


def runs06(seed: int):
    """Notebook 06 §1 on orbit-small-outliers at ``seed``: both methods and the pair errors of both protocols."""

    def compute():
        s = scene("orbit-small-outliers", seed)[0]
        runs = {m: gm.run(s, m, CONFIG06) for m in ("mast3r-sfm", "g-mast3r-sfm")}
        return runs, gm.metrics.protocol_errors({m: r.reconstruction for m, r in runs.items()}, s)

    return memo(("06", seed), compute)


def ablation06(seed: int):
    """Notebook 06 §2's view-selection pair (Ours, Random, with GVP) on orbit-small-outliers at ``seed``.

    Run here rather than handed section 1's run (``done=``): GVP and GA are deterministic, so the numbers
    are the same, and a claim that needs only this pair does not wait for MASt3R-SfM.
    """
    return memo(("06abl", seed), lambda: ablation.run_scene(
        "orbit-small-outliers", seed, CONFIG06, methods=("g-mast3r-sfm", "g-mast3r-sfm-random")))


# ----------------------------------------------------------------------------- the claims


@dataclass(frozen=True)
class Claim:
    item: str          # notebook_item, as in the test's name
    text: str          # the inequality, as the test asserts it
    unit: str          # the margin's unit ("exact": a count or a set, holds or not)
    margin: Callable   # seed -> margin (float) or bool for exact checks
    strict: bool = True  # False for "no lower" claims (a >= b): a margin of 0 holds


def ratio(a: float, b: float, factor: float) -> float:
    """Margin of ``a > factor * b``: ``a / b - factor``."""
    return a / b - factor


CLAIMS = [
    # notebook 01: the failure-modes panel (its own seed knob)
    Claim("01_1", "no hallucination: sky views placed 2 -> 0, no hallucinated pairs", "exact",
          lambda s: panel01(s)["sky_views_placed"] == 2 and panel01(s, hallucination=False)["sky_views_placed"] == 0
          and panel01(s, hallucination=False)["hallucinated_fraction"] == 0
          and panel01(s, hallucination=False)["no_overlap_above"] == 0),
    Claim("01_1", "no hallucination: scene views' start RRE moves < 0.2°", "°",
          lambda s: 0.2 - abs(panel01(s, hallucination=False)["rre_start_scene_views"]
                              - panel01(s)["rre_start_scene_views"])),
    Claim("01_2", "4 sky views: all 6 sky-sky pairs above the threshold", "exact",
          lambda s: panel01(s, n_outlier_views=4)["outlier_pairs_above"] >= 6),
    Claim("01_2", "4 sky views: scene views' start RRE < 2°", "°",
          lambda s: 2 - panel01(s, n_outlier_views=4)["rre_start_scene_views"]),
    Claim("01_2", "4 sky views: sky pairs' start RRE > 10°", "°",
          lambda s: panel01(s, n_outlier_views=4)["rre_start_sky_pairs"] - 10),
    Claim("01_3", "depth noise 0.05 > pixel noise 3 px (scene views' start RRE)", "°",
          lambda s: panel01(s, depth_noise=0.05)["rre_start_scene_views"]
          - panel01(s, pixel_noise=3.0)["rre_start_scene_views"]),
    Claim("01_3", "pixel noise 3 px > default (scene views' start RRE)", "°",
          lambda s: panel01(s, pixel_noise=3.0)["rre_start_scene_views"] - panel01(s)["rre_start_scene_views"]),
    Claim("01_3", "sky pairs' start RRE > 30° under either noise", "°",
          lambda s: min(panel01(s, pixel_noise=3.0)["rre_start_sky_pairs"],
                        panel01(s, depth_noise=0.05)["rre_start_sky_pairs"]) - 30),
    Claim("01_4", "keypoints 100/300/500: the same number of pairs above the scaled threshold", "exact",
          lambda s: len({panel01(s, keypoints_per_view=k)["pairs_above"] for k in (100, 300, 500)}) == 1),
    Claim("01_5", "five seeds from s: scene views' start RRE < 1.5°", "°",
          lambda s: 1.5 - max(panel01(t)["rre_start_scene_views"] for t in range(s, s + 5))),
    Claim("01_5", "five seeds from s: ptp(sky pairs) > 20° > ptp(scene views)", "°",
          lambda s: min(np.ptp([panel01(t)["rre_start_sky_pairs"] for t in range(s, s + 5)]) - 20,
                        20 - np.ptp([panel01(t)["rre_start_scene_views"] for t in range(s, s + 5)]))),
    # notebook 02: GA on orbit-clean
    Claim("02_1", "identity start, lr 0.02/0.07/0.2: RRE > 20°", "°",
          lambda s: min(panel02(s, iterations=500, init="identity", lr=lr)["rre_mean"] for lr in (0.02, 0.07, 0.2))
          - 20),
    Claim("02_1", "identity start: RRE falls with the rate, 0.02 > 0.07 > 0.2 (smaller step)", "°",
          lambda s: min(ident02(s, 0.02, "rre_mean") - ident02(s, 0.07, "rre_mean"),
                        ident02(s, 0.07, "rre_mean") - ident02(s, 0.2, "rre_mean"))),
    Claim("02_1", "identity start, lr 0.02/0.07/0.2: RTE > 20°", "°",
          lambda s: min(ident02(s, lr, "rte_mean") for lr in (0.02, 0.07, 0.2)) - 20),
    Claim("02_1", "identity start: RTE highest at lr 0.2", "°",
          lambda s: ident02(s, 0.2, "rte_mean") - max(ident02(s, lr, "rte_mean") for lr in (0.02, 0.07))),
    Claim("02_1", "identity start: AUC@5 lowest at lr 0.2", "AUC",
          lambda s: min(ident02(s, lr, "auc5") for lr in (0.02, 0.07)) - ident02(s, 0.2, "auc5")),
    Claim("02_2", "500 iterations: RRE / start RRE in (0.5, 0.8), nearer edge", "ratio",
          lambda s: min(panel02(s, iterations=500)["rre_mean"] / panel02(s, iterations=0)["rre_mean"] - 0.5,
                        0.8 - panel02(s, iterations=500)["rre_mean"] / panel02(s, iterations=0)["rre_mean"])),
    Claim("02_2", "500 iterations raise the RTE", "°",
          lambda s: panel02(s, iterations=500)["rte_mean"] - panel02(s, iterations=0)["rte_mean"]),
    Claim("02_2", "100 iterations: lr 0.1 worse than 0.01 in RRE", "°",
          lambda s: panel02(s, iterations=100, lr=0.1)["rre_mean"] - panel02(s, iterations=100, lr=0.01)["rre_mean"]),
    Claim("02_2", "100 iterations: lr 0.1 worse than 0.01 in RTE", "°",
          lambda s: panel02(s, iterations=100, lr=0.1)["rte_mean"] - panel02(s, iterations=100, lr=0.01)["rte_mean"]),
    Claim("02_3", "50 iterations: loss <= 1.02 x the 500-iteration loss", "ratio",
          lambda s: 1.02 - panel02(s, iterations=50)["final_loss"] / panel02(s, iterations=500)["final_loss"]),
    Claim("02_3", "50 iterations: share of the RRE gain > 0.8", "share",
          lambda s: (panel02(s, iterations=0)["rre_mean"] - panel02(s, iterations=50)["rre_mean"])
          / (panel02(s, iterations=0)["rre_mean"] - panel02(s, iterations=500)["rre_mean"]) - 0.8),
    Claim("02_4", "orbit-outliers: final loss > 3 x orbit-clean's", "ratio",
          lambda s: ratio(panel02(s, "orbit-outliers")["final_loss"], panel02(s)["final_loss"], 3)),
    Claim("02_4", "orbit-outliers: RRE > 10°", "°", lambda s: panel02(s, "orbit-outliers")["rre_mean"] - 10),
    Claim("02_4", "orbit-outliers: the three cameras furthest off are the sky views", "exact",
          lambda s: furthest_are_the_sky_views(s)),
    # notebook 03: BA on orbit-clean from its GA
    Claim("03_1", "first 100 steps: share of the e_rep gain > 0.9", "share", lambda s: share03(s, "e_rep_final") - 0.9),
    Claim("03_1", "first 100 steps: share of the RRE gain < 0.8", "share", lambda s: 0.8 - share03(s, "rre_ba")),
    Claim("03_1", "first 100 steps: share of the focal gain in (0.3, 0.7), nearer edge", "share",
          lambda s: min(share03(s, "focal_error_ba") - 0.3, 0.7 - share03(s, "focal_error_ba"))),
    Claim("03_2", "lr 0.01 ends within 10 % of lr 0.005's RRE", "ratio",
          lambda s: 0.1 - abs(panel03(s, iterations=500, lr=0.01)["rre_ba"] / panel03(s, iterations=500)["rre_ba"] - 1)),
    Claim("03_2", "lr 0.03: RRE > 1.5 x lr 0.005's", "ratio",
          lambda s: ratio(panel03(s, iterations=500, lr=0.03)["rre_ba"], panel03(s, iterations=500)["rre_ba"], 1.5)),
    Claim("03_2", "lr 0.03: focal error > 3 x lr 0.005's", "ratio",
          lambda s: ratio(panel03(s, iterations=500, lr=0.03)["focal_error_ba"],
                          panel03(s, iterations=500)["focal_error_ba"], 3)),
    Claim("03_3", "shared focal: per-view focal error > 3 x the shared one's", "ratio",
          lambda s: ratio(panel03(s, iterations=500)["focal_error_ba"],
                          panel03(s, iterations=500, shared_focal=True)["focal_error_ba"], 3)),
    Claim("03_3", "shared focal: AUC@5 no lower (shared - per view)", "AUC",
          lambda s: panel03(s, iterations=500, shared_focal=True)["auc5_ba"] - panel03(s, iterations=500)["auc5_ba"],
          strict=False),
    Claim("03_4", "wrong matches after BA > max(0.9 x before, 30 px)", "px", lambda s: wrong_and_true03(s)[0]),
    Claim("03_4", "true matches after BA < 0.5 x before", "ratio", lambda s: wrong_and_true03(s)[1]),
    Claim("03_5", "identity start then BA: RRE > 20°", "°",
          lambda s: panel03(s, init="identity", iterations=500)["rre_ba"] - 20),
    Claim("03_6", "LM steps < 100 <= Adam steps", "exact",
          lambda s: panel03(s, iterations=500, solver="lm")["steps"] < 100 <= panel03(s, iterations=500)["steps"]),
    Claim("03_6", "LM ends below Adam-500 in e_rep (Adam / LM)", "ratio",
          lambda s: ratio(panel03(s, iterations=500)["e_rep_final"],
                          panel03(s, iterations=500, solver="lm")["e_rep_final"], 1)),
    Claim("03_6", "LM at most half Adam-500's RRE (Adam / LM)", "ratio",
          lambda s: ratio(panel03(s, iterations=500)["rre_ba"], panel03(s, iterations=500, solver="lm")["rre_ba"], 2)),
    Claim("03_6", "LM at most half Adam-500's focal error (Adam / LM)", "ratio",
          lambda s: ratio(panel03(s, iterations=500)["focal_error_ba"],
                          panel03(s, iterations=500, solver="lm")["focal_error_ba"], 2)),
    # notebook 04: the graph half of GVP on orbit-outliers
    Claim("04_1", "threshold 300/1000: exactly the 3 sky views; 2000/3000: recall 1, precision < 1; "
          "3000: one community spared", "exact", lambda s: thresholds04(s)),
    Claim("04_2", "resolution 0.3 < 1.0 < 2.5: fewer/more communities, the same 3 views pruned", "exact",
          lambda s: resolution04(s)),
    Claim("04_2", "resolution 2.5: best scene score rises, stays < 1.5 (nearer edge)", "score",
          lambda s: min(panel04(s, louvain_resolution=2.5)["max_scene_score"]
                        - panel04(s, louvain_resolution=1.0)["max_scene_score"],
                        1.5 - panel04(s, louvain_resolution=2.5)["max_scene_score"])),
    Claim("04_3", "spring_k 0.1/0.8/2.0: min sky score > 1.5 > max scene score (nearer edge)", "score",
          lambda s: min(min(panel04(s, spring_k=k)["min_planted_score"] - 1.5,
                            1.5 - panel04(s, spring_k=k)["max_scene_score"]) for k in (0.1, 0.8, 2.0))),
    Claim("04_3", "spring_k 0.1/0.8/2.0: the diagonal reading prunes nothing", "exact",
          lambda s: all(panel04(s, spring_k=k, score_scale="diagonal")["n_pruned_views"] == 0
                        for k in (0.1, 0.8, 2.0))),
    Claim("04_4", "diagonal scores: a window (sky min / scene max)", "ratio",
          lambda s: ratio(panel04(s, score_scale="diagonal")["min_planted_score"],
                          panel04(s, score_scale="diagonal")["max_scene_score"], 1)),
    Claim("04_4", "the window's middle prunes exactly courtyard-outliers' 3 sky views", "exact",
          lambda s: window_carries_over04(s)),
    Claim("04_5", "Louvain seeds 0-9: min sky score > 3 x max scene score", "ratio",
          lambda s: ratio(min(panel04(s, seed=t)["min_planted_score"] for t in range(10)),
                          max(panel04(s, seed=t)["max_scene_score"] for t in range(10)), 3)),
    Claim("04_6", "no transfer check: hallucinated inlier share > 1.3 x with it", "ratio",
          lambda s: transfer04(s)[0]),
    Claim("04_6", "either way: no empty pair an edge, exactly the sky views pruned", "exact",
          lambda s: transfer04(s)[1]),
    # notebook 05: MSO on orbit-outliers
    Claim("05_1", "delta 0.001 < 0.01 < 0.05 in cycles; Neighbor gets the most iterations", "exact",
          lambda s: delta05(s)),
    Claim("05_1", "strict delta ends above the other two (e_rep)", "px",
          lambda s: mso05(s, delta=0.001)["mso_final"] - max(mso05(s)["mso_final"], mso05(s, delta=0.05)["mso_final"])),
    Claim("05_2", "k=2,l=4 runs > 3 x k=10,l=20 runs, and more cycles", "exact",
          lambda s: mso05(s, k=2, l=4)["n_runs"] > 3 * mso05(s, k=10, l=20)["n_runs"]
          and mso05(s, k=2, l=4)["n_cycles"] > mso05(s, k=10, l=20)["n_cycles"]),
    Claim("05_2", "the patient rule ends higher (e_rep)", "px",
          lambda s: mso05(s, k=10, l=20)["mso_final"] - mso05(s, k=2, l=4)["mso_final"]),
    Claim("05_3", "i_max 100 -> 300: the gap to single-stage shrinks by more than TIE_05_3", "px",
          lambda s: gaps05(s)[0] - gaps05(s)[1] - TIE_05_3),
    Claim("05_3", "i_max 300 -> 500: the gap level, |difference| < TIE_05_3", "px",
          lambda s: TIE_05_3 - abs(gaps05(s)[1] - gaps05(s)[2])),
    Claim("05_3", "i_max 500: the gap stays open", "px", lambda s: gaps05(s)[2]),
    Claim("05_3", "i_max 100/300/500: more cycles; no Neighbor stage at 100", "exact",
          lambda s: mso05(s, i_max=100, compare=True)["n_cycles"] < mso05(s, i_max=300, compare=True)["n_cycles"]
          < mso05(s, i_max=500, compare=True)["n_cycles"]
          and mso05(s, i_max=100, compare=True)["neighbor_iterations"] == 0),
    Claim("05_4", "pixel noise 2: MSO ends above single-stage in e_rep", "px",
          lambda s: noisy05(s)["mso_final"] - noisy05(s)["single_final"]),
    Claim("05_4", "pixel noise 2: MSO ends below single-stage in RRE", "°",
          lambda s: noisy05(s)["rre_single"] - noisy05(s)["rre_mso"]),
    Claim("05_5", "Random groups and the communities level: |e_rep difference| < TIE_05_5", "px",
          lambda s: TIE_05_5 - abs(random05(s)["mso_final"] - mso05(s)["mso_final"])),
    Claim("05_5", "TIE_05_5 < what the strict delta costs", "px",
          lambda s: mso05(s, delta=0.001)["mso_final"] - mso05(s)["mso_final"] - TIE_05_5),
    Claim("05_6", "no cap: every Neighbor run holds every cross-group match; with it, one does not", "exact",
          lambda s: no_cap05(s)),
    # notebook 06: the pipeline and the ablation on orbit-small-outliers
    Claim("06_1", "MASt3R-SfM: AUC@1 = 0 and AUC@30 > 10 x AUC@5 > 0", "exact", lambda s: auc06(s)[0]),
    Claim("06_1", "G-MASt3R-SfM: AUC@1 < AUC@30 <= the ceiling", "exact", lambda s: auc06(s)[1]),
    Claim("06_2", "the staircase overstates: gap(1) > 3 x gap(5) > 0", "ratio",
          lambda s: ratio(staircase_gap06(s, 1), staircase_gap06(s, 5), 3)),
    Claim("06_3", "seed s: Ours lower RRE than Random (with GVP)", "°", lambda s: orders06(s, 1)[0]),
    Claim("06_3", "seed s: RTE level, |Ours - Random| < TIE_06_3", "°", lambda s: TIE_06_3 - abs(orders06(s, 1)[1])),
    Claim("06_3", "seeds s, s+1: Ours lower RRE than Random (with GVP)", "°", lambda s: orders06(s, 2)[0]),
    Claim("06_3", "seeds s, s+1: RTE level, |Ours - Random| < TIE_06_3", "°", lambda s: TIE_06_3 - abs(orders06(s, 2)[1])),
    Claim("06_3", "seeds s..s+2: Ours lower RRE than Random (with GVP)", "°", lambda s: orders06(s, 3)[0]),
    Claim("06_3", "seeds s..s+2: RTE level, |Ours - Random| < TIE_06_3", "°",
          lambda s: TIE_06_3 - abs(orders06(s, 3)[1])),
    Claim("06_4", "courtyard-outliers: without GVP RRE > 10°", "°", lambda s: courtyard06(s)[0]["rre_mean"] - 10),
    Claim("06_4", "courtyard-outliers: GVP lowers RRE > 10 x", "ratio",
          lambda s: ratio(courtyard06(s)[0]["rre_mean"], courtyard06(s)[1]["rre_mean"], 10)),
    Claim("06_4", "courtyard-outliers: GVP lowers RTE > 10 x", "ratio",
          lambda s: ratio(courtyard06(s)[0]["rte_mean"], courtyard06(s)[1]["rte_mean"], 10)),
    Claim("06_5", "MASt3R-SfM SfM rate 100, AUC@5 < 5; ours < 100 = scene views' rate", "exact",
          lambda s: protocols06(s)),
    Claim("06_5", "ours: scene-views AUC@5 above the paper protocol's", "AUC",
          lambda s: runs06(s)[0]["g-mast3r-sfm"].metrics["scene_views"]["auc5"]
          - runs06(s)[0]["g-mast3r-sfm"].metrics["paper"]["auc5"]),
]


# ----------------------------------------------------------------------------- the claims' longer checks


def furthest_are_the_sky_views(seed: int) -> bool:
    s = scene("orbit-outliers", seed)[0]
    corr = memo(("corr", "orbit-outliers", seed), lambda: gm.Correspondences.from_scene(s))
    ga = gm.global_alignment(s, corr, gm.AlignmentConfig(iterations=100))  # what the panel ran
    sc, R, t = align_to_ground_truth(ga.cam_from_world, s.gt_cam_from_world, ga.aligned & ~s.gt_outlier)
    off = np.linalg.norm(camera_centers(transform_cameras(ga.cam_from_world, sc, R, t))
                         - camera_centers(s.gt_cam_from_world), axis=1)
    return set(np.argsort(-off)[:3]) == set(np.flatnonzero(s.gt_outlier))


def share03(seed: int, key: str) -> float:
    start, hundred, full = panel03(seed, iterations=0), panel03(seed, iterations=100), panel03(seed, iterations=500)
    return (start[key] - hundred[key]) / (start[key] - full[key])


def wrong_and_true03(seed: int) -> tuple[float, float]:
    def compute():
        s, truth = scene("orbit-clean", seed)
        _, corr, ga = ga03(seed)
        _, after = gm.bundle_adjust(s, corr, ga)
        cam, K, depth = gm.start_from_alignment(s, ga)
        before = gm.BundleAdjuster(s, corr, cam, K, depth, np.flatnonzero(ga.aligned))
        wrong, true = np.flatnonzero(~truth.match_is_true), np.flatnonzero(truth.match_is_true)
        return (after.mean_error(wrong) - max(0.9 * before.mean_error(wrong), 30),
                0.5 - after.mean_error(true) / before.mean_error(true))

    return memo(("03_4", seed), compute)


def thresholds04(seed: int) -> bool:
    exact = all(panel04(seed, conf_threshold=t)["precision"] == panel04(seed, conf_threshold=t)["recall"] == 1.0
                and panel04(seed, conf_threshold=t)["n_pruned_views"] == 3 for t in (300, 1000))
    broken = all(panel04(seed, conf_threshold=t)["recall"] == 1.0 and panel04(seed, conf_threshold=t)["precision"] < 1
                 for t in (2000, 3000))
    return exact and broken and panel04(seed, conf_threshold=3000)["n_spared_communities"] == 1


def resolution04(seed: int) -> bool:
    low, paper, high = (panel04(seed, louvain_resolution=r) for r in (0.3, 1.0, 2.5))
    return (low["n_communities"] < paper["n_communities"] < high["n_communities"]
            and all(r["precision"] == r["recall"] == 1.0 and r["n_pruned_views"] == 3 for r in (low, high)))


def window_carries_over04(seed: int) -> bool:
    orbit = panel04(seed, score_scale="diagonal")
    middle = float(np.sqrt(orbit["max_scene_score"] * orbit["min_planted_score"]))
    r = panel04(seed, "courtyard-outliers", score_scale="diagonal", separation_threshold=middle)
    return r["precision"] == r["recall"] == 1.0 and r["n_pruned_views"] == 3


def transfer04(seed: int) -> tuple[float, bool]:
    from gmsfm_lite import figures as gf

    def compute():
        s, truth = scene("orbit-outliers", seed)
        kinds = gf.pair_kinds(s, truth.match_is_true)
        shares_nothing = (kinds == "no overlap") | (kinds == "outlier-scene")
        runs = [memo(("gvp", "orbit-outliers", seed), lambda: gvp(s)), gvp(s, GVPConfig(transfer_threshold=None))]
        with_check, without = (r.verification.inlier[truth.match_is_hallucinated].mean() for r in runs)
        graph = all(not r.edge_pairs[shares_nothing].any()
                    and set(np.flatnonzero(r.pruned)) == set(np.flatnonzero(s.gt_outlier)) for r in runs)
        return ratio(without, with_check, 1.3), graph

    return memo(("04_6", seed), compute)


def delta05(seed: int) -> bool:
    strict, paper, loose = (mso05(seed, delta=d) for d in (0.001, 0.01, 0.05))
    return (strict["n_cycles"] < paper["n_cycles"] < loose["n_cycles"]
            and all(r["neighbor_iterations"] > max(r["local_iterations"], r["global_iterations"])
                    for r in (strict, paper, loose)))


def gaps05(seed: int) -> list[float]:
    return [mso05(seed, i_max=i, compare=True)["mso_final"] - mso05(seed, i_max=i, compare=True)["single_final"]
            for i in (100, 300, 500)]


def noisy05(seed: int):
    s, result, corr, ga, groups = mso_start("orbit-outliers", seed, pixel_noise=2.0)
    return memo(("05_4", seed), lambda: gw.mso_panel(s, corr, ga, groups, result.graph, i_max=500))


def random05(seed: int):
    s, result, corr, ga, communities = mso_start("orbit-outliers", seed)
    views = np.array(sorted(v for g in communities for v in g))
    groups = random_groups([len(g) for g in communities], views, s.pair_index, corr.pair_weights(s.n_pairs), seed=0)
    return mso05(seed, groups=tuple(map(tuple, groups)))


def no_cap05(seed: int) -> bool:
    s, result, corr, ga, groups = mso_start("orbit-outliers", seed)
    views = np.flatnonzero(ga.aligned)
    adjuster = gm.BundleAdjuster(s, corr, *gm.start_from_alignment(s, ga), views)
    group_of = np.full(s.n_views, -1)
    for g, members in enumerate(groups):
        group_of[members] = g
    cross = group_of[adjuster.corr.view_a] != group_of[adjuster.corr.view_b]

    def held(config):
        return [cross[sub.rows(adjuster)].sum() for sub in plan_stages(groups, result.graph, ga.anchor, len(views),
                                                                       config)["neighbor"]]

    every = all(h == cross.sum() for h in held(MSOConfig(neighbor_fraction=1.0)))
    return every and min(held(MSOConfig())) < cross.sum()


def auc06(seed: int) -> tuple[bool, bool]:
    errors = runs06(seed)[1]
    auc = {d: gw.auc_panel(errors, threshold=d) for d in (1, 5, 30)}
    base = auc[1]["auc mast3r-sfm"] == 0 and auc[30]["auc mast3r-sfm"] > 10 * auc[5]["auc mast3r-sfm"] > 0
    ceiling = 100 * np.isfinite(errors["paper"]["g-mast3r-sfm"]).mean()
    return base, auc[1]["auc g-mast3r-sfm"] < auc[30]["auc g-mast3r-sfm"] <= ceiling


def staircase_gap06(seed: int, delta: int) -> float:
    e = runs06(seed)[1]["paper"]["g-mast3r-sfm"]
    stair = 100 * np.mean([(e < k).mean() for k in range(1, delta + 1)])
    exact = 100 * np.mean([(e < x).mean() for x in np.linspace(0, delta, 4001)])
    return stair - exact


def orders06(seed: int, n: int) -> tuple[float, float]:
    """(Random's RRE - Ours', Ours' RTE - Random's) over the suite of seeds seed .. seed + n - 1 (paper protocol)."""
    t = ablation.summarise([ablation06(u) for u in range(seed, seed + n)])["paper_protocol"]
    ours, rand = t["g-mast3r-sfm"], t["g-mast3r-sfm-random"]
    return rand["rre_mean"] - ours["rre_mean"], ours["rte_mean"] - rand["rte_mean"]


def courtyard06(seed: int):
    r = memo(("06_4", seed), lambda: ablation.run_scene("courtyard-outliers", seed, CONFIG06,
                                                         methods=("mast3r-sfm+mso", "g-mast3r-sfm")))
    return r.metrics["mast3r-sfm+mso"]["paper"], r.metrics["g-mast3r-sfm"]["paper"]


def protocols06(seed: int) -> bool:
    base, ours = (runs06(seed)[0][m].metrics for m in ("mast3r-sfm", "g-mast3r-sfm"))
    return (base["paper"]["sfm_rate"] == 100 and base["paper"]["auc5"] < 5
            and ours["paper"]["sfm_rate"] < 100 == ours["scene_views"]["sfm_rate"])


# ----------------------------------------------------------------------------- determinism

DEMO = (("orbit-clean", "mast3r-sfm"), ("orbit-outliers", "g-mast3r-sfm"))  # MASt3R-SfM on the outliers
# scene, the demo's slowest run and a failed reconstruction whatever the digits, is left out


def one_run(threads: int, path: str) -> None:
    """The demo's runs and the noise-free GA + BA on ``threads`` torch threads; arrays and figures into ``path``."""
    from gmsfm_lite.metrics import pose_metrics

    torch.set_num_threads(threads)
    out = {}
    for name, method in DEMO:
        r = gm.run(gm.load_saved_scene(name), method)
        key = f"{name} {method}"
        out[f"{key}|cam_from_world"] = r.reconstruction.cam_from_world
        out[f"{key}|K"] = r.reconstruction.K
        out[f"{key}|points3d"] = r.reconstruction.points3d
        out[f"{key}|ga_loss"] = np.asarray(r.history["ga_loss"])
        for protocol in ("paper", "scene_views"):
            m = r.metrics[protocol]
            out[f"{key} ({protocol})|figures"] = np.array([m["rre_mean"], m["rte_mean"], m["auc5"],
                                                           r.history["ba_final_error"]])
    s = gm.make_scene("orbit-noisefree", seed=0)
    corr = gm.Correspondences.from_scene(s)
    result, _ = gm.bundle_adjust(s, corr, gm.global_alignment(s, corr))
    m = pose_metrics(result.cam_from_world, s.gt_cam_from_world, np.ones(s.n_views, bool))
    out["orbit-noisefree GA+BA|cam_from_world"] = result.cam_from_world
    out["orbit-noisefree GA+BA|figures"] = np.array([m.rre_mean, m.rte_mean, m.auc5, result.final_error])
    np.savez(path, **out)


def determinism(thread_counts: list[int]) -> None:
    runs: dict[tuple[int, int], dict] = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        for threads in thread_counts:
            for repeat in (0, 1):
                path = os.path.join(folder, f"t{threads}r{repeat}.npz")
                subprocess.run([sys.executable, __file__, "--one-run", str(threads), path], check=True)
                with np.load(path) as f:
                    runs[threads, repeat] = {k: f[k] for k in f.files}
                print(f"[{time.perf_counter() - t0:7.1f} s] threads {threads}, run {repeat + 1} done",
                      file=sys.stderr, flush=True)
    print(f"torch threads {' and '.join(map(str, thread_counts))}, each run twice in a fresh process; "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("| arrays | " + " | ".join(f"{t} threads: run 1 = run 2" for t in thread_counts)
          + f" | {thread_counts[0]} against {thread_counts[-1]} threads: largest difference |")
    print("|---|" + "---|" * (len(thread_counts) + 1))
    first, last = runs[thread_counts[0], 0], runs[thread_counts[-1], 0]
    for key in first:
        same = ["bit-identical" if np.array_equal(runs[t, 0][key], runs[t, 1][key], equal_nan=True)
                else "differ" for t in thread_counts]
        both = np.isfinite(first[key]) & np.isfinite(last[key]) if first[key].shape == last[key].shape else None
        diff = (f"{np.abs(first[key] - last[key])[both].max():.3g}" if both is not None and both.any()
                else "shapes differ")
        print(f"| {key} | " + " | ".join(same) + f" | {diff} |")
    print("\n| run | " + " | ".join(f"RRE ° / RTE ° / AUC@5 / final e_rep px, {t} threads" for t in thread_counts)
          + " |")
    print("|---|" + "---|" * len(thread_counts))
    for key in (k for k in first if k.endswith("|figures")):
        print(f"| {key.split('|')[0]} | "
              + " | ".join("{:.4f} / {:.4f} / {:.2f} / {:.5f}".format(*runs[t, 0][key]) for t in thread_counts) + " |")


# ----------------------------------------------------------------------------- the table


def verdict(at_notebook_seed: list, everywhere: list, exact: bool, strict: bool = True) -> str:
    def holds(m: float) -> bool:
        return m > 0 if strict else m >= 0

    if not all(map(holds, at_notebook_seed)):
        return "fails"
    if all(map(holds, everywhere)):
        return "holds on every run" if exact else "holds with margin"
    return "holds at seed 0, not on every seed" if exact else "tie within noise"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="scene seeds 0 .. N-1 (0 is the notebook's)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to run")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="run seeds FIRST .. FIRST + N - 1 (to split a run; the notebook's seed is 0)")
    parser.add_argument("--only", nargs="+", default=None, help="claim items to run, e.g. 05_5 06_3")
    parser.add_argument("--determinism", action="store_true", help="bit-identical runs and thread counts instead")
    parser.add_argument("--one-run", nargs=2, metavar=("THREADS", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.seeds < 1 or min(args.threads) < 1 or args.first_seed < 0:
        parser.error("--seeds and --threads need values of at least 1, --first-seed at least 0")
    if args.one_run:
        return one_run(int(args.one_run[0]), args.one_run[1])
    if args.determinism:
        return determinism(args.threads)
    claims = [c for c in CLAIMS if args.only is None or c.item in args.only]
    if not claims:
        parser.error(f"no claim among {args.only}; items are {sorted({c.item for c in CLAIMS})}")
    margins: dict[int, dict[tuple[int, int], float]] = {i: {} for i in range(len(claims))}
    t0 = time.perf_counter()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    for seed in seeds:  # seeds outermost: a run cut short still has both thread counts
        for threads in args.threads:
            torch.set_num_threads(threads)
            for i, claim in enumerate(claims):
                value = claim.margin(seed)
                margins[i][threads, seed] = float(value) if claim.unit != "exact" else (1.0 if value else -1.0)
                if i + 1 == len(claims) or claims[i + 1].item != claim.item:
                    done = ", ".join(f"{margins[j][threads, seed]:.4g}" for j, c in enumerate(claims)
                                     if c.item == claim.item)
                    print(f"[{time.perf_counter() - t0:7.1f} s] threads {threads}, seed {seed}: {claim.item} "
                          f"margins {done}", file=sys.stderr, flush=True)
    print(f"seeds {seeds[0]}-{seeds[-1]}, torch threads {' and '.join(map(str, args.threads))}; "
          f"{time.perf_counter() - t0:.0f} s\n")
    print(f"| item | claim | unit | margin at seed {seeds[0]} (threads " + " / ".join(map(str, args.threads))
          + ") | min | median | max | verdict |")
    print("|---|---|---|---|---|---|---|---|")
    for i, claim in enumerate(claims):
        runs = margins[i]
        notebook = [runs[t, seeds[0]] for t in args.threads]
        every = list(runs.values())
        if claim.unit == "exact":
            held = sum(m > 0 for m in every)
            cells = [" / ".join("holds" if m > 0 else "fails" for m in notebook), f"{held} of {len(every)} runs hold",
                     "", ""]
        else:
            cells = [" / ".join(f"{m:.4g}" for m in notebook), f"{min(every):.4g}", f"{np.median(every):.4g}",
                     f"{max(every):.4g}"]
        print(f"| {claim.item} | {claim.text} | {claim.unit} | " + " | ".join(cells)
              + f" | {verdict(notebook, every, claim.unit == 'exact', claim.strict)} |")


if __name__ == "__main__":
    main()
