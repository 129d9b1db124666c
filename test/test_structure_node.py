"""The structure node over real DDS: detections + camera poses in, a landmark map out."""

from dataclasses import replace
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
from typing import Dict

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import executable, NodeProcess, Probe
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import Trigger
from uncal_localizer.anonymous import StaleIndexError
from uncal_localizer.core.association.storage import default_index_path
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.localizer_config import load_anonymous_index
from uncal_localizer.mapping import MapBuilder
from uncal_localizer.maps.landmark_map import LandmarkMap
from uncal_localizer.ros.conversions import pose_message, stamp_from_ns
from uncal_localizer.simulation.scenarios import build
from visualization_msgs.msg import Marker, MarkerArray

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Bounded work per triangulation keeps the node quick on 2 shared cores.
FAST = {'triangulate_period_s': 0.5, 'max_views_per_landmark': 15, 'max_views_per_call': 30}


def start_structure(params: Dict[str, object], log_path: Path) -> NodeProcess:
    """Start the structure executable with -p NAME:=VALUE parameters."""
    args = [arg for name, value in params.items() for arg in ('-p', f'{name}:={value}')]
    return NodeProcess('structure', args, log_path)


@pytest.fixture()
def structure():
    """Start structure nodes for a test; any still running at its end is killed."""
    started = []

    def launch(params: Dict[str, object], log_path: Path) -> NodeProcess:
        started.append(start_structure(params, log_path))
        return started[-1]

    yield launch
    # A failed assertion must not leave a node behind to answer the next test's probe.
    for process in started:
        if process.alive():
            process.stop(signal.SIGKILL)


class Feeder:
    """Publish a scenario's frames: the truth camera pose, then the detections."""

    def __init__(self, probe: Probe, scenario, seed: int = 0):
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.pose_pub = probe.node.create_publisher(PoseStamped, 'camera_pose', qos)
        self.cloud_pub = probe.node.create_publisher(PointCloud2, 'detections', qos)
        self.frames = list(scenario.frames(seed))
        self.sent = 0

    def connected(self) -> bool:
        """Return whether the node subscribes to both topics."""
        return (self.pose_pub.get_subscription_count() > 0
                and self.cloud_pub.get_subscription_count() > 0)

    def done(self) -> bool:
        """Return whether every frame was published."""
        return self.sent >= len(self.frames)

    def publish_next(self) -> None:
        """Publish the next frame, if any."""
        if self.done():
            return
        frame = self.frames[self.sent]
        self.sent += 1
        pose = PoseStamped()
        pose.header.stamp = stamp_from_ns(frame.stamp_ns)
        pose.header.frame_id = 'map'
        pose.pose = pose_message(frame.truth.camera_position,
                                 Rotation.from_matrix(frame.truth.rotation.T).as_quat())
        self.pose_pub.publish(pose)
        detection = DetectionFrame(stamp_ns=frame.stamp_ns, frame_id='camera_optical',
                                   ids=frame.ids, pixels=frame.pixels)
        self.cloud_pub.publish(encode_pointcloud(detection, PointCloud2, PointField))


@pytest.fixture()
def probe():
    probe = Probe('structure_test_probe')
    yield probe
    probe.close()


def _values(array: DiagnosticArray) -> Dict[str, str]:
    return {kv.key: kv.value for kv in array.status[0].values}


def _settled(diags: list, detections: int) -> bool:
    """
    Return whether the node is idle, has the detections and solved what is ready.

    Idle: the last two diagnostics (1 Hz) count the same detections and keyframes, so
    nothing is still arriving or being triangulated when the test reads the result.
    """
    if len(diags) < 2:
        return False
    values, before = _values(diags[-1]), _values(diags[-2])
    counters = ('detections', 'keyframes', 'landmarks_determined')
    idle = all(values[key] == before[key] for key in counters)
    return (idle and int(values['detections']) >= detections
            and values['landmarks_waiting'] == '0' and values.get('pending', '0') == '0'
            and int(values['landmarks_determined']) > 0)


