"""uncal_localizer: camera pose from known landmarks without camera calibration."""

from .core.errors import (ConvergenceError, DegenerateConfigurationError, DuplicateIdError,
                          ImplausibleIntrinsicsError, LocalizationError, NonFiniteInputError,
                          PointsBehindCameraError, ShapeMismatchError, TooFewLandmarksError)
from .core.pose import PoseEstimate, solve_pose

__all__ = [
    'ConvergenceError', 'DegenerateConfigurationError', 'DuplicateIdError',
    'ImplausibleIntrinsicsError', 'LocalizationError', 'NonFiniteInputError',
    'PointsBehindCameraError', 'PoseEstimate', 'ShapeMismatchError', 'TooFewLandmarksError',
    'solve_pose',
]
