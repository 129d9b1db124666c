"""Anonymous detections through the pipeline (issue 19): association, index file, outputs."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from uncal_localizer.anonymous import Association, association_values, StaleIndexError
from uncal_localizer.core.association import build_index
from uncal_localizer.core.association.predicted import associate
from uncal_localizer.core.association.scenes import (anonymous_frame, PLANAR_MOUNT, ROOM,
                                                     room_map)
from uncal_localizer.core.association.storage import (default_index_path, load_index,
                                                      save_index)
from uncal_localizer.core.candidate import Candidate
from uncal_localizer.detections.anonymous import MixedDetections
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.localizer_config import (detection_decoder, load_anonymous_index,
                                              localizer_parameters)
from uncal_localizer.maps.anonymous_index import main as index_main
from uncal_localizer.maps.landmark_map import LandmarkMap, load_params_file, write_params_file
from uncal_localizer.parameters import ParameterError
from uncal_localizer.pipeline import LocalizerPipeline, PipelineConfig
from uncal_localizer.simulation.anonymous import anonymize
from uncal_localizer.simulation.scenarios import build
from uncal_localizer.tools.replay import replay, ReplayOptions
from uncal_localizer.tools.simulate import simulate

STAMP = 1_700_000_000_000_000_000


def _empty_frame(stamp_ns: int = STAMP) -> DetectionFrame:
    return DetectionFrame(stamp_ns, 'camera', np.zeros(0, np.int64), np.zeros((0, 2)))


# -- association by prediction ---------------------------------------------------------

def test_gated_assignment_matches_leaves_clutter_and_refuses_ambiguity():
    predicted = np.array([[100.0, 100.0], [300.0, 120.0], [200.0, 300.0], [204.0, 300.0],
                          [500.0, 400.0]])
    joint = np.eye(10) * 1.0
    pixels = np.array([[300.4, 119.7],  # landmark 1
                       [100.2, 100.5],  # landmark 0
                       [202.0, 300.0],  # halfway between landmarks 2 and 3
                       [420.0, 50.0],  # clutter
                       [499.6, 400.3]])  # landmark 4
    answer = associate(predicted, joint, pixels, np.full(5, 0.25))
    assert answer.landmark.tolist() == [1, 0, -1, -1, 4]
    assert answer.ambiguous.tolist() == [False, False, True, False, False]
    # A second detection as close to a landmark as the first: neither is trusted.
    twin = np.vstack((pixels, [[100.0, 100.3]]))
    answer = associate(predicted, joint, twin, np.full(6, 0.25))
    assert answer.landmark[1] == -1 and answer.landmark[5] == -1
    assert answer.landmark[0] == 1 and answer.landmark[4] == 4


def test_joint_compatibility_drops_the_pair_the_shared_pose_cannot_explain():
    # All predictions share one uncertain shift (std 5 px, e.g. the camera's yaw): each
    # detection passes its own gate, but one moved against the others cannot be explained.
    predicted = np.array([[100.0 * i, 50.0 + 30.0 * i] for i in range(1, 7)])
    m = len(predicted)
    joint = 25.0 * np.kron(np.ones((m, m)), np.eye(2)) + 0.01 * np.eye(2 * m)
    pixels = predicted + [6.0, 0.0]
    pixels[3] = predicted[3] + [-6.0, 0.0]
    answer = associate(predicted, joint, pixels, np.full(m, 0.25))
    assert answer.dropped_joint == 1
    assert answer.landmark.tolist() == [0, 1, 2, -1, 4, 5]
    # Without that detection the rest pass together.
    consistent = associate(predicted, joint, np.delete(pixels, 3, axis=0), np.full(m - 1, 0.25))
    assert consistent.dropped_joint == 0 and consistent.count == m - 1


def test_associate_refuses_bad_input():
    with pytest.raises(ValueError, match='joint_covariance'):
        associate(np.zeros((3, 2)), np.eye(4), np.zeros((2, 2)), np.ones(2))
    with pytest.raises(ValueError, match='gate_probability'):
        associate(np.zeros((1, 2)), np.eye(2), np.zeros((1, 2)), np.ones(1),
                  gate_probability=1.0)
    empty = associate(np.zeros((0, 2)), np.zeros((0, 0)), np.zeros((3, 2)), np.ones(3))
    assert empty.landmark.tolist() == [-1, -1, -1]


def _mixed_run(duration_s: float, anonymous_share: float, seed: int = 3):
    """Run a zoom-step scenario with part of the map anonymous; return counts and errors."""
    scenario = build('zoom_steps', duration_s)
    base = scenario.landmark_map
    rng = np.random.default_rng(seed)
    anonymous_ids = base.ids[rng.random(len(base.ids)) < anonymous_share]
    the_map = LandmarkMap(base.ids, base.positions, anonymous_ids=anonymous_ids)
    pipeline = LocalizerPipeline(the_map, PipelineConfig(image_size=scenario.image_size))
    right = wrong = true_total = accepted = 0
    errors = []
    for frame in scenario.frames(seed):
        sim = anonymize(frame, rng, the_map.anonymous_ids, scenario.image_size,
                        sigma_px=scenario.sigma_px)
        result = pipeline.process_detections(sim.detections)
        ids = result.association.landmark_ids
        assert len(ids) == len(sim.truth_ids)
        matched = ids >= 0
        right += int(np.count_nonzero(ids[matched] == sim.truth_ids[matched]))
        wrong += int(np.count_nonzero(ids[matched] != sim.truth_ids[matched]))
        true_total += int(np.count_nonzero(sim.truth_ids >= 0))
        if result.accepted:
            accepted += 1
            errors.append(np.linalg.norm(result.estimate.camera_position
                                         - frame.truth.camera_position))
    return right, wrong, true_total, accepted, np.asarray(errors)


def test_tracking_associates_anonymous_landmarks_through_a_zoom_step():
    # Half the landmarks identified start the track; the anonymous half (20 % missed,
    # 20 % clutter) is associated by prediction, also across the zoom step at 5 s.
    right, wrong, true_total, accepted, errors = _mixed_run(6.0, 0.5)
    assert wrong <= 0.005 * (right + wrong)
    assert right >= 0.9 * true_total
    assert accepted >= 170 and np.sqrt(np.mean(errors ** 2)) < 0.05


# -- the pipeline with the index: cold start, ambiguity ---------------------------------

def _room(seed: int = 1, m: int = 100):
    positions = room_map(np.random.default_rng(seed), m)
    ids = np.arange(m) * 3 + 7
    return LandmarkMap(ids, positions, anonymous_ids=ids), positions


def _mixed(pixels: np.ndarray, stamp_ns: int = STAMP) -> MixedDetections:
    return MixedDetections(_empty_frame(stamp_ns), pixels, None)


def test_pipeline_cold_start_from_the_index_publishes_and_reports_the_association():
    the_map, positions = _room()
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    config = PipelineConfig(image_size=frame.image_size, anonymous_time_budget_s=30.0)
    pipeline = LocalizerPipeline(the_map, config)
    result = pipeline.process_detections(_mixed(frame.pixels))
    assert result.accepted, result.rejected_reason
    association = result.association
    assert association.method == 'index' and association.status == 'localized'
    truth = np.where(frame.truth_index >= 0, the_map.ids[np.maximum(frame.truth_index, 0)],
                     -1)
    matched = association.landmark_ids >= 0
    assert np.count_nonzero(matched) >= 9
    assert np.array_equal(association.landmark_ids[matched], truth[matched])
    assert np.linalg.norm(result.estimate.camera_position
                          - frame.camera.camera_position) < 0.05
    values = dict(association_values(association, result.stamp_ns))
    assert values['landmark_ids'].split() == [str(i) for i in association.landmark_ids]
    assert values['method'] == 'index' and int(values['associated']) == association.associated


def test_pipeline_with_planar_motion_starts_from_the_index_with_the_mount():
    the_map, positions = _room()
    frame = anonymous_frame(np.random.default_rng(9), positions, camera_in_base=PLANAR_MOUNT)
    config = PipelineConfig(image_size=frame.image_size, anonymous_time_budget_s=30.0,
                            motion='planar', camera_in_base=PLANAR_MOUNT)
    result = LocalizerPipeline(the_map, config).process_detections(_mixed(frame.pixels))
    assert result.accepted, result.rejected_reason
    assert result.association.method == 'index' and result.estimate.method == 'planar'
    # On the mount's height: the planar search, not a 6-DOF one, found it.
    assert abs(result.estimate.camera_position[2] - PLANAR_MOUNT[2, 3]) < 1e-6
    assert np.linalg.norm(result.estimate.camera_position
                          - frame.camera.camera_position) < 0.05
    # A mount 0.6 m lower than the camera's: the planar search finds no hypothesis that
    # agrees with it (a 6-DOF search would have localized and left the mount to the fit).
    wrong_mount = PLANAR_MOUNT.copy()
    wrong_mount[2, 3] -= 0.6
    wrong = LocalizerPipeline(the_map, PipelineConfig(
        image_size=frame.image_size, anonymous_time_budget_s=30.0, motion='planar',
        camera_in_base=wrong_mount)).process_detections(_mixed(frame.pixels))
    assert not wrong.accepted and wrong.association.status != 'localized'


def test_pipeline_refuses_a_symmetric_map_without_a_pose():
    rng = np.random.default_rng(2)
    half = room_map(rng, 50)
    lx, ly, _ = ROOM
    positions = np.vstack((half, half * [-1.0, -1.0, 1.0] + [lx, ly, 0.0]))
    the_map = LandmarkMap(np.arange(100), positions, anonymous_ids=np.arange(100))
    frame = anonymous_frame(np.random.default_rng(5), positions, clutter=0.0, sigma_px=0.3)
    pipeline = LocalizerPipeline(the_map, PipelineConfig(image_size=frame.image_size,
                                                         anonymous_time_budget_s=30.0))
    result = pipeline.process_detections(_mixed(frame.pixels))
    assert not result.accepted and 'ambiguous' in result.rejected_reason
    assert result.association.status == 'ambiguous'
    assert np.all(result.association.landmark_ids == -1)


def test_pipeline_without_image_size_or_anonymous_landmarks_says_why():
    the_map, positions = _room()
    frame = anonymous_frame(np.random.default_rng(11), positions)
    result = LocalizerPipeline(the_map).process_detections(_mixed(frame.pixels))
    assert not result.accepted and 'image_width' in result.rejected_reason
    plain = LandmarkMap(the_map.ids, the_map.positions)
    result = LocalizerPipeline(plain).process_detections(_mixed(frame.pixels))
    assert not result.accepted and result.association.status == 'no_anonymous_landmarks'
    assert result.detections == len(frame.pixels)


# -- index file, builder, stale index, decoder -----------------------------------------

def test_index_file_round_trip_and_stale_index_refused(tmp_path: Path):
    the_map, positions = _room(m=60)
    map_file = tmp_path / 'room.yaml'
    write_params_file(str(map_file), the_map)
    assert load_params_file(str(map_file))['landmarks.all_anonymous'] is True
    assert index_main([str(map_file)]) == 0
    index_file = default_index_path(str(map_file))
    assert index_file == tmp_path / 'room.index.npz' and index_file.is_file()
    loaded = load_index(str(index_file))
    fresh = build_index(the_map.ids, the_map.positions)
    assert loaded.map_digest == fresh.map_digest
    assert np.array_equal(loaded.groups, fresh.groups)
    assert np.array_equal(loaded.group_features, fresh.group_features)
    assert set(loaded.trees) == set(fresh.trees)
    params = localizer_parameters(load_params_file(str(map_file)))
    assert load_anonymous_index(params, the_map, str(map_file)) is not None
    # The map changes (one landmark moved 1 mm): the old index is refused, naming the file.
    moved = positions.copy()
    moved[5, 2] += 1e-3
    changed = LandmarkMap(the_map.ids, moved, anonymous_ids=the_map.ids)
    with pytest.raises(StaleIndexError, match='room.index.npz.*rebuild'):
        load_anonymous_index(params, changed, str(map_file))
    with pytest.raises(StaleIndexError, match='another map'):
        LocalizerPipeline(changed, index=loaded)
    (tmp_path / 'junk.npz').write_bytes(b'not an index')
    with pytest.raises(ValueError, match='junk.npz'):
        load_index(str(tmp_path / 'junk.npz'))
    save_index(fresh, str(tmp_path / 'again.npz'))
    assert load_index(str(tmp_path / 'again.npz')).map_digest == fresh.map_digest


def test_builder_refuses_a_map_without_anonymous_landmarks(tmp_path: Path, capsys):
    map_file = tmp_path / 'plain.yaml'
    write_params_file(str(map_file), LandmarkMap(np.arange(6), np.eye(6, 3)))
    assert index_main([str(map_file)]) == 2
    assert 'no anonymous landmarks' in capsys.readouterr().err
    assert not default_index_path(str(map_file)).exists()


def test_decoder_reads_anonymous_points_only_when_the_map_has_them():
    params = localizer_parameters({'landmarks.all_anonymous': True})
    decode = detection_decoder(params)
    assert decode.__name__ == 'decode_mixed_pointcloud'
    assert detection_decoder(localizer_parameters({})).__name__ == 'decode_pointcloud'
    with pytest.raises(ParameterError, match='pointcloud2'):
        detection_decoder(localizer_parameters({'landmarks.anonymous_ids': [1],
                                                'input_type': 'apriltag'}))


def test_anonymize_misses_and_clutters_as_asked():
    scenario = build('zoom_steps', 1.0)
    frame = next(iter(scenario.frames(0)))
    ids = scenario.landmark_map.ids
    rng = np.random.default_rng(0)
    sim = anonymize(frame, rng, ids, scenario.image_size, clutter=0.5, missed=0.0)
    true = sim.truth_ids >= 0
    assert np.count_nonzero(true) == len(frame.ids)
    assert np.count_nonzero(~true) == round(0.5 * len(frame.ids))
    assert len(sim.detections.identified.ids) == 0
    by_id = dict(zip(frame.ids.tolist(), frame.pixels.tolist()))
    for pixel, truth in zip(sim.detections.anonymous_pixels[true], sim.truth_ids[true]):
        assert np.allclose(pixel, by_id[int(truth)])
    half = anonymize(frame, rng, ids[::2], scenario.image_size, clutter=0.0, missed=0.0)
    assert np.all(np.isin(half.detections.identified.ids, ids[1::2]))
    with pytest.raises(ValueError, match='missed'):
        anonymize(frame, rng, ids, scenario.image_size, missed=1.0)
    assert isinstance(Association(np.zeros(0, np.int64)).describe(), str)


def test_replay_of_an_anonymous_bag_writes_the_association(tmp_path: Path):
    bag = tmp_path / 'anon'
    simulate(str(bag), build('zoom_steps', 1.0), seed=1, anonymous=True)
    params_file = tmp_path / 'params.yaml'
    params_file.write_text('/**:\n  ros__parameters:\n    anonymous_time_budget_s: 0.5\n')
    out = tmp_path / 'out'
    report = replay(ReplayOptions(bag=str(bag), map_file=str(bag / 'map.yaml'),
                                  params_file=str(params_file), out=str(out)))
    assert report.anonymous_detections > 0
    with AnyReader([out]) as reader:
        messages = [reader.deserialize(raw, c.msgtype) for c in reader.connections
                    if c.topic == '/association'
                    for c, _, raw in reader.messages(connections=[c])]
    assert len(messages) == report.frames == 30
    total = associated = 0
    for msg in messages:
        (status,) = msg.status
        values = {kv.key: kv.value for kv in status.values}
        ids = [int(v) for v in values['landmark_ids'].split()]
        assert len(ids) == int(values['anonymous_detections'])
        assert int(values['associated']) == sum(i >= 0 for i in ids)
        total += len(ids)
        associated += int(values['associated'])
    assert total == report.anonymous_detections and associated == report.associated


def test_frame_mode_associates_from_the_last_pose():
    scenario = build('smooth_zoom', 3.0)
    base = scenario.landmark_map
    rng = np.random.default_rng(3)
    the_map = LandmarkMap(base.ids, base.positions,
                          anonymous_ids=base.ids[rng.random(len(base.ids)) < 0.5])
    pipeline = LocalizerPipeline(the_map, PipelineConfig(image_size=scenario.image_size,
                                                         mode='frame', distortion='none'))
    right = wrong = true_total = 0
    for frame in scenario.frames(3):
        sim = anonymize(frame, rng, the_map.anonymous_ids, scenario.image_size,
                        sigma_px=scenario.sigma_px)
        ids = pipeline.process_detections(sim.detections).association.landmark_ids
        matched = ids >= 0
        right += int(np.count_nonzero(ids[matched] == sim.truth_ids[matched]))
        wrong += int(np.count_nonzero(ids[matched] != sim.truth_ids[matched]))
        true_total += int(np.count_nonzero(sim.truth_ids >= 0))
    assert wrong <= 0.01 * (right + wrong) and right >= 0.7 * true_total


def test_frame_mode_frames_stand_alone_and_a_given_pose_is_verified():
    the_map, positions = _room()
    frame = anonymous_frame(np.random.default_rng(11), positions, sigma_px=0.5)
    config = PipelineConfig(image_size=frame.image_size, mode='frame',
                            anonymous_time_budget_s=30.0)
    pipeline = LocalizerPipeline(the_map, config)
    truth = np.where(frame.truth_index >= 0, the_map.ids[np.maximum(frame.truth_index, 0)],
                     -1)
    first = pipeline.process_detections(_mixed(frame.pixels))
    assert first.accepted and first.association.method == 'index'
    # The next frame does not take its association from the last pose: it asks the index.
    second = pipeline.process_detections(_mixed(frame.pixels, STAMP + 10**8))
    assert second.accepted and second.association.method == 'index'
    # A pose given from outside (initialpose), 6 cm off, proposes the association and the
    # cold start's tests verify it (no search of the index).
    camera = frame.camera
    seeded = LocalizerPipeline(the_map, config)
    seeded.seed(Candidate(camera.rotation,
                          -camera.rotation @ (camera.camera_position + [0.05, -0.03, 0.0]),
                          camera.intrinsics), STAMP)
    result = seeded.process_detections(_mixed(frame.pixels))
    assert result.accepted, result.rejected_reason
    association = result.association
    assert association.method == 'prediction' and association.status == 'associated'
    matched = association.landmark_ids >= 0
    assert np.count_nonzero(matched) >= 9
    assert np.array_equal(association.landmark_ids[matched], truth[matched])
    # A given pose on the far side of the room explains nothing: nothing is guessed from it
    # (the index, given almost no time here, answers or nothing does).
    wrong = LocalizerPipeline(the_map, replace(config, anonymous_time_budget_s=0.01))
    wrong.seed(Candidate(camera.rotation,
                         -camera.rotation @ (camera.camera_position + [2.5, 0.0, 0.0]),
                         camera.intrinsics), STAMP)
    result = wrong.process_detections(_mixed(frame.pixels))
    ids = result.association.landmark_ids
    assert np.array_equal(ids[ids >= 0], truth[ids >= 0])
    assert not result.accepted or np.linalg.norm(result.estimate.camera_position
                                                 - camera.camera_position) < 0.05
