"""How cost grows with the number of views, for each pair graph (issue 29).

    python benchmarks/scaling.py [--views 20 40 80 160] [--graphs complete swin-10 retrieval-10]
                                 [--layout street] [--solver lm] [--complete-max 80] [--seed 0]

For each number of views N, a MASt3R-emulator scene of N views plus N/10 planted sky views
with non-overlap matches (``SynthConfig(layout, n_views=N, pairs=graph).with_failures(N // 10)``)
is generated and G-MASt3R-SfM runs on it, each in its own process so that the peak memory
(``ru_maxrss``) is that run's alone. Printed per row: pairs and matches the graph gave,
seconds to emulate the scene and to reconstruct it, peak memory, AUC@5 and RRE of all views
(the paper's protocol), and GVP's pruning precision / recall of the planted views.
``complete`` is skipped above ``--complete-max`` views (its matches grow like N²). Where it runs,
each other graph runs a second time on the complete scene's own matches of its pairs
(``Scene.keep_pairs``; rows marked ``*``): the emulator draws a sparse graph's matches pair by pair,
so the direct rows are another draw of the matches, and only the starred ones isolate the graph.

The default layout ``street`` keeps each view's overlap the same at every N from 47 views on
(below, it is the courtyard, whose walk does not close); ``orbit``
puts every view round the same boxes, so more views overlap more and each pair has more
matches: both are worth a look (docs/scaling.md).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def one(layout: str, n_views: int, graph: str, solver: str, seed: int, same_matches: bool = False) -> dict:
    """Emulate, reconstruct and measure one scene (run in a child process); ``same_matches``: the
    complete scene restricted to the graph's pairs."""
    from gmsfm_lite.alignment import AlignmentConfig
    from gmsfm_lite.bundle_adjustment import BAConfig
    from gmsfm_lite.pairing import select_pairs
    from gmsfm_lite.pipeline import PipelineConfig, run
    from gmsfm_lite.synthetic import SynthConfig, synthesize

    cfg = SynthConfig(layout=layout, n_views=n_views, pairs="complete" if same_matches else graph)
    t0 = time.perf_counter()
    scene, truth = synthesize(cfg.with_failures(n_views // 10), seed)
    synth_s = time.perf_counter() - t0
    if same_matches:
        chosen = select_pairs(graph, scene.n_views, truth.view_descriptor, capture_order=truth.capture_order)
        scene = scene.keep_pairs(scene.pairs_mask(chosen))
    config = PipelineConfig(alignment=AlignmentConfig(solver=solver), ba=BAConfig(solver=solver))
    t0 = time.perf_counter()
    result = run(scene, "g-mast3r-sfm", config)
    run_s = time.perf_counter() - t0
    paper, pruning = result.metrics["paper"], result.metrics["pruning"]
    return {"views": f"{n_views} + {n_views // 10}", "graph": graph, "pairs": scene.n_pairs,
            "matches": scene.n_matches, "synth_s": synth_s, "run_s": run_s,
            "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
            "auc5": paper["auc5"], "rre": paper["rre_mean"], "precision": pruning["precision"],
            "recall": pruning["recall"], "timings": result.timings}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--views", type=int, nargs="+", default=[20, 40, 80, 160])
    parser.add_argument("--graphs", nargs="+", default=["complete", "swin-10", "retrieval-10"])
    parser.add_argument("--layout", default="street", choices=["street", "orbit", "courtyard"])
    parser.add_argument("--solver", default="lm", choices=["adam", "lm"])
    parser.add_argument("--complete-max", type=int, default=80, help="largest N that runs the complete graph")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--one", nargs=4, metavar=("LAYOUT", "N", "GRAPH", "SAME"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one[0], int(args.one[1]), args.one[2], args.solver, args.seed,
                             args.one[3] == "same")))
        return

    print(f"layout {args.layout}, solver {args.solver}, seed {args.seed}; G-MASt3R-SfM, one process per row")
    print(f"{'views':>9} {'graph':>13} {'pairs':>6} {'matches':>9} {'emulate':>8} {'run':>7} {'peak':>7} "
          f"{'AUC@5':>6} {'RRE':>6} {'prune P/R':>10}")
    for n in args.views:
        fits = n <= args.complete_max
        rows = [(g, False) for g in args.graphs if g != "complete" or fits]
        rows += [(g, True) for g in args.graphs if g != "complete" and fits and "complete" in args.graphs]
        if not fits and "complete" in args.graphs:
            print(f"{f'{n} + {n // 10}':>9} {'complete':>13}   skipped (above --complete-max {args.complete_max})")
        for graph, same in rows:
            label = graph + ("*" if same else "")
            out = subprocess.run([sys.executable, __file__, "--one", args.layout, str(n), graph,
                                  "same" if same else "own", "--solver", args.solver, "--seed", str(args.seed)],
                                 capture_output=True, text=True)
            if out.returncode:
                print(f"{f'{n} + {n // 10}':>9} {label:>13}   failed: {out.stderr.strip().splitlines()[-1]}")
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            emulate = "      -" if same else f"{r['synth_s']:>7.1f}s"
            print(f"{r['views']:>9} {label:>13} {r['pairs']:>6} {r['matches']:>9,} {emulate} "
                  f"{r['run_s']:>6.1f}s {r['peak_gb']:>5.2f}GB {r['auc5']:>6.1f} {r['rre']:>5.2f}° "
                  f"{r['precision']:>4.2f}/{r['recall']:.2f}", flush=True)
    if "complete" in args.graphs:
        print("* the complete scene's own matches on the graph's pairs (its peak memory includes the complete scene)")


if __name__ == "__main__":
    main()
