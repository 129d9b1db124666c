"""
Model focal on single frames: the principal point and aspect under their prior (focal_map).

One view of a plane cannot fix the principal point (test_charuco_photos.py shows it on
real photos); holding it at the image centre as a fact makes the pose confidently wrong.
Honest means: the camera-centre NEES (3 dof) of the published poses is chi2_3-like, mean
near 3 (at most 5), or the pose is not published.
"""

import numpy as np
import pytest
from scipy.stats import chi2

from uncal_localizer import solve_pose
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.synthetic import random_scene, SceneConfig
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig

SIZE = (640, 480)
NEES_LIMIT = float(chi2.ppf(0.999, 3))


def _nees(estimate, truth_position) -> float:
    d = estimate.camera_position - truth_position
    return float(d @ np.linalg.solve(estimate.covariance[:3, :3], d))


def _planar_frame(rng):
    """Return a plane of 20 landmarks: pp 10-40 px off the centre, aspect 1-1.02, sigma 0.5-1."""
    focal, aspect = rng.uniform(500.0, 800.0), rng.uniform(1.0, 1.02)
    radius, angle = rng.uniform(10.0, 40.0), rng.uniform(0.0, 2.0 * np.pi)
    truth = Intrinsics(focal * np.sqrt(aspect), focal / np.sqrt(aspect),
                       320.0 + radius * np.cos(angle), 240.0 + radius * np.sin(angle))
    scene = random_scene(rng, 20, SceneConfig(box_min=(-2.0, -2.0, 0.0),
                                              box_max=(2.0, 2.0, 0.0), intrinsics=truth))
    sigma = rng.uniform(0.5, 1.0)
    return scene, sigma, scene.noisy_pixels(rng, sigma)


def test_planar_single_frames_in_frame_mode_are_honest_or_refused():
    """
    Frame mode, model focal, one planar frame per pipeline: NEES mean <= 5 or no pose.

    Half the frames carry their pixel sigma, half leave it to be estimated. The same
    frames solved with the principal point held (the behaviour before) are far from
    honest, so the check can fail. Measured (seed 16, 120 frames): 94 % published, NEES
    mean 1.87, none above 16.3 (held: NEES mean 165, median 25).
    """
    rng = np.random.default_rng(16)
    published, nees, held = [], [], []
    for index in range(120):
        scene, sigma, pixels = _planar_frame(rng)
        ids = np.arange(len(pixels))
        landmarks = LandmarkMap.from_parameters(ids.tolist(),
                                                scene.points_world.reshape(-1).tolist())
        pipeline = LocalizerPipeline(landmarks, PipelineConfig(model='focal', mode='frame',
                                                               image_size=SIZE))
        sigmas = np.full(len(ids), sigma) if index % 2 == 0 else None
        result = pipeline.process(DetectionFrame(0, 'camera', ids, pixels, sigmas))
        truth = scene.truth.camera_position
        published.append(result.accepted)
        if result.accepted:
            assert result.estimate.intrinsics_names == ('fx', 'fy', 'u0', 'v0')
            nees.append(_nees(result.estimate, truth))
        held.append(_nees(solve_pose(scene.points_world, pixels, model='focal',
                                     image_size=SIZE, sigmas=sigmas, rng=0,
                                     hold_principal_point=True), truth))
    nees = np.array(nees)
    assert np.mean(published) >= 0.9
    assert nees.mean() <= 5.0
    assert np.mean(nees > NEES_LIMIT) <= 0.03
    assert np.mean(held) > 20.0


def test_the_prior_centre_and_spread_are_used():
    """A given principal point is the prior's mean; a tight spread pins the estimate there."""
    rng = np.random.default_rng(3)
    scene, _, pixels = _planar_frame(rng)
    truth = scene.truth.intrinsics
    tight = solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE, rng=0,
                       principal_point=(truth.u0, truth.v0), principal_point_std_px=0.5,
                       aspect=truth.fx / truth.fy, aspect_std=1e-4)
    assert abs(tight.intrinsics.u0 - truth.u0) < 2.0 and abs(tight.intrinsics.v0 - truth.v0) < 2.0
    assert abs(tight.intrinsics.fx / tight.intrinsics.fy - truth.fx / truth.fy) < 1e-3
    loose = solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE, rng=0)
    assert np.sqrt(loose.intrinsics_covariance[0, 0]) > 2.0 * np.sqrt(
        tight.intrinsics_covariance[0, 0])


def test_non_planar_frames_learn_the_principal_point():
    """With relief the frame measures the principal point: the fit moves towards the truth."""
    rng = np.random.default_rng(5)
    truth = Intrinsics(800.0, 800.0, 355.0, 215.0)
    scene = random_scene(rng, 40, SceneConfig(intrinsics=truth))
    pixels = scene.noisy_pixels(rng, 0.5)
    estimate = solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE, rng=0)
    held = solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE, rng=0,
                      hold_principal_point=True)
    offset = np.hypot(estimate.intrinsics.u0 - truth.u0, estimate.intrinsics.v0 - truth.v0)
    assert offset < 0.5 * np.hypot(35.0, 25.0)
    assert _nees(estimate, scene.truth.camera_position) < NEES_LIMIT
    assert np.linalg.norm(estimate.camera_position - scene.truth.camera_position) < \
        np.linalg.norm(held.camera_position - scene.truth.camera_position)


def test_a_bad_prior_is_refused_with_a_clear_error():
    rng = np.random.default_rng(4)
    scene, _, pixels = _planar_frame(rng)
    with pytest.raises(ValueError, match='principal_point_std_px'):
        solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE,
                   principal_point_std_px=-1.0)
    with pytest.raises(ValueError, match='aspect'):
        solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE, aspect=3.0)
    assert issubclass(LocalizationError, ValueError)


def test_four_landmarks_are_refused_unless_the_principal_point_is_held():
    """Four landmarks cannot test a fit with the principal point free: a clear refusal."""
    rng = np.random.default_rng(6)
    scene = random_scene(rng, 4)
    pixels = scene.noisy_pixels(rng, 0.5)
    with pytest.raises(LocalizationError, match='hold_principal_point'):
        solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE)
    held = solve_pose(scene.points_world, pixels, model='focal', image_size=SIZE,
                      hold_principal_point=True)
    assert held.num_inliers == 4 and held.intrinsics_names == ('f',)
