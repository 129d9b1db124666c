"""
Structure node: detections + known camera poses in, a triangulated landmark map out.

Sec. 2.2 of the paper (structure from known poses, unknown internals) as a ROS 2 node:
each detection message is paired with the camera pose interpolated at its stamp, kept as
a keyframe when it adds something (``uncal_localizer.mapping.MapBuilder``), and the ready
landmarks are triangulated periodically on a worker thread, never in a callback. The map
is written in the params format the localizer loads. Topics, services and parameters are
listed by ``structure --help``. A managed (lifecycle) node: configure loads the saved
state and the known map (a bad one fails the transition with its message), activate
subscribes, deactivate pauses, cleanup saves and releases; autostart by default. With
``write_anonymous_index`` the map is written with its landmarks anonymous and the
invariants index beside it (``anonymous_index.write_index``, rebuilt only when the landmarks
changed): mapped with ids (tags), localized later from detections without them (issue 19).
"""

from collections import deque
from dataclasses import replace
import os
import sys
import threading
import time
from typing import Deque, Dict, List

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
import numpy as np
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from ..core.rotations import rotation_to_quaternion
from ..core.structure import STRUCTURE_DISTORTIONS
from ..detections.errors import MalformedMessageError
from ..detections.frame import DetectionFrame
from ..detections.pointcloud import decode_pointcloud
from ..mapping import (camera_pose_from_position_quaternion, MapBuilder, MapBuilderConfig,
                       MappingError, PoseBuffer, solve_job, write_state)
from ..maps.anonymous_index import write_index
from ..maps.landmark_map import LandmarkMap, MapError, write_params_file
from ..nav.parameters import LIFECYCLE_PARAMETERS
from ..parameters import ParameterSpec
from ..ros import conversions
from ..ros.lifecycle import ManagedNode
from ..ros.node_main import run_node
from ..ros.parameters import declare_all, read_parameters

