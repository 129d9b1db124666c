"""
Fisheye camera models with unknown internals: equidistant (Kannala-Brandt) k1 (k2, k3) free.

A landmark at normalised camera coordinates (a, b) = (X / Z, Y / Z), r = |(a, b)|, lies
theta = atan(r) off the optical axis and is seen at the pixel

    u = fx a L + u0,   v = fy b L + v0,   L = theta_d / r,
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6),

which is OpenCV's ``cv2.fisheye`` and ROS CameraInfo's ``equidistant`` with
D = [k1, k2, k3, 0] (no skew). Where plumb_bob's polynomial in r cannot follow a lens far off
axis (a point 73 degrees off axis has r = 3.3: r^4 = 120), the equidistant lens's
polynomial is in the angle, which stays below pi / 2, and k = 0 already is an ideal
fisheye. ``'fisheye1'`` frees k1 (k2 = k3 = 0), ``'fisheye2'`` k1 and k2, ``'fisheye3'``
all three (a lens seen far off axis: on darien_stairs, 73 degrees, the best k1, k2 lens
misses the calibration's by up to 0.8 px at the edge, k1, k2, k3 by 0.14), with the
pinhole internals
of ``pinhole`` (free, square, focal) before them in the parameter vector; the names follow
``radial1`` / ``radial2`` (one or two coefficients of the lens polynomial).

The projection and its Jacobian are ``radial.RadialProjector``'s with this lens
(``FisheyeProjector._lens``): L(r^2), 2 dL / dr^2 and the coefficients' factors
theta^3 / r, theta^5 / r and theta^7 / r. The cold start is the 1-D radial camera of ``radial1``
(distortion-invariant), upgraded in the fisheye model (``upgrade``).
"""

from dataclasses import dataclass
import math
from typing import List, Tuple, Union

import numpy as np

from .pinhole import CameraModel, pinhole_values
from .radial import RadialCameraModel, RadialProjector
from ..candidate import Candidate, Intrinsics

FISHEYE_DISTORTIONS = ('fisheye1', 'fisheye2', 'fisheye3')
FISHEYE_TERMS = {'fisheye1': 1, 'fisheye2': 2, 'fisheye3': 3}
# Below this normalised radius the lens and its slope come from their series in r^2 (the
# closed forms divide by r^3); the series' error there is O(r^4) < 1e-12.
SERIES_RADIUS = 1e-3
# The upgrade's search over the depth offset t3: log-spaced steps, then golden refinement.
UPGRADE_STEPS = 48
UPGRADE_REFINEMENTS = 30
# Newton iterations inverting theta_d(theta) (cv2.fisheye uses 10).
UNDISTORT_ITERATIONS = 20


@dataclass(frozen=True)
class FisheyeIntrinsics(Intrinsics):
    """Pinhole internals plus equidistant coefficients k1, k2, k3 (CameraInfo 'equidistant')."""

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0

    @property
    def equidistant(self) -> Tuple[float, float, float, float]:
        """Return CameraInfo's D for distortion_model equidistant: (k1, k2, k3, k4)."""
        return (float(self.k1), float(self.k2), float(self.k3), 0.0)

    @property
    def camera_info(self) -> Tuple[str, Tuple[float, ...]]:
        """Return (distortion_model, D) as CameraInfo publishes this lens."""
        return 'equidistant', self.equidistant

    def distort(self, ab: np.ndarray) -> np.ndarray:
        """Return the distorted normalised coordinates of (n, 2) undistorted ones."""
        return distort_normalised(ab, self.k1, self.k2, self.k3)

    def undistort(self, ab: np.ndarray) -> np.ndarray:
        """Return the undistorted normalised coordinates of (n, 2) distorted ones."""
        return undistort_normalised(ab, self.k1, self.k2, self.k3)


def fisheye_coefficients(intrinsics: Intrinsics) -> Tuple[float, float, float]:
    """Return (k1, k2, k3) of fisheye internals: zeros for any other (an ideal fisheye)."""
    if isinstance(intrinsics, FisheyeIntrinsics):
        return float(intrinsics.k1), float(intrinsics.k2), float(intrinsics.k3)
    return 0.0, 0.0, 0.0


def lens_factor(r2: np.ndarray, k1: float, k2: float, k3: float = 0.0) -> np.ndarray:
    """Return L = theta_d / r at squared normalised radii ``r2``."""
    return equidistant_lens(np.asarray(r2, dtype=float), k1, k2, k3)[0]


