"""Reported covariances stay honest when errors repeat over frames (core.tracking.consistency)."""

import os

import numpy as np
import pytest

from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.core.tracking.consistency import ConsistencyConfig, ResidualCorrelation
from uncal_localizer.simulation.scenarios import build

SEQUENCES = '/work/shared/data/sequences'
STAIRS = os.path.join(SEQUENCES, 'darien_stairs')


def _nees_with_map_error(map_error_m, enabled, seed=0):
    """Return the camera-centre NEES of a track whose map is off by a fixed error per landmark."""
    scenario = build('fixed_internals', duration_s=4.0)
    lm = scenario.landmark_map
    # A survey error: every landmark off by its own fixed offset, the same in every frame.
    offsets = np.random.default_rng(seed + 100).normal(0.0, map_error_m, lm.positions.shape)
    config = TrackerConfig(image_size=scenario.image_size,
                           consistency=ConsistencyConfig(enabled=enabled))
    tracker = Tracker('free', config)
    nees = []
    for count, frame in enumerate(scenario.frames(seed)):
        index, found = lm.lookup(frame.ids)
        points = lm.positions[index[found]] + offsets[index[found]]
        result = tracker.update(frame.stamp_ns, points, frame.pixels[found])
        if result is None or result.status == 'rejected' or count < 30:
            continue
        d = result.camera_position - frame.truth.camera_position
        nees.append(float(d @ np.linalg.solve(result.covariance[:3, :3], d)))
    return np.array(nees)


def test_persistent_map_error_does_not_shrink_the_covariance():
    without = _nees_with_map_error(0.015, enabled=False)
    honest = _nees_with_map_error(0.015, enabled=True)
    assert len(honest) > 60
    # Fused as independent, the repeated error is averaged down: NEES 6.2 over 3 dof.
    assert without.mean() > 5.0
    assert honest.mean() <= 5.0


def test_white_residuals_leave_the_covariance_alone():
    monitor = ResidualCorrelation()
    rng = np.random.default_rng(3)
    points = rng.normal(size=(15, 3))
    for _ in range(100):
        monitor.observe(points, rng.normal(size=(15, 2)))
    assert monitor.correlation < 0.1
    assert monitor.inflation() < 1.5


def test_repeated_residuals_inflate_up_to_the_frames_fused():
    monitor = ResidualCorrelation()
    rng = np.random.default_rng(4)
    points = rng.normal(size=(15, 3))
    bias = rng.normal(size=(15, 2))
    for _ in range(100):
        monitor.observe(points, bias + 0.3 * rng.normal(size=(15, 2)))
    assert monitor.correlation > 0.8
    # A long average of errors this persistent: about 1 + 2 * 30 * 0.9 frames per frame.
    assert monitor.inflation() > 30.0
    # A single frame (no memory) averages nothing.
    assert monitor.inflation(0.0) == 1.0
    assert 1.0 < monitor.inflation(0.5) < 4.0
    assert ResidualCorrelation(ConsistencyConfig(enabled=False)).inflation() == 1.0
    with pytest.raises(ValueError):
        ConsistencyConfig(forgetting=0.0)


@pytest.mark.skipif(not os.path.isdir(STAIRS), reason='real sequences absent')
@pytest.mark.parametrize('bag', ['bag', 'bag_undistorted'])
def test_real_fisheye_sequence_publishes_honest_covariances(bag):
    from uncal_localizer.tools import replay
    report = replay.replay(replay.ReplayOptions(
        bag=os.path.join(STAIRS, bag), map_file=os.path.join(STAIRS, 'map.yaml'),
        params_file=os.path.join(STAIRS, 'params.yaml'),
        ground_truth_topic='/ground_truth/pose'))
    nees = report.position_nees
    assert nees.count > 300
    # Measured 4.21 (raw fisheye bag) and 1.03 (undistorted); 69 and 11 before.
    assert nees.mean <= 5.0
    assert nees.share_above_limit < 0.06


