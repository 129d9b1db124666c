"""
Constrained planar motion (Sec. 2.1): a ground robot's (x, y, yaw) with free internals.

Frames (REP 103). The world is z up and the robot drives on the ground plane z = 0. The
robot base pose is (x, y, yaw): T_world_base = [Rz(yaw) | (x, y, 0)]. The camera sits at a
known, fixed mount ``camera_in_base``: the 4x4 pose T_base_camera of the camera *optical*
frame (z forward, x right, y down) in the base frame (see ``mount_transform`` for a
height + downward tilt). A world point X maps to the camera as

    X_base = Rz(-yaw) (X - (x, y, 0)),   X_cam = R_cb X_base + t_cb,

with R_cb = R_bc^T and t_cb = -R_bc^T p_bc, so the world->camera rotation of the
Candidate is R = R_cb Rz(-yaw) and every entry of R is linear in (cos yaw, sin yaw, 1).

Unknowns: 3 pose + the internals of the model (4 for 'free': fx, fy, u0, v0), so 7 for the
paper's model; each landmark gives 2 equations and n >= 4 landmarks suffice (the paper's
count 2 (n - 2) >= 3 invariants is the same thing with the 4 internals eliminated).
Unlike the free 6-DOF model, coplanar landmarks (one wall) are fine: a homography fixes 8
numbers and the planar model has 7 unknowns.

Start (``solve_planar``):

* 4-point minimal solver, exact: for a given yaw the rotation is known and the projection
  u (r3.X + t3) = fx (r1.X + t1) + u0 (r3.X + t3) is *linear* in
  z = (fx, u0, p14 = fx t1 + u0 t3, fy, v0, p24 = fy t2 + v0 t3, t3) once the camera height
  is relaxed (7 unknowns). With 4 points the 8 x 8 matrix [rows | rhs] must be singular;
  five of its columns are linear in (cos yaw, sin yaw, 1), so its determinant is a
  trigonometric polynomial of degree 5 in yaw. It is sampled at 11 angles, turned into its
  11 Fourier coefficients by an FFT (exact) and solved as a degree-10 polynomial in
  exp(i yaw) (roots on the unit circle are the real yaws). Each root gives (x, y) and the
  internals linearly. This runs inside MSAC over 4-point samples (seeded ``rng``).
* Closed form of Sec. 3.1 when it applies: an upward-looking mount (optical axis along
  world +z) with >= 3 landmarks on one horizontal ceiling plane and >= 2 off it
  (``solvers.rotation_z``); its candidate is added to the hypotheses.
* A ``prior`` (x, y, yaw[, Intrinsics]) or PlanarEstimate is tried first (warm start).

Then Levenberg-Marquardt over (x, y, yaw, internals) with the analytic Jacobian chained
through the mount, on the inliers, re-classified until they settle (cut
max(threshold, 4 sigma)). The chosen fit's rejected landmarks are then re-tested one by one
against fits that include them (``_readmit``): a fit settled without a high-leverage
landmark can predict it tens of pixels off although the fit with it explains all within
the noise (issue 21). Covariance: sigma2 (J^T J)^-1 with sigma2 = RSS / (2 n - p),
marginalised to (x, y, yaw) (m, m, rad).
"""

from dataclasses import dataclass
import itertools
import math
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from .cameras import CameraModel, make_camera_model
from .candidate import Candidate, Intrinsics
from .errors import (ConvergenceError, DegenerateConfigurationError, LocalizationError,
                     PointsBehindCameraError, ShapeMismatchError, TooFewLandmarksError)
from .validation import check_arrays, layout_rank

MIN_LANDMARKS = 4
DEFAULT_INLIER_THRESHOLD_PX = 6.0
ADAPTIVE_CUT_SIGMAS = 4.0
# Reciprocal condition number of the column-normalised information J^T J below which the
# planar problem is declared unobservable (a layout that leaves a direction free).
INFORMATION_RCOND = 1e-12
# |log |z|| of a root of the degree-10 yaw polynomial accepted as a real yaw.
ROOT_RADIUS_TOLERANCE = 0.1
SAMPLES_PER_ROUND = 16
# A rejected landmark is re-tested (see _readmit) when the fit predicts it within this many
# thresholds; farther ones cannot be pulled in without breaking the others.
READMIT_GATE = 20.0


