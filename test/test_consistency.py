"""Reported covariances stay honest when errors repeat over frames (core.consistency)."""

import os

import numpy as np
import pytest

from uncal_localizer.core.consistency import ConsistencyConfig, ResidualCorrelation
from uncal_localizer.core.tracking import Tracker, TrackerConfig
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
