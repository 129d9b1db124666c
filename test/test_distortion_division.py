"""auto's one-parameter lens: the division model, fitted internally and published in plumb_bob."""

import cv2
from jacobians import numeric_jacobian
import numpy as np
import pytest

from uncal_localizer import solve_pose
from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.cameras.radial import (conversion_radii, division_to_plumb_bob,
                                                 DivisionIntrinsics, RadialIntrinsics)
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.pose_radial import division_model
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SIZE = (640, 480)
TRUE_K = Intrinsics(800.0, 790.0, 330.0, 250.0)
CONFIG = SceneConfig(intrinsics=TRUE_K)
# Division coefficient on normalised coordinates: bench.distortion's k = -0.2 on offsets
# over the 400 px half-diagonal is lam = -0.2 (800 / 400)^2.
LAM = -0.8


def division_scene(rng, n, lam=LAM):
    """Return (scene, noise-free pixels through the division lens, its DivisionIntrinsics)."""
    scene = random_scene(rng, n, CONFIG)
    truth = DivisionIntrinsics(*TRUE_K.as_array(), lam)
    model = division_model(make_camera_model('free'))
    projector = model.projector(np.ascontiguousarray(scene.points_world.T))
    predicted, _, _ = projector(scene.truth.rotation, scene.truth.translation,
                                model.pack(truth))
    return scene, predicted.reshape(2, n).T, truth


def undistort_division(pixels, k: DivisionIntrinsics):
    """Return the truly undistorted pixels (same K): a_u = a_d / (1 + lam r_d^2)."""
    ab = (pixels - (k.u0, k.v0)) / (k.fx, k.fy)
    ab = ab / (1.0 + k.lam * np.sum(ab * ab, axis=1))[:, None]
    return ab * (k.fx, k.fy) + (k.u0, k.v0)


@pytest.mark.parametrize('name', ['free', 'square', 'focal'])
def test_division_jacobian_matches_finite_differences(name):
    rng = np.random.default_rng(41)
    scene = random_scene(rng, 12, CONFIG)
    model = division_model(make_camera_model(name, image_size=SIZE))
    params = model.pack(DivisionIntrinsics(*TRUE_K.as_array(), LAM))
    projector = model.projector(np.ascontiguousarray(scene.points_world.T))
    rotation, translation = scene.truth.rotation, scene.truth.translation
    predicted, jac_t, numeric = numeric_jacobian(projector, rotation, translation, params)
    assert np.allclose(jac_t, numeric, rtol=1e-4, atol=1e-3)
    # The prediction is the division lens: undistorting it gives the pinhole projection.
    k = model.unpack(params)
    pinhole = Candidate(rotation, translation, Intrinsics(k.fx, k.fy, k.u0, k.v0))
    assert np.allclose(undistort_division(predicted.reshape(2, -1).T, k),
                       pinhole.project(scene.points_world), atol=1e-9)


def test_division_to_plumb_bob_is_the_nearest_plumb_bob_lens_over_the_image():
    k = DivisionIntrinsics(*TRUE_K.as_array(), LAM)
    radii = conversion_radii(k, SIZE)
    (k1, k2), jacobian = division_to_plumb_bob(LAM, radii)
    assert k1 < 0.0 < k2  # barrel, with the division lens's positive r^4 term
    # Derivative by finite differences (the covariance is propagated through it).
    h = 1e-6
    plus, _ = division_to_plumb_bob(LAM + h, radii)
    assert np.allclose((plus - (k1, k2)) / h, jacobian, rtol=1e-4)
    # cv2.undistortPoints with the published K and D undoes the division lens over the
    # image to about half a pixel RMS (the image grid; up to 2 px at the far corner,
    # where plumb_bob's two terms cannot follow this k = -0.2 lens).
    u, v = np.meshgrid(np.linspace(0, SIZE[0], 33), np.linspace(0, SIZE[1], 25))
    grid = np.column_stack((u.ravel(), v.ravel()))
    published = RadialIntrinsics(*TRUE_K.as_array(), k1, k2)
    ours = cv2.undistortPoints(grid.reshape(-1, 1, 2), published.matrix,
                               np.array(published.plumb_bob), P=published.matrix)
    error = np.linalg.norm(ours.reshape(-1, 2) - undistort_division(grid, k), axis=1)
    assert np.sqrt(np.mean(error ** 2)) < 0.7 and error.max() < 2.5
    # k1 alone (the first-order term, lam) would leave tens of pixels.
    alone = cv2.undistortPoints(grid.reshape(-1, 1, 2), published.matrix,
                                np.array((LAM, 0.0, 0.0, 0.0, 0.0)), P=published.matrix)
    assert np.linalg.norm(alone.reshape(-1, 2) - undistort_division(grid, k), axis=1).max() > 20


