"""
Input checks that raise the refusals of ``errors``, each saying what to change.

Thresholds (documented here, used by ``solve_pose``):

* Coplanar: smallest / largest singular value of the centred landmarks below 1e-3
  (4 mm of thickness over 4 m). Collinear: second / largest below 1e-3.
* Focal lengths must be at least 0.1 x and at most 100 x the larger image side (or,
  without an image size, the larger extent of the observed pixels, at least 100 px). The
  lower bound is a field of view of about 170 degrees: below it lie the degenerate fits
  that put the camera centre among the landmarks with a vanishing focal length.
* Aspect ratio: |fx / fy - 1| <= 0.3 (real sensors are within a few per cent; anamorphic
  lenses up to 1.33).
* Principal point: within the image grown by half its size on every side.
"""

import math
from typing import Optional, Sequence

import numpy as np

from .cameras import CameraModel
from .candidate import Candidate, Intrinsics
from .errors import (DegenerateConfigurationError, DuplicateIdError, ImplausibleIntrinsicsError,
                     NonFiniteInputError, PointsBehindCameraError, ShapeMismatchError,
                     TooFewLandmarksError)

COPLANAR_TOLERANCE = 1e-3
# Thinnest layout (smallest / largest singular value of the centred points, the two most
# out-of-plane left out: thinness_without) whose landmarks fix a view's free internals
# (interpolate_pose's station of unknown pose; frame mode's solve, pipeline). One view of a
# plane leaves two of them undetermined; near one the fit trades them for depth and its
# linearised covariance understates the error. Pinhole scenes, cubes squashed to a median
# thickness of 0.035 / 0.021 / 0.007 (interpolate_pose, 100 / 40 / 40 seeded scenes):
# camera-centre NEES mean 3.5 / 4.7 / 10.9 on 3 dof; darien_wall (0.0014-0.0025; 0.020
# fitted without its lens): NEES median 5.3, up to 25.
MIN_FREE_THICKNESS = 0.03
COLLINEAR_TOLERANCE = 1e-3
MAX_FOCAL_FACTOR = 100.0
MIN_FOCAL_FACTOR = 0.1
MAX_ASPECT_DEVIATION = 0.3
PRINCIPAL_POINT_MARGIN = 0.5