@dataclass(frozen=True)
class PlanarEstimate:
    """A solved ground-robot pose (x, y, yaw), its internals and its uncertainty."""

    x: float
    y: float
    yaw: float
    intrinsics: Intrinsics
    candidate: Candidate
    covariance: np.ndarray
    intrinsics_covariance: np.ndarray
    inliers: np.ndarray
    rms_px: float
    iterations: int
    model: str
    cold_start: bool
    status: str = 'converged'

    @property
    def pose(self) -> np.ndarray:
        """Return (x, y, yaw) as an array."""
        return np.array([self.x, self.y, self.yaw])

    @property
    def num_inliers(self) -> int:
        """Return the number of landmarks used in the final fit."""
        return int(np.count_nonzero(self.inliers))


@dataclass(frozen=True)
class PlanarBound:
    """Cramér-Rao bound of the planar model: Fisher information and marginal blocks."""

    fisher: np.ndarray
    covariance: np.ndarray
    pose_covariance: np.ndarray
    intrinsics_covariance: np.ndarray

    @property
    def position_rms(self) -> float:
        """Return the bound on the RMS (x, y) error, metres."""
        return float(math.sqrt(self.pose_covariance[0, 0] + self.pose_covariance[1, 1]))

    @property
    def yaw_std(self) -> float:
        """Return the bound on the yaw standard deviation, radians."""
        return float(math.sqrt(self.pose_covariance[2, 2]))


@dataclass(frozen=True)
class _Mount:
    """The camera mount split into camera->base (R_bc, p_bc) and base->camera (R_cb, t_cb)."""

    r_bc: np.ndarray
    p_bc: np.ndarray
    r_cb: np.ndarray
    t_cb: np.ndarray


def mount_transform(height: float, tilt: float = 0.0, forward: float = 0.0,
                    lateral: float = 0.0) -> np.ndarray:
    """
    Return T_base_camera (4x4) for a forward-looking camera, optical frame, REP 103 base.

    The camera is at (forward, lateral, height) in the base frame and looks along base +x,
    pitched down by ``tilt`` radians (positive tilt looks at the floor).
    """
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c, s = math.cos(tilt), math.sin(tilt)
    pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    out = np.eye(4)
    out[:3, :3] = pitch @ level
    out[:3, 3] = (forward, lateral, height)
    return out


