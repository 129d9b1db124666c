"""Distortion in the tracker's state: RadialTracker follows a zoom lens's k1 without restarts."""

from dataclasses import replace

import numpy as np
import pytest

from uncal_localizer.core.cameras import CameraModel
from uncal_localizer.core.cameras.radial import make_radial_model, RadialIntrinsics
from uncal_localizer.core.rotations import exp_so3
from uncal_localizer.core.synthetic import look_at
from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.core.tracking.lens import _RadialWorldProjector, LensNoise, RadialTracker
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.scenarios import build


def _observations(scenario, seed=0):
    lm = scenario.landmark_map
    for frame in scenario.frames(seed):
        index, found = lm.lookup(frame.ids)
        yield frame, lm.positions[index[found]], frame.pixels[found]


def _run(tracker, scenario, seed=0):
    out = []
    for frame, points, pixels in _observations(scenario, seed):
        out.append((frame, tracker.update(frame.stamp_ns, points, pixels)))
    return out


@pytest.mark.parametrize('terms', ['radial1', 'radial2', 'fisheye1', 'fisheye2', 'fisheye3'])
def test_projector_jacobian_matches_finite_differences(terms):
    """The state's projection (pixels, J^T over c, phi, internals, k) is differentiated right."""
    rng = np.random.default_rng(3)
    model = make_radial_model(CameraModel('free'), terms)
    points = rng.uniform((-1.5, -1.0, 3.0), (1.5, 1.0, 6.0), (12, 3))
    rotation = look_at(np.array([0.2, -0.1, 0.0]), np.array([0.0, 0.0, 4.5]))
    params = [520.0, 512.0, 322.0, 238.0, -0.2] + [0.05, -0.03][:model.terms - 1]
    vector = np.concatenate(([0.2, -0.1, 0.0, 0.0, 0.0, 0.0], params))
    internals = slice(6, 6 + model.n_internals)
    projector = _RadialWorldProjector(points, model, internals)
    predicted, depth, jac_t = projector(rotation, vector)
    alone, _, _ = projector.pixels(rotation, vector)
    np.testing.assert_allclose(alone, predicted, rtol=0, atol=1e-9)
    assert np.all(depth > 0)
    for column in range(len(vector)):
        step = 1e-6 if column < 6 else 1e-6 * max(abs(vector[column]), 1.0)
        plus, minus = vector.copy(), vector.copy()
        plus[column] += step
        minus[column] -= step
        if 3 <= column < 6:  # phi: R <- R exp(-[dphi]x), the tracker's retraction
            delta = np.zeros(3)
            delta[column - 3] = step
            up = projector.pixels(rotation @ exp_so3(-delta), vector)[0]
            down = projector.pixels(rotation @ exp_so3(delta), vector)[0]
        else:
            up = projector.pixels(rotation, plus)[0]
            down = projector.pixels(rotation, minus)[0]
        numeric = (up - down) / (2 * step)
        np.testing.assert_allclose(jac_t[column], numeric, rtol=1e-5,
                                   atol=1e-5 * np.abs(numeric).max())


def test_zoom_lens_is_followed_without_restarts():
    """distorted_zoom: k1 goes from -0.1 towards -0.05 as the zoom moves; the track follows."""
    sc = build('distorted_zoom', 4.0)
    tracker = RadialTracker('free', TrackerConfig(image_size=sc.image_size), 'radial1')
    results = _run(tracker, sc)
    statuses = [r.status for _, r in results]
    assert statuses[0] == 'initialised'
    assert statuses.count('reinitialised') == 0 and statuses.count('rejected') == 0
    k1_truth = np.array([f.truth.intrinsics.k1 for f, _ in results])
    k1 = np.array([r.intrinsics.k1 for _, r in results])
    assert k1_truth.max() - k1_truth.min() > 0.04  # the lens changes over the run
    late = slice(30, None)
    assert np.sqrt(np.mean((k1 - k1_truth)[late] ** 2)) < 0.01
    errors = np.array([r.camera_position - f.truth.camera_position for f, r in results])
    nees = [e @ np.linalg.solve(r.covariance[:3, :3], e) for e, (_, r) in zip(errors, results)]
    assert np.mean(nees[30:]) < 5.0
    assert np.median(np.linalg.norm(errors[30:], axis=1)) < 0.03
    # The pinhole tracker on the same frames is far off (what the filter had before).
    pinhole = _run(Tracker('free', TrackerConfig(image_size=sc.image_size)), sc)
    pinhole_errors = [np.linalg.norm(r.camera_position - f.truth.camera_position)
                      for f, r in pinhole[30:] if r is not None and r.accepted]
    assert np.median(pinhole_errors) > 3 * np.median(np.linalg.norm(errors[30:], axis=1))


def test_result_reports_the_distortion_as_solve_pose_does():
    sc = build('distorted_fixed', 1.0)
    tracker = RadialTracker('free', TrackerConfig(image_size=sc.image_size), 'radial2')
    frame, result = _run(tracker, sc)[-1]
    assert isinstance(result.intrinsics, RadialIntrinsics)
    assert result.intrinsics_names == ('fx', 'fy', 'u0', 'v0')
    assert result.intrinsics_covariance.shape == (4, 4)
    assert result.distortion.model == 'radial2'
    assert result.distortion.covariance.shape == (2, 2)
    np.testing.assert_allclose(result.distortion.coefficients, (-0.25, 0.05), atol=0.03)
    estimate = result.as_pose_estimate()
    assert estimate.distortion is result.distortion
    assert estimate.intrinsics.plumb_bob == result.intrinsics.plumb_bob
    prediction = tracker.predict(frame.stamp_ns + 33_000_000)
    pixels, covariance = prediction.project(sc.landmark_map.positions[:3])
    assert pixels.shape == (3, 2) and np.all(np.isfinite(covariance))


