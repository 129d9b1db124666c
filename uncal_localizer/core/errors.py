"""Refusals: every bad input raises a ValueError subclass whose message says what to change."""


class LocalizationError(ValueError):
    """Base of every refusal raised by the core; catch this to handle them all."""


class NonFiniteInputError(LocalizationError):
    """An input array holds NaN or infinity."""


class ShapeMismatchError(LocalizationError):
    """Input arrays have the wrong shape or disagree in length."""


class DuplicateIdError(LocalizationError):
    """The same landmark id appears twice."""


class TooFewLandmarksError(LocalizationError):
    """Fewer landmarks than the intrinsics model needs."""


class DegenerateConfigurationError(LocalizationError):
    """Landmarks are coplanar, collinear or otherwise degenerate for the chosen model."""


class PointsBehindCameraError(LocalizationError):
    """No pose puts the landmarks in front of the camera."""


class ImplausibleIntrinsicsError(LocalizationError):
    """The estimated or given internals are outside a sane range."""


class ConvergenceError(LocalizationError):
    """The solver did not converge to an estimate it can stand behind."""
