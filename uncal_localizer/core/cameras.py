"""
Intrinsics models as a parameter, and the projection with analytic Jacobians.

Models (which internals are estimated; the rest are held at given values):

* ``'free'``: fx, fy, u0, v0 (the paper's model, Eq. 2; 4 internals).
* ``'square'``: f = fx = fy, u0, v0 (3 internals).
* ``'focal'``: f = fx = fy; the principal point is given (default: the image centre).
* ``'calibrated'``: nothing; all four internals are given.

Pose parameterisation used by the Jacobians and by the covariance (REP 103 order):
the state is (c, phi) with c the camera centre in the world frame and phi a rotation
about the *world* X, Y, Z axes applied to the camera->world orientation R_wc = R^T, i.e.
a left perturbation of R_wc:

    R_wc <- exp([dphi]x) R_wc,   c <- c + dc,   hence   R <- R exp(-[dphi]x).

With R the world->camera rotation, X_cam = R (X - c), so d X_cam / dc = -R and
d X_cam / dphi = [X_cam]x R. The Jacobian columns are ordered (c_x, c_y, c_z, phi_x, phi_y,
phi_z, internals...), which is the geometry_msgs/PoseWithCovariance order for the first 6.
Residual rows are stacked: all u first, then all v.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from .candidate import Intrinsics
from .errors import ImplausibleIntrinsicsError, LocalizationError
from .rotations import exp_so3

MODEL_NAMES = ('free', 'square', 'focal', 'calibrated')

_INTERNAL_NAMES = {
    'free': ('fx', 'fy', 'u0', 'v0'),
    'square': ('f', 'u0', 'v0'),
    'focal': ('f',),
    'calibrated': (),
}

# Fewest landmarks each model accepts. 'free' solves 5 (minimal, ambiguous; 6 give a
# unique linear DLT start); 'square' starts from the 6-point DLT; 'focal' and
# 'calibrated' start from P3P on 4 points (3 plus one to choose among P3P's roots).
_MIN_LANDMARKS = {'free': 5, 'square': 6, 'focal': 4, 'calibrated': 4}

# Whether the model stays observable with all landmarks on one plane: a plane gives a
# homography (8 DOF), which cannot fix 6 pose + 4 (free) or + 3 (square) internals.
_SURVIVES_COPLANAR = {'free': False, 'square': False, 'focal': True, 'calibrated': True}


@dataclass(frozen=True)
class CameraModel:
    """
    An intrinsics model: its name and the held values of the internals it does not fit.

    ``fixed`` holds the values used for the internals that are not free (for 'focal' its
    u0, v0; for 'calibrated' all four); its entries for free internals are ignored.
    """

    name: str
    fixed: Optional[Intrinsics] = None

    @property
    def internal_names(self) -> Tuple[str, ...]:
        """Return the names of the free internals, in parameter order."""
        return _INTERNAL_NAMES[self.name]

    @property
    def n_internals(self) -> int:
        """Return the number of free internals."""
        return len(_INTERNAL_NAMES[self.name])

    @property
    def n_parameters(self) -> int:
        """Return the number of estimated parameters: 6 pose + the free internals."""
        return 6 + self.n_internals

    @property
    def min_landmarks(self) -> int:
        """Return the fewest landmarks this model accepts."""
        return _MIN_LANDMARKS[self.name]

    @property
    def unique_min_landmarks(self) -> int:
        """Return the fewest landmarks that give a generically unique solution."""
        return 6 if self.name == 'free' else self.min_landmarks

    @property
    def survives_coplanar(self) -> bool:
        """Return whether all-coplanar landmarks still determine pose and internals."""
        return _SURVIVES_COPLANAR[self.name]

    def pack(self, intrinsics: Intrinsics) -> np.ndarray:
        """Return the free internals of ``intrinsics`` as a parameter vector."""
        if self.name == 'calibrated':
            return np.zeros(0)
        return np.array(pinhole_values(self.name, intrinsics), dtype=float)

    def unpack(self, params: np.ndarray) -> Intrinsics:
        """Return the Intrinsics for a parameter vector (held values fill the rest)."""
        p = np.asarray(params, dtype=float)
        if self.name == 'free':
            return Intrinsics(float(p[0]), float(p[1]), float(p[2]), float(p[3]))
        if self.name == 'square':
            return Intrinsics(float(p[0]), float(p[0]), float(p[1]), float(p[2]))
        fixed = self.fixed
        if self.name == 'focal':
            return Intrinsics(float(p[0]), float(p[0]), fixed.u0, fixed.v0)
        return fixed

    def coerce(self, intrinsics: Intrinsics) -> Intrinsics:
        """Return the nearest internals this model can represent (held values imposed)."""
        return self.unpack(self.pack(intrinsics))

    def expand(self, params: np.ndarray) -> Tuple[float, float, float, float]:
        """Return (fx, fy, u0, v0) for a parameter vector, as floats."""
        name = self.name
        if name == 'free':
            return float(params[0]), float(params[1]), float(params[2]), float(params[3])
        if name == 'square':
            f = float(params[0])
            return f, f, float(params[1]), float(params[2])
        fixed = self.fixed
        if name == 'focal':
            f = float(params[0])
            return f, f, fixed.u0, fixed.v0
        return fixed.fx, fixed.fy, fixed.u0, fixed.v0

    def projector(self, points_t: np.ndarray) -> 'Projector':
        """Return the projection + Jacobian evaluator for (3, n) points (see Projector)."""
        return Projector(points_t, self)

    def internals_jacobian(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Return d(u; v)/d(internals), (2n, p), given normalised coordinates a = x/z, b = y/z."""
        n = a.shape[0]
        jac = np.zeros((2 * n, self.n_internals))
        if self.name == 'free':
            jac[:n, 0] = a
            jac[n:, 1] = b
            jac[:n, 2] = 1.0
            jac[n:, 3] = 1.0
        elif self.name == 'square':
            jac[:n, 0] = a
            jac[n:, 0] = b
            jac[:n, 1] = 1.0
            jac[n:, 2] = 1.0
        elif self.name == 'focal':
            jac[:n, 0] = a
            jac[n:, 0] = b
        return jac


