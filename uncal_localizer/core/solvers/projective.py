"""
Projective helpers shared by the DLT and the minimal 5-point solver.

Input checks (``validation``'s, plus the solver's minimum), Hartley normalisation,
general-position tests, and the RQ decomposition of a 3x4 projection matrix into zero-skew
internals and a proper rotation. Written for call overhead: the minimal solver runs these
thousands of times inside RANSAC.
"""

from dataclasses import dataclass
import math

import numpy as np

from ..candidate import Candidate, Intrinsics
from ..errors import DegenerateConfigurationError, TooFewLandmarksError
from ..validation import (check_arrays, COPLANAR_TOLERANCE, layout_spectrum,
                          symmetric_eigenvalues)
SQRT2 = math.sqrt(2.0)
SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class Normalisation:
    """Hartley similarities x_n = s (x - c), X_n = sw (X - cw) and the normalised points."""

    pixel_scale: float
    pixel_centre: tuple[float, float]
    world_scale: float
    world_centre: tuple[float, float, float]
    points_world: np.ndarray
    pixels: np.ndarray


def check_correspondences(points_world: np.ndarray, pixels: np.ndarray,
                          min_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (n, 3) world points and (n, 2) pixels as float arrays, or refuse them."""
    points_world, pixels, _ = check_arrays(points_world, pixels)
    if len(points_world) < min_points:
        raise TooFewLandmarksError(
            f'{len(points_world)} landmarks given, this solver needs at least {min_points}: '
            'add landmarks or use a model with fewer free internals')
    return points_world, pixels


def normalise(points_world: np.ndarray, pixels: np.ndarray) -> Normalisation:
    """Centre both point sets and scale them to RMS radius sqrt(2) (image), sqrt(3) (world)."""
    n = len(points_world)
    weights = np.full(n, 1.0 / n)
    # Matrix products instead of .mean(): this runs inside RANSAC, where call overhead counts.
    centre_px = weights @ pixels
    pixels_c = pixels - centre_px
    spread_px = math.sqrt(np.vdot(pixels_c, pixels_c) / n)
    if not spread_px > 0.0:
        raise DegenerateConfigurationError(
            'all landmarks project to the same pixel: move the camera or add landmarks')
    centre_w = weights @ points_world
    points_c = points_world - centre_w
    spread_w = math.sqrt(np.vdot(points_c, points_c) / n)
    if not spread_w > 0.0:
        raise DegenerateConfigurationError(
            'all landmarks are at the same world position: check the landmark map')
    s, sw = SQRT2 / spread_px, SQRT3 / spread_w
    return Normalisation(s, tuple(centre_px.tolist()), sw, tuple(centre_w.tolist()),
                         sw * points_c, s * pixels_c)


def dlt_rows(points_world: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Return the (2n, 12) DLT system A p = 0 for the row-major entries p of P (Eq. 1)."""
    n = len(points_world)
    homog = np.empty((n, 4))
    homog[:, :3] = points_world
    homog[:, 3] = 1.0
    rows = np.zeros((2 * n, 12))
    # u (p3 . X) - p1 . X = 0 and v (p3 . X) - p2 . X = 0, from lambda m = P X.
    rows[0::2, 0:4] = homog
    rows[0::2, 8:12] = -pixels[:, :1] * homog
    rows[1::2, 4:8] = homog
    rows[1::2, 8:12] = -pixels[:, 1:2] * homog
    return rows


def check_general_position(points_world: np.ndarray, leave_one_out: bool) -> None:
    """
    Refuse collinear or coplanar landmarks (with leave_one_out: all but any one coplanar).

    A free zero-skew camera has 10 unknowns. Coplanar landmarks fix only the 8-DOF
    homography; and a set that is coplanar except for one point gives the linear DLT only
    10 independent equations for the 11 ratios of P (a 2-D null space).
    """
    n = len(points_world)
    centred, scatter, (small, middle, large) = layout_spectrum(points_world)
    if not middle > COPLANAR_TOLERANCE ** 2 * large:
        raise DegenerateConfigurationError(
            'the landmarks are collinear: a line of points cannot fix the camera; '
            'add landmarks off that line')
    if not small > COPLANAR_TOLERANCE ** 2 * large:
        raise DegenerateConfigurationError(
            'coplanar landmarks leave pose + free internals undetermined (8 DOF homography '
            "vs 10 unknowns): use model 'focal' or 'calibrated', or add off-plane landmarks")
    if not leave_one_out:
        return
    # Without point i the scatter is S - c d_i d_i^T (c = n / (n - 1), d_i its offset from
    # the centroid), so det = det S - c d_i^T adj(S) d_i and trace = tr S - c |d_i|^2 for
    # all i at once; lambda_min / lambda_max >= 4 det / trace^3 then bounds the thinness.
    (s00, s01, s02), (_, s11, s12), (_, _, s22) = scatter.tolist()
    adjugate = np.array([[s11 * s22 - s12 * s12, s02 * s12 - s01 * s22, s01 * s12 - s02 * s11],
                         [s02 * s12 - s01 * s22, s00 * s22 - s02 * s02, s01 * s02 - s00 * s12],
                         [s01 * s12 - s02 * s11, s01 * s02 - s00 * s12, s00 * s11 - s01 * s01]])
    det = s00 * adjugate[0, 0] + s01 * adjugate[0, 1] + s02 * adjugate[0, 2]
    c = n / (n - 1.0)
    det_loo = det - c * ((centred @ adjugate) * centred).sum(axis=1)
    trace_loo = (s00 + s11 + s22) - c * (centred * centred).sum(axis=1)
    suspect = 4.0 * det_loo < COPLANAR_TOLERANCE ** 2 * trace_loo ** 3
    if not suspect.any():
        return
    for i in np.flatnonzero(suspect).tolist():
        d = centred[i]
        small, _, large = symmetric_eigenvalues((scatter - c * np.outer(d, d)).tolist())
        if not small > COPLANAR_TOLERANCE ** 2 * large:
            raise DegenerateConfigurationError(
                f'all landmarks but #{i} are coplanar: one off-plane point leaves the linear '
                'DLT with a 2-D null space, so pose + free internals stay undetermined; add '
                "another off-plane landmark or use model 'focal' or 'calibrated'")


def decompose_rows(rows: list, norm: Normalisation, points_h: list | None = None
                   ) -> Candidate | None:
    """
    Split a normalised P~ = K~ [R | t~] (nested 3x4 list) into a Candidate in pixels.

    The overall sign of P~ is fixed so det(M) > 0 for its left 3x3 block M: with a
    positive-diagonal K that is the only sign giving det R = +1. M = K R is factored by
    Gram-Schmidt on the rows of M from the bottom up, in plain floats (a 3x3 is too small
    for numpy calls to pay off); K's skew K[0, 1] is dropped. The normalisation maps back as
    K = T^-1 K~ and t = t~ / sw - R cw. Returns None when M is singular or, if the
    normalised homogeneous points `points_h` are given, when any has depth <= 0.
    """
    (a11, a12, a13, a14), (a21, a22, a23, a24), (a31, a32, a33, a34) = rows
    det = (a11 * (a22 * a33 - a23 * a32) - a12 * (a21 * a33 - a23 * a31)
           + a13 * (a21 * a32 - a22 * a31))
    if not (math.isfinite(det) and det != 0.0):
        return None
    if det < 0.0:
        a11, a12, a13, a14 = -a11, -a12, -a13, -a14
        a21, a22, a23, a24 = -a21, -a22, -a23, -a24
        a31, a32, a33, a34 = -a31, -a32, -a33, -a34
    if points_h is not None:
        # Depth is K33 (r3 . X + t3) = p3 . X (Eq. 1): the same sign in normalised space.
        for x, y, z, w in points_h:
            if a31 * x + a32 * y + a33 * z + a34 * w <= 0.0:
                return None
    k33 = math.sqrt(a31 * a31 + a32 * a32 + a33 * a33)
    r31, r32, r33 = a31 / k33, a32 / k33, a33 / k33
    k23 = a21 * r31 + a22 * r32 + a23 * r33
    w1, w2, w3 = a21 - k23 * r31, a22 - k23 * r32, a23 - k23 * r33
    k22 = math.sqrt(w1 * w1 + w2 * w2 + w3 * w3)
    if not k22 > 0.0:
        return None  # rank-deficient left block: no camera (degenerate sample)
    r21, r22, r23 = w1 / k22, w2 / k22, w3 / k22
    k13 = a11 * r31 + a12 * r32 + a13 * r33
    w1, w2, w3 = a11 - k13 * r31, a12 - k13 * r32, a13 - k13 * r33
    k12 = w1 * r21 + w2 * r22 + w3 * r23
    w1, w2, w3 = w1 - k12 * r21, w2 - k12 * r22, w3 - k12 * r23
    k11 = math.sqrt(w1 * w1 + w2 * w2 + w3 * w3)
    if not k11 > 0.0:
        return None
    # P~[:, 3] = K~ t~: back-substitution in the upper-triangular K~.
    t3 = a34 / k33
    t2 = (a24 - k23 * t3) / k22
    t1 = (a14 - k12 * t2 - k13 * t3) / k11
    r11, r12, r13 = w1 / k11, w2 / k11, w3 / k11
    # t = t~ / sw - R cw.
    sw = norm.world_scale
    cx, cy, cz = norm.world_centre
    translation = np.array([t1 / sw - (r11 * cx + r12 * cy + r13 * cz),
                            t2 / sw - (r21 * cx + r22 * cy + r23 * cz),
                            t3 / sw - (r31 * cx + r32 * cy + r33 * cz)])
    scale = 1.0 / (norm.pixel_scale * k33)
    cu, cv = norm.pixel_centre
    rotation = np.array([[r11, r12, r13], [r21, r22, r23], [r31, r32, r33]])
    return Candidate(rotation, translation,
                     Intrinsics(k11 * scale, k22 * scale, k13 * scale + cu, k23 * scale + cv))


def all_in_front(candidate: Candidate, points_world: np.ndarray) -> bool:
    """Return True when every point has positive depth r3 . P + t3."""
    depth = points_world @ candidate.rotation[2] + candidate.translation[2]
    return bool(depth.min() > 0.0)
