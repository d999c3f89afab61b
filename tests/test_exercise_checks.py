"""The exercises' checks (gmsfm_lite/exercises.py): they pass a right answer, catch a wrong one, and name it.

Every wrong function below is written as a student would write the mistake, independently of the
library's own list of mistakes, and each test asserts that its targeted hint appears. The right
answers are written out too, so a wrong reference in the library would fail here.
"""

import numpy as np
import pytest

import gmsfm_lite as gm
from gmsfm_lite import exercises as ex

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def scene():
    return gm.load_saved_scene("orbit-outliers")


def _context(key, scene):
    return dict(scene=scene) if key[:2] in ("01", "02", "03") else {}


# ----------------------------------------------------------------------------- right answers, written out


def sums_right(match_pair, match_conf, n_pairs):
    out = np.zeros(n_pairs)
    for p, c in zip(match_pair, match_conf):
        out[p] += c
    return out


def centres_right(cam_from_world):
    R, t = cam_from_world[:, :3, :3], cam_from_world[:, :3, 3]
    return -np.einsum("nji,nj->ni", R, t)


def rho(r, g):
    o = (1 / g) ** (1 / (g - 1))
    return (r + o) ** g - o**g


def eq1_right(points_a, points_b, world_from_cam_a, world_from_cam_b, conf, g):
    Xa = points_a @ world_from_cam_a[:3, :3].T + world_from_cam_a[:3, 3]
    Xb = points_b @ world_from_cam_b[:3, :3].T + world_from_cam_b[:3, 3]
    return float(np.sum(conf * rho(np.linalg.norm(Xa - Xb, axis=1), g)))


def procrustes_right(src, dst, weights):
    w = weights / weights.sum()
    ms, md = w @ src, w @ dst
    A, B = src - ms, dst - md
    U, S, Vt = np.linalg.svd(B.T @ (A * w[:, None]))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / np.sum(w * (A**2).sum(1))
    return s, R, md - s * R @ ms


def project_right(K, cam_from_world, X_world):
    Y = X_world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    uv = Y @ K.T
    return uv[:, :2] / uv[:, 2:]


def eq2_right(x_a, x_b, depth_a, depth_b, K_a, K_b, cam_a_from_world, cam_b_from_world):
    def world(x, d, K, T):
        X_cam = d[:, None] * (np.c_[x, np.ones(len(x))] @ np.linalg.inv(K).T)
        return (X_cam - T[:3, 3]) @ T[:3, :3]

    Xa, Xb = world(x_a, depth_a, K_a, cam_a_from_world), world(x_b, depth_b, K_b, cam_b_from_world)
    return np.stack([np.linalg.norm(x_a - project_right(K_a, cam_a_from_world, Xb), axis=1),
                     np.linalg.norm(x_b - project_right(K_b, cam_b_from_world, Xa), axis=1)], 1)


def transfer_right(points_i, points_j, x_i, x_j, cam_j_from_cam_i, s_i, s_j, K_i, K_j, size_i, size_j, threshold):
    R, t = cam_j_from_cam_i[:3, :3], cam_j_from_cam_i[:3, 3]
    Y_j, Y_i = s_i * points_i @ R.T + t, (s_j * points_j - t) @ R
    u_j, u_i = (Y_j @ K_j.T)[:, :2] / Y_j[:, 2:], (Y_i @ K_i.T)[:, :2] / Y_i[:, 2:]

    def seen(u, Y, size):
        return (Y[:, 2] > 0) & (u >= -0.5).all(1) & (u[:, 0] <= size[0] - 0.5) & (u[:, 1] <= size[1] - 0.5)

    near = (np.linalg.norm(u_j - x_j, axis=1) < threshold * np.hypot(*size_j)) & \
        (np.linalg.norm(u_i - x_i, axis=1) < threshold * np.hypot(*size_i))
    return seen(u_j, Y_j, size_j) & seen(u_i, Y_i, size_i) & near


