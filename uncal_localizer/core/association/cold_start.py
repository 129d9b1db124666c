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
   guided matching at the inlier threshold and a final fit (twice), which must explain at
   least ``min_inliers`` detections, MIN_OFF_PLANE of them off the plane of the others,
   with a chi^2 the pixel noise explains.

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
from scipy.stats import chi2

from .five_point import features, invariants, ordered_groups
from .index import InvariantIndex
from ..candidate import Candidate, Intrinsics
from ..errors import LocalizationError
from ..pose import PoseEstimate, solve_pose

MAX_ASPECT_ERROR = 0.2  # |fy / fx - 1| (issue 19's gate)
COARSE_GATE_SHARE = 0.04  # of the image diagonal: the homography pose is rough
DEFAULT_RADIUS = 0.05  # feature distance (log-invariants) accepted as a match
AMBIGUITY_SLACK = 1
# Free internals need depth: with fewer matched landmarks off the plane holding most of
# them, a wrong association still fits (bench rooms: fx 1040 for a true 460 px, 3.4 m off).
MIN_OFF_PLANE = 3
REMATCH_ROUNDS = 2
# The final fit's chi^2 (sum of squared pixel errors / sigma^2, 2k - 10 dof) must not lie
# in this upper tail: one wrong match absorbed by the free internals shows up there
# (bench rooms: 2.2 px RMS at sigma 0.5 px, 0.9 m off).
CHI2_TAIL = 1e-4  # another pose explaining within this many detections is a rival


@dataclass(frozen=True)
class ColdStartStats:
    """What the search did: groups looked up, hypotheses, verifications, time."""

    groups: int
    hypotheses: int
    promising: int  # hypotheses whose rough pose explains >= min_inliers detections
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


