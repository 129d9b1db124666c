"""The bag player over real DDS, and the live localizer agreeing with offline replay."""

from pathlib import Path
import subprocess
import sys
import threading

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import NodeProcess, Probe
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2
from uncal_localizer.bags import BagReader
from uncal_localizer.detections.pointcloud import decode_pointcloud
from uncal_localizer.nodes.player import Player, PlayerOptions
from uncal_localizer.tools import replay

DATA = Path(__file__).resolve().parent / 'data'
LIVE_BAG = DATA / 'smooth_zoom'


@pytest.fixture()
def probe():
    probe = Probe()
    yield probe
    probe.close()


class _InProcessPlayer:
    """A Player on its own rclpy context, playing in a thread."""

    def __init__(self, options: PlayerOptions):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('test_player', context=self.context)
        self.player = Player(self.node, options)
        self.thread = threading.Thread(target=self.player.play, daemon=True)

    def close(self) -> None:
        self.player.stop()
        self.thread.join(10.0)
        self.player.close()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def test_help_needs_no_ros_graph():
    result = subprocess.run([sys.executable, '-m', 'uncal_localizer.nodes.player', '--help'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout.lower() and '--rate' in result.stdout


def test_missing_bag_exits_2():
    result = subprocess.run([sys.executable, '-m', 'uncal_localizer.nodes.player',
                             str(DATA / 'missing')], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and 'does not exist' in result.stderr


def test_plays_messages_timing_and_clock(probe):
    with BagReader(str(LIVE_BAG)) as reader:
        recorded = [(m.log_time_ns, decode_pointcloud(m.msg))
                    for m in reader.messages(['/detections'])]
    span_s = (recorded[-1][0] - recorded[0][0]) * 1e-9
    rate = 8.0
    clouds = probe.collect(PointCloud2, '/detections',
                           QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    clocks = probe.collect(Clock, '/clock', QoSProfile(depth=1000))
    playing = _InProcessPlayer(PlayerOptions(bag=str(LIVE_BAG), rate=rate,
                                             topics=('/detections',),
                                             wait_for_subscribers_s=20.0))
    try:
        assert probe.wait_for(lambda: playing.player.wait_for_subscribers(0.0) and
                              playing.player.clock_pub.get_subscription_count() > 0, 20.0)
        playing.thread.start()
        assert probe.wait_for(lambda: len(clouds) >= len(recorded), 30.0), len(clouds)
        assert probe.wait_for(lambda: not playing.thread.is_alive(), 10.0)
    finally:
        playing.close()
    assert len(clouds) == len(recorded)
    for cloud, (_, frame) in zip(clouds, recorded):  # CDR padding bytes may differ
        received = decode_pointcloud(cloud)
        assert received.stamp_ns == frame.stamp_ns
        assert np.array_equal(received.ids, frame.ids)
        assert np.array_equal(received.pixels, frame.pixels)
    stats = playing.player.stats
    assert stats.published == len(recorded)
    assert stats.wall_time_s >= 0.9 * span_s / rate, 'played faster than --rate allows'
    assert stats.wall_time_s < span_s, 'played at 1x instead of --rate'
    assert probe.wait_for(lambda: len(clocks) >= len(recorded), 5.0)
    clock_ns = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in clocks]
    assert clock_ns == [t for t, _ in recorded]


def test_no_timing_loop_and_unknown_topic(probe):
    clouds = probe.collect(PointCloud2, '/detections',
                           QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    playing = _InProcessPlayer(PlayerOptions(bag=str(LIVE_BAG), timing=False, loop=True,
                                             topics=('/detections',), clock=False))
    try:
        assert probe.wait_for(lambda: playing.player.wait_for_subscribers(0.0), 20.0)
        playing.thread.start()
        assert probe.wait_for(lambda: playing.player.stats.loops >= 2, 30.0)
        # Without timing two loops take milliseconds, less than the probe's side of the
        # discovery may need: the player keeps looping (and the publisher stays) until the
        # probe has received as many.
        assert probe.wait_for(lambda: len(clouds) >= 160, 30.0), len(clouds)
    finally:
        playing.close()
    assert playing.player.stats.published >= 160
    with pytest.raises(ValueError, match='not in the bag'):
        _InProcessPlayer(PlayerOptions(bag=str(LIVE_BAG), topics=('/nope',)))


def _pose_tuple(msg) -> tuple:
    p, q = msg.pose.position, msg.pose.orientation
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return stamp, np.array([p.x, p.y, p.z]), Rotation.from_quat([q.x, q.y, q.z, q.w])


def test_live_localizer_agrees_with_offline_replay(tmp_path, probe):
    """Same bag through the live node (over DDS) and offline: same poses, frame by frame."""
    offline = replay.replay(replay.ReplayOptions(bag=str(LIVE_BAG),
                                                 map_file=str(LIVE_BAG / 'map.yaml')))
    assert offline.published > 50
    poses = probe.collect(PoseStamped, '/pose',
                          QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    # Reliable, deep input queue: the live node must see every frame replay sees, since
    # tracking mode carries state from frame to frame.
    localizer = NodeProcess('localizer', ['--params-file', str(LIVE_BAG / 'map.yaml'),
                                          '-p', 'detection_qos:=reliable',
                                          '-p', 'detection_queue_depth:=1000'],
                            tmp_path / 'localizer.txt')
    player = None
    try:
        assert probe.wait_for(lambda: probe.node.count_publishers('/pose') > 0, 30.0), \
            localizer.log()
        # 2x real time (20 Hz): the localizer needs ~1-2 ms a frame, so it keeps up.
        player = subprocess.Popen(
            [sys.executable, '-m', 'uncal_localizer.nodes.player', str(LIVE_BAG),
             '--topics', '/detections', '--rate', '2', '--wait-for-subscribers', '30',
             '--no-clock'], stdout=open(tmp_path / 'player.txt', 'w'),
            stderr=subprocess.STDOUT)
        done = probe.wait_for(lambda: player.poll() is not None
                              and len(poses) >= offline.published, 60.0)
        if not done:  # let late poses arrive, then judge what came
            probe.wait_for(lambda: player.poll() is not None, 30.0)
            probe.wait_for(lambda: len(poses) >= offline.published, 2.0)
        assert player.poll() == 0, (tmp_path / 'player.txt').read_text()
        assert localizer.alive(), localizer.log()
    finally:
        if player is not None and player.poll() is None:
            player.kill()
            player.wait(10)
        localizer.stop()
    expected = {p.stamp_ns: p for p in offline.poses}
    matched = 0
    worst_position = worst_angle = 0.0
    for stamp, position, rotation in map(_pose_tuple, poses):
        assert stamp in expected, 'the live node published a pose replay refused'
        ref = expected[stamp]
        position_error = float(np.linalg.norm(position - ref.position))
        angle = (rotation * Rotation.from_quat(ref.quaternion).inv()).magnitude()
        worst_position = max(worst_position, position_error)
        worst_angle = max(worst_angle, angle)
        matched += position_error <= 1e-6 and angle <= 1e-6
    print(f'live vs offline: {len(poses)} live poses, {matched} of {offline.published} '
          f'offline poses matched; worst {worst_position:.2e} m, {worst_angle:.2e} rad')
    assert matched >= 0.9 * offline.published, (matched, offline.published, localizer.log())
