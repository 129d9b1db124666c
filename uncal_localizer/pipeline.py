"""
The localizer pipeline: one detection frame in, one gated pose estimate out (ROS-free).

The live node and the offline replay both drive this object, so their results agree.
"""

from dataclasses import dataclass, field, replace
import math
import time
from typing import Optional

import numpy as np

from .anonymous import (anonymous_index, AnonymousAssociator, Association,
                        frame_mode_variance, METHOD_NONE, MIN_INDEX_INLIERS)
from .core.association.index import InvariantIndex
from .core.association.lens_memory import lens_spread_px, LensMemory
from .core.cameras import make_camera_model
from .core.cameras.fisheye import FISHEYE_DISTORTIONS, FisheyeIntrinsics
from .core.cameras.radial import project as project_distorted
from .core.cameras.radial import RadialIntrinsics
from .core.candidate import Candidate, Intrinsics
from .core.errors import DegenerateConfigurationError, LocalizationError
from .core.frame_covariance import FrameCovariance
from .core.internals_prior import InternalsPrior
from .core.pose import PoseEstimate, solve_pose
from .core.pose_radial import flag_pinhole, RADIAL_FLAG
from .core.tracking import Tracker, TrackerConfig
from .core.tracking.lens import LensNoise, RadialTracker
from .core.validation import free_layout_thickness, MIN_FREE_THICKNESS
from .detections.anonymous import MixedDetections
from .detections.frame import DetectionFrame
from .detections.tag_centres import derived_centres, map_tags
from .lens import lens_from_parameters, LensCorrection
from .maps.landmark_map import LandmarkMap

DISTORTION_CHOICES = ('none', 'radial1', 'radial2', 'auto', 'fisheye1', 'fisheye2', 'fisheye3')
# ``fixed_lens``: the tracker's process noise of the internals and lens coefficients, as a
# share of the zoom-lens defaults (TrackerConfig, LensNoise). A lens that neither zooms nor
# refocuses is then learned over the whole track instead of over a few seconds.
FIXED_LENS_NOISE = 0.1
# While a pinhole track runs with distortion to estimate (auto on a lens the cold start
# found undistorted), the radial-pattern test runs on the track's estimate this often.
LENS_CHECK_NS = 1_000_000_000
STATE_INITIALISING = 'initialising'
STATE_TRACKING = 'tracking'
STATE_LOST = 'lost'
EXACT_FIT_REASON = ('the fit passes exactly through its detections (too few independent '
                    'ones: a tag centre computed from its corners is not one), so they '
                    'cannot measure its uncertainty')
# What a solve may raise on bad content: a refusal, or arithmetic trouble on degenerate
# input, which is a refusal too, never a crash.
REFUSALS = (LocalizationError, ArithmeticError, np.linalg.LinAlgError)
# Frame mode: the models whose free internals a (nearly) flat layout does not fix.
THIN_LAYOUT_MODELS = ('free', 'square')


@dataclass(frozen=True)
class PipelineConfig:
    """Solver choice and the gates a pose must pass before it is published."""

    model: str = 'free'
    mode: str = 'tracking'
    motion: str = 'free'
    camera_in_base: Optional[np.ndarray] = None
    inlier_threshold_px: float = 4.0
    min_inliers: int = 6
    max_rms_px: float = 2.5
    max_position_std_m: float = 1.0
    prediction_gate_px: float = 40.0
    max_principal_point_offset: float = 0.2
    max_aspect_deviation: float = 0.1
    warm_start_max_age_s: float = 0.5
    lost_after_s: float = 1.0
    image_size: Optional[tuple] = None
    principal_point: Optional[tuple] = None
    intrinsics: Optional[Intrinsics] = None
    principal_point_std_px: Optional[float] = None
    aspect: float = 1.0
    aspect_std: float = 0.02
    seed: int = 0
    distortion: str = 'none'
    distortion_model: str = 'plumb_bob'
    distortion_coefficients: tuple = ()
    anonymous_time_budget_s: float = 2.0
    anonymous_max_clutter_share: float = 0.4
    fixed_lens: bool = False

    def __post_init__(self) -> None:
        """Refuse settings no gate can work with."""
        if self.model not in ('free', 'square', 'focal', 'calibrated'):
            raise ValueError(f"model '{self.model}' is not one of free, square, focal, "
                             'calibrated')
        positive = {'inlier_threshold_px': self.inlier_threshold_px,
                    'max_rms_px': self.max_rms_px,
                    'max_position_std_m': self.max_position_std_m,
                    'max_principal_point_offset': self.max_principal_point_offset,
                    'max_aspect_deviation': self.max_aspect_deviation,
                    'warm_start_max_age_s': self.warm_start_max_age_s,
                    'lost_after_s': self.lost_after_s,
                    'anonymous_time_budget_s': self.anonymous_time_budget_s}
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive number, got {value}')
        if self.model == 'calibrated' and self.intrinsics is None:
            raise ValueError('model calibrated needs the camera internals: set the '
                             'intrinsics parameter to [fx, fy, u0, v0]')
        if self.mode not in ('tracking', 'frame'):
            raise ValueError(f"mode '{self.mode}' is not one of tracking, frame")
        if self.motion not in ('free', 'planar'):
            raise ValueError(f"motion '{self.motion}' is not one of free, planar")
        if self.motion == 'planar' and self.camera_in_base is None:
            raise ValueError('motion planar needs camera_to_base (the camera mount on the '
                             'robot base)')
        if not (np.isfinite(self.prediction_gate_px) and self.prediction_gate_px >= 0):
            raise ValueError('prediction_gate_px must be >= 0 (0 disables the gate)')
        if self.min_inliers < 4:
            raise ValueError(f'min_inliers must be at least 4, got {self.min_inliers}')
        if not 0.0 <= self.anonymous_max_clutter_share < 1.0:
            raise ValueError('anonymous_max_clutter_share must be in [0, 1), got '
                             f'{self.anonymous_max_clutter_share}')
        if (self.principal_point_std_px is not None and self.principal_point is None
                and self.image_size is None):
            raise ValueError('principal_point_std_px needs principal_point or image_size')
        InternalsPrior.from_settings(self.image_size, self.principal_point,
                                     self.principal_point_std_px, self.aspect, self.aspect_std)
        if self.distortion not in DISTORTION_CHOICES:
            raise ValueError(f"distortion '{self.distortion}' is not one of "
                             f"{', '.join(DISTORTION_CHOICES)}")
        if self.distortion_coefficients and self.distortion not in ('none', 'auto'):
            raise ValueError('distortion_coefficients give a known lens: set distortion to '
                             'none or auto (or leave the coefficients empty to estimate them)')
        if self.distortion not in ('none', 'auto') and self.motion != 'free':
            raise ValueError(f'distortion {self.distortion} is estimated with motion free '
                             'only; give distortion_coefficients for motion planar')
        lens_from_parameters(self.distortion_coefficients, self.distortion_model,
                             self.intrinsics)


