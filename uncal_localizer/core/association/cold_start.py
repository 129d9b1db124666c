"""
Cold start from anonymous pixels: query the invariants index, verify, refuse ambiguity.

On-line stage of the paper's Sec. 5. For each detection and 4 of its ``image_neighbours``
nearest detections, the five-point invariants in every hull-consistent order are looked
up in the index (``index``); each hit is a hypothesis "these 5 detections image these 5
coplanar landmarks". Hypotheses are verified best-first (smallest feature distance):

1. the homography of the 5 pairs must reproduce them (2 spare equations);
2. with square pixels and the principal point at the image centre, the homography gives
   a rough pose (Zhang's orthogonality constraint for f; [r1 r2 t] from H);
3. guided matching: all map landmarks projected, mutual nearest detections within a
   coarse gate; too few matches reject the hypothesis (cheap: no least squares yet);
4. ``solve_pose`` with free internals from that start, the plausibility gates of issue 19
   (|fy/fx - 1| < 0.2, principal point inside the image, landmarks in front), a second
   guided matching at the inlier threshold and a final fit, which must explain at least
   ``min_inliers`` detections, MIN_OFF_PLANE of them off the plane of the others.

A hypothesis already explained by an accepted pose is skipped. When two accepted poses
associate the detections differently and explain about as many of them, the answer is
``ambiguous`` (no pose): a symmetric map is refused, never guessed.
"""

from dataclasses import dataclass
from itertools import combinations
import math
import time
from typing import List, Optional

import numpy as np
from scipy.spatial import cKDTree

from ..candidate import Candidate, Intrinsics
from ..errors import LocalizationError
from ..pose import PoseEstimate, solve_pose
from .five_point import features, invariants, ordered_groups
from .index import InvariantIndex

MAX_ASPECT_ERROR = 0.2  # |fy / fx - 1| (issue 19's gate)
COARSE_GATE_SHARE = 0.04  # of the image diagonal: the homography pose is rough
DEFAULT_RADIUS = 0.12  # feature distance (log-invariants) accepted as a match
AMBIGUITY_SLACK = 1
# Free internals need depth: with fewer matched landmarks off the plane holding most of
# them, a wrong association still fits (bench rooms: fx 1040 for a true 460 px, 3.4 m off).
MIN_OFF_PLANE = 3  # another pose explaining within this many detections is a rival


@dataclass(frozen=True)
class ColdStartStats:
    """What the search did: groups looked up, hypotheses, verifications, time."""

    groups: int
    hypotheses: int
    tried: int
    skipped_explained: int
    full_fits: int
    poses_accepted: int
    seconds: float


@dataclass(frozen=True)
class ColdStartResult:
    """
    The answer: ``status`` 'localized', 'ambiguous' or 'not_found'.

    ``pose`` is set only when localized. ``association`` (n,) int64 gives per detection
    the map id it images, or -1 (clutter, unmatched, or not localized). ``rivals`` holds
    the competing poses of an ambiguous answer (for diagnostics, never to publish).
    """

    status: str
    pose: Optional[PoseEstimate]
    association: np.ndarray
    stats: ColdStartStats
    rivals: tuple = ()

    @property
    def ambiguous(self) -> bool:
        """Return whether two distinct poses explained the pixels about equally well."""
        return self.status == 'ambiguous'


@dataclass
class _Accepted:
    pose: PoseEstimate
    association: np.ndarray  # (n,) map index or -1

    @property
    def support(self) -> int:
        return int(np.count_nonzero(self.association >= 0))


