"""
Pose with radial lens distortion: ``solve_pose(..., distortion=...)`` beyond 'none'.

* ``'radial1'`` / ``'radial2'``: the pose, the model's internals and plumb_bob k1 (k2),
  from a warm start (the prior, its coefficients or zeros) or cold: a 1-D radial camera
  (``solvers.radial1d``, distortion-invariant, in a small RANSAC) with the linear upgrade,
  and the pinhole solve with k = 0, each refined in plumb_bob with the outlier tests of
  ``pose``; the lower cost wins.
* ``'auto'``, cold: the radial1 fit first (its 1-D radial start is distortion-invariant,
  where the pinhole RANSAC finds no consensus on distorted pixels), then the pinhole fit
  reached from it with k1 dropped; k1 is kept when a nested F test on the same landmarks
  (likelihood ratio; chi2 with known sigmas) says it explains more than noise would
  (with few landmarks K1_MID_ALPHA, with the fewest one-sided for a barrel k1;
  else K1_MANY_ALPHA); the one-parameter lens kept is the division model refined from
  the radial1 fit unless plumb_bob k1 fits clearly better (PLUMB_BOB_MARGIN), published
  as its nearest plumb_bob [k1, k2] (``publish``); k2 likewise after it
  (K2_SELECTION_ALPHA with many, against plumb_bob k1); when k1 does not pay, the
  pinhole cold start of ``distortion='none'`` is returned, so undistorted data keep its
  fit. Warm, from a pinhole prior: the pinhole fit, and a score (Lagrange multiplier)
  test of k1 at it decides whether the distorted fits are tried at all.
* Every pinhole fit is checked by the same score test: a radial pattern in its residuals
  the pinhole cannot absorb sets the flag RADIAL_FLAG in ``PoseEstimate.flags``.
"""

from functools import lru_cache
import math
from typing import Optional

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv
from scipy.special import chdtri as _chdtri, fdtri as _fdtri

from .cameras import CameraModel, fisheye
from .cameras.fisheye import (FISHEYE_DISTORTIONS, FisheyeCameraModel, FisheyeIntrinsics,
                              make_fisheye_model)
from .cameras.radial import (conversion_radii, distortion_coefficients, DistortionEstimate,
                             DISTORTIONS, division_to_plumb_bob, division_valid,
                             DivisionCameraModel, DivisionIntrinsics, make_radial_model,
                             MIN_RADIAL_LANDMARKS, project, RadialCameraModel, RadialIntrinsics)
from .candidate import Candidate, Intrinsics
from .errors import (ConvergenceError, DegenerateConfigurationError, LocalizationError,
                     TooFewLandmarksError)
from .refine import refine
from .solvers import radial1d
from .validation import intrinsics_plausible, layout_rank

