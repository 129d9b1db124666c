"""
Public API: camera pose (and internals) from known landmarks, ``solve_pose``.

Conventions: ``rotation`` / ``translation`` map world to camera, X_cam = R X_world + t
(camera optical frame: z forward, x right, y down). ``covariance`` is 6x6 in ROS REP 103 /
geometry_msgs/PoseWithCovariance order: camera position x, y, z in the world frame (m),
then rotation about the world X, Y, Z axes (rad) of the camera->world orientation R^T,
perturbed on the left (R^T <- exp([dphi]x) R^T); marginalised over the internals.
``intrinsics_covariance`` is over the model's free internals in ``intrinsics_names`` order.
"""

from dataclasses import dataclass, field, replace
import math
from typing import Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from .cameras import CameraModel, make_camera_model
from .candidate import Candidate, Intrinsics
from .errors import ConvergenceError, LocalizationError
from .ransac import ransac as run_ransac
from .refine import refine, RefineResult, ROBUST_LOSSES
from .rotations import exp_so3, rotation_to_quaternion
from .solvers.plausibility import rank_candidates
from .validation import check_arrays, check_in_front, check_intrinsics, check_layout

METHODS = ('reprojection', 'ratio')
DEFAULT_INLIER_THRESHOLD_PX = 6.0
# Huber scale, in units of the estimated pixel noise (per-coordinate RMS): 3 sigma on the
# 2-D error norm leaves ~1 % of Gaussian inliers down-weighted.
AUTO_LOSS_SCALE_SIGMAS = 3.0
MIN_LOSS_SCALE_PX = 0.5
# The final inlier cut is max(inlier_threshold_px, 4 x the estimated pixel sigma).
ADAPTIVE_CUT_SIGMAS = 4.0
# Warm start is accepted when it converged, keeps at least this share of the landmarks
# (and the model's minimum) and its inlier RMS is below half the inlier threshold.
WARM_MIN_INLIER_SHARE = 0.5
# Another local optimum counts as fitting "about equally" when its inlier RMS is within
# max(1.5 x, + 0.5 px) of the best one.
AMBIGUITY_RATIO = 1.5
AMBIGUITY_MARGIN_PX = 0.5


@dataclass(frozen=True)
class PoseEstimate:
    """A solved camera: pose (world->camera), internals, uncertainty and diagnostics."""

    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics
    covariance: np.ndarray
    intrinsics_covariance: np.ndarray
    inliers: np.ndarray
    rms_px: float
    iterations: int
    ambiguous: bool
    alternatives: Tuple['PoseEstimate', ...]
    model: str
    method: str
    cold_start: bool
    fallback_reason: Optional[str] = None
    status: str = 'converged'
    intrinsics_names: Tuple[str, ...] = field(default=())

    @property
    def camera_position(self) -> np.ndarray:
        """Return the camera centre in the world frame, -R^T t."""
        return -self.rotation.T @ self.translation

    @property
    def orientation_quaternion(self) -> np.ndarray:
        """Return the camera->world orientation R^T as a quaternion (x, y, z, w)."""
        return rotation_to_quaternion(self.rotation.T)

    @property
    def num_inliers(self) -> int:
        """Return the number of landmarks used in the final fit."""
        return int(np.count_nonzero(self.inliers))

    def as_candidate(self) -> Candidate:
        """Return the pose and internals as a Candidate (for warm starts or the solvers)."""
        return Candidate(self.rotation, self.translation, self.intrinsics)


def _as_candidate(prior: Union[Candidate, PoseEstimate]) -> Candidate:
    if isinstance(prior, PoseEstimate):
        return prior.as_candidate()
    if isinstance(prior, Candidate):
        return prior
    raise LocalizationError(
        f'prior must be a Candidate or a PoseEstimate, got {type(prior).__name__}')


def _residual_norms(result: RefineResult) -> np.ndarray:
    r = result.residuals
    return np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])


def _loss_scale(given: Optional[float], sigma2: float) -> float:
    if given is not None:
        return float(given)
    sigma = math.sqrt(sigma2) if math.isfinite(sigma2) and sigma2 > 0.0 else 1.0
    return max(AUTO_LOSS_SCALE_SIGMAS * sigma, MIN_LOSS_SCALE_PX)