def equidistant_lens(r2: np.ndarray, k1: Union[float, np.ndarray], k2: Union[float, np.ndarray],
                     k3: Union[float, np.ndarray] = 0.0) -> tuple:
    """
    Return (L, 2 dL / dr^2, theta^3 / r, theta^2) of the equidistant lens at squared radii r2.

    L = theta_d / r is the factor the lens scales the normalised coordinates by (see the
    module doc), 2 dL / dr^2 its slope for the Jacobians, theta^3 / r = dL / dk1 and
    theta^2 the ratio dL / dk2 over dL / dk1 (theta^4 for k3). The projector and the
    structure solver share it so that both see one lens. Below ``SERIES_RADIUS`` the values
    come from the series in r^2, which takes one set of coefficients (floats); away from the
    axis k1, k2, k3 may also be arrays of r2's shape (one set per point, as ``structure``
    passes them).
    """
    r = np.sqrt(r2)
    small = r < SERIES_RADIUS
    safe = np.where(small, 1.0, r)
    theta = np.arctan(safe)
    t2 = theta * theta
    poly = 1.0 + t2 * (k1 + t2 * (k2 + k3 * t2))
    over = theta / safe
    lens = over * poly
    derivative = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + 7.0 * k3 * t2))  # d theta_d / d theta
    slope = (derivative * safe / (1.0 + safe * safe) - theta * poly) / (safe * safe * safe)
    first = t2 * over
    if small.any():
        # k3 enters at r^6: below the series' error here.
        s2 = r2[small]
        c1, c2 = k1 - 1.0 / 3.0, k2 - k1 + 0.2
        lens = np.where(small, 0.0, lens)
        lens[small] = 1.0 + s2 * (c1 + c2 * s2)
        slope = np.where(small, 0.0, slope)
        slope[small] = 2.0 * c1 + 4.0 * c2 * s2
        first = np.where(small, 0.0, first)
        first[small] = s2 * (1.0 - s2)
        t2 = np.where(small, 0.0, t2)
        t2[small] = s2 * (1.0 - 2.0 * s2 / 3.0)
    return lens, slope, first, t2


def distort_normalised(ab: np.ndarray, k1: float, k2: float, k3: float = 0.0) -> np.ndarray:
    """Return equidistant-distorted normalised coordinates of (n, 2) undistorted ones."""
    ab = np.asarray(ab, dtype=float)
    return ab * lens_factor(np.einsum('ij,ij->i', ab, ab), k1, k2, k3)[:, None]


def undistort_normalised(ab: np.ndarray, k1: float, k2: float,
                         k3: float = 0.0) -> np.ndarray:
    """
    Invert ``distort_normalised`` on (n, 2) distorted normalised coordinates.

    Newton on theta: theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6) = theta_d, from
    theta = theta_d;
    then r = tan(theta). A theta_d the lens never reaches (a non-monotonic lens) or beyond
    pi / 2 gives NaN.
    """
    ab = np.asarray(ab, dtype=float)
    theta_d = np.sqrt(np.einsum('ij,ij->i', ab, ab))
    theta = theta_d.copy()
    for _ in range(UNDISTORT_ITERATIONS):
        t2 = theta * theta
        g = theta * (1.0 + t2 * (k1 + t2 * (k2 + k3 * t2))) - theta_d
        dg = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + 7.0 * k3 * t2))
        step = g / np.where(np.abs(dg) > 1e-12, dg, 1e-12)
        theta = theta - step
        if np.max(np.abs(step), initial=0.0) < 1e-14:
            break
    bad = ~(np.abs(theta) < 0.5 * math.pi) | ~(np.abs(g) < 1e-9)
    with np.errstate(divide='ignore', invalid='ignore'):
        scale = np.where(theta_d > 1e-12, np.tan(theta) / np.where(theta_d > 0, theta_d, 1.0),
                         1.0)
    scale[bad] = np.nan
    return ab * scale[:, None]


def project(points_world: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
            intrinsics: FisheyeIntrinsics) -> np.ndarray:
    """Project (n, 3) world points to (n, 2) pixels through the equidistant lens."""
    cam = np.asarray(points_world, dtype=float) @ np.asarray(rotation).T + translation
    ab = distort_normalised(cam[:, :2] / cam[:, 2:3], *fisheye_coefficients(intrinsics))
    k = intrinsics
    return np.column_stack((k.fx * ab[:, 0] + k.u0, k.fy * ab[:, 1] + k.v0))


