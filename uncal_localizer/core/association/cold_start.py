"""
Cold start from anonymous pixels: query the invariants index, verify, refuse ambiguity.

On-line stage of the paper's Sec. 5. For each detection and 4 of its ``image_neighbours``
nearest detections, the five-point invariants in every hull-consistent order are looked
up in the index (``index``); each hit is a hypothesis "these 5 detections image these 5
coplanar landmarks"; the lookup passes over all image groups once per shell of key
distances (LOOKUP_STAGES, inner first). The hypotheses (as many as GENERATION_SHARE of
the budget allows) are ranked together by the rough support of step 3 and verified
best-first, interleaved with their generation (``Search``):

1. the least-squares homography of the 5 pairs (2 spare equations);
2. with square pixels and the principal point at the image centre, the homography gives
   a rough pose (Zhang's orthogonality constraint for f; the rotation from H's first-order
   part at the group's centroid, ``plane_pose.ippe_poses``);
3. rough support: the detections the rough pose explains among the group's nearby
   landmarks (screened with the nearest SCREEN_LANDMARKS first; the focal length of
   FOCAL_GRID that explains most kept; a hypothesis whose pose misses its own five
   detections also enters with its translation re-solved from them, RESOLVED_OWN_GATE);
   then guided matching: all map landmarks
   projected, mutual nearest detections within a coarse gate; too few matches reject
   the hypothesis (cheap: no least squares yet);
4. ``solve_pose`` with free internals from that start, the plausibility gates of issue 19
   (|fy/fx - 1| < 0.2, principal point inside the image, landmarks in front), a second
   guided matching at the inlier threshold and a final fit (twice), which must explain at
   least ``min_inliers`` detections, MIN_OFF_PLANE of them off the plane of the others,
   with a chi^2 the pixel noise explains.

A hypothesis already explained by an accepted pose is skipped. When two accepted poses
associate the detections differently and explain about as many of them, the answer is
``ambiguous`` (no pose): a symmetric map is refused, never guessed.

Planar motion (the mount known): the pair search of ``planar`` runs first (two detections
imaging two nearby landmarks fix x, y, yaw and f; no complete stored group is needed),
its hypotheses ranked by rough support at finer gates (PAIR_RANK_GATES) and verified by
the same ``verification.Checker``; the five-point search above gets the time it leaves. The
verification's rounds before the final fit need min_inliers only (not
MAX_CLUTTER_SHARE's bar), and the final pose is extended (``Checker._extended``) before
it is tested. Under both motions the wide rematch falls back to mutual nearest pairs
(MUTUAL_GATE).
"""

from dataclasses import dataclass
import math
import time
from typing import List, Optional

import numpy as np
from scipy.spatial import cKDTree

from .generation import (detection_table, FOCAL_SHARES, generate_chunk, plane_homographies,
                         rough_support, SCREEN_LANDMARKS, SCREEN_SLACK)
from .index import InvariantIndex, NEARBY_LANDMARKS
from .lookup import DEFAULT_RADIUS, image_keys, ImageKeys, LOOKUP_TAIL
from .planar import image_pairs, landmark_pairs, pair_hypotheses, refine_roots
from .plane_pose import ippe_poses
from .search import (Accepted, AMBIGUITY_SLACK, distinct, EARLY_EXIT_MARGIN, join,
                     PLANAR_EARLY_EXIT_MARGIN, Pool, RIVAL_SUPPORT_SLACK, Search, TIME_MARGIN,
                     VERIFY_PER_CHUNK)
from .squares import (image_squares, map_squares, ORDERS, square_hypotheses,
                      twin_motions)
from .verification import Checker, FIRST_FIT_SLACK
from ..candidate import Candidate, Intrinsics
from ..pose import PoseEstimate

