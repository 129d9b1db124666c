"""
Three-point image invariants to the camera internals (Eq. 5) and their predictions (Eq. 6).

K_ijk = (u_i - u_j) / (u_i - u_k) cancels fx and u0 of Eq. 4 (J likewise fy and v0), so it
depends on the pose and the landmarks only: 2 (n - 2) independent equations per view.
"""

from dataclasses import dataclass

import numpy as np

from .errors import (DegenerateConfigurationError, NonFiniteInputError,
                     PointsBehindCameraError, ShapeMismatchError, TooFewLandmarksError)


@dataclass(frozen=True)
class Triplets:
    """Index triplets (i, j, k), one row per invariant: `u` for K_ijk, `v` for J_ijk."""

    u: np.ndarray
    v: np.ndarray


def _check_pixels(pixels: np.ndarray) -> np.ndarray:
    """Return pixels as an (n, 2) float array with n >= 3, or refuse them."""
    pixels = np.asarray(pixels, dtype=float)
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise ShapeMismatchError(f'pixels must be an (n, 2) array, got shape {pixels.shape}')
    if not np.isfinite(pixels).all():
        raise NonFiniteInputError('pixels hold NaN or infinity: drop those landmarks first')
    if len(pixels) < 3:
        raise TooFewLandmarksError(
            f'{len(pixels)} pixels given; a three-point invariant needs at least 3 landmarks')
    return pixels


def _check_triplets(triplets: Triplets, n: int) -> None:
    """Refuse triplets that are not (m, 3) integer indices into n points."""
    for name in ('u', 'v'):
        rows = np.asarray(getattr(triplets, name))
        if rows.ndim != 2 or rows.shape[1] != 3 or not np.issubdtype(rows.dtype, np.integer):
            raise ShapeMismatchError(
                f'triplets.{name} must be an (m, 3) integer array, got {rows.dtype} '
                f'{rows.shape}: build it with choose_triplets')
        if rows.size and (rows.min() < 0 or rows.max() >= n):
            raise ShapeMismatchError(
                f'triplets.{name} indexes point {int(rows.max())} of only {n}: the triplets '
                'belong to a different landmark set; rebuild them with choose_triplets')


def _axis_triplets(coordinate: np.ndarray, axis: str) -> np.ndarray:
    """Return (i, j, k) rows with i, k the extreme points along one image axis."""
    i, k = int(np.argmin(coordinate)), int(np.argmax(coordinate))
    if not coordinate[k] > coordinate[i]:
        raise DegenerateConfigurationError(
            f'all landmarks share one {axis} coordinate, so every {axis}-invariant divides by '
            'zero: rotate the camera or add landmarks spread across the image')
    others = np.array([j for j in range(len(coordinate)) if j not in (i, k)], dtype=np.int64)
    return np.column_stack((np.full(len(others), i), others, np.full(len(others), k)))


def choose_triplets(pixels: np.ndarray) -> Triplets:
    """
    Return a well-conditioned set of 2 (n - 2) independent triplets for these pixels.

    Along u, i and k are the leftmost and rightmost points and j runs over the n - 2 others.
    That makes the denominator |u_i - u_k| of Eq. 5 the largest available (least noise
    amplification; every K lies in [0, 1]), and the equations independent: K_ijk is the
    affine coordinate of u_j alone, so dK/du_j = 1 / (u_k - u_i) != 0 is a diagonal Jacobian.
    The same along v, giving the 2 (n - 2) constraints of Sec. 2.
    """
    pixels = _check_pixels(pixels)
    return Triplets(_axis_triplets(pixels[:, 0], 'u'), _axis_triplets(pixels[:, 1], 'v'))


def _ratios(coordinate: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Return (c_i - c_j) / (c_i - c_k) for each (i, j, k) row (Eq. 5)."""
    ci, cj, ck = coordinate[rows[:, 0]], coordinate[rows[:, 1]], coordinate[rows[:, 2]]
    return (ci - cj) / (ci - ck)


def measured_invariants(pixels: np.ndarray, triplets: Triplets) -> tuple[np.ndarray, np.ndarray]:
    """Return (K, J) of Eq. 5 measured from pixel coordinates."""
    pixels = _check_pixels(pixels)
    _check_triplets(triplets, len(pixels))
    with np.errstate(divide='ignore', invalid='ignore'):
        return _ratios(pixels[:, 0], triplets.u), _ratios(pixels[:, 1], triplets.v)


def predicted_invariants(rotation: np.ndarray, translation: np.ndarray,
                         points_world: np.ndarray,
                         triplets: Triplets) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (f, g) of Eq. 6: the invariants a pose predicts, from x = (r1.P + t1)/(r3.P + t3).

    Raises PointsBehindCameraError when a landmark used by the triplets has depth <= 0.
    """
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float).reshape(-1)
    points_world = np.asarray(points_world, dtype=float)
    if rotation.shape != (3, 3) or translation.shape != (3,):
        raise ShapeMismatchError(
            f'rotation must be 3x3 and translation 3-vector, got {rotation.shape} and '
            f'{translation.shape}')
    if points_world.ndim != 2 or points_world.shape[1] != 3:
        raise ShapeMismatchError(
            f'points_world must be an (n, 3) array, got shape {points_world.shape}')
    _check_triplets(triplets, len(points_world))
    cam = points_world @ rotation.T + translation
    used = np.union1d(triplets.u.ravel(), triplets.v.ravel())
    if not (cam[used, 2] > 0.0).all():
        raise PointsBehindCameraError(
            'a landmark is at or behind the camera plane for this pose: the invariants are '
            'undefined there; start from a pose that sees every landmark')
    x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        return _ratios(x, triplets.u), _ratios(y, triplets.v)
