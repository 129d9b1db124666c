"""Run real node executables as subprocesses and talk to them over real DDS."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Callable, Optional

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


def executable(name: str) -> str:
    """Return the executable NAME where `ros2 run` finds it: PREFIX/lib/uncal_localizer/."""
    path = Path(sys.prefix) / 'lib' / 'uncal_localizer' / name
    assert path.is_file(), f'{path} missing: is the package installed (make test)?'
    return str(path)


class NodeProcess:
    """
    A node executable started with --ros-args; stopped with SIGINT on close.

    ``environ``: the environment to start it in (default this process's); ``command``: what
    to start instead of the executable ``name`` (e.g. ``python -m MODULE``).
    """

    def __init__(self, name: str, ros_args: list, log_path: Path,
                 environ: Optional[dict] = None, command: Optional[list] = None):
        self.log_path = log_path
        self._log = open(log_path, 'w')
        base = os.environ if environ is None else environ
        start = [executable(name)] if command is None else command
        self.process = subprocess.Popen([*start, '--ros-args', *ros_args],
                                        stdout=self._log, stderr=subprocess.STDOUT,
                                        env=dict(base, PYTHONFAULTHANDLER='1'))

    def alive(self) -> bool:
        """Return True while the process runs."""
        return self.process.poll() is None

    def log(self) -> str:
        """Return what the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 60.0) -> Optional[int]:
        """Send sig and wait for the exit code; kill it and return None if it hangs."""
        hung = False
        if self.alive():
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                # SIGABRT: faulthandler (PYTHONFAULTHANDLER, set below) writes every
                # thread's stack to the log, which the failing test prints.
                self.process.send_signal(signal.SIGABRT)
                try:
                    self.process.wait(10.0)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait(timeout)
                hung = True
        if not self._log.closed:
            self._log.close()
        return None if hung else self.process.returncode


class Probe:
    """An in-test rclpy node with helpers that wait on conditions, never on fixed sleeps."""

    def __init__(self, name: str = 'test_probe'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def collect(self, msg_type, topic: str, qos=10) -> list:
        """Subscribe to a topic and return the list the messages are appended to."""
        received = []
        self.node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def wait_for(self, condition: Callable[[], bool], timeout: float,
                 while_waiting: Optional[Callable[[], None]] = None) -> bool:
        """Spin until condition() holds or timeout seconds pass; return whether it held."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            if while_waiting is not None:
                while_waiting()
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def close(self) -> None:
        """Destroy the node and its context."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