STRUCTURE_PARAMETERS = (
    ParameterSpec('map_frame', 'map', 'Frame of the camera poses and of the landmarks.',
                  read_only=True),
    ParameterSpec('map_file', '', 'Landmark map params file written by ~/save_map, the '
                  'autosave and at shutdown (atomically; the format the localizer loads). '
                  'Empty: no map file.', read_only=True),
    ParameterSpec('state_file', '', 'File (npz) of the accumulated keyframes and estimates, '
                  'saved with the map and reloaded at start so a restart loses nothing. '
                  'Empty: no state kept.', read_only=True),
    ParameterSpec('known_map_file', '', 'Params file of landmarks known in advance: kept '
                  'fixed (never moved) and written into the map. Empty: none.',
                  read_only=True),
    ParameterSpec('write_anonymous_index', False, 'Write the map with every landmark anonymous '
                  '(landmarks.all_anonymous) and the invariants index of it beside map_file '
                  '(<map>.index.npz, as the anonymous_index tool; rebuilt when the landmarks '
                  'change), for a localizer whose detections carry no ids.', read_only=True),
    ParameterSpec('model', 'free', 'Camera internals: free (unknown, different in every '
                  'view: the paper), shared (unknown, the same in every view), calibrated '
                  '(given by intrinsics).', choices=('free', 'shared', 'calibrated'),
                  read_only=True),
    ParameterSpec('intrinsics', (), 'fx, fy, u0, v0 in pixels: required by model '
                  'calibrated, a starting point otherwise.', array='double', read_only=True),
    ParameterSpec('distortion', 'none', 'Lens distortion to estimate with the internals in '
                  'every solve: none (pinhole, or a known lens), radial1 (plumb_bob k1), '
                  "radial2 (k1, k2), or fisheye1 / fisheye2 (the equidistant lens's k1 / "
                  'k1, k2, for wide lenses); per view with model free.',
                  choices=STRUCTURE_DISTORTIONS, read_only=True),
    ParameterSpec('distortion_model', 'plumb_bob', 'Model of distortion_coefficients: '
                  'plumb_bob, rational_polynomial or equidistant, as CameraInfo.',
                  choices=('plumb_bob', 'rational_polynomial', 'equidistant'),
                  read_only=True),
    ParameterSpec('distortion_coefficients', (), 'Known lens distortion D of a calibration '
                  '(with its K in intrinsics): detections are undistorted as they arrive. '
                  'Empty: none known.', array='double', read_only=True),
    ParameterSpec('min_views', 3, 'Keyframes a landmark needs before it is triangulated.',
                  low=2, high=1000, read_only=True),
    ParameterSpec('min_baseline_deg', 5.0, 'Least angle two keyframe centres must subtend '
                  'at a landmark for it to be ready and exported.', low=0.0, high=90.0,
                  read_only=True),
    ParameterSpec('pose_tolerance_s', 0.05, 'A detection is paired with the camera pose '
                  'interpolated between the two poses bracketing its stamp, each within '
                  'this many seconds; otherwise it is rejected and counted.', low=0.0,
                  high=10.0, read_only=True),
    ParameterSpec('triangulate_period_s', 2.0, 'Period of the triangulation of the ready '
                  'landmarks (on a worker thread).', low=0.01, high=3600.0, read_only=True),
    ParameterSpec('autosave_period_s', 30.0, 'Period of the automatic save of map_file and '
                  'state_file; 0 disables it.', low=0.0, high=86400.0, read_only=True),
    ParameterSpec('max_views_per_landmark', 20, 'Most spread keyframes used per landmark in '
                  'one triangulation (bounds the work).', low=2, high=1000, read_only=True),
    ParameterSpec('max_views_per_call', 60, 'Most views in one triangulation call.', low=2,
                  high=10000, read_only=True),
    ParameterSpec('keyframe_min_translation_m', 0.05, 'A view is a new keyframe when the '
                  'camera moved this far from every keyframe (or turned enough, or sees a '
                  'new landmark).', low=0.0, high=100.0, read_only=True),
    ParameterSpec('keyframe_min_rotation_deg', 5.0, 'A view is a new keyframe when the '
                  'camera turned this much from every keyframe (or moved enough).', low=0.0,
                  high=180.0, read_only=True),
    ParameterSpec('max_keyframes', 5000, 'Keyframes kept at most; later views are refused.',
                  low=3, high=1000000, read_only=True),
    ParameterSpec('queue_depth', 100, 'Queue depth of the detections and camera_pose '
                  'subscriptions (best effort, matching sensor publishers).', low=1,
                  high=10000, read_only=True),
)

# Detections waiting for a camera pose newer than their stamp; older ones are rejected.
MAX_PENDING = 200
POSE_HORIZON_NS = 60_000_000_000
MIN_MARKER_SCALE_M = 0.01
FIXED_COLOUR = (0.2, 0.4, 1.0)
ESTIMATED_COLOUR = (0.1, 0.9, 0.2)
WORKER_JOIN_TIMEOUT_S = 60.0


def builder_config(params: Dict) -> MapBuilderConfig:
    """Return the MapBuilderConfig of the node parameters (MappingError when inconsistent)."""
    intrinsics = params['intrinsics']
    if intrinsics and len(intrinsics) != 4:
        raise MappingError(f'intrinsics must be 4 values fx, fy, u0, v0; got {intrinsics}')
    return MapBuilderConfig(
        model=params['model'], min_views=params['min_views'],
        min_baseline_deg=params['min_baseline_deg'],
        max_views_per_landmark=params['max_views_per_landmark'],
        max_views_per_call=params['max_views_per_call'],
        keyframe_min_translation_m=params['keyframe_min_translation_m'],
        keyframe_min_rotation_deg=params['keyframe_min_rotation_deg'],
        max_keyframes=params['max_keyframes'],
        intrinsics=tuple(intrinsics) if intrinsics else None,
        distortion=params['distortion'], distortion_model=params['distortion_model'],
        distortion_coefficients=tuple(params['distortion_coefficients']))


def load_known_map(path: str, node_name: str) -> LandmarkMap:
    """Load a known map params file written for this node, the localizer or everyone."""
    if not os.path.isfile(path):
        raise MapError(f'known_map_file {path} does not exist')
    try:
        return LandmarkMap.from_params_file(path, node_name)
    except MapError as error:
        if 'no ros__parameters' not in str(error):
            raise
    return LandmarkMap.from_params_file(path, 'localizer')


