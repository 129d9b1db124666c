"""Core results to ROS messages: pose, pose with covariance, camera info."""

from typing import Optional, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped
import numpy as np
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from ..core.pose import PoseEstimate


def stamp_from_ns(stamp_ns: int) -> Time:
    """Convert integer nanoseconds to builtin_interfaces/Time."""
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def stamp_to_ns(stamp) -> int:
    """Convert a builtin_interfaces/Time (rclpy or rosbags) to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_from_matrix(rotation: np.ndarray, position: np.ndarray) -> Pose:
    """Fill a geometry_msgs/Pose from a child->parent rotation and the child origin."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(c) for c in position)
    qx, qy, qz, qw = Rotation.from_matrix(rotation).as_quat()
    pose.orientation.x, pose.orientation.y = float(qx), float(qy)
    pose.orientation.z, pose.orientation.w = float(qz), float(qw)
    return pose


def camera_pose_in_map(estimate: PoseEstimate) -> tuple:
    """Return (camera->map rotation, camera origin in map) from a world->camera estimate."""
    return estimate.rotation.T, estimate.camera_position


def pose_stamped(estimate: PoseEstimate, header: Header) -> PoseStamped:
    """Return the camera optical frame in the map frame."""
    return PoseStamped(header=header, pose=pose_from_matrix(*camera_pose_in_map(estimate)))


def pose_with_covariance(estimate: PoseEstimate, header: Header) -> PoseWithCovarianceStamped:
    """Return the camera pose with its 6x6 covariance in REP 103 order (row-major)."""
    msg = PoseWithCovarianceStamped(header=header)
    msg.pose.pose = pose_from_matrix(*camera_pose_in_map(estimate))
    msg.pose.covariance = [float(c) for c in np.asarray(estimate.covariance).reshape(36)]
    return msg


def base_pose(estimate: PoseEstimate, header: Header, camera_in_base: np.ndarray) -> PoseStamped:
    """Return base_link in the map, given the camera optical frame's 4x4 pose in base_link."""
    map_from_camera = np.eye(4)
    map_from_camera[:3, :3], map_from_camera[:3, 3] = camera_pose_in_map(estimate)
    map_from_base = map_from_camera @ np.linalg.inv(camera_in_base)
    return PoseStamped(header=header,
                       pose=pose_from_matrix(map_from_base[:3, :3], map_from_base[:3, 3]))


def transform_from_xyz_quaternion(values: Sequence[float]) -> np.ndarray:
    """Build a 4x4 transform from (x, y, z, qx, qy, qz, qw)."""
    if len(values) != 7 or not np.all(np.isfinite(values)):
        raise ValueError(f'expected 7 finite values x, y, z, qx, qy, qz, qw; got {list(values)}')
    quaternion = np.asarray(values[3:], float)
    norm = np.linalg.norm(quaternion)
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f'quaternion {list(quaternion)} has norm {norm:.4f}, expected 1')
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_quat(quaternion / norm).as_matrix()
    transform[:3, 3] = values[:3]
    return transform


def camera_info(estimate: PoseEstimate, header: Header,
                image_size: Optional[tuple]) -> CameraInfo:
    """Return the estimated pinhole internals (no distortion is estimated)."""
    k = estimate.intrinsics
    msg = CameraInfo(header=header)
    if image_size is not None:
        msg.width, msg.height = int(image_size[0]), int(image_size[1])
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [k.fx, 0.0, k.u0, 0.0, k.fy, k.v0, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [k.fx, 0.0, k.u0, 0.0, 0.0, k.fy, k.v0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg
