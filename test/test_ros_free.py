"""Every module outside nodes/ and ros/ imports without rclpy: the core and tools are ROS-free."""

import subprocess
import sys

SCRIPT = """
import importlib, pkgutil, sys
import uncal_localizer
names = [m.name for m in pkgutil.walk_packages(uncal_localizer.__path__, 'uncal_localizer.')
         if not m.name.startswith(('uncal_localizer.nodes', 'uncal_localizer.ros'))]
for name in names:
    importlib.import_module(name)
ros = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))
print(len(names), ros)
sys.exit(1 if ros else 0)
"""


def test_no_module_outside_the_ros_shells_imports_rclpy():
    done = subprocess.run([sys.executable, '-c', SCRIPT], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    imported = int(done.stdout.split()[0])
    assert imported > 60, done.stdout  # the walk found the package's modules
