"""The ``report.json`` of a run: what a person (or a later script) wants to know."""

from __future__ import annotations

import numpy as np

from . import __version__


def run_report(result, scene) -> dict:
    """Method, solvers, views registered / pruned / unregistered by name, timings, error history, metrics,
    the pairs the fold check found stacked."""
    recon = result.reconstruction
    names = np.asarray(recon.view_names)
    report = {
        "gmsfm_lite_version": __version__,
        "method": result.method,
        "solver": result.solver,
        "n_views": int(recon.n_views),
        "registered": names[recon.registered].tolist(),
        "pruned": names[recon.pruned].tolist(),
        "unregistered": names[~recon.registered & ~recon.pruned].tolist(),
        "n_points": int(len(recon.points3d)),
        "timings_s": {k: round(float(v), 4) for k, v in result.timings.items()},
        "history": result.history,
        "metrics": result.metrics,
        # views Eq. 1 put in one place without the matches to show for it (gmsfm_lite.folds)
        "stacked": [{"views": [str(names[p.view_a]), str(names[p.view_b])], "overlap": round(p.overlap, 4),
                     "angle_deg": round(p.angle_deg, 3), "support": round(p.support, 2)} for p in result.stacked],
    }
    if result.gvp is not None:
        report["gvp"] = gvp_report(result.gvp, names, scene)
    if scene.intrinsics_K is not None:
        report["intrinsics"] = intrinsics_report(scene, recon.K)
    return report


def intrinsics_report(scene, refined_K: np.ndarray | None = None) -> dict:
    """The focal the front end's pointmaps assume, where it came from, and its error where the truth is known.

    With ``refined_K`` (N, 3, 3), the reconstruction's intrinsics (NaN for views not registered), also
    each view's focal after Eq. 2 (``per_view``: name, front end's focal, refined focal, true focal).
    """
    f = 0.5 * (scene.intrinsics_K[:, 0, 0] + scene.intrinsics_K[:, 1, 1])
    out = {"focal_px_median": float(np.median(f)), "focal_px": [float(x) for x in f],
           "source": sorted(set(scene.intrinsics_source.tolist())) if scene.intrinsics_source is not None else None}
    gt = None if scene.gt_K is None else 0.5 * (scene.gt_K[:, 0, 0] + scene.gt_K[:, 1, 1])
    if gt is not None:
        err = f / gt - 1
        out.update(gt_focal_px_median=float(np.median(gt)), focal_rel_error_median=float(np.median(err)),
                   focal_rel_error_max_abs=float(np.abs(err).max()))
    if refined_K is not None:
        refined = 0.5 * (refined_K[:, 0, 0] + refined_K[:, 1, 1])
        out["per_view"] = [{"view": str(scene.view_names[v]), "focal_px": float(f[v]),
                            "refined_focal_px": float(refined[v]) if np.isfinite(refined[v]) else None,
                            **({"gt_focal_px": float(gt[v])} if gt is not None else {})}
                           for v in range(scene.n_views)]
        if gt is not None and np.isfinite(refined).any():
            err = np.abs(refined / gt - 1)[np.isfinite(refined)]
            out.update(refined_rel_error_median_abs=float(np.median(err)), refined_rel_error_max_abs=float(err.max()))
    return out


def gvp_report(g, names, scene) -> dict:
    """Communities (by view name), their Eq. 3 scores, what was pruned and why, the graph's size, the edges
    that break the graph's loops and whether the run left each out."""
    why = [{**w, "views": [str(names[v]) for v in w["views"]]} for w in g.why_pruned(scene)]
    broken = np.flatnonzero(g.loop_breaking)
    return {
        "config": {k: v for k, v in vars(g.config).items()},
        "n_edges": int(g.graph.number_of_edges()),
        "scale": float(g.scale),
        "communities": [[str(names[v]) for v in c] for c in g.communities],
        "scores": [float(x) for x in g.scores],
        "pruned_communities": [int(c) for c in g.pruned_communities],
        "why_pruned": why,
        "verification_s": round(float(g.verification.seconds), 4),
        "fallback": g.fallback,
        # edges whose verified rotation the graph's loops contradict (gmsfm_lite.loops); "left_out": also
        # refuted by Eq. 1 without them, so not optimised (gmsfm_lite.folds.refuted_edges)
        "loop_breaking": [{"views": [str(names[i]), str(names[j])],
                           "residual_deg": round(float(g.loop_residual_deg[p]), 3),
                           "left_out": bool(g.loop_refuted is not None and g.loop_refuted[p])}
                          for p, (i, j) in zip(broken, scene.pair_index[broken].tolist())],
        # the edges between successive views where the views' order was taken as the capture's, which start
        # the loops' consensus (gmsfm_lite.loops.capture_chain); 0 where it was not
        "capture_chain_edges": int(g.capture_chain.sum()),
        # the bridge cut because Eq. 1 stacked views across it (gmsfm_lite.folds.fold_bridge)
        "fold_cut": [[str(names[i]), str(names[j])] for i, j in
                     scene.pair_index[g.fold_cut if g.fold_cut is not None else np.zeros(scene.n_pairs, bool)].tolist()],
    }
