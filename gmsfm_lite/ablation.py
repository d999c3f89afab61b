"""The paper's experiments on a fixed synthetic suite: Table 2, a Table 1 and Fig. 5.

``gmsfm-lite ablation --out DIR`` runs every method on every scene of the suite and
writes ``DIR/ablation.md``, ``DIR/ablation.json`` and ``DIR/fig5_mso_vs_ba.png``.

* **Table 2** — view selection {Random, Ours} x {without GVP, with GVP}: mean RRE,
  mean RTE, AUC@5, SfM rate (paper protocol: pruned views are unregistered).
* **Table 1** — MASt3R-SfM, MASt3R-SfM + GVP, G-MASt3R-SfM.
* **MSO vs single-stage BA** — the final e_rep of G-MASt3R-SfM against
  MASt3R-SfM + GVP: the same GVP, the same GA start, the same 500 iterations.
* **Fig. 5** — e_rep against iteration on one scene, MSO's stages shaded.

Metrics are means over scenes (each scene's mean over its pairs), as the paper
averages over ETH3D scenes. Within a scene, GVP and GA are computed once and
shared by the methods that use them (they are deterministic), which is why one
scene costs far less than six full runs.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .errors import ConfigError
from .metrics import evaluate
from .parallel import map_in_workers, worker_processes
from .pipeline import METHODS, PipelineConfig, RunResult, align, finish, optimiser_inputs, prepare, refine
from .synthetic import preset, synthesize

#: (preset, seed) of the suites: scenes with planted sky views and non-overlap matches.
SUITE_FULL: tuple[tuple[str, int], ...] = tuple((name, seed) for name in ("orbit-outliers", "courtyard-outliers")
                                                for seed in range(5))
SUITE_QUICK: tuple[tuple[str, int], ...] = (("orbit-outliers", 0), ("courtyard-outliers", 0))

TABLE2 = (  # (view selection, GVP, method)
    ("Random", False, "mast3r-sfm+mso-random"),
    ("Random", True, "g-mast3r-sfm-random"),
    ("Ours", False, "mast3r-sfm+mso"),
    ("Ours", True, "g-mast3r-sfm"),
)
TABLE1 = ("mast3r-sfm", "mast3r-sfm+gvp", "g-mast3r-sfm")
ALL_METHODS = tuple(dict.fromkeys(TABLE1 + tuple(m for *_, m in TABLE2)))
FIG5_SCENE = 0  # index in the suite of the scene drawn in Fig. 5


@dataclass
class SceneRuns:
    """Everything measured on one scene."""

    name: str
    seed: int
    metrics: dict  # method -> evaluate() dict
    final_error: dict  # method -> e_rep after optimisation (px)
    seconds: dict  # method -> seconds of its own steps (shared GVP/GA counted once, in the first; a done run: its total)
    traces: dict  # method -> e_rep per iteration
    mso_runs: list  # G-MASt3R-SfM's sub-problem runs (stage, group, first iteration, length)


def run_scene(name: str, seed: int, config: PipelineConfig = PipelineConfig(), device=None,
              methods=ALL_METHODS, done: dict[str, RunResult] | None = None) -> SceneRuns:
    """Every method on one synthetic scene, sharing GVP and GA between methods.

    Args:
        name, seed: the scene, ``synthesize(preset(name), seed)``.
        config: every setting; the same for all methods.
        methods: which of :data:`ALL_METHODS` to run.
        done: runs already made on this very scene with this config (``gm.run``, e.g. a
            notebook's), by method. They are taken as they are, not run again, and lend their
            GVP and GA to the other methods (GVP and GA are deterministic, so nothing changes).
    """
    scene, _ = synthesize(preset(name), seed)
    done = dict(done or {})
    shared: dict[bool, tuple] = {}
    for method, result in done.items():
        if method not in METHODS or result.method != method or len(result.reconstruction.cam_from_world) != scene.n_views:
            raise ConfigError(f"done[{method!r}] is not a {method!r} run of {name} seed {seed} "
                              f"({scene.n_views} views)")
        shared[result.gvp is not None] = (result.gvp, *optimiser_inputs(scene, result.gvp), result.alignment)
    metrics, final, seconds, traces, mso_runs = {}, {}, {}, {}, []
    for method in methods:
        spec = METHODS[method]
        t0 = time.perf_counter()
        if method in done:
            result = done[method]
            metrics[method], history, seconds[method] = result.metrics, result.history, result.timings["total"]
        else:
            if spec.gvp not in shared:
                gvp_result, corr, pruned, _ = prepare(scene, spec, config)
                alignment, gvp_result, corr, _, _ = align(scene, config, gvp_result, corr, pruned, device, warn=False)
                shared[spec.gvp] = (gvp_result, corr, pruned, alignment)
            gvp_result, corr, pruned, alignment = shared[spec.gvp]
            adjuster, history = refine(scene, spec, config, gvp_result, corr, alignment, device)
            metrics[method] = evaluate(finish(scene, alignment, adjuster, pruned), scene)
            seconds[method] = time.perf_counter() - t0
        final[method] = history["ba_final_error"]
        traces[method] = history["ba_error"]
        if method == "g-mast3r-sfm":
            mso_runs = history["mso"]["runs"]
    return SceneRuns(name, seed, metrics, final, seconds, traces, mso_runs)


def _halves(methods) -> list[tuple]:
    """The methods split by whether they use GVP: the two halves share nothing but the scene."""
    return [h for h in (tuple(m for m in methods if not METHODS[m].gvp), tuple(m for m in methods if METHODS[m].gvp)) if h]


def _joined(parts: list[SceneRuns], methods) -> SceneRuns:
    """One scene's :class:`SceneRuns` from the runs of its halves, in the order of ``methods``."""
    def joined(key: str) -> dict:
        values = {m: v for part in parts for m, v in getattr(part, key).items()}
        return {m: values[m] for m in methods}

    mso_runs = next((part.mso_runs for part in parts if "g-mast3r-sfm" in part.metrics), [])
    return SceneRuns(parts[0].name, parts[0].seed, joined("metrics"), joined("final_error"), joined("seconds"),
                     joined("traces"), mso_runs)


def run_ablation(suite=SUITE_FULL, config: PipelineConfig = PipelineConfig(), device=None,
                 progress: bool = True, done: dict | None = None, workers: int = 1,
                 methods=ALL_METHODS) -> list[SceneRuns]:
    """:func:`run_scene` for every scene of the suite, in the suite's order.

    Args:
        done: ``{(name, seed): {method: RunResult}}`` — runs already made (see :func:`run_scene`).
        methods: which of :data:`ALL_METHODS` to run on every scene.
        workers: processes that run at once (1: everything here, one scene after another).
            With more, each scene is split in two — the methods with GVP and those without,
            which share nothing — and the halves go to the session's pool of ``workers``
            processes (:func:`~gmsfm_lite.parallel.worker_pool`), the halves with the most left
            to run first (a half's ``done`` runs travel with it). Every run is deterministic,
            so the numbers are the same as with ``workers=1``.
    """
    workers = worker_processes(workers)   # never more processes than the cores can run on torch's threads
    done = done or {}
    suite = [tuple(s) for s in suite]
    results: dict[tuple, SceneRuns] = {}
    bar = tqdm(total=len(suite), desc="ablation", disable=not progress)
    if workers > 1:
        tasks = [(s, half, {m: r for m, r in done.get(s, {}).items() if m in half} or None)
                 for s in suite for half in _halves(methods)]
        tasks.sort(key=lambda task: -(len(task[1]) - len(task[2] or ())))   # the most work first
        parts = map_in_workers(run_scene, [(*s, config, device, half, half_done) for s, half, half_done in tasks],
                               workers)
        for s in suite:
            results[s] = _joined([part for (t, *_), part in zip(tasks, parts) if t == s], methods)
            bar.update()
    else:
        for s in suite:
            results[s] = run_scene(*s, config, device, methods, done.get(s))
            bar.update()
    bar.close()
    return [results[s] for s in suite]


def _mean(runs: list[SceneRuns], method: str, protocol: str, key: str) -> float:
    values = [r.metrics[method][protocol][key] for r in runs]
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def summarise(runs: list[SceneRuns]) -> dict:
    """The tables and checks as numbers (what ablation.json holds).

    Works with any subset of the methods; a check whose methods were not run is NaN.
    """
    keys = ("rre_mean", "rte_mean", "auc5", "sfm_rate")
    methods = [m for m in ALL_METHODS if runs and all(m in r.metrics for r in runs)]
    table = {m: {k: _mean(runs, m, "paper", k) for k in keys} for m in methods}
    scene_views = {m: {k: _mean(runs, m, "scene_views", k) for k in keys} for m in methods}
    nan = {k: float("nan") for k in keys}
    mso_better = [r.final_error["g-mast3r-sfm"] <= r.final_error["mast3r-sfm+gvp"] for r in runs
                  if {"g-mast3r-sfm", "mast3r-sfm+gvp"} <= set(r.final_error)]
    ours, ours_nogvp = table.get("g-mast3r-sfm", nan), table.get("mast3r-sfm+mso", nan)
    return {
        "scenes": [f"{r.name} seed {r.seed}" for r in runs],
        "paper_protocol": table,
        "scene_views": scene_views,
        "final_error_px": {m: [r.final_error[m] for r in runs] for m in methods},
        "mso_final_error_le_single_stage": {"count": int(sum(mso_better)), "of": len(mso_better),
                                            "fraction": float(np.mean(mso_better)) if mso_better else float("nan")},
        "gvp_factor": {"rre": ours_nogvp["rre_mean"] / ours["rre_mean"], "rte": ours_nogvp["rte_mean"] / ours["rte_mean"]},
        "seconds_per_scene": float(np.mean([sum(r.seconds.values()) for r in runs])) if runs else float("nan"),
    }


def markdown(summary: dict, seconds_total: float, solver: dict | None = None) -> str:
    """ablation.md: Table 2, the Table 1-style comparison, the MSO check (and the solvers, if given)."""
    t = summary["paper_protocol"]
    lines = [
        "# Ablation on the synthetic suite",
        "",
        f"{len(summary['scenes'])} scenes ({', '.join(summary['scenes'])}), each with planted sky views and "
        "MASt3R-like matches between non-overlapping pairs. Means over scenes; paper protocol "
        "(a pruned view is unregistered: it lowers the SfM rate and counts as a failure in AUC).",
        "",
        "## Table 2: view selection and pruning",
        "",
        "| View selection | GVP | RRE ° | RTE ° | AUC@5 | SfM rate % |",
        "|---|---|---|---|---|---|",
    ]
    for selection, with_gvp, method in TABLE2:
        m = t[method]
        lines.append(f"| {selection} | {'✓' if with_gvp else ''} | {m['rre_mean']:.3f} | {m['rte_mean']:.3f} | "
                     f"{m['auc5']:.1f} | {m['sfm_rate']:.0f} |")
    lines += ["", "## Table 1-style comparison", "", "| Method | RRE ° | RTE ° | AUC@5 | SfM rate % |", "|---|---|---|---|---|"]
    names = {"mast3r-sfm": "MASt3R-SfM", "mast3r-sfm+gvp": "MASt3R-SfM + GVP", "g-mast3r-sfm": "G-MASt3R-SfM"}
    for method in TABLE1:
        m = t[method]
        lines.append(f"| {names[method]} | {m['rre_mean']:.3f} | {m['rte_mean']:.3f} | {m['auc5']:.1f} | {m['sfm_rate']:.0f} |")
    sv = summary["scene_views"]
    lines += ["", "Scene views only (planted views left out of the evaluation):", "",
              "| Method | RRE ° | RTE ° | AUC@5 |", "|---|---|---|---|"]
    for method in ALL_METHODS:
        m = sv[method]
        lines.append(f"| {method} | {m['rre_mean']:.3f} | {m['rte_mean']:.3f} | {m['auc5']:.1f} |")
    b = summary["mso_final_error_le_single_stage"]
    g = summary["gvp_factor"]
    lines += [
        "",
        "## Checks",
        "",
        f"- With GVP vs without (view selection \"Ours\"): RRE {g['rre']:.1f}x lower, RTE {g['rte']:.1f}x lower.",
        f"- MSO's final e_rep <= single-stage BA's (same GVP, same GA start, the same iteration budget): "
        f"{b['count']}/{b['of']} scenes ({100 * b['fraction']:.0f} %).",
        "",
        "![Fig. 5](fig5_mso_vs_ba.png)",
        "",
        f"Run time: {seconds_total:.0f} s."
        + (f" Solvers: global alignment (Eq. 1) {solver['global_alignment']}, bundle adjustment (Eq. 2) "
           f"{solver['bundle_adjustment']}; Eq. 1's scale gauge {solver['scale_gauge']}." if solver else ""),
        "",
    ]
    return "\n".join(lines)


def write_ablation(runs: list[SceneRuns], out_dir, seconds_total: float, overwrite: bool = False,
                   config: PipelineConfig = PipelineConfig()) -> Path:
    """ablation.md, ablation.json and the Fig. 5 PNG, written atomically into ``out_dir``.

    ``config`` is the one the runs used: ablation.json records its solvers.
    """
    from .export import atomic_output_dir, to_jsonable
    from .figures import mso_trace

    summary = summarise(runs)
    fig_run = runs[min(FIG5_SCENE, len(runs) - 1)]
    out_dir = Path(out_dir)
    solver = {"global_alignment": config.alignment.solver, "bundle_adjustment": config.ba.solver,
              "scale_gauge": config.alignment.gauge}
    with atomic_output_dir(out_dir, overwrite) as tmp:
        (tmp / "ablation.md").write_text(markdown(summary, seconds_total, solver))
        payload = {"summary": summary, "seconds_total": seconds_total, "solver": solver,
                   "fig5": {"scene": f"{fig_run.name} seed {fig_run.seed}", "mso": fig_run.traces["g-mast3r-sfm"],
                            "single_stage": fig_run.traces["mast3r-sfm+gvp"], "mso_runs": fig_run.mso_runs}}
        (tmp / "ablation.json").write_text(json.dumps(to_jsonable(payload), indent=1, allow_nan=False) + "\n")
        fig = mso_trace(fig_run.traces["g-mast3r-sfm"], fig_run.mso_runs, fig_run.traces["mast3r-sfm+gvp"],
                             title=f"{fig_run.name} seed {fig_run.seed}")
        fig.savefig(tmp / "fig5_mso_vs_ba.png", dpi=120)
    return out_dir
