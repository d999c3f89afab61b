"""The ``gmsfm-lite`` command line."""

from __future__ import annotations

import argparse
import sys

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


def _cmd_demo(args) -> int:
    from .synthetic import load_saved_scene

    scene = load_saved_scene(args.scene)
    print(f"scene '{args.scene}':")
    print(scene.summary())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gmsfm-lite", description=(
        "G-MASt3R-SfM for teaching: synthetic MASt3R-like scenes, graph-based view pruning (GVP), "
        "multi-stage optimisation (MSO) and the paper's evaluation."))
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="generate a synthetic MASt3R-like scene file")
    p.add_argument("--list", action="store_true", help="list the presets and exit")
    p.add_argument("--preset", help="preset name (see --list)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same scene)")
    p.add_argument("--views", type=int, help="override the number of scene views (6-100)")
    p.add_argument("--outliers", type=int, help="override the number of planted outlier views")
    p.add_argument("--out", help="output scene file (.npz)")
    p.add_argument("--saved", metavar="DIR", help="rewrite the saved scenes and manifest in DIR")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("demo", help="the quick-start demo")
    p.add_argument("--scene", default="orbit-outliers", help="saved synthetic scene to use")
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