def _reference_sums(frames, lags, forgetting):
    """Pool the lagged products naively, frame by frame (lags count the frames pooled)."""
    sums = np.zeros((4, lags))
    # Before the first frame the monitor's history reads as a frame of zero residuals for
    # every landmark (frame 0), which counts as pairs at the lags that reach back to it.
    history = [None]
    for frame in frames:
        sums *= forgetting
        for lag in range(1, lags + 1):
            index = len(history) - lag
            if index < 0:
                continue
            earlier = history[index]
            for key, now in frame.items():
                if earlier is None:
                    then = np.zeros(2)
                elif key in earlier:
                    then = earlier[key]
                else:
                    continue
                sums[:, lag - 1] += (then @ now, then @ then, now @ now, 1.0)
        history.append(frame)
    return sums


def test_pooled_sums_follow_landmarks_that_come_and_go():
    # Landmarks leave, come back after more than max_lag frames and join late; frames with
    # outliers and a frame without inliers (not pooled) in between.
    lags, forgetting = 5, 0.9
    monitor = ResidualCorrelation(ConsistencyConfig(max_lag=lags, forgetting=forgetting,
                                                    min_pairs=0.0))
    rng = np.random.default_rng(11)
    landmarks = rng.normal(size=(40, 3))
    pooled = []
    for count in range(60):
        seen = np.flatnonzero(rng.random(40) < (0.9 if count % 17 < 9 else 0.4))
        if count > 30:
            seen = seen[seen < 35] if count % 2 else seen
        if count == 20:
            seen = seen[seen >= 38]  # only late landmarks, first seen here
        whitened = rng.normal(size=(len(seen), 2)) + 0.5
        inliers = rng.random(len(seen)) < 0.85
        if count == 25:
            inliers[:] = False
        monitor.observe(landmarks[seen], whitened, inliers)
        frame = {int(i): w for i, w, keep in zip(seen, whitened, inliers) if keep}
        if frame:
            pooled.append(frame)
    reference = _reference_sums(pooled, lags, forgetting)
    np.testing.assert_allclose(monitor._sums, reference, rtol=1e-12, atol=1e-12)
    cross, earlier, later, _ = reference
    rho = np.clip(cross / np.sqrt(earlier * later), -1.0, 1.0)
    np.testing.assert_allclose(monitor.correlations, rho, rtol=1e-12)
    stop = np.flatnonzero(rho <= 0.0)
    count = stop[0] if len(stop) else lags
    expected = min(max(1.0 + 2.0 * rho[:count].sum(), 1.0), 100.0)
    assert monitor.inflation() == pytest.approx(expected, rel=1e-12)
    assert monitor.inflation(0.5) == pytest.approx(
        min(max(1.0 + 2.0 * (0.5 ** np.arange(1, count + 1)) @ rho[:count], 1.0), 100.0),
        rel=1e-12)


def test_pooled_sums_of_a_steady_view_match_the_reference():
    # The same landmarks frame after frame (their rows consecutive, every lag counting: the
    # monitor's slice path), then some frames with outliers, then the same landmarks in
    # another order (rows gathered) and a frame that brings a new one.
    lags, forgetting = 4, 0.95
    monitor = ResidualCorrelation(ConsistencyConfig(max_lag=lags, forgetting=forgetting,
                                                    min_pairs=0.0))
    rng = np.random.default_rng(12)
    landmarks = rng.normal(size=(13, 3))
    order = np.arange(12)
    pooled = []
    for count in range(40):
        seen = order if count < 30 else rng.permutation(order)
        if count == 35:
            seen = np.append(seen, 12)
        whitened = rng.normal(size=(len(seen), 2)) + 0.3
        inliers = np.ones(len(seen), bool) if count < 20 or count % 3 else rng.random(
            len(seen)) < 0.8
        monitor.observe(landmarks[seen], whitened, inliers)
        pooled.append({int(i): w for i, w, keep in zip(seen, whitened, inliers) if keep})
        if count in (lags + 1, 19, 29, 39):
            reference = _reference_sums(pooled, lags, forgetting)
            np.testing.assert_allclose(monitor._sums, reference, rtol=1e-12, atol=1e-12)
    assert monitor._sums[3, 0] > 0.0
