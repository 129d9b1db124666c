"""
The tracker's settings: ``TrackerConfig``, and the motion and internals models it names.

What each setting means, its unit and why its default is what it is are in the
dataclass's docstring; how the filter uses them is in ``tracker``'s module docstring. The
settings are checked here, when a config is built, so a Tracker (or a RadialTracker)
never starts from one it cannot work with.
"""

from dataclasses import dataclass
import math
from typing import Optional

from .consistency import ConsistencyConfig
from ..candidate import Intrinsics
from ..internals_prior import DEFAULT_ASPECT_STD, InternalsPrior

MOTION_MODELS = ('constant_velocity', 'random_walk')
INTERNALS_MODELS = ('constant_rate', 'random_walk')


@dataclass(frozen=True)
class TrackerConfig:
    """
    Motion and internals models, gates and recovery settings of the Tracker.

    Defaults are set for a hand-held or robot camera at 10-60 Hz with detections good to
    about a pixel; on the simulator (orbit at 0.4 m/s, zoom by +-35 % over 10 s) they are
    several times the true accelerations, so the track never lags the motion. Each field:

    * ``motion_model``: 'constant_velocity' or 'random_walk' (see ``tracker``'s docstring).
    * ``linear_accel_noise``: sqrt of the white acceleration density, m/s^1.5 (0.5: the
      velocity may change by 0.5 m/s within a second, 1 sigma). Random walk: m/s^0.5.
    * ``angular_accel_noise``: the same for rotation, rad/s^1.5 (0.5 rad/s per second).
    * ``internals_model``: 'constant_rate' or 'random_walk'.
    * ``focal_noise``: relative zoom noise, 1/s^1.5 for constant rate (0.3: the zoom rate
      may change by 30 % of the focal length per second within a second), 1/s^0.5 for a
      random walk.
    * ``aspect_noise``: independent relative noise on fx and fy beyond the shared zoom
      (same units); aspect ratios barely change, so 0.1 % of ``focal_noise`` (3e-4).
    * ``principal_point_noise_px``: principal point noise, px/s^1.5 (px/s^0.5 walk); 0.5:
      a principal point moves little (a few px over a zoom range), and a small noise lets
      the track learn it from views of a plane and keep it.
    * ``max_principal_point_noise_px`` (4.0) and ``principal_point_noise_forgetting``
      (0.95, ~20 frames): with internals rates, the principal point's noise adapts between
      ``principal_point_noise_px`` and this bound by covariance matching on the rate's
      corrections (Mehra 1972; Mohamed & Schwarz 1999): q = mean(d^2 - (P_pred - P_post))
      / dt + q_used. A principal point that moves with a zoom (most zoom lenses) shows up
      as corrections larger than predicted where the frames fix it (landmarks off a
      plane) and raises the noise; on a wall, whose single views barely fix it, the
      corrections stay small and the noise low, so the track learns it over many views.
    * ``principal_point_zoom_forgetting`` (0.99, ~100 frames) and
      ``max_principal_point_zoom_coupling`` (0.05): many zoom lenses move the principal
      point with the zoom, u0 - u0_ref ~ kappa (fx - fx_ref) with |kappa| of 0.01 or so. With
      internals rates the tracker learns kappa for each axis by recursive least squares on
      its own rate estimates (kappa = sum(u0' fx') / sum(fx'^2), forgetting this factor,
      bounded by this maximum) and gives the principal point's rate kappa times the zoom's
      process noise, correlated with it, so the principal point follows the zoom as it
      moves. A principal point that stays put keeps kappa near 0 and changes nothing.
    * ``initial_speed_std`` (m/s), ``initial_angular_speed_std`` (rad/s),
      ``initial_focal_rate_std`` (relative, 1/s), ``initial_principal_point_rate_std_px``
      (px/s): the prior on the velocities and rates at a (re-)initialisation.
    * ``max_gap_s``: seconds without an accepted update after which the track is dropped
      and the next frame re-initialises by a cold start (1.0; the pipeline's
      ``lost_after_s``).
    * ``pixel_sigma_px``: the pixel noise when no per-landmark sigmas come; None (default)
      estimates it online; ``min_sigma_px`` floors the estimate; ``sigma_forgetting`` is
      the per-frame forgetting factor of the pooled estimate (0.98: ~50 frames).
      ``min_sigma_px`` is 0.15: below it the errors of real detections (landmark map, lens
      model) repeat from frame to frame, and fusing frames as if they were independent
      understates the covariance (the darien_wall sequence: 0.07 px estimated, NEES 7).
    * ``gate_probability``: chi2_2 quantile of the innovation / residual gate (0.999:
      3.7 sigma; a good landmark is dropped once in a thousand).
    * ``huber_sigmas``: Huber scale of the MAP solve in pixel sigmas (2.5).
    * ``nis_alpha``: false-alarm rate of the consistency (NIS) test per frame (1e-4).
    * ``min_inlier_share``: share of the landmarks that must be inliers (0.35).
    * ``min_update_landmarks``: fewest inliers for a tracking update (3: with the prior
      even three landmarks add information; the cold start needs ``min_init_landmarks``).
    * ``max_prediction_spread_px``: a landmark whose predicted pixel has a larger standard
      deviation (largest axis; nearly in the camera plane) is left out: the linearisation
      does not hold there (300 px: still admits every landmark after a released zoom).
    * ``release_focal_std`` (relative, 0.5) and ``release_principal_point_std_px`` (40):
      the internals prior after a detected change (covers a 2x zoom step).
    * ``min_init_landmarks`` (6), ``max_init_rms_px`` (2.5), ``max_init_position_std_m``
      (1.0), ``inlier_threshold_px`` (4.0): the gates of a cold start, as the pipeline's.
    * ``verify_every_s``: how often a cold start on the frame checks the track (1.0 s;
      one RANSAC solve per second): a wrong initialisation on a weak frame can stay
      self-consistent, and the check replaces it when the cold start explains more. A
      frame that fixes the camera by itself (Tracker._determined) settles it without one.
      ``confirm_frames``: the check also runs on this many frames after every
      (re-)initialisation (10), when a wrong start is most likely.
    * ``max_iterations`` (10) and ``tolerance`` (1e-2, in chi2 units of the predicted
      decrease: the last step is < 0.1 standard deviations) of the Gauss-Newton MAP solve.
    * ``image_size``, ``principal_point``, ``intrinsics``: as ``solve_pose`` takes them
      (model 'focal' / 'calibrated' hold values; ``image_size`` bounds the internals).
    * ``principal_point_std_px`` (None: 5 % of the image diagonal), ``aspect`` (fx / fy, 1)
      and ``aspect_std`` (0.02): the internals prior (``InternalsPrior``) around
      ``principal_point`` (default: the image centre) for models 'free', 'square' (its
      principal point) and 'focal'; without an image size or a principal point there is
      none, and a planar frame cannot start a track.
    * ``seed``: seeds the cold start's RANSAC (reset() re-seeds).
    """

    motion_model: str = 'constant_velocity'
    linear_accel_noise: float = 0.5
    angular_accel_noise: float = 0.5
    internals_model: str = 'constant_rate'
    focal_noise: float = 0.3
    aspect_noise: float = 0.0003
    principal_point_noise_px: float = 0.5
    max_principal_point_noise_px: float = 4.0
    principal_point_noise_forgetting: float = 0.95
    principal_point_zoom_forgetting: float = 0.99
    max_principal_point_zoom_coupling: float = 0.05
    initial_speed_std: float = 1.0
    initial_angular_speed_std: float = 1.0
    initial_focal_rate_std: float = 0.5
    initial_principal_point_rate_std_px: float = 0.5
    max_gap_s: float = 1.0
    pixel_sigma_px: Optional[float] = None
    min_sigma_px: float = 0.15
    sigma_forgetting: float = 0.98
    gate_probability: float = 0.999
    huber_sigmas: float = 2.5
    nis_alpha: float = 1e-4
    min_inlier_share: float = 0.35
    min_update_landmarks: int = 3
    max_prediction_spread_px: float = 300.0
    release_focal_std: float = 0.5
    release_principal_point_std_px: float = 40.0
    min_init_landmarks: int = 6
    max_init_rms_px: float = 2.5
    max_init_position_std_m: float = 1.0
    inlier_threshold_px: float = 4.0
    verify_every_s: float = 1.0
    confirm_frames: int = 10
    max_iterations: int = 10
    tolerance: float = 1e-2
    image_size: Optional[tuple] = None
    principal_point: Optional[tuple] = None
    intrinsics: Optional[Intrinsics] = None
    principal_point_std_px: Optional[float] = None
    aspect: float = 1.0
    aspect_std: float = DEFAULT_ASPECT_STD
    seed: int = 0
    # Reported covariances inflated for residuals correlated over frames (tracking.consistency).
    consistency: ConsistencyConfig = ConsistencyConfig()

    def __post_init__(self) -> None:
        """Refuse settings the filter cannot work with."""
        if self.motion_model not in MOTION_MODELS:
            raise ValueError(f'motion_model {self.motion_model!r} is not one of {MOTION_MODELS}')
        if self.internals_model not in INTERNALS_MODELS:
            raise ValueError(
                f'internals_model {self.internals_model!r} is not one of {INTERNALS_MODELS}')
        positive = ('linear_accel_noise', 'angular_accel_noise', 'initial_speed_std',
                    'initial_angular_speed_std', 'initial_focal_rate_std',
                    'initial_principal_point_rate_std_px', 'max_gap_s', 'min_sigma_px',
                    'huber_sigmas', 'release_focal_std', 'release_principal_point_std_px',
                    'max_init_rms_px', 'max_init_position_std_m', 'inlier_threshold_px',
                    'tolerance', 'verify_every_s')
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a positive number, got {value}')
        for name in ('focal_noise', 'aspect_noise', 'principal_point_noise_px',
                     'max_principal_point_zoom_coupling'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be a non-negative number, got {value}')
        if self.pixel_sigma_px is not None and not self.pixel_sigma_px > 0.0:
            raise ValueError(f'pixel_sigma_px must be positive, got {self.pixel_sigma_px}')
        if not (math.isfinite(self.max_principal_point_noise_px)
                and self.max_principal_point_noise_px >= self.principal_point_noise_px):
            raise ValueError('max_principal_point_noise_px must be at least '
                             'principal_point_noise_px')
        for name in ('sigma_forgetting', 'gate_probability', 'nis_alpha', 'min_inlier_share',
                     'principal_point_noise_forgetting', 'principal_point_zoom_forgetting'):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f'{name} must be inside (0, 1), got {value}')
        if self.min_update_landmarks < 1 or self.max_iterations < 1 or self.confirm_frames < 0:
            raise ValueError('min_update_landmarks and max_iterations must be at least 1, '
                             'confirm_frames at least 0')
        if self.min_init_landmarks < 4:
            raise ValueError(f'min_init_landmarks must be at least 4, got '
                             f'{self.min_init_landmarks}')
        if self.principal_point_std_px is not None and self.principal_point is None \
                and self.image_size is None:
            raise ValueError('principal_point_std_px needs principal_point or image_size '
                             '(the prior principal point is the image centre by default)')
        if self.aspect_std is None or self.aspect is None:
            raise ValueError('aspect and aspect_std must be numbers')
        InternalsPrior.from_settings(self.image_size, self.principal_point,
                                     self.principal_point_std_px, self.aspect, self.aspect_std)
