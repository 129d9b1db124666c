"""The shared entry point of every node: --help, start-up refusals, spin, clean exit."""

import argparse
import contextlib
from dataclasses import dataclass
import signal
import sys
import threading
import time
from typing import Callable, Iterator, Optional, Sequence

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from ..parameters import ParameterSpec

# Start-up errors: a bad parameter or map stops the node with exit code 2 and a message.
STARTUP_ERRORS = (ValueError, InvalidParameterTypeException, InvalidParameterValueException)
# How long a stop by signal waits for rclpy's signal thread to finish shutting down.
SIGNAL_SHUTDOWN_WAIT_S = 5.0


@dataclass
class StopRequest:
    """Whether spinning ended because a stop was requested (a signal, an external shutdown)."""

    requested: bool = False


def parameters_usage(specs: Sequence[ParameterSpec]) -> str:
    """Return the parameter list that --help prints."""
    lines = ['Parameters (set with --ros-args -p NAME:=VALUE or --params-file FILE):']
    for spec in specs:
        default = '(unset)' if spec.is_array else repr(spec.default)
        lines.append(f'  {spec.name} = {default}\n      {spec.documentation}')
    return '\n'.join(lines)


@contextlib.contextmanager
def stopping_cleanly() -> Iterator[StopRequest]:
    """
    Treat the ways a requested stop surfaces while spinning as a clean stop.

    SIGINT/SIGTERM shut the context down from rclpy's handler; a callback that is
    publishing at that moment gets an RCLError from rcl. Any exception after the context
    is down is that stop; one while it is still up is a real error and propagates. The
    StopRequest yielded says whether the stop was requested.
    """
    stop = StopRequest()
    try:
        yield stop
    except (KeyboardInterrupt, ExternalShutdownException):
        stop.requested = True
    except Exception:
        if rclpy.ok():
            raise
        stop.requested = True


def await_signal_shutdown(context: Context, timeout_s: float = SIGNAL_SHUTDOWN_WAIT_S) -> bool:
    """
    Wait until the context is down; return whether it went down within timeout_s.

    rclpy's signal handler shuts the contexts down on a thread of its own while the main
    thread already sees the KeyboardInterrupt (ros2/rclpy#1352). Destroying the node or
    shutting down again while that thread is still in rmw_shutdown races with it: a
    "rcl_shutdown already called" error, or a teardown that never ends.
    """
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while context.ok():
        if time.monotonic() >= deadline:
            return False
        pause.wait(0.01)
    return True


def shutdown_once() -> None:
    """rclpy.try_shutdown, when the signal thread's shutdown won the race a clean no-op."""
    try:
        rclpy.try_shutdown()
    except RCLError:
        if rclpy.ok():
            raise


def run_node(prog: str, description: str, specs: Sequence[ParameterSpec],
             make_node: Callable[[], Node], args: Optional[list] = None,
             on_shutdown: Optional[Callable[[Node], None]] = None) -> int:
    """
    Parse --help, build the node, spin until SIGINT/SIGTERM; return the exit code.

    Construction errors (a parameter of the wrong type; a bad map for a plain node) print
    `PROG: cannot start: ...` and return 2; a managed node configures and activates itself
    when its autostart parameter is true, and a failed configure leaves it alive and
    unconfigured. Errors while spinning are not disguised as start-up errors. SIGTERM shuts
    down as cleanly as SIGINT (also when it lands in the middle of a callback), and
    `on_shutdown(node)` runs before the node is destroyed.
    """
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog=prog, description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=parameters_usage(specs))
    parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)  # installs rclpy's SIGINT and SIGTERM handlers (shutdown)
    node = None
    stop = StopRequest()
    try:
        with stopping_cleanly() as stop:
            try:
                node = make_node()
            except STARTUP_ERRORS as error:
                print(f'{prog}: cannot start: {error}', file=sys.stderr)
                return 2
            autostart = getattr(node, 'autostart', None)  # managed nodes (ros/lifecycle.py)
            if autostart is not None:
                autostart()
            rclpy.spin(node)
    finally:
        # Ctrl-C in a terminal under `ros2 launch` sends SIGINT twice (to the process group,
        # then forwarded by launch): a second one must not cut the final save or the teardown.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if stop.requested:
            await_signal_shutdown(rclpy.get_default_context())
        if node is not None:
            if on_shutdown is not None:
                on_shutdown(node)
            node.destroy_node()
        shutdown_once()
    return 0