# 'fisheye1' / 'fisheye2': the equidistant lens of ``fisheye`` (published as CameraInfo's
# equidistant), for lenses far off axis that plumb_bob cannot follow.
DISTORTION_CHOICES = ('none', 'radial1', 'radial2', 'auto') + FISHEYE_DISTORTIONS
RADIAL_FLAG = 'unmodelled_radial_distortion'
# Tail probability of the score test (the flag) and of the F test that frees k2.
SELECTION_ALPHA = 1e-2
# Tail probability of the F test that frees k1 in 'auto' while the radial1 fit has at most
# K1_LAX_DOF spare equations (n <= 12 with free internals; K1_MANY_ALPHA beyond). Not the
# flag's 1 %: auto trades pose error, and a distortion left out costs far more than a
# needless k1 (n = 8: 2-4 x the ML floor's error against 1.1-1.4 x in the views it hits),
# while with few landmarks the 1 % test has little power (n = 8: 5 spare equations,
# F > 16.3). Chosen on seeds apart from the benchmark's (140 views a cell): at n = 8
# undistorted data 1.05 x the pinhole fit's median error, distorted 0.96-1.10 x the floor
# (1 %: 1.17-1.49 x); n = 12: 1.02 x and 0.98-1.14 x (5 %: 1.00-1.12 x, 1.12 on Brown
# k1 = -0.15 where 10 % gives 1.05). On undistorted views its rate is about twice the
# nominal at n = 8 (the F tail is heavier with 5 spare equations). From n = 20 the 1 % test
# has the power (10 % there cost 1.06 x on undistorted data for nothing); it is run at
# K1_MANY_ALPHA there.
K1_SELECTION_ALPHA = 0.1
# The level between K1_SIDED_DOF and K1_LAX_DOF spare equations (n = 9-12 with free
# internals). Measured at n = 12 on 200 scenes a cell, seeds 17 / 29 / 41, x the ML floor
# (undistorted: x the pinhole fit), 10 % -> 20 %: distorted cells' mean 1.043 -> 1.017, above
# 1.10 in 3 of 15 cells -> 1 (division k = -0.1 1.12 / 0.99 / 1.08 -> 1.04 / 0.99 / 1.08,
# Brown k1 = -0.15 1.12 / 1.13 / 1.08 -> 1.06 / 1.14 / 1.02, +0.15 1.09 / 1.05 / 1.02 ->
# 1.07 / 1.00 / 0.96); undistorted 1.01 / 1.03 / 1.09 -> 1.00 / 1.06 / 1.08 (30 %: seed 17
# 1.02, its distorted cells 1.02-1.04).
K1_MID_ALPHA = 0.2
K1_LAX_DOF = 13
# Level of the nested test that frees k1 beyond K1_LAX_DOF spare equations. The flag's 1 %
# (F > 7.6 at n = 20) left a pincushion lens Brown k1 = +0.15 to the pinhole fit on views
# where the pinhole absorbs most of it into its internals and pose: 1.13 / 1.17 / 1.11 x
# the ML floor's median error (n = 20, sigma 1; bench.distortion's seed 17, 100 scenes /
# seeds 29 and 41, 200 scenes). At 2.5 % (F > 5.59): 1.08 / 1.06 / 1.08; Brown k1 = -0.15
# 1.02 / 1.05 / 1.07 -> 1.02 / 1.02 / 1.01; undistorted data 1.00 / 1.00 / 1.00 -> 1.00 /
# 1.02 / 1.00 x the pinhole fit's. Chosen by the pose error both sides cost, not by
# significance; from the same views, offline: 5 % (F > 4.2) costs undistorted data
# 1.06 / 1.05 (seeds 17 / 29), and the test focused on the camera centre (free k1 when the
# squared shift of the centre between the two fits exceeds twice the extra variance k1
# costs, both from the fits' covariances; for one coefficient and to first order the Wald
# test at 2, about 17 %) 1.03 / 1.12. With more landmarks a clear k1 takes the Wald
# shortcut and the level barely matters.
K1_MANY_ALPHA = 0.025
# Up to K1_SIDED_DOF spare equations (n = 8 with free internals) the F statistic's tail on
# undistorted views is heavier than F(1, 5) (k1 freed on 20 % at the nominal 10 %) and no
# level serves both sides, so the test is barrel-sided there: a barrel k1 (k1 < 0, the lens
# of a wide or cheap robot camera) one-sided at K1_SELECTION_ALPHA (F > 2.18 at n = 8), a
# pincushion one at SELECTION_ALPHA (F > 16.3): the prior belief that a lens which
# distorts is barrel, where one view cannot tell a distortion from noise. Measured at n = 8
# on 100 (bench.distortion's seed) / 200 (seed 29) scenes a cell, two-sided 10 % -> this:
# undistorted 1.22 / 1.12 -> 1.10 / 1.15 x the pinhole fit's median error; barrel cells
# (division -0.1, -0.2, Brown -0.15, -0.3) 1.34, 1.10, 1.15, 1.20 / 1.23, 1.11, 1.19,
# 1.38 -> 1.17, 0.98, 1.15, 1.18 / 1.15, 1.09, 1.12, 1.10 x the ML floor; pincushion Brown
# k1 = +0.15 1.08 / 1.09 -> 1.13 / 1.08. At n = 12 the same rule gained on Brown lenses
# (1.14 -> 1.09, 1.06 -> 1.00) but cost undistorted data 1.04 -> 1.08 (seed 29) and
# pincushion 1.09 / 1.05 -> 1.24 / 1.20 (its 1 % test there): not taken.
K1_SIDED_DOF = 5
# Beyond K1_LAX_DOF spare equations a Wald statistic of k1 this many times its critical
# value frees k1 without the nested test's pinhole refit (the speed of the cold start).
WALD_SHORTCUT = 4.0
# The score test flags only a pattern worth this share of the residual sum (a real but
# negligible distortion on many landmarks is significant without mattering).
MIN_EXPLAINED_SHARE = 0.1
# 1-D radial RANSAC: a landmark agrees within max(3 x the inlier threshold, this share of
# the image diagonal) of its radial line (the distortion centre is only the image centre).
RADIAL_LINE_SHARE = 0.03
MAX_RADIAL_SAMPLES = 100
# A distorted cold start from the 1-D radial camera that keeps this share of the
# landmarks (within half the inlier threshold RMS) skips the pinhole start.
GOOD_START_SHARE = 0.9
# Tail probability of the score test of k2 at a cold radial1 fit that decides whether the
# radial2 fit and its nested test are run at all (a screen: laxer than SELECTION_ALPHA).
K2_SCREEN_ALPHA = 0.2
# Tail probability of the nested test that frees k2 in 'auto' once the radial2 fit has
# K2_LAX_DOF spare equations (n >= 20 with free internals), SELECTION_ALPHA below: with many
# landmarks a k1-only lens model that does not fit (a division-model lens) costs more than a
# needless k2 (bench.distortion, division k = -0.2, n = 30, sigma 0.5: 1.31 -> 1.14 x the
# floor), with few the radial2 fit itself is poor (n = 8: 1.3 x the floor).
K2_SELECTION_ALPHA = 0.1
K2_LAX_DOF = 28
# Iterations of the quick radial fit behind the flag of a cold pinhole fit.
QUICK_ITERATIONS = 10
# auto's one-parameter lens is the division model (``radial.DivisionCameraModel``) unless
# plumb_bob k1 fits the same inliers better by more than this many residual variances.
# Both have one coefficient and differ in the r^4 term only (division: 2 lam^2), so with
# few landmarks their residual sums differ by noise (bench.distortion, n = 12, sigma 1:
# the difference's 10-90 % range within +-2 variances on every lens) while the division
# fit's pose is the better one on division lenses and as good on Brown ones (ML fits from
# auto's radial1 fit, 100 scenes, seed 17, x the floor, division / plumb_bob k1: n = 12
# division k = -0.1, -0.2 1.02 / 1.06, 1.00 / 1.17; Brown k1 = -0.15, -0.3 1.02 / 1.00,
# 1.03 / 1.01; n = 8 1.02 / 1.07, 1.08 / 0.95, 1.00 / 1.07, 0.96 / 1.00; choosing by the
# residual sum alone: 1.06, 1.18, 1.00, 1.04 at n = 12). With many landmarks a Brown lens's
# plumb_bob fit wins by far more than the margin. Published in plumb_bob all the same:
# the nearest [k1, k2] over the image (``radial.division_to_plumb_bob``).
PLUMB_BOB_MARGIN = 4.0
# A division fit is used only while its published plumb_bob lens reprojects the inliers
# within this RMS (px) of the division fit's own projections, or within the fit's RMS: a
# fisheye's division lens, which plumb_bob cannot follow, is not published as if it could.
CONVERSION_TOLERANCE_PX = 1.0
# auto weighs the fisheye lens (``fisheye``) only on a view whose farthest landmark is this
# many focal lengths from the principal point in the distorted image (0.6: 31 degrees off
# axis for a pinhole, 34 for an equidistant lens; the cold starts on darien_stairs: 0.65-0.96).
FISHEYE_MIN_RADIUS = 0.6


@lru_cache(maxsize=1024)
def chdtri(dof, alpha):
    """Return scipy's chi2 quantile, memoised: one critical value costs 4-40 us a call."""
    return _chdtri(dof, alpha)


@lru_cache(maxsize=1024)
def fdtri(dfn, dfd, p):
    """Return scipy's F quantile, memoised (the tests' levels and dofs repeat)."""
    return _fdtri(dfn, dfd, p)


def replace(obj, **changes):
    """
    Return a copy of a dataclass instance with ``changes``, as dataclasses' replace does.

    PoseEstimate and DistortionEstimate have no __post_init__ or InitVar, so the copy of
    the instance's fields with ``changes`` is what replace builds, without its field
    introspection and __init__ (a quarter of the time; a warm solve makes several).
    """
    fields = obj.__dataclass_fields__
    for name in changes:
        if name not in fields:
            raise TypeError(f'{type(obj).__name__} has no field {name!r}')
    new = object.__new__(type(obj))
    values = new.__dict__
    values.update(obj.__dict__)
    values.update(changes)
    return new


class DistortionUnobservableError(DegenerateConfigurationError):
    """The landmark layout cannot separate the distortion from the internals and pose."""


class TooFewForDistortionError(TooFewLandmarksError):
    """Fewer landmarks than a distorted camera model needs."""


def check_distortion(points: np.ndarray, pinhole: CameraModel, distortion: str) -> None:
    """Refuse too few landmarks or a coplanar layout for a distorted model."""
    n = len(points)
    if n < MIN_RADIAL_LANDMARKS:
        raise TooFewForDistortionError(
            f'{n} landmarks given; distortion {distortion!r} needs at least '
            f"{MIN_RADIAL_LANDMARKS}: add landmarks or use distortion='none'")
    if pinhole.name in ('free', 'square') and layout_rank(points) < 3:
        raise DistortionUnobservableError(
            f'the landmarks are coplanar: model {pinhole.name!r} with distortion is not '
            "observable from a plane; use model='focal' (principal point known), add "
            'landmarks off the plane, or give distortion_coefficients from a calibration')


def _monotonic(intrinsics: RadialIntrinsics, points, candidate: Candidate) -> bool:
    """Return whether the distortion keeps radii increasing out to the farthest landmark."""
    if isinstance(intrinsics, FisheyeIntrinsics):
        return fisheye.monotonic(intrinsics, points, candidate)
    k1, k2 = distortion_coefficients(intrinsics)
    if not (k1 or k2):
        return True  # no distortion (or a division lens, whose k are not plumb_bob's)
    cam = points @ candidate.rotation.T + candidate.translation
    ab = cam[:, :2] / cam[:, 2:3]
    r2 = float(np.max(np.einsum('ij,ij->i', ab, ab)))
    return 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2 > 0.0 and 1.0 + r2 * (k1 + k2 * r2) > 0.0


