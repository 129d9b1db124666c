"""
Rotations: so(3) exp/log (Rodrigues), quaternions in ROS (x, y, z, w) order, helpers.

All functions take and return plain numpy arrays. Rotation vectors are axis * angle in
radians; quaternions are unit (x, y, z, w) with w >= 0 (the canonical half of the double
cover), the order of geometry_msgs/Quaternion.
"""

import math
from typing import Sequence

import numpy as np

_SMALL_ANGLE = 1e-4


def hat(vector: np.ndarray) -> np.ndarray:
    """Return the 3x3 skew-symmetric matrix [v]x with [v]x w = v x w."""
    x, y, z = np.asarray(vector, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(matrix: np.ndarray) -> np.ndarray:
    """Return v from a skew-symmetric [v]x (the antisymmetric part of any 3x3 matrix)."""
    m = np.asarray(matrix, dtype=float)
    return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])


def exp_so3(rotation_vector: np.ndarray) -> np.ndarray:
    """Return exp([w]x) by Rodrigues' formula, with Taylor series below 1e-4 rad."""
    if (type(rotation_vector) is np.ndarray and rotation_vector.shape == (3,)
            and rotation_vector.dtype == np.float64):
        x, y, z = rotation_vector.tolist()  # the filter's case, without the conversions
    else:
        x, y, z = np.asarray(rotation_vector, dtype=float).reshape(3).tolist()
    theta2 = x * x + y * y + z * z
    if theta2 < _SMALL_ANGLE ** 2:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta2
    # I + a [w]x + b [w]x^2, written out; [w]x^2 = w w^T - |w|^2 I.
    xx, yy, zz = b * x * x, b * y * y, b * z * z
    xy, xz, yz = b * x * y, b * x * z, b * y * z
    ax, ay, az = a * x, a * y, a * z
    return np.array([1.0 - yy - zz, xy - az, xz + ay,
                     xy + az, 1.0 - xx - zz, yz - ax,
                     xz - ay, yz + ax, 1.0 - xx - yy]).reshape(3, 3)


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Return the unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd)."""
    m = np.asarray(rotation, dtype=float).tolist()  # scalar arithmetic: 9 numbers
    diagonal = (m[0][0], m[1][1], m[2][2])
    trace = diagonal[0] + diagonal[1] + diagonal[2]
    largest = max(range(3), key=diagonal.__getitem__)
    if trace >= diagonal[largest]:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s,
             0.25 * s]
    else:
        i = largest
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i][i] - m[j][j] - m[k][k], 0.0))
        q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j][i] + m[i][j]) / s
        q[k] = (m[k][i] + m[i][k]) / s
    scale = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[3] < 0.0:
        scale = -scale
    return np.array([q[0] * scale, q[1] * scale, q[2] * scale, q[3] * scale])


def quaternion_to_rotation(quaternion: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a quaternion (x, y, z, w); it is normalised first."""
    q = np.asarray(quaternion, dtype=float)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError('quaternion must be finite and non-zero; pass (x, y, z, w)')
    x, y, z, w = q / norm
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


def log_so3(rotation: np.ndarray) -> np.ndarray:
    """
    Return the rotation vector w with exp([w]x) = R, |w| <= pi, stable near 0 and pi.

    Goes through the quaternion: w = 2 atan2(|q_v|, q_w) q_v / |q_v|, which has no
    cancellation at either end (unlike acos of the trace).
    """
    q = rotation_to_quaternion(rotation)
    vector_norm = float(np.linalg.norm(q[:3]))
    if vector_norm < 1e-12:
        return 2.0 * q[:3] / q[3]
    return 2.0 * np.arctan2(vector_norm, q[3]) * q[:3] / vector_norm


def rotation_angle(rotation: np.ndarray) -> float:
    """Return the angle in radians, in [0, pi], of a rotation matrix."""
    return float(np.linalg.norm(log_so3(rotation)))


def angle_between(rotation_a: np.ndarray, rotation_b: np.ndarray) -> float:
    """Return the angle in radians of the relative rotation A^T B."""
    return rotation_angle(np.asarray(rotation_a).T @ np.asarray(rotation_b))


def project_to_so3(matrix: np.ndarray) -> np.ndarray:
    """Return the rotation nearest a 3x3 matrix in the Frobenius norm (SVD, det +1)."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Draw a rotation uniformly (Haar) from a seeded Generator."""
    q = rng.standard_normal(4)
    return quaternion_to_rotation(q)


def is_rotation(matrix: np.ndarray, tolerance: float = 1e-6) -> bool:
    """Return whether a matrix is 3x3, orthonormal and right-handed within a tolerance."""
    m = np.asarray(matrix, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return False
    return bool(np.allclose(m.T @ m, np.eye(3), atol=tolerance)
                and abs(np.linalg.det(m) - 1.0) < tolerance)


def transform_from_xyz_quaternion(values: Sequence[float]) -> np.ndarray:
    """Build a 4x4 transform from (x, y, z, qx, qy, qz, qw); refuse a non-unit quaternion."""
    if len(values) != 7 or not np.all(np.isfinite(values)):
        raise ValueError(f'expected 7 finite values x, y, z, qx, qy, qz, qw; got {list(values)}')
    quaternion = np.asarray(values[3:], float)
    norm = np.linalg.norm(quaternion)
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f'quaternion {list(quaternion)} has norm {norm:.4f}, expected 1')
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_rotation(quaternion)
    transform[:3, 3] = values[:3]
    return transform
