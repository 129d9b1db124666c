"""
Rough poses from square landmarks: a tag's (or sticker's) four corners and its centre.

Identical square markers key nothing in the invariants index: the centre lies on both
diagonals, so every five-point invariant of one marker is degenerate, and every marker has
the same shape. But one marker seen in the image fixes a camera up to which map marker it
is, its rotation (four, cyclic) and the focal length: a handful of hypotheses per
marker pair, each a rough pose from the homography of the five points. Landmarks spread
over many small planes (tags on a staircase) leave the index few complete groups to look
up, and these hypotheses are what the cold start then has (``cold_start``; ranked and
verified by ``square_search``).

ROS-free; O(m) to find the map's squares (4 nearest neighbours of each landmark), O(k) the
image's.
"""

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial import cKDTree

# A map square: four landmarks within SIDE_TOLERANCE (share of the side) of a square's
# corners about a fifth, its centre, within PLANE_TOLERANCE of their plane.
SIDE_TOLERANCE = 0.05
PLANE_TOLERANCE = 0.05
# An image square: the centre within CENTRE_TOLERANCE (share of the shorter diagonal)
# of both diagonals of the convex quadrilateral of its four nearest detections.
CENTRE_TOLERANCE = 0.08
MIN_IMAGE_SIDE_PX = 6.0
IMAGE_NEIGHBOURS = 8  # the nearest detections whose fours are tried around each centre
# The eight orders of a square's corners (four rotations, both orientations), centre last:
# a map square's points in the order that meets an image square's corners 0..3 and centre.
ORDERS = np.array([np.concatenate((np.roll(np.arange(4), -k)[::step], [4]))
                   for k in range(4) for step in (1, -1)])


@dataclass(frozen=True)
class MapSquares:
    """``rows`` (s, 5): corners in cyclic order, then the centre; plane frame per square."""

    rows: np.ndarray
    origins: np.ndarray  # (s, 3): the centre
    bases: np.ndarray  # (s, 3, 3): rows e1 (centre -> corner 0), e2, normal = e1 x e2
    coords: np.ndarray  # (s, 5, 2): the five points in that frame