def _rough_support(index: InvariantIndex, pixels: np.ndarray, rows: np.ndarray,
                   groups: np.ndarray, centre: tuple, diagonal: float, gate: float,
                   chunk_cells: int = 2_000_000) -> np.ndarray:
    """
    Return, per hypothesis, how many detections its rough pose explains within ``gate``.

    Steps 1-3 of the module docstring for all hypotheses at once: the homography of the
    first four pairs (the fifth agrees: that is what the invariants matched), the rough
    pose of ``_pose_from_homography`` (Gram-Schmidt instead of the SVD), all landmarks
    projected, detections near a projected landmark counted (``_detection_table``).
    """
    count = len(groups)
    support = np.zeros(count, dtype=np.int64)
    if not count:
        return support
    src = index.group_coords[groups]  # (h, 5, 2)
    dst = pixels[rows] - np.asarray(centre)
    # Normalise each side (centroid, mean distance) for a well-conditioned solve.
    s_mean = src.mean(axis=1, keepdims=True)
    s_scale = np.linalg.norm(src - s_mean, axis=2).mean(axis=1)[:, None, None] + 1e-12
    d_mean = dst.mean(axis=1, keepdims=True)
    d_scale = np.linalg.norm(dst - d_mean, axis=2).mean(axis=1)[:, None, None] + 1e-12
    a, b = (src - s_mean) / s_scale, (dst - d_mean) / d_scale
    system = np.zeros((count, 8, 8))
    rhs = np.zeros((count, 8))
    x, y, u, v = a[:, :4, 0], a[:, :4, 1], b[:, :4, 0], b[:, :4, 1]
    system[:, 0::2, 0], system[:, 0::2, 1], system[:, 0::2, 2] = x, y, 1.0
    system[:, 0::2, 6], system[:, 0::2, 7] = -u * x, -u * y
    system[:, 1::2, 3], system[:, 1::2, 4], system[:, 1::2, 5] = x, y, 1.0
    system[:, 1::2, 6], system[:, 1::2, 7] = -v * x, -v * y
    rhs[:, 0::2], rhs[:, 1::2] = u, v
    solvable = np.abs(np.linalg.det(system)) > 1e-12
    h = np.zeros((count, 9))
    h[solvable, :8] = np.linalg.solve(system[solvable], rhs[solvable][..., None])[..., 0]
    h[:, 8] = 1.0
    h = h.reshape(count, 3, 3)
    ts = np.zeros((count, 3, 3))
    ts[:, 0, 0] = ts[:, 1, 1] = 1.0 / s_scale[:, 0, 0]
    ts[:, :2, 2] = -s_mean[:, 0] / s_scale[:, 0]
    ts[:, 2, 2] = 1.0
    td_inv = np.zeros((count, 3, 3))
    td_inv[:, 0, 0] = td_inv[:, 1, 1] = d_scale[:, 0, 0]
    td_inv[:, :2, 2] = d_mean[:, 0]
    td_inv[:, 2, 2] = 1.0
    hc = td_inv @ h @ ts  # plane coords -> centred pixels
    h1, h2 = hc[:, :, 0], hc[:, :, 1]
    a1 = h1[:, 0] * h2[:, 0] + h1[:, 1] * h2[:, 1]
    a2 = h1[:, 0] ** 2 + h1[:, 1] ** 2 - h2[:, 0] ** 2 - h2[:, 1] ** 2
    b1, b2 = h1[:, 2] * h2[:, 2], h1[:, 2] ** 2 - h2[:, 2] ** 2
    with np.errstate(divide='ignore', invalid='ignore'):
        w = -(a1 * b1 + a2 * b2) / (a1 * a1 + a2 * a2)
        f = np.where(w > 0.0, 1.0 / np.sqrt(np.abs(w)), diagonal)
    f = np.where((f > 0.05 * diagonal) & (f < 20.0 * diagonal), f, diagonal)
    m = hc.copy()
    m[:, :2, :] /= f[:, None, None]
    scale = 2.0 / (np.linalg.norm(m[:, :, 0], axis=1) + np.linalg.norm(m[:, :, 1], axis=1))
    depth = (np.einsum('hkj,hj->hk', src, m[:, 2, :2]) + m[:, 2, 2:3]) * scale[:, None]
    flip = np.all(depth < 0.0, axis=1)
    valid = solvable & (flip | np.all(depth > 0.0, axis=1))
    scale = np.where(flip, -scale, scale)
    r1, r2, t = (m[:, :, k] * scale[:, None] for k in range(3))
    r1 = r1 / np.linalg.norm(r1, axis=1, keepdims=True)
    r2 = r2 - np.sum(r1 * r2, axis=1, keepdims=True) * r1
    r2 = r2 / np.linalg.norm(r2, axis=1, keepdims=True)
    rp = np.stack((r1, r2, np.cross(r1, r2)), axis=2)
    origins = np.stack([p.origin for p in index.planes])[index.group_plane[groups]]
    bases = np.stack([p.basis for p in index.planes])[index.group_plane[groups]]
    rotation = rp @ bases
    translation = t - np.matmul(rotation, origins[:, :, None])[:, :, 0]
    table = _detection_table(pixels, gate, centre)
    cell = 0.5 * gate
    rows_n, cols_n, words = table.shape
    positions32 = index.positions.astype(np.float32)
    per = max(1, chunk_cells // max(1, len(positions32)))
    for lo in range(0, count, per):
        sl = slice(lo, min(count, lo + per))
        # Pixels in cell units: rows of R scaled by f / cell, centre folded into the shift.
        rot = rotation[sl].astype(np.float32)
        cam = np.matmul(positions32, rot.transpose(0, 2, 1)) + translation[
            sl, None, :].astype(np.float32)
        z = cam[:, :, 2]
        front = z > 1e-6
        fz = (f[sl, None] / cell).astype(np.float32) / np.where(front, z, np.float32(1.0))
        cu = np.floor(cam[:, :, 0] * fz + np.float32(centre[0] / cell))
        cv = np.floor(cam[:, :, 1] * fz + np.float32(centre[1] / cell))
        inside = front & (cu >= 0) & (cu < cols_n) & (cv >= 0) & (cv < rows_n)
        flat = np.where(inside, cv * cols_n + cu, rows_n * cols_n).astype(np.int64)
        masks = table.reshape(-1, words)
        masks = np.vstack((masks, np.zeros((1, words), np.uint64)))[flat]  # (h, m, words)
        hit = np.bitwise_or.reduce(masks, axis=1)  # (h, words)
        support[sl] = np.unpackbits(hit.view(np.uint8), axis=1).sum(axis=1)
    support[~valid] = 0
    return support


def _detection_table(pixels: np.ndarray, gate: float, centre: tuple) -> np.ndarray:
    """
    Return (rows, cols, words) uint64 bit masks of the detections near each grid cell.

    Bit d of a cell is set when detection d lies within ``gate`` of the centre of the
    cell, on a grid of ``gate / 2`` pixels over the image the detections span.

    A projected landmark's cell then says in one lookup which detections it may explain
    (to within half a cell diagonal, enough for ranking rough poses).
    """
    cell = 0.5 * gate
    top = np.maximum(pixels.max(axis=0), 2.0 * np.asarray(centre)) + gate
    cols, rows = (int(np.ceil(x / cell)) + 1 for x in top)
    words = (len(pixels) + 63) // 64
    cu = (np.arange(cols) + 0.5) * cell
    cv = (np.arange(rows) + 0.5) * cell
    du = cu[None, :, None] - pixels[None, None, :, 0]
    dv = cv[:, None, None] - pixels[None, None, :, 1]
    near = du * du + dv * dv < gate * gate  # (rows, cols, n)
    table = np.zeros((rows, cols, words), dtype=np.uint64)
    for d in range(len(pixels)):
        word, bit = divmod(d, 64)
        table[:, :, word] |= near[:, :, d].astype(np.uint64) << np.uint64(bit)
    return table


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
                       sigma_px: float = 1.0, inlier_threshold_px: float = 5.0,
                       radius: float = DEFAULT_RADIUS,
                       image_neighbours: int = 7, min_inliers: int = 9,
                       max_hypotheses: int = 4000, time_budget_s: float = 2.0,
                       rng: Optional[np.random.Generator] = None) -> ColdStartResult:
    """
    Localize a camera with free internals from anonymous ``pixels`` (n, 2) and ``index``.

    ``image_size`` (width, height) is required: the plausibility gates need it. A pose is
    accepted when at least ``min_inliers`` detections are explained within
    ``inlier_threshold_px`` and the fit's chi^2 at the pixel noise ``sigma_px`` (per
    coordinate; do not understate it) is not in the CHI2_TAIL upper tail; the search
    stops after ``max_hypotheses`` verifications or
    ``time_budget_s`` seconds. Raise ValueError on bad input.
    """
    start = time.perf_counter()
    pixels = np.asarray(pixels, dtype=float)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or not np.isfinite(pixels).all():
        raise ValueError(f'pixels must be a finite (n, 2) array; got shape {pixels.shape}')
    width, height = (float(x) for x in image_size)
    if not sigma_px > 0.0:
        raise ValueError(f'sigma_px must be > 0 pixels; got {sigma_px}')
    if not (width > 0.0 and height > 0.0):
        raise ValueError(f'image_size must be a positive (width, height); got {image_size}')
    rng = np.random.default_rng(0) if rng is None else rng
    n = len(pixels)
    none = np.full(n, -1, dtype=np.int64)
    if n < max(5, min_inliers) or not len(index.groups):
        stats = ColdStartStats(0, 0, 0, 0, 0, 0, 0, time.perf_counter() - start)
        return ColdStartResult('not_found', None, none, stats)
    positions = index.positions
    diagonal = math.hypot(width, height)
    centre = (0.5 * width, 0.5 * height)
    coarse = COARSE_GATE_SHARE * diagonal
    tree = cKDTree(pixels)
    n_groups, hyp_rows, hyp_groups = _query_hypotheses(index, pixels, image_neighbours, radius)
    n_hypotheses = len(hyp_groups)
    support = _rough_support(index, pixels, hyp_rows, hyp_groups, centre, diagonal, coarse)
    promising = np.flatnonzero(support >= min_inliers)
    promising = promising[np.argsort(-support[promising], kind='stable')]
    hyp_rows, hyp_groups = hyp_rows[promising], hyp_groups[promising]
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
        for _ in range(REMATCH_ROUNDS):
            association = _guided(pose.as_candidate(), positions, pixels,
                                  inlier_threshold_px, tree)
            if np.count_nonzero(association >= 0) < min_inliers:
                pose = None
                break
            pose, association = _fit(positions, pixels, association, pose, (width, height),
                                     inlier_threshold_px, rng)
            if pose is None:
                break
        if pose is None or np.count_nonzero(association >= 0) < min_inliers:
            continue
        explained = int(np.count_nonzero(association >= 0))
        dof = 2 * explained - 10
        if explained * pose.rms_px ** 2 / sigma_px ** 2 > chi2.isf(CHI2_TAIL, dof):
            continue  # residuals too large for the noise: a wrong match is being absorbed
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
    stats = ColdStartStats(n_groups, n_hypotheses, len(hyp_groups), tried, skipped, full,
                           len(accepted),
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
