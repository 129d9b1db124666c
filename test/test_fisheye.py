"""Equidistant (fisheye) lens with unknown internals: model, solve_pose, CameraInfo, refusals."""

import math

import cv2
from jacobians import numeric_jacobian
import numpy as np
import pytest

from uncal_localizer import solve_pose
from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.cameras.fisheye import (distort_normalised, FisheyeIntrinsics, monotonic,
                                                  project, undistort_normalised, undistort_pixels,
                                                  upgrade)
from uncal_localizer.core.cameras.radial import (make_radial_model, project as radial_project,
                                                 RadialIntrinsics)
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.pose_radial import (DistortionUnobservableError,
                                              TooFewForDistortionError)
from uncal_localizer.core.solvers import radial1d
from uncal_localizer.core.synthetic import random_scene, SceneConfig
from uncal_localizer.core.tracking import TrackerConfig
from uncal_localizer.core.tracking.lens import RadialTracker
from uncal_localizer.pipeline import PipelineConfig

SIZE = (848, 800)
# The darien_stairs T265 fisheye (PROVENANCE.md), its k3, k4 dropped.
TRUE = FisheyeIntrinsics(286.7, 286.8, 420.9, 396.9, -0.0067, 0.0393)
# The same lens with its k3 (k4 = 0.0055 dropped): 0.15 of theta_d at 73 degrees.
WIDE = FisheyeIntrinsics(286.7, 286.8, 420.9, 396.9, -0.0067, 0.0393, -0.0356)


def fisheye_scene(rng, n: int, max_angle_deg: float = 70.0, sigma: float = 0.5,
                  lens: FisheyeIntrinsics = TRUE) -> tuple:
    """
    Return (world points, noisy pixels, R, t, true undistorted normalised points).

    Landmarks 1-4 m away up to ``max_angle_deg`` off axis, projected by cv2.fisheye with
    ``lens``'s K and D (not by the code under test).
    """
    theta = np.radians(rng.uniform(0.0, max_angle_deg, n))
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    cam = np.column_stack((np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                           np.cos(theta))) * rng.uniform(1.0, 4.0, n)[:, None]
    rvec = rng.normal(size=3) * 0.3
    rotation, _ = cv2.Rodrigues(rvec)
    translation = rng.normal(size=3)
    world = (cam - translation) @ rotation
    k = lens
    matrix = np.array([[k.fx, 0.0, k.u0], [0.0, k.fy, k.v0], [0.0, 0.0, 1.0]])
    pixels, _ = cv2.fisheye.projectPoints(world.reshape(-1, 1, 3), rvec, translation, matrix,
                                          np.array(k.equidistant))
    pixels = pixels.reshape(-1, 2) + rng.normal(scale=sigma, size=(n, 2))
    return world, pixels, rotation, translation, cam[:, :2] / cam[:, 2:3]


@pytest.mark.parametrize('name,distortion', [('free', 'fisheye1'), ('free', 'fisheye2'),
                                             ('square', 'fisheye1'), ('focal', 'fisheye2'),
                                             ('free', 'fisheye3'), ('focal', 'fisheye3')])
def test_fisheye_jacobian_matches_finite_differences(name, distortion):
    rng = np.random.default_rng(3)
    world, _, rotation, translation, _ = fisheye_scene(rng, 12, sigma=0.0)
    model = make_radial_model(make_camera_model(name, image_size=SIZE), distortion)
    params = model.pack(WIDE)
    projector = model.projector(np.ascontiguousarray(world.T))
    predicted, jac_t, numeric = numeric_jacobian(projector, rotation, translation, params)
    assert np.allclose(jac_t, numeric, rtol=1e-4, atol=1e-3)
    assert np.allclose(predicted, project(world, rotation, translation,
                                          model.unpack(params)).T.ravel())


def test_projection_agrees_with_opencv_and_inverts():
    rng = np.random.default_rng(4)
    world, pixels, rotation, translation, ab = fisheye_scene(rng, 50, 85.0, sigma=0.0)
    ours = project(world, rotation, translation, TRUE)
    assert np.max(np.abs(ours - pixels)) < 1e-6
    # radial.project reads the lens of any internals (frame covariance, the pipeline).
    assert np.allclose(radial_project(world, rotation, translation, TRUE), ours)
    # Near the axis too (the series branch) and back.
    near = np.vstack((ab, [[1e-5, 0.0], [0.0, 0.0], [3e-4, -2e-4]]))
    distorted = distort_normalised(near, TRUE.k1, TRUE.k2)
    assert np.allclose(undistort_normalised(distorted, TRUE.k1, TRUE.k2), near,
                       rtol=1e-9, atol=1e-12)
    flat = undistort_pixels(ours, TRUE)
    expected = ab * [TRUE.fx, TRUE.fy] + [TRUE.u0, TRUE.v0]
    assert np.max(np.abs(flat - expected)) < 1e-6