def _homography(src: np.ndarray, dst: np.ndarray) -> Optional[np.ndarray]:
    """Return the DLT homography dst ~ H src of >= 4 normalised point pairs."""
    def normaliser(p):
        c = p.mean(axis=0)
        s = math.sqrt(2.0) / max(np.sqrt(((p - c) ** 2).sum(axis=1)).mean(), 1e-12)
        return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    ts, td = normaliser(src), normaliser(dst)
    a = src @ ts[:2, :2].T + ts[:2, 2]
    b = dst @ td[:2, :2].T + td[:2, 2]
    n = len(a)
    rows = np.zeros((2 * n, 9))
    rows[0::2, 0:2], rows[0::2, 2] = a, 1.0
    rows[0::2, 6:8], rows[0::2, 8] = -b[:, :1] * a, -b[:, 0]
    rows[1::2, 3:5], rows[1::2, 5] = a, 1.0
    rows[1::2, 6:8], rows[1::2, 8] = -b[:, 1:] * a, -b[:, 1]
    _, _, vt = np.linalg.svd(rows)
    h = vt[-1].reshape(3, 3)
    h = np.linalg.solve(td, h @ ts)
    return h if np.isfinite(h).all() else None


def _apply(h: np.ndarray, pts: np.ndarray) -> tuple:
    q = pts @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3], q[:, 2]


def _pose_from_homography(h: np.ndarray, plane, centre: tuple, diagonal: float,
                          group_coords: np.ndarray) -> Optional[Candidate]:
    """Return a rough camera (square pixels, principal point ``centre``) from H."""
    shift = np.array([[1.0, 0.0, -centre[0]], [0.0, 1.0, -centre[1]], [0.0, 0.0, 1.0]])
    hc = shift @ h
    h1, h2 = hc[:, 0], hc[:, 1]
    a = np.array([h1[0] * h2[0] + h1[1] * h2[1],
                  h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    b = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    w = -float(a @ b) / max(float(a @ a), 1e-300)  # w = 1 / f^2 (Zhang's constraints)
    f = 1.0 / math.sqrt(w) if w > 0.0 else diagonal
    if not (0.05 * diagonal < f < 20.0 * diagonal):
        f = diagonal
    m = np.diag([1.0 / f, 1.0 / f, 1.0]) @ hc
    scale = 2.0 / (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1]))
    depth = (group_coords @ m[2, :2] + m[2, 2]) * scale
    if np.all(depth < 0.0):
        scale = -scale
    elif not np.all(depth > 0.0):
        return None
    r1, r2, t = m[:, 0] * scale, m[:, 1] * scale, m[:, 2] * scale
    u, _, vt = np.linalg.svd(np.column_stack((r1, r2, np.cross(r1, r2))))
    rp = u @ vt
    if np.linalg.det(rp) < 0.0:
        return None
    basis = plane.basis  # rows e1, e2, n: plane coords = basis (X - origin)
    rotation = rp @ basis
    translation = t - rotation @ plane.origin
    return Candidate(rotation, translation, Intrinsics(f, f, centre[0], centre[1]))


def _guided(candidate: Candidate, positions: np.ndarray, pixels: np.ndarray, gate: float,
            tree: cKDTree) -> np.ndarray:
    """Return (n,) map index per detection: mutual nearest within ``gate``, unique, or -1."""
    cam = positions @ candidate.rotation.T + candidate.translation
    front = cam[:, 2] > 1e-9
    association = np.full(len(pixels), -1, dtype=np.int64)
    if not front.any():
        return association
    k = candidate.intrinsics
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        proj = np.column_stack((k.fx * cam[front, 0] / cam[front, 2] + k.u0,
                                k.fy * cam[front, 1] / cam[front, 2] + k.v0))
    landmark = np.flatnonzero(front)
    finite = np.isfinite(proj).all(axis=1)
    proj, landmark = proj[finite], landmark[finite]
    if not len(proj):
        return association
    dist, det = tree.query(proj, k=min(2, len(pixels)), distance_upper_bound=gate)
    dist = dist.reshape(len(proj), -1)
    det = det.reshape(len(proj), -1)
    hit = np.isfinite(dist[:, 0])
    clear = hit if dist.shape[1] == 1 else hit & ~np.isfinite(dist[:, 1])
    for i in np.flatnonzero(clear):
        d = int(det[i, 0])
        if association[d] == -1:
            association[d] = landmark[i]
        else:
            association[d] = -2  # two landmarks claim it: leave it out
    association[association == -2] = -1
    return association


