"""
Adapter for apriltag_msgs/msg/AprilTagDetectionArray (christianrauch/apriltag_ros, ROS 2).

Jazzy's apriltag_msgs 2.0.x: ``std_msgs/Header header``, ``AprilTagDetection[] detections``;
each detection has ``string family``, ``int32 id``, ``int32 hamming``, ``float32
goodness``, ``float32 decision_margin``, ``Point centre``, ``Point[4] corners`` (Point is
apriltag_msgs/Point: float64 x, y, pixels) and ``float64[9] homography``. The older
layout with ``float64[2] centre`` and ``float64[8] corners`` is read as well.

Tag T yields landmarks 10*T + k (see uncal_localizer.maps.landmark_map): k = 0 the centre and
k = 1..4 the top-left, top-right, bottom-right and bottom-left corners. The AprilTag
library lists corners counter-clockwise in the image from the bottom-left (p[0] bottom-left,
p[1] bottom-right, p[2] top-right, p[3] top-left, for an upright tag), so message corner
i becomes k = 4 - i. Detector sigmas are unknown: ``sigmas`` is None.
"""

from typing import Any, Iterable, Optional, Union

import numpy as np

from .errors import MalformedMessageError
from .frame import (DetectionFrame, frame_from_candidates, header_stamp_and_frame,
                    require_attr, require_float, require_int)
from ..maps.landmark_map import tag_landmark_ids, TAG_POINTS

# Message corner i (AprilTag order) -> row of the (5, 2) per-tag block, k = 4 - i.
_CORNER_ROWS = (4, 3, 2, 1)
_WHERE = 'AprilTagDetectionArray'
_MAX_TAG_ID = 2 ** 31 - 1

# More detections than this in one image is a broken publisher, not a scene.
DEFAULT_MAX_DETECTIONS = 10_000


def normalise_family(family: str) -> str:
    """Return a tag family name without the optional 'tag' prefix, lower case ('36h11')."""
    name = family.strip().lower()
    return name[3:] if name.startswith('tag') else name


def decode_apriltag(msg: Any, family: Optional[Union[str, Iterable[str]]] = None, *,
                    max_detections: int = DEFAULT_MAX_DETECTIONS,
                    strict_duplicates: bool = False) -> DetectionFrame:
    """
    Decode an AprilTagDetectionArray into 5 landmarks per tag (centre, then corners 1..4).

    ``family`` (a name or several; 'tag36h11' and '36h11' are the same) keeps only those
    families; the others count as dropped_filtered. Negative tag ids are dropped as invalid
    ids; a tag seen twice drops all its copies (duplicate ids). Raise MalformedMessageError
    when the message does not have the structure above.
    """
    stamp_ns, frame_id = header_stamp_and_frame(msg, _WHERE)
    wanted = None
    if family is not None:
        names = [family] if isinstance(family, str) else list(family)
        wanted = {normalise_family(name) for name in names}
    detections = _sequence(require_attr(msg, 'detections', _WHERE), f'{_WHERE}.detections')
    if len(detections) > max_detections:
        raise MalformedMessageError(
            f'{len(detections)} detections exceeds the maximum of {max_detections}')
    tag_ids, blocks, filtered = [], [], 0
    for index, detection in enumerate(detections):
        where = f'{_WHERE}.detections[{index}]'
        name = require_attr(detection, 'family', where)
        if not isinstance(name, str):
            raise MalformedMessageError(f'{where}.family is {name!r}; expected a str')
        tag_id = require_int(require_attr(detection, 'id', where), f'{where}.id',
                             -2 ** 31, _MAX_TAG_ID)
        block = np.empty((TAG_POINTS, 2))
        block[0] = _point(require_attr(detection, 'centre', where), f'{where}.centre')
        for i, corner in enumerate(_corners(require_attr(detection, 'corners', where),
                                            f'{where}.corners')):
            block[_CORNER_ROWS[i]] = corner
        if wanted is not None and normalise_family(name) not in wanted:
            filtered += TAG_POINTS
            continue
        tag_ids.append(tag_id)
        blocks.append(block)
    valid = np.repeat(np.asarray(tag_ids, dtype=np.int64) >= 0, TAG_POINTS)
    ids = tag_landmark_ids([max(t, 0) for t in tag_ids]).reshape(-1)
    pixels = np.concatenate(blocks) if blocks else np.zeros((0, 2))
    return frame_from_candidates(stamp_ns, frame_id, ids, pixels, None, valid_id=valid,
                                 dropped_filtered=filtered,
                                 strict_duplicates=strict_duplicates)


def _sequence(values: Any, what: str) -> list:
    """Return a message sequence field as a list, refusing non-sequences."""
    if isinstance(values, (str, bytes)):
        raise MalformedMessageError(f'{what} is a string; expected a sequence')
    try:
        return list(values)
    except TypeError:
        raise MalformedMessageError(
            f'{what} is {type(values).__name__}; expected a sequence') from None


def _point(value: Any, what: str) -> tuple:
    """Return (x, y) of an apriltag_msgs/Point, or of a float64[2] (older layout)."""
    if hasattr(value, 'x') and hasattr(value, 'y'):
        return require_float(value.x, f'{what}.x'), require_float(value.y, f'{what}.y')
    values = _sequence(value, what)
    if len(values) != 2:
        raise MalformedMessageError(f'{what} has {len(values)} values; expected x, y')
    return require_float(values[0], f'{what}[0]'), require_float(values[1], f'{what}[1]')


def _corners(value: Any, what: str) -> list:
    """Return the four corners as (x, y): Point[4], or float64[8] of the older layout."""
    values = _sequence(value, what)
    if len(values) == 8 and not any(hasattr(v, 'x') for v in values):
        return [_point(values[2 * i:2 * i + 2], f'{what}[{2 * i}:{2 * i + 2}]')
                for i in range(4)]
    if len(values) != 4:
        raise MalformedMessageError(f'{what} has {len(values)} entries; expected 4 corners')
    return [_point(corner, f'{what}[{i}]') for i, corner in enumerate(values)]
