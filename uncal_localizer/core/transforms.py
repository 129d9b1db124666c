"""
Rigid transforms for TF (ROS-free): compose, invert, interpolate, carry a covariance.

A transform is a 4x4 homogeneous matrix ``T_a_b`` that maps points in frame b to frame a
(tf2's ``lookup_transform(a, b)``: the pose of b in a). Pose covariances follow
``core.pose``: 6x6 in REP 103 order, position in the parent frame, then a rotation
about the parent's fixed x, y, z axes applied on the left (R <- exp([dphi]x) R).
"""

from typing import Sequence, Tuple

import numpy as np

from .rotations import (exp_so3, hat, log_so3, quaternion_to_rotation,
                        rotation_to_quaternion)


def make_transform(translation: Sequence[float], quaternion: Sequence[float]) -> np.ndarray:
    """Build T from a translation and an (x, y, z, w) quaternion (normalised here)."""
    q = np.asarray(quaternion, dtype=float)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 1e-9:
        raise ValueError(f'quaternion {q.tolist()} is not a rotation')
    result = np.eye(4)
    result[:3, :3] = quaternion_to_rotation(q / norm)
    result[:3, 3] = np.asarray(translation, dtype=float)
    if not np.all(np.isfinite(result)):
        raise ValueError(f'translation {list(translation)} is not finite')
    return result


def translation_quaternion(transform: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return (translation (3,), quaternion (x, y, z, w)) of T."""
    return transform[:3, 3].copy(), rotation_to_quaternion(transform[:3, :3])


def invert(transform: np.ndarray) -> np.ndarray:
    """Return T^-1 using the rotation's transpose (exact for a rigid transform)."""
    rotation = transform[:3, :3]
    result = np.eye(4)
    result[:3, :3] = rotation.T
    result[:3, 3] = -rotation.T @ transform[:3, 3]
    return result


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Return T_1 T_2 ... T_n (T_a_b, T_b_c -> T_a_c)."""
    result = np.eye(4)
    for transform in transforms:
        result = result @ transform
    return result


def interpolate(before: np.ndarray, after: np.ndarray, fraction: float) -> np.ndarray:
    """
    Return the transform a fraction of the way from `before` to `after`.

    The translation is interpolated linearly and the rotation along the geodesic
    (slerp, R_0 exp(f log(R_0^T R_1))), as tf2 does between two stamps.
    """
    result = np.eye(4)
    relative = log_so3(before[:3, :3].T @ after[:3, :3])
    result[:3, :3] = before[:3, :3] @ exp_so3(fraction * relative)
    result[:3, 3] = (1.0 - fraction) * before[:3, 3] + fraction * after[:3, 3]
    return result


def pose_jacobian(parent_from_child: np.ndarray, child_from_other: np.ndarray) -> np.ndarray:
    """
    Return J with d(pose of `other`) = J d(pose of `child`), both in the parent frame.

    With the left perturbation of ``core.pose`` the rotation error carries over
    unchanged and the origin of `other` moves by dphi x (lever arm), the lever arm being
    R_parent_child t_child_other: J = [[I, -[lever]x], [0, I]] (the adjoint of SE(3) in
    this parametrisation).
    """
    lever = parent_from_child[:3, :3] @ child_from_other[:3, 3]
    jacobian = np.eye(6)
    jacobian[:3, 3:] = -hat(lever)
    return jacobian


def carry_covariance(covariance: np.ndarray, parent_from_child: np.ndarray,
                     child_from_other: np.ndarray) -> np.ndarray:
    """
    Return the 6x6 covariance of the pose of `other` from that of `child`.

    `other` is rigidly attached to `child` (a camera mount: child the camera, other
    base_link, child_from_other = T_camera_base). The mount is taken as exact.
    """
    jacobian = pose_jacobian(parent_from_child, child_from_other)
    result = jacobian @ np.asarray(covariance, dtype=float).reshape(6, 6) @ jacobian.T
    return 0.5 * (result + result.T)


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Return the 6-vector (dp, dphi) with estimate = (exp(dphi) R_truth, p_truth + dp)."""
    error = np.empty(6)
    error[:3] = estimate[:3, 3] - truth[:3, 3]
    error[3:] = log_so3(estimate[:3, :3] @ truth[:3, :3].T)
    return error
