"""Live localizer: mount transform, initialpose seeding, and the lost state on silence."""

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
import numpy as np
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2, PointField

from uncal_localizer.core.synthetic import random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file

# Camera optical frame in base_link: 0.2 m forward, 0.5 m up, looking forward (x_base).
CAMERA_IN_BASE = [0.2, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5]


def _matrix(values):
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_quat(values[3:]).as_matrix()
    transform[:3, 3] = values[:3]
    return transform


def _pose_matrix(pose):
    p, q = pose.position, pose.orientation
    return _matrix([p.x, p.y, p.z, q.x, q.y, q.z, q.w])


@pytest.fixture(scope='module')
def scene():
    return random_scene(np.random.default_rng(11), 30)


@pytest.fixture(scope='module')
def setup(tmp_path_factory, scene):
    folder = tmp_path_factory.mktemp('localizer_state')
    ids = np.arange(1, 31)
    params = folder / 'map.yaml'
    write_params_file(str(params), LandmarkMap.from_parameters(
        ids.tolist(), scene.points_world.reshape(-1).tolist()),
        extra={'camera_to_base': CAMERA_IN_BASE, 'lost_after_s': 0.5})
    process = NodeProcess('localizer', ['--params-file', str(params)], folder / 'log.txt')
    probe = Probe('state_probe')
    yield process, probe, ids
    probe.close()
    assert process.alive(), process.log()
    assert process.stop() == 0, process.log()


def _diag_state(array):
    return {kv.key: kv.value for kv in array.status[0].values}.get('state')


def test_base_pose_follows_the_mount(setup, scene):
    process, probe, ids = setup
    rng = np.random.default_rng(1)
    camera = probe.collect(PoseStamped, 'pose')
    base = probe.collect(PoseStamped, 'base_pose')
    publisher = probe.node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    stamp = [10**9]

    def publish():
        stamp[0] += 10**8
        frame = DetectionFrame(stamp_ns=stamp[0], frame_id='cam', ids=ids,
                               pixels=scene.noisy_pixels(rng, 0.3))
        publisher.publish(encode_pointcloud(frame, PointCloud2, PointField))
    assert probe.wait_for(lambda: camera and base and any(
        b.header.stamp == camera[-1].header.stamp for b in base), 20.0,
        while_waiting=publish), process.log()
    cam_msg = camera[-1]
    base_msg = next(b for b in base if b.header.stamp == cam_msg.header.stamp)
    expected = _pose_matrix(cam_msg.pose) @ np.linalg.inv(_matrix(CAMERA_IN_BASE))
    assert np.allclose(_pose_matrix(base_msg.pose), expected, atol=1e-9)
    assert base_msg.header.frame_id == 'map'


def test_silence_means_lost_and_no_stale_pose(setup):
    process, probe, _ = setup
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    assert probe.wait_for(lambda: diags and _diag_state(diags[-1]) == 'lost', 10.0), \
        process.log()
    # Once lost, two more diagnostics periods pass without any pose being republished.
    poses = probe.collect(PoseStamped, 'pose')
    seen = len(diags)
    assert probe.wait_for(lambda: len(diags) >= seen + 2, 10.0)
    assert poses == [], 'a pose was republished without new detections'
    assert _diag_state(diags[-1]) == 'lost'


def test_initialpose_seeds_a_warm_start(setup, scene):
    process, probe, ids = setup
    poses = probe.collect(PoseStamped, 'pose')
    seed = probe.node.create_publisher(PoseWithCovarianceStamped, 'initialpose', 10)
    publisher = probe.node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    map_from_camera = np.eye(4)
    map_from_camera[:3, :3] = scene.truth.rotation.T
    map_from_camera[:3, 3] = scene.truth.camera_position
    map_from_base = map_from_camera @ np.linalg.inv(_matrix(CAMERA_IN_BASE))
    initial = PoseWithCovarianceStamped()
    initial.header.frame_id = 'map'
    initial.pose.pose.position.x, initial.pose.pose.position.y, \
        initial.pose.pose.position.z = (float(v) for v in map_from_base[:3, 3])
    q = Rotation.from_matrix(map_from_base[:3, :3]).as_quat()
    o = initial.pose.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    assert probe.wait_for(lambda: seed.get_subscription_count() > 0, 10.0)
    seed.publish(initial)
    assert probe.wait_for(lambda: '[localizer]: seeded from initialpose' in process.log(), 10.0)
    stamp = [50 * 10**9]

    def publish():
        stamp[0] += 10**8
        frame = DetectionFrame(stamp_ns=stamp[0], frame_id='cam', ids=ids, pixels=scene.pixels)
        publisher.publish(encode_pointcloud(frame, PointCloud2, PointField))
    assert probe.wait_for(lambda: len(poses) > 0, 20.0, while_waiting=publish), process.log()
    assert np.allclose(_pose_matrix(poses[-1].pose), map_from_camera, atol=1e-6)


@pytest.mark.parametrize('name, value, accepted, reason', [
    ('max_rms_px', 3.0, True, ''),
    ('max_rms_px', -1.0, False, ''),
    ('min_inliers', 2, False, ''),
    ('model', 'focal', False, 'read-only'),
    ('max_position_std_m', 'big', False, ''),
])
def test_runtime_parameter_updates_are_validated(setup, name, value, accepted, reason):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    process, probe, _ = setup
    client = probe.node.create_client(SetParameters, '/localizer/set_parameters')
    assert probe.wait_for(client.service_is_ready, 10.0)
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    future = client.call_async(request)
    assert probe.wait_for(future.done, 10.0)
    result = future.result().results[0]
    assert result.successful == accepted, result.reason
    if not accepted:
        assert result.reason, 'a rejected update must say why'
        assert reason in result.reason
    assert process.alive(), process.log()
