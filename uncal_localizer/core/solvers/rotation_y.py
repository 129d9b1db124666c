"""
Sec. 3.3: a horizontal camera rotating about the world Y axis, closed form (Eqs. 19-23).

Frames the paper assumes (Eq. 18): world->camera X_cam = R X + t with

    R = Ry(theta) = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]],   t = (t1, t2, t3),

so the camera y axis is the world Y axis (the vertical: with image v pointing down, as in
the optical frame, world Y points down), the ground plane is X Z and the depth of a point
is -X sin + Z cos + t3 (t3 is the depth of the points on the Y axis, > 0).

Required landmarks (the paper's configuration): two on the world Y axis (i, j: X = Z = 0,
Y_i != Y_j), at least two on the X Y plane (k, l: Z = 0, X != 0) and at least one on the
Y Z plane (m: X = 0, Z != 0). Any further landmarks help the final t1 / internals fit.

Equations, with J_p = (v_i - v_j) / (v_i - v_p) and Y_ij = Y_i - Y_j:

* Eq. 19 is right: J_k = Y_ij / ((Y_i + t2) - (Y_k + t2) / (1 - X_k sin / t3)); K_k = 0.
* Eq. 20 has typos: it prints K_l = (u_i - u_l) / (u_i - u_l) and J_l = (v_i - v_l) /
  (v_i - v_l), both identically 1, and "Y_i - Y_l" in the numerator. Correct:
  K_l = (u_i - u_j) / (u_i - u_l) = 0 and J_l = (v_i - v_j) / (v_i - v_l)
  = Y_ij / ((Y_i + t2) - (Y_l + t2) / (1 - X_l sin / t3)).
* Eq. 21 and 22 are right: t3 / sin = X_k N_k / D_k = T_s and t3 / cos = -Z_m N_m / D_m =
  T_c with N_p = (1 - J_p) Y_i - Y_j - J_p t2 and D_p = Y_i - Y_j + J_p (Y_p - Y_i). In
  general, for any landmark p off the Y axis, (X_p w - Z_p w') N_p(t2) = D_p with
  w = sin / t3 and w' = cos / t3. We solve the X Y plane landmarks for (w, w t2), which is
  linear (two landmarks: exactly the paper's elimination of t2 from Eq. 21), then the Y Z
  plane landmarks for w'. Solving for w, w' rather than T_s, T_c avoids the division by
  D_p, which vanishes at sin = 0 resp. cos = 0.
* "tan theta = T_c / T_s" is right but fixes theta modulo pi only; with t3 > 0 the signs
  of sin = t3 / T_s and cos = t3 / T_c fix the quadrant: theta = atan2(w, w') and
  t3 = 1 / hypot(w, w').
* The text after Eq. 22 says K_k vanishes "in Equation 18": it is Eq. 19.
* Eq. 23 is right (``t1_eq23``); we use its least-squares form over all landmarks:
  u_p = fx (b_p / a_p) + (fx t1) (1 / a_p) + u0 is linear in (fx, fx t1, u0), which for
  three landmarks is Eq. 23 exactly; v_p = fy (Y_p + t2) / a_p + v0 gives fy, v0.

Degenerate: sin theta ~ 0 (the X Y plane landmarks then sit at the depth of the Y axis and
t2 is unobservable from them): refused.
"""

import math
from typing import Dict, Optional, Sequence

import numpy as np

from .projective import check_correspondences
from ..candidate import Candidate, Intrinsics
from ..errors import DegenerateConfigurationError

ROLE_TOLERANCE = 1e-6
MIN_SIN = 1e-3
REQUIRED = ('Sec. 3.3 needs two landmarks on the world Y axis (X = Z = 0, different Y), '
            'two on the X Y plane (Z = 0, X != 0) and one on the Y Z plane (X = 0, Z != 0)')


