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
from .cameras.radial import DistortionEstimate
from .candidate import Candidate, Intrinsics
from .errors import ConvergenceError, LocalizationError
from .internals_prior import DEFAULT_ASPECT_STD, InternalsPrior
from .ransac import ransac as run_ransac
from .refine import refine, RefineResult, ROBUST_LOSSES
from .rotations import exp_so3, rotation_to_quaternion
from .solvers.plausibility import rank_candidates
from .validation import (check_arrays, check_in_front, check_intrinsics, check_layout,
                         intrinsics_plausible)

MOTIONS = ('free', 'planar')
METHODS = ('reprojection', 'ratio')
DEFAULT_INLIER_THRESHOLD_PX = 6.0
# Huber scale, in units of the estimated pixel noise (per-coordinate RMS): 3 sigma on the
# 2-D error norm leaves ~1 % of Gaussian inliers down-weighted.
AUTO_LOSS_SCALE_SIGMAS = 3.0
MIN_LOSS_SCALE_PX = 0.5
# Without leverages the inlier cut is max(inlier_threshold_px, 4 x the pixel sigma).
ADAPTIVE_CUT_SIGMAS = 4.0
# Share of good landmarks the leave-one-out outlier test rejects: e^-8 = 3e-4, the
# 4-sigma cut on a 2-D Gaussian error of known scale (wider with few spare equations).
OUTLIER_TAIL = math.exp(-8.0)
MAX_LEVERAGE = 0.99
# Largest std of a left-out landmark's predicted pixel, as a share of the focal length (an
# angle in radians), up to which the leave-one-out test may re-admit it (``_classify``).
PREDICTION_LIMIT = 0.1
# The F tail of a scale estimated on very few degrees of freedom is so heavy that a 40 px
# error passes at n = 8; the quantile uses at least this many (measured on bench scenes).
MIN_SCALE_DOF = 8.0
# Warm start is accepted when it converged, keeps at least this share of the landmarks
# (and the model's minimum) and its inlier RMS is below half the inlier threshold.
WARM_MIN_INLIER_SHARE = 0.5
# Another local optimum counts as fitting "about equally" when its inlier RMS is within
# max(1.5 x, + 0.5 px) of the best one.
AMBIGUITY_RATIO = 1.5
AMBIGUITY_MARGIN_PX = 0.5
# An ambiguous fit whose RMS exceeds this share of the inlier threshold is named a misfit
# (``PoseEstimate.ambiguity_reason``): a map 3 cm off per landmark at 3-6 m (8.5 px RMS,
# threshold 4 px) is refused as ambiguous, by landmark subsets that fit alike.
AMBIGUITY_MISFIT_SHARE = 0.5
# With free internals and few landmarks, a noise draw can make a local optimum with the
# principal point hundreds of pixels off the image centre fit better than the one near
# the truth. When the chosen fit's principal point is off the centre by more than
# PLAUSIBILITY_TRIGGER spreads, the optimum reached from the centre is found as well
# (focal model, then released) and the two are compared by chi2 + offset^2 / spread^2,
# the spread being PRINCIPAL_POINT_SPREAD x the image diagonal (200 px at 640 x 480):
# a weak plausibility term that decides between optima, never biasing the fit itself.
PRINCIPAL_POINT_SPREAD = 0.25
PLAUSIBILITY_TRIGGER = 0.25
RELEASED_MAX_ITERATIONS = 200


@dataclass
class PoseEstimate:
    """A solved camera: pose, internals, uncertainty and diagnostics (read-only by convention)."""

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
    distortion: Optional[DistortionEstimate] = None
    flags: Tuple[str, ...] = ()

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

    def ambiguity_reason(self, inlier_threshold_px: float) -> str:
        """
        Return why an ambiguous estimate is refused, with its likely cause.

        A misfit above half the inlier threshold (a map or detections centimetres off)
        lets RANSAC split the landmarks between poses of about equal residual: that cause
        is named, not only the symptom, since a symmetric map is the other one.
        """
        reason = 'several poses fit the landmarks equally well (ambiguous)'
        if math.isfinite(self.rms_px) and self.rms_px > AMBIGUITY_MISFIT_SHARE * \
                inlier_threshold_px:
            reason += (f'; their residual {self.rms_px:.2f} px against inlier_threshold_px '
                       f'{inlier_threshold_px:g}: a misfit this large (map or detections '
                       'off) splits the landmarks between poses')
        return reason


