"""Exercises: the student writes one small piece of the method, a check compares it with the library's.

Each notebook has exercise cells (notebook NN, exercise k: key ``"NN.k"``). The student writes a
function; the check cell right after it calls :func:`check` with that function and a few of the
notebook's variables. The check

* runs the student's function and the library's own function (the *reference*) on the notebook's
  scene and on inputs drawn afresh at every call, so a hard-coded answer fails;
* on a difference, looks for the likely mistakes of that exercise: each :class:`Mistake` computes what
  the mistake would give, and if the student's answer is that, its hint is shown (a missing
  confidence weight, degrees against radians, the log's base, the wrong window, ...); then for
  generic ones (a wrong shape, a flipped sign, a constant answer);
* prints its verdict — a pass on stdout; a failure or "not implemented yet" on stderr, without
  raising, so "Run all" goes on to the end. nbgrader scores a check cell 0 when it printed to
  stderr (``gmsfm_lite.classroom``, ``docs/classroom.md``).

:func:`evaluate` does the same and returns a :class:`CheckResult` instead of printing; the tests
call it. ``EXERCISES`` lists every exercise with its reference and mistakes.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .errors import ConfigError
from .geometry import axis_angle_to_rotmat_np, camera_centers, invert_rigid, project_points, transform_points, umeyama

__all__ = ["EXERCISES", "Exercise", "Mistake", "CheckResult", "CheckFailed", "check", "evaluate"]

NOT_IMPLEMENTED = "not implemented yet"
RANDOM_CASES = 6


@dataclass(frozen=True)
class Mistake:
    """A likely mistake: ``function`` makes it (same signature as the exercise), ``hint`` names it."""

    hint: str
    function: Callable


def _identity(fn: Callable) -> Callable:
    return fn


@dataclass(frozen=True)
class Exercise:
    """One exercise: what to write, the library's reference, inputs, comparison and likely mistakes.

    ``cases(rng, **context)`` returns ``[(label, kwargs), ...]``: the notebook's own inputs (from the
    context the check cell passes) and random ones drawn from ``rng``.
    """

    key: str
    title: str
    signature: str
    reference: Callable
    cases: Callable
    mistakes: tuple[Mistake, ...] = ()
    rtol: float = 1e-6
    atol: float = 1e-9
    #: turns a function of the exercise's signature into the one that is compared (e.g. a rule on a
    #: history evaluated after every iteration); applied to the student's, the reference and the mistakes
    wrap: Callable = _identity


@dataclass
class CheckResult:
    """What a check found: ``passed``, and the message it prints (``status``: pass, fail, stub)."""

    key: str
    status: str
    message: str
    hints: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return self.status == "pass"


# ----------------------------------------------------------------------------- comparing answers


def _as_array(x) -> np.ndarray | None:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return a


def _same(expected, got, rtol: float, atol: float) -> bool:
    """``got`` equals ``expected`` within tolerance: arrays elementwise, tuples item by item."""
    if isinstance(expected, tuple):
        return isinstance(got, (tuple, list)) and len(got) == len(expected) and all(
            _same(e, g, rtol, atol) for e, g in zip(expected, got))
    e, g = _as_array(expected), _as_array(got)
    if e is None or g is None or e.shape != g.shape:
        return False
    return bool(np.all((np.isnan(e) & np.isnan(g)) | np.isclose(g, e, rtol=rtol, atol=atol)))


def _describe(x) -> str:
    if isinstance(x, tuple):
        return "(" + ", ".join(_describe(v) for v in x) + ")"
    a = _as_array(x)
    if a is None:
        return f"a {type(x).__name__}"
    if a.ndim == 0:
        return f"{float(a):.6g}"
    text = np.array2string(a.ravel()[:4], precision=4, separator=", ")
    return f"an array of shape {a.shape} starting {text[:-1]}{', ...]' if a.size > 4 else ']'}"


def _shape_problem(expected, got) -> str | None:
    if isinstance(expected, tuple):
        if not isinstance(got, (tuple, list)) or len(got) != len(expected):
            return f"wrong kind of answer: expected a tuple of {len(expected)} values, got {_describe(got)}"
        for k, (e, g) in enumerate(zip(expected, got)):
            problem = _shape_problem(e, g)
            if problem:
                return f"item {k} of your tuple: {problem}"
        return None
    e, g = _as_array(expected), _as_array(got)
    if g is None:
        return f"wrong kind of answer: expected numbers, got {_describe(got)}"
    if e.shape != g.shape:
        return f"wrong shape: expected {e.shape}, got {g.shape}"
    if np.isnan(g).any() and not np.isnan(e).any():
        return "your answer holds NaN where the library's does not (a division by zero, or arccos of a value above 1?)"
    return None


def _ratio(expected, got) -> float | None:
    """The constant factor ``got / expected`` if there is one (on non-zero entries)."""
    if isinstance(expected, tuple):
        return None
    e, g = _as_array(expected), _as_array(got)
    if e is None or g is None or e.shape != g.shape:
        return None
    use = np.isfinite(e) & np.isfinite(g) & (np.abs(e) > 1e-9)
    if not use.any() or e.dtype == bool:
        return None
    r = g[use] / e[use]
    return float(np.median(r)) if np.allclose(r, np.median(r), rtol=1e-6) else None


_FACTORS = [(-1.0, "a flipped sign: your answer is the negative of the library's"),
            (180 / np.pi, "degrees against radians: your answer is the library's times 180/π"),
            (np.pi / 180, "degrees against radians: your answer is the library's times π/180 (give degrees)"),
            (100.0, "percent against fraction: your answer is 100 × the library's"),
            (0.01, "percent against fraction: your answer is the library's / 100 (give percent)"),
            (np.log(10), "the log's base"), (1 / np.log(10), "the log's base: use the natural log, np.log"),
            (np.log(2), "the log's base"), (1 / np.log(2), "the log's base: use the natural log, np.log")]


# ----------------------------------------------------------------------------- the check


def _call(fn, kwargs):
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        # positional: the student may name the parameters as they like; a copy each, so no call changes an input
        return fn(*(v.copy() if isinstance(v, np.ndarray) else v for v in kwargs.values()))


def evaluate(key: str, student: Callable, seed: int | None = None, **context) -> CheckResult:
    """Run exercise ``key``'s check on ``student`` and return what it found (nothing printed).

    Args:
        key: the exercise, e.g. ``"05.1"`` (see ``EXERCISES``).
        student: the student's function.
        seed: seed of the random inputs; ``None`` draws new ones at every call.
        context: the notebook's variables the exercise's scene case needs (e.g. ``scene=scene``).
    """
    if key not in EXERCISES:
        raise ConfigError(f"no exercise {key!r}; the exercises are {', '.join(EXERCISES)}")
    ex = EXERCISES[key]
    head = f"Exercise {key} ({ex.title})"
    if not callable(student):
        return CheckResult(key, "fail", f"✗ {head}: pass your function itself, got {_describe(student)}")
    rng = np.random.default_rng(seed)
    cases = ex.cases(rng, **context)
    reference, wrapped = ex.wrap(ex.reference), ex.wrap(student)
    answers = []
    for label, kwargs in cases:
        expected = _call(reference, kwargs)
        try:
            got = _call(wrapped, kwargs)
        except NotImplementedError:
            return CheckResult(key, "stub", f"… {head}: {NOT_IMPLEMENTED} — write the body of "
                                            f"{getattr(student, '__name__', 'your function')}{ex.signature}")
        except Exception as err:  # the student's code: say what it raised, on which input
            return CheckResult(key, "fail", f"✗ {head}: your function raised {type(err).__name__}: {err} "
                                            f"(on {label})")
        answers.append((label, kwargs, expected, got))

    wrong = [a for a in answers if not _same(a[2], a[3], ex.rtol, ex.atol)]
    if not wrong:
        return CheckResult(key, "pass", f"✓ {head}: agrees with the library on {answers[0][0]} and "
                                        f"{len(answers) - 1} freshly drawn inputs")
    hints = []
    raw = [_call(student, kw) for _, kw, _, _ in answers] if ex.wrap is not _identity else [a[3] for a in answers]
    if len(raw) > 2 and all(_same(raw[0], r, 1e-12, 0) for r in raw[1:]):
        hints.append("your function gives the same answer for every input: is it hard-coded?")
    for label, _kwargs, expected, got in wrong:
        problem = _shape_problem(expected, got)
        if problem:
            hints.append(problem)
            break
    for mistake in ex.mistakes:  # the student's answer is what this mistake gives, on every input
        if mistake.hint not in hints and _makes(ex, mistake, answers):
            hints.append(mistake.hint)
    if not hints:
        ratios = [_ratio(a[2], a[3]) for a in wrong]
        if None not in ratios and np.allclose(ratios, ratios[0], rtol=1e-6):
            hints += [text for factor, text in _FACTORS if np.isclose(ratios[0], factor, rtol=1e-6)]
    label, _, expected, got = wrong[0]
    detail = f"on {label}: expected {_describe(expected)}, got {_describe(got)}"
    text = f"✗ {head}: differs from the library {detail}"
    if hints:
        text += "".join(f"\n  hint: {h}" for h in hints)
    return CheckResult(key, "fail", text, hints)


def _makes(ex: Exercise, mistake: Mistake, answers) -> bool:
    """Whether the student's answers are, on every input, what ``mistake`` gives."""
    made = ex.wrap(mistake.function)
    try:
        return all(_same(_call(made, kw), got, ex.rtol, ex.atol) for _, kw, _, got in answers)
    except Exception:  # a mistake that cannot run on some input is not the one made
        return False


