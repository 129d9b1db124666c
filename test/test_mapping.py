"""The ROS-free map builder: pose interpolation, keyframes, triangulation, state files."""

from dataclasses import replace
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from uncal_localizer.core.rotations import angle_between
from uncal_localizer.mapping import (baseline_angle_deg, camera_pose_from_position_quaternion,
                                     CameraPose, MapBuilder, MapBuilderConfig, MappingError,
                                     PoseBuffer, slerp)
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.simulation.scenarios import build

SECOND = 1_000_000_000


def _pose(stamp_ns: int, position, rotvec) -> CameraPose:
    """Camera centre ``position``, camera->world rotation exp(rotvec)."""
    to_world = Rotation.from_rotvec(rotvec).as_matrix()
    rotation = to_world.T
    return CameraPose(stamp_ns, rotation, -rotation @ np.asarray(position, float))


def _feed(builder: MapBuilder, scenario, seed: int = 0) -> int:
    frames = 0
    for frame in scenario.frames(seed):
        frames += 1
        builder.add_view(frame.stamp_ns, frame.truth.rotation, frame.truth.translation,
                         frame.ids, frame.pixels, np.full(len(frame.ids), scenario.sigma_px))
    return frames


def _errors(builder: MapBuilder, scenario) -> np.ndarray:
    truth = dict(zip(scenario.landmark_map.ids.tolist(), scenario.landmark_map.positions))
    return np.array([np.linalg.norm(e.position - truth[i])
                     for i, e in builder.determined().items()])


@pytest.fixture(scope='module')
def zoom_map():
    """8 s of the smooth-zoom orbit at 10 Hz, triangulated with free internals."""
    scenario = replace(build('smooth_zoom', 8.0), rate_hz=10.0)
    builder = MapBuilder(MapBuilderConfig(model='free', max_views_per_landmark=15,
                                          max_views_per_call=30))
    frames = _feed(builder, scenario)
    reports = [builder.triangulate_ready()]
    reports.append(builder.triangulate_ready())
    return scenario, builder, frames, reports


