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

The prediction's covariance is kept factored, S = F F^T + diag(d) with F = J L (J the
interleaved pixel Jacobian of the visible landmarks, L L^T the state covariance: r = 6 + p
columns, plus two for a common shift): the individual gates need only its 2x2 blocks, and
the joint test inverts S by the Woodbury identity through an r x r system, O(a r^2) for a
assigned pairs rather than a (2a)^3 factorisation of a dense S (``PixelCovariance``; a
dense matrix is accepted too and tested as before).

ROS-free; O(k m) for k detections and m candidate landmarks plus O(a r^2) per joint test.
"""

from dataclasses import dataclass
from functools import lru_cache
from typing import Optional, Union

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf as _dpotrf, dpotrs as _dpotrs
from scipy.optimize import linear_sum_assignment
from scipy.special import chdtri

DEFAULT_GATE_PROBABILITY = 0.999
DEFAULT_JOINT_PROBABILITY = 0.999
AMBIGUITY_MARGIN = 9.2  # d2 units: the runner-up is at most 100 times less likely
# Ambiguous detections are weighed again, against the prediction given the kept pairs, once
# at least this many are kept (step 5 of ``associate``).
CONDITION_MIN_PAIRS = 3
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


@dataclass(frozen=True)
class PixelCovariance:
    """
    The joint covariance of m predicted pixels, ``factor @ factor.T + diag(diagonal)``.

    Interleaved u0 v0 u1 v1 ...: ``factor`` (2m, r), ``diagonal`` (2m,) >= 0. The
    prediction's spread has rank r = 6 + p (pose and free internals) whatever m, so it
    is kept as its factor J L; ``diagonal`` holds what is independent per landmark.
    """

    factor: np.ndarray
    diagonal: np.ndarray

    def __len__(self) -> int:
        """Return 2m, the side of the dense matrix."""
        return len(self.diagonal)

    def dense(self) -> np.ndarray:
        """Return the (2m, 2m) matrix."""
        return self.factor @ self.factor.T + np.diag(self.diagonal)

    def blocks(self) -> tuple:
        """Return (var_u, var_v, cov_uv), each (m,): the 2x2 diagonal blocks."""
        u, v = self.factor[0::2], self.factor[1::2]
        return (np.einsum('ij,ij->i', u, u) + self.diagonal[0::2],
                np.einsum('ij,ij->i', v, v) + self.diagonal[1::2],
                np.einsum('ij,ij->i', u, v))

    def with_common_shift(self, variance: float, apart: float) -> 'PixelCovariance':
        """Add ``variance`` px^2 of a shift common to all pixels and ``apart`` of it each."""
        shift = np.zeros((len(self.diagonal), 2))
        shift[0::2, 0] = shift[1::2, 1] = np.sqrt(variance)
        return PixelCovariance(np.hstack((self.factor, shift)),
                               self.diagonal + apart * variance)

    def subset(self, landmarks: np.ndarray) -> 'PixelCovariance':
        """Return the covariance of the landmarks (rows of the prediction) ``landmarks``."""
        width = self.factor.shape[1]
        return PixelCovariance(self.factor.reshape(-1, 2, width)[landmarks].reshape(-1, width),
                               self.diagonal.reshape(-1, 2)[landmarks].reshape(-1))

    def scaled(self, scale: float, variance: float) -> 'PixelCovariance':
        """Return scale^2 times this covariance plus ``variance`` px^2 per coordinate."""
        return PixelCovariance(scale * self.factor, scale * scale * self.diagonal + variance)


class Predictor:
    """
    Predicted pixels of fixed landmarks with their factored joint covariance.

    Keeps the projector of the landmarks (its buffers) between frames while the camera
    model stays the same object.
    """

    def __init__(self, points: np.ndarray) -> None:
        """Keep the (m, 3) world points."""
        self.points = np.asarray(points, dtype=float).reshape(-1, 3)
        self._points_t = np.ascontiguousarray(self.points.T)
        self._model = None
        self._projector = None

    def __call__(self, rotation: np.ndarray, camera_position: np.ndarray, model,
                 params: np.ndarray, covariance: np.ndarray, visible=None) -> tuple:
        """
        Return (pixels (m, 2), PixelCovariance over ``rows``, depths (m,), rows (k,)).

        ``rows``: the landmarks ``visible(pixels, depths)`` keeps (a boolean mask; all
        when None). ``covariance`` is over the Jacobian's columns (c, phi, free internals)
        as ``TrackPrediction.measured_covariance``; a smaller square covariance (e.g. 6x6
        pose only) leaves the remaining columns certain.
        """
        m = len(self.points)
        if m == 0:
            return (np.zeros((0, 2)), PixelCovariance(np.zeros((0, 0)), np.zeros(0)),
                    np.zeros(0), np.zeros(0, np.int64))
        if self._model is not model:
            self._model, self._projector = model, model.projector(self._points_t)
        rotation = np.asarray(rotation, dtype=float)
        translation = -rotation @ np.asarray(camera_position, dtype=float)
        stacked, depth, jac_t = self._projector(rotation, translation, params)
        pixels = stacked.reshape(2, m).T
        rows = np.arange(m) if visible is None else np.flatnonzero(visible(pixels, depth))
        covariance = np.asarray(covariance, dtype=float)
        cols = min(jac_t.shape[0], covariance.shape[0])
        # Interleaved rows u0 v0 u1 v1 ... of the visible landmarks in the camera-frame
        # (tau, omega) columns; J_world = J_cam G with G = diag(-R, -R, I) (as
        # cameras.camera_to_world_jacobian), so the factor is J_cam (G L).
        interleaved = (jac_t[:cols].reshape(cols, 2, m)[:, :, rows]
                       .transpose(2, 1, 0).reshape(2 * len(rows), cols))
        root = _square_root(covariance[:cols, :cols])
        root[0:3] = -rotation @ root[0:3]
        root[3:6] = -rotation @ root[3:6]
        return (pixels, PixelCovariance(interleaved @ root, np.zeros(2 * len(rows))), depth,
                rows)


def predict_pixels(points: np.ndarray, rotation: np.ndarray, camera_position: np.ndarray,
                   model, params: np.ndarray, covariance: np.ndarray,
                   visible=None) -> tuple:
    """Return ``Predictor(points)(...)``: pixels, PixelCovariance, depths, rows."""
    return Predictor(points)(rotation, camera_position, model, params, covariance, visible)


def _square_root(covariance: np.ndarray) -> np.ndarray:
    """Return L with L L^T = covariance (Cholesky; eigenvalues clipped at 0 if singular)."""
    factor, info = _dpotrf(covariance, lower=1, clean=1, overwrite_a=0)
    if info == 0:
        return factor if factor is not covariance else factor.copy()
    values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def associate(predicted: np.ndarray, joint_covariance: Union[np.ndarray, PixelCovariance],
              pixels: np.ndarray,
              variances: np.ndarray, *, gate_probability: float = DEFAULT_GATE_PROBABILITY,
              joint_probability: float = DEFAULT_JOINT_PROBABILITY,
              margin: float = AMBIGUITY_MARGIN, known: Optional[tuple] = None
              ) -> PredictedAssociation:
    """
    Associate detections ``pixels`` (k, 2) with ``predicted`` landmark pixels (m, 2).

    ``known`` (rows (q,) of ``predicted``, pixels (q, 2), variances (q,)): landmarks whose
    detections are known (identified ones of the same frame). The pairs that pass the
    individual gate and, together, the joint test condition the prediction
    (``_conditioned``), and the detections are associated with the other landmarks
    against that conditional prediction: the shared pose error that widens every gate
    is then mostly known.

    ``joint_covariance`` is the prediction's spread (interleaved u, v per landmark, see
    ``Predictor``): a PixelCovariance, or a dense (2m, 2m) matrix; ``variances`` (k,) the
    detector noise sigma^2 per detection. Raise ValueError on inconsistent shapes or
    probabilities outside (0, 1).
    """
    predicted = np.asarray(predicted, dtype=float).reshape(-1, 2)
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    m, k = len(predicted), len(pixels)
    variances = np.broadcast_to(np.asarray(variances, dtype=float), (k,))
    if isinstance(joint_covariance, PixelCovariance):
        shape = (len(joint_covariance),) * 2
        if joint_covariance.factor.ndim != 2 or len(joint_covariance.factor) != shape[0]:
            shape = joint_covariance.factor.shape
    else:
        joint_covariance = np.asarray(joint_covariance, dtype=float)
        shape = joint_covariance.shape
    if shape != (2 * m, 2 * m):
        raise ValueError(f'joint_covariance must be ({2 * m}, {2 * m}); got {shape}')
    for name, p in (('gate_probability', gate_probability),
                    ('joint_probability', joint_probability)):
        if not 0.0 < p < 1.0:
            raise ValueError(f'{name} must be in (0, 1); got {p}')
    if m == 0 or k == 0:
        return PredictedAssociation(np.full(k, -1, dtype=np.int64), np.zeros(k, bool))
    gate, joint_gate = _quantile(gate_probability, 2), joint_probability
    if known is not None and len(known[0]):
        rows = np.asarray(known[0], dtype=np.int64).reshape(-1)
        seen = np.asarray(known[1], dtype=float).reshape(-1, 2)
        noise = np.broadcast_to(np.asarray(known[2], dtype=float), (len(rows),))
        if len(seen) != len(rows) or rows.min() < 0 or rows.max() >= m:
            raise ValueError('known must be (rows of predicted, (q, 2) pixels, (q,) variances)')
        d2 = _distances(predicted[rows], _blocks(_subset(joint_covariance, rows)), seen,
                        noise)
        own = np.flatnonzero(np.diagonal(d2) < gate)
        own, cols, _, _ = _joint_test(predicted, joint_covariance, seen, noise, own,
                                      rows[own], joint_gate)
        others = np.setdiff1d(np.arange(m), rows)
        if len(own):
            predicted, joint_covariance = _conditioned(predicted, joint_covariance, seen,
                                                       noise, own, cols)
        answer = _associate_free(predicted[others], _subset(joint_covariance, others),
                                 pixels, variances, gate, joint_gate, margin)
        picked = answer.landmark >= 0
        answer.landmark[picked] = others[answer.landmark[picked]]
        return answer
    return _associate_free(predicted, joint_covariance, pixels, variances, gate, joint_gate,
                           margin)


def _associate_free(predicted, joint_covariance, pixels, variances, gate: float,
                    joint_gate: float, margin: float) -> PredictedAssociation:
    """Return steps 1-5 of ``associate`` (inputs checked)."""
    m, k = len(predicted), len(pixels)
    if m == 0 or k == 0:
        return PredictedAssociation(np.full(k, -1, dtype=np.int64), np.zeros(k, bool))
    first = _associate_once(predicted, joint_covariance, pixels, variances, gate,
                            joint_gate, margin)
    if not first.ambiguous.any() or first.count < CONDITION_MIN_PAIRS:
        return first
    # Step 5: the ambiguous detections again, against the prediction conditioned on the
    # pairs kept (a linear Gaussian update of the shared state): the shared pose error
    # that widened every gate is mostly known once those pairs are, so neighbouring
    # landmarks (a tag's corners 20-60 px apart) separate.
    kept = np.flatnonzero(first.landmark >= 0)
    cols = first.landmark[kept]
    moved, spread = _conditioned(predicted, joint_covariance, pixels, variances, kept, cols)
    free_det = np.flatnonzero(first.landmark < 0)
    free_lm = np.setdiff1d(np.arange(m), cols)
    second = _associate_once(moved[free_lm], _subset(spread, free_lm), pixels[free_det],
                             variances[free_det], gate, joint_gate, margin)
    landmark = first.landmark.copy()
    added = second.landmark >= 0
    landmark[free_det[added]] = free_lm[second.landmark[added]]
    rows = np.flatnonzero(landmark >= 0)
    cols = landmark[rows]
    rows, cols, nis, dropped = _joint_test(predicted, joint_covariance, pixels, variances,
                                           rows, cols, joint_gate)
    landmark = np.full(k, -1, dtype=np.int64)
    landmark[rows] = cols
    ambiguous = np.zeros(k, bool)
    ambiguous[free_det[second.ambiguous]] = True
    ambiguous &= landmark < 0
    return PredictedAssociation(landmark, ambiguous, nis,
                                first.dropped_joint + second.dropped_joint + dropped)


def _associate_once(predicted, joint_covariance, pixels, variances, gate: float,
                    joint_probability: float, margin: float) -> PredictedAssociation:
    """Return steps 1-4 of ``associate`` (inputs checked, m and k > 0)."""
    k = len(pixels)
    none = np.full(k, -1, dtype=np.int64)
    d2 = _distances(predicted, _blocks(joint_covariance), pixels, variances)
    feasible = d2 < gate
    cost = np.where(feasible, d2, _INFEASIBLE)
    rows, cols = linear_sum_assignment(cost)
    good = cost[rows, cols] < _INFEASIBLE
    rows, cols = rows[good], cols[good]
    ambiguous = np.zeros(k, bool)
    # Each assigned detection with one landmark in its gate and each landmark with one
    # detection: no runner-up at all (the usual case), nothing to weigh. That is the case
    # exactly when every feasible pair is assigned: a detection (or landmark) with two
    # feasible pairs has one left out, and a feasible pair left out has its detection or
    # its landmark assigned elsewhere (were both free, or held by infeasible pairs, the
    # optimal assignment would have taken it: infeasible pairs cost more than any set).
    if len(rows) and np.count_nonzero(feasible) > len(rows):
        # Infeasible pairs cost _INFEASIBLE: never a runner-up within the margin.
        best = cost[rows, cols]
        others_col = cost[rows]
        others_col[np.arange(len(rows)), cols] = _INFEASIBLE
        others_row = cost[:, cols]
        others_row[rows, np.arange(len(rows))] = _INFEASIBLE
        row_best = others_row.min(axis=0)
        clear = (others_col.min(axis=1) - best > margin) & (row_best - best > margin)
        if not clear.all():
            ambiguous[rows[~clear]] = True
            # The runner-up detection of a landmark is ambiguous too (it may be the true
            # one).
            runner = others_row.argmin(axis=0)
            ambiguous[runner[~clear & (row_best < _INFEASIBLE)]] = True
            rows, cols = rows[clear], cols[clear]
    rows, cols, nis, dropped = _joint_test(predicted, joint_covariance, pixels, variances,
                                           rows, cols, joint_probability)
    landmark = none
    landmark[rows] = cols
    ambiguous &= landmark < 0
    return PredictedAssociation(landmark, ambiguous, float(nis), dropped)


def _subset(covariance: Union[np.ndarray, PixelCovariance], rows: np.ndarray):
    """Return the joint covariance of the landmarks ``rows`` (dense or factored)."""
    if isinstance(covariance, PixelCovariance):
        return covariance.subset(rows)
    index = np.stack((2 * rows, 2 * rows + 1), axis=1).reshape(-1)
    return covariance[np.ix_(index, index)]


def _joint_test(predicted, joint_covariance, pixels, variances, rows, cols,
                joint_probability: float) -> tuple:
    """Return (rows, cols, statistic, dropped) once the pairs pass step 4's joint test."""
    nis, dropped = 0.0, 0
    joint = _joint_nis if isinstance(joint_covariance, np.ndarray) else _joint_nis_factored
    while len(rows):
        nis, drops = joint(predicted, joint_covariance, pixels, variances, rows, cols,
                           _quantile(joint_probability, 2 * len(rows)))
        if drops is None:
            break
        worst = int(np.argmax(drops))
        rows, cols = np.delete(rows, worst), np.delete(cols, worst)
        dropped += 1
        nis = 0.0
    return rows, cols, float(nis), dropped


