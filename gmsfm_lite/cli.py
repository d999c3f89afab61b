"""The ``gmsfm-lite`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import GmsfmError


def _cmd_synth(args) -> int:
    from .scene import write_scene
    from .synthetic import PRESETS, preset, synthesize, write_saved_scenes

    if args.list:
        width = max(map(len, PRESETS))
        for name, (cfg, text) in PRESETS.items():
            print(f"{name:<{width}}  {text}")
        return 0
    if args.saved:
        for entry in write_saved_scenes(args.saved):
            print(f"wrote {args.saved}/{entry['file']}: {entry['views']} views, {entry['matches']} matches")
        return 0
    if not args.preset or not args.out:
        raise GmsfmError("synth needs --preset NAME and --out FILE.npz (or --list, or --saved DIR)")
    overrides = {}
    if args.views is not None:
        overrides["n_views"] = args.views
    if args.outliers is not None:
        overrides["n_outlier_views"] = args.outliers
    scene, _ = synthesize(preset(args.preset, **overrides), args.seed)
    write_scene(scene, args.out)
    print(f"wrote {args.out}")
    print(scene.summary())
    return 0


def _cmd_run(args) -> int:
    from .export import write_outputs
    from .pipeline import run
    from .scene import read_scene

    from .export import check_output_dir

    check_output_dir(args.out, args.overwrite)
    scene = read_scene(args.scene)
    config = _pipeline_config(args)
    result = run(scene, method=args.method, config=config, device=args.device, progress=not args.quiet)
    write_outputs(result, scene, args.out, overwrite=args.overwrite)
    print(f"{args.method}: registered {result.reconstruction.n_registered}/{scene.n_views} views, "
          f"pruned {int(result.reconstruction.pruned.sum())}, {result.timings['total']:.1f} s -> {args.out}")
    _print_metrics(result.metrics)
    return 0


def _pipeline_config(args):
    import dataclasses

    from .pipeline import PipelineConfig

    cfg = PipelineConfig()
    if args.ga_iterations is not None:
        cfg = dataclasses.replace(cfg, alignment=dataclasses.replace(cfg.alignment, iterations=args.ga_iterations))
    if args.ba_iterations is not None:
        cfg = dataclasses.replace(cfg, ba=dataclasses.replace(cfg.ba, iterations=args.ba_iterations))
    return cfg


def _print_metrics(metrics: dict) -> None:
    for key, label in (("paper", "all views (paper protocol)"), ("scene_views", "scene views only")):
        m = metrics.get(key)
        if m:
            print(f"  {label:<27} RRE {m['rre_mean']:.3f}° (median {m['rre_median']:.3f})  "
                  f"RTE {m['rte_mean']:.3f}° (median {m['rte_median']:.3f})  AUC@5 {m['auc5']:.1f}  "
                  f"SfM rate {m['sfm_rate']:.0f}%")
    if metrics.get("pruning") and metrics["pruning"]["n_planted"]:
        p = metrics["pruning"]
        print(f"  pruning: {p['n_pruned']} pruned, {p['n_planted']} planted, precision {p['precision']:.2f}, "
              f"recall {p['recall']:.2f}")


def _cmd_ablation(args) -> int:
    import time

    from .ablation import SUITE_FULL, SUITE_QUICK, run_ablation, summarise, write_ablation
    from .export import check_output_dir

    suite = SUITE_QUICK if args.quick else SUITE_FULL
    check_output_dir(args.out, args.overwrite)  # refuse before minutes of work, not after
    t0 = time.perf_counter()
    runs = run_ablation(suite, device=args.device, progress=not args.quiet)
    seconds = time.perf_counter() - t0
    write_ablation(runs, args.out, seconds, overwrite=True)
    print((Path(args.out) / "ablation.md").read_text())
    return 0


def _cmd_demo(args) -> int:
    from .pipeline import run
    from .synthetic import load_saved_scene

    for name in args.scenes:
        scene = load_saved_scene(name)
        print(f"== scene '{name}' (data/synthetic/{name}.npz)")
        print(scene.summary())
        for method in args.methods:
            result = run(scene, method=method, device=args.device, progress=not args.quiet)
            print(f"-- {method}: registered {result.reconstruction.n_registered}/{scene.n_views}, "
                  f"pruned {int(result.reconstruction.pruned.sum())}, {result.timings['total']:.1f} s")
            _print_metrics(result.metrics)
        print()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gmsfm-lite", description=(
        "G-MASt3R-SfM for teaching: synthetic MASt3R-like scenes, graph-based view pruning (GVP), "
        "multi-stage optimisation (MSO) and the paper's evaluation."))
    sub = parser.add_subparsers(dest="command", required=True)
    from . import cli_real

    cli_real.add_commands(sub)  # predict: images -> scene file

    p = sub.add_parser("synth", help="generate a synthetic MASt3R-like scene file")
    p.add_argument("--list", action="store_true", help="list the presets and exit")
    p.add_argument("--preset", help="preset name (see --list)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same scene)")
    p.add_argument("--views", type=int, help="override the number of scene views (6-100)")
    p.add_argument("--outliers", type=int, help="override the number of planted outlier views")
    p.add_argument("--out", help="output scene file (.npz)")
    p.add_argument("--saved", metavar="DIR", help="rewrite the saved scenes and manifest in DIR")
    p.set_defaults(func=_cmd_synth)

    from .pipeline import METHODS

    p = sub.add_parser("run", help="reconstruct a scene file with one method")
    p.add_argument("scene", help="scene file (.npz, docs/scene-format.md)")
    p.add_argument("--method", default="g-mast3r-sfm", choices=sorted(METHODS))
    p.add_argument("--out", required=True, help="output directory (colmap/, points.ply, report.json)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--ga-iterations", type=int, help="global alignment iterations (default 500)")
    p.add_argument("--ba-iterations", type=int, help="bundle adjustment iterations (default 500)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("ablation", help="the paper's ablation (Table 2, Table 1, Fig. 5) on a synthetic suite")
    p.add_argument("--out", required=True, help="output directory (ablation.md, ablation.json, fig5_mso_vs_ba.png)")
    p.add_argument("--quick", action="store_true", help="2 scenes instead of 10 (for CI)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_ablation)

    p = sub.add_parser("demo", help="the quick-start demo: the methods on saved synthetic scenes")
    p.add_argument("--scenes", nargs="+", default=["orbit-clean", "orbit-outliers"], help="saved synthetic scenes")
    p.add_argument("--methods", nargs="+", default=["mast3r-sfm"], choices=sorted(METHODS))
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except GmsfmError as exc:
        print(f"gmsfm-lite: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
