"""
Euclidean structure from views with known poses and unknown internals (Sec. 2.2, 2.3).

Model (Eq. 4), per view k and point j, with X_cam = R_k X_j + t_k:

    u = fx_k x / z + u0_k,   v = fy_k y / z + v0_k.

Intrinsics models for ``triangulate`` (``model``):

* ``'free'``: fx, fy, u0, v0 unknown in every view (the paper). Unknowns 4 N + 3 n against
  2 N n pixels, i.e. the paper's 2 N (n - 2) >= 3 n (Sec. 2.2: N = 3, n >= 4; N = 5,
  n >= 3). Two views never suffice (appendix: as two 1-D cameras, N n >= 2 (N + n) fails for
  N = 2). Geometrically: scaling image k about its epipole with image l maps every epipolar
  line onto itself, so the rays still meet and nothing observable changes; a third view
  whose epipole differs breaks that, hence also the degeneracy of collinear camera centres
  (all epipoles coincide). Per point: ``min_views`` = 3 by default (a point seen in 2 views
  is fixed once the internals are, so ``min_views=2`` is allowed when other points fix the
  internals); per view: at least 3 determined points.
* ``'shared'``: one unknown (fx, fy, u0, v0) for all views: 2 sum_j m_j >= 3 n + 4, i.e.
  2 N n >= 3 n + 4 (N = 2: n >= 4; N = 3: n >= 2); 2 views per point.
* ``'calibrated'``: internals given (one Intrinsics or one per view); every point on its
  own: 2 m >= 3, i.e. 2 views per point (not on the baseline).

Lens (``distortion``): after the internals of each view, 1 or 2 coefficients of plumb_bob
(``radial``: u = fx a L + u0 with L = 1 + k1 r^2 + k2 r^4) or of the equidistant fisheye
(``fisheye``: L = theta_d / r, theta_d = theta (1 + k1 theta^2 + k2 theta^4)); the
Jacobians take L, 2 dL / dr^2 and dL / dk from the lens (``_lens``), the linear start
undistorts with the lens at its current coefficients.

Estimation: a linear start (alternation of linear mid-point triangulation given the
internals and per-view linear least squares u = fx a + u0, v = fy b + v0 given the points,
both exact linear problems; started from a 1-D search over the focal scale, the direction
the appendix's ambiguity makes weakest), then sparse Levenberg-Marquardt on all points and
internals. The normal matrix [[U, W], [W^T, V]] has 3x3 point blocks V_j (points couple only
through the views that see them), so the points are eliminated: the reduced camera system
S = U - W V^-1 W^T is (4 N)^2 (4 for 'shared', empty for 'calibrated'). Robust: Huber IRLS,
then observations off by more than max(inlier_threshold_px, 4 sigma) are flagged and the
fit is repeated without them (plain least squares on the inliers). Step acceptance,
damping and the convergence tests are ``lm_rules``': a fit is 'converged' only when a test
was met at a finite cost, and an unconverged one is refused, never returned. Point covariance, from
the Schur-complemented normal matrix: sigma^2 (V_j^-1 + V_j^-1 W_j^T S^-1 W_j V_j^-1).

``interpolate_pose`` (Sec. 2.3) adds the unknown pose (6) of one station: 2 N (n - 2) >=
3 n + 6 (N = 4, n >= 5; N = 5, n >= 4; N = 8, n >= 3). That count is necessary but not
sufficient with free internals: the unknown station's pixels are the only ones that
involve its pose, and give 2 n - 4 invariants (Eq. 5) for 6 pose unknowns, so it must see
n >= 5 points; (N = 5, n = 4) and (N = 8, n = 3) are solvable with model='shared'. With a
lens of t coefficients (``distortion``, as ``triangulate``'s, in every station) the count
gains t per lens (per station with 'free') and a free unknown station, with its own 6 + 4
+ t unknowns, must see ceil((10 + t) / 2) points (6 for t = 1, 2; 7 for t = 3).
"""

from dataclasses import dataclass, field
from typing import Dict, Hashable, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError
import scipy.sparse as sp

from . import lm_rules as rules
from .cameras import camera_to_world_covariance
from .cameras.fisheye import (equidistant_lens, fisheye_coefficients, FISHEYE_DISTORTIONS,
                              FISHEYE_TERMS, FisheyeIntrinsics, SERIES_RADIUS)
from .cameras.fisheye import undistort_normalised as undistort_equidistant
from .cameras.radial import (distortion_coefficients, DISTORTIONS, RADIAL_TERMS, RadialIntrinsics,
                             undistort_normalised, undistort_pixels)
from .candidate import Candidate, Intrinsics
from .errors import (ConvergenceError, DegenerateConfigurationError, DuplicateIdError,
                     LocalizationError, NonFiniteInputError, ShapeMismatchError)
from .pose import solve_pose
from .refine import robust_weights
from .rotations import angle_between, exp_so3, is_rotation
from .validation import free_layout_thickness, MIN_FREE_THICKNESS

STRUCTURE_MODELS = ('free', 'shared', 'calibrated')
# Lenses ``triangulate`` estimates: plumb_bob (radial1 / radial2, core.cameras.radial) and the
# equidistant fisheye (fisheye1 / fisheye2, core.cameras.fisheye), each with its coefficient count.
STRUCTURE_DISTORTIONS = DISTORTIONS + FISHEYE_DISTORTIONS
DISTORTION_TERMS = {**RADIAL_TERMS, **FISHEYE_TERMS}
DEFAULT_INLIER_THRESHOLD_PX = 3.0
# Outlier cut in units of the (estimated) pixel sigma, on the 2-D error norm.
OUTLIER_SIGMAS = 4.0
# Huber scale in units of the estimated pixel sigma.
HUBER_SIGMAS = 3.0
# Median of the norm of a 2-D standard Gaussian (Rayleigh): sqrt(2 ln 2).
RAYLEIGH_MEDIAN = 1.1774100225154747
# A point whose own 3x3 information block has a condition number above this has (nearly)
# parallel rays: its depth is not determined.
MAX_POINT_CONDITION = 1e10
# Focal-scale grid of the linear start, in units of the per-view pixel spread (RMS).
FOCAL_GRID = tuple(float(x) for x in np.geomspace(0.7, 30.0, 12))
ALTERNATIONS = 30
# Fewest determined points a view needs for its internals ('free').
MIN_POINTS_PER_VIEW = 3
# Rays the fallback pose start of a station through a wide lens uses: within 80 degrees.
MAX_START_TAN = float(np.tan(np.radians(80.0)))


class StructureError(LocalizationError):
    """Base of the refusals of the structure / interpolation solvers."""


class TooFewViewsError(StructureError):
    """Fewer views than the intrinsics model needs."""


class TwoViewAmbiguityError(TooFewViewsError):
    """Free internals in 2 views: the structure is never determined (paper, appendix)."""


class InsufficientConstraintsError(StructureError):
    """The pixels are fewer than the unknowns (the counts of Sec. 2.2 / 2.3)."""


class NotConvergedError(StructureError, ConvergenceError):
    """The solver stopped without meeting its convergence test at a finite cost."""


def _not_converged(what: str, fit) -> NotConvergedError:
    """Return the refusal of a fit whose status is not 'converged', with its reason."""
    reason = rules.REASONS.get(fit.status, fit.status)
    cost = f'{fit.cost:.3g}' if np.isfinite(fit.cost) else str(fit.cost)
    return NotConvergedError(f'{what}: the fit did not converge (status {fit.status!r} after '
                             f'{fit.iterations} iterations, cost {cost}): {reason}')


@dataclass(frozen=True)
class View:
    """One station: known pose (world->camera X_cam = R X + t) and the pixels it saw."""

    rotation: np.ndarray
    translation: np.ndarray
    ids: np.ndarray
    pixels: np.ndarray
    sigmas: Optional[np.ndarray] = None


@dataclass(frozen=True)
class Observations:
    """The pixels of a station whose pose is unknown (for ``interpolate_pose``)."""

    ids: np.ndarray
    pixels: np.ndarray
    sigmas: Optional[np.ndarray] = None


@dataclass(frozen=True)
class StructureResult:
    """
    Triangulated points, per-view internals, uncertainty and diagnostics.

    ``intrinsics[k]`` is None for a view that was not used (reason in ``unused_views``);
    ``inliers[k]`` flags, per observation of view k, those kept in the final fit.
    ``covariances`` are 3x3 in the world frame; ``intrinsics_covariances[k]`` is 4x4 over
    (fx, fy, u0, v0) (the same matrix for every view with 'shared'; None if calibrated).
    """

    positions: Dict[Hashable, np.ndarray]
    covariances: Dict[Hashable, np.ndarray]
    intrinsics: Tuple[Optional[Intrinsics], ...]
    intrinsics_covariances: Tuple[Optional[np.ndarray], ...]
    undetermined: Dict[Hashable, str]
    unused_views: Dict[int, str]
    inliers: Tuple[np.ndarray, ...]
    rms_px: float
    sigma2: float
    iterations: int
    status: str
    model: str


