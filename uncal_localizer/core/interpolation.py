"""
Sec. 2.4: interpolation of the image measurements K, J at a station of known pose.

Given N views with known poses (world->camera R_v, t_v) of the same n points, each with its
own unknown internals (Eq. 2, may change between views), predict the invariants K_ijk,
J_ijk of Eq. 5 at another station whose pose is known but whose image is not. Two cases:

* Structure known (the localizer's case: the landmark map): the prediction is Eq. 6
  directly, ``invariants.predicted_invariants`` at the station.
* Structure unknown: the Euclidean structure is estimated first from the views (Sec. 2.2,
  "3D reconstruction from known ego-motions") by maximum likelihood: least squares on the
  pixels over the 3 n coordinates and the 4 N internals (analytic Jacobian; start from a
  focal sweep with linear triangulation / linear internals alternation). The structure is
  then projected into the station. The 3 n coordinates can be eliminated, as the paper
  says, but estimating them costs nothing more and gives the same prediction.

What is predicted is the station's normalised image (x, y) = (X_c / Z_c, Y_c / Z_c), i.e.
the image positions up to that view's affine internals u = fx x + u0, v = fy y + v0; the
invariants are the affine coordinates of these, so K, J follow exactly.

How many views. Sec. 2.4's count 2 N (n - 2) >= 3 n + 2 (n - 2) (N including the station)
lists "N = 3 and n >= 8", i.e. two observed views. That contradicts the paper's own appendix
(two views are not enough when the internals change) and the appendix is right: with the
relative pose known, two views fix only the fundamental matrix F = A2^-T E A1^-1, 7 numbers
for 8 unknown internals, so at least one internal combination stays free whatever n is
(numerically the pixel Jacobian of 2 views loses 2 ranks, test/test_interpolation.py). (The
appendix's 1-D argument is heuristic for 3-D; the epipolar one is exact.) We therefore need
>= 3 observed views (N >= 4 stations in the paper's count); observability is also checked
numerically at the solution (rank of the Jacobian).

``gate_detections`` uses such a prediction (e.g. from the previous pose and the map) to flag
detections that no affine internals can reconcile with it.
"""

from dataclasses import dataclass
import itertools
import math
from typing import Optional, Sequence, Tuple

import numpy as np
from scipy.optimize import least_squares

from .candidate import Intrinsics
from .errors import (DegenerateConfigurationError, NonFiniteInputError, PointsBehindCameraError,
                     ShapeMismatchError, TooFewLandmarksError)
from .invariants import choose_triplets, predicted_invariants, Triplets

MIN_VIEWS = 3
MIN_POINTS = 3
FOCAL_SWEEP = tuple(2.0 ** (k / 2.0) for k in range(-3, 4))
JACOBIAN_RCOND = 1e-10
MAX_GATE_PAIRS = 600


@dataclass(frozen=True)
class View:
    """One observed view: known world->camera pose and the (n, 2) pixels of the points."""

    rotation: np.ndarray
    translation: np.ndarray
    pixels: np.ndarray


@dataclass(frozen=True)
class Reconstruction:
    """Structure from known poses with free per-view internals (Sec. 2.2)."""

    points_world: np.ndarray
    intrinsics: Tuple[Intrinsics, ...]
    rms_px: float


@dataclass(frozen=True)
class InvariantPrediction:
    """The invariants and normalised image a station of known pose would see."""

    k: np.ndarray
    j: np.ndarray
    triplets: Triplets
    normalised: np.ndarray
    points_world: np.ndarray
    reconstruction: Optional[Reconstruction]


