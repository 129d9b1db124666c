"""
Tracking with lens distortion in the filter state: plumb_bob k1 (and k2) tracked as internals.

``RadialTracker`` is the ``tracking.Tracker`` (the same iterated EKF, gates, change
detection and verification) whose state carries the radial coefficients of
``radial.RadialCameraModel`` after the pinhole internals, so every update projects through
the distorted model with its Jacobian (``radial.RadialProjector``) and a zoom that changes
the distortion is followed by the filter, not by restarting the track.

Process model of the coefficients: they follow ``TrackerConfig.internals_model`` as the
other internals do ('constant_rate': a level and a rate with white-noise rate changes;
'random_walk': a random walk), with their own spectral density ``coefficient_noise``^2
(``LensNoise``). Its size comes from the simulator's zoom lens (``distorted_zoom``: k1 goes
from -0.15 at the widest focal length to -0.05 at the longest while the focal length swings
by +-35 % over 10 s, so k1(t) = -0.1 + 0.05 sin(2 pi t / 10)): its rate peaks at 0.031 / s
and its rate changes at 0.020 / s^2. The default 0.05 (1 / s^1.5) is 2.5 times that
acceleration, as the zoom's own ``focal_noise`` (0.3) is about twice the simulator zoom's
(0.14 relative / s^2): the track does not lag the lens, and on a fixed lens the level's
process spread over one 30 Hz frame is 0.05 (dt^3 / 3)^0.5 = 1.8e-4, well below what one
frame fixes (k1 to a few 1e-3 on the simulator). A random walk with the same number lets k1
move by 0.05 / s^0.5, covering the zoom's 0.031 / s. Measured (bench.tracking's distortion
section, 3 runs x 20 s): 0.46-0.47 x the single-frame bound on distorted_zoom, NEES 2.5.

Cold start: the tracker's own cold solves run ``solve_pose(distortion='radial1' or
'radial2')`` (``Tracker.cold_distortion``), and the MAP start carries the coefficients with
no prior (the frame fixes them; a plane with model 'focal' too). ``start_from`` takes a
distorted ``solve_pose`` estimate (the pipeline's model selection with ``distortion:
auto``). The pinhole ``Tracker`` is unchanged: the pipeline keeps it for lenses the cold
start's selection finds undistorted, so undistorted data lose nothing.

Results: ``RadialTrackResult`` (a TrackResult) with the pinhole internals' covariance in
``intrinsics_covariance`` and the coefficients with theirs in ``distortion``
(``radial.DistortionEstimate``), as ``solve_pose`` reports them.
"""

from dataclasses import dataclass, fields, replace
import math
from typing import Optional

import numpy as np

from .config import TrackerConfig
from .tracker import _State, _WorldProjector, Tracker, TrackResult
from ..cameras import CameraModel
from ..cameras.fisheye import (fisheye_coefficients, FISHEYE_DISTORTIONS, FisheyeCameraModel,
                               lens_factor)
from ..cameras.radial import (distortion_coefficients, DistortionEstimate, make_radial_model,
                              RadialCameraModel)
from ..pose import PoseEstimate

# The equidistant lens of ``fisheye`` rides the same way (its k1, k2, k3 after the internals).
LENS_DISTORTIONS = ('radial1', 'radial2') + FISHEYE_DISTORTIONS