def covariance_ellipsoid(covariance: np.ndarray, sigmas: float = 3.0) -> tuple:
    """
    Return (quaternion x, y, z, w, diameters (3,)) of the ``sigmas`` ellipsoid.

    Axes from the eigen-decomposition (eigenvectors as the columns of a right-handed
    rotation); a diameter is 2 * sigmas * sqrt(eigenvalue), at least MIN_MARKER_SCALE_M.
    """
    covariance = np.asarray(covariance, dtype=float)
    if covariance.shape != (3, 3) or not np.isfinite(covariance).all():
        return np.array([0.0, 0.0, 0.0, 1.0]), np.full(3, MIN_MARKER_SCALE_M)
    values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 2] = -vectors[:, 2]
    diameters = 2.0 * sigmas * np.sqrt(np.clip(values, 0.0, None))
    return rotation_to_quaternion(vectors), np.maximum(diameters, MIN_MARKER_SCALE_M)


class _Stats:
    """Counters reported on /diagnostics."""

    def __init__(self) -> None:
        self.detections = 0
        self.malformed = 0
        self.empty = 0
        self.paired = 0
        self.rejected_pose = 0
        self.poses = 0
        self.bad_poses = 0
        self.saves = 0
        self.save_failures = 0
        self.last_pose_rejection = ''
        self.last_error = ''
        self.last_triangulation_s = 0.0
        self.last_triangulation_views = 0
        self.last_triangulation_landmarks = 0


