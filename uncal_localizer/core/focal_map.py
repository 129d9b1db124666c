"""
Model 'focal' on one frame: the principal point and aspect under a prior, not as facts.

Why: one view of a plane gives a homography, 8 numbers; after the 6 pose unknowns it fixes
two combinations of the internals (Zhang, "A flexible new technique for camera
calibration", PAMI 2000, Sec. 2.3: h1^T w h2 = 0 and h1^T w h1 = h2^T w h2, with
w = K^-T K^-1). Holding the principal point and square pixels as facts turns their error
into the focal length and the pose: on OpenCV's ChArUco photos the principal point is
38 px off the centre and model 'focal' came out 13-15 % long while claiming +-1 %
(test_charuco_photos.py). On a frame with relief the data do fix the principal point, and
holding it wrong is a misfit the covariance does not show either.

What: the pose solve with the principal point held (RANSAC, outlier tests, starts: the
cheap and robust part of ``solve_pose``) is followed by the maximum a posteriori fit of
the frame with all four internals free and the Gaussian ``InternalsPrior`` on principal
point and aspect, the same prior as the tracker's cold start:

    min  sum_i rho(|r_i|) / sigma_i^2 + (k - k0)^T L (k - k0),   k = (fx, fy, u0, v0),

started from the held-point fit, on its inliers (re-classified by the outlier test of
``pose._final_fit``). Its covariance is the inverse posterior information
(J^T W J + L)^-1 at the optimum: the Laplace approximation, exact for a model linear in the
internals near the optimum (Bishop, "Pattern Recognition and Machine Learning", 2006,
Sec. 4.4). A plane then gives what it can: the data fix their two combinations, the prior
the rest, and the covariance of pose and focal length carries the prior's spread.

Why MAP and not a consider covariance (Schmidt; Bierman, "Factorization Methods for
Discrete Sequential Estimation", 1977, Ch. VI: keep the held-point estimate and add
S Sigma_k S^T, S = d(pose, f) / d(u0, v0, a)): both are honest when the prior is, but the
consider estimate keeps the held point's bias and its covariance the prior's full spread
even where the frame measures the principal point; MAP uses what the frame says (with
relief it tends to the free model's maximum likelihood fit, whose covariance the data
make small) and on a plane costs nothing in accuracy against it.

Pixel noise: per-landmark sigmas are used as given. Without them sigma^2 is estimated
from the held-point fit, RSS / (2 n - p) (too large when the held point misfits, so the
prior weighs less: cautious), then from the MAP fit itself, RSS / (2 n - tr H) with H the
hat matrix (the effective residual degrees of freedom of a penalised fit; Hastie,
Tibshirani and Friedman, "The Elements of Statistical Learning", 2009, Sec. 7.6), and the
MAP fit is repeated when that changes sigma^2 by more than RESOLVE_SIGMA_CHANGE.
"""

from dataclasses import replace
import math

import numpy as np

from .cameras import make_camera_model
from .cameras.radial import make_radial_model
from .candidate import Candidate
from .errors import ConvergenceError, TooFewLandmarksError
from .internals_prior import InternalsPrior
from .validation import check_intrinsics

FREE = make_camera_model('free')
PINHOLE_NAMES = FREE.internal_names
# Floor of the estimated pixel noise: keeps the weights finite on noise-free input (the
# optimum is then exact anyway); no detector is better than 0.01 px.
MIN_SIGMA_PX = 0.01
# A smaller change of sigma^2 (sigma within 12 %) moves the prior's weight too little to
# pay for another fit; with few landmarks the estimate itself is that uncertain.
RESOLVE_SIGMA_CHANGE = 0.25


def _prior_terms(prior: InternalsPrior, model, params: np.ndarray):
    """
    Return the prior (mean, information) over ``model``'s parameters, zero for k1, k2.

    No information along the zoom: the mean focal length would be the held fit's, from
    the same pixels, and even a weak prior there would count them twice (a frame that
    cannot fix its focal length says so with an unbounded covariance, and is refused).
    """
    p = model.n_internals
    mean = np.asarray(params, dtype=float).copy()
    information = np.zeros((p, p))
    mean[:4] = prior.mean(PINHOLE_NAMES, params[:4])
    information[:4, :4] = prior.information(PINHOLE_NAMES, params[:4], focal_prior=False)
    return mean, information


