"""The localizer and structure node as managed nodes, through lifecycle_msgs services."""

from pathlib import Path

from geometry_msgs.msg import PoseStamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from sensor_msgs.msg import PointCloud2, PointField
from uncal_localizer.core.synthetic import random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file

BAD_MAP = ('localizer:\n  ros__parameters:\n    landmarks:\n      ids: [1, 2, 2]\n'
           '      positions: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n')


@pytest.fixture()
def probe():
    probe = Probe('lifecycle_probe')
    yield probe
    probe.close()


class Lifecycle:
    """Call a managed node's lifecycle services as nav2's lifecycle manager does."""

    def __init__(self, probe: Probe, node: str):
        self.probe = probe
        self.change = probe.node.create_client(ChangeState, f'{node}/change_state')
        self.get = probe.node.create_client(GetState, f'{node}/get_state')
        assert probe.wait_for(lambda: self.change.service_is_ready()
                              and self.get.service_is_ready(), 20.0), f'{node}: no services'

    def _call(self, client, request, attempts: int = 1, timeout_s: float = 30.0):
        # A service reported ready can still lose the first reply while DDS matches the
        # reply path (seen once in a loaded make test): an idempotent query is asked again.
        for _ in range(attempts):
            future = client.call_async(request)
            if self.probe.wait_for(future.done, timeout_s):
                return future.result()
            client.remove_pending_request(future)
        raise AssertionError('lifecycle service did not answer')

    def state(self) -> str:
        """Return the current state's label (a query: asked up to three times)."""
        return self._call(self.get, GetState.Request(), attempts=3,
                          timeout_s=10.0).current_state.label

    def transition(self, transition_id: int) -> bool:
        """Request a transition; return whether it succeeded."""
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return self._call(self.change, request).success


def _map_file(folder: Path, scene, extra=None) -> Path:
    params = folder / 'map.yaml'
    ids = np.arange(1, 1 + len(scene.points_world))
    write_params_file(str(params), LandmarkMap.from_parameters(
        ids.tolist(), scene.points_world.reshape(-1).tolist()), extra=extra or {})
    return params


def _poses_flow(probe: Probe, scene, poses: list, timeout: float) -> bool:
    """Publish detections until a pose arrives (or the timeout passes)."""
    publisher = probe.node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    ids = np.arange(1, 1 + len(scene.points_world))
    rng = np.random.default_rng(2)
    stamp = [10**9]

    def publish():
        stamp[0] += 50_000_000
        frame = DetectionFrame(stamp_ns=stamp[0], frame_id='cam', ids=ids,
                               pixels=scene.noisy_pixels(rng, 0.3))
        publisher.publish(encode_pointcloud(frame, PointCloud2, PointField))
    found = probe.wait_for(lambda: len(poses) > 0, timeout, while_waiting=publish)
    probe.node.destroy_publisher(publisher)
    return found


def test_localizer_walks_every_transition(tmp_path, probe):
    scene = random_scene(np.random.default_rng(3), 20)
    process = NodeProcess('localizer', ['--params-file', str(_map_file(tmp_path, scene)),
                                        '-p', 'autostart:=false'], tmp_path / 'log.txt')
    try:
        node = Lifecycle(probe, '/localizer')
        assert node.state() == 'unconfigured'  # autostart false: waits for configure
        poses = probe.collect(PoseStamped, 'pose')
        assert node.transition(Transition.TRANSITION_CONFIGURE), process.log()
        assert node.state() == 'inactive'
        assert node.transition(Transition.TRANSITION_ACTIVATE)
        assert node.state() == 'active'
        assert _poses_flow(probe, scene, poses, 30.0), process.log()

        assert node.transition(Transition.TRANSITION_DEACTIVATE)
        assert node.state() == 'inactive'
        poses.clear()
        # Paused: a second of detections gives no pose.
        assert not _poses_flow(probe, scene, poses, 1.5), 'a pose while inactive'

        assert node.transition(Transition.TRANSITION_CLEANUP)
        assert node.state() == 'unconfigured'
        assert node.transition(Transition.TRANSITION_CONFIGURE), process.log()
        assert node.transition(Transition.TRANSITION_ACTIVATE)
        assert _poses_flow(probe, scene, poses, 30.0), 'no pose after a reconfigure'
        assert node.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert node.state() == 'finalized'
        assert process.alive(), process.log()
    finally:
        code = process.stop()
    assert code == 0, process.log()


def test_bad_map_fails_configure_and_leaves_the_node_alive(tmp_path, probe):
    params = tmp_path / 'bad.yaml'
    params.write_text(BAD_MAP)
    process = NodeProcess('localizer', ['--params-file', str(params)], tmp_path / 'log.txt')
    try:
        node = Lifecycle(probe, '/localizer')
        assert probe.wait_for(lambda: 'configure failed' in process.log(), 20.0), \
            process.log()
        assert 'id 2' in process.log(), process.log()  # the map's own message
        assert node.state() == 'unconfigured'
        assert not node.transition(Transition.TRANSITION_CONFIGURE)  # still refused
        assert node.state() == 'unconfigured' and process.alive()
    finally:
        code = process.stop()
    assert code == 0, process.log()


def test_structure_node_is_managed_and_saves_on_cleanup(tmp_path, probe):
    map_file = tmp_path / 'built.yaml'
    state_file = tmp_path / 'state.npz'
    process = NodeProcess('structure', ['-p', 'autostart:=false',
                                        '-p', f'map_file:={map_file}',
                                        '-p', f'state_file:={state_file}'],
                          tmp_path / 'log.txt')
    try:
        node = Lifecycle(probe, '/structure')
        assert node.state() == 'unconfigured'
        assert node.transition(Transition.TRANSITION_CONFIGURE), process.log()
        assert node.transition(Transition.TRANSITION_ACTIVATE), process.log()
        assert node.state() == 'active'
        assert node.transition(Transition.TRANSITION_DEACTIVATE)
        assert node.transition(Transition.TRANSITION_CLEANUP)
        assert state_file.is_file(), 'cleanup saves the accumulated state'
        assert node.state() == 'unconfigured'
        assert process.alive(), process.log()
    finally:
        code = process.stop()
    assert code == 0, process.log()


def test_structure_node_with_a_bad_known_map_stays_unconfigured(tmp_path, probe):
    known = tmp_path / 'known.yaml'
    known.write_text(BAD_MAP.replace('localizer:', 'structure:'))
    process = NodeProcess('structure', ['-p', f'known_map_file:={known}'],
                          tmp_path / 'log.txt')
    try:
        node = Lifecycle(probe, '/structure')
        assert probe.wait_for(lambda: 'configure failed' in process.log(), 20.0), \
            process.log()
        assert node.state() == 'unconfigured' and process.alive()
    finally:
        code = process.stop()
    assert code == 0, process.log()


def test_state_constants_match_labels():
    """The labels used above are lifecycle_msgs' own."""
    assert (State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_ACTIVE) == (1, 3)
