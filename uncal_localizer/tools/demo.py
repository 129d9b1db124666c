"""
`make demo`: a zooming camera moves through the example room; the live localizer follows.

Simulates detections, publishes them over DDS to the real localizer executable at 30 Hz,
prints a status line each second and a summary, and writes a plot. ``--anonymous-share S``
(``make demo-anonymous``): that share of the landmarks carries no id (id -1, 20 % of them
missed, 20 % clutter added, ``simulation.anonymous``); the localizer associates them by
prediction and the summary scores its ``association`` topic against the simulator's truth.
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import time
from typing import Dict, List, Optional

import numpy as np

from ..detections.frame import DetectionFrame
from ..maps.landmark_map import LandmarkMap, write_params_file
from ..simulation.anonymous import anonymize
from ..simulation.scenarios import build, SimFrame


def _localizer_command(params_file: Path) -> List[str]:
    installed = Path(sys.prefix) / 'lib' / 'uncal_localizer' / 'localizer'
    program = [str(installed)] if installed.is_file() else [
        sys.executable, '-m', 'uncal_localizer.nodes.localizer']
    return program + ['--ros-args', '--params-file', str(params_file)]


def _rotation_error_deg(estimate: np.ndarray, truth: np.ndarray) -> float:
    cos = (np.trace(estimate @ truth.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


class _DemoRun:
    """Publish the scenario at its rate and collect what the localizer answers."""

    def __init__(self, frames: List[SimFrame], rate_hz: float, anonymous: Optional[dict] = None):
        """``anonymous``: per stamp the AnonymousSimFrame to publish instead (or None)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
        from ..detections.anonymous import encode_mixed_pointcloud
        from ..detections.pointcloud import encode_pointcloud

        self.rclpy = rclpy
        rclpy.init()
        self.node = Node('uncal_localizer_demo')
        self.frames = frames
        self.encode = lambda frame: encode_pointcloud(frame, PointCloud2, PointField)
        self.encode_mixed = lambda mixed: encode_mixed_pointcloud(mixed, PointCloud2, PointField)
        self.anonymous = anonymous
        self.associations: Dict[int, np.ndarray] = {}
        if anonymous is not None:
            self.node.create_subscription(DiagnosticArray, 'association',
                                          self._on_association, 50)
        self.publisher = self.node.create_publisher(PointCloud2, 'detections',
                                                    qos_profile_sensor_data)
        self.node.create_subscription(PoseStamped, 'pose', self._on_pose, 50)
        self.node.create_subscription(CameraInfo, 'camera_info', self._on_info, 50)
        self.sent_at: Dict[int, float] = {}
        self.poses: Dict[int, tuple] = {}
        self.focal: Dict[int, float] = {}
        self.next_index = 0
        self.period_s = 1.0 / rate_hz
        self.timer = None

    def _on_pose(self, msg) -> None:
        from scipy.spatial.transform import Rotation
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        p, q = msg.pose.position, msg.pose.orientation
        self.poses[stamp] = (np.array([p.x, p.y, p.z]),
                             Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(),
                             time.monotonic())

    def _on_association(self, msg) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.associations[int(values['stamp_ns'])] = np.array(
                [int(v) for v in values['landmark_ids'].split()], dtype=np.int64)

    def _on_info(self, msg) -> None:
        self.focal[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = msg.k[0]

    def _publish_next(self) -> None:
        if self.next_index >= len(self.frames):
            return
        sim = self.frames[self.next_index]
        if self.anonymous is not None:
            msg = self.encode_mixed(self.anonymous[sim.stamp_ns].detections)
        else:
            msg = self.encode(DetectionFrame(stamp_ns=sim.stamp_ns, frame_id='camera_optical',
                                             ids=sim.ids, pixels=sim.pixels))
        self.sent_at[sim.stamp_ns] = time.monotonic()
        self.publisher.publish(msg)
        self.next_index += 1

    def wait_for_localizer(self, process: subprocess.Popen, timeout_s: float) -> bool:
        """Spin until the localizer subscribes to detections."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and process.poll() is None:
            if self.publisher.get_subscription_count() > 0:
                return True
            self.rclpy.spin_once(self.node, timeout_sec=0.1)
        return False

    def run(self, status) -> None:
        """Publish every frame at the scenario rate, reporting once a second."""
        self.timer = self.node.create_timer(self.period_s, self._publish_next)
        started = time.monotonic()
        next_status = started + 1.0
        drain_until = None
        while True:
            self.rclpy.spin_once(self.node, timeout_sec=0.01)
            now = time.monotonic()
            if now >= next_status:
                status(now - started)
                next_status += 1.0
            if self.next_index >= len(self.frames):
                drain_until = drain_until or now + 1.0
                if now >= drain_until:
                    break

    def close(self) -> None:
        """Destroy the node and shut rclpy down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _summary(frames: List[SimFrame], run: _DemoRun) -> dict:
    errors, rotation_errors, latencies = [], [], []
    for sim in frames:
        got = run.poses.get(sim.stamp_ns)
        if got is None:
            continue
        errors.append(np.linalg.norm(got[0] - sim.truth.camera_position))
        rotation_errors.append(_rotation_error_deg(got[1].T, sim.truth.rotation))
        latencies.append(got[2] - run.sent_at[sim.stamp_ns])
    errors = np.asarray(errors)
    right = wrong = true_total = 0
    for stamp, sim in (run.anonymous or {}).items():
        ids = run.associations.get(stamp)
        if ids is None or len(ids) != len(sim.truth_ids):
            continue
        matched = ids >= 0
        right += int(np.count_nonzero(ids[matched] == sim.truth_ids[matched]))
        wrong += int(np.count_nonzero(ids[matched] != sim.truth_ids[matched]))
        true_total += int(np.count_nonzero(sim.truth_ids >= 0))
    return {'frames': len(frames), 'poses': len(errors),
            'association_right': right, 'association_wrong': wrong,
            'association_true': true_total,
            'availability': len(errors) / max(len(frames), 1),
            'rms_position_m': float(np.sqrt(np.mean(errors ** 2))) if len(errors) else np.nan,
            'median_rotation_deg': float(np.median(rotation_errors)) if rotation_errors
            else np.nan,
            'median_latency_ms': 1e3 * float(np.median(latencies)) if latencies else np.nan,
            'p99_latency_ms': 1e3 * float(np.percentile(latencies, 99)) if latencies
            else np.nan}


def _plot(frames: List[SimFrame], run: _DemoRun, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t0 = frames[0].stamp_ns
    truth = np.array([f.truth.camera_position for f in frames])
    t_truth = np.array([(f.stamp_ns - t0) * 1e-9 for f in frames])
    stamps = sorted(s for s in run.poses if s in run.sent_at)
    estimate = np.array([run.poses[s][0] for s in stamps]).reshape(-1, 3)
    t_est = np.array([(s - t0) * 1e-9 for s in stamps])
    by_stamp = {f.stamp_ns: f for f in frames}
    error = np.array([np.linalg.norm(run.poses[s][0] - by_stamp[s].truth.camera_position)
                      for s in stamps])
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    axes[0].plot(truth[:, 0], truth[:, 1], 'k-', label='truth')
    axes[0].plot(estimate[:, 0], estimate[:, 1], 'r.', markersize=2, label='localizer')
    axes[0].set(title='camera position (top view)', xlabel='x [m]', ylabel='y [m]')
    axes[0].axis('equal')
    axes[0].legend()
    axes[1].semilogy(t_est, np.maximum(error, 1e-4), 'r.', markersize=2)
    axes[1].set(title='position error', xlabel='time [s]', ylabel='error [m]')
    axes[2].plot(t_truth, [f.truth.intrinsics.fx for f in frames], 'k-', label='true fx')
    focal_stamps = sorted(s for s in run.focal if s in by_stamp)
    axes[2].plot([(s - t0) * 1e-9 for s in focal_stamps], [run.focal[s] for s in focal_stamps],
                 'r.', markersize=2, label='estimated fx')
    axes[2].set(title='focal length (zoom)', xlabel='time [s]', ylabel='fx [px]')
    axes[2].legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def main(argv=None) -> int:
    """Run the demo; return 0 when the localizer tracked the camera."""
    parser = argparse.ArgumentParser(prog='demo', description=__doc__.strip().split('\n')[0])
    parser.add_argument('--scenario', default='smooth_zoom')
    parser.add_argument('--duration', type=float, default=20.0, help='seconds to simulate')
    parser.add_argument('--out', type=Path, default=Path('demo_out'))
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--anonymous-share', type=float, default=None, metavar='S',
                        help='share of the landmarks without ids (0..1; default: none)')
    args = parser.parse_args(argv)
    if args.anonymous_share is not None and not 0.0 < args.anonymous_share <= 1.0:
        parser.error(f'--anonymous-share must be in (0, 1]; got {args.anonymous_share}')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    args.out.mkdir(parents=True, exist_ok=True)

    scenario = build(args.scenario, duration_s=args.duration)
    frames = list(scenario.frames(args.seed))
    params_file = args.out / 'map.yaml'
    the_map, anonymous = scenario.landmark_map, None
    if args.anonymous_share is not None:
        rng = np.random.default_rng([args.seed, 19])
        chosen = np.sort(rng.choice(the_map.ids, max(1, int(round(
            args.anonymous_share * len(the_map.ids)))), replace=False))
        the_map = LandmarkMap(the_map.ids, the_map.positions, the_map.frame_id, the_map.tags,
                              anonymous_ids=chosen)
        anonymous = {f.stamp_ns: anonymize(f, rng, chosen, scenario.image_size,
                                           sigma_px=scenario.sigma_px,
                                           frame_id='camera_optical') for f in frames}
    write_params_file(str(params_file), the_map,
                      extra={'image_width': scenario.image_size[0],
                             'image_height': scenario.image_size[1]})
    print(f'demo: {scenario.description}; {len(frames)} frames at {scenario.rate_hz:g} Hz, '
          f'{len(scenario.landmark_map)} landmarks; map {params_file}')
    log_path = args.out / 'localizer.log'
    with open(log_path, 'w') as log:
        process = subprocess.Popen(_localizer_command(params_file), stdout=log,
                                   stderr=subprocess.STDOUT)
        run = _DemoRun(frames, scenario.rate_hz, anonymous)
        try:
            if not run.wait_for_localizer(process, 30.0):
                print(f'demo: the localizer did not come up; see {log_path}', file=sys.stderr)
                return 1

            def status(elapsed: float) -> None:
                sent = run.next_index
                latest = max(run.poses) if run.poses else None
                line = f't={elapsed:5.1f}s sent {sent:4d} poses {len(run.poses):4d}'
                if latest is not None:
                    truth = next(f for f in frames if f.stamp_ns == latest).truth
                    error = np.linalg.norm(run.poses[latest][0] - truth.camera_position)
                    fx = run.focal.get(latest, np.nan)
                    line += (f' | error {100 * error:6.2f} cm | fx {fx:6.1f} px '
                             f'(true {truth.intrinsics.fx:6.1f})')
                print(line, flush=True)
            run.run(status)
            summary = _summary(frames, run)
            _plot(frames, run, args.out / 'demo.png')
        finally:
            run.close()
            process.terminate()
            process.wait(15)
    print(f"demo: {summary['frames']} frames, {summary['poses']} poses "
          f"(availability {100 * summary['availability']:.1f} %), RMS position error "
          f"{100 * summary['rms_position_m']:.2f} cm, median rotation error "
          f"{summary['median_rotation_deg']:.3f} deg, latency median "
          f"{summary['median_latency_ms']:.2f} ms / p99 {summary['p99_latency_ms']:.2f} ms")
    if anonymous is not None:
        right, wrong = summary['association_right'], summary['association_wrong']
        true = max(summary['association_true'], 1)
        print(f'demo: {len(the_map.anonymous_ids)} of {len(the_map)} landmarks anonymous; '
              f'associations {right} right, {wrong} wrong '
              f'({100 * right / max(right + wrong, 1):.2f} % correct), '
              f'{100 * right / true:.1f} % of the true anonymous detections associated')
    print(f"demo: plot {args.out / 'demo.png'}, localizer log {log_path}")
    return 0 if summary['availability'] > 0.5 else 1


if __name__ == '__main__':
    sys.exit(main())
