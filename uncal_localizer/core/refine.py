"""
Levenberg-Marquardt refinement of pose + free internals on pixel reprojection error.

Hand-written in numpy with the analytic Jacobians of ``cameras`` (a solve from a warm start
takes a few iterations of a 10x10 normal system). The cost is

    sum_i  w_i * rho(|r_i|),   r_i = projected_i - observed_i  (pixels, 2-vector),

with w_i = 1 / sigma_i^2 (per-point sigmas, default 1 px) and rho the robust loss applied
to the pixel norm |r_i| with scale ``loss_scale_px``: 'linear' (rho = s^2), 'huber'
(s^2 up to k, then 2 k s - k^2) or 'cauchy' (k^2 log(1 + s^2 / k^2)). Robust losses are
minimised by IRLS: every iteration re-weights the Gauss-Newton system by rho'(s) / (2 s).

Covariance: Sigma = sigma2 * (J^T W J)^-1 at the optimum, with J the Jacobian of the
pixels w.r.t. (c, phi, internals) (see ``cameras``), W the final weights and, when no
sigmas are given, sigma2 = RSS_w / (2 n - p) (n the points with non-zero weight, p the
parameter count). With sigmas given, sigma2 = 1 (they are taken as known), unless
``scale_covariance=True``. The pose block is in REP 103 / PoseWithCovariance order:
camera position x, y, z in the world frame (m), then rotation about the world X, Y, Z axes
of the camera->world orientation (rad); marginalised over the internals.

A Gaussian ``prior`` on the internals, (mean m, information L) in the model's parameter
order, adds (k - m)^T L (k - m) to the cost and L to the normal matrix, so the fit is the
MAP estimate and the covariance the inverse posterior information (J^T W J + L)^-1; the
pixel weights must then be the true 1 / sigma^2 (sigmas given, ``scale_covariance`` off),
as L is in those units.

Statuses: 'converged' (the predicted decrease of the next step is negligible, or no step
can decrease the cost), 'max_iterations', 'behind_camera' (a weighted landmark is not in
front of the starting pose), 'diverged' (non-finite cost). ``raise_on_failure`` turns the
failures into ConvergenceError / PointsBehindCameraError.
"""

from dataclasses import dataclass, field
from functools import lru_cache
import math
from typing import Optional, Tuple

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from .cameras import camera_to_world_covariance, CameraModel
from .candidate import Candidate
from .errors import ConvergenceError, PointsBehindCameraError
from .rotations import exp_so3

ROBUST_LOSSES = ('linear', 'huber', 'cauchy')
# The reductions that ndarray.sum / max / min call, without their Python-level wrappers.
_sum, _maximum, _minimum = np.add.reduce, np.maximum.reduce, np.minimum.reduce
# Predicted decrease (in units of the residual variance) below which the last step is
# applied on the linearised model instead of being re-evaluated: a step of < 0.32 std...
FINAL_STEP_TOLERANCE = 0.1
# ... provided the iterations converge fast (this step's predicted decrease at most this
# share of the previous step's): a slow, linear rate means the model curves away from its
# linearisation (a flat valley, e.g. depth vs focal length with few landmarks) and the
# linearised step can overshoot a minimum that is still a standard deviation away. Steps
# under FINAL_STEP_FLOOR variances (0.1 std) are final whatever the rate.
FINAL_STEP_RATE = 0.05
FINAL_STEP_FLOOR = 0.01


@dataclass(frozen=True)
class RefineResult:
    """
    Outcome of a refinement: estimate, status, residuals and covariance.

    ``leverage`` (with ``refine(..., leverage=True)``) is (n, 3): the entries (uu, vv, uv)
    of the 2x2 blocks J_i (J^T W J)^-1 J_i^T of every point (J_i its two Jacobian rows, W
    the final weights), from which the hat matrix and residual variances follow.
    """

    candidate: Candidate
    params: np.ndarray
    status: str
    iterations: int
    cost: float
    rms_px: float
    residuals: np.ndarray
    weights: np.ndarray
    sigma2: float
    leverage: Optional[np.ndarray] = None
    # What the covariance is computed from, on first use (most refinements inside the
    # robust layers never read it): (J, W, information or None, prior information or None,
    # inverse or None, rotation).
    _source: Optional[tuple] = field(default=None, repr=False, compare=False)

    @property
    def covariance(self) -> np.ndarray:
        """Return sigma2 (J^T W J (+ L))^-1 in REP 103 order (module docstring), (p, p)."""
        cached = self.__dict__.get('_covariance')
        if cached is None:
            cached = _covariance(self.sigma2, *self._source)
            object.__setattr__(self, '_covariance', cached)
        return cached

    @property
    def pose_covariance(self) -> np.ndarray:
        """Return the 6x6 pose block of ``covariance`` (c, phi), marginalised over the rest."""
        return self.covariance[:6, :6]

    @property
    def intrinsics_covariance(self) -> np.ndarray:
        """Return the internals block of ``covariance``, in the model's parameter order."""
        return self.covariance[6:, 6:]

    @property
    def converged(self) -> bool:
        """Return whether the refinement converged."""
        return self.status == 'converged'

    @property
    def residual_norms(self) -> np.ndarray:
        """Return the pixel reprojection error norm of every point, (n,)."""
        return np.sqrt(np.einsum('ij,ij->i', self.residuals, self.residuals))