def _plausible(pose: PoseEstimate, image_size: tuple, positions: np.ndarray) -> bool:
    k = pose.intrinsics
    if not (k.fx > 0.0 and k.fy > 0.0) or abs(k.fy / k.fx - 1.0) >= MAX_ASPECT_ERROR:
        return False
    if not (0.0 <= k.u0 <= image_size[0] and 0.0 <= k.v0 <= image_size[1]):
        return False
    depth = positions @ pose.rotation[2] + pose.translation[2]
    return bool(np.all(depth > 0.0))


def _fit(positions, pixels, association, start, image_size, threshold, rng):
    used = np.flatnonzero(association >= 0)
    try:
        pose = solve_pose(positions[association[used]], pixels[used], prior=start,
                          model='free', image_size=image_size, inlier_threshold_px=threshold,
                          rng=rng)
    except LocalizationError:
        return None, None
    if pose.status != 'converged' or not _plausible(pose, image_size,
                                                    positions[association[used]]):
        return None, None
    kept = association.copy()
    kept[used[~pose.inliers]] = -1
    return pose, kept


def _distinct(a: np.ndarray, b: np.ndarray) -> bool:
    """Say whether two associations differ on at least 3 commonly matched detections."""
    both = (a >= 0) & (b >= 0)
    differ = np.count_nonzero(both & (a != b))
    only = np.count_nonzero((a >= 0) != (b >= 0))
    return differ >= 3 or (differ + only >= 3 and differ > 0)


def _query_hypotheses(index: InvariantIndex, pixels: np.ndarray, image_neighbours: int,
                      radius: float) -> tuple:
    """Return the image groups' count and hypotheses (rows (h, 5), groups (h,)), best first."""
    n = len(pixels)
    k = min(image_neighbours, n - 1)
    _, near = cKDTree(pixels).query(pixels, k=k + 1)
    groups = set()
    for row in near:
        for rest in combinations(sorted(row[1:].tolist()), 4):
            groups.add(tuple(sorted((int(row[0]),) + rest)))
    groups = sorted(groups)
    sizes, rows, _ = ordered_groups(pixels, groups, all_orders=True)
    if not len(rows):
        return 0, np.zeros((0, 5), np.int64), np.zeros(0, np.int64)
    feats = features(invariants(pixels[rows]))
    good = np.isfinite(feats).all(axis=1)
    found_rows, found_groups = [], []
    for hull in np.unique(sizes[good]):
        pick = np.flatnonzero(good & (sizes == hull))
        for r, hits in zip(pick, index.query(int(hull), feats[pick], radius)):
            if len(hits):
                found_rows.append(np.full(len(hits), r))
                found_groups.append(hits)
    if not found_rows:
        return len(groups), np.zeros((0, 5), np.int64), np.zeros(0, np.int64)
    hyp_rows = rows[np.concatenate(found_rows)]
    hyp_groups = np.concatenate(found_groups)
    distance = np.linalg.norm(index.group_features[hyp_groups] - feats[np.concatenate(
        found_rows)], axis=1)
    # Smallest feature distance first. (A geometric-hashing vote over the pairs ranked
    # the true hypotheses lower on the bench rooms: it is not used.)
    order = np.argsort(distance, kind='stable')
    return len(groups), hyp_rows[order], hyp_groups[order]


