"""
Sec. 3.1: camera rotating about Z only, looking straight up at ceiling landmarks.

Frames the paper assumes (Eq. 7). World X_w Y_w Z_w with the ceiling landmarks on the plane
Z_w = 0; the camera axes are parallel to the world axes up to a rotation theta about Z:
world->camera X_cam = R X + t with

    R = Rz(-theta) = [[cos, sin, 0], [-sin, cos, 0], [0, 0, 1]],   t = (t1, t2, t3),

so the optical axis (camera z) is world +Z and the camera sits at -R^T t, t3 below the
ceiling (t3 > 0 puts the ceiling in front). With Eq. 4 a ceiling point projects as Eq. 7,
u = fx (X cos + Y sin + t1) / t3 + u0, v = fy (-X sin + Y cos + t2) / t3 + v0, and a
landmark hanging off the ceiling at height Z_j (Z_j < 0: below it) has depth Z_j + t3.
If the image v axis points down, as in the optical frame, world Y is camera y at theta = 0.

Solution (all checked against the printed equations in test/test_special_cases.py):

* theta (Eq. 9). Both printed forms are right: tan = (X_ij - K X_ik) / (K Y_ik - Y_ij)
  = (Y_ij - J Y_ik) / (X_ij - J X_ik). They fix theta modulo pi only; the sign of the
  measurements fixes the rest: u_i - u_j = (fx / t3) (X_ij cos + Y_ij sin) with
  fx / t3 > 0. With >= 3 ceiling points we use the affine form of the same equations:
  u = A X + B Y + C with (A, B) = (fx / t3) (cos, sin) and v = E X + F Y + G with
  (F, -E) = (fy / t3) (cos, sin), fitted by least squares, and theta = atan2(B - E, A + F)
  (the two estimates of Eq. 9 summed with their signal weights fx / t3, fy / t3; for three
  points A / B and -E / F are exactly the two printed expressions).
* t1, t2 (Eq. 11), one equation per off-ceiling landmark j, with (i, k) two ceiling points:
  (b_j - d_j) t1 + (c_j - a_j) t2 = a_j d_j - c_j b_j (printed correctly). Z_j cancels.
  One off-ceiling landmark therefore gives ONE equation in two unknowns: the paper's
  "at least one landmark off the plane" is a counting slip; at least two are needed
  (8 unknowns theta, t, fx, fy, u0, v0; the ceiling points give 5 independent numbers,
  each off-ceiling point 2, hence 5 + 2 m >= 8 needs m >= 2).
* t3 (Eq. 12): t3 = Z_j (c_j + t1) / (a_j - c_j) = Z_j (d_j + t2) / (b_j - d_j) (printed
  correctly), solved by least squares over all off-ceiling landmarks and both forms.
* Eq. 10 has a sign typo: the numerators read "+ K_ik" and "+ J_ik"; the derivation gives
  t3 / Z_j = (a_i + t1 - K_ik) / (K_ik + a_j - a_i) (and likewise with J_ik, b), which is
  what Eq. 12 (c_j = a_i - K_ik) uses. See ``t3_over_z_eq10``.

The internals follow by linear least squares of u on (x, 1) and v on (y, 1).
"""

import math
from typing import Tuple

import numpy as np

from .projective import check_correspondences
from ..candidate import Candidate, Intrinsics
from ..errors import DegenerateConfigurationError

MIN_CEILING = 3
MIN_OFF_CEILING = 2
# A landmark is on the ceiling when |Z| <= this x the landmark spread.
PLANE_TOLERANCE = 1e-6
# Reciprocal condition number of the Eq. 11 system below which t1, t2 are refused.
EQ11_RCOND = 1e-9


