"""
Cold start from anonymous pixels: query the invariants index, verify, refuse ambiguity.

On-line stage of the paper's Sec. 5. For each detection and 4 of its ``image_neighbours``
nearest detections, the five-point invariants in every hull-consistent order are looked
up in the index (``index``, ``lookup``); each hit is a hypothesis "these 5 detections image
these 5 coplanar landmarks"; the lookup passes over all image groups once per shell of key
distances (LOOKUP_STAGES, inner first). The hypotheses (as many as GENERATION_SHARE of
the budget allows) are ranked together by the rough support of step 3 and verified
best-first, interleaved with their generation (``search.Search``):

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
the same ``verification.Checker``; the five-point search above gets the time it leaves.
The verification's rounds before the final fit need min_inliers only (not
MAX_CLUTTER_SHARE's bar), and the final pose is extended (``Checker._extended``) before
it is tested. Under both motions the wide rematch falls back to mutual nearest pairs
(MUTUAL_GATE).

One module a stage: ``lookup`` (the image groups' keys, the chi^2 gates, the index's
hits), ``generation`` (steps 1-3: homographies, rough poses, rough support, a chunk's
promising hypotheses), ``search`` (the pool, the accepted poses, their best-first
verification and its rules), ``verification`` (step 4 and what follows it: guided
matching, the fits, extension, repair), ``pair_search`` (planar motion's pairs) and
``square_search`` (square markers and their twins). This module holds the results, the
input checks, the search's schedule (the lookup stages and chunks, the shares of the
budget) and the public API. A constant lives in the module that uses it; one that several
stages use lives in the lowest of them, which its module docstring names.
"""

from dataclasses import dataclass
import math
import time
from typing import List, Optional

import numpy as np
from scipy.spatial import cKDTree

from .generation import detection_table, generate_chunk
from .index import InvariantIndex
from .lookup import DEFAULT_RADIUS, image_keys, ImageKeys, LOOKUP_TAIL
from .pair_search import pair_search
from .search import (Accepted, AMBIGUITY_SLACK, EARLY_EXIT_MARGIN, join,
                     PLANAR_EARLY_EXIT_MARGIN, Pool, Search, VERIFY_PER_CHUNK)
from .square_search import square_search, with_twins
from .squares import map_squares
from .verification import Checker
from ..candidate import Candidate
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
SQUARE_SHARE = 0.5  # of the time budget: the square markers' search, before the index's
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
    length of the rough pose (four unknowns): the pair search (``pair_search``) runs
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
    # Square markers first (``square_search``): where the map has them, their few
    # hypotheses are the strong ones; the index's groups are searched when they give none.
    if motion == 'free':
        search.cut = square_search(index, pixels, check, accepted, start,
                                   SQUARE_SHARE * time_budget_s, centre, diagonal, coarse)
    rank = coarse if mount is not None else RANK_GATE_SHARE * diagonal
    table = detection_table(pixels, rank, centre)
    pairs = None
    if mount is not None:
        pairs = pair_search(index, pixels, mount, check, accepted, start,
                            time_budget_s, max_hypotheses, search.strong, table)
        pairs.verify(None)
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
    if pairs is not None:
        n_hypotheses += pairs.hypotheses
        n_promising += len(pairs.pool.groups)
        tried += pairs.tried
        skipped += pairs.skipped
        search.cut = search.cut or pairs.cut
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
    ``with_twins``) makes the answer ambiguous. On the real darien_stairs tags with every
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
    entry = with_twins(check, map_squares(index.positions), entry)
    if entry.twin:
        return answer('ambiguous', tried=check.full_fits)
    ids = np.where(entry.association >= 0, index.ids[np.maximum(entry.association, 0)], -1)
    return answer('localized', entry.pose, ids.astype(np.int64), check.full_fits)
