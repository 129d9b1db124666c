"""
The cold start's best-first search: the pool of hypotheses, the accepted poses, the order.

Hypotheses of every source (the index's five-point groups, ``generation``; planar motion's
pairs, ``pair_search``) are the columns of a ``Pool``, ranked by rough support (ties keep
the generation order; ``join`` concatenates a chunk's parts). ``Search`` merges each
chunk into its pool and verifies the best unverified hypotheses with the checker it is
given (``verification.Checker``), keeping the accepted poses (``Accepted``): a pose that
associates the detections as an accepted one does (not ``distinct``) replaces it when it
explains more.

The search's rules live here, and ``cold_start``, ``pair_search``, ``square_search`` and
``verification`` take them from here: RIVAL_SUPPORT_SLACK (which hypotheses are still
verified after a pose is accepted), VERIFY_PER_CHUNK and EARLY_EXIT_MARGIN (a strong pose
ends the generation; a weaker one is published only when no limit cut the search short),
PLANAR_EARLY_EXIT_MARGIN, TIME_MARGIN and AMBIGUITY_SLACK (two accepted poses this close
in support make the answer ambiguous).
"""

from dataclasses import dataclass
import time
from typing import Optional

import numpy as np

from ..candidate import Candidate, Intrinsics
from ..pose import PoseEstimate

AMBIGUITY_SLACK = 1
# After a pose is accepted, hypotheses of rough support at least its own minus this are
# still verified (a symmetric twin's rough support is as high).
RIVAL_SUPPORT_SLACK = 2
# While image groups are still being generated, this many of the best unverified
# hypotheses are verified after each chunk; a pose explaining min_inliers +
# EARLY_EXIT_MARGIN detections ends the generation (``Search``). Wrong poses that pass
# the verification explain few detections beyond min_inliers (bench pools: 9 or 10 of
# 16, true ones 11-12): they never end it, and are not published when a limit cut the
# search short.
VERIFY_PER_CHUNK = 8
# No chunk or verification starts unless TIME_MARGIN x the longest one so far still fits
# in the budget: on this shared machine one operation can take twice its usual time.
TIME_MARGIN = 1.5
EARLY_EXIT_MARGIN = 2
# Planar motion ends it one detection later: a wrong pose explaining 11 (seed 20, M = 100,
# frame 25: a clutter detection matched to a landmark whose detection lay 75 px away,
# absorbed by the free internals, 0.21 m off with a 0.02 m std) ended the search before
# the true pose explaining 12 made it ambiguous. A search the budget cuts still publishes
# from EARLY_EXIT_MARGIN (``localize_anonymous``): at M = 1,000 refusing those cost 10 of
# 120 true poses (seeds 20-22).
PLANAR_EARLY_EXIT_MARGIN = 3


@dataclass
class Accepted:
    """
    A pose the verification accepted and the association it makes (``Checker.verify``).

    What the search keeps of each accepted pose: its support decides which of two poses
    that associate alike is kept, and whether two that do not make the answer ambiguous
    (AMBIGUITY_SLACK); ``twin`` makes it ambiguous by itself.
    """

    pose: PoseEstimate
    association: np.ndarray  # (n,) map index or -1
    twin: bool = False  # a twin pose explains as many (``twin_motions``, ``square_search``)

    @property
    def support(self) -> int:
        """Return how many detections the pose explains (matched to a landmark)."""
        return int(np.count_nonzero(self.association >= 0))


def distinct(a: np.ndarray, b: np.ndarray) -> bool:
    """
    Say whether two associations differ on at least 3 commonly matched detections.

    Two accepted poses that do not are one pose found twice (the search keeps the one
    explaining more); two that do are rivals, which make the answer ambiguous.
    """
    both = (a >= 0) & (b >= 0)
    differ = np.count_nonzero(both & (a != b))
    only = np.count_nonzero((a >= 0) != (b >= 0))
    return differ >= 3 or (differ + only >= 3 and differ > 0)


@dataclass(frozen=True)
class Pool:
    """
    The promising hypotheses of all image groups generated, best rough support first.

    Columns rather than one object a hypothesis: ``Search.add`` merges a chunk's and
    re-ranks the whole pool with one stable sort.
    """

    hypotheses: int  # generated (before the rough-support cut)
    source: np.ndarray  # (h,) ordered image row
    groups: np.ndarray  # (h,) map group
    support: np.ndarray  # (h,) detections the rough pose explains
    focal: np.ndarray  # (h,) the rough pose's focal length
    rotation: np.ndarray  # (h, 3, 3)
    translation: np.ndarray  # (h, 3)


def join(parts: list) -> tuple:
    """
    Return the columns of ``parts`` concatenated (empty columns when there are none).

    ``parts``: (source, group, support, focal, rotation, translation) column tuples, as
    ``generation.generate_chunk`` returns them: the columns of a ``Pool``.
    """
    if not parts:
        return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                np.zeros(0), np.zeros((0, 3, 3)), np.zeros((0, 3)))
    return tuple(np.concatenate(column) for column in zip(*parts))