def rotation_about_z(theta: float) -> np.ndarray:
    """Return the world->camera rotation of Eq. 7, Rz(-theta)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def tan_theta_eq9(k: float, j: float, p_i, p_j, p_k) -> Tuple[float, float]:
    """
    Return the two expressions of Eq. 9 for tan theta from ceiling points i, j, k.

    tan = (-K X_ik + X_ij) / (K Y_ik - Y_ij) = (-J Y_ik + Y_ij) / (J X_ki - X_ji), with
    K = (u_i - u_j) / (u_i - u_k), J = (v_i - v_j) / (v_i - v_k), P_pq = P_p - P_q. Both are
    correct as printed (the second denominator J X_ki - X_ji equals X_ij - J X_ik).
    """
    p_i, p_j, p_k = (np.asarray(p, dtype=float) for p in (p_i, p_j, p_k))
    x_ij, y_ij = p_i[0] - p_j[0], p_i[1] - p_j[1]
    x_ik, y_ik = p_i[0] - p_k[0], p_i[1] - p_k[1]
    with np.errstate(divide='ignore', invalid='ignore'):
        from_k = (-k * x_ik + x_ij) / (k * y_ik - y_ij)
        from_j = (-j * y_ik + y_ij) / (j * (-x_ik) - (-x_ij))
    return float(from_k), float(from_j)


def t3_over_z_eq10(theta: float, t1: float, t2: float, k: float, j: float, p_i, p_j,
                   p_k) -> Tuple[float, float]:
    """
    Return t3 / Z_j from both lines of Eq. 10, corrected (i, k on the ceiling, j off it).

    With a_p = X_p cos + Y_p sin, b_p = -X_p sin + Y_p cos, K_ik = K (a_i - a_k) and
    J_ik = J (b_i - b_k): t3 / Z_j = (a_i + t1 - K_ik) / (K_ik + a_j - a_i)
    = (b_i + t2 - J_ik) / (J_ik + b_j - b_i). The paper prints "+ K_ik" / "+ J_ik" in the
    numerators: from K (a_i - a_k) / t3 = (a_i + t1) / t3 - (a_j + t1) / (t3 + Z_j) one gets
    (a_i + t1 - K_ik) (t3 + Z_j) = (a_j + t1) t3, i.e. the minus sign.
    """
    c, s = math.cos(theta), math.sin(theta)
    a = [p[0] * c + p[1] * s for p in (p_i, p_j, p_k)]
    b = [-p[0] * s + p[1] * c for p in (p_i, p_j, p_k)]
    k_ik = k * (a[0] - a[2])
    j_ik = j * (b[0] - b[2])
    return ((a[0] + t1 - k_ik) / (k_ik + a[1] - a[0]),
            (b[0] + t2 - j_ik) / (j_ik + b[1] - b[0]))


def _fit_axis(x: np.ndarray, pixels: np.ndarray) -> Tuple[float, float]:
    (f, c0), *_ = np.linalg.lstsq(np.column_stack((x, np.ones_like(x))), pixels, rcond=None)
    return float(f), float(c0)


def solve_rotation_z(points_world: np.ndarray, pixels: np.ndarray) -> list[Candidate]:
    """
    Return [the camera] of Sec. 3.1 from >= 3 ceiling (Z = 0) and >= 2 off-ceiling landmarks.

    Frames as in the module docstring (paper's frame: ceiling Z = 0, camera looking along
    +Z, rotated by theta about Z). Raises DegenerateConfigurationError when the landmarks
    are not in that configuration (fewer than 3 non-collinear landmarks on Z = 0, or fewer
    than 2 off it, or off-ceiling landmarks whose Eq. 11 rows are parallel); returns []
    when the solution puts a landmark behind the camera or needs a negative focal length.
    """
    points, pix = check_correspondences(points_world, pixels, MIN_CEILING + MIN_OFF_CEILING)
    spread = float(np.abs(points - points.mean(axis=0)).max()) or 1.0
    on = np.abs(points[:, 2]) <= PLANE_TOLERANCE * spread
    required = ('Sec. 3.1 needs >= 3 non-collinear landmarks on the ceiling plane Z = 0 of '
                'the world frame and >= 2 landmarks off it (Z != 0)')
    ceiling, off = np.flatnonzero(on), np.flatnonzero(~on)
    if len(ceiling) < MIN_CEILING or len(off) < MIN_OFF_CEILING:
        raise DegenerateConfigurationError(
            f'{required}; got {len(ceiling)} on and {len(off)} off the plane')
    xy = points[ceiling, :2]
    design = np.column_stack((xy, np.ones(len(ceiling))))
    if np.linalg.matrix_rank(design, tol=1e-9 * spread) < 3:
        raise DegenerateConfigurationError(f'{required}; the ceiling landmarks are collinear')
    (a_u, b_u, _), *_ = np.linalg.lstsq(design, pix[ceiling, 0], rcond=None)
    (e_v, f_v, _), *_ = np.linalg.lstsq(design, pix[ceiling, 1], rcond=None)
    theta = math.atan2(b_u - e_v, a_u + f_v)
    c, s = math.cos(theta), math.sin(theta)
    a = points[:, 0] * c + points[:, 1] * s
    b = -points[:, 0] * s + points[:, 1] * c
    # Ceiling pairs with the widest image baselines keep K and J well conditioned.
    i_u, k_u = ceiling[np.argmin(pix[ceiling, 0])], ceiling[np.argmax(pix[ceiling, 0])]
    i_v, k_v = ceiling[np.argmin(pix[ceiling, 1])], ceiling[np.argmax(pix[ceiling, 1])]
    with np.errstate(divide='ignore', invalid='ignore'):
        k_inv = (pix[i_u, 0] - pix[off, 0]) / (pix[i_u, 0] - pix[k_u, 0])
        j_inv = (pix[i_v, 1] - pix[off, 1]) / (pix[i_v, 1] - pix[k_v, 1])
    c_j = a[i_u] - k_inv * (a[i_u] - a[k_u])
    d_j = b[i_v] - j_inv * (b[i_v] - b[k_v])
    a_j, b_j = a[off], b[off]
    rows = np.column_stack((b_j - d_j, c_j - a_j))
    rhs = a_j * d_j - c_j * b_j
    if not (np.isfinite(rows).all() and np.isfinite(rhs).all()):
        raise DegenerateConfigurationError(
            f'{required}; the ceiling landmarks share an image coordinate')
    sv = np.linalg.svd(rows, compute_uv=False)
    if not sv[-1] > EQ11_RCOND * sv[0]:
        raise DegenerateConfigurationError(
            f'{required}; the off-ceiling landmarks give parallel Eq. 11 rows (t1, t2 not '
            'determined): hang them at other (X, Y) positions')
    (t1, t2), *_ = np.linalg.lstsq(rows, rhs, rcond=None)
    z_j = points[off, 2]
    lhs = np.concatenate((a_j - c_j, b_j - d_j))
    rhs3 = np.concatenate((z_j * (c_j + t1), z_j * (d_j + t2)))
    t3 = float(lhs @ rhs3 / (lhs @ lhs))
    rotation = rotation_about_z(theta)
    translation = np.array([t1, t2, t3], dtype=float)
    cam = points @ rotation.T + translation
    if not (cam[:, 2] > 0.0).all():
        return []
    fx, u0 = _fit_axis(cam[:, 0] / cam[:, 2], pix[:, 0])
    fy, v0 = _fit_axis(cam[:, 1] / cam[:, 2], pix[:, 1])
    if not (fx > 0.0 and fy > 0.0):
        return []
    return [Candidate(rotation, translation, Intrinsics(fx, fy, u0, v0))]
