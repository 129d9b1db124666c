"""solve_pose: fields, each model, equivariance, warm starts and the n = 5 ambiguity."""

import subprocess
import sys

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from uncal_localizer import PoseEstimate, solve_pose
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.rotations import exp_so3, quaternion_to_rotation
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SIZE = (640, 480)


def _error(estimate, scene):
    return float(np.linalg.norm(estimate.camera_position - scene.truth.camera_position))


def test_fields_and_noise_free_exact():
    scene = random_scene(np.random.default_rng(30), 12)
    est = solve_pose(scene.points_world, scene.pixels, image_size=SIZE, rng=0)
    assert isinstance(est, PoseEstimate)
    assert _error(est, scene) < 1e-8
    assert np.allclose(est.rotation, scene.truth.rotation, atol=1e-9)
    assert np.allclose(est.translation, scene.truth.translation, atol=1e-8)
    assert np.allclose(est.intrinsics.as_array(), scene.truth.intrinsics.as_array(), atol=1e-5)
    assert est.covariance.shape == (6, 6) and est.intrinsics_covariance.shape == (4, 4)
    assert est.intrinsics_names == ('fx', 'fy', 'u0', 'v0')
    assert est.inliers.dtype == bool and est.inliers.all()
    assert est.rms_px < 1e-6 and est.iterations >= 0
    assert est.model == 'free' and est.method == 'reprojection' and est.cold_start
    assert not est.ambiguous and est.fallback_reason is None
    assert np.allclose(quaternion_to_rotation(est.orientation_quaternion), est.rotation.T)
    candidate = est.as_candidate()
    assert isinstance(candidate, Candidate)
    assert np.allclose(candidate.project(scene.points_world), scene.pixels, atol=1e-6)


@pytest.mark.parametrize('model', ['free', 'square', 'focal', 'calibrated'])
def test_each_model_noisy(model):
    config = SceneConfig(intrinsics=Intrinsics(800.0, 800.0, 320.0, 240.0))
    rng = np.random.default_rng(31)
    scene = random_scene(rng, 20, config)
    pixels = scene.noisy_pixels(rng, 0.5)
    est = solve_pose(scene.points_world, pixels, model=model, image_size=SIZE,
                     intrinsics=config.intrinsics, rng=1)
    sigma = np.sqrt(np.trace(est.covariance[:3, :3]))
    assert _error(est, scene) < 5.0 * sigma
    assert est.model == model
    # focal: its principal point and aspect are under a prior, so all four are estimated
    assert est.intrinsics_covariance.shape == ((4, 3, 4, 0)[
        ['free', 'square', 'focal', 'calibrated'].index(model)],) * 2
    if model in ('focal', 'calibrated'):
        flat = scene.points_world.copy()
        flat[:, 2] = 0.0
        plane = random_scene(rng, 20, SceneConfig(box_min=(-2, -2, 0), box_max=(2, 2, 0),
                                                  intrinsics=config.intrinsics))
        est = solve_pose(plane.points_world, plane.pixels, model=model, image_size=SIZE,
                         intrinsics=config.intrinsics, rng=1)
        assert _error(est, plane) < 1e-6


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10 ** 6), angle=st.floats(-3.0, 3.0),
       shift=st.tuples(*[st.floats(-50.0, 50.0)] * 3))
def test_equivariance_under_change_of_world_frame(seed, angle, shift):
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, 15)
    pixels = scene.noisy_pixels(rng, 0.5)
    axis = rng.standard_normal(3)
    q = exp_so3(angle * axis / np.linalg.norm(axis))
    s = np.asarray(shift)
    a = solve_pose(scene.points_world, pixels, image_size=SIZE, rng=3)
    b = solve_pose(scene.points_world @ q.T + s, pixels, image_size=SIZE, rng=3)
    assert np.allclose(b.camera_position, q @ a.camera_position + s, atol=2e-3)
    assert np.allclose(b.rotation, a.rotation @ q.T, atol=1e-4)
    assert np.allclose(b.intrinsics.as_array(), a.intrinsics.as_array(), rtol=1e-4)
    assert np.array_equal(a.inliers, b.inliers)
    # Covariance transforms as position -> Q position, world-axis rotation -> Q rotation.
    g = np.kron(np.eye(2), q)
    assert np.allclose(b.covariance, g @ a.covariance @ g.T, rtol=1e-2,
                       atol=1e-3 * np.abs(a.covariance).max())