def map_internals(points, pixels, estimate, prior: InternalsPrior, sigmas, robust_loss,
                  loss_scale_px, threshold, image_size=None):
    """
    Return ``estimate`` (model 'focal', principal point held) refitted under ``prior``.

    The result keeps the model name 'focal', ``alternatives``, ``ambiguous`` and ``flags``
    of ``estimate`` (those judge the held-point fits); its internals are (fx, fy, u0, v0)
    (``intrinsics_names``), with distortion coefficients when ``estimate`` has them.
    Raises ConvergenceError when the MAP fit fails: the held-point estimate alone would be
    confidently wrong, so it is not returned.
    """
    from .pose import _final_fit, _in_front, _loss_scale
    from .pose_radial import _with_distortion
    distortion = estimate.distortion
    model = FREE if distortion is None else make_radial_model(FREE, distortion.model)
    inliers = np.asarray(estimate.inliers, dtype=bool) & _in_front(estimate.as_candidate(),
                                                                   points)
    n_in = int(np.count_nonzero(inliers))
    if n_in < model.min_landmarks:
        raise TooFewLandmarksError(
            f"model 'focal' with the principal point and aspect under their prior needs "
            f'{model.min_landmarks} inlier landmarks, got {n_in}: add landmarks, or hold '
            'the principal point (hold_principal_point=True) if it is known')
    held_parameters = 7 + (0 if distortion is None else model.n_internals - 4)
    start = Candidate(estimate.rotation, estimate.translation,
                      model.coerce(estimate.intrinsics))
    params = model.pack(start.intrinsics)
    terms = _prior_terms(prior, model, params)
    known = sigmas is not None
    if known:
        variance = None
    else:
        dof = 2 * n_in - held_parameters
        if dof <= 0:
            raise ConvergenceError(
                f"model 'focal' with the principal point under its prior: {n_in} inliers "
                'leave no residual to estimate the pixel noise from; give sigmas')
        variance = max(estimate.rms_px ** 2 * n_in / dof, MIN_SIGMA_PX ** 2)
    result, mask, iterations = None, inliers, 0
    for _ in range(2):
        weights = sigmas if known else np.full(len(points), math.sqrt(variance))
        scale = loss_scale_px if known else _loss_scale(loss_scale_px, variance)
        result, mask, more = _final_fit(points, pixels, start, model, inliers, weights,
                                        robust_loss, scale, threshold,
                                        1.0 if known else variance, prior=terms)
        iterations += more
        if result is None or result.status != 'converged' or known:
            break
        both = np.concatenate((mask, mask))
        rss = float(np.square(result.residuals.T.ravel()[both]).sum())
        hat = float((result.leverage[mask, 0] + result.leverage[mask, 1]).sum()) / variance
        dof = 2.0 * np.count_nonzero(mask) - hat
        if dof <= 0.0:
            break
        updated = max(rss / dof, MIN_SIGMA_PX ** 2)
        if abs(updated / variance - 1.0) <= RESOLVE_SIGMA_CHANGE:
            break
        variance, start, inliers = updated, result.candidate, mask
    if result is None or result.status != 'converged':
        status = 'no fit' if result is None else result.status
        raise ConvergenceError(
            f"model 'focal': the fit with the principal point and aspect under their prior "
            f'ended with status {status!r}; without it the pose would be confidently wrong '
            'on a plane: add landmarks or give the principal point (principal_point, '
            'principal_point_std_px)')
    check_intrinsics(result.candidate.intrinsics, image_size, pixels)
    c = result.candidate
    out = replace(estimate, rotation=c.rotation, translation=c.translation,
                  intrinsics=c.intrinsics, covariance=result.pose_covariance,
                  intrinsics_covariance=result.intrinsics_covariance,
                  inliers=np.asarray(mask, dtype=bool).copy(), rms_px=result.rms_px,
                  iterations=estimate.iterations + iterations, status=result.status,
                  intrinsics_names=model.internal_names)
    if distortion is not None:
        out = _with_distortion(out, model, distortion.statistic, distortion.threshold)
    return out


__all__ = ['map_internals']
