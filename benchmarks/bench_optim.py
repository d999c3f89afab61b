"""Wall time and peak memory per iteration of GA (Eq. 1) and BA (Eq. 2), Adam and LM, and the race.

Not a test: run it by hand on the machine you care about and keep the figures in
docs/benchmarks.md.

    python benchmarks/bench_optim.py            # the three sizes + the ~250k-match scene, then the race
    python benchmarks/bench_optim.py --device cuda

Each measurement runs in a fresh process so that peak memory (max RSS above the
process's level just before the optimiser starts) belongs to that stage alone.
LM's figures are per LM iteration (at most ``--lm-iterations``; it may stop earlier).

The race: the 20 + 3-view scene after GVP and global alignment (the start BA gets
in G-MASt3R-SfM), single-stage BA with Adam (500 iterations) and with LM from the
same start: wall time, final e_rep, and when LM first reaches Adam-500's final e_rep.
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
STAGES = ("ga", "ba", "ga-lm", "ba-lm")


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
    solver = "lm" if stage.endswith("-lm") else "adam"
    if stage.startswith("ga"):
        warm = torch.ones(8, requires_grad=True)  # autograd's lazy start-up, not GA's memory
        (warm * 2).sum().backward()
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t_start = time.perf_counter()
        global_alignment(scene, corr, AlignmentConfig(iterations=0), device=device)  # the start alone
        start_cost = time.perf_counter() - t_start
        t0 = time.perf_counter()
        ga = global_alignment(scene, corr, AlignmentConfig(iterations=iterations, solver=solver), device=device)
        t0 += start_cost  # per-iteration figure without the spanning-tree start
        done = len(ga.loss_history)
    else:
        ga = global_alignment(scene, corr, AlignmentConfig(iterations=0))
        c, f, d = start_from_alignment(scene, ga)
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        ba = BundleAdjuster(scene, corr, c, f, d, np.flatnonzero(ga.aligned), BAConfig(solver=solver), device=device)
        done = len(ba.optimize(iterations, fixed_views=[ga.anchor]))
    if device == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"case": label, "stage": stage, "views": scene.n_views, "matches": scene.n_matches,
            "ms_per_iteration": 1000 * seconds / max(done, 1), "iterations": done, "peak_mb": (peak - base) / 1024,
            "threads": torch.get_num_threads()}


def race(device: str) -> None:
    """Adam-500 against LM on the ~250k-match scene after GVP and GA (module docstring)."""
    from gmsfm_lite.alignment import global_alignment
    from gmsfm_lite.bundle_adjustment import BAConfig, bundle_adjust
    from gmsfm_lite.gvp import GVPConfig
    from gmsfm_lite.metrics import pose_metrics
    from gmsfm_lite.pipeline import METHODS, PipelineConfig, prepare
    from gmsfm_lite.synthetic import preset, synthesize

    scene, _ = synthesize(preset("orbit-outliers", keypoints_per_view=5000), seed=0)
    config = PipelineConfig(gvp=GVPConfig(conf_threshold=1000.0 * 5000 / 1500))  # as bench_pipeline.py
    _, corr, pruned, _ = prepare(scene, METHODS["g-mast3r-sfm"], config)
    ga = global_alignment(scene, corr, device=device)
    kept = ga.aligned & ~pruned
    print(f"\nrace: {kept.sum()} views, {len(corr)} matches after GVP, from the GA start")
    print("| solver | iterations | BA s | final e_rep px | reaches Adam-500's e_rep at | RRE ° | RTE ° |")
    print("|---|---|---|---|---|---|---|")
    adam_final = None
    for solver in ("adam", "lm"):
        result, _ = bundle_adjust(scene, corr, ga, BAConfig(solver=solver), device=device)
        m = pose_metrics(result.cam_from_world, scene.gt_cam_from_world, kept)
        after = result.error_history[1:] + [result.final_error]  # e_rep after each step
        if adam_final is None:
            adam_final, adam_seconds = result.final_error, result.seconds
            reach = "–"
        else:
            hit = next((i for i, e in enumerate(after) if e <= adam_final), None)
            reach = ("never" if hit is None else
                     f"{result.step_seconds[hit]:.2f} s, iteration {hit + 1} ({result.step_seconds[hit] / adam_seconds:.3f} x Adam's time)")
        print(f"| {solver} | {len(result.error_history)} | {result.seconds:.2f} | {result.final_error:.4f} | {reach} "
              f"| {m.rre_mean:.3f} | {m.rte_mean:.3f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--lm-iterations", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-race", action="store_true", help="only the per-iteration table")
    parser.add_argument("--_one", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._one:
        iterations = args.lm_iterations if args._one[1].endswith("-lm") else args.iterations
        print(json.dumps(measure(int(args._one[0]), args._one[1], iterations, args.device)))
        return
    print("| scene | views | matches | GA ms/it | GA peak MB | BA ms/it | BA peak MB "
          "| GA LM ms/it (its) | GA LM peak MB | BA LM ms/it (its) | BA LM peak MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for case in range(len(CASES)):
        rows = {}
        for stage in STAGES:
            out = subprocess.run([sys.executable, __file__, "--_one", str(case), stage, "--iterations",
                                  str(args.iterations), "--lm-iterations", str(args.lm_iterations), "--device",
                                  args.device], capture_output=True, text=True, check=True)
            rows[stage] = json.loads(out.stdout.strip().splitlines()[-1])
        ga, ba, gl, bl = (rows[s] for s in STAGES)
        print(f"| {ga['case']} | {ga['views']} | {ga['matches']} | {ga['ms_per_iteration']:.1f} | {ga['peak_mb']:.0f} "
              f"| {ba['ms_per_iteration']:.1f} | {ba['peak_mb']:.0f} | {gl['ms_per_iteration']:.0f} ({gl['iterations']}) "
              f"| {gl['peak_mb']:.0f} | {bl['ms_per_iteration']:.0f} ({bl['iterations']}) | {bl['peak_mb']:.0f} |", flush=True)
    if not args.no_race:
        race(args.device)


if __name__ == "__main__":
    main()
