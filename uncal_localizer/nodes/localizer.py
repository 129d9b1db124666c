"""
Localizer node: landmark detections in, camera and base poses with covariance and TF out.

A managed (lifecycle) node: configure loads and validates the map, activate subscribes,
deactivate pauses, cleanup releases (ros/lifecycle.py; autostart by default). Topics,
message contracts and parameters are listed in README.md and by `localizer --help`.
"""

from collections import deque
import importlib
import sys
import time
import traceback
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from .. import localizer_config
from ..anonymous import association_values
from ..core.candidate import Candidate, Intrinsics
from ..core.pose_radial import RADIAL_FLAG
from ..core.rotations import transform_from_xyz_quaternion
from ..core.transforms import compose
from ..detections.errors import MalformedMessageError
from ..localizer_config import LOCALIZER_PARAMETERS
from ..nav.map_odom import base_pose, MapOdom
from ..nav.outputs import published_pose
from ..nav.parameters import LIFECYCLE_PARAMETERS, map_odom_config, NAV_PARAMETERS
from ..nav.tf_tree import TransformLookupError, TransformTree
from ..pipeline import FrameResult, LocalizerPipeline, STATE_TRACKING
from ..ros import conversions
from ..ros.lifecycle import ManagedNode
from ..ros.node_main import run_node
from ..ros.parameters import declare_all, read_parameters
from ..ros.tf import TfBroadcaster, TfListener, to_message

NODE_PARAMETERS = LOCALIZER_PARAMETERS + NAV_PARAMETERS
SPECS_BY_NAME = {spec.name: spec for spec in NODE_PARAMETERS}

# Pose streams: reliable, volatile, depth 10. base_pose_with_covariance is latched like
# AMCL's amcl_pose (transient local, depth 1): a late subscriber gets the last pose.
POSE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

# input_type -> (message module, message class); imported lazily when selected.
INPUT_MESSAGES = {
    'pointcloud2': ('sensor_msgs.msg', 'PointCloud2'),
    'apriltag': ('apriltag_msgs.msg', 'AprilTagDetectionArray'),
    'detection2d': ('vision_msgs.msg', 'Detection2DArray'),
}


