"""
Sec. 3.2: the rotation between two upward views and the unknown ceiling structure.

Frames as in ``rotation_z`` (Eq. 7): ceiling points on Z = 0, camera looking along +Z,
rotated by theta about Z; the reference view has theta' = 0, which fixes the world X, Y
axes (X along its image u, Y along its image v). Heights t3 and internals may differ
between the views: they cancel in the invariants.

Equations. Eq. 13 (printed correctly) is Eq. 8 divided by cos theta:
X_ij + Y_ij tan - K (X_ik + Y_ik tan) = 0 and X_ij tan - Y_ij - J (X_ik tan - Y_ik) = 0.
We use it multiplied by (u_i - u_k) cos theta, resp. -(v_i - v_k) cos theta:

    (u_i - u_k) (X_ij c + Y_ij s) - (u_i - u_j) (X_ik c + Y_ik s) = 0,
    (v_i - v_k) (-X_ij s + Y_ij c) - (v_i - v_j) (-X_ik s + Y_ik c) = 0,

which is linear in pixels (no division by a small u_i - u_k), defined at theta = 90 deg
where tan is not, and linear in (cos, sin). Typos: Eq. 14 says M is 4 x 8, but the
unknown of Eq. 15 has 6 entries (X_12, Y_12, X_13, Y_13, X_14, Y_14), so M(theta) is
4 x 6 for four points (2 (n - 2) x 2 (n - 1) for n), and A of Eq. 17 is 8 x 6.

Roots. det(A^T A) = 0 holds only for noise-free pixels: A^T A is positive semi-definite, so
det(A^T A) is a sum of squares whose real roots become (positive) local minima under any
noise; "solving the polynomial" as printed finds nothing then. We therefore minimise the
smallest singular value of A(theta) (a 1-D scan over [0, pi), the period of A up to sign,
then Brent refinement of each local minimum); with exact pixels its minima are the roots.
The polynomial also has the mirror root -theta (structure Y -> -Y, which the invariants
cannot see since they are blind to the sign of fy), and tan fixes theta modulo pi only. Both
ambiguities are settled by the sign of the measurements with fx, fy, t3 > 0: the reference
view must have u increasing with X and v with Y, the other view u with X cos + Y sin and v
with -X sin + Y cos. The structure is the singular vector of the smallest singular value
(the eigenvector of the smallest eigenvalue of A^T A), with the first point at the origin,
scaled by one known length.

Degenerate motions: at theta = 0 or 90 deg (mod 180) the second view repeats the
information of the first (only X-ratios and Y-ratios), the relative scale of the X and Y
axes is free and the null space is 2-D; refused, as are fewer than 4 points.
"""

import math
from typing import Tuple

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import (DegenerateConfigurationError, NonFiniteInputError, ShapeMismatchError,
                      TooFewLandmarksError)
from ..invariants import choose_triplets

MIN_POINTS = 4
SCAN_STEPS = 360
# Second-smallest / largest singular value at the solution below which the null space is
# taken as 2-D (rotation near 0 or 90 deg, or collinear points): refused.
NULL_SPACE_GAP = 1e-4


