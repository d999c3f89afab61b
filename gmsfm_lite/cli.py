"""The ``gmsfm-lite`` command line."""

from __future__ import annotations

import os
import signal
import sys


def _quit_on_ctrl_c(signum, frame) -> None:
    """Ctrl-C while the command line starts (before :func:`main`): nothing is written yet, so one line and out."""
    os.write(2, b"gmsfm-lite: error: interrupted (Ctrl-C); no half-written output was left\n")
    os._exit(130)


# the command (not a library import, nor a worker process importing the script again): before the imports below
# (and a process started with Ctrl-C ignored, as a shell's background job is, keeps ignoring it)
if (__name__ == "__main__" or os.path.basename(sys.argv[0]).startswith("gmsfm-lite")) \
        and "__mp_main__" not in sys.modules and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _quit_on_ctrl_c)  # and torch's, which would print a traceback

import errno  # noqa: E402 (after the handler, on purpose)
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

from .cli_args import (Parser, Terminated, add_camera_mode, add_pairs, device, number, say, stderr_line, stop_signals,
                       warnings_to_stderr)  # noqa: E402
from .errors import GmsfmError, GmsfmWarning  # noqa: E402


def _cmd_synth(args) -> int:
    from .export import claimed_output_dir, claimed_output_file
    from .scene import write_scene
    from .synthetic import PRESETS, preset, synthesize, write_saved_scenes

    if args.list:
        width = max(map(len, PRESETS))
        for name, (cfg, text) in PRESETS.items():
            say(f"{name:<{width}}  {text}")
        return 0
    if args.saved:
        # the manifest marks a folder of saved scenes as this tool's own
        with claimed_output_dir(args.saved, args.overwrite, marker="manifest.json"):
            for entry in write_saved_scenes(args.saved):
                say(f"wrote {args.saved}/{entry['file']}: {entry['views']} views, {entry['matches']} matches")
        return 0
    if not args.preset or not args.out:
        raise GmsfmError("synth needs --preset NAME and --out FILE.npz (or --list, or --saved DIR)")
    with claimed_output_file(args.out, args.overwrite):
        overrides = {}
        if args.views is not None:
            overrides["n_views"] = args.views
        if args.outliers is not None:
            overrides["n_outlier_views"] = args.outliers
        if args.pairs is not None:
            overrides["pairs"] = args.pairs
        scene, _ = synthesize(preset(args.preset, **overrides), args.seed)
        write_scene(scene, args.out)
    say(f"wrote {args.out}")
    say(scene.summary())
    return 0


def _cmd_run(args) -> int:
    from .export import check_view_names, claimed_output_dir, write_outputs
    from .pipeline import run, solver_for
    from .scene import read_scene

    with claimed_output_dir(args.out, args.overwrite, inputs=[args.scene]):  # one run per folder at a time
        with warnings_to_stderr() as notes:  # into report.json as well
            scene = read_scene(args.scene)
            check_view_names(scene, args.scene)  # before the computation, not when writing its result
            for note in [] if scene.frontend_warnings is None else scene.frontend_warnings.tolist():
                warnings.warn(f"front end: {note}", GmsfmWarning)
            config, why_lm = solver_for(scene, _pipeline_config(args))
            if why_lm is not None:
                say(f"solver: {why_lm}")
            result = run(scene, method=args.method, config=config, device=args.device, progress=not args.quiet)
        write_outputs(result, scene, args.out, overwrite=args.overwrite,
                      extra_report={"warnings": notes, "solver_choice": why_lm}, inputs=[args.scene])
    say(f"{args.method}: registered {result.reconstruction.n_registered}/{scene.n_views} views, "
        f"pruned {int(result.reconstruction.pruned.sum())}, {result.timings['total']:.1f} s -> {args.out}")
    _print_pruning(result, scene)
    _print_metrics(result.metrics)
    return 0


def _pipeline_config(args):
    import dataclasses

    cfg = _solver_config(args)
    if args.ga_iterations is not None:
        cfg = dataclasses.replace(cfg, alignment=dataclasses.replace(cfg.alignment, iterations=args.ga_iterations))
    if args.ba_iterations is not None:  # one budget for both optimisers, so methods stay comparable
        cfg = dataclasses.replace(cfg, ba=dataclasses.replace(cfg.ba, iterations=args.ba_iterations),
                                  mso=dataclasses.replace(cfg.mso, i_max=args.ba_iterations))
    gvp_changes = {name: value for name, value in (("conf_threshold", args.conf_threshold),
                                                   ("separation_threshold", args.separation_threshold),
                                                   ("capture_order", args.capture_order))
                   if value is not None}
    if gvp_changes:
        cfg = dataclasses.replace(cfg, gvp=dataclasses.replace(cfg.gvp, **gvp_changes))
    return cfg


