"""use_sim_time: the localizer and the structure node run on the player's /clock."""

import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from ros_harness import executable, NodeProcess, Probe
from uncal_localizer.ros.conversions import stamp_to_ns

BAG_START_NS = 1_700_000_000_000_000_000  # the simulator's bag time (years before now)


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp('sim_time')
    subprocess.run([executable('simulate'), '--scenario', 'fixed_internals', '--duration', '8',
                    str(folder / 'bag')], check=True, timeout=120, capture_output=True)
    return folder / 'bag'


def test_nodes_follow_the_players_clock(bag, tmp_path):
    probe = Probe('sim_time_probe')
    diagnostics = probe.collect(DiagnosticArray, '/diagnostics')
    nodes = [
        NodeProcess('localizer', ['--params-file', str(bag / 'map.yaml'),
                                  '-p', 'use_sim_time:=true', '-p', "odom_frame:=''",
                                  '-p', 'camera_to_base:=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]'],
                    tmp_path / 'localizer.txt'),
        NodeProcess('structure', ['-p', 'use_sim_time:=true',
                                  '-r', 'camera_pose:=/ground_truth/pose'],
                    tmp_path / 'structure.txt')]
    player = None
    try:
        assert probe.wait_for(lambda: probe.node.count_subscribers('/detections') >= 2, 60.0), \
            ''.join(n.log() for n in nodes)
        player = subprocess.Popen([sys.executable, '-m', 'uncal_localizer.nodes.player',
                                   str(bag), '--rate', '2', '--wait-for-subscribers', '30'],
                                  stdout=open(tmp_path / 'player.txt', 'w'),
                                  stderr=subprocess.STDOUT)

        def names():
            return {s.name for d in diagnostics for s in d.status
                    if BAG_START_NS <= stamp_to_ns(d.header.stamp) < BAG_START_NS + 10**11}
        assert probe.wait_for(lambda: {'uncal_localizer: localizer',
                                       'uncal_localizer: structure'} <= names(), 60.0), \
            ''.join(n.log() for n in nodes) + (tmp_path / 'player.txt').read_text()
    finally:
        if player is not None and player.poll() is None:
            player.kill()
            player.wait(10)
        probe.close()
        codes = [node.stop() for node in nodes]
    assert codes == [0, 0], ''.join(n.log() for n in nodes)
    # Every diagnostics message of these nodes ran on bag time, none on the wall clock.
    ours = [d for d in diagnostics if d.status and d.status[0].name.startswith('uncal_')]
    assert all(stamp_to_ns(d.header.stamp) < BAG_START_NS + 10**11 for d in ours)