class CheckFailed(AssertionError):
    """A wrong answer under ``GMSFM_STRICT_CHECKS=1`` (the test suite's runs of the complete notebooks)."""


def check(key: str, student: Callable, seed: int | None = None, **context) -> None:
    """Check the student's function for exercise ``key`` and print the verdict.

    A pass prints to stdout; a failure, its hints, or "not implemented yet" print to stderr and
    nothing is raised, so the notebook runs on (nbgrader scores a check with stderr output 0).
    With ``GMSFM_STRICT_CHECKS=1`` in the environment a wrong answer raises :class:`CheckFailed`
    instead (a stub still only prints): the test suite sets it, so that nbval, which passes any cell
    that does not raise, fails a complete notebook whose solution no longer passes its check.
    """
    result = evaluate(key, student, seed=seed, **context)
    if result.status == "fail" and os.environ.get("GMSFM_STRICT_CHECKS") == "1":
        raise CheckFailed(result.message)
    print(result.message, file=sys.stdout if result.passed else sys.stderr, flush=True)


# ----------------------------------------------------------------------------- random inputs


def _rotation(rng, max_angle: float = np.pi) -> np.ndarray:
    axis = rng.normal(size=3)
    return axis_angle_to_rotmat_np(axis / np.linalg.norm(axis) * rng.uniform(0.05, max_angle))