def radial_score(points, pixels, estimate, pinhole: CameraModel, sigmas,
                 terms: int = 1) -> tuple:
    """
    Return (statistic, dof) of the score test of k1 = 0 at a pinhole fit (Rao 1948).

    At the pinhole optimum the gradient of the cost is zero in the fitted parameters; its
    component along k1, g, measured in its own variance, g^T (J^T W J)^-1 g / sigma^2, is
    chi2 with 1 dof when there is no distortion. sigma^2 is the fit's residual variance
    (or 1 with known sigmas). Only the inliers count. The statistic is Neyman's C(alpha)
    form, the k1 gradient less its regression on the others' (g_k - H_kt H_tt^-1 g_t,
    variance H_kk - H_kt H_tt^-1 H_tk): equal to the score test at the optimum, and still
    chi2(1) at a fit that is not the frame's own optimum (a tracker's posterior, pulled by
    its prior), where the plain score would count the prior's pull as distortion.
    ``terms=2``: the same test of k2 = 0 at a radial1 fit (its k1 held in the others).
    """
    inliers = np.asarray(estimate.inliers, dtype=bool)
    pts, pix = (points, pixels) if inliers.all() else (points[inliers], pixels[inliers])
    n = len(pts)
    dof = 2 * n - pinhole.n_parameters - (terms - 1)
    if dof <= 1:
        return 0.0, dof
    rotation = np.asarray(estimate.rotation, dtype=float)
    translation = np.asarray(estimate.translation, dtype=float)
    if terms == 1:
        # k1 = 0: the pinhole projection with the k1 row (the radial model's Jacobian there).
        projector = pinhole.projector(np.ascontiguousarray(pts.T))
        predicted, _, jac_t = projector.with_k1_row(rotation, translation,
                                                    pinhole.pack(estimate.intrinsics))
    else:
        model = RadialCameraModel(pinhole.name, pinhole.fixed, terms)
        params = model.pack(estimate.intrinsics)
        params[-1] = 0.0
        predicted, _, jac_t = model.projector(np.ascontiguousarray(pts.T))(
            rotation, translation, params)
    residual = predicted - np.ascontiguousarray(pix.T).ravel()
    if sigmas is None:
        hessian = jac_t @ jac_t.T
        gradient = jac_t @ residual
        rss = float(residual @ residual)
    else:
        w = 1.0 / np.square(np.asarray(sigmas, dtype=float)[inliers])
        weight = np.concatenate((w, w))
        jw = jac_t * weight
        rss = float(residual @ (weight * residual))
        hessian = jw @ jac_t.T
        gradient = jw @ residual
    sigma2 = 1.0 if sigmas is not None else rss / dof
    if not sigma2 > 0.0:
        return 0.0, dof
    others = hessian[:-1, :-1]
    cross = hessian[:-1, -1]
    right = np.empty((len(cross), 2), order='F')
    right[:, 0] = gradient[:-1]
    right[:, 1] = cross
    # LAPACK's gesv as np.linalg.solve calls it, without its ~10 us of wrapper.
    _, _, solved, info = _dgesv(others, right, overwrite_a=0, overwrite_b=1)
    if info != 0:
        return 0.0, dof
    effective = float(gradient[-1] - cross @ solved[:, 0])
    variance = float(hessian[-1, -1] - cross @ solved[:, 1])
    if not variance > 0.0:
        return 0.0, dof
    return effective * effective / variance / sigma2, dof


def radial_pattern(statistic: float, dof: int) -> bool:
    """Return whether a score statistic says a radial pattern is left in a pinhole fit."""
    return statistic > max(chdtri(1, SELECTION_ALPHA), MIN_EXPLAINED_SHARE * dof)


def flag_pinhole(points, pixels, estimate, pinhole: CameraModel, sigmas, image_size=None,
                 threshold: float = 6.0, rng=None, radial_start: bool = True):
    """
    Return the estimate with RADIAL_FLAG added when its residuals show distortion.

    The score test at the fit (cheap) decides; when it does not fire and the fit is a cold
    start, the 1-D radial start refined for a few iterations is tested against the fit by
    the nested F test (a pinhole optimum that absorbed the distortion into a displaced
    principal point shows no local slope in k1, only a better optimum elsewhere);
    ``radial_start=False`` skips that when a full radial1 fit was already found not to pay.
    """
    inliers = np.asarray(estimate.inliers, dtype=bool)
    if pinhole.name == 'calibrated' or np.count_nonzero(inliers) < MIN_RADIAL_LANDMARKS:
        return estimate
    statistic, dof = radial_score(points, pixels, estimate, pinhole, sigmas)
    found = radial_pattern(statistic, dof)
    if not found and radial_start and estimate.cold_start and not (
            pinhole.name in ('free', 'square') and layout_rank(points) < 3):
        found = _radial_start_pays(points[inliers], pixels[inliers], estimate, pinhole,
                                   None if sigmas is None else sigmas[inliers], image_size,
                                   threshold, rng)
    if found:
        return replace(estimate, flags=tuple(estimate.flags) + (RADIAL_FLAG,))
    return estimate


def _radial_start_pays(points, pixels, estimate, pinhole: CameraModel, sigmas, image_size,
                       threshold, rng) -> bool:
    """Return whether a quick radial1 fit from the 1-D radial start beats the pinhole fit."""
    model = make_radial_model(pinhole, 'radial1')
    rng = np.random.default_rng(0) if rng is None else rng
    starts = radial_starts(points, pixels, model, image_size, threshold, rng)
    if not starts:
        return False
    everyone = np.ones(len(points), dtype=bool)
    zero = _rss_on(points, pixels, estimate, pinhole, everyone, sigmas, max_iterations=0)
    fit = refine(points, pixels, starts[0], model, sigmas=sigmas, max_iterations=QUICK_ITERATIONS)
    dof1 = 2 * len(points) - model.n_parameters
    if zero is None or fit.status == 'behind_camera' or dof1 <= 0 or not fit.cost < zero[0]:
        return False
    stat, critical = _f_statistic(zero[0], fit.cost, 1, dof1, sigmas is not None)
    return stat > critical


def _centre(pinhole: CameraModel, pixels, image_size) -> tuple:
    if pinhole.name == 'focal':
        return pinhole.fixed.u0, pinhole.fixed.v0
    if image_size is not None:
        return 0.5 * float(image_size[0]), 0.5 * float(image_size[1])
    low, high = pixels.min(axis=0), pixels.max(axis=0)
    return tuple(float(v) for v in 0.5 * (low + high))


def _scale(pixels, image_size) -> float:
    if image_size is not None:
        return 0.5 * math.hypot(float(image_size[0]), float(image_size[1]))
    return 0.5 * float(math.hypot(*np.ptp(pixels, axis=0))) or 1.0