def _as_candidate(prior: Union[Candidate, PoseEstimate]) -> Candidate:
    if isinstance(prior, PoseEstimate):
        return prior.as_candidate()
    if isinstance(prior, Candidate):
        return prior
    raise LocalizationError(
        f'prior must be a Candidate or a PoseEstimate, got {type(prior).__name__}')


def _within(result: RefineResult, threshold: float) -> np.ndarray:
    """Return the mask of landmarks whose reprojection error is below ``threshold`` px."""
    r = result.residuals
    return r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1] < threshold * threshold


def _residual_norms(result: RefineResult) -> np.ndarray:
    r = result.residuals
    return np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])


def _loss_scale(given: Optional[float], sigma2: float) -> float:
    if given is not None:
        return float(given)
    sigma = math.sqrt(sigma2) if math.isfinite(sigma2) and sigma2 > 0.0 else 1.0
    return max(AUTO_LOSS_SCALE_SIGMAS * sigma, MIN_LOSS_SCALE_PX)


def _outlier_quantile(dof: float) -> float:
    """
    Return x with P(T > x) = OUTLIER_TAIL for T = r^T V^-1 r / sigma_hat^2 of a good point.

    With sigma_hat^2 on ``dof`` degrees of freedom (independent of r), T / 2 ~ F(2, dof),
    whose tail is (1 + x / dof)^(-dof / 2); with the scale known (dof = inf), T ~ chi2_2.
    """
    if not math.isfinite(dof):
        return -2.0 * math.log(OUTLIER_TAIL)
    if dof <= 0.0:
        return math.inf
    return dof * (OUTLIER_TAIL ** (-2.0 / dof) - 1.0)


def _classify(result: RefineResult, base: np.ndarray, threshold: float, sigma2: float,
              dof: float, known_scale: bool, keep: int, external: bool = False) -> np.ndarray:
    """
    Return the inlier mask judged by leave-one-out (studentised) residuals.

    Linearised about the fit, a point with robust weight share rho = w / base has residual
    covariance sigma^2 (S + (1 - 2 rho) L), S = 1 / base and L = J_i (J^T W J)^-1 J_i^T:
    S - L for a fully weighted point (its own fit pulls it in), S + L for one left out (its
    prediction error adds). T = r^T (S + (1 - 2 rho) L)^-1 r is the point's share of the
    residual sum it would not have on its own; fitted points are judged against the scale
    estimated without them (externally studentised; ``external``: sigma2 on ``dof`` comes
    from another fit and is used as it is). A point is an outlier when T is beyond
    the OUTLIER_TAIL quantile AND its leave-one-out error exceeds ``threshold`` pixels. The
    ``keep`` most consistent points are always kept.
    """
    residuals = result.residuals
    leverage = result.leverage
    if leverage is None:
        leverage = np.zeros((len(residuals), 3))
    scale = 1.0 / base
    share = np.minimum(result.weights * scale, 1.0)
    a, b, c = leverage.T
    largest = 0.5 * (a + b) + np.sqrt(0.25 * (a - b) ** 2 + c * c)
    # Keep V positive definite: a fitted point's hat block stays below MAX_LEVERAGE.
    limit = -MAX_LEVERAGE * scale / np.maximum(largest, 1e-300)
    factor = np.maximum(1.0 - 2.0 * share, limit)
    vuu, vvv, vuv = scale + factor * a, scale + factor * b, factor * c
    ru, rv = residuals[:, 0], residuals[:, 1]
    stat = (vvv * ru * ru - 2.0 * vuv * ru * rv + vuu * rv * rv) / (vuu * vvv - vuv * vuv)
    if known_scale:
        excess = stat / (_outlier_quantile(math.inf) * sigma2)
    elif math.isfinite(sigma2) and sigma2 > 0.0 and dof > 0:
        fitted = (share > 0.5) & (not external)
        left_out = np.maximum(dof * sigma2 - stat, 1e-12 * dof * sigma2) / max(dof - 2, 1)
        own = np.where(fitted, left_out, sigma2)
        q = np.where(fitted, _outlier_quantile(max(dof - 2.0, MIN_SCALE_DOF)),
                     _outlier_quantile(max(dof, MIN_SCALE_DOF)))
        excess = stat / (q * own)
    else:
        excess = stat / (threshold * threshold * base)
    # Linearised about the fit, a left-out point's prediction variance is sigma^2 L; where
    # that std exceeds PREDICTION_LIMIT of the focal length (a landmark near the camera's
    # principal plane: 450-3,600 px on the bench's mis-identified landmarks 3,000-11,000 px
    # off) the linearisation says nothing, and a point off by more than the threshold is
    # not re-admitted.
    k = result.candidate.intrinsics
    limit = (PREDICTION_LIMIT * min(abs(k.fx), abs(k.fy))) ** 2
    if math.isfinite(sigma2) and sigma2 > 0.0:
        variance = sigma2
    else:  # no scale estimated: the given sigmas' (L in px^2 then), else the threshold's
        variance = 1.0 if known_scale else threshold * threshold
    untestable = (share <= 0.5) & (variance * largest > limit) & (
        ru * ru + rv * rv > threshold * threshold)
    excess = np.where(untestable, np.inf, excess)
    inliers = ~(((stat * scale > threshold * threshold) | untestable) & (excess > 1.0))
    if np.count_nonzero(inliers) < keep:
        inliers = np.zeros(len(stat), dtype=bool)
        inliers[np.argsort(excess)[:keep]] = True
    return inliers


