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
from functools import lru_cache
from typing import Optional, Tuple

import numpy as np

from ..candidate import Intrinsics
from ..errors import ImplausibleIntrinsicsError, LocalizationError
from ..rotations import exp_so3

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


# The pinhole Jacobian as a matrix product: every entry of (u; v) and of the transposed
# Jacobian is a sum of fx, fy, u0, v0 or 1 times one of the per-point monomials below, so
# J^T = T(fx, fy, u0, v0) B with B the (9, n) monomials and T a (2 p, 9) table (one matmul
# instead of a dozen small array operations; (u; v) themselves are computed as before).
_MONOMIALS = ('1', 'a', 'b', 'iz', 'a iz', 'b iz', 'a2', 'b2', 'ab')
_VALUES = ('fx', 'fy', 'u0', 'v0', '1')
# Rows (J^T row, 0 = u / 1 = v) -> {monomial: (value, sign)}: d/d tau = d/d X_cam, d/d omega
# = d/d X_cam (-[X_cam]x) (rows -(ab, -(1 + a^2), b) fx and -(1 + b^2, -ab, -a) fy).
_POSE_ENTRIES = {
    (0, 0): {'iz': ('fx', 1.0)},
    (1, 1): {'iz': ('fy', 1.0)},
    (2, 0): {'a iz': ('fx', -1.0)}, (2, 1): {'b iz': ('fy', -1.0)},
    (3, 0): {'ab': ('fx', -1.0)}, (3, 1): {'1': ('fy', -1.0), 'b2': ('fy', -1.0)},
    (4, 0): {'1': ('fx', 1.0), 'a2': ('fx', 1.0)}, (4, 1): {'ab': ('fy', 1.0)},
    (5, 0): {'b': ('fx', -1.0)}, (5, 1): {'a': ('fy', 1.0)},
}
_INTERNAL_ENTRIES = {
    'free': {(6, 0): {'a': ('1', 1.0)}, (7, 1): {'b': ('1', 1.0)},
             (8, 0): {'1': ('1', 1.0)}, (9, 1): {'1': ('1', 1.0)}},
    'square': {(6, 0): {'a': ('1', 1.0)}, (6, 1): {'b': ('1', 1.0)},
               (7, 0): {'1': ('1', 1.0)}, (8, 1): {'1': ('1', 1.0)}},
    'focal': {(6, 0): {'a': ('1', 1.0)}, (6, 1): {'b': ('1', 1.0)}},
    'calibrated': {},
}


def _value_map(model: CameraModel) -> Tuple[np.ndarray, np.ndarray]:
    """Return (E, e) with (fx, fy, u0, v0, 1) = E params + e for the model's parameters."""
    q = model.n_internals
    e_matrix = np.zeros((5, q))
    e_vector = np.zeros(5)
    e_vector[4] = 1.0
    fixed = model.fixed
    if model.name == 'free':
        e_matrix[:4, :4] = np.eye(4)
    elif model.name == 'square':
        e_matrix[0, 0] = e_matrix[1, 0] = e_matrix[2, 1] = e_matrix[3, 2] = 1.0
    elif model.name == 'focal':
        e_matrix[0, 0] = e_matrix[1, 0] = 1.0
        e_vector[2:4] = fixed.u0, fixed.v0
    else:
        e_vector[:4] = fixed.fx, fixed.fy, fixed.u0, fixed.v0
    return e_matrix, e_vector