COARSE_GATE_SHARE = 0.04  # of the image diagonal: the homography pose is rough
# Of the image diagonal: the gate of the five-point hypotheses' rough support (6-DOF; the
# first guided matches keep COARSE_GATE_SHARE, as does planar motion, whose pair search
# ranks within shares of it). IPPE's rough poses put 9.4 of a frame's 12 true landmarks
# within 16 px of their detections (bench rooms, M = 1,000, seed 19, every true hypothesis
# at the true focal length; the Gram-Schmidt poses before it 4.2), so the ranking's gate
# can be narrower than the coarse one, which cuts the chance matches that ranked false
# hypotheses level with true ones.
RANK_GATE_SHARE = 0.025
# The lookup runs in stages over all image groups, each the shell of key distances between
# the previous stage's gate and its own (upper chi^2 tails; the last is LOOKUP_TAIL). A
# stored key is uniform in the gate, the true one concentrated at its centre (bench
# rooms, M = 1,000: half of the true keys within the chi^2 0.08-0.32 quantile, 90 %
# within 0.64-0.89), so the inner shells hold most true hypotheses among a few per cent
# of the hits (M = 1,000: 300-550 thousand hypotheses a frame, 3-10 s to rank them all).
LOOKUP_STAGES = (0.5, 0.1, LOOKUP_TAIL)
STAGE_CHUNK_SCALE = (4, 2, 1)  # x CHUNK_KEYS: the inner shells hold fewer hits per group
# Image keys are turned into hypotheses in chunks (in image_keys' order) until all are
# done or GENERATION_SHARE of the time budget is spent; the rest is for verification.
CHUNK_KEYS = 32
GENERATION_SHARE = 0.6
IMAGE_NEIGHBOURS = 7  # an image group: a detection and 4 of its nearest neighbours
# The map's groups are neighbourhoods in the plane, the image's in pixels: projection and
# clutter reorder neighbours (bench rooms, M = 100: 3 frames in 40 whose only stored group
# seen needed 8 image neighbours). The groups this wider ring adds are looked up after
# all those of IMAGE_NEIGHBOURS of their hull size (in the time left), not mixed with
# them. Hull sizes come first, 3 before 4 before 5: per stored key hit, triangles yield
# the most true hypotheses (bench rooms, M = 1,000, 20 frames: 0.5-1.2 per thousand hits
# within the chi^2 median, quadrilaterals 0.2-0.4, pentagons 0.05-0.2; the hits to the
# first true image group, median over frames, 8,000 in the old order, 1,800-2,800).
IMAGE_RING_NEIGHBOURS = 8
# Planar motion: the pair search (``planar``) runs first, in chunks of PAIR_CHUNK image
# pairs, for at most PAIR_GENERATION_SHARE of the budget (bench rooms, M = 1,000: all image
# pairs take 0.3-0.5 s at load 3-4; cut at 0.4 s, the true pair was often not generated).
# While generating, only hypotheses whose rough support reaches min_inliers +
# EARLY_EXIT_MARGIN are verified. The screen (SCREEN_LANDMARKS) uses roots refined by
# PAIR_SCREEN_ITERATIONS regula falsi steps (0: frame 15 of seed 19 lost its true pair
# there), the survivors ``planar.ROOT_ITERATIONS``.
PAIR_CHUNK = 4
PAIR_GENERATION_SHARE = 0.6
PAIR_SCREEN_ITERATIONS = 1
# The pair hypotheses kept (rough support >= min_inliers - FIRST_FIT_SLACK at the coarse
# gate) are ranked by their support within these shares of the coarse gate (bench rooms,
# M = 1,000, 40 frames: the best true pair hypothesis ranked first in every frame, tied
# with at most 6 others; at the coarse gate up to 175 false ones ranked above or level).
PAIR_RANK_GATES = (0.5, 0.25)
# Square markers (``squares``): the rough support of their hypotheses counts the detections
# near the projections of the marker's SQUARE_NEARBY nearest landmarks.
SQUARE_NEARBY = 48
SQUARE_SHARE = 0.5  # of the time budget: the square markers' search, before the index's
SQUARE_TRIES = 8  # pairings verified per image square no accepted pose explains
# An accepted pose explains at least 1 - MAX_CLUTTER_SHARE of the detections. Real tags
# with their ids hidden (the undistorted darien_stairs sequence: 15-35 detections, none
# clutter) gave poses 0.3-3.7 m off that explained 9-11 of 20 and 9-10 of 35 within the
# gates, while a true pose on the bench rooms explains 11-12 of 16 (30 % clutter).
MAX_CLUTTER_SHARE = 0.4