def _in_front(candidate: Candidate, points: np.ndarray) -> np.ndarray:
    """Return the mask of landmarks with positive depth for the candidate camera."""
    return points @ candidate.rotation[2] + candidate.translation[2] > 0.0


def _final_fit(points, pixels, start: Candidate, model: CameraModel, inliers, sigmas,
               robust_loss, loss_scale_px, threshold, sigma2, passes: int = 4, prior=None):
    """
    Refine on the inliers, re-classify (leave-one-out residuals), repeat until settled.

    ``prior``: refine's Gaussian prior on the internals (with known ``sigmas``).
    """
    result = None
    fitted = inliers
    iterations = 0
    base = np.ones(len(points)) if sigmas is None else 1.0 / np.square(sigmas)
    keep = min(len(points), model.unique_min_landmarks)
    for _ in range(passes):
        if np.count_nonzero(inliers) < model.min_landmarks:
            break
        result = refine(points, pixels, start, model, sigmas=sigmas, robust_loss=robust_loss,
                        loss_scale_px=_loss_scale(loss_scale_px, sigma2),
                        mask=None if inliers.all() else inliers, leverage=True,
                        prior=prior)
        iterations += result.iterations
        fitted = inliers
        if result.status in ('behind_camera', 'diverged'):
            break
        start = result.candidate
        sigma2 = result.sigma2
        dof = 2 * np.count_nonzero(inliers) - model.n_parameters
        new_inliers = _classify(result, base, threshold, sigma2, dof, sigmas is not None,
                                keep) & _in_front(result.candidate, points)
        if np.array_equal(new_inliers, inliers):
            break
        inliers = new_inliers
    return result, fitted, iterations


def _left_consensus(result: Optional[RefineResult], fitted: np.ndarray,
                    consensus: np.ndarray) -> bool:
    """Return whether a final fit lost landmarks of the RANSAC consensus it started from."""
    if result is None or result.status in ('behind_camera', 'diverged'):
        return True
    return bool(np.count_nonzero(fitted & consensus) < np.count_nonzero(consensus))