class StructureNode(ManagedNode):
    """Pair detections with camera poses, keep keyframes, triangulate, publish and save."""

    def __init__(self, **kwargs):
        """Declare the parameters; configure (or autostart) does the rest."""
        super().__init__('structure', **kwargs)
        declare_all(self, STRUCTURE_PARAMETERS)
        self.params = None
        self.builder = None
        self.stats = _Stats()
        self._lock = threading.Lock()
        self._save_lock = threading.Lock()
        self._worker = None
        self._handles = []
        self._lifecycle_pubs = []
        self._service = None
        self._pending: Deque[DetectionFrame] = deque()
        self._indexed = None  # (ids, positions) of the last index written

    # ----------------------------------------------------------- lifecycle
    def configure(self) -> None:
        """Read the parameters, restore the saved state, load the known map, start the worker."""
        self.params = read_parameters(self, STRUCTURE_PARAMETERS)
        builder = MapBuilder(builder_config(self.params))
        if self.params['state_file'] and os.path.exists(self.params['state_file']):
            builder.load_state(self.params['state_file'])
            self.get_logger().info(
                f'restored {len(builder.keyframes)} keyframes and '
                f"{len(builder.determined())} landmarks from {self.params['state_file']}")
        if self.params['known_map_file']:
            builder.set_fixed(load_known_map(self.params['known_map_file'], self.get_name()))
        self.builder = builder
        self.stats = _Stats()
        self.poses = PoseBuffer(int(round(self.params['pose_tolerance_s'] * 1e9)),
                                POSE_HORIZON_NS)
        self._pending = deque()
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.marker_pub = self.create_lifecycle_publisher(MarkerArray, 'landmarks', latched)
        self.diag_pub = self.create_lifecycle_publisher(DiagnosticArray, '/diagnostics', 10)
        self._lifecycle_pubs = [self.marker_pub, self.diag_pub]
        self._service = self.create_service(Trigger, '~/save_map', self._on_save_map)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._want_triangulation = threading.Event()
        self._want_autosave = threading.Event()
        self._worker = threading.Thread(target=self._work, name='structure_worker',
                                        daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"mapping with model '{self.params['model']}', {len(self.builder.fixed)} fixed "
            f"landmarks, map_file '{self.params['map_file']}'")

    def activate(self) -> None:
        """Subscribe to detections and camera poses; start the periodic work."""
        qos = QoSProfile(depth=self.params['queue_depth'],
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        self._handles = [
            self.create_subscription(PointCloud2, 'detections', self._on_detections, qos),
            self.create_subscription(PoseStamped, 'camera_pose', self._on_camera_pose, qos),
            self.create_timer(self.params['triangulate_period_s'],
                              self._request_triangulation),
            self.create_timer(1.0, self._publish_diagnostics),
        ]
        if self.params['autosave_period_s'] > 0:
            self._handles.append(self.create_timer(self.params['autosave_period_s'],
                                                   self._request_autosave))
        self._publish_markers()

    def deactivate(self) -> None:
        """Stop listening and the periodic work; the keyframes are kept."""
        self.destroy_handles(self._handles)
        self._handles = []

    def cleanup(self) -> None:
        """Stop the worker, save, and release everything configure created."""
        self.deactivate()
        if self.builder is not None:
            _, message = self.close()
            self.get_logger().info(f'cleanup: {message}')
        for publisher in self._lifecycle_pubs:
            self.destroy_lifecycle_publisher(publisher)
        self._lifecycle_pubs = []
        if self._service is not None:
            self.destroy_service(self._service)
            self._service = None
        self.builder = None

    # ----------------------------------------------------------- callbacks
    def _on_camera_pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        try:
            pose = camera_pose_from_position_quaternion(
                conversions.stamp_to_ns(msg.header.stamp), (p.x, p.y, p.z),
                (q.x, q.y, q.z, q.w))
        except MappingError as error:
            self.stats.bad_poses += 1
            self.get_logger().warning(f'camera_pose ignored: {error}',
                                      throttle_duration_sec=5.0)
            return
        if msg.header.frame_id and msg.header.frame_id != self.params['map_frame']:
            self.stats.bad_poses += 1
            self.get_logger().warning(
                f"camera_pose in frame '{msg.header.frame_id}' ignored: expected "
                f"'{self.params['map_frame']}'", throttle_duration_sec=5.0)
            return
        self.stats.poses += 1
        self.poses.add(pose)
        self._drain()

    def _on_detections(self, msg: PointCloud2) -> None:
        self.stats.detections += 1
        try:
            frame = decode_pointcloud(msg)
        except MalformedMessageError as error:
            self.stats.malformed += 1
            self.stats.last_error = f'malformed detections: {error}'
            self.get_logger().warning(self.stats.last_error, throttle_duration_sec=5.0)
            return
        if len(frame.ids) == 0:
            self.stats.empty += 1
            return
        self._pending.append(frame)
        while len(self._pending) > MAX_PENDING:
            self._reject(self._pending.popleft(), 'no camera pose arrived for it')
        self._drain()

    def _drain(self) -> None:
        """Pair the pending detections whose stamp the buffered poses now cover."""
        waiting: Deque[DetectionFrame] = deque()
        while self._pending:
            frame = self._pending.popleft()
            pose, reason = self.poses.pose_at(frame.stamp_ns)
            if pose is None:
                if reason.startswith('after') or reason.startswith('no camera pose'):
                    waiting.append(frame)
                else:
                    self._reject(frame, reason)
                continue
            self.stats.paired += 1
            with self._lock:
                self.builder.add_view(frame.stamp_ns, pose.rotation, pose.translation,
                                      frame.ids, frame.pixels, frame.sigmas)
        self._pending = waiting

    def _reject(self, frame: DetectionFrame, reason: str) -> None:
        self.stats.rejected_pose += 1
        self.stats.last_pose_rejection = reason
        self.get_logger().debug(f'detections at {frame.stamp_ns} ns rejected: {reason}')

    def _request_triangulation(self) -> None:
        self._want_triangulation.set()
        self._wake.set()

    def _request_autosave(self) -> None:
        self._want_autosave.set()
        self._wake.set()

    def _on_save_map(self, request: Trigger.Request, response: Trigger.Response):
        response.success, response.message = self.save()
        return response

    # -------------------------------------------------------------- worker
    def _work(self) -> None:
        """Triangulate and autosave when asked, off the executor thread."""
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                break
            if self._want_triangulation.is_set():
                self._want_triangulation.clear()
                self.triangulate_once()
            if self._want_autosave.is_set():
                self._want_autosave.clear()
                ok, message = self.save()
                if not ok and self.params['map_file']:
                    self.get_logger().warning(f'autosave: {message}',
                                              throttle_duration_sec=30.0)

    def triangulate_once(self) -> bool:
        """Plan under the lock, solve outside it, apply under it; return whether it ran."""
        with self._lock:
            job = self.builder.plan_triangulation()
        if job is None:
            return False
        result, error, duration = solve_job(job)
        with self._lock:
            report = self.builder.apply_result(job, result, error, duration)
            determined = len(self.builder.determined())
        self.stats.last_triangulation_s = duration
        self.stats.last_triangulation_views = report.views
        self.stats.last_triangulation_landmarks = report.attempted
        if error:
            self.stats.last_error = f'triangulation: {error}'
            self.get_logger().warning(self.stats.last_error, throttle_duration_sec=10.0)
        self.get_logger().info(
            f'triangulated {report.determined}/{report.attempted} landmarks from '
            f'{report.views} views in {duration:.2f} s; {determined} in the map')
        self._publish_markers()
        return True

    # ------------------------------------------------------------- outputs
    def save(self) -> tuple:
        """Write map_file and state_file atomically; return (success, message)."""
        with self._save_lock:
            with self._lock:
                landmark_map = self.builder.to_landmark_map(self.params['map_frame'])
                arrays = self.builder.state_arrays() if self.params['state_file'] else None
            messages = []
            try:
                if arrays is not None:
                    write_state(self.params['state_file'], arrays)
                    messages.append(f"state {self.params['state_file']}")
                if not self.params['map_file']:
                    return bool(arrays is not None), ('map_file is not set; ' +
                                                      ', '.join(messages or ['nothing saved']))
                if len(landmark_map) == 0:
                    return False, 'no landmark determined yet; map not written'
                if self.params['write_anonymous_index']:
                    landmark_map = replace(landmark_map, anonymous_ids=landmark_map.ids)
                write_params_file(self.params['map_file'], landmark_map)
                if self.params['write_anonymous_index']:
                    messages.append(self._write_index(landmark_map))
            except (OSError, MapError, ValueError) as error:
                self.stats.save_failures += 1
                self.stats.last_error = f'save failed: {error}'
                return False, self.stats.last_error
            self.stats.saves += 1
            messages.insert(0, f"{len(landmark_map)} landmarks to {self.params['map_file']}")
            return True, 'wrote ' + ', '.join(messages)

    def _write_index(self, landmark_map: LandmarkMap) -> str:
        """Write the index of ``landmark_map`` beside map_file unless it is unchanged."""
        indexed = self._indexed
        if (indexed is not None and np.array_equal(indexed[0], landmark_map.ids)
                and np.array_equal(indexed[1], landmark_map.positions)):
            return 'index unchanged'
        path, index = write_index(landmark_map, self.params['map_file'])
        self._indexed = (landmark_map.ids.copy(), landmark_map.positions.copy())
        return f'index {path} ({len(index.groups)} groups, {index.build_seconds:.2f} s)'

    def _publish_markers(self) -> None:
        with self._lock:
            estimated = self.builder.determined()
            fixed = dict(self.builder.fixed)
        array = MarkerArray()
        clear = Marker(action=Marker.DELETEALL)
        clear.header.frame_id = self.params['map_frame']
        array.markers.append(clear)
        stamp = self.get_clock().now().to_msg()
        items: List[tuple] = [(i, e.position, e.covariance, ESTIMATED_COLOUR)
                              for i, e in estimated.items()]
        items += [(i, p, None, FIXED_COLOUR) for i, p in fixed.items()]
        for landmark_id, position, covariance, colour in items:
            array.markers.extend(self._landmark_markers(landmark_id, position, covariance,
                                                        colour, stamp))
        if not self.context.ok():
            return
        try:
            self.marker_pub.publish(array)
        except RuntimeError as error:  # the context shut down meanwhile (rclpy RCLError)
            self.stats.last_error = f'landmarks not published: {error}'

    def _landmark_markers(self, landmark_id: int, position, covariance, colour,
                          stamp) -> tuple:
        quaternion, scale = covariance_ellipsoid(
            covariance if covariance is not None else np.zeros((3, 3)))
        sphere = Marker(ns='landmarks', id=int(landmark_id), type=Marker.SPHERE,
                        action=Marker.ADD)
        sphere.header.frame_id = self.params['map_frame']
        sphere.header.stamp = stamp
        sphere.pose = conversions.pose_message(position, quaternion)
        sphere.scale.x, sphere.scale.y, sphere.scale.z = (float(s) for s in scale)
        sphere.color.r, sphere.color.g, sphere.color.b = colour
        sphere.color.a = 0.6
        label = Marker(ns='labels', id=int(landmark_id), type=Marker.TEXT_VIEW_FACING,
                       action=Marker.ADD, text=str(int(landmark_id)))
        label.header = sphere.header
        label.pose = conversions.pose_message(
            np.asarray(position) + np.array([0.0, 0.0, 0.5 * float(scale[2]) + 0.05]),
            (0.0, 0.0, 0.0, 1.0))
        label.scale.z = 0.1
        label.color.r = label.color.g = label.color.b = label.color.a = 1.0
        return sphere, label

    def _publish_diagnostics(self) -> None:
        with self._lock:
            keyframes = len(self.builder.keyframes)
            determined = len(self.builder.determined())
            seen = self.builder.landmarks_seen
            waiting = len(self.builder.ready_ids())
            counters = self.builder.counters
            redundant = counters.views_redundant
        stats = self.stats
        level = DiagnosticStatus.OK if determined else DiagnosticStatus.WARN
        message = f'{determined} landmarks determined, {keyframes} keyframes'
        status = DiagnosticStatus(name='uncal_localizer: structure', hardware_id='camera',
                                  level=level, message=message)
        values = [('keyframes', keyframes), ('landmarks_determined', determined),
                  ('landmarks_seen', seen), ('landmarks_waiting', waiting),
                  ('landmarks_fixed', len(self.builder.fixed)),
                  ('detections', stats.detections), ('malformed_messages', stats.malformed),
                  ('empty_detections', stats.empty), ('camera_poses', stats.poses),
                  ('bad_camera_poses', stats.bad_poses), ('paired', stats.paired),
                  ('rejected_no_pose', stats.rejected_pose), ('pending', len(self._pending)),
                  ('views_redundant', redundant), ('saves', stats.saves),
                  ('save_failures', stats.save_failures),
                  ('last_triangulation_s', f'{stats.last_triangulation_s:.3f}'),
                  ('last_triangulation_views', stats.last_triangulation_views),
                  ('last_triangulation_landmarks', stats.last_triangulation_landmarks),
                  ('last_pose_rejection', stats.last_pose_rejection),
                  ('last_error', stats.last_error)]
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)

    def close(self) -> tuple:
        """Stop the worker (letting a running solve finish) and save a last time."""
        if self.builder is None:
            return False, 'not configured: nothing to save'
        if self._worker is not None:
            self._stop.set()
            self._wake.set()
            self._worker.join(WORKER_JOIN_TIMEOUT_S)
            self._worker = None
        return self.save()


