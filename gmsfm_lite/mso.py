"""Multi-Stage Optimization (MSO), the paper's §3.3.

After GVP and global alignment, bundle adjustment (Eq. 2) runs in stages whose
scope grows from local to global consistency, using the scene graph's communities:

* **Local** — each community on its own: only pairs inside the community, one
  of its views holding its pose. The communities share no parameter and no
  term, so they are optimised together in one sub-problem (the same as one after
  another, and one iteration counts once); with LM one after another, each in its
  context (below).
* **Neighbor** — each community with the views of its adjacent communities
  (``Adj(C_i)``: communities joined to it by a graph edge), one sub-problem per
  community. If that is more than half the views, ``round(N/2)`` are used: the
  community's own views, topped up with a uniform random sample (seeded) of its
  neighbours' views — drawn first from those that share an edge with the
  community, since views that do not touch it would bring no pair across. A
  community that alone holds ``round(N/2)`` views or more gives its neighbours
  their share of the cap (as a uniform sample of all the target views would,
  at least one view) and fills the rest with its own views, those next to the
  neighbour views drawn first: every Neighbor sub-problem holds a pair across.
  ``MSOConfig(neighbor_views="touching")`` keeps only the neighbours' views that
  share an edge with the community (not the default: ``docs/mso.md`` measures both).
* **Global** — all views, the GA anchor holding its pose.

Each sub-problem runs until converged, then the next; after Global the cycle
returns to Local, until ``i_max`` iterations (of every stage, all counted) are spent.
The paper does not say in which stage the budget may run out; here the run always
ends with Global (a reconstruction should end globally consistent): a Local or
Neighbor run starts only if, after keeping a Global stage as long as the last one
(at least k + l) in reserve, k + l iterations remain for it, and it may not eat
into that reserve; a Global stage that could not be followed by a whole cycle
takes the rest of the budget.

**Convergence** (the paper's "ratio e^j < δ"): with the stage's e_rep history,
``e^j = mean(last k) / mean(the l before them)`` tends to 1 at convergence, never
below δ = 0.01, so the rule used is the relative decrease ``1 − e^j < δ`` (an
increase also ends the stage). k = 5, l = 10, δ = 0.01, i_max = 500 (paper).

With Levenberg–Marquardt as the inner optimiser (``BAConfig(solver="lm")``), one
LM iteration counts as one iteration of ``i_max``, and a stage's history is
averaged over k = l = 1 (``MSOConfig.lm_k``, ``lm_l``): an LM iteration lowers the
cost monotonically, there is no step noise to average away, and a stage that
converges in 3–5 iterations could never fill windows of 5 + 10. A stage ends when
an iteration lowers its e_rep by less than δ, or when LM itself stops. The cycle
Local → Neighbor → Global is repeated until a Global stage ends less than δ below
the previous cycle's Global stage (another cycle would not pay), or ``i_max`` is
spent; that last Global stage then goes on until LM itself stops, so that the run ends
converged, as Adam's closing Global stage ends on the rest of the budget (e_rep, which
counts every wrong match, falls by under δ per iteration while the poses still drift).
With LM every Local and Neighbor run is held in its context (``MSOConfig.lm_context``):
it also keeps its views' matches with the views outside it, those views held where
they are, so Local runs one community after another. LM solves each sub-problem to
its minimum, and a sub-problem's own pairs may not fix what its views share with the
rest: on a long street a Neighbor run without them moved its boundary views, the pairs
it left out ended 60–150 px off and the run in a wrong minimum; where each view has
its own focal, a community of views that look one way ran its focals 60–75 % off in
Local. Held in context, such a run can only lower Eq. 2 over all matches.
``docs/mso.md`` gives the reasons and the measurements.

Learning rate: one Adam state for the whole run (``optim.LazyAdam``): only the
rows of the active sub-problem step, and each keeps its moments between stages,
so a stage change neither kicks parameters nor needs a new warm-up. The cosine
decay follows the total count ``i`` over ``i_max``, so late stages take small
steps, as single-stage BA does at its end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from tqdm.auto import tqdm

from .bundle_adjustment import BundleAdjuster
from .errors import ConfigError
from .optim import cosine_lr

STAGES = ("local", "neighbor", "global")
NEIGHBOR_VIEWS = ("adjacent", "touching")


@dataclass(frozen=True)
class MSOConfig:
    """MSO's parameters (all four are the paper's values)."""

    k: int = 5
    l: int = 10
    delta: float = 0.01
    i_max: int = 500
    neighbor_fraction: float = 0.5  # round(N * 0.5) views at most in a Neighbor sub-problem
    record_global_error: bool = True  # e_rep over all views after every iteration (Fig. 5); costs a forward pass
    seed: int = 0
    lm_k: int = 1  # k and l when the inner optimiser is LM (module docstring)
    lm_l: int = 1
    # which views of the adjacent communities a Neighbor sub-problem holds: "adjacent" (all, the
    # paper's Adj(C_i)) or "touching" (only those sharing an edge with the community)
    neighbor_views: str = "adjacent"
    lm_context: bool = True  # with LM, Local and Neighbor runs keep their pairs to outside views, held (docstring)

    def __post_init__(self):
        if min(self.k, self.l, self.lm_k, self.lm_l) < 1:
            raise ConfigError(f"k, l, lm_k and lm_l must be >= 1, got k={self.k}, l={self.l}, "
                              f"lm_k={self.lm_k}, lm_l={self.lm_l}")
        if self.delta <= 0:
            raise ConfigError(f"delta must be > 0, got {self.delta}")
        if self.i_max < 0:
            raise ConfigError(f"i_max must be >= 0, got {self.i_max}")
        if self.neighbor_views not in NEIGHBOR_VIEWS:
            raise ConfigError(f"neighbor_views must be one of {NEIGHBOR_VIEWS}, got {self.neighbor_views!r}")
        if not 0 < self.neighbor_fraction <= 1:
            raise ConfigError(f"neighbor_fraction must lie in (0, 1], got {self.neighbor_fraction}")


def converged(errors, k: int = 5, l: int = 10, delta: float = 0.01) -> bool:
    """True once ``1 − mean(errors[-k:]) / mean(errors[-k-l:-k]) < delta`` (needs k + l values)."""
    if len(errors) < k + l:
        return False
    last = float(np.mean(errors[-k:]))
    before = float(np.mean(errors[-(k + l):-k]))
    if before <= 0:
        return True
    return 1.0 - last / before < delta


@dataclass
class SubProblem:
    """One BA run of a stage.

    Attributes:
        stage: "local", "neighbor" or "global".
        group: the community it serves (-1 for Global and for a Local sub-problem of them all).
        blocks: view sets whose *internal* pairs enter Eq. 2 (Local: each community; else one set).
        fixed: views whose pose is held (one per block in Local).
    """

    stage: str
    group: int
    blocks: list[list[int]]
    fixed: list[int]

    @property
    def views(self) -> list[int]:
        return sorted(v for block in self.blocks for v in block)

    def rows(self, adjuster: BundleAdjuster, context: bool = False) -> np.ndarray:
        """The adjuster's match rows inside the blocks; with ``context`` (one block only) also those
        between the block's views and the views outside it, which the run does not free."""
        if context:
            if len(self.blocks) != 1:
                raise ConfigError("context rows need a sub-problem of one block")
            return adjuster.rows_touching(self.blocks[0]).astype(np.int64)
        return np.concatenate([adjuster.rows_within(block) for block in self.blocks]).astype(np.int64)