def test_settings_are_checked():
    with pytest.raises(ValueError, match='distortion'):
        RadialTracker('free', TrackerConfig(), 'auto')
    with pytest.raises(ValueError, match='coefficient_noise'):
        LensNoise(coefficient_noise=-1.0)
    with pytest.raises(ValueError, match='release_coefficient_std'):
        LensNoise(release_coefficient_std=0.0)


def _pipeline_run(name, duration, distortion):
    sc = build(name, duration)
    pipeline = LocalizerPipeline(sc.landmark_map, PipelineConfig(image_size=sc.image_size,
                                                                 distortion=distortion))
    out = []
    for frame in sc.frames(0):
        out.append((frame, pipeline.process(DetectionFrame(frame.stamp_ns, 'camera', frame.ids,
                                                           frame.pixels))))
    return out


def test_pipeline_auto_tracks_the_lens_in_the_filter():
    """Tracking mode, distortion auto: one cold start, D follows the zoom's k1."""
    results = _pipeline_run('distorted_zoom', 4.0, 'auto')
    assert all(r.accepted for _, r in results)
    assert sum(r.cold_start for _, r in results) == 1
    assert not any(r.flags for _, r in results)
    k1 = np.array([r.distortion[0] for _, r in results])
    truth = np.array([f.truth.intrinsics.k1 for f, _ in results])
    assert np.sqrt(np.mean((k1 - truth)[30:] ** 2)) < 0.01


def test_pipeline_auto_on_an_undistorted_lens_is_the_pinhole_tracker():
    """Undistorted data with auto: the same poses as distortion none (the selection keeps it)."""
    auto = _pipeline_run('smooth_zoom', 3.0, 'auto')
    none = _pipeline_run('smooth_zoom', 3.0, 'none')
    assert len(auto) == len(none)
    for (_, a), (_, b) in zip(auto, none):
        assert a.accepted == b.accepted
        if a.accepted:
            np.testing.assert_array_equal(a.estimate.camera_position,
                                          b.estimate.camera_position)
            assert a.distortion == (0.0, 0.0, 0.0, 0.0, 0.0) or a.distortion == ()


def test_released_lens_after_a_zoom_step():
    """A sudden zoom with a lens change: the frame is absorbed by the released internals."""
    sc = build('distorted_zoom', 2.0)
    config = replace(TrackerConfig(image_size=sc.image_size))
    tracker = RadialTracker('free', config, 'radial1')
    observations = list(_observations(sc))
    for frame, points, pixels in observations[:30]:
        tracker.update(frame.stamp_ns, points, pixels)
    # The next frame seen through a lens zoomed by 40 % with k1 moved from about -0.1 to
    # -0.03: re-project the true pose with the changed internals.
    frame, points, _ = observations[30]
    k = frame.truth.intrinsics
    changed = RadialIntrinsics(1.4 * k.fx, 1.4 * k.fy, k.u0, k.v0, -0.03, 0.0)
    truth = replace(frame.truth, intrinsics=changed)
    pixels = truth.project(points)
    result = tracker.update(frame.stamp_ns, points, pixels)
    assert result.accepted
    assert result.status == 'tracking' and result.internals_released
    assert abs(result.intrinsics.k1 + 0.03) < 0.02
    assert np.linalg.norm(result.camera_position - frame.truth.camera_position) < 0.05


def test_tracked_camera_info_undistorts_below_the_bound():
    """
    The tracker's CameraInfo (K, D from many frames) undistorts to <= 0.3 px on a fixed lens.

    One view's K and D stop at 0.5-0.7 px (its principal point +-10 px, the ML floor of
    test_distortion); the RadialTracker pools the frames of distorted_fixed (Brown
    k1 = -0.25, k2 = 0.05, sigma 0.5 px, 20-26 landmarks a frame), so after its first second
    cv2.undistortPoints with the published K and D agrees with the true undistortion of the
    same detections to a median 0.19 px RMS (bench.distortion, tracker row, 20 s).
    """
    cv2 = pytest.importorskip('cv2')

    def undistorted(pixels, matrix, d):
        return cv2.undistortPoints(pixels.reshape(-1, 1, 2).astype(np.float64), matrix,
                                   np.array(d, dtype=float), P=matrix).reshape(-1, 2)

    errors = []
    for index, (frame, result) in enumerate(_pipeline_run('distorted_fixed', 3.0, 'auto')):
        if index < 30 or not result.accepted:
            continue
        truth = frame.truth.intrinsics
        published = undistorted(frame.pixels, result.estimate.intrinsics.matrix,
                                result.distortion)
        true = undistorted(frame.pixels, truth.matrix, (truth.k1, truth.k2, 0.0, 0.0, 0.0))
        errors.append(np.sqrt(np.mean(np.sum((published - true) ** 2, axis=1))))
    assert len(errors) >= 50
    assert np.median(errors) < 0.3
