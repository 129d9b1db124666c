"""The simulator writes rosbag2 MCAP bags with detections, ground truth and the map."""

from dataclasses import replace

from mcap.reader import make_reader
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from uncal_localizer.bags import BagReader
from uncal_localizer.detections.anonymous import decode_mixed_pointcloud
from uncal_localizer.detections.pointcloud import decode_pointcloud
from uncal_localizer.maps.landmark_map import LandmarkMap, load_params_file
from uncal_localizer.simulation.scenarios import build, SCENARIOS
from uncal_localizer.tools import simulate


def test_cli_writes_bag_and_map(tmp_path, capsys):
    out = tmp_path / 'sim'
    code = simulate.main([str(out), '--scenario', 'dropouts', '--seed', '3',
                          '--duration', '10', '--rate', '10'])
    assert code == 0
    assert 'wrote' in capsys.readouterr().out
    params = load_params_file(str(out / 'map.yaml'), 'localizer')
    assert (params['image_width'], params['image_height']) == (640, 480)
    landmark_map = LandmarkMap.from_params_file(str(out / 'map.yaml'))
    scenario = replace(build('dropouts', 10.0), rate_hz=10.0)
    assert np.array_equal(landmark_map.ids, scenario.landmark_map.ids)

    with BagReader(str(out)) as reader:
        assert reader.topics[simulate.DETECTIONS_TOPIC].message_count == 100
        assert reader.topics[simulate.GROUND_TRUTH_TOPIC].message_count == 100
        detections, truths = [], []
        for message in reader.messages():
            (detections if message.topic == simulate.DETECTIONS_TOPIC else truths).append(
                message)
    frames = [decode_pointcloud(m.msg) for m in detections]
    assert [f.stamp_ns for f in frames] == [m.log_time_ns for m in detections]
    counts = np.array([len(f.ids) for f in frames])
    assert np.any(counts == 0), 'the outage and dropped frames are kept, empty'
    assert np.median(counts) >= 10
    assert all(np.isin(f.ids, landmark_map.ids).all() for f in frames)

    expected = list(scenario.frames(3))
    for message, frame in zip(truths, expected):
        pose = message.msg.pose
        assert message.msg.header.frame_id == 'map'
        assert message.log_time_ns == frame.stamp_ns
        position = [pose.position.x, pose.position.y, pose.position.z]
        assert np.allclose(position, frame.truth.camera_position, atol=1e-12)
        q = pose.orientation
        rotation = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        assert np.allclose(rotation, frame.truth.rotation.T, atol=1e-9)
    for frame, sim in zip(frames, expected):
        assert np.array_equal(frame.ids, sim.ids) and np.array_equal(frame.pixels, sim.pixels)

    with open(out / f'{out.name}.mcap', 'rb') as stream:
        mcap = make_reader(stream)
        assert mcap.get_header().profile == 'ros2'
        assert {s.encoding for s in mcap.get_summary().schemas.values()} == {'ros2msg'}


@pytest.mark.parametrize('name', sorted(SCENARIOS))
def test_every_scenario_simulates(tmp_path, name):
    scenario = build(name, 0.5)
    summary = simulate.simulate(str(tmp_path / name), scenario, seed=0)
    assert summary.frames == int(round(0.5 * scenario.rate_hz))
    with BagReader(str(tmp_path / name)) as reader:
        assert reader.topics[simulate.DETECTIONS_TOPIC].message_count == summary.frames


def test_existing_output_is_refused(tmp_path, capsys):
    out = tmp_path / 'sim'
    out.mkdir()
    assert simulate.main([str(out), '--duration', '0.2']) == 2
    assert 'exists' in capsys.readouterr().err
    assert simulate.main([str(out), '--duration', '0.2', '--overwrite']) == 0
    assert simulate.main([str(tmp_path / 'x'), '--duration', '0.2', '--rate', '0']) == 2


def test_a_share_of_anonymous_landmarks_and_the_association_truth(tmp_path, capsys):
    out = tmp_path / 'mixed'
    code = simulate.main([str(out), '--scenario', 'zoom_steps', '--duration', '1',
                          '--rate', '10', '--seed', '2', '--anonymous-share', '0.5'])
    assert code == 0
    landmark_map = LandmarkMap.from_params_file(str(out / 'map.yaml'))
    anonymous = landmark_map.anonymous_ids
    assert 0 < len(anonymous) and abs(len(anonymous) - 0.5 * len(landmark_map.ids)) <= 1
    with BagReader(str(out)) as reader:
        assert reader.topics[simulate.ASSOCIATION_TRUTH_TOPIC].message_count == 10
        clouds, truths = {}, {}
        for message in reader.messages():
            if message.topic == simulate.DETECTIONS_TOPIC:
                clouds[message.log_time_ns] = decode_mixed_pointcloud(message.msg)
            elif message.topic == simulate.ASSOCIATION_TRUTH_TOPIC:
                values = {kv.key: kv.value for kv in message.msg.status[0].values}
                truths[message.log_time_ns] = [int(v) for v in values['landmark_ids'].split()]
    assert sorted(clouds) == sorted(truths)
    for stamp, mixed in clouds.items():
        true_ids = np.array(truths[stamp])
        assert len(true_ids) == len(mixed.anonymous_pixels)
        assert np.isin(true_ids[true_ids >= 0], anonymous).all()
        assert not np.isin(mixed.identified.ids, anonymous).any()
        assert len(mixed.identified.ids) > 0
    assert any((np.array(t) < 0).any() for t in truths.values()), 'clutter is in the bag'
    assert simulate.main([str(tmp_path / 'bad'), '--anonymous-share', '1.5']) == 2
    assert 'anonymous_share must be in (0, 1]' in capsys.readouterr().err