def pinhole_values(name: str, intrinsics: Intrinsics) -> list:
    """Return the free pinhole internals of model ``name`` in ``intrinsics``, as a list."""
    k = intrinsics
    if name == 'free':
        return [k.fx, k.fy, k.u0, k.v0]
    if name == 'square':
        return [0.5 * (k.fx + k.fy), k.u0, k.v0]
    if name == 'focal':
        return [0.5 * (k.fx + k.fy)]
    return []


def make_camera_model(name: str, *, principal_point=None, intrinsics: Optional[Intrinsics] = None,
                      image_size=None) -> CameraModel:
    """
    Build a CameraModel, checking that the internals it holds fixed are given.

    'focal' takes ``principal_point`` (u0, v0) or, failing that, the image centre
    (width / 2, height / 2) of ``image_size``; 'calibrated' takes ``intrinsics``.
    """
    if name not in MODEL_NAMES:
        raise LocalizationError(f'unknown intrinsics model {name!r}; use one of {MODEL_NAMES}')
    if name == 'focal':
        if principal_point is None and intrinsics is not None:
            principal_point = (intrinsics.u0, intrinsics.v0)
        if principal_point is None:
            if image_size is None:
                raise ImplausibleIntrinsicsError(
                    "model 'focal' needs the principal point: pass principal_point=(u0, v0) "
                    'or image_size=(width, height) to use the image centre')
            principal_point = (0.5 * float(image_size[0]), 0.5 * float(image_size[1]))
        u0, v0 = (float(x) for x in principal_point)
        return CameraModel('focal', Intrinsics(1.0, 1.0, u0, v0))
    if name == 'calibrated':
        if intrinsics is None:
            raise ImplausibleIntrinsicsError(
                "model 'calibrated' needs intrinsics=Intrinsics(fx, fy, u0, v0); "
                "without a calibration use model='focal' or 'free'")
        return CameraModel('calibrated', intrinsics)
    return CameraModel(name, None)