def _spheres(array: MarkerArray) -> Dict[int, Marker]:
    return {m.id: m for m in array.markers
            if m.action == Marker.ADD and m.type == Marker.SPHERE}


def _truth(scenario) -> Dict[int, np.ndarray]:
    return dict(zip(scenario.landmark_map.ids.tolist(), scenario.landmark_map.positions))


def _position(marker: Marker) -> np.ndarray:
    return np.array([marker.pose.position.x, marker.pose.position.y, marker.pose.position.z])


def _call(probe: Probe, client) -> Trigger.Response:
    assert probe.wait_for(client.service_is_ready, 20.0), 'service not offered'
    future = client.call_async(Trigger.Request())
    assert probe.wait_for(future.done, 30.0)
    return future.result()


def _feed_until_settled(probe, feeder, diags, process, timeout=45.0) -> None:
    """
    Publish every frame; wait until the node is idle with three quarters and has solved.

    The node's detections are best effort (sensor-data QoS): while it triangulates, a
    loaded machine drops some (72 of 80 and 33 of 40 in make test with both suites at once).
    The map-quality assertions that follow judge what it made of the rest.
    """
    assert probe.wait_for(feeder.connected, 20.0), process.log()
    wanted = len(feeder.frames) - len(feeder.frames) // 4
    ok = probe.wait_for(lambda: feeder.done() and _settled(diags, wanted),
                        timeout, while_waiting=feeder.publish_next)
    assert ok, f'not settled: {diags and _values(diags[-1])}\n{process.log()}'