@lru_cache(maxsize=32)
def _identity(size: int) -> np.ndarray:
    """Return the read-only identity of ``size`` (dposv copies its right-hand side)."""
    identity = np.eye(size)
    identity.flags.writeable = False
    return identity


def robust_weights(norms_sq: np.ndarray, loss: str, scale: float):
    """Return (rho(s), IRLS weight rho'(s) / (2 s)) for squared residual norms s^2."""
    if loss == 'linear':
        return norms_sq, np.ones_like(norms_sq)
    k2 = scale * scale
    if loss == 'huber':
        # w = min(1, k / s); then rho = w (2 - w) s^2 is s^2 inside and 2 k s - k^2 outside.
        weight = scale / np.maximum(np.sqrt(norms_sq), scale)
        return weight * (2.0 - weight) * norms_sq, weight
    if loss == 'cauchy':
        ratio = norms_sq / k2
        return k2 * np.log1p(ratio), 1.0 / (1.0 + ratio)
    raise ValueError(f'unknown robust loss {loss!r}; use one of {ROBUST_LOSSES}')


def refine(points_world: np.ndarray, pixels: np.ndarray, initial: Candidate,
           model: CameraModel, *, sigmas: Optional[np.ndarray] = None,
           robust_loss: str = 'linear', loss_scale_px: float = 3.0,
           mask: Optional[np.ndarray] = None, max_iterations: int = 50,
           tolerance: float = 1e-4, scale_covariance: Optional[bool] = None,
           raise_on_failure: bool = False, leverage: bool = False,
           prior: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> RefineResult:
    """
    Minimise the (robust) reprojection error over pose + the model's free internals.

    ``initial`` gives the starting pose and internals (internals the model holds fixed
    are taken from the model). ``mask`` restricts the fit to some points (others get
    weight 0 but their residuals are reported). ``max_iterations=0`` evaluates the
    residuals and covariance at ``initial`` without moving. ``leverage=True`` also
    returns the per-point leverage blocks (see RefineResult). ``prior``: (mean,
    information) over the free internals (module docstring); ``cost`` then includes it.

    Convergence: the Gauss-Newton decrease predicted for the next step is below
    ``tolerance`` times the residual variance (cost / (2 n - p)): the estimate is then
    within sqrt(tolerance) standard deviations of the optimum (1 % by default); or no
    step decreases the cost any more. A step predicted to gain less than
    FINAL_STEP_TOLERANCE variances and under FINAL_STEP_RATE of the step before it (or
    under FINAL_STEP_FLOOR variances) is the last one and is applied without re-projecting
    (the covariance then uses the Jacobian before it).
    """
    if robust_loss not in ROBUST_LOSSES:
        raise ValueError(f'unknown robust loss {robust_loss!r}; use one of {ROBUST_LOSSES}')
    pts = np.asarray(points_world, dtype=float)
    obs = np.asarray(pixels, dtype=float)
    n = pts.shape[0]
    observed = np.ascontiguousarray(obs.T).ravel()
    unit = sigmas is None and mask is None
    if unit:
        base2 = np.ones(2 * n)
        base = base2[:n]
    elif sigmas is None:
        base = np.ones(n)
    else:
        base = 1.0 / np.square(np.asarray(sigmas, dtype=float))
    if mask is not None:
        base = np.where(np.asarray(mask, dtype=bool), base, 0.0)
        active = base > 0.0
        all_active = bool(active.all())
    else:
        active = None
        all_active = True
    n_active = n if all_active else int(np.count_nonzero(active))
    p_total = model.n_parameters
    dof = 2 * n_active - p_total
    linear = robust_loss == 'linear'
    # Huber is exactly quadratic inside its scale; Cauchy only approximately, so never.
    loss_scale_sq = loss_scale_px * loss_scale_px if robust_loss == 'huber' else -1.0
    if sigmas is not None or mask is not None:
        base2 = np.concatenate((base, base))
    # 1 on the weighted points, 0 elsewhere (None: all): the Huber core test looks at those.
    fitted = None if all_active or loss_scale_sq < 0.0 else active.astype(float)

    rotation = np.asarray(initial.rotation, dtype=float)
    translation = np.asarray(initial.translation, dtype=float)
    params = model.pack(initial.intrinsics)
    projector = model.projector(np.ascontiguousarray(pts.T))

    def in_front(depth):
        return _minimum(depth) > 0.0 if all_active else bool((depth[active] > 0.0).all())

    def evaluate(pred):
        res = pred - observed
        if linear:
            # Unit weights: base2 * res is res itself, so the same dot product.
            return res, float(res @ res if unit else res @ (base2 * res)), base2
        squares = res * res
        norms_sq = squares[:n] + squares[n:]
        # Every weighted point inside the loss's quadratic core: there rho = s^2 and the
        # weight is 1 exactly, and a point of zero weight adds 0 either way.
        if _maximum(norms_sq if fitted is None else norms_sq * fitted) <= loss_scale_sq:
            return res, float(base @ norms_sq), base2
        rho, w_rob = robust_weights(norms_sq, robust_loss, loss_scale_px)
        w = np.empty(2 * n)
        np.multiply(base, w_rob, out=w[:n])
        w[n:] = w[:n]
        return res, float(base @ rho), w

    internals = slice(6, p_total)
    if prior is not None:
        prior_mean = np.asarray(prior[0], dtype=float)
        prior_information = np.asarray(prior[1], dtype=float)

        def prior_cost(values):
            error = values - prior_mean
            return float(error @ prior_information @ error)

    predicted, depth, jac = projector(rotation, translation, params)
    status = 'converged'
    iterations = 0
    residual, cost, weight2 = evaluate(predicted)
    if prior is not None:
        cost += prior_cost(params)
    if not in_front(depth):
        status = 'behind_camera'
    elif not math.isfinite(cost):
        status = 'diverged'
    lam = 1e-6
    threshold = tolerance / max(dof, 1)
    final_threshold = FINAL_STEP_TOLERANCE / max(dof, 1)
    floor_threshold = FINAL_STEP_FLOOR / max(dof, 1)
    # Noise-free input: stop at a 1e-12 px RMS residual, whatever the weights.
    weight_sum = float(n) if sigmas is None and mask is None else float(base.sum())
    cost_floor = 1e-24 * max(weight_sum, 1e-300)
    hessian = None
    previous_decrease = 0.0
    stride = p_total + 1

    # max_iterations=0 only evaluates: no step would be taken, so none is solved for.
    while max_iterations > 0 and status == 'converged' and cost > cost_floor:
        if unit and weight2 is base2:  # unit weights: J W is J
            hessian = jac @ jac.T
            gradient = jac @ residual
        else:
            jw = jac * weight2
            hessian = jw @ jac.T
            gradient = jw @ residual
        if prior is not None:
            hessian[internals, internals] += prior_information
            gradient[internals] += prior_information @ (params - prior_mean)
        diagonal = hessian.diagonal()
        damping = diagonal + 1e-12 * float(_sum(diagonal))
        accepted = False
        while True:
            damped = hessian.copy()
            damped.reshape(-1)[::stride] += lam * damping
            _, step, info = _dposv(damped, gradient, overwrite_a=1)
            if info == 0:
                step = -step
                decrease = -float(step @ gradient)
                if lam < 1e-2 and decrease <= threshold * cost:
                    break
                if iterations >= max_iterations:
                    if max_iterations > 0:
                        status = 'max_iterations'
                    break
                if lam < 1e-2 and (decrease <= floor_threshold * cost or (
                        decrease <= final_threshold * cost
                        and decrease <= FINAL_STEP_RATE * previous_decrease)):
                    # A last Gauss-Newton step this short (< 0.3 standard deviations) is
                    # taken on the linearised model, r <- r + J step: the error left is
                    # second order in the step (~1 % of a standard deviation).
                    iterations += 1
                    turn = exp_so3(step[3:6])
                    rotation = turn @ rotation
                    translation = turn @ translation + step[:3]
                    params = params + step[6:]
                    residual, cost, weight2 = evaluate(residual + step @ jac + observed)
                    if prior is not None:
                        cost += prior_cost(params)
                    break
                iterations += 1
                turn = exp_so3(step[3:6])
                new_rotation = turn @ rotation
                new_translation = turn @ translation + step[:3]
                new_params = params + step[6:]
                new_pred, new_depth, new_jac = projector(new_rotation, new_translation,
                                                         new_params)
                new_res, new_cost, new_weight2 = evaluate(new_pred)
                if prior is not None:
                    new_cost += prior_cost(new_params)
                if new_cost <= cost and in_front(new_depth):
                    accepted = True
                    break
            lam *= 8.0
            if lam > 1e12:
                break
        if not accepted:
            break
        previous_decrease = decrease
        rotation, translation, params = new_rotation, new_translation, new_params
        residual, cost, weight2, jac, depth = new_res, new_cost, new_weight2, new_jac, new_depth
        hessian = None
        lam = max(lam * 0.125, 1e-9)

    if scale_covariance is None:
        scale_covariance = sigmas is None
    sigma2 = 1.0
    if scale_covariance:
        rss = float(residual @ (weight2 * residual))
        sigma2 = rss / dof if dof > 0 else float('nan')
    blocks = None
    inverse = None
    if leverage:
        inverse = _information_inverse(jac, weight2, hessian,
                                       None if prior is None else prior_information)
        if inverse is not None:
            spread = inverse @ jac
            blocks = np.empty((n, 3))
            np.einsum('ki,ki->i', jac[:, :n], spread[:, :n], out=blocks[:, 0])
            np.einsum('ki,ki->i', jac[:, n:], spread[:, n:], out=blocks[:, 1])
            np.einsum('ki,ki->i', jac[:, :n], spread[:, n:], out=blocks[:, 2])
        else:
            inverse = False  # not positive definite: the covariance is infinite
    residuals_2d = residual.reshape(2, n).T
    squared = residual * residual
    if all_active:
        rms = math.sqrt(float(_sum(squared)) / n) if n else float('nan')
    else:
        rms = float(np.sqrt((squared[:n] + squared[n:])[active].sum() / n_active)) \
            if n_active else float('nan')
    candidate = Candidate(rotation, translation, model.unpack(params))
    result = RefineResult(candidate, params, status, iterations, cost, rms, residuals_2d,
                          weight2[:n], sigma2, blocks,
                          (jac, weight2, hessian, None if prior is None else prior_information,
                           inverse, rotation))
    if raise_on_failure and status != 'converged':
        if status == 'behind_camera':
            raise PointsBehindCameraError(
                'landmarks lie behind the starting pose; pass a prior that faces them or '
                'solve without a prior (cold start)')
        raise ConvergenceError(
            f'refinement ended with status {status!r} after {iterations} iterations; '
            'give a closer starting pose, more landmarks or a robust loss')
    return result


def _information_inverse(jac, weight2, hessian, prior_information) -> Optional[np.ndarray]:
    """
    Return (J^T W J (+ L))^-1 at the end of a refinement, or None if not positive definite.

    ``hessian`` is the information already formed for the last step (before a final
    linearised step), else None: it is formed from the final Jacobian and weights.
    """
    if hessian is None:
        hessian = (jac * weight2) @ jac.T
        if prior_information is not None:
            p = hessian.shape[0]
            hessian[6:p, 6:p] += prior_information
    _, inverse, info = _dposv(hessian, _identity(hessian.shape[0]))
    return inverse if info == 0 else None


def _covariance(sigma2: float, jac, weight2, hessian, prior_information, inverse,
                rotation) -> np.ndarray:
    """Return a refinement's covariance from what it kept (see RefineResult._source)."""
    if inverse is None:
        inverse = _information_inverse(jac, weight2, hessian, prior_information)
    if inverse is None or inverse is False:
        p = jac.shape[0]
        return np.full((p, p), np.inf)
    return camera_to_world_covariance(sigma2 * inverse, rotation)


def camera_position_nees(result: RefineResult, true_position: np.ndarray) -> float:
    """Return the normalised estimation error squared of the camera centre (chi2, 3 dof)."""
    error = result.candidate.camera_position - np.asarray(true_position, dtype=float)
    return float(error @ np.linalg.solve(result.pose_covariance[:3, :3], error))