def separation_right(positions, members, scale):
    outside = np.setdiff1d(np.arange(len(positions)), members)
    gap = min(np.linalg.norm(positions[u] - positions[v]) for u in members for v in outside)
    return gap / scale / np.log(1 + len(members))


def prune_right(scores, sizes, threshold):
    out = [c for c in range(len(scores)) if scores[c] > threshold]
    if len(out) == len(scores):
        out.remove(int(np.argmax(sizes)))
    return out


def stop_right(errors, k, l, delta):
    if len(errors) < k + l:
        return False
    return 1 - np.mean(errors[-k:]) / np.mean(errors[-k - l:-k]) < delta


def auc_right(max_errors, threshold):
    return 100 * np.mean([np.mean(max_errors < k) for k in range(1, threshold + 1)])


def rre_right(est_i, est_j, gt_i, gt_j):
    R_est = est_i[:3, :3] @ est_j[:3, :3].T
    R_gt = gt_i[:3, :3] @ gt_j[:3, :3].T
    return np.degrees(np.arccos(np.clip((np.trace(R_est.T @ R_gt) - 1) / 2, -1, 1)))


def focal_right(xy, pts3d, image_size):
    w, h = image_size
    a = pts3d[:, :2] / pts3d[:, 2:]
    u = xy - [(w - 1) / 2, (h - 1) / 2]
    return np.sum(a * u) / np.sum(a * a)


RIGHT = {"01.1": sums_right, "01.2": centres_right, "02.1": eq1_right, "02.2": procrustes_right,
         "03.1": project_right, "03.2": eq2_right, "04.1": transfer_right, "04.2": separation_right,
         "04.3": prune_right, "05.1": stop_right, "06.1": auc_right, "06.2": rre_right, "07.1": focal_right}


def test_there_are_at_least_twelve_exercises_across_all_seven_notebooks():
    assert len(ex.EXERCISES) >= 12
    assert {key[:2] for key in ex.EXERCISES} == {"01", "02", "03", "04", "05", "06", "07"}
    assert set(RIGHT) == set(ex.EXERCISES)


@pytest.mark.parametrize("key", sorted(RIGHT))
def test_a_right_answer_written_out_passes_on_every_seed(key, scene):
    for seed in SEEDS:
        result = ex.evaluate(key, RIGHT[key], seed=seed, **_context(key, scene))
        assert result.passed, result.message


@pytest.mark.parametrize("key", sorted(RIGHT))
def test_a_stub_says_not_implemented_yet(key, scene):
    def stub(*args):
        raise NotImplementedError("not implemented yet")

    result = ex.evaluate(key, stub, seed=0, **_context(key, scene))
    assert result.status == "stub" and "not implemented yet" in result.message


@pytest.mark.parametrize("key", sorted(RIGHT))
def test_a_hard_coded_answer_fails(key, scene):
    # the answer of the first case, returned whatever the input: right once, wrong on the fresh draws
    first_label, first = ex.EXERCISES[key].cases(np.random.default_rng(0), **_context(key, scene))[0]
    answer = RIGHT[key](*first.values())
    result = ex.evaluate(key, lambda *args: answer, seed=0, **_context(key, scene))
    assert result.status == "fail"
    assert any(("hard-coded" in h) or ("wrong shape" in h) for h in result.hints), result.message


def test_the_random_inputs_change_from_call_to_call_unless_seeded(scene):
    cases = [ex.EXERCISES["06.1"].cases(np.random.default_rng(None))[0][1]["max_errors"] for _ in range(2)]
    assert cases[0].shape != cases[1].shape or not np.array_equal(cases[0], cases[1])
    again = [ex.EXERCISES["06.1"].cases(np.random.default_rng(5))[0][1]["max_errors"] for _ in range(2)]
    assert np.array_equal(again[0], again[1])


