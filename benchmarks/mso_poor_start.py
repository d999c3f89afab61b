"""MSO against single-stage BA from a deliberately poor start (a diagnostic, not a test).

    python benchmarks/mso_poor_start.py

The ablation starts both from the same good global alignment (spanning-tree start,
500 iterations), where single-stage BA has no local minimum to get stuck in. Here
GA starts from the identity and stops early (30 or 100 iterations), to see whether
MSO's staged schedule escapes where single-stage BA does not (docs/mso.md).
"""

from __future__ import annotations

from gmsfm_lite.alignment import AlignmentConfig
from gmsfm_lite.mso import MSOConfig
from gmsfm_lite.pipeline import PipelineConfig, run
from gmsfm_lite.synthetic import preset, synthesize


def main() -> None:
    print("| scene | GA start | single-stage e_rep px | RRE ° | MSO e_rep px | RRE ° |")
    print("|---|---|---|---|---|---|")
    for layout, seed in (("orbit", 0), ("courtyard", 0), ("orbit", 1)):
        scene, _ = synthesize(preset(f"{layout}-outliers"), seed)
        for iterations in (100, 30):
            config = PipelineConfig(alignment=AlignmentConfig(init="identity", iterations=iterations),
                                    mso=MSOConfig(record_global_error=False))
            cells = []
            for method in ("mast3r-sfm+gvp", "g-mast3r-sfm"):
                r = run(scene, method, config)
                cells += [f"{r.history['ba_final_error']:.3f}", f"{r.metrics['scene_views']['rre_mean']:.3f}"]
            print(f"| {layout}-outliers seed {seed} | identity, {iterations} it | " + " | ".join(cells) + " |",
                  flush=True)


if __name__ == "__main__":
    main()
