"""uncal_localizer: camera pose from known landmarks without camera calibration."""

from .core.candidate import Candidate, Intrinsics
from .core.errors import (ConvergenceError, DegenerateConfigurationError, DuplicateIdError,
                          ImplausibleIntrinsicsError, LocalizationError, NonFiniteInputError,
                          PointsBehindCameraError, ShapeMismatchError, TooFewLandmarksError)
from .core.pose import PoseEstimate, solve_pose
from .core.structure import (InsufficientConstraintsError, interpolate_pose,
                             InterpolationResult, Observations, StructureError,
                             StructureResult, TooFewViewsError, triangulate,
                             TwoViewAmbiguityError, View)

__all__ = [
    'Candidate', 'ConvergenceError', 'DegenerateConfigurationError', 'DuplicateIdError',
    'ImplausibleIntrinsicsError', 'InsufficientConstraintsError', 'InterpolationResult',
    'Intrinsics', 'LocalizationError', 'NonFiniteInputError', 'Observations',
    'PointsBehindCameraError', 'PoseEstimate', 'ShapeMismatchError', 'StructureError',
    'StructureResult', 'TooFewLandmarksError', 'TooFewViewsError', 'TwoViewAmbiguityError',
    'View', 'interpolate_pose', 'solve_pose', 'triangulate',
]
