"""Levenberg–Marquardt for Eq. 2 (and Eq. 1): Jacobians, the optimum, the focal it recovers."""

import numpy as np
import pytest
import torch

from gmsfm_lite.alignment import global_alignment
from gmsfm_lite.bundle_adjustment import BAConfig, BundleAdjuster, bundle_adjust, start_from_alignment
from gmsfm_lite.correspondences import Correspondences
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.geometry import axis_angle_to_rotmat
from gmsfm_lite.levenberg_marquardt import (LMConfig, ReprojectionCameras, ReprojectionRows,
                                            reprojection_residuals)
from gmsfm_lite.synthetic import SynthConfig, make_scene, synthesize

F64 = torch.float64


def _tiny_problem(seed=0):
    """3 views, 5 keypoints, 8 rows, random poses in front of the points."""
    g = torch.Generator().manual_seed(seed)
    n, ku = 3, 5
    R = axis_angle_to_rotmat(0.3 * torch.randn(n, 3, generator=g, dtype=F64))
    t = torch.tensor([[0.0, 0.0, 4.0], [0.5, -0.2, 4.5], [-0.4, 0.3, 5.0]], dtype=F64)
    cams = ReprojectionCameras(
        R=R, t=t, logf=torch.log(torch.tensor([300.0, 330.0, 360.0], dtype=F64)),
        pp=torch.full((2, n), 100.0, dtype=F64), logd=torch.log(4.0 + torch.rand(ku, generator=g, dtype=F64)),
        xy=100 + 40 * torch.randn(2, ku, generator=g, dtype=F64), kv=torch.tensor([0, 0, 1, 1, 2]))
    src = torch.tensor([0, 1, 2, 3, 4, 0, 2, 4])
    view_dst = torch.tensor([1, 2, 0, 2, 0, 2, 2, 1])
    view_src = cams.kv[src]
    pair = view_dst * n + view_src
    order = torch.argsort(pair, stable=True)
    rows = ReprojectionRows(src=src[order], view_src=view_src[order], view_dst=view_dst[order],
                            observed=100 + 40 * torch.randn(2, 8, generator=g, dtype=F64),
                            weight=torch.rand(8, generator=g, dtype=F64), pair=pair[order],
                            pair_keys=pair[order].numpy(), max_residual=torch.full((8,), 283.0, dtype=F64))
    return cams, rows


def test_analytic_jacobian_matches_autograd():
    cams, rows = _tiny_problem()
    n, ku = cams.R.shape[0], cams.logd.shape[0]

    def residuals(omega, dt, dlogf, dlogd):  # the same left perturbation as the solver
        moved = cams._replace(R=axis_angle_to_rotmat(omega) @ cams.R, t=cams.t + dt, logf=cams.logf + dlogf,
                              logd=cams.logd + dlogd)
        return reprojection_residuals(moved, rows)[0]

    zeros = (torch.zeros(n, 3, dtype=F64), torch.zeros(n, 3, dtype=F64), torch.zeros(n, dtype=F64),
             torch.zeros(ku, dtype=F64))
    j_omega, j_t, j_f, j_d = torch.autograd.functional.jacobian(residuals, zeros)
    expected = torch.cat([torch.cat([j_omega, j_t, j_f[..., None]], -1).reshape(2, 8, n * 7), j_d], -1)

    e, _, A, usable = reprojection_residuals(cams, rows, jacobian=True)
    assert usable.all()
    J, J_depth = A[:, :14], A[:, 15]
    torch.testing.assert_close(A[:, 14], e, rtol=0, atol=0)
    analytic = torch.zeros(2, 8, n * 7 + ku, dtype=F64)
    r = torch.arange(8)
    for side, view in ((0, rows.view_src), (1, rows.view_dst)):
        for j in range(7):
            analytic[:, r, view * 7 + j] += J[:, side * 7 + j]
    analytic[:, r, n * 7 + rows.src] += J_depth
    torch.testing.assert_close(analytic, expected, rtol=1e-9, atol=1e-9)
    # LM's own rows are float32 (mixed precision): the same numbers to float32's precision
    out = torch.empty((2, 16, 8), dtype=torch.float32)
    A32 = reprojection_residuals(cams, rows, jacobian=True, out=out)[2]
    assert A32.dtype == torch.float32
    torch.testing.assert_close(A32.double(), A, rtol=1e-5, atol=1e-4)


