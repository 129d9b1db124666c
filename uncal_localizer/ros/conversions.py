"""Published outputs to rclpy messages: pose, pose with covariance, camera info."""

from typing import Optional, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped
import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from ..core.transforms import translation_quaternion
from ..nav.map_odom import BasePose
from ..nav.outputs import PublishedPose


def stamp_from_ns(stamp_ns: int) -> Time:
    """Convert integer nanoseconds to builtin_interfaces/Time."""
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def stamp_to_ns(stamp) -> int:
    """Convert a builtin_interfaces/Time (rclpy or rosbags) to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_message(position: Sequence[float], quaternion: Sequence[float]) -> Pose:
    """Fill a geometry_msgs/Pose from a position and an (x, y, z, w) quaternion."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(c) for c in position)
    o = pose.orientation
    o.x, o.y, o.z, o.w = (float(c) for c in quaternion)
    return pose


def pose_stamped(published: PublishedPose, header: Header) -> PoseStamped:
    """Return the camera optical frame in the map frame."""
    return PoseStamped(header=header,
                       pose=pose_message(published.position, published.quaternion))


def pose_with_covariance(published: PublishedPose,
                         header: Header) -> PoseWithCovarianceStamped:
    """Return the camera pose with its 6x6 covariance in REP 103 order (row-major)."""
    msg = PoseWithCovarianceStamped(header=header)
    msg.pose.pose = pose_message(published.position, published.quaternion)
    msg.pose.covariance = published.covariance.tolist()
    return msg


def base_pose_stamped(base: BasePose, header: Header) -> PoseStamped:
    """Return base_frame in the map."""
    return PoseStamped(header=header,
                       pose=pose_message(*translation_quaternion(base.map_from_base)))


def base_pose_with_covariance(base: BasePose, header: Header) -> PoseWithCovarianceStamped:
    """Return base_frame in the map with the covariance carried through the mount."""
    msg = PoseWithCovarianceStamped(header=header)
    msg.pose.pose = pose_message(*translation_quaternion(base.map_from_base))
    msg.pose.covariance = np.asarray(base.covariance, dtype=float).reshape(36).tolist()
    return msg


def camera_info(published: PublishedPose, header: Header,
                image_size: Optional[tuple]) -> CameraInfo:
    """Return the estimated internals with the lens's distortion model and D."""
    msg = CameraInfo(header=header)
    if image_size is not None:
        msg.width, msg.height = int(image_size[0]), int(image_size[1])
    msg.distortion_model = published.distortion_model
    msg.d = published.distortion_values()
    msg.k = published.camera_matrix_values()
    msg.r = np.eye(3).reshape(9).tolist()
    msg.p = published.projection_matrix_values()
    return msg
