"""
Known lens distortion applied to detections before the solver (ROS-free).

A camera calibrated once (K_cal, D) whose internals then drift or zoom: every detection is
mapped through the calibration's undistortion into the pinhole image of K_cal (OpenCV's
``undistortPoints`` with P = K_cal; ``fisheye.undistortPoints`` for ``equidistant``), and
the solver estimates the pinhole internals of that image as usual, in frame and tracking
mode alike (the tracker sees pinhole pixels and needs no change). An estimated distortion
is not applied here: tracking mode carries it in the filter state (``core.tracking.lens``).

What camera_info then publishes: the estimated K with this D and its distortion model.
With K unchanged since the calibration that is exact; after a zoom it is the calibration's
distortion attached to the new K, an approximation (the distortion of a zoom lens changes
with the zoom; re-estimate it with ``distortion`` in frame mode).
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence, Tuple

import cv2
import numpy as np

from .core.candidate import Intrinsics

DISTORTION_MODELS = ('plumb_bob', 'rational_polynomial', 'equidistant')
_COUNTS = {'plumb_bob': (5,), 'rational_polynomial': (8,), 'equidistant': (4,)}
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


@dataclass(frozen=True)
class LensCorrection:
    """Undistortion of raw detections through a calibration K, a model and its D."""

    intrinsics: Intrinsics
    model: str
    coefficients: Tuple[float, ...]

    def __post_init__(self) -> None:
        """Refuse a model or coefficient count OpenCV cannot undistort with."""
        if self.model not in DISTORTION_MODELS:
            raise ValueError(f"distortion model '{self.model}' is not one of "
                             f"{', '.join(DISTORTION_MODELS)}")
        if len(self.coefficients) not in _COUNTS[self.model]:
            raise ValueError(f'distortion model {self.model} takes '
                             f'{_COUNTS[self.model][0]} coefficients, got '
                             f'{len(self.coefficients)}')
        if not all(math.isfinite(c) for c in self.coefficients):
            raise ValueError(f'distortion coefficients must be finite, got {self.coefficients}')
        k = self.intrinsics
        if not (k.fx > 0 and k.fy > 0 and all(math.isfinite(v) for v in k.as_array())):
            raise ValueError(f'the calibration K of the distortion is not valid: {k}')

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Return the (n, 2) pinhole pixels (in K_cal's image) of raw (n, 2) detections."""
        if len(pixels) == 0:
            return np.asarray(pixels, dtype=float).reshape(0, 2)
        k = self.intrinsics.matrix
        raw = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        d = np.asarray(self.coefficients, dtype=np.float64)
        return _undistort(raw, k, d, self.model == 'equidistant').reshape(-1, 2)

    def camera_info_distortion(self) -> Tuple[str, Tuple[float, ...]]:
        """Return (distortion_model, D) for CameraInfo."""
        return self.model, tuple(float(c) for c in self.coefficients)


def _undistort(raw: np.ndarray, k: np.ndarray, d: np.ndarray, fisheye: bool) -> np.ndarray:
    """
    Call OpenCV's undistortion with a tight stopping rule where this OpenCV takes one.

    OpenCV 4.6 (Ubuntu 24.04's) has no criteria argument on fisheye.undistortPoints and
    names the iterative plumb_bob one undistortPointsIter; 4.7+ and 5.x take criteria.
    """
    if fisheye:
        try:
            return cv2.fisheye.undistortPoints(raw, k, d, P=k, criteria=_CRITERIA)
        except (TypeError, cv2.error):
            return cv2.fisheye.undistortPoints(raw, k, d, P=k)
    iterative = getattr(cv2, 'undistortPointsIter', None)
    if iterative is not None:
        return iterative(raw, k, d, None, k, _CRITERIA)
    return cv2.undistortPoints(raw, k, d, P=k, criteria=_CRITERIA)


def lens_from_parameters(coefficients: Sequence[float], model: str,
                         intrinsics: Optional[Intrinsics]) -> Optional[LensCorrection]:
    """Return the LensCorrection of the distortion parameters, or None when none is given."""
    if not coefficients:
        return None
    if intrinsics is None:
        raise ValueError('distortion_coefficients need the calibration they belong to: set '
                         'intrinsics to its [fx, fy, u0, v0]')
    return LensCorrection(intrinsics, model, tuple(float(c) for c in coefficients))