def test_check_prints_a_pass_on_stdout_and_a_failure_on_stderr_without_raising(capsys, monkeypatch):
    monkeypatch.delenv("GMSFM_STRICT_CHECKS", raising=False)  # as in a student's notebook (conftest sets it)
    ex.check("06.1", auc_right)
    out, err = capsys.readouterr()
    assert out.startswith("✓ Exercise 06.1") and err == ""
    ex.check("06.1", lambda e, t: auc_right(e, t) / 100)
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("✗ Exercise 06.1") and "hint:" in err
    ex.check("06.1", lambda e, t: (_ for _ in ()).throw(NotImplementedError()))
    out, err = capsys.readouterr()
    assert out == "" and "not implemented yet" in err


def test_an_error_in_the_students_code_is_reported_not_raised():
    result = ex.evaluate("05.1", lambda errors, k, l, delta: errors[k + l + 10_000], seed=0)
    assert result.status == "fail" and "IndexError" in result.message


def test_an_unknown_exercise_is_one_clear_error():
    with pytest.raises(gm.ConfigError, match="no exercise '09.9'"):
        ex.evaluate("09.9", auc_right)


# ----------------------------------------------------------------------------- the references are the library's


def test_the_eq2_reference_is_what_bundle_adjustment_minimises():
    # e_rep of one pair from BundleAdjuster (the optimiser itself, float32) where notebook 03's BA starts
    scene = gm.load_saved_scene("orbit-clean")
    corr = gm.Correspondences.from_scene(scene)
    ga = gm.global_alignment(scene, corr, gm.AlignmentConfig(iterations=30))
    cam, K, depth = gm.start_from_alignment(scene, ga)
    p = 0
    i, j = scene.pair_index[p]
    rows = scene.match_rows(p)
    ka, kb = scene.match_kp[rows, 0], scene.match_kp[rows, 1]
    ours = eq2_right(scene.kp_xy[ka], scene.kp_xy[kb], depth[ka], depth[kb], K[i], K[j], cam[i], cam[j])
    adjuster = gm.BundleAdjuster(scene, corr, cam, K, depth, views=[i, j])
    assert ours.shape == (len(ka), 2) and 0.1 < ours.mean() < 100
    assert adjuster.mean_error() == pytest.approx(ours.mean(), rel=1e-4)
    assert ex.evaluate("03.2", eq2_right, seed=0).passed


# ----------------------------------------------------------------------------- one planted mistake per hint
# Each function makes one mistake as a student would write it; the test asserts the hint that names it.


def _sums_counted(match_pair, match_conf, n_pairs):
    return np.bincount(match_pair, minlength=n_pairs).astype(float)


def _sums_mean(match_pair, match_conf, n_pairs):
    out = np.zeros(n_pairs)
    for p in range(n_pairs):
        if (match_pair == p).any():
            out[p] = match_conf[match_pair == p].mean()
    return out


def _sums_short(match_pair, match_conf, n_pairs):
    return np.bincount(match_pair, weights=match_conf)


def _centres_t(cam_from_world):
    return cam_from_world[:, :3, 3]


def _centres_no_transpose(cam_from_world):
    return np.stack([-T[:3, :3] @ T[:3, 3] for T in cam_from_world])


def _centres_sign(cam_from_world):
    return np.stack([T[:3, :3].T @ T[:3, 3] for T in cam_from_world])


def _eq1(weighted=True, kernel=True, squared=False, world=True):
    def cost(points_a, points_b, world_from_cam_a, world_from_cam_b, conf, g):
        Xa, Xb = points_a, points_b
        if world:
            Xa = np.array([world_from_cam_a[:3, :3] @ p + world_from_cam_a[:3, 3] for p in points_a])
            Xb = np.array([world_from_cam_b[:3, :3] @ p + world_from_cam_b[:3, 3] for p in points_b])
        r = ((Xa - Xb) ** 2).sum(1) if squared else np.sqrt(((Xa - Xb) ** 2).sum(1))
        terms = rho(r, g) if kernel else r
        return (conf * terms).sum() if weighted else terms.sum()
    return cost