def _kept_consensus(points, pixels, start: Candidate, model: CameraModel, consensus, sigmas,
                    robust_loss, loss_scale_px, threshold, sigma2, fit: tuple) -> tuple:
    """
    Return the better of ``fit`` and the final fit from the RANSAC consensus itself.

    The re-classification under a Cauchy fit to every landmark can slide, with free
    internals, into the optimum where a mis-identified landmark is explained and true ones
    are not (25 % wrong ids, 17 landmarks: RANSAC's 14 true inliers became 11 with a wrong
    one, the principal point 450 px off, the pose 2.7 m off with a 5 cm std). The fit that
    explains more landmarks wins; on a tie, the lower RMS.
    """
    plain = _final_fit(points, pixels, start, model, consensus.copy(), sigmas, robust_loss,
                       loss_scale_px, threshold, sigma2)
    result, mask, _ = plain
    if result is None or result.status in ('behind_camera', 'diverged'):
        return fit
    if fit[0] is None or fit[0].status in ('behind_camera', 'diverged'):
        return plain
    count, other = int(np.count_nonzero(mask)), int(np.count_nonzero(fit[1]))
    if count > other or (count == other and result.rms_px < fit[0].rms_px):
        return plain[0], plain[1], plain[2] + fit[2]
    return fit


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
        try:
            ok, rvec, tvec = cv2.solvePnP(np.ascontiguousarray(points),
                                          np.ascontiguousarray(pixels), k.matrix, None,
                                          flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:  # OpenCV asserts on degenerate input (coincident landmarks)
            continue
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
               confidence: float = 0.99, max_samples: int = 1000,
               motion: str = 'free', camera_in_base=None,
               distortion: str = 'none', principal_point_std_px: Optional[float] = None,
               aspect: float = 1.0, aspect_std: float = DEFAULT_ASPECT_STD,
               hold_principal_point: bool = False) -> PoseEstimate:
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
    threshold. With free or square internals and ``image_size``, a cold fit whose principal
    point lies far off the image centre is compared with the optimum reached from the
    centre, and the more plausible one is chosen (see PRINCIPAL_POINT_SPREAD; the other
    stays among ``alternatives``). Raises the refusals of ``uncal_localizer.core.errors``.

    ``motion='planar'`` constrains the camera to a ground robot (x, y, yaw on the world
    plane z = 0) through ``camera_in_base``, the 4x4 pose of the camera optical frame in
    base_link (see ``planar.solve_planar``); 4 landmarks suffice, a single wall too.

    ``distortion``: 'none' (pinhole; a fit whose residuals show a radial pattern gets the
    flag 'unmodelled_radial_distortion' in ``flags``), 'radial1' / 'radial2' (plumb_bob
    k1, or k1 and k2, estimated with the model's internals; at least 7 landmarks, not
    coplanar for 'free' / 'square') or 'auto' (distortion only where a nested test on the
    residuals says it pays); the coefficients and their covariance are in
    ``estimate.distortion`` and in ``estimate.intrinsics`` (a RadialIntrinsics; 'auto'
    may solve in the division model and publish its nearest plumb_bob k1, k2:
    ``distortion.solved_in``). See ``pose_radial``.

    Model 'focal' (motion 'free') does not hold its principal point and square pixels as
    facts: they are the mean of an ``InternalsPrior`` (``principal_point`` or the image
    centre +- ``principal_point_std_px``, default 5 % of the image diagonal; ``aspect`` +-
    ``aspect_std``), and the fit with the principal point held is followed by the MAP fit
    of all four internals under that prior (``focal_map``), so one view of a plane gives
    a pose whose covariance holds what the view cannot fix. ``estimate.intrinsics_names``
    is then (fx, fy, u0, v0). ``hold_principal_point=True`` skips that step (the fit with
    the principal point and square pixels as given facts).
    """
    points, pix, sig = check_arrays(points_world, pixels, sigmas, ids)
    internals_prior = None
    if model == 'focal' and motion == 'free' and not hold_principal_point:
        centre = principal_point
        if centre is None and intrinsics is not None:
            centre = (intrinsics.u0, intrinsics.v0)
        internals_prior = InternalsPrior.from_settings(image_size, centre,
                                                       principal_point_std_px, aspect,
                                                       aspect_std)
    estimate = _solve_held(points, pix, sig, prior=prior, model=model, method=method,
                           image_size=image_size, principal_point=principal_point,
                           intrinsics=intrinsics, inlier_threshold_px=inlier_threshold_px,
                           robust_loss=robust_loss, loss_scale_px=loss_scale_px,
                           ransac=ransac, rng=rng, confidence=confidence,
                           max_samples=max_samples, motion=motion,
                           camera_in_base=camera_in_base, distortion=distortion)
    if internals_prior is None or method != 'reprojection':
        return estimate
    from .focal_map import map_internals
    return map_internals(points, pix, estimate, internals_prior, sig, robust_loss,
                         loss_scale_px, float(inlier_threshold_px), image_size)


def _solve_held(points, pix, sig, *, prior, model, method, image_size, principal_point,
                intrinsics, inlier_threshold_px, robust_loss, loss_scale_px, ransac, rng,
                confidence, max_samples, motion, camera_in_base, distortion) -> PoseEstimate:
    """Return solve_pose's estimate with the model's held internals as given (checked arrays)."""
    if distortion != 'none':
        return _solve_distortion(points, pix, sig, distortion, prior=prior, model=model,
                                 method=method, image_size=image_size,
                                 principal_point=principal_point, intrinsics=intrinsics,
                                 inlier_threshold_px=inlier_threshold_px,
                                 robust_loss=robust_loss, loss_scale_px=loss_scale_px,
                                 ransac=ransac, rng=rng, confidence=confidence,
                                 max_samples=max_samples, motion=motion)
    estimate = _pinhole_pose(points, pix, sig, prior=prior, model=model, method=method,
                             image_size=image_size, principal_point=principal_point,
                             intrinsics=intrinsics, inlier_threshold_px=inlier_threshold_px,
                             robust_loss=robust_loss, loss_scale_px=loss_scale_px,
                             ransac=ransac, rng=rng, confidence=confidence,
                             max_samples=max_samples, motion=motion,
                             camera_in_base=camera_in_base)
    if motion == 'free' and method == 'reprojection':
        from .pose_radial import flag_pinhole
        estimate = flag_pinhole(points, pix, estimate, make_camera_model(
            model, principal_point=principal_point, intrinsics=intrinsics,
            image_size=image_size), sig, image_size, inlier_threshold_px)
    return estimate


def _pinhole_pose(points, pix, sig, *, prior, model, method, image_size, principal_point,
                  intrinsics, inlier_threshold_px, robust_loss, loss_scale_px, ransac, rng,
                  confidence, max_samples, motion, camera_in_base) -> PoseEstimate:
    """Return solve_pose's pinhole estimate (checked arrays), before the flag test."""
    if motion not in MOTIONS:
        raise LocalizationError(f'unknown motion {motion!r}; use one of {MOTIONS}')
    if motion == 'planar':
        return _solve_planar(points, pix, prior, model, camera_in_base, image_size,
                             principal_point, intrinsics, rng, inlier_threshold_px)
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
        if method == 'ratio':
            check_in_front(prior_candidate, points)
        intrinsics_prior = prior_candidate.intrinsics
        if cam_model.name != 'free':  # the free model represents any internals as they are
            intrinsics_prior = cam_model.coerce(intrinsics_prior)
        prior_candidate = Candidate(np.asarray(prior_candidate.rotation, dtype=float),
                                    np.asarray(prior_candidate.translation, dtype=float),
                                    intrinsics_prior)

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