def _final_fit(points, pixels, start: Candidate, model: CameraModel, inliers, sigmas,
               robust_loss, loss_scale_px, threshold, sigma2, passes: int = 4):
    """Refine on the inliers, re-classify by the threshold, repeat until they settle."""
    result = None
    iterations = 0
    for _ in range(passes):
        if np.count_nonzero(inliers) < model.min_landmarks:
            break
        result = refine(points, pixels, start, model, sigmas=sigmas, robust_loss=robust_loss,
                        loss_scale_px=_loss_scale(loss_scale_px, sigma2),
                        mask=None if inliers.all() else inliers)
        iterations += result.iterations
        if result.status in ('behind_camera', 'diverged'):
            break
        start = result.candidate
        sigma2 = result.sigma2
        # Never cut into the Gaussian core: at least 4 estimated sigmas (e^-8 of inliers).
        cut = threshold
        if math.isfinite(sigma2) and sigma2 > 0.0:
            cut = max(threshold, ADAPTIVE_CUT_SIGMAS * math.sqrt(sigma2))
        new_inliers = _residual_norms(result) < cut
        if np.array_equal(new_inliers, inliers):
            break
        inliers = new_inliers
    return result, inliers, iterations


def _estimate(result: RefineResult, inliers, model: CameraModel, method: str, iterations: int,
              cold_start: bool, fallback_reason=None) -> PoseEstimate:
    c = result.candidate
    return PoseEstimate(c.rotation, c.translation, c.intrinsics, result.pose_covariance,
                        result.intrinsics_covariance, np.asarray(inliers, dtype=bool).copy(),
                        result.rms_px, iterations, False, (), model.name, method, cold_start,
                        fallback_reason, result.status, model.internal_names)


def _similar_fit(best_rms: float, other_rms: float) -> bool:
    return other_rms <= max(AMBIGUITY_RATIO * best_rms, best_rms + AMBIGUITY_MARGIN_PX)