class LocalizerNode(ManagedNode):
    """Subscribe to detections, run the pipeline, publish gated poses, TF and diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('localizer', **kwargs)
        declare_all(self, NODE_PARAMETERS)
        self.params = None
        self.pipeline = None
        self.stats = _Stats()
        self.tree = TransformTree()
        self.map_odom = None
        self._handles = []  # what activate creates and deactivate destroys
        self._lifecycle_pubs = []
        self._tf_listener = None
        self._tf_broadcaster = None
        self.add_on_set_parameters_callback(self._on_set_parameters)

    # ------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Read the parameters, load and validate the map, create the publishers."""
        self.params = read_parameters(self, NODE_PARAMETERS)
        self.landmark_map = localizer_config.landmark_map(self.params)
        self.camera_in_base = localizer_config.camera_in_base(self.params)
        self.pipeline = LocalizerPipeline(
            self.landmark_map, localizer_config.pipeline_config(self.params),
            index=localizer_config.load_anonymous_index(self.params, self.landmark_map))
        self._decode = localizer_config.detection_decoder(self.params)
        self._detection_type = _message_class(*INPUT_MESSAGES[self.params['input_type']])
        self.stats = _Stats()
        self.tree = TransformTree()
        self.map_odom = MapOdom(map_odom_config(self.params))
        self._warned_dropped = 0
        self._mount_frame = None
        try:
            self._tf_listener = TfListener(self, self.tree)
        except ValueError as error:
            if self.params['publish_tf']:
                raise
            self.get_logger().warning(f'{error}; the camera mount comes only from '
                                      'camera_to_base')
        if self.params['publish_tf']:
            self._tf_broadcaster = TfBroadcaster(self, lifecycle=True)
        publish = self.create_lifecycle_publisher
        self.pose_pub = publish(PoseStamped, 'pose', POSE_QOS)
        self.cov_pub = publish(PoseWithCovarianceStamped, 'pose_with_covariance', POSE_QOS)
        self.info_pub = publish(CameraInfo, 'camera_info', POSE_QOS)
        self.base_pub = publish(PoseStamped, 'base_pose', POSE_QOS)
        self.base_cov_pub = publish(PoseWithCovarianceStamped, 'base_pose_with_covariance',
                                    LATCHED_QOS)
        self.diag_pub = publish(DiagnosticArray, '/diagnostics', 10)
        self._lifecycle_pubs = [self.pose_pub, self.cov_pub, self.info_pub, self.base_pub,
                                self.base_cov_pub, self.diag_pub]
        self.association_pub = None
        if self.landmark_map.has_anonymous:
            self.association_pub = publish(DiagnosticArray, 'association', 10)
            self._lifecycle_pubs.append(self.association_pub)
        self._reset_service = self.create_service(Trigger, '~/reset', self._on_reset)
        self.get_logger().info(
            f'localizing against {len(self.landmark_map.ids)} landmarks, model '
            f"'{self.params['model']}', input {self.params['input_type']}")

    def activate(self) -> None:
        """Subscribe to detections and initial poses; start the TF and diagnostics timers."""
        self._handles = [
            self.create_subscription(self._detection_type, 'detections',
                                     self._on_detections, self._detection_qos()),
            self.create_subscription(PoseWithCovarianceStamped, 'initialpose',
                                     self._on_initial_pose, 10),
            self.create_subscription(PoseWithCovarianceStamped, 'set_pose',
                                     self._on_set_pose, 10),
            self.create_timer(1.0, self._publish_diagnostics),
        ]
        rate = self.params['tf_publish_rate']
        if self._tf_broadcaster is not None and rate > 0:
            self._handles.append(self.create_timer(1.0 / rate, self._republish_tf))

    def deactivate(self) -> None:
        """Stop listening: no detection is processed and nothing is published."""
        self.destroy_handles(self._handles)
        self._handles = []

    def cleanup(self) -> None:
        """Release the publishers, the service, the TF listener and the pipeline."""
        self.deactivate()
        for publisher in self._lifecycle_pubs:
            self.destroy_lifecycle_publisher(publisher)
        self._lifecycle_pubs = []
        if getattr(self, '_reset_service', None) is not None:
            self.destroy_service(self._reset_service)
            self._reset_service = None
        for tf in (self._tf_listener, self._tf_broadcaster):
            if tf is not None:
                tf.destroy()
        self._tf_listener = self._tf_broadcaster = None
        self.pipeline = None
        self.map_odom = None

    def release_threads(self) -> None:
        """Stop the TF listener's thread."""
        if self._tf_listener is not None:
            self._tf_listener.destroy()
            self._tf_listener = None

    # ------------------------------------------------------------ callbacks
    def _image_size(self) -> Optional[tuple]:
        return localizer_config.image_size(self.params)

    def _detection_qos(self) -> QoSProfile:
        depth = self.params['detection_queue_depth']
        if self.params['detection_qos'] == 'reliable':
            return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        qos = QoSProfile(depth=depth)
        qos.reliability = qos_profile_sensor_data.reliability
        qos.durability = qos_profile_sensor_data.durability
        qos.history = qos_profile_sensor_data.history
        return qos

    def _on_detections(self, msg) -> None:
        self.stats.received(time.monotonic())
        try:
            frame = self._decode(msg)
        except MalformedMessageError as error:
            self.stats.malformed += 1
            self.stats.last_error = f'malformed detections: {error}'
            self.get_logger().warning(self.stats.last_error, throttle_duration_sec=5.0)
            return
        try:
            result = self.pipeline.process_detections(frame)
            if result.accepted:  # publish first: the bookkeeping must not add latency
                self._publish(result, msg.header.stamp, msg.header.frame_id)
            if self.association_pub is not None and result.association is not None:
                self._publish_association(result, msg.header.stamp)
        except Exception as error:  # a bug must cost one frame, never the node
            if not self.context.ok():
                return  # shutting down (SIGINT/SIGTERM) while publishing: nothing to report
            self.stats.internal_errors += 1
            self.stats.last_error = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'{self.stats.last_error}\n{traceback.format_exc()}',
                                    throttle_duration_sec=5.0)
            return
        self.stats.record(result, self.get_clock().now().nanoseconds)
        if not result.accepted and result.rejected_reason:
            self.get_logger().debug(f'no pose published: {result.rejected_reason}')

    def _publish(self, result: FrameResult, stamp, camera_frame: str) -> None:
        header = Header(stamp=stamp, frame_id=self.params['map_frame'])
        published = published_pose(result)
        self.pose_pub.publish(conversions.pose_stamped(published, header))
        self.cov_pub.publish(conversions.pose_with_covariance(published, header))
        self.info_pub.publish(conversions.camera_info(published, header, self._image_size()))
        mount = self._mount(camera_frame, published.stamp_ns)
        if mount is None:
            return
        base = base_pose(published, mount)
        self.base_pub.publish(conversions.base_pose_stamped(base, header))
        self.base_cov_pub.publish(conversions.base_pose_with_covariance(base, header))
        if self._tf_broadcaster is not None:
            self._send_tf(self.map_odom.update(base, self.tree,
                                               self.get_clock().now().nanoseconds))

    def _mount(self, camera_frame: str, stamp_ns: int) -> Optional[object]:
        """Return T_base_camera: camera_to_base, else from TF; None (and a warning) if unknown."""
        if self.camera_in_base is not None:
            return self.camera_in_base
        if self._tf_listener is None:
            return None
        try:
            mount = self.tree.lookup(self.params['base_frame'], camera_frame, stamp_ns)
        except TransformLookupError as error:
            base_frame = self.params['base_frame']
            self.stats.last_error = (f'camera mount unknown ({error}): set camera_to_base or '
                                     f'publish {base_frame} -> {camera_frame} on /tf_static')
            self.get_logger().warning(self.stats.last_error, throttle_duration_sec=10.0)
            return None
        if self._mount_frame != camera_frame:
            self._mount_frame = camera_frame
            self.get_logger().info(f"camera mount {self.params['base_frame']} -> "
                                   f'{camera_frame} from TF')
        return mount

    def _send_tf(self, stamped: list) -> None:
        if not stamped:
            return
        frames = self.params['map_frame'], self.map_odom.config.child_frame
        self._tf_broadcaster.send(*(to_message(*frames, stamp_ns, transform)
                                    for stamp_ns, transform in stamped))

    def _republish_tf(self) -> None:
        self._send_tf(self.map_odom.retry(self.tree))  # poses whose odometry came since
        stamped = self.map_odom.republish(self.get_clock().now().nanoseconds)
        if stamped is not None:
            self._send_tf([stamped])
        if self.map_odom.dropped > self._warned_dropped:  # poses whose odometry never came
            self._warned_dropped = self.map_odom.dropped
            self.stats.last_error = self.map_odom.last_error
            self.get_logger().warning(f'{self.map_odom.dropped} poses without odometry so far; '
                                      f'last: {self.map_odom.last_error}',
                                      throttle_duration_sec=5.0)

    def _publish_association(self, result: FrameResult, stamp) -> None:
        status = DiagnosticStatus(name='uncal_localizer: association', hardware_id='camera',
                                  message=result.association.status)
        status.values = [KeyValue(key=k, value=v)
                         for k, v in association_values(result.association, result.stamp_ns)]
        array = DiagnosticArray(status=[status])
        array.header = Header(stamp=stamp, frame_id=self.params['map_frame'])
        self.association_pub.publish(array)

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self._seed(msg, 'initialpose', reset=False)

    def _on_set_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self._seed(msg, 'set_pose', reset=True)

    def _seed(self, msg: PoseWithCovarianceStamped, topic: str, reset: bool) -> None:
        """Warm-start from a given base (or camera) pose; set_pose first forgets the track."""
        pose = msg.pose.pose
        quaternion = [pose.orientation.x, pose.orientation.y, pose.orientation.z,
                      pose.orientation.w]
        position = [pose.position.x, pose.position.y, pose.position.z]
        try:
            given = transform_from_xyz_quaternion(position + quaternion)
        except ValueError as error:
            self.get_logger().warning(f'{topic} ignored: {error}')
            return
        frame = msg.header.frame_id.lstrip('/')
        map_frame = self.params['map_frame']
        stamp_ns = conversions.stamp_to_ns(msg.header.stamp)
        if frame and frame != map_frame:
            try:
                given = compose(self.tree.lookup(map_frame, frame, stamp_ns), given)
            except TransformLookupError as error:
                self.get_logger().warning(
                    f"{topic} in frame '{frame}' ignored: no transform to '{map_frame}' "
                    f'({error})')
                return
        map_from_camera = (given if self.camera_in_base is None
                           else given @ self.camera_in_base)
        rotation = map_from_camera[:3, :3].T
        translation = -rotation @ map_from_camera[:3, 3]
        prior = Candidate(rotation, translation, self._prior_intrinsics())
        if reset:
            self.pipeline.reset()
            self.map_odom.clear()
        self.pipeline.seed(prior, stamp_ns)
        self.get_logger().info(f'seeded from {topic}')

    def _prior_intrinsics(self) -> Intrinsics:
        last = self.stats.last_estimate
        if last is not None:
            return last.intrinsics
        width, height = self._image_size() or (640, 480)
        return Intrinsics(float(width), float(width), width / 2.0, height / 2.0)

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Validate run-time updates; apply them to the gates without losing the track."""
        if self.params is None:  # unconfigured: checked by configure
            return SetParametersResult(successful=True)
        updated = dict(self.params)
        try:
            for parameter in parameters:
                spec = SPECS_BY_NAME.get(parameter.name)
                if spec is None:
                    continue
                updated[parameter.name] = spec.check(parameter.value)
            config = localizer_config.pipeline_config(updated)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.params = updated
        if self.pipeline is not None:
            self.pipeline.reconfigure(config)
        return SetParametersResult(successful=True)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self.pipeline.reset()
        self.map_odom.clear()
        response.success, response.message = True, 'track reset: next frame starts cold'
        self.get_logger().info(response.message)
        return response

    def _publish_diagnostics(self) -> None:
        accepted_ns = self.stats.last_accepted_clock_ns
        now_ns = self.get_clock().now().nanoseconds
        if accepted_ns is not None and (now_ns - accepted_ns) * 1e-9 > self.params['lost_after_s']:
            self.pipeline.mark_lost()
            self.map_odom.clear()
        state = self.pipeline.state
        status = DiagnosticStatus(name='uncal_localizer: localizer', hardware_id='camera',
                                  message=state)
        status.level = (DiagnosticStatus.OK if state == STATE_TRACKING
                        else DiagnosticStatus.WARN)
        values = self.stats.summary(state)
        if self._tf_broadcaster is not None:
            values.append(('tf_poses_without_odometry', str(self.map_odom.dropped)))
        last = self.stats.last_result
        if last is not None and RADIAL_FLAG in last.flags:
            status.level = DiagnosticStatus.WARN
            status.message = (f'{state}; the pinhole fit leaves a radial pattern: set '
                              'distortion auto or distortion_coefficients')
        status.values = [KeyValue(key=k, value=v) for k, v in values]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)


class _Stats:
    """Running counters reported on /diagnostics."""

    def __init__(self):
        self.arrivals = deque(maxlen=200)
        self.frames = self.published = self.malformed = self.internal_errors = 0
        self.unknown_ids = 0
        self.distortion_flagged = 0
        self.last_result: Optional[FrameResult] = None
        self.last_estimate = None
        self.last_accepted_clock_ns: Optional[int] = None
        self.last_error = ''

    def received(self, now_s: float) -> None:
        self.arrivals.append(now_s)

    def record(self, result: FrameResult, clock_ns: int) -> None:
        self.frames += 1
        self.unknown_ids += result.unknown_ids
        self.distortion_flagged += RADIAL_FLAG in result.flags
        self.last_result = result
        if result.accepted:
            self.published += 1
            self.last_estimate = result.estimate
            self.last_accepted_clock_ns = clock_ns
        elif result.rejected_reason:
            self.last_error = result.rejected_reason

    def input_rate_hz(self) -> float:
        if len(self.arrivals) < 2:
            return 0.0
        span = self.arrivals[-1] - self.arrivals[0]
        return (len(self.arrivals) - 1) / span if span > 0 else 0.0

    def summary(self, state: str) -> list:
        last = self.last_result
        values = [('state', state), ('input_rate_hz', f'{self.input_rate_hz():.1f}'),
                  ('frames', str(self.frames)), ('poses_published', str(self.published)),
                  ('malformed_messages', str(self.malformed)),
                  ('internal_errors', str(self.internal_errors)),
                  ('unknown_ids_total', str(self.unknown_ids)),
                  ('unmodelled_distortion_frames', str(self.distortion_flagged)),
                  ('last_error', self.last_error)]
        if last is not None:
            values += [('landmarks_seen', str(last.detections - last.unknown_ids)),
                       ('landmarks_used', str(last.landmarks_used)),
                       ('outliers', str(last.outliers)),
                       ('solve_time_ms', f'{1e3 * last.solve_time_s:.3f}'),
                       ('cold_start', str(last.cold_start).lower()),
                       ('flags', ','.join(last.flags)),
                       ('covariance_inflation', f'{last.covariance_inflation:.3g}'),
                       ('distortion_d', ' '.join(f'{d:.6g}' for d in last.distortion))]
            if last.association is not None:
                values += [(f'association_{k}', v) for k, v in
                           association_values(last.association, last.stamp_ns)[1:]]
        return values


def _message_class(module: str, name: str):
    """Import a message class lazily, with a clear error when its package is missing."""
    try:
        return getattr(importlib.import_module(module), name)
    except ImportError:
        package = module.split('.')[0]
        raise ValueError(f'input type needs the ROS package {package}, which is not '
                         f'installed: apt install ros-jazzy-{package.replace("_", "-")}') from None


DESCRIPTION = (
    'Camera pose from known landmarks with an uncalibrated camera.\n'
    'Subscribes: detections (sensor_msgs/PointCloud2 id,u,v[,sigma] by default), '
    'initialpose, set_pose (geometry_msgs/PoseWithCovarianceStamped), /tf, /tf_static.\n'
    'Publishes: pose, pose_with_covariance, camera_info, base_pose and '
    'base_pose_with_covariance (when the camera mount is known), /tf (map -> odom), '
    'association (diagnostic_msgs/DiagnosticArray, with anonymous landmarks), '
    '/diagnostics.\nServices: ~/reset (std_srvs/Trigger), the lifecycle services.')


def main(args=None) -> int:
    """Run the localizer node until shutdown."""
    return run_node('localizer', DESCRIPTION, NODE_PARAMETERS + LIFECYCLE_PARAMETERS,
                    LocalizerNode, args)


if __name__ == '__main__':
    from .executables import limit_blas_threads
    limit_blas_threads()
    sys.exit(main())