def test_auto_solves_a_division_lens_exactly_and_publishes_plumb_bob():
    """
    Noise-free division-lens views at n = 12: auto's pose is exact (plumb_bob's was not).

    Before, auto fitted plumb_bob k1 (k2) on these views: a model error of about a
    millimetre in the camera centre (median of these ten views 1.0 mm, up to 3.8 mm).
    """
    rng = np.random.default_rng(31)
    for index in range(10):
        scene, pixels, truth = division_scene(rng, 12)
        est = solve_pose(scene.points_world, pixels, image_size=SIZE, distortion='auto',
                         rng=index)
        assert np.linalg.norm(est.camera_position - scene.truth.camera_position) < 1e-6
        d = est.distortion
        assert d.solved_in == 'division' and d.model == 'radial2'
        assert np.isclose(d.solved_coefficients[0], LAM, atol=1e-6)
        # Published: plumb_bob D = [k1, k2, 0, 0, 0] in the estimate and its intrinsics.
        assert isinstance(est.intrinsics, RadialIntrinsics)
        assert np.allclose(est.intrinsics.plumb_bob, d.plumb_bob) and d.plumb_bob[1] != 0.0
        k = est.intrinsics
        published = cv2.undistortPoints(pixels.reshape(-1, 1, 2), k.matrix,
                                        np.array(k.plumb_bob), P=k.matrix).reshape(-1, 2)
        error = np.linalg.norm(published - undistort_division(pixels, truth), axis=1)
        assert np.sqrt(np.mean(error ** 2)) < 0.75
        # lam's variance propagated to (k1, k2): rank one, positive, finite.
        assert d.covariance.shape == (2, 2) and np.all(np.isfinite(d.covariance))
        assert d.covariance[0, 0] > 0.0 and abs(np.linalg.det(d.covariance)) < 1e-12


def test_auto_keeps_plumb_bob_where_it_fits_better():
    """
    A plumb_bob lens with a negative k2 seen by 50 landmarks: the division lens cannot follow.

    (Its r^4 term is 2 lam^2 > 0; with k2 = 0 the two lenses are nearly one, and the
    division fit is kept.)
    """
    rng = np.random.default_rng(43)
    for index in range(5):
        scene = random_scene(rng, 50, CONFIG)
        truth = RadialIntrinsics(*TRUE_K.as_array(), -0.3, -0.2)
        pixels = Candidate(scene.truth.rotation, scene.truth.translation,
                           truth).project(scene.points_world)
        noisy = pixels + 0.2 * rng.standard_normal(pixels.shape)
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='auto',
                         rng=index)
        assert est.distortion.solved_in == 'plumb_bob'
        assert abs(est.distortion.coefficients[0] + 0.3) < 0.1


def test_warm_auto_from_a_division_fit_refits_the_division_lens():
    """A warm auto solve from a division-lens estimate stays in the division model."""
    rng = np.random.default_rng(47)
    scene, pixels, truth = division_scene(rng, 20)
    first = pixels + 0.3 * rng.standard_normal(pixels.shape)
    cold = solve_pose(scene.points_world, first, image_size=SIZE, distortion='auto', rng=1)
    assert cold.distortion.solved_in == 'division'
    second = pixels + 0.3 * rng.standard_normal(pixels.shape)
    warm = solve_pose(scene.points_world, second, image_size=SIZE, distortion='auto',
                      prior=cold)
    assert not warm.cold_start and warm.distortion.solved_in == 'division'
    assert abs(warm.distortion.solved_coefficients[0] - LAM) < 0.1
    assert isinstance(warm.intrinsics, RadialIntrinsics)
    assert np.linalg.norm(warm.camera_position - scene.truth.camera_position) < 0.05