def _split_mount(camera_in_base) -> _Mount:
    """Return the mount parts, or refuse a matrix that is not a rigid 4x4 transform."""
    t = np.asarray(camera_in_base, dtype=float)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise ShapeMismatchError(
            f'camera_in_base must be a finite 4x4 transform T_base_camera, got shape {t.shape}')
    r = t[:3, :3]
    if (np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0.0
            or np.abs(t[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-9):
        raise ShapeMismatchError(
            'camera_in_base must be rigid: an orthonormal rotation with det +1 and last row '
            '(0, 0, 0, 1); build it with mount_transform(height, tilt)')
    p = t[:3, 3].copy()
    return _Mount(r.copy(), p, r.T.copy(), -r.T @ p)


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def planar_candidate(x: float, y: float, yaw: float, intrinsics: Intrinsics,
                     camera_in_base) -> Candidate:
    """Return the world->camera Candidate of a base pose (x, y, yaw) and a mount."""
    mount = _split_mount(camera_in_base)
    rotation = mount.r_cb @ _rz(-yaw)
    translation = -rotation @ np.array([x, y, 0.0]) + mount.t_cb
    return Candidate(rotation, translation, intrinsics)


def planar_from_candidate(candidate: Candidate, camera_in_base) -> Tuple[float, float, float]:
    """
    Return the base pose (x, y, yaw) nearest to a 6-DOF camera, through the mount.

    T_world_base = T_world_camera T_base_camera^-1; yaw is read from its rotation and the
    out-of-plane parts (base height, roll, pitch) are dropped.
    """
    mount = _split_mount(camera_in_base)
    r_wc = np.asarray(candidate.rotation, dtype=float).T
    r_wb = r_wc @ mount.r_cb
    p_wb = candidate.camera_position - r_wb @ mount.p_bc
    return float(p_wb[0]), float(p_wb[1]), float(math.atan2(r_wb[1, 0], r_wb[0, 0]))


def _project(points: np.ndarray, state: np.ndarray, mount: _Mount,
             model: CameraModel) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (u;v stacked (2n,), depths (n,), Jacobian (2n, 3 + p)) for (x, y, yaw, internals).

    Chain rule through the mount: with d = X - (x, y, 0) and X_b = Rz(-yaw) d,
    dX_b/dx = (-cos, sin, 0), dX_b/dy = (-sin, -cos, 0), dX_b/dyaw = (X_b.y, -X_b.x, 0);
    dX_cam = R_cb dX_b; du = fx / z (dX_cam.x - a dX_cam.z), dv = fy / z (dX_cam.y -
    b dX_cam.z) with a = x_c / z, b = y_c / z; d(u, v)/d(internals) from the model.
    """
    x, y, yaw = float(state[0]), float(state[1]), float(state[2])
    params = state[3:]
    c, s = math.cos(yaw), math.sin(yaw)
    d0 = points[:, 0] - x
    d1 = points[:, 1] - y
    xb = c * d0 + s * d1
    yb = -s * d0 + c * d1
    base = np.column_stack((xb, yb, points[:, 2]))
    cam = base @ mount.r_cb.T + mount.t_cb
    z = cam[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        iz = 1.0 / z
        a = cam[:, 0] * iz
        b = cam[:, 1] * iz
    fx, fy, u0, v0 = model.expand(params)
    n = len(points)
    pred = np.concatenate((fx * a + u0, fy * b + v0))
    dcam = np.empty((n, 3, 3))
    dcam[:, :, 0] = mount.r_cb @ np.array([-c, s, 0.0])
    dcam[:, :, 1] = mount.r_cb @ np.array([-s, -c, 0.0])
    dcam[:, :, 2] = np.column_stack((yb, -xb)) @ mount.r_cb[:, :2].T
    jac = np.empty((2 * n, 3 + model.n_internals))
    jac[:n, :3] = (fx * iz)[:, None] * (dcam[:, 0, :] - a[:, None] * dcam[:, 2, :])
    jac[n:, :3] = (fy * iz)[:, None] * (dcam[:, 1, :] - b[:, None] * dcam[:, 2, :])
    jac[:, 3:] = model.internals_jacobian(a, b)
    return pred, z, jac


@dataclass(frozen=True)
class _Fit:
    state: np.ndarray
    cost: float
    residual: np.ndarray
    jacobian: np.ndarray
    iterations: int
    status: str


def _levenberg_marquardt(points: np.ndarray, observed: np.ndarray, state: np.ndarray,
                         mount: _Mount, model: CameraModel, mask: np.ndarray,
                         max_iterations: int = 200) -> _Fit:
    """Minimise the squared pixel error of the masked points over (x, y, yaw, internals)."""
    w = np.concatenate((mask, mask)).astype(float)
    pred, depth, jac = _project(points, state, mount, model)
    residual = pred - observed
    if not (depth[mask] > 0.0).all():
        return _Fit(state, math.inf, residual, jac, 0, 'behind_camera')
    cost = float(residual @ (w * residual))
    lam = 1e-4
    iterations = 0
    status = 'max_iterations'
    while iterations < max_iterations:
        jw = jac.T * w
        hessian = jw @ jac
        gradient = jw @ residual
        diag = np.diag(hessian).copy()
        diag[diag <= 0.0] = 1.0
        accepted = False
        while lam < 1e12:
            try:
                step = -np.linalg.solve(hessian + lam * np.diag(diag), gradient)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            trial = state + step
            t_pred, t_depth, t_jac = _project(points, trial, mount, model)
            t_res = t_pred - observed
            t_cost = float(t_res @ (w * t_res))
            if (t_depth[mask] > 0.0).all() and np.isfinite(t_cost) and t_cost <= cost:
                accepted = True
                break
            lam *= 10.0
        iterations += 1
        if not accepted:
            status = 'converged'
            break
        decrease = cost - t_cost
        state, residual, jac, cost = trial, t_res, t_jac, t_cost
        lam = max(lam * 0.2, 1e-10)
        if decrease <= 1e-10 * max(cost, 1e-12) or decrease < 1e-20:
            status = 'converged'
            break
    state = state.copy()
    state[2] = math.remainder(state[2], 2.0 * math.pi)
    return _Fit(state, cost, residual, jac, iterations, status)


def _fit_internals(a: np.ndarray, b: np.ndarray, pixels: np.ndarray,
                   model: CameraModel) -> Optional[np.ndarray]:
    """Return the model's internals by linear least squares of pixels on (a, b), or None."""
    if model.n_internals == 0:
        return np.zeros(0)
    fixed = np.array(model.expand(np.zeros(model.n_internals)))
    target = np.concatenate((pixels[:, 0] - fixed[2], pixels[:, 1] - fixed[3]))
    design = model.internals_jacobian(a, b)
    params, *_ = np.linalg.lstsq(design, target, rcond=None)
    return params if np.isfinite(params).all() else None


def _normalised_coordinates(points: np.ndarray, pose: np.ndarray,
                            mount: _Mount) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (a, b, depth) of the points for a base pose (x, y, yaw)."""
    cam = (np.column_stack((points[:, :2] - pose[:2], points[:, 2]))
           @ _rz(-pose[2]).T @ mount.r_cb.T + mount.t_cb)
    with np.errstate(divide='ignore', invalid='ignore'):
        return cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2], cam[:, 2]


def _system_columns(points: np.ndarray, pixels: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """
    Return the (m, 2n, 8) matrices [rows | rhs] of the relaxed linear system, one per rotation.

    Unknowns (fx, u0, p14, fy, v0, p24, t3, 1): u rows [r1.X, r3.X, 1, 0, 0, 0, -u, -u r3.X]
    and v rows [0, 0, 0, r2.X, r3.X, 1, -v, -v r3.X] (derivation in the module docstring).
    """
    rx = np.einsum('mij,nj->mni', rotations, points)
    m, n = rotations.shape[0], points.shape[0]
    out = np.zeros((m, 2 * n, 8))
    u, v = pixels[:, 0], pixels[:, 1]
    out[:, :n, 0] = rx[:, :, 0]
    out[:, :n, 1] = rx[:, :, 2]
    out[:, :n, 2] = 1.0
    out[:, :n, 6] = -u
    out[:, :n, 7] = -u * rx[:, :, 2]
    out[:, n:, 3] = rx[:, :, 1]
    out[:, n:, 4] = rx[:, :, 2]
    out[:, n:, 5] = 1.0
    out[:, n:, 6] = -v
    out[:, n:, 7] = -v * rx[:, :, 2]
    return out


def _rotations(yaws: np.ndarray, mount: _Mount) -> np.ndarray:
    """Return R(yaw) = R_cb Rz(-yaw) for an array of yaws, (m, 3, 3)."""
    c, s = np.cos(yaws), np.sin(yaws)
    rz = np.zeros((len(yaws), 3, 3))
    rz[:, 0, 0] = c
    rz[:, 0, 1] = s
    rz[:, 1, 0] = -s
    rz[:, 1, 1] = c
    rz[:, 2, 2] = 1.0
    return np.einsum('ij,mjk->mik', mount.r_cb, rz)


def yaw_polynomial_roots(points: np.ndarray, pixels: np.ndarray, camera_in_base) -> np.ndarray:
    """
    Return the yaws (rad) at which 4 landmarks fit the relaxed planar camera exactly.

    det [rows | rhs](yaw) (8 x 8, see _system_columns) is a trigonometric polynomial of
    degree 5 (five columns are linear in cos yaw, sin yaw); its 11 Fourier coefficients
    come exactly from 11 samples, and the real roots are the unit-circle roots of
    z^5 det = sum_m c_m z^(m + 5), z = exp(i yaw). Inputs are centred and scaled first.
    """
    mount = _split_mount(camera_in_base) if not isinstance(camera_in_base, _Mount) \
        else camera_in_base
    pts = np.asarray(points, dtype=float)
    pix = np.asarray(pixels, dtype=float)
    if pts.shape != (4, 3) or pix.shape != (4, 2):
        raise ShapeMismatchError('yaw_polynomial_roots takes exactly 4 points and 4 pixels')
    pts = pts - pts.mean(axis=0)
    pts /= max(float(np.sqrt((pts ** 2).sum(axis=1).mean())), 1e-12)
    pix = pix - pix.mean(axis=0)
    pix /= max(float(np.sqrt((pix ** 2).sum(axis=1).mean())), 1e-12)
    samples = 2.0 * np.pi * np.arange(11) / 11.0
    values = np.linalg.det(_system_columns(pts, pix, _rotations(samples, mount)))
    coefficients = np.fft.fft(values) / 11.0
    # c_m for m = 5..-5 (highest power of z first): index m mod 11.
    poly = np.array([coefficients[m % 11] for m in range(5, -6, -1)])
    scale = np.abs(poly).max()
    if not scale > 0.0:
        return np.zeros(0)
    roots = np.roots(poly / scale)
    if roots.size == 0:
        return np.zeros(0)
    radius = np.abs(roots)
    keep = np.abs(np.log(np.maximum(radius, 1e-300))) < ROOT_RADIUS_TOLERANCE
    return np.sort(np.angle(roots[keep]))


def _hypotheses_from_sample(points: np.ndarray, pixels: np.ndarray, mount: _Mount,
                            model: CameraModel) -> list:
    """Return base states (x, y, yaw, internals) that fit a 4-point sample."""
    out = []
    centre = points.mean(axis=0)
    scale = max(float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean())), 1e-12)
    normalised = (points - centre) / scale
    pix = pixels - pixels.mean(axis=0)
    pix /= max(float(np.sqrt((pix ** 2).sum(axis=1).mean())), 1e-12)
    for yaw in yaw_polynomial_roots(points, pixels, mount):
        rotation = _rotations(np.array([yaw]), mount)[0]
        system = _system_columns(normalised, pix, rotation[None])[0]
        _, _, vh = np.linalg.svd(system)
        z = vh[-1]
        if abs(z[7]) < 1e-12:
            continue
        z = z / z[7]
        fx, u0, p14, fy, v0, p24, t3 = z[:7]
        if fx == 0.0 or fy == 0.0:
            continue
        t = np.array([(p14 - u0 * t3) / fx, (p24 - v0 * t3) / fy, t3])
        camera_centre = centre + scale * (-rotation.T @ t)
        xy = camera_centre[:2] - (_rz(yaw) @ mount.p_bc)[:2]
        pose = np.array([xy[0], xy[1], yaw])
        a, b, depth = _normalised_coordinates(points, pose, mount)
        if not (depth > 0.0).all():
            continue
        params = _fit_internals(a, b, pixels, model)
        if params is None:
            continue
        fxx, fyy, _, _ = model.expand(params)
        if fxx > 0.0 and fyy > 0.0:
            out.append(np.concatenate((pose, params)))
    return out


def _closed_form_hypotheses(points: np.ndarray, pixels: np.ndarray, mount: _Mount,
                            model: CameraModel) -> list:
    """Return the Sec. 3.1 start when the mount looks straight up at a ceiling plane."""
    if abs(mount.r_bc[2, 2] - 1.0) > 1e-9:
        return []
    from .solvers.rotation_z import solve_rotation_z
    heights = points[:, 2]
    tolerance = 1e-6 * max(1.0, float(np.abs(heights).max()))
    best = None
    for h in np.unique(np.round(heights / tolerance)):
        on = np.abs(heights - h * tolerance) <= tolerance
        if on.sum() >= 3 and (~on).sum() >= 2 and (best is None or on.sum() > best[1].sum()):
            best = (h * tolerance, on)
    if best is None:
        return []
    shift = np.array([0.0, 0.0, best[0]])
    try:
        candidates = solve_rotation_z(points - shift, pixels)
    except LocalizationError:
        return []
    out = []
    for cand in candidates:
        moved = Candidate(cand.rotation, cand.translation - cand.rotation @ shift,
                          cand.intrinsics)
        mount_t = np.eye(4)
        mount_t[:3, :3], mount_t[:3, 3] = mount.r_bc, mount.p_bc
        pose = np.array(planar_from_candidate(moved, mount_t))
        a, b, depth = _normalised_coordinates(points, pose, mount)
        params = _fit_internals(a, b, pixels, model)
        if params is not None and (depth > 0.0).all():
            out.append(np.concatenate((pose, params)))
    return out


def _msac_score(points, pixels, state, mount, model, threshold):
    pred, depth, _ = _project(points, state, mount, model)
    n = len(points)
    e2 = (pred[:n] - pixels[:, 0]) ** 2 + (pred[n:] - pixels[:, 1]) ** 2
    e2 = np.where((depth > 0.0) & np.isfinite(e2), e2, math.inf)
    return float(np.minimum(e2, threshold * threshold).sum()), e2 < threshold * threshold


def _settle(points, pixels, state, mount, model, inliers, threshold, passes=5):
    """
    LM on the inliers, re-classify with max(threshold, 4 sigma), repeat until stable.

    The returned fit is always the one on the returned inlier set (after the last
    re-classification a fit on the new set is run, whatever the pass count).
    """
    observed = np.concatenate((pixels[:, 0], pixels[:, 1]))
    fit = None
    fitted = None
    iterations = 0
    p = 3 + model.n_internals
    n = len(points)
    for _ in range(passes + 1):
        if np.count_nonzero(inliers) < MIN_LANDMARKS:
            break
        fit = _levenberg_marquardt(points, observed, state, mount, model, inliers)
        iterations += fit.iterations
        if fit.status == 'behind_camera' or not math.isfinite(fit.cost):
            return None, inliers, iterations
        state, fitted = fit.state, inliers
        dof = 2 * int(np.count_nonzero(inliers)) - p
        sigma = math.sqrt(fit.cost / dof) if dof > 0 else 0.0
        cut = max(threshold, ADAPTIVE_CUT_SIGMAS * sigma)
        r = fit.residual
        norms = np.sqrt(r[:n] ** 2 + r[n:] ** 2)
        new = np.isfinite(norms) & (norms < cut)
        if np.array_equal(new, inliers):
            break
        inliers = new
    if fit is None:
        return None, inliers, iterations
    return fit, fitted, iterations


def _readmit(points, pixels, fit: _Fit, inliers, mount, model, threshold):
    """
    Re-test the rejected landmarks against fits that include them; keep what lowers MSAC.

    A fit settled without a landmark can predict it far off (a high-leverage landmark at
    the edge of the view) although the fit with it explains every landmark within the
    threshold: a local minimum of the truncated cost that re-classifying alone never
    leaves. Each rejected landmark, nearest first, is added, the set re-settled from the
    current state and the result kept when its MSAC score (over all landmarks) is lower.
    Wrong identities are far off under any fit and are refused by the score.
    """
    n = len(points)
    iterations = 0
    score, _ = _msac_score(points, pixels, fit.state, mount, model, threshold)
    tried = set()
    while True:
        r = fit.residual
        norms = np.sqrt(r[:n] ** 2 + r[n:] ** 2)
        order = [j for j in np.argsort(norms) if not inliers[j] and j not in tried
                 and norms[j] < READMIT_GATE * threshold]
        if not order:
            return fit, inliers, iterations
        j = int(order[0])
        tried.add(j)
        trial = inliers.copy()
        trial[j] = True
        new_fit, new_inliers, its = _settle(points, pixels, fit.state, mount, model, trial,
                                            threshold)
        iterations += its
        if new_fit is None:
            continue
        new_score, _ = _msac_score(points, pixels, new_fit.state, mount, model, threshold)
        if new_score < score:
            fit, inliers, score = new_fit, new_inliers, new_score


def _as_state(prior, model: CameraModel, points, pixels, mount) -> np.ndarray:
    if isinstance(prior, PlanarEstimate):
        pose = prior.pose
        intrinsics = prior.intrinsics
    else:
        values = tuple(prior)
        if len(values) not in (3, 4):
            raise LocalizationError(
                'prior must be a PlanarEstimate or (x, y, yaw[, Intrinsics])')
        pose = np.array(values[:3], dtype=float)
        intrinsics = values[3] if len(values) == 4 else None
    if intrinsics is None:
        a, b, _ = _normalised_coordinates(points, pose, mount)
        params = _fit_internals(a, b, pixels, model)
        if params is None:
            raise LocalizationError('prior: internals could not be fitted at that pose')
    else:
        params = model.pack(intrinsics)
    return np.concatenate((pose, params))


def solve_planar(points_world: np.ndarray, pixels: np.ndarray, camera_in_base, *,
                 prior=None, model: Union[str, CameraModel] = 'free',
                 image_size: Optional[tuple] = None,
                 principal_point: Optional[tuple] = None,
                 intrinsics: Optional[Intrinsics] = None, rng=None,
                 inlier_threshold_px: float = DEFAULT_INLIER_THRESHOLD_PX,
                 confidence: float = 0.999, max_samples: int = 500) -> PlanarEstimate:
    """
    Estimate a ground robot's (x, y, yaw) and the model's free internals from landmarks.

    ``points_world`` (n, 3) in the z-up world and ``pixels`` (n, 2) match row by row;
    ``camera_in_base`` is the 4x4 T_base_camera (``mount_transform``). ``model`` as in
    ``cameras`` ('free' by default; 'focal' needs ``principal_point`` or ``image_size``,
    'calibrated' needs ``intrinsics``). Start, refinement and covariance as in the module
    docstring. Raises TooFewLandmarksError (n < 4), DegenerateConfigurationError
    (collinear landmarks, collinear image points, or a layout leaving the planar pose or
    internals unobservable), ConvergenceError (no hypothesis fits).
    """
    points, pix, _ = check_arrays(points_world, pixels)
    mount = _split_mount(camera_in_base)
    cam_model = model if isinstance(model, CameraModel) else make_camera_model(
        model, principal_point=principal_point, intrinsics=intrinsics, image_size=image_size)
    if not inlier_threshold_px > 0.0:
        raise LocalizationError('inlier_threshold_px must be positive (pixels)')
    n = len(points)
    if n < MIN_LANDMARKS:
        raise TooFewLandmarksError(
            f'{n} landmarks given; planar motion (3 pose + {cam_model.n_internals} '
            f'internals) needs at least {MIN_LANDMARKS}: add landmarks')
    if layout_rank(points) == 1:
        raise DegenerateConfigurationError(
            'the landmarks are collinear (or coincide): the planar pose is not observable; '
            'add landmarks off that line')
    centred = pix - pix.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if not sv[0] > 0.0 or sv[1] < 1e-6 * sv[0]:
        raise DegenerateConfigurationError(
            'the landmarks image onto one line (e.g. all at the camera height with a level '
            'camera): one image axis carries no information; add landmarks above or below')
    threshold = float(inlier_threshold_px)
    rng = np.random.default_rng(rng)

    result = None
    cold = True
    if prior is not None:
        state = _as_state(prior, cam_model, points, pix, mount)
        fit, inliers, iterations = _settle(points, pix, state, mount, cam_model,
                                           np.ones(n, dtype=bool), threshold)
        if fit is not None and not inliers.all():
            fit, inliers, more = _readmit(points, pix, fit, inliers, mount, cam_model,
                                          threshold)
            iterations += more
        if (fit is not None and np.count_nonzero(inliers) >= max(MIN_LANDMARKS, n / 2)
                and math.sqrt(fit.cost / max(np.count_nonzero(inliers), 1)) < 0.5 * threshold):
            result, cold = (fit, inliers, iterations), False
    if result is None:
        result = _cold_start(points, pix, mount, cam_model, threshold, rng, confidence,
                             max_samples)
    fit, inliers, iterations = result
    return _estimate(points, fit, inliers, iterations, mount, cam_model, cold)


def _cold_start(points, pixels, mount, model, threshold, rng, confidence, max_samples):
    n = len(points)
    hypotheses = _closed_form_hypotheses(points, pixels, mount, model)
    combos = None
    if math.comb(n, 4) <= max_samples:
        combos = list(itertools.combinations(range(n), 4))
        rng.shuffle(combos)
    best_score = math.inf
    best = None
    samples = 0
    needed = max_samples

    def consider(state):
        nonlocal best_score, best, needed
        score, inl = _msac_score(points, pixels, state, mount, model, threshold)
        if score >= best_score or np.count_nonzero(inl) < MIN_LANDMARKS:
            return
        fit, inliers, iterations = _settle(points, pixels, state, mount, model, inl,
                                           threshold)
        if fit is None:
            return
        score, inl = _msac_score(points, pixels, fit.state, mount, model, threshold)
        if score < best_score:
            best_score, best = score, (fit, inliers, iterations)
            share = np.count_nonzero(inl) / n
            if share >= 1.0:
                needed = 0
            else:
                needed = min(max_samples, math.ceil(
                    math.log(1.0 - confidence) / math.log(max(1.0 - share ** 4, 1e-12))))

    for state in hypotheses:
        consider(state)
    while samples < min(needed, max_samples):
        if combos is not None:
            if samples >= len(combos):
                break
            index = np.array(combos[samples])
        else:
            index = rng.choice(n, 4, replace=False)
        samples += 1
        for state in _hypotheses_from_sample(points[index], pixels[index], mount, model):
            consider(state)
    if best is None:
        raise ConvergenceError(
            'no planar pose with the landmarks in front fits these pixels: check the mount '
            '(camera_in_base), the landmark identities, or add landmarks')
    fit, inliers, iterations = best
    if not inliers.all():
        fit, inliers, more = _readmit(points, pixels, fit, inliers, mount, model, threshold)
        iterations += more
    return fit, inliers, iterations


def _estimate(points, fit: _Fit, inliers, iterations, mount, model: CameraModel,
              cold: bool) -> PlanarEstimate:
    n = len(points)
    p = 3 + model.n_internals
    k = int(np.count_nonzero(inliers))
    w = np.concatenate((inliers, inliers)).astype(float)
    jac = fit.jacobian
    info = (jac.T * w) @ jac
    norms = np.sqrt(np.maximum(np.diag(info), 1e-300))
    scaled = info / np.outer(norms, norms)
    eig = np.linalg.eigvalsh(scaled)
    if not eig[0] > INFORMATION_RCOND * eig[-1]:
        raise DegenerateConfigurationError(
            'the landmark layout leaves the planar pose or the internals unobservable '
            '(e.g. all landmarks on the ground plane, or on a plane through the camera): '
            "add landmarks at other heights or fix internals with model='focal'")
    dof = 2 * k - p
    sigma2 = fit.cost / dof if dof > 0 else float('nan')
    covariance = sigma2 * np.linalg.inv(info) if dof > 0 else np.full((p, p), np.inf)
    r = fit.residual
    sq = r[:n] ** 2 + r[n:] ** 2
    rms = float(math.sqrt(sq[inliers].sum() / k)) if k else float('nan')
    state = fit.state
    intr = model.unpack(state[3:])
    rotation = mount.r_cb @ _rz(-state[2])
    translation = -rotation @ np.array([state[0], state[1], 0.0]) + mount.t_cb
    cand = Candidate(rotation, translation, intr)
    depth = points[inliers] @ rotation[2] + translation[2]
    if not (depth > 0.0).all():
        raise PointsBehindCameraError('the planar fit puts inlier landmarks behind the camera')
    return PlanarEstimate(float(state[0]), float(state[1]), float(state[2]), intr, cand,
                          covariance[:3, :3], covariance[3:, 3:], np.asarray(inliers).copy(),
                          rms, iterations, model.name, cold, fit.status)


def planar_crb(x: float, y: float, yaw: float, intrinsics: Intrinsics, points_world,
               camera_in_base, sigma_px: float = 1.0, model: Union[str, CameraModel] = 'free',
               sigmas: Optional[Sequence[float]] = None) -> PlanarBound:
    """
    Return the Cramér-Rao bound on (x, y, yaw) (and the internals) at the true pose.

    F = J^T W J with J the analytic Jacobian of ``_project`` (the same one the LM uses) and
    W = 1 / sigma^2 per coordinate; the pose block of F^-1 marginalises the internals.
    """
    mount = _split_mount(camera_in_base)
    if isinstance(model, str):
        model = make_camera_model(model, intrinsics=intrinsics,
                                  principal_point=(intrinsics.u0, intrinsics.v0))
    points = np.asarray(points_world, dtype=float)
    state = np.concatenate(([x, y, yaw], model.pack(intrinsics)))
    _, _, jac = _project(points, state, mount, model)
    if sigmas is None:
        weight = np.full(2 * len(points), 1.0 / sigma_px ** 2)
    else:
        s = np.asarray(sigmas, dtype=float)
        weight = np.concatenate((1.0 / s ** 2, 1.0 / s ** 2))
    fisher = (jac.T * weight) @ jac
    covariance = np.linalg.inv(fisher)
    return PlanarBound(fisher, covariance, covariance[:3, :3], covariance[3:, 3:])