def test_k3_projects_and_inverts_as_opencv():
    rng = np.random.default_rng(5)
    # 75 degrees: without its k4 this lens folds back beyond about 78.
    world, pixels, rotation, translation, ab = fisheye_scene(rng, 50, 75.0, sigma=0.0,
                                                             lens=WIDE)
    assert np.max(np.abs(project(world, rotation, translation, WIDE) - pixels)) < 1e-6
    distorted = distort_normalised(ab, WIDE.k1, WIDE.k2, WIDE.k3)
    assert np.allclose(undistort_normalised(distorted, WIDE.k1, WIDE.k2, WIDE.k3), ab,
                       rtol=1e-9, atol=1e-12)
    matrix = np.array([[WIDE.fx, 0.0, WIDE.u0], [0.0, WIDE.fy, WIDE.v0], [0.0, 0.0, 1.0]])
    flat = cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), matrix,
                                       np.array(WIDE.equidistant)).reshape(-1, 2)
    assert np.max(np.abs(flat - ab)) < 1e-6
    assert WIDE.camera_info == ('equidistant', (WIDE.k1, WIDE.k2, WIDE.k3, 0.0))


def test_fisheye3_follows_a_lens_that_fisheye2_cannot():
    """
    The stairs lens with its k3, 75 degrees off axis, sigma 0.3 px: k1, k2 misfit it.

    fisheye3 recovers k3 and fits to the noise; fisheye2 leaves a residual pattern above
    it and a larger camera-centre error.
    """
    rng = np.random.default_rng(13)
    rms, errors = {'fisheye2': [], 'fisheye3': []}, {'fisheye2': [], 'fisheye3': []}
    for _ in range(8):
        world, pixels, rotation, translation, _ = fisheye_scene(rng, 40, 75.0, 0.3, WIDE)
        centre = -rotation.T @ translation
        for distortion in rms:
            estimate = solve_pose(world, pixels, distortion=distortion, image_size=SIZE,
                                  rng=1)
            rms[distortion].append(estimate.rms_px)
            errors[distortion].append(np.linalg.norm(estimate.camera_position - centre))
            if distortion == 'fisheye3':
                k = estimate.intrinsics
                assert abs(k.k3 - WIDE.k3) < 0.02
                assert estimate.distortion.covariance.shape == (3, 3)
                name, d = estimate.distortion.camera_info
                assert name == 'equidistant' and d[2] == pytest.approx(k.k3) and d[3] == 0.0
    assert np.median(rms['fisheye3']) < 1.1 * 0.3 * math.sqrt(2.0)  # the noise's RMS
    assert np.median(rms['fisheye2']) > 1.3 * np.median(rms['fisheye3'])
    assert np.median(errors['fisheye3']) < 0.95 * np.median(errors['fisheye2'])  # 0.87


def test_upgrade_of_the_radial_camera_gives_the_fisheye_camera():
    """Noise-free, the fisheye upgrade of the 1-D radial camera is near the truth (k2 = 0)."""
    rng = np.random.default_rng(7)
    world, _, rotation, translation, _ = fisheye_scene(rng, 20, sigma=0.0)
    truth = FisheyeIntrinsics(TRUE.fx, TRUE.fx, TRUE.u0, TRUE.v0, -0.05, 0.0)
    pixels = project(world, rotation, translation, truth)
    offsets = pixels - (truth.u0, truth.v0)
    p12 = radial1d.radial_camera(world, offsets)
    # -P12 is the same radial camera: the upgrade settles the sign itself.
    for sign in (1.0, -1.0):
        (start,) = upgrade(world, offsets, sign * p12, (truth.u0, truth.v0), True, 580.0)
        assert np.allclose(start.rotation, rotation, atol=1e-6)
        assert np.allclose(start.translation, translation, atol=1e-5)
        assert abs(start.intrinsics.fx - truth.fx) < 1e-3 * truth.fx
        assert abs(start.intrinsics.k1 - truth.k1) < 1e-4


@pytest.mark.parametrize('distortion,centre_m,k1_tol,focal_tol', [
    # fisheye1 absorbs the true lens's k2 into f and k1 (a misfit of about 1 px RMS).
    ('fisheye1', 0.02, 0.1, 0.06), ('fisheye2', 0.01, 0.02, 0.03)])