def _solver_config(args):
    import dataclasses

    from .pipeline import PipelineConfig

    cfg = PipelineConfig()
    solver = "adam" if args.solver == "auto" else args.solver
    return dataclasses.replace(cfg, ba=dataclasses.replace(cfg.ba, solver=solver),
                               alignment=dataclasses.replace(cfg.alignment, solver=args.ga_solver or solver),
                               lm_where_focals_unknown=args.solver == "auto")


def _add_solver_options(p) -> None:
    p.add_argument("--solver", choices=["auto", "adam", "lm"], default="auto",
                   help="Eq. 1 (global alignment) and Eq. 2 (BA, MSO's stages): adam (the paper's), lm "
                        "(Levenberg-Marquardt), or auto (the default): adam, but lm for Eq. 2 where the front end left "
                        "at least half of the views' focals to it (photos without EXIF, perhaps of many cameras; "
                        "docs/real-images.md)")
    p.add_argument("--ga-solver", choices=["adam", "lm"], default=None,
                   help="Eq. 1 only, if it should differ from --solver (docs/optimisation.md)")


def _print_pruning(result, scene) -> None:
    """One line per community GVP pruned: its score, and whether any edge joined it to the kept views."""
    if result.gvp is None:
        return
    g = result.gvp
    for why in g.why_pruned(scene):
        names = ", ".join(str(scene.view_names[v]) for v in why["views"][:6]) + (", ..." if len(why["views"]) > 6 else "")
        head = f"  GVP pruned {names}: separation score {why['score']:.2f} > {g.config.separation_threshold:g}"
        if why["edges_to_kept"]:
            say(f"{head}; {why['edges_to_kept']} edge(s) to the kept views, but far from them in the scene graph")
        else:
            say(f"{head}; no edge to the kept views (best verified pair sum {why['best_sum_to_kept']:.0f}, edge "
                f"threshold {g.config.conf_threshold:g}): foreign views look like this, and so do views of the "
                "scene across a gap in coverage")


def _print_metrics(metrics: dict) -> None:
    for key, label in (("paper", "all views (paper protocol)"), ("scene_views", "scene views only")):
        m = metrics.get(key)
        if m:
            say(f"  {label:<27} RRE {m['rre_mean']:.3f}° (median {m['rre_median']:.3f})  "
                f"RTE {m['rte_mean']:.3f}° (median {m['rte_median']:.3f})  AUC@5 {m['auc5']:.1f}  "
                f"SfM rate {m['sfm_rate']:.0f}%")
    p = metrics.get("pruning")
    if p and (p["n_planted"] or p["n_pruned"]):  # nothing planted, nothing pruned: the header's "pruned 0" says it
        say(f"  pruning: {pruning_words(p)}")


def pruning_words(p: dict) -> str:
    """The pruning line in words: precision with nothing pruned and recall with nothing planted are 0/0
    (``metrics.pruning_precision_recall`` returns 1 for them by convention), so they are said as n/a."""
    pruned, planted = p["n_pruned"], p["n_planted"]
    if not pruned and not planted:
        return "nothing planted, nothing pruned"
    if not pruned:
        return f"nothing pruned, {planted} planted views kept (precision n/a, recall 0.00)"
    if not planted:
        return f"{pruned} pruned, nothing planted (precision 0.00: every pruned view a scene view, recall n/a)"
    return f"{pruned} pruned, {planted} planted, precision {p['precision']:.2f}, recall {p['recall']:.2f}"


def _demo_clean_scene_note(results: dict, scene) -> str | None:
    """One line when G-MASt3R-SfM ends above MASt3R-SfM's RRE on a scene where GVP pruned nothing: why."""
    ours, base = results.get("g-mast3r-sfm"), results.get("mast3r-sfm")
    if ours is None or base is None or ours.gvp is None or ours.reconstruction.pruned.any():
        return None
    a, b = (r.metrics.get("paper", {}).get("rre_mean") for r in (ours, base))
    if a is None or b is None or not a > b:
        return None
    edges = int(ours.gvp.edge_pairs.sum())
    return (f"  note: GVP pruned nothing, but kept only the {edges} of {scene.n_pairs} pairs whose verified sum "
            f"passes {ours.gvp.config.conf_threshold:g}, and MSO ends each stage on its own rule: fewer matches, "
            f"another end point, RRE {a:.2f}° against {b:.2f}°"
            + (" — both well under 1°: not a failure of GVP" if max(a, b) < 1 else ""))


