"""
Tracking mode: fuse frames over time to beat the single-frame Cramér-Rao bound.

A single frame with unknown internals is limited by its own CRB, dominated by the depth /
focal-length ambiguity. A robot camera moves smoothly and its internals change slowly (or
in steps, when it zooms), so information accumulates across frames.

Estimator: an iterated extended Kalman filter (IEKF). Each frame is a maximum a posteriori
(MAP) solve: Gauss-Newton on the Huber-weighted pixel residuals plus the motion-model
prediction as a quadratic prior,

    min_x  sum_i rho(|r_i(x)| / sigma_i) + (x [-] x_pred)^T P_pred^-1 (x [-] x_pred),

re-linearising the projection at every iterate (the IEKF is exactly Gauss-Newton on this
cost) until the pixels move as the linearisation predicts (then the next step could gain
less than ``tolerance``: usually one step from the prediction), and the posterior
covariance is the inverse of the posterior information J^T W J + P_pred^-1 at the last
linearisation. One frame's information is kept in the Gaussian prior, so the cost per
frame is constant (a few 20x20 solves).

State (error-state order; the first 6 + p entries are the order of ``cameras``):

* camera centre c in the world (m) and orientation: a rotation phi about the *world*
  axes applied on the left to the camera->world orientation (REP 103 order, as
  ``PoseEstimate.covariance``);
* the model's free internals (``CameraModel.pack`` order, pixels);
* ``motion_model='constant_velocity'`` (default): linear velocity v (m/s, world) and
  angular velocity w (rad/s, world axes) with white-noise acceleration of spectral
  density ``linear_accel_noise``^2 and ``angular_accel_noise``^2; ``'random_walk'``:
  no velocities, the pose diffuses with those densities (units m^2/s, rad^2/s);
* ``internals_model='constant_rate'`` (default): the internals' rates, with white-noise
  rate changes (a smooth zoom is a slowly varying rate); ``'random_walk'``: internals only.
  A zoom scales fx and fy together, so the focal noise is one shared relative zoom
  ``focal_noise * (fx, fy)`` plus a small independent aspect term; the principal point
  has its own ``principal_point_noise_px``. Principal point and aspect drift slowly (their
  noise is small), so views of a plane from different directions fix them over time
  (Zhang's calibration) while the focal length follows the zoom.
* Model 'focal' keeps all four internals in the state, as 'free': its principal point and
  square pixels are the mean of the internals prior, not facts, so a principal point off
  the image centre is learned rather than turned into a confidently wrong pose.

Cold start: the MAP fit of the frame and the internals prior (``InternalsPrior``:
``principal_point`` +- ``principal_point_std_px``, ``aspect`` +- ``aspect_std``; no prior
on the pose or the zoom), from the model's own solve_pose and, on a planar or thin layout,
the solve with the principal point held at the prior's (the lower MAP cost wins). A plane
gives what it can: 8 of the 10 unknowns, the prior the rest, and the covariance says so.

Process noise scales with the real time between stamps (dt from stamp_ns), so dropped
frames and irregular rates widen the prediction as they should; a gap longer than
``max_gap_s`` since the last accepted update drops the track.

Per frame: predict to the stamp; gate every landmark by its innovation Mahalanobis
distance (pixel noise + the prediction's spread through the Jacobian) at chi2_2
``gate_probability``; solve the MAP problem with Huber weights on the gated landmarks;
re-classify every landmark by its posterior residual (the correct residual covariance
sigma^2 I -/+ J_i P J_i^T for fitted / left-out points) and re-solve while the set changes.
The fit is consistent when enough landmarks are inliers, the internals are plausible and
the MAP cost at the optimum, which for a linear-Gaussian model is the normalised
innovation squared (NIS) of the frame, chi2 with 2 n_inliers dof, is below its
1 - ``nis_alpha`` quantile.

Change detection: a frame that fails that test is re-solved with the internals released
(their covariance inflated to ``release_focal_std`` / ``release_principal_point_std_px``,
their rates reset, cross-covariances dropped) from the same pose prediction: a zoom step is
absorbed on the frame it happens (``TrackResult.internals_released``). If that fails too,
the track is re-initialised by a ``solve_pose`` cold start (LO-RANSAC) on the frame
('reinitialised'); if that fails, the frame is 'rejected' (its result carries the motion
prediction, never the old pose, and must not be published).

Verification: a wrong cold start on a weak frame (near-coplanar landmarks plus a
mis-identified one) can stay self-consistent for a while, so on the ``confirm_frames``
frames after every (re-)initialisation and then every ``verify_every_s`` a cold start on
the frame checks the track: if the two disagree beyond their covariances (inflated, as the
published ones are, by the residuals' correlation: a lens misfit that one frame's fit
absorbs must not make a smoothed track look wrong) and the cold start explains more
landmarks, the track is re-initialised from it. Neither check needs a cold
start on a frame that determines the camera by itself: most landmarks inliers, spread in
depth (Tracker._determined); a wrong track leaves most landmarks unexplained.

Pixel noise: per-landmark ``sigmas`` are taken as known; without them sigma is estimated
online from the residuals of accepted frames, RSS / (2 n - tr(hat)) pooled with a
forgetting factor (``pixel_sigma_px`` fixes it instead).
"""

from dataclasses import dataclass, field, replace
import math
from typing import Optional, Tuple

import cv2
import numpy as np
from scipy.linalg.lapack import dposv as _dposv, dpotrf as _dpotrf, dpotri as _dpotri
from scipy.stats import chi2

from .config import TrackerConfig
from .consistency import ResidualCorrelation
from ..cameras import CameraModel, make_camera_model, project_with_jacobian, Projector
from ..candidate import Intrinsics
from ..errors import LocalizationError
from ..internals_prior import InternalsPrior
from ..pose import PoseEstimate, solve_pose
from ..ransac import ransac
from ..rotations import exp_so3, log_so3
from ..validation import (check_arrays, intrinsics_plausible, layout_rank, layout_spectrum,
                          thinness_without)

STATUSES = ('initialised', 'tracking', 'reinitialised', 'rejected')
_FOCAL_NAMES = ('fx', 'fy', 'f')
# The periodic verification is skipped on a frame whose landmarks are all inliers and whose
# NIS is below this chi2 quantile (a clean frame; see Tracker._track).
CLEAN_NIS_PROBABILITY = 0.99
# A Gauss-Newton step predicted to gain less than FINAL_STEP_DECREASE (chi2 units, half a
# standard deviation) and at most FINAL_STEP_RATE of the previous step's gain is applied on
# the linearised model without re-projecting: the quadratic convergence puts the next step
# orders of magnitude lower (measured on the simulator: 1e-5 after a median 0.08).
FINAL_STEP_DECREASE = 0.25
FINAL_STEP_RATE = 0.05
# A frame settles the periodic check by itself (Tracker._determined) when this share of its
# landmarks are inliers whose layout is this thick (smallest / largest singular value).
DETERMINED_INLIER_SHARE = 0.8
DETERMINED_THICKNESS = 0.1
# Most equations the pixel noise pooled over earlier frames counts for when a track's
# start weighs its own frame's residuals (``Tracker._map_start``): about two frames of
# four tags, as the frame-mode covariance's prior (``core.frame_covariance``).
START_PRIOR_DOF = 30.0
# A fitted landmark's hat block is kept below this share of its pixel variance, so that its
# residual covariance sigma^2 I - J_i P J_i^T stays positive (see _mahalanobis).
HAT_LIMIT = 0.99
# A bound on a Mahalanobis distance settles a landmark's gate when it is inside the gate by
# this factor (a relative margin far above rounding; see _below).
BOUND_MARGIN = 1.0 - 1e-9
# A cold start's MAP solve puts no prior on the pose or the zoom: these spreads (a
# kilometre, a thousand radians, 1000 x the focal length, 1e4 px for a principal point
# without InternalsPrior) only keep the information matrix positive definite.
UNINFORMED_POSITION_STD_M = 1e3
UNINFORMED_ANGLE_STD_RAD = 1e3
UNINFORMED_FOCAL_SPREAD = 1e3
UNINFORMED_PRINCIPAL_POINT_STD_PX = 1e4