def undistort_pixels(pixels: np.ndarray, intrinsics: FisheyeIntrinsics) -> np.ndarray:
    """Return the pinhole pixels (same K) of (n, 2) equidistant-distorted pixels."""
    k = intrinsics
    pix = np.asarray(pixels, dtype=float)
    ab = np.column_stack(((pix[:, 0] - k.u0) / k.fx, (pix[:, 1] - k.v0) / k.fy))
    ab = undistort_normalised(ab, *fisheye_coefficients(intrinsics))
    return np.column_stack((k.fx * ab[:, 0] + k.u0, k.fy * ab[:, 1] + k.v0))


def monotonic(intrinsics: Intrinsics, points: np.ndarray, candidate: Candidate) -> bool:
    """Return whether theta_d grows with theta out to the farthest landmark."""
    k1, k2, k3 = fisheye_coefficients(intrinsics)
    cam = points @ candidate.rotation.T + candidate.translation
    ab = cam[:, :2] / cam[:, 2:3]
    theta = math.atan(math.sqrt(float(np.max(np.einsum('ij,ij->i', ab, ab)))))
    t2 = theta * theta

    def slope(s: float) -> float:
        # d theta_d / d theta = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 in s = theta^2.
        return 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + 7.0 * k3 * s))

    if slope(t2) <= 0.0:
        return False
    # Its minima inside the range may dip below zero even when both ends are positive:
    # there theta_d folds back and undistortion has two roots. They are among the roots
    # of d slope / ds = 3 k1 + 10 k2 s + 21 k3 s^2.
    inner = np.roots([21.0 * k3, 10.0 * k2, 3.0 * k1]) if (k2 or k3) else np.zeros(0)
    inner = inner.real[np.abs(inner.imag) < 1e-12]
    return not any(0.0 < s < t2 and slope(float(s)) <= 0.0 for s in inner)


@dataclass(frozen=True)
class FisheyeCameraModel(RadialCameraModel):
    """
    A pinhole CameraModel (free, square, focal) with ``terms`` equidistant coefficients.

    Names, counts and ``coerce`` are RadialCameraModel's (k1, k2, k3 after the internals);
    the coefficients are read and written as the equidistant lens's.
    """

    @property
    def distortion(self) -> str:
        """Return the distortion name: 'fisheye1', 'fisheye2' or 'fisheye3'."""
        return f'fisheye{self.terms}'

    def pack(self, intrinsics: Intrinsics) -> np.ndarray:
        """Return the free internals and equidistant coefficients as a vector."""
        values = pinhole_values(self.name, intrinsics)
        values.extend(fisheye_coefficients(intrinsics)[:self.terms])
        return np.array(values, dtype=float)

    def unpack(self, params: np.ndarray) -> FisheyeIntrinsics:
        """Return the FisheyeIntrinsics for a parameter vector (held values fill the rest)."""
        p = np.asarray(params, dtype=float)
        fx, fy, u0, v0 = self.expand(p)
        m = self.n_pinhole
        k = [float(c) for c in p[m:m + self.terms]] + [0.0] * (3 - self.terms)
        return FisheyeIntrinsics(fx, fy, u0, v0, *k)

    def projector(self, points_t: np.ndarray) -> 'FisheyeProjector':
        """Return the projection + Jacobian evaluator for (3, n) points."""
        return FisheyeProjector(points_t, self)


def make_fisheye_model(pinhole: CameraModel, distortion: str) -> FisheyeCameraModel:
    """Return ``pinhole`` with the equidistant terms of ``distortion`` ('fisheye1', 2, 3)."""
    return FisheyeCameraModel(pinhole.name, pinhole.fixed, FISHEYE_TERMS[distortion])


class FisheyeProjector(RadialProjector):
    """RadialProjector with the equidistant lens (see the module doc)."""

    def _lens(self, r2: np.ndarray, params: np.ndarray) -> tuple:
        """Return (L, 2 dL / dr^2, dL / dk1) and keep dL / dk2 over dL / dk1 (theta^2)."""
        m = self._m
        terms = self.model.terms
        k2 = float(params[m + 1]) if terms > 1 else 0.0
        k3 = float(params[m + 2]) if terms > 2 else 0.0
        lens, slope, first, t2 = equidistant_lens(r2, float(params[m]), k2, k3)
        self._ratio = t2
        return lens, slope, first

    def _second(self, r2: np.ndarray) -> np.ndarray:
        """Return dL / dk2 over dL / dk1: theta^2."""
        return self._ratio

    def _third(self, r2: np.ndarray) -> np.ndarray:
        """Return dL / dk3 over dL / dk1: theta^4."""
        return self._ratio * self._ratio


