"""
The cold start's square-marker search: ``squares``' hypotheses verified, and their twins.

Under 6-DOF motion the square markers are searched first (``cold_start``): where the map
has them, their few hypotheses are the strong ones. Each image square against each map
square (``squares.square_hypotheses``) gives rough poses from the homography of its five
points (``generation.plane_homographies``, ``plane_pose.ippe_poses``) at Zhang's focal
length and at FOCAL_SHARES, ranked by the detections near the projections of the marker's
SQUARE_NEARBY nearest landmarks and verified by ``verification.Checker``. An accepted pose
whose matches a rigid motion of the map takes onto other landmarks
(``squares.twin_motions``) is verified from the camera moved by it too (``with_twins``):
a twin explaining about as many detections makes the answer ambiguous. ``squares`` stays
the markers' geometry; this module ties it to the search.
"""

import time

import numpy as np
from scipy.spatial import cKDTree

from .generation import FOCAL_SHARES, plane_homographies
from .index import InvariantIndex
from .plane_pose import ippe_poses
from .search import Accepted, AMBIGUITY_SLACK, distinct, RIVAL_SUPPORT_SLACK, TIME_MARGIN
from .squares import image_squares, map_squares, ORDERS, square_hypotheses, twin_motions
from .verification import Checker, FIRST_FIT_SLACK
from ..candidate import Candidate, Intrinsics

# Square markers (``squares``): the rough support of their hypotheses counts the detections
# near the projections of the marker's SQUARE_NEARBY nearest landmarks.
SQUARE_NEARBY = 48
SQUARE_TRIES = 8  # pairings verified per image square no accepted pose explains


def with_twins(check: 'Checker', squares, entry: Accepted) -> Accepted:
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


def square_search(index: InvariantIndex, pixels: np.ndarray, check: 'Checker',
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
        entry = with_twins(check, squares, entry)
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
