"""
Robust cold start: LO-MSAC over minimal / linear samples, then LM local optimisation.

Hypothesis generators (measured choices, see bench/pose_core.py):

* 'free' and 'square', n >= 6: 6-point linear (DLT) samples, batched over a round of
  samples (Hartley-normalised with the whole set's normalisation; see _DltGenerator).
  The closed-form 5-point solver takes ~0.3 ms per sample in Python, the batched 6-point
  solve ~10 us per sample, so it wins despite needing ~1.5x more samples at 30 %
  outliers.
* 'free', n = 5: every root of the closed-form 5-point solver (the set is its own sample).
* 'calibrated': P3P (cv2.SOLVEPNP_P3P, 4 points: 3 plus one to pick the root).
* 'focal': P3P on 4 points for each focal length of a geometric sweep (7 values,
  sqrt(2) apart, centred on the image diagonal, covering 0.35x-2.8x of it, i.e. 100-16
  degree diagonal field of view); the LM local optimisation then frees f.

Scoring is MSAC (sum of min(e^2, T^2), e the pixel error, T the threshold; points behind
the camera score T^2), vectorised over all hypotheses of a round. A hypothesis that beats
the best is locally optimised: LM with a Huber loss on its inliers, re-scored, repeated
until the inlier set settles (3 passes at most). Sampling stops adaptively when the
probability of having missed an all-inlier sample
falls below 1 - confidence (with the best locally optimised inlier ratio).
"""

from dataclasses import dataclass
import itertools
import math
from typing import List, Optional, Tuple

import cv2
import numpy as np

from .cameras import CameraModel
from .candidate import Candidate, Intrinsics
from .errors import ConvergenceError, TooFewLandmarksError
from .refine import refine, RefineResult
from .rotations import exp_so3
from .solvers.projective import decompose_rows, normalise
from .validation import intrinsics_plausible

ROUND_SIZE = 12
FOCAL_SWEEP = tuple(2.0 ** (k / 2.0) for k in range(-3, 4))


@dataclass(frozen=True)
class RansacResult:
    """Best locally optimised hypothesis, its inliers and runner-up hypotheses."""

    candidate: Candidate
    inliers: np.ndarray
    score: float
    samples: int
    refined: Optional[RefineResult]
    alternatives: Tuple[Candidate, ...] = ()
    alternative_scores: Tuple[float, ...] = ()


def projection_matrix(candidate: Candidate) -> np.ndarray:
    """Return P = A [R | t] (3x4) of a candidate."""
    return candidate.intrinsics.matrix @ np.column_stack((candidate.rotation,
                                                          candidate.translation))


