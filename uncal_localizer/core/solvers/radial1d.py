"""
Start for distorted cameras: a 1-D radial camera, then a linear upgrade (Larsson et al. 2019).

Radial distortion moves a point along the ray from the distortion centre, so the direction
of the pixel offset x - c is that of the first two rows of the projection, P12 (X; 1),
whatever the distortion: x_u (p2 . X) - x_v (p1 . X) = 0, linear in the 8 entries of P12
(up to scale; 7 landmarks, not coplanar). With the centre c at the principal point (given,
or the image centre), P12 = diag(s fx, s fy) [R_12 | t_12] gives the aspect, the first two
rows of R and t_1, t_2 (Larsson, Kukelova, Oskarsson, Astrom, Larsson, "Revisiting Radial
Distortion Absolute Pose", ICCV 2019, Sec. 3).

The upgrade is linear too with the one-parameter division model in pixels, q_u = q / (1 +
kappa |q|^2 / s0^2): projecting q onto the known ray direction d_i of (X_c, Y_c),

    rho_i (r3 . X_i + t3) = f R_i (1 + kappa w_i),   rho_i = q_i . d_i,  R_i = |(X_c, Y_c)|,

with w_i = |q_i|^2 / s0^2: linear in (t3, f, f kappa). The division model is then
converted to plumb_bob k1 (k2) by least squares over the observed radii, and the whole
model is refined by the caller in plumb_bob.
"""

import math
from typing import List, Optional, Tuple

import numpy as np
from scipy.linalg.lapack import dgelsd, dgelsd_lwork, dgesdd

from ..cameras.radial import RadialIntrinsics
from ..candidate import Candidate

MIN_POINTS = 7