@dataclass(frozen=True)
class InterpolationResult:
    """
    Pose of the station that had none, with the structure and all internals (Sec. 2.3).

    ``covariance`` is 6x6 in REP 103 order (camera position, then rotation about the world
    axes), marginalised over structure, internals and lens coefficients. ``intrinsics`` is
    the station's, a RadialIntrinsics / FisheyeIntrinsics with ``distortion``'s coefficients
    (``structure.intrinsics`` / ``intrinsics_covariances``: every station's, this one last).
    ``alternatives`` are other poses that fit about equally well (``ambiguous``), e.g. the
    roots of a minimal case.
    """

    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics
    covariance: np.ndarray
    structure: StructureResult
    rms_px: float
    ambiguous: bool
    alternatives: Tuple['InterpolationResult', ...] = field(default=())
    distortion: str = 'none'

    @property
    def camera_position(self) -> np.ndarray:
        """Return the camera centre in the world frame, -R^T t."""
        return -self.rotation.T @ self.translation


@dataclass
class _Data:
    """Observations flattened: one row per (view, point) pair."""

    rotation: np.ndarray       # (N, 3, 3)
    translation: np.ndarray    # (N, 3)
    view: np.ndarray           # (M,)
    point: np.ndarray          # (M,)
    uv: np.ndarray             # (M, 2)
    sigma: np.ndarray          # (M,)
    point_ids: List[Hashable]
    n_views: int
    given_sigmas: bool
    local: List[np.ndarray]    # per view: observation row of each of its pixels
    # Lens of the coefficients after the internals: 'plumb_bob' or 'equidistant'.
    lens: str = 'plumb_bob'

    @property
    def n_points(self) -> int:
        return len(self.point_ids)


@dataclass
class _Fit:
    """State and diagnostics of one sparse LM solve."""

    points: np.ndarray
    internals: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    residuals: np.ndarray
    depth: np.ndarray
    cost: float
    iterations: int
    status: str


def _check_view_arrays(ids, pixels, sigmas, where: str):
    ids = np.asarray(ids)
    pix = np.asarray(pixels, dtype=float)
    if ids.ndim != 1 or pix.ndim != 2 or pix.shape != (ids.shape[0], 2):
        raise ShapeMismatchError(
            f'{where}: ids must be (m,) and pixels (m, 2) row by row, got {ids.shape} and '
            f'{pix.shape}')
    if not np.isfinite(pix).all():
        raise NonFiniteInputError(f'{where}: pixels hold NaN or infinity: drop those rows')
    if len(set(ids.tolist())) != len(ids):
        raise DuplicateIdError(f'{where}: an id appears twice; one pixel per landmark a view')
    sig = None
    if sigmas is not None:
        sig = np.asarray(sigmas, dtype=float)
        if sig.ndim == 0:
            sig = np.full(len(ids), float(sig))
        if sig.shape != (len(ids),) or not (np.isfinite(sig).all() and (sig > 0).all()):
            raise ShapeMismatchError(
                f'{where}: sigmas must be one positive pixel std per observation')
    return ids, pix, sig


def _flatten(views: Sequence[View]) -> _Data:
    rotations, translations = [], []
    index: Dict[Hashable, int] = {}
    point_ids: List[Hashable] = []
    rows_v, rows_p, rows_uv, rows_s, local = [], [], [], [], []
    given = [v.sigmas is not None for v in views]
    if any(given) and not all(given):
        raise ShapeMismatchError('give sigmas for every view or for none')
    offset = 0
    for k, view in enumerate(views):
        rot = np.asarray(view.rotation, dtype=float)
        tra = np.asarray(view.translation, dtype=float).reshape(-1)
        if rot.shape != (3, 3) or tra.shape != (3,):
            raise ShapeMismatchError(f'view {k}: rotation must be 3x3 and translation (3,)')
        if not (np.isfinite(rot).all() and np.isfinite(tra).all()):
            raise NonFiniteInputError(f'view {k}: the pose holds NaN or infinity')
        if not is_rotation(rot, 1e-6):
            raise ShapeMismatchError(f'view {k}: rotation is not a rotation matrix')
        ids, pix, sig = _check_view_arrays(view.ids, view.pixels, view.sigmas, f'view {k}')
        rotations.append(rot)
        translations.append(tra)
        for i in ids.tolist():
            if i not in index:
                index[i] = len(point_ids)
                point_ids.append(i)
        rows_v.append(np.full(len(ids), k))
        rows_p.append(np.array([index[i] for i in ids.tolist()], dtype=int))
        rows_uv.append(pix)
        rows_s.append(np.ones(len(ids)) if sig is None else sig)
        local.append(np.arange(offset, offset + len(ids)))
        offset += len(ids)
    return _Data(np.array(rotations).reshape(-1, 3, 3), np.array(translations).reshape(-1, 3),
                 np.concatenate(rows_v).astype(int), np.concatenate(rows_p).astype(int),
                 np.concatenate(rows_uv).reshape(-1, 2), np.concatenate(rows_s),
                 point_ids, len(views), bool(given and all(given)), local)