def _solve_distortion(points, pixels, sigmas, distortion: str, *, prior, model: str,
                      method: str, image_size, principal_point, intrinsics, rng,
                      **options) -> PoseEstimate:
    """Solve with distortion 'radial1', 'radial2' or 'auto' (see ``pose_radial``)."""
    from . import pose_radial
    from .cameras.radial import make_radial_model
    if distortion not in pose_radial.DISTORTION_CHOICES:
        raise LocalizationError(f'unknown distortion {distortion!r}; use one of '
                                f'{pose_radial.DISTORTION_CHOICES}')
    if method != 'reprojection' or options['motion'] != 'free':
        raise LocalizationError(
            f"distortion {distortion!r} needs method='reprojection' and motion='free'; "
            "undistort the pixels first or use distortion='none'")
    cam_model = make_camera_model(model, principal_point=principal_point,
                                  intrinsics=intrinsics, image_size=image_size)
    if rng is None or isinstance(rng, (int, np.integer)):
        rng = _SeededRng(rng)
    settings = {'image_size': image_size, 'principal_point': principal_point,
                'intrinsics': intrinsics, 'rng': rng, 'model': model,
                'inlier_threshold_px': options['inlier_threshold_px'],
                'robust_loss': options['robust_loss'],
                'loss_scale_px': options['loss_scale_px'], 'ransac': options['ransac'],
                'confidence': options['confidence'], 'max_samples': options['max_samples']}
    threshold = float(options['inlier_threshold_px'])
    prior_candidate = None if prior is None else _as_candidate(prior)
    if distortion == 'auto' and prior_candidate is not None:
        prior_candidate = pose_radial.solving_prior(prior, prior_candidate)
    if distortion == 'auto':
        def pinhole_solve(start=_PRIOR) -> PoseEstimate:
            """Return the pinhole solve from ``start``: default the prior's pinhole internals."""
            if start is _PRIOR:
                start = None if prior_candidate is None else Candidate(
                    prior_candidate.rotation, prior_candidate.translation,
                    Intrinsics(prior_candidate.intrinsics.fx, prior_candidate.intrinsics.fy,
                               prior_candidate.intrinsics.u0, prior_candidate.intrinsics.v0))
            return _solve_pinhole(points, pixels, sigmas, start, settings)

        return pose_radial.solve_auto(points, pixels, pinhole_solve, cam_model, sigmas,
                                      prior_candidate,
                                      image_size, threshold, options['robust_loss'],
                                      options['loss_scale_px'], rng)
    radial_model = make_radial_model(cam_model, distortion)
    pose_radial.check_distortion(points, cam_model, distortion)

    def pinhole_fit() -> Optional[PoseEstimate]:
        try:
            return _solve_pinhole(points, pixels, sigmas, None, settings)
        except LocalizationError:
            return None

    return pose_radial.fit_distorted(points, pixels, radial_model, sigmas, prior_candidate,
                                     image_size, threshold, options['robust_loss'],
                                     options['loss_scale_px'], rng, pinhole_fit=pinhole_fit)


# pinhole_solve's default start: the prior's pinhole internals, built only when used.
_PRIOR = object()