@dataclass(frozen=True)
class LensNoise:
    """
    Process and reset settings of the radial coefficients (see the module docstring).

    * ``coefficient_noise``: spectral density^0.5 of each coefficient, 1 / s^1.5 with
      internals rates ('constant_rate'), 1 / s^0.5 for a random walk (0.05).
    * ``initial_coefficient_rate_std``: the prior on the coefficients' rates at a
      (re-)initialisation, 1 / s (0.1: three times the simulator zoom lens's peak rate).
    * ``release_coefficient_std``: the coefficients' spread after a detected change (a
      zoom step), 0.2: twice the simulator lens's whole range of k1 (0.1).
    """

    coefficient_noise: float = 0.05
    initial_coefficient_rate_std: float = 0.1
    release_coefficient_std: float = 0.2

    def __post_init__(self) -> None:
        """Refuse a negative noise or a non-positive spread."""
        if not (math.isfinite(self.coefficient_noise) and self.coefficient_noise >= 0.0):
            raise ValueError(f'coefficient_noise must be a non-negative number, got '
                             f'{self.coefficient_noise}')
        for name in ('initial_coefficient_rate_std', 'release_coefficient_std'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a positive number, got {value}')


@dataclass
class RadialTrackResult(TrackResult):
    """A TrackResult of a distorted camera: ``distortion`` holds k1, k2 and their covariance."""

    distortion: Optional[DistortionEstimate] = None

    def as_pose_estimate(self) -> PoseEstimate:
        """Return the estimate as a PoseEstimate with ``distortion`` set (as solve_pose's)."""
        return replace(super().as_pose_estimate(), distortion=self.distortion)


class RadialTracker(Tracker):
    """
    The Tracker with plumb_bob radial coefficients (``distortion``) in its state.

    ``update`` / ``start_from`` / ``predict`` as the Tracker's; results are
    RadialTrackResult, their ``intrinsics`` RadialIntrinsics.
    """

    def __init__(self, model: str = 'free', config: TrackerConfig = TrackerConfig(),
                 distortion: str = 'radial1', lens: LensNoise = LensNoise()) -> None:
        """Build the tracker of ``model`` with the radial terms of ``distortion``."""
        if distortion not in LENS_DISTORTIONS:
            raise ValueError(f"distortion '{distortion}' is not one of "
                             f"{', '.join(LENS_DISTORTIONS)}")
        self.distortion = distortion
        self.cold_distortion = distortion
        self.lens = lens
        super().__init__(model, config)

    def _state_model(self, pinhole: CameraModel) -> RadialCameraModel:
        """Return the pinhole state model with the radial terms."""
        return make_radial_model(pinhole, self.distortion)

    @property
    def _coefficients(self) -> np.ndarray:
        """Return the coefficients' indices among the internals."""
        model = self.model
        return np.arange(model.n_pinhole, model.n_internals)

    def _prepare_process_model(self) -> None:
        """Give the coefficients their own noise and keep them out of the principal point's."""
        super()._prepare_process_model()
        lens = np.zeros(self._p, dtype=bool)
        lens[self._coefficients] = True
        self._principal_density = np.where(lens, self.lens.coefficient_noise ** 2,
                                           self._principal_density)
        if self._pp_rows is not None:
            centre = np.flatnonzero(~self._focal & ~lens)
            self._pp_rows = (6 + centre, self._rates.start + centre) if len(centre) else None

    def _initial_rates(self, params: np.ndarray) -> np.ndarray:
        block = super()._initial_rates(params)
        index = self._coefficients
        block[index, index] = self.lens.initial_coefficient_rate_std ** 2
        return block

    def _released(self, prior: _State) -> _State:
        state = super()._released(prior)
        index = 6 + self._coefficients
        state.covariance[index, index] = self.lens.release_coefficient_std ** 2
        return state

    def _new_projector(self, points: np.ndarray) -> '_RadialWorldProjector':
        return _RadialWorldProjector(points, self.model, self._internals)

    def _result(self, state: _State, *args) -> RadialTrackResult:
        """Return the TrackResult with the coefficients split off into ``distortion``."""
        result = super()._result(state, *args)
        m = self.model.n_pinhole
        full = result.intrinsics_covariance
        if isinstance(self.model, FisheyeCameraModel):
            values = fisheye_coefficients(result.intrinsics)[:max(2, self.model.terms)]
        else:
            values = distortion_coefficients(result.intrinsics)
        distortion = DistortionEstimate(self.distortion, np.array(values), full[m:, m:].copy())
        values = {f.name: getattr(result, f.name) for f in fields(TrackResult)}
        values.update(intrinsics_covariance=full[:m, :m].copy(),
                      intrinsics_names=tuple(result.intrinsics_names[:m]))
        return RadialTrackResult(**values, distortion=distortion)


class _RadialWorldProjector(_WorldProjector):
    """The tracker's frame projector through a RadialCameraModel (plumb_bob or fisheye)."""

    def __init__(self, points: np.ndarray, model: RadialCameraModel, internals: slice) -> None:
        """Build the radial projector for the frame's (n, 3) world points."""
        self._projector = model.projector(np.ascontiguousarray(points.T))
        self._fisheye = isinstance(model, FisheyeCameraModel)
        self._internals = internals
        self._n2 = 2 * len(points)
        self._source = points
        self._pinhole = model.n_pinhole
        self._terms = model.terms

    def pixels(self, rotation: np.ndarray, vector: np.ndarray):
        """Return (predicted, depth, None): the distorted projection without its Jacobian."""
        cam = rotation @ (self._projector.points_t - vector[0:3, None])
        params = vector[self._internals]
        fx, fy, u0, v0 = self._projector.model.expand(params)
        k1 = float(params[self._pinhole])
        k2 = float(params[self._pinhole + 1]) if self._terms > 1 else 0.0
        predicted = cam[:2] / cam[2]
        r2 = predicted[0] * predicted[0] + predicted[1] * predicted[1]
        if self._fisheye:
            k3 = float(params[self._pinhole + 2]) if self._terms > 2 else 0.0
            predicted *= lens_factor(r2, k1, k2, k3)
        else:
            predicted *= 1.0 + r2 * (k1 + k2 * r2)
        predicted[0] *= fx
        predicted[0] += u0
        predicted[1] *= fy
        predicted[1] += v0
        return predicted.ravel(), cam[2], None


__all__ = ['RadialTracker', 'RadialTrackResult', 'LensNoise', 'LENS_DISTORTIONS']