def test_warm_start_and_fallback():
    rng = np.random.default_rng(32)
    scene = random_scene(rng, 30)
    pixels = scene.noisy_pixels(rng, 1.0)
    cold = solve_pose(scene.points_world, pixels, image_size=SIZE, rng=0)
    warm = solve_pose(scene.points_world, pixels, prior=cold, image_size=SIZE)
    assert not warm.cold_start and warm.fallback_reason is None
    assert np.allclose(warm.camera_position, cold.camera_position, atol=1e-3)
    # Most ids now wrong: the warm start explains under half the landmarks, RANSAC takes over.
    scrambled = pixels.copy()
    wrong = rng.choice(30, 16, replace=False)
    scrambled[wrong] = pixels[np.roll(wrong, 1)]
    est = solve_pose(scene.points_world, scrambled, prior=cold, image_size=SIZE, rng=0)
    assert est.cold_start and 'explains only' in est.fallback_reason
    assert _error(est, scene) < 0.3


def test_n5_ambiguity_first_choice_rate():
    # 3000 scenes: the rate is 98.2-98.6 % per seed (12 000 scenes, 4 seeds), so a 98 %
    # floor is not left to the luck of a few hundred draws.
    rng = np.random.default_rng(33)
    trials, first = 3000, 0
    for _ in range(trials):
        scene = random_scene(rng, 5)
        est = solve_pose(scene.points_world, scene.pixels, image_size=SIZE)
        # Every real root fits the 5 points exactly; two or more make the solve ambiguous.
        assert est.ambiguous == bool(est.alternatives)
        assert all(alt.rms_px < 1e-6 and _error(alt, scene) != _error(est, scene)
                   for alt in est.alternatives)
        errors = [_error(e, scene) for e in (est,) + est.alternatives]
        assert min(errors) < 1e-6
        first += errors[0] < 1e-6
    assert first >= 0.98 * trials


def test_ratio_method_reports_same_fields():
    rng = np.random.default_rng(34)
    scene = random_scene(rng, 10)
    est = solve_pose(scene.points_world, scene.pixels, method='ratio', image_size=SIZE)
    assert est.method == 'ratio' and est.covariance.shape == (6, 6)
    assert _error(est, scene) < 1e-4


def test_import_does_not_pull_in_rclpy():
    code = ('import sys, uncal_localizer; '
            "sys.exit(1 if any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules) "
            'else 0)')
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


def test_few_landmarks_keep_good_points_and_reject_a_gross_one():
    # Judged by leave-one-out residuals, a good landmark is not dropped for the inflated
    # residual it has when left out of a fit with few spare equations (n = 8, sigma = 1).
    rng = np.random.default_rng(40)
    dropped = flagged = 0
    for i in range(60):
        scene = random_scene(rng, 8)
        pixels = scene.noisy_pixels(rng, 1.0)
        dropped += not solve_pose(scene.points_world, pixels, image_size=SIZE,
                                  rng=i).inliers.all()
        k = int(rng.integers(8))
        pixels[k] += 40.0 * np.array([0.6, 0.8])
        try:
            est = solve_pose(scene.points_world, pixels, image_size=SIZE, rng=i)
        except ValueError:
            continue
        flagged += not est.inliers[k]
    assert dropped <= 1
    assert flagged >= 50


def test_cold_start_prefers_the_optimum_near_the_image_centre():
    # n = 8 at 2 px (seeded): the best-fitting optimum puts the principal point at about
    # (506, 474) and the camera 1.2 m off; the optimum reached from the image centre fits
    # about as well, is 8 cm off, and is chosen, with the other kept as an alternative.
    rng = np.random.default_rng([77, 97])
    scene = random_scene(rng, 8)
    pixels = scene.noisy_pixels(rng, 2.0)
    est = solve_pose(scene.points_world, pixels, image_size=(640, 480), rng=0)
    assert np.hypot(est.intrinsics.u0 - 320.0, est.intrinsics.v0 - 240.0) < 100.0
    assert np.linalg.norm(est.camera_position - scene.truth.camera_position) < 0.2
    assert est.ambiguous
    far = [a for a in est.alternatives
           if np.hypot(a.intrinsics.u0 - 320.0, a.intrinsics.v0 - 240.0) > 200.0]
    assert far and np.linalg.norm(far[0].camera_position - scene.truth.camera_position) > 1.0


