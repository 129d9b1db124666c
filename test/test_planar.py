"""Planar motion (Sec. 2.1): minimal yaw polynomial, solve_planar, its CRB and refusals."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import (DegenerateConfigurationError, ShapeMismatchError,
                                         TooFewLandmarksError)
from uncal_localizer.core.planar import (_project, _split_mount, mount_transform,
                                         planar_candidate, planar_crb, planar_from_candidate,
                                         solve_planar, yaw_polynomial_roots)
from uncal_localizer.core.synthetic import random_ground_scene, random_room_scene

TRUE_K = Intrinsics(800.0, 780.0, 330.0, 250.0)
MOUNT = mount_transform(0.9, 0.05, forward=0.1)


def wall_scene(rng: np.random.Generator, n: int, mount=MOUNT):
    """Return (x, y, yaw, points, pixels): n visible landmarks on the walls of a 6x6 room."""
    scene = random_ground_scene(rng, n, mount, intrinsics=TRUE_K)
    return scene.x, scene.y, scene.yaw, scene.points_world, scene.pixels


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    _, _, _, pts, _ = wall_scene(rng, 10)
    mount, model = _split_mount(MOUNT), make_camera_model('free')
    state = np.array([0.3, -0.2, 0.7, 800.0, 780.0, 330.0, 250.0])
    _, _, jac = _project(pts, state, mount, model)
    numeric = np.zeros_like(jac)
    for k in range(7):
        d = np.zeros(7)
        d[k] = 1e-6 * max(1.0, abs(state[k]))
        numeric[:, k] = (_project(pts, state + d, mount, model)[0]
                         - _project(pts, state - d, mount, model)[0]) / (2 * d[k])
    assert np.abs(jac - numeric).max() < 1e-7 * np.abs(jac).max()


def test_candidate_round_trip() -> None:
    cand = planar_candidate(1.2, -0.4, 2.5, TRUE_K, MOUNT)
    x, y, yaw = planar_from_candidate(cand, MOUNT)
    assert np.allclose((x, y, yaw), (1.2, -0.4, 2.5), atol=1e-12)
    # The camera is 0.9 m above the ground, 0.1 m ahead of the base centre.
    assert cand.camera_position[2] == pytest.approx(0.9)


def test_minimal_yaw_polynomial_contains_the_truth() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        _, _, yaw, pts, pix = wall_scene(rng, 4)
        roots = yaw_polynomial_roots(pts, pix, MOUNT)
        assert np.min(np.abs(np.angle(np.exp(1j * (roots - yaw))))) < 1e-8


@pytest.mark.parametrize('model', ['free', 'square', 'focal'])
def test_noise_free_scenes_are_solved_exactly(model: str) -> None:
    rng = np.random.default_rng(3)
    for trial in range(10):
        x, y, yaw, pts, pix = wall_scene(rng, 8)
        k = Intrinsics(790.0, 790.0, 330.0, 250.0) if model != 'free' else TRUE_K
        cand = planar_candidate(x, y, yaw, k, MOUNT)
        pix = cand.project(pts)
        est = solve_planar(pts, pix, MOUNT, model=model, principal_point=(330.0, 250.0),
                           rng=trial)
        assert np.allclose(est.pose, (x, y, yaw), atol=1e-6)
        assert np.allclose(est.intrinsics.as_array(), k.as_array(), atol=1e-3)
        assert est.inliers.all() and est.rms_px < 1e-6


def test_four_landmarks_are_enough() -> None:
    rng = np.random.default_rng(4)
    solved = 0
    for trial in range(20):
        x, y, yaw, pts, pix = wall_scene(rng, 4)
        est = solve_planar(pts, pix, MOUNT, rng=trial)
        solved += np.allclose(est.pose, (x, y, yaw), atol=1e-6)
    # 4 points give 8 equations for 7 unknowns: unique in almost every scene.
    assert solved >= 19


def test_noisy_errors_agree_with_crb_and_covariance() -> None:
    """Where the linearisation holds (CRB < 10 cm), errors match the CRB and the covariance."""
    rng = np.random.default_rng(5)
    err2, crb2, nees = [], [], []
    trial = 0
    while len(err2) < 40:
        trial += 1
        x, y, yaw, pts, pix = wall_scene(rng, 30)
        bound = planar_crb(x, y, yaw, TRUE_K, pts, MOUNT, 1.0)
        if bound.position_rms > 0.1:
            continue
        noisy = pix + rng.standard_normal(pix.shape)
        est = solve_planar(pts, noisy, MOUNT, rng=trial)
        error = est.pose - (x, y, yaw)
        error[2] = math.remainder(error[2], 2 * math.pi)
        err2.append(error[:2] @ error[:2])
        crb2.append(bound.position_rms ** 2)
        nees.append(error @ np.linalg.solve(est.covariance, error))
    ratio = math.sqrt(np.mean(err2) / np.mean(crb2))
    assert 0.7 < ratio < 1.3
    assert 2.0 < np.mean(nees) < 4.5  # chi2 with 3 dof has mean 3


def test_outliers_are_rejected() -> None:
    rng = np.random.default_rng(6)
    for trial in range(10):
        x, y, yaw, pts, pix = wall_scene(rng, 20)
        noisy = pix + 0.5 * rng.standard_normal(pix.shape)
        bad = rng.choice(20, 5, replace=False)
        noisy[bad] += rng.uniform(40.0, 120.0, (5, 2)) * rng.choice([-1, 1], (5, 2))
        est = solve_planar(pts, noisy, MOUNT, rng=trial, inlier_threshold_px=3.0)
        assert not est.inliers[bad].any() and est.num_inliers >= 14
        inl = np.setdiff1d(np.arange(20), bad)
        bound = planar_crb(x, y, yaw, TRUE_K, pts[inl], MOUNT, 0.5).position_rms
        assert np.linalg.norm(est.pose[:2] - (x, y)) < 5.0 * bound


def test_coplanar_wall_landmarks_are_accepted() -> None:
    """One wall is enough for the planar model (7 unknowns < 8 of a homography)."""
    rng = np.random.default_rng(7)
    yaw = 0.2
    cand = planar_candidate(0.0, 0.0, yaw, TRUE_K, MOUNT)
    pts = np.column_stack((np.full(12, 3.0), rng.uniform(-1.0, 1.0, 12),
                           rng.uniform(0.2, 2.0, 12)))
    est = solve_planar(pts, cand.project(pts), MOUNT, rng=0)
    assert np.allclose(est.pose, (0.0, 0.0, yaw), atol=1e-6)


def test_warm_start_from_prior() -> None:
    rng = np.random.default_rng(8)
    x, y, yaw, pts, pix = wall_scene(rng, 15)
    est = solve_planar(pts, pix, MOUNT, prior=(x + 0.05, y - 0.05, yaw + 0.02))
    assert not est.cold_start and np.allclose(est.pose, (x, y, yaw), atol=1e-6)


def test_upward_mount_uses_the_sec31_closed_form() -> None:
    up = np.eye(4)
    up[:3, :3] = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    up[:3, 3] = (0.0, 0.0, 0.4)
    rng = np.random.default_rng(9)
    pts = np.column_stack((rng.uniform(-2, 2, (8, 2)), np.full(8, 2.8)))
    pts[5:, 2] = (2.2, 2.0, 2.4)
    cand = planar_candidate(0.3, -0.2, 1.1, TRUE_K, up)
    est = solve_planar(pts, cand.project(pts), up, rng=0)
    assert np.allclose(est.pose, (0.3, -0.2, 1.1), atol=1e-6)


def test_refusals() -> None:
    rng = np.random.default_rng(10)
    x, y, yaw, pts, pix = wall_scene(rng, 8)
    with pytest.raises(TooFewLandmarksError):
        solve_planar(pts[:3], pix[:3], MOUNT)
    line = np.column_stack((np.full(6, 3.0), np.linspace(-1, 1, 6), np.full(6, 1.5)))
    cand = planar_candidate(0.0, 0.0, 0.0, TRUE_K, MOUNT)
    with pytest.raises(DegenerateConfigurationError, match='collinear'):
        solve_planar(line, cand.project(line), MOUNT)
    level = mount_transform(0.9, 0.0)
    ring = np.column_stack((np.full(6, 3.0), np.linspace(-1, 1, 6), np.full(6, 0.9)))
    ring[::2, 0] = 2.5
    cand = planar_candidate(0.0, 0.0, 0.0, TRUE_K, level)
    with pytest.raises(DegenerateConfigurationError, match='one line'):
        solve_planar(ring, cand.project(ring), level)
    with pytest.raises(ShapeMismatchError):
        solve_planar(pts, pix, np.eye(3))
    skewed = MOUNT.copy()
    skewed[0, 0] = 2.0
    with pytest.raises(ShapeMismatchError):
        solve_planar(pts, pix, skewed)


ROOM_K = Intrinsics(620.0, 610.0, 328.0, 236.0)
ROOM_MOUNT = mount_transform(0.4, math.radians(-10.0))  # 0.4 m up, pitched 10 degrees up


def _ml_fit(state, points, pixels, mount=ROOM_MOUNT) -> np.ndarray:
    """Return scipy's LM optimum of the planar model on all given landmarks from ``state``."""
    def residual(s):
        return (planar_candidate(*s[:3], Intrinsics(*s[3:]), mount).project(points)
                - pixels).ravel()
    return least_squares(residual, np.asarray(state, dtype=float), method='lm',
                         x_scale='jac').x


