"""
End-to-end latency of the live localizer: detections published -> pose received.

Starts the real executable, publishes 30-landmark detections at 30 Hz and 200 Hz over DDS
(localhost), and prints p50/p99 latency and the share of frames answered. The peer is an
rclpy node that answers each PointCloud2 with an empty PoseStamped of the same stamp: the
floor of the rclpy/DDS round trip on this machine, measured in the same run. Each row says
the OPENBLAS_NUM_THREADS the answering process ran with ('default': unset, a thread per
core); the localizer executable sets 1 unless the environment names a count.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np


ECHO_NODE = """
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

rclpy.init()
node = rclpy.create_node('latency_echo')
publisher = node.create_publisher(PoseStamped, 'pose', 10)

def answer(msg):
    reply = PoseStamped()
    reply.header = msg.header
    publisher.publish(reply)

node.create_subscription(PointCloud2, 'detections', answer, qos_profile_sensor_data)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
"""


def _localizer(params: Path) -> subprocess.Popen:
    installed = Path(sys.prefix) / 'lib' / 'uncal_localizer' / 'localizer'
    return subprocess.Popen([str(installed), '--ros-args', '--params-file', str(params)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)


def _echo(params: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-c', ECHO_NODE], stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)


def _blas_threads(pid: int) -> str:
    """
    Return the BLAS thread count the process runs with: its OPENBLAS_NUM_THREADS, or 'default'.

    Read from /proc/PID/environ, the environment the process was (re-)executed with, so
    it shows what the localizer executable chose (nodes/executables.py), not what was given.
    """
    try:
        raw = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
    except OSError:
        return '?'
    found = dict(item.decode(errors='replace').split('=', 1) for item in raw if b'=' in item)
    return found.get('OPENBLAS_NUM_THREADS', 'default')


def measure(rate_hz: float, seconds: float, landmarks: int = 30, seed: int = 0,
            mode: str = 'tracking', echo: bool = False) -> dict:
    """
    Publish at rate_hz for `seconds` and return latency statistics in milliseconds.

    ``echo``: answer with the echo node instead of the localizer (mode is then 'echo').
    """
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2, PointField

    from uncal_localizer.core.synthetic import random_scene
    from uncal_localizer.detections.frame import DetectionFrame
    from uncal_localizer.detections.pointcloud import encode_pointcloud
    from uncal_localizer.maps.landmark_map import LandmarkMap, write_params_file

    rng = np.random.default_rng(seed)
    scene = random_scene(rng, landmarks)
    ids = np.arange(1, landmarks + 1)
    folder = Path(tempfile.mkdtemp(prefix='uncal_latency_'))
    write_params_file(str(folder / 'map.yaml'), LandmarkMap.from_parameters(
        ids.tolist(), scene.points_world.reshape(-1).tolist()),
        extra={'image_width': 640, 'image_height': 480, 'mode': mode})
    process = (_echo if echo else _localizer)(folder / 'map.yaml')
    rclpy.init()
    node = Node('latency_bench')
    sent, received = {}, {}
    node.create_subscription(PoseStamped, 'pose', lambda msg: received.setdefault(
        msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, time.perf_counter()), 100)
    publisher = node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    try:
        deadline = time.monotonic() + 30.0
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        count = int(seconds * rate_hz)
        # Capture stamps advance at the publishing rate, as a camera's would: the tracker
        # treats a gap of more than max_gap_s as a lost track and starts cold.
        messages = [encode_pointcloud(DetectionFrame(
            stamp_ns=10**9 + round(i * 1e9 / rate_hz), frame_id='camera', ids=ids,
            pixels=scene.noisy_pixels(rng, 0.5)), PointCloud2, PointField)
            for i in range(count + 20)]
        # 20 warm-up frames, then the measured ones at the requested rate.
        start = time.perf_counter()
        for index, msg in enumerate(messages):
            due = start + index / rate_hz
            while time.perf_counter() < due:
                rclpy.spin_once(node, timeout_sec=max(0.0, due - time.perf_counter()))
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            sent[stamp] = time.perf_counter()
            publisher.publish(msg)
        drain = time.perf_counter() + 1.0
        while time.perf_counter() < drain:
            rclpy.spin_once(node, timeout_sec=0.05)
        blas = _blas_threads(process.pid)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        process.terminate()
        process.wait(15)
    measured = sorted(sent)[20:]
    latency = np.array([received[s] - sent[s] for s in measured if s in received]) * 1e3
    return {'mode': 'echo' if echo else mode, 'rate_hz': rate_hz, 'frames': len(measured),
            'answered': len(latency), 'blas_threads': blas,
            'p50_ms': float(np.percentile(latency, 50)) if len(latency) else None,
            'p99_ms': float(np.percentile(latency, 99)) if len(latency) else None}


def main(argv=None) -> int:
    """Print latency (default: both modes at 30 Hz and 200 Hz); write OUT/node_latency.json."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--out', type=Path, default=Path('bench_out'))
    parser.add_argument('--modes', nargs='+', choices=('tracking', 'frame'),
                        default=['tracking', 'frame'])
    parser.add_argument('--rates', nargs='+', type=float, default=[30.0, 200.0],
                        help='publishing rates in Hz (default 30 200)')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 80))
    results = [measure(rate, args.seconds, mode=mode) for mode in args.modes
               for rate in args.rates]
    floor = {rate: measure(rate, args.seconds, echo=True) for rate in args.rates}
    print('\n## Localizer node: end-to-end latency (30 landmarks, localhost DDS)\n')
    print('| mode | rate | OPENBLAS_NUM_THREADS | frames | answered | p50 ms | p99 ms | '
          'p50 / echo p50 | target |')
    print('|---|---|---|---|---|---|---|---|---|')
    for r in results + list(floor.values()):
        base = floor[r['rate_hz']]['p50_ms']
        ratio = f"{r['p50_ms'] / base:.1f}" if r['p50_ms'] and base else '-'
        target = 'floor' if r['mode'] == 'echo' else 'p50 <= 3, p99 <= 10'
        print(f"| {r['mode']} | {r['rate_hz']:g} Hz | {r['blas_threads']} | {r['frames']} | "
              f"{r['answered']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | {ratio} | {target} |")
    args.out.mkdir(exist_ok=True)
    (args.out / 'node_latency.json').write_text(
        json.dumps(results + list(floor.values()), indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