@dataclass(frozen=True)
class TrackPrediction:
    """
    The motion model's prediction for a stamp: pose, internals and their covariances.

    ``covariance`` is 6x6 (c, phi) as ``PoseEstimate.covariance``; ``measured_covariance``
    is over (c, phi, internals), the block the pixels depend on.
    """

    stamp_ns: int
    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics
    covariance: np.ndarray
    intrinsics_covariance: np.ndarray
    measured_covariance: np.ndarray
    model: CameraModel

    @property
    def camera_position(self) -> np.ndarray:
        """Return the predicted camera centre in the world frame, -R^T t."""
        return -self.rotation.T @ self.translation

    def project(self, points_world: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return predicted pixels (n, 2) and their 2x2 covariances (n, 2, 2), pixels^2.

        The covariance is the prediction's spread only (J P J^T); add the detector noise
        sigma^2 I to gate detections.
        """
        points = np.asarray(points_world, dtype=float)
        n = len(points)
        predicted, _, jac = project_with_jacobian(points, self.rotation, self.camera_position,
                                                  self.model,
                                                  self.model.pack(self.intrinsics))
        spread = jac @ self.measured_covariance
        cov = np.empty((n, 2, 2))
        cov[:, 0, 0] = np.einsum('ij,ij->i', spread[:n], jac[:n])
        cov[:, 1, 1] = np.einsum('ij,ij->i', spread[n:], jac[n:])
        cov[:, 0, 1] = cov[:, 1, 0] = np.einsum('ij,ij->i', spread[:n], jac[n:])
        return predicted.reshape(2, n).T, cov


@dataclass
class TrackResult:
    """
    The tracker's estimate for one frame.

    ``status``: 'initialised' (first cold start after construction or reset()),
    'tracking' (a filter update), 'reinitialised' (a cold start after a gap, time going
    backwards or a failed update) or 'rejected' (the frame was not used: the pose fields
    hold the motion prediction for ``stamp_ns``, for display or gating only; do not
    publish). ``covariance`` is 6x6 (c, phi) in REP 103 order, marginalised over the
    internals, as ``PoseEstimate.covariance``. ``inliers`` flags the landmarks used.
    ``internals_released``: a change of the internals (zoom step) was detected on this
    frame. ``nis``: the MAP cost over its degrees of freedom (about 1 when consistent).
    Read-only by convention (a plain dataclass: one is built every frame).
    """

    stamp_ns: int
    status: str
    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics
    covariance: np.ndarray
    intrinsics_covariance: np.ndarray
    inliers: np.ndarray
    rms_px: float
    velocity: np.ndarray
    angular_velocity: np.ndarray
    sigma_px: float
    nis: float = float('nan')
    iterations: int = 0
    internals_released: bool = False
    cold_start: bool = False
    reason: str = ''
    model: str = 'free'
    intrinsics_names: Tuple[str, ...] = field(default=())

    @property
    def accepted(self) -> bool:
        """Return True when the frame updated the track (the pose may be published)."""
        return self.status != 'rejected'

    @property
    def camera_position(self) -> np.ndarray:
        """Return the camera centre in the world frame, -R^T t."""
        return -self.rotation.T @ self.translation

    @property
    def num_inliers(self) -> int:
        """Return the number of landmarks used by the update."""
        return int(np.count_nonzero(self.inliers))

    @property
    def flags(self) -> Tuple[str, ...]:
        """Return the names of the flags that are set (internals_released, cold_start)."""
        names = ('internals_released', 'cold_start')
        return tuple(name for name in names if getattr(self, name))

    def as_pose_estimate(self) -> PoseEstimate:
        """Return the estimate as a PoseEstimate (method 'tracking'), e.g. for FrameResult."""
        return PoseEstimate(self.rotation, self.translation, self.intrinsics, self.covariance,
                            self.intrinsics_covariance, self.inliers.copy(), self.rms_px,
                            self.iterations, False, (), self.model, 'tracking',
                            self.cold_start, self.reason or None,
                            'converged' if self.accepted else 'rejected',
                            self.intrinsics_names)


@dataclass
class _State:
    """The filter state at ``stamp_ns``: rotation matrix plus a vector for the rest."""

    stamp_ns: int
    rotation: np.ndarray
    vector: np.ndarray
    covariance: np.ndarray


@dataclass
class _Fit:
    """Outcome of one MAP solve."""

    rotation: np.ndarray
    vector: np.ndarray
    covariance: np.ndarray
    inliers: np.ndarray
    n_inliers: int
    cost: float
    rss: float
    hat_trace: float
    rms_px: float
    iterations: int
    # The residuals (u;v stacked, px) of the projector's pixels() at the optimum, when the
    # solve computed them there (None: project again).
    residuals: Optional[np.ndarray] = None


@dataclass
class _Start:
    """A cold start: its MAP fit, the cold solve it came from and the noise it measured."""

    fit: _Fit
    estimate: PoseEstimate
    nis: float
    pooled_rss: float
    pooled_dof: float


class Tracker:
    """
    Iterated-EKF camera tracker over pose, velocities, internals and their rates.

    ``update(stamp_ns, points_world, pixels, sigmas=None)`` takes one frame's matched
    landmarks (world points (n, 3), pixels (n, 2), optional per-landmark pixel sigmas) and
    returns a TrackResult, or None when there is no track and the frame cannot start one.
    """

    # The distortion of the cold solves (solve_pose's): the pinhole tracker's is 'none';
    # lens.RadialTracker solves with its radial terms.
    cold_distortion = 'none'

    def __init__(self, model: str = 'free', config: TrackerConfig = TrackerConfig()) -> None:
        """Build the state layout for the intrinsics ``model`` ('free', 'square', ...)."""
        self.config = config
        self.model_name = model
        # The cold solves use the model as named; the state carries every internal the
        # model could get wrong: 'focal' holds its principal point and square pixels as a
        # prior (InternalsPrior), not as facts, so the state is the free model's.
        self._start_model = make_camera_model(model, principal_point=config.principal_point,
                                              intrinsics=config.intrinsics,
                                              image_size=config.image_size)
        self.model = self._state_model(make_camera_model('free') if model == 'focal'
                                       else self._start_model)
        centre = config.principal_point
        if model == 'focal':
            centre = (self._start_model.fixed.u0, self._start_model.fixed.v0)
        self._prior = InternalsPrior.from_settings(
            config.image_size, centre, config.principal_point_std_px, config.aspect,
            config.aspect_std)
        p = self.model.n_internals
        self._p = p
        self._m = 6 + p
        nxt = self._m
        self._velocity = None
        self._omega = None
        if config.motion_model == 'constant_velocity':
            self._velocity = slice(nxt, nxt + 3)
            self._omega = slice(nxt + 3, nxt + 6)
            nxt += 6
        self._rates = None
        if config.internals_model == 'constant_rate' and p:
            self._rates = slice(nxt, nxt + p)
            nxt += p
        self._n = nxt
        self._internals = slice(6, 6 + p)
        self._focal = np.array([name in _FOCAL_NAMES for name in self.model.internal_names],
                               dtype=bool)
        self._gate = float(chi2.ppf(config.gate_probability, 2))
        self._nis_limits = {}
        self._healthy_limits = {}
        self._dt_cache = {}
        self._projectors = {}
        # Measures the lens and the map, not the track: kept across reset() (and shared by
        # the pipeline's trackers); consistency.reset() forgets it.
        self.consistency = ResidualCorrelation(config.consistency)
        self._prepare_process_model()
        self.reset()

    def _prepare_process_model(self) -> None:
        """Precompute the constant parts of the transition and of the process noise."""
        cfg = self.config
        m, n = self._m, self._n
        self._identity = np.eye(n)
        rows, cols = [], []
        pairs = []
        if self._velocity is not None:
            pairs += [(range(0, 3), self._velocity), (range(3, 6), self._omega)]
        if self._rates is not None:
            pairs.append((range(6, m), self._rates))
        for level, rate in pairs:
            rows += list(level)
            cols += list(range(rate.start, rate.stop))
        self._dt_entries = (np.array(rows), np.array(cols)) if rows else None
        # Spectral densities of the levels (c, phi, internals); a level with a rate gets
        # white-noise acceleration, one without a random walk (see _add_noise).
        level_density = np.zeros((m, m))
        level_density[0:3, 0:3] = cfg.linear_accel_noise ** 2 * np.eye(3)
        level_density[3:6, 3:6] = cfg.angular_accel_noise ** 2 * np.eye(3)
        self._level_density = level_density
        self._principal_density = np.where(self._focal, 0.0, cfg.principal_point_noise_px ** 2)
        # The principal point's level and rate entries, for its adaptive noise.
        self._pp_rows = None
        self._pp_flat: Optional[tuple] = None  # _pp_entries' cache
        centre = np.flatnonzero(~self._focal)
        if self._rates is not None and len(centre):
            self._pp_rows = (6 + centre, self._rates.start + centre)
        # Each principal point coordinate's focal length (u0: fx or f; v0: fy or f), for the
        # zoom coupling (principal_point_zoom_forgetting in TrackerConfig).
        self._zoom_pairs = None
        names = self.model.internal_names
        if self._rates is not None and cfg.max_principal_point_zoom_coupling > 0.0:
            pp, focal = [], []
            for axis, own in (('u0', 'fx'), ('v0', 'fy')):
                partner = own if own in names else 'f'
                if axis in names and partner in names:
                    pp.append(names.index(axis))
                    focal.append(names.index(partner))
            if pp:
                self._zoom_pairs = (np.array(pp), np.array(focal))
                # The coupled coordinates' level and rate rows, and their focal lengths'
                # level entries (_noise_gains puts kappa f there).
                self._coupled_rows = np.concatenate((6 + self._zoom_pairs[0],
                                                     self._rates.start
                                                     + self._zoom_pairs[0])).tolist()
                self._coupled_sources = np.concatenate((6 + self._zoom_pairs[1],
                                                        6 + self._zoom_pairs[1])).tolist()
                # Each pair's (principal point rate, focal rate) entries in the state.
                self._zoom_rate_pairs = [(self._rates.start + i, self._rates.start + j)
                                         for i, j in zip(pp, focal)]
        # Where the focal lengths' noise goes: their levels (and rates) in the state. The
        # selector copies each focal length onto its level and rate entries (see
        # _focal_noise_pattern).
        focal_indices = np.flatnonzero(self._focal) + 6
        self._focal_rows = None
        if len(focal_indices):
            rows = focal_indices.tolist()
            sources = focal_indices.tolist()
            if self._rates is not None:
                rows += (focal_indices - 6 + self._rates.start).tolist()
                sources += focal_indices.tolist()
            self._focal_rows = rows
            self._focal_selector = np.zeros((n, n))
            self._focal_selector[rows, sources] = 1.0
        first_rated = 0 if self._velocity is not None else 6
        last_rated = m if self._rates is not None else 6
        if self._velocity is None and self._rates is None:
            self._noise_rated = None
        else:
            self._noise_rated = (slice(first_rated, last_rated),
                                 slice(m, m + last_rated - first_rated))
        walk = [i for i in range(m) if not first_rated <= i < last_rated] \
            if self._noise_rated is not None else list(range(m))
        self._noise_walk = slice(walk[0], walk[-1] + 1) if walk else None

    # -- public API ------------------------------------------------------------------------

    @property
    def tracking(self) -> bool:
        """Return whether a track exists."""
        return self._state is not None

    @property
    def start_failure(self) -> str:
        """Return why the last cold start on a frame did not start a track ('' if it did)."""
        return self._start_failure

    @property
    def sigma_px(self) -> float:
        """Return the pixel noise in use (the online estimate unless configured)."""
        if self.config.pixel_sigma_px is not None:
            return float(self.config.pixel_sigma_px)
        if self._sigma_dof > 0.0:
            return max(math.sqrt(self._sigma_rss / self._sigma_dof), self.config.min_sigma_px)
        return 1.0

    def reset(self) -> None:
        """Forget the track, the noise estimate and the clock; re-seed the cold start."""
        self._state: Optional[_State] = None
        self._latest_ns: Optional[int] = None
        self._sigma_rss = 0.0
        self._sigma_dof = 0.0
        self._pp_density = self.config.principal_point_noise_px ** 2
        self._zoom_sums = np.zeros((2, len(self._zoom_pairs[0]))) if self._zoom_pairs else None
        self._propagation = None
        self._ever_initialised = False
        self._drop_reason = ''
        self._start_failure = ''
        self._cold_failure = ''
        self._verified_ns = 0
        self._since_init = 0
        self._rng = np.random.default_rng(self.config.seed)

    def predict(self, stamp_ns: int) -> Optional[TrackPrediction]:
        """
        Return the motion prediction at ``stamp_ns``, or None when it would be stale.

        None: no track, ``stamp_ns`` before the track's last update, or further than
        ``max_gap_s`` after it.
        """
        state = self._state
        if state is None:
            return None
        dt = (int(stamp_ns) - state.stamp_ns) * 1e-9
        if dt < 0.0 or dt > self.config.max_gap_s:
            return None
        rotation, vector, covariance = self._propagate(state, dt)
        # Kept for an update at this stamp (association by prediction, then the update):
        # it propagates the same state by the same dt. What is returned here are copies.
        self._propagation = (state, dt, self._pp_density, (rotation, vector, covariance))
        m = self._m
        return TrackPrediction(int(stamp_ns), rotation.copy(), -rotation @ vector[0:3],
                               self.model.unpack(vector[self._internals]),
                               covariance[:6, :6].copy(),
                               covariance[6:m, 6:m].copy(), covariance[:m, :m].copy(),
                               self.model)

    def update(self, stamp_ns: int, points_world: np.ndarray, pixels: np.ndarray,
               sigmas: Optional[np.ndarray] = None, *,
               checked: bool = False) -> Optional[TrackResult]:
        """
        Fuse one frame; return its TrackResult, or None when no pose can be given.

        Raises the refusals of ``check_arrays`` for malformed inputs (shapes, NaN); bad
        content (too few landmarks, outliers, a failed solve) never raises. ``checked``:
        the caller vouches for what check_arrays checks (float (n, 3) points and (n, 2)
        pixels, finite; sigmas None or (n,) finite and positive), as the pipeline does for
        its DetectionFrames and validated map, and the check is skipped.
        """
        stamp_ns = int(stamp_ns)
        if checked and len(points_world):
            points, pix, sig = points_world, pixels, sigmas
        elif len(np.asarray(points_world)) == 0:
            points = np.zeros((0, 3))
            pix = np.zeros((0, 2))
            sig = None
        else:
            points, pix, sig = check_arrays(points_world, pixels, sigmas)
        reason = ''
        if self._latest_ns is not None and stamp_ns < self._latest_ns:
            self._state = None
            reason = 'time went backwards: track re-initialised'
        self._latest_ns = stamp_ns
        state = self._state
        if state is not None and (stamp_ns - state.stamp_ns) * 1e-9 > self.config.max_gap_s:
            gap = (stamp_ns - state.stamp_ns) * 1e-9
            self._state = None
            reason = f'no update for {gap:.2f} s > max_gap_s: track re-initialised'
        if self._state is None:
            # The reason a track was dropped stays until a cold start succeeds.
            self._drop_reason = reason or self._drop_reason
            result = self._initialise(stamp_ns, points, pix, sig, self._drop_reason)
            if result is not None:
                self._drop_reason = ''
            return result
        return self._track(stamp_ns, points, pix, sig)

    # -- tracking --------------------------------------------------------------------------

    def _variances(self, sigmas: Optional[np.ndarray], n: int) -> np.ndarray:
        if sigmas is not None:
            return np.square(sigmas)
        return np.full(n, self.sigma_px ** 2)

    def _track(self, stamp_ns: int, points: np.ndarray, pixels: np.ndarray,
               sigmas: Optional[np.ndarray]) -> TrackResult:
        state = self._state
        cfg = self.config
        n = len(points)
        dt = (stamp_ns - state.stamp_ns) * 1e-9
        kept, self._propagation = self._propagation, None
        if kept is not None and kept[0] is state and kept[1] == dt and \
                kept[2] == self._pp_density:
            rotation, vector, covariance = kept[3]
        else:
            rotation, vector, covariance = self._propagate(state, dt)
        predicted = _State(stamp_ns, rotation, vector, covariance)
        if n < cfg.min_update_landmarks:
            return self._rejected(predicted, n, f'{n} landmarks < min_update_landmarks '
                                  f'{cfg.min_update_landmarks}')
        variances = self._variances(sigmas, n)
        fit, why = self._checked_fit(predicted, points, pixels, variances)
        released = False
        if fit is None:
            fit, why_released = self._checked_fit(self._released(predicted), points, pixels,
                                                  variances)
            released = fit is not None
            if fit is None:
                why = f'{why}; with internals released: {why_released}'
        if fit is None:
            result = self._cold(stamp_ns, points, pixels, sigmas, 'reinitialised',
                                f'tracking update failed ({why}): re-initialised')
            if result is not None:
                return result
            return self._rejected(predicted, n, f'tracking update failed ({why}) and the '
                                  f'cold start did not pass its gates ({self._start_failure})')
        if sigmas is None and not released:
            self._pool_sigma(fit.rss * self.sigma_px ** 2,
                             2.0 * fit.n_inliers - fit.hat_trace)
        if not released:
            self._match_principal_noise(predicted, fit, dt)
            self._learn_zoom_coupling(fit)
        self._state = _State(stamp_ns, fit.rotation, fit.vector, fit.covariance)
        self._since_init += 1
        self._observe_residuals(points, pixels, variances, fit)
        # The periodic check is skipped while the frame is clean (every landmark an inlier
        # and the NIS unremarkable): a cold start can then neither explain more landmarks
        # nor fit markedly better. It is due on the first frame after that which is not.
        # A frame that determines the camera settles a due check (or a confirmation)
        # without a cold start: a wrong track leaves most landmarks unexplained.
        if (self._since_init <= cfg.confirm_frames
                or ((stamp_ns - self._verified_ns) * 1e-9 >= cfg.verify_every_s
                    and not self._clean(fit, n))):
            self._verified_ns = stamp_ns
            if not self._determined(fit, points):
                result = self._verify(stamp_ns, points, pixels, sigmas)
                if result is not None:
                    return result
        dof = max(2 * fit.n_inliers, 1)
        return self._result(self._state, 'tracking', fit.inliers, fit.rms_px, fit.cost / dof,
                            fit.iterations, released, False,
                            'internals released (change detected)' if released else '')

    def _observe_residuals(self, points, pixels, variances, fit: _Fit) -> None:
        """Pool the fit's whitened inlier residuals into the correlation monitor."""
        if fit.residuals is not None:
            residual = fit.residuals.reshape(2, len(points)).T
        else:
            predicted, _, _ = self._projector(points).pixels(fit.rotation, fit.vector)
            residual = predicted.reshape(2, len(points)).T - pixels
        self.consistency.observe(points, residual / np.sqrt(variances)[:, None],
                                 fit.inliers if fit.n_inliers < len(points) else None)

    def _match_principal_noise(self, predicted: _State, fit: _Fit, dt: float) -> None:
        """Adapt the principal point's rate noise to its corrections (covariance matching)."""
        if self._pp_rows is None or dt <= 0.0:
            return
        cfg = self.config
        # The mean over the coordinates of correction^2 - (P_pred - P_post), in floats.
        after, before = fit.vector, predicted.vector
        shrunk, spread = fit.covariance, predicted.covariance
        total = 0.0
        rates = self._pp_rows[1].tolist()
        for index in rates:
            correction = after.item(index) - before.item(index)
            total += correction * correction - (spread.item(index, index)
                                                - shrunk.item(index, index))
        sample = total / len(rates) / dt + self._pp_density
        lam = cfg.principal_point_noise_forgetting
        density = lam * self._pp_density + (1.0 - lam) * sample
        self._pp_density = min(max(density, cfg.principal_point_noise_px ** 2),
                               cfg.max_principal_point_noise_px ** 2)

    def _clean(self, fit: _Fit, n: int) -> bool:
        """Return whether every landmark is an inlier and the NIS is below its 99 % point."""
        n_in = int(np.count_nonzero(fit.inliers))
        if n_in < n:
            return False
        limit = self._healthy_limits.get(n_in)
        if limit is None:
            limit = self._healthy_limits[n_in] = float(chi2.ppf(CLEAN_NIS_PROBABILITY,
                                                                2 * n_in))
        return fit.cost <= limit

    def _determined(self, fit: _Fit, points: np.ndarray) -> bool:
        """
        Return whether the fit's inliers pin the camera down: no other pose can explain more.

        A wrong track stays self-consistent only on a weak frame (near-coplanar landmarks,
        which leave the projection nearly ambiguous). The camera (even with all four
        internals free: the DLT) is unique given six or more landmarks in general 3-D
        position, so when at least DETERMINED_INLIER_SHARE of the landmarks, and twice
        ``min_init_landmarks``, are inliers spread in depth (the smallest singular value of
        their centred positions at least DETERMINED_THICKNESS of the largest), the inliers
        alone fix the pose and a cold start would find the same one.
        """
        inliers = fit.inliers
        n_in = int(np.count_nonzero(inliers))
        if (n_in < DETERMINED_INLIER_SHARE * len(points)
                or n_in < 2 * self.config.min_init_landmarks):
            return False
        # Spread in depth by more than two landmarks (see thinness_without: one or two off
        # a plane fix free internals whatever their ids).
        return thinness_without(points[inliers]) >= DETERMINED_THICKNESS ** 2

    def _verify(self, stamp_ns, points, pixels, sigmas) -> Optional[TrackResult]:
        """
        Check the track against a cold start on this frame; re-initialise if it loses.

        A wrong (re-)initialisation on a weak frame can stay self-consistent for a while.
        The track loses when the two positions differ beyond chi2_3 at 1 - nis_alpha
        (both covariances, times the residuals' correlation factor of tracking.consistency;
        the cold start's is its MAP start's, with the internals prior)
        and the cold start explains more landmarks within ``inlier_threshold_px`` (or as
        many with a 20 % lower RMS, when its inliers are spread in depth: a thin layout fits
        a wrong pose as well). Returns the re-initialised result, or None when the track
        stands.
        """
        cfg = self.config
        state = self._state
        start = self._start(points, pixels, sigmas)
        if start is None:
            return None
        cold = start.fit
        difference = cold.vector[0:3] - state.vector[0:3]
        # Both covariances treat the frames' residuals as independent; where they repeat
        # (the lens or map misfit a real camera leaves), both are too small by the same
        # factor as the published covariance (tracking.consistency).
        spread = self.consistency.inflation() * (state.covariance[:3, :3]
                                                 + cold.covariance[:3, :3])
        try:
            distance = float(difference @ np.linalg.solve(spread, difference))
        except np.linalg.LinAlgError:
            return None
        if distance <= float(chi2.ppf(1.0 - cfg.nis_alpha, 3)):
            return None
        track_count, track_rms = self._explained(state.rotation, state.vector[0:3],
                                                 state.vector[self._internals], points, pixels)
        cold_count, cold_rms = self._explained(cold.rotation, cold.vector[0:3],
                                               cold.vector[self._internals], points, pixels)
        # A lower RMS on as many landmarks counts only when the cold start's inliers fix
        # the pose: on a thin layout (see thinness_without) a wrong pose fits them as well.
        if cold_count > track_count or (
                cold_count == track_count and cold_rms < 0.8 * track_rms
                and thinness_without(points[cold.inliers])
                >= DETERMINED_THICKNESS ** 2):
            return self._cold(stamp_ns, points, pixels, sigmas, 'reinitialised',
                              f'a cold start explains {cold_count} landmarks, the track '
                              f'{track_count}: re-initialised', start.estimate)
        return None

    def _explained(self, rotation, position, params, points, pixels) -> Tuple[int, float]:
        """Return (landmarks within inlier_threshold_px, their RMS px) for a camera."""
        predicted, depth, _ = project_with_jacobian(points, rotation, position, self.model,
                                                    params)
        n = len(points)
        error2 = (predicted[:n] - pixels[:, 0]) ** 2 + (predicted[n:] - pixels[:, 1]) ** 2
        good = (depth > 0.0) & (error2 < self.config.inlier_threshold_px ** 2)
        count = int(np.count_nonzero(good))
        return count, float(np.sqrt(error2[good].mean())) if count else float('inf')

    def _checked_fit(self, prior: _State, points, pixels, variances):
        """Return (fit, '') when the MAP solve passes the consistency tests, else (None, why)."""
        cfg = self.config
        n = len(points)
        fit = self._solve(prior, points, pixels, variances)
        if fit is None:
            return None, 'the solve put landmarks behind the camera or did not converge'
        n_in = fit.n_inliers
        if n_in < cfg.min_update_landmarks or n_in < cfg.min_inlier_share * n:
            return None, f'only {n_in} of {n} landmarks are inliers'
        limit = self._nis_limits.get(n_in)
        if limit is None:
            limit = self._nis_limits[n_in] = float(chi2.ppf(1.0 - cfg.nis_alpha, 2 * n_in))
        if not fit.cost <= limit:
            return None, f'NIS {fit.cost:.1f} > {limit:.1f} (chi2, {2 * n_in} dof)'
        intrinsics = self.model.unpack(fit.vector[self._internals])
        if not intrinsics_plausible(intrinsics, cfg.image_size, pixels):
            return None, f'implausible internals {intrinsics}'
        return fit, ''

    def _pool_sigma(self, rss: float, dof: float) -> None:
        """Pool a frame's residual sum (px^2) and its degrees of freedom into sigma."""
        if self.config.pixel_sigma_px is not None or dof <= 0.0:
            return
        lam = self.config.sigma_forgetting
        self._sigma_rss = lam * self._sigma_rss + rss
        self._sigma_dof = lam * self._sigma_dof + dof

    def _solve(self, prior: _State, points: np.ndarray, pixels: np.ndarray,
               variances: np.ndarray) -> Optional[_Fit]:
        """Gate, MAP-solve, re-classify and re-solve until the inlier set settles."""
        m = self._m
        n = len(points)
        information = _information(prior.covariance)
        if information is None:
            return None
        project = self._projector(points)
        predicted, depth, jac_t = project(prior.rotation, prior.vector)
        observed = np.ascontiguousarray(pixels.T).ravel()
        spread, diagonal = _spread(jac_t, prior.covariance[:m, :m])
        blocks = None
        # Gate on the innovation; a landmark whose predicted pixel is very uncertain (nearly
        # in the camera plane) is beyond the linearisation and is left out as well.
        # A block's trace bounds its largest eigenvalue: while every trace is below a limit,
        # no landmark's eigenvalue needs computing. And r^T (sigma^2 I + B)^-1 r is at most
        # |r|^2 / sigma^2: while that is inside the gate for every landmark, so is each
        # Mahalanobis distance, and none needs computing either.
        max_spread2 = self.config.max_prediction_spread_px ** 2
        unclamped = HAT_LIMIT * float(variances.min())  # the hat limit, at its lowest
        innovation = predicted - observed
        if _below(innovation, variances, self._gate):
            inliers = depth > 0.0
        else:
            blocks = _blocks_of(spread, jac_t, diagonal)
            inliers = ((depth > 0.0)
                       & (_mahalanobis(innovation, blocks, variances, +1) < self._gate))
        if not (diagonal[:n] + diagonal[n:]).max() < max_spread2:
            if blocks is None:
                blocks = _blocks_of(spread, jac_t, diagonal)
            inliers &= _largest(blocks) < max_spread2
        rotation, vector = prior.rotation, prior.vector
        fit = None
        iterations = 0
        # The first pass starts at the prediction, whose projection is already at hand.
        projected = (predicted, depth, jac_t)
        for _ in range(4):
            n_in = int(np.count_nonzero(inliers))
            if n_in < 1:
                return None
            every = n_in == n
            base = inliers / variances
            solved = self._gauss_newton(prior, information, rotation, vector, project,
                                        observed, variances, inliers, every, base, projected)
            projected = None
            if solved is None:
                return None
            rotation, vector, covariance, res, jac_t, depth, cost, rss, its, measured = solved
            iterations += its
            spread, diagonal = _spread(jac_t, covariance[:m, :m])
            traces = diagonal[:n] + diagonal[n:]
            largest_trace = traces.max()
            largest = None
            settled = False
            if not (largest_trace < max_spread2 and largest_trace < unclamped):
                blocks = _blocks_of(spread, jac_t, diagonal)
                largest = _largest(blocks)
            elif every:
                # A fitted landmark's r^T (sigma^2 I - B)^-1 r is at most |r|^2 / (sigma^2 -
                # tr B) (B's eigenvalues are below its trace, below sigma^2 here): while that
                # is inside the gate for every landmark, every one stays an inlier.
                settled = _below(res, variances - traces, self._gate)
            if settled:
                new_inliers = inliers
            elif every:  # every landmark was fitted, so each is in front (the solve checks)
                if largest is None:
                    blocks = _blocks_of(spread, jac_t, diagonal)
                statistic = _mahalanobis(res, blocks, variances, -1, largest,
                                         clamp=largest is not None)
                new_inliers = statistic < self._gate
            else:
                if largest is None:
                    blocks = _blocks_of(spread, jac_t, diagonal)
                statistic = _mahalanobis(res, blocks, variances, -1, largest,
                                         clamp=largest is not None)
                statistic = np.where(inliers, statistic,
                                     _mahalanobis(res, blocks, variances, +1))
                new_inliers = (statistic < self._gate) & (depth > 0.0)
            if largest is not None:
                new_inliers &= largest < max_spread2
            # Traces of the inliers' hat blocks and their squared residuals (px^2).
            hat_trace = float(traces @ base)
            if every:
                squares = float(res @ res)
            else:
                both = np.concatenate((inliers, inliers))
                squares = float(res[both] @ res[both])
            fit = _Fit(rotation, vector, covariance, inliers.copy(), n_in, cost, rss,
                       hat_trace, math.sqrt(squares / n_in), iterations,
                       res if measured else None)
            if (np.count_nonzero(new_inliers) == n if every
                    else np.array_equal(new_inliers, inliers)):
                break
            inliers = new_inliers
        return fit

    def _projector(self, points: np.ndarray) -> '_WorldProjector':
        """Return a projector for the frame's points, reusing the buffers of one as long."""
        projector = self._projectors.get(len(points))
        if projector is None:
            if len(self._projectors) >= 16:
                self._projectors.clear()
            projector = self._projectors[len(points)] = self._new_projector(points)
        else:
            projector.bind(points)
        return projector

    def _new_projector(self, points: np.ndarray) -> '_WorldProjector':
        """Return a new projector for the frame's points (a subclass's camera model's)."""
        return _WorldProjector(points, self.model, self._internals)

    def _state_model(self, pinhole: CameraModel) -> CameraModel:
        """Return the camera model the state carries (a subclass adds lens distortion)."""
        return pinhole

    def _gauss_newton(self, prior: _State, information: np.ndarray, rotation: np.ndarray,
                      vector: np.ndarray, project, observed: np.ndarray,
                      variances: np.ndarray, inliers: np.ndarray, every: bool,
                      base: np.ndarray, projected=None):
        """
        Minimise the Huber pixel cost + the prior; return the optimum and its covariance.

        Steps are halved until the cost decreases. A step predicted to gain less than
        ``tolerance`` (chi2 units) is the last one and is applied on the linearised model
        (the error left is second order in a step of < 0.1 standard deviations); so is a
        step predicted to gain less than FINAL_STEP_DECREASE when the iterations converge
        fast (at most FINAL_STEP_RATE of the previous step's gain): the step after it would
        be far below the tolerance. So is a full step whose true residuals (a projection
        without Jacobian) are within ``tolerance`` chi2 of the linearised ones: at the
        step's Huber weights, the gain of any further step is bounded by that difference.
        The weights are those at the start of the step, so such a stop after one step is
        one reweighted step from the prediction, not the converged Huber optimum (the
        few landmarks near the Huber corner may move across it); bench.tracking's
        accuracy and NEES figures agree with and without this stop to within their noise.
        ``project`` is the frame's _WorldProjector; Jacobians are transposed, (m, 2 n).
        ``every``: all landmarks are inliers; ``base``: inliers / variances.
        ``projected``: its output at (rotation, vector), when already computed.
        """
        cfg = self.config
        m = self._m
        n = len(variances)
        scale_k = cfg.huber_sigmas
        scale_k2 = scale_k * scale_k
        prior_vector = prior.vector
        prior_rotation = prior.rotation
        zero = np.zeros(len(prior_vector))
        if every:
            columns = None
            base_in = np.concatenate((base, base))
        else:
            index = np.flatnonzero(inliers)
            columns = np.concatenate((index, index + n))
            base_in = np.concatenate((base[index], base[index]))

        def evaluate(rot, vec, projection=None):
            pred, depth, jac_t = project(rot, vec) if projection is None else projection
            res = pred - observed
            intact = True  # res holds the projection's residuals (none pushed away)
            if not depth.min() > 0.0:
                front = depth > 0.0
                if not (front.all() if every else front[inliers].all()):
                    return None
                behind = ~front
                res[np.concatenate((behind, behind))] = 1e6
                intact = False
            squares = res * res
            s2 = (squares[:n] + squares[n:]) / variances
            plain = s2.max() <= scale_k2
            if plain:  # every residual inside the Huber corner: least squares
                rho, w2 = s2, base_in
            else:
                weight = scale_k / np.maximum(np.sqrt(s2), scale_k)
                rho = weight * (2.0 - weight) * s2
                weight *= base
                w2 = (np.concatenate((weight, weight)) if every
                      else np.concatenate((weight[index], weight[index])))
            data_cost = float(rho.sum()) if every else float(rho[inliers].sum())
            if rot is prior_rotation and vec is prior_vector:  # at the prediction itself
                return res, jac_t, depth, w2, zero, zero, data_cost, plain, intact
            err = vec - prior_vector
            err[3:6] = _rotation_error(rot.T @ prior_rotation)
            pulled = information @ err
            return (res, jac_t, depth, w2, err, pulled, data_cost + float(err @ pulled), plain,
                    intact)

        current = evaluate(rotation, vector, projected)
        if current is None:
            return None
        res, jac_t, depth, w2, err, pulled, cost, plain, _ = current
        # Whether res is the residual of project.pixels at (rotation, vector) (the
        # correlation monitor's, see _observe_residuals) rather than of the Jacobian's
        # projection or of the linearised model.
        measured = False
        final_hessian = None
        iterations = 0
        previous = 0.0
        for iterations in range(1, cfg.max_iterations + 1):
            if every:
                jac_in, res_in = jac_t, res
            else:
                jac_in, res_in = jac_t[:, columns], res[columns]
            jw = jac_in * w2
            hessian = information.copy()
            hessian[:m, :m] += jw @ jac_in.T
            descent = -pulled  # minus the gradient
            descent[:m] -= jw @ res_in
            step = _spd_solve(hessian, descent)
            if step is None:
                return None
            decrease = float(step @ descent)
            if decrease < cfg.tolerance or (decrease < FINAL_STEP_DECREASE
                                            and decrease <= FINAL_STEP_RATE * previous):
                vector = vector + step
                vector[3:6] = 0.0
                rotation = rotation @ exp_so3(-step[3:6])
                res = res + step[:m] @ jac_t
                measured = False
                err = err + step
                pulled = None  # information @ err is computed below
                if plain:  # unit weights at this Jacobian: the posterior information
                    final_hessian = hessian
                break
            scale = 1.0
            for _ in range(8):
                scaled = step if scale == 1.0 else scale * step
                new_vector = vector + scaled
                new_vector[3:6] = 0.0
                new_rotation = rotation @ exp_so3(-scaled[3:6])
                trial = evaluate(new_rotation, new_vector, project.pixels(new_rotation,
                                                                          new_vector))
                if trial is not None and trial[6] <= cost + 1e-9 * max(cost, 1.0):
                    break
                scale *= 0.5
            else:
                break
            rotation, vector = new_rotation, new_vector
            if scale == 1.0:
                # The pixels moved as the linearised model said they would (to within
                # ``tolerance`` chi2): at these weights the next step would gain less than
                # that (the hat matrix is at most I), so the step is the last one and the
                # Jacobian at the start of it stands, as for a final linear step.
                miss = trial[0] - (res + step[:m] @ jac_t)
                if not every:
                    miss = miss[columns]
                if float(np.square(miss) @ trial[3]) < cfg.tolerance:
                    if plain:
                        final_hessian = hessian
                    res, _, depth, w2, err, pulled, cost, plain, measured = trial
                    break
            res, _, depth, w2, err, pulled, cost, plain, measured = trial
            jac_t = project(rotation, vector)[2]
            previous = decrease
        # Posterior information with the plain (non-robust) weights of the inliers.
        if every:
            jac_in, res_in = jac_t, res
        else:
            jac_in, res_in = jac_t[:, columns], res[columns]
        hessian = final_hessian
        if hessian is None:
            hessian = information.copy()
            hessian[:m, :m] += (jac_in * base_in) @ jac_in.T
        try:
            covariance = _inverse(hessian)
        except np.linalg.LinAlgError:
            return None
        rss = float(np.square(res_in) @ base_in)
        prior_cost = float(err @ (information @ err if pulled is None else pulled))
        return (rotation, vector, covariance, res, jac_t, depth, rss + prior_cost, rss,
                iterations, measured)

    def _propagate(self, state: _State, dt: float):
        """Return (rotation, vector, covariance) predicted dt seconds ahead."""
        transition, constant_noise, focal_pattern = self._dt_terms(dt)
        # Levels advance by their rates; the rotation is carried by the matrix, so phi stays 0.
        vector = transition @ state.vector
        rotation = state.rotation
        if self._velocity is not None:
            vector[3:6] = 0.0
            turn = exp_so3(state.vector[self._omega] * dt)
            rotation = rotation @ turn.T
            transition = transition.copy()
            transition[3:6, 3:6] = turn
        covariance = transition @ state.covariance @ transition.T
        covariance += constant_noise
        if self._pp_rows is not None:
            extra = self._pp_density - self.config.principal_point_noise_px ** 2
            if extra > 0.0:
                # White-noise acceleration of that density on the principal point (as
                # _add_noise): its (level, level), (level, rate), (rate, level) and
                # (rate, rate) entries, in one indexed add (they are distinct entries).
                entries, count = self._pp_entries(len(covariance))
                covariance.flat[entries] += np.repeat(
                    [extra * dt ** 3 / 3.0, extra * dt ** 2 / 2.0, extra * dt ** 2 / 2.0,
                     extra * dt], count)
        if focal_pattern is not None:
            gains = self._noise_gains(vector)
            covariance += focal_pattern * np.multiply.outer(gains, gains)
        covariance += covariance.T
        covariance *= 0.5
        return rotation, vector, covariance

    def _pp_entries(self, n: int) -> tuple:
        """Return (flat indices in an (n, n) covariance, count) of _propagate's pp entries."""
        cached = self._pp_flat
        if cached is None or cached[0] is not self._pp_rows or cached[1] != n:
            level, rate = self._pp_rows
            entries = np.concatenate((level * n + level, level * n + rate, rate * n + level,
                                      rate * n + rate))
            cached = self._pp_flat = (self._pp_rows, n, entries, len(level))
        return cached[2], cached[3]

    def _learn_zoom_coupling(self, fit: _Fit) -> None:
        """Update kappa's least-squares sums with the fit's principal point and focal rates."""
        if self._zoom_pairs is None:
            return
        lam = self.config.principal_point_zoom_forgetting
        vector = fit.vector
        (cross, power), sums = self._zoom_sums.tolist(), self._zoom_sums
        for k, (pp, focal) in enumerate(self._zoom_rate_pairs):
            pp_rate, focal_rate = vector.item(pp), vector.item(focal)
            sums[0, k] = lam * cross[k] + pp_rate * focal_rate
            sums[1, k] = lam * power[k] + focal_rate * focal_rate

    def _zoom_coupling(self) -> np.ndarray:
        """Return kappa for each coupled principal point coordinate (0 before any data)."""
        return np.array(self._zoom_kappa())

    def _zoom_kappa(self) -> list:
        """Return kappa (floats) for each coupled coordinate: cross / power, bounded."""
        bound = self.config.max_principal_point_zoom_coupling
        cross, power = self._zoom_sums.tolist()
        return [min(max(c / p if p > 0.0 else 0.0, -bound), bound)
                for c, p in zip(cross, power)]

    def _noise_gains(self, vector: np.ndarray) -> np.ndarray:
        """
        Return g with the zoom part of the process noise = pattern * g g^T (_dt_terms).

        g holds each focal length f on its level and rate entries and, for a principal point
        coordinate the zoom moves (principal_point_zoom_forgetting in TrackerConfig), kappa
        times its focal length on its own: the zoom noise (focal_noise, relative) moves a
        focal length's rate by f w, and a coordinate coupled by kappa by kappa f w. Zero
        elsewhere (and for kappa 0: a principal point that stays put).
        """
        gains = self._focal_selector @ vector
        if self._zoom_pairs is not None:
            kappa = self._zoom_kappa()
            if any(kappa):
                for row, source, coupling in zip(self._coupled_rows, self._coupled_sources,
                                                 kappa + kappa):
                    gains[row] = coupling * vector.item(source)
        return gains

    def _dt_terms(self, dt: float) -> tuple:
        """
        Return the transition, the state-independent noise and the focal-noise pattern.

        The transition lacks its rotation block; the pattern is _focal_noise_pattern's. All
        depend on dt alone; frames at a steady rate share them, so they are cached (the
        cache is cleared when irregular stamps fill it).
        """
        cached = self._dt_cache.get(dt)
        if cached is not None:
            return cached
        if len(self._dt_cache) >= 64:
            self._dt_cache.clear()
        transition = self._identity.copy()
        if self._dt_entries is not None:
            transition[self._dt_entries] = dt
        density = self._level_density.copy()
        if self._p:
            density[self._internals, self._internals] = np.diag(self._principal_density)
        cached = self._dt_cache[dt] = (transition, self._noise(density, dt),
                                       self._focal_noise_pattern(dt))
        return cached

    def _focal_noise_pattern(self, dt: float) -> Optional[np.ndarray]:
        """
        Return M with the zoom (focal) part of the process noise over dt = M * g g^T.

        The zoom noise scales with f: its spectral density over the focal lengths is
        focal_noise^2 f f^T (one shared relative zoom) + aspect_noise^2 diag(f^2); with
        rates it enters the (level, rate) blocks as kron([[dt^3/3, dt^2/2], [dt^2/2, dt]],
        D), else as D dt (_add_noise). With g = _noise_gains(x) (each focal length on its
        level and rate entries) that is M * g g^T, M holding kron(C, zoom + aspect I).
        The principal point's share of the zoom (kappa f on its entries of g, see
        _noise_gains) is focal_noise^2 kron(C, h h^T) over the internals, h the internals'
        entries of g: M holds focal_noise^2 C on every internals pair but the focal pairs.
        None when the model estimates no focal length.
        """
        if self._focal_rows is None:
            return None
        cfg = self.config
        k = int(np.count_nonzero(self._focal))
        coefficients = (np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
                        if self._rates is not None else np.array([[dt]]))
        block = np.kron(coefficients, cfg.focal_noise ** 2 * np.ones((k, k))
                        + cfg.aspect_noise ** 2 * np.eye(k))
        pattern = np.zeros((self._n, self._n))
        if self._zoom_pairs is not None:
            q = cfg.focal_noise ** 2
            p = self._p
            level, rate = slice(6, 6 + p), self._rates
            for rows, cols, c in ((level, level, dt ** 3 / 3.0), (level, rate, dt ** 2 / 2.0),
                                  (rate, level, dt ** 2 / 2.0), (rate, rate, dt)):
                pattern[rows, cols] = q * c
        pattern[np.ix_(self._focal_rows, self._focal_rows)] = block
        return pattern

    def _noise(self, density: np.ndarray, dt: float) -> np.ndarray:
        """Return the process covariance over dt for level spectral densities (m x m)."""
        q = np.zeros((self._n, self._n))
        if self._noise_rated is not None:
            level, rate = self._noise_rated
            _add_noise(q, level, rate, density[level, level], dt)
        if self._noise_walk is not None:
            walk = self._noise_walk
            _add_noise(q, walk, None, density[walk, walk], dt)
        return q

    def _released(self, prior: _State) -> _State:
        """Return the prediction with the internals (and their rates) released."""
        cfg = self.config
        covariance = prior.covariance.copy()
        vector = prior.vector.copy()
        params = vector[self._internals]
        focal = np.where(self._focal, params, 0.0)
        block = cfg.release_focal_std ** 2 * np.outer(focal, focal)
        block += np.diag((0.05 * focal) ** 2)
        block += np.diag(np.where(self._focal, 0.0, cfg.release_principal_point_std_px ** 2))
        released = [self._internals] + ([self._rates] if self._rates is not None else [])
        for part in released:
            covariance[part, :] = 0.0
            covariance[:, part] = 0.0
        covariance[self._internals, self._internals] = block
        if self._rates is not None:
            vector[self._rates] = 0.0
            covariance[self._rates, self._rates] = self._initial_rates(params)
        return _State(prior.stamp_ns, prior.rotation, vector, covariance)

    def _initial_rates(self, params: np.ndarray) -> np.ndarray:
        cfg = self.config
        focal = np.where(self._focal, params, 0.0)
        block = cfg.initial_focal_rate_std ** 2 * np.outer(focal, focal)
        block += np.diag((0.01 * cfg.initial_focal_rate_std * focal) ** 2)
        block += np.diag(np.where(self._focal, 0.0,
                                  cfg.initial_principal_point_rate_std_px ** 2))
        return block

    # -- (re-)initialisation ---------------------------------------------------------------

    def start_from(self, stamp_ns: int, points_world: np.ndarray, pixels: np.ndarray,
                   estimate: PoseEstimate,
                   sigmas: Optional[np.ndarray] = None) -> Optional[TrackResult]:
        """Start (or restart) the track from an estimate of this frame, e.g. a seeded solve."""
        points, pix, sig = check_arrays(points_world, pixels, sigmas)
        self._latest_ns = int(stamp_ns)
        status = 'reinitialised' if self._ever_initialised else 'initialised'
        return self._cold(int(stamp_ns), points, pix, sig, status, 'seeded', estimate)

    def _initialise(self, stamp_ns, points, pixels, sigmas, reason) -> Optional[TrackResult]:
        status = 'reinitialised' if self._ever_initialised else 'initialised'
        return self._cold(stamp_ns, points, pixels, sigmas, status, reason)

    def _init_gate_failure(self, estimate: PoseEstimate) -> str:
        """Return which start gate a cold solve fails ('' when it passes them all)."""
        cfg = self.config
        if estimate.num_inliers < cfg.min_init_landmarks:
            return f'{estimate.num_inliers} inliers < min_init_landmarks {cfg.min_init_landmarks}'
        if not estimate.rms_px <= cfg.max_init_rms_px:
            return f'residual {estimate.rms_px:.2f} px > max_init_rms_px {cfg.max_init_rms_px:g}'
        if estimate.ambiguous:
            return estimate.ambiguity_reason(cfg.inlier_threshold_px)
        return ''

    def _cold(self, stamp_ns, points, pixels, sigmas, status, reason,
              estimate: Optional[PoseEstimate] = None) -> Optional[TrackResult]:
        """Start the track from a cold start that passes the gates, else None."""
        start = self._start(points, pixels, sigmas, estimate)
        if start is None:
            return None
        if start.pooled_dof > 0.0:
            self._pool_sigma(start.pooled_rss, start.pooled_dof)
        self._state = _State(stamp_ns, start.fit.rotation, start.fit.vector,
                             start.fit.covariance)
        self._ever_initialised = True
        self._verified_ns = stamp_ns
        self._since_init = 0
        return self._result(self._state, status, start.fit.inliers, start.fit.rms_px,
                            start.nis, start.fit.iterations, False, True, reason)

    def _start(self, points, pixels, sigmas,
               estimate: Optional[PoseEstimate] = None) -> Optional['_Start']:
        """
        Return the state a cold start on the frame gives, or None when none passes the gates.

        The state is the MAP estimate of pose and internals from this frame alone and the
        internals prior (InternalsPrior; the pose and the zoom carry no prior), started from
        the cold solves of ``_cold_solves`` (or ``estimate``): the best MAP cost wins. With
        the prior a plane gives what it can: a pose whose covariance holds the spread of
        the principal point and aspect that one view cannot fix.
        """
        cfg = self.config
        n = len(points)
        needed = max(cfg.min_init_landmarks, self._start_model.min_landmarks)
        if n < needed:
            self._start_failure = f'{n} landmarks < {needed} a cold start needs'
            return None
        self._cold_failure = ''
        estimates = [estimate] if estimate is not None else self._cold_solves(points, pixels,
                                                                              sigmas)
        best = None
        failures = [] if estimates else [self._cold_failure or 'no cold solve on the frame']
        for candidate in estimates:
            failure = self._init_gate_failure(candidate)
            if failure:
                failures.append(failure)
                continue
            start = self._map_start(points, pixels, sigmas, candidate)
            # A start the position gate refuses does not compete (a held-point solve that
            # drops the few landmarks off a plane can cost less and determine nothing).
            if start is None:
                failures.append('the start from the cold solve did not converge')
                continue
            std = math.sqrt(max(np.max(np.diag(start.fit.covariance)[:3]), 0.0))
            if std > cfg.max_init_position_std_m:
                failures.append(f'position std {std:.2f} m > max_init_position_std_m '
                                f'{cfg.max_init_position_std_m:g}')
                continue
            if best is None or start.fit.cost < best.fit.cost:
                best = start
        if best is not None and sigmas is None and cfg.pixel_sigma_px is None and \
                self._sigma_dof > 0.0:
            weighed = self._map_start(points, pixels, sigmas, best.estimate, weigh_own=True)
            if weighed is not None:
                std = math.sqrt(max(np.max(np.diag(weighed.fit.covariance)[:3]), 0.0))
                if std > cfg.max_init_position_std_m:
                    failures.append(f'position std {std:.2f} m > max_init_position_std_m '
                                    f"{cfg.max_init_position_std_m:g} at the frame's own "
                                    'pixel noise')
                    best = None
                else:
                    best = weighed
        self._start_failure = '' if best is not None else '; '.join(dict.fromkeys(failures))
        return best

    def _map_start(self, points, pixels, sigmas, estimate: PoseEstimate,
                   weigh_own: bool = False) -> Optional['_Start']:
        """
        Return the MAP start from one cold solve, or None when the solve fails.

        ``weigh_own``: with the pixel noise pooled from earlier frames, re-solve at the
        posterior noise of the pool and this frame's residuals when that is larger.
        """
        cfg = self.config
        n = len(points)
        inliers = np.asarray(estimate.inliers, dtype=bool)
        n_in = int(np.count_nonzero(inliers))
        params = self.model.pack(estimate.intrinsics)
        prior_vector = np.zeros(self._n)
        prior_vector[0:3] = estimate.camera_position
        prior_vector[self._internals] = params
        information = np.zeros((self._n, self._n))
        information[0:6, 0:6] = np.diag([UNINFORMED_POSITION_STD_M ** -2] * 3
                                        + [UNINFORMED_ANGLE_STD_RAD ** -2] * 3)
        if self._p:
            names = self.model.internal_names
            if self._prior is not None:
                prior_vector[self._internals] = self._prior.mean(names, params)
                information[self._internals, self._internals] = self._prior.information(
                    names, params)
            focal = np.where(self._focal, np.abs(params), 0.0)
            information[self._internals, self._internals] += np.diag(
                np.where(self._focal, (UNINFORMED_FOCAL_SPREAD * focal + 1e-9) ** -2.0,
                         UNINFORMED_PRINCIPAL_POINT_STD_PX ** -2.0))
        # Velocities and rates: their initial prior, independent of the frame.
        if self._velocity is not None:
            information[self._velocity, self._velocity] = \
                cfg.initial_speed_std ** -2 * np.eye(3)
            information[self._omega, self._omega] = \
                cfg.initial_angular_speed_std ** -2 * np.eye(3)
        if self._rates is not None:
            information[self._rates, self._rates] = np.linalg.inv(self._initial_rates(params))
        rotation = np.asarray(estimate.rotation, dtype=float)
        prior = _State(0, rotation, prior_vector, np.zeros((self._n, self._n)))
        start_vector = prior_vector.copy()
        start_vector[self._internals] = params
        given = sigmas is not None or cfg.pixel_sigma_px is not None
        known = given or self._sigma_dof > 0.0
        if not known and 2 * n_in - self._start_model.n_parameters < 1:
            return None  # an exact fit: nothing tells the pixel noise, nor any misfit
        variances = self._variances(sigmas, n) if known else np.ones(n)
        project = self._projector(points)
        observed = np.ascontiguousarray(pixels.T).ravel()
        solved = None
        pooled_rss = pooled_dof = 0.0
        for _ in range(2):
            every = n_in == n
            base = inliers / variances
            solved = self._gauss_newton(prior, information, rotation, start_vector, project,
                                        observed, variances, inliers, every, base)
            if solved is None:
                return None
            if given:
                break
            # Unknown pixel noise: estimate it from this fit (RSS over the residual degrees
            # of freedom, 2 n - tr(hat)) and solve again with it, so the prior weighs right.
            # With a noise pooled from earlier frames (``weigh_own``, the chosen start
            # only, so that the starts' costs compared at one noise) the frame still
            # counts when it fits worse: the posterior of a prior of at most
            # START_PRIOR_DOF equations at the pooled noise and this frame's residuals (a
            # start fitting its frame to 0.66-0.90 px against a pooled 0.15-0.18 px, real
            # stairs, every id hidden, 7.5 Hz, is that much less sure).
            if known and not weigh_own:
                break
            rss, hat = self._residual_dof(solved, inliers, base)
            if hat >= 2.0 * n_in:
                if known:
                    break
                return None
            own = rss / (2.0 * n_in - hat)
            if known:
                prior_dof = min(self._sigma_dof, START_PRIOR_DOF)
                sigma2 = (prior_dof * variances[0] + rss) / (prior_dof + 2.0 * n_in - hat)
                if sigma2 <= variances[0]:
                    break
            else:
                sigma2 = max(own, cfg.min_sigma_px ** 2)
                pooled_rss, pooled_dof = rss, 2.0 * n_in - hat
            variances = np.full(n, sigma2)
            given = True
        rotation, vector, covariance, res, _, depth, cost, rss, its, _ = solved
        if not (np.all(np.isfinite(covariance)) and depth[inliers].min() > 0.0):
            return None
        both = np.concatenate((inliers, inliers))
        rms = math.sqrt(float(res[both] @ res[both]) / max(n_in, 1))
        fit = _Fit(rotation, vector, covariance, inliers.copy(), n_in, cost, rss, 0.0, rms,
                   its + estimate.iterations)
        dof = max(2 * n_in - self.model.n_parameters, 1)
        return _Start(fit, estimate, float(rss) / dof, pooled_rss, pooled_dof)

    def _residual_dof(self, solved, inliers, base) -> Tuple[float, float]:
        """Return a MAP solve's inlier residual sum (px^2) and the trace of its hat matrix."""
        _, _, covariance, res, jac_t, _, _, _, _, _ = solved
        m = self._m
        blocks = _blocks(jac_t, covariance[:m, :m])
        both = np.concatenate((inliers, inliers))
        return float(res[both] @ res[both]), float((blocks[0] + blocks[1]) @ base)

    def _cold_solves(self, points, pixels, sigmas) -> list:
        """
        Return the cold solves that start the MAP search on the frame (at most two).

        The model's own solve (solve_pose), unless the landmarks are coplanar and the model
        cannot see them; and, for a model with a free principal point on a thin layout
        (near-coplanar: thickness below DETERMINED_THICKNESS), the solve with the principal
        point held at the prior's and the focal length free: there a free solve can land
        far from the prior, and the MAP cost decides.
        """
        found = []
        rank = layout_rank(points)
        if rank == 3 or self._start_model.survives_coplanar:
            estimate = self._cold_solve(points, pixels, sigmas, self.model_name, None)
            if estimate is not None:
                found.append(estimate)
        if self._prior is not None and not self._start_model.survives_coplanar and rank >= 2:
            small, _, large = layout_spectrum(points)[2]
            # Also when a solve's inliers are spread off a plane by two landmarks or fewer.
            if rank == 2 or small < DETERMINED_THICKNESS ** 2 * large or any(
                    thinness_without(points[e.inliers]) < DETERMINED_THICKNESS ** 2
                    for e in found):
                estimate = self._cold_solve(points, pixels, sigmas, 'focal',
                                            self._prior.principal_point)
                if estimate is not None:
                    found.append(estimate)
        return found

    def _cold_solve(self, points, pixels, sigmas, model: str,
                    principal_point) -> Optional[PoseEstimate]:
        """
        Return solve_pose's cold start on the frame with ``model``, or None.

        If it refuses the whole set (a mis-identified landmark behind the camera can stop
        its all-point refinement), retry on the inliers of a plain LO-RANSAC; the inlier
        mask is mapped back to the frame's landmarks.
        """
        cfg = self.config
        if principal_point is None:
            principal_point = cfg.principal_point
        options = {'model': model, 'image_size': cfg.image_size,
                   'principal_point': principal_point, 'intrinsics': cfg.intrinsics,
                   'inlier_threshold_px': cfg.inlier_threshold_px,
                   'distortion': self.cold_distortion,
                   'hold_principal_point': True}  # the MAP start below holds nothing
        try:
            return solve_pose(points, pixels, sigmas=sigmas, rng=self._rng, **options)
        except LocalizationError as error:
            self._cold_failure = str(error)
        solver = make_camera_model(model, principal_point=principal_point,
                                   intrinsics=cfg.intrinsics, image_size=cfg.image_size)
        try:
            found = ransac(points, pixels, solver, threshold_px=cfg.inlier_threshold_px,
                           rng=self._rng, image_size=cfg.image_size, sigmas=sigmas)
            keep = found.inliers
            if np.count_nonzero(keep) < cfg.min_init_landmarks:
                return None
            estimate = solve_pose(points[keep], pixels[keep],
                                  sigmas=None if sigmas is None else sigmas[keep],
                                  rng=self._rng, **options)
        except LocalizationError:
            return None
        inliers = np.zeros(len(points), dtype=bool)
        inliers[np.flatnonzero(keep)[estimate.inliers]] = True
        return replace(estimate, inliers=inliers)

    # -- results ---------------------------------------------------------------------------

    def _result(self, state: _State, status: str, inliers, rms_px, nis, iterations,
                released, cold, reason) -> TrackResult:
        m = self._m
        rotation = state.rotation.copy()
        vector = state.vector
        zero = np.zeros(3)
        velocity = vector[self._velocity].copy() if self._velocity is not None else zero
        omega = vector[self._omega].copy() if self._velocity is not None else zero
        # The filter fuses frames as independent; errors repeating over frames are not
        # averaged down: the reported covariance is inflated (tracking.consistency).
        inflation = self.consistency.inflation()
        return TrackResult(state.stamp_ns, status, rotation, -rotation @ vector[0:3],
                           self.model.unpack(vector[self._internals]),
                           inflation * state.covariance[:6, :6],
                           inflation * state.covariance[6:m, 6:m],
                           np.asarray(inliers, dtype=bool).copy(), float(rms_px), velocity,
                           omega, self.sigma_px, float(nis), int(iterations), bool(released),
                           bool(cold), reason, self.model_name, self.model.internal_names)

    def _rejected(self, predicted: _State, n: int, reason: str) -> TrackResult:
        return self._result(predicted, 'rejected', np.zeros(n, dtype=bool), float('nan'),
                            float('nan'), 0, False, False, reason)


def _add_noise(q: np.ndarray, level: slice, rate: Optional[slice], density: np.ndarray,
               dt: float) -> None:
    """Add white-noise-acceleration (rate given) or random-walk noise over dt to q."""
    if rate is None:
        q[level, level] += density * dt
        return
    q[level, level] += density * (dt ** 3 / 3.0)
    q[level, rate] += density * (dt ** 2 / 2.0)
    q[rate, level] += density * (dt ** 2 / 2.0)
    q[rate, rate] += density * dt


def _inverse(matrix: np.ndarray) -> np.ndarray:
    """Return the inverse of a symmetric positive-definite matrix (Cholesky), symmetrised."""
    factor, info = _dpotrf(matrix, lower=1, clean=0, overwrite_a=0)
    if info != 0:
        raise np.linalg.LinAlgError('matrix is not positive definite')
    inverse, info = _dpotri(factor, lower=1, overwrite_c=1)
    if info != 0:
        raise np.linalg.LinAlgError('matrix is singular')
    # dpotri fills the lower triangle (of a Fortran-ordered array): mirror it onto the upper
    # one, in place, through the C-ordered transpose.
    return cv2.completeSymm(np.ascontiguousarray(inverse.T), False)


def _information(covariance: np.ndarray) -> Optional[np.ndarray]:
    """
    Return covariance^-1 (Cholesky, by OpenCV), or None when it is not positive definite.

    Symmetric to rounding only (about 1e-18 relative): fine for the prior information,
    which is only multiplied and handed to a solver that reads one triangle.
    """
    ok, inverse = cv2.invert(covariance, flags=cv2.DECOMP_CHOLESKY)
    return inverse if ok else None


def _spd_solve(matrix: np.ndarray, rhs: np.ndarray) -> Optional[np.ndarray]:
    """Return matrix^-1 rhs (Cholesky; LU when not positive definite), None when singular."""
    _, solution, info = _dposv(matrix, rhs)
    if info == 0:
        return solution
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return None


class _WorldProjector:
    """
    One frame's projection with the transposed Jacobian in the (c, phi) columns.

    Wraps cameras.Projector (buffers built once per frame): returns (u;v stacked (2n,),
    depths (n,), J^T (6 + p, 2n)) for the pose (R world->camera, state vector holding c and
    the internals), the columns of project_with_jacobian, transposed.
    """

    def __init__(self, points: np.ndarray, model: CameraModel, internals: slice) -> None:
        """Build the projector for the frame's (n, 3) world points."""
        self._projector = Projector(np.ascontiguousarray(points.T), model)
        self._internals = internals
        self._n2 = 2 * len(points)
        self._source = points

    def bind(self, points: np.ndarray) -> None:
        """Project another frame's (n, 3) points, as many as before, with the same buffers."""
        if points is self._source and not points.flags.writeable and points.flags.owndata:
            return  # the same read-only points (the pipeline's matched map positions)
        self._projector.points_t = np.ascontiguousarray(points.T)
        self._source = points

    def pixels(self, rotation: np.ndarray, vector: np.ndarray):
        """Return (predicted, depth, None): the projection alone, without its Jacobian."""
        cam = rotation @ (self._projector.points_t - vector[0:3, None])
        fx, fy, u0, v0 = self._projector.model.expand(vector[self._internals])
        predicted = cam[:2] / cam[2]
        predicted[0] *= fx
        predicted[0] += u0
        predicted[1] *= fy
        predicted[1] += v0
        return predicted.ravel(), cam[2], None

    def __call__(self, rotation: np.ndarray, vector: np.ndarray):
        """Return (predicted, depth, J^T) at the pose and internals of ``vector``."""
        translation = -(rotation @ vector[0:3])
        predicted, depth, jac_t = self._projector(rotation, translation,
                                                  vector[self._internals])
        # d/d(c, phi) = d/d(tau, omega) (-R, -R): on the transposed rows, -R^T applied.
        pose = jac_t[0:6].reshape(2, 3, self._n2)
        jac_t[0:6] = np.matmul(-rotation.T, pose).reshape(6, self._n2)
        return predicted, depth, jac_t


def _rotation_error(relative: np.ndarray):
    """Return log(relative) (a rotation vector, 3 numbers), by the series below 0.1 rad."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = relative.tolist()
    x, y, z = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    sine2 = x * x + y * y + z * z
    if sine2 < 1e-2 and r00 + r11 + r22 > 1.0:
        # |axis| = sin(theta); theta / sin(theta) = 1 + s^2 / 6 + 3 s^4 / 40 + ...
        scale = 1.0 + sine2 / 6.0 + 0.075 * sine2 * sine2
        return [x * scale, y * scale, z * scale]
    return log_so3(relative)


def _blocks(jac_t: np.ndarray, covariance: np.ndarray):
    """Return the entries (uu, vv, uv) of every landmark's 2x2 block J_i P J_i^T, px^2."""
    spread, diagonal = _spread(jac_t, covariance)
    return _blocks_of(spread, jac_t, diagonal)


def _spread(jac_t: np.ndarray, covariance: np.ndarray):
    """Return (P J^T, the diagonal of J P J^T: every landmark's uu then vv entries)."""
    spread = covariance @ jac_t
    return spread, (spread * jac_t).sum(axis=0)


def _blocks_of(spread: np.ndarray, jac_t: np.ndarray, diagonal: np.ndarray):
    """Return _blocks' (uu, vv, uv) from _spread's (P J^T, diagonal)."""
    n = jac_t.shape[1] // 2
    return diagonal[:n], diagonal[n:], (spread[:, :n] * jac_t[:, n:]).sum(axis=0)


def _below(residuals: np.ndarray, variances: np.ndarray, gate: float) -> bool:
    """
    Return whether |r_i|^2 / variance_i is inside the gate for every landmark, with margin.

    The margin (BOUND_MARGIN, relative) keeps a bound that is within rounding of the gate
    from deciding for a distance that might be on its other side.
    """
    n = len(variances)
    squares = residuals * residuals
    return bool(((squares[:n] + squares[n:]) / variances).max() < gate * BOUND_MARGIN)


def _largest(blocks) -> np.ndarray:
    """Return the largest eigenvalue of every 2x2 block (uu, vv, uv)."""
    a, b, c = blocks
    return 0.5 * (a + b) + np.sqrt(0.25 * (a - b) ** 2 + c * c)


def _mahalanobis(residuals: np.ndarray, blocks, variances: np.ndarray, sign: float,
                 largest: Optional[np.ndarray] = None, clamp: bool = True) -> np.ndarray:
    """
    Return r_i^T (sigma_i^2 I + sign J_i P J_i^T)^-1 r_i per landmark.

    ``blocks`` are the (uu, vv, uv) entries of J_i P J_i^T. ``sign`` +1: a prediction (or a
    landmark left out of the fit); -1: a fitted landmark, whose own measurement pulled the
    estimate towards it (its hat block is kept below HAT_LIMIT so the covariance stays
    positive; ``clamp`` False: the caller knows every block is below it already).
    ``largest``: _largest(blocks), when already computed.
    """
    n = len(variances)
    a, b, c = blocks
    if sign < 0 and not clamp:
        vuu, vvv, vuv = variances - a, variances - b, -c
    elif sign < 0:
        if largest is None:
            largest = _largest(blocks)
        shrink = np.maximum(-1.0, (-HAT_LIMIT * variances) / np.maximum(largest, 1e-300))
        vuu, vvv, vuv = variances + shrink * a, variances + shrink * b, shrink * c
    else:
        vuu, vvv, vuv = variances + a, variances + b, c
    ru, rv = residuals[:n], residuals[n:]
    return ((vvv * ru - (vuv + vuv) * rv) * ru + vuu * rv * rv) / (vuu * vvv - vuv * vuv)


__all__ = ['Tracker', 'TrackPrediction', 'TrackResult', 'STATUSES']