def _procrustes_reflection(src, dst, weights):
    w = weights / weights.sum()
    ms, md = w @ src, w @ dst
    A, B = src - ms, dst - md
    U, S, Vt = np.linalg.svd(B.T @ (A * w[:, None]))
    R = U @ Vt
    s = S.sum() / np.sum(w * (A**2).sum(1))
    return s, R, md - s * R @ ms


def _procrustes_unweighted(src, dst, weights):
    return procrustes_right(src, dst, np.ones(len(src)))


def _procrustes_no_scale(src, dst, weights):
    s, R, t = procrustes_right(src, dst, weights)
    w = weights / weights.sum()
    return 1.0, R, w @ dst - R @ (w @ src)


def _project_no_division(K, cam_from_world, X_world):
    return ((X_world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]) @ K.T)[:, :2]


def _project_inverted(K, cam_from_world, X_world):
    return project_right(K, np.linalg.inv(cam_from_world), X_world)


def _eq2(unit=False, same=False, with_K=False):
    def residuals(x_a, x_b, depth_a, depth_b, K_a, K_b, cam_a_from_world, cam_b_from_world):
        def world(x, d, K, T):
            rays = np.c_[x, np.ones(len(x))] @ (K if with_K else np.linalg.inv(K)).T
            if unit:
                rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            return (d[:, None] * rays - T[:3, 3]) @ T[:3, :3]

        Xa, Xb = world(x_a, depth_a, K_a, cam_a_from_world), world(x_b, depth_b, K_b, cam_b_from_world)
        into_a = project_right(K_a, cam_a_from_world, Xa if same else Xb)
        into_b = project_right(K_b, cam_b_from_world, Xb if same else Xa)
        return np.stack([np.linalg.norm(x_a - into_a, axis=1), np.linalg.norm(x_b - into_b, axis=1)], 1)
    return residuals


def _transfer(pixels=False, one_way=False, inside=True, inverse=False):
    def check(points_i, points_j, x_i, x_j, cam_j_from_cam_i, s_i, s_j, K_i, K_j, size_i, size_j, threshold):
        T = np.linalg.inv(cam_j_from_cam_i) if inverse else cam_j_from_cam_i
        R, t = T[:3, :3], T[:3, 3]
        Y_j, Y_i = s_i * points_i @ R.T + t, (s_j * points_j - t) @ R
        u_j, u_i = (Y_j @ K_j.T)[:, :2] / Y_j[:, 2:], (Y_i @ K_i.T)[:, :2] / Y_i[:, 2:]
        tj = threshold if pixels else threshold * np.hypot(*size_j)
        ti = threshold if pixels else threshold * np.hypot(*size_i)
        ok = np.linalg.norm(u_j - x_j, axis=1) < tj
        if inside:
            ok &= (Y_j[:, 2] > 0) & (u_j >= 0).all(1) & (u_j[:, 0] <= size_j[0] - 1) & (u_j[:, 1] <= size_j[1] - 1)
        if not one_way:
            ok &= np.linalg.norm(u_i - x_i, axis=1) < ti
            if inside:
                ok &= (Y_i[:, 2] > 0) & (u_i >= 0).all(1) & (u_i[:, 0] <= size_i[0] - 1) & (u_i[:, 1] <= size_i[1] - 1)
        return ok
    return check


def _separation(log=np.log, plus=1, reduce=min, divide=True):
    def score(positions, members, scale):
        outside = np.setdiff1d(np.arange(len(positions)), members)
        gaps = [np.linalg.norm(positions[u] - positions[v]) for u in members for v in outside]
        return reduce(gaps) / (scale if divide else 1) / log(plus + len(members))
    return score