def radial_starts(points, pixels, model: RadialCameraModel, image_size, threshold,
                  rng) -> list:
    """Return 1-D radial starts (Candidates with RadialIntrinsics) for a distorted model."""
    if layout_rank(points) < 3:
        return []
    centre = _centre(model.pinhole, pixels, image_size)
    offsets = pixels - np.asarray(centre)
    scale = _scale(pixels, image_size)
    line = max(3.0 * threshold, RADIAL_LINE_SHARE * 2.0 * scale)
    p12, inliers = radial1d.robust_radial_camera(points, offsets, line, rng,
                                                 MAX_RADIAL_SAMPLES)
    if p12 is None:
        return []
    if isinstance(model, FisheyeCameraModel):
        return fisheye.upgrade(points[inliers], offsets[inliers], p12, centre,
                               model.name != 'free', scale)
    return radial1d.upgrade(points[inliers], offsets[inliers], p12, centre,
                            model.name != 'free', model.terms, scale)


def fit_distorted(points, pixels, model: RadialCameraModel, sigmas, prior, image_size,
                  threshold, robust_loss, loss_scale_px, rng, pinhole_fit=None):
    """
    Return the best distorted PoseEstimate (without selection statistics) or raise.

    Starts: the prior (warm; its coefficients or zeros), else the 1-D radial start and the
    pinhole fit ``pinhole_fit`` (an estimate of the same landmarks, k = 0, or a callable
    returning one or None, called only when needed), each refined
    with ``pose``'s outlier handling. The lowest inlier cost among the plausible wins.
    """
    from . import pose as _pose
    n = len(points)
    if prior is not None:
        start = Candidate(prior.rotation, prior.translation, model.coerce(prior.intrinsics))
        warm, reason = _pose._warm_start(points, pixels, start, model, sigmas, robust_loss,
                                         loss_scale_px, threshold, image_size)
        if warm is not None and _monotonic(warm.intrinsics, points, warm.as_candidate()):
            return _with_distortion(warm, model)
        fallback = reason or 'warm start with distortion failed'
    else:
        fallback = None
    base = np.ones(n) if sigmas is None else 1.0 / np.square(sigmas)
    keep = min(n, model.unique_min_landmarks)
    best = None

    def starts():
        yield from radial_starts(points, pixels, model, image_size, threshold, rng)
        # The pinhole fit as a second start only when the 1-D radial one did not already
        # explain (nearly) every landmark: it costs a pinhole cold start.
        if best is not None and best[1].rms_px <= 0.5 * threshold and \
                np.count_nonzero(best[2]) >= GOOD_START_SHARE * n:
            return
        fit = pinhole_fit() if callable(pinhole_fit) else pinhole_fit
        if fit is not None:
            yield Candidate(fit.rotation, fit.translation, model.coerce(fit.intrinsics))

    for start in starts():
        front = _pose._in_front(start, points)
        if np.count_nonzero(front) < model.min_landmarks:
            continue
        everyone = refine(points, pixels, start, model, sigmas=sigmas, robust_loss='cauchy',
                          loss_scale_px=0.5 * threshold, leverage=True,
                          mask=None if front.all() else front)
        if everyone.status not in ('converged', 'max_iterations'):
            continue
        mask = _pose._classify(everyone, base, threshold, everyone.sigma2,
                               2 * n - model.n_parameters, sigmas is not None, keep)
        mask &= _pose._in_front(everyone.candidate, points)
        result, mask, iterations = _pose._final_fit(
            points, pixels, everyone.candidate, model, mask, sigmas, robust_loss,
            loss_scale_px, threshold, everyone.sigma2)
        if result is None or result.status != 'converged':
            continue
        if not intrinsics_plausible(result.candidate.intrinsics, image_size, pixels) or \
                not _monotonic(result.candidate.intrinsics, points, result.candidate):
            continue
        score = (-int(np.count_nonzero(mask)), result.cost)
        if best is None or score < best[0]:
            best = (score, result, mask, iterations + everyone.iterations)
    if best is None:
        raise ConvergenceError(
            f'no camera with distortion {model.distortion!r} fits these landmarks: check '
            "the landmark identities, add landmarks or use distortion='none'")
    _, result, mask, iterations = best
    estimate = _pose._estimate(result, mask, model, 'reprojection', iterations, True,
                               fallback)
    return _with_distortion(estimate, model)


def _with_distortion(estimate, model: RadialCameraModel, statistic=float('nan'),
                     threshold=float('nan')):
    if isinstance(estimate.intrinsics, DivisionIntrinsics):
        k1, k2 = estimate.intrinsics.lam, 0.0  # the solving model's; see ``publish``
    elif isinstance(estimate.intrinsics, FisheyeIntrinsics):
        k1, k2, k3 = fisheye.fisheye_coefficients(estimate.intrinsics)
    else:
        k1, k2 = distortion_coefficients(estimate.intrinsics)
    start = model.n_pinhole
    block = np.array(estimate.intrinsics_covariance[start:, start:], dtype=float)
    pinhole_names = estimate.intrinsics_names[:start]
    coefficients = [k1, k2] + ([k3] if model.terms > 2 else [])
    distortion = DistortionEstimate(model.distortion, np.array(coefficients), block, statistic,
                                    threshold)
    return replace(estimate, distortion=distortion,
                   intrinsics_covariance=np.array(
                       estimate.intrinsics_covariance[:start, :start], dtype=float),
                   intrinsics_names=pinhole_names)


def _rss_on(points, pixels, fit, model: CameraModel, mask, sigmas,
            max_iterations: int = 50) -> Optional[tuple]:
    """
    Return (weighted RSS, dof) of ``model`` refitted from ``fit`` on ``mask`` (linear loss).

    ``fit`` is a PoseEstimate or a Candidate.
    """
    start = fit if isinstance(fit, Candidate) else fit.as_candidate()
    result = refine(points, pixels, start, model, sigmas=sigmas,
                    robust_loss='linear', mask=None if mask.all() else mask,
                    max_iterations=max_iterations)
    if result.status not in ('converged', 'max_iterations'):
        return None
    return result.cost, 2 * int(np.count_nonzero(mask)) - model.n_parameters


def _f_statistic(rss0: float, rss1: float, q: int, dof1: int, known_scale: bool,
                 alpha: float = SELECTION_ALPHA) -> tuple:
    """
    Return (statistic, critical value) of a nested least-squares test at ``alpha``.

    Unknown noise: F = ((RSS_0 - RSS_1) / q) / (RSS_1 / dof_1) against F(q, dof_1); known
    sigmas: RSS_0 - RSS_1 against chi2(q).
    """
    if known_scale:
        return rss0 - rss1, float(chdtri(q, alpha))
    critical = float(fdtri(q, dof1, 1.0 - alpha))
    if not rss1 > 0.0:
        return math.inf, critical
    return (rss0 - rss1) / q / (rss1 / dof1), critical


