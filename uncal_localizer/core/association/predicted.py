"""
Association by prediction while tracking: anonymous detections -> map landmarks.

Inputs are the tracker's prediction of the landmarks' pixels with their *joint* covariance
(the prediction's spread J P J^T, correlated through the shared pose and internals) and
the detector's noise. The steps:

1. individual gate: detection i may image landmark j when the Mahalanobis distance
   d2_ij = r^T (B_j + sigma_i^2 I)^-1 r of the innovation r = z_i - h_j (B_j the 2x2 block
   of landmark j) is below the chi^2(2) quantile of ``gate_probability``;
2. assignment: ``scipy.optimize.linear_sum_assignment`` on d2 (infeasible pairs cost
   more than any feasible set), the most likely one-to-one association;
3. ambiguity: an assigned detection that another landmark explains nearly as well
   (d2 within ``AMBIGUITY_MARGIN``, a likelihood ratio below e^(margin / 2)), or whose
   landmark another detection explains nearly as well, is left out, not guessed;
4. joint compatibility (Neira & Tardos 2001): the stacked innovations of all assigned pairs
   with the full covariance S = J P J^T + diag(sigma^2) must pass the chi^2(2k) gate of
   ``joint_probability``; while they do not, the pair whose removal lowers the joint
   statistic most is dropped (y_i^T [(S^-1)_ii]^-1 y_i with y = S^-1 r: a wrong pair that
   each individual gate lets through but the shared pose cannot explain together with
   the others; that correlation is what this test sees and the individual gates ignore).

ROS-free; O(k m) for k detections and m candidate landmarks plus one (2a)^3 solve per
joint test for a assigned pairs.
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from ..cameras import project_with_jacobian

DEFAULT_GATE_PROBABILITY = 0.999
DEFAULT_JOINT_PROBABILITY = 0.999
AMBIGUITY_MARGIN = 9.2  # d2 units: the runner-up is at most 100 times less likely
_INFEASIBLE = 1e9


@dataclass
class PredictedAssociation:
    """
    The association of k detections with m candidate landmarks.

    ``landmark`` (k,) int64 gives per detection the row of the candidate
    landmark it images, or -1; ``ambiguous`` (k,) marks detections left out because two
    landmarks (or two detections) could explain them; ``joint_nis`` is the joint test's
    statistic of the kept pairs and ``dropped_joint`` how many pairs it removed.
    """

    landmark: np.ndarray
    ambiguous: np.ndarray
    joint_nis: float = 0.0
    dropped_joint: int = 0

    @property
    def count(self) -> int:
        """Return how many detections were associated."""
        return int(np.count_nonzero(self.landmark >= 0))


def predict_pixels(points: np.ndarray, rotation: np.ndarray, camera_position: np.ndarray,
                   model, params: np.ndarray, covariance: np.ndarray,
                   visible=None) -> tuple:
    """
    Return (pixels (m, 2), joint covariance (2k, 2k), depths (m,), rows (k,)).

    The joint covariance is interleaved u0 v0 u1 v1 ... over ``rows``: the landmarks
    ``visible(pixels, depths)`` keeps (a boolean mask; all when None). ``covariance`` is
    over the Jacobian's columns (c, phi, free internals) as
    ``TrackPrediction.measured_covariance``; a smaller square covariance (e.g. 6x6 pose
    only) leaves the remaining columns certain.
    """
    points = np.asarray(points, dtype=float)
    m = len(points)
    if m == 0:
        return np.zeros((0, 2)), np.zeros((0, 0)), np.zeros(0), np.zeros(0, np.int64)
    stacked, depth, jac = project_with_jacobian(points, rotation, camera_position, model,
                                                params)
    pixels = stacked.reshape(2, m).T
    rows = np.arange(m) if visible is None else np.flatnonzero(visible(pixels, depth))
    cols = min(jac.shape[1], covariance.shape[0])
    interleaved = np.empty((2 * len(rows), cols))
    interleaved[0::2], interleaved[1::2] = jac[rows, :cols], jac[m + rows, :cols]
    spread = interleaved @ covariance[:cols, :cols]
    joint = spread @ interleaved.T
    return pixels, 0.5 * (joint + joint.T), depth, rows


def associate(predicted: np.ndarray, joint_covariance: np.ndarray, pixels: np.ndarray,
              variances: np.ndarray, *, gate_probability: float = DEFAULT_GATE_PROBABILITY,
              joint_probability: float = DEFAULT_JOINT_PROBABILITY,
              margin: float = AMBIGUITY_MARGIN) -> PredictedAssociation:
    """
    Associate detections ``pixels`` (k, 2) with ``predicted`` landmark pixels (m, 2).

    ``joint_covariance`` (2m, 2m) is the prediction's spread (interleaved u, v per
    landmark, see ``predict_pixels``); ``variances`` (k,) the detector noise sigma^2 per
    detection. Raise ValueError on inconsistent shapes or probabilities outside (0, 1).
    """
    predicted = np.asarray(predicted, dtype=float).reshape(-1, 2)
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    m, k = len(predicted), len(pixels)
    variances = np.broadcast_to(np.asarray(variances, dtype=float), (k,))
    joint_covariance = np.asarray(joint_covariance, dtype=float)
    if joint_covariance.shape != (2 * m, 2 * m):
        raise ValueError(f'joint_covariance must be ({2 * m}, {2 * m}); got '
                         f'{joint_covariance.shape}')
    for name, p in (('gate_probability', gate_probability),
                    ('joint_probability', joint_probability)):
        if not 0.0 < p < 1.0:
            raise ValueError(f'{name} must be in (0, 1); got {p}')
    none = np.full(k, -1, dtype=np.int64)
    if m == 0 or k == 0:
        return PredictedAssociation(none, np.zeros(k, bool))
    d2 = _distances(predicted, joint_covariance, pixels, variances)
    gate = _quantile(gate_probability, 2)
    feasible = d2 < gate
    cost = np.where(feasible, d2, _INFEASIBLE)
    rows, cols = linear_sum_assignment(cost)
    good = feasible[rows, cols]
    rows, cols = rows[good], cols[good]
    ambiguous = np.zeros(k, bool)
    if len(rows):
        best = d2[rows, cols]
        others_col = np.where(feasible[rows], d2[rows], np.inf)
        others_col[np.arange(len(rows)), cols] = np.inf
        others_row = np.where(feasible[:, cols], d2[:, cols], np.inf)
        others_row[rows, np.arange(len(rows))] = np.inf
        clear = (others_col.min(axis=1) - best > margin) & \
            (others_row.min(axis=0) - best > margin)
        ambiguous[rows[~clear]] = True
        # The runner-up detection of a landmark is ambiguous too (it may be the true one).
        runner = np.where(~clear, others_row.argmin(axis=0), -1)
        runner_ok = (runner >= 0) & np.isfinite(others_row.min(axis=0))
        ambiguous[runner[runner_ok]] = True
        rows, cols = rows[clear], cols[clear]
    nis, dropped = 0.0, 0
    while len(rows):
        nis = _joint_nis(predicted, joint_covariance, pixels, variances, rows, cols)
        if nis <= _quantile(joint_probability, 2 * len(rows)):
            break
        _, drops = _joint_nis(predicted, joint_covariance, pixels, variances, rows, cols,
                              shares=True)
        worst = int(np.argmax(drops))
        rows, cols = np.delete(rows, worst), np.delete(cols, worst)
        dropped += 1
        nis = 0.0
    landmark = none
    landmark[rows] = cols
    ambiguous &= landmark < 0
    return PredictedAssociation(landmark, ambiguous, float(nis), dropped)


@lru_cache(maxsize=1024)
def _quantile(probability: float, dof: int) -> float:
    """Return the chi^2(dof) quantile of ``probability`` (cached: scipy's costs ~0.1 ms)."""
    return float(chi2.isf(1.0 - probability, dof))


def _distances(predicted: np.ndarray, joint: np.ndarray, pixels: np.ndarray,
               variances: np.ndarray) -> np.ndarray:
    """Return d2 (k, m): each detection's Mahalanobis distance to each prediction."""
    m = len(predicted)
    a = joint[0::2, 0::2].diagonal()[None, :] + variances[:, None]
    b = joint[1::2, 1::2].diagonal()[None, :] + variances[:, None]
    c = np.broadcast_to(joint[0::2, 1::2].diagonal()[None, :], a.shape)
    du = pixels[:, 0:1] - predicted[None, :, 0]
    dv = pixels[:, 1:2] - predicted[None, :, 1]
    det = a * b - c * c
    with np.errstate(divide='ignore', invalid='ignore'):
        d2 = (b * du * du - 2.0 * c * du * dv + a * dv * dv) / det
    d2[~np.isfinite(d2) | (det <= 0.0)] = np.inf
    return d2.reshape(len(pixels), m)


def _joint_nis(predicted, joint, pixels, variances, rows, cols, shares: bool = False):
    """
    Return r^T S^-1 r of the pairs (rows, cols), with ``shares`` also each pair's drop.

    The drop is what the statistic loses were the pair left out: leaving block i out
    lowers it by y_i^T [(S^-1)_ii]^-1 y_i, y = S^-1 r.
    """
    r = (pixels[rows] - predicted[cols]).reshape(-1)
    index = np.empty(2 * len(cols), dtype=np.int64)
    index[0::2], index[1::2] = 2 * cols, 2 * cols + 1
    s = joint[np.ix_(index, index)] + np.diag(np.repeat(variances[rows], 2))
    try:
        factor = np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        return (float('inf'), np.zeros(len(rows))) if shares else float('inf')
    if not shares:
        z = solve_triangular(factor, r, lower=True, check_finite=False)
        return float(z @ z)
    inverse = solve_triangular(factor, np.eye(len(r)), lower=True, check_finite=False)
    information = inverse.T @ inverse
    y = information @ r
    a, b = information[0::2, 0::2].diagonal(), information[1::2, 1::2].diagonal()
    c = information[0::2, 1::2].diagonal()
    yu, yv = y[0::2], y[1::2]
    drops = (b * yu * yu - 2.0 * c * yu * yv + a * yv * yv) / (a * b - c * c)
    return float(r @ y), drops
