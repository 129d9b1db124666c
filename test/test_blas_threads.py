"""The node executables run with one BLAS thread unless the user chose a thread count."""

import os
from pathlib import Path
import subprocess
import sys

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import NodeProcess, Probe
from sensor_msgs.msg import PointCloud2, PointField
from uncal_localizer.core.synthetic import random_scene
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import encode_pointcloud
from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file
from uncal_localizer.nodes.executables import one_thread_environment, USER_THREAD_VARIABLES


def _without_thread_variables() -> dict:
    """Return this environment without any BLAS thread count (make test sets one)."""
    return {k: v for k, v in os.environ.items()
            if k not in USER_THREAD_VARIABLES + ('MKL_NUM_THREADS',)}


def _process_environ(pid: int) -> dict:
    """Return the environment the process `pid` was exec'd with, read from /proc."""
    raw = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
    return dict(item.decode().split('=', 1) for item in raw if b'=' in item)


def _thread_count(pid: int) -> int:
    return len(os.listdir(f'/proc/{pid}/task'))


def test_one_thread_only_when_the_user_set_no_count():
    assert one_thread_environment({'HOME': '/h'}) == {
        'HOME': '/h', 'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1'}
    # Any variable OpenBLAS reads, whatever its value, is the user's choice: nothing changes.
    for name in USER_THREAD_VARIABLES:
        for value in ('4', '0', ''):
            assert one_thread_environment({'HOME': '/h', name: value}) is None