def _wald_test(fit, model: RadialCameraModel, known_scale: bool) -> tuple:
    """
    Return (statistic, critical value) of the Wald test of zero distortion at a fit.

    k^T Sigma_k^-1 k / q with Sigma_k the coefficients' covariance (scaled by the fit's
    residual variance), against F(q, dof) (chi2(q) / q with known sigmas): the large-sample
    twin of the nested F test, without refitting the pinhole model.
    """
    q = model.terms
    k = np.asarray(fit.distortion.coefficients[:q], dtype=float)
    covariance = np.asarray(fit.distortion.covariance, dtype=float)
    dof = 2 * fit.num_inliers - model.n_parameters
    if q == 1 and covariance.shape == (1, 1):
        # The 1 x 1 solve as LAPACK's gesv does it (k / c, then k times that), without its
        # ~15 us of call overhead.
        c = float(covariance[0, 0])
        if dof <= 0 or not math.isfinite(c):
            return float('nan'), float('nan')
        if c == 0.0:
            return float('nan'), float('nan')  # singular: np.linalg.solve raises
        k1 = float(k[0])
        statistic = k1 * (k1 / c) / q
    else:
        if dof <= 0 or not np.all(np.isfinite(covariance)):
            return float('nan'), float('nan')
        try:
            statistic = float(k @ np.linalg.solve(covariance, k)) / q
        except np.linalg.LinAlgError:
            return float('nan'), float('nan')
    if known_scale:
        return statistic, float(chdtri(q, SELECTION_ALPHA)) / q
    return statistic, float(fdtri(q, dof, 1.0 - SELECTION_ALPHA))


def _nested_test(points, pixels, simple, simple_model, rich, rich_model, sigmas,
                 alpha: float = SELECTION_ALPHA) -> tuple:
    """
    Return (statistic, critical value) of the rich fit against the simple one at ``alpha``.

    Both are refitted by plain least squares on the rich fit's inliers (see _f_statistic).
    """
    mask = np.asarray(rich.inliers, dtype=bool)
    q = rich_model.n_parameters - simple_model.n_parameters
    zero = _rss_on(points, pixels, simple, simple_model, mask, sigmas)
    one = _rss_on(points, pixels, rich, rich_model, mask, sigmas)
    if zero is None or one is None or one[1] <= 0:
        return float('nan'), float('nan')
    return _f_statistic(zero[0], one[0], q, one[1], sigmas is not None, alpha)


def _terms(prior) -> int:
    """Return how many radial coefficients a prior carries (0, 1 or 2)."""
    if prior is None:
        return 0
    k1, k2 = distortion_coefficients(prior.intrinsics)
    return 2 if k2 else (1 if k1 else 0)


def solve_auto(points, pixels, pinhole_solve, pinhole: CameraModel, sigmas, prior, image_size,
               threshold, robust_loss, loss_scale_px, rng):
    """
    Return the pinhole fit, or a distorted one where the nested tests say it pays.

    ``pinhole_solve(start)`` returns the pinhole estimate of the same landmarks (without the
    flag test) from ``start`` (default: the prior's pinhole internals; None: cold). Cold: see
    ``_auto_cold``. From a pinhole prior: the pinhole fit, then radial1 and radial2 in turn
    while each pays against the one before, once the score test at the warm pinhole fit
    says distortion could pay (else that fit). From a prior with distortion, its
    model is fitted warm and kept while its coefficients pass the Wald test (the cold start
    chose the order; a warm solve does not revisit it), else the full selection runs; a
    prior solved in the division model (``solving_prior``) is refitted in it.
    """
    if pinhole.name == 'calibrated' or len(points) < MIN_RADIAL_LANDMARKS or (
            pinhole.name in ('free', 'square') and layout_rank(points) < 3):
        return flag_pinhole(points, pixels, pinhole_solve(), pinhole, sigmas, image_size,
                            threshold, rng)
    if prior is not None and isinstance(prior.intrinsics, FisheyeIntrinsics):
        # The cold start chose the fisheye lens: refitted warm in it (k = 0 is no pinhole
        # camera, so no Wald test of k); the full selection where the warm fit fails.
        model = make_fisheye_model(pinhole, 'fisheye2' if prior.intrinsics.k2 else 'fisheye1')
        try:
            fit = fit_distorted(points, pixels, model, sigmas, prior, image_size, threshold,
                                robust_loss, loss_scale_px, rng)
        except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
            fit = None
        if fit is not None and not fit.cold_start:
            return fit
        return _auto_cold(points, pixels, pinhole_solve, pinhole, sigmas, image_size,
                          threshold, robust_loss, loss_scale_px, rng)
    terms = _terms(prior)
    divided = prior is not None and isinstance(prior.intrinsics, DivisionIntrinsics)
    if terms or divided:
        model = division_model(pinhole) if divided else make_radial_model(
            pinhole, f'radial{terms}')
        try:
            fit = fit_distorted(points, pixels, model, sigmas, prior, image_size, threshold,
                                robust_loss, loss_scale_px, rng)
        except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
            fit = None
        if fit is not None and not fit.cold_start:
            stat, critical = _wald_test(fit, model, sigmas is not None)
            if stat > critical:
                try:
                    return publish(fit, image_size, pixels, stat, critical)
                except LocalizationError:
                    pass  # no plumb_bob lens for this division lens: select anew
    if prior is None:
        return _auto_cold(points, pixels, pinhole_solve, pinhole, sigmas, image_size,
                          threshold, robust_loss, loss_scale_px, rng)
    pinhole_fit = pinhole_solve()
    if not (terms or divided) and not pinhole_fit.cold_start:
        # A warm pinhole fit from a pinhole prior: the cold start found no distortion
        # worth its coefficient; the local score test says whether that changed.
        statistic, dof = radial_score(points, pixels, pinhole_fit, pinhole, sigmas)
        if not radial_pattern(statistic, dof):
            return pinhole_fit
    best, best_model = pinhole_fit, pinhole
    start = None if terms or divided else prior
    for distortion in DISTORTIONS[1:]:
        model = make_radial_model(pinhole, distortion)
        if best is not pinhole_fit:
            start = best.as_candidate()  # radial2 from the radial1 fit (k2 = 0)
        try:
            fit = fit_distorted(points, pixels, model, sigmas, start, image_size, threshold,
                                robust_loss, loss_scale_px, rng, pinhole_fit=pinhole_fit)
        except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
            break
        stat, critical = _nested_test(points, pixels, best, best_model, fit, model, sigmas)
        if not stat > critical:
            break
        best = replace(fit, distortion=replace(fit.distortion, statistic=stat,
                                               threshold=critical))
        best_model = model
    if best is pinhole_fit:
        return flag_pinhole(points, pixels, pinhole_fit, pinhole, sigmas, image_size,
                            threshold, rng)
    return best


def _k1_alpha(fit, dof: int) -> float:
    """
    Return the level of the nested F test that frees k1 in auto's cold start.

    ``dof``: the radial1 fit's spare equations. Up to K1_SIDED_DOF a barrel k1 (k1 < 0) is
    tested one-sided at K1_SELECTION_ALPHA (the two-sided F critical value at twice it), a
    pincushion one at SELECTION_ALPHA; up to K1_LAX_DOF either at K1_MID_ALPHA; beyond,
    at K1_MANY_ALPHA.
    """
    if dof > K1_LAX_DOF:
        return K1_MANY_ALPHA
    if dof > K1_SIDED_DOF:
        return K1_MID_ALPHA
    k1, _ = distortion_coefficients(fit.intrinsics)
    return 2.0 * K1_SELECTION_ALPHA if k1 < 0.0 else SELECTION_ALPHA


