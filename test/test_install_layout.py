"""Install the package as colcon does on a robot and check what `ros2 run` would find."""

import configparser
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import pytest

SOURCE = Path(__file__).resolve().parents[1]
PACKAGE = 'uncal_localizer'
COLCON = Path(sys.executable).with_name('colcon')
# (.venv-robot: 766 MB that the copy used to take along on every run in a developer's tree.)
SKIP_COPY = shutil.ignore_patterns('.venv', '.venv-robot', '.git', 'build', 'install', 'log',
                                   '*.egg-info', '__pycache__', '.pytest_cache', '.hypothesis',
                                   'bench_out', 'demo_out')


@pytest.fixture(scope='module')
def install_prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build a copy of the source tree with `colcon build`, as a robot's workspace does."""
    workspace = tmp_path_factory.mktemp('ws')
    shutil.copytree(SOURCE, workspace / 'src' / PACKAGE, ignore=SKIP_COPY)
    result = subprocess.run(
        [str(COLCON), 'build', '--merge-install', '--base-paths', 'src'],
        cwd=workspace, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / 'install'


def _installed_executables(prefix: Path) -> list:
    """Read the console scripts that the installed egg-info declares."""
    entry_points = list(prefix.glob(f'lib/python3*/site-packages/{PACKAGE}*.egg-info/'
                                    'entry_points.txt'))
    assert len(entry_points) == 1, f'no single installed egg-info under {prefix}'
    parser = configparser.ConfigParser()
    parser.read(entry_points[0])
    return sorted(parser['console_scripts']) if 'console_scripts' in parser else []


def _run_sourced(prefix: Path, command: str, timeout: float = 60.0):
    """Run a shell command after `source install/setup.bash`, as a user would."""
    env = {k: v for k, v in os.environ.items() if k not in ('AMENT_PREFIX_PATH', 'PYTHONPATH')}
    return subprocess.run(['bash', '-c', f'source {prefix}/setup.bash && {command}'],
                          env=env, capture_output=True, text=True, timeout=timeout)


def test_share_files_installed(install_prefix: Path):
    share = install_prefix / 'share' / PACKAGE
    assert (share / 'package.xml').read_text() == (SOURCE / 'package.xml').read_text()
    assert (install_prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file()
    configs = sorted(p.name for p in (SOURCE / 'config').glob('*.yaml'))
    assert configs, 'the package ships example parameter files in config/'
    assert sorted(p.name for p in (share / 'config').glob('*.yaml')) == configs


def test_ament_index_resolves_prefix(install_prefix: Path):
    probe = ('from ament_index_python.packages import get_package_prefix, '
             'get_package_share_directory; '
             f'print(get_package_prefix("{PACKAGE}")); '
             f'print(get_package_share_directory("{PACKAGE}"))')
    result = _run_sourced(install_prefix, f"{sys.executable} -c '{probe}'")
    assert result.returncode == 0, result.stderr
    prefix, share = result.stdout.split()
    assert Path(prefix) == install_prefix
    assert Path(share) == install_prefix / 'share' / PACKAGE


def test_every_executable_resolves_and_starts(install_prefix: Path):
    executables = _installed_executables(install_prefix)
    setup_py = (SOURCE / 'setup.py').read_text()
    for expected in ('detector', 'localizer', 'player', 'replay', 'simulate', 'structure'):
        assert expected in executables, f'{expected} missing from setup.py EXECUTABLES'
    for name in executables:
        assert repr(name) in setup_py
        path = install_prefix / 'lib' / PACKAGE / name
        assert path.is_file() and os.access(path, os.X_OK), f'{path} is not an executable'
        # `ros2 run uncal_localizer NAME` runs PREFIX/lib/uncal_localizer/NAME.
        result = _run_sourced(install_prefix, f'{path} --help')
        assert result.returncode == 0, f'{name} --help failed:\n{result.stderr}'
        assert 'usage' in result.stdout.lower(), result.stdout


# ---- launch files and the ros2 command line, as a robot user runs them -------------------
ROS2 = Path(sys.executable).with_name('ros2')
needs_ros2cli = pytest.mark.skipif(
    not ROS2.is_file(), reason='ros2cli/launch not installed: make installs them from '
    '../shared/ros2-python when that folder is there')
BAG_START_NS = 1_700_000_000_000_000_000  # the simulator's bag time


def _sourced_process(prefix: Path, command: str, log: Path) -> subprocess.Popen:
    """Start a shell command after `source install/setup.bash`; exec so SIGINT reaches it."""
    env = {k: v for k, v in os.environ.items() if k not in ('AMENT_PREFIX_PATH', 'PYTHONPATH')}
    env['PATH'] = f'{ROS2.parent}{os.pathsep}{env.get("PATH", "")}'
    return subprocess.Popen(['bash', '-c', f'source {prefix}/setup.bash && exec {command}'],
                            env=env, stdout=open(log, 'w'), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _interrupt(process: subprocess.Popen, timeout: float = 60.0):
    """Send SIGINT to the process group, as Ctrl-C in a terminal; return the exit code."""
    os.killpg(process.pid, signal.SIGINT)
    try:
        return process.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout)
        return None


def test_launch_files_installed(install_prefix: Path):
    launch = install_prefix / 'share' / PACKAGE / 'launch'
    assert sorted(p.name for p in launch.glob('*.launch.py')) == [
        'localizer.launch.py', 'structure.launch.py']


@needs_ros2cli
def test_ros2_launch_localizes_a_played_bag_on_sim_time_and_stops_on_sigint(
        install_prefix: Path, tmp_path: Path):
    import tf2_msgs.msg
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from ros_harness import Probe
    from uncal_localizer.ros.conversions import stamp_to_ns
    from uncal_localizer.ros.tf import DYNAMIC_QOS

    bag = tmp_path / 'bag'
    subprocess.run([str(install_prefix / 'lib' / PACKAGE / 'simulate'), '--scenario',
                    'fixed_internals', '--duration', '6', str(bag)], check=True, timeout=120)
    nav = tmp_path / 'nav.yaml'  # keyed by node name, applied after the map file (/**)
    nav.write_text('localizer:\n  ros__parameters:\n    odom_frame: ""\n'
                   '    camera_to_base: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]\n'
                   '    tf_publish_rate: 10.0\n    lost_after_s: 30.0\n')
    probe = Probe('launch_probe')
    poses = probe.collect(PoseWithCovarianceStamped, '/base_pose_with_covariance')
    tf_messages = probe.collect(tf2_msgs.msg.TFMessage, '/tf', DYNAMIC_QOS)
    launch = _sourced_process(
        install_prefix, f'ros2 launch {PACKAGE} localizer.launch.py params_file:={bag}/map.yaml'
        f' nav_params_file:={nav} use_sim_time:=true log_level:=info', tmp_path / 'launch.txt')
    player = None
    try:
        assert probe.wait_for(lambda: probe.node.count_subscribers('/detections') > 0, 60.0), \
            (tmp_path / 'launch.txt').read_text()
        player = subprocess.Popen(
            [str(install_prefix / 'lib' / PACKAGE / 'player'), str(bag), '--rate', '2',
             '--wait-for-subscribers', '30'],
            stdout=open(tmp_path / 'player.txt', 'w'), stderr=subprocess.STDOUT)
        assert probe.wait_for(lambda: len(poses) >= 10 and player.poll() is not None, 60.0), \
            (tmp_path / 'launch.txt').read_text() + (tmp_path / 'player.txt').read_text()
        map_base = [t for m in tf_messages for t in m.transforms
                    if (t.header.frame_id, t.child_frame_id) == ('map', 'base_link')]
        assert len(map_base) >= 10
        # use_sim_time: republished transforms carry the player's /clock (bag time + the
        # tolerance), not the wall clock, which is years later.
        stamps = [stamp_to_ns(t.header.stamp) for t in map_base]
        assert all(BAG_START_NS <= s < BAG_START_NS + 60 * 10**9 for s in stamps), stamps[-3:]
        assert stamp_to_ns(poses[-1].header.stamp) >= BAG_START_NS
    finally:
        if player is not None and player.poll() is None:
            player.kill()
            player.wait(10)
        probe.close()
        code = _interrupt(launch)
    log = (tmp_path / 'launch.txt').read_text()
    assert code == 0, log
    assert 'Traceback' not in log and 'process has finished cleanly' in log, log


@needs_ros2cli
def test_ros2_lifecycle_and_param_drive_the_installed_localizer(
        install_prefix: Path, tmp_path: Path):
    params = tmp_path / 'map.yaml'
    params.write_text((SOURCE / 'config' / 'landmarks.yaml').read_text())
    node = _sourced_process(install_prefix, f'ros2 run {PACKAGE} localizer --ros-args '
                            f'--params-file {params} -p autostart:=false',
                            tmp_path / 'node.txt')

    def ros2(*args: str) -> str:
        # Each ros2 call is a new DDS participant; 'Node not found' means its discovery had
        # not yet seen the node (ros2lifecycle checks the graph before it sends anything),
        # so the same call is made again, up to 10 times.
        for _ in range(10):
            result = _run_sourced(install_prefix, f'{ROS2} ' + ' '.join(args), timeout=120)
            if result.returncode == 0 or 'Node not found' not in result.stderr:
                break
        assert result.returncode == 0, result.stdout + result.stderr
        return result.stdout
    try:
        for _ in range(30):  # the node may take a while to appear under load
            result = _run_sourced(install_prefix, f'{ROS2} lifecycle get /localizer',
                                  timeout=120)
            if result.returncode == 0 and 'unconfigured' in result.stdout:
                break
        assert 'unconfigured' in result.stdout, \
            result.stdout + result.stderr + (tmp_path / 'node.txt').read_text()
        assert 'Transitioning successful' in ros2('lifecycle set /localizer configure')
        assert 'inactive' in ros2('lifecycle get /localizer')
        assert 'Transitioning successful' in ros2('lifecycle set /localizer activate')
        assert 'active' in ros2('lifecycle get /localizer')
        assert 'odom' in ros2('param get /localizer odom_frame')
        assert 'Transitioning successful' in ros2('lifecycle set /localizer deactivate')
        assert 'Transitioning successful' in ros2('lifecycle set /localizer cleanup')
        assert 'Transitioning successful' in ros2('lifecycle set /localizer shutdown')
        assert 'finalized' in ros2('lifecycle get /localizer')
    finally:
        code = _interrupt(node)
    assert code == 0, (tmp_path / 'node.txt').read_text()
