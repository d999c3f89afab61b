"""Wall time and peak memory per iteration of GA (Eq. 1) and BA (Eq. 2).

Not a test: run it by hand on the machine you care about and keep the figures in
docs/benchmarks.md.

    python benchmarks/bench_optim.py            # the three sizes + the ~250k-match scene
    python benchmarks/bench_optim.py --device cuda

Each measurement runs in a fresh process so that peak memory (max RSS above the
process's level just before the optimiser starts) belongs to that stage alone.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

CASES = [  # (label, preset, overrides)
    ("12 views", "orbit-clean", {"n_views": 12, "nonoverlap_matches": True}),
    ("25 views", "orbit-clean", {"n_views": 25, "nonoverlap_matches": True}),
    ("50 views", "orbit-clean", {"n_views": 50, "nonoverlap_matches": True}),
    ("20+3 views, ~250k matches", "orbit-outliers", {"keypoints_per_view": 5000}),
]


def measure(case: int, stage: str, iterations: int, device: str) -> dict:
    import numpy as np
    import torch

    from gmsfm_lite.alignment import AlignmentConfig, global_alignment
    from gmsfm_lite.bundle_adjustment import BAConfig, BundleAdjuster, start_from_alignment
    from gmsfm_lite.correspondences import Correspondences
    from gmsfm_lite.synthetic import preset, synthesize

    label, name, over = CASES[case]
    scene, _ = synthesize(preset(name, **over), seed=0)
    corr = Correspondences.from_scene(scene)
    if stage == "ga":
        warm = torch.ones(8, requires_grad=True)  # torch's lazy start-up, not GA's memory
        torch.optim.Adam([warm]).zero_grad()
        (warm * 2).sum().backward()
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t_start = time.perf_counter()
        global_alignment(scene, corr, AlignmentConfig(iterations=0), device=device)  # the start alone
        start_cost = time.perf_counter() - t_start
        t0 = time.perf_counter()
        global_alignment(scene, corr, AlignmentConfig(iterations=iterations), device=device)
        t0 += start_cost  # per-iteration figure without the spanning-tree start
    else:
        ga = global_alignment(scene, corr, AlignmentConfig(iterations=0))
        c, f, d = start_from_alignment(scene, ga)
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        ba = BundleAdjuster(scene, corr, c, f, d, np.flatnonzero(ga.aligned), BAConfig(), device=device)
        ba.optimize(iterations, fixed_views=[ga.anchor])
    if device == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"case": label, "stage": stage, "views": scene.n_views, "matches": scene.n_matches,
            "ms_per_iteration": 1000 * seconds / iterations, "peak_mb": (peak - base) / 1024,
            "threads": torch.get_num_threads()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--_one", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._one:
        print(json.dumps(measure(int(args._one[0]), args._one[1], args.iterations, args.device)))
        return
    print(f"| scene | views | matches | GA ms/it | GA peak MB | BA ms/it | BA peak MB |")
    print("|---|---|---|---|---|---|---|")
    for case in range(len(CASES)):
        rows = {}
        for stage in ("ga", "ba"):
            out = subprocess.run([sys.executable, __file__, "--_one", str(case), stage, "--iterations",
                                  str(args.iterations), "--device", args.device], capture_output=True, text=True, check=True)
            rows[stage] = json.loads(out.stdout.strip().splitlines()[-1])
        ga, ba = rows["ga"], rows["ba"]
        print(f"| {ga['case']} | {ga['views']} | {ga['matches']} | {ga['ms_per_iteration']:.1f} | {ga['peak_mb']:.0f} "
              f"| {ba['ms_per_iteration']:.1f} | {ba['peak_mb']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
