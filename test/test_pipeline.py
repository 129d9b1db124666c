"""The shared pipeline: refusals instead of exceptions, gates, warm starts, time reversal."""

from dataclasses import replace

import numpy as np
import pytest

from uncal_localizer.core.synthetic import look_at, random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig

SIZE = (640, 480)


@pytest.fixture()
def scene():
    return random_scene(np.random.default_rng(21), 30)


def _pipeline(points, **config):
    config.setdefault('mode', 'frame')
    ids = np.arange(len(points))
    landmark_map = LandmarkMap.from_parameters(ids.tolist(), points.reshape(-1).tolist())
    return LocalizerPipeline(landmark_map, PipelineConfig(image_size=SIZE, **config)), ids


def _frame(stamp_ns, ids, pixels):
    return DetectionFrame(stamp_ns=stamp_ns, frame_id='camera', ids=ids, pixels=pixels)


def test_degenerate_frames_are_refused_not_raised(scene):
    pipeline, ids = _pipeline(scene.points_world)
    cases = [(ids[:3], scene.pixels[:3]),                      # too few
             (ids[:10], np.tile(scene.pixels[:1], (10, 1))),   # every pixel the same
             (ids[:10], np.column_stack((np.arange(10.0), np.arange(10.0))))]  # collinear
    for stamp, (frame_ids, pixels) in enumerate(cases, start=1):
        result = pipeline.process(_frame(stamp, frame_ids, pixels))
        assert not result.accepted and result.rejected_reason


def test_landmark_behind_the_prior_is_an_outlier_not_a_refusal(scene):
    rng = np.random.default_rng(2)
    points = np.vstack((scene.points_world, 2 * scene.truth.camera_position
                        - scene.points_world[:1]))  # mirrored: behind the camera
    pipeline, ids = _pipeline(points, prediction_gate_px=0.0)  # the solver's own handling
    first = pipeline.process(_frame(1, ids[:30], scene.noisy_pixels(rng, 0.5)))
    assert first.accepted
    pixels = np.vstack((scene.noisy_pixels(rng, 0.5), [[300.0, 200.0]]))
    second = pipeline.process(_frame(2, ids, pixels))
    assert second.accepted, second.rejected_reason
    assert not second.cold_start
    assert not second.estimate.inliers[-1]
    assert np.linalg.norm(second.estimate.camera_position - scene.truth.camera_position) < 0.2


def test_time_going_backwards_restarts_cold(scene):
    rng = np.random.default_rng(3)
    pipeline, ids = _pipeline(scene.points_world)
    assert pipeline.process(_frame(10**9, ids, scene.noisy_pixels(rng, 0.5))).accepted
    warm = pipeline.process(_frame(10**9 + 10**7, ids, scene.noisy_pixels(rng, 0.5)))
    assert warm.accepted and not warm.cold_start
    looped = pipeline.process(_frame(10**8, ids, scene.noisy_pixels(rng, 0.5)))
    assert looped.accepted and looped.cold_start


def test_stale_prior_is_not_used(scene):
    rng = np.random.default_rng(4)
    pipeline, ids = _pipeline(scene.points_world, warm_start_max_age_s=0.1)
    pipeline.process(_frame(10**9, ids, scene.noisy_pixels(rng, 0.5)))
    later = pipeline.process(_frame(2 * 10**9, ids, scene.noisy_pixels(rng, 0.5)))
    assert later.accepted and later.cold_start


def test_principal_point_gate(scene):
    rng = np.random.default_rng(5)
    off_centre = replace(scene.truth, intrinsics=replace(scene.truth.intrinsics, u0=560.0))
    pixels = off_centre.project(scene.points_world) + 0.3 * rng.standard_normal((30, 2))
    strict, ids = _pipeline(scene.points_world, max_principal_point_offset=0.2)
    result = strict.process(_frame(1, ids, pixels))
    assert not result.accepted and 'principal point' in result.rejected_reason
    lenient, _ = _pipeline(scene.points_world, max_principal_point_offset=0.5)
    assert lenient.process(_frame(1, ids, pixels)).accepted


def test_unknown_ids_are_counted_and_ignored(scene):
    rng = np.random.default_rng(6)
    pipeline, ids = _pipeline(scene.points_world)
    frame_ids = np.concatenate((ids, [1000, 1001]))
    pixels = np.vstack((scene.noisy_pixels(rng, 0.5), [[1.0, 2.0], [3.0, 4.0]]))
    result = pipeline.process(_frame(1, frame_ids, pixels))
    assert result.accepted and result.unknown_ids == 2 and result.detections == 32