def _room_scenes(seed: int, n: int, count: int):
    """Yield (truth state, points, noisy pixels) of issue 21's room scenes, sigma 1 px."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        scene = random_room_scene(rng, n, ROOM_MOUNT, intrinsics=ROOM_K)
        noisy = scene.pixels + rng.standard_normal(scene.pixels.shape)
        yield (np.array([scene.x, scene.y, scene.yaw, *ROOM_K.as_array()]),
               scene.points_world, noisy)


@pytest.mark.parametrize('n', [8, 15])
def test_clean_data_reaches_the_ml_optimum_and_keeps_every_landmark(n: int) -> None:
    """
    Issue 21: on clean data the solve ends where LM from the truth does, with no outlier.

    A fit settled without a high-leverage landmark (near the camera, at the image edge)
    predicts it 6-50 px off, so re-classifying never takes it back although the fit with
    it explains every landmark within 1-3 px. Before the fix 3-5 of these 60 scenes ended
    there.
    """
    for trial, (truth, pts, noisy) in enumerate(_room_scenes(21 + n, n, 60)):
        est = solve_planar(pts, noisy, ROOM_MOUNT, rng=trial)
        ml = _ml_fit(truth, pts, noisy)
        error = np.hypot(*(est.pose[:2] - truth[:2]))
        ml_error = np.hypot(*(ml[:2] - truth[:2]))
        assert est.inliers.all(), f'scene {trial}: true landmarks flagged as outliers'
        assert error <= 2.0 * ml_error + 0.01, f'scene {trial}: another optimum'


def test_fit_is_the_optimum_on_its_own_inliers() -> None:
    """
    The returned pose minimises the error of exactly the landmarks it calls inliers.

    In scene 119 the last re-classification used to admit landmarks the returned fit had
    not been fitted to (all 30 inliers, 10 cm from their optimum).
    """
    for trial, (truth, pts, noisy) in enumerate(_room_scenes([21, 30], 30, 120)):
        if trial < 110:
            continue
        est = solve_planar(pts, noisy, ROOM_MOUNT, rng=trial)
        keep = est.inliers
        state = np.concatenate((est.pose, est.intrinsics.as_array()))
        polished = _ml_fit(state, pts[keep], noisy[keep])
        assert np.hypot(*(polished[:2] - state[:2])) < 1e-4, f'scene {trial}'


def test_wrong_ids_are_still_refused_after_readmission() -> None:
    """Re-testing rejected landmarks must not take back wrong identities (30 % at n = 30)."""
    rng = np.random.default_rng(30)
    for trial, (truth, pts, noisy) in enumerate(_room_scenes(31, 30, 10)):
        bad = rng.choice(30, 9, replace=False)
        right = noisy[bad]
        noisy[bad] = noisy[np.roll(bad, 1)]
        est = solve_planar(pts, noisy, ROOM_MOUNT, rng=trial)
        good = np.setdiff1d(np.arange(30), bad)
        far = np.hypot(*(noisy[bad] - right).T) > 12.0
        assert est.inliers[good].all() and not est.inliers[bad[far]].any()
        assert np.hypot(*(est.pose[:2] - truth[:2])) < 0.1


def _drive_planar_pipeline(seed: int, frames: int = 90):
    """Return (published frames, problems) of the pipeline on a spinning ground robot."""
    from uncal_localizer.detections.frame import DetectionFrame
    from uncal_localizer.maps.landmark_map import LandmarkMap
    from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
    rng = np.random.default_rng(seed)
    pts = np.column_stack((rng.uniform(-5, 5, 60), rng.uniform(-4, 4, 60),
                           rng.uniform(0, 3, 60)))
    pipe = LocalizerPipeline(LandmarkMap(np.arange(60, dtype=np.int64), pts),
                             PipelineConfig(motion='planar', camera_in_base=ROOM_MOUNT,
                                            image_size=(640, 480)))
    published, problems = 0, []
    for frame_index in range(frames):
        t = frame_index / 30.0
        x, y, yaw = math.cos(0.3 * t) - 1.0, math.sin(0.3 * t), 3.0 * t
        cam = planar_candidate(x, y, yaw, ROOM_K, ROOM_MOUNT)
        with np.errstate(divide='ignore', invalid='ignore'):
            pix = cam.project(pts)
        depth = pts @ cam.rotation[2] + cam.translation[2]
        ids = np.flatnonzero((depth > 0.5) & (pix[:, 0] > 0) & (pix[:, 0] < 640)
                             & (pix[:, 1] > 0) & (pix[:, 1] < 480))
        if len(ids) < 8:
            continue
        noisy = pix[ids] + rng.standard_normal((len(ids), 2))
        result = pipe.process(DetectionFrame(10 ** 9 + int(t * 1e9), 'camera', ids, noisy))
        if not result.accepted:
            problems.append(f'frame {frame_index}: {result.rejected_reason}')
            continue
        published += 1
        if result.outliers:
            problems.append(f'frame {frame_index}: {result.outliers} true landmarks flagged')
        ml = _ml_fit([x, y, yaw, *ROOM_K.as_array()], pts[ids], noisy)
        ex, ey, _ = planar_from_candidate(result.estimate.as_candidate(), ROOM_MOUNT)
        if math.hypot(ex - x, ey - y) > 2.0 * math.hypot(*(ml[:2] - (x, y))) + 0.01:
            problems.append(f'frame {frame_index}: another optimum')
    return published, problems


def test_pipeline_planar_tracking_keeps_every_landmark() -> None:
    """
    Mode tracking with motion planar (one warm-started solve per frame) on a spinning robot.

    Clean detections (1 px) of a room map through the pipeline's default gates (inlier
    threshold 4 px): every frame is published, no true landmark is counted as an outlier
    and the pose is the ML one. Before the fix frame 21 kept a pose 2 cm off the ML one
    that called a true landmark an outlier.
    """
    published, problems = _drive_planar_pipeline(44)
    assert not problems
    assert published >= 30