def _auto_cold(points, pixels, pinhole_solve, pinhole: CameraModel, sigmas, image_size,
               threshold, robust_loss, loss_scale_px, rng):
    """
    Return auto's cold fit: radial1 (radial2) where it pays, else the pinhole cold start.

    The radial1 fit comes first (its 1-D radial start needs no pinhole consensus), then the
    pinhole model refined from it with k1 dropped, by least squares on its inliers (not a
    second RANSAC, which finds no consensus on distorted pixels and costs several pinhole
    solves); the nested F test (``_k1_alpha``: up to K1_LAX_DOF spare equations, else
    K1_MANY_ALPHA) compares the two there. A
    radial fit with a larger residual sum than that pinhole fit sits in a worse local
    minimum: it is refitted from the pinhole fit (k1 = 0) and tested again. With many
    landmarks a k1 whose Wald statistic is WALD_SHORTCUT times its critical value is kept
    without the pinhole refit. The lens tested is the division fit from the radial1 fit
    where it serves (``_division_fit``, ``_prefer_division``), else plumb_bob k1. When k1
    pays, the score test of k2 at the radial1 fit screens (K2_SCREEN_ALPHA) whether radial2 is
    fitted from it, kept if its own nested test (SELECTION_ALPHA) says so; when k1
    does not, the pinhole cold start of ``distortion='none'`` is returned, flagged by the
    score test only (the radial fit just failed to pay, at a laxer level than the flag's).
    """
    model = make_radial_model(pinhole, 'radial1')
    cold = []

    def pinhole_cold():
        if not cold:
            try:
                cold.append(pinhole_solve(None))
            except LocalizationError:
                cold.append(None)
        return cold[0]

    def fit_from(start):
        try:
            return fit_distorted(points, pixels, model, sigmas, start, image_size, threshold,
                                 robust_loss, loss_scale_px, rng, pinhole_fit=pinhole_cold)
        except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
            return None

    fit = fit_from(None)
    if fit is None:
        # No plumb_bob k1 fits (a fisheye far off axis): the equidistant lens may.
        lens = _fisheye_alone(points, pixels, pinhole_cold, pinhole, sigmas, image_size,
                              threshold, robust_loss, loss_scale_px, rng)
        if lens is not None:
            return _plumb_bob_rival(points, pixels, lens, pinhole, sigmas, image_size,
                                    threshold, robust_loss, loss_scale_px, rng)
    verdict = None
    if fit is not None and 2 * fit.num_inliers - model.n_parameters > K1_LAX_DOF:
        # Many landmarks and a k1 far beyond noise: the Wald test at the radial fit says
        # so without the pinhole refit (tens of iterations from a distorted optimum).
        wald, wald_critical = _wald_test(fit, model, sigmas is not None)
        if wald > WALD_SHORTCUT * wald_critical:
            verdict = (wald, wald_critical)
    reached = None
    if fit is not None and verdict is None:
        k = fit.intrinsics
        start = Candidate(fit.rotation, fit.translation,
                          pinhole.coerce(Intrinsics(k.fx, k.fy, k.u0, k.v0)))
        inliers = np.asarray(fit.inliers, dtype=bool)
        result = refine(points, pixels, start, pinhole, sigmas=sigmas, robust_loss='linear',
                        mask=None if inliers.all() else inliers)
        if result.status in ('converged', 'max_iterations'):
            reached = result.candidate
    if verdict is not None or (fit is not None and reached is not None):
        dof = 2 * fit.num_inliers - model.n_parameters
        divided = division_model(pinhole)

        def one_parameter(radial):
            """
            Return (lens fit, its model, its test against ``reached``, it published).

            The lens fit is the division fit or ``radial`` (plumb_bob k1); published is
            the division fit in plumb_bob, or ``radial`` itself.
            """
            division = _division_fit(points, pixels, radial, pinhole, sigmas, image_size,
                                     robust_loss, loss_scale_px)
            lens = None if division is not None else _fisheye_fit(
                points, pixels, radial, pinhole, sigmas, image_size, threshold, robust_loss,
                loss_scale_px, rng)
            if division is not None and _prefer_division(points, pixels, radial,
                                                         division, sigmas):
                chosen, chosen_model, out = division[0], divided, division[2]
            elif lens is not None:
                chosen, chosen_model, out = lens, make_fisheye_model(pinhole, 'fisheye1'), lens
            else:
                chosen, chosen_model, out = radial, model, radial
            return chosen, chosen_model, verdict or _nested_test(
                points, pixels, reached, pinhole, chosen, chosen_model, sigmas,
                _k1_alpha(radial, dof)), out

        one, one_model, (stat, critical), out = one_parameter(fit)
        chosen_model = one_model
        if stat < 0.0:
            again = fit_from(reached)
            if again is not None:
                retried = one_parameter(again)
                if retried[2][0] > stat:
                    fit, (one, one_model, (stat, critical), out) = again, retried
                    chosen_model = one_model
        if stat > critical:
            best = replace(one, distortion=replace(one.distortion, statistic=stat,
                                                   threshold=critical))
            published = replace(out, distortion=replace(out.distortion, statistic=stat,
                                                        threshold=critical))
            if isinstance(chosen_model, FisheyeCameraModel):
                lens = _fisheye_k2(points, pixels, published, pinhole, sigmas, image_size,
                                   threshold, robust_loss, loss_scale_px, rng)
                return _plumb_bob_rival(points, pixels, lens, pinhole, sigmas, image_size,
                                        threshold, robust_loss, loss_scale_px, rng)
            screen, _ = radial_score(points, pixels, fit, pinhole, sigmas, terms=2)
            if not screen > chdtri(1, K2_SCREEN_ALPHA) or (
                    one_model is not model and 2 * fit.num_inliers - model.n_parameters - 1
                    < K2_LAX_DOF):
                # With few landmarks a k2 beside the division lens fits noise (n = 12:
                # the 3 of 100 division k = -0.2 views where it passed the 1 % test were
                # 4-17 x the floor's error); it is weighed with many only.
                return published
            rich = make_radial_model(pinhole, 'radial2')
            try:
                second = fit_distorted(points, pixels, rich, sigmas, fit.as_candidate(),
                                       image_size, threshold, robust_loss, loss_scale_px, rng)
            except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
                return published
            # Beside a division lens k2 needs the 1 % test: it was kept for division
            # lenses plumb_bob k1 cannot fit (bench.distortion, 100 scenes, seed 17, x the
            # floor, 10 % -> 1 %: division k = -0.2 n = 20, 30, 50 1.05, 1.04, 1.00 ->
            # 1.00, 1.00, 0.99; sigma 0.5 / 2 at n = 30 1.02 / 1.01 -> 1.00 / 0.99; Brown
            # k1 = -0.3 at n = 30, 50 1.02, 0.97 -> 0.99, 0.93).
            lax = 2 * second.num_inliers - rich.n_parameters >= K2_LAX_DOF and \
                one_model is model
            stat, critical = _nested_test(points, pixels, best, one_model, second, rich,
                                          sigmas, K2_SELECTION_ALPHA if lax else SELECTION_ALPHA)
            if stat > critical:
                return replace(second, distortion=replace(second.distortion, statistic=stat,
                                                          threshold=critical))
            return published
    plain = pinhole_cold() or pinhole_solve(None)  # the second call raises its refusal
    return flag_pinhole(points, pixels, plain, pinhole, sigmas, image_size, threshold, rng,
                        radial_start=fit is None or reached is None)


