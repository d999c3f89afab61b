"""The ``report.json`` of a run: what a person (or a later script) wants to know."""

from __future__ import annotations

import numpy as np

from . import __version__


def run_report(result, scene) -> dict:
    """Method, views registered / pruned / unregistered by name, timings, error history, metrics."""
    recon = result.reconstruction
    names = np.asarray(recon.view_names)
    report = {
        "gmsfm_lite_version": __version__,
        "method": result.method,
        "n_views": int(recon.n_views),
        "registered": names[recon.registered].tolist(),
        "pruned": names[recon.pruned].tolist(),
        "unregistered": names[~recon.registered & ~recon.pruned].tolist(),
        "n_points": int(len(recon.points3d)),
        "timings_s": {k: round(float(v), 4) for k, v in result.timings.items()},
        "history": result.history,
        "metrics": result.metrics,
    }
    return report