def test_solve_pose_recovers_a_cv2_fisheye_camera(distortion, centre_m, k1_tol, focal_tol):
    """Cold and warm, from raw fisheye pixels: pose, K and D; published as equidistant."""
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(10):
        world, pixels, rotation, translation, _ = fisheye_scene(rng, 30)
        estimate = solve_pose(world, pixels, distortion=distortion, image_size=SIZE, rng=1)
        assert estimate.cold_start
        truth_centre = -rotation.T @ translation
        errors.append(np.linalg.norm(estimate.camera_position - truth_centre))
        k = estimate.intrinsics
        assert isinstance(k, FisheyeIntrinsics)
        assert abs(k.fx - TRUE.fx) < focal_tol * TRUE.fx and abs(k.u0 - TRUE.u0) < 10.0
        assert abs(k.k1 - TRUE.k1) < k1_tol
        distortion_estimate = estimate.distortion
        assert distortion_estimate.model == distortion
        terms = 1 if distortion == 'fisheye1' else 2
        assert distortion_estimate.covariance.shape == (terms, terms)
        assert np.all(np.linalg.eigvalsh(distortion_estimate.covariance) > 0.0)
        model_name, d = distortion_estimate.camera_info
        assert model_name == 'equidistant' and len(d) == 4 and d[2:] == (0.0, 0.0)
        assert k.camera_info == (model_name, d)
        with pytest.raises(LocalizationError):
            distortion_estimate.plumb_bob  # noqa: B018 (a fisheye lens has no plumb_bob D)
        assert estimate.rms_px < 1.5
        warm = solve_pose(world, pixels, distortion=distortion, image_size=SIZE,
                          prior=estimate, rng=1)
        assert not warm.cold_start
        assert np.linalg.norm(warm.camera_position - estimate.camera_position) < 1e-3
    assert np.median(errors) < centre_m
    # Against the true K: pinhole's view of the same pixels is far off (control).
    assert np.median(errors) < 0.5 * np.median([_pinhole_error(rng) for _ in range(5)])


def _pinhole_error(rng) -> float:
    """Return the camera-centre error of the pinhole fit of a fisheye scene (the control)."""
    world, pixels, rotation, translation, _ = fisheye_scene(rng, 30)
    try:
        estimate = solve_pose(world, pixels, distortion='none', image_size=SIZE, rng=1)
    except LocalizationError:
        return np.inf
    return float(np.linalg.norm(estimate.camera_position + rotation.T @ translation))


def test_published_k_and_d_undistort_the_detections_with_cv2_fisheye():
    """cv2.fisheye.undistortPoints with the published K, D gives the fit's pinhole image."""
    rng = np.random.default_rng(5)
    rms_fit, rms_truth = [], []
    for _ in range(8):
        world, pixels, rotation, translation, ab = fisheye_scene(rng, 30)
        estimate = solve_pose(world, pixels, distortion='fisheye2', image_size=SIZE, rng=2)
        k = estimate.intrinsics
        model_name, d = estimate.distortion.camera_info
        assert model_name == 'equidistant'
        matrix = np.array([[k.fx, 0.0, k.u0], [0.0, k.fy, k.v0], [0.0, 0.0, 1.0]])
        # P = K: pinhole pixels of the published camera.
        undistorted = cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), matrix,
                                                  np.array(d), P=matrix).reshape(-1, 2)
        cam = world @ estimate.rotation.T + estimate.translation
        fitted = cam[:, :2] / cam[:, 2:3] * [k.fx, k.fy] + [k.u0, k.v0]
        # Pinhole pixels blow up with the angle (73 deg: 3.3 f): compare in angle, as
        # pixels at the focal length (a ray's error times f).
        rms_fit.append(_angular_rms_px(undistorted, fitted, k))
        truth = ab * [k.fx, k.fy] + [k.u0, k.v0]
        rms_truth.append(_angular_rms_px(undistorted, truth, k))
    # The published lens reproduces the fit's own geometry (noise only: sigma 0.5 px) and
    # the true undistortion within the floor of one view's K.
    assert np.median(rms_fit) < 0.71  # sqrt(2) sigma: the noise alone
    assert np.median(rms_truth) < 1.5


