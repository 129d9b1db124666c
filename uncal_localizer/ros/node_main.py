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
# The signals that stop a node cleanly.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignal(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised in the main thread by the handler install_stop_signals sets."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclass
class StopRequest:
    """Whether spinning ended because a stop was requested, and by which signal if any."""

    requested: bool = False
    signal_name: str = ''


def _raise_stop_signal(signum: int, frame) -> None:
    raise StopSignal(signum)


def install_stop_signals() -> None:
    """
    Make SIGINT and SIGTERM raise StopSignal in the main thread; call before rclpy.init.

    rclpy's C handlers chain to the Python handler found at rclpy.init and wake executors
    through a guard condition. Without a raising Python handler (SIGTERM always; SIGINT when
    the parent ignored it, as a shell's background jobs do) the stop rests on the context
    being shut down before the woken executor waits again, a race that leaves a node
    spinning after the signal. With it the executor's wake-up always ends the spin.
    """
    for signum in STOP_SIGNALS:
        signal.signal(signum, _raise_stop_signal)


def ignore_stop_signals() -> None:
    """
    Ignore further SIGINT/SIGTERM while shutting down.

    Ctrl-C in a terminal under `ros2 launch` sends SIGINT twice (to the process group,
    then forwarded by launch), and launch escalates to SIGTERM: neither may cut the final
    save or the teardown.
    """
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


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

    SIGINT/SIGTERM raise StopSignal in the main thread (install_stop_signals) while rclpy's
    signal thread shuts the context down; an external shutdown ends the spin with
    ExternalShutdownException, and a callback publishing after it gets an RCLError from
    rcl. Any exception after the context is down is that stop; one while it is still up is
    a real error and propagates. The StopRequest yielded says whether the stop was
    requested, and by which signal.
    """
    stop = StopRequest()
    try:
        yield stop
    except StopSignal as stopped:
        stop.requested, stop.signal_name = True, str(stopped)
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
    install_stop_signals()
    rclpy.init(args=argv)  # installs rclpy's SIGINT and SIGTERM handlers, chained to ours
    node = None
    stop = StopRequest()  # bound even when a signal lands before the with statement binds it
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
        ignore_stop_signals()
        if stop.requested:
            await_signal_shutdown(rclpy.get_default_context())
        if node is not None:
            if stop.signal_name:
                node.get_logger().info(f'stopping on {stop.signal_name}')
            if on_shutdown is not None:
                on_shutdown(node)
            node.destroy_node()
        shutdown_once()
    return 0