def upgrade(points: np.ndarray, offsets: np.ndarray, p12: np.ndarray,
            centre: Tuple[float, float], square: bool, scale: float) -> List[Candidate]:
    """
    Return the fisheye camera of a 1-D radial camera: pose, internals and k1 (k2 = 0).

    The 1-D radial camera ``p12`` gives the first two rows of R, t_1, t_2 and the aspect
    (``solvers.radial1d``); with the remaining depth offset t3 each landmark's angle off
    axis is theta_i = atan(R_i / (r3 . X_i + t3)), and its observed radius
    rho_i = f theta_i (1 + k1 theta_i^2) is linear in (f, f k1). So the upgrade is a 1-D
    search over t3 (log-spaced depths in front of every landmark, then golden section)
    of the linear fit's residual; ``scale`` is the image's half-diagonal (px), bounding f.
    """
    rows = p12[:, :3]
    norms = np.sqrt(np.einsum('ij,ij->i', rows, rows))
    if not (norms > 0.0).all():
        return []
    aspect = 1.0 if square else float(norms[1] / norms[0])
    u, _, vt = np.linalg.svd(rows / norms[:, None], full_matrices=False)
    r12 = u @ vt
    t12 = p12[:, 3] / norms
    rotation = np.array([r12[0], r12[1], np.cross(r12[0], r12[1])])
    xy = points @ r12.T + t12
    depth0 = points @ rotation[2]
    radius = np.sqrt(np.einsum('ij,ij->i', xy, xy))
    q = offsets / np.array([1.0, aspect])
    with np.errstate(divide='ignore', invalid='ignore'):
        rho = np.einsum('ij,ij->i', q, xy) / radius
    good = np.isfinite(rho) & (radius > 0.0)
    if np.count_nonzero(good) < 4:
        return []
    if np.median(rho[good]) < 0.0:
        # P12 is known up to sign: -P12 has the rows -r1, -r2 and -t1, -t2 (r3 = r1 x r2
        # unchanged).
        rotation[:2] *= -1.0
        t12, xy, rho = -t12, -xy, -rho
    rho, radius, depth0 = rho[good], radius[good], depth0[good]
    extent = float(np.ptp(points, axis=0).max()) or 1.0
    low = -float(np.min(depth0))

    def fit(t3: np.ndarray) -> tuple:
        # Least squares of rho = f theta + (f k1) theta^3 for each depth offset in t3 (the
        # 2 x 2 normal equations in closed form, every offset at once): (cost, f, f k1).
        theta = np.arctan2(radius, depth0 + np.asarray(t3, dtype=float)[..., None])
        cube = theta * theta * theta
        a, b, c = (np.einsum('...i,...i->...', x, y)
                   for x, y in ((theta, theta), (theta, cube), (cube, cube)))
        y0, y1 = theta @ rho, cube @ rho
        det = a * c - b * b
        with np.errstate(divide='ignore', invalid='ignore'):
            focal = (c * y0 - b * y1) / det
            focal_k1 = (a * y1 - b * y0) / det
        # |rho - A x|^2 = rho.rho - x . (A^T rho) at the solution.
        cost = np.where(det > 0.0, rho @ rho - focal * y0 - focal_k1 * y1, np.inf)
        return cost, focal, focal_k1

    offsets_t3 = low + extent * np.logspace(-3.0, 3.0, UPGRADE_STEPS)
    costs = fit(offsets_t3)[0]
    best = int(np.argmin(costs))
    a = offsets_t3[max(best - 1, 0)]
    b = offsets_t3[min(best + 1, len(offsets_t3) - 1)]
    golden = 0.5 * (math.sqrt(5.0) - 1.0)
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = fit(c)[0], fit(d)[0]
    for _ in range(UPGRADE_REFINEMENTS):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = fit(c)[0]
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = fit(d)[0]
    t3 = 0.5 * (a + b)
    _, focal, focal_k1 = (float(v) for v in fit(t3))
    if not 0.0 < focal < 100.0 * scale:
        return []
    k1 = float(focal_k1 / focal)
    translation = np.array([t12[0], t12[1], t3])
    intrinsics = FisheyeIntrinsics(float(focal), float(focal) * aspect, float(centre[0]),
                                   float(centre[1]), k1, 0.0)
    return [Candidate(rotation, translation, intrinsics)]