DESCRIPTION = (
    'Triangulate landmarks from detections and known camera poses, with unknown camera '
    'internals (paper Sec. 2.2).\n'
    'Subscribes: detections (sensor_msgs/PointCloud2 id,u,v[,sigma]), camera_pose '
    '(geometry_msgs/PoseStamped, camera optical frame in map_frame).\n'
    'Publishes: landmarks (visualization_msgs/MarkerArray, 3-sigma ellipsoids and id labels, '
    'latched), /diagnostics.\n'
    'Services: ~/save_map (std_srvs/Trigger: write map_file and state_file atomically).\n'
    'SIGINT / SIGTERM: final save, exit 0.')


def _final_save(node: 'StructureNode') -> None:
    """Save the map and the accumulated views before the process exits."""
    started = time.monotonic()
    _, message = node.close()
    print(f'structure: final save ({time.monotonic() - started:.2f} s): {message}',
          file=sys.stderr, flush=True)


def main(args=None) -> int:
    """Run the structure node until SIGINT or SIGTERM; save the map and state on the way out."""
    return run_node('structure', DESCRIPTION, STRUCTURE_PARAMETERS + LIFECYCLE_PARAMETERS,
                    StructureNode, args, on_shutdown=_final_save)


if __name__ == '__main__':
    from .executables import limit_blas_threads
    limit_blas_threads()
    sys.exit(main())