def test_library_users_keep_their_environment():
    """Importing the nodes or calling a node's main() never sets or re-executes anything."""
    code = (
        'import os, sys\n'
        'import uncal_localizer.nodes.executables\n'
        'from uncal_localizer.nodes import localizer\n'
        'print("<<process started>>", flush=True)\n'
        'try:\n'
        '    localizer.main(["localizer", "--help"])\n'
        'except SystemExit:\n'
        '    pass\n'
        'print("variables", [n for n in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")'
        ' if n in os.environ])\n')
    done = subprocess.run([sys.executable, '-c', code], env=_without_thread_variables(),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count('<<process started>>') == 1, done.stdout  # no exec of the caller
    assert 'variables []' in done.stdout, done.stdout


@pytest.fixture(scope='module')
def params(tmp_path_factory):
    scene = random_scene(np.random.default_rng(11), 30)
    ids = np.arange(1, 31)
    path = tmp_path_factory.mktemp('blas') / 'map.yaml'
    write_params_file(str(path), LandmarkMap.from_parameters(
        ids.tolist(), scene.points_world.reshape(-1).tolist()),
        extra={'image_width': 640, 'image_height': 480})
    return path, scene, ids


def test_the_localizer_executable_runs_one_blas_thread_unless_told(params, tmp_path):
    """
    Without a user's count the running node has one BLAS thread; a user's count wins.

    Three real localizers at once, in namespaces: started with no thread variable, with the
    user's OPENBLAS_NUM_THREADS=1 and with the user's 2. After each answered a frame,
    /proc/<pid>/task counts its threads: the first has as many as the second (the same
    rclpy/DDS threads, no BLAS workers), the third its extra BLAS thread beside them. The
    variables are set before numpy loads (the package's API loads lazily), so the process
    is not re-executed and its /proc environ stays the user's.
    """
    path, scene, ids = params
    clean = _without_thread_variables()
    nodes = {
        'default': NodeProcess('localizer', ['-r', '__ns:=/blas_default', '--params-file',
                                             str(path)], tmp_path / 'default.txt', clean),
        'one': NodeProcess('localizer', ['-r', '__ns:=/blas_one', '--params-file',
                                         str(path)], tmp_path / 'one.txt',
                           dict(clean, OPENBLAS_NUM_THREADS='1')),
        'user': NodeProcess('localizer', ['-r', '__ns:=/blas_user', '--params-file',
                                          str(path)], tmp_path / 'user.txt',
                            dict(clean, OPENBLAS_NUM_THREADS='2')),
    }
    probe = Probe()
    try:
        rng = np.random.default_rng(5)
        poses = {name: probe.collect(PoseStamped, f'/blas_{name}/pose') for name in nodes}
        publishers = {name: probe.node.create_publisher(
            PointCloud2, f'/blas_{name}/detections', qos_profile_sensor_data) for name in nodes}
        stamp = [10**9]

        def publish():
            stamp[0] += 10**8
            for publisher in publishers.values():
                publisher.publish(encode_pointcloud(DetectionFrame(
                    stamp_ns=stamp[0], frame_id='camera', ids=ids,
                    pixels=scene.noisy_pixels(rng, 0.5)), PointCloud2, PointField))
        answered = probe.wait_for(lambda: all(poses.values()), 120.0, while_waiting=publish)
        logs = {name: node.log() for name, node in nodes.items()}
        assert answered, f'no pose from every node: {logs}'
        environ = {name: _process_environ(node.process.pid) for name, node in nodes.items()}
        threads = {name: _thread_count(node.process.pid) for name, node in nodes.items()}
    finally:
        probe.close()
        codes = {name: node.stop() for name, node in nodes.items()}
    print(f'threads: {threads}')
    if codes != {'default': 0, 'one': 0, 'user': 0}:
        # The whole log of each node that did not stop cleanly (an assertion's repr cuts it).
        pytest.fail(f'exit codes {codes}\n' + '\n'.join(
            f'--- {name} ---\n{node.log()}' for name, node in nodes.items() if codes[name] != 0))
    assert 'OPENBLAS_NUM_THREADS' not in environ['default']  # not re-executed
    assert environ['user'].get('OPENBLAS_NUM_THREADS') == '2'  # the user's value wins
    assert 'OMP_NUM_THREADS' not in environ['user']
    assert threads['default'] == threads['one'], threads
    if len(os.sched_getaffinity(0)) >= 2:  # OpenBLAS caps its threads at the cores
        assert threads['user'] > threads['default'], threads


def test_python_m_reexecutes_once_with_one_blas_thread(params, tmp_path):
    """
    ``python -m uncal_localizer.nodes.localizer`` has loaded numpy before its __main__ block.

    So it re-executes itself (same pid) with the variables: /proc/<pid>/environ, the
    environment of the running image, shows them, and the rest of the start environment is
    the one it was started with.
    """
    path, _, _ = params
    node = NodeProcess('localizer', ['-r', '__ns:=/blas_module', '--params-file', str(path)],
                       tmp_path / 'module.txt', dict(_without_thread_variables(), MARK='kept'),
                       command=[sys.executable, '-m', 'uncal_localizer.nodes.localizer'])
    probe = Probe()
    try:
        assert probe.wait_for(lambda: 'active' in node.log(), 60.0), node.log()
        environ = _process_environ(node.process.pid)
    finally:
        probe.close()
        code = node.stop()
    assert code == 0, node.log()
    assert environ.get('OPENBLAS_NUM_THREADS') == '1' and environ.get('OMP_NUM_THREADS') == '1'
    assert environ.get('MARK') == 'kept'


def test_replay_runs_one_blas_thread_unless_told(tmp_path):
    """
    The replay executable and ``python -m`` replay set the variables as the nodes do.

    Replay solves the same small matrices frame after frame; with OpenBLAS's default threads
    the real darien_stairs bag replayed at 48 frames/s against 437 with one (load ~4).
    Each run prints the variables and its thread count once numpy has loaded OpenBLAS:
    the default matches the user's explicit 1, and the user's 2 wins.
    """
    probe = (
        'import os, sys\n'
        'sys.argv = ["replay", "--help"]\n'
        '{start}\n'
        'import numpy\n'
        'print("threads", len(os.listdir("/proc/self/task")),'
        ' os.environ.get("OPENBLAS_NUM_THREADS"), os.environ.get("OMP_NUM_THREADS"))\n')
    script = probe.format(start='from uncal_localizer.nodes.executables import replay\n'
                                'try:\n    replay()\nexcept SystemExit:\n    pass')
    clean = _without_thread_variables()

    def run(code: str, **extra) -> list:
        done = subprocess.run([sys.executable, '-c', code], env=dict(clean, **extra),
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        return [line.split()[1:] for line in done.stdout.splitlines()
                if line.startswith('threads')]

    default, = run(script)
    one, = run(script, OPENBLAS_NUM_THREADS='1')
    user, = run(script, OPENBLAS_NUM_THREADS='2')
    assert default[1:] == ['1', '1'] and user[1:] == ['2', 'None']
    assert default[0] == one[0]
    if len(os.sched_getaffinity(0)) >= 2:
        assert int(user[0]) > int(default[0])
    # python -m: numpy is loaded before the __main__ block, so the process re-executes
    # itself with the variables; a sitecustomize prints, at the exit of the process that
    # finally ran (the exec'd image), what it had.
    (tmp_path / 'sitecustomize.py').write_text(
        'import atexit, os\n'
        'atexit.register(lambda: print("exit-env", os.environ.get("OPENBLAS_NUM_THREADS"),'
        ' flush=True))\n')
    path = os.pathsep.join(filter(None, [str(tmp_path), clean.get('PYTHONPATH')]))
    done = subprocess.run([sys.executable, '-m', 'uncal_localizer.tools.replay', '--help'],
                          env=dict(clean, PYTHONPATH=path), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert 'usage: replay' in done.stdout
    assert done.stdout.count('exit-env') == 1 and 'exit-env 1' in done.stdout, done.stdout
