"""
Cramér-Rao bounds for pose (+ internals) from pixel observations with Gaussian noise.

Fisher information F = J^T W J with J the Jacobian of the stacked pixels (u; v) w.r.t.
(c, phi, free internals) at the true pose (see ``cameras`` for the REP 103
parameterisation) and W = 1 / sigma^2 per coordinate. The bound on any unbiased estimator
of the pose with the internals unknown is the pose block of F^-1 (which is the inverse of
the Schur complement: the internals are marginalised, not fixed).
"""

from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from .cameras import CameraModel, make_camera_model, project_with_jacobian
from .candidate import Candidate


@dataclass(frozen=True)
class PoseBound:
    """The Cramér-Rao bound: Fisher information, its inverse and the marginal blocks."""

    fisher: np.ndarray
    covariance: np.ndarray
    position_covariance: np.ndarray
    rotation_covariance: np.ndarray
    intrinsics_covariance: np.ndarray

    @property
    def position_rms(self) -> float:
        """Return the bound on the RMS camera-centre error, sqrt(trace), metres."""
        return float(np.sqrt(np.trace(self.position_covariance)))

    @property
    def rotation_rms(self) -> float:
        """Return the bound on the RMS rotation error, sqrt(trace), radians."""
        return float(np.sqrt(np.trace(self.rotation_covariance)))


def cramer_rao_bound(truth: Candidate, points_world: np.ndarray, sigma_px: float = 1.0,
                     model: Union[str, CameraModel] = 'free',
                     sigmas: Optional[np.ndarray] = None) -> PoseBound:
    """Return the CRB at the true camera for i.i.d. noise sigma_px (or per-point sigmas)."""
    if isinstance(model, str):
        model = make_camera_model(model, intrinsics=truth.intrinsics,
                                  principal_point=(truth.intrinsics.u0, truth.intrinsics.v0))
    points = np.asarray(points_world, dtype=float)
    n = len(points)
    _, _, jac = project_with_jacobian(points, truth.rotation, truth.camera_position, model,
                                      model.pack(truth.intrinsics))
    if sigmas is None:
        weight = np.full(2 * n, 1.0 / sigma_px ** 2)
    else:
        s = np.asarray(sigmas, dtype=float)
        weight = np.concatenate((1.0 / s ** 2, 1.0 / s ** 2))
    fisher = (jac.T * weight) @ jac
    covariance = np.linalg.inv(fisher)
    return PoseBound(fisher, covariance, covariance[:3, :3], covariance[3:6, 3:6],
                     covariance[6:, 6:])
