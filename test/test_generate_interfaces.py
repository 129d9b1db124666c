"""tools/generate_interfaces.py: plain messages for what a developer must fix."""

import os
from pathlib import Path
import subprocess
import sys

SCRIPT = Path(__file__).resolve().parents[1] / 'tools' / 'generate_interfaces.py'


def _run(args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                          text=True, timeout=60, env=env)


def test_without_a_compiler_it_says_what_to_install(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ('CC', 'CXX')}
    env['PATH'] = str(tmp_path)  # no cc, gcc, clang here
    done = _run([sys.executable], env)
    assert done.returncode == 1
    assert 'needs a C and C++ compiler' in done.stderr and 'build-essential' in done.stderr
    assert 'Traceback' not in done.stderr


def test_usage_without_the_target_python():
    done = _run([])
    assert done.returncode == 2 and 'VENV_PYTHON' in done.stderr


def test_generated_packages_are_stamped_with_their_definitions():
    """Every package make generated is stamped, so a second run rebuilds nothing."""
    for name in ('tf2_msgs', 'composition_interfaces', 'apriltag_msgs', 'vision_msgs'):
        stamp = Path(sys.prefix) / 'share' / name / '.uncal_localizer_generated'
        assert stamp.is_file(), f'{name} was not generated into {sys.prefix}'