def _sum_rows(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """Return sum over rows of ``values`` (M, ...) grouped by ``index`` into (size, ...)."""
    flat = values.reshape(values.shape[0], -1)
    out = np.zeros((size, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.bincount(index, weights=flat[:, c], minlength=size)
    return out.reshape((size,) + values.shape[1:])


def _lens(data: _Data, k: np.ndarray, a: np.ndarray, b: np.ndarray):
    """
    Return (L, 2 dL / dr^2, dL / dk (M, terms), r^2) for internals rows k (fx, fy, u0, v0, k..).

    plumb_bob: L = 1 + k1 r^2 + k2 r^4 (core.cameras.radial); equidistant: L = theta_d / r
    (core.cameras.fisheye's lens function, with its series near the axis). With no coefficient
    L = 1.
    """
    r2 = a * a + b * b
    terms = k.shape[1] - 4
    if terms == 0:
        return np.ones_like(r2), np.zeros_like(r2), np.zeros((len(r2), 0)), r2
    k1 = k[:, 4]
    k2 = k[:, 5] if terms > 1 else np.zeros_like(k1)
    k3 = k[:, 6] if terms > 2 else np.zeros_like(k1)
    if data.lens == 'plumb_bob':
        lens = 1.0 + r2 * (k1 + k2 * r2)
        slope = 2.0 * (k1 + 2.0 * k2 * r2)
        partial = np.column_stack((r2, r2 * r2))[:, :terms]
        return lens, slope, partial, r2
    lens, slope, first, t2 = (np.empty_like(r2) for _ in range(4))
    # The lens function takes one set of coefficients, or arrays of them away from the
    # axis (its series branch is per set): rows near the axis go by their set.
    near = np.sqrt(r2) < SERIES_RADIUS
    groups = [~near]
    if near.any():
        sets, inverse = np.unique(k[near][:, 4:], axis=0, return_inverse=True)
        rows = np.flatnonzero(near)
        groups += [(rows[inverse.reshape(-1) == g], sets[g]) for g in range(len(sets))]
    for group in groups:
        if isinstance(group, tuple):
            rows, coefficients = group
            c1 = float(coefficients[0])
            c2 = float(coefficients[1]) if terms > 1 else 0.0
            c3 = float(coefficients[2]) if terms > 2 else 0.0
        else:
            rows, c1, c2, c3 = group, k1[group], k2[group], k3[group]
        lens[rows], slope[rows], first[rows], t2[rows] = equidistant_lens(r2[rows], c1, c2,
                                                                          c3)
    # dL / dk1 = theta^3 / r, dL / dk2 = theta^5 / r, dL / dk3 = theta^7 / r.
    partial = np.column_stack((first, first * t2, first * t2 * t2))[:, :terms]
    return lens, slope, partial, r2


def _project(data: _Data, points, internals, rotation, translation):
    """Return (camera coordinates (M, 3), pixels (M, 2)) of every observation."""
    rot = rotation[data.view]
    cam = np.einsum('mij,mj->mi', rot, points[data.point]) + translation[data.view]
    k = internals[data.view]
    with np.errstate(divide='ignore', invalid='ignore'):
        a = cam[:, 0] / cam[:, 2]
        b = cam[:, 1] / cam[:, 2]
        if k.shape[1] > 4:
            lens = _lens(data, k, a, b)[0]
            a, b = a * lens, b * lens
    return cam, np.column_stack((k[:, 0] * a + k[:, 2], k[:, 1] * b + k[:, 3]))


def _robust_cost(norms_sq, weight, loss: str, scale: float):
    rho, irls = robust_weights(norms_sq, loss, scale)
    return float(np.sum(weight * rho)), irls


class _Layout:
    """Column layout of the camera-side parameters: internals, then the unknown pose."""

    def __init__(self, model: str, n_views: int, unknown: Optional[int],
                 terms: int = 0) -> None:
        self.model = model
        self.unknown = unknown
        self.terms = terms
        self.q_int = 0 if model == 'calibrated' else 4 + terms
        self.n_internal = {'free': self.q_int * n_views, 'shared': self.q_int,
                           'calibrated': 0}[model]
        self.size = self.n_internal + (6 if unknown is not None else 0)
        self.q = self.q_int + (6 if unknown is not None else 0)

    def columns(self, views: np.ndarray) -> np.ndarray:
        """Return the (M, q) camera-parameter columns each observation touches."""
        cols = []
        q = self.q_int
        if self.model == 'free':
            cols.append(q * views[:, None] + np.arange(q))
        elif self.model == 'shared':
            cols.append(np.broadcast_to(np.arange(q), (len(views), q)))
        if self.unknown is not None:
            cols.append(np.broadcast_to(self.n_internal + np.arange(6), (len(views), 6)))
        if not cols:
            return np.zeros((len(views), 0), dtype=int)
        return np.concatenate(cols, axis=1)


def _linearise(data: _Data, layout: _Layout, points, internals, rotation, translation,
               weight, cam, residual):
    """Return the blocks U (dense), V (n, 3, 3), W (sparse) and gradients g_c, g_p."""
    m = len(data.view)
    k = internals[data.view]
    # Zero-weight rows (outliers, points behind) must not poison the sums with inf / NaN.
    cam = np.where((weight > 0)[:, None], cam, np.array([0.0, 0.0, 1.0]))
    z = cam[:, 2]
    a, b = cam[:, 0] / z, cam[:, 1] / z
    d = np.zeros((m, 2, 3))
    terms = k.shape[1] - 4
    if terms:
        # d(u, v) / d X_cam = diag(fx, fy) (L I + L'' (a, b)^T (a, b)) (1 / z) [I | -(a, b)]
        # with L'' = 2 dL / dr^2 (plumb_bob: 2 (k1 + 2 k2 r^2)), as radial.RadialProjector.
        lens, slope, partial, _ = _lens(data, k, a, b)
        m11, m12, m22 = lens + slope * a * a, slope * a * b, lens + slope * b * b
        d[:, 0, 0] = k[:, 0] * m11 / z
        d[:, 0, 1] = k[:, 0] * m12 / z
        d[:, 0, 2] = -k[:, 0] * (m11 * a + m12 * b) / z
        d[:, 1, 0] = k[:, 1] * m12 / z
        d[:, 1, 1] = k[:, 1] * m22 / z
        d[:, 1, 2] = -k[:, 1] * (m12 * a + m22 * b) / z
    else:
        lens = partial = None
        d[:, 0, 0] = k[:, 0] / z
        d[:, 0, 2] = -k[:, 0] * a / z
        d[:, 1, 1] = k[:, 1] / z
        d[:, 1, 2] = -k[:, 1] * b / z
    jx = np.einsum('mik,mkj->mij', d, rotation[data.view])
    blocks = []
    if layout.q_int:
        ji = np.zeros((m, 2, layout.q_int))
        ji[:, 0, 0] = a if lens is None else a * lens
        ji[:, 1, 1] = b if lens is None else b * lens
        ji[:, 0, 2] = 1.0
        ji[:, 1, 3] = 1.0
        for term in range(layout.terms):
            ji[:, 0, 4 + term] = k[:, 0] * a * partial[:, term]
            ji[:, 1, 4 + term] = k[:, 1] * b * partial[:, term]
        blocks.append(ji)
    if layout.unknown is not None:
        # Left perturbation in the camera frame: X_cam <- X_cam + tau + omega x X_cam, so
        # d X_cam / d(tau, omega) = (I, -[X_cam]x).
        jp = np.zeros((m, 2, 6))
        sel = data.view == layout.unknown
        cs = cam[sel]
        skew = np.zeros((len(cs), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2] = -cs[:, 2], cs[:, 1]
        skew[:, 1, 0], skew[:, 1, 2] = cs[:, 2], -cs[:, 0]
        skew[:, 2, 0], skew[:, 2, 1] = -cs[:, 1], cs[:, 0]
        jp[sel, :, :3] = d[sel]
        jp[sel, :, 3:] = -np.einsum('mik,mkj->mij', d[sel], skew)
        blocks.append(jp)
    jc = np.concatenate(blocks, axis=2) if blocks else np.zeros((m, 2, 0))
    wr = weight[:, None] * residual
    v = _sum_rows(data.point, np.einsum('mki,m,mkj->mij', jx, weight, jx), data.n_points)
    g_p = _sum_rows(data.point, np.einsum('mki,mk->mi', jx, wr), data.n_points)
    cols = layout.columns(data.view)
    q = layout.q
    u = np.zeros((layout.size, layout.size))
    g_c = np.zeros(layout.size)
    w_mat = sp.csr_matrix((layout.size, 3 * data.n_points))
    if q:
        uu = np.einsum('mki,m,mkj->mij', jc, weight, jc)
        u = sp.coo_matrix((uu.ravel(), (np.repeat(cols, q, axis=1).ravel(),
                                        np.tile(cols, (1, q)).ravel())),
                          shape=(layout.size, layout.size)).toarray()
        g_c = np.bincount(cols.ravel(), weights=np.einsum('mki,mk->mi', jc, wr).ravel(),
                          minlength=layout.size)
        wb = np.einsum('mki,m,mkj->mij', jc, weight, jx)
        rows = np.repeat(cols[:, :, None], 3, axis=2)
        pcols = np.broadcast_to(3 * data.point[:, None, None] + np.arange(3), (m, q, 3))
        w_mat = sp.coo_matrix((wb.ravel(), (rows.ravel(), pcols.ravel())),
                              shape=(layout.size, 3 * data.n_points)).tocsr()
    return u, v, w_mat, g_c, g_p


def _block_diag_inverse(v: np.ndarray, damping: float) -> np.ndarray:
    vd = v.copy()
    diag = np.einsum('nii->ni', vd)
    diag += damping * diag + 1e-12 * (1.0 + np.abs(diag))
    return np.linalg.inv(vd)


def _block_diag_matrix(blocks: np.ndarray) -> sp.csr_matrix:
    n = blocks.shape[0]
    rows = np.repeat(3 * np.arange(n)[:, None] + np.arange(3), 3, axis=1)
    cols = np.tile(3 * np.arange(n)[:, None] + np.arange(3), (1, 3))
    return sp.csr_matrix((blocks.reshape(n, 9).ravel(), (rows.ravel(), cols.ravel())),
                         shape=(3 * n, 3 * n))


def _reduce(u, w_mat, vinv):
    """
    Return (S = U - W V^-1 W^T, Y = W V^-1) with the faster of a sparse or dense product.

    When points are seen by many views W is dense in practice and one BLAS product beats
    the sparse one by far; a sparse Y is kept otherwise.
    """
    size, cols = w_mat.shape
    if u.shape[0] and w_mat.nnz > 0.05 * size * cols:
        dense = w_mat.toarray()
        y = np.einsum('pnj,nji->pni', dense.reshape(size, -1, 3), vinv).reshape(size, cols)
        return u - y @ dense.T, y
    y = (w_mat @ _block_diag_matrix(vinv)).tocsr()
    if u.shape[0] == 0:
        return u, y
    return u - (y @ w_mat.T).toarray(), y


def _schur(u, w_mat, vinv, damping):
    """Return (S factor, Y = W V^-1) of the reduced camera system, or (None, Y)."""
    s, y = _reduce(u, w_mat, vinv)
    if u.shape[0] == 0:
        return None, y
    diag = np.diag(u).copy()
    s[np.diag_indices_from(s)] += damping * diag + 1e-12 * (1.0 + np.abs(diag))
    return cho_factor(s, lower=False, check_finite=False), y


def _apply_step(layout, points, internals, rotation, translation, dc, dp):
    pts = points + dp.reshape(-1, 3)
    ints = internals.copy()
    if layout.model == 'free':
        ints += dc[:layout.n_internal].reshape(-1, layout.q_int)
    elif layout.model == 'shared':
        ints += dc[:layout.q_int]
    rot, tra = rotation, translation
    if layout.unknown is not None:
        rot, tra = rotation.copy(), translation.copy()
        k = layout.unknown
        step = exp_so3(dc[layout.n_internal + 3:layout.n_internal + 6])
        rot[k] = step @ rotation[k]
        tra[k] = step @ translation[k] + dc[layout.n_internal:layout.n_internal + 3]
    return pts, ints, rot, tra


def _lm(data: _Data, layout: _Layout, points, internals, rotation, translation,
        base_weight, loss: str, scale: float, max_iterations: int = 100,
        tolerance: float = 1e-12) -> _Fit:
    """Sparse LM on points (+ internals, + unknown pose) with a robust loss (IRLS)."""
    active = base_weight > 0

    def evaluate(pts, ints, rot, tra):
        cam, pred = _project(data, pts, ints, rot, tra)
        res = pred - data.uv
        if np.any(cam[active, 2] <= 0) or not np.isfinite(res[active]).all():
            return cam, res, np.inf, None
        norms_sq = np.einsum('ij,ij->i', res, res) / np.square(data.sigma)
        cost, irls = _robust_cost(norms_sq, base_weight, loss, scale)
        return cam, res, cost, irls

    cam, res, cost, irls = evaluate(points, internals, rotation, translation)
    if not np.isfinite(cost):
        return _Fit(points, internals, rotation, translation, res, cam[:, 2], cost, 0,
                    rules.BEHIND_CAMERA)
    damping = rules.INITIAL_DAMPING
    status = rules.MAX_ITERATIONS
    power = rules.rounding_power(data.uv, base_weight / np.square(data.sigma))
    it = 0
    for it in range(1, max_iterations + 1):
        weight = base_weight * irls / np.square(data.sigma)
        res_safe = np.where(active[:, None], res, 0.0)
        u, v, w_mat, g_c, g_p = _linearise(data, layout, points, internals, rotation,
                                           translation, weight, cam, res_safe)
        if not (np.isfinite(g_c).all() and np.isfinite(g_p).all()):
            status = rules.NON_FINITE
            break

        def step(level):
            """Return the increments (dc, dp) for damping ``level``, or None if singular."""
            vinv = _block_diag_inverse(v, level)
            try:
                factor, y = _schur(u, w_mat, vinv, level)
            except LinAlgError:
                return None
            if factor is None:
                dc = np.zeros(0)
            else:
                dc = cho_solve(factor, -g_c + y @ g_p.ravel(), check_finite=False)
            rhs_p = -g_p - (w_mat.T @ dc).reshape(-1, 3) if dc.size else -g_p
            return dc, np.einsum('nij,nj->ni', vinv, rhs_p)

        def decrement():
            """Return the decrease of r^T W r the undamped model promises (-g . step)."""
            found = step(rules.MIN_DAMPING)
            return np.nan if found is None else -(g_c @ found[0] + np.sum(g_p * found[1]))

        if damping > rules.TRUSTED_DAMPING and rules.negligible(decrement(), cost, power):
            status = rules.CONVERGED
            break

        def trial(found):
            cand = _apply_step(layout, points, internals, rotation, translation, *found)
            evaluated = evaluate(*cand)
            return (cand, evaluated), evaluated[2]

        taken, cost_n, damping, verdict = rules.damped_step(step, trial, cost, damping,
                                                            tolerance)
        if taken is None:
            status = rules.after_rejections(cost, decrement(), power)
            break
        (points, internals, rotation, translation), (cam, res, _, irls) = taken
        cost = cost_n
        if verdict is not None:
            status = verdict
            break
    return _Fit(points, internals, rotation, translation, res, cam[:, 2], cost, it,
                rules.final_status(status, cost))


def _covariances(data: _Data, layout: _Layout, fit: _Fit, base_weight, sigma2: float,
                 pinned=()):
    """Return (point covariances (n, 3, 3), camera-parameter covariance, condition (n,))."""
    cam, _ = _project(data, fit.points, fit.internals, fit.rotation, fit.translation)
    active = base_weight > 0
    res = np.where(active[:, None], fit.residuals, 0.0)
    weight = base_weight / np.square(data.sigma)
    u, v, w_mat, _, _ = _linearise(data, layout, fit.points, fit.internals, fit.rotation,
                                   fit.translation, weight, cam, res)
    q = layout.q_int
    for k in pinned:
        u[q * k:q * k + q, q * k:q * k + q] += np.eye(q)
    unseen = np.bincount(data.point[active], minlength=data.n_points) == 0
    v[unseen] += np.eye(3)
    eig = np.linalg.eigvalsh(v)
    condition = eig[:, -1] / np.maximum(eig[:, 0], 1e-300)
    try:
        vinv = np.linalg.inv(v + 1e-300 * np.eye(3))
    except LinAlgError:
        # A point whose information is singular (its condition is inf: reported
        # undetermined below) must not abort the covariances of the others.
        vinv = np.linalg.pinv(v, hermitian=True)
    cov = vinv.copy()
    cam_cov = np.zeros((0, 0))
    if layout.size:
        s, y = _reduce(u, w_mat, vinv)
        scale = 1.0 / np.sqrt(np.maximum(np.diag(s), 1e-300))
        try:
            factor = cho_factor(s * scale[:, None] * scale[None, :], check_finite=False)
        except LinAlgError:
            raise DegenerateConfigurationError(
                'the internals are not determined by these views: with free internals the '
                'camera centres must not be collinear (each image could be scaled about the '
                "common epipole, appendix); add an off-axis view or use model='shared'")
        cam_cov = cho_solve(factor, np.diag(scale)) * scale[:, None]
        y = y.toarray() if sp.issparse(y) else y
        z = cam_cov @ y
        size = y.shape[0]
        extra = np.einsum('pni,pnj->nij', y.reshape(size, -1, 3), z.reshape(size, -1, 3))
        cov = vinv + extra
    return sigma2 * cov, sigma2 * cam_cov, condition


def _midpoint(data: _Data, internals, rotation, translation, weight):
    """Linear mid-point triangulation: X minimising sum w |(I - d d^T)(X - c)|^2."""
    k = internals[data.view]
    ab = np.column_stack(((data.uv[:, 0] - k[:, 2]) / k[:, 0],
                          (data.uv[:, 1] - k[:, 3]) / k[:, 1]))
    fisheye = data.lens == 'equidistant'
    # An equidistant lens with k = 0 is still a lens (theta_d = theta); plumb_bob's is not.
    if k.shape[1] > 4 and (fisheye or np.any(k[:, 4:])):
        k2 = k[:, 5] if k.shape[1] > 5 else np.zeros(len(k))
        undistort = undistort_equidistant if fisheye else undistort_normalised
        for group in np.unique(data.view):  # the coefficients differ between views
            rows = data.view == group
            ab[rows] = undistort(ab[rows], float(k[rows][0, 4]), float(k2[rows][0]))
        # A pixel the lens cannot reach (beyond 90 degrees, or where theta_d folds back)
        # has no ray: it sits out.
        bad = ~np.isfinite(ab).all(axis=1)
        if bad.any():
            ab[bad] = 0.0
            weight = np.where(bad, 0.0, weight)
    rays = np.column_stack((ab, np.ones(len(data.view))))
    dirs = np.einsum('mji,mj->mi', rotation[data.view], rays)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = -np.einsum('mji,mj->mi', rotation[data.view], translation[data.view])
    proj = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    proj *= weight[:, None, None]
    a = _sum_rows(data.point, proj, data.n_points)
    b = _sum_rows(data.point, np.einsum('mij,mj->mi', proj, centres), data.n_points)
    a += 1e-12 * np.eye(3)[None] * (1.0 + np.einsum('nii->n', a))[:, None, None]
    return np.linalg.solve(a, b[:, :, None])[:, :, 0]


def _fit_internals(data: _Data, model: str, points, rotation, translation, weight, previous):
    """Linear LS of u = fx a + u0, v = fy b + v0 per view ('free') or jointly ('shared')."""
    if model == 'calibrated':
        return previous
    cam = np.einsum('mij,mj->mi', rotation[data.view], points[data.point])
    cam += translation[data.view]
    ok = cam[:, 2] > 1e-9
    w = np.where(ok, weight, 0.0)
    z = np.where(ok, cam[:, 2], 1.0)
    group = data.view if model == 'free' else np.zeros(len(data.view), dtype=int)
    size = data.n_views if model == 'free' else 1
    out = previous.copy()
    # With radial terms the coefficients are held (u = fx a L + u0 is linear in fx, u0).
    lens = _lens(data, previous[data.view], cam[:, 0] / z, cam[:, 1] / z)[0]
    for axis in range(2):
        a = cam[:, axis] / z * lens
        obs = data.uv[:, axis]
        sw = np.bincount(group, w, size)
        sa = np.bincount(group, w * a, size)
        saa = np.bincount(group, w * a * a, size)
        so = np.bincount(group, w * obs, size)
        sao = np.bincount(group, w * a * obs, size)
        det = saa * sw - sa * sa
        good = det > 1e-12 * np.maximum(saa * sw, 1e-300)
        f = np.where(good, (sao * sw - sa * so) / np.where(good, det, 1.0), np.nan)
        c = np.where(good, (saa * so - sa * sao) / np.where(good, det, 1.0), np.nan)
        good &= f > 0
        if model == 'free':
            out[good, axis] = f[good]
            out[good, axis + 2] = c[good]
        elif good[0]:
            out[:, axis] = f[0]
            out[:, axis + 2] = c[0]
    return out


def _residual_norms(data: _Data, points, internals, rotation, translation):
    cam, pred = _project(data, points, internals, rotation, translation)
    norms = np.linalg.norm(pred - data.uv, axis=1)
    return np.where(cam[:, 2] > 0, norms, np.inf)


def _linear_start(data: _Data, model: str, internals0, rotation, translation, weight,
                  search: bool, keep: int = 3) -> List[Tuple[np.ndarray, np.ndarray]]:
    """
    Return up to ``keep`` (points, internals) starts, best first.

    Each start alternates two exact linear problems: mid-point triangulation given the
    internals, and u = fx a + u0, v = fy b + v0 by least squares given the points. The two
    steps do not minimise one common cost, so the alternation stops as soon as the
    Huber-robust reprojection cost rises (it can drift along the weak direction of the
    appendix's ambiguity). Starts are drawn over a grid of focal scales and ranked by
    (points behind a camera, median reprojection error).
    """
    active = weight > 0

    def score(pts, ints):
        norms = _residual_norms(data, pts, ints, rotation, translation)[active]
        behind = int(np.count_nonzero(~np.isfinite(norms)))
        finite = norms[np.isfinite(norms)]
        return (behind, float(np.median(finite)) if len(finite) else np.inf), norms

    def alternate(ints, rounds):
        pts = _midpoint(data, ints, rotation, translation, weight)
        best = (score(pts, ints)[0], pts, ints)
        w = weight
        for _ in range(rounds):
            new = _fit_internals(data, model, pts, rotation, translation, w, ints)
            new_pts = _midpoint(data, new, rotation, translation, w)
            key, norms = score(new_pts, new)
            if key >= best[0]:
                break
            best = (key, new_pts, new)
            pts, ints = new_pts, new
            # Huber weights at 3x the median-based pixel sigma for the next round.
            sig = max(key[1] / RAYLEIGH_MEDIAN, 1e-9)
            full = np.full(len(weight), np.inf)
            full[active] = norms
            w = weight * np.minimum(1.0, HUBER_SIGMAS * sig / np.maximum(full, 1e-300))
        return best

    grid = FOCAL_GRID if search else (1.0,)
    found = []
    for factor in grid:
        ints = internals0.copy()
        ints[:, 0] *= factor
        ints[:, 1] *= factor
        found.append(alternate(ints, 3))
    found.sort(key=lambda f: f[0])
    return [alternate(ints, ALTERNATIONS)[1:] for _, _, ints in found[:keep]]


def _initial_internals(data: _Data, model: str, intrinsics) -> Tuple[np.ndarray, bool]:
    """Return (N, 4) internals to start from and whether to search the focal scale."""
    if intrinsics is not None:
        if isinstance(intrinsics, Intrinsics):
            rows = [intrinsics.as_array()] * data.n_views
        else:
            rows = [k.as_array() for k in intrinsics]
            if len(rows) != data.n_views:
                raise ShapeMismatchError(
                    f'intrinsics: give one Intrinsics or one per view ({data.n_views}), got '
                    f'{len(rows)}')
        out = np.array(rows, dtype=float)
        if not (np.isfinite(out).all() and (out[:, :2] > 0).all()):
            raise ShapeMismatchError('intrinsics: focal lengths must be finite and positive')
        if model == 'shared':
            out[:] = out.mean(axis=0)
        return out, False
    if model == 'calibrated':
        raise ShapeMismatchError(
            "model 'calibrated' needs intrinsics=Intrinsics(...) (one, or one per view); "
            "without a calibration use model='shared' or 'free'")
    out = np.zeros((data.n_views, 4))
    if model == 'shared':
        centre = data.uv.mean(axis=0)
        spread = np.sqrt(np.mean(np.sum((data.uv - centre) ** 2, axis=1)))
        out[:] = (spread, spread, centre[0], centre[1])
        return out, True
    for k in range(data.n_views):
        uv = data.uv[data.view == k]
        if len(uv) == 0:
            out[k] = (1.0, 1.0, 0.0, 0.0)
            continue
        centre = uv.mean(axis=0)
        spread = max(np.sqrt(np.mean(np.sum((uv - centre) ** 2, axis=1))), 1.0)
        out[k] = (spread, spread, centre[0], centre[1])
    return out, True


def _two_view_message(n_views: int, what: str = 'triangulate') -> str:
    return (f"{what}(model='free') got {n_views} view(s) with observations: with the "
            'internals free in every view, 2 views never determine the structure (paper, '
            'appendix: as 1-D cameras, N n >= 2 (N + n) never holds for N = 2; each image '
            'can be scaled about its epipole without changing anything observable). Add a '
            "third view not on the line of the first two, or use model='shared' (the same "
            'unknown internals in every view: 2 views and 4 points suffice) or '
            "model='calibrated' (internals known: 2 views per point)")


def _prune(data: _Data, model: str, mask: np.ndarray, min_views: int,
           undetermined: Dict[int, str], unused: Dict[int, str], why: str) -> np.ndarray:
    """Drop points seen in too few views and views with too few points, until stable."""
    mask = mask.copy()
    while True:
        views_per_point = np.bincount(data.point[mask], minlength=data.n_points)
        bad_points = np.flatnonzero(views_per_point < min_views)
        changed = False
        for j in bad_points:
            if j in undetermined:
                continue
            count = int(views_per_point[j])
            if model == 'free':
                reason = (f'{why} {count} view(s); free internals need {min_views} '
                          '(appendix)')
            else:
                reason = f'{why} {count} view(s); model {model!r} needs {min_views}'
            undetermined[j] = reason
            mask &= data.point != j
            changed = changed or count > 0
        if model == 'free':
            points_per_view = np.bincount(data.view[mask], minlength=data.n_views)
            for k in np.flatnonzero((points_per_view > 0)
                                    & (points_per_view < MIN_POINTS_PER_VIEW)):
                if k in unused:
                    continue
                unused[int(k)] = (f'sees {int(points_per_view[k])} determined point(s); its '
                                  f'4 free internals need {MIN_POINTS_PER_VIEW}')
                mask &= data.view != k
                changed = True
        if not changed:
            return mask


def _drop_no_baseline(data: _Data, mask: np.ndarray,
                      undetermined: Dict[int, str]) -> np.ndarray:
    """
    Drop the points whose (2 or more) views share one camera centre: rotations only.

    Their rays meet only at that centre: the depth is undetermined whatever the internals,
    and the 3x3 information of such a point is singular. Coincident means within 1e-9 of
    the scale of the centres.
    """
    centres = -np.einsum('kji,kj->ki', data.rotation, data.translation)
    tol = 1e-9 * max(1.0, float(np.abs(centres).max()) if len(centres) else 1.0)
    rows = np.flatnonzero(mask)
    point = data.point[rows]
    count = np.bincount(point, minlength=data.n_points)
    seen_from = centres[data.view[rows]]
    mean = _sum_rows(point, seen_from, data.n_points) / np.maximum(count, 1)[:, None]
    spread = np.zeros(data.n_points)
    np.maximum.at(spread, point, np.linalg.norm(seen_from - mean[point], axis=1))
    mask = mask.copy()
    for j in np.flatnonzero((count > 1) & (spread <= tol)):  # one view: _prune says so
        undetermined[j] = ('seen from a single camera centre (its views differ by rotation '
                           'only): no baseline, its depth is undetermined; move the camera')
        mask &= data.point != j
    return mask


def _check_counts(data: _Data, model: str, mask: np.ndarray, extra: int = 0,
                  what: str = 'triangulate', per_view: int = 4) -> None:
    views = np.unique(data.view[mask])
    points = np.unique(data.point[mask])
    n_int = {'free': per_view * len(views), 'shared': per_view, 'calibrated': 0}[model]
    equations = 2 * int(np.count_nonzero(mask))
    unknowns = n_int + 3 * len(points) + extra
    if equations < unknowns:
        raise InsufficientConstraintsError(
            f'{what}: {equations} pixel coordinates for {unknowns} unknowns ({n_int} '
            f'internals, 3 x {len(points)} coordinates' + (f', {extra} pose' if extra else '')
            + '): the count 2 N (n - 2) >= 3 n' + (' + 6' if extra else '')
            + ' of the paper fails; add views or points')


def _solve_structure(data: _Data, model: str, internals0, search: bool, min_views: int,
                     robust: bool, inlier_threshold_px: float, max_iterations: int,
                     layout_unknown: Optional[int] = None, mask0=None):
    """
    Run pruning, linear start, robust LM and outlier rejection; return the state.

    ``internals0`` is (N, 4 + terms): lens terms (k1, k2 of ``data.lens``) after the pinhole
    internals are estimated with them (the linear start holds them at their start).
    """
    per_view = internals0.shape[1]
    undetermined: Dict[int, str] = {}
    unused: Dict[int, str] = {}
    mask = np.ones(len(data.view), dtype=bool) if mask0 is None else mask0.copy()
    mask = _drop_no_baseline(data, mask, undetermined)
    if not mask.any():
        raise DegenerateConfigurationError(
            'every landmark is seen from a single camera centre (the views differ by '
            'rotation only): without a baseline no depth is determined; add views taken '
            'from other positions')
    mask = _prune(data, model, mask, min_views, undetermined, unused, 'seen in')
    if not mask.any():
        raise TooFewViewsError(
            f'no landmark is seen in {min_views} usable views (model {model!r}); '
            'add views that see the same landmarks')
    n_used = len(np.unique(data.view[mask]))
    if model == 'free' and n_used < 3:
        raise TwoViewAmbiguityError(_two_view_message(n_used))
    _check_counts(data, model, mask, per_view=per_view)
    rot, tra = data.rotation, data.translation
    starts = _linear_start(data, model, internals0, rot, tra, mask / np.square(data.sigma),
                           search)
    layout = _Layout(model, data.n_views, layout_unknown, per_view - 4)

    def sigma_of(fit_, mask_):
        norms_ = np.where(fit_.depth > 0, np.linalg.norm(fit_.residuals, axis=1), np.inf)
        return float(np.median(norms_[mask_] / data.sigma[mask_])) / RAYLEIGH_MEDIAN, norms_

    fit = None
    for points, internals in starts:
        norms = _residual_norms(data, points, internals, rot, tra) / data.sigma
        # Observations behind a camera at the start sit out the first fit; the outlier
        # stage below judges them again by their residual.
        first = mask & np.isfinite(norms)
        sig = max(float(np.median(norms[first])) / RAYLEIGH_MEDIAN, 1e-6)
        trial = _lm(data, layout, points, internals, rot, tra, first / 1.0,
                    'huber' if robust else 'linear', HUBER_SIGMAS * sig, max_iterations)
        if not np.isfinite(trial.cost):
            continue
        if not robust:
            trial = _lm(data, layout, trial.points, trial.internals, rot, tra, mask / 1.0,
                        'linear', 1.0, max_iterations)
            if not np.isfinite(trial.cost):
                continue
        good = sigma_of(trial, first)[0] * RAYLEIGH_MEDIAN <= inlier_threshold_px
        if fit is None or trial.cost < fit.cost:
            fit = trial
        if good:
            break
    if fit is None:
        raise DegenerateConfigurationError(
            'no start put the landmarks in front of the cameras: check the poses (world->'
            'camera, X_cam = R X + t) and the landmark identities')
    if not robust:
        return fit, mask, layout, undetermined, unused
    # Redescending (Cauchy) pass at 3 sigma: an outlier's weight goes to ~0, so the
    # observations it contaminated through a shared point recover before the cut.
    sig, _ = sigma_of(fit, mask)
    redescended = _lm(data, layout, fit.points, fit.internals, rot, tra, mask / 1.0, 'cauchy',
                      HUBER_SIGMAS * max(sig, 1e-6), max_iterations)
    if np.isfinite(redescended.cost):  # else an observation that sat out is behind a camera
        fit = redescended
    base_mask, base_und, base_unused = mask, dict(undetermined), dict(unused)
    for _ in range(4):
        sig, norms = sigma_of(fit, mask)
        cut = np.maximum(inlier_threshold_px, OUTLIER_SIGMAS * sig * data.sigma)
        undetermined, unused = dict(base_und), dict(base_unused)
        new = _prune(data, model, base_mask & (norms <= cut), min_views, undetermined, unused,
                     'after rejecting outliers, seen in')
        if not new.any():
            raise TooFewViewsError('every observation was rejected as an outlier')
        n_used = len(np.unique(data.view[new]))
        if model == 'free' and n_used < 3:
            raise TwoViewAmbiguityError(_two_view_message(n_used))
        _check_counts(data, model, new, per_view=per_view)
        fit = _lm(data, layout, fit.points, fit.internals, rot, tra, new / 1.0, 'linear',
                  1.0, max_iterations)
        if np.array_equal(new, mask):
            break
        mask = new
    return fit, mask, layout, undetermined, unused


def _intrinsics_of(row: np.ndarray, lens: str) -> Intrinsics:
    """Return the internals of one row (fx, fy, u0, v0[, k..]) in ``lens``'s class."""
    values = [float(x) for x in row]
    if len(values) == 4:
        return Intrinsics(*values)
    return (FisheyeIntrinsics if lens == 'equidistant' else RadialIntrinsics)(*values)


def _row_of(intrinsics: Intrinsics, lens: str, terms: int) -> np.ndarray:
    """Return the row (fx, fy, u0, v0, then ``terms`` coefficients of ``lens``) of internals."""
    read = fisheye_coefficients if lens == 'equidistant' else distortion_coefficients
    coefficients = np.zeros(3)
    coefficients[:len(read(intrinsics))] = read(intrinsics)
    return np.concatenate((intrinsics.as_array(), coefficients[:terms]))


def _check_distortion(model: str, distortion: str) -> str:
    """Return the lens of ``distortion`` ('plumb_bob' or 'equidistant'), or refuse it."""
    if distortion not in DISTORTION_TERMS:
        raise LocalizationError(f'unknown distortion {distortion!r}; use one of '
                                f'{STRUCTURE_DISTORTIONS}')
    if distortion != 'none' and model == 'calibrated':
        raise LocalizationError(
            "model 'calibrated' holds the internals fixed: with distortion to estimate use "
            "model 'shared' or 'free', or undistort the pixels with the known calibration")
    return 'equidistant' if distortion in FISHEYE_DISTORTIONS else 'plumb_bob'


def _assemble(data: _Data, model: str, fit: _Fit, mask, layout, undetermined, unused,
              cov_layout_unknown=False):
    base = mask / 1.0
    m_in = int(np.count_nonzero(mask))
    used_points = np.unique(data.point[mask])
    used_views = np.unique(data.view[mask])
    q = layout.q_int
    n_int = {'free': q * len(used_views), 'shared': q, 'calibrated': 0}[model]
    dof = 2 * m_in - 3 * len(used_points) - n_int - (6 if layout.unknown is not None else 0)
    weighted = np.sum(np.square(fit.residuals[mask]) / np.square(data.sigma[mask])[:, None])
    if data.given_sigmas:
        sigma2 = 1.0
    else:
        sigma2 = float(weighted / dof) if dof > 0 else float('nan')
    # Views not in use carry no information on their internals: pin them (unit prior) so
    # the reduced system stays positive definite; they couple to nothing.
    pinned = np.setdiff1d(np.arange(data.n_views), used_views) if model == 'free' else []
    point_cov, cam_cov, condition = _covariances(data, layout, fit, base, sigma2, pinned)
    positions, covariances = {}, {}
    for j in used_points:
        if condition[j] > MAX_POINT_CONDITION:
            undetermined[j] = (f'rays (nearly) parallel: condition {condition[j]:.1e} of its '
                               'information; the baseline is too small for its depth')
            continue
        positions[data.point_ids[j]] = fit.points[j].copy()
        covariances[data.point_ids[j]] = point_cov[j]
    intrinsics, intr_cov = [], []
    for k in range(data.n_views):
        if k not in used_views:
            intrinsics.append(None)
            intr_cov.append(None)
            unused.setdefault(k, 'none of its landmarks is determined')
            continue
        intrinsics.append(_intrinsics_of(fit.internals[k], data.lens))
        if model == 'free':
            intr_cov.append(cam_cov[q * k:q * k + q, q * k:q * k + q])
        elif model == 'shared':
            intr_cov.append(cam_cov[:q, :q])
        else:
            intr_cov.append(None)
    inliers = tuple(mask[rows] for rows in data.local)
    rms = float(np.sqrt(np.mean(np.sum(np.square(fit.residuals[mask]), axis=1))))
    result = StructureResult(
        positions=positions, covariances=covariances, intrinsics=tuple(intrinsics),
        intrinsics_covariances=tuple(intr_cov),
        undetermined={data.point_ids[j]: r for j, r in sorted(undetermined.items())
                      if data.point_ids[j] not in positions},
        unused_views=dict(sorted(unused.items())), inliers=inliers, rms_px=rms,
        sigma2=sigma2, iterations=fit.iterations, status=fit.status, model=model)
    return result, cam_cov


def triangulate(views: Sequence[View], *, model: str = 'free',
                intrinsics: Optional[Union[Intrinsics, Sequence[Intrinsics]]] = None,
                min_views: Optional[int] = None, robust: bool = True,
                inlier_threshold_px: float = DEFAULT_INLIER_THRESHOLD_PX,
                max_iterations: int = 100, distortion: str = 'none') -> StructureResult:
    """
    Triangulate landmarks from views with known poses and unknown internals (Sec. 2.2).

    ``views``: one View per station (pose world->camera, landmark ids and their pixels,
    optional per-observation pixel sigmas). ``model``: 'free' (internals unknown and
    different in every view, the paper), 'shared' (the same unknown internals in every
    view) or 'calibrated' (``intrinsics`` given: one Intrinsics or one per view). For
    'free' and 'shared' a given ``intrinsics`` is only the starting point. ``min_views``:
    views a landmark needs to be estimated (default 3 for 'free', 2 otherwise); the others
    are reported in ``undetermined`` with the reason. ``robust``: Huber IRLS and rejection
    of observations off by more than max(``inlier_threshold_px``, 4 sigma), reported in
    ``inliers``. ``distortion``: 'none', 'radial1' / 'radial2' to estimate plumb_bob k1
    (k2), or 'fisheye1' / 'fisheye2' the equidistant (Kannala-Brandt, cv2.fisheye) lens's
    k1 (k2) (``core.cameras.fisheye``: theta_d = theta (1 + k1 theta^2 + k2 theta^4), for wide
    lenses whose points lie far off axis), with the internals (per view with 'free', one
    lens with 'shared'; started at the coefficients of a given RadialIntrinsics, or
    FisheyeIntrinsics for the fisheye, else 0: with k = 0 the equidistant lens is the ideal
    fisheye); ``intrinsics`` are then RadialIntrinsics (FisheyeIntrinsics, CameraInfo
    'equidistant') and ``intrinsics_covariances`` cover (fx, fy, u0, v0, k1[, k2]). A lens
    known from a calibration is undistorted before (``radial.undistort_pixels`` or the
    structure node's distortion_coefficients). Raises TwoViewAmbiguityError for 'free' on 2
    views (appendix), InsufficientConstraintsError when the pixels are fewer than the
    unknowns, DegenerateConfigurationError when every landmark is seen from one camera
    centre, NotConvergedError when the final fit did not meet its convergence test at a
    finite cost (``lm_rules``: the status and why in the message), and the input refusals
    of ``errors``.
    """
    if model not in STRUCTURE_MODELS:
        raise LocalizationError(f'unknown model {model!r}; use one of {STRUCTURE_MODELS}')
    lens = _check_distortion(model, distortion)
    if not inlier_threshold_px > 0:
        raise LocalizationError('inlier_threshold_px must be positive (pixels)')
    views = list(views)
    data = _flatten(views)
    n_seen = len(np.unique(data.view)) if len(data.view) else 0
    if model == 'free' and n_seen < 3:
        raise TwoViewAmbiguityError(_two_view_message(n_seen))
    if n_seen < 2:
        raise TooFewViewsError(
            f'triangulate needs at least 2 views with observations, got {n_seen}')
    if min_views is None:
        min_views = 3 if model == 'free' else 2
    if min_views < 2:
        raise LocalizationError('min_views must be at least 2 (one view gives only a ray)')
    data.lens = lens
    internals0, search = _initial_internals(data, model, intrinsics)
    terms = DISTORTION_TERMS[distortion]
    if terms:
        start = _start_coefficients(intrinsics, data.n_views, data.lens)
        internals0 = np.column_stack((internals0, start[:, :terms]))
    fit, mask, layout, undetermined, unused = _solve_structure(
        data, model, internals0, search, min_views, robust, inlier_threshold_px,
        max_iterations)
    if fit.status != rules.CONVERGED:
        raise _not_converged('triangulate', fit)
    result, _ = _assemble(data, model, fit, mask, layout, undetermined, unused)
    return result


def _start_coefficients(intrinsics, n_views: int, lens: str) -> np.ndarray:
    """
    Return the coefficients of ``lens`` to start from: (N, 2) plumb_bob, (N, 3) equidistant.

    A given RadialIntrinsics' for plumb_bob, FisheyeIntrinsics' for equidistant; 0 for
    anything else (the coefficients of one lens mean nothing in the other).
    """
    if intrinsics is None:
        return np.zeros((n_views, 3))
    rows = [intrinsics] * n_views if isinstance(intrinsics, Intrinsics) else list(intrinsics)
    read = fisheye_coefficients if lens == 'equidistant' else distortion_coefficients
    return np.array([read(k) for k in rows], dtype=float)


def _pose_starts(points, pixels, model: str, internals: Optional[np.ndarray], robust: bool,
                 lens: str = 'plumb_bob'):
    """
    Return candidate (R, t, internals row) for the unknown station from known points.

    ``internals``: the station's row (fx, fy, u0, v0[, k..]) to start from ('shared',
    'calibrated'; for 'free' with a lens, the known stations' median as a guess of its
    lens). With lens coefficients the pixels are undistorted with that row first (pixels
    the lens cannot reach sit out), so that the pinhole solvers apply; 'free' keeps the
    guess's coefficients with the pinhole internals ``solve_pose`` fits to those pixels.
    """
    if internals is not None and len(internals) > 4:
        guess = _intrinsics_of(internals, lens)
        flat = undistort_pixels(pixels, guess)
        rays = (flat - guess.as_array()[2:]) / guess.as_array()[:2]
        reached = np.isfinite(rays).all(axis=1)
        try:
            found = _pose_starts(points[reached], flat[reached], model,
                                 None if model == 'free' else internals[:4], robust)
        except LocalizationError:
            # A wide lens's far-off-axis pixels, undistorted, span many image widths, and
            # solve_pose refuses its fit as implausible: then the pose alone from the rays of
            # the guessed lens (within 80 degrees of the axis), internals as guessed.
            near = reached & (np.einsum('ij,ij->i', rays, rays) < MAX_START_TAN ** 2)
            if np.count_nonzero(near) < 4:
                raise
            ok, rvec, tvec = cv2.solvePnP(points[near].astype(np.float64),
                                          rays[near].astype(np.float64), np.eye(3), None,
                                          flags=cv2.SOLVEPNP_SQPNP)
            if not ok:
                raise
            found = [(cv2.Rodrigues(rvec)[0], tvec.reshape(3), internals)]
        return [(rot, tra, np.concatenate((k[:4], internals[4:]))) for rot, tra, k in found]
    n = len(points)
    if model == 'free':
        estimate = solve_pose(points, pixels, model='free', ransac=robust and n > 6,
                              rng=np.random.default_rng(0))
        found = [estimate] + list(estimate.alternatives)
        return [(e.rotation, e.translation, e.intrinsics.as_array()) for e in found]
    k = Intrinsics(*(float(x) for x in internals))
    if n >= 4:
        estimate = solve_pose(points, pixels, model='calibrated', intrinsics=k,
                              ransac=robust and n > 5, rng=np.random.default_rng(0))
        found = [estimate] + list(estimate.alternatives)
        return [(e.rotation, e.translation, internals) for e in found]
    count, rvecs, tvecs = cv2.solveP3P(points.astype(np.float64), pixels.astype(np.float64),
                                       k.matrix, None, flags=cv2.SOLVEPNP_P3P)
    out = []
    for rvec, tvec in zip(rvecs, tvecs):
        rot, _ = cv2.Rodrigues(rvec)
        out.append((rot, tvec.reshape(3), internals))
    return out


def _station_points(model: str, terms: int) -> int:
    """
    Return the points the unknown station must see: its own unknowns over 2, rounded up.

    Its pixels are the only ones involving its pose (6) and, with 'free', its internals
    (4 + terms): 'free' 5 (pinhole), 6 (1 or 2 coefficients), 7 (3); otherwise 3.
    """
    own = 6 + (4 + terms if model == 'free' else 0)
    return max(3, -(-own // 2))


def _interpolation_counts(model: str, n_views: int, n_points: int,
                          n_unknown_view: Optional[int], observations: int,
                          terms: int = 0) -> None:
    per_view = 4 + terms
    unknowns = {'free': per_view * n_views, 'shared': per_view,
                'calibrated': 0}[model] + 3 * n_points + 6
    if model == 'free' and n_views < 4:
        raise TwoViewAmbiguityError(
            f"interpolate_pose(model='free') got {n_views} stations: with free internals the "
            'known stations must fix the structure, and 2 never do (appendix), so at least '
            "4 stations are needed (3 known + 1 unknown); or use model='shared'")
    if 2 * observations < unknowns:
        lens = f' and {terms} lens coefficient(s) per {"view" if model == "free" else "lens"}'
        raise InsufficientConstraintsError(
            f'interpolate_pose: {2 * observations} pixel coordinates for {unknowns} unknowns '
            f'(N = {n_views} stations, n = {n_points} points'
            + (lens if terms else '') + '): Sec. 2.3 needs 2 N (n - 2) >= '
            '3 n + 6 (N = 4, n >= 5; N = 5, n >= 4; N = 8, n >= 3) for pinhole internals; add '
            'stations or points')
    need = _station_points(model, terms)
    if n_unknown_view is not None and n_unknown_view < need:
        raise InsufficientConstraintsError(
            f'interpolate_pose: the unknown station sees {n_unknown_view} determined points; '
            f'with model {model!r}' + (f' and {terms} lens coefficient(s)' if terms else '')
            + f' it needs {need}. Its pixels are the only ones involving its '
            'pose: with free internals they give 2 n - 4 invariants (Eq. 5) for 6 pose '
            'unknowns, so the count of Sec. 2.3 is necessary but not sufficient (N = 5, '
            "n = 4 and N = 8, n = 3 need model='shared'); its own lens coefficients need "
            'one more point each two')


def _check_free_layout(points: np.ndarray) -> None:
    """Refuse a station of unknown pose and free internals whose landmarks are (nearly) a plane."""
    thickness = free_layout_thickness(points)
    if thickness < MIN_FREE_THICKNESS:
        raise DegenerateConfigurationError(
            f'the unknown station sees its landmarks nearly on one plane (thickness '
            f'{thickness:.2g} of their extent, below {MIN_FREE_THICKNESS:g} without the two '
            'farthest off it: MIN_FREE_THICKNESS): its own free internals are not determined '
            "by them, and its pose would trade them for depth; use model='shared' (one camera "
            "for every station) or 'calibrated' (internals known)")


def interpolate_pose(views_known: Sequence[View], view_unknown: Observations, *,
                     model: str = 'free',
                     intrinsics: Optional[Union[Intrinsics, Sequence[Intrinsics]]] = None,
                     eliminate_structure: bool = False, prior: Optional[Candidate] = None,
                     robust: bool = True,
                     inlier_threshold_px: float = DEFAULT_INLIER_THRESHOLD_PX,
                     max_iterations: int = 100, distortion: str = 'none') -> InterpolationResult:
    """
    Pose of one station with unknown pose, with the structure and internals (Sec. 2.3).

    ``views_known``: stations with known poses; ``view_unknown``: the ids and pixels of the
    station whose pose is wanted (anything with ``ids``, ``pixels``, ``sigmas``). The
    structure is started from the known stations (``triangulate``), the unknown pose from
    those points (``solve_pose``, or P3P for 3 points with known internals), and then
    everything is refined jointly (``eliminate_structure=False``) or by variable
    projection over the 6 pose parameters, structure and internals eliminated by an inner
    triangulation for every pose hypothesis (``eliminate_structure=True``). Several
    equally good poses (minimal cases) are returned as ``alternatives``; with ``prior``
    the one nearest to it is chosen. ``distortion``: as ``triangulate``'s ('radial1' /
    'radial2' plumb_bob, 'fisheye1' to 'fisheye3' equidistant), in every station, the
    unknown one included (its own lens with 'free', the common one with 'shared'; with
    'free' it starts from the known stations' median lens). The unknown station's pose is
    started on its pixels undistorted with that lens; ``intrinsics`` of the result and of
    ``structure`` are then RadialIntrinsics / FisheyeIntrinsics with the coefficients, and
    the pose covariance is marginalised over them too. Raises TwoViewAmbiguityError /
    InsufficientConstraintsError when the counts fail (see the module docstring; with
    'free' a lens of t coefficients makes the unknown station need ceil((10 + t) / 2)
    points), DegenerateConfigurationError with 'free' when the unknown station's landmarks
    are too thin a layout to fix its own internals (MIN_FREE_THICKNESS), LocalizationError
    for an unknown distortion or one to estimate with 'calibrated', and NotConvergedError
    when no start's fit met its convergence test at a finite cost.
    """
    if model not in STRUCTURE_MODELS:
        raise LocalizationError(f'unknown model {model!r}; use one of {STRUCTURE_MODELS}')
    lens = _check_distortion(model, distortion)
    terms = DISTORTION_TERMS[distortion]
    known = list(views_known)
    ids, pix, sig = _check_view_arrays(view_unknown.ids, view_unknown.pixels,
                                       getattr(view_unknown, 'sigmas', None), 'view_unknown')
    n_views = len(known) + 1
    n_all = len(set(ids.tolist()))
    obs = len(ids) + sum(len(v.ids) for v in known)
    _interpolation_counts(model, n_views, n_all, None, obs, terms)
    cal = None
    if intrinsics is not None and not isinstance(intrinsics, Intrinsics):
        intrinsics = list(intrinsics)
        if len(intrinsics) != n_views:
            raise ShapeMismatchError(f'intrinsics: give one or one per station ({n_views})')
        cal = intrinsics[-1]
        intrinsics_known = intrinsics[:-1]
    else:
        cal = intrinsics
        intrinsics_known = intrinsics
    base = triangulate(known, model=model, intrinsics=intrinsics_known, robust=robust,
                       inlier_threshold_px=inlier_threshold_px,
                       min_views=3 if model == 'free' else 2, distortion=distortion)
    usable = np.array([i in base.positions for i in ids.tolist()])
    _interpolation_counts(model, n_views, n_all, int(np.count_nonzero(usable)), obs, terms)
    pts = np.array([base.positions[i] for i in ids[usable].tolist()])
    if model == 'free':
        _check_free_layout(pts)
    rows = [_row_of(k, lens, terms) for k in base.intrinsics if k is not None]
    shared_k = rows[0] if model != 'free' else None
    if model == 'calibrated':
        shared_k = cal.as_array() if cal is not None else rows[0]
    elif model == 'free' and terms:
        shared_k = np.median(rows, axis=0)
    starts = _pose_starts(pts, pix[usable], model, shared_k, robust, lens)
    if not starts:
        raise DegenerateConfigurationError('no pose of the unknown station puts the points in '
                                           'front of it')
    # Joint problem: the unknown station is the last view; its pose is a parameter.
    placeholder = View(np.eye(3), np.zeros(3), ids, pix, sig)
    all_views = [View(v.rotation, v.translation, v.ids, v.pixels,
                      v.sigmas if v.sigmas is not None or sig is None
                      else np.ones(len(v.ids))) for v in known]
    if sig is not None and any(v.sigmas is None for v in known):
        raise ShapeMismatchError('give sigmas for every station or for none')
    all_views.append(placeholder)
    data = _flatten(all_views)
    data.lens = lens
    unknown = n_views - 1
    keep = np.array([data.point_ids[j] in base.positions for j in data.point])
    mask = keep.copy()
    for k, rows in enumerate(data.local[:-1]):
        mask[rows] &= base.inliers[k]
    points0 = np.array([base.positions.get(i, np.zeros(3)) for i in data.point_ids])
    layout = _Layout(model, n_views, unknown, terms)
    results, failures = [], []
    for rot0, tra0, k0 in starts:
        internals = np.array([(_row_of(k, lens, terms) if k is not None else k0)
                              for k in base.intrinsics] + [k0], dtype=float)
        rotation = data.rotation.copy()
        translation = data.translation.copy()
        rotation[unknown], translation[unknown] = rot0, tra0
        if eliminate_structure:
            fit = _variable_projection(data, model, layout, points0, internals, rotation,
                                       translation, mask, max_iterations)
        else:
            fit = _lm(data, layout, points0, internals, rotation, translation, mask / 1.0,
                      'linear', 1.0, max_iterations)
        if fit.status != rules.CONVERGED:
            failures.append(fit)
            continue
        if robust:
            norms = np.linalg.norm(fit.residuals, axis=1)
            sig_est = float(np.median(norms[mask] / data.sigma[mask])) / RAYLEIGH_MEDIAN
            cut = np.maximum(inlier_threshold_px, OUTLIER_SIGMAS * sig_est * data.sigma)
            new = mask & (norms <= cut)
            if not np.array_equal(new, mask) and not eliminate_structure:
                fit = _lm(data, layout, fit.points, fit.internals, fit.rotation,
                          fit.translation, new / 1.0, 'linear', 1.0, max_iterations)
                if fit.status != rules.CONVERGED:
                    failures.append(fit)
                    continue
            fit_mask = new
        else:
            fit_mask = mask
        results.append((fit, fit_mask))
    if not results:
        if all(f.status == rules.BEHIND_CAMERA for f in failures):
            raise DegenerateConfigurationError('no start converged with the points in front')
        raise _not_converged(f'interpolate_pose (none of {len(starts)} starts converged; '
                             'the best one)', min(failures, key=lambda f: f.cost))
    # triangulate reports the undetermined points by id, _assemble takes them by index.
    index = {i: j for j, i in enumerate(data.point_ids)}
    undetermined = {index[i]: why for i, why in base.undetermined.items() if i in index}
    estimates = []
    for fit, fit_mask in results:
        structure, cam_cov = _assemble(data, model, fit, fit_mask, layout,
                                       dict(undetermined), {})
        pose_cov = camera_to_world_covariance(
            cam_cov[layout.n_internal:layout.n_internal + 6,
                    layout.n_internal:layout.n_internal + 6], fit.rotation[unknown])
        estimates.append(InterpolationResult(
            rotation=fit.rotation[unknown].copy(), translation=fit.translation[unknown].copy(),
            intrinsics=structure.intrinsics[unknown], covariance=pose_cov,
            structure=structure, rms_px=structure.rms_px, ambiguous=False,
            distortion=distortion))
    estimates.sort(key=lambda e: e.rms_px)
    best = estimates[0]
    spread = float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1))))
    similar = [e for e in estimates[1:]
               if e.rms_px <= max(1.5 * best.rms_px, best.rms_px + 0.5)]
    distinct = []
    for e in similar:
        if all(np.linalg.norm(e.camera_position - d.camera_position) > 1e-6 * spread
               for d in [best] + distinct):
            distinct.append(e)
    if prior is not None and distinct:
        def gap(e):
            return (np.linalg.norm(e.camera_position - prior.camera_position) / spread
                    + angle_between(e.rotation, prior.rotation))
        pool = sorted([best] + distinct, key=gap)
        best, distinct = pool[0], pool[1:]
    return InterpolationResult(best.rotation, best.translation, best.intrinsics,
                               best.covariance, best.structure, best.rms_px,
                               ambiguous=bool(distinct), alternatives=tuple(distinct),
                               distortion=distortion)


def _variable_projection(data: _Data, model: str, layout: _Layout, points, internals,
                         rotation, translation, mask, max_iterations: int) -> _Fit:
    """
    Minimise over the unknown pose only; structure and internals solved for each pose.

    For a pose hypothesis x = (tau, omega) about the start, the inner problem is Sec. 2.2
    (``_lm`` with every pose known); its residuals are the outer residuals (variable
    projection), differentiated by central differences. The outer loop is LM with the rules
    of ``lm_rules``. Every inner solve starts from the inner solution at the current
    iterate, so the outer residuals are a function of x alone (a solve started from the
    last evaluation, wherever that was, makes them depend on the evaluation order), and a
    pose counts only when its inner solve converged at a finite cost.
    """
    unknown = layout.unknown
    inner = _Layout(model, data.n_views, None, internals.shape[1] - 4)
    rot0, tra0 = rotation[unknown].copy(), translation[unknown].copy()
    sqrt_weight = np.sqrt(mask / np.square(data.sigma))[:, None]
    power = rules.rounding_power(data.uv, mask / np.square(data.sigma))

    def pose(x):
        rot, tra = rotation.copy(), translation.copy()
        step = exp_so3(x[3:])
        rot[unknown] = step @ rot0
        tra[unknown] = step @ tra0 + x[:3]
        return rot, tra

    def solve(x, pts, ints):
        """Return (inner fit, whitened residuals or None when the inner solve failed)."""
        rot, tra = pose(x)
        fit = _lm(data, inner, pts, ints, rot, tra, mask / 1.0, 'linear', 1.0,
                  max_iterations, tolerance=1e-15)
        if fit.status != rules.CONVERGED:
            return fit, None
        return fit, (fit.residuals * sqrt_weight).ravel()

    x = np.zeros(6)
    current, r = solve(x, points, internals)
    solves = 1
    status = current.status if r is None else rules.MAX_ITERATIONS
    if r is not None:
        cost = float(r @ r)
        damping = rules.INITIAL_DAMPING
        # Central-difference steps: metres for tau, radians for omega.
        steps = np.full(6, 1e-6)
        for _ in range(max_iterations):
            jac = np.empty((len(r), 6))
            for i in range(6):
                dx = np.zeros(6)
                dx[i] = steps[i]
                plus = solve(x + dx, current.points, current.internals)[1]
                minus = solve(x - dx, current.points, current.internals)[1]
                solves += 2
                if plus is None or minus is None:
                    jac = None
                    break
                jac[:, i] = (plus - minus) / (2.0 * steps[i])
            if jac is None or not np.isfinite(jac).all():
                status = rules.NON_FINITE
                break
            hess, grad = jac.T @ jac, jac.T @ r
            diag = np.diag(hess)

            def step(level):
                """Return the pose increment for damping ``level``, or None if singular."""
                try:
                    return np.linalg.solve(
                        hess + np.diag(level * diag + 1e-12 * (1.0 + diag)), -grad)
                except LinAlgError:
                    return None

            def decrement():
                """Return the decrease of r^T r the undamped model promises."""
                found = step(rules.MIN_DAMPING)
                return np.nan if found is None else float(-(grad @ found))

            if damping > rules.TRUSTED_DAMPING and rules.negligible(decrement(), cost, power):
                status = rules.CONVERGED
                break

            def trial(dx):
                nonlocal solves
                cand, r_new = solve(x + dx, current.points, current.internals)
                solves += 1
                return (x + dx, cand, r_new), (float(r_new @ r_new) if r_new is not None
                                               else np.inf)

            taken, cost, damping, verdict = rules.damped_step(step, trial, cost, damping,
                                                              1e-14)
            if taken is None:
                status = rules.after_rejections(cost, decrement(), power)
                break
            x, current, r = taken
            if verdict is not None:
                status = verdict
                break
    rot, tra = pose(x)
    return _Fit(current.points, current.internals, rot, tra, current.residuals,
                current.depth, current.cost, solves, rules.final_status(status, current.cost))
