"""
Tag centres computed from their corners: recognised in a frame and left out of the solve.

Detectors publish a tag's centre as the intersection of the diagonals of its four corner
pixels (the image of the square's centre under any homography): the AprilTag library, the
apriltag_ros nodes and this package's detector node (``vision.fiducials``) all do. Such a
centre is a function of the corners, not a measurement: under a pinhole camera it adds no
information, under distortion it is not even the image of the tag's centre, and counting
it adds two spare equations per tag that measure nothing. A frame of two tags and free
internals then estimates its pixel variance from 6 spare equations, not 10; a tag and one
point fit exactly (a zero covariance). Measured on the real sequences in frame mode (see
``core.frame_covariance``).

A centre is recognised from the data, so a detector that measures centres independently
(or the simulator, which adds its own noise to them) keeps them: it is left out only when
its pixel lies within ``DERIVED_TOLERANCE_PX`` of its corners' diagonal intersection. The
map says which landmarks form a tag: ids 10 T (centre) and 10 T + 1..4 (corners, the order of
``maps.landmark_map``) whose centre lies on both diagonals of the corners in the map.
"""

from typing import Optional

import numpy as np

from ..maps.landmark_map import LandmarkMap, TAG_ID_STRIDE, TAG_POINTS

# Float32 pixels round by ~1e-4 px; independent noise of 0.1 px lands this close to the
# diagonal intersection with probability ~1e-4.
DERIVED_TOLERANCE_PX = 1e-3
# A map centre is on a diagonal when within this share of the diagonal's length.
MAP_TOLERANCE = 0.01


def diagonal_centres(corners: np.ndarray) -> np.ndarray:
    """
    Return the (n, 2) intersections of the diagonals of (n, 4, 2) quadrilaterals.

    The image of a planar square's centre under any homography. Where the diagonals are
    (numerically) parallel, which a convex detected quad never has, the corner mean is
    returned instead.
    """
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    points = np.concatenate((corners, np.ones(corners.shape[:2] + (1,))), axis=2)
    first = np.cross(points[:, 0], points[:, 2])
    second = np.cross(points[:, 1], points[:, 3])
    meet = np.cross(first, second)
    good = np.abs(meet[:, 2]) > 1e-9 * np.linalg.norm(meet, axis=1)
    centres = corners.mean(axis=1)
    centres[good] = meet[good, :2] / meet[good, 2:3]
    return centres


def map_tags(landmark_map: LandmarkMap) -> np.ndarray:
    """
    Return the (t, 5) landmark ids (centre, corners 1..4) of the map's tags.

    A tag is five landmarks 10 T + k, k = 0..4, whose centre lies on both diagonals of its
    corners (within ``MAP_TOLERANCE`` of their lengths); other landmarks are no tag.
    """
    ids = np.asarray(landmark_map.ids, dtype=np.int64)
    centres = ids[ids % TAG_ID_STRIDE == 0]
    quintuples = centres[:, None] + np.arange(TAG_POINTS, dtype=np.int64)[None, :]
    index, found = landmark_map.lookup(quintuples.reshape(-1))
    complete = found.reshape(-1, TAG_POINTS).all(axis=1)
    quintuples = quintuples[complete]
    positions = landmark_map.positions[index.reshape(-1, TAG_POINTS)[complete]]
    keep = np.ones(len(quintuples), dtype=bool)
    for first, second in ((1, 3), (2, 4)):
        start, end = positions[:, first], positions[:, second]
        direction = end - start
        length = np.linalg.norm(direction, axis=1)
        offset = np.linalg.norm(np.cross(positions[:, 0] - start, direction), axis=1)
        with np.errstate(divide='ignore', invalid='ignore'):
            keep &= (length > 0.0) & (offset <= MAP_TOLERANCE * length * length)
    return quintuples[keep]


def derived_centres(ids: np.ndarray, pixels: np.ndarray,
                    tags: np.ndarray) -> Optional[np.ndarray]:
    """
    Return the mask of detections to keep (derived centres False), or None to keep all.

    ``ids`` (n,) and ``pixels`` (n, 2) are one frame's matched detections; ``tags`` is
    :func:`map_tags`' table.
    """
    if not len(tags) or not len(ids):
        return None
    order = np.argsort(ids, kind='stable')
    sorted_ids = ids[order]
    where = np.searchsorted(sorted_ids, tags)
    where = np.minimum(where, len(ids) - 1)
    complete = (sorted_ids[where] == tags).all(axis=1)
    if not complete.any():
        return None
    rows = order[where[complete]]
    predicted = diagonal_centres(pixels[rows[:, 1:]])
    derived = np.hypot(*(pixels[rows[:, 0]] - predicted).T) <= DERIVED_TOLERANCE_PX
    if not derived.any():
        return None
    keep = np.ones(len(ids), dtype=bool)
    keep[rows[derived, 0]] = False
    return keep


__all__ = ['DERIVED_TOLERANCE_PX', 'derived_centres', 'diagonal_centres', 'map_tags']
