"""
A Gaussian prior on the slowly varying camera internals: principal point and aspect ratio.

Why: landmarks on one plane (a wall of tags) give one homography per view, 8 numbers, while
a camera with free internals has 6 pose + 4 internal unknowns. One view leaves two
directions free; views from different directions fix all four internals (Zhang's
calibration: each view adds two constraints on the internals). The tracker therefore keeps
the internals in its state and needs, before enough views have been seen, a statement of
how much is known about them without the data: a datasheet, an old calibration, or the
default here, the image centre and square pixels with the spread of real lenses.

The prior is over (u0, v0, a) with a = fx / fy: independent Gaussians N(principal_point,
principal_point_std_px^2 I) and N(aspect, aspect_std^2). The focal length itself has no
prior (a zoom changes it at any time); ``internals_mean_covariance`` expresses the prior
over the tracker's (fx, fy, u0, v0) at a focal length f with a wide spread along the zoom.

Defaults: principal point at the image centre with a standard deviation of
DEFAULT_PRINCIPAL_POINT_STD of the image diagonal (40 px at 640 x 480; real principal
points sit 10-40 px off the centre, OpenCV's ChArUco tutorial camera 38 px) and aspect
1 +- DEFAULT_ASPECT_STD (real sensors are within a few per cent of square pixels).
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

DEFAULT_PRINCIPAL_POINT_STD = 0.05
DEFAULT_ASPECT_STD = 0.02
# Relative spread of the focal length in the prior over (fx, fy): the zoom is unknown, so
# the prior carries no information along it beyond this (100 %: the data decide).
FOCAL_PRIOR_SPREAD = 1.0


@dataclass(frozen=True)
class InternalsPrior:
    """
    Independent Gaussian prior on the principal point (px) and the aspect fx / fy.

    Build it with ``InternalsPrior.from_settings`` to get the defaults and clear errors.
    """

    principal_point: Tuple[float, float]
    principal_point_std_px: float
    aspect: float = 1.0
    aspect_std: float = DEFAULT_ASPECT_STD

    def __post_init__(self) -> None:
        """Refuse a prior that is not a proper (finite, positive-spread) Gaussian."""
        centre = tuple(float(x) for x in self.principal_point)
        if len(centre) != 2 or not all(math.isfinite(x) for x in centre):
            raise ValueError(f'principal_point must be 2 finite values (u0, v0) in pixels, got '
                             f'{self.principal_point}')
        object.__setattr__(self, 'principal_point', centre)
        if not (math.isfinite(self.principal_point_std_px) and self.principal_point_std_px > 0):
            raise ValueError(f'principal_point_std_px must be a positive number of pixels, got '
                             f'{self.principal_point_std_px}')
        if not (math.isfinite(self.aspect) and 0.5 <= self.aspect <= 2.0):
            raise ValueError(f'aspect (fx / fy) must be between 0.5 and 2, got {self.aspect}')
        if not (math.isfinite(self.aspect_std) and 0.0 < self.aspect_std <= 0.5):
            raise ValueError(f'aspect_std must be in (0, 0.5] (a relative spread of fx / fy), '
                             f'got {self.aspect_std}')

    @classmethod
    def from_settings(cls, image_size: Optional[tuple], principal_point: Optional[tuple] = None,
                      principal_point_std_px: Optional[float] = None, aspect: float = 1.0,
                      aspect_std: float = DEFAULT_ASPECT_STD) -> Optional['InternalsPrior']:
        """
        Return the prior from settings, with the defaults, or None when nothing fixes it.

        The principal point defaults to the centre of ``image_size`` and its spread to
        DEFAULT_PRINCIPAL_POINT_STD of the image diagonal (without an image size, of twice
        the principal point's distance from the corner, about the diagonal); with neither
        an image size nor a principal point the prior is None (nothing says where the
        principal point is).
        """
        if principal_point is None:
            if image_size is None:
                return None
            principal_point = (0.5 * float(image_size[0]), 0.5 * float(image_size[1]))
        if principal_point_std_px is None:
            width, height = (image_size if image_size is not None
                             else (2.0 * float(principal_point[0]),
                                   2.0 * float(principal_point[1])))
            principal_point_std_px = DEFAULT_PRINCIPAL_POINT_STD * math.hypot(
                float(width), float(height))
        return cls(tuple(principal_point), float(principal_point_std_px), float(aspect),
                   float(aspect_std))

    def mean_covariance(self, focal: float) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return the prior's mean and 4x4 covariance over (fx, fy, u0, v0) at focal length f.

        fx = s sqrt(a), fy = s / sqrt(a) with s ~ N(f, (FOCAL_PRIOR_SPREAD f)^2) and
        a ~ N(aspect, aspect_std^2), linearised at (f, aspect).
        """
        a = self.aspect
        root = math.sqrt(a)
        mean = np.array([focal * root, focal / root, *self.principal_point])
        jac = np.array([[root, 0.5 * focal / root], [1.0 / root, -0.5 * focal / root ** 3]])
        spread = np.diag([(FOCAL_PRIOR_SPREAD * focal) ** 2, self.aspect_std ** 2])
        covariance = np.zeros((4, 4))
        covariance[:2, :2] = jac @ spread @ jac.T
        covariance[2, 2] = covariance[3, 3] = self.principal_point_std_px ** 2
        return mean, covariance

    def information(self, names: Tuple[str, ...], params: np.ndarray) -> np.ndarray:
        """
        Return the prior information over a model's internals (``names``) at ``params``.

        Only (fx, fy, u0, v0) models carry the prior in full; a model with a shared focal
        'f' and free (u0, v0) ('square') carries the principal point part; other models
        (focal length only, or none) carry nothing: zeros.
        """
        p = len(names)
        out = np.zeros((p, p))
        if names == ('fx', 'fy', 'u0', 'v0'):
            focal = math.sqrt(max(float(params[0]) * float(params[1]), 1e-12))
            out[:, :] = np.linalg.inv(self.mean_covariance(focal)[1])
        elif names == ('f', 'u0', 'v0'):
            out[1, 1] = out[2, 2] = self.principal_point_std_px ** -2
        return out

    def mean(self, names: Tuple[str, ...], params: np.ndarray) -> np.ndarray:
        """Return the prior mean over a model's internals, the focal lengths at ``params``."""
        out = np.asarray(params, dtype=float).copy()
        if names == ('fx', 'fy', 'u0', 'v0'):
            focal = math.sqrt(max(float(params[0]) * float(params[1]), 1e-12))
            out[:] = self.mean_covariance(focal)[0]
        elif names == ('f', 'u0', 'v0'):
            out[1:3] = self.principal_point
        return out


__all__ = ['InternalsPrior', 'DEFAULT_PRINCIPAL_POINT_STD', 'DEFAULT_ASPECT_STD']