def msac_scores(matrices: np.ndarray, points_h: np.ndarray, pixels_t: np.ndarray,
                threshold: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (MSAC costs (S,), squared errors (S, n)) for stacked P (S, 3, 4).

    ``points_h`` is (4, n) homogeneous world points, ``pixels_t`` (2, n). P must be signed
    so that depth = P[2] . X > 0 in front of the camera.
    """
    proj = matrices @ points_h
    depth = proj[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        err = proj[:, :2] / depth[:, None] - pixels_t
        sq = err[:, 0] ** 2 + err[:, 1] ** 2
    t2 = threshold * threshold
    sq = np.where((depth > 0.0) & np.isfinite(sq), sq, np.inf)
    return np.minimum(sq, t2).sum(axis=1), sq


def _required_samples(inlier_ratio: float, sample_size: int, confidence: float) -> float:
    good = inlier_ratio ** sample_size
    if good <= 0.0:
        return math.inf
    if good >= 1.0:
        return 1.0
    return math.log(1.0 - confidence) / math.log(1.0 - good)


class _DltGenerator:
    """Batched 6-point DLT hypotheses in Hartley-normalised coordinates."""

    sample_size = 6

    def __init__(self, points_world: np.ndarray, pixels: np.ndarray) -> None:
        self.norm = normalise(points_world, pixels)
        n = len(points_world)
        homog = np.empty((n, 4))
        homog[:, :3] = self.norm.points_world
        homog[:, 3] = 1.0
        self.homog = homog
        self.norm_pixels = np.asarray(self.norm.pixels, dtype=float)
        s, sw = self.norm.pixel_scale, self.norm.world_scale
        cu, cv = self.norm.pixel_centre
        self.denormalise_image = np.array([[1.0 / s, 0.0, cu], [0.0, 1.0 / s, cv],
                                           [0.0, 0.0, 1.0]])
        world = np.eye(4) * sw
        world[3, 3] = 1.0
        world[:3, 3] = -sw * np.asarray(self.norm.world_centre, dtype=float)
        self.normalise_world = world

    def __call__(self, samples: np.ndarray):
        """
        Return (pixel-space P (S, 3, 4), normalised P (S, 3, 4)) for (S, 6) samples.

        Four sample points B fix p1 = X_B^-1 diag(u_B) X_B p3 and p2 likewise (rows p_k of
        P, X_B the 4x4 homogeneous points), so the other two give a 4x4 system M p3 = 0,
        solved by one batched 4x4 SVD: 30x cheaper than the 12x12 SVD of the plain DLT.
        """
        homog = self.homog[samples]
        basis, rest = homog[:, :4], homog[:, 4:]
        uv = self.norm_pixels[samples]
        det = np.linalg.det(basis)
        keep = np.abs(det) > 1e-6
        basis, rest, uv, homog = basis[keep], rest[keep], uv[keep], homog[keep]
        inverse = np.linalg.inv(basis)
        w = rest @ inverse
        system = np.empty((len(basis), 4, 4))
        system[:, 0:2] = (w * uv[:, None, :4, 0]) @ basis - uv[:, 4:, 0, None] * rest
        system[:, 2:4] = (w * uv[:, None, :4, 1]) @ basis - uv[:, 4:, 1, None] * rest
        _, _, vh = np.linalg.svd(system)
        p3 = vh[:, -1]
        depth = (basis @ p3[:, :, None])[:, :, 0]
        p_norm = np.empty((len(basis), 3, 4))
        p_norm[:, 0] = (inverse @ (uv[:, :4, 0] * depth)[:, :, None])[:, :, 0]
        p_norm[:, 1] = (inverse @ (uv[:, :4, 1] * depth)[:, :, None])[:, :, 0]
        p_norm[:, 2] = p3
        sign = np.sign(np.linalg.det(p_norm[:, :, :3]))
        p_norm *= sign[:, None, None]
        return self.denormalise_image @ p_norm @ self.normalise_world, p_norm

    def candidate(self, p_norm: np.ndarray) -> Optional[Candidate]:
        """Decompose one normalised P into a zero-skew Candidate (or None)."""
        return decompose_rows(p_norm.tolist(), self.norm)


class _P3PGenerator:
    """P3P on 4-point samples, for given internals or a sweep of focal lengths."""

    sample_size = 4

    def __init__(self, points_world: np.ndarray, pixels: np.ndarray,
                 intrinsics_list: List[Intrinsics]) -> None:
        self.points = np.ascontiguousarray(points_world, dtype=np.float64)
        self.pixels = np.ascontiguousarray(pixels, dtype=np.float64)
        self.intrinsics_list = intrinsics_list

    def __call__(self, samples: np.ndarray):
        """Return (pixel-space P (S', 3, 4), list of Candidates)."""
        matrices, candidates = [], []
        for sample in samples:
            obj, img = self.points[sample], self.pixels[sample]
            for k in self.intrinsics_list:
                try:
                    ok, rvec, tvec = cv2.solvePnP(obj, img, k.matrix, None,
                                                  flags=cv2.SOLVEPNP_P3P)
                except cv2.error:
                    continue
                if not ok or not np.all(np.isfinite(rvec)):
                    continue
                rotation = exp_so3(rvec.ravel())
                candidate = Candidate(rotation, tvec.ravel().astype(float), k)
                candidates.append(candidate)
                matrices.append(projection_matrix(candidate))
        if not matrices:
            return np.zeros((0, 3, 4)), []
        return np.array(matrices), candidates


def _draw(rng: np.random.Generator, n: int, size: int, count: int) -> np.ndarray:
    keys = rng.random((count, n))
    return np.argpartition(keys, size - 1, axis=1)[:, :size]


def _distinct(a: Candidate, b: Candidate, scale: float) -> bool:
    return float(np.linalg.norm(a.camera_position - b.camera_position)) > 0.05 * scale


def ransac(points_world: np.ndarray, pixels: np.ndarray, model: CameraModel, *,
           threshold_px: float = 6.0, confidence: float = 0.99, max_samples: int = 1000,
           rng: Optional[np.random.Generator] = None, image_size=None,
           sigmas: Optional[np.ndarray] = None, min_inliers: Optional[int] = None,
           local_iterations: int = 15) -> RansacResult:
    """
    Return the best locally optimised hypothesis with its inlier mask (LO-MSAC).

    Raises ConvergenceError when no hypothesis reaches ``min_inliers`` (default: the
    model's minimum landmark count) or every hypothesis has implausible internals.
    """
    rng = np.random.default_rng(rng)
    points = np.asarray(points_world, dtype=float)
    pix = np.asarray(pixels, dtype=float)
    n = len(points)
    min_inliers = model.min_landmarks if min_inliers is None else min_inliers
    points_h = np.vstack((points.T, np.ones(n)))
    pixels_t = np.ascontiguousarray(pix.T)
    scale = float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1))))

    if model.name in ('free', 'square'):
        generator = _DltGenerator(points, pix)
    elif model.name == 'calibrated':
        generator = _P3PGenerator(points, pix, [model.fixed])
    else:
        if image_size is not None:
            f0 = math.hypot(float(image_size[0]), float(image_size[1]))
        else:
            f0 = 2.0 * math.hypot(*(pix.max(axis=0) - pix.min(axis=0))) + 1.0
        u0, v0 = model.fixed.u0, model.fixed.v0
        generator = _P3PGenerator(points, pix,
                                  [Intrinsics(f0 * r, f0 * r, u0, v0) for r in FOCAL_SWEEP])
    size = generator.sample_size
    if n < size:
        raise TooFewLandmarksError(
            f'{n} landmarks: RANSAC with {size}-point samples for the {model.name} model '
            f'needs at least {size}; add landmarks')

    best_cost = math.inf
    best: Optional[Tuple[Candidate, np.ndarray, Optional[RefineResult]]] = None
    explored: List[Tuple[float, Candidate]] = []
    samples_drawn = 0
    required = math.inf
    t2 = threshold_px * threshold_px
    # With few landmarks there are fewer distinct samples than the budget (28 of 6 from
    # 8): try each once, in random order, instead of drawing the same ones again.
    every_sample = None
    if math.comb(n, size) <= max_samples:
        every_sample = rng.permutation(np.array(list(itertools.combinations(range(n), size))))
        max_samples = len(every_sample)
    while samples_drawn < min(required, max_samples):
        count = min(ROUND_SIZE, max_samples - samples_drawn)
        if every_sample is None:
            samples = _draw(rng, n, size, count)
        else:
            samples = every_sample[samples_drawn:samples_drawn + count]
        samples_drawn += count
        if isinstance(generator, _DltGenerator):
            matrices, normalised = generator(samples)
        else:
            matrices, hypotheses = generator(samples)
        if not len(matrices):
            continue
        costs, _ = msac_scores(matrices, points_h, pixels_t, threshold_px)
        order = np.argsort(costs)
        for index in order[:2]:
            if costs[index] >= best_cost:
                break
            if isinstance(generator, _DltGenerator):
                candidate = generator.candidate(normalised[index])
                if candidate is None:
                    continue
                candidate = Candidate(candidate.rotation, candidate.translation,
                                      model.coerce(candidate.intrinsics))
            else:
                candidate = hypotheses[index]
            result = _local_optimisation(points, pix, candidate, model, points_h, pixels_t,
                                         threshold_px, sigmas, local_iterations, min_inliers)
            if result is None:
                continue
            lo_cost, lo_candidate, lo_inliers, lo_refined = result
            if not intrinsics_plausible(lo_candidate.intrinsics, image_size, pix):
                continue
            explored.append((lo_cost, lo_candidate))
            if lo_cost < best_cost:
                best_cost = lo_cost
                best = (lo_candidate, lo_inliers, lo_refined)
                required = _required_samples(lo_inliers.sum() / n, size, confidence)
    if best is None:
        raise ConvergenceError(
            f'no hypothesis from {samples_drawn} samples explains {min_inliers} landmarks '
            f'within {threshold_px:g} px: check the landmark identities, raise '
            'inlier_threshold_px, or add landmarks')
    alternatives, alt_scores = [], []
    for cost, candidate in sorted(explored, key=lambda item: item[0]):
        if cost > 2.0 * best_cost + t2:
            break
        if _distinct(candidate, best[0], scale) and all(
                _distinct(candidate, other, scale) for other in alternatives):
            alternatives.append(candidate)
            alt_scores.append(cost)
    return RansacResult(best[0], best[1], best_cost, samples_drawn, best[2],
                        tuple(alternatives), tuple(alt_scores))


def _local_optimisation(points, pixels, candidate, model, points_h, pixels_t, threshold,
                        sigmas, iterations, min_inliers):
    """Refine on the inliers until they settle (3 passes at most); None if support is low."""
    _, sq = msac_scores(projection_matrix(candidate)[None], points_h, pixels_t, threshold)
    inliers = sq[0] < threshold * threshold
    refined = None
    for _ in range(3):
        if inliers.sum() < min_inliers:
            return None
        try:
            trial = refine(points, pixels, candidate, model, sigmas=sigmas,
                           robust_loss='huber', loss_scale_px=0.5 * threshold, mask=inliers,
                           max_iterations=iterations)
        except (np.linalg.LinAlgError, ValueError):
            return None
        if trial.status in ('behind_camera', 'diverged'):
            return None
        cost, sq = msac_scores(projection_matrix(trial.candidate)[None], points_h, pixels_t,
                               threshold)
        new_inliers = sq[0] < threshold * threshold
        candidate, refined = trial.candidate, trial
        if np.array_equal(new_inliers, inliers):
            break
        inliers = new_inliers
    if inliers.sum() < min_inliers:
        return None
    return float(cost[0]), candidate, inliers, refined