def _check_views(views: Sequence[View]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return stacked rotations (N, 3, 3), translations (N, 3), pixels (N, n, 2)."""
    views = list(views)
    if len(views) < MIN_VIEWS:
        raise DegenerateConfigurationError(
            f'{len(views)} views given; with unknown per-view internals the structure needs '
            f'at least {MIN_VIEWS} views of known pose (two views fix only the fundamental '
            'matrix: 7 numbers for 8 internals)')
    rot = np.array([np.asarray(v.rotation, dtype=float) for v in views])
    tra = np.array([np.asarray(v.translation, dtype=float).reshape(3) for v in views])
    shapes = {np.asarray(v.pixels).shape for v in views}
    if len(shapes) != 1:
        raise ShapeMismatchError(f'every view must see the same points; pixel shapes {shapes}')
    pix = np.array([np.asarray(v.pixels, dtype=float) for v in views])
    if rot.shape[1:] != (3, 3) or pix.ndim != 3 or pix.shape[2] != 2:
        raise ShapeMismatchError('views need 3x3 rotations, 3-vector translations, (n, 2) pixels')
    if not (np.isfinite(rot).all() and np.isfinite(tra).all() and np.isfinite(pix).all()):
        raise NonFiniteInputError('a view holds NaN or infinity')
    if pix.shape[1] < MIN_POINTS:
        raise TooFewLandmarksError(
            f'{pix.shape[1]} points; invariants need at least {MIN_POINTS}')
    return rot, tra, pix


def _triangulate(rot, tra, normalised) -> np.ndarray:
    """Return (n, 3) points from normalised coordinates (N, n, 2), linear least squares."""
    n_views, n = normalised.shape[:2]
    out = np.empty((n, 3))
    for p in range(n):
        rows, rhs = [], []
        for v in range(n_views):
            x, y = normalised[v, p]
            rows.append(x * rot[v, 2] - rot[v, 0])
            rhs.append(tra[v, 0] - x * tra[v, 2])
            rows.append(y * rot[v, 2] - rot[v, 1])
            rhs.append(tra[v, 1] - y * tra[v, 2])
        out[p], *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return out


def _internals(rot, tra, pix, points) -> np.ndarray:
    """Return (N, 4) internals (fx, fy, u0, v0) by linear least squares per view and axis."""
    out = np.empty((len(rot), 4))
    for v in range(len(rot)):
        cam = points @ rot[v].T + tra[v]
        a, b = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        ones = np.ones_like(a)
        (fx, u0), *_ = np.linalg.lstsq(np.column_stack((a, ones)), pix[v, :, 0], rcond=None)
        (fy, v0), *_ = np.linalg.lstsq(np.column_stack((b, ones)), pix[v, :, 1], rcond=None)
        out[v] = (fx, fy, u0, v0)
    return out


def _residual_and_jacobian(params, rot, tra, pix):
    n_views, n = pix.shape[:2]
    points = params[:3 * n].reshape(n, 3)
    intr = params[3 * n:].reshape(n_views, 4)
    res = np.empty((n_views, n, 2))
    jac = np.zeros((n_views, n, 2, 3 * n + 4 * n_views))
    for v in range(n_views):
        cam = points @ rot[v].T + tra[v]
        iz = 1.0 / cam[:, 2]
        a, b = cam[:, 0] * iz, cam[:, 1] * iz
        fx, fy, u0, v0 = intr[v]
        res[v, :, 0] = fx * a + u0 - pix[v, :, 0]
        res[v, :, 1] = fy * b + v0 - pix[v, :, 1]
        du = (fx * iz)[:, None] * (rot[v, 0] - a[:, None] * rot[v, 2])
        dv = (fy * iz)[:, None] * (rot[v, 1] - b[:, None] * rot[v, 2])
        for p in range(n):
            jac[v, p, 0, 3 * p:3 * p + 3] = du[p]
            jac[v, p, 1, 3 * p:3 * p + 3] = dv[p]
        col = 3 * n + 4 * v
        jac[v, :, 0, col] = a
        jac[v, :, 1, col + 1] = b
        jac[v, :, 0, col + 2] = 1.0
        jac[v, :, 1, col + 3] = 1.0
    return res.ravel(), jac.reshape(2 * n * n_views, -1)


def reconstruct_structure(views: Sequence[View], *,
                          initial_intrinsics: Optional[Sequence[Intrinsics]] = None,
                          initial_points: Optional[np.ndarray] = None) -> Reconstruction:
    """
    Return the structure and per-view internals from >= 3 views of known pose (Sec. 2.2).

    Maximum likelihood on the pixels (Gaussian noise). Start: ``initial_points``, else
    ``initial_intrinsics`` (e.g. the localizer's past estimates), else a sweep of square
    focal lengths around twice the pixel extent with the principal point at the pixel
    centroid, each followed by 5 rounds of linear triangulation / linear internals.
    Raises DegenerateConfigurationError when fewer than 3 views are given or the solution
    is not unique (rank-deficient Jacobian), PointsBehindCameraError when no start keeps the
    points in front of every view.
    """
    rot, tra, pix = _check_views(views)
    n_views, n = pix.shape[:2]
    starts = []
    if initial_points is not None:
        pts = np.asarray(initial_points, dtype=float).reshape(n, 3)
        starts.append(np.concatenate((pts.ravel(), _internals(rot, tra, pix, pts).ravel())))
    else:
        if initial_intrinsics is not None:
            sweeps = [np.array([[k.fx, k.fy, k.u0, k.v0] for k in initial_intrinsics])]
        else:
            extent = np.array([np.hypot(*np.ptp(pix[v], axis=0)) for v in range(n_views)])
            centre = pix.mean(axis=1)
            sweeps = [np.column_stack((2.0 * r * extent, 2.0 * r * extent, centre))
                      for r in FOCAL_SWEEP]
        for intr in sweeps:
            for _ in range(5):
                normalised = np.stack(((pix[..., 0] - intr[:, None, 2]) / intr[:, None, 0],
                                       (pix[..., 1] - intr[:, None, 3]) / intr[:, None, 1]),
                                      axis=-1)
                pts = _triangulate(rot, tra, normalised)
                intr = _internals(rot, tra, pix, pts)
            starts.append(np.concatenate((pts.ravel(), intr.ravel())))
    best = None
    for start in starts:
        pts = start[:3 * n].reshape(n, 3)
        depth = np.einsum('vij,nj->vni', rot, pts)[..., 2] + tra[:, None, 2]
        if not (depth > 0.0).all():
            continue
        fit = least_squares(lambda x: _residual_and_jacobian(x, rot, tra, pix)[0], start,
                            jac=lambda x: _residual_and_jacobian(x, rot, tra, pix)[1],
                            method='lm', xtol=1e-12, ftol=1e-12, gtol=1e-12)
        if best is None or fit.cost < best.cost:
            best = fit
    if best is None:
        raise PointsBehindCameraError(
            'no start keeps the points in front of every view: check the view poses '
            '(world->camera, X_cam = R X + t) or pass initial_points')
    residual, jac = _residual_and_jacobian(best.x, rot, tra, pix)
    norms = np.linalg.norm(jac, axis=0)
    sv = np.linalg.svd(jac / np.where(norms > 0, norms, 1.0), compute_uv=False)
    if not sv[-1] > JACOBIAN_RCOND * sv[0]:
        raise DegenerateConfigurationError(
            'the structure and internals are not determined by these views (rank-deficient '
            'Jacobian): add views from other positions, or points')
    points = best.x[:3 * n].reshape(n, 3)
    intr = best.x[3 * n:].reshape(n_views, 4)
    rms = float(np.sqrt(2.0 * best.cost / (n * n_views)))
    return Reconstruction(points, tuple(Intrinsics(*map(float, k)) for k in intr), rms)


def predict_invariants(station_rotation: np.ndarray, station_translation: np.ndarray, *,
                       points_world: Optional[np.ndarray] = None,
                       views: Optional[Sequence[View]] = None,
                       triplets: Optional[Triplets] = None,
                       initial_intrinsics: Optional[Sequence[Intrinsics]] = None
                       ) -> InvariantPrediction:
    """
    Return the K, J (and normalised image) at a station of known world->camera pose.

    Give ``points_world`` (structure known) or ``views`` (structure unknown, >= 3 views of
    known pose; see ``reconstruct_structure``). ``triplets`` default to choose_triplets on
    the predicted normalised image (pass the measured image's triplets to compare K, J).
    """
    rotation = np.asarray(station_rotation, dtype=float)
    translation = np.asarray(station_translation, dtype=float).reshape(3)
    reconstruction = None
    if points_world is None:
        if views is None:
            raise ShapeMismatchError('pass points_world (known structure) or views (unknown)')
        reconstruction = reconstruct_structure(views, initial_intrinsics=initial_intrinsics)
        points = reconstruction.points_world
    else:
        points = np.asarray(points_world, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ShapeMismatchError(f'points_world must be (n, 3), got {points.shape}')
    cam = points @ rotation.T + translation
    if not (cam[:, 2] > 0.0).all():
        raise PointsBehindCameraError(
            'a point is behind the station: its image (and invariants) are undefined there')
    normalised = cam[:, :2] / cam[:, 2:3]
    if triplets is None:
        triplets = choose_triplets(normalised)
    k, j = predicted_invariants(rotation, translation, points, triplets)
    return InvariantPrediction(k, j, triplets, normalised, points, reconstruction)


def _affine_fit(normalised: np.ndarray, observed: np.ndarray, mask: np.ndarray):
    """Return (fx, u0, fy, v0) by least squares on the masked points."""
    ones = np.ones(int(mask.sum()))
    (fx, u0), *_ = np.linalg.lstsq(np.column_stack((normalised[mask, 0], ones)),
                                   observed[mask, 0], rcond=None)
    (fy, v0), *_ = np.linalg.lstsq(np.column_stack((normalised[mask, 1], ones)),
                                   observed[mask, 1], rcond=None)
    return fx, u0, fy, v0


def _affine_errors(normalised, observed, fx, u0, fy, v0) -> np.ndarray:
    return np.hypot(fx * normalised[:, 0] + u0 - observed[:, 0],
                    fy * normalised[:, 1] + v0 - observed[:, 1])


def gate_detections(predicted_affine: np.ndarray, observed: np.ndarray, threshold_px: float, *,
                    intrinsics: Optional[Intrinsics] = None, rng=None) -> np.ndarray:
    """
    Return a mask of the detections that agree with the predicted image within threshold_px.

    ``predicted_affine`` (n, 2) is the predicted normalised image (``normalised`` of
    predict_invariants), known up to the affine internals of the new view; ``observed``
    (n, 2) are the detected pixels, row by row. With ``intrinsics`` the prediction is
    mapped with them; otherwise (fx, u0, fy, v0) are fitted robustly: every pair of
    detections (up to MAX_GATE_PAIRS, seeded ``rng`` beyond) proposes the affine map with
    positive scales, the one agreeing with most detections wins and is re-fitted on them
    (twice). A detection passes when its 2-D pixel error is below the threshold. With
    fewer than 3 detections every one passes (nothing to check against).
    """
    pred = np.asarray(predicted_affine, dtype=float)
    obs = np.asarray(observed, dtype=float)
    if pred.shape != obs.shape or pred.ndim != 2 or pred.shape[1] != 2:
        raise ShapeMismatchError(
            f'predicted_affine and observed must both be (n, 2), got {pred.shape}, {obs.shape}')
    if not (threshold_px > 0.0):
        raise ShapeMismatchError('threshold_px must be positive')
    n = len(pred)
    finite = np.isfinite(pred).all(axis=1) & np.isfinite(obs).all(axis=1)
    if intrinsics is not None:
        k = intrinsics
        return finite & (_affine_errors(pred, obs, k.fx, k.u0, k.fy, k.v0) < threshold_px)
    if np.count_nonzero(finite) < 3:
        return finite.copy()
    index = np.flatnonzero(finite)
    pairs = list(itertools.combinations(index.tolist(), 2))
    if len(pairs) > MAX_GATE_PAIRS:
        rng = np.random.default_rng(rng)
        pairs = [pairs[i] for i in rng.choice(len(pairs), MAX_GATE_PAIRS, replace=False)]
    best_count, best_mask = 0, None
    with np.errstate(divide='ignore', invalid='ignore'):
        for i, j in pairs:
            dx, dy = pred[i] - pred[j]
            fx = (obs[i, 0] - obs[j, 0]) / dx
            fy = (obs[i, 1] - obs[j, 1]) / dy
            if not (math.isfinite(fx) and math.isfinite(fy) and fx > 0.0 and fy > 0.0):
                continue
            u0, v0 = obs[i, 0] - fx * pred[i, 0], obs[i, 1] - fy * pred[i, 1]
            mask = finite & (_affine_errors(pred, obs, fx, u0, fy, v0) < threshold_px)
            count = int(mask.sum())
            if count > best_count:
                best_count, best_mask = count, mask
    if best_mask is None:
        return np.zeros(n, dtype=bool)
    mask = best_mask
    for _ in range(2):
        if mask.sum() < 2:
            break
        mask = finite & (_affine_errors(pred, obs, *_affine_fit(pred, obs, mask)) < threshold_px)
    return mask
