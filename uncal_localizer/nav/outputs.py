"""
What the localizer publishes for an accepted frame, as plain arrays (ROS-free).

The node fills rclpy messages from it and replay fills rosbags messages from it, so the
two cannot disagree on conventions: the pose is the camera optical frame in the map
(camera->map rotation R^T, origin at the camera centre), the covariance is the 6x6
REP 103 matrix row-major, and K / P are the zero-skew pinhole matrices, with the lens's
distortion model and D (plumb_bob's five zeros for a pinhole camera).
"""

from dataclasses import dataclass

import numpy as np

from ..core.candidate import Intrinsics
from ..core.rotations import rotation_to_quaternion
from ..pipeline import FrameResult


@dataclass
class PublishedPose:
    """One published estimate: stamp, camera pose in the map, covariance, internals (read-only)."""

    stamp_ns: int
    position: np.ndarray
    rotation: np.ndarray
    quaternion: np.ndarray
    covariance: np.ndarray
    intrinsics: Intrinsics
    distortion_model: str = 'plumb_bob'
    distortion: tuple = ()

    @property
    def fx(self) -> float:
        """Return the estimated horizontal focal length in pixels."""
        return self.intrinsics.fx

    @property
    def fy(self) -> float:
        """Return the estimated vertical focal length in pixels."""
        return self.intrinsics.fy

    @property
    def camera_matrix(self) -> np.ndarray:
        """Return K row-major (9,), as CameraInfo.k (``intrinsics.matrix``, flattened)."""
        return np.array(self.camera_matrix_values())

    @property
    def projection_matrix(self) -> np.ndarray:
        """Return P = [K | 0] row-major (12,), as CameraInfo.p."""
        return np.array(self.projection_matrix_values())

    def camera_matrix_values(self) -> list:
        """Return K row-major as 9 floats: what a CameraInfo message takes."""
        k = self.intrinsics
        fx, fy, u0, v0 = float(k.fx), float(k.fy), float(k.u0), float(k.v0)
        return [fx, 0.0, u0, 0.0, fy, v0, 0.0, 0.0, 1.0]

    def projection_matrix_values(self) -> list:
        """Return P = [K | 0] row-major as 12 floats."""
        k = self.intrinsics
        fx, fy, u0, v0 = float(k.fx), float(k.fy), float(k.u0), float(k.v0)
        return [fx, 0.0, u0, 0.0, 0.0, fy, v0, 0.0, 0.0, 0.0, 1.0, 0.0]

    def distortion_values(self) -> list:
        """Return CameraInfo's D: the lens's coefficients, or plumb_bob's five zeros."""
        return [float(d) for d in self.distortion] if self.distortion else [0.0] * 5

    def base_pose(self, camera_in_base: np.ndarray) -> tuple:
        """Return (position, quaternion) of base_link in the map given the camera mount."""
        map_from_camera = np.eye(4)
        map_from_camera[:3, :3], map_from_camera[:3, 3] = self.rotation, self.position
        map_from_base = map_from_camera @ np.linalg.inv(camera_in_base)
        return map_from_base[:3, 3], rotation_to_quaternion(map_from_base[:3, :3])


def published_pose(result: FrameResult) -> PublishedPose:
    """Return the outputs of an accepted frame (its estimate must be set)."""
    estimate = result.estimate
    rotation = np.asarray(estimate.rotation, dtype=float).T
    return PublishedPose(
        stamp_ns=result.stamp_ns,
        position=np.asarray(estimate.camera_position, dtype=float),  # a new array
        rotation=rotation, quaternion=rotation_to_quaternion(rotation),
        covariance=np.asarray(estimate.covariance, dtype=float).reshape(36).copy(),
        intrinsics=estimate.intrinsics, distortion_model=result.distortion_model,
        distortion=result.distortion)