@dataclass(frozen=True)
class ColdStartStats:
    """What the search did: groups looked up, hypotheses, verifications, time."""

    groups: int
    hypotheses: int
    promising: int  # (hypothesis, focal length) pairs ranked: rough support high enough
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


def _generate(index: InvariantIndex, pixels: np.ndarray, keys: ImageKeys, mount,
              min_inliers: int, centre: tuple, diagonal: float, coarse: float,
              start: float, seconds: float) -> Pool:
    """
    Return the promising hypotheses of the image groups, ranked by rough support.

    Chunks of CHUNK_KEYS image groups (``generate_chunk``), best-conditioned first,
    until all are done or ``seconds`` after ``start``. Ties keep the generation order
    (better-conditioned group, then smaller key distance).
    """
    total, parts = 0, []
    for lo in range(0, len(keys.reach), CHUNK_KEYS):
        if time.perf_counter() - start > seconds:
            break
        count, chunk = generate_chunk(index, pixels, keys,
                                      np.arange(lo, min(lo + CHUNK_KEYS, len(keys.reach))),
                                      mount, min_inliers, centre, diagonal, coarse)
        total += count
        parts.extend(chunk)
    joined = join(parts)
    order = np.argsort(-joined[2], kind='stable')
    return Pool(total, *(column[order] for column in joined))


def _rough_of(hyp) -> tuple:
    """Return the (rotation, translation, f, valid) tuple of ``rough_support``."""
    return (hyp.rotation, hyp.translation, hyp.focal, np.isfinite(hyp.translation).all(axis=1))


@dataclass(frozen=True)
class _PairMap:
    """The pair search's stand-in for the index in ``Search`` and ``rough_support``."""

    groups: np.ndarray  # (p, 2) landmark pairs (A, B)
    positions: np.ndarray
    group_nearby: np.ndarray  # (p, k) the landmarks nearest A, nearest first


@dataclass(frozen=True)
class _PairRows:
    """The pair search's stand-in for the image keys in ``Search``: detection pairs."""

    rows: np.ndarray  # (q, 2)