def _prune_ge(scores, sizes, threshold):
    out = [c for c in range(len(scores)) if scores[c] >= threshold]
    if len(out) == len(scores):
        out.remove(int(np.argmax(sizes)))
    return out


def _prune_all(scores, sizes, threshold):
    return [c for c in range(len(scores)) if scores[c] > threshold]


def _prune_keep_lowest(scores, sizes, threshold):
    out = [c for c in range(len(scores)) if scores[c] > threshold]
    if len(out) == len(scores):
        out.remove(int(np.argmin(scores)))
    return out


def _stop_swapped(errors, k, l, delta):
    if len(errors) < k + l:
        return False
    return 1 - np.mean(errors[-l:]) / np.mean(errors[-l - k:-l]) < delta


def _stop_literal(errors, k, l, delta):
    if len(errors) < k + l:
        return False
    return np.mean(errors[-k:]) / np.mean(errors[-k - l:-k]) < delta


def _stop_early(errors, k, l, delta):
    if len(errors) < k + l:
        return True
    return stop_right(errors, k, l, delta)


def _stop_ends(errors, k, l, delta):
    if len(errors) < k + l:
        return False
    return 1 - errors[-1] / errors[-k - l] < delta


def _auc_le(max_errors, threshold):
    return 100 * np.mean([np.mean(max_errors <= k) for k in range(1, threshold + 1)])


def _auc_dropped(max_errors, threshold):
    e = max_errors[np.isfinite(max_errors)]
    return 100 * np.mean([np.mean(e < k) for k in range(1, threshold + 1)])


def _auc_from_zero(max_errors, threshold):
    return 100 * np.mean([np.mean(max_errors < k) for k in range(threshold)])


def _auc_zero_to_delta(max_errors, threshold):
    return 100 * np.mean([np.mean(max_errors < k) for k in range(threshold + 1)])


def _rre_radians(est_i, est_j, gt_i, gt_j):
    return np.radians(rre_right(est_i, est_j, gt_i, gt_j))


def _rre_unclipped(est_i, est_j, gt_i, gt_j):
    R_est, R_gt = est_i[:3, :3] @ est_j[:3, :3].T, gt_i[:3, :3] @ gt_j[:3, :3].T
    return np.degrees(np.arccos((np.trace(R_est.T @ R_gt) - 1) / 2))


def _rre_world_frame(est_i, est_j, gt_i, gt_j):
    R_est, R_gt = est_j[:3, :3].T @ est_i[:3, :3], gt_j[:3, :3].T @ gt_i[:3, :3]
    return np.degrees(np.arccos(np.clip((np.trace(R_est.T @ R_gt) - 1) / 2, -1, 1)))


def _focal(centre="exact", divide=True, x_only=False):
    def focal(xy, pts3d, image_size):
        w, h = image_size
        c = {"exact": [(w - 1) / 2, (h - 1) / 2], "half": [w / 2, h / 2], "none": [0, 0]}[centre]
        a = pts3d[:, :2] / pts3d[:, 2:] if divide else pts3d[:, :2]
        u = xy - c
        if x_only:
            return np.sum(a[:, 0] * u[:, 0]) / np.sum(a[:, 0] ** 2)
        return np.sum(a * u) / np.sum(a * a)
    return focal