def _rigid(rng, max_angle: float = np.pi, scale: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rotation(rng, max_angle), rng.normal(scale=scale, size=3)
    return T


def _camera(rng, size=(640, 480)):
    """A camera about 4 units from the world origin, looking at it. -> (K (3, 3), cam_from_world (4, 4))"""
    f = rng.uniform(0.8, 1.5) * max(size)
    K = np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rotation(rng, 0.3), (0.0, 0.0, 4.0)  # points near the world origin are 4 units ahead
    return K, T


# ----------------------------------------------------------------------------- 01: the scene


def _ex01_1_cases(rng, scene=None):
    cases = []
    if scene is not None:
        cases.append(("the notebook's scene", dict(match_pair=scene.match_pair(), match_conf=scene.match_conf,
                                                   n_pairs=scene.n_pairs)))
    for _ in range(RANDOM_CASES):
        n_pairs = int(rng.integers(3, 12))
        m = int(rng.integers(5, 60))
        pair = np.sort(rng.integers(0, n_pairs - 1, size=m))  # the last pair has no match
        cases.append(("random matches", dict(match_pair=pair, match_conf=rng.uniform(1.0, 30.0, m), n_pairs=n_pairs)))
    return cases


def _ex01_2_cases(rng, scene=None):
    cases = []
    if scene is not None:
        cases.append(("the scene's true cameras", dict(cam_from_world=scene.gt_cam_from_world)))
    for _ in range(RANDOM_CASES):
        cases.append(("random cameras", dict(cam_from_world=np.stack([_rigid(rng, scale=3.0)
                                                                      for _ in range(int(rng.integers(2, 7)))]))))
    return cases


# ----------------------------------------------------------------------------- 02: Eq. 1


def _similarity(rng):
    T = _rigid(rng, scale=2.0)
    T[:3, :3] *= rng.uniform(0.5, 2.0)
    return T


def _ex02_1_cases(rng, scene=None, pair=0):
    cases = []
    if scene is not None:
        rows = scene.match_rows(pair)
        i, j = scene.pair_index[pair]
        ka, kb = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
        truth = scene.gt_cam_from_world
        if np.isfinite(truth[[i, j]]).all():
            cases.append((f"pair {pair} of the notebook's scene, true poses",
                          dict(points_a=scene.kp_pts3d[ka], points_b=scene.kp_pts3d[kb],
                               world_from_cam_a=invert_rigid(truth[i]), world_from_cam_b=invert_rigid(truth[j]),
                               conf=scene.match_conf[rows], g=1.5)))
    for _ in range(RANDOM_CASES):
        m = int(rng.integers(4, 40))
        cases.append(("random points and similarities",
                      dict(points_a=rng.normal(size=(m, 3)), points_b=rng.normal(size=(m, 3)),
                           world_from_cam_a=_similarity(rng), world_from_cam_b=_similarity(rng),
                           conf=rng.uniform(1.0, 10.0, m), g=float(rng.choice([1.5, 0.5, 1.8])))))
    return cases


def _ex02_2_cases(rng, scene=None):
    cases = []
    for k in range(RANDOM_CASES):
        m = int(rng.integers(6, 40))
        src = rng.normal(size=(m, 3))
        s, R, t = rng.uniform(0.3, 3.0), _rotation(rng), rng.normal(size=3)
        dst = s * src @ R.T + t + rng.normal(scale=0.05, size=(m, 3))
        if k == 0:  # a mirror image: the best fit with a reflection is not a rotation
            dst = dst * np.array([1.0, 1.0, -1.0])
        cases.append(("a mirrored point set" if k == 0 else "random noisy similar point sets",
                      dict(src=src, dst=dst, weights=rng.uniform(0.1, 5.0, m))))
    return cases


# ----------------------------------------------------------------------------- 03: Eq. 2


def _ex03_1_cases(rng, scene=None):
    cases = []
    if scene is not None and np.isfinite(scene.gt_cam_from_world[0]).all() and scene.gt_points3d is not None:
        cases.append(("view 0 of the notebook's scene and its true points",
                      dict(K=scene.gt_K[0], cam_from_world=scene.gt_cam_from_world[0], X_world=scene.gt_points3d[:50])))
    for _ in range(RANDOM_CASES):
        K, T = _camera(rng)
        cases.append(("a random camera", dict(K=K, cam_from_world=T, X_world=rng.normal(size=(20, 3)))))
    return cases


def _eq2_random(rng, m: int = 15):
    """Two cameras seeing the same points; keypoints with noise; depths of each view's keypoints."""
    K_a, T_a = _camera(rng)
    K_b, T_b = _camera(rng)
    X = rng.normal(scale=0.7, size=(m, 3))
    x_a, z_a = project_points(K_a, T_a, X)
    x_b, z_b = project_points(K_b, T_b, X)
    return dict(x_a=x_a + rng.normal(scale=1.0, size=x_a.shape), x_b=x_b + rng.normal(scale=1.0, size=x_b.shape),
                depth_a=z_a * rng.uniform(0.97, 1.03, m), depth_b=z_b * rng.uniform(0.97, 1.03, m),
                K_a=K_a, K_b=K_b, cam_a_from_world=T_a, cam_b_from_world=T_b)


def _ex03_2_cases(rng, scene=None, cam_from_world=None, K=None, depth=None):
    cases = []
    if scene is not None and cam_from_world is not None and K is not None and depth is not None:
        rows = scene.match_rows(0)
        i, j = scene.pair_index[0]
        ka, kb = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
        cases.append(("pair 0 of the notebook's scene where BA starts",
                      dict(x_a=scene.kp_xy[ka], x_b=scene.kp_xy[kb], depth_a=depth[ka], depth_b=depth[kb],
                           K_a=K[i], K_b=K[j], cam_a_from_world=cam_from_world[i], cam_b_from_world=cam_from_world[j])))
    cases += [("two random cameras and noisy keypoints", _eq2_random(rng)) for _ in range(RANDOM_CASES)]
    return cases


def _world_points(x, depth, K, cam_from_world):
    """The world point of each keypoint from its depth along its pixel's ray: ``R^T (d K^-1 [x, 1] − t)``."""
    rays = np.c_[x, np.ones(len(x))] @ np.linalg.inv(K).T  # z = 1
    return transform_points(invert_rigid(cam_from_world), rays * np.asarray(depth)[:, None])


def _eq2_reference(x_a, x_b, depth_a, depth_b, K_a, K_b, cam_a_from_world, cam_b_from_world):
    X_a = _world_points(x_a, depth_a, K_a, cam_a_from_world)
    X_b = _world_points(x_b, depth_b, K_b, cam_b_from_world)
    into_a, _ = project_points(K_a, cam_a_from_world, X_b)
    into_b, _ = project_points(K_b, cam_b_from_world, X_a)
    return np.stack([np.linalg.norm(x_a - into_a, axis=1), np.linalg.norm(x_b - into_b, axis=1)], axis=1)


# ----------------------------------------------------------------------------- 04: GVP, Eq. 3


def _ex04_1_cases(rng, transfer_inputs=None):
    cases = []
    for label, kwargs in (transfer_inputs or {}).items():
        cases.append((label, dict(kwargs)))
    for _ in range(RANDOM_CASES):
        size_i, size_j = (640, 480), (int(rng.integers(400, 800)), int(rng.integers(300, 600)))
        K_i, _ = _camera(rng, size_i)
        K_j, _ = _camera(rng, size_j)
        T = _rigid(rng, 0.3, scale=0.3)
        T[:3, 3] /= np.linalg.norm(T[:3, 3])
        m = 30
        X_i = np.c_[rng.uniform(-1.5, 1.5, (m, 2)), rng.uniform(3.0, 6.0, m)]  # in camera i
        X_j = X_i @ T[:3, :3].T + T[:3, 3]
        x_i, _ = project_points(K_i, np.eye(4), X_i)
        x_j, _ = project_points(K_j, np.eye(4), X_j)
        s_i, s_j = rng.uniform(0.5, 2.0, 2)
        noise = rng.normal(scale=rng.choice([2.0, 40.0]), size=(m, 2))  # some pixels far off
        cases.append(("a random pair of cameras", dict(
            points_i=X_i / s_i, points_j=X_j / s_j, x_i=x_i + noise, x_j=x_j - noise, cam_j_from_cam_i=T,
            s_i=s_i, s_j=s_j, K_i=K_i, K_j=K_j, size_i=size_i, size_j=size_j, threshold=0.05)))
    return cases


def _transfer_reference(*args):
    from .gvp import pointmap_transfer

    transfer = pointmap_transfer(*args)
    return transfer.in_image & transfer.near


def _ex04_2_cases(rng, positions=None, communities=None, scale=None):
    cases = []
    if positions is not None and communities is not None and scale is not None:
        for c, members in enumerate(communities):
            if len(members) < len(positions):
                cases.append((f"community {c} of the notebook's layout",
                              dict(positions=np.asarray(positions), members=list(members), scale=float(scale))))
    for _ in range(RANDOM_CASES):
        n = int(rng.integers(6, 20))
        members = sorted(rng.choice(n, size=int(rng.integers(1, n - 1)), replace=False).tolist())
        cases.append(("a random layout", dict(positions=rng.normal(size=(n, 2)), members=members,
                                              scale=float(rng.uniform(0.2, 2.0)))))
    return cases


def _separation_reference(positions, members, scale):
    from .gvp import separation_scores

    others = [v for v in range(len(positions)) if v not in set(members)]
    return float(separation_scores(positions, [list(members), others], scale)[0])


def _ex04_3_cases(rng, scores=None, sizes=None, threshold=1.5):
    cases = []
    if scores is not None and sizes is not None:
        cases.append(("the notebook's communities", dict(scores=np.asarray(scores), sizes=list(sizes),
                                                          threshold=threshold)))
    for k in range(RANDOM_CASES + 2):
        c = int(rng.integers(2, 7))
        sizes_k = rng.permutation(np.arange(1, 12))[:c].tolist()  # distinct sizes
        s = rng.uniform(0.1, 3.0, c)
        if k == 0:
            s[0] = 1.5  # exactly at the threshold: not pruned (Eq.: strictly above)
        if k == 1:
            s = rng.uniform(1.6, 5.0, c)  # every community above the threshold
        cases.append(("random community scores", dict(scores=s, sizes=sizes_k, threshold=1.5)))
    return cases


def _prune_reference(scores, sizes, threshold):
    import networkx as nx

    from .gvp import prune

    starts = np.concatenate([[0], np.cumsum(sizes)])
    communities = [list(range(starts[c], starts[c + 1])) for c in range(len(sizes))]
    graph = nx.Graph()
    graph.add_nodes_from(range(int(starts[-1])))
    return sorted(prune(graph, communities, np.asarray(scores), threshold))


# ----------------------------------------------------------------------------- 05: MSO


def _ex05_1_cases(rng, history=None):
    histories = []
    if history is not None:
        h = np.asarray(history, dtype=np.float64)
        histories.append(("the notebook's error history", h, 5, 10, 0.01))
    for _ in range(RANDOM_CASES):
        n = int(rng.integers(20, 80))
        rate = rng.uniform(0.005, 0.2)
        h = 1.0 + 5.0 * np.exp(-rate * np.arange(n)) + rng.normal(scale=0.01, size=n)
        histories.append(("a random decaying history", h, int(rng.integers(2, 8)), int(rng.integers(5, 15)),
                          float(rng.choice([0.01, 0.05]))))
    # one case per history: whether the rule has fired after each prefix, as an array of bools
    return [(label, dict(errors=h, k=k, l=l, delta=delta)) for label, h, k, l, delta in histories]


def _prefixes(rule):
    """A rule on a history, evaluated after every iteration: (T,) bools."""
    def run(errors, k, l, delta):
        return np.array([bool(rule(errors[: j + 1], k, l, delta)) for j in range(len(errors))])
    return run


# ----------------------------------------------------------------------------- 06: metrics


def _ex06_1_cases(rng, errors=None):
    cases = []
    if errors is not None:
        cases.append(("the notebook's pair errors", dict(max_errors=np.asarray(errors, dtype=np.float64), threshold=5)))
    for k in range(RANDOM_CASES):
        e = rng.exponential(rng.uniform(0.5, 6.0), size=int(rng.integers(10, 60)))
        e[rng.random(len(e)) < 0.15] = np.inf  # unregistered pairs
        if k < 2:
            e[: len(e) // 3] = rng.integers(1, 6, len(e) // 3)  # errors at whole degrees
        cases.append(("random pair errors", dict(max_errors=e, threshold=int(rng.choice([5, 3, 10])))))
    return cases


def _ex06_2_cases(rng, est=None, gt=None):
    cases = []
    if est is not None and gt is not None:
        cases.append(("views 0 and 1 of the notebook's run", dict(est_i=est[0], est_j=est[1], gt_i=gt[0], gt_j=gt[1])))
    for _ in range(4):  # rounding can put the cosine of a zero angle just above 1
        T_i, T_j = _rigid(rng), _rigid(rng)
        cases.append(("an estimate equal to the truth", dict(est_i=T_i, est_j=T_j, gt_i=T_i.copy(), gt_j=T_j.copy())))
    for _ in range(RANDOM_CASES):
        gi, gj = _rigid(rng), _rigid(rng)
        cases.append(("random cameras", dict(est_i=_rigid(rng, 0.2) @ gi, est_j=_rigid(rng, 0.2) @ gj, gt_i=gi, gt_j=gj)))
    return cases


def _rre_reference(est_i, est_j, gt_i, gt_j):
    from .metrics import pair_errors

    errors = pair_errors(np.stack([est_i, est_j]), np.stack([gt_i, gt_j]), np.ones(2, bool))
    return float(errors.rre[0])


# ----------------------------------------------------------------------------- 07: real images


def _ex07_1_cases(rng, xy=None, pts3d=None, image_size=None):
    cases = []
    if xy is not None and pts3d is not None and image_size is not None:
        cases.append(("the notebook's view", dict(xy=np.asarray(xy), pts3d=np.asarray(pts3d),
                                                  image_size=tuple(int(v) for v in image_size))))
    for _ in range(RANDOM_CASES):
        size = (int(rng.integers(300, 1200)), int(rng.integers(200, 900)))
        K, _ = _camera(rng, size)
        P = np.c_[rng.uniform(-1, 1, (40, 2)), rng.uniform(2.0, 5.0, 40)] * rng.uniform(0.1, 10.0)
        xy, _ = project_points(K, np.eye(4), P)
        cases.append(("a random pointmap", dict(xy=xy + rng.normal(scale=2.0, size=xy.shape), pts3d=P, image_size=size)))
    return cases


def _focal_reference(xy, pts3d, image_size):
    from .pointmaps import intrinsics_from_pointmap

    return float(intrinsics_from_pointmap(xy, pts3d, image_size, weiszfeld_iterations=0, principal_point=False)[0, 0])


def _focal_lstsq(xy, pts3d, image_size, centre):
    a = pts3d[:, :2] / pts3d[:, 2:3]
    u = xy - centre
    return float((a * u).sum() / (a * a).sum())


# ----------------------------------------------------------------------------- the mistakes


def _rho(r, g):
    """The library's robust kernel (``optim.robust_kernel``) on a numpy array."""
    import torch

    from .optim import robust_kernel

    return robust_kernel(torch.as_tensor(r, dtype=torch.float64), g).numpy()


def _eq1_with(distance=lambda d: d, weight=True, kernel=True, world=True):
    def cost(points_a, points_b, world_from_cam_a, world_from_cam_b, conf, g):
        Xa = transform_points(world_from_cam_a, points_a) if world else points_a
        Xb = transform_points(world_from_cam_b, points_b) if world else points_b
        d = distance(np.linalg.norm(Xa - Xb, axis=1))
        terms = _rho(d, g) if kernel else d
        return float(((conf if weight else 1.0) * terms).sum())
    return cost


def _eq1_reference(points_a, points_b, world_from_cam_a, world_from_cam_b, conf, g):
    import torch

    from .alignment import eq1_terms

    def world(T, P):
        return torch.tensor(transform_points(T, P).T, dtype=torch.float64)

    terms = eq1_terms(world(world_from_cam_a, points_a), world(world_from_cam_b, points_b),
                      torch.tensor(conf, dtype=torch.float64), g)
    return float(terms.sum())


def _procrustes_mistake(weighted=True, proper=True, scaled=True):
    def fit(src, dst, weights):
        w = weights / weights.sum() if weighted else np.full(len(src), 1.0 / len(src))
        mu_s, mu_d = w @ src, w @ dst
        a, b = src - mu_s, dst - mu_d
        U, S, Vt = np.linalg.svd((b * w[:, None]).T @ a)
        d = np.sign(np.linalg.det(U) * np.linalg.det(Vt)) if proper else 1.0
        D = np.diag([1.0, 1.0, d])
        R = U @ D @ Vt
        s = float(np.trace(np.diag(S) @ D) / (w @ (a * a).sum(1))) if scaled else 1.0
        return s, R, mu_d - s * R @ mu_s
    return fit


def _project_mistake(divide=True, inverted=False):
    def project(K, cam_from_world, X_world):
        T = invert_rigid(cam_from_world) if inverted else cam_from_world
        Y = transform_points(T, X_world) @ K.T
        return Y[:, :2] / Y[:, 2:3] if divide else Y[:, :2]
    return project


def _eq2_mistake(unit_ray=False, same_view=False, K_not_inverse=False):
    def world(x, depth, K, T):
        rays = np.c_[x, np.ones(len(x))] @ (K.T if K_not_inverse else np.linalg.inv(K).T)
        if unit_ray:
            rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        return transform_points(invert_rigid(T), rays * depth[:, None])

    def residuals(x_a, x_b, depth_a, depth_b, K_a, K_b, cam_a_from_world, cam_b_from_world):
        X_a, X_b = world(x_a, depth_a, K_a, cam_a_from_world), world(x_b, depth_b, K_b, cam_b_from_world)
        into_a, _ = project_points(K_a, cam_a_from_world, X_a if same_view else X_b)
        into_b, _ = project_points(K_b, cam_b_from_world, X_b if same_view else X_a)
        return np.stack([np.linalg.norm(x_a - into_a, axis=1), np.linalg.norm(x_b - into_b, axis=1)], axis=1)
    return residuals


def _transfer_mistake(pixels=False, one_way=False, inside=True, inverse_pose=False):
    def check(points_i, points_j, x_i, x_j, cam_j_from_cam_i, s_i, s_j, K_i, K_j, size_i, size_j, threshold):
        T = invert_rigid(cam_j_from_cam_i) if inverse_pose else cam_j_from_cam_i
        R, t = T[:3, :3], T[:3, 3]
        Yj, Yi = (s_i * points_i) @ R.T + t, (s_j * points_j - t) @ R
        uj, ui = (Yj @ K_j.T)[:, :2] / Yj[:, 2:], (Yi @ K_i.T)[:, :2] / Yi[:, 2:]

        def ok(u, Y, size):
            return (Y[:, 2] > 0) & (u >= -0.5).all(1) & (u[:, 0] <= size[0] - 0.5) & (u[:, 1] <= size[1] - 0.5)

        tol_j = threshold if pixels else threshold * np.hypot(*size_j)
        tol_i = threshold if pixels else threshold * np.hypot(*size_i)
        near = np.linalg.norm(uj - x_j, axis=1) < tol_j
        where = ok(uj, Yj, size_j)
        if not one_way:
            near &= np.linalg.norm(ui - x_i, axis=1) < tol_i
            where &= ok(ui, Yi, size_i)
        return (where & near) if inside else near
    return check


def _separation_mistake(log=np.log, plus_one=True, reduce=np.min, divide=True):
    def score(positions, members, scale):
        inside = list(members)
        outside = [v for v in range(len(positions)) if v not in set(inside)]
        gaps = np.linalg.norm(positions[inside][:, None] - positions[outside][None], axis=-1)
        return float(reduce(gaps) / (scale if divide else 1.0) / log((1 if plus_one else 0) + len(inside)))
    return score


def _prune_mistake(strict=True, keep_one=True, keep="size"):
    def prune(scores, sizes, threshold):
        out = [c for c, s in enumerate(scores) if (s > threshold if strict else s >= threshold)]
        if keep_one and len(out) == len(scores):
            out.remove(int(np.argmax(sizes) if keep == "size" else np.argmin(scores)))
        return sorted(out)
    return prune


def _stop_mistake(swap=False, literal=False, early=False, ends=False):
    def rule(errors, k, l, delta):
        kk, ll = (l, k) if swap else (k, l)
        if len(errors) < k + l:
            return early
        if ends:
            last, before = errors[-1], errors[-(kk + ll)]
        else:
            last, before = np.mean(errors[-kk:]), np.mean(errors[-(kk + ll):-kk])
        ratio = last / before
        return bool(ratio < delta) if literal else bool(1 - ratio < delta)
    return rule


def _auc_mistake(percent=True, strict=True, drop_failed=False, bins=None):
    def auc_at(max_errors, threshold):
        e = max_errors[np.isfinite(max_errors)] if drop_failed else max_errors
        ks = np.arange(1, threshold + 1) if bins is None else bins(threshold)
        f = [((e < k) if strict else (e <= k)).mean() for k in ks]
        return float((100.0 if percent else 1.0) * np.mean(f))
    return auc_at


def _rre_mistake(degrees=True, clip=True, world_frame=False):
    def rre(est_i, est_j, gt_i, gt_j):
        def rel(a, b):
            Ra, Rb = a[:3, :3], b[:3, :3]
            return Rb.T @ Ra if world_frame else Ra @ Rb.T
        c = (np.trace(rel(est_i, est_j).T @ rel(gt_i, gt_j)) - 1) / 2
        angle = np.arccos(np.clip(c, -1, 1) if clip else c)
        return float(np.degrees(angle) if degrees else angle)
    return rre


def _focal_mistake(centre="exact", divide=True, axes=2):
    def focal(xy, pts3d, image_size):
        w, h = image_size
        c = {"exact": np.array([(w - 1) / 2, (h - 1) / 2]), "half": np.array([w / 2, h / 2]), "none": np.zeros(2)}[centre]
        P = pts3d if divide else np.c_[pts3d[:, :2], np.ones(len(pts3d))]
        if axes == 1:
            a, u = P[:, 0] / P[:, 2], xy[:, 0] - c[0]
            return float((a * u).sum() / (a * a).sum())
        return _focal_lstsq(xy, P, image_size, c)
    return focal


# ----------------------------------------------------------------------------- the list


def _build() -> dict[str, Exercise]:
    """Every exercise: a table, one :class:`Exercise` entry (reference, inputs, hints) after another, in
    notebook order; long because there are many rows, not because there is logic to split."""
    from .scene import sum_per_pair

    from .mso import converged

    def reference_auc(max_errors, threshold):
        from .metrics import auc

        return auc(max_errors, threshold)

    exercises = [
        Exercise("01.1", "a pair's confidence sum, the number GVP compares with 1,000",
                 "(match_pair, match_conf, n_pairs) -> (n_pairs,) array", sum_per_pair, _ex01_1_cases, (
                     Mistake("you counted the matches: the pair's weight is the sum of their confidences",
                             lambda match_pair, match_conf, n_pairs: np.bincount(match_pair, minlength=n_pairs)
                             .astype(float)),
                     Mistake("a mean, not a sum: add the confidences up (many confident matches should weigh more)",
                             lambda match_pair, match_conf, n_pairs: np.nan_to_num(
                                 np.bincount(match_pair, match_conf, n_pairs) / np.bincount(match_pair, minlength=n_pairs))),
                     Mistake("one entry per pair, also for pairs without a match (they sum to 0): "
                             "np.bincount(..., minlength=n_pairs)",
                             lambda match_pair, match_conf, n_pairs: np.bincount(match_pair, match_conf)))),
        Exercise("01.2", "camera centres from cam_from_world", "(cam_from_world (N, 4, 4)) -> (N, 3) array",
                 camera_centers, _ex01_2_cases, (
                     Mistake("the translation of cam_from_world is where the world origin lands in the camera, "
                             "not the camera's centre: C = −Rᵀ t",
                             lambda cam_from_world: cam_from_world[:, :3, 3].copy()),
                     Mistake("a transpose: C = −Rᵀ t, not −R t (R maps world directions into the camera)",
                             lambda cam_from_world: -np.einsum("nij,nj->ni", cam_from_world[:, :3, :3],
                                                               cam_from_world[:, :3, 3])),
                     Mistake("a flipped sign: R C + t = 0 gives C = −Rᵀ t",
                             lambda cam_from_world: np.einsum("nji,nj->ni", cam_from_world[:, :3, :3],
                                                              cam_from_world[:, :3, 3])))),
        Exercise("02.1", "Eq. 1 for one pair: confidence-weighted robust 3D distance",
                 "(points_a, points_b, world_from_cam_a, world_from_cam_b, conf, g) -> float",
                 _eq1_reference, _ex02_1_cases, (
                     Mistake("the confidence weight is missing: each match's term is c^p · ρ(distance)",
                             _eq1_with(weight=False)),
                     Mistake("the robust kernel is missing: apply ρ_g(r) = (r + o)^g − o^g, o = (1/g)^(1/(g−1)), "
                             "to each distance", _eq1_with(kernel=False)),
                     Mistake("ρ takes the distance ‖X_a − X_b‖, not its square", _eq1_with(distance=np.square)),
                     Mistake("move both pointmaps into the world first (X = world_from_cam · P); "
                             "points in two different camera frames cannot be compared", _eq1_with(world=False))),
                 rtol=1e-7),
        Exercise("02.2", "weighted Procrustes: the similarity dst ≈ s R src + t",
                 "(src (M, 3), dst (M, 3), weights (M,)) -> (s, R (3, 3), t (3,))", umeyama, _ex02_2_cases, (
                     Mistake("R must be a rotation (det R = +1): on a mirrored point set, flip the sign of the "
                             "last singular direction, D = diag(1, 1, sign(det U · det Vᵀ))",
                             _procrustes_mistake(proper=False)),
                     Mistake("the weights are missing: weighted centroids and a weighted covariance",
                             _procrustes_mistake(weighted=False)),
                     Mistake("the scale is missing: s = trace(Σ D) / (weighted variance of src)",
                             _procrustes_mistake(scaled=False)))),
        Exercise("03.1", "the pinhole projection π", "(K, cam_from_world, X_world (M, 3)) -> (M, 2) pixels",
                 lambda K, cam_from_world, X_world: project_points(K, cam_from_world, X_world)[0], _ex03_1_cases, (
                     Mistake("divide by the depth: π(Y) = (K Y)[:2] / (K Y)[2]", _project_mistake(divide=False)),
                     Mistake("the points are in the world: move them into the camera with cam_from_world, "
                             "not its inverse", _project_mistake(inverted=True)))),
        Exercise("03.2", "Eq. 2 for one pair: the symmetric reprojection errors of its matches",
                 "(x_a, x_b, depth_a, depth_b, K_a, K_b, cam_a_from_world, cam_b_from_world) -> (M, 2) pixels",
                 _eq2_reference, _ex03_2_cases, (
                     Mistake("the depth is the point's z in its camera: X_cam = d · K⁻¹ [x, 1], not d times a unit "
                             "vector", _eq2_mistake(unit_ray=True)),
                     Mistake("project the *other* view's point: x_a against π_a(X_b) and x_b against π_b(X_a) "
                             "(a keypoint's own point lands on it by construction)", _eq2_mistake(same_view=True)),
                     Mistake("back-project with K⁻¹, not K", _eq2_mistake(K_not_inverse=True)))),
        Exercise("04.1", "the pointmap transfer check of one pair",
                 "(points_i, points_j, x_i, x_j, cam_j_from_cam_i, s_i, s_j, K_i, K_j, size_i, size_j, threshold) "
                 "-> (M,) bool", _transfer_reference, _ex04_1_cases, (
                     Mistake("the threshold is a fraction of the image diagonal: τ = threshold · hypot(W, H) pixels",
                             _transfer_mistake(pixels=True)),
                     Mistake("check both directions: view i's pointmap in camera j and view j's in camera i",
                             _transfer_mistake(one_way=True)),
                     Mistake("a transferred point must also be in front of the camera and inside the image",
                             _transfer_mistake(inside=False)),
                     Mistake("cam_j_from_cam_i takes points of camera i into camera j: Y_j = s_i R P_i + t",
                             _transfer_mistake(inverse_pose=True)))),
        Exercise("04.2", "Eq. 3, the separation score of one community", "(positions (N, 2), members, scale) -> float",
                 _separation_reference, _ex04_2_cases, (
                     Mistake("the log's base: Eq. 3 uses the natural log, np.log", _separation_mistake(log=np.log10)),
                     Mistake("the log's base: Eq. 3 uses the natural log, np.log", _separation_mistake(log=np.log2)),
                     Mistake("ln(1 + |C|), not ln|C| (a single view would divide by 0)",
                             _separation_mistake(plus_one=False)),
                     Mistake("the *smallest* distance from a view inside to a view outside",
                             _separation_mistake(reduce=np.mean)),
                     Mistake("the *smallest* distance from a view inside to a view outside",
                             _separation_mistake(reduce=np.max)),
                     Mistake("divide by Scale", _separation_mistake(divide=False)))),
        Exercise("04.3", "the pruning decision", "(scores (C,), sizes (C,), threshold) -> sorted list of communities",
                 _prune_reference, _ex04_3_cases, (
                     Mistake("strictly above the threshold: a score equal to 1.5 stays", _prune_mistake(strict=False)),
                     Mistake("never prune every community: when all score above the threshold, keep the largest",
                             _prune_mistake(keep_one=False)),
                     Mistake("keep the largest community (most views), not the lowest score",
                             _prune_mistake(keep="score")))),
        Exercise("05.1", "the MSO stopping rule with k, l, δ", "(errors, k, l, delta) -> bool",
                 converged, _ex05_1_cases, (
                     Mistake("the wrong window: the mean of the last k values against the mean of the l before them",
                             _stop_mistake(swap=True)),
                     Mistake("the literal e^j < δ never fires on a real run: stop when 1 − e^j < δ",
                             _stop_mistake(literal=True)),
                     Mistake("with fewer than k + l values there is no window yet: do not stop",
                             _stop_mistake(early=True)),
                     Mistake("means over the windows, not the window's end values", _stop_mistake(ends=True))),
                 wrap=_prefixes),
        Exercise("06.1", "AUC@δ from per-pair errors", "(max_errors (P,), threshold) -> float, percent",
                 reference_auc, _ex06_1_cases, (
                     Mistake("a pair counts at threshold k when its error is below k, strictly: e < k",
                             _auc_mistake(strict=False)),
                     Mistake("failed pairs (error inf) count as misses: divide by all pairs, drop none",
                             _auc_mistake(drop_failed=True)),
                     Mistake("the whole degrees k = 1, ..., δ (not 0, ..., δ − 1)",
                             _auc_mistake(bins=lambda t: np.arange(0, t))),
                     Mistake("the whole degrees k = 1, ..., δ (not 0, ..., δ)",
                             _auc_mistake(bins=lambda t: np.arange(0, t + 1))))),
        Exercise("06.2", "RRE, the relative rotation error of a pair",
                 "(est_i, est_j, gt_i, gt_j: (4, 4) cam_from_world) -> float, degrees", _rre_reference, _ex06_2_cases, (
                     Mistake("degrees against radians: give degrees (np.degrees)", _rre_mistake(degrees=False)),
                     Mistake("clip the cosine to [−1, 1] before arccos: rounding puts it just above 1",
                             _rre_mistake(clip=False)),
                     Mistake("the relative rotation of the pair is R_i R_jᵀ (camera i from camera j), not R_jᵀ R_i",
                             _rre_mistake(world_frame=True))),
                 atol=1e-5),
        Exercise("07.1", "the focal length from one pointmap (principal point at the centre)",
                 "(xy (K, 2), pts3d (K, 3), image_size (W, H)) -> float, pixels", _focal_reference, _ex07_1_cases, (
                     Mistake("subtract the principal point (the image centre) from the pixels first",
                             _focal_mistake(centre="none")),
                     Mistake("the centre of a W × H image in this package is ((W − 1)/2, (H − 1)/2)",
                             _focal_mistake(centre="half")),
                     Mistake("divide by the depth: the pinhole sees X/Z and Y/Z", _focal_mistake(divide=False)),
                     Mistake("use both image coordinates, x and y, in one least-squares fit", _focal_mistake(axes=1)))),
    ]
    return {ex.key: ex for ex in exercises}


EXERCISES: dict[str, Exercise] = _build()