def _one_per_block(sub: SubProblem) -> list[SubProblem]:
    """``sub`` as one sub-problem per block (Local's communities, each then run in its context)."""
    if len(sub.blocks) == 1:
        return [sub]
    return [SubProblem(sub.stage, g, [block], [v for v in sub.fixed if v in block]) for g, block in enumerate(sub.blocks)]


def _hub(views, graph: nx.Graph) -> int:
    """The view with the largest summed edge weight inside ``views`` (ties: smallest index)."""
    sub = graph.subgraph(views)
    return max(sorted(views), key=lambda v: sub.degree(v, weight="weight"))


def _draw(rng: np.random.Generator, first: list[int], then: list[int], n: int) -> list[int]:
    """``n`` views drawn uniformly without replacement, from ``first`` before any of ``then``."""
    picked = rng.choice(first, min(n, len(first)), replace=False).tolist()
    if n > len(picked):
        picked += rng.choice(then, n - len(picked), replace=False).tolist()
    return picked


def plan_stages(groups: list[list[int]], graph: nx.Graph, anchor: int, n_views: int,
                config: MSOConfig = MSOConfig()) -> dict[str, list[SubProblem]]:
    """The sub-problems of each stage for the view groups (communities or Random groups).

    Args:
        groups: disjoint lists of views (the views being reconstructed).
        graph: scene graph whose edges define adjacency between groups.
        anchor: the global gauge view (held in Global, and wherever it takes part).
        n_views: N, for the Neighbor cap round(N/2).

    Every sub-problem holds one pose per connected piece of its views (the anchor
    where it is in the piece, else the piece's best-connected view): only internal
    pairs enter a sub-problem, so a piece without a held view would float freely.
    """
    rng = np.random.default_rng(config.seed)
    member = {v: g for g, views in enumerate(groups) for v in views}
    everyone = sorted(member)

    def hold(views):
        pieces = nx.connected_components(graph.subgraph(views))
        return sorted(anchor if anchor in piece else _hub(sorted(piece), graph) for piece in pieces)

    plan = {"local": [SubProblem("local", -1, [sorted(g) for g in groups],
                                 [v for g in groups for v in hold(g)])], "neighbor": [], "global": []}
    adjacent: dict[int, set[int]] = {g: set() for g in range(len(groups))}
    for u, v in graph.edges:
        if u in member and v in member and member[u] != member[v]:
            adjacent[member[u]].add(member[v])
            adjacent[member[v]].add(member[u])
    cap = max(2, int(round(n_views * config.neighbor_fraction)))  # a pair needs two views
    for g, own in enumerate(groups):
        if not adjacent[g]:
            continue  # an isolated group has no neighbours to become consistent with
        others = sorted(v for h in sorted(adjacent[g]) for v in groups[h])
        # neighbour views that share an edge with the community come first: a sample of views
        # that do not touch it would carry no cross pair at all
        touching = [v for v in others if any(graph.has_edge(v, u) for u in own)]
        rest = [v for v in others if v not in touching]
        if config.neighbor_views == "touching":
            others, rest = touching, []
        if len(own) + len(others) <= cap:
            views = sorted(own + others)
        elif len(own) < cap:
            views = sorted(own + _draw(rng, touching, rest, cap - len(own)))
        else:
            # the community alone fills the cap: keeping only its views would leave the stage no
            # pair across. The neighbours get their share of a uniform sample of the target views,
            # the community the rest, drawn first among its views next to the neighbours drawn
            share = min(max(int(round(cap * len(others) / (len(own) + len(others)))), 1), cap - 1)
            theirs = _draw(rng, touching, rest, share)
            near = [v for v in own if any(graph.has_edge(v, u) for u in theirs)]
            views = sorted(theirs + _draw(rng, near, [v for v in own if v not in near], cap - share))
        plan["neighbor"].append(SubProblem("neighbor", g, [views], hold(views)))
    plan["global"].append(SubProblem("global", -1, [everyone], hold(everyone)))
    return plan