def division_model(pinhole: CameraModel) -> DivisionCameraModel:
    """Return ``pinhole`` with the division coefficient free (auto's one-parameter lens)."""
    return DivisionCameraModel(pinhole.name, pinhole.fixed, 1)


def _division_fit(points, pixels, fit, pinhole: CameraModel, sigmas, image_size, robust_loss,
                  loss_scale_px):
    """
    Return (the division-model fit from a plumb_bob radial1 fit, its RSS, it published).

    None instead where it does not serve.

    Started at its pose and internals with lam = k1 (the two lenses agree to first order),
    refined on its inliers (the two lenses are near enough that the plumb_bob fit's outlier
    classification stands) with the same loss; None when it does not converge, its
    internals are implausible, a landmark falls outside the division model's domain, or
    the published plumb_bob lens (``publish``) would move the landmarks' projections by
    more than CONVERSION_TOLERANCE_PX (or the fit's RMS) RMS: then the plumb_bob fit is
    the one that describes the lens it publishes. The estimate carries
    DivisionIntrinsics: ``publish`` turns it into plumb_bob.
    """
    from . import pose as _pose
    model = division_model(pinhole)
    start = Candidate(fit.rotation, fit.translation, model.coerce(fit.intrinsics))
    mask = np.asarray(fit.inliers, dtype=bool)
    variance = fit.rms_px ** 2 * fit.num_inliers / max(
        2 * fit.num_inliers - model.n_parameters, 1)
    result = refine(points, pixels, start, model, sigmas=sigmas, robust_loss=robust_loss,
                    loss_scale_px=_pose._loss_scale(loss_scale_px, variance),
                    mask=None if mask.all() else mask)
    if result.status != 'converged':
        return None
    candidate = result.candidate
    if not intrinsics_plausible(candidate.intrinsics, image_size, pixels) or \
            not division_valid(candidate.intrinsics.lam, points[mask], candidate):
        return None
    estimate = _with_distortion(_pose._estimate(
        result, mask, model, 'reprojection', fit.iterations + result.iterations,
        fit.cold_start, fit.fallback_reason), model)
    try:
        published = publish(estimate, image_size, pixels)
    except LocalizationError:
        return None
    # The published plumb_bob lens must reproject the landmarks as the division fit does.
    fitted = pixels[mask] + result.residuals[mask]
    moved = project(points[mask], candidate.rotation, candidate.translation,
                    published.intrinsics) - fitted
    moved_rms = math.sqrt(float(np.add.reduce(np.add.reduce(moved * moved, axis=1)))
                          / max(len(moved), 1))  # np.sqrt(np.mean(..)), without its wrapper
    if moved_rms > max(CONVERSION_TOLERANCE_PX, estimate.rms_px):
        return None
    return estimate, _weighted_rss(result.residuals, mask, sigmas), published


def _fisheye_fit(points, pixels, fit, pinhole: CameraModel, sigmas, image_size, threshold,
                 robust_loss, loss_scale_px, rng):
    """
    Return auto's fisheye1 fit where it describes the lens better than plumb_bob k1, or None.

    Tried only where the division fit was refused (``_division_fit``: no plumb_bob lens
    reprojects what the division lens fitted, a lens far off axis), so the lenses
    plumb_bob serves are never asked. The fisheye1 fit is cold (``fit_distorted``: the 1-D
    radial start upgraded in the equidistant lens); it is kept when it explains at least as
    many landmarks as the plumb_bob k1 fit ``fit`` and, refitted on that fit's inliers, its
    residual sum is lower by PLUMB_BOB_MARGIN residual variances (both have one
    coefficient). Tried on a wide view only (``_wide_view``).
    """
    model = make_fisheye_model(pinhole, 'fisheye1')
    if not _wide_view(pixels[np.asarray(fit.inliers, dtype=bool)], fit.intrinsics):
        return None
    try:
        lens = fit_distorted(points, pixels, model, sigmas, None, image_size, threshold,
                             robust_loss, loss_scale_px, rng)
    except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
        return None
    if lens.num_inliers < fit.num_inliers:
        return None
    mask = np.asarray(fit.inliers, dtype=bool)
    plumb = _rss_on(points, pixels, fit, make_radial_model(pinhole, 'radial1'), mask, sigmas)
    mine = _rss_on(points, pixels, lens, model, mask, sigmas)
    if plumb is None or mine is None or mine[1] <= 0:
        return None
    variance = 1.0 if sigmas is not None else mine[0] / mine[1]
    return lens if mine[0] < plumb[0] - PLUMB_BOB_MARGIN * variance else None


def _wide_view(pixels, intrinsics) -> bool:
    """
    Return whether a landmark lies FISHEYE_MIN_RADIUS focal lengths or more from the centre.

    Where auto weighs the fisheye lens: a moderate lens's view is narrower (the benchmark's
    640 x 480 at f = 800: 0.5), and there one view with few landmarks cannot tell a fisheye
    from it (bench.distortion, Brown k1 = -0.15, n = 8: one view of 50 whose division fit
    was refused went to a fisheye fit 0.55 m off, its pinhole fit 0.30 m).
    """
    k = intrinsics
    if not len(pixels):
        return False
    a = (pixels[:, 0] - k.u0) / k.fx
    b = (pixels[:, 1] - k.v0) / k.fy
    return float(np.max(a * a + b * b)) >= FISHEYE_MIN_RADIUS ** 2


def _fisheye_alone(points, pixels, pinhole_cold, pinhole: CameraModel, sigmas, image_size,
                   threshold, robust_loss, loss_scale_px, rng):
    """
    Return auto's fisheye1 fit where no plumb_bob k1 fit was found at all, or None.

    Kept when the pinhole cold start (``pinhole_cold()``) is refused, or when the nested F
    test at SELECTION_ALPHA against it on the fisheye fit's inliers says the lens pays (the
    equidistant lens with k1 = 0 is no pinhole camera, so the pair is not nested: the test
    weighs one more parameter against the residuals it removes). Only with more than
    On a wide view only (``_wide_view``).
    """
    model = make_fisheye_model(pinhole, 'fisheye1')
    try:
        lens = fit_distorted(points, pixels, model, sigmas, None, image_size, threshold,
                             robust_loss, loss_scale_px, rng)
    except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
        return None
    if not _wide_view(pixels[np.asarray(lens.inliers, dtype=bool)], lens.intrinsics):
        return None
    plain = pinhole_cold()
    if plain is not None:
        stat, critical = _nested_test(points, pixels, plain, pinhole, lens, model, sigmas)
        if not stat > critical:
            return None
        lens = replace(lens, distortion=replace(lens.distortion, statistic=stat,
                                                threshold=critical))
    return _fisheye_k2(points, pixels, lens, pinhole, sigmas, image_size, threshold,
                       robust_loss, loss_scale_px, rng)