def localize_anonymous(index: InvariantIndex, pixels: np.ndarray, image_size: tuple, *,
                       inlier_threshold_px: float = 5.0, radius: float = DEFAULT_RADIUS,
                       image_neighbours: int = 7, min_inliers: int = 9,
                       max_hypotheses: int = 4000, time_budget_s: float = 2.0,
                       rng: Optional[np.random.Generator] = None) -> ColdStartResult:
    """
    Localize a camera with free internals from anonymous ``pixels`` (n, 2) and ``index``.

    ``image_size`` (width, height) is required: the plausibility gates need it. A pose is
    accepted when at least ``min_inliers`` detections are explained within
    ``inlier_threshold_px``; the search stops after ``max_hypotheses`` verifications or
    ``time_budget_s`` seconds. Raise ValueError on bad input.
    """
    start = time.perf_counter()
    pixels = np.asarray(pixels, dtype=float)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or not np.isfinite(pixels).all():
        raise ValueError(f'pixels must be a finite (n, 2) array; got shape {pixels.shape}')
    width, height = (float(x) for x in image_size)
    if not (width > 0.0 and height > 0.0):
        raise ValueError(f'image_size must be a positive (width, height); got {image_size}')
    rng = np.random.default_rng(0) if rng is None else rng
    n = len(pixels)
    none = np.full(n, -1, dtype=np.int64)
    if n < max(5, min_inliers) or not len(index.groups):
        stats = ColdStartStats(0, 0, 0, 0, 0, 0, time.perf_counter() - start)
        return ColdStartResult('not_found', None, none, stats)
    positions = index.positions
    diagonal = math.hypot(width, height)
    centre = (0.5 * width, 0.5 * height)
    coarse = COARSE_GATE_SHARE * diagonal
    tree = cKDTree(pixels)
    n_groups, hyp_rows, hyp_groups = _query_hypotheses(index, pixels, image_neighbours, radius)
    accepted: List[_Accepted] = []
    tried = skipped = full = 0
    check_gate = max(3.0, 0.5 * inlier_threshold_px) * 2.0
    for det_rows, group in zip(hyp_rows, hyp_groups):
        if tried >= max_hypotheses or time.perf_counter() - start > time_budget_s:
            break
        members = index.groups[group]
        if any(np.array_equal(a.association[det_rows], members) for a in accepted):
            skipped += 1
            continue
        tried += 1
        plane = index.planes[index.group_plane[group]]
        coords = plane.coordinates(positions[members])
        h = _homography(coords, pixels[det_rows])
        if h is None:
            continue
        back, w = _apply(h, coords)
        if not (np.all(w > 0) or np.all(w < 0)) or np.abs(back - pixels[det_rows]).max() > \
                check_gate:
            continue
        rough = _pose_from_homography(h, plane, centre, diagonal, coords)
        if rough is None:
            continue
        association = _guided(rough, positions, pixels, coarse, tree)
        if np.count_nonzero(association >= 0) < min_inliers:
            continue
        full += 1
        pose, association = _fit(positions, pixels, association, rough, (width, height),
                                 inlier_threshold_px, rng)
        if pose is None:
            continue
        association = _guided(pose.as_candidate(), positions, pixels, inlier_threshold_px,
                              tree)
        if np.count_nonzero(association >= 0) < min_inliers:
            continue
        pose, association = _fit(positions, pixels, association, pose, (width, height),
                                 inlier_threshold_px, rng)
        if pose is None or np.count_nonzero(association >= 0) < min_inliers:
            continue
        matched_planes = index.landmark_plane[association[association >= 0]]
        on_main = np.bincount(matched_planes[matched_planes >= 0]).max(initial=0)
        if len(matched_planes) - on_main < MIN_OFF_PLANE:
            continue
        entry = _Accepted(pose, association)
        same = [i for i, a in enumerate(accepted) if not _distinct(a.association, association)]
        if same:
            if entry.support > accepted[same[0]].support:
                accepted[same[0]] = entry
        else:
            accepted.append(entry)
    elapsed = time.perf_counter() - start
    stats = ColdStartStats(n_groups, len(hyp_groups), tried, skipped, full, len(accepted),
                           elapsed)
    if not accepted:
        return ColdStartResult('not_found', None, none, stats)
    accepted.sort(key=lambda a: (-a.support, a.pose.rms_px))
    best = accepted[0]
    rivals = [a for a in accepted[1:] if a.support >= best.support - AMBIGUITY_SLACK]
    if rivals:
        return ColdStartResult('ambiguous', None, none, stats,
                               tuple(a.pose for a in [best] + rivals))
    ids = np.where(best.association >= 0, index.ids[np.maximum(best.association, 0)], -1)
    return ColdStartResult('localized', best.pose, ids.astype(np.int64), stats)
