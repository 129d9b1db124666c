"""The localizer executable with anonymous landmarks: association topic, stale index."""

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from sensor_msgs.msg import PointCloud2, PointField
from uncal_localizer.core.synthetic import random_scene
from uncal_localizer.detections.anonymous import encode_mixed_pointcloud, MixedDetections
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.maps.anonymous_index import main as index_main
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file

SIGMA_PX = 0.5


def test_node_associates_anonymous_points_and_publishes_the_association(tmp_path):
    scene = random_scene(np.random.default_rng(7), 30)
    ids = np.arange(100, 130)
    anonymous = ids[::2]
    params = tmp_path / 'map.yaml'
    write_params_file(str(params), LandmarkMap(ids, scene.points_world,
                                               anonymous_ids=anonymous),
                      extra={'image_width': 640, 'image_height': 480})
    process = NodeProcess('localizer', ['--params-file', str(params)], tmp_path / 'log.txt')
    probe = Probe()
    try:
        poses = probe.collect(PoseStamped, 'pose')
        associations = probe.collect(DiagnosticArray, 'association')
        publisher = probe.node.create_publisher(PointCloud2, 'detections',
                                                qos_profile_sensor_data)
        rng = np.random.default_rng(3)
        named = ~np.isin(ids, anonymous)
        order = rng.permutation(len(anonymous))  # the anonymous points' message order
        state = {'ns': 1_000_000_000, 'n': 0}

        def publish():
            state['n'] += 1
            if state['n'] % 4 != 1:
                return
            state['ns'] += 33_000_000
            pixels = scene.noisy_pixels(rng, SIGMA_PX)
            identified = DetectionFrame(state['ns'], 'camera_optical', ids[named],
                                        pixels[named])
            mixed = MixedDetections(identified, pixels[~named][order], None)
            publisher.publish(encode_mixed_pointcloud(mixed, PointCloud2, PointField))

        def predicted():
            for array in associations:
                values = {kv.key: kv.value for kv in array.status[0].values}
                if values['method'] == 'prediction' and int(values['associated']) >= 10:
                    return values
            return None

        assert probe.wait_for(lambda: len(poses) >= 3 and predicted() is not None, 30.0,
                              while_waiting=publish), process.log()
        values = predicted()
        got = [int(v) for v in values['landmark_ids'].split()]
        truth = anonymous[order].tolist()
        assert len(got) == len(truth)
        assert all(g == t for g, t in zip(got, truth) if g >= 0)
        assert associations[-1].header.frame_id == 'map'
        assert process.alive(), process.log()
    finally:
        probe.close()
        assert process.stop() == 0, process.log()


def test_stale_index_fails_configure_and_leaves_the_node_alive(tmp_path):
    """A managed node (issue 18): the stale index fails configure with its message."""
    scene = random_scene(np.random.default_rng(7), 30)
    ids = np.arange(100, 130)
    params = tmp_path / 'map.yaml'
    write_params_file(str(params), LandmarkMap(ids, scene.points_world, anonymous_ids=ids))
    assert index_main([str(params), '--out', str(tmp_path / 'old.index.npz')]) == 0
    moved = scene.points_world.copy()
    moved[0, 0] += 0.01
    write_params_file(str(params), LandmarkMap(ids, moved, anonymous_ids=ids),
                      extra={'anonymous_index': str(tmp_path / 'old.index.npz')})
    process = NodeProcess('localizer', ['--params-file', str(params)], tmp_path / 'log.txt')
    probe = Probe()
    try:
        assert probe.wait_for(lambda: 'configure failed' in process.log(), 30.0), \
            process.log()
        log = process.log()
        assert 'old.index.npz' in log and 'rebuild' in log, log
        assert process.alive(), log
    finally:
        probe.close()
        assert process.stop() == 0, process.log()
