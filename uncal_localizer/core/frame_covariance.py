"""
Honest covariances for frame-by-frame solves (``mode: frame``).

A single frame's fit scales its covariance by the pixel variance it estimates from its own
residuals, s^2 = RSS / (2 n - p) (``refine``). Two things make that overconfident on real
cameras, both measured on the real sequences (``../shared/data/sequences``, frame mode,
camera-centre NEES against the reference; 3 is honest): darien_stairs (fisheye) NEES mean
31 with 35 % of frames above chi2_3's 99.9 % point; its undistorted bag mean 46,484 (18 %):

* **s^2 from a few spare equations.** Two tags with free internals leave about 6; the
  published NEES is then 3 F(3, 6), whose 99.9 % point is 71, not 16.3; a fit that happens to
  pass through its points (a tag plus one point) has s^2 = 0 and a zero covariance. The
  variance is therefore estimated as the posterior of a scaled inverse-chi2 prior pooled
  from earlier frames,

      s^2 = (nu0 s0^2 + RSS) / (nu0 + dof),   nu0 = min(pooled dof, ``prior_dof``),

  with s0^2 the pooled RSS / dof of the earlier frames (forgetting factor ``forgetting``,
  the residual monitor's). It only ever raises a frame's variance: a frame worse than the
  earlier ones keeps its own.
* **A lens or map misfit that repeats.** Neighbouring landmarks of one frame share the
  misfit, which no statistic of one frame can see; it shows as residuals correlated over
  frames. The tracker's monitor (``core.tracking.consistency``) measures that correlation; its
  pooled lag-one value rho estimates the share of the whitened residual variance that
  persists from frame to frame, so a frame's variance is multiplied by the ratio of all
  of it to its white part, 1 / (1 - rho) (at most ``consistency.max_inflation``). The
  tracker multiplies its fused covariance by the integrated autocorrelation time instead,
  the factor for a long average; for one frame that was measured too conservative: on the
  wall with its known calibration (NEES 2.5 before) it held back 96 % of the frames.

Measured with ``replay`` on the six frame-mode cases of ``test_real_distortion`` (NEES
mean and the share above 16.27, before -> after, both factors and ``tag_centres``):
stairs raw, distortion auto 78 / 33 % -> 4.3 / 4.3 %; stairs radial2 23 / 27 % -> 2.1 /
1.8 %; stairs known lens 2.7 / 3.1 % -> 1.0 / 0 %; wall auto 5.6 / 6.7 % -> 3.3 / 4.0 %;
wall focal radial2 3.9 / 3.5 % -> 2.9 / 1.5 %; wall known lens 2.5 / 0.8 % -> 1.6 / 0.3 %.

Both factors multiply the pose, internals and distortion covariances alike (they come from
one fit). ``reset`` forgets both, as ``LocalizerPipeline.reset`` does.
"""

from dataclasses import dataclass, replace
import math

import numpy as np

from .cameras.radial import project
from .pose import PoseEstimate
from .tracking.consistency import ConsistencyConfig, ResidualCorrelation

# A frame's own pixel variance (px^2) at or below which its fit is exact, not measured.
EXACT_FIT_PX2 = 1e-12


@dataclass(frozen=True)
class FrameCovarianceConfig:
    """
    Settings of the frame-mode covariance (see the module docstring).

    * ``prior_dof``: the most spare equations the pooled variance counts for (30: two to
      three frames of four tags; a frame of 60 spare equations still weighs twice the past).
    * ``forgetting``: per-frame forgetting of the pooled variance (0.98, the monitor's).
    * ``consistency``: the residual-correlation monitor's settings.
    """

    prior_dof: float = 30.0
    forgetting: float = 0.98
    consistency: ConsistencyConfig = ConsistencyConfig()

    def __post_init__(self) -> None:
        """Refuse settings outside their ranges."""
        if not (math.isfinite(self.prior_dof) and self.prior_dof >= 0.0):
            raise ValueError(f'prior_dof must be >= 0, got {self.prior_dof}')
        if not (0.0 < self.forgetting <= 1.0):
            raise ValueError(f'forgetting must be in (0, 1], got {self.forgetting}')


@dataclass(frozen=True)
class FrameCovarianceFactor:
    """The factors applied to one frame's covariance (1 each: unchanged)."""

    variance: float
    correlation: float

    @property
    def total(self) -> float:
        """Return the factor the covariances were multiplied by."""
        return self.variance * self.correlation


