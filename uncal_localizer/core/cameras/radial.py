"""
Camera models with radial lens distortion: the ROS plumb_bob model with k1 (and k2) free.

A landmark at normalised camera coordinates (a, b) = (X / Z, Y / Z), r^2 = a^2 + b^2, is
seen at the pixel

    u = fx a L + u0,   v = fy b L + v0,   L = 1 + k1 r^2 + k2 r^4,

which is OpenCV's and ROS CameraInfo's ``plumb_bob`` with D = [k1, k2, 0, 0, 0] (Brown's
radial terms; tangential p1 = p2 = 0 and k3 = 0). The estimate is published in that model
as it is, so image_proc, ``cv2.undistortPoints`` and every rectifier read it unchanged.
``'radial1'`` frees k1 (k2 = 0), ``'radial2'`` both; they combine with the pinhole models of
``pinhole`` (free, square, focal): the distortion coefficients follow the internals in the
parameter vector.

The Jacobians are those of ``pinhole.Projector`` (camera-frame tau, omega inner-loop
parameterisation, columns tau, omega, internals) with the distortion's chain rule:
d(u, v) / d(a, b) = diag(fx, fy) (L I + 2 L' (a, b)^T (a, b)), L' = k1 + 2 k2 r^2.
"""

from dataclasses import dataclass
from functools import lru_cache
from typing import Optional, Tuple

import numpy as np

from .pinhole import _INTERNAL_NAMES, CameraModel, pinhole_values
from ..candidate import Intrinsics
from ..errors import LocalizationError

DISTORTIONS = ('none', 'radial1', 'radial2')
RADIAL_TERMS = {'none': 0, 'radial1': 1, 'radial2': 2}
_COEFFICIENT_NAMES = ('k1', 'k2', 'k3')
# Fewest landmarks for a distorted model: the 1-D radial camera that starts it is linear in
# 8 unknowns up to scale (7 points), and with 'free' + k1, k2 (12 parameters) 7 points
# leave 2 spare equations.
MIN_RADIAL_LANDMARKS = 7
# Newton iterations of the undistortion (radius by radius; converges in a few).
UNDISTORT_ITERATIONS = 20


@dataclass(frozen=True)
class RadialIntrinsics(Intrinsics):
    """Pinhole internals plus plumb_bob radial coefficients k1, k2 (normalised coordinates)."""

    k1: float = 0.0
    k2: float = 0.0

    @property
    def plumb_bob(self) -> Tuple[float, float, float, float, float]:
        """Return CameraInfo's D for distortion_model plumb_bob: (k1, k2, p1, p2, k3)."""
        return (float(self.k1), float(self.k2), 0.0, 0.0, 0.0)


def distortion_coefficients(intrinsics: Intrinsics) -> Tuple[float, float]:
    """Return (k1, k2) of ``intrinsics``: zeros for a pinhole camera."""
    if isinstance(intrinsics, RadialIntrinsics):
        return float(intrinsics.k1), float(intrinsics.k2)
    return 0.0, 0.0


