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
    if args.ba_iterations is not None:  # one budget for both optimisers, so methods stay comparable
        cfg = dataclasses.replace(cfg, ba=dataclasses.replace(cfg.ba, iterations=args.ba_iterations),
                                  mso=dataclasses.replace(cfg.mso, i_max=args.ba_iterations))
    gvp_changes = {name: value for name, value in (("conf_threshold", args.conf_threshold),
                                                   ("separation_threshold", args.separation_threshold))
                   if value is not None}
    if gvp_changes:
        cfg = dataclasses.replace(cfg, gvp=dataclasses.replace(cfg.gvp, **gvp_changes))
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


def _cmd_compare(args) -> int:
    from .compare import compare_dataset, table

    rows = compare_dataset(args.dataset, max_side=args.max_side, max_images=args.max_images, mix_in=args.mix_in,
                           mix_count=args.mix_count, methods=args.methods, colmap=not args.no_colmap,
                           intrinsics=args.intrinsics, workdir=args.workdir, device=args.device,
                           progress=not args.quiet)
    print(table(rows))
    if any("scene_views" in r["metrics"] for r in rows.values()):
        print("\nscene views only (without the mixed-in views):")
        print(table(rows, "scene_views"))
    for method, row in rows.items():
        if "pruning" in row:
            p = row["pruning"]
            print(f"{method}: pruned {p['pruned']} views, precision {p['precision']:.2f}, recall {p['recall']:.2f} "
                  "against the mixed-in views")
    return 0


def _cmd_eth3d(args) -> int:
    from .compare import eth3d, table

    report = eth3d(args.root, args.scenes, max_side=args.max_side, out_dir=args.out, methods=args.methods,
                   colmap=not args.no_colmap, intrinsics=args.intrinsics, workdir=args.workdir, device=args.device,
                   progress=not args.quiet)
    print(f"{len(report['scenes'])} scene(s): {', '.join(report['scenes'])}")
    print(table(report["mean"]))
    if args.out:
        print(f"-> {args.out}/eth3d.md, eth3d.json")
    return 0


def _add_compare_options(p) -> None:
    from .pipeline import METHODS

    p.add_argument("--methods", nargs="+", default=["mast3r-sfm", "g-mast3r-sfm"], choices=sorted(METHODS))
    p.add_argument("--no-colmap", action="store_true", help="skip the COLMAP baseline")
    p.add_argument("--intrinsics", choices=["gt", "guess"], default="gt",
                   help="gt: front end and COLMAP use the true intrinsics; guess: 1.2 x image size / COLMAP self-calibrates")
    p.add_argument("--max-side", type=int, default=640, help="working resolution, longest side in px (default 640)")
    p.add_argument("--workdir", default=None, help="COLMAP scratch folder (default ./.colmap-work)")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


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
    p.add_argument("--out", required=True, help="output directory (colmap/, points.ply, scene.glb, report.json)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--ga-iterations", type=int, help="global alignment iterations (default 500)")
    p.add_argument("--ba-iterations", type=int,
                   help="bundle adjustment iterations, MSO's i_max for the staged methods (default 500)")
    p.add_argument("--conf-threshold", type=float,
                   help="GVP: edge where the verified matches' confidences sum above this (default 1000, MASt3R units)")
    p.add_argument("--separation-threshold", type=float, help="GVP: prune communities scoring above this (default 1.5)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("ablation", help="the paper's ablation (Table 2, Table 1, Fig. 5) on a synthetic suite")
    p.add_argument("--out", required=True, help="output directory (ablation.md, ablation.json, fig5_mso_vs_ba.png)")
    p.add_argument("--quick", action="store_true", help="2 scenes instead of 10 (for CI)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_ablation)

    p = sub.add_parser("compare", help="our methods vs COLMAP on a real dataset with ground truth")
    p.add_argument("dataset", help="Middlebury folder/par file, ETH3D scene, COLMAP dataset folder")
    p.add_argument("--max-images", type=int, default=50, help="more images: every second one (paper protocol)")
    p.add_argument("--mix-in", help="another dataset whose views are mixed in as planted outliers")
    p.add_argument("--mix-count", type=int, default=3, help="how many views to mix in (default 3)")
    _add_compare_options(p)
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("eth3d", help="the paper's ETH3D protocol over the scenes under --root (Table 1 style)")
    p.add_argument("--root", required=True, help="folder holding ETH3D scenes (SCENE/images/dslr_images_undistorted, ...)")
    p.add_argument("--scenes", nargs="+", help="scene names (default: every scene found)")
    p.add_argument("--out", help="write eth3d.md and eth3d.json here")
    _add_compare_options(p)
    p.set_defaults(func=_cmd_eth3d)

    p = sub.add_parser("demo", help="the quick-start demo: the methods on saved synthetic scenes")
    p.add_argument("--scenes", nargs="+", default=["orbit-clean", "orbit-outliers"], help="saved synthetic scenes")
    p.add_argument("--methods", nargs="+", default=["mast3r-sfm", "g-mast3r-sfm"], choices=sorted(METHODS))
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
