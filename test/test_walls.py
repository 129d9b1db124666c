"""
Landmarks on a wall with an uncalibrated camera: the default configuration localizes, honestly.

The wall scenarios (uncal_localizer.simulation.walls) have a principal point 16-35 px off
the image centre and up to 2 % non-square pixels; one view of a plane cannot fix them, so
the tracker must carry their uncertainty (the internals prior) until views from other
directions do. Honest means the camera-centre NEES (3 dof) is chi2_3-like: mean near 3, a
pose beyond 16.3 (its 99.9 % point) rare.
"""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from uncal_localizer.core.internals_prior import InternalsPrior
from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.localizer_config import localizer_parameters, pipeline_config
from uncal_localizer.parameters import ParameterError
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.scenarios import build

NEES_LIMIT = float(chi2.ppf(0.999, 3))
SEQUENCES = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / 'sequences'


def _nees(estimate, truth_position) -> float:
    d = estimate.camera_position - truth_position
    return float(d @ np.linalg.solve(estimate.covariance[:3, :3], d))


def _run_pipeline(name: str, model: str, duration_s: float):
    """Return (published flags, NEES of the published poses) after the first 3 s."""
    scenario = build(name, duration_s)
    pipeline = LocalizerPipeline(scenario.landmark_map,
                                 PipelineConfig(model=model, image_size=scenario.image_size))
    published, nees = [], []
    for index, f in enumerate(scenario.frames(0)):
        result = pipeline.process(DetectionFrame(f.stamp_ns, 'camera', f.ids, f.pixels))
        if index < 3 * scenario.rate_hz:
            continue
        published.append(result.accepted)
        if result.accepted:
            nees.append(_nees(result.estimate, f.truth.camera_position))
    return np.array(published), np.array(nees)


@pytest.mark.parametrize('model', ['free', 'focal'])
def test_flat_wall_is_localized_with_an_honest_covariance(model):
    # Default configuration (model free, tracking, image size given) and model focal on an
    # exactly planar wall whose camera has its principal point 30 px off the centre and
    # aspect 1.02. Before: free published nothing (no cold start on a plane), focal
    # published poses with NEES in the hundreds.
    published, nees = _run_pipeline('wall', model, 8.0)
    assert published.mean() >= 0.95
    assert nees.mean() <= 5.0
    assert np.mean(nees > NEES_LIMIT) <= 0.02  # 150 poses: at most 3


def test_planar_cold_start_gives_what_a_plane_gives_with_an_honest_covariance():
    # Every frame starts a new track (no history): one view of the wall fixes 8 of the 10
    # pose + internal unknowns, the prior (image centre +- 40 px, aspect 1 +- 0.02) the
    # rest. The pose is published with a covariance that covers the truth.
    scenario = build('wall', 20.0)
    lm = scenario.landmark_map
    tracker = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    nees, errors = [], []
    for index, f in enumerate(scenario.frames(0)):
        if index % 30:
            continue
        tracker.reset()
        index_of, found = lm.lookup(f.ids)
        result = tracker.update(f.stamp_ns, lm.positions[index_of[found]], f.pixels[found])
        if result is None:  # a start that did not pass the gates: nothing published
            continue
        assert result.cold_start and result.status == 'initialised'
        nees.append(_nees(result, f.truth.camera_position))
        errors.append(float(np.linalg.norm(result.camera_position - f.truth.camera_position)))
    assert len(nees) >= 16  # of 20
    assert np.mean(nees) <= 5.0
    assert np.count_nonzero(np.array(nees) > NEES_LIMIT) <= 1  # chi2_3: 0.1 % beyond
    # A single view cannot fix the principal point: the position is known to decimetres,
    # not to the centimetres of a calibrated camera, and the covariance says so.
    assert np.median(errors) < 0.5


def test_a_true_prior_sharpens_the_planar_start():
    # An old calibration (the true principal point and aspect, +- 1 px and 0.1 %) fixes what
    # the plane cannot: the cold start's position is then far more accurate and still honest.
    scenario = build('wall', 20.0)
    truth = scenario.intrinsics_at(0.0)
    lm = scenario.landmark_map
    informed = Tracker('free', TrackerConfig(image_size=scenario.image_size,
                                             principal_point=(truth.u0, truth.v0),
                                             principal_point_std_px=1.0,
                                             aspect=truth.fx / truth.fy, aspect_std=0.001))
    vague = Tracker('free', TrackerConfig(image_size=scenario.image_size))
    spread = {'informed': [], 'vague': []}
    nees = []
    for index, f in enumerate(scenario.frames(0)):
        if index % 60:
            continue
        index_of, found = lm.lookup(f.ids)
        points, pixels = lm.positions[index_of[found]], f.pixels[found]
        results = {}
        for name, tracker in (('informed', informed), ('vague', vague)):
            tracker.reset()
            results[name] = tracker.update(f.stamp_ns, points, pixels)
        if results['vague'] is None:  # a view that leaves depth free (e.g. head-on)
            continue
        for name, result in results.items():
            nees.append(_nees(result, f.truth.camera_position))
            spread[name].append(math.sqrt(np.trace(result.covariance[:3, :3])))
    assert len(spread['vague']) >= 7  # of 10
    assert np.median(spread['informed']) < 0.5 * np.median(spread['vague'])
    assert np.mean(nees) <= 5.0 and np.count_nonzero(np.array(nees) > NEES_LIMIT) <= 1