@lru_cache(maxsize=64)
def _projection_table(model: CameraModel) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (A, a0): the flattened table T = A params + a0, 2 p x 9 entries each.

    Memoised per model (a frozen value; read-only results): a refinement builds a projector
    per call.
    """
    rows = 6 + model.n_internals
    linear = np.zeros((2 * rows, len(_MONOMIALS), len(_VALUES)))

    def put(row: int, entries: dict) -> None:
        for monomial, (value, sign) in entries.items():
            linear[row, _MONOMIALS.index(monomial), _VALUES.index(value)] = sign

    for (r, c), entries in {**_POSE_ENTRIES, **_INTERNAL_ENTRIES[model.name]}.items():
        put(2 * r + c, entries)
    e_matrix, e_vector = _value_map(model)
    flat = linear.reshape(-1, len(_VALUES))
    table, table0 = np.ascontiguousarray(flat @ e_matrix), flat @ e_vector
    table.flags.writeable = table0.flags.writeable = False
    return table, table0


class Projector:
    """
    Projection + transposed Jacobian for fixed points and model, with reused buffers.

    Works in the inner-loop parameterisation (camera-frame tau, omega, see
    camera_to_world_jacobian) with X_cam = R X + t, so that no per-point rotation enters the
    Jacobian: d X_cam / d tau = I, d X_cam / d omega = -[X_cam]x. Every entry is a value of
    the internals times a monomial of (a, b, 1 / z) (see _MONOMIALS), so the Jacobian is one
    product of a small table with the monomials. ``points_t`` may be rebound between calls
    (same n). Returned arrays are fresh.
    """

    def __init__(self, points_t: np.ndarray, model: CameraModel) -> None:
        """Allocate the buffers for (3, n) points and a model."""
        self.points_t = points_t
        self.model = model
        n = points_t.shape[1]
        self.n = n
        self._rows = 6 + model.n_internals
        self._table, self._table0 = _projection_table(model)
        self._has_params = model.n_internals > 0
        monomials = np.empty((len(_MONOMIALS), n))
        monomials[0] = 1.0
        self._monomials = monomials
        self._focal, self._centre = np.empty((2, 1)), np.empty((2, 1))

    def __call__(self, rotation: np.ndarray, translation: np.ndarray,
                 params: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (u;v stacked (2n,), depths (n,), J^T (6 + p, 2n)) for X_cam = R X + t."""
        cam = rotation @ self.points_t
        cam += translation[:, None]
        mono = self._monomials
        iz = np.divide(1.0, cam[2], out=mono[3])
        ab = np.multiply(cam[:2], iz, out=mono[1:3])
        np.multiply(ab, iz, out=mono[4:6])
        np.multiply(ab, ab, out=mono[6:8])
        np.multiply(ab[0], ab[1], out=mono[8])
        if self._has_params:
            table = self._table @ params
            table += self._table0
        else:
            table = self._table0
        out = table.reshape(-1, len(_MONOMIALS)) @ mono
        rows = self._rows
        # The projection itself as (a, b) f + c, two roundings as ever: a noise-free fit
        # that ends at a residual of 1e-13 px keeps its last bits (the table's product
        # may fuse them), which an exactly determined problem downstream can amplify.
        fx, fy, u0, v0 = self.model.expand(params)
        focal, centre = self._focal, self._centre
        focal[0, 0], focal[1, 0] = fx, fy
        centre[0, 0], centre[1, 0] = u0, v0
        predicted = ab * focal
        predicted += centre
        return predicted.ravel(), cam[2], out.reshape(rows, 2 * self.n)

    def with_k1_row(self, rotation: np.ndarray, translation: np.ndarray,
                    params: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return __call__'s outputs with J^T's row of a plumb_bob k1 at k1 = 0 appended.

        That row is d(u, v)/dk1 = (fx a r^2, fy b r^2): the Jacobian of the model with one
        radial coefficient at zero distortion (``radial.RadialProjector`` at k1 = 0), which
        the score test of k1 at a pinhole fit needs, at the pinhole projection's cost.
        """
        predicted, depth, jac_t = self(rotation, translation, params)
        mono = self._monomials
        fx, fy, _, _ = self.model.expand(params)
        rows = self._rows
        out = np.empty((rows + 1, 2 * self.n))
        out[:rows] = jac_t
        row = out[rows].reshape(2, self.n)
        np.multiply(mono[1:3], mono[6] + mono[7], out=row)
        row[0] *= fx
        row[1] *= fy
        return predicted, depth, out