@dataclass
class MSOTrace:
    """Per-iteration record of an MSO run (for the paper's Fig. 5).

    Attributes:
        stage: stage name of each iteration.
        group: group index of each iteration (-1 for Local and Global).
        stage_error: e_rep over the sub-problem's matches, before the step.
        global_error: e_rep over all matches after the step (empty if not recorded).
        runs: (stage, group, first iteration, number of iterations) of each sub-problem run.
    """

    stage: list[str] = field(default_factory=list)
    group: list[int] = field(default_factory=list)
    stage_error: list[float] = field(default_factory=list)
    global_error: list[float] = field(default_factory=list)
    runs: list[tuple[str, int, int, int]] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"stage": self.stage, "group": self.group, "stage_error": self.stage_error,
                "global_error": self.global_error, "runs": [list(r) for r in self.runs]}


class _AllViewError:
    """e_rep over all matches after each step of one sub-problem run, without a full pass per step.

    A match whose two views are both outside the run does not change during it (its
    poses, focals and depths are not stepped): its error is summed once. The run's own
    matches are evaluated anyway: their error before step t + 1 is their error after
    step t. Only the matches between the run's views and the rest need a pass per step.
    """

    def __init__(self, adjuster: BundleAdjuster, rows: np.ndarray, views: list[int]):
        self.adjuster, self.rows, self.n = adjuster, rows, len(adjuster.corr)
        outside = adjuster.rows_within(sorted(set(adjuster.views.tolist()) - set(views)))
        cross = np.ones(self.n, bool)
        cross[rows] = cross[outside] = False
        self.cross = np.flatnonzero(cross)
        self.constant = self._sum(outside)
        self.cross_sums: list[float] = []

    def _sum(self, rows) -> float:
        return self.adjuster.mean_error(rows) * len(rows) if len(rows) else 0.0

    def after_step(self):
        self.cross_sums.append(self._sum(self.cross))

    def trace(self, history: list[float]) -> list[float]:
        """All-view e_rep after each step, given the run's own e_rep before each step."""
        own = history[1:] + [self.adjuster.mean_error(self.rows)] if history else []
        return [(e * len(self.rows) + c + self.constant) / self.n for e, c in zip(own, self.cross_sums)]