class Search:
    """
    The growing pool of promising hypotheses and its best-first verification.

    ``add`` merges a chunk's hypotheses (ranked by rough support; ties keep the
    generation order), ``verify`` verifies the best unverified ones. A hypothesis
    already explained by an accepted pose is skipped. After the first accepted pose,
    only hypotheses of rough support within RIVAL_SUPPORT_SLACK of its own are still
    verified (the bar), and an accepted pose explaining at least ``strong`` detections
    stops the generation of further image groups (``stop_generating``): a symmetric
    twin of that pose, the one hypothesis that could make the frame ambiguous, comes
    from the same image group - the map symmetry that maps the pose's landmarks onto the
    twin's keeps every key, so the image group that matched the pose's landmarks matched
    the twin's in the same lookup, with the same rough support - and is therefore already
    in the pool above the bar. No operation starts that the time budget has no room for
    (TIME_MARGIN x the longest verification, or chunk, so far).
    """

    def __init__(self, index, keys, check, accepted, start, budget, max_tried, strong):
        self.index, self.keys, self.check, self.accepted = index, keys, check, accepted
        self.start, self.budget, self.max_tried, self.strong = start, budget, max_tried, strong
        self.hypotheses = 0
        self.pool = Pool(0, *join([]))
        self.done = np.zeros(0, bool)  # verified (or skipped) per pool row
        self.tried = self.skipped = 0
        self.bar = None
        self.longest = 0.0  # seconds of the longest verification so far
        self.verifying = 0.0  # seconds spent verifying
        self.chunk = 0.0  # seconds of the longest chunk generated so far
        self.finished = False  # the bar or a limit ended the verification
        self.cut = False  # a limit (time, max_tried) left hypotheses unverified

    def stop_generating(self, seconds: float) -> bool:
        """
        Say whether no further image groups are to be generated.

        ``seconds``: the generation's share of the budget, counted without the time the
        verifications between chunks took (they are the final phase's, done early).
        """
        now = time.perf_counter() - self.start
        if (self.finished or now - self.verifying > seconds
                or now + TIME_MARGIN * self.chunk > self.budget):
            return True
        return any(self.ends(a) for a in self.accepted)

    def ends(self, accepted: Accepted) -> bool:
        """Say whether an accepted pose ends the search: strong, its chi^2 not suspect."""
        return accepted.support >= self.strong and not self.check.suspect(accepted)

    def add(self, count: int, parts: list) -> None:
        """Merge a chunk's hypotheses into the ranked pool."""
        self.hypotheses += count
        new = join(parts)
        if not len(new[0]):
            return
        old = (self.pool.source, self.pool.groups, self.pool.support, self.pool.focal,
               self.pool.rotation, self.pool.translation)
        joined = [np.concatenate(pair) for pair in zip(old, new)]
        done = np.concatenate((self.done, np.zeros(len(new[0]), bool)))
        # Old rows first in the concatenation: a stable sort keeps the generation order.
        order = np.argsort(-joined[2], kind='stable')
        self.pool = Pool(self.hypotheses, *(column[order] for column in joined))
        self.done = done[order]

    def verify(self, count: Optional[int]) -> None:
        """Verify up to ``count`` (None: all) of the best unverified hypotheses."""
        index, keys, pool = self.index, self.keys, self.pool
        for number in np.flatnonzero(~self.done):
            if self.finished or count is not None and count <= 0:
                return
            now = time.perf_counter() - self.start
            if self.tried >= self.max_tried or now + TIME_MARGIN * self.longest > self.budget:
                self.finished = self.cut = True
                return
            if self.bar is not None and pool.support[number] < self.bar:
                if count is None:
                    self.finished = True
                return  # (while generating, better hypotheses may still come)
            self.done[number] = True
            det_rows, group = keys.rows[pool.source[number]], pool.groups[number]
            members = index.groups[group]
            if any(np.array_equal(a.association[det_rows], members) for a in self.accepted):
                self.skipped += 1
                continue
            self.tried += 1
            if count is not None:
                count -= 1
            f = float(pool.focal[number])
            centre = self.check.centre
            began = time.perf_counter()
            entry = self.check.verify(Candidate(pool.rotation[number],
                                                pool.translation[number],
                                                Intrinsics(f, f, centre[0], centre[1])))
            took = time.perf_counter() - began
            self.longest = max(self.longest, took)
            self.verifying += took
            if entry is None:
                continue
            if self.bar is None and not self.check.suspect(entry):
                self.bar = pool.support[number] - RIVAL_SUPPORT_SLACK
            same = [i for i, a in enumerate(self.accepted)
                    if not distinct(a.association, entry.association)]
            if same:
                if entry.support > self.accepted[same[0]].support:
                    self.accepted[same[0]] = entry
            else:
                self.accepted.append(entry)
