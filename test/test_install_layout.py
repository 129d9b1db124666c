"""Install the package as colcon does on a robot and check what `ros2 run` would find."""

import configparser
import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

SOURCE = Path(__file__).resolve().parents[1]
PACKAGE = 'uncal_localizer'
COLCON = Path(sys.executable).with_name('colcon')
SKIP_COPY = shutil.ignore_patterns('.venv', '.git', 'build', 'install', 'log', '*.egg-info',
                                   '__pycache__', '.pytest_cache', '.hypothesis', 'bench_out')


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
