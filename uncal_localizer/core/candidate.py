"""Small value types shared by the solvers, the robust layer and the refinement."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole internals with zero skew (Eq. 2): focal lengths and principal point, pixels."""

    fx: float
    fy: float
    u0: float
    v0: float

    @property
    def matrix(self) -> np.ndarray:
        """Return the 3x3 camera matrix A of Eq. 2."""
        return np.array([[self.fx, 0.0, self.u0], [0.0, self.fy, self.v0], [0.0, 0.0, 1.0]])

    def as_array(self) -> np.ndarray:
        """Return (fx, fy, u0, v0) as an array."""
        return np.array([self.fx, self.fy, self.u0, self.v0], dtype=float)


@dataclass(frozen=True)
class Candidate:
    """One pose hypothesis: world->camera X_cam = R X_world + t, with its internals."""

    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: Intrinsics

    @property
    def camera_position(self) -> np.ndarray:
        """Return the camera centre in the world frame, -R^T t."""
        return -self.rotation.T @ self.translation

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Project (n, 3) world points to (n, 2) pixels with Eq. 4 (and radial distortion)."""
        cam = points_world @ self.rotation.T + self.translation
        k = self.intrinsics
        a, b = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        k1, k2 = getattr(k, 'k1', 0.0), getattr(k, 'k2', 0.0)
        if k1 or k2:  # plumb_bob radial terms of a RadialIntrinsics (see ``radial``)
            r2 = a * a + b * b
            lens = 1.0 + r2 * (k1 + k2 * r2)
            a, b = a * lens, b * lens
        return np.column_stack((k.fx * a + k.u0, k.fy * b + k.v0))