def _normalise(points: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return ((n, 4) centred, scaled homogeneous points, the 4x4 map applied to them)."""
    # The numbers of points.mean(axis=0), np.mean(np.sum(.. ** 2, axis=1)), np.eye(4) / scale
    # and np.column_stack, with a few calls instead of their wrappers' dozens.
    n = len(points)
    mean = np.add.reduce(points, axis=0) / n
    centred = points - mean
    scale = math.sqrt(float(np.add.reduce(np.add.reduce(centred * centred, axis=1))) / n) or 1.0
    transform = np.zeros((4, 4))
    transform[0, 0] = transform[1, 1] = transform[2, 2] = 1.0 / scale
    transform[3, 3] = 1.0
    transform[:3, 3] = -mean / scale
    homogeneous = np.empty((n, 4))
    np.divide(centred, scale, out=homogeneous[:, :3])
    homogeneous[:, 3] = 1.0
    return homogeneous, transform


def _with_ones(points: np.ndarray) -> np.ndarray:
    """Return the (n, 4) homogeneous points (X, 1): np.column_stack((points, ones))."""
    out = np.empty((len(points), 4))
    out[:, :3] = points
    out[:, 3] = 1.0
    return out


def _svd(matrix: np.ndarray, full: bool):
    """Return np.linalg.svd(matrix, full_matrices=full): LAPACK's gesdd, without its wrapper."""
    u, singular, vt, info = dgesdd(matrix, compute_uv=1, full_matrices=int(full))
    if info != 0:
        raise np.linalg.LinAlgError('SVD did not converge')
    return u, singular, vt


def _lstsq(design: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Return np.linalg.lstsq(design, target, rcond=None)[0]: LAPACK's gelsd, directly."""
    m, n = design.shape
    cond = np.finfo(float).eps * max(m, n)
    work, iwork, _ = dgelsd_lwork(m, n, 1, cond)
    solution, _, _, info = dgelsd(design, target, int(work), int(iwork), cond)
    if info != 0:
        raise np.linalg.LinAlgError('SVD did not converge in Linear Least Squares')
    return solution[:n]


def _row_norms(rows: np.ndarray) -> np.ndarray:
    """Return np.linalg.norm(rows, axis=1) for real rows (its arithmetic, not its wrapper)."""
    return np.sqrt(np.add.reduce(rows * rows, axis=1))


def radial_camera(points: np.ndarray, offsets: np.ndarray) -> Optional[np.ndarray]:
    """
    Return the 2x4 1-D radial camera P12 fitted to every point (linear, least squares).

    ``offsets`` are the pixels minus the distortion centre. The sign is chosen so that most
    landmarks project in the direction of their offset (in front of the camera). None
    when the fit is degenerate (fewer than 7 points, or a rank-deficient layout).
    """
    if len(points) < MIN_POINTS:
        return None
    hom, transform = _normalise(points)
    design = np.empty((len(points), 8))
    np.multiply(-offsets[:, 1:2], hom, out=design[:, :4])
    np.multiply(offsets[:, 0:1], hom, out=design[:, 4:])
    # A 7-point sample's 7 x 8 system: its null vector is the 8th right singular vector,
    # which only the full SVD has (the thin one stops at the 7th, which is no solution).
    _, singular, vt = _svd(design, len(points) < 8)
    if singular[6] < 1e-9 * singular[0]:
        return None  # a second null vector: coplanar or collinear landmarks
    p12 = vt[-1].reshape(2, 4) @ transform
    agree = np.einsum('ij,ij->i', offsets, (p12 @ _with_ones(points).T).T)
    if np.count_nonzero(agree > 0.0) < 0.5 * len(points):
        p12 = -p12
    return p12


def radial_residuals(points: np.ndarray, offsets: np.ndarray, p12: np.ndarray) -> np.ndarray:
    """Return each offset's distance (px) from the line its landmark's 1-D projection gives."""
    direction = (p12 @ _with_ones(points).T).T
    norm = _row_norms(direction)
    with np.errstate(divide='ignore', invalid='ignore'):
        cross = offsets[:, 0] * direction[:, 1] - offsets[:, 1] * direction[:, 0]
        distance = np.abs(cross) / norm
        forward = np.einsum('ij,ij->i', offsets, direction) > 0.0
    good = forward & np.isfinite(distance)
    if good.all():
        return distance
    return np.where(good, distance, _row_norms(offsets) + 1e9)


def robust_radial_camera(points: np.ndarray, offsets: np.ndarray, threshold: float,
                         rng: np.random.Generator,
                         max_samples: int = 200) -> Tuple[Optional[np.ndarray], np.ndarray]:
    """
    Return (P12, inlier mask): all points when they agree, else the best 7-point sample.

    A landmark agrees with P12 when its offset lies within ``threshold`` px of its line.
    """
    n = len(points)
    p12 = radial_camera(points, offsets)
    if p12 is not None:
        inliers = radial_residuals(points, offsets, p12) < threshold
        if inliers.all():
            return p12, inliers
    else:
        inliers = np.zeros(n, dtype=bool)
    best, best_count = p12, int(np.count_nonzero(inliers))
    samples, needed = 0, max_samples
    while samples < min(needed, max_samples):
        samples += 1
        pick = rng.choice(n, MIN_POINTS, replace=False)
        candidate = radial_camera(points[pick], offsets[pick])
        if candidate is None:
            continue
        mask = radial_residuals(points, offsets, candidate) < threshold
        count = int(np.count_nonzero(mask))
        if count > best_count:
            refit = radial_camera(points[mask], offsets[mask])
            if refit is not None:
                refit_mask = radial_residuals(points, offsets, refit) < threshold
                if np.count_nonzero(refit_mask) >= count:
                    candidate, mask, count = refit, refit_mask, int(np.count_nonzero(refit_mask))
            best, inliers, best_count = candidate, mask, count
            share = count / n
            miss = 1.0 - share ** MIN_POINTS
            needed = (math.ceil(math.log(0.01) / math.log(miss)) if 0.0 < miss < 1.0
                      else samples)
    if best is None or best_count < MIN_POINTS:
        return None, np.zeros(n, dtype=bool)
    return best, inliers


def upgrade(points: np.ndarray, offsets: np.ndarray, p12: np.ndarray, centre: Tuple[float, float],
            square: bool, terms: int, scale: float) -> List[Candidate]:
    """
    Return the full camera(s) of a 1-D radial camera: pose, internals and plumb_bob k1 (k2).

    ``square`` forces fx = fy (square and focal models); ``scale`` s0 normalises the
    division model's radius (pixels, e.g. the image half-diagonal); ``terms`` the
    plumb_bob coefficients to fit.
    """
    rows = p12[:, :3]
    norms = _row_norms(rows)
    if not (norms > 0.0).all():
        return []
    aspect = 1.0 if square else float(norms[1] / norms[0])
    u, _, vt = _svd(rows / norms[:, None], False)
    r12 = u @ vt
    t12 = p12[:, 3] / norms
    (a0, a1, a2), (b0, b1, b2) = r12.tolist()
    # r12[0] x r12[1], as np.cross computes it (without its ~15 us of array handling).
    rotation = np.array([r12[0], r12[1], (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2,
                                          a0 * b1 - a1 * b0)])
    r3 = rotation[2]
    xy = points @ r12.T + t12
    depth0 = points @ r3
    radius = _row_norms(xy)
    q = offsets / np.array([1.0, aspect])
    w = np.einsum('ij,ij->i', q, q) / (scale * scale)
    with np.errstate(divide='ignore', invalid='ignore'):
        rho = np.einsum('ij,ij->i', q, xy) / radius
    good = np.isfinite(rho) & (radius > 0.0)
    if np.count_nonzero(good) < 4:
        return []
    design = np.empty((len(rho), 3))
    design[:, 0] = rho
    np.negative(radius, out=design[:, 1])
    np.multiply(design[:, 1], w, out=design[:, 2])
    if not good.all():
        design = design[good]
    target = (-rho * depth0)[good]
    solution = _lstsq(design, target)
    t3, focal, focal_kappa = solution.tolist()
    if not focal > 0.0:
        return []
    kappa = focal_kappa / focal
    translation = np.array([t12[0], t12[1], t3])
    depth = depth0 + t3
    if np.count_nonzero(depth > 0.0) < 0.5 * len(points):
        return []
    # Division -> plumb_bob over the observed radii (normalised): r_d / r_u - 1 = k1 r_u^2 + ..
    qn = np.sqrt(np.einsum('ij,ij->i', q, q))
    denominator = 1.0 + kappa * w
    coefficients = [0.0, 0.0]
    if (denominator > 0.1).all():
        ru = qn / denominator / focal
        keep = ru > 1e-6
        if np.count_nonzero(keep) >= terms:
            basis = np.empty((int(np.count_nonzero(keep)), terms))
            for j in range(terms):
                basis[:, j] = ru[keep] ** (2 * (j + 1))
            fit = _lstsq(basis, denominator[keep] - 1.0)
            coefficients[:terms] = [float(c) for c in fit]
    fx = focal
    intrinsics = RadialIntrinsics(fx, fx * aspect, float(centre[0]), float(centre[1]),
                                  coefficients[0], coefficients[1])
    return [Candidate(rotation, translation, intrinsics)]