def _linear_start(points, pixels, model: CameraModel, image_size) -> list:
    """Return start candidates from all points at once (no RANSAC), best first."""
    if model.name in ('free', 'square'):
        from .solvers.dlt import solve_dlt
        candidates = [Candidate(c.rotation, c.translation, model.coerce(c.intrinsics))
                      for c in solve_dlt(points, pixels)]
        return candidates
    if model.name == 'calibrated':
        choices = [model.fixed]
    else:
        if image_size is not None:
            f0 = math.hypot(float(image_size[0]), float(image_size[1]))
        else:
            f0 = 2.0 * math.hypot(*(pixels.max(axis=0) - pixels.min(axis=0))) + 1.0
        choices = [Intrinsics(f0 * r, f0 * r, model.fixed.u0, model.fixed.v0)
                   for r in (2.0 ** (k / 2.0) for k in range(-3, 4))]
    scored = []
    for k in choices:
        ok, rvec, tvec = cv2.solvePnP(np.ascontiguousarray(points),
                                      np.ascontiguousarray(pixels), k.matrix, None,
                                      flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            continue
        candidate = Candidate(exp_so3(rvec.ravel()), tvec.ravel().astype(float), k)
        fit = refine(points, pixels, candidate, model, max_iterations=0)
        if fit.status == 'converged':
            scored.append((fit.cost, candidate))
    scored.sort(key=lambda item: item[0])
    return [c for _, c in scored]


def solve_pose(points_world: np.ndarray, pixels: np.ndarray, *,
               prior: Optional[Union[Candidate, PoseEstimate]] = None,
               model: str = 'free', method: str = 'reprojection',
               sigmas: Optional[np.ndarray] = None, image_size: Optional[tuple] = None,
               principal_point: Optional[tuple] = None,
               intrinsics: Optional[Intrinsics] = None,
               inlier_threshold_px: float = DEFAULT_INLIER_THRESHOLD_PX,
               robust_loss: str = 'huber', loss_scale_px: Optional[float] = None,
               ransac: bool = True, rng=None, ids: Optional[Sequence] = None,
               confidence: float = 0.99, max_samples: int = 1000) -> PoseEstimate:
    """
    Estimate the camera pose (and the model's free internals) from landmarks.

    ``points_world`` (n, 3) and ``pixels`` (n, 2) match row by row. ``model``: 'free'
    (fx, fy, u0, v0 estimated; the paper), 'square' (fx = fy), 'focal' (f; principal point
    ``principal_point`` or the centre of ``image_size``) or 'calibrated' (``intrinsics``
    given). ``method='reprojection'`` minimises the (robust) pixel reprojection error
    (maximum likelihood for Gaussian pixel noise); ``'ratio'`` runs the paper's
    invariant-ratio solver (free model only) and reports the same fields.

    With a ``prior`` the solve starts there (refinement only, Huber scale half the
    threshold unless ``loss_scale_px`` is given; re-fitted without the outliers if any); if
    that fails its checks
    (not converged, fewer than half the landmarks within ``inlier_threshold_px``, inlier
    RMS above half the threshold, implausible internals) it falls back to the cold start
    and says why in ``fallback_reason``. The cold start is LO-RANSAC (``ransac=True``,
    seeded by ``rng``) or a linear solve on all points. The final fit re-weights with
    ``robust_loss`` ('huber', 'cauchy' or 'linear') at ``loss_scale_px`` (default 3x the
    estimated pixel noise) and flags as outliers the landmarks off by more than the
    threshold. Raises the refusals of ``uncal_localizer.core.errors``.
    """
    points, pix, sig = check_arrays(points_world, pixels, sigmas, ids)
    if method not in METHODS:
        raise LocalizationError(f'unknown method {method!r}; use one of {METHODS}')
    if robust_loss not in ROBUST_LOSSES:
        raise LocalizationError(
            f'unknown robust_loss {robust_loss!r}; use one of {ROBUST_LOSSES}')
    if not inlier_threshold_px > 0.0:
        raise LocalizationError('inlier_threshold_px must be positive (pixels)')
    cam_model = make_camera_model(model, principal_point=principal_point,
                                  intrinsics=intrinsics, image_size=image_size)
    if cam_model.name == 'calibrated':
        check_intrinsics(cam_model.fixed, image_size, pix, what='given intrinsics')
    check_layout(points, cam_model)
    n = len(points)
    threshold = float(inlier_threshold_px)
    prior_candidate = None
    if prior is not None:
        prior_candidate = _as_candidate(prior)
        check_in_front(prior_candidate, points)
        prior_candidate = Candidate(np.asarray(prior_candidate.rotation, dtype=float),
                                    np.asarray(prior_candidate.translation, dtype=float),
                                    cam_model.coerce(prior_candidate.intrinsics))

    if method == 'ratio':
        return _solve_ratio(points, pix, prior_candidate, cam_model, sig, image_size,
                            threshold)

    fallback_reason = None
    if prior_candidate is not None:
        warm, reason = _warm_start(points, pix, prior_candidate, cam_model, sig, robust_loss,
                                   loss_scale_px, threshold, image_size)
        if warm is not None:
            return warm
        fallback_reason = reason
    return _cold_start(points, pix, cam_model, sig, robust_loss, loss_scale_px, threshold,
                       image_size, ransac, rng, confidence, max_samples, fallback_reason, n)


def _warm_start(points, pixels, prior: Candidate, model: CameraModel, sigmas, robust_loss,
                loss_scale_px, threshold, image_size):
    n = len(points)
    scale = loss_scale_px if loss_scale_px is not None else 0.5 * threshold
    first = refine(points, pixels, prior, model, sigmas=sigmas, robust_loss=robust_loss,
                   loss_scale_px=scale)
    if first.status != 'converged':
        return None, f'warm start did not converge (status {first.status!r})'
    inliers = _residual_norms(first) < threshold
    result, iterations = first, first.iterations
    needed = max(model.min_landmarks, math.ceil(WARM_MIN_INLIER_SHARE * n))
    if np.count_nonzero(inliers) < needed:
        return None, (f'warm start explains only {int(np.count_nonzero(inliers))} of {n} '
                      f'landmarks within {threshold:g} px')
    if not inliers.all():
        norms = _residual_norms(first)[inliers]
        sigma2 = float(norms @ norms) / max(2 * len(norms) - model.n_parameters, 1)
        result, inliers, more = _final_fit(points, pixels, first.candidate, model, inliers,
                                           sigmas, robust_loss, loss_scale_px, threshold,
                                           sigma2)
        iterations += more
    if result is None or result.status != 'converged':
        return None, 'warm start did not converge on its inliers'
    if np.count_nonzero(inliers) < needed:
        return None, (f'warm start explains only {int(np.count_nonzero(inliers))} of {n} '
                      f'landmarks within {threshold:g} px')
    if result.rms_px > 0.5 * threshold:
        return None, f'warm start inlier RMS {result.rms_px:.2f} px is too large'
    try:
        check_intrinsics(result.candidate.intrinsics, image_size, pixels)
    except LocalizationError as error:
        return None, f'warm start internals implausible ({error})'
    return _estimate(result, inliers, model, 'reprojection', iterations, False), None


def _cold_start(points, pixels, model: CameraModel, sigmas, robust_loss, loss_scale_px,
                threshold, image_size, use_ransac, rng, confidence, max_samples,
                fallback_reason, n):
    starts = []
    inliers = np.ones(n, dtype=bool)
    sigma2 = float('nan')
    alternatives = []
    minimal = model.name == 'free' and n < model.unique_min_landmarks
    if minimal:
        from .solvers.minimal5 import solve_minimal5
        starts = list(solve_minimal5(points, pixels))
        if not starts:
            raise ConvergenceError(
                'no camera with zero skew and all 5 landmarks in front fits these pixels: '
                'check the landmark identities or add landmarks')
    elif use_ransac and n > model.min_landmarks:
        found = run_ransac(points, pixels, model, threshold_px=threshold, confidence=confidence,
                           max_samples=max_samples, rng=rng, image_size=image_size,
                           sigmas=sigmas)
        starts = [found.candidate]
        alternatives = list(found.alternatives)
        inliers = found.inliers
        if found.refined is not None:
            sigma2 = found.refined.sigma2
    else:
        starts = _linear_start(points, pixels, model, image_size)
        if not starts:
            raise ConvergenceError(
                'the linear start found no camera with every landmark in front: check the '
                'landmark identities, or use ransac=True to reject outliers')
        alternatives = starts[1:]
        starts = starts[:1]

    fits = []
    for start in starts + alternatives:
        mask = inliers.copy()
        if not minimal and not mask.all():
            # Re-classify under a fit to all points (Cauchy, redescending): a landmark left
            # out of a fit with few spare equations has an inflated residual, so judging it
            # by the RANSAC inlier fit alone would drop good points at small n.
            everyone = refine(points, pixels, start, model, sigmas=sigmas,
                              robust_loss='cauchy', loss_scale_px=0.5 * threshold)
            if everyone.status == 'converged':
                start = everyone.candidate
                mask = _residual_norms(everyone) < threshold
        result, mask, iterations = _final_fit(points, pixels, start, model, mask, sigmas,
                                              'linear' if minimal else robust_loss,
                                              loss_scale_px, threshold, sigma2)
        if result is None or result.status in ('behind_camera', 'diverged'):
            continue
        try:
            check_intrinsics(result.candidate.intrinsics, image_size, pixels)
        except LocalizationError as error:
            if minimal or start is not starts[0]:
                continue
            raise error
        fits.append((result, mask, iterations))
    if not fits:
        raise ConvergenceError(
            'no start converged to a camera with landmarks in front: check the landmark '
            'identities or add landmarks')
    if minimal:
        order = rank_candidates([f[0].candidate for f in fits], image_size, pixels=pixels)
        fits.sort(key=lambda f: next(i for i, c in enumerate(order) if c is f[0].candidate))
    else:
        primary = fits[0]
        others = sorted(fits[1:], key=lambda f: f[0].rms_px)
        fits = [primary] + others
    estimates = [_estimate(r, m, model, 'reprojection', it, True, fallback_reason)
                 for r, m, it in fits]
    best = estimates[0]
    scale = float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1))))
    # Exact minimal roots can lie a millimetre apart; keep them all (only true duplicates
    # are merged). RANSAC runners-up closer than 0.1 % of the landmark spread are the same.
    gap = (1e-9 if minimal else 1e-3) * scale
    distinct = []
    for other in estimates[1:]:
        if np.linalg.norm(other.camera_position - best.camera_position) > gap and all(
                np.linalg.norm(other.camera_position - d.camera_position) > gap
                for d in distinct):
            distinct.append(other)
    ambiguous = minimal or any(_similar_fit(best.rms_px, d.rms_px) for d in distinct)
    return replace(best, ambiguous=ambiguous, alternatives=tuple(distinct))


def _solve_ratio(points, pixels, prior, model: CameraModel, sigmas, image_size, threshold):
    if model.name != 'free':
        raise LocalizationError(
            "method='ratio' is the paper's invariant solver for the free model only; use "
            "model='free' or method='reprojection'")
    from .solvers.ratio import solve_ratio
    candidates = solve_ratio(points, pixels, initial=prior, image_size=image_size)
    if not candidates:
        raise ConvergenceError(
            'the invariant-ratio solver found no pose (it diverges often, more so with '
            "many landmarks): use method='reprojection'")
    candidates = rank_candidates(candidates, image_size, pixels=pixels)
    estimates = []
    for candidate in candidates:
        result = refine(points, pixels, candidate, model, sigmas=sigmas, max_iterations=0)
        inliers = _residual_norms(result) < threshold
        estimates.append(_estimate(result, inliers, model, 'ratio', 0, prior is None))
    best = estimates[0]
    ambiguous = len(points) < model.unique_min_landmarks or any(
        _similar_fit(best.rms_px, e.rms_px) for e in estimates[1:])
    return replace(best, ambiguous=ambiguous, alternatives=tuple(estimates[1:]))
