"""
uncal_localizer: camera pose from known landmarks without camera calibration.

The public API (``from uncal_localizer import solve_pose, triangulate, ...``) is loaded on
first use (PEP 562), so that importing a subpackage, such as the node executables that set
up BLAS threads before numpy loads (nodes/executables.py), does not import numpy and scipy
first.
"""

from importlib import import_module
from typing import Any, List

# Each public name and the module that defines it.
_API = {
    'Candidate': '.core.candidate', 'Intrinsics': '.core.candidate',
    'ConvergenceError': '.core.errors', 'DegenerateConfigurationError': '.core.errors',
    'DuplicateIdError': '.core.errors', 'ImplausibleIntrinsicsError': '.core.errors',
    'LocalizationError': '.core.errors', 'NonFiniteInputError': '.core.errors',
    'PointsBehindCameraError': '.core.errors', 'ShapeMismatchError': '.core.errors',
    'TooFewLandmarksError': '.core.errors',
    'PoseEstimate': '.core.pose', 'solve_pose': '.core.pose',
    'InsufficientConstraintsError': '.core.structure', 'interpolate_pose': '.core.structure',
    'InterpolationResult': '.core.structure', 'NotConvergedError': '.core.structure',
    'Observations': '.core.structure',
    'StructureError': '.core.structure', 'StructureResult': '.core.structure',
    'TooFewViewsError': '.core.structure', 'triangulate': '.core.structure',
    'TwoViewAmbiguityError': '.core.structure', 'View': '.core.structure',
}

__all__ = sorted(_API, key=str.lower)


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use and cache the name here."""
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}') from None
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> List[str]:
    """List the public API with the module's own names."""
    return sorted(set(globals()) | set(_API))
