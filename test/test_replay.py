"""
Offline replay of committed simulator bags: accuracy, availability, output bag, CLI.

The bags in test/data were written by the simulator (10 Hz, seed 1), e.g.
``python -m uncal_localizer.tools.simulate test/data/smooth_zoom --scenario smooth_zoom
--duration 8 --rate 10 --seed 1`` (dropouts: --duration 10). The thresholds below are
the errors measured on them with roughly a factor of two of margin.
"""

from pathlib import Path
import subprocess
import sys

from mcap.reader import make_reader
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from uncal_localizer.bags import BagReader, BagWriter
from uncal_localizer.detections.msg_definitions import register_detection_types
from uncal_localizer.detections.pointcloud import decode_pointcloud
from uncal_localizer.tools import replay

DATA = Path(__file__).resolve().parent / 'data'
TRUTH = '/ground_truth/pose'

# bag: (availability >=, position median, p95 [m] <, rotation median, p95 [deg] <)
LIMITS = {
    'smooth_zoom': (0.95, 0.04, 0.15, 0.45, 1.0),
    'dropouts': (0.75, 0.045, 0.13, 0.4, 1.2),
    'ceiling': (0.93, 0.02, 0.05, 0.3, 0.6),
    'ground_robot': (0.8, 0.04, 0.25, 0.5, 1.3),
}


def _options(name: str, **kwargs) -> replay.ReplayOptions:
    bag = DATA / name
    return replay.ReplayOptions(bag=str(bag), map_file=str(bag / 'map.yaml'), **kwargs)


@pytest.mark.parametrize('name', sorted(LIMITS))
def test_regression_bag_accuracy_and_availability(name):
    availability, pos_median, pos_p95, rot_median, rot_p95 = LIMITS[name]
    report = replay.replay(_options(name, ground_truth_topic=TRUTH))
    print(name, replay.format_report(report))
    assert report.frames == report.truth_frames > 0
    assert report.availability >= availability
    assert len(report.errors) == report.published
    assert report.position_error_m.median < pos_median
    assert report.position_error_m.p95 < pos_p95
    assert report.rotation_error_deg.median < rot_median
    assert report.rotation_error_deg.p95 < rot_p95


def test_dropout_frames_are_refused_not_invented():
    report = replay.replay(_options('dropouts', ground_truth_topic=TRUTH))
    with BagReader(str(DATA / 'dropouts')) as reader:
        empty = {decode_pointcloud(m.msg).stamp_ns for m in reader.messages(['/detections'])
                 if decode_pointcloud(m.msg).ids.size == 0}
    assert empty, 'the dropouts bag has frames without detections'
    assert not empty & {pose.stamp_ns for pose in report.poses}
    assert report.published >= 0.97 * (report.frames - len(empty))


