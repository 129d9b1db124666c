"""
The translation that puts a group's landmarks on given image points, rotation and focal held.

A linear least-squares problem of 2 k equations in 3 unknowns (``resolved_translations``).
``plane_pose.ippe_poses`` takes its translations from it (the group put on its
homography's images). The cold start also re-solves it from the five detections
themselves when a rough pose misses them: when the five points are nearly collinear in
the image or the group is distant, the homography is ill-determined along one direction
(bench rooms, M = 1,000, seed 19: the Gram-Schmidt poses the cold start used before IPPE
missed the own detections of frames 3 and 9 by 40-2,000 px and explained 0-6 detections;
re-solved, 8-9).
"""

import numpy as np


def resolved_translations(rotation: np.ndarray, focal: np.ndarray, points: np.ndarray,
                          image: np.ndarray) -> tuple:
    """
    Return (translations (h, 3), own errors (h,)) putting ``points`` on ``image``.

    ``rotation`` (h, 3, 3) world to camera and ``focal`` (h,) pixels (square pixels) are
    kept; ``points`` (h, k, 3) world, ``image`` (h, k, 2) pixels relative to the
    principal point. Minimises the algebraic errors u (z + t_z) - f (x + t_x) and
    v (z + t_z) - f (y + t_y) over t, with (x, y, z) = R X: linear, and its normal
    equations [[a, 0, -c], [0, a, -d], [-c, -d, e]] t = b are eliminated in closed form
    (np.linalg.solve on 300,000 3 x 3 systems took most of a second). The own error is
    the largest pixel distance of a point's projection from its detection (inf when a
    point is not in front, NaN rows when the system is singular).
    """
    p = np.matmul(points, rotation.transpose(0, 2, 1))  # (h, k, 3) = R X
    # (k, h) layout for the sums over the k points (a short inner axis is slow to reduce).
    u, v = np.ascontiguousarray(image.transpose(2, 1, 0))
    px, py, pz = np.ascontiguousarray(p.transpose(2, 1, 0))
    f = focal
    k = points.shape[1]
    ru = u * pz - f * px  # right-hand sides of the u equations
    rv = v * pz - f * py
    with np.errstate(invalid='ignore', over='ignore', divide='ignore'):
        a = k * focal * focal
        c, d = focal * u.sum(axis=0), focal * v.sum(axis=0)
        e = (u * u + v * v).sum(axis=0)
        b1, b2 = focal * ru.sum(axis=0), focal * rv.sum(axis=0)
        b3 = -(u * ru + v * rv).sum(axis=0)
        # Rows 1-2 give t_x, t_y in t_z; row 3 then t_z. The pivot is k f^2 times the
        # image points' scatter about their mean: zero only when they coincide.
        pivot = e - (c * c + d * d) / a
        tz = (b3 + (c * b1 + d * b2) / a) / pivot
        tz = np.where(pivot > 1e-12 * np.maximum(e, 1e-300), tz, np.nan)
        t = np.stack(((b1 + c * tz) / a, (b2 + d * tz) / a, tz), axis=1)
    return t, _own_errors(p + t[:, None, :], focal, image)


def own_errors(rotation: np.ndarray, translation: np.ndarray, focal: np.ndarray,
               points: np.ndarray, image: np.ndarray) -> np.ndarray:
    """
    Return (h,) the largest pixel distance of ``points``' projections from ``image``.

    The camera of row i: ``rotation[i]``, ``translation[i]``, ``focal[i]`` (square
    pixels, ``image`` relative to the principal point); inf when a point is not in front.
    """
    cam = np.matmul(points, rotation.transpose(0, 2, 1)) + translation[:, None, :]
    return _own_errors(cam, focal, image)


def _own_errors(cam: np.ndarray, focal: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Return ``own_errors`` of the points in camera coordinates ``cam`` (h, k, 3)."""
    with np.errstate(invalid='ignore', over='ignore', divide='ignore'):
        z = cam[..., 2]
        f = focal[:, None]
        du = f * cam[..., 0] / z - image[..., 0]
        dv = f * cam[..., 1] / z - image[..., 1]
        # The largest squared distance, then its root (the root is monotone).
        error = np.sqrt((du * du + dv * dv).max(axis=1))
    return np.where(np.all(z > 0.0, axis=1) & ~np.isnan(error), error, np.inf)