def _conditioned(predicted: np.ndarray, joint, pixels: np.ndarray,
                 variances: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple:
    """
    Return the predictions and their spread given the pairs (rows, cols): (m, 2), and S's kind.

    Dense S: the Gaussian conditional, h + S_.A (S_AA + N)^-1 (y - h_A) and
    S - S_.A (S_AA + N)^-1 S_A. (N the detector variances). Factored:

    With S = F F^T + D read as h + F w + e (w ~ N(0, I), e ~ N(0, D) per landmark), the
    pairs observe y = h_A + F_A w + e_A + n: w's posterior has covariance
    P = (I + F_A^T R^-1 F_A)^-1 and mean P F_A^T R^-1 (y - h_A), R = D_A + sigma^2; the
    other landmarks' predictions move by F mean and spread F P F^T + D.
    """
    innovation = (pixels[rows] - predicted[cols]).reshape(-1)
    if not isinstance(joint, PixelCovariance):
        index = np.stack((2 * cols, 2 * cols + 1), axis=1).reshape(-1)
        across = joint[:, index]
        gain = np.linalg.solve(joint[np.ix_(index, index)] + np.diag(np.repeat(
            variances[rows], 2)), across.T).T
        return (predicted + (gain @ innovation).reshape(-1, 2),
                joint - gain @ across.T)
    width = joint.factor.shape[1]
    f_a = joint.factor.reshape(-1, 2, width)[cols].reshape(-1, width)
    noise = (joint.diagonal.reshape(-1, 2)[cols] + variances[rows, None]).reshape(-1)
    weighted = f_a / np.maximum(noise, 1e-12)[:, None]
    information = f_a.T @ weighted
    information.flat[::width + 1] += 1.0
    root = np.linalg.cholesky(information)  # P = root^-T root^-1
    mean = np.linalg.solve(information, weighted.T @ innovation)
    moved = predicted + (joint.factor @ mean).reshape(-1, 2)
    factor = solve_triangular(root, joint.factor.T, lower=True, check_finite=False).T
    return moved, PixelCovariance(factor, joint.diagonal)


@lru_cache(maxsize=1024)
def _quantile(probability: float, dof: int) -> float:
    """Return the chi^2(dof) quantile of ``probability`` (chdtri: chi2.isf costs ~0.1 ms)."""
    return float(chdtri(dof, 1.0 - probability))


def _blocks(covariance: Union[np.ndarray, PixelCovariance]) -> tuple:
    """Return (var_u, var_v, cov_uv) (m,) of a dense or factored joint covariance."""
    if isinstance(covariance, PixelCovariance):
        return covariance.blocks()
    return (covariance[0::2, 0::2].diagonal(), covariance[1::2, 1::2].diagonal(),
            covariance[0::2, 1::2].diagonal())


def _distances(predicted: np.ndarray, blocks: tuple, pixels: np.ndarray,
               variances: np.ndarray) -> np.ndarray:
    """Return d2 (k, m): each detection's Mahalanobis distance to each prediction."""
    var_u, var_v, cov_uv = blocks
    du = pixels[:, 0:1] - predicted[None, :, 0]
    dv = pixels[:, 1:2] - predicted[None, :, 1]
    if len(variances) and variances.min() == variances.max():
        # One detector noise for all (the usual case): the inverses are per landmark.
        a, b = var_u + variances[0], var_v + variances[0]
    else:
        a, b = var_u[None, :] + variances[:, None], var_v[None, :] + variances[:, None]
    det = a * b - cov_uv * cov_uv
    with np.errstate(divide='ignore', invalid='ignore'):
        d2 = (b / det) * du * du - (2.0 * cov_uv / det) * du * dv + (a / det) * dv * dv
    bad = ~np.isfinite(d2)
    if not (det > 0.0).all():  # a singular block: no detection can image it
        bad |= np.broadcast_to(det <= 0.0, d2.shape)
    if bad.any():
        d2[bad] = np.inf
    return d2


def _joint_nis(predicted, joint, pixels, variances, rows, cols, limit: float) -> tuple:
    """
    Return (r^T S^-1 r of the pairs (rows, cols), each pair's drop or None), dense S.

    The drops are given only when the statistic exceeds ``limit``: what it loses were the
    pair left out, y_i^T [(S^-1)_ii]^-1 y_i with y = S^-1 r.
    """
    r = (pixels[rows] - predicted[cols]).reshape(-1)
    index = np.empty(2 * len(cols), dtype=np.int64)
    index[0::2], index[1::2] = 2 * cols, 2 * cols + 1
    s = joint[np.ix_(index, index)] + np.diag(np.repeat(variances[rows], 2))
    try:
        factor = np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        return float('inf'), np.zeros(len(rows))
    z = solve_triangular(factor, r, lower=True, check_finite=False)
    nis = float(z @ z)
    if nis <= limit:
        return nis, None
    inverse = solve_triangular(factor, np.eye(len(r)), lower=True, check_finite=False)
    information = inverse.T @ inverse
    y = information @ r
    return nis, _drops(y, information[0::2, 0::2].diagonal(),
                       information[1::2, 1::2].diagonal(), information[0::2, 1::2].diagonal())


def _joint_nis_factored(predicted, joint: PixelCovariance, pixels, variances, rows, cols,
                        limit: float) -> tuple:
    """
    Return what ``_joint_nis`` does, for S = G G^T + D by the Woodbury identity.

    S^-1 = D^-1 - H M^-1 H^T with H = D^-1 G and M = I + G^T H (r x r): the statistic
    r^T D^-1 r - w^T M^-1 w (w = H^T r) and the 2x2 diagonal blocks of S^-1 cost O(a r^2).
    A diagonal D that is not > 0 (detector variances of 0) falls back to the dense test.
    """
    a, width = len(cols), joint.factor.shape[1]
    g = joint.factor.reshape(-1, 2, width)[cols].reshape(2 * a, width)
    d = (joint.diagonal.reshape(-1, 2)[cols] + variances[rows, None]).reshape(-1)
    if not d.min() > 0.0:
        return _joint_nis(predicted, joint.dense(), pixels, variances, rows, cols, limit)
    r = (pixels[rows] - predicted[cols]).reshape(-1)
    h = g / d[:, None]
    inner = h.T @ g
    inner.flat[::len(inner) + 1] += 1.0
    factor, info = _dpotrf(inner, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        return float('inf'), np.zeros(len(rows))
    w = h.T @ r
    solved, _ = _dpotrs(factor, w, lower=1)
    nis = float(r @ (r / d) - w @ solved)
    if nis <= limit:
        return nis, None
    y = r / d - h @ solved
    q = _dpotrs(factor, h.T, lower=1)[0].T  # H M^-1, (2a, r)
    hu, hv, qu, qv = h[0::2], h[1::2], q[0::2], q[1::2]
    return nis, _drops(y, 1.0 / d[0::2] - np.einsum('ij,ij->i', qu, hu),
                       1.0 / d[1::2] - np.einsum('ij,ij->i', qv, hv),
                       -np.einsum('ij,ij->i', qu, hv))


def _drops(y: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Return y_i^T [(S^-1)_ii]^-1 y_i per pair, (S^-1)_ii = [[a, c], [c, b]]."""
    yu, yv = y[0::2], y[1::2]
    return (b * yu * yu - 2.0 * c * yu * yv + a * yv * yv) / (a * b - c * c)