def plumb_bob(intrinsics: Intrinsics) -> Tuple[float, float, float, float, float]:
    """Return the CameraInfo D (plumb_bob) of any internals: five zeros for a pinhole."""
    k1, k2 = distortion_coefficients(intrinsics)
    return (k1, k2, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DistortionEstimate:
    """
    Estimated radial distortion: the model, its plumb_bob coefficients and their covariance.

    ``coefficients`` is (k1, k2) (k2 = 0 for 'radial1'; the equidistant lens of 'fisheye3'
    has (k1, k2, k3)); ``covariance`` is over the free ones ((1, 1) to (3, 3)), marginalised
    over pose and internals. ``statistic`` is the
    model-selection F statistic against the pinhole fit on the same landmarks and
    ``threshold`` its critical value (NaN when no test was run). ``solved_in`` is the lens
    model the solver fitted: 'plumb_bob' (the coefficients are the fit's), or 'division'
    (auto's one-parameter lens, ``DivisionCameraModel``, with ``solved_coefficients``
    (lam,); the published k1, k2 are its nearest plumb_bob lens over the image and their
    covariance is lam's, propagated: rank one).
    """

    model: str
    coefficients: np.ndarray
    covariance: np.ndarray
    statistic: float = float('nan')
    threshold: float = float('nan')
    solved_in: str = 'plumb_bob'
    solved_coefficients: Optional[np.ndarray] = None

    @property
    def plumb_bob(self) -> Tuple[float, float, float, float, float]:
        """Return CameraInfo's D: (k1, k2, 0, 0, 0); a fisheye model has none (raises)."""
        if self.model.startswith('fisheye'):
            raise LocalizationError(f'distortion {self.model!r} is published as equidistant, '
                                    'not plumb_bob: use camera_info')
        return (float(self.coefficients[0]), float(self.coefficients[1]), 0.0, 0.0, 0.0)

    @property
    def camera_info(self) -> Tuple[str, Tuple[float, ...]]:
        """
        Return (distortion_model, D) as CameraInfo publishes the lens.

        plumb_bob (k1, k2, 0, 0, 0), or for 'fisheye1' / '2' / '3' equidistant (k1, k2, k3, 0).
        """
        k1, k2 = (float(c) for c in self.coefficients[:2])
        if self.model.startswith('fisheye'):
            k3 = float(self.coefficients[2]) if len(self.coefficients) > 2 else 0.0
            return 'equidistant', (k1, k2, k3, 0.0)
        return 'plumb_bob', (k1, k2, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RadialCameraModel(CameraModel):
    """A pinhole CameraModel (free, square, focal) with ``terms`` (1 or 2) radial coefficients."""

    terms: int = 1

    @property
    def distortion(self) -> str:
        """Return the distortion name: 'radial1' or 'radial2'."""
        return f'radial{self.terms}'

    @property
    def internal_names(self) -> Tuple[str, ...]:
        """Return the names of the free internals, then of the free coefficients."""
        return _INTERNAL_NAMES[self.name] + _COEFFICIENT_NAMES[:self.terms]

    @property
    def n_internals(self) -> int:
        """Return the number of free internals including the distortion coefficients."""
        return len(_INTERNAL_NAMES[self.name]) + self.terms

    @property
    def n_pinhole(self) -> int:
        """Return the number of free pinhole internals (before the coefficients)."""
        return len(_INTERNAL_NAMES[self.name])

    @property
    def min_landmarks(self) -> int:
        """Return the fewest landmarks this model accepts."""
        return MIN_RADIAL_LANDMARKS

    @property
    def unique_min_landmarks(self) -> int:
        """Return the fewest landmarks that give a generically unique solution."""
        return MIN_RADIAL_LANDMARKS

    @property
    def pinhole(self) -> CameraModel:
        """Return the same internals model without distortion."""
        return CameraModel(self.name, self.fixed)

    def pack(self, intrinsics: Intrinsics) -> np.ndarray:
        """Return the free internals and coefficients of ``intrinsics`` as a vector."""
        values = pinhole_values(self.name, intrinsics)
        values.extend(distortion_coefficients(intrinsics)[:self.terms])
        return np.array(values, dtype=float)

    def unpack(self, params: np.ndarray) -> RadialIntrinsics:
        """Return the RadialIntrinsics for a parameter vector (held values fill the rest)."""
        p = np.asarray(params, dtype=float)
        fx, fy, u0, v0 = self.expand(p)
        m = self.n_pinhole
        k1 = float(p[m])
        k2 = float(p[m + 1]) if self.terms > 1 else 0.0
        return RadialIntrinsics(fx, fy, u0, v0, k1, k2)

    def coerce(self, intrinsics: Intrinsics) -> RadialIntrinsics:
        """Return the nearest internals this model can represent (held values imposed)."""
        return self.unpack(self.pack(intrinsics))

    def internals_jacobian(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Not used for distorted models (their Jacobian depends on the coefficients)."""
        raise NotImplementedError('use RadialProjector for distorted models')

    def projector(self, points_t: np.ndarray) -> 'RadialProjector':
        """Return the projection + Jacobian evaluator for (3, n) points."""
        return RadialProjector(points_t, self)


def make_radial_model(pinhole: CameraModel, distortion: str) -> CameraModel:
    """
    Return ``pinhole`` with the radial terms of ``distortion`` ('none' returns it as is).

    'fisheye1' / 'fisheye2' / 'fisheye3' give the equidistant lens of ``fisheye``.
    """
    fisheye = distortion.startswith('fisheye')
    if distortion not in DISTORTIONS and not fisheye:
        raise LocalizationError(
            f'unknown distortion {distortion!r}; use one of '
            f'{DISTORTIONS + ("fisheye1", "fisheye2", "fisheye3", "auto")}')
    terms = 1 if fisheye else RADIAL_TERMS[distortion]
    if terms == 0:
        return pinhole
    if pinhole.name == 'calibrated':
        raise LocalizationError(
            "model 'calibrated' holds every internal fixed: with distortion to estimate use "
            "model 'focal' (or 'free'), or undistort the pixels with the known calibration")
    if fisheye:
        from .fisheye import FISHEYE_DISTORTIONS, make_fisheye_model
        if distortion not in FISHEYE_DISTORTIONS:
            raise LocalizationError(f'unknown distortion {distortion!r}; use one of '
                                    f'{DISTORTIONS + FISHEYE_DISTORTIONS + ("auto",)}')
        return make_fisheye_model(pinhole, distortion)
    return RadialCameraModel(pinhole.name, pinhole.fixed, terms)


def distort_normalised(ab: np.ndarray, k1: float, k2: float) -> np.ndarray:
    """Return plumb_bob-distorted normalised coordinates of (n, 2) undistorted ones."""
    r2 = np.einsum('ij,ij->i', ab, ab)
    return ab * (1.0 + r2 * (k1 + k2 * r2))[:, None]


def undistort_normalised(ab: np.ndarray, k1: float, k2: float) -> np.ndarray:
    """
    Invert ``distort_normalised`` on (n, 2) distorted normalised coordinates.

    Newton on the radius (the radial model moves points along their ray): solve
    rho (1 + k1 rho^2 + k2 rho^4) = r_d for rho from rho = r_d.
    """
    rd = np.sqrt(np.einsum('ij,ij->i', ab, ab))
    rho = rd.copy()
    for _ in range(UNDISTORT_ITERATIONS):
        r2 = rho * rho
        g = rho * (1.0 + r2 * (k1 + k2 * r2)) - rd
        dg = 1.0 + r2 * (3.0 * k1 + 5.0 * k2 * r2)
        step = g / np.where(np.abs(dg) > 1e-12, dg, 1e-12)
        rho -= step
        if np.max(np.abs(step), initial=0.0) < 1e-14:
            break
    with np.errstate(divide='ignore', invalid='ignore'):
        scale = np.where(rd > 0.0, rho / rd, 1.0)
    return ab * scale[:, None]


def project(points_world: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
            intrinsics: Intrinsics) -> np.ndarray:
    """Project (n, 3) world points to (n, 2) pixels with X_cam = R X + t, distortion included."""
    cam = np.asarray(points_world, dtype=float) @ np.asarray(rotation).T + translation
    with np.errstate(divide='ignore', invalid='ignore'):
        ab = cam[:, :2] / cam[:, 2:3]
    k1, k2 = distortion_coefficients(intrinsics)
    if k1 or k2:
        ab = distort_normalised(ab, k1, k2)
    elif hasattr(intrinsics, 'distort'):  # another lens model (core.cameras.fisheye)
        ab = intrinsics.distort(ab)
    k = intrinsics
    out = np.empty((len(ab), 2))
    np.add(k.fx * ab[:, 0], k.u0, out=out[:, 0])
    np.add(k.fy * ab[:, 1], k.v0, out=out[:, 1])
    return out


def undistort_pixels(pixels: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Return the pinhole pixels (same K) of (n, 2) plumb_bob-distorted radial pixels."""
    k1, k2 = distortion_coefficients(intrinsics)
    pix = np.asarray(pixels, dtype=float)
    other = hasattr(intrinsics, 'undistort')  # another lens model (core.cameras.fisheye)
    if not (k1 or k2 or other):
        return pix.copy()
    k = intrinsics
    ab = np.column_stack(((pix[:, 0] - k.u0) / k.fx, (pix[:, 1] - k.v0) / k.fy))
    ab = intrinsics.undistort(ab) if other else undistort_normalised(ab, k1, k2)
    return np.column_stack((k.fx * ab[:, 0] + k.u0, k.fy * ab[:, 1] + k.v0))


# The distorted Jacobian as a matrix product, as pinhole.Projector: with the lens L(r^2),
# its s = 2 dL / dr^2, P = L + s (a^2, b^2), Q = s a b, E = L + s r^2 and F = E + s, every
# entry of (u; v) and of the transposed Jacobian is fx, fy, u0, v0 or 1 times one of these
# per-point monomials (C1, C2, C3: the coefficients' factors, r^2 and r^4 for plumb_bob, dL /
# dlam for the division model); (u; v) are computed as (a L, b L) f + c. Derivation:
# d(u, v)/d X_cam = diag(fx, fy) (L I + s (a, b)^T (a, b)) (1 / z) [I | -(a, b)], and
# d X_cam / d omega = -[X_cam]x.
_RADIAL_MONOMIALS = ('1', 'a L', 'b L', 'iz P_a', 'iz P_b', 'iz Q', 'iz a E', 'iz b E', 'ab F',
                     'P_a + a2 E', 'P_b + b2 E', 'a C1', 'b C1', 'a C2', 'b C2', 'a C3',
                     'b C3')
_RADIAL_VALUES = ('fx', 'fy', 'u0', 'v0', '1')
_RADIAL_POSE = {
    (0, 0): ('iz P_a', 'fx', 1.0), (0, 1): ('iz Q', 'fy', 1.0),
    (1, 0): ('iz Q', 'fx', 1.0), (1, 1): ('iz P_b', 'fy', 1.0),
    (2, 0): ('iz a E', 'fx', -1.0), (2, 1): ('iz b E', 'fy', -1.0),
    (3, 0): ('ab F', 'fx', -1.0), (3, 1): ('P_b + b2 E', 'fy', -1.0),
    (4, 0): ('P_a + a2 E', 'fx', 1.0), (4, 1): ('ab F', 'fy', 1.0),
    (5, 0): ('b L', 'fx', -1.0), (5, 1): ('a L', 'fy', 1.0),
}
_RADIAL_INTERNALS = {
    'free': {(6, 0): ('a L', '1', 1.0), (7, 1): ('b L', '1', 1.0), (8, 0): ('1', '1', 1.0),
             (9, 1): ('1', '1', 1.0)},
    'square': {(6, 0): ('a L', '1', 1.0), (6, 1): ('b L', '1', 1.0), (7, 0): ('1', '1', 1.0),
               (8, 1): ('1', '1', 1.0)},
    'focal': {(6, 0): ('a L', '1', 1.0), (6, 1): ('b L', '1', 1.0)},
}


@lru_cache(maxsize=64)
def _radial_table(model: 'RadialCameraModel') -> Tuple[np.ndarray, np.ndarray, int]:
    """Return (A, a0, monomials used): T = A params + a0 over them (memoised, read-only)."""
    rows = 6 + model.n_internals
    m = model.n_pinhole
    used = 11 + 2 * model.terms
    entries = {**_RADIAL_POSE, **_RADIAL_INTERNALS[model.name]}
    for j in range(model.terms):
        entries[(6 + m + j, 0)] = (f'a C{j + 1}', 'fx', 1.0)
        entries[(6 + m + j, 1)] = (f'b C{j + 1}', 'fy', 1.0)
    linear = np.zeros((2 * rows, used, len(_RADIAL_VALUES)))
    for (r, c), (monomial, value, sign) in entries.items():
        linear[2 * r + c, _RADIAL_MONOMIALS.index(monomial), _RADIAL_VALUES.index(value)] = sign
    # (fx, fy, u0, v0, 1) = E params + e; the coefficients enter through the monomials only.
    e_matrix = np.zeros((5, m))
    e_vector = np.zeros(5)
    e_vector[4] = 1.0
    if model.name == 'free':
        e_matrix[:4, :4] = np.eye(4)
    elif model.name == 'square':
        e_matrix[0, 0] = e_matrix[1, 0] = e_matrix[2, 1] = e_matrix[3, 2] = 1.0
    else:
        e_matrix[0, 0] = e_matrix[1, 0] = 1.0
        e_vector[2:4] = model.fixed.u0, model.fixed.v0
    flat = linear.reshape(-1, len(_RADIAL_VALUES))
    table, table0 = np.ascontiguousarray(flat @ e_matrix), flat @ e_vector
    table.flags.writeable = table0.flags.writeable = False
    return table, table0, used


class RadialProjector:
    """
    Projection + transposed Jacobian of a RadialCameraModel, the interface of Projector.

    ``__call__(R, t, params)`` returns (u; v stacked (2n,), depths (n,), J^T (6 + p, 2n))
    for X_cam = R X + t with rows (tau, omega, internals, coefficients): one product of a
    table of the internals with the per-point monomials (_RADIAL_MONOMIALS).
    """

    def __init__(self, points_t: np.ndarray, model: RadialCameraModel) -> None:
        """Keep the (3, n) points and the model; build the table and the monomial buffer."""
        self.points_t = points_t
        self.model = model
        n = points_t.shape[1]
        self.n = n
        self._m = model.n_pinhole
        self._rows = 6 + model.n_internals
        self._table, self._table0, used = _radial_table(model)
        self._used = used
        monomials = np.empty((used, n))
        monomials[0] = 1.0
        self._monomials = monomials
        self._focal, self._centre = np.empty((2, 1)), np.empty((2, 1))

    def __call__(self, rotation: np.ndarray, translation: np.ndarray,
                 params: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (u;v stacked (2n,), depths (n,), J^T (6 + p, 2n)) for X_cam = R X + t."""
        cam = rotation @ self.points_t
        cam += translation[:, None]
        z = cam[2]
        iz = 1.0 / z
        ab = cam[:2] * iz
        ab2 = ab * ab
        r2 = ab2[0] + ab2[1]
        lens, slope, first = self._lens(r2, params)
        mono = self._monomials
        np.multiply(ab, lens, out=mono[1:3])
        p_ab = ab2 * slope
        p_ab += lens
        np.multiply(p_ab, iz, out=mono[3:5])
        cross = ab[0] * ab[1]
        np.multiply(cross * slope, iz, out=mono[5])
        e = slope * r2
        e += lens
        np.multiply(ab * iz, e, out=mono[6:8])
        np.multiply(cross, e + slope, out=mono[8])
        np.multiply(ab2, e, out=mono[9:11])
        mono[9:11] += p_ab
        coefficient = np.multiply(ab, first, out=mono[11:13])
        if self._used > 13:
            np.multiply(coefficient, self._second(r2), out=mono[13:15])
        if self._used > 15:
            np.multiply(coefficient, self._third(r2), out=mono[15:17])
        table = self._table @ params[:self._m]
        table += self._table0
        out = table.reshape(-1, self._used) @ mono
        # (u; v) as (a L, b L) f + c, as pinhole.Projector (the residuals' last bits kept).
        fx, fy, u0, v0 = self.model.expand(params)
        focal, centre = self._focal, self._centre
        focal[0, 0], focal[1, 0] = fx, fy
        centre[0, 0], centre[1, 0] = u0, v0
        predicted = mono[1:3] * focal
        predicted += centre
        return predicted.ravel(), z, out.reshape(self._rows, 2 * self.n)

    def _second(self, r2: np.ndarray) -> np.ndarray:
        """Return the k2 column's factor over the k1 column's: r^2 for plumb_bob."""
        return r2

    def _third(self, r2: np.ndarray) -> np.ndarray:
        """Return a third coefficient's factor over k1's (the fisheye lens only has one)."""
        raise NotImplementedError('plumb_bob is fitted with k1, k2 only')

    def _lens(self, r2: np.ndarray, params: np.ndarray) -> tuple:
        """Return (L, 2 dL / dr^2, the k1 column's factor r^2) of plumb_bob at r^2."""
        m = self._m
        k1 = float(params[m])
        if self.model.terms == 1:  # k2 = 0: the same numbers, four array operations fewer
            return 1.0 + r2 * k1, 2.0 * k1, r2
        k2 = float(params[m + 1])
        return 1.0 + r2 * (k1 + k2 * r2), 2.0 * (k1 + 2.0 * k2 * r2), r2


@dataclass(frozen=True)
class DivisionIntrinsics(Intrinsics):
    """
    Pinhole internals plus the one-parameter division coefficient (a solving model only).

    Undistorted normalised coordinates are the distorted ones over 1 + lam r_d^2
    (Fitzgibbon 2001); ``DivisionCameraModel`` fits it, ``division_to_plumb_bob`` turns it
    into the published plumb_bob k1, k2. Never leaves the solver: ``project`` and
    ``undistort_pixels`` read plumb_bob coefficients only.
    """

    lam: float = 0.0


# The division model's forward map needs 1 - 4 lam r^2 > 0 (always for a barrel lam < 0);
# beyond, the projection is clamped there and the fit is refused (``division_valid``).
DIVISION_MIN_DISCRIMINANT = 1e-6
# Grid (columns, rows) over the image on which the division lens is converted to plumb_bob.
# Coarse, it weighs the corners more: on lam = -0.8 (bench.distortion's k = -0.2) the
# undistortion error over the image is 0.60 px RMS, 2.0 px at most, against 0.45 and 5.1
# px from a 33 x 25 grid (lam = -0.4: 0.05 / 0.20 against 0.04 / 0.47 px).
CONVERSION_GRID = (9, 7)
# Radii kept for the conversion: 1 + lam r_d^2 at least this (r_u at most twice r_d).
CONVERSION_HORIZON = 0.5
_GRID_U, _GRID_V = (np.linspace(0.0, 1.0, count) for count in CONVERSION_GRID)
# The grid's (u, v) pairs on the unit image, v-major (the order of the radii).
_GRID_PAIRS = np.column_stack((np.tile(_GRID_U, len(_GRID_V)), np.repeat(_GRID_V, len(_GRID_U))))
_GRID_PAIRS.flags.writeable = False


def division_lens(r2: np.ndarray, lam: float) -> tuple:
    """
    Return (L, dL / dr^2, dL / dlam) of the division model at undistorted radii^2 ``r2``.

    With a_u = a_d / (1 + lam r_d^2) the distorted point is a_d = L a_u with
    L = 2 / (1 + sqrt(1 - 4 lam r_u^2)) (the root that tends to 1 as lam -> 0).
    """
    disc = np.maximum(1.0 - 4.0 * lam * r2, DIVISION_MIN_DISCRIMINANT)
    root = np.sqrt(disc)
    one = 1.0 + root
    lens = 2.0 / one
    one *= one
    one *= root
    common = np.divide(4.0, one, out=one)
    return lens, lam * common, r2 * common


def division_valid(lam: float, points, candidate) -> bool:
    """Return whether every landmark lies where the division model's forward map exists."""
    cam = points @ candidate.rotation.T + candidate.translation
    ab = cam[:, :2] / cam[:, 2:3]
    r2 = float(np.max(np.einsum('ij,ij->i', ab, ab)))
    return 1.0 - 4.0 * lam * r2 > DIVISION_MIN_DISCRIMINANT


@dataclass(frozen=True)
class DivisionCameraModel(RadialCameraModel):
    """A pinhole CameraModel (free, square, focal) with the division coefficient lam free."""

    terms: int = 1

    @property
    def distortion(self) -> str:
        """Return the solving model's name, 'division'."""
        return 'division'

    @property
    def internal_names(self) -> Tuple[str, ...]:
        """Return the names of the free internals, then 'lambda'."""
        return _INTERNAL_NAMES[self.name] + ('lambda',)

    def pack(self, intrinsics: Intrinsics) -> np.ndarray:
        """
        Return the free internals and lam as a vector.

        From plumb_bob internals lam = k1, the division lens's first-order term.
        """
        values = pinhole_values(self.name, intrinsics)
        if isinstance(intrinsics, DivisionIntrinsics):
            values.append(float(intrinsics.lam))
        else:
            values.append(distortion_coefficients(intrinsics)[0])
        return np.array(values, dtype=float)

    def unpack(self, params: np.ndarray) -> DivisionIntrinsics:
        """Return the DivisionIntrinsics for a parameter vector."""
        p = np.asarray(params, dtype=float)
        fx, fy, u0, v0 = self.expand(p)
        return DivisionIntrinsics(fx, fy, u0, v0, float(p[self.n_pinhole]))

    def coerce(self, intrinsics: Intrinsics) -> DivisionIntrinsics:
        """Return the nearest internals this model can represent (held values imposed)."""
        return self.unpack(self.pack(intrinsics))

    def projector(self, points_t: np.ndarray) -> 'DivisionProjector':
        """Return the projection + Jacobian evaluator for (3, n) points."""
        return DivisionProjector(points_t, self)


class DivisionProjector(RadialProjector):
    """RadialProjector with the division lens L(r^2; lam) (see ``division_lens``)."""

    def _lens(self, r2: np.ndarray, params: np.ndarray) -> tuple:
        """Return (L, 2 dL / dr^2, dL / dlam) of the division lens at r^2."""
        # division_lens's operations, with 2 lam folded into one factor (2 (lam c) is
        # (2 lam) c exactly).
        lam = float(params[self._m])
        disc = 1.0 - (4.0 * lam) * r2
        np.maximum(disc, DIVISION_MIN_DISCRIMINANT, out=disc)
        root = np.sqrt(disc, out=disc)
        one = 1.0 + root
        lens = 2.0 / one
        one *= one
        one *= root
        common = np.divide(4.0, one, out=one)
        return lens, (2.0 * lam) * common, r2 * common


def conversion_radii(intrinsics: Intrinsics, image_size=None, pixels=None) -> np.ndarray:
    """
    Return the squared distorted normalised radii over which plumb_bob must match the lens.

    A CONVERSION_GRID grid over the image (``image_size``), else over the landmark pixels'
    bounding box, and the landmark pixels themselves; radii from the principal point, in
    normalised coordinates of the distorted image.
    """
    k = intrinsics
    if image_size is not None:
        # The grid (low = 0) and the landmarks in one pass: (offset - centre) / focal, r^2.
        scale = np.array((float(image_size[0]), float(image_size[1])))
        grid = _GRID_PAIRS * scale
        if pixels is not None and len(pixels):
            grid = np.concatenate((grid, np.asarray(pixels, dtype=float)))
        ab = (grid - np.array((k.u0, k.v0))) / np.array((k.fx, k.fy))
        return np.einsum('ij,ij->i', ab, ab)
    if pixels is not None and len(pixels):
        low, high = np.min(pixels, axis=0), np.max(pixels, axis=0)
    else:
        raise LocalizationError('the plumb_bob conversion needs the image size or pixels')
    a = (low[0] + (high[0] - low[0]) * _GRID_U - k.u0) / k.fx
    b = (low[1] + (high[1] - low[1]) * _GRID_V - k.v0) / k.fy
    r2 = ((a * a)[None, :] + (b * b)[:, None]).ravel()
    if pixels is not None and len(pixels):
        ab = (np.asarray(pixels, dtype=float) - (k.u0, k.v0)) / (k.fx, k.fy)
        return np.concatenate((r2, np.einsum('ij,ij->i', ab, ab)))
    return r2


def _nearest_plumb_bob(lam: np.ndarray, q: np.ndarray) -> np.ndarray:
    """
    Return (len(lam), 2): each lam's nearest plumb_bob (k1, k2) over squared radii ``q``.

    With s = lam q, r_u = r_d / (1 + s) and the gain g = d r_u / d r_d = (1 - s) / (1 + s)^2,
    the rows (r_u^3, r_u^5) g and the target (r_d - r_u) g = lam r_d^3 g / (1 + s) give
    normal equations whose sums depend on q = r_d^2 only: with w = q^3 g^2 / (1 + s)^4 and
    m = 1 / (1 + s)^2, [[sum w m, sum w q m^2], [., sum w q^2 m^3]] (k1, k2) =
    lam (sum w, sum w q m).
    """
    s = lam[:, None] * q[None, :]
    one = 1.0 + s
    m = 1.0 / (one * one)
    g = (1.0 - s) * m
    w = q * q * q * g  # q^3 g^2 m^2, multiplied in the same order, in place
    w *= g
    w *= m
    w *= m
    wm = w * m
    qm = q * m
    total = np.add.reduce  # ndarray.sum without its wrapper
    a = total(wm, 1)
    wmq = wm * qm
    b = total(wmq, 1)
    wmq *= qm
    c = total(wmq, 1)
    y0 = lam * total(w, 1)
    w *= qm
    y1 = lam * total(w, 1)
    # The 2 x 2 solves in scalars (the same IEEE operations as on the arrays, fewer calls);
    # a singular one on the arrays, which give inf / NaN where Python would raise.
    out = []
    for ai, bi, ci, y0i, y1i in zip(a.tolist(), b.tolist(), c.tolist(), y0.tolist(),
                                    y1.tolist()):
        det = ai * ci - bi * bi
        if det == 0.0:
            det = a * c - b * b
            return np.column_stack(((c * y0 - b * y1) / det, (a * y1 - b * y0) / det))
        out.append(((ci * y0i - bi * y1i) / det, (ai * y1i - bi * y0i) / det))
    return np.array(out)


def division_to_plumb_bob(lam: float, radii2: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (k1, k2) of the plumb_bob lens nearest the division lens, and d(k1, k2) / dlam.

    Nearest as ``cv2.undistortPoints`` sees it: least squares over the squared distorted
    radii ``radii2`` (``conversion_radii``: the image) of the error plumb_bob's inverse
    leaves in the undistorted point, r_u (1 + k1 r_u^2 + k2 r_u^4) - r_d to first order,
    times d r_u / d r_d, with r_u = r_d / (1 + lam r_d^2) the division lens's undistortion.
    Linear in (k1, k2); the derivative (central differences) propagates lam's variance.
    Radii where 1 + lam r_d^2 < CONVERSION_HORIZON are left out (the landmarks, which the
    division lens projected, are never there unless it does not model them).
    """
    q = np.asarray(radii2, dtype=float)
    # Beyond 1 + lam r_d^2 = CONVERSION_HORIZON a strong barrel division lens sends the
    # image towards infinity (a fisheye's corners), where no plumb_bob lens follows it.
    q = q[1.0 + lam * q >= CONVERSION_HORIZON]
    if not np.count_nonzero(q > 0.0) >= 2:
        raise LocalizationError(
            f'the division lens lam = {lam:.3g} has no image left to convert to plumb_bob')
    h = 1e-6 * max(1.0, abs(lam))
    low, mid, high = _nearest_plumb_bob(np.array([lam - h, lam, lam + h]), q)
    return mid, (high - low) / (2.0 * h)