def test_output_bag_holds_node_topics_and_reads_back_with_rosbags_and_mcap(tmp_path):
    out = tmp_path / 'poses'
    report = replay.replay(_options('smooth_zoom', out=str(out)))
    with BagReader(str(DATA / 'smooth_zoom')) as reader:
        detection_stamps = [decode_pointcloud(m.msg).stamp_ns
                            for m in reader.messages(['/detections'])]
    with AnyReader([out]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {'/pose': 'geometry_msgs/msg/PoseStamped',
                          '/pose_with_covariance':
                              'geometry_msgs/msg/PoseWithCovarianceStamped',
                          '/camera_info': 'sensor_msgs/msg/CameraInfo'}
        by_topic = {name: [] for name in topics}
        for connection, _, raw in reader.messages():
            by_topic[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    assert all(len(msgs) == report.published for msgs in by_topic.values())
    for pose, stamped, covariance, info in zip(report.poses, by_topic['/pose'],
                                               by_topic['/pose_with_covariance'],
                                               by_topic['/camera_info']):
        for msg in (stamped, covariance, info):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert stamp == pose.stamp_ns and msg.header.frame_id == 'map'
        assert stamp in detection_stamps
        p = stamped.pose.position
        assert np.allclose([p.x, p.y, p.z], pose.position)
        cov = np.asarray(covariance.pose.covariance).reshape(6, 6)
        assert np.allclose(cov, cov.T) and np.all(np.diag(cov) > 0)
        assert info.k[0] == pytest.approx(pose.fx) and (info.width, info.height) == (640, 480)
    with open(out / 'poses.mcap', 'rb') as stream:
        mcap = make_reader(stream)
        assert mcap.get_header().profile == 'ros2'
        summary = mcap.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert sum(1 for _ in mcap.iter_messages()) == 3 * report.published


def test_replay_is_deterministic():
    first = replay.replay(_options('ground_robot'))
    second = replay.replay(_options('ground_robot'))
    assert [p.stamp_ns for p in first.poses] == [p.stamp_ns for p in second.poses]
    for a, b in zip(first.poses, second.poses):
        assert np.array_equal(a.position, b.position)
        assert np.array_equal(a.quaternion, b.quaternion)


def test_detection2d_bag_gives_the_same_poses_as_pointcloud(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    register_detection_types(store)
    types = store.types
    bag = tmp_path / 'vision'
    with BagReader(str(DATA / 'smooth_zoom')) as reader, BagWriter(str(bag), store) as writer:
        for message in reader.messages(['/detections']):
            frame = decode_pointcloud(message.msg)
            detections = []
            for landmark_id, (u, v) in zip(frame.ids, frame.pixels):
                hypothesis = types['vision_msgs/msg/ObjectHypothesisWithPose'](
                    hypothesis=types['vision_msgs/msg/ObjectHypothesis'](
                        class_id=str(landmark_id), score=1.0),
                    pose=types['geometry_msgs/msg/PoseWithCovariance'](
                        pose=types['geometry_msgs/msg/Pose'](
                            position=types['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
                            orientation=types['geometry_msgs/msg/Quaternion'](
                                x=0.0, y=0.0, z=0.0, w=1.0)),
                        covariance=np.zeros(36)))
                box = types['vision_msgs/msg/BoundingBox2D'](
                    center=types['vision_msgs/msg/Pose2D'](
                        position=types['vision_msgs/msg/Point2D'](x=float(u), y=float(v)),
                        theta=0.0), size_x=4.0, size_y=4.0)
                detections.append(types['vision_msgs/msg/Detection2D'](
                    header=message.msg.header, results=[hypothesis], bbox=box, id=''))
            writer.write('/objects', message.log_time_ns, types[
                'vision_msgs/msg/Detection2DArray'](header=message.msg.header,
                                                    detections=detections))
    cloud = replay.replay(_options('smooth_zoom'))
    vision = replay.replay(replay.ReplayOptions(
        bag=str(bag), map_file=str(DATA / 'smooth_zoom' / 'map.yaml'),
        detections_topic='/objects'))
    assert vision.published == cloud.published > 0
    for a, b in zip(cloud.poses, vision.poses):
        assert a.stamp_ns == b.stamp_ns
        assert np.allclose(a.position, b.position, atol=1e-9)


def test_cli_prints_metrics_and_plots(tmp_path, capsys):
    plot = tmp_path / 'replay.png'
    bag = DATA / 'ceiling'
    code = replay.main([str(bag), '--map', str(bag / 'map.yaml'), '--out',
                        str(tmp_path / 'out'), '--ground-truth', TRUTH, '--plot', str(plot),
                        '--params', str(bag / 'map.yaml')])
    out = capsys.readouterr().out
    assert code == 0, out
    assert 'availability' in out and 'position error [m]: median' in out and 'p95' in out
    assert 'RMS' in out and 'rotation error [deg]' in out
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b'\x89PNG'
    assert replay.main([str(bag), '--map', str(bag / 'map.yaml'), '--out',
                        str(tmp_path / 'out')]) == 2
    assert 'exists' in capsys.readouterr().err


def test_params_file_changes_the_gates(tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text('localizer:\n  ros__parameters:\n    max_rms_px: 0.05\n')
    strict = replay.replay(_options('smooth_zoom', params_file=str(params)))
    assert strict.availability < 0.2
    params.write_text('other_node:\n  ros__parameters:\n    max_rms_px: 0.05\n')
    with pytest.raises(replay.ReplayInputError, match='no ros__parameters for node'):
        replay.replay(_options('smooth_zoom', params_file=str(params)))


@pytest.mark.parametrize('arguments, message', [
    (['MISSING', '--map', 'MAP'], 'does not exist'),
    (['BAG', '--map', 'BADMAP'], 'id 2'),
    (['BAG', '--map', 'MAP', '--detections-topic', '/nope'],
     'topic /nope is not in'),
    (['BAG', '--map', 'MAP', '--ground-truth', '/nope'], '/detections (sensor_msgs/msg'),
    (['BAG', '--map', 'PARAMS_WRONG_INPUT'], "input_type is 'apriltag'"),
    (['BAG', '--map', 'PARAMS_BAD_VALUE'], 'min_inliers'),
])
def test_bad_input_exits_2_with_a_clear_message(tmp_path, capsys, arguments, message):
    bag = DATA / 'smooth_zoom'
    (tmp_path / 'bad.yaml').write_text(
        '/**:\n  ros__parameters:\n    landmarks:\n      ids: [1, 2, 2]\n'
        '      positions: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n')
    wrong_input = tmp_path / 'wrong_input.yaml'
    wrong_input.write_text((bag / 'map.yaml').read_text() + '    input_type: apriltag\n')
    bad_value = tmp_path / 'bad_value.yaml'
    bad_value.write_text((bag / 'map.yaml').read_text() + '    min_inliers: 2\n')
    names = {'BAG': str(bag), 'MAP': str(bag / 'map.yaml'), 'MISSING': str(tmp_path / 'no'),
             'BADMAP': str(tmp_path / 'bad.yaml'), 'PARAMS_WRONG_INPUT': str(wrong_input),
             'PARAMS_BAD_VALUE': str(bad_value)}
    argv = [names.get(a, a) for a in arguments]
    assert replay.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith('replay: ') and message in err, err


def test_replay_and_simulate_never_import_rclpy(tmp_path):
    bag = DATA / 'smooth_zoom'
    script = (
        'import sys\n'
        'from uncal_localizer.tools import replay, simulate\n'
        f'assert simulate.main([{str(tmp_path / "sim")!r}, "--duration", "0.3"]) == 0\n'
        f'assert replay.main([{str(bag)!r}, "--map", {str(bag / "map.yaml")!r}, "--out", '
        f'{str(tmp_path / "out")!r}, "--ground-truth", "/ground_truth/pose", "--plot", '
        f'{str(tmp_path / "p.png")!r}]) == 0\n'
        'ros = sorted(m for m in sys.modules if m.split(".")[0] in '
        '("rclpy", "rosidl_runtime_py", "sensor_msgs", "geometry_msgs", "std_msgs"))\n'
        'assert not ros, ros\n')
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
