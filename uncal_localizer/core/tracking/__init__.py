"""
Tracking mode: a filter over frames for the pose and the internals, and what it reports.

* ``tracker``: ``Tracker``, the iterated EKF over pose, velocities, internals and their
  rates (motion and internals models, gating, change detection on a zoom step, cold start,
  re-initialisation and its verification by a cold start), with the ``TrackPrediction`` /
  ``TrackResult`` it returns.
* ``config``: ``TrackerConfig``, the tracker's settings (the motion and internals models,
  noise densities, gates, cold-start and verification settings), checked when built.
* ``lens``: ``RadialTracker``, the same filter with the lens in the state (plumb_bob k1, k2
  or the equidistant fisheye's coefficients after the internals), and its ``LensNoise``.
* ``consistency``: the monitor of the residuals' correlation over frames, whose factor
  inflates the covariances the tracker reports (frame mode's ``core.frame_covariance``
  runs one of its own for its lag-one factor).

The package exports the tracker's names (``from .tracking import Tracker, TrackerConfig``);
the others are imported from their modules (``from .tracking.lens import RadialTracker``).
"""

from .config import INTERNALS_MODELS, MOTION_MODELS, TrackerConfig
from .tracker import STATUSES, Tracker, TrackPrediction, TrackResult

__all__ = ['Tracker', 'TrackerConfig', 'TrackPrediction', 'TrackResult', 'MOTION_MODELS',
           'INTERNALS_MODELS', 'STATUSES']
