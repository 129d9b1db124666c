"""LM refinement: analytic Jacobians, ML optimum from a warm start, consistent covariance."""

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import least_squares

from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.cameras import (make_camera_model, MODEL_NAMES, project_points,
                                          project_with_jacobian, retract)
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import ConvergenceError, PointsBehindCameraError
from uncal_localizer.core.refine import camera_position_nees, refine
from uncal_localizer.core.rotations import exp_so3
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SQUARE = SceneConfig(intrinsics=Intrinsics(800.0, 800.0, 320.0, 240.0))


def _model(name, scene):
    k = scene.truth.intrinsics
    return make_camera_model(name, intrinsics=k, principal_point=(k.u0, k.v0))


def _perturbed(truth, rng, angle=0.03, shift=0.15, focal=0.05):
    rotation = exp_so3(angle * rng.standard_normal(3)) @ truth.rotation
    position = truth.camera_position + shift * rng.standard_normal(3)
    k = truth.intrinsics
    scale = 1.0 + focal * rng.standard_normal()
    return Candidate(rotation, -rotation @ position,
                     Intrinsics(k.fx * scale, k.fy * scale, k.u0 + 5.0, k.v0 - 5.0))


@pytest.mark.parametrize('name', MODEL_NAMES)
def test_analytic_jacobian_matches_finite_differences(name):
    rng = np.random.default_rng(10)
    scene = random_scene(rng, 12)
    model = _model(name, scene)
    rotation, position = scene.truth.rotation, scene.truth.camera_position
    params = model.pack(scene.truth.intrinsics)
    predicted, depth, jac = project_with_jacobian(scene.points_world, rotation, position,
                                                  model, params)
    assert jac.shape == (24, 6 + model.n_internals)
    pixels, _ = project_points(scene.points_world, rotation, position, model, params)
    assert np.allclose(predicted, np.concatenate((pixels[:, 0], pixels[:, 1])))
    numeric = np.empty_like(jac)
    for k in range(jac.shape[1]):
        columns = []
        for h in (1e-6, -1e-6):
            delta, p = np.zeros(6), params.copy()
            if k < 6:
                delta[k] = h
            else:
                p[k - 6] += h
            r, c = retract(rotation, position, delta)
            out, _ = project_points(scene.points_world, r, c, model, p)
            columns.append(np.concatenate((out[:, 0], out[:, 1])))
        numeric[:, k] = (columns[0] - columns[1]) / 2e-6
    assert np.allclose(jac, numeric, rtol=1e-6, atol=1e-6 * np.abs(jac).max())


@pytest.mark.parametrize('name', MODEL_NAMES)
def test_noise_free_refinement_recovers_truth(name):
    rng = np.random.default_rng(11)
    scene = random_scene(rng, 20, SQUARE)
    result = refine(scene.points_world, scene.pixels, _perturbed(scene.truth, rng),
                    _model(name, scene))
    assert result.converged
    assert np.allclose(result.candidate.camera_position, scene.truth.camera_position,
                       atol=1e-7)
    assert result.rms_px < 1e-6


def test_warm_start_reaches_the_ml_optimum():
    rng = np.random.default_rng(12)
    model = make_camera_model('free')
    for _ in range(5):
        scene = random_scene(rng, 15)
        pixels = scene.noisy_pixels(rng, 1.0)
        result = refine(scene.points_world, pixels, _perturbed(scene.truth, rng), model,
                        tolerance=1e-10)
        truth = scene.truth

        def residuals(x):
            r, c = retract(truth.rotation, truth.camera_position, x[:6])
            out, _ = project_points(scene.points_world, r, c, model, x[6:])
            return (out - pixels).ravel()

        start = np.concatenate((np.zeros(6), model.pack(truth.intrinsics)))
        ref = least_squares(residuals, start, method='lm', xtol=1e-14, ftol=1e-14)
        r, c = retract(truth.rotation, truth.camera_position, ref.x[:6])
        assert result.converged
        assert np.allclose(result.candidate.camera_position, c, atol=1e-6)
        assert np.allclose(result.params, ref.x[6:], atol=1e-4)
        assert result.cost == pytest.approx(2.0 * ref.cost, rel=1e-6)


