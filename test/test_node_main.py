"""run_node: every way a stop arrives (a signal, a shutdown inside a callback) is a clean exit."""

import signal
import subprocess
import sys
import textwrap

import pytest

# A node whose timer callback sees the context shut down (as SIGINT/SIGTERM does from the
# signal handler) and then publishes, which rcl refuses with an RCLError.
SCRIPT = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String
    from uncal_localizer.ros.node_main import run_node

    class Publisher(Node):
        def __init__(self):
            super().__init__('shutdown_mid_callback')
            self.pub = self.create_publisher(String, 'chatter', 10)
            self.create_timer(0.01, self.tick)

        def tick(self):
            if FAIL_WHILE_RUNNING:
                raise RuntimeError('a real bug')
            rclpy.shutdown()
            self.pub.publish(String(data='too late'))

    FAIL_WHILE_RUNNING = sys.argv[1] == 'bug'
    sys.exit(run_node('probe', 'test node', [], Publisher, ['probe']))
""")


def _run(mode: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', SCRIPT, mode], capture_output=True, text=True,
                          timeout=60)


def test_publish_refused_after_shutdown_exits_cleanly():
    done = _run('shutdown')
    assert done.returncode == 0, done.stderr
    assert 'Traceback' not in done.stderr


def test_an_error_while_running_is_not_disguised():
    done = _run('bug')
    assert done.returncode != 0
    assert 'a real bug' in done.stderr


# Ctrl-C under `ros2 launch`: the terminal's SIGINT, then launch's, while the node is
# shutting down. The second one lands inside on_shutdown (where the structure node saves).
SECOND_SIGINT = textwrap.dedent("""
    import os
    import signal
    import sys
    import rclpy
    from rclpy.node import Node
    from uncal_localizer.ros.node_main import run_node

    class Quitter(Node):
        def __init__(self):
            super().__init__('second_sigint')
            self.create_timer(0.01, lambda: os.kill(os.getpid(), signal.SIGINT))

    def on_shutdown(node):
        os.kill(os.getpid(), signal.SIGINT)
        print('saved after the second SIGINT', flush=True)

    sys.exit(run_node('probe', 'test node', [], Quitter, ['probe'], on_shutdown=on_shutdown))
""")


def test_a_second_sigint_does_not_cut_the_shutdown():
    done = subprocess.run([sys.executable, '-c', SECOND_SIGINT], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert 'saved after the second SIGINT' in done.stdout, (done.stdout, done.stderr)
    assert 'Traceback' not in done.stderr, done.stderr


# A node started the way a shell starts a background job: SIGINT ignored by the parent.
# rclpy's own handlers then only wake the executor, and the stop raced with the context's
# shutdown (a node that sometimes spun on after the signal); run_node's handlers end it.
SPINNER = textwrap.dedent("""
    import sys
    from rclpy.node import Node
    from uncal_localizer.ros.node_main import run_node

    class Spinner(Node):
        def __init__(self):
            super().__init__('spinner')
            self.timer = self.create_timer(0.01, self.ready)

        def ready(self):
            self.timer.cancel()
            print('spinning', flush=True)

    sys.exit(run_node('probe', 'test node', [], Spinner, ['probe']))
""")


@pytest.mark.parametrize('stop_signal', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_stops_the_node_even_when_the_parent_ignored_sigint(stop_signal):
    process = subprocess.Popen([sys.executable, '-c', SPINNER], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert process.stdout.readline() == 'spinning\n'
        process.send_signal(stop_signal)
        process.wait(30)
    finally:
        if process.poll() is None:
            process.kill()
    stderr = process.stderr.read()
    assert process.returncode == 0, stderr
    assert f'stopping on {signal.Signals(stop_signal).name}' in stderr, stderr
    assert 'Traceback' not in stderr, stderr
