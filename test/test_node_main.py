"""run_node: a shutdown that lands inside a callback is a clean stop, not a crash."""

import subprocess
import sys
import textwrap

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
