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