def test_wall_with_relief_and_corner_track_honestly():
    for name in ('wall_relief', 'wall_corner'):
        published, nees = _run_pipeline(name, 'free', 6.0)
        assert published.mean() >= 0.95, name
        assert nees.mean() <= 5.0, name


@pytest.mark.parametrize('params, words', [
    ({'principal_point_std_px': -1.0}, 'principal_point_std_px'),
    ({'principal_point_std_px': 5.0, 'image_width': 0}, 'needs principal_point'),
    ({'aspect': 3.0}, 'aspect'),
    ({'aspect_std': 0.0}, 'aspect_std'),
    ({'principal_point': [320.0]}, 'principal_point'),
])
def test_prior_parameters_are_validated_with_clear_errors(params, words):
    given = {'image_width': 640, 'image_height': 480, **params}
    with pytest.raises(ParameterError, match=words):
        pipeline_config(localizer_parameters(given))


def test_prior_parameters_reach_the_tracker():
    given = {'image_width': 640, 'image_height': 480, 'principal_point': [330.0, 230.0],
             'principal_point_std_px': 5.0, 'aspect': 1.01, 'aspect_std': 0.005}
    config = pipeline_config(localizer_parameters(given))
    assert (config.principal_point, config.principal_point_std_px) == ((330.0, 230.0), 5.0)
    assert (config.aspect, config.aspect_std) == (1.01, 0.005)
    default = pipeline_config(localizer_parameters({'image_width': 640, 'image_height': 480}))
    assert default.principal_point_std_px is None  # 5 % of the diagonal: 40 px
    prior = InternalsPrior.from_settings((640, 480))
    assert prior.principal_point == (320.0, 240.0) and prior.principal_point_std_px == 40.0


@pytest.mark.parametrize('settings', [
    {'principal_point_std_px': 0.0, 'image_size': (640, 480)},
    {'aspect_std': -0.1, 'image_size': (640, 480)},
    {'aspect': float('nan'), 'image_size': (640, 480)},
    {'principal_point_std_px': 3.0},
    {'max_principal_point_noise_px': 0.1},
])
def test_tracker_refuses_an_improper_prior(settings):
    with pytest.raises(ValueError):
        TrackerConfig(**settings)


def test_focal_holds_its_principal_point_as_a_prior_and_learns_it():
    # Model focal on the flat wall: its principal point (the image centre) is 30 px wrong;
    # the state carries the principal point and aspect and moves them to the truth.
    scenario = build('wall', 8.0)
    truth = scenario.intrinsics_at(0.0)
    lm = scenario.landmark_map
    tracker = Tracker('focal', TrackerConfig(image_size=scenario.image_size))
    result = None
    for f in scenario.frames(0):
        index_of, found = lm.lookup(f.ids)
        result = tracker.update(f.stamp_ns, lm.positions[index_of[found]], f.pixels[found])
    assert result.model == 'focal' and result.intrinsics_names == ('fx', 'fy', 'u0', 'v0')
    k = result.intrinsics
    assert abs(k.u0 - truth.u0) < 8.0 and abs(k.v0 - truth.v0) < 8.0
    assert abs(k.fx / k.fy - truth.fx / truth.fy) < 0.01


def _replay(case: str):
    from uncal_localizer.bags.reader import BagReader
    from uncal_localizer.tools.replay import _read_truth, replay, ReplayOptions
    folder = SEQUENCES / case
    report = replay(ReplayOptions(str(folder / 'bag_undistorted'), str(folder / 'map.yaml'),
                                  params_file=str(folder / 'params.yaml'),
                                  ground_truth_topic='/ground_truth/pose'))
    with BagReader(str(folder / 'bag_undistorted')) as reader:
        truth = _read_truth(reader, '/ground_truth/pose')
    nees = []
    for pose in report.poses:
        if pose.stamp_ns in truth:
            d = pose.position - truth[pose.stamp_ns][0]
            nees.append(float(d @ np.linalg.solve(pose.covariance.reshape(6, 6)[:3, :3], d)))
    return report, np.array(nees)


@pytest.mark.skipif(not (SEQUENCES / 'darien_wall' / 'bag_undistorted').is_dir(),
                    reason='real sequences absent (../shared/data/sequences)')
def test_real_wall_replay_is_more_accurate_and_honest():
    # A real wall: 15 nearly coplanar landmarks 3.5 m away, 458 frames. Before: median
    # 0.155 m, p95 0.42 m, NEES mean 4.9 with 4.8 % of poses beyond 16.3. Measured after:
    # availability 98.5 %, median 0.105 m, p95 0.277 m, NEES mean 1.4, none beyond 16.3.
    # Bounds: about 20 % above the measured errors (the run is seeded; the margin covers
    # other numpy / LAPACK builds), below the old figures.
    report, nees = _replay('darien_wall')
    assert report.availability >= 0.95
    assert report.position_error_m.median <= 0.13
    assert report.position_error_m.p95 <= 0.34
    assert nees.mean() <= 3.0 and np.mean(nees > NEES_LIMIT) <= 0.01