def _cmd_ablation(args) -> int:
    import time

    from .ablation import SUITE_FULL, SUITE_QUICK, run_ablation, write_ablation
    from .export import claimed_output_dir

    suite = SUITE_QUICK if args.quick else SUITE_FULL
    with claimed_output_dir(args.out, args.overwrite):  # refuse before minutes of work, not after
        t0 = time.perf_counter()
        config = _solver_config(args)
        runs = run_ablation(suite, config=config, device=args.device, progress=not args.quiet, workers=args.workers)
        seconds = time.perf_counter() - t0
        write_ablation(runs, args.out, seconds, overwrite=True, config=config)
    say((Path(args.out) / "ablation.md").read_text())
    return 0


def _claim_outputs(stack, args, inputs) -> None:
    """Claim ``--out`` (where the command has one) and COLMAP's scratch folder, which is replaced on every run:
    refuse one gmsfm-lite did not make, or one another run is using, before any work."""
    from .export import claimed_output_dir

    if getattr(args, "out", None):
        stack.enter_context(claimed_output_dir(args.out, args.overwrite, inputs=inputs))
    if not args.no_colmap:
        stack.enter_context(claimed_output_dir(args.workdir, overwrite=True, inputs=inputs))


def _cmd_compare(args) -> int:
    from contextlib import ExitStack

    from .compare import compare_dataset, table

    with ExitStack() as stack:
        _claim_outputs(stack, args, [args.dataset] + ([args.mix_in] if args.mix_in else []))
        rows = compare_dataset(args.dataset, max_side=args.max_side, max_images=args.max_images, mix_in=args.mix_in,
                               mix_count=args.mix_count, methods=args.methods, colmap=not args.no_colmap,
                               intrinsics=args.intrinsics, workdir=args.workdir, device=args.device,
                               progress=not args.quiet, workers=args.workers, config=_solver_config(args),
                               camera_mode=args.camera_mode, pairs=args.pairs)
    say(table(rows))
    solvers = [f"{m} {r['solver']['global_alignment']} / {r['solver']['bundle_adjustment']}"
               for m, r in rows.items() if "solver" in r]
    if solvers:  # --solver auto may have taken LM for Eq. 2 (focals left to it): say which ran
        say("solver, Eq. 1 / Eq. 2: " + ", ".join(solvers))
    if any("scene_views" in r["metrics"] for r in rows.values()):
        say("\nscene views only (without the mixed-in views):")
        say(table(rows, "scene_views"))
    for method, row in rows.items():
        if "pruning" in row:
            p = row["pruning"]
            quality = (f"precision {p['precision']:.2f}, recall {p['recall']:.2f}" if p["pruned"]
                       else f"precision n/a (nothing pruned), recall {p['recall']:.2f}")
            say(f"{method}: pruned {p['pruned']} views, {quality} against the mixed-in views")
    return 0


def _cmd_eth3d(args) -> int:
    from contextlib import ExitStack

    from .compare import eth3d, table

    with ExitStack() as stack:
        _claim_outputs(stack, args, [args.root])
        report = eth3d(args.root, args.scenes, max_side=args.max_side, out_dir=args.out, methods=args.methods,
                       colmap=not args.no_colmap, intrinsics=args.intrinsics, workdir=args.workdir, device=args.device,
                       progress=not args.quiet, workers=args.workers, config=_solver_config(args))
    say(f"{len(report['scenes'])} scene(s): {', '.join(report['scenes'])}")
    say(table(report["mean"]))
    if args.out:
        say(f"-> {args.out}/eth3d.md, eth3d.json")
    return 0