@dataclass
class FrameResult:
    """
    What the pipeline made of one frame; `estimate` is set only when every gate passed.

    Read-only by convention: the per-frame results (this, PoseEstimate, TrackResult,
    PublishedPose) are plain dataclasses, as a frozen one costs ten times as much to build.
    """

    stamp_ns: int
    state: str
    estimate: Optional[PoseEstimate] = None
    rejected_reason: str = ''
    detections: int = 0
    unknown_ids: int = 0
    gated: int = 0
    landmarks_used: int = 0
    outliers: int = 0
    cold_start: bool = False
    solve_time_s: float = 0.0
    landmark_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    internals_released: bool = False
    flags: tuple = ()
    distortion_model: str = 'plumb_bob'
    distortion: tuple = ()
    association: Optional[Association] = None
    # The factor in the published covariance for errors one frame's fit cannot see
    # (tracking: core.tracking.consistency's autocorrelation time; frame: core.frame_covariance).
    covariance_inflation: float = 1.0

    @property
    def accepted(self) -> bool:
        """Return True when the frame produced a pose worth publishing."""
        return self.estimate is not None


class LocalizerPipeline:
    """Match detections to the map, solve (warm or cold), gate, and keep the track state."""

    def __init__(self, landmark_map: LandmarkMap, config: PipelineConfig = PipelineConfig(),
                 tracker_config: Optional[TrackerConfig] = None,
                 index: Optional[InvariantIndex] = None):
        """
        Build the pipeline; ``tracker_config`` replaces the tracker settings ``config`` implies.

        (E.g. a benchmark's tracker with other process noise; the pipeline's gates stay.)
        ``index``: the invariants index of the map's anonymous landmarks (built here when
        the map has some and none is given; a stale one raises ``StaleIndexError``).
        """
        self.landmark_map = landmark_map
        self.config = config
        self._tracker_override = tracker_config
        self._tracker = _make_tracker(config, tracker_config)
        self._rng = np.random.default_rng(config.seed)
        self._last: Optional[PoseEstimate] = None
        self._last_stamp_ns: Optional[int] = None
        self._latest_input_ns: Optional[int] = None
        self._seed_prior: Optional[PoseEstimate] = None
        self._matched: Optional[tuple] = None
        self._lens = _known_lens(config)
        # Tracking with estimated distortion: a RadialTracker per radial model the cold
        # start selects (distortion in the filter state); the pinhole tracker otherwise.
        self._radial: dict = {}
        self._active: Optional[Tracker] = self._tracker
        self._next_lens_check_ns = 0
        self._radial_flagged = False
        self._next_index_ns = 0
        # The fisheye lens the last fisheye track estimated: later cold starts from the
        # index search through it (core.association.lens_memory).
        self._track_lens = LensMemory()
        self._anonymous = (AnonymousAssociator(landmark_map, anonymous_index(landmark_map, index))
                           if landmark_map.has_anonymous else None)
        # Frame mode: tag centres computed from their corners are left out, and the
        # covariance accounts for what one frame's residuals cannot measure.
        self._tags = map_tags(landmark_map)
        self._frame_covariance = FrameCovariance()
        # Frame mode: the last matched landmarks' free_layout_thickness (_flat_model).
        self._thickness: Optional[tuple] = None

    @property
    def tracking_mode(self) -> bool:
        """Return True when frames are fused over time (mode tracking, free motion)."""
        return self._tracker is not None

    @property
    def state(self) -> str:
        """Return initialising (no pose yet), tracking or lost."""
        if self._last is None:
            return STATE_INITIALISING if self._last_stamp_ns is None else STATE_LOST
        return STATE_TRACKING

    def reset(self) -> None:
        """Forget the track and the residual correlations measured: the next frame starts cold."""
        self._last = None
        self._last_stamp_ns = None
        self._latest_input_ns = None
        self._seed_prior = None
        self._rng = np.random.default_rng(self.config.seed)
        self._reset_trackers()
        self._radial_flagged = False
        self._next_lens_check_ns = 0
        self._track_lens.forget()
        if self._tracker is not None:
            self._tracker.consistency.reset()
        self._frame_covariance.reset()

    def _reset_trackers(self) -> None:
        """Forget every track (pinhole and distorted); the pinhole tracker is the active one."""
        if self._tracker is not None:
            self._tracker.reset()
        for tracker in self._radial.values():
            tracker.reset()
        self._active = self._tracker

    def _radial_tracker(self, distortion: str) -> RadialTracker:
        """Return the tracker with ``distortion`` ('radial1', 'radial2') in its state."""
        tracker = self._radial.get(distortion)
        if tracker is None:
            tracker = self._radial[distortion] = RadialTracker(
                self.config.model, self._tracker.config, distortion, _lens_noise(self.config))
            # One residual-correlation monitor for the lens the trackers share: a switch
            # between them keeps what it measured (core.tracking.consistency).
            tracker.consistency = self._tracker.consistency
        return tracker

    def reconfigure(self, config: PipelineConfig) -> None:
        """Apply new gate and solver settings; the track is kept unless the tracker changes."""
        tracker_changed = _tracker_config(config) != _tracker_config(self.config)
        lens_changed = _lens_settings(config) != _lens_settings(self.config)
        if tracker_changed:
            self._tracker = _make_tracker(config, self._tracker_override)
        if tracker_changed or lens_changed:
            # A distorted track is dropped with its settings; the next frame starts cold.
            self._radial, self._active = {}, self._tracker
        if lens_changed:
            self._lens = _known_lens(config)
        self.config = config

    def seed(self, prior: PoseEstimate, stamp_ns: int) -> None:
        """Use an externally given pose (e.g. initialpose) as the next warm start."""
        self._seed_prior = prior
        self._latest_input_ns = stamp_ns

    def check_timeout(self, now_ns: int) -> str:
        """Declare the track lost when no pose was accepted for lost_after_s; return state."""
        if self._last is not None and self._last_stamp_ns is not None:
            if (now_ns - self._last_stamp_ns) * 1e-9 > self.config.lost_after_s:
                self.mark_lost()
        return self.state

    def mark_lost(self) -> None:
        """Drop the current pose: nothing stale is reused or republished."""
        self._last = None
        self._reset_trackers()

    def process(self, frame: DetectionFrame, start_lens: Optional[str] = None) -> FrameResult:
        """
        Estimate the pose for one frame; never raises on bad content.

        ``start_lens``: the distortion a distorted track started on this frame takes instead
        of the config's (``process_mixed``: a cold start the remembered fisheye lens
        explains starts a fisheye track).
        """
        stamp = frame.stamp_ns
        if self._latest_input_ns is not None and stamp < self._latest_input_ns:
            self.reset()  # time went backwards (a looped bag): start over cleanly
        self._latest_input_ns = stamp
        self.check_timeout(stamp)
        found, points, unknown = self._match(frame.ids)
        if not unknown:
            pixels, sigmas = frame.pixels, frame.sigmas
        else:
            pixels = frame.pixels[found]
            sigmas = None if frame.sigmas is None else frame.sigmas[found]
        ids = frame.ids[found] if unknown else frame.ids
        if self._tracker is None:
            # Before undistortion: a centre is computed from the corners as detected.
            own = derived_centres(ids, pixels, self._tags)
            if own is not None:
                points, pixels, ids = points[own], pixels[own], ids[own]
                sigmas = None if sigmas is None else sigmas[own]
        lens = self._lens
        if lens is not None:
            pixels = lens.undistort(pixels)
        if self._tracker is not None:
            if lens is None and self.config.distortion != 'none' and not self._active.tracking:
                return self._start_distorted(frame, found, unknown, points, pixels, sigmas,
                                             start_lens)
            return self._with_lens(self._track(frame, found, unknown, points, pixels, sigmas))
        keep = self._predicted_agreement(points, pixels, stamp)
        if keep is not None:
            points, pixels, ids = points[keep], pixels[keep], ids[keep]
            sigmas = None if sigmas is None else sigmas[keep]
        base = FrameResult(stamp_ns=stamp, state=self.state, detections=len(frame.ids),
                           unknown_ids=unknown,
                           gated=0 if keep is None else int(np.count_nonzero(~keep)),
                           landmark_ids=ids)
        started = time.perf_counter()
        try:
            estimate = self._solve(points, pixels, sigmas, stamp,
                                   model=self._flat_model(points))
        except REFUSALS as error:
            return replace(base, state=self._after_failure(), rejected_reason=_reason(error),
                           solve_time_s=time.perf_counter() - started)
        estimate, factor = self._frame_covariance.report(
            estimate, points, pixels, variance_estimated=sigmas is None,
            pose_parameters=3 if self.config.motion == 'planar' else 6)
        elapsed = time.perf_counter() - started
        inliers = int(np.count_nonzero(estimate.inliers))
        reason = self._gate(estimate) if math.isfinite(factor.total) else EXACT_FIT_REASON
        if reason:
            state, accepted = self._after_failure(), None
        else:
            self._last, self._last_stamp_ns, self._seed_prior = estimate, stamp, None
            state, accepted = STATE_TRACKING, estimate
        return self._with_lens(FrameResult(
            stamp_ns=stamp, state=state, estimate=accepted, rejected_reason=reason,
            detections=base.detections, unknown_ids=base.unknown_ids, gated=base.gated,
            landmarks_used=inliers, outliers=len(pixels) - inliers + base.gated,
            cold_start=estimate.cold_start, solve_time_s=elapsed,
            landmark_ids=base.landmark_ids, flags=tuple(estimate.flags),
            covariance_inflation=factor.total))

    def process_detections(self, detections) -> FrameResult:
        """Process a DetectionFrame or MixedDetections (what the decoders return)."""
        if isinstance(detections, MixedDetections):
            return self.process_mixed(detections)
        return self.process(detections)

    def process_mixed(self, detections: MixedDetections) -> FrameResult:
        """
        Estimate the pose from identified and anonymous detections; never raises on content.

        Anonymous pixels are matched to the map's anonymous landmarks (``anonymous``): by
        prediction while a pose is known, else by the invariants index when the identified
        detections alone cannot start (an ambiguous or failed search: no pose). The
        result's ``association`` says which landmark each anonymous detection became.
        """
        frame, pixels = detections.identified, detections.anonymous_pixels
        sigmas, k = detections.anonymous_sigmas, len(detections.anonymous_pixels)
        none = np.full(k, -1, dtype=np.int64)
        if self._anonymous is None or k == 0:
            result = self.process(frame)
            result.detections += k
            result.association = Association(none, METHOD_NONE, 'none' if k == 0 else
                                             'no_anonymous_landmarks')
            return result
        stamp, cfg = frame.stamp_ns, self.config
        if self._latest_input_ns is not None and stamp < self._latest_input_ns:
            self.reset()
        self.check_timeout(stamp)
        lens = self._lens
        seen = pixels if lens is None else lens.undistort(pixels)
        known = self._known(frame)
        identified = 0 if known is None else len(known[0])
        association = self._associate_predicted(stamp, seen, sigmas,
                                                max(cfg.min_inliers - identified, 0), known)
        # A cold start through the remembered fisheye lens (which its association must fit:
        # ``AnonymousAssociator._lens_explains``) starts a distorted track in that lens.
        lensed = 'fisheye2' if cfg.distortion == 'auto' and \
            self._track_lens.intrinsics is not None else None
        through_lens = None
        if association is not None and identified + association.associated < \
                cfg.min_inliers and k >= MIN_INDEX_INLIERS and self.config.image_size and \
                stamp >= self._next_index_ns:
            # The prediction explains too little (a zoom step, a jump): ask the index,
            # which holds for any internals; keep the prediction's answer if it fails.
            # At most once a second while a track lasts: the search may take its budget.
            self._next_index_ns = stamp + LENS_CHECK_NS
            spent = association.seconds
            fresh, _ = self._cold_association(seen, sigmas, stamp)
            fresh.seconds += spent
            if fresh.status == 'localized':
                association, through_lens = fresh, lensed
        if association is None:
            if identified >= cfg.min_inliers:
                result = self.process(frame)
                result.detections += k
                result.association = Association(none, METHOD_NONE, 'identified')
                return result
            association, _ = self._cold_association(seen, sigmas, stamp)
            through_lens = lensed
            if association.status != 'localized':
                self._latest_input_ns = stamp
                return FrameResult(stamp_ns=stamp, state=self._after_failure(),
                                   rejected_reason=_COLD_REASONS.get(
                                       association.status, association.status),
                                   detections=len(frame.ids) + k, cold_start=True,
                                   solve_time_s=association.seconds, association=association)
        result = self.process(_combined(frame, pixels, sigmas, association.landmark_ids),
                              start_lens=through_lens)
        result.detections = len(frame.ids) + k
        result.solve_time_s += association.seconds
        result.association = association
        if result.accepted and result.estimate is not None:
            self._track_lens.remember(result.estimate.intrinsics,
                                      lens_spread_px(result.estimate))
        return result

    def _cold_association(self, pixels: np.ndarray, sigmas: Optional[np.ndarray],
                          stamp_ns: int) -> tuple:
        """
        Return (Association, ColdStartResult or None) of a search of the index.

        Through the fisheye lens the last fisheye track estimated, if any
        (``core.association.lens_memory``).
        """
        cfg = self.config
        sigma = 1.0 if sigmas is None else float(np.median(sigmas))
        lens = self._track_lens if self._track_lens.intrinsics is not None else None
        answer = self._anonymous.by_index(pixels, cfg.image_size, sigma_px=sigma,
                                          inlier_threshold_px=cfg.inlier_threshold_px,
                                          min_inliers=cfg.min_inliers,
                                          time_budget_s=cfg.anonymous_time_budget_s,
                                          rng=self._rng, motion=cfg.motion,
                                          camera_in_base=cfg.camera_in_base,
                                          max_clutter_share=cfg.anonymous_max_clutter_share,
                                          lens=lens, confirm=cfg.distortion in
                                          ('auto',) + FISHEYE_DISTORTIONS)
        self._track_lens.searched(stamp_ns, answer[0].status == 'localized')
        return answer

    def _known(self, frame: DetectionFrame) -> Optional[tuple]:
        """
        Return the frame's identified detections of map landmarks as the associator's known.

        (points (q, 3), pixels (q, 2) as the solver sees them, variances (q,)); None when
        there are none. The pixel variance is the tracker's (or 1 px^2) where the frame
        gives no sigma.
        """
        if not len(frame.ids):  # every detection anonymous: nothing to look up
            return None
        index, found = self.landmark_map.lookup(frame.ids)
        if not found.any():
            return None
        pixels = frame.pixels[found]
        if self._lens is not None:
            pixels = self._lens.undistort(pixels)
        if frame.sigmas is not None:
            variances = np.square(np.asarray(frame.sigmas, dtype=float)[found])
        else:
            sigma = self._active.sigma_px if self._active is not None else 1.0
            variances = np.full(len(pixels), sigma ** 2)
        return self.landmark_map.positions[index[found]], pixels, variances

    def _associate_predicted(self, stamp_ns: int, pixels: np.ndarray,
                             sigmas: Optional[np.ndarray], needed: int,
                             known: Optional[tuple] = None) -> Optional[Association]:
        """
        Return the association by prediction, or None when no pose predicts this frame.

        ``needed``: fewer associations than this make the associator look for a zoom step;
        ``known``: the frame's identified detections (``_known``), which condition it.
        """
        cfg = self.config
        if self._active is not None:
            prediction = self._active.predict(stamp_ns)
            if prediction is None:
                return None
            variances = (np.full(len(pixels), self._active.sigma_px ** 2) if sigmas is None
                         else np.square(sigmas))
            model = prediction.model
            return self._anonymous.by_prediction(
                prediction.rotation, prediction.camera_position, model,
                model.pack(prediction.intrinsics), prediction.measured_covariance, pixels,
                variances, cfg.image_size, needed=needed,
                principal_point=(prediction.intrinsics.u0, prediction.intrinsics.v0),
                known=known)
        prior = self._prior(stamp_ns)
        if prior is None:
            return None
        if known is None and (cfg.mode == 'frame' or self._seed_prior is not None):
            # Frame mode: frames stand alone, so the last pose does not propose an
            # association (a wrong pose would propose its own to the next frame): each asks
            # the index. A pose given from outside (initialpose) proposes one, which the
            # cold start's tests verify.
            if self._seed_prior is None:
                return None
            verified = self._anonymous.by_pose(
                Candidate(prior.rotation, prior.translation, prior.intrinsics), pixels,
                cfg.image_size,
                sigma_px=1.0 if sigmas is None else float(np.median(sigmas)),
                inlier_threshold_px=cfg.inlier_threshold_px, min_inliers=cfg.min_inliers,
                rng=self._rng, motion=cfg.motion, camera_in_base=cfg.camera_in_base,
                max_clutter_share=cfg.anonymous_max_clutter_share)
            if verified is not None:
                return verified
        try:
            model = make_camera_model(cfg.model, principal_point=cfg.principal_point,
                                      intrinsics=cfg.intrinsics, image_size=cfg.image_size)
        except REFUSALS:
            return None
        variances = np.ones(len(pixels)) if sigmas is None else np.square(sigmas)
        gate = cfg.prediction_gate_px if cfg.prediction_gate_px > 0.0 else 40.0
        return self._anonymous.by_prediction(
            prior.rotation, prior.camera_position, model, model.pack(prior.intrinsics),
            np.asarray(getattr(prior, 'covariance', np.zeros((6, 6)))), pixels, variances,
            cfg.image_size, extra_variance=frame_mode_variance(gate), needed=needed,
            principal_point=(prior.intrinsics.u0, prior.intrinsics.v0), known=known)

    def _with_lens(self, result: FrameResult) -> FrameResult:
        """Return the result with the distortion camera_info publishes (see ``lens``)."""
        lens = self._lens
        if lens is not None:
            result.distortion_model, result.distortion = lens.camera_info_distortion()
        elif result.estimate is not None and isinstance(result.estimate.intrinsics,
                                                        RadialIntrinsics):
            result.distortion = result.estimate.intrinsics.plumb_bob
        elif result.estimate is not None and isinstance(result.estimate.intrinsics,
                                                        FisheyeIntrinsics):
            result.distortion_model, result.distortion = result.estimate.intrinsics.camera_info
        return result

    def _start_distorted(self, frame: DetectionFrame, found: np.ndarray, unknown: int,
                         points: np.ndarray, pixels: np.ndarray,
                         sigmas: Optional[np.ndarray],
                         start_lens: Optional[str] = None) -> FrameResult:
        """
        Start the track with estimated distortion (tracking mode): a frame-mode cold solve.

        When the cold solve (distortion ``radial1`` / ``radial2``, or ``auto`` where it pays)
        passes the gates with distortion, the RadialTracker (k1, or k1 and k2, in the
        filter state: ``core.tracking.lens``) starts from it and tracks the distortion with
        the pose and the internals from then on. Without distortion found (auto on a
        pinhole lens), the pinhole track starts as usual.
        """
        started = time.perf_counter()
        result, reason = self._distorted_start(frame, found, unknown, points, pixels, sigmas,
                                               start_lens)
        if result is not None:
            return result
        if self.config.distortion == 'auto':
            self._reset_trackers()
            return self._with_lens(self._track(frame, found, unknown, points, pixels, sigmas))
        return FrameResult(stamp_ns=frame.stamp_ns, state=self._after_failure(),
                           rejected_reason=reason, detections=len(frame.ids),
                           unknown_ids=unknown,
                           landmark_ids=frame.ids[found] if unknown else frame.ids,
                           solve_time_s=time.perf_counter() - started)

    def _distorted_start(self, frame: DetectionFrame, found: np.ndarray, unknown: int,
                         points: np.ndarray, pixels: np.ndarray,
                         sigmas: Optional[np.ndarray],
                         start_lens: Optional[str] = None) -> tuple:
        """
        Return (the distorted track's first result, '') or (None, why it did not start).

        The cold solve with ``distortion`` must select a distortion (auto: its model
        selection says it pays) and pass the gates; then the RadialTracker of
        ``_tracked_distortion`` starts from it on this frame. ``start_lens`` is solved
        first where given (the config's distortion if it fails): one frame's model
        selection of auto took plumb_bob k1, k2 for 10 landmarks the remembered fisheye
        lens explained (raw darien_stairs, every 2nd frame, every id hidden), and that
        track's prediction swapped a tag's centre and corner 4 frames later.
        """
        estimate, reason = None, ''
        for distortion in ((start_lens,) if start_lens else ()) + (None,):
            try:
                estimate = self._solve(points, pixels, sigmas, frame.stamp_ns, cold=True,
                                       distortion=distortion)
            except REFUSALS as error:
                estimate, reason = None, _reason(error)
                continue
            reason = self._gate(estimate)
            if estimate.distortion is not None and not reason:
                break
            reason = reason or 'no distortion estimated'
        if estimate is None or reason:
            return None, reason
        self._reset_trackers()
        self._active = self._radial_tracker(_tracked_distortion(self.config.distortion,
                                                                estimate.distortion.model))
        self._seed_prior = None
        return self._with_lens(self._track(frame, found, unknown, points, pixels, sigmas,
                                           start=estimate)), ''

    def _match(self, ids: np.ndarray) -> tuple:
        """
        Return (found mask, map positions of the found ids, number not found) for ids.

        A camera sees the same landmarks frame after frame, so the last answer is kept
        (read-only) and reused while the ids are the same.
        """
        key = (id(self.landmark_map), ids.dtype.str, ids.tobytes())
        if self._matched is not None and self._matched[0] == key:
            return self._matched[1]
        index, found = self.landmark_map.lookup(ids)
        points = self.landmark_map.positions[index[found]]
        found.flags.writeable = False
        points.flags.writeable = False
        answer = (found, points, len(ids) - int(np.count_nonzero(found)))
        self._matched = (key, answer)
        return answer

    def _track(self, frame: DetectionFrame, found: np.ndarray, unknown: int,
               points: np.ndarray, pixels: np.ndarray, sigmas: Optional[np.ndarray],
               start: Optional[PoseEstimate] = None) -> FrameResult:
        """
        Fuse the frame into the track (tracking mode); same gates as frame mode.

        ``start``: a cold solve of this frame to (re)start the active tracker from.
        """
        stamp = frame.stamp_ns
        landmark_ids = frame.ids[found] if unknown else frame.ids
        tracker = self._active
        radial = isinstance(tracker, RadialTracker)
        started = time.perf_counter()
        try:
            if start is not None:
                track = tracker.start_from(stamp, points, pixels, start, sigmas)
            elif self._seed_prior is not None and len(points):
                seeded = solve_pose(points, pixels, prior=self._seed_prior,
                                    model=self.config.model, sigmas=sigmas,
                                    image_size=self.config.image_size,
                                    principal_point=self.config.principal_point,
                                    intrinsics=self.config.intrinsics,
                                    inlier_threshold_px=self.config.inlier_threshold_px,
                                    rng=self._rng,
                                    distortion=tracker.distortion if radial else 'none',
                                    **_internals_prior(self.config))
                track = tracker.start_from(stamp, points, pixels, seeded, sigmas)
            else:
                track = tracker.update(stamp, points, pixels, sigmas, checked=True)
        except REFUSALS as error:
            track, reason = None, _reason(error)
        else:
            reason = ''
            self._seed_prior = None
        elapsed = time.perf_counter() - started
        if track is None or not track.accepted:
            if not reason:
                if not tracker.tracking:
                    self._last = None
                reason = _node_names('no track and this frame cannot start one: '
                                     + tracker.start_failure) if track is None \
                    else _node_names(track.reason)
            return FrameResult(stamp_ns=stamp, state=self._after_failure(),
                               rejected_reason=reason, detections=len(frame.ids),
                               unknown_ids=unknown, solve_time_s=elapsed,
                               landmark_ids=landmark_ids)
        estimate = track.as_pose_estimate()
        if self._lens is None and not radial:
            if track.cold_start or stamp >= self._next_lens_check_ns:
                # A pinhole track (distortion none, or auto and none found yet), checked at
                # its cold start and once a second: when the residuals show a radial
                # pattern (a zoom that brought distortion in), with auto the distorted cold
                # start runs on the frame, and the track moves to the RadialTracker only
                # when its model selection says it pays.
                estimate = self._flag_lens(points, pixels, sigmas, estimate)
                self._next_lens_check_ns = stamp + LENS_CHECK_NS
                self._radial_flagged = RADIAL_FLAG in estimate.flags
                if self._radial_flagged and self.config.distortion != 'none':
                    switched, _ = self._distorted_start(frame, found, unknown, points,
                                                        pixels, sigmas)
                    if switched is not None:
                        return switched
            elif self._radial_flagged:
                # The flag holds until the next check clears it (distortion none: the user
                # is told on every pose, and /diagnostics, until the lens is modelled).
                estimate = replace(estimate, flags=tuple(estimate.flags) + (RADIAL_FLAG,))
        inflation = tracker.consistency.inflation()
        if track.cold_start:
            # A track's first pose is one frame's fit: its s^2 comes from a few spare
            # equations, as in frame mode, so it gets frame mode's pooled variance and
            # correlation factors (real stairs, every id hidden, every 4th frame: its cold
            # starts had a camera-centre NEES mean of 11, 15 % above 16.3).
            # An exact fit (noise-free pixels) measures nothing: the tracker's own
            # covariance stays.
            scaled_start, factor = self._frame_covariance.report(
                estimate, points, pixels, variance_estimated=sigmas is None,
                pose_parameters=3 if self.config.motion == 'planar' else 6)
            if math.isfinite(factor.total):
                estimate, inflation = scaled_start, inflation * factor.total
        # The tracker may update from fewer landmarks than a cold start needs.
        reason = self._gate(estimate, check_inliers=track.cold_start)
        if reason:
            state, accepted = self._after_failure(), None
        else:
            self._last, self._last_stamp_ns = estimate, stamp
            state, accepted = STATE_TRACKING, estimate
        used = track.num_inliers
        return FrameResult(stamp_ns=stamp, state=state, estimate=accepted,
                           rejected_reason=reason, detections=len(frame.ids),
                           unknown_ids=unknown, landmarks_used=used,
                           outliers=len(pixels) - used, cold_start=track.cold_start,
                           solve_time_s=elapsed, landmark_ids=landmark_ids,
                           internals_released=track.internals_released,
                           flags=tuple(estimate.flags),
                           covariance_inflation=inflation)

    def _flag_lens(self, points: np.ndarray, pixels: np.ndarray,
                   sigmas: Optional[np.ndarray], estimate: PoseEstimate) -> PoseEstimate:
        """Return a tracker cold start's estimate flagged when it leaves a radial pattern."""
        cfg = self.config
        try:
            model = make_camera_model(cfg.model, principal_point=cfg.principal_point,
                                      intrinsics=cfg.intrinsics, image_size=cfg.image_size)
            return flag_pinhole(points, pixels, estimate, model, sigmas, cfg.image_size,
                                cfg.inlier_threshold_px)
        except REFUSALS:
            return estimate

    def _predicted_agreement(self, points: np.ndarray, pixels: np.ndarray,
                             stamp_ns: int) -> Optional[np.ndarray]:
        """
        Return the detections near where the prior predicts them (Sec. 2.4), or None.

        With known landmarks, interpolating the image measurements at the predicted station
        is projecting them through the prior pose; its internals fix the affine part. The
        gate is skipped when it would leave too few detections to solve with.
        """
        gate = self.config.prediction_gate_px
        prior = self._prior(stamp_ns)
        if gate <= 0.0 or prior is None or len(points) == 0:
            return None
        candidate = prior.as_candidate() if isinstance(prior, PoseEstimate) else prior
        k = candidate.intrinsics
        cam = points @ candidate.rotation.T + candidate.translation
        depth = cam[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            if isinstance(k, (RadialIntrinsics, FisheyeIntrinsics)):
                du, dv = (project_distorted(points, candidate.rotation,
                                            candidate.translation, k) - pixels).T
            else:
                du = k.fx * cam[:, 0] / depth + (k.u0 - pixels[:, 0])
                dv = k.fy * cam[:, 1] / depth + (k.v0 - pixels[:, 1])
            keep = (depth > 0.0) & (du * du + dv * dv < gate * gate)
        needed = max(self.config.min_inliers, (len(points) + 1) // 2)
        return keep if np.count_nonzero(keep) >= needed and not keep.all() else None

    def _prior(self, stamp_ns: int) -> Optional[PoseEstimate]:
        if self._seed_prior is not None:
            return self._seed_prior
        if self._last is None or self._last_stamp_ns is None:
            return None
        if (stamp_ns - self._last_stamp_ns) * 1e-9 > self.config.warm_start_max_age_s:
            return None
        return self._last

    def _flat_model(self, points: np.ndarray) -> Optional[str]:
        """
        Return 'focal' when frame mode's free internals rest on too thin a layout, else None.

        One view of a plane leaves two free internals undetermined; near one the fit trades
        them for depth and its linearised covariance understates the error (seeded frames,
        20 landmarks squashed to 3 % / 1 % of their extent: 12 % / 4 % of them passed the
        gates, camera-centre NEES mean 9.6 / 119 on 3 dof, 13 % / 80 % above chi2_3's
        99.9 % point). Such a frame is solved as model focal's MAP fit under the internals
        prior instead (a plane too, which the free model refuses); without a principal
        point to put that prior on (image size, principal_point or intrinsics) it is
        refused. Asked of the matched landmarks, not of a fit's inliers: thin inliers of a
        thick frame are what wrong ids off the plane leave, and the focal fit of such a
        frame was confidently wrong (the simulator's 25 %-wrong-id room, 6 seeds: 2 poses
        1.7 and 3.7 m off at NEES 2e5-9e8, where the free fit published one 2.0 m off).
        """
        cfg = self.config
        if cfg.model not in THIN_LAYOUT_MODELS or cfg.motion != 'free':
            return None
        key = points.tobytes()  # consecutive frames mostly see the same landmarks
        if self._thickness is None or self._thickness[0] != key:
            self._thickness = (key, free_layout_thickness(points))
        if self._thickness[1] >= MIN_FREE_THICKNESS:
            return None
        if cfg.image_size is None and cfg.principal_point is None and cfg.intrinsics is None:
            raise DegenerateConfigurationError(
                f'the landmarks lie (nearly) on one plane, where model {cfg.model!r} cannot '
                'fix the internals; give image_width and image_height (or principal_point) '
                "so frame mode solves such a frame as model 'focal' under its prior")
        return 'focal'

    def _solve(self, points: np.ndarray, pixels: np.ndarray, sigmas: Optional[np.ndarray],
               stamp_ns: int, cold: bool = False, distortion: Optional[str] = None,
               model: Optional[str] = None) -> PoseEstimate:
        cfg = self.config
        prior = None if cold else self._prior(stamp_ns)
        # A known lens undistorted the pixels already; planar motion has no distortion model.
        distortion = 'none' if self._lens is not None or cfg.motion != 'free' \
            else distortion or cfg.distortion
        return solve_pose(points, pixels, prior=prior, model=model or cfg.model,
                          sigmas=sigmas, image_size=cfg.image_size,
                          principal_point=cfg.principal_point, intrinsics=cfg.intrinsics,
                          inlier_threshold_px=cfg.inlier_threshold_px, rng=self._rng,
                          motion=cfg.motion, camera_in_base=cfg.camera_in_base,
                          distortion=distortion, **_internals_prior(cfg))

    def _gate(self, estimate: PoseEstimate, check_inliers: bool = True) -> str:
        """Return why the estimate must not be published, or '' when it may."""
        cfg = self.config
        if check_inliers:
            inliers = int(np.count_nonzero(estimate.inliers))
            if inliers < cfg.min_inliers:
                return f'{inliers} inliers < min_inliers {cfg.min_inliers}'
        if not math.isfinite(estimate.rms_px) or estimate.rms_px > cfg.max_rms_px:
            return f'residual {estimate.rms_px:.2f} px > max_rms_px {cfg.max_rms_px}'
        covariance = estimate.covariance
        # One sum is NaN/inf whenever an entry is (a finite overflow is re-checked exactly).
        if not math.isfinite(float(covariance.sum())) and not np.all(np.isfinite(covariance)):
            return 'covariance is not finite'
        position_std = math.sqrt(max(covariance[0, 0], covariance[1, 1], covariance[2, 2], 0.0))
        if position_std > cfg.max_position_std_m:
            return (f'position std {position_std:.2f} m > max_position_std_m '
                    f'{cfg.max_position_std_m}')
        k = estimate.intrinsics
        if abs(k.fx / k.fy - 1.0) > cfg.max_aspect_deviation:
            return (f'aspect fx/fy {k.fx / k.fy:.3f} is more than max_aspect_deviation '
                    f'{cfg.max_aspect_deviation} from 1')
        if cfg.image_size is not None:
            width, height = cfg.image_size
            offset = max(abs(k.u0 - 0.5 * width) / width, abs(k.v0 - 0.5 * height) / height)
            if offset > cfg.max_principal_point_offset:
                return (f'principal point ({k.u0:.0f}, {k.v0:.0f}) is {offset:.2f} of the '
                        f'image from its centre > max_principal_point_offset '
                        f'{cfg.max_principal_point_offset}')
        if estimate.ambiguous:
            return estimate.ambiguity_reason(cfg.inlier_threshold_px)
        return ''

    def _after_failure(self) -> str:
        if self._last is not None:
            return STATE_TRACKING
        return self.state


_COLD_REASONS = {
    'ambiguous': 'anonymous cold start: ambiguous (several poses explain the detections '
                 'about equally well; a symmetric map is refused, not guessed)',
    'not_found': 'anonymous cold start: no pose of the invariants index explains the '
                 'detections',
    'no_index': 'anonymous cold start: no invariants index',
    'no_image_size': 'anonymous cold start needs image_width and image_height',
}


def _combined(frame: DetectionFrame, pixels: np.ndarray, sigmas: Optional[np.ndarray],
              landmark_ids: np.ndarray) -> DetectionFrame:
    """
    Return ``frame`` with the associated anonymous detections added under their ids.

    The merged arrays hold the invariants of a DetectionFrame when the added ids are
    unique and the added pixels and sigmas clean (checked here: a few array tests), so the
    frame is built without its full validation (what it costs matters once a frame).
    """
    take = landmark_ids >= 0
    if len(frame.ids):
        take &= ~np.isin(landmark_ids, frame.ids)
    if not take.any():
        return frame
    if frame.sigmas is None and sigmas is None:
        merged = None
    else:
        own = frame.sigmas if frame.sigmas is not None else np.full(
            len(frame.ids), float(np.median(sigmas)) if len(frame.ids) else 1.0)
        other = sigmas[take] if sigmas is not None else np.full(
            int(np.count_nonzero(take)), float(np.median(frame.sigmas)) if len(frame.sigmas)
            else 1.0)
        merged = np.concatenate((own, other)).astype(np.float64)
    added = landmark_ids[take].astype(np.int64)
    ids = np.concatenate((frame.ids, added))
    stacked = np.vstack((frame.pixels, pixels[take])).astype(np.float64)
    if (len(np.unique(added)) == len(added) and np.isfinite(stacked).all()
            and (merged is None or (np.isfinite(merged).all() and merged.min() > 0.0))):
        return DetectionFrame._from_clean(frame.stamp_ns, frame.frame_id, ids, stacked,
                                          merged, 0)
    return DetectionFrame(frame.stamp_ns, frame.frame_id, ids, stacked, merged)


# The tracker's start gates are the node's gates under these names (_tracker_config).
_TRACKER_NAMES = {'min_init_landmarks': 'min_inliers', 'max_init_rms_px': 'max_rms_px',
                  'max_init_position_std_m': 'max_position_std_m'}


def _node_names(reason: str) -> str:
    """Return a tracker's reason with its settings named as the node's parameters."""
    for name, parameter in _TRACKER_NAMES.items():
        reason = reason.replace(name, parameter)
    return reason


def _reason(error: Exception) -> str:
    """Return why a frame was refused, from a refusal or a numerical failure."""
    if isinstance(error, LocalizationError):
        return str(error)
    return f'numerical failure ({type(error).__name__}: {error})'


def _tracked_distortion(setting: str, selected: str) -> str:
    """
    Return the radial model a distorted track carries for a cold start that selected one.

    ``auto``: k1 and k2 ('radial2') whenever the cold start found distortion at all: one
    frame's F test often keeps k2 out where the frames pooled by the filter fix it
    (bench.tracking, distorted_fixed: k2 = 0.05 tracked 0.55 x the bound, 0.63 without;
    on k2 = 0 it costs 0.52 against 0.50); likewise 'fisheye2' when it selected the fisheye
    lens (darien_stairs, tracking: 0.0074 / 0.042 m against fisheye1's 0.0100 / 0.041 m).
    Not 'fisheye3': with ids it tracks the stairs a little better (0.0074 / 0.037 m), but
    with every id hidden its young tracks' k3 let 2 wrong associations and 3.8 % of the
    poses above NEES 16.3 through (fisheye2: 0 wrong, none above; test_real_anonymous).
    ``radial1`` / ``radial2`` / ``fisheye1`` / ``fisheye2`` / ``fisheye3``: as set.
    """
    if setting != 'auto':
        return selected
    return 'fisheye2' if selected.startswith('fisheye') else 'radial2'


def _internals_prior(config: PipelineConfig) -> dict:
    """
    Return solve_pose's options for the principal point and aspect of model focal.

    Frame mode: their prior (the published pose is solve_pose's MAP fit). Tracking mode:
    held, as the tracker's own cold start does, since its solves only start the tracker's
    MAP fit, which carries the same prior (and the lens frozen at a cold start is that of
    the held fit, in whose image the tracker then learns the principal point).
    """
    if config.mode == 'tracking' and config.motion == 'free':
        return {'hold_principal_point': True}
    return {'principal_point_std_px': config.principal_point_std_px, 'aspect': config.aspect,
            'aspect_std': config.aspect_std}


def _lens_settings(config: PipelineConfig) -> tuple:
    return (config.distortion_coefficients, config.distortion_model, config.intrinsics,
            config.distortion)


def _known_lens(config: PipelineConfig) -> Optional[LensCorrection]:
    """Return the known lens of distortion_coefficients, or None."""
    return lens_from_parameters(config.distortion_coefficients, config.distortion_model,
                                config.intrinsics)


def _tracker_config(config: PipelineConfig) -> Optional[TrackerConfig]:
    """Return the tracker settings implied by the pipeline config (None in frame mode)."""
    if config.mode != 'tracking' or config.motion != 'free':
        return None
    defaults = TrackerConfig()
    scale = FIXED_LENS_NOISE if config.fixed_lens else 1.0
    return TrackerConfig(image_size=config.image_size, principal_point=config.principal_point,
                         intrinsics=config.intrinsics,
                         focal_noise=scale * defaults.focal_noise,
                         aspect_noise=scale * defaults.aspect_noise,
                         principal_point_noise_px=scale * defaults.principal_point_noise_px,
                         max_principal_point_noise_px=scale
                         * defaults.max_principal_point_noise_px,
                         principal_point_std_px=config.principal_point_std_px,
                         aspect=config.aspect, aspect_std=config.aspect_std,
                         inlier_threshold_px=config.inlier_threshold_px,
                         max_gap_s=config.lost_after_s, min_init_landmarks=config.min_inliers,
                         max_init_rms_px=config.max_rms_px,
                         max_init_position_std_m=config.max_position_std_m, seed=config.seed)


def _lens_noise(config: PipelineConfig) -> LensNoise:
    """Return the lens coefficients' process settings (FIXED_LENS_NOISE for a fixed lens)."""
    defaults = LensNoise()
    if not config.fixed_lens:
        return defaults
    return LensNoise(coefficient_noise=FIXED_LENS_NOISE * defaults.coefficient_noise)


def _make_tracker(config: PipelineConfig,
                  override: Optional[TrackerConfig] = None) -> Optional[Tracker]:
    """Build the tracker for tracking mode; planar motion and frame mode solve per frame."""
    tracker_config = _tracker_config(config)
    if tracker_config is not None and override is not None:
        tracker_config = override
    return None if tracker_config is None else Tracker(config.model, tracker_config)