def check_arrays(points_world, pixels, sigmas=None, ids: Optional[Sequence] = None):
    """Return float (n, 3) points, (n, 2) pixels and (n,) sigmas or None, or refuse them."""
    points = np.asarray(points_world, dtype=float)
    pix = np.asarray(pixels, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ShapeMismatchError(
            f'points_world must be an (n, 3) array of landmark positions, got shape '
            f'{points.shape}')
    if pix.ndim != 2 or pix.shape[1] != 2:
        raise ShapeMismatchError(
            f'pixels must be an (n, 2) array of (u, v), got shape {pix.shape}')
    if points.shape[0] != pix.shape[0]:
        raise ShapeMismatchError(
            f'{points.shape[0]} landmarks but {pix.shape[0]} pixels: pass one pixel per '
            'landmark, row by row in the same order')
    # One sum is NaN/inf whenever an entry is (a finite overflow is re-checked exactly).
    if not math.isfinite(points.sum() + pix.sum()) and not (
            np.isfinite(points).all() and np.isfinite(pix).all()):
        bad = ~(np.isfinite(points).all(axis=1) & np.isfinite(pix).all(axis=1))
        raise NonFiniteInputError(
            f'rows {np.flatnonzero(bad).tolist()} of points_world / pixels hold NaN or '
            'infinity: drop those landmarks')
    sig = None
    if sigmas is not None:
        sig = np.asarray(sigmas, dtype=float)
        if sig.ndim == 0:
            sig = np.full(points.shape[0], float(sig))
        if sig.shape != (points.shape[0],):
            raise ShapeMismatchError(
                f'sigmas must be a scalar or one value per landmark ({points.shape[0]}), '
                f'got shape {sig.shape}')
        if not np.isfinite(sig).all():
            raise NonFiniteInputError('sigmas hold NaN or infinity: pass finite pixel sigmas')
        if np.any(sig <= 0.0):
            raise ShapeMismatchError('sigmas must be positive (pixels): drop zero entries')
    if ids is not None:
        id_list = list(ids)
        if len(id_list) != points.shape[0]:
            raise ShapeMismatchError(
                f'{len(id_list)} ids for {points.shape[0]} landmarks: pass one id per row')
        seen = set()
        duplicates = sorted({str(i) for i in id_list if i in seen or seen.add(i)})
        if duplicates:
            raise DuplicateIdError(
                f'landmark ids {duplicates} appear more than once: keep one observation per '
                'landmark (each row must be a different landmark)')
    return points, pix, sig


def symmetric_eigenvalues(m: list) -> tuple[float, float, float]:
    """Return the eigenvalues of a symmetric 3x3 (nested list), ascending (closed form)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = m
    off = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    d0, d1, d2 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * off) / 6.0)
    if p == 0.0:
        return q, q, q
    # det((A - q I) / p) / 2 = cos(3 phi) (Smith 1961).
    r = (d0 * (d1 * d2 - a12 * a12) - a01 * (a01 * d2 - a12 * a02)
         + a02 * (a01 * a12 - d1 * a02)) / (2.0 * p ** 3)
    phi = math.acos(min(1.0, max(-1.0, r))) / 3.0
    largest = q + 2.0 * p * math.cos(phi)
    smallest = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return smallest, 3.0 * q - largest - smallest, largest


def layout_spectrum(points_world: np.ndarray):
    """Return (centred points, 3x3 scatter, its eigenvalues ascending and clipped at 0)."""
    n = len(points_world)
    centred = points_world - np.full(n, 1.0 / n) @ points_world
    scatter = centred.T @ centred
    eigenvalues = tuple(max(e, 0.0) for e in symmetric_eigenvalues(scatter.tolist()))
    return centred, scatter, eigenvalues


def thinness_without(points_world: np.ndarray, count: int = 2) -> float:
    """
    Return the smallest / largest scatter eigenvalue of the layout without ``count`` landmarks.

    The landmarks left out are, one at a time, the one of largest leverage c_i^T S^-1 c_i
    (c_i its offset from the centroid, S the scatter): the one the layout's spread in some
    direction rests on most, as a single landmark off a plane does (its leverage is near
    1). So the result is how thin the layout is when its spread off a plane is not counted
    on its ``count`` most out-of-plane landmarks. Why: one view of a plane leaves two
    internals of a free camera undetermined, and the two equations of one landmark off the
    plane fix them exactly whatever its pixel (a mis-identified landmark included), leaving
    no residual to test it by; with two off the plane, one good and one wrong, the misfit
    is shared between them and neither stands out. Only a third lets the good ones outvote
    a wrong one.
    """
    points = np.asarray(points_world, dtype=float)
    for _ in range(count):
        if len(points) < 4:
            return 0.0
        centred = points - points.mean(axis=0)
        scatter = centred.T @ centred
        try:
            solved = np.linalg.solve(scatter, centred.T)
        except np.linalg.LinAlgError:
            return 0.0  # already coplanar (or collinear)
        leverage = np.einsum('ij,ji->i', centred, solved)
        points = np.delete(points, int(np.argmax(leverage)), axis=0)
    small, _, large = layout_spectrum(points)[2]
    return small / large if large > 0.0 else 0.0


def free_layout_thickness(points_world: np.ndarray) -> float:
    """
    Return how thick a layout is for one view's free internals (see MIN_FREE_THICKNESS).

    The smallest / largest singular value of the centred points without the two landmarks
    farthest off their plane (one for five, as four must remain; thinness_without): one or
    two off a plane fix the internals with no redundancy, so a fit cannot show how weakly
    (darien_stairs' held-out station 340: 0.12 with all its 8 landmarks, 0.0097 without
    two, NEES 11.3 on 3 dof). 0 for fewer than four landmarks.
    """
    points = np.asarray(points_world, dtype=float)
    if len(points) < 4:
        return 0.0
    return math.sqrt(thinness_without(points, min(2, len(points) - 4)))


def layout_rank(points_world: np.ndarray) -> int:
    """Return 1 (collinear or coincident), 2 (coplanar) or 3 (general) for the landmarks."""
    if len(points_world) < 2:
        return 1
    # The scatter's eigenvalues are the squared singular values of the centred points.
    small, middle, large = layout_spectrum(points_world)[2]
    if not (large > 0.0 and middle >= COLLINEAR_TOLERANCE ** 2 * large):
        return 1
    if small < COPLANAR_TOLERANCE ** 2 * large:
        return 2
    return 3


def check_layout(points_world: np.ndarray, model: CameraModel) -> int:
    """Refuse too few landmarks or a degenerate layout for the model; return the rank."""
    n = points_world.shape[0]
    if n < model.min_landmarks:
        hint = ''
        if model.name in ('free', 'square'):
            hint = " or model='focal' (4) / 'calibrated' (4) if the internals are known"
        raise TooFewLandmarksError(
            f'{n} landmarks given; model {model.name!r} needs at least '
            f'{model.min_landmarks}: add landmarks{hint}')
    rank = layout_rank(points_world)
    if rank == 1:
        raise DegenerateConfigurationError(
            'the landmarks are collinear (or coincide): no camera model can be solved from '
            'them; add landmarks off that line')
    if rank == 2 and not model.survives_coplanar:
        raise DegenerateConfigurationError(
            f'the landmarks are coplanar: model {model.name!r} is not observable from a '
            'plane (a homography fixes 8 of its unknowns); add landmarks off the plane, or '
            "use model='focal' (principal point known) or 'calibrated'")
    return rank


def check_in_front(candidate: Candidate, points_world: np.ndarray, what: str = 'prior') -> None:
    """Refuse a pose that puts any landmark on or behind the camera plane."""
    depth = points_world @ candidate.rotation[2] + candidate.translation[2]
    behind = np.flatnonzero(depth <= 0.0)
    if behind.size:
        raise PointsBehindCameraError(
            f'the {what} puts landmarks {behind.tolist()} behind the camera: check the '
            'prior convention (world->camera, X_cam = R X + t) or solve without a prior')


def check_intrinsics(intrinsics: Intrinsics, image_size=None, pixels=None,
                     what: str = 'intrinsics') -> None:
    """Refuse non-finite or implausible internals (see the module docstring for bounds)."""
    if not (math.isfinite(intrinsics.fx) and math.isfinite(intrinsics.fy)
            and math.isfinite(intrinsics.u0) and math.isfinite(intrinsics.v0)):
        raise ImplausibleIntrinsicsError(f'{what} are not finite: {intrinsics}')
    if image_size is not None:
        width, height = float(image_size[0]), float(image_size[1])
        extent = max(width, height)
    elif pixels is not None and len(pixels):
        extent = max(float(np.ptp(pixels[:, 0])), float(np.ptp(pixels[:, 1])), 100.0)
        width = height = None
    else:
        extent = None
        width = height = None
    for name, f in (('fx', intrinsics.fx), ('fy', intrinsics.fy)):
        if f <= 0.0:
            raise ImplausibleIntrinsicsError(
                f'{what}: {name} = {f:.4g} px is not positive; fix the sign convention '
                '(pixels u right, v down; camera z forward)')
        if extent is not None and f < MIN_FOCAL_FACTOR * extent:
            raise ImplausibleIntrinsicsError(
                f'{what}: {name} = {f:.4g} px is below {MIN_FOCAL_FACTOR:g} x the image size '
                f'({extent:g} px), a field of view over 170 degrees: a degenerate fit; check '
                'the landmark identities or add landmarks')
        if extent is not None and f > MAX_FOCAL_FACTOR * extent:
            raise ImplausibleIntrinsicsError(
                f'{what}: {name} = {f:.4g} px exceeds {MAX_FOCAL_FACTOR:g} x the image size '
                f'({extent:g} px); spread the landmarks wider in the image, add landmarks '
                "or fix the focal length with model='focal'/'calibrated'")
    aspect = intrinsics.fx / intrinsics.fy
    if abs(aspect - 1.0) > MAX_ASPECT_DEVIATION:
        raise ImplausibleIntrinsicsError(
            f'{what}: fx / fy = {aspect:.3f} is more than {MAX_ASPECT_DEVIATION:g} from 1; '
            "add landmarks, check the pixel coordinates, or use model='square'")
    if width is not None:
        mu, mv = PRINCIPAL_POINT_MARGIN * width, PRINCIPAL_POINT_MARGIN * height
        if not (-mu <= intrinsics.u0 <= width + mu and -mv <= intrinsics.v0 <= height + mv):
            raise ImplausibleIntrinsicsError(
                f'{what}: principal point ({intrinsics.u0:.1f}, {intrinsics.v0:.1f}) lies far '
                f'outside the {width:g}x{height:g} image; check image_size, add landmarks '
                "or use model='focal' (principal point at the image centre)")


def intrinsics_plausible(intrinsics: Intrinsics, image_size=None, pixels=None) -> bool:
    """Return whether check_intrinsics accepts the internals."""
    try:
        check_intrinsics(intrinsics, image_size, pixels)
    except ImplausibleIntrinsicsError:
        return False
    return True