def _add_compare_options(p, intrinsics_default: str) -> None:
    from .pipeline import METHODS

    p.add_argument("--methods", nargs="+", default=["mast3r-sfm", "g-mast3r-sfm"], choices=sorted(METHODS))
    p.add_argument("--no-colmap", action="store_true", help="skip the COLMAP baseline")
    p.add_argument("--intrinsics", choices=["both", "gt", "auto", "guess"], default=intrinsics_default,
                   help="gt: front end and COLMAP use the true intrinsics; auto: our focal from the images beside "
                        "COLMAP's own prior and refinement (uncalibrated); both: gt, then auto; "
                        f"guess: 1.2 x image size / COLMAP self-calibrates (default {intrinsics_default})")
    p.add_argument("--max-side", type=number(int, 32), default=640,
                   help="working resolution, longest side in px (default 640)")
    p.add_argument("--workdir", default=".colmap-work",
                   help="COLMAP scratch folder, replaced on each run (default ./.colmap-work)")
    _add_solver_options(p)
    p.add_argument("--workers", type=number(int, 1), default=1,
                   help="2 or more: COLMAP runs beside our methods with WORKERS - 1 threads (default 1: one "
                        "after another); our results do not change")
    p.add_argument("--device", type=device, default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _cmd_demo(args) -> int:
    from .pipeline import run
    from .synthetic import load_saved_scene

    for name in args.scenes:
        scene = load_saved_scene(name)
        say(f"== scene '{name}' (data/synthetic/{name}.npz)")
        say(scene.summary())
        results = {}
        for method in args.methods:
            result = results[method] = run(scene, method=method, device=args.device, progress=not args.quiet)
            say(f"-- {method}: registered {result.reconstruction.n_registered}/{scene.n_views}, "
                f"pruned {int(result.reconstruction.pruned.sum())}, {result.timings['total']:.1f} s")
            _print_metrics(result.metrics)
        if (note := _demo_clean_scene_note(results, scene)) is not None:
            say(note)
        say()
    return 0


def build_parser() -> Parser:
    parser = Parser(prog="gmsfm-lite", description=(
        "G-MASt3R-SfM for teaching: synthetic MASt3R-like scenes, graph-based view pruning (GVP), "
        "multi-stage optimisation (MSO) and the paper's evaluation."))
    sub = parser.add_subparsers(dest="command", required=True)
    from . import cli_classroom, cli_real

    cli_real.add_commands(sub)  # predict: images -> scene file

    p = sub.add_parser("synth", help="generate a synthetic MASt3R-like scene file")
    p.add_argument("--list", action="store_true", help="list the presets and exit")
    p.add_argument("--preset", help="preset name (see --list)")
    p.add_argument("--seed", type=number(int, 0), default=0, help="random seed >= 0 (same seed, same scene)")
    p.add_argument("--views", type=number(int, 6, 400), help="override the number of scene views (6-400)")
    p.add_argument("--outliers", type=number(int, 0, 40), help="override the number of planted outlier views (0-40)")
    add_pairs(p, "override the pairs that get matches: 'complete' (the presets'), 'swin-W' (each view with the "
                 "next W it was taken after), 'retrieval-K' (its K most similar views + keyframes)")
    p.add_argument("--out", help="output scene file (.npz)")
    p.add_argument("--saved", metavar="DIR", help="rewrite the saved scenes and manifest in DIR")
    p.add_argument("--overwrite", action="store_true", help="replace an existing scene file (or saved scenes)")
    p.set_defaults(func=_cmd_synth)

    from .loops import CAPTURE_ORDER_MODES
    from .pipeline import METHODS

    p = sub.add_parser("run", help="reconstruct a scene file with one method")
    p.add_argument("scene", help="scene file (.npz, docs/scene-format.md)")
    p.add_argument("--method", default="g-mast3r-sfm", choices=sorted(METHODS))
    p.add_argument("--out", required=True, help="output directory (colmap/, points.ply, scene.glb, report.json)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--device", type=device, default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--ga-iterations", type=number(int, 0), help="global alignment iterations (default 500)")
    p.add_argument("--ba-iterations", type=number(int, 0),
                   help="bundle adjustment iterations, MSO's i_max for the staged methods (default 500)")
    _add_solver_options(p)
    p.add_argument("--conf-threshold", type=number(float, 0, low_open=True),
                   help="GVP: edge where the verified matches' confidences sum above this (> 0; default 1000, "
                        "MASt3R units)")
    p.add_argument("--separation-threshold", type=number(float, 0, low_open=True),
                   help="GVP: prune communities scoring above this (> 0; default 1.5)")
    p.add_argument("--capture-order", choices=CAPTURE_ORDER_MODES,
                   help="GVP's loop check: take the views' order (the file names') as the order the photos were "
                        "taken in: auto (default: where successive views overlap), yes, no")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("ablation", help="the paper's ablation (Table 2, Table 1, Fig. 5) on a synthetic suite")
    p.add_argument("--out", required=True, help="output directory (ablation.md, ablation.json, fig5_mso_vs_ba.png)")
    p.add_argument("--quick", action="store_true", help="2 scenes instead of 10 (for CI)")
    p.add_argument("--workers", type=number(int, 1), default=1,
                   help="scenes run at once, one process each (default 1; the results do not change)")
    _add_solver_options(p)
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    p.add_argument("--device", type=device, default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_ablation)

    p = sub.add_parser("compare", help="our methods vs COLMAP on a real dataset with ground truth")
    p.add_argument("dataset", help="Middlebury folder/par file, ETH3D scene, COLMAP dataset folder")
    p.add_argument("--max-images", type=number(int, 1), default=50,
                   help="more images: every second one (paper protocol)")
    p.add_argument("--mix-in", help="another dataset whose views are mixed in as planted outliers")
    p.add_argument("--mix-count", type=number(int, 1), default=3, help="how many views to mix in (default 3)")
    _add_compare_options(p, "both")  # the calibrated pair and the uncalibrated one
    add_camera_mode(p, "which views share a camera in our front end: 'auto' (same file size and EXIF camera; "
                       "default), 'single', 'per-image' (as predict --camera-mode)")
    add_pairs(p, "the pairs our front end matches (as predict --pairs; COLMAP matches every pair)")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("eth3d", help="the paper's ETH3D protocol over the scenes under --root (Table 1 style)")
    p.add_argument("--root", required=True, help="folder holding ETH3D scenes (SCENE/images/dslr_images_undistorted, ...)")
    p.add_argument("--scenes", nargs="+", help="scene names (default: every scene found)")
    p.add_argument("--out", help="write eth3d.md and eth3d.json here")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output directory")
    _add_compare_options(p, "gt")  # the paper's Table 1: calibrated
    p.set_defaults(func=_cmd_eth3d)

    p = sub.add_parser("demo", help="the quick-start demo: the methods on saved synthetic scenes")
    p.add_argument("--scenes", nargs="+", default=["orbit-clean", "orbit-outliers"], help="saved synthetic scenes")
    p.add_argument("--methods", nargs="+", default=["mast3r-sfm", "g-mast3r-sfm"], choices=sorted(METHODS))
    p.add_argument("--device", type=device, default="cpu", help="torch device: cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_demo)

    cli_classroom.add_commands(sub)  # classroom build / grade: student edition, autograder, grades (nbgrader)
    return parser


#: OS errors about the storage rather than a path (they often come without a file name)
_STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS}


def main(argv: list[str] | None = None) -> int:
    """Run one command. Exit codes: 0 done, 2 bad input (one line on stderr), 130 interrupted (Ctrl-C),
    143 terminated (SIGTERM), 1 a bug, 141 stdout closed early.

    Bad input of any kind ends in one line naming the problem: GmsfmError (the
    package's own checks) and OSError on a named path (or a full disk) exit with 2.
    Anything else is a bug of this package, not of the input: one line asking for a
    report, the traceback only with GMSFM_LITE_TRACEBACK=1, exit 1 (so scripts can
    tell the two apart). This module imports nothing heavy (``gmsfm_lite`` loads its
    names lazily), so the handler below is in place before torch loads: Ctrl-C in the
    first second is one line too.
    """
    if hasattr(sys.stdout, "reconfigure"):  # a name the terminal's encoding lacks is escaped, not a crash
        sys.stdout.reconfigure(errors="backslashreplace")
    if signal.getsignal(signal.SIGINT) is _quit_on_ctrl_c:  # from here on Ctrl-C cleans up (KeyboardInterrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with stop_signals():
            try:
                args = build_parser().parse_args(argv)
            except SystemExit as exc:  # --help, or a bad option that the parser has reported in one line
                return int(exc.code or 0)
            with warnings_to_stderr():
                code = args.func(args)
            sys.stdout.flush()  # a closed pipe (| head) shows up here, not in the interpreter's exit
            return code
    except GmsfmError as exc:
        stderr_line("error", exc)
        return 2
    except Terminated:
        stderr_line("error", "terminated (SIGTERM); no half-written output was left")
        return 143
    except KeyboardInterrupt:
        stderr_line("error", "interrupted (Ctrl-C); no half-written output was left")
        return 130
    except BrokenPipeError:  # the reader of stdout went away: stop quietly, as a tool killed by SIGPIPE does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing left to flush at exit
        return 141
    except OSError as exc:
        if exc.filename is None and exc.errno not in _STORAGE_ERRNOS:  # not about the user's paths or disk
            return _internal_error(exc)
        paths = f"{exc.filename} -> {exc.filename2}" if exc.filename2 else exc.filename
        stderr_line("error", f"{paths}: {exc.strerror or exc}" if paths else f"{exc.strerror or exc}")
        return 2
    except Exception as exc:
        return _internal_error(exc)


def _internal_error(exc: Exception) -> int:
    if os.environ.get("GMSFM_LITE_TRACEBACK"):
        raise exc
    stderr_line("internal error", f"{type(exc).__name__}: {exc} -- this is a bug of gmsfm-lite, please report it "
                                  "(GMSFM_LITE_TRACEBACK=1 shows the traceback)")
    return 1


if __name__ == "__main__":
    sys.exit(main())