PLANTED = [
    ("01.1", "you counted the matches", _sums_counted),
    ("01.1", "a mean, not a sum", _sums_mean),
    ("01.1", "also for pairs without a match", _sums_short),
    ("01.2", "not the camera's centre", _centres_t),
    ("01.2", "a transpose", _centres_no_transpose),
    ("01.2", "a flipped sign", _centres_sign),
    ("02.1", "the confidence weight is missing", _eq1(weighted=False)),
    ("02.1", "the robust kernel is missing", _eq1(kernel=False)),
    ("02.1", "not its square", _eq1(squared=True)),
    ("02.1", "move both pointmaps into the world first", _eq1(world=False)),
    ("02.2", "R must be a rotation", _procrustes_reflection),
    ("02.2", "the weights are missing", _procrustes_unweighted),
    ("02.2", "the scale is missing", _procrustes_no_scale),
    ("03.1", "divide by the depth", _project_no_division),
    ("03.1", "not its inverse", _project_inverted),
    ("03.2", "not d times a unit vector", _eq2(unit=True)),
    ("03.2", "project the *other* view's point", _eq2(same=True)),
    ("03.2", "back-project with K⁻¹, not K", _eq2(with_K=True)),
    ("04.1", "a fraction of the image diagonal", _transfer(pixels=True)),
    ("04.1", "check both directions", _transfer(one_way=True)),
    ("04.1", "inside the image", _transfer(inside=False)),
    ("04.1", "takes points of camera i into camera j", _transfer(inverse=True)),
    ("04.2", "the log's base", _separation(log=np.log10)),
    ("04.2", "the log's base", _separation(log=np.log2)),
    ("04.2", "not ln|C|", _separation(plus=0)),
    ("04.2", "the *smallest* distance", _separation(reduce=np.mean)),
    ("04.2", "the *smallest* distance", _separation(reduce=max)),
    ("04.2", "divide by Scale", _separation(divide=False)),
    ("04.3", "strictly above the threshold", _prune_ge),
    ("04.3", "never prune every community", _prune_all),
    ("04.3", "not the lowest score", _prune_keep_lowest),
    ("05.1", "the wrong window", _stop_swapped),
    ("05.1", "the literal e^j < δ never fires", _stop_literal),
    ("05.1", "no window yet", _stop_early),
    ("05.1", "not the window's end values", _stop_ends),
    ("06.1", "strictly: e < k", _auc_le),
    ("06.1", "failed pairs (error inf) count as misses", _auc_dropped),
    ("06.1", "(not 0, ..., δ − 1)", _auc_from_zero),
    ("06.1", "(not 0, ..., δ)", _auc_zero_to_delta),
    ("06.2", "degrees against radians", _rre_radians),
    ("06.2", "clip the cosine", _rre_unclipped),
    ("06.2", "not R_jᵀ R_i", _rre_world_frame),
    ("07.1", "subtract the principal point", _focal(centre="none")),
    ("07.1", "((W − 1)/2, (H − 1)/2)", _focal(centre="half")),
    ("07.1", "divide by the depth", _focal(divide=False)),
    ("07.1", "use both image coordinates", _focal(x_only=True)),
]


def test_every_hint_of_the_library_has_a_planted_mistake_here():
    planted = {(key, text) for key, text, _ in PLANTED}
    for key, exercise in ex.EXERCISES.items():
        for mistake in exercise.mistakes:
            assert any(k == key and text in mistake.hint for k, text in planted), (key, mistake.hint)


@pytest.mark.parametrize("key, text, wrong", PLANTED, ids=[f"{k}-{t[:30]}" for k, t, _ in PLANTED])
def test_a_planted_mistake_gets_its_hint(key, text, wrong, scene):
    for seed in SEEDS:
        result = ex.evaluate(key, wrong, seed=seed, **_context(key, scene))
        assert result.status == "fail", (seed, result.message)
        assert any(text in h for h in result.hints), (seed, result.message)


def test_under_strict_checks_a_wrong_answer_raises_and_a_stub_does_not(monkeypatch, capsys):
    monkeypatch.setenv("GMSFM_STRICT_CHECKS", "1")  # as the suite's nbval runs of the complete notebooks
    with pytest.raises(ex.CheckFailed, match="hint: percent against fraction"):
        ex.check("06.1", lambda e, t: auc_right(e, t) / 100)
    ex.check("06.1", lambda e, t: (_ for _ in ()).throw(NotImplementedError()))
    assert "not implemented yet" in capsys.readouterr().err
    ex.check("06.1", auc_right)
    assert capsys.readouterr().out.startswith("✓")