class _SeededRng:
    """
    The Generator ``np.random.default_rng(seed)``, made on first use, shared like one.

    Seeding costs ~30 us, a tenth of a warm distorted solve, which draws nothing; every
    draw goes to the one Generator, so the stream is default_rng(seed)'s whoever draws.
    """

    __slots__ = ('_seed', '_made')

    def __init__(self, seed) -> None:
        """Keep the seed (an int or None)."""
        self._seed = seed
        self._made = None

    @property
    def generator(self) -> np.random.Generator:
        """Return the Generator, making it now if it is not made yet."""
        if self._made is None:
            self._made = np.random.default_rng(self._seed)
        return self._made

    def __getattr__(self, name: str):
        """Forward every Generator method (choice, random, ...) to the Generator."""
        return getattr(self.generator, name)


def _generator(rng):
    """Return ``rng`` as np.random.default_rng accepts it (a _SeededRng's Generator)."""
    return rng.generator if isinstance(rng, _SeededRng) else rng


def _solve_pinhole(points, pixels, sigmas, prior, settings) -> PoseEstimate:
    """Return solve_pose's pinhole estimate without the radial-pattern flag test."""
    return _pinhole_pose(points, pixels, sigmas, prior=prior, motion='free',
                         method='reprojection', camera_in_base=None, **settings)