def test_plausibility_step_leaves_a_well_determined_fit_alone():
    # n = 30: the principal point is well inside the trigger, so nothing else is tried.
    rng = np.random.default_rng(3)
    scene = random_scene(rng, 30)
    est = solve_pose(scene.points_world, scene.noisy_pixels(rng, 1.0), image_size=(640, 480),
                     rng=0)
    assert not est.ambiguous and est.alternatives == ()
    assert np.linalg.norm(est.camera_position - scene.truth.camera_position) < 0.2


def test_cold_start_replaces_an_implausible_optimum_by_the_centred_one():
    # n = 7 at 2 px (seeded): the optimum RANSAC leads to has internals check_intrinsics
    # refuses; the one reached from the image centre is plausible and 3 cm off.
    rng = np.random.default_rng([78, 59])
    scene = random_scene(rng, 7)
    est = solve_pose(scene.points_world, scene.noisy_pixels(rng, 2.0), image_size=(640, 480),
                     rng=0)
    assert np.linalg.norm(est.camera_position - scene.truth.camera_position) < 0.1
    assert abs(est.intrinsics.fx - 800.0) < 40.0


def _wrong_id_frame(seed: int, index: int):
    """Return (points, pixels, wrong mask, truth, image size) of a frame with 25 % wrong ids."""
    from uncal_localizer.simulation.scenarios import build
    scenario = build('outliers', duration_s=10.0)
    frame = next(f for i, f in enumerate(scenario.frames(seed)) if i == index)
    rows, found = scenario.landmark_map.lookup(frame.ids)
    return (scenario.landmark_map.positions[rows[found]], frame.pixels[found],
            frame.wrong_id[found], frame.truth, scenario.image_size)


@pytest.mark.parametrize('seed,index', [(0, 34), (2, 215)])
def test_a_landmark_the_fit_cannot_predict_is_not_readmitted(seed, index):
    # A mis-identified landmark near the camera's principal plane, 3,000-11,000 px from
    # its detection, has a linearised prediction std of 900-3,600 px: the leave-one-out
    # test once found it consistent and re-admitted it, and the fit bent to it (the pose
    # 2.7 and 8.1 m off, the principal point 450 / 280 px off, with a 5 cm std).
    points, pixels, wrong, truth, size = _wrong_id_frame(seed, index)
    estimate = solve_pose(points, pixels, image_size=size, inlier_threshold_px=4.0,
                          rng=np.random.default_rng(0))
    assert not (estimate.inliers & wrong).any()
    assert np.linalg.norm(estimate.camera_position - truth.camera_position) < 0.1


def test_a_warm_start_is_not_dragged_off_by_wrong_ids():
    # 5 wrong ids of 30 took the warm start's Huber fit from a prior 2 cm off to a pose
    # 1.1 m off that explained 23 landmarks, one of them wrong; the redescending fit from
    # the same prior explains the 25 right ones.
    points, pixels, wrong, truth, size = _wrong_id_frame(0, 207)
    prior = solve_pose(points[~wrong], pixels[~wrong], image_size=size,
                       rng=np.random.default_rng(1))
    assert np.linalg.norm(prior.camera_position - truth.camera_position) < 0.05
    estimate = solve_pose(points, pixels, prior=prior, image_size=size,
                          inlier_threshold_px=4.0, rng=np.random.default_rng(0))
    assert estimate.fallback_reason is None  # the warm start itself
    assert not (estimate.inliers & wrong).any()
    assert np.count_nonzero(estimate.inliers) == np.count_nonzero(~wrong)
    assert np.linalg.norm(estimate.camera_position - truth.camera_position) < 0.1