def _plumb_bob_rival(points, pixels, lens, pinhole: CameraModel, sigmas, image_size,
                     threshold, robust_loss, loss_scale_px, rng):
    """
    Return plumb_bob k1, k2 instead of auto's fisheye fit ``lens`` where it fits better.

    The fisheye lens is weighed against plumb_bob k1 (and the pinhole) only; a wide lens of
    Brown's model that k1 alone cannot fit then went to the equidistant lens at about
    twice the error of k1, k2 (f = 250 px, 60 degrees off axis, k1 -0.2, k2 0.03: 7 against
    3.5 mm, the fisheye's RMS 0.65-1.09 px against 0.49-0.78 px). Both refitted on the
    fisheye fit's inliers: k1, k2 wins on a lower residual sum than fisheye2 (as many
    coefficients), or than fisheye1 by SELECTION_ALPHA's chi2(1) point in residual variances.
    """
    rich = make_radial_model(pinhole, 'radial2')
    k = lens.intrinsics
    start = Candidate(lens.rotation, lens.translation,
                      pinhole.coerce(Intrinsics(k.fx, k.fy, k.u0, k.v0)))
    try:
        rival = fit_distorted(points, pixels, rich, sigmas, start, image_size, threshold,
                              robust_loss, loss_scale_px, rng)
    except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
        return lens
    if rival.num_inliers < lens.num_inliers:
        return lens
    mask = np.asarray(lens.inliers, dtype=bool)
    mine = _rss_on(points, pixels, lens, make_fisheye_model(pinhole, lens.distortion.model),
                   mask, sigmas)
    theirs = _rss_on(points, pixels, rival, rich, mask, sigmas)
    if mine is None or theirs is None or mine[1] <= 0:
        return lens
    margin = 0.0 if lens.distortion.model == 'fisheye2' else \
        chdtri(1, SELECTION_ALPHA) * mine[0] / mine[1]
    if not theirs[0] < mine[0] - margin:
        return lens
    return replace(rival, distortion=replace(rival.distortion,
                                             statistic=lens.distortion.statistic,
                                             threshold=lens.distortion.threshold))


def _fisheye_k2(points, pixels, lens, pinhole: CameraModel, sigmas, image_size, threshold,
                robust_loss, loss_scale_px, rng):
    """Return the fisheye2 fit from auto's fisheye1 fit ``lens`` where k2 pays, else lens."""
    one, rich = make_fisheye_model(pinhole, 'fisheye1'), make_fisheye_model(pinhole, 'fisheye2')
    try:
        second = fit_distorted(points, pixels, rich, sigmas, lens.as_candidate(), image_size,
                               threshold, robust_loss, loss_scale_px, rng)
    except (ConvergenceError, np.linalg.LinAlgError, ArithmeticError):
        return lens
    stat, critical = _nested_test(points, pixels, lens, one, second, rich, sigmas,
                                  K2_SELECTION_ALPHA)
    if not stat > critical:
        return lens
    return replace(second, distortion=replace(second.distortion, statistic=stat,
                                              threshold=critical))


def _weighted_rss(residuals: np.ndarray, mask: np.ndarray, sigmas) -> float:
    """Return the (1 / sigma^2 weighted) residual sum of squares of (n, 2) residuals on mask."""
    squared = np.sum(residuals[mask] ** 2, axis=1)
    if sigmas is not None:
        squared = squared / np.square(np.asarray(sigmas, dtype=float)[mask])
    return float(np.sum(squared))


def _prefer_division(points, pixels, fit, division, sigmas) -> bool:
    """
    Return whether auto's one-parameter lens is the division fit rather than plumb_bob's.

    ``division``: (estimate, RSS, ...) of ``_division_fit``, on the plumb_bob fit's inliers. The
    residual sums of squares as fitted (optima of the same loss on the same inliers): the
    division model is kept unless plumb_bob's is lower by PLUMB_BOB_MARGIN residual
    variances.
    """
    estimate, divided = division[:2]
    mask = np.asarray(fit.inliers, dtype=bool)
    dof = 2 * int(np.count_nonzero(mask)) - estimate_parameters(fit)
    if dof <= 0:
        return False
    plumb = _weighted_rss(project(points, fit.rotation, fit.translation, fit.intrinsics)
                          - pixels, mask, sigmas)
    variance = 1.0 if sigmas is not None else divided / dof
    return not plumb < divided - PLUMB_BOB_MARGIN * variance


def estimate_parameters(estimate) -> int:
    """Return the number of parameters a distorted estimate fitted (pose, internals, lens)."""
    return 6 + len(estimate.intrinsics_names) + (
        0 if estimate.distortion is None else len(estimate.distortion.covariance))


def publish(estimate, image_size, pixels, statistic=None, threshold=None):
    """
    Return a distorted estimate in the published model: plumb_bob (k1, k2).

    A plumb_bob estimate is returned as it is. A division-model one keeps its pose, pose
    covariance and pinhole internals; its lam becomes the nearest plumb_bob [k1, k2] over
    the image (``radial.division_to_plumb_bob`` on ``radial.conversion_radii``), model
    'radial2', covariance J var(lam) J^T (rank one: k2 follows k1 through
    the division lens), ``solved_in`` 'division'. ``statistic`` and ``threshold``, when
    given, replace the selection test's in ``distortion``.
    """
    intrinsics = estimate.intrinsics
    old = estimate.distortion
    if statistic is None:
        statistic, threshold = old.statistic, old.threshold
    if not isinstance(intrinsics, DivisionIntrinsics):
        if statistic is old.statistic:
            return estimate
        return replace(estimate, distortion=replace(old, statistic=statistic,
                                                    threshold=threshold))
    lam = intrinsics.lam
    radii = conversion_radii(intrinsics, image_size,
                             np.asarray(pixels)[np.asarray(estimate.inliers, dtype=bool)])
    coefficients, jacobian = division_to_plumb_bob(lam, radii)
    k1, k2 = (float(c) for c in coefficients)
    distortion = DistortionEstimate('radial2', np.array([k1, k2]),
                                    float(old.covariance[0, 0]) * (jacobian[:, None] * jacobian),
                                    statistic, threshold, solved_in='division',
                                    solved_coefficients=np.array([lam]))
    published = RadialIntrinsics(intrinsics.fx, intrinsics.fy, intrinsics.u0, intrinsics.v0,
                                 k1, k2)
    return replace(estimate, intrinsics=published, distortion=distortion)


def solving_prior(prior, candidate: Candidate) -> Candidate:
    """
    Return the Candidate a warm ``auto`` solve starts from, in the lens model it was solved in.

    ``prior`` is what solve_pose was given; a PoseEstimate whose distortion was solved in
    the division model (``publish``) restarts there (DivisionIntrinsics with its lam), so
    the track keeps the lens the cold start chose; anything else is ``candidate`` as it is.
    """
    distortion = getattr(prior, 'distortion', None)
    if distortion is None or distortion.solved_in != 'division':
        return candidate
    k = candidate.intrinsics
    lam = float(distortion.solved_coefficients[0])
    return Candidate(candidate.rotation, candidate.translation,
                     DivisionIntrinsics(k.fx, k.fy, k.u0, k.v0, lam))
