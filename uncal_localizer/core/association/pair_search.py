"""
The cold start's planar pair search: ``planar``'s hypotheses ranked and verified best-first.

Planar motion (the mount known): the pair search runs first (``cold_start``). Its
hypotheses come from ``planar`` (two detections imaging two nearby landmarks fix x, y, yaw
and f; no complete stored group is needed); here they are screened and ranked by rough
support (``generation.rough_support``) at finer gates (PAIR_RANK_GATES), merged chunk by
chunk into a ``search.Search`` and verified by the same ``verification.Checker`` as the
five-point hypotheses, which get the time the pair search leaves. ``planar`` stays the
geometry of the pairs (it neither ranks nor verifies); this module ties it to the search.
"""

from dataclasses import dataclass
import time

import numpy as np
from scipy.spatial import cKDTree

from .generation import detection_table, rough_support, SCREEN_LANDMARKS, SCREEN_SLACK
from .index import InvariantIndex, NEARBY_LANDMARKS
from .planar import image_pairs, landmark_pairs, pair_hypotheses, refine_roots
from .search import Search, VERIFY_PER_CHUNK
from .verification import Checker, FIRST_FIT_SLACK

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


def pair_search(index: InvariantIndex, pixels: np.ndarray, mount: np.ndarray,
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