def _pair_search(index: InvariantIndex, pixels: np.ndarray, mount: np.ndarray,
                 check: 'Checker', accepted: list, start: float, budget: float,
                 max_tried: int, strong: int, table: np.ndarray) -> 'Search':
    """
    Return the planar pair search after its generation (``planar.pair_hypotheses``).

    Each chunk's hypotheses are screened and ranked by rough support like the five-point
    ones (SCREEN_LANDMARKS nearest the pair's first landmark, then NEARBY_LANDMARKS) and
    merged into the search's pool; its best VERIFY_PER_CHUNK unverified are verified by
    the same ``Checker`` after each chunk. A strong pose ends the generation: a symmetric
    twin (an isometry of the map keeping heights, the only kind the mount cannot tell
    apart) maps the pair onto a pair of the same distance and heights, nearest neighbours
    onto nearest neighbours, so it comes from the same image pair with the same support.
    """
    positions = index.positions
    centre, diagonal, coarse = check.centre, check.diagonal, check.coarse
    pairs = landmark_pairs(positions)
    k = min(NEARBY_LANDMARKS, len(positions))
    _, near = cKDTree(positions).query(positions, k=k)
    near = np.asarray(near, dtype=np.int32).reshape(len(positions), k)
    tables = _PairMap(pairs, positions, near[pairs[:, 0]])
    detection_pairs = image_pairs(pixels, diagonal)
    search = Search(tables, _PairRows(detection_pairs), check, accepted, start, budget,
                    max_tried, strong)
    needed = check.min_inliers - FIRST_FIT_SLACK
    screen = needed - SCREEN_SLACK
    fine_tables = [detection_table(pixels, share * coarse, centre) for share in PAIR_RANK_GATES]
    for lo in range(0, len(detection_pairs), PAIR_CHUNK):
        if search.stop_generating(PAIR_GENERATION_SHARE * budget):
            if not any(a.support >= strong for a in accepted):
                search.cut = True
            break
        began = time.perf_counter()
        # The screen on the grid's interpolated roots, the rest on refined ones (most
        # hypotheses fail the screen: refining them all was half the generation's time).
        hyp = pair_hypotheses(pixels, positions, mount, centre, diagonal, pairs,
                              detection_pairs, np.arange(lo, min(lo + PAIR_CHUNK,
                                                                 len(detection_pairs))),
                              iterations=PAIR_SCREEN_ITERATIONS)
        total = len(hyp)
        support = rough_support(tables, pixels, hyp.landmarks, _rough_of(hyp), centre, coarse,
                                SCREEN_LANDMARKS, table=table)
        hyp = refine_roots(hyp.subset(support >= screen), pixels, positions, mount, centre,
                           pairs, detection_pairs)
        support = rough_support(tables, pixels, hyp.landmarks, _rough_of(hyp), centre, coarse,
                                table=table)
        hyp = hyp.subset(support >= needed)
        # Ranked by the support within half the coarse gate, ties by a quarter of it: at
        # the coarse gate chance matches tie dozens of false pairs with the true one.
        fine, finer = (rough_support(tables, pixels, hyp.landmarks, _rough_of(hyp), centre,
                                     share * coarse, table=t)
                       for share, t in zip(PAIR_RANK_GATES, fine_tables))
        order = np.lexsort((-finer, -fine))
        hyp = hyp.subset(order)
        search.chunk = max(search.chunk, time.perf_counter() - began)
        search.add(total, [(hyp.detections, hyp.landmarks, fine[order], hyp.focal,
                            hyp.rotation, hyp.translation)])
        # While generating, only hypotheses that already look strong are verified: the
        # best of the early chunks are mostly false, and the true one ranks first once
        # all are in (verifying 8 a chunk cost ~0.3 s a frame at M = 1,000).
        looks_strong = np.count_nonzero(~search.done & (search.pool.support >= strong))
        if looks_strong:
            search.verify(min(VERIFY_PER_CHUNK, int(looks_strong)))
    return search


def _with_twins(check: 'Checker', squares, entry: Accepted) -> Accepted:
    """
    Return ``entry``, marked a twin when a rigid motion of the map explains as much.

    An accepted pose whose matches a rigid motion of the map takes onto other landmarks
    (``twin_motions``: a square marker turned, a row of markers shifted) is verified from
    the camera moved by it too; a twin explaining about as many detections (within
    AMBIGUITY_SLACK) makes it ambiguous.
    """
    pose = entry.pose
    for motion, turn in twin_motions(check.index.positions, squares, entry.association):
        # The camera composed with the map's motion T^-1: X_cam = R R_T^T (X - t_T) + t.
        moved = pose.rotation @ motion.T
        rival = check.verify(Candidate(moved, pose.translation - moved @ turn,
                                       pose.intrinsics))
        if rival is not None and rival.support >= entry.support - AMBIGUITY_SLACK and \
                distinct(rival.association, entry.association):
            return Accepted(entry.pose, entry.association, twin=True)
    return entry