def test_planar_motion_localizes_a_ground_robot():
    from uncal_localizer.core.planar import mount_transform
    from uncal_localizer.simulation.scenarios import build
    scenario = build('ground_robot', duration_s=2.0)
    mount = mount_transform(height=0.9)
    pipeline = LocalizerPipeline(scenario.landmark_map, PipelineConfig(
        image_size=SIZE, motion='planar', camera_in_base=mount))
    errors = []
    for sim in scenario.frames(seed=3):
        result = pipeline.process(_frame(sim.stamp_ns, sim.ids, sim.pixels))
        if result.accepted:
            errors.append(np.linalg.norm(result.estimate.camera_position
                                         - sim.truth.camera_position))
            assert result.estimate.method == 'planar'
            # Height is fixed by the mount: the camera stays 0.9 m above the floor.
            assert abs(result.estimate.camera_position[2] - 0.9) < 1e-9
    assert len(errors) > 0.9 * 60
    assert np.sqrt(np.mean(np.square(errors))) < 0.05


def test_planar_motion_needs_the_mount():
    with pytest.raises(ValueError, match='camera_to_base'):
        PipelineConfig(motion='planar')


def test_prediction_gate_drops_misidentified_detections(scene):
    rng = np.random.default_rng(8)
    pipeline, ids = _pipeline(scene.points_world, prediction_gate_px=30.0)
    assert pipeline.process(_frame(10**9, ids, scene.noisy_pixels(rng, 0.5))).accepted
    pixels = scene.noisy_pixels(rng, 0.5)
    wrong = np.arange(9)
    pixels[wrong] = pixels[np.roll(wrong, 1)]  # nine detections carry another landmark's id
    far = np.linalg.norm(scene.pixels[wrong] - pixels[wrong], axis=1) > 30.0
    result = pipeline.process(_frame(10**9 + 10**7, ids, pixels))
    assert result.accepted and not result.cold_start
    assert result.gated == np.count_nonzero(far) > 0
    assert result.outliers >= result.gated
    assert not np.isin(ids[wrong][far], result.landmark_ids).any()
    assert np.linalg.norm(result.estimate.camera_position - scene.truth.camera_position) < 0.1


def test_prediction_gate_off_keeps_every_detection(scene):
    rng = np.random.default_rng(9)
    pipeline, ids = _pipeline(scene.points_world, prediction_gate_px=0.0)
    pipeline.process(_frame(10**9, ids, scene.noisy_pixels(rng, 0.5)))
    result = pipeline.process(_frame(10**9 + 10**7, ids, scene.noisy_pixels(rng, 0.5)))
    assert result.gated == 0 and len(result.landmark_ids) == len(ids)


def _run(scenario, mode, seed=1):
    pipeline = LocalizerPipeline(scenario.landmark_map, PipelineConfig(image_size=SIZE,
                                                                       mode=mode))
    errors = {}
    for sim in scenario.frames(seed):
        result = pipeline.process(_frame(sim.stamp_ns, sim.ids, sim.pixels))
        if result.accepted:
            errors[sim.stamp_ns] = np.linalg.norm(result.estimate.camera_position
                                                  - sim.truth.camera_position)
    return errors


def test_tracking_mode_beats_frame_mode_on_a_smooth_trajectory():
    from uncal_localizer.simulation.scenarios import build
    scenario = build('smooth_zoom', duration_s=3.0)
    tracked, framed = _run(scenario, 'tracking'), _run(scenario, 'frame')
    common = sorted(set(tracked) & set(framed))
    assert len(common) > 0.95 * 90
    rms = [np.sqrt(np.mean([errors[s] ** 2 for s in common])) for errors in (tracked, framed)]
    assert rms[0] < 0.8 * rms[1], rms


def test_tracking_mode_is_the_default_and_seed_starts_the_track(scene):
    rng = np.random.default_rng(10)
    ids = np.arange(30)
    landmark_map = LandmarkMap.from_parameters(ids.tolist(),
                                               scene.points_world.reshape(-1).tolist())
    pipeline = LocalizerPipeline(landmark_map, PipelineConfig(image_size=SIZE))
    assert pipeline.tracking_mode
    pipeline.seed(scene.truth, 0)
    result = pipeline.process(_frame(1, ids, scene.noisy_pixels(rng, 0.5)))
    assert result.accepted and result.state == 'tracking'
    assert np.linalg.norm(result.estimate.camera_position - scene.truth.camera_position) < 0.1
    pipeline.reset()
    assert pipeline.state == 'initialising'


def test_tracking_mode_says_which_gate_refused_the_cold_start(scene):
    rng = np.random.default_rng(12)
    # A survey 1 cm off per landmark: about 3 px of misfit, above max_rms_px.
    offsets = np.random.default_rng(5).normal(0.0, 0.01, scene.points_world.shape)
    pipeline, ids = _pipeline(scene.points_world + offsets, mode='tracking')
    reasons = [pipeline.process(_frame(k + 1, ids, scene.noisy_pixels(rng, 0.5)))
               .rejected_reason for k in range(3)]
    assert all(reason.startswith('no track and this frame cannot start one: ')
               for reason in reasons), reasons
    assert any('residual' in r and '> max_rms_px 2.5' in r for r in reasons), reasons
    few = pipeline.process(_frame(10, ids[:4], scene.noisy_pixels(rng, 0.5)[:4]))
    assert few.rejected_reason.endswith('4 landmarks < 6 a cold start needs')
    pipeline, ids = _pipeline(scene.points_world + offsets, mode='tracking', max_rms_px=10.0)
    assert pipeline.process(_frame(1, ids, scene.noisy_pixels(rng, 0.5))).accepted