def map_squares(positions: np.ndarray) -> MapSquares:
    """Return the square markers of the map (none for landmarks that are not squares)."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    empty = MapSquares(np.zeros((0, 5), np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                       np.zeros((0, 5, 2)))
    if len(positions) < 5:
        return empty
    _, near = cKDTree(positions).query(positions, k=5)
    corners = positions[near[:, 1:]] - positions[:, None, :]  # (m, 4, 3)
    radius = np.linalg.norm(corners, axis=2)
    low = radius.min(axis=1)
    keep = (low > 0.0) & (radius.max(axis=1) <= (1.0 + SIDE_TOLERANCE) * low)
    axis = corners[:, 0] / np.maximum(radius[:, :1], 1e-300)
    normal = np.cross(corners[:, 0], corners[:, 1])
    weak = np.linalg.norm(normal, axis=1) < 1e-9 * np.maximum(low, 1e-300) ** 2
    normal[weak] = np.cross(corners[weak, 0], corners[weak, 2])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    flat = np.abs(np.einsum('mkj,mj->mk', corners, normal)).max(axis=1)
    keep &= flat <= PLANE_TOLERANCE * radius.mean(axis=1)
    other = np.cross(normal, axis)
    angles = np.arctan2(np.einsum('mkj,mj->mk', corners, other),
                        np.einsum('mkj,mj->mk', corners, axis))
    order = np.argsort(angles, axis=1)
    sorted_angles = np.take_along_axis(angles, order, axis=1)
    steps = np.diff(np.concatenate((sorted_angles, sorted_angles[:, :1] + 2 * np.pi),
                                   axis=1), axis=1)
    keep &= np.abs(steps - 0.5 * np.pi).max(axis=1) <= 2.0 * SIDE_TOLERANCE
    centres = np.flatnonzero(keep)
    if not len(centres):
        return empty
    members = np.concatenate((np.take_along_axis(near[centres, 1:], order[centres], axis=1),
                              centres[:, None]), axis=1)
    bases = np.stack((axis[centres], other[centres], normal[centres]), axis=1)
    local = positions[members] - positions[centres][:, None, :]
    coords = np.einsum('skj,sij->ski', local, bases[:, :2])
    return MapSquares(members.astype(np.int64), positions[centres], bases, coords)


def image_squares(pixels: np.ndarray, neighbours: int = IMAGE_NEIGHBOURS) -> np.ndarray:
    """
    Return (q, 5) rows of detections forming a square seen in perspective: corners, centre.

    A detection is a centre when four of its ``neighbours`` nearest detections form a
    convex quadrilateral whose diagonals both pass within CENTRE_TOLERANCE of it (the
    projective property of a square's centre); the tightest such four, corners in the
    order of their angle about it.
    """
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    if len(pixels) < 5:
        return np.zeros((0, 5), np.int64)
    k = min(neighbours, len(pixels) - 1)
    _, near = cKDTree(pixels).query(pixels, k=k + 1)
    subsets = np.array(list(combinations(range(k), 4)), dtype=np.int64)
    found = []
    for centre, others in zip(range(len(pixels)), near[:, 1:]):
        offsets = pixels[others] - pixels[centre]
        angle = np.arctan2(offsets[:, 1], offsets[:, 0])
        pick = others[subsets]  # (c, 4)
        order = np.argsort(angle[subsets], axis=1)
        pick = np.take_along_axis(pick, order, axis=1)
        quad = pixels[pick] - pixels[centre]  # (c, 4, 2), centre at the origin
        first, second = quad[:, 2] - quad[:, 0], quad[:, 3] - quad[:, 1]
        lengths = np.stack((np.linalg.norm(first, axis=1), np.linalg.norm(second, axis=1)))
        shorter = lengths.min(axis=0)
        with np.errstate(divide='ignore', invalid='ignore'):
            # Distance of the centre (the origin) from each diagonal: |d x p| / |d|.
            off = np.maximum(
                np.abs(first[:, 0] * quad[:, 0, 1] - first[:, 1] * quad[:, 0, 0]) / lengths[0],
                np.abs(second[:, 0] * quad[:, 1, 1] - second[:, 1] * quad[:, 1, 0])
                / lengths[1]) / shorter
        edges = np.roll(quad, -1, axis=1) - quad
        nxt = np.roll(edges, -1, axis=1)
        turns = edges[:, :, 0] * nxt[:, :, 1] - edges[:, :, 1] * nxt[:, :, 0]
        convex = np.all(turns > 0.0, axis=1) | np.all(turns < 0.0, axis=1)
        good = convex & (shorter >= MIN_IMAGE_SIDE_PX) & (off <= CENTRE_TOLERANCE)
        if good.any():
            # The tightest such four: a marker's own corners are nearer its centre than
            # the corners of its neighbours that happen to pass the diagonal test too.
            spread = np.linalg.norm(quad, axis=2).sum(axis=1)
            best = np.flatnonzero(good)[np.argmin(spread[good])]
            found.append(np.concatenate((pick[best], [centre])))
    return np.array(found, np.int64).reshape(-1, 5)


def square_hypotheses(squares: MapSquares, image: np.ndarray) -> tuple:
    """
    Return (image rows (h, 5), map square (h,), plane coords (h, 5, 2)) of every pairing.

    Each image square against each map square in its four cyclic rotations and both
    orientations (ORDERS; the pose's depth test drops the one seen from behind). The
    image square of pairing i is ``i // (8 s)`` for s map squares.
    """
    if not len(squares.rows) or not len(image):
        return np.zeros((0, 5), np.int64), np.zeros(0, np.int64), np.zeros((0, 5, 2))
    q, s, t = len(image), len(squares.rows), len(ORDERS)
    rows = np.repeat(image, s * t, axis=0)
    which = np.tile(np.repeat(np.arange(s), t), q)
    order = np.tile(ORDERS, (q * s, 1))
    coords = squares.coords[which[:, None], order]
    return rows, which, coords


def _kabsch(source: np.ndarray, target: np.ndarray) -> tuple:
    """Return (R, t, RMS) of the rigid motion taking (k, 3) ``source`` onto ``target``."""
    a, b = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - a).T @ (target - b))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    moved = (source - a) @ rotation.T + b
    rms = float(np.sqrt(np.mean(np.sum((moved - target) ** 2, axis=1))))
    return rotation, b - rotation @ a, rms


def twin_motions(positions: np.ndarray, squares: MapSquares,
                 association: np.ndarray) -> list:
    """
    Return rigid motions (R, t) of the map taking the matched landmarks onto others.

    A motion takes one matched square onto another square (four rotations, within a
    tenth of its size) and every matched landmark to within half a square's size of a
    distinct landmark, not the same set: a row of identical tags (or any repeated layout)
    has them. The camera composed with T^-1 is where its twin pose would be; the cold
    start verifies from there whether those landmarks explain the detections as well.
    """
    landmarks = association[association >= 0]
    if not len(squares.rows) or len(landmarks) < 5:
        return []
    inside = np.isin(squares.rows, landmarks).all(axis=1)
    tree = cKDTree(positions)
    found = []
    for a in np.flatnonzero(inside)[:3]:
        size = np.linalg.norm(positions[squares.rows[a, 0]] - positions[squares.rows[a, 4]])
        for b in range(len(squares.rows)):
            if b == a:
                continue
            for shift in range(4):
                target = squares.rows[b, np.concatenate((np.roll(np.arange(4), -shift), [4]))]
                rotation, translation, rms = _kabsch(positions[squares.rows[a]],
                                                     positions[target])
                if rms > 0.1 * size:
                    continue
                distance, twin = tree.query(positions[landmarks] @ rotation.T + translation)
                if distance.max() > 0.5 * size or len(set(twin.tolist())) < len(twin) or \
                        set(twin.tolist()) == set(landmarks.tolist()):
                    continue
                found.append((rotation, translation))
    return found