def _square_search(index: InvariantIndex, pixels: np.ndarray, check: 'Checker',
                   accepted: list, start: float, budget: float, centre: tuple,
                   diagonal: float, coarse: float) -> bool:
    """
    Verify the square markers' hypotheses (``squares``) best-first into ``accepted``.

    Return whether the budget cut the verification short. Each image square against each
    map square
    (four rotations, both orientations), a rough pose per focal length (Zhang's and
    FOCAL_SHARES), ranked by how many detections the nearest SQUARE_NEARBY landmarks
    explain within the coarse gate; verified (``Checker.verify``) while the budget lasts,
    down to RIVAL_SUPPORT_SLACK below the first accepted one's rough support. An accepted
    pose whose matches a rigid motion of the map takes onto other landmarks
    (``twin_motions``) is verified from the camera moved by it too: a twin that explains
    about as many detections makes it ambiguous.
    """
    squares = map_squares(index.positions)
    rows, which, coords = square_hypotheses(squares, image_squares(pixels))
    if not len(rows):
        return False
    hc, solvable, zhang = plane_homographies(coords, pixels[rows], centre, diagonal)
    focal = [zhang] + [np.full(len(rows), share * diagonal) for share in FOCAL_SHARES]
    rough = [ippe_poses(coords, hc, solvable, f, squares.origins[which],
                        squares.bases[which]) for f in focal]
    rotation = np.concatenate([r[0] for r in rough])
    translation = np.concatenate([r[1] for r in rough])
    f = np.concatenate([r[2] for r in rough])
    valid = np.concatenate([r[3] for r in rough])
    nearby = cKDTree(index.positions).query(
        squares.origins, k=min(SQUARE_NEARBY, len(index.positions)))[1].reshape(
            len(squares.origins), -1)
    points = index.positions[nearby[np.tile(which, len(focal))]]  # (h, k, 3)
    cam = np.einsum('hij,hkj->hki', rotation, points) + translation[:, None, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        image = f[:, None, None] * cam[:, :, :2] / cam[:, :, 2:3] + np.asarray(centre)
    image[~(cam[:, :, 2] > 0.0)] = np.inf
    tree = cKDTree(pixels)
    flat = image.reshape(-1, 2)
    finite = np.isfinite(flat).all(axis=1)
    hit = np.full(len(flat), len(pixels))
    hit[finite] = tree.query(flat[finite], distance_upper_bound=coarse)[1]
    hit = hit.reshape(len(f), -1)
    support = np.array([len(np.unique(h[h < len(pixels)])) for h in hit])
    support[~valid] = 0
    bar, longest = None, 0.0
    image_square = np.tile(np.arange(len(rows)) // (len(ORDERS) * len(squares.rows)),
                           len(focal))
    tries = np.zeros(image_square.max(initial=0) + 1, dtype=np.int64)
    for number in np.argsort(-support, kind='stable'):
        if support[number] < max(check.min_inliers - FIRST_FIT_SLACK, 1):
            return False
        if bar is not None and support[number] < bar:
            # Below the rivals' bar: only image squares no accepted pose explains still
            # get their best pairings verified (a pose that left a marker out may be a
            # shifted twin of the one explaining all of them).
            square = image_square[number]
            if tries[square] >= SQUARE_TRIES or any(
                    np.all(a.association[rows[number % len(rows)]] >= 0) for a in accepted):
                continue
            tries[square] += 1
        if time.perf_counter() - start + TIME_MARGIN * longest > budget:
            return True
        began = time.perf_counter()
        entry = check.verify(Candidate(rotation[number], translation[number],
                                       Intrinsics(f[number], f[number], centre[0],
                                                  centre[1])))
        longest = max(longest, time.perf_counter() - began)
        if entry is None:
            continue
        entry = _with_twins(check, squares, entry)
        if bar is None:
            bar = support[number] - RIVAL_SUPPORT_SLACK
        same = [i for i, a in enumerate(accepted)
                if not distinct(a.association, entry.association)]
        if same:
            if entry.support > accepted[same[0]].support:
                accepted[same[0]] = entry
        else:
            accepted.append(entry)
    return False


def _checked_input(pixels, image_size: tuple, sigma_px: float, motion: str, camera_in_base,
                   max_clutter_share: float) -> tuple:
    """Return (pixels (n, 2) float, (width, height), mount or None); raise ValueError."""
    pixels = np.asarray(pixels, dtype=float)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or not np.isfinite(pixels).all():
        raise ValueError(f'pixels must be a finite (n, 2) array; got shape {pixels.shape}')
    width, height = (float(x) for x in image_size)
    if not sigma_px > 0.0:
        raise ValueError(f'sigma_px must be > 0 pixels; got {sigma_px}')
    if not (width > 0.0 and height > 0.0):
        raise ValueError(f'image_size must be a positive (width, height); got {image_size}')
    if motion not in ('free', 'planar'):
        raise ValueError(f"motion must be 'free' or 'planar'; got {motion!r}")
    mount = None
    if motion == 'planar':
        mount = None if camera_in_base is None else np.asarray(camera_in_base, dtype=float)
        if mount is None or mount.shape != (4, 4) or not np.isfinite(mount).all():
            raise ValueError("motion='planar' needs camera_in_base, a finite 4x4 "
                             'T_base_camera')
    if not 0.0 <= max_clutter_share < 1.0:
        raise ValueError(f'max_clutter_share must be in [0, 1); got {max_clutter_share}')
    return pixels, (width, height), mount


def _checker(index: InvariantIndex, pixels: np.ndarray, size: tuple, threshold: float,
             min_inliers: int, max_clutter_share: float, sigma_px: float,
             rng: np.random.Generator, mount) -> Checker:
    """Return the verification of hypotheses against ``pixels`` (steps 1-4, the clutter rule)."""
    width, height = size
    diagonal = math.hypot(width, height)
    needed = max(min_inliers, math.ceil((1.0 - max_clutter_share) * len(pixels) - 1e-9))
    return Checker(index, pixels, cKDTree(pixels), size, (0.5 * width, 0.5 * height),
                   diagonal, COARSE_GATE_SHARE * diagonal, threshold, needed, sigma_px, rng,
                   mount, min_inliers)


def localize_anonymous(index: InvariantIndex, pixels: np.ndarray, image_size: tuple, *,
                       sigma_px: float = 1.0, inlier_threshold_px: float = 5.0,
                       radius: float = DEFAULT_RADIUS,
                       image_neighbours: Optional[int] = None, min_inliers: int = 9,
                       max_hypotheses: int = 4000, time_budget_s: float = 2.0,
                       rng: Optional[np.random.Generator] = None, motion: str = 'free',
                       camera_in_base=None,
                       max_clutter_share: float = MAX_CLUTTER_SHARE) -> ColdStartResult:
    """
    Localize a camera with free internals from anonymous ``pixels`` (n, 2) and ``index``.

    Hypotheses of all image groups (inner shells of key distance and smaller hulls first, as
    many as GENERATION_SHARE of ``time_budget_s`` allows) are ranked by rough support and
    verified best-first.
    ``image_size`` (width, height) is required: the plausibility gates need it. A pose is
    accepted when at least ``min_inliers`` detections are explained within
    ``inlier_threshold_px`` (and at least 1 - ``max_clutter_share`` of them: see
    MAX_CLUTTER_SHARE) and the fit's chi^2 at the pixel noise ``sigma_px`` (per
    coordinate; do not understate it) is not in the CHI2_TAIL upper tail; the search
    stops after ``max_hypotheses`` verifications or
    ``time_budget_s`` seconds; a pose explaining fewer than min_inliers +
    EARLY_EXIT_MARGIN detections is published only when no such limit cut the search
    short. ``image_neighbours`` None: IMAGE_NEIGHBOURS, then the groups the ring of
    IMAGE_RING_NEIGHBOURS adds; a number: those groups only. Raise ValueError on bad input.

    ``motion='planar'``: a ground robot (base on the map plane z = 0, world z up) with the
    camera on the known mount ``camera_in_base`` (4x4 T_base_camera, as solve_pose). The
    mount fixes the camera's height, pitch and roll, leaving x, y, yaw and the focal
    length of the rough pose (four unknowns): the pair search (``_pair_search``) runs
    first; five-point hypotheses whose rough pose disagrees with the mount
    (PLANAR_AXIS_TOLERANCE, PLANAR_HEIGHT_TOLERANCE) are dropped before they are ranked,
    and the accepted pose is solve_pose's planar fit.
    """
    start = time.perf_counter()
    pixels, (width, height), mount = _checked_input(pixels, image_size, sigma_px, motion,
                                                    camera_in_base, max_clutter_share)
    rng = np.random.default_rng(0) if rng is None else rng
    n = len(pixels)
    none = np.full(n, -1, dtype=np.int64)
    if n < max(5, min_inliers) or not len(index.groups):
        stats = ColdStartStats(0, 0, 0, 0, 0, 0, 0, time.perf_counter() - start)
        return ColdStartResult('not_found', None, none, stats)
    check = _checker(index, pixels, (width, height), inlier_threshold_px, min_inliers,
                     max_clutter_share, sigma_px, rng, mount)
    centre, diagonal, coarse = check.centre, check.diagonal, check.coarse
    near = IMAGE_NEIGHBOURS if image_neighbours is None else image_neighbours
    keys = image_keys(pixels, near, radius, sigma_px,
                      IMAGE_RING_NEIGHBOURS if image_neighbours is None else 0)
    accepted: List[Accepted] = []
    search = Search(index, keys, check, accepted, start, time_budget_s, max_hypotheses,
                    min_inliers + (EARLY_EXIT_MARGIN if mount is None
                                   else PLANAR_EARLY_EXIT_MARGIN))
    # Generation and verification interleave: after each chunk of image groups the best
    # VERIFY_PER_CHUNK unverified hypotheses of everything generated so far are verified
    # (a true one from an early chunk ends the search then, not after all chunks); once
    # generation ends, best rough support first over ALL the image groups generated (a
    # chunk's best was often a false hypothesis while the true one, from a
    # worse-conditioned image group, ranked first overall).
    # The lookup stages (LOOKUP_STAGES) each pass over all image groups, inner shell first.
    # Square markers first (``_square_search``): where the map has them, their few
    # hypotheses are the strong ones; the index's groups are searched when they give none.
    if motion == 'free':
        search.cut = _square_search(index, pixels, check, accepted, start,
                                    SQUARE_SHARE * time_budget_s, centre, diagonal, coarse)
    rank = coarse if mount is not None else RANK_GATE_SHARE * diagonal
    table = detection_table(pixels, rank, centre)
    pair_search = None
    if mount is not None:
        pair_search = _pair_search(index, pixels, mount, check, accepted, start,
                                   time_budget_s, max_hypotheses, search.strong, table)
        pair_search.verify(None)
    chunks = [] if motion == 'free' and accepted else [
        ((lower, upper), np.arange(lo, min(lo + scale * CHUNK_KEYS, len(keys.reach))))
        for lower, upper, scale in zip((None,) + LOOKUP_STAGES[:-1], LOOKUP_STAGES,
                                       STAGE_CHUNK_SCALE)
        for lo in range(0, len(keys.reach), scale * CHUNK_KEYS)]
    for tails, pick in chunks:
        if search.stop_generating(GENERATION_SHARE * time_budget_s):
            if not any(search.ends(a) for a in accepted):
                search.cut = True  # image groups left unexamined for lack of time
            break
        began = time.perf_counter()
        count, parts = generate_chunk(index, pixels, keys, pick, mount, min_inliers, centre,
                                      diagonal, rank, tails, table)
        search.chunk = max(search.chunk, time.perf_counter() - began)
        search.add(count, parts)
        search.verify(VERIFY_PER_CHUNK)
    search.verify(None)
    pool, tried, skipped = search.pool, search.tried, search.skipped
    n_hypotheses, n_promising = search.hypotheses, len(pool.groups)
    full = check.full_fits
    n_groups = keys.groups
    if pair_search is not None:
        n_hypotheses += pair_search.hypotheses
        n_promising += len(pair_search.pool.groups)
        tried += pair_search.tried
        skipped += pair_search.skipped
        search.cut = search.cut or pair_search.cut
    elapsed = time.perf_counter() - start
    stats = ColdStartStats(n_groups, n_hypotheses, n_promising, tried, skipped, full,
                           len(accepted),
                           elapsed)
    if not accepted:
        return ColdStartResult('not_found', None, none, stats)
    accepted.sort(key=lambda a: (-a.support, a.pose.rms_px))
    best = accepted[0]
    # Planar motion searches one detection further (PLANAR_EARLY_EXIT_MARGIN) but, cut
    # short, publishes from EARLY_EXIT_MARGIN as 6-DOF does: a pose explaining
    # min_inliers + 2 when the budget ends is the true one there (M = 1,000, seeds 20-22).
    publishable = min_inliers + EARLY_EXIT_MARGIN if mount is not None else search.strong
    if search.cut and best.support < publishable:
        # A weak pose when limits left hypotheses unexamined: on the bench rooms those were
        # the near misses (one wrong match absorbed by the free internals, 1.2 x the
        # error bound) that the pose explaining more, not reached in time, would have
        # replaced. Not published.
        return ColdStartResult('not_found', None, none, stats)
    if check.suspect(best):
        return ColdStartResult('not_found', None, none, stats)
    rivals = [a for a in accepted[1:] if a.support >= best.support - AMBIGUITY_SLACK]
    if rivals or best.twin:
        return ColdStartResult('ambiguous', None, none, stats,
                               tuple(a.pose for a in [best] + rivals))
    ids = np.where(best.association >= 0, index.ids[np.maximum(best.association, 0)], -1)
    return ColdStartResult('localized', best.pose, ids.astype(np.int64), stats)


def verify_from_pose(index: InvariantIndex, pixels: np.ndarray, image_size: tuple,
                     start: Candidate, *, sigma_px: float = 1.0,
                     inlier_threshold_px: float = 5.0, min_inliers: int = 9,
                     rng: Optional[np.random.Generator] = None, motion: str = 'free',
                     camera_in_base=None,
                     max_clutter_share: float = MAX_CLUTTER_SHARE) -> ColdStartResult:
    """
    Verify the association a known camera ``start`` proposes as a cold start's hypothesis.

    Frame mode has no tracker whose prediction is tight enough to associate by itself:
    the last pose only proposes. From ``start`` the detections are matched and refitted
    as one hypothesis of ``localize_anonymous`` is (``Checker.verify``: guided mutual
    matches, rematches, the chi^2 of the fit at ``sigma_px``, MIN_OFF_PLANE, the clutter
    rule), and a rigid motion of the map explaining as much (a square marker turned:
    ``_with_twins``) makes the answer ambiguous. On the real darien_stairs tags with every
    id hidden, associating by the last pose alone gave 122 wrong associations in 431
    frames, published poses up to 0.35 m off with NEES up to 49 (corners of one tag
    swapped, absorbed by the free internals at 6-7 matches). Status 'localized' (with
    the pose and the ids), 'ambiguous' or 'not_found'; no other pose is searched for.
    """
    began = time.perf_counter()
    pixels, size, mount = _checked_input(pixels, image_size, sigma_px, motion, camera_in_base,
                                         max_clutter_share)
    rng = np.random.default_rng(0) if rng is None else rng
    none = np.full(len(pixels), -1, dtype=np.int64)

    def answer(status: str, pose=None, ids=none, tried: int = 0) -> ColdStartResult:
        stats = ColdStartStats(0, 1, 1, 1, 0, tried, int(pose is not None),
                               time.perf_counter() - began)
        return ColdStartResult(status, pose, ids, stats)

    if len(pixels) < max(5, min_inliers):
        return answer('not_found')
    check = _checker(index, pixels, size, inlier_threshold_px, min_inliers,
                     max_clutter_share, sigma_px, rng, mount)
    entry = check.verify(start)
    if entry is None:
        return answer('not_found', tried=check.full_fits)
    entry = _with_twins(check, map_squares(index.positions), entry)
    if entry.twin:
        return answer('ambiguous', tried=check.full_fits)
    ids = np.where(entry.association >= 0, index.ids[np.maximum(entry.association, 0)], -1)
    return answer('localized', entry.pose, ids.astype(np.int64), check.full_fits)