def test_analytic_jacobian_with_the_principal_point_matches_autograd():
    # k = 9: the principal point's columns after the log focal, of both views; the rest unchanged
    cams, rows = _tiny_problem(seed=1)
    n, ku, k = cams.R.shape[0], cams.logd.shape[0], 9

    def residuals(omega, dt, dlogf, dpp, dlogd):
        moved = cams._replace(R=axis_angle_to_rotmat(omega) @ cams.R, t=cams.t + dt, logf=cams.logf + dlogf,
                              pp=cams.pp + dpp.T, logd=cams.logd + dlogd)
        return reprojection_residuals(moved, rows)[0]

    zeros = (torch.zeros(n, 3, dtype=F64), torch.zeros(n, 3, dtype=F64), torch.zeros(n, dtype=F64),
             torch.zeros(n, 2, dtype=F64), torch.zeros(ku, dtype=F64))
    j_omega, j_t, j_f, j_pp, j_d = torch.autograd.functional.jacobian(residuals, zeros)
    expected = torch.cat([torch.cat([j_omega, j_t, j_f[..., None], j_pp], -1).reshape(2, 8, n * k), j_d], -1)
    sqrt_w = torch.linspace(0.5, 2.0, 8, dtype=F64)  # a row weight, which ∂e/∂pp_b must carry too
    e, _, A, _ = reprojection_residuals(cams, rows, jacobian=True, row_weight=lambda r, usable: sqrt_w ** 2,
                                        principal_point=True)
    assert A.shape == (2, 2 * k + 2, 8)
    torch.testing.assert_close(A[:, 2 * k], e * sqrt_w, rtol=1e-12, atol=1e-12)
    analytic = torch.zeros(2, 8, n * k + ku, dtype=F64)
    r = torch.arange(8)
    for side, view in ((0, rows.view_src), (1, rows.view_dst)):
        for j in range(k):
            analytic[:, r, view * k + j] += A[:, side * k + j]
    analytic[:, r, n * k + rows.src] += A[:, 2 * k + 1]
    torch.testing.assert_close(analytic, expected * sqrt_w[None, :, None], rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module", params=[7, 9], ids=["principal-point-held", "principal-point-free"])
def schur_problem(request):
    """A 6-view scene's LM linearisation (float64 rows, some depths held) and, independently of its
    analytic Jacobian, the dense normal equations: J by autograd, ``J^T W J`` and ``J^T W e``.
    With 7 camera parameters per view, or 9 (the principal point free)."""
    from gmsfm_lite.levenberg_marquardt import MIN_RESIDUAL_PX, ReprojectionProblem, SchurStructure, irls_weight

    scene, _ = synthesize(SynthConfig(n_views=6, keypoints_per_view=50), seed=0)
    corr = Correspondences.from_scene(scene)
    ga = global_alignment(scene, corr)
    c, K, d = start_from_alignment(scene, ga)
    views = np.flatnonzero(ga.aligned)
    ba = BundleAdjuster(scene, corr, c, K, d, views, BAConfig(solver="lm"))
    rows = ba._lm_plan(np.arange(len(ba.corr)), compact=False).rows
    n, ku = scene.n_views, len(ba.used_kp)
    cams = ba.cameras_float64()
    k = request.param
    camera_free = torch.zeros(n, k, dtype=torch.bool)
    camera_free[views] = True
    camera_free[ga.anchor, :6] = False  # the gauge view's pose is held, its focal is not
    depth_free = torch.ones(ku, dtype=torch.bool)
    depth_free[::7] = False  # some depths held too, so that held columns are tested
    structure = SchurStructure(rows, ba._kv.numpy(), n, "cpu")
    system = ReprojectionProblem(cams, rows, camera_free, depth_free, 0.5, structure, cams.logd.clone(),
                                 F64).linearise()

    def residuals(theta):  # e (2, R) at the parameters moved by the full step vector theta
        dc = theta[: n * k].reshape(n, k)
        pp = cams.pp + dc[:, 7:9].T if k == 9 else cams.pp
        return reprojection_residuals(cams._replace(R=axis_angle_to_rotmat(dc[:, :3]) @ cams.R, t=cams.t + dc[:, 3:6],
                                                    logf=cams.logf + dc[:, 6], pp=pp, logd=cams.logd + theta[n * k:]),
                                      rows)[0]

    zero = torch.zeros(n * k + ku, dtype=F64)
    J = torch.autograd.functional.jacobian(residuals, zero, vectorize=True).reshape(2 * len(rows.src), -1)
    e, r, _, usable = reprojection_residuals(cams, rows, jacobian=True)
    W = (irls_weight(r, rows.weight, 0.5, MIN_RESIDUAL_PX) * usable).repeat(2)  # x rows, then y rows
    H, g = J.T @ (W[:, None] * J), J.T @ (W * e.reshape(-1))
    free = torch.cat([camera_free.reshape(-1), depth_free])
    return system, H, g, free, n * k


@pytest.mark.parametrize("mu", [1e-4, 1e-2, 1.0])
def test_schur_step_is_the_dense_solve_of_the_damped_normal_equations(schur_problem, mu):
    # the Schur path (reduced camera system, then the depths by back-substitution) against one dense
    # solve of (J^T W J + μ D) δ = −J^T W e over every free parameter, all in float64
    from gmsfm_lite.levenberg_marquardt import marquardt_diagonal

    system, H, g, free, n_cam = schur_problem
    assert H.shape[0] < 2 * len(system.problem.rows.src)  # more residuals than unknowns
    solved = system.solve(mu)
    assert solved is not None, f"the reduced camera system at mu = {mu:g} is not positive definite"
    step, predicted = solved
    diag = torch.diagonal(H)  # Marquardt's D, floored per block as the solver floors it
    D = torch.cat([marquardt_diagonal(diag[:n_cam]), marquardt_diagonal(diag[n_cam:])])
    dense = torch.zeros_like(g)
    dense[free] = torch.linalg.solve((H + mu * torch.diag(D))[free][:, free], -g[free])
    assert (step[~free] == 0).all()
    print(f"mu {mu:g}: |schur - dense| / |dense| = {float((step - dense).norm() / dense.norm()):.1e}")
    assert float((step - dense).norm() / dense.norm()) < 1e-8
    # the decrease the model predicts is the quadratic model's, −g^T δ − ½ δ^T H δ
    assert predicted == pytest.approx(float(-g @ dense - 0.5 * dense @ H @ dense), rel=1e-8)


def test_a_bounded_depth_step_keeps_the_cameras_step_and_predicts_its_own_decrease(schur_problem, monkeypatch):
    # a depth the residuals hardly see gets a Newton step that sends its point through a camera; the
    # solver bounds each log-depth step. With the bound far below this scene's steps, most depths
    # are clipped: the cameras' step stays the dense solve's, each depth's is the dense one clipped,
    # and the predicted decrease is the quadratic model's at the clipped step, not at the solve's
    import gmsfm_lite.levenberg_marquardt as lm

    system, H, g, free, n_cam = schur_problem
    mu = 1e-4
    diag = torch.diagonal(H)
    D = torch.cat([lm.marquardt_diagonal(diag[:n_cam]), lm.marquardt_diagonal(diag[n_cam:])])
    dense = torch.zeros_like(g)
    dense[free] = torch.linalg.solve((H + mu * torch.diag(D))[free][:, free], -g[free])
    bound = 0.1 * float(dense[n_cam:].abs().max())
    monkeypatch.setattr(lm, "MAX_LOG_DEPTH_STEP", bound)
    step, predicted = system.solve(mu)
    clipped = dense[n_cam:].clamp(-bound, bound)
    assert int((dense[n_cam:].abs() > bound).sum()) > 0
    torch.testing.assert_close(step[:n_cam], dense[:n_cam], rtol=1e-8, atol=1e-12)
    torch.testing.assert_close(step[n_cam:], clipped, rtol=1e-8, atol=1e-12)
    model = float(-g @ step - 0.5 * step @ H @ step)
    assert predicted == pytest.approx(model, rel=1e-8)
    assert predicted != pytest.approx(float(-g @ dense - 0.5 * dense @ H @ dense), rel=1e-3)


@pytest.fixture(scope="module")
def orbit_small():
    scene = make_scene("orbit-small", seed=0)
    corr = Correspondences.from_scene(scene)
    return scene, corr, global_alignment(scene, corr)


def test_lm_reaches_a_lower_eq2_cost_than_adam(orbit_small):
    scene, corr, ga = orbit_small
    adam, adam_ba = bundle_adjust(scene, corr, ga)
    lm, lm_ba = bundle_adjust(scene, corr, ga, BAConfig(solver="lm"))
    print(f"orbit-small: Eq. 2 Adam-500 {adam_ba.cost():.6f} ({adam.seconds:.1f} s), "
          f"LM {lm_ba.cost():.6f} after {len(lm.error_history)} iterations ({lm.seconds:.1f} s); "
          f"e_rep {adam.final_error:.4f} vs {lm.final_error:.4f} px")
    assert lm.solver == "lm" and 0 < len(lm.error_history) <= 500
    assert lm_ba.cost() <= adam_ba.cost()
    assert lm.final_error <= adam.final_error * 1.001
    assert np.isfinite(lm.depth[np.isfinite(lm.depth)]).all() and (lm.depth[np.isfinite(lm.depth)] > 0).all()
    fixed = ga.anchor
    np.testing.assert_allclose(lm.cam_from_world[fixed], ga.cam_from_world[fixed], atol=1e-6)


def test_float32_jacobian_rows_reach_the_float64_optimum(orbit_small):
    # mixed precision (the default) against float64 throughout, both run far past the default stop:
    # the same minimum of Eq. 2 to the relative precision LM's default stop works at (ftol)
    scene, corr, ga = orbit_small
    tight = dict(ftol=1e-10, xtol=1e-12)
    mixed, mixed_ba = bundle_adjust(scene, corr, ga, BAConfig(solver="lm", lm=LMConfig(**tight)))
    full, full_ba = bundle_adjust(scene, corr, ga,
                                  BAConfig(solver="lm", lm=LMConfig(jacobian_precision="float64", **tight)))
    print(f"Eq. 2: float32 rows {mixed_ba.cost():.8f} ({len(mixed.error_history)} iterations), "
          f"float64 {full_ba.cost():.8f} ({len(full.error_history)})")
    assert mixed_ba.cost() == pytest.approx(full_ba.cost(), rel=LMConfig().ftol)
    # How far may a focal move while Eq. 2 stays within ftol of its minimum? With the depths eliminated
    # (the reduced camera system S at the float64 optimum, the IRLS curvature), raising Eq. 2 by
    # ftol·cost along the focal alone takes |δ log f| = sqrt(2 ftol cost (S⁻¹)_ff). The float32 rows may
    # move a focal by no more than that: the claim "the same minimum within ftol", for the focals.
    # Measured: 0.38 of it on this scene (seed 0) with torch threads 1 and 2 (0.1127 px, the figure that
    # failed the older bound "a tenth of the focal's error", 0.1097 px, on another machine); 0.54 on seed 1,
    # 0.08 on seed 2 (one thread). (On seed 2 the float32 rows stop 3.2e-5 above the float64 cost, outside
    # ftol: the cost check above holds for this scene, not for every one.)
    from gmsfm_lite.levenberg_marquardt import ReprojectionProblem

    views = np.flatnonzero(ga.aligned)
    n = scene.n_views
    plan = full_ba._lm_plan(np.arange(len(full_ba.corr)), compact=False)
    rows, structure = plan.rows, plan.structure
    at = full_ba.cameras_float64()
    camera_free = torch.zeros(n, 7, dtype=torch.bool)
    camera_free[views] = True
    camera_free[ga.anchor, :6] = False
    system = ReprojectionProblem(at, rows, camera_free, torch.ones(len(full_ba.used_kp), dtype=torch.bool), 0.5,
                                 structure, at.logd.clone(), F64).linearise()
    S = system.reduced_system(1e-12)[0]  # a depth without a usable row has H_dd = 0: a trace of damping
    free = torch.nonzero(camera_free.reshape(-1)).squeeze(1)
    variance = torch.zeros(n * 7, dtype=F64)
    variance[free] = torch.diagonal(torch.linalg.pinv(S[free][:, free]))  # Eq. 2's free scale: S is singular
    f = full.K[views, 0, 0]
    allowed = f * np.sqrt(2 * LMConfig().ftol * full_ba.cost() * variance[views * 7 + 6].numpy())
    moved = np.abs(mixed.K[views, 0, 0] - f)
    print(f"focal: float32 rows move it by {moved.max():.4f} px at most, {np.max(moved / allowed):.2f} of what "
          f"ftol allows ({allowed.min():.3f}-{allowed.max():.3f} px)")
    assert (moved < allowed).all()


def test_lm_recovers_a_focal_that_starts_twice_too_small():
    scene = make_scene("orbit-clean", seed=0)
    corr = Correspondences.from_scene(scene)
    ga = global_alignment(scene, corr)
    c, K, d = start_from_alignment(scene, ga)
    K = K.copy()
    K[:, 0, 0] = K[:, 1, 1] = scene.gt_K[:, 0, 0] / 2  # every focal half the true one
    views = np.flatnonzero(ga.aligned)
    true_f = scene.gt_K[views, 0, 0]
    ends = {}
    for solver in ("adam", "lm"):
        ba = BundleAdjuster(scene, corr, c, K, d, views, BAConfig(solver=solver))
        ba.optimize(500, fixed_views=[ga.anchor])
        ends[solver] = np.abs(ba.intrinsics()[views, 0, 0] / true_f - 1)
    print(f"focal start 0.5x: largest relative focal error at the end, Adam-500 {ends['adam'].max():.3f}, "
          f"LM {ends['lm'].max():.4f}")
    assert ends["lm"].max() < 0.02


def test_lm_settings_are_checked():
    with pytest.raises(ConfigError, match="solver"):
        BAConfig(solver="newton")
    with pytest.raises(ConfigError, match="shared_focal"):
        BAConfig(solver="lm", shared_focal=True)
    with pytest.raises(ConfigError, match="damping"):
        LMConfig(damping=0)
    with pytest.raises(ConfigError, match="jacobian_precision"):
        LMConfig(jacobian_precision="float16")


def test_same_optimum_as_scipy_least_squares():
    """A 6-view scene (329 matches): scipy's trf (sparse Jacobian) finds the point LM ends at.

    scipy has no kernel on a 2-vector's norm, so it is given the IRLS-equivalent problem:
    with the weights ``W* = w ρ'(r*) / r*`` at LM's end, ``½ Σ W* ‖e‖²`` has its stationary
    point where Eq. 2 has one (the gradients agree there). scipy minimises that smooth
    problem from the same start, independently of LM's Jacobians (finite differences on
    the sparsity pattern). LM stops at its 300-iteration cap, not at a tolerance: IRLS on a kernel
    that is L1-like near 0 (ρ'(0) = 1) converges only linearly at the end. So Eq. 2 is compared at
    where LM stops, by LM's own measure of what is left (below); focals within 1e-4 relative.
    Measured (float32 rows, here and on the machine where a fixed rel=1e-6 failed: LM 1.2908857,
    scipy 1.2908842): Eq. 2 falls 1.47e-6 from LM's end to scipy's, 3.5 times the 4.2e-7 LM's model
    predicts (the bounds: 1 to 2/g = 4 times); focals 6.0e-5. Translations are not compared: Eq. 2
    leaves the scale free.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    from gmsfm_lite.levenberg_marquardt import MIN_RESIDUAL_PX, irls_weight, robust_cost

    scene, _ = synthesize(SynthConfig(n_views=6, keypoints_per_view=60), seed=0)
    corr = Correspondences.from_scene(scene)
    ga = global_alignment(scene, corr)
    c, K, d = start_from_alignment(scene, ga)
    views = np.flatnonzero(ga.aligned)
    ba = BundleAdjuster(scene, corr, c, K, d, views, BAConfig(solver="lm", lm=LMConfig(ftol=1e-12, xtol=1e-12)))
    rows = ba._lm_plan(np.arange(len(ba.corr)), compact=False).rows
    start = ba.cameras_float64()
    iterations = len(ba.optimize(300, fixed_views=[ga.anchor]))

    n, ku = scene.n_views, len(ba.used_kp)
    free = np.zeros((n, 7), bool)
    free[views] = True
    free[ga.anchor, :6] = False
    free_index = np.flatnonzero(np.concatenate([free.ravel(), np.ones(ku, bool)]))

    def moved(theta):
        full = np.zeros(n * 7 + ku)
        full[free_index] = theta
        step = torch.tensor(full)
        dc = step[: n * 7].reshape(n, 7)
        return start._replace(R=axis_angle_to_rotmat(dc[:, :3]) @ start.R, t=start.t + dc[:, 3:6],
                              logf=start.logf + dc[:, 6], logd=start.logd + step[n * 7:])

    with torch.no_grad():
        lm_end = start._replace(R=ba._R_base.double(), t=ba._t.double(), logf=ba._logf.double(),
                                logd=ba._logd.double())
    r_lm = reprojection_residuals(lm_end, rows)[1]
    sqrt_w = torch.sqrt(irls_weight(r_lm, rows.weight, 0.5, MIN_RESIDUAL_PX))

    def residuals(theta):
        return (reprojection_residuals(moved(theta), rows)[0] * sqrt_w).numpy().ravel()  # (2R,) x then y

    sparsity = lil_matrix((2 * len(rows.src), n * 7 + ku), dtype=int)
    for i, (a, b, s) in enumerate(zip(rows.view_src.tolist(), rows.view_dst.tolist(), rows.src.tolist())):
        for row in (i, len(rows.src) + i):
            sparsity[row, a * 7: a * 7 + 7] = sparsity[row, b * 7: b * 7 + 7] = sparsity[row, n * 7 + s] = 1
    fit = least_squares(residuals, np.zeros(len(free_index)), jac_sparsity=sparsity[:, free_index], method="trf",
                        x_scale="jac", ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=400)
    scipy_end = moved(fit.x)
    lm_cost = robust_cost(r_lm, rows.weight, 0.5)
    scipy_cost = robust_cost(reprojection_residuals(scipy_end, rows)[1], rows.weight, 0.5)
    lm_f, scipy_f = torch.exp(lm_end.logf)[views], torch.exp(scipy_end.logf)[views]
    print(f"Eq. 2: LM {lm_cost:.10f}, scipy trf {scipy_cost:.10f} ({fit.nfev} evaluations, {fit.message}); "
          f"largest focal difference {float((lm_f / scipy_f - 1).abs().max()):.1e}")
    # How far LM's end is from the optimum, in its own terms: the decrease its Gauss-Newton model
    # predicts for the next (undamped) step of the weighted problem at its end. scipy's point is that
    # problem's minimum, and the weighted problem majorises Eq. 2 there (ρ(√s) is concave in s), so
    # Eq. 2 falls by at least that decrease (less scipy's own ftol); and by at most 2/g = 4 times it
    # (a residual that falls to 0 gains at most 2/g times its model's decrease for g = 0.5).
    from gmsfm_lite.levenberg_marquardt import ReprojectionProblem, SchurStructure

    camera_free = torch.tensor(free)
    structure = SchurStructure(rows, ba._kv.numpy(), n, "cpu")
    system = ReprojectionProblem(lm_end, rows, camera_free, torch.ones(ku, dtype=torch.bool), 0.5, structure,
                                 lm_end.logd.clone(), F64).linearise()
    _, predicted = system.solve(1e-9)
    gap = lm_cost - scipy_cost
    print(f"LM {iterations} iterations; Eq. 2 falls {gap:.3e} from LM's end to scipy's, its model "
          f"predicts {predicted:.3e} (ratio {gap / predicted:.2f})")
    assert fit.success
    assert predicted * (1 - 1e-3) - 1e-10 * lm_cost <= gap <= 4 * predicted
    torch.testing.assert_close(lm_f, scipy_f, rtol=1e-4, atol=0)


def test_sparsity_patterns_for_the_notebook(orbit_small):
    scene, corr, ga = orbit_small
    c, K, d = start_from_alignment(scene, ga)
    ba = BundleAdjuster(scene, corr, c, K, d, np.flatnonzero(ga.aligned), BAConfig(solver="lm"))
    jac, reduced = ba.sparsity()
    n, ku = scene.n_views, len(ba.used_kp)
    assert jac.shape == (2, 2 * len(ba.corr) * 15)  # each direction: 7 + 7 camera columns, one depth
    assert jac[1].max() < 7 * n + ku and np.bincount(jac[0]).max() == 15
    assert reduced.shape == (n, n) and (reduced == reduced.T).all() and reduced.diagonal().all()


def test_command_line_solver_options_reach_the_config():
    from gmsfm_lite.cli import _pipeline_config, _solver_config, build_parser

    args = build_parser().parse_args(["run", "scene.npz", "--out", "out", "--solver", "lm", "--ba-iterations", "50"])
    cfg = _pipeline_config(args)
    assert (cfg.ba.solver, cfg.ba.iterations, cfg.alignment.solver, cfg.alignment.gauge) == ("lm", 50, "lm", "smallest")
    args = build_parser().parse_args(["ablation", "--out", "abl", "--solver", "lm", "--ga-solver", "adam"])
    assert (_solver_config(args).ba.solver, _solver_config(args).alignment.solver) == ("lm", "adam")
    assert _pipeline_config(build_parser().parse_args(["run", "s.npz", "--out", "o"])).ba.solver == "adam"


def test_a_sub_problem_in_its_own_numbering_takes_the_same_step():
    """MSO's sub-problems hold only their own views and keypoints (``_lm_plan(compact=True)``): one LM
    step on a Neighbor-like subset equals the step of the same rows in the scene's numbering."""
    from gmsfm_lite.levenberg_marquardt import ReprojectionCameras, ReprojectionProblem

    scene, _ = synthesize(SynthConfig(n_views=10, keypoints_per_view=80), seed=1)
    corr = Correspondences.from_scene(scene)
    ga = global_alignment(scene, corr)
    c, K, d = start_from_alignment(scene, ga)
    ba = BundleAdjuster(scene, corr, c, K, d, np.flatnonzero(ga.aligned), BAConfig(solver="lm"))
    subset = np.flatnonzero(ga.aligned)[2:7]
    rows = ba.rows_within(subset)
    steps = {}
    for compact in (True, False):
        plan = ba._lm_plan(rows, compact=compact)
        v, k = plan.views, plan.kps
        full = ba.cameras_float64()
        cams = ReprojectionCameras(R=full.R[v], t=full.t[v], logf=full.logf[v], pp=full.pp[:, v],
                                   logd=full.logd[k], xy=full.xy[:, k], kv=plan.kv)
        free = torch.zeros(scene.n_views, 7, dtype=torch.bool)
        free[subset] = True
        free[subset[0], :6] = False
        # every depth free: in the scene's numbering, a keypoint without a row has no gradient and steps 0
        problem = ReprojectionProblem(cams, plan.rows, free[v], torch.ones(len(k), dtype=torch.bool), 0.5,
                                      plan.structure, ba._logd_start[k], F64)
        step, _ = problem.linearise().solve(1e-3)
        n_local = len(v)
        cam_step = torch.zeros(scene.n_views, 7, dtype=F64)
        cam_step[v] = step[: 7 * n_local].reshape(n_local, 7)
        depth_step = torch.zeros(len(ba.used_kp), dtype=F64)
        depth_step[k] = step[7 * n_local:]
        steps[compact] = (cam_step, depth_step)
        if compact:
            assert n_local == len(subset) and len(k) < len(ba.used_kp)
    for a, b in zip(steps[True], steps[False]):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


def test_lm_with_a_free_principal_point_moves_a_wrong_one_towards_the_truth(orbit_small):
    # half the views start with the principal point 14.4 px off (the truth is the centre); LM with it
    # free brings those nearer, held leaves it where it started. Weakly: a principal-point shift is a
    # small rotation to first order, so the views that started right drift by a few pixels too
    from gmsfm_lite.levenberg_marquardt import PP_RANGE

    scene, corr, ga = orbit_small
    c, K, d = start_from_alignment(scene, ga)
    K = K.copy()
    shifted = np.arange(scene.n_views) % 2 == 0
    K[shifted, :2, 2] += (12.0, -8.0)
    views = np.flatnonzero(ga.aligned)
    ends = {}
    for free in (False, True):
        ba = BundleAdjuster(scene, corr, c, K, d, views, BAConfig(solver="lm", optimize_principal_point=free))
        ba.optimize(100, fixed_views=[ga.anchor])
        ends[free] = (ba.intrinsics()[:, :2, 2], ba.cost())
    err = {free: np.linalg.norm(pp - scene.gt_K[:, :2, 2], axis=1) for free, (pp, _) in ends.items()}
    np.testing.assert_allclose(ends[False][0], K[:, :2, 2], atol=1e-3)
    assert err[True][shifted].mean() < 0.6 * err[False][shifted].mean()
    assert ends[True][1] < ends[False][1]
    off_centre = np.abs(ends[True][0] - (scene.image_sizes - 1) / 2)
    assert (off_centre <= PP_RANGE * scene.image_sizes.max(1)[:, None] + 1e-3).all()