def rotation_about_y(theta: float) -> np.ndarray:
    """Return the world->camera rotation of Eq. 18, Ry(theta)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def t1_eq23(theta: float, t3: float, k_ijk: float, p_i, p_j, p_k) -> float:
    """
    Return t1 of Eq. 23 from one general-position triplet (printed correctly).

    t1 = (K (b/a - f/e) - (b/a - d/c)) / ((1/a - 1/c) - K (1/a - 1/e)) with a, c, e the
    depths -X sin + Z cos + t3 and b, d, f the X cos + Z sin of points i, j, k.
    """
    cs, sn = math.cos(theta), math.sin(theta)
    depth = [-p[0] * sn + p[2] * cs + t3 for p in (p_i, p_j, p_k)]
    along = [p[0] * cs + p[2] * sn for p in (p_i, p_j, p_k)]
    a, c, e = depth
    b, d, f = along
    return ((k_ijk * (b / a - f / e) - (b / a - d / c))
            / ((1.0 / a - 1.0 / c) - k_ijk * (1.0 / a - 1.0 / e)))


def _detect_roles(points: np.ndarray, tol: float) -> Dict[str, list]:
    on_x0 = np.abs(points[:, 0]) <= tol
    on_z0 = np.abs(points[:, 2]) <= tol
    axis = np.flatnonzero(on_x0 & on_z0)
    if len(axis) >= 2:
        ys = points[axis, 1]
        axis = [int(axis[np.argmin(ys)]), int(axis[np.argmax(ys)])]
    return {'y_axis': list(axis), 'xy_plane': np.flatnonzero(on_z0 & ~on_x0).tolist(),
            'yz_plane': np.flatnonzero(on_x0 & ~on_z0).tolist()}


def _check_roles(points: np.ndarray, roles: Dict[str, Sequence[int]], tol: float) -> None:
    n = len(points)
    try:
        axis = [int(i) for i in roles['y_axis']]
        xy = [int(i) for i in roles['xy_plane']]
        yz = [int(i) for i in roles['yz_plane']]
    except (KeyError, TypeError) as error:
        raise DegenerateConfigurationError(
            f"{REQUIRED}; roles must map 'y_axis', 'xy_plane', 'yz_plane' to indices "
            f'({error})') from None
    if len(axis) != 2 or len(xy) < 2 or len(yz) < 1:
        raise DegenerateConfigurationError(
            f'{REQUIRED}; got {len(axis)} on the Y axis, {len(xy)} on X Y, {len(yz)} on Y Z')
    used = axis + xy + yz
    if len(set(used)) != len(used) or min(used) < 0 or max(used) >= n:
        raise DegenerateConfigurationError(f'{REQUIRED}; role indices must be distinct, < {n}')
    p = points
    if (np.abs(p[axis][:, [0, 2]]).max() > tol
            or abs(p[axis[0], 1] - p[axis[1], 1]) <= tol):
        raise DegenerateConfigurationError(f'{REQUIRED}; landmarks {axis} are not two distinct '
                                           'points on the Y axis')
    if np.abs(p[xy, 2]).max() > tol or np.abs(p[xy, 0]).min() <= tol:
        raise DegenerateConfigurationError(f'{REQUIRED}; landmarks {xy} are not on the X Y '
                                           'plane off the Y axis')
    if np.abs(p[yz, 0]).max() > tol or np.abs(p[yz, 2]).min() <= tol:
        raise DegenerateConfigurationError(f'{REQUIRED}; landmarks {yz} are not on the Y Z '
                                           'plane off the Y axis')


def solve_rotation_y(points_world: np.ndarray, pixels: np.ndarray, *,
                     roles: Optional[Dict[str, Sequence[int]]] = None) -> list[Candidate]:
    """
    Return [the camera] of Sec. 3.3 in closed form, or [] if it is not a proper camera.

    ``roles`` maps 'y_axis' to the two landmark indices on the Y axis, 'xy_plane' to >= 2
    on the X Y plane and 'yz_plane' to >= 1 on the Y Z plane (default: detected from the
    coordinates). Raises DegenerateConfigurationError, naming the required configuration,
    when the landmarks are not in it or when sin theta ~ 0 makes t2 unobservable.
    """
    points, pix = check_correspondences(points_world, pixels, 5)
    spread = float(np.abs(points).max()) or 1.0
    tol = ROLE_TOLERANCE * spread
    if roles is None:
        roles = _detect_roles(points, tol)
    _check_roles(points, roles, tol)
    i, j = (int(r) for r in roles['y_axis'])
    xy = np.array(roles['xy_plane'], dtype=int)
    yz = np.array(roles['yz_plane'], dtype=int)
    y_i, y_j = points[i, 1], points[j, 1]
    v = pix[:, 1]
    with np.errstate(divide='ignore', invalid='ignore'):
        jp = (v[i] - v[j]) / (v[i] - v)
    if not np.isfinite(jp[np.concatenate((xy, yz))]).all():
        raise DegenerateConfigurationError(
            f'{REQUIRED}; a landmark shares the image row of the Y-axis landmark {i}')

    def n_and_d(p):
        base = (1.0 - jp[p]) * y_i - y_j
        return base, -jp[p], y_i - y_j + jp[p] * (points[p, 1] - y_i)

    base, slope, d = n_and_d(xy)
    x_p = points[xy, 0]
    rows = np.column_stack((x_p * base, x_p * slope))
    (w, q), *_ = np.linalg.lstsq(rows, d, rcond=None)
    base_m, slope_m, d_m = n_and_d(yz)
    if not abs(w) > 0.0:
        raise DegenerateConfigurationError(
            f'{REQUIRED}; sin theta = 0 (the camera looks along Z): the X Y plane landmarks '
            'are at the depth of the Y axis and t2 is unobservable; turn the camera')
    t2 = q / w
    coef = -points[yz, 2] * (base_m + slope_m * t2)
    w_prime = float(coef @ d_m / (coef @ coef))
    t3 = 1.0 / math.hypot(w, w_prime)
    sin, cos = w * t3, w_prime * t3
    if abs(sin) < MIN_SIN:
        raise DegenerateConfigurationError(
            f'{REQUIRED}; |sin theta| = {abs(sin):.1e} is too small: t2 is unobservable from '
            'the X Y plane landmarks; turn the camera away from the Z axis')
    theta = math.atan2(sin, cos)
    depth = -points[:, 0] * sin + points[:, 2] * cos + t3
    if not (depth > 0.0).all():
        return []
    along = points[:, 0] * cos + points[:, 2] * sin
    design = np.column_stack((along / depth, 1.0 / depth, np.ones(len(points))))
    (fx, g, u0), *_ = np.linalg.lstsq(design, pix[:, 0], rcond=None)
    design_v = np.column_stack(((points[:, 1] + t2) / depth, np.ones(len(points))))
    (fy, v0), *_ = np.linalg.lstsq(design_v, v, rcond=None)
    if not (fx > 0.0 and fy > 0.0):
        return []
    translation = np.array([g / fx, t2, t3], dtype=float)
    return [Candidate(rotation_about_y(theta), translation,
                      Intrinsics(float(fx), float(fy), float(u0), float(v0)))]
