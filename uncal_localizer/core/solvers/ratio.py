"""
The paper-literal solver (Sec. 2.1): fit the 6 pose parameters to the invariants of Eq. 6.

Kept for reproduction and comparison, not as the default. Its residuals K - f(pose) are
ratios (Eq. 5) whose denominators u_i - u_k can be small, so pixel noise is amplified
unevenly (by 1 / |u_i - u_k|) and the cost surface is badly conditioned, with poles where a
denominator vanishes; least squares on ratios is also not maximum likelihood for pixel
noise. The default solver therefore minimises pixel reprojection error with the internals
as nuisance parameters: the same information, with isotropic, well-scaled residuals.
After the fit the internals follow by linear least squares of u on [x, 1] and v on [y, 1].
"""

import math
from typing import Optional

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .dlt import solve_dlt
from .minimal5 import solve_minimal5
from .plausibility import rank_candidates
from .projective import all_in_front, check_correspondences
from ..candidate import Candidate, Intrinsics
from ..errors import PointsBehindCameraError, ShapeMismatchError
from ..invariants import choose_triplets, measured_invariants, predicted_invariants, Triplets

MIN_POINTS = 5
# Residual returned for a pose where a landmark is behind the camera (Eq. 6 undefined
# there, by this project's convention): large enough that the trust region backs off.
BEHIND_PENALTY = 1e3


def _initial_guess(points_world: np.ndarray, pixels: np.ndarray,
                   image_size: Optional[tuple]) -> Optional[Candidate]:
    """Return the DLT candidate (n >= 6) or the most plausible minimal one (n = 5)."""
    if len(points_world) >= 6:
        candidates = solve_dlt(points_world, pixels)
    else:
        candidates = rank_candidates(solve_minimal5(points_world, pixels), image_size,
                                     pixels=pixels)
    return candidates[0] if candidates else None


def _fit_internals(rotation: np.ndarray, translation: np.ndarray, points_world: np.ndarray,
                   pixels: np.ndarray) -> Optional[Candidate]:
    """
    Recover (fx, u0), (fy, v0) linearly from Eq. 4, fixing the sign conventions.

    The invariants are unchanged by x -> a x, y -> b y with a, b = +-1 (Eq. 5 is affine-
    invariant), i.e. by the rotations diag(a, b, ab) of the camera frame; pick the one that
    makes fx, fy and the depths positive. If none does, the fit is a mirror image: None.
    """
    cam = points_world @ rotation.T + translation
    x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    ones = np.ones_like(x)
    (fx, u0), *_ = np.linalg.lstsq(np.column_stack((x, ones)), pixels[:, 0], rcond=None)
    (fy, v0), *_ = np.linalg.lstsq(np.column_stack((y, ones)), pixels[:, 1], rcond=None)
    depth_sign = np.sign(cam[:, 2])
    if not (abs(depth_sign.sum()) == len(depth_sign) and fx != 0.0 and fy != 0.0):
        return None
    c = float(depth_sign[0])
    if math.copysign(1.0, fx) * math.copysign(1.0, fy) != c:
        return None
    flip = np.array([math.copysign(1.0, fx) * c, math.copysign(1.0, fy) * c, c])
    candidate = Candidate(flip[:, None] * rotation, flip * translation,
                          Intrinsics(abs(float(fx)), abs(float(fy)), float(u0), float(v0)))
    return candidate if all_in_front(candidate, points_world) else None


def solve_ratio(points_world: np.ndarray, pixels: np.ndarray, *,
                initial: Optional[Candidate] = None,
                triplets: Optional[Triplets] = None,
                image_size: Optional[tuple] = None) -> list[Candidate]:
    """
    Return [the pose fitted to the Eq. 6 invariants], or [] if the fit fails.

    The 6 pose parameters (rotation vector, translation) are refined by least squares from
    `initial`, else from solve_dlt (n >= 6) or the best-ranked solve_minimal5 candidate
    (n = 5; ranked by `image_size` when given, else by the pixel centroid, which picks the
    true root less often). Five points give 6 equations for 6 unknowns with up to 4 exact
    solutions, often only a degree or two apart, so at n = 5 even a close `initial` can
    converge to a neighbouring one. [] when there is no start, the optimiser does not
    converge, or the result puts a landmark behind the camera or needs a mirrored camera.
    """
    points_world, pixels = check_correspondences(points_world, pixels, MIN_POINTS)
    triplets = choose_triplets(pixels) if triplets is None else triplets
    k_measured, j_measured = measured_invariants(pixels, triplets)
    measured = np.concatenate((k_measured, j_measured))
    if len(measured) < 6:
        raise ShapeMismatchError(
            f'{len(measured)} invariants for 6 pose unknowns: pass at least 6 triplets '
            '(choose_triplets gives 2 (n - 2))')
    if initial is None:
        initial = _initial_guess(points_world, pixels, image_size)
        if initial is None:
            return []
    elif not all_in_front(initial, points_world):
        return []
    start = np.concatenate((Rotation.from_matrix(initial.rotation).as_rotvec(),
                            np.asarray(initial.translation, dtype=float)))

    def residuals(params: np.ndarray) -> np.ndarray:
        rotation = Rotation.from_rotvec(params[:3]).as_matrix()
        try:
            f, g = predicted_invariants(rotation, params[3:], points_world, triplets)
        except PointsBehindCameraError:
            return np.full(len(measured), BEHIND_PENALTY)
        r = measured - np.concatenate((f, g))
        return np.where(np.isfinite(r), r, BEHIND_PENALTY)

    try:
        result = least_squares(residuals, start, method='lm', x_scale='jac',
                               xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    except ValueError:
        # Residuals not finite at the start, or fewer residuals than parameters.
        return []
    if not (result.success and np.isfinite(result.x).all()):
        return []
    rotation = Rotation.from_rotvec(result.x[:3]).as_matrix()
    candidate = _fit_internals(rotation, result.x[3:], points_world, pixels)
    return [] if candidate is None else [candidate]
