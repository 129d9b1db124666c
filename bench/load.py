"""
Overload of the live localizer: 30-landmark detections at 1 kHz into the real executable.

Does the node keep up, or drop the oldest input per its QoS (keep-last depth
detection_queue_depth, best effort) instead of queueing without bound? Prints the share
of frames answered, p50/p99 latency of the poses received, the node's RSS (VmRSS from
/proc/PID/status) at the start and the end, and the node's own frame counter.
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


def _rss_kib(pid: int) -> int:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    return -1


def measure(rate_hz: float, seconds: float, landmarks: int = 30, seed: int = 0) -> dict:
    """Publish at ``rate_hz`` for ``seconds``; return answered share, latency and RSS."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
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
    folder = Path(tempfile.mkdtemp(prefix='uncal_load_'))
    write_params_file(str(folder / 'map.yaml'), LandmarkMap.from_parameters(
        ids.tolist(), scene.points_world.reshape(-1).tolist()),
        extra={'image_width': 640, 'image_height': 480})
    installed = Path(sys.prefix) / 'lib' / 'uncal_localizer' / 'localizer'
    process = subprocess.Popen([str(installed), '--ros-args', '--params-file',
                                str(folder / 'map.yaml')], stdout=subprocess.DEVNULL,
                               stderr=subprocess.STDOUT)
    rclpy.init()
    node = Node('load_bench')
    sent, received, diags = {}, {}, []
    node.create_subscription(PoseStamped, 'pose', lambda msg: received.setdefault(
        msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, time.perf_counter()), 1000)
    node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    publisher = node.create_publisher(PointCloud2, 'detections', qos_profile_sensor_data)
    # A pool of pre-encoded messages; only the stamp changes per frame.
    pool = [encode_pointcloud(DetectionFrame(stamp_ns=1, frame_id='camera', ids=ids,
                                             pixels=scene.noisy_pixels(rng, 0.5)),
                              PointCloud2, PointField) for _ in range(50)]
    try:
        deadline = time.monotonic() + 30.0
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        for index in range(20):  # warm-up at 30 Hz until the node answers
            msg = pool[index % len(pool)]
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1, index
            publisher.publish(msg)
            rclpy.spin_once(node, timeout_sec=1 / 30)
        rss_start = _rss_kib(process.pid)
        count = int(seconds * rate_hz)
        start = time.perf_counter()
        rss_samples = []
        for index in range(count):
            due = start + index / rate_hz
            while True:  # pacing the publisher, not synchronisation
                now = time.perf_counter()
                if now >= due:
                    break
                rclpy.spin_once(node, timeout_sec=due - now)
            msg = pool[index % len(pool)]
            stamp = 10**9 * 10 + index * 10**6
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            sent[stamp] = time.perf_counter()
            publisher.publish(msg)
            if index % int(rate_hz) == 0:
                rss_samples.append(_rss_kib(process.pid))
        elapsed = time.perf_counter() - start
        drain = time.perf_counter() + 2.0
        while time.perf_counter() < drain:
            rclpy.spin_once(node, timeout_sec=0.05)
        rss_end = _rss_kib(process.pid)
        alive = process.poll() is None
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        process.terminate()
        process.wait(15)
    latency = np.array([received[s] - sent[s] for s in sent if s in received]) * 1e3
    frames_seen = None
    for array in reversed(diags):
        values = {kv.key: kv.value for kv in array.status[0].values}
        if 'frames' in values:
            frames_seen = int(values['frames'])
            break
    return {'rate_hz': rate_hz, 'seconds': seconds, 'sent': len(sent),
            'achieved_rate_hz': len(sent) / elapsed, 'answered': len(latency),
            'answered_share': len(latency) / max(len(sent), 1),
            'node_frames_processed': frames_seen,
            'p50_ms': float(np.percentile(latency, 50)) if len(latency) else None,
            'p99_ms': float(np.percentile(latency, 99)) if len(latency) else None,
            'max_ms': float(latency.max()) if len(latency) else None,
            'rss_start_kib': rss_start, 'rss_end_kib': rss_end,
            'rss_max_kib': max(rss_samples + [rss_end]), 'alive_at_end': alive}


def main(argv=None) -> int:
    """Print the load section; write bench_out/load.json."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--out', type=Path, default=Path('bench_out'))
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 80))
    r = measure(args.rate, args.seconds)
    print(f"\n## Localizer node under load ({r['rate_hz']:g} Hz x {r['seconds']:g} s, "
          '30 landmarks, localhost DDS)\n')
    print('| sent | achieved rate | answered | node processed | p50 ms | p99 ms | max ms | '
          'RSS start | RSS end | RSS max | alive |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')

    def ms(value):
        return 'n/a' if value is None else f'{value:.1f}'
    print(f"| {r['sent']} | {r['achieved_rate_hz']:.0f} Hz | {r['answered']} "
          f"({100 * r['answered_share']:.1f} %) | {r['node_frames_processed']} | "
          f"{ms(r['p50_ms'])} | {ms(r['p99_ms'])} | {ms(r['max_ms'])} | "
          f"{r['rss_start_kib'] / 1024:.1f} MiB | {r['rss_end_kib'] / 1024:.1f} MiB | "
          f"{r['rss_max_kib'] / 1024:.1f} MiB | {r['alive_at_end']} |")
    args.out.mkdir(exist_ok=True)
    (args.out / 'load.json').write_text(json.dumps(r, indent=2))
    return 0 if r['alive_at_end'] else 1


if __name__ == '__main__':
    sys.exit(main())