def _view_rows(pixels: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (rows_cos, rows_sin): the scaled Eq. 13 rows of one view, linear in (cos, sin).

    Columns are the absolute coordinates (X_0, Y_0, X_1, Y_1, ...); row = c rows_cos +
    s rows_sin. Pixels are centred and scaled so both views weigh alike.
    """
    n = len(pixels)
    pix = pixels - pixels.mean(axis=0)
    pix = pix / max(float(np.sqrt((pix ** 2).sum(axis=1).mean())), 1e-300)
    triplets = choose_triplets(pix)
    rows_c, rows_s = [], []
    for i, j, k in triplets.u:
        wk, wj = pix[i, 0] - pix[k, 0], pix[i, 0] - pix[j, 0]
        # wk (X_ij c + Y_ij s) - wj (X_ik c + Y_ik s)
        rc, rs = np.zeros(2 * n), np.zeros(2 * n)
        for p, coef in ((i, wk - wj), (j, -wk), (k, wj)):
            rc[2 * p] += coef
            rs[2 * p + 1] += coef
        rows_c.append(rc)
        rows_s.append(rs)
    for i, j, k in triplets.v:
        wk, wj = pix[i, 1] - pix[k, 1], pix[i, 1] - pix[j, 1]
        # wk (-X_ij s + Y_ij c) - wj (-X_ik s + Y_ik c)
        rc, rs = np.zeros(2 * n), np.zeros(2 * n)
        for p, coef in ((i, wk - wj), (j, -wk), (k, wj)):
            rc[2 * p + 1] += coef
            rs[2 * p] -= coef
        rows_c.append(rc)
        rows_s.append(rs)
    return np.array(rows_c), np.array(rows_s)


def measurement_matrix(pixels_ref: np.ndarray, pixels_other: np.ndarray,
                       theta: float) -> np.ndarray:
    """
    Return A(theta) of Eq. 17 (reference rows at theta' = 0 over the other view's rows).

    Columns: (X_1, Y_1, ..., X_{n-1}, Y_{n-1}) relative to the first point (which is the
    origin), i.e. minus the X_1j, Y_1j of Eq. 15: a 4 (n - 2) x 2 (n - 1) matrix.
    """
    ref_c, _ = _view_rows(np.asarray(pixels_ref, dtype=float))
    oth_c, oth_s = _view_rows(np.asarray(pixels_other, dtype=float))
    full = np.vstack((ref_c, math.cos(theta) * oth_c + math.sin(theta) * oth_s))
    return full[:, 2:]


def _check(pixels_ref, pixels_other) -> Tuple[np.ndarray, np.ndarray]:
    ref = np.asarray(pixels_ref, dtype=float)
    oth = np.asarray(pixels_other, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != 2 or ref.shape != oth.shape:
        raise ShapeMismatchError(
            f'pixels_ref and pixels_other must both be (n, 2), got {ref.shape} and {oth.shape}')
    if not (np.isfinite(ref).all() and np.isfinite(oth).all()):
        raise NonFiniteInputError('pixels hold NaN or infinity: drop those points')
    if len(ref) < MIN_POINTS:
        raise TooFewLandmarksError(
            f'{len(ref)} ceiling points; Sec. 3.2 needs at least {MIN_POINTS} seen in both views')
    return ref, oth


def _signed_correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float((a - a.mean()) @ (b - b.mean()))


def solve_ceiling_structure(pixels_ref: np.ndarray, pixels_other: np.ndarray,
                            known_length: Tuple[int, int, float]
                            ) -> Tuple[float, np.ndarray]:
    """
    Return (theta, points_xy): the other view's rotation (rad) and the ceiling structure.

    ``pixels_ref`` and ``pixels_other`` (n, 2) are the same n >= 4 ceiling points in the
    reference (theta' = 0) and the other upward view; ``known_length = (i, j, L)`` says
    points i and j are L apart. ``points_xy`` (n, 2) has the first point at the origin
    and the reference view's axes. Raises TooFewLandmarksError, ShapeMismatchError,
    DegenerateConfigurationError (collinear image points, or a rotation between the views
    near a multiple of 90 deg, where the X / Y scale ratio is unobservable).
    """
    ref, oth = _check(pixels_ref, pixels_other)
    n = len(ref)
    i_len, j_len, length = known_length
    if not (0 <= int(i_len) < n and 0 <= int(j_len) < n and int(i_len) != int(j_len)):
        raise ShapeMismatchError(f'known_length indices {i_len}, {j_len} must be two of 0..{n-1}')
    if not (math.isfinite(length) and length > 0.0):
        raise ShapeMismatchError(f'known_length L must be positive, got {length}')
    for pix in (ref, oth):
        centred = pix - pix.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if not sv[1] > 1e-9 * sv[0]:
            raise DegenerateConfigurationError(
                'the ceiling points are collinear in an image: Sec. 3.2 needs >= 4 points in '
                'general position on the ceiling')
    ref_c, _ = _view_rows(ref)
    oth_c, oth_s = _view_rows(oth)
    ref_c, oth_c, oth_s = ref_c[:, 2:], oth_c[:, 2:], oth_s[:, 2:]

    def matrix(theta: float) -> np.ndarray:
        return np.vstack((ref_c, math.cos(theta) * oth_c + math.sin(theta) * oth_s))

    def smallest(theta: float) -> float:
        return float(np.linalg.svd(matrix(theta), compute_uv=False)[-1])

    grid = np.pi * np.arange(SCAN_STEPS) / SCAN_STEPS
    values = np.array([smallest(t) for t in grid])
    step = grid[1] - grid[0]
    minima = [m for m in range(SCAN_STEPS)
              if values[m] <= values[m - 1] and values[m] <= values[(m + 1) % SCAN_STEPS]]
    refined = []
    for m in minima:
        found = minimize_scalar(smallest, bracket=(grid[m] - step, grid[m], grid[m] + step),
                                tol=1e-12)
        theta = float(found.x)
        _, sv, vh = np.linalg.svd(matrix(theta))
        refined.append((theta, sv, vh))
    best_sv = min(refined, key=lambda item: item[1][-1])[1]
    if not best_sv[-2] > NULL_SPACE_GAP * best_sv[0]:
        raise DegenerateConfigurationError(
            'the rotation between the views is too close to a multiple of 90 deg (or the '
            'points are degenerate): the null space of A is 2-D and the ratio of the X and Y '
            'scales is unobservable; take the second view at another heading')
    solutions = []
    for theta, sv, vh in refined:
        structure = np.concatenate(([0.0, 0.0], vh[-1])).reshape(n, 2)
        if _signed_correlation(ref[:, 0], structure[:, 0]) < 0.0:
            structure = -structure
        if _signed_correlation(ref[:, 1], structure[:, 1]) <= 0.0:
            continue  # the mirror root (Y -> -Y, theta -> -theta)
        for candidate in (theta, theta + math.pi):
            c, s = math.cos(candidate), math.sin(candidate)
            along_u = structure[:, 0] * c + structure[:, 1] * s
            along_v = -structure[:, 0] * s + structure[:, 1] * c
            if (_signed_correlation(oth[:, 0], along_u) > 0.0
                    and _signed_correlation(oth[:, 1], along_v) > 0.0):
                solutions.append((float(sv[-1]), candidate, structure, sv))
    if not solutions:
        raise DegenerateConfigurationError(
            'no rotation makes both views agree in sign with an upward camera (fx, fy, t3 > '
            '0): check the point order and that both views look up at the ceiling')
    _, theta, structure, _ = min(solutions, key=lambda item: item[0])
    distance = float(np.linalg.norm(structure[int(i_len)] - structure[int(j_len)]))
    if not distance > 0.0:
        raise DegenerateConfigurationError('the known-length points coincide in the structure')
    return math.remainder(theta, 2.0 * math.pi), structure * (length / distance)