def _angular_rms_px(a: np.ndarray, b: np.ndarray, k) -> float:
    """Return the RMS angle between the rays of two pinhole pixel sets, times the focal."""
    def rays(p):
        v = np.column_stack(((p[:, 0] - k.u0) / k.fx, (p[:, 1] - k.v0) / k.fy,
                             np.ones(len(p))))
        return v / np.linalg.norm(v, axis=1)[:, None]
    cosine = np.clip(np.einsum('ij,ij->i', rays(a), rays(b)), -1.0, 1.0)
    return float(np.sqrt(np.mean(np.arccos(cosine) ** 2)) * k.fx)


def test_fisheye_refusals():
    rng = np.random.default_rng(6)
    world, pixels, _, _, _ = fisheye_scene(rng, 30)
    with pytest.raises(TooFewForDistortionError):
        solve_pose(world[:6], pixels[:6], distortion='fisheye1', image_size=SIZE)
    flat = world.copy()
    flat[:, 2] = 0.0
    with pytest.raises(DistortionUnobservableError):
        solve_pose(flat, pixels, distortion='fisheye1', image_size=SIZE)
    with pytest.raises(LocalizationError, match='fisheye3'):
        solve_pose(world, pixels, distortion='fisheye4', image_size=SIZE)
    with pytest.raises(LocalizationError, match='calibrated'):
        make_radial_model(make_camera_model('calibrated', intrinsics=TRUE), 'fisheye1')
    # The pipeline estimates the fisheye lens with motion free and no known lens.
    with pytest.raises(ValueError, match='motion free'):
        PipelineConfig(distortion='fisheye1', motion='planar', image_size=SIZE,
                       camera_in_base=np.eye(4))
    with pytest.raises(ValueError, match='known lens'):
        PipelineConfig(distortion='fisheye2', mode='frame', image_size=SIZE,
                       distortion_coefficients=(0.0, 0.0, 0.0, 0.0),
                       distortion_model='equidistant', intrinsics=(286.7, 286.8, 420.9, 396.9))
    PipelineConfig(distortion='fisheye2', mode='frame', image_size=SIZE)
    PipelineConfig(distortion='fisheye1', mode='tracking', image_size=SIZE)


def test_auto_chooses_the_fisheye_lens_only_where_plumb_bob_cannot_follow():
    """auto: the equidistant lens on a fisheye 70 degrees off axis, plumb_bob on a Brown lens."""
    rng = np.random.default_rng(8)
    chosen, errors = [], []
    for _ in range(6):
        world, pixels, rotation, translation, _ = fisheye_scene(rng, 30)
        estimate = solve_pose(world, pixels, distortion='auto', image_size=SIZE, rng=1)
        chosen.append(estimate.distortion is not None and estimate.distortion.model)
        errors.append(np.linalg.norm(estimate.camera_position + rotation.T @ translation))
        if chosen[-1] in ('fisheye1', 'fisheye2'):
            warm = solve_pose(world, pixels, distortion='auto', image_size=SIZE,
                              prior=estimate, rng=1)
            assert not warm.cold_start and isinstance(warm.intrinsics, FisheyeIntrinsics)
    # The lens has k2 = 0.039: fisheye2 once its nested test says k2 pays.
    assert chosen.count('fisheye1') + chosen.count('fisheye2') >= 5
    assert chosen.count('fisheye2') >= 3
    assert np.median(errors) < 0.02
    # A moderate barrel lens (plumb_bob k1 = -0.3, 640 x 480, f = 800): plumb_bob as before.
    scene = random_scene(np.random.default_rng(9), 30, SceneConfig(
        intrinsics=Intrinsics(800.0, 790.0, 330.0, 250.0)))
    truth = RadialIntrinsics(800.0, 790.0, 330.0, 250.0, -0.3, 0.0)
    pixels = Candidate(scene.truth.rotation, scene.truth.translation,
                       truth).project(scene.points_world)
    pixels = pixels + np.random.default_rng(10).normal(scale=0.5, size=pixels.shape)
    estimate = solve_pose(scene.points_world, pixels, distortion='auto', image_size=(640, 480),
                          rng=1)
    assert estimate.distortion.model in ('radial1', 'radial2')
    assert estimate.distortion.camera_info[0] == 'plumb_bob'


