"""Test-session set-up: a ROS domain of our own, so parallel runs never see each other."""

import fcntl
import os
from pathlib import Path
import tempfile

import pytest

_DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / 'uncal_localizer_ros_domains'
_held_lock = []


def _claim_ros_domain() -> int:
    """Lock the first free ROS_DOMAIN_ID in 1..100 for this process's lifetime."""
    _DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    for domain in range(1, 101):
        handle = open(_DOMAIN_LOCK_DIR / f'{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held_lock.append(handle)
        return domain
    raise RuntimeError(f'all ROS domains 1..100 are locked under {_DOMAIN_LOCK_DIR}')


def pytest_configure(config: pytest.Config) -> None:
    """Isolate ROS traffic before any test (or rclpy) starts."""
    os.environ['ROS_DOMAIN_ID'] = str(_claim_ros_domain())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    os.environ['PYTHONUNBUFFERED'] = '1'
