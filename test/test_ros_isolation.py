"""The test session runs in a ROS domain of its own, on localhost only."""

import os
import subprocess
import sys


def test_session_has_private_localhost_domain():
    domain = int(os.environ['ROS_DOMAIN_ID'])
    assert 1 <= domain <= 100
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_concurrent_session_gets_another_domain():
    """A second pytest process started meanwhile must claim a different domain."""
    probe = (
        'import os, sys; sys.path.insert(0, "test"); import conftest; '
        'conftest.pytest_configure(None); print(os.environ["ROS_DOMAIN_ID"])'
    )
    out = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                         check=True, timeout=60)
    assert int(out.stdout.strip()) != int(os.environ['ROS_DOMAIN_ID'])