def retract(rotation: np.ndarray, camera_position: np.ndarray,
            delta: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Apply a pose step (dc, dphi) in the convention of this module; return (R, c)."""
    return rotation @ exp_so3(-delta[3:6]), camera_position + delta[:3]


def project_points(points_world: np.ndarray, rotation: np.ndarray, camera_position: np.ndarray,
                   model: CameraModel, params: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return (pixels (n, 2), depths (n,)) for a pose (R world->camera, c) and internals."""
    cam = (points_world - camera_position) @ rotation.T
    fx, fy, u0, v0 = model.expand(params)
    z = cam[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        pixels = np.column_stack((fx * cam[:, 0] / z + u0, fy * cam[:, 1] / z + v0))
    return pixels, z


def project_with_jacobian(points_world: np.ndarray, rotation: np.ndarray,
                          camera_position: np.ndarray, model: CameraModel,
                          params: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (u;v stacked (2n,), depths (n,), Jacobian (2n, 6 + p)) at a pose and internals.

    Columns: (c, phi) as in the module docstring (REP 103 order), then the model's free
    internals.
    """
    projector = model.projector(np.ascontiguousarray(np.asarray(points_world, dtype=float).T))
    rotation = np.asarray(rotation, dtype=float)
    translation = -rotation @ np.asarray(camera_position, dtype=float)
    predicted, depth, jac_t = projector(rotation, translation, params)
    return predicted, depth, camera_to_world_jacobian(jac_t.T, rotation)


def camera_to_world_jacobian(jacobian: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """
    Convert Jacobian columns from camera-frame (tau, omega) to REP 103 (c, phi).

    The refinement's inner loop perturbs the world->camera pose on the left, in the camera
    frame: R <- exp([omega]x) R, t <- exp([omega]x) t + tau. To first order that is
    dc = -R^T tau and dphi = -R^T omega, so d/d(c, phi) = d/d(tau, omega) (-R, -R).
    """
    out = np.array(jacobian, dtype=float, copy=True)
    out[:, 0:3] = -jacobian[:, 0:3] @ rotation
    out[:, 3:6] = -jacobian[:, 3:6] @ rotation
    return out


def camera_to_world_covariance(covariance: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Convert a (6 + p)^2 covariance from camera-frame (tau, omega) to REP 103 (c, phi)."""
    size = covariance.shape[0]
    g = np.eye(size)
    g[0:3, 0:3] = g[3:6, 3:6] = -rotation.T
    return g @ covariance @ g.T


# Signs of the (ab, 1 + b^2) and (1 + a^2, ab) rows in d(u, v)/d omega (read only).
_OMEGA_SIGN = np.array([[[-1.0], [-1.0]], [[1.0], [1.0]]])
_OMEGA_SIGN.flags.writeable = False


class Projector:
    """
    Projection + transposed Jacobian for fixed points and model, with reused buffers.

    Works in the inner-loop parameterisation (camera-frame tau, omega, see
    camera_to_world_jacobian) with X_cam = R X + t, so that no per-point rotation enters the
    Jacobian: d X_cam / d tau = I, d X_cam / d omega = -[X_cam]x. The transposed layout keeps
    rows contiguous and the constant rows are written once. Returned arrays are fresh.
    """

    def __init__(self, points_t: np.ndarray, model: CameraModel) -> None:
        """Allocate the buffers for (3, n) points and a model."""
        self.points_t = points_t
        self.model = model
        n = points_t.shape[1]
        self.n = n
        rows = 6 + model.n_internals
        jac_t = np.zeros((rows, 2 * n))
        if model.name == 'free':
            jac_t[8, :n] = 1.0
            jac_t[9, n:] = 1.0
        elif model.name == 'square':
            jac_t[7, :n] = 1.0
            jac_t[8, n:] = 1.0
        self._jac_t = jac_t
        self._view = jac_t.reshape(rows, 2, n)
        # d(u, v)/d tau diagonal: rows (0, u) and (1, v), at flat offsets 0 and 3 n: one
        # (2, n) view.
        self._diagonal = jac_t.reshape(-1)[:4 * n].reshape(4, n)[::3]
        self._focal, self._centre, self._signed = (np.empty((2, 1)) for _ in range(3))
        # Rows 3, 4 of the (u, v) blocks: (ab, 1 + b^2) and (1 + a^2, ab), filled per call.
        self._omega = np.empty((2, 2, n))
        self._squares = self._omega.reshape(4, n)[2:0:-1]
        self._omega_sign = _OMEGA_SIGN
        self._name = model.name

    def __call__(self, rotation: np.ndarray, translation: np.ndarray,
                 params: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (u;v stacked (2n,), depths (n,), J^T (6 + p, 2n)) for X_cam = R X + t."""
        fx, fy, u0, v0 = self.model.expand(params)
        cam = rotation @ self.points_t
        cam += translation[:, None]
        iz = 1.0 / cam[2]
        ab2 = cam[:2] * iz
        f2 = self._focal
        f2[0, 0] = fx
        f2[1, 0] = fy
        centre = self._centre
        centre[0, 0] = u0
        centre[1, 0] = v0
        predicted = ab2 * f2
        predicted += centre
        jv = self._view
        fiz2 = np.multiply(f2, iz, out=self._diagonal)
        np.multiply(fiz2, ab2, out=jv[2])
        np.negative(jv[2], out=jv[2])
        # d(u, v)/d omega = d(u, v)/d X_cam (-[X_cam]x): rows -(ab, -(1 + a^2), b) fx and
        # -(1 + b^2, -ab, -a) fy.
        omega = self._omega
        np.multiply(ab2[0], ab2[1], out=omega[0, 0])
        omega[1, 1] = omega[0, 0]
        squares = np.multiply(ab2, ab2, out=self._squares)
        squares += 1.0
        np.multiply(omega, self._omega_sign * f2, out=jv[3:5])
        signed = self._signed
        signed[0, 0] = -fx
        signed[1, 0] = fy
        np.multiply(ab2[::-1], signed, out=jv[5])
        name = self._name
        if name == 'free':
            jv[6, 0] = ab2[0]
            jv[7, 1] = ab2[1]
        elif name == 'square' or name == 'focal':
            jv[6] = ab2
        return predicted.ravel(), cam[2], self._jac_t.copy()