# ------------------------------------------------------------------ PoseBuffer
def test_pose_buffer_interpolates_position_linearly_and_rotation_by_slerp():
    buffer = PoseBuffer(tolerance_ns=2 * SECOND)
    buffer.add(_pose(2 * SECOND, [2.0, 4.0, 0.0], [0.0, 0.0, 0.8]))
    buffer.add(_pose(0, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]))  # out of order on purpose
    pose, reason = buffer.pose_at(SECOND // 2)
    assert reason == '' and pose is not None
    assert np.allclose(pose.position, [0.5, 1.0, 0.75])
    expected = Rotation.from_rotvec([0.0, 0.0, 0.2]).as_matrix().T
    assert angle_between(pose.rotation, expected) < 1e-9
    exact, _ = buffer.pose_at(2 * SECOND)
    assert np.allclose(exact.position, [2.0, 4.0, 0.0])


def test_slerp_takes_the_short_way_round():
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    q1 = -Rotation.from_rotvec([0.0, 0.4, 0.0]).as_quat()  # same rotation, other sign
    half = Rotation.from_quat(slerp(q0, q1, 0.5))
    assert np.allclose(half.as_rotvec(), [0.0, 0.2, 0.0])


def test_pose_buffer_refuses_outside_the_range_and_across_gaps():
    buffer = PoseBuffer(tolerance_ns=SECOND // 10)
    assert buffer.pose_at(0) == (None, 'no camera pose received yet')
    for k in (0, 1, 2, 10):  # poses at 0, 0.1, 0.2 s, then a gap to 1.0 s
        buffer.add(_pose(k * SECOND // 10, [k, 0.0, 0.0], [0.0, 0.0, 0.0]))
    assert buffer.pose_at(SECOND // 20)[0] is not None
    pose, reason = buffer.pose_at(-1)
    assert pose is None and reason.startswith('before')
    pose, reason = buffer.pose_at(SECOND + 1)
    assert pose is None and reason.startswith('after')
    pose, reason = buffer.pose_at(6 * SECOND // 10)
    assert pose is None and reason.startswith('gap')


def test_pose_buffer_forgets_poses_beyond_its_horizon():
    buffer = PoseBuffer(tolerance_ns=SECOND, horizon_ns=5 * SECOND)
    for k in range(20):
        buffer.add(_pose(k * SECOND, [k, 0.0, 0.0], [0.0, 0.0, 0.0]))
    assert len(buffer) == 6 and buffer.oldest_ns == 14 * SECOND
    assert buffer.pose_at(3 * SECOND)[1].startswith('before')


def test_pose_from_a_pose_stamped_matches_the_simulated_truth():
    frame = next(iter(build('smooth_zoom', 1.0).frames(0)))
    to_world = Rotation.from_matrix(frame.truth.rotation.T).as_quat()
    pose = camera_pose_from_position_quaternion(frame.stamp_ns, frame.truth.camera_position,
                                                to_world)
    assert np.allclose(pose.rotation, frame.truth.rotation, atol=1e-12)
    assert np.allclose(pose.translation, frame.truth.translation, atol=1e-9)
    with pytest.raises(MappingError, match='norm'):
        camera_pose_from_position_quaternion(0, [0, 0, 0], [0.0, 0.0, 0.0, 2.0])


# ------------------------------------------------------------------ MapBuilder
def test_free_internals_triangulate_near_the_truth(zoom_map):
    scenario, builder, frames, reports = zoom_map
    errors = _errors(builder, scenario)
    # Measured (8 s, 10 Hz, 0.5 px): 44 of 54 seen landmarks, median 0.024-0.034 m, max 0.09 m.
    assert len(errors) >= 35
    assert np.median(errors) < 0.05 and errors.max() < 0.2
    assert reports[0].determined >= 35 and reports[1].attempted == 0, \
        'a second call with no new keyframes must not solve again'
    for estimate in builder.determined().values():
        assert estimate.baseline_deg >= builder.config.min_baseline_deg
        assert np.all(np.linalg.eigvalsh(estimate.covariance) > 0)


def test_keyframes_and_views_per_call_are_bounded(zoom_map):
    scenario, builder, frames, _ = zoom_map
    assert len(builder.keyframes) < 0.75 * frames
    assert builder.counters.views_redundant == frames - len(builder.keyframes)
    config = replace(builder.config, max_views_per_landmark=6, max_views_per_call=10)
    bounded = MapBuilder(config)
    _feed(bounded, scenario)
    job = bounded.plan_triangulation()
    assert job is not None and len(job.views) <= 10
    for landmark_id in job.landmark_ids:
        assert sum(landmark_id in view.ids for view in job.views) <= len(job.views)
    report = bounded.triangulate_ready()
    assert report.views <= 10 and report.determined > 0


def test_a_standing_camera_adds_no_keyframes_and_no_baseline():
    scenario = build('fixed_internals', 1.0)
    frame = next(iter(scenario.frames(0)))
    builder = MapBuilder(MapBuilderConfig(model='free', min_views=3))
    results = [builder.add_view(frame.stamp_ns + k, frame.truth.rotation,
                                frame.truth.translation, frame.ids, frame.pixels)
               for k in range(10)]
    assert [r.keyframe for r in results] == [True] + [False] * 9
    assert 'redundant' in results[1].reason
    landmark = int(frame.ids[0])
    assert builder.readiness(landmark) == (False, 'seen in 1 keyframes; needs 3')
    assert baseline_angle_deg(np.zeros(3), np.ones((4, 3))) == 0.0
    few = builder.add_view(0, frame.truth.rotation, frame.truth.translation, frame.ids[:2],
                           frame.pixels[:2])
    assert not few.keyframe and 'needs 3' in few.reason


def test_shared_internals_on_the_fixed_internals_scenario():
    scenario = replace(build('fixed_internals', 5.0), rate_hz=10.0)
    builder = MapBuilder(MapBuilderConfig(model='shared'))
    _feed(builder, scenario)
    builder.triangulate_ready()
    errors = _errors(builder, scenario)
    # Measured: 32 landmarks, median 0.009 m, max 0.063 m.
    assert len(errors) >= 25 and np.median(errors) < 0.03 and errors.max() < 0.15


def test_fixed_landmarks_are_kept_as_given(zoom_map):
    scenario, _, _, _ = zoom_map
    truth = scenario.landmark_map
    chosen = truth.ids[:12]
    # Deliberately off by 0.3 m: a fixed landmark must not be pulled toward the pixels.
    given = LandmarkMap(chosen, truth.positions[:12] + 0.3)
    builder = MapBuilder(MapBuilderConfig(model='free'))
    builder.set_fixed(given)
    _feed(builder, replace(build('smooth_zoom', 4.0), rate_hz=10.0))
    builder.triangulate_ready()
    result = builder.to_landmark_map()
    index, found = result.lookup(chosen)
    assert found.all()
    assert np.array_equal(result.positions[index], given.positions)
    assert not set(chosen.tolist()) & set(builder.determined())
    assert len(result) > len(chosen)


def test_state_round_trip(zoom_map, tmp_path):
    _, builder, _, _ = zoom_map
    path = tmp_path / 'state.npz'
    builder.save_state(str(path))
    builder.save_state(str(path))  # replaces in place
    assert sorted(os.listdir(tmp_path)) == ['state.npz'], 'no temp file may remain'
    restored = MapBuilder(builder.config)
    restored.load_state(str(path))
    assert len(restored.keyframes) == len(builder.keyframes)
    for a, b in zip(restored.keyframes, builder.keyframes):
        assert a.stamp_ns == b.stamp_ns and np.array_equal(a.ids, b.ids)
        assert np.array_equal(a.pixels, b.pixels) and np.array_equal(a.sigmas, b.sigmas)
        assert np.array_equal(a.rotation, b.rotation)
    assert restored.counters == builder.counters
    before, after = builder.to_landmark_map(), restored.to_landmark_map()
    assert np.array_equal(before.ids, after.ids)
    assert np.array_equal(before.positions, after.positions)
    assert restored.ready_ids() == [], 'nothing changed: nothing to solve after a restart'
    assert restored.seen_count(int(before.ids[0])) == builder.seen_count(int(before.ids[0]))


def test_unreadable_state_is_refused(tmp_path):
    path = tmp_path / 'state.npz'
    path.write_bytes(b'not a zip archive')
    with pytest.raises(MappingError, match='state file'):
        MapBuilder().load_state(str(path))


def test_config_refusals():
    with pytest.raises(MappingError, match='calibrated'):
        MapBuilderConfig(model='calibrated')
    with pytest.raises(MappingError, match='max_views_per_landmark'):
        MapBuilderConfig(model='free', max_views_per_landmark=2)
    with pytest.raises(MappingError, match='model'):
        MapBuilderConfig(model='zoom')