def test_an_ambiguity_from_a_misfit_names_the_misfit(scene):
    # A survey 3 cm off per landmark: 8.5 px of misfit, twice the 4 px inlier threshold,
    # so landmark subsets fit alike. The residual gate speaks first in both modes; with it
    # raised, the refusal says the misfit is the cause, not only that poses tie.
    offsets = np.random.default_rng(5).normal(0.0, 0.03, scene.points_world.shape)
    for mode in ('frame', 'tracking'):
        rng = np.random.default_rng(12)
        pipeline, ids = _pipeline(scene.points_world + offsets, mode=mode)
        first = pipeline.process(_frame(1, ids, scene.noisy_pixels(rng, 0.5))).rejected_reason
        assert 'residual' in first and '> max_rms_px 2.5' in first, (mode, first)
    rng = np.random.default_rng(12)
    pipeline, ids = _pipeline(scene.points_world + offsets, mode='frame', max_rms_px=20.0)
    reasons = [pipeline.process(_frame(k + 1, ids, scene.noisy_pixels(rng, 0.5)))
               .rejected_reason for k in range(3)]
    ambiguous = [r for r in reasons if '(ambiguous)' in r]
    assert ambiguous, reasons
    assert all('against inlier_threshold_px 4: a misfit this large' in r for r in ambiguous)


@pytest.mark.parametrize('thickness', [0.0, 0.01])
def test_frame_mode_solves_a_flat_layout_as_the_focal_map_fit(thickness):
    """
    Free internals on a (nearly) flat layout: frame mode's focal MAP fit, honest.

    One view of a plane leaves two free internals undetermined. Before, an exact plane was
    refused and a layout 1 % deep passed the gates in 4 % of its frames with a camera-centre
    NEES mean of 119 (0.13 m median error now, 3.6 m then). Now both are solved as model
    focal's MAP fit under the internals prior (principal point 14 px off the centre here).
    """
    rng = np.random.default_rng(4)
    nees, accepted, frames = [], 0, 0
    for _ in range(12):
        points = rng.uniform(-1.0, 1.0, (20, 3)) * [1.0, 1.0, thickness]
        pipeline, ids = _pipeline(points)
        direction = rng.standard_normal(3)
        direction[2] = abs(direction[2]) + 1.0
        centre = direction / np.linalg.norm(direction) * rng.uniform(3.0, 6.0)
        rotation = look_at(centre, np.zeros(3))
        for k in range(3):
            cam = points @ rotation.T - rotation @ centre
            pixels = np.column_stack((800.0 * cam[:, 0] / cam[:, 2] + 330.0,
                                      800.0 * cam[:, 1] / cam[:, 2] + 250.0))
            frames += 1
            result = pipeline.process(_frame(10**8 * (k + 1), ids,
                                             pixels + rng.standard_normal(pixels.shape)))
            if result.accepted:
                accepted += 1
                assert result.estimate.model == 'focal'
                error = result.estimate.camera_position - centre
                nees.append(error @ np.linalg.solve(result.estimate.covariance[:3, :3], error))
    assert accepted >= 0.7 * frames
    assert np.mean(nees) < 5.0 and np.mean(np.array(nees) > 16.3) < 0.05


def test_a_flat_layout_without_an_image_size_is_refused_with_what_to_give():
    """Frame mode cannot put focal's prior anywhere without the image: it says what to set."""
    rng = np.random.default_rng(5)
    points = rng.uniform(-1.0, 1.0, (20, 3)) * [1.0, 1.0, 0.0]
    ids = np.arange(len(points))
    pipeline = LocalizerPipeline(
        LandmarkMap.from_parameters(ids.tolist(), points.reshape(-1).tolist()),
        PipelineConfig(mode='frame'))
    rotation = look_at(np.array([0.5, 0.3, 4.0]), np.zeros(3))
    cam = points @ rotation.T - rotation @ np.array([0.5, 0.3, 4.0])
    pixels = np.column_stack((800.0 * cam[:, 0] / cam[:, 2] + 330.0,
                              800.0 * cam[:, 1] / cam[:, 2] + 250.0))
    result = pipeline.process(_frame(10**8, ids, pixels + 0.5 * rng.standard_normal(pixels.shape)))
    assert not result.accepted
    assert 'one plane' in result.rejected_reason and 'image_width' in result.rejected_reason