def test_covariance_is_consistent_nees_chi_square():
    rng = np.random.default_rng(13)
    model = make_camera_model('free')
    nees = []
    for _ in range(200):
        scene = random_scene(rng, 20)
        pixels = scene.noisy_pixels(rng, 1.0)
        result = refine(scene.points_world, pixels, scene.truth, model, tolerance=1e-8)
        assert result.converged
        nees.append(camera_position_nees(result, scene.truth.camera_position))
    mean = np.mean(nees)
    # Mean of 200 chi2(3) draws: 3 +- 3 * sqrt(6 / 200) at ~3 sigma (plus a little for the
    # estimated residual variance and the nonlinearity).
    assert 3.0 - 0.5 < mean < 3.0 + 0.6
    assert stats.kstest(nees, stats.chi2(3).cdf).pvalue > 1e-3


def test_known_sigmas_and_crb_agree_with_covariance():
    rng = np.random.default_rng(14)
    scene = random_scene(rng, 30)
    model = make_camera_model('free')
    sigmas = np.full(30, 0.5)
    pixels = scene.noisy_pixels(rng, 0.5)
    result = refine(scene.points_world, pixels, scene.truth, model, sigmas=sigmas)
    bound = cramer_rao_bound(scene.truth, scene.points_world, 0.5)
    assert result.sigma2 == 1.0
    expected = bound.covariance[:6, :6]
    assert np.allclose(result.pose_covariance, expected, rtol=0.05,
                       atol=0.02 * np.abs(expected).max())
    assert bound.position_rms == pytest.approx(
        np.sqrt(np.trace(result.pose_covariance[:3, :3])), rel=0.05)


def test_robust_loss_rejects_gross_outliers():
    rng = np.random.default_rng(15)
    scene = random_scene(rng, 30)
    pixels = scene.noisy_pixels(rng, 0.5)
    pixels[:4] += 80.0
    model = make_camera_model('free')
    for loss in ('huber', 'cauchy'):
        result = refine(scene.points_world, pixels, scene.truth, model, robust_loss=loss,
                        loss_scale_px=1.5)
        error = np.linalg.norm(result.candidate.camera_position - scene.truth.camera_position)
        assert error < 0.05, loss
        assert np.all(result.weights[:4] < 0.05)


def test_failure_statuses():
    rng = np.random.default_rng(16)
    scene = random_scene(rng, 10)
    model = make_camera_model('free')
    turn = np.diag([-1.0, 1.0, -1.0])
    flipped = Candidate(turn @ scene.truth.rotation, turn @ scene.truth.translation,
                        scene.truth.intrinsics)
    with pytest.raises(PointsBehindCameraError):
        refine(scene.points_world, scene.pixels, flipped, model, raise_on_failure=True)
    far = _perturbed(scene.truth, rng, angle=0.3, shift=1.0, focal=0.3)
    result = refine(scene.points_world, scene.pixels, far, model, max_iterations=1)
    assert result.status == 'max_iterations' and not result.converged
    with pytest.raises(ConvergenceError):
        refine(scene.points_world, scene.pixels, far, model, max_iterations=1,
               raise_on_failure=True)


def test_last_linearised_step_does_not_stop_in_a_curved_valley():
    # n = 8, free model: the cost valley along depth / focal length curves away from the
    # Gauss-Newton model, so a short predicted step is no sign of being at the minimum.
    model = make_camera_model('free')
    rng = np.random.default_rng([2024, 8, 5])
    for _ in range(120):
        scene = random_scene(rng, 8)
        pixels = scene.noisy_pixels(rng, 0.5)
        first = refine(scene.points_world, pixels, scene.truth, model)
        again = refine(scene.points_world, pixels, first.candidate, model, tolerance=1e-12,
                       max_iterations=200)
        assert first.cost - again.cost <= 0.05 * first.cost / (16 - 10)