def _warm_start(points, pixels, prior: Candidate, model: CameraModel, sigmas, robust_loss,
                loss_scale_px, threshold, image_size):
    n = len(points)
    scale = loss_scale_px if loss_scale_px is not None else 0.5 * threshold
    front = _in_front(prior, points)
    in_front = int(np.count_nonzero(front))
    if in_front == 0:
        check_in_front(prior, points)  # every landmark behind: a convention error; refuse
    if in_front < model.min_landmarks:
        return None, f'the prior puts {n - in_front} of {n} landmarks behind the camera'
    # Landmarks behind the prior (e.g. mis-identified ones) cannot be inliers: leave them out.
    mask = None if in_front == n else front
    needed = max(model.min_landmarks, math.ceil(WARM_MIN_INLIER_SHARE * n))
    first = refine(points, pixels, prior, model, sigmas=sigmas, robust_loss=robust_loss,
                   loss_scale_px=scale, mask=mask)
    inliers = _within(first, threshold) & _in_front(first.candidate, points)
    redescending = first.status != 'converged' or not inliers.all()
    if redescending:
        # A convex loss lets gross outliers drag the fit away (with free internals into
        # another optimum: 5 wrong ids of 30 took a prior 2 cm off to a pose 1.1 m off that
        # explains 23 with one wrong); a redescending one (Cauchy) drops their pull. The
        # fit explaining more landmarks wins, on a tie the Cauchy one.
        other = refine(points, pixels, prior, model, sigmas=sigmas, robust_loss='cauchy',
                       loss_scale_px=scale, mask=mask)
        found = _within(other, threshold) & _in_front(other.candidate, points)
        if other.status == 'converged' and (first.status != 'converged' or np.count_nonzero(
                found) >= np.count_nonzero(inliers)):
            first, inliers = other, found
    if first.status != 'converged':
        return None, f'warm start did not converge (status {first.status!r})'
    result, iterations = first, first.iterations
    if np.count_nonzero(inliers) < needed:
        return None, (f'warm start explains only {int(np.count_nonzero(inliers))} of {n} '
                      f'landmarks within {threshold:g} px')
    if redescending or not inliers.all():  # the Cauchy fit is not the final estimate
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
    ransac_dof = 0
    alternatives = []
    base = np.ones(n) if sigmas is None else 1.0 / np.square(sigmas)
    keep = min(n, model.unique_min_landmarks)
    minimal = model.name == 'free' and n < model.unique_min_landmarks
    if minimal:
        from .solvers.minimal5 import solve_minimal5
        starts = list(solve_minimal5(points, pixels))
        if not starts:
            raise ConvergenceError(
                'no camera with zero skew and all 5 landmarks in front fits these pixels: '
                'check the landmark identities or add landmarks')
    elif use_ransac and n > model.min_landmarks:
        try:
            found = run_ransac(points, pixels, model, threshold_px=threshold,
                               confidence=confidence, max_samples=max_samples,
                               rng=_generator(rng),
                               image_size=image_size, sigmas=sigmas)
        except ConvergenceError:
            # With few landmarks and noise near the threshold no sample's own fit predicts
            # the others within it (a 6-point DLT at n = 8 has 2 spare equations); a fit
            # to all points, judged by leave-one-out residuals, still can.
            found = None
        if found is not None:
            starts = [found.candidate]
            alternatives = list(found.alternatives)
            inliers = found.inliers
            if found.refined is not None:
                sigma2 = found.refined.sigma2
                ransac_dof = 2 * np.count_nonzero(inliers) - model.n_parameters
    if not starts and not minimal:
        starts = _linear_start(points, pixels, model, image_size)
        if not starts:
            raise ConvergenceError(
                'the linear start found no camera with every landmark in front: check the '
                'landmark identities, or use ransac=True to reject outliers')
        alternatives = starts[1:]
        starts = starts[:1]

    fits = []
    primary_error = None
    implausible = None
    for start in starts + alternatives:
        primary = start is starts[0]
        mask = inliers.copy()
        consensus = start
        if not minimal and not mask.all():
            # Re-classify under a fit to all points (Cauchy, redescending): a landmark left
            # out of a fit with few spare equations has an inflated residual, so judging it
            # by the RANSAC inlier fit alone would drop good points at small n.
            front = _in_front(start, points)
            everyone = refine(points, pixels, start, model, sigmas=sigmas,
                              robust_loss='cauchy', loss_scale_px=0.5 * threshold,
                              leverage=True, mask=None if front.all() else front)
            if everyone.status == 'converged' and intrinsics_plausible(
                    everyone.candidate.intrinsics, image_size, pixels):
                start = everyone.candidate
                mask = _classify(everyone, base, threshold, sigma2, ransac_dof,
                                 sigmas is not None, keep, external=True)
                mask &= _in_front(start, points)
        result, mask, iterations = _final_fit(points, pixels, start, model, mask, sigmas,
                                              'linear' if minimal else robust_loss,
                                              loss_scale_px, threshold, sigma2)
        if start is not consensus and _left_consensus(result, mask, inliers):
            result, mask, iterations = _kept_consensus(
                points, pixels, consensus, model, inliers, sigmas, robust_loss,
                loss_scale_px, threshold, sigma2, (result, mask, iterations))
        if result is None or result.status in ('behind_camera', 'diverged'):
            continue
        try:
            check_intrinsics(result.candidate.intrinsics, image_size, pixels)
        except LocalizationError as error:
            # A runner-up may still be right; refuse with this reason only if none is.
            if primary and not minimal:
                primary_error = primary_error or error
                implausible = (result, mask, iterations)
            continue
        fits.append((result, mask, iterations))
    if not fits and implausible is not None:
        # The optimum found has implausible internals; the one reached from the image
        # centre may not.
        centred = _centred_optimum(points, pixels, implausible, model, sigmas, robust_loss,
                                   loss_scale_px, image_size, required=False)
        if centred is not None:
            fits.append(centred)
    if not fits and primary_error is not None:
        raise primary_error
    if not fits:
        raise ConvergenceError(
            'no start converged to a camera with landmarks in front: check the landmark '
            'identities or add landmarks')
    if minimal:
        order = rank_candidates([f[0].candidate for f in fits], image_size, pixels=pixels)
        fits.sort(key=lambda f: next(i for i, c in enumerate(order) if c is f[0].candidate))
    else:
        primary = fits[0]
        centred = _centred_optimum(points, pixels, primary, model, sigmas, robust_loss,
                                   loss_scale_px, image_size)
        others = sorted(fits[1:], key=lambda f: f[0].rms_px)
        if centred is not None:
            primary, others = centred, [primary] + others
        fits = [primary] + others
    estimates = [_estimate(r, m, model, 'reprojection', it, True, fallback_reason)
                 for r, m, it in fits]
    best = estimates[0]
    centred = points - np.add.reduce(points, axis=0) / n  # points.mean(axis=0)
    scale = math.sqrt(float(np.add.reduce(np.add.reduce(centred * centred, axis=1))) / n)
    # Exact minimal roots can lie a millimetre apart; keep them all (only true duplicates
    # are merged). RANSAC runners-up closer than 0.1 % of the landmark spread are the same.
    gap = (1e-9 if minimal else 1e-3) * scale
    distinct = []
    for other in estimates[1:]:
        if np.linalg.norm(other.camera_position - best.camera_position) > gap and all(
                np.linalg.norm(other.camera_position - d.camera_position) > gap
                for d in distinct):
            distinct.append(other)
    # Every real root of the minimal case fits exactly: ambiguous whenever there are two.
    ambiguous = bool(distinct) if minimal else any(
        _similar_fit(best.rms_px, d.rms_px) for d in distinct)
    return replace(best, ambiguous=ambiguous, alternatives=tuple(distinct))