class FrameCovariance:
    """Pooled pixel variance and residual correlation over frames; scales each frame's fit."""

    def __init__(self, config: FrameCovarianceConfig = FrameCovarianceConfig()) -> None:
        """Start with nothing pooled (factors 1)."""
        self.config = config
        self.monitor = ResidualCorrelation(config.consistency)
        self.reset()

    def reset(self) -> None:
        """Forget the pooled variance and the residual correlations."""
        self._rss = 0.0
        self._dof = 0.0
        self.monitor.reset()

    def report(self, estimate: PoseEstimate, points: np.ndarray, pixels: np.ndarray,
               variance_estimated: bool = True, pose_parameters: int = 6) -> tuple:
        """
        Return (estimate with honest covariances, FrameCovarianceFactor); pool the frame.

        ``points`` (n, 3) and ``pixels`` (n, 2) are what the estimate was solved from (its
        ``inliers`` mask selects the used ones). ``variance_estimated``: the fit scaled its
        covariance by its own s^2 (no detector sigmas given); with given sigmas only the
        correlation factor applies. ``pose_parameters``: the pose's unknowns in the fit (6;
        3 for planar motion's x, y, yaw). The residuals are the unweighted ones of the
        inliers (the fit's robust weights are near 1 on them).

        The factor is infinite when the frame's fit is exact (no spare equation, or
        residuals of zero): the caller must not publish that estimate.
        """
        inliers = np.asarray(estimate.inliers, dtype=bool)
        residual = project(points[inliers], estimate.rotation, estimate.translation,
                           estimate.intrinsics) - pixels[inliers]
        if not np.all(np.isfinite(residual)):
            return estimate, FrameCovarianceFactor(1.0, 1.0)
        free = pose_parameters + len(estimate.intrinsics_names)
        distortion = estimate.distortion
        if distortion is not None:
            # A lens solved in the division model had one coefficient free (published as a
            # rank-one plumb_bob pair).
            free += (len(distortion.solved_coefficients)
                     if distortion.solved_coefficients is not None
                     else len(distortion.covariance))
        dof = 2 * len(residual) - free
        rss = float(np.einsum('ij,ij->', residual, residual))
        own = rss / dof if dof > 0 else 0.0
        if variance_estimated and own <= EXACT_FIT_PX2:
            # The fit passes through its detections (e.g. a tag centre computed from its
            # corners, plus one point): they cannot measure its uncertainty.
            return estimate, FrameCovarianceFactor(math.inf, 1.0)
        variance = self._variance_factor(rss, dof) if variance_estimated else 1.0
        if own > EXACT_FIT_PX2:
            self.monitor.observe(points[inliers], residual / math.sqrt(own * variance))
        factor = FrameCovarianceFactor(variance, self._correlation_factor())
        if factor.total == 1.0:
            return estimate, factor
        return scaled(estimate, factor.total), factor

    def _correlation_factor(self) -> float:
        """Return 1 / (1 - rho_1) for the pooled lag-one correlation (1 when disabled)."""
        config = self.monitor.config
        if not config.enabled:
            return 1.0
        white = 1.0 - max(self.monitor.correlation, 0.0)
        return min(1.0 / white, config.max_inflation) if white > 0.0 else config.max_inflation

    def _variance_factor(self, rss: float, dof: int) -> float:
        """Return posterior s^2 / the frame's own s^2 (>= 1), then pool the frame."""
        lam = self.config.forgetting
        prior_dof = min(self._dof, self.config.prior_dof)
        factor = 1.0
        if prior_dof > 0.0:
            posterior = (prior_dof * self._rss / self._dof + rss) / (prior_dof + dof)
            factor = posterior / (rss / dof)
        self._rss = lam * self._rss + rss
        self._dof = lam * self._dof + dof
        return max(factor, 1.0)


def scaled(estimate: PoseEstimate, factor: float) -> PoseEstimate:
    """Return ``estimate`` with its pose, internals and distortion covariances times factor."""
    distortion = estimate.distortion
    if distortion is not None:
        distortion = replace(distortion, covariance=distortion.covariance * factor)
    return replace(estimate, covariance=estimate.covariance * factor,
                   intrinsics_covariance=estimate.intrinsics_covariance * factor,
                   distortion=distortion)


__all__ = ['EXACT_FIT_PX2', 'FrameCovariance', 'FrameCovarianceConfig', 'FrameCovarianceFactor',
           'scaled']