def test_help_and_bad_parameters(tmp_path, probe):
    result = subprocess.run([executable('structure'), '--help'], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0 and 'camera_pose' in result.stdout
    assert 'min_baseline_deg' in result.stdout and 'save_map' in result.stdout
    # A managed node: a bad value fails configure with its message; the node stays up.
    bad = NodeProcess('structure', ['-p', 'model:=zoom'], tmp_path / 'bad.txt')
    assert probe.wait_for(lambda: 'configure failed' in bad.log(), 30.0), bad.log()
    assert "model = 'zoom' is not one of" in bad.log() and bad.alive()
    assert bad.stop() == 0, bad.log()
    # A value of the wrong type cannot even be declared: exit 2 with the message.
    wrong = subprocess.run([executable('structure'), '--ros-args', '-p', 'min_views:=many'],
                           capture_output=True, text=True, timeout=60)
    assert wrong.returncode == 2 and 'cannot start' in wrong.stderr, wrong.stderr


def test_maps_saves_survives_sigterm_and_restarts(tmp_path, probe, structure):
    scenario = replace(build('smooth_zoom', 8.0), rate_hz=10.0)
    map_file, state_file = tmp_path / 'map.yaml', tmp_path / 'state.npz'
    params = dict(FAST, map_file=map_file, state_file=state_file, autosave_period_s=0.0)
    process = structure(params, tmp_path / 'log.txt')
    markers = probe.collect(MarkerArray, 'landmarks', LATCHED)
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    feeder = Feeder(probe, scenario)
    _feed_until_settled(probe, feeder, diags, process)
    determined = int(_values(diags[-1])['landmarks_determined'])
    assert probe.wait_for(lambda: markers and len(_spheres(markers[-1])) == determined, 10.0)

    spheres = _spheres(markers[-1])
    truth = _truth(scenario)
    errors = np.array([np.linalg.norm(_position(m) - truth[i]) for i, m in spheres.items()])
    # Measured offline with these settings: 44 landmarks, median 0.038 m, max 0.14 m.
    print(f'node map: {len(spheres)} landmarks, error median {np.median(errors):.4f} m, '
          f'max {errors.max():.4f} m')
    assert len(spheres) >= 20, process.log()
    assert np.median(errors) < 0.1 and errors.max() < 0.35, errors
    labels = {m.id: m.text for m in markers[-1].markers if m.type == Marker.TEXT_VIEW_FACING}
    assert all(labels[i] == str(i) for i in spheres)
    for marker in spheres.values():
        assert marker.header.frame_id == 'map' and min(
            marker.scale.x, marker.scale.y, marker.scale.z) > 0

    response = _call(probe, probe.node.create_client(Trigger, '/structure/save_map'))
    assert response.success, response.message
    saved = LandmarkMap.from_params_file(str(map_file))
    assert sorted(saved.ids.tolist()) == sorted(spheres)
    for landmark_id, position in zip(saved.ids.tolist(), saved.positions):
        assert np.allclose(position, _position(spheres[landmark_id]), atol=1e-9)

    assert process.stop(signal.SIGTERM) == 0, process.log()
    assert 'final save' in process.log()
    final = LandmarkMap.from_params_file(str(map_file))
    state = MapBuilder()
    state.load_state(str(state_file))
    assert len(state.keyframes) > 10
    assert np.array_equal(state.to_landmark_map().ids, final.ids)
    assert len(final) >= len(saved)

    restarted = structure(params, tmp_path / 'log2.txt')
    again = probe.collect(MarkerArray, 'landmarks', LATCHED)
    try:
        assert probe.wait_for(lambda: again and len(_spheres(again[-1])) == len(final), 30.0), \
            restarted.log()
        assert sorted(_spheres(again[-1])) == sorted(final.ids.tolist())
        assert 'restored' in restarted.log()
    finally:
        assert restarted.stop(signal.SIGINT) == 0, restarted.log()


def test_kill_9_leaves_the_previous_map_or_none(tmp_path, probe, structure):
    scenario = replace(build('smooth_zoom', 8.0), rate_hz=10.0)
    map_file, state_file = tmp_path / 'map.yaml', tmp_path / 'state.npz'
    params = dict(FAST, map_file=map_file, state_file=state_file, autosave_period_s=0.1)
    process = structure(params, tmp_path / 'log.txt')
    feeder = Feeder(probe, scenario)
    inodes = set()

    def watch() -> None:
        feeder.publish_next()
        if map_file.exists():
            inodes.add(os.stat(map_file).st_ino)
    try:
        assert probe.wait_for(feeder.connected, 20.0), process.log()
        # Kill while autosaves keep replacing the file (a new inode each time).
        assert probe.wait_for(lambda: len(inodes) >= 3, 45.0, while_waiting=watch), \
            process.log()
    finally:
        process.process.kill()
        process.process.wait(30)
        process.stop()
    loaded = LandmarkMap.from_params_file(str(map_file))
    assert len(loaded) > 0
    state = MapBuilder()
    state.load_state(str(state_file))
    assert len(state.keyframes) > 0


def _median_position_error(output: str) -> float:
    match = re.search(r'position error \[m\]: median ([0-9.]+)', output)
    assert match, output
    return float(match.group(1))


def test_round_trip_bag_to_map_to_localization(tmp_path, probe, structure):
    bags = {}
    for name, seed in (('a', 0), ('b', 5)):
        bags[name] = tmp_path / f'bag_{name}'
        result = subprocess.run(
            [sys.executable, '-m', 'uncal_localizer.tools.simulate', str(bags[name]),
             '--scenario', 'smooth_zoom', '--duration', '8', '--rate', '10', '--seed',
             str(seed)], capture_output=True, text=True, timeout=60)
        assert result.returncode == 0, result.stderr
    map_file = tmp_path / 'built.yaml'
    process = structure(dict(FAST, map_file=map_file), tmp_path / 'log.txt')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    player = subprocess.Popen(
        [sys.executable, '-m', 'uncal_localizer.nodes.player', str(bags['a']), '--rate', '2',
         '--topics', '/detections', '/ground_truth/pose', '--wait-for-subscribers', '30',
         '--ros-args', '-r', '/ground_truth/pose:=/camera_pose'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert probe.wait_for(lambda: player.poll() is not None, 60.0), 'player hangs'
        assert player.returncode == 0, player.stdout.read()
        # Best effort, as the detections contract: the first messages may fall in the
        # discovery window (the player sees the subscriber before the subscriber knows the
        # player), most of all on a busy machine; 64 of the 80 frames and nothing pending.
        assert probe.wait_for(lambda: _settled(diags, 64), 120.0), \
            f'{diags and _values(diags[-1])}\n{process.log()}'
        response = _call(probe, probe.node.create_client(Trigger, '/structure/save_map'))
        assert response.success, response.message
    finally:
        if player.poll() is None:
            player.kill()
            player.wait(10)
        player.stdout.close()
        assert process.stop() == 0, process.log()
    replayed = subprocess.run(
        [sys.executable, '-m', 'uncal_localizer.tools.replay', str(bags['b']), '--map',
         str(map_file), '--ground-truth', '/ground_truth/pose'],
        capture_output=True, text=True, timeout=60)
    assert replayed.returncode == 0, replayed.stderr
    print(replayed.stdout)
    # Measured: median 0.02-0.03 m (6 s bag A -> map of ~30 landmarks -> bag B, seed 5).
    assert _median_position_error(replayed.stdout) < 0.08, replayed.stdout
    published = re.search(r'availability ([0-9.]+) %', replayed.stdout)
    assert published and float(published.group(1)) > 80.0, replayed.stdout


def test_writes_the_invariants_index_beside_the_map(tmp_path, probe, structure):
    # Mapped with ids, written for a localizer whose detections carry none (issue 19).
    scenario = replace(build('smooth_zoom', 8.0), rate_hz=10.0)
    map_file = tmp_path / 'anonymous.yaml'
    params = dict(FAST, map_file=map_file, autosave_period_s=0.0, write_anonymous_index=True)
    process = structure(params, tmp_path / 'log.txt')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    feeder = Feeder(probe, scenario)
    _feed_until_settled(probe, feeder, diags, process)
    response = _call(probe, probe.node.create_client(Trigger, '/structure/save_map'))
    assert response.success, response.message
    index_file = default_index_path(str(map_file))
    assert f'index {index_file}' in response.message
    saved = LandmarkMap.from_params_file(str(map_file))
    assert len(saved) >= 20 and np.array_equal(saved.anonymous_ids, np.sort(saved.ids))
    # The localizer's loader takes the index beside the map, checked against it.
    index = load_anonymous_index({'anonymous_index': ''}, saved, str(map_file))
    assert index is not None and sorted(index.ids.tolist()) == sorted(saved.ids.tolist())
    assert process.stop(signal.SIGTERM) == 0, process.log()
    final = LandmarkMap.from_params_file(str(map_file))
    assert load_anonymous_index({'anonymous_index': ''}, final, str(map_file)) is not None
    # Another map beside that index is refused as stale, with a clear message.
    moved = LandmarkMap(final.ids, final.positions + 0.1, anonymous_ids=final.ids)
    with pytest.raises(StaleIndexError, match='rebuild it'):
        load_anonymous_index({'anonymous_index': ''}, moved, str(map_file))


def test_without_the_parameter_no_index_is_written(tmp_path, probe, structure):
    scenario = replace(build('smooth_zoom', 4.0), rate_hz=10.0)
    map_file = tmp_path / 'plain.yaml'
    process = structure(dict(FAST, map_file=map_file, autosave_period_s=0.0),
                        tmp_path / 'log.txt')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    _feed_until_settled(probe, Feeder(probe, scenario), diags, process)
    response = _call(probe, probe.node.create_client(Trigger, '/structure/save_map'))
    assert response.success and 'index' not in response.message, response.message
    assert not LandmarkMap.from_params_file(str(map_file)).has_anonymous
    assert not default_index_path(str(map_file)).exists()
    assert process.stop(signal.SIGTERM) == 0, process.log()