def test_the_tracker_carries_the_fisheye_lens():
    """RadialTracker('fisheye2') started from a fisheye solve follows the camera's frames."""
    rng = np.random.default_rng(12)
    world, pixels, rotation, translation, _ = fisheye_scene(rng, 30, sigma=0.3)
    start = solve_pose(world, pixels, distortion='fisheye2', image_size=SIZE, rng=1)
    tracker = RadialTracker('free', TrackerConfig(), 'fisheye2')
    k = TRUE
    matrix = np.array([[k.fx, 0.0, k.u0], [0.0, k.fy, k.v0], [0.0, 0.0, 1.0]])
    result = tracker.start_from(0, world, pixels, start)
    assert result is not None
    for index in range(1, 15):  # the camera slides 1 cm a frame along x at 30 Hz
        moved = translation - rotation @ np.array([0.01 * index, 0.0, 0.0])
        rvec, _ = cv2.Rodrigues(rotation)
        frame, _ = cv2.fisheye.projectPoints(world.reshape(-1, 1, 3), rvec, moved, matrix,
                                             np.array([k.k1, k.k2, 0.0, 0.0]))
        frame = frame.reshape(-1, 2) + rng.normal(scale=0.3, size=(len(world), 2))
        result = tracker.update(index * 33_333_333, world, frame)
        assert result is not None
    assert isinstance(result.intrinsics, FisheyeIntrinsics)
    assert result.distortion.model == 'fisheye2'
    assert result.distortion.camera_info[0] == 'equidistant'
    centre = -rotation.T @ moved
    assert np.linalg.norm(result.camera_position - centre) < 0.01
    assert abs(result.intrinsics.k1 - k.k1) < 0.02 and abs(result.intrinsics.k2 - k.k2) < 0.02


def test_a_lens_that_folds_back_inside_the_view_is_not_monotonic():
    # d theta_d / d theta = 1 + 3 k1 theta^2 + 5 k2 theta^4 is positive at both ends of
    # 0..1.4 rad for k1 = -0.6, k2 = 0.15, but dips below zero between them (theta_d goes
    # 0.551 -> 0.536 -> 0.56): undistortion has two roots there. Once only the farthest
    # landmark was checked.
    points = np.array([[math.tan(1.4), 0.0, 1.0], [0.1, 0.0, 1.0]])
    camera = Candidate(np.eye(3), np.zeros(3), FisheyeIntrinsics(300.0, 300.0, 320.0, 240.0))
    folded = FisheyeIntrinsics(300.0, 300.0, 320.0, 240.0, k1=-0.6, k2=0.15)
    assert not monotonic(folded, points, camera)
    mild = FisheyeIntrinsics(300.0, 300.0, 320.0, 240.0, k1=-0.05, k2=0.01)
    assert monotonic(mild, points, camera)
    # With k3 the slope is a cubic in theta^2: 1 - 3.5 s^2 + 2.1 s^3 is 1.1 at 1.3 rad
    # (s = 1.69) but -0.44 at s = 1.11.
    points = np.array([[math.tan(1.3), 0.0, 1.0], [0.1, 0.0, 1.0]])
    assert not monotonic(FisheyeIntrinsics(300.0, 300.0, 320.0, 240.0, 0.0, -0.7, 0.3),
                         points, camera)
    assert monotonic(WIDE, points, camera)


def test_auto_keeps_plumb_bob_for_a_wide_brown_lens():
    # A wide Brown lens (f = 250 px, landmarks up to 60 degrees off axis, k1 = -0.2,
    # k2 = 0.03) that plumb_bob k1 alone often cannot fit: auto once weighed the fisheye lens
    # against k1 and the pinhole only and took it in 6 of 6 views, at about twice the
    # error of k1, k2 (its RMS 0.65-1.09 px against 0.49-0.78 px).
    rng = np.random.default_rng(0)
    chosen = []
    for _ in range(6):
        theta = np.radians(rng.uniform(0.0, 60.0, 30))
        phi = rng.uniform(0.0, 2.0 * np.pi, 30)
        cam = np.column_stack((np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                               np.cos(theta))) * rng.uniform(1.0, 4.0, 30)[:, None]
        rvec = rng.normal(size=3) * 0.3
        rotation, _ = cv2.Rodrigues(rvec)
        translation = rng.normal(size=3)
        world = (cam - translation) @ rotation
        matrix = np.array([[250.0, 0.0, 424.0], [0.0, 250.0, 400.0], [0.0, 0.0, 1.0]])
        pixels, _ = cv2.projectPoints(world.reshape(-1, 1, 3), rvec, translation, matrix,
                                      np.array([-0.2, 0.03, 0.0, 0.0, 0.0]))
        pixels = pixels.reshape(-1, 2) + rng.normal(scale=0.5, size=(30, 2))
        estimate = solve_pose(world, pixels, distortion='auto', image_size=SIZE, rng=1)
        chosen.append(estimate.distortion.model)
    assert chosen.count('radial2') >= 5, chosen
