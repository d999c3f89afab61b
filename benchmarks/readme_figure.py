"""The README's figure: MASt3R-SfM against G-MASt3R-SfM on the saved orbit with 3 sky views, from above.

    python benchmarks/readme_figure.py [OUT.png]     # default docs/figures/overview.png

Both methods with the paper's settings (``gm.run``), each estimate moved onto the ground truth by
the similarity the metrics use (fitted on the scene views), drawn with ``figures.cameras_against_truth``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

import gmsfm_lite as gm  # noqa: E402
from gmsfm_lite import figures as gf  # noqa: E402
from gmsfm_lite.metrics import align_to_ground_truth, transform_cameras  # noqa: E402


def main(out: Path) -> None:
    scene = gm.load_saved_scene("orbit-outliers")
    gt = scene.gt_cam_from_world
    fig, axes = gf.make_figure((12, 5.4), ncols=2)
    for ax, method in zip(axes, ("mast3r-sfm", "g-mast3r-sfm")):
        r = gm.run(scene, method)
        rec = r.reconstruction
        s, R, t = align_to_ground_truth(rec.cam_from_world, gt, rec.registered & ~scene.gt_outlier)
        cams = np.full_like(rec.cam_from_world, np.nan)
        cams[rec.registered] = transform_cameras(rec.cam_from_world[rec.registered], s, R, t)
        m = r.metrics["scene_views"]
        gf.cameras_against_truth(cams, gt, rec.registered & ~scene.gt_outlier, ax=ax,
                                 est_points=rec.points3d @ (s * R).T + t,
                                 title=f"{gm.METHODS[method].description}\n"
                                       f"scene views: RRE {m['rre_mean']:.2g}°, AUC@5 {m['auc5']:.0f}; "
                                       f"sky views pruned: {int(rec.pruned.sum())}/{int(scene.gt_outlier.sum())}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "docs" / "figures" / "overview.png")