def multi_stage_optimize(adjuster: BundleAdjuster, plan: dict[str, list[SubProblem]], config: MSOConfig = MSOConfig(),
                         progress: bool = False) -> MSOTrace:
    """Run MSO on ``adjuster`` (its parameters are refined in place) and return the trace."""
    trace = MSOTrace()
    base_lr = adjuster.config.lr
    lm = adjuster.config.solver == "lm"
    k, l = (config.lm_k, config.lm_l) if lm else (config.k, config.l)
    previous_global = float("inf")  # e_rep at the end of the last cycle's Global stage (LM's end of the run)
    i = 0
    last_global = k + l  # the shortest a Global stage can be
    bar = tqdm(total=config.i_max, desc="MSO (Eq. 2 by stages)", disable=not progress, leave=False)

    def run(sub: SubProblem, rows: np.ndarray, stop, budget: int) -> list[float]:
        """One run of ``sub`` (at most ``budget`` iterations), recorded in the trace."""
        nonlocal i
        start = i

        def lr(step):
            return cosine_lr(base_lr, start + step, config.i_max)

        record = _AllViewError(adjuster, rows, sub.views) if config.record_global_error else None

        def on_step(_err):
            trace.stage.append(sub.stage)
            trace.group.append(sub.group)
            if record is not None:
                record.after_step()
            bar.update(1)

        history = adjuster.optimize(budget, rows=rows, free_views=sub.views, fixed_views=sub.fixed,
                                    lr=lr, stop=stop, on_step=on_step)
        trace.stage_error.extend(history)
        if record is not None:
            trace.global_error.extend(record.trace(history))
        trace.runs.append((sub.stage, sub.group, start, len(history)))
        i += len(history)
        return history

    done = False
    while i < config.i_max and not done:
        spent_this_cycle = 0
        for stage in STAGES:
            context = lm and config.lm_context and stage != "global"
            subs = [part for sub in plan[stage] for part in (_one_per_block(sub) if context else [sub])]
            for sub in subs:
                if i >= config.i_max:
                    break
                if stage != "global" and config.i_max - i - last_global < k + l:
                    break  # no room for a run that could converge: the rest goes to the closing Global
                rows = sub.rows(adjuster, context=context)
                if len(rows) == 0:
                    continue
                # the run ends globally consistent: a Global stage that could not be followed by a
                # whole cycle plus another Global stage takes the rest of the budget
                final = stage == "global" and config.i_max - i <= 2 * last_global
                stop = None if final else (lambda h: converged(h, k, l, config.delta))
                # Local and Neighbor runs leave the closing Global stage its share of the budget
                budget = config.i_max - i - (0 if stage == "global" else last_global)
                history = run(sub, rows, stop, budget)
                spent_this_cycle += len(history)
                if stage == "global" and not final:
                    last_global = max(len(history), k + l)
                if lm and stage == "global":  # LM: stop once a whole cycle no longer lowers the error by δ
                    end = adjuster.mean_error(rows)
                    done = 1.0 - end / previous_global < config.delta
                    previous_global = end
                    if done and not final and i < config.i_max:
                        # and end as Adam's closing Global does, converged: LM goes on to its own stop.
                        # e_rep falling by under δ per iteration is blind to a slow drift of the poses
                        # (docs/mso.md: on a 176-view street RRE 1.0° there, 0.43° converged)
                        run(sub, rows, None, config.i_max - i)
        if spent_this_cycle == 0:
            break  # nothing left to optimise
    bar.close()
    return trace
