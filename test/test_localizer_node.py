"""The real localizer executable over real DDS: detections in, gated pose out."""

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
import numpy as np
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from std_srvs.srv import Trigger
from uncal_localizer.core.synthetic import random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file

SIGMA_PX = 0.5


@pytest.fixture(scope='module')
def scene():
    return random_scene(np.random.default_rng(7), 30)


@pytest.fixture(scope='module')
def localizer(tmp_path_factory, scene):
    """Start the localizer with a map of the scene's landmarks; stop it after the module."""
    folder = tmp_path_factory.mktemp('localizer')
    ids = np.arange(100, 100 + len(scene.points_world))
    params = folder / 'map.yaml'
    write_params_file(str(params), LandmarkMap.from_parameters(
        ids.tolist(), scene.points_world.reshape(-1).tolist()),
        extra={'image_width': 640, 'image_height': 480})
    process = NodeProcess('localizer', ['--params-file', str(params)], folder / 'log.txt')
    yield process, ids
    assert process.alive(), 'the localizer died:\n' + process.log()
    assert process.stop() == 0, process.log()


@pytest.fixture()
def probe():
    probe = Probe()
    yield probe
    probe.close()


def _cloud(ids, pixels, stamp_ns):
    frame = DetectionFrame(stamp_ns=stamp_ns, frame_id='camera_optical', ids=ids,
                           pixels=pixels)
    return encode_pointcloud(frame, PointCloud2, PointField)


def _publish_until(probe, publisher, make_msg, condition, timeout=20.0):
    """Publish a fresh message every few spins until condition holds."""
    counter = {'n': 0}

    def publish():
        counter['n'] += 1
        if counter['n'] % 4 == 1:
            publisher.publish(make_msg())
    return probe.wait_for(condition, timeout, while_waiting=publish)


def _diagnostic(array: DiagnosticArray, key: str) -> str:
    return {kv.key: kv.value for kv in array.status[0].values}.get(key, '')


def _camera_pose(msg) -> tuple:
    p, q = msg.position, msg.orientation
    rotation = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    return np.array([p.x, p.y, p.z]), rotation


def test_publishes_accurate_pose_covariance_and_camera_info(localizer, probe, scene):
    process, ids = localizer
    rng = np.random.default_rng(3)
    poses = probe.collect(PoseStamped, 'pose')
    covs = probe.collect(PoseWithCovarianceStamped, 'pose_with_covariance')
    infos = probe.collect(CameraInfo, 'camera_info')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    publisher = probe.node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    stamp = {'ns': 1_000_000_000}

    def make():
        stamp['ns'] += 33_000_000
        return _cloud(ids, scene.noisy_pixels(rng, SIGMA_PX), stamp['ns'])
    got_all = _publish_until(probe, publisher, make,
                             lambda: len(poses) >= 3 and covs and infos and diags)
    assert got_all, 'no pose/camera_info/diagnostics received:\n' + process.log()

    position, rotation = _camera_pose(poses[-1].pose)
    assert poses[-1].header.frame_id == 'map'
    assert np.linalg.norm(position - scene.truth.camera_position) < 0.1
    angle = Rotation.from_matrix(rotation @ scene.truth.rotation).magnitude()
    assert angle < np.radians(1.0)

    covariance = np.array(covs[-1].pose.covariance).reshape(6, 6)
    assert np.allclose(covariance, covariance.T)
    assert np.all(np.linalg.eigvalsh(covariance) > 0), 'covariance must be positive definite'
    assert np.all(np.sqrt(np.diag(covariance)[:3]) < 0.2)

    k = np.array(infos[-1].k).reshape(3, 3)
    truth = scene.truth.intrinsics
    assert abs(k[0, 0] - truth.fx) / truth.fx < 0.05
    assert abs(k[1, 1] - truth.fy) / truth.fy < 0.05
    assert (infos[-1].width, infos[-1].height) == (640, 480)

    assert probe.wait_for(lambda: any(_diagnostic(d, 'state') == 'tracking' for d in diags),
                          5.0)
    inflations = [float(_diagnostic(d, 'covariance_inflation')) for d in diags
                  if _diagnostic(d, 'covariance_inflation')]
    assert inflations and all(value >= 1.0 for value in inflations)


def test_survives_bad_input_and_still_answers(localizer, probe, scene):
    process, ids = localizer
    rng = np.random.default_rng(4)
    poses = probe.collect(PoseStamped, 'pose')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    publisher = probe.node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    garbage = PointCloud2(width=3, height=1, point_step=8, row_step=24, data=bytes(11),
                          fields=[PointField(name='x', offset=0, datatype=7, count=1)])
    nan_pixels = scene.pixels.copy()
    nan_pixels[:, 0] = np.nan
    assert probe.wait_for(lambda: publisher.get_subscription_count() > 0, 10.0)
    bad_inputs = [garbage, PointCloud2(),
                  _cloud(ids + 10_000, scene.pixels, 5_000_000_000),
                  _cloud(ids[:3], scene.pixels[:3], 5_000_000_000)]
    nan_cloud = _cloud(ids, scene.pixels, 5_000_000_000)
    raw = bytearray(nan_cloud.data)
    for i in range(len(ids)):  # overwrite u of every point with NaN (float64 at offset 8)
        raw[i * nan_cloud.point_step + 8:i * nan_cloud.point_step + 16] = \
            np.float64(np.nan).tobytes()
    nan_cloud.data = bytes(raw)
    sent = {'at': -1.0}

    def send_bad_inputs():
        # Best-effort QoS: a message sent before the node's side of the match is complete
        # is lost (under load the node counted none), so they are sent again each 0.5 s.
        if time.monotonic() - sent['at'] >= 0.5:
            sent['at'] = time.monotonic()
            for msg in bad_inputs + [nan_cloud]:
                publisher.publish(msg)

    assert probe.wait_for(lambda: any(int(_diagnostic(d, 'malformed_messages') or 0) >= 1
                                      for d in diags), 10.0, send_bad_inputs), process.log()
    assert process.alive(), process.log()

    stamp = {'ns': 6_000_000_000}

    def make():
        stamp['ns'] += 33_000_000
        return _cloud(ids, scene.noisy_pixels(rng, SIGMA_PX), stamp['ns'])
    assert _publish_until(probe, publisher, make, lambda: len(poses) >= 1), process.log()
    position, _ = _camera_pose(poses[-1].pose)
    assert np.linalg.norm(position - scene.truth.camera_position) < 0.1


def test_reset_service(localizer, probe):
    client = probe.node.create_client(Trigger, '/localizer/reset')
    assert probe.wait_for(lambda: client.service_is_ready(), 10.0)
    future = client.call_async(Trigger.Request())
    assert probe.wait_for(future.done, 10.0)
    assert future.result().success


def test_bad_map_fails_configure_with_message_and_the_node_stays_up(tmp_path, probe):
    params = tmp_path / 'bad.yaml'
    params.write_text('/**:\n  ros__parameters:\n    landmarks:\n      ids: [1, 2, 2]\n'
                      '      positions: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n')
    process = NodeProcess('localizer', ['--params-file', str(params)], tmp_path / 'log.txt')
    assert probe.wait_for(lambda: 'configure failed' in process.log(), 30.0), process.log()
    assert 'id 2' in process.log() and process.alive(), process.log()
    assert process.stop() == 0, process.log()