def _centred_optimum(points, pixels, fit, model: CameraModel, sigmas, robust_loss,
                     loss_scale_px, image_size, required: bool = True):
    """
    Return the fit reached from the image centre when it is the more plausible one, or None.

    ``fit`` is (RefineResult, inlier mask, iterations) of the chosen optimum; see
    PRINCIPAL_POINT_SPREAD. The start is the chosen pose with its principal point moved to
    the centre, fitted with the principal point held, then released. Both optima are
    fitted to the same inliers with the same loss, so the costs compare; chi2 uses the
    chosen fit's residual variance. ``required=False``: the chosen fit was refused (implausible
    internals), so any plausible optimum from the centre replaces it.
    """
    result, inliers, iterations = fit
    if model.name not in ('free', 'square') or image_size is None:
        return None
    width, height = float(image_size[0]), float(image_size[1])
    spread = PRINCIPAL_POINT_SPREAD * math.hypot(width, height)
    centre = np.array([0.5 * width, 0.5 * height])

    def offset2(k: Intrinsics) -> float:
        return float((k.u0 - centre[0]) ** 2 + (k.v0 - centre[1]) ** 2)

    k = result.candidate.intrinsics
    dof = 2 * int(np.count_nonzero(inliers)) - model.n_parameters
    if dof <= 0 or offset2(k) <= (PLAUSIBILITY_TRIGGER * spread) ** 2:
        return None
    focal = make_camera_model('focal', principal_point=tuple(centre))
    mask = None if inliers.all() else inliers
    scale = _loss_scale(loss_scale_px, result.sigma2)
    variance = result.cost / dof
    if not variance > 0.0:
        return None

    def score(r: RefineResult) -> float:
        return r.cost / variance + offset2(r.candidate.intrinsics) / spread ** 2

    start = Candidate(result.candidate.rotation, result.candidate.translation,
                      focal.coerce(k))
    held = refine(points, pixels, start, focal, sigmas=sigmas, robust_loss=robust_loss,
                  loss_scale_px=scale, mask=mask)
    if held.status != 'converged':
        return None
    # Released, the principal point slides along a flat valley: allow the LM its time; an
    # optimum still creeping when the budget ends is compared as it stands.
    other = refine(points, pixels, held.candidate, model, sigmas=sigmas,
                   robust_loss=robust_loss, loss_scale_px=scale, mask=mask,
                   max_iterations=RELEASED_MAX_ITERATIONS)
    if other.status not in ('converged', 'max_iterations') or not intrinsics_plausible(
            other.candidate.intrinsics, image_size, pixels) or not (
            _in_front(other.candidate, points)[inliers]).all():
        return None
    if required and score(other) >= score(result):
        return None
    return other, inliers, iterations + held.iterations + other.iterations


def _solve_planar(points, pixels, prior, model: str, camera_in_base, image_size,
                  principal_point, intrinsics, rng, threshold) -> PoseEstimate:
    """Solve with planar motion and express the result as a 6-DOF PoseEstimate."""
    from .planar import planar_from_candidate, solve_planar
    if camera_in_base is None:
        raise LocalizationError("motion='planar' needs camera_in_base, the 4x4 pose of the "
                                'camera optical frame in base_link')
    planar_prior = None
    if prior is not None:
        candidate = _as_candidate(prior)
        planar_prior = (*planar_from_candidate(candidate, camera_in_base),
                        candidate.intrinsics)
    est = solve_planar(points, pixels, camera_in_base, prior=planar_prior, model=model,
                       image_size=image_size, principal_point=principal_point,
                       intrinsics=intrinsics, rng=rng, inlier_threshold_px=threshold)
    cam = est.candidate
    # Camera centre c = (x, y, 0) + Rz(yaw) p_bc and the rotation about world Z is the yaw;
    # height, roll and pitch are fixed by the mount, so their variance is zero.
    offset = np.asarray(cam.camera_position, dtype=float) - np.array([est.x, est.y, 0.0])
    jacobian = np.zeros((6, 3))
    jacobian[0, 0] = jacobian[1, 1] = jacobian[5, 2] = 1.0
    jacobian[0, 2], jacobian[1, 2] = -offset[1], offset[0]
    covariance = jacobian @ est.covariance @ jacobian.T
    names = make_camera_model(model, principal_point=principal_point, intrinsics=intrinsics,
                              image_size=image_size).internal_names
    return PoseEstimate(cam.rotation, cam.translation, cam.intrinsics, covariance,
                        est.intrinsics_covariance, est.inliers.copy(), est.rms_px,
                        est.iterations, False, (), est.model, 'planar', est.cold_start,
                        None, est.status, names)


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
