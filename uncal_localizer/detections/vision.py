"""
Adapter for vision_msgs/msg/Detection2DArray (vision_msgs 4.x, as in ROS 2 Jazzy).

Layout: ``header``, ``detections[]``; each Detection2D has ``header``, ``results[]`` of
ObjectHypothesisWithPose {``hypothesis`` {string class_id, float64 score}, ``pose``
PoseWithCovariance}, ``bbox`` BoundingBox2D {``center`` Pose2D {``position`` Point2D
{x, y}, theta}, size_x, size_y} and ``string id``.

The landmark id is a decimal integer string (surrounding spaces allowed, at most 18
digits so it fits int64) taken from ``results[0].hypothesis.class_id`` (the first
hypothesis; ``id_source='class_id'``) or from ``Detection2D.id`` (``id_source='id'``).
Anything else ('chair', '-3', '', no results) is dropped and counted as an invalid id. The
pixel is the box centre ``bbox.center.position`` (``bbox.center.x/y`` of vision_msgs 3.x
is read too). ``sigmas`` is None.
"""

import re
from typing import Any

import numpy as np

from .apriltag import DEFAULT_MAX_DETECTIONS
from .errors import MalformedMessageError
from .frame import (DetectionFrame, frame_from_candidates, header_stamp_and_frame,
                    require_attr, require_float)

ID_SOURCES = ('class_id', 'id')
_ID_PATTERN = re.compile(r'\s*\+?([0-9]{1,18})\s*')
_WHERE = 'Detection2DArray'


def parse_landmark_id(text: Any) -> int:
    """Return the landmark id in a decimal string, or -1 when it is not one."""
    if not isinstance(text, str):
        return -1
    match = _ID_PATTERN.fullmatch(text)
    return int(match.group(1)) if match else -1


def decode_detection2d(msg: Any, id_source: str = 'class_id', *,
                       max_detections: int = DEFAULT_MAX_DETECTIONS,
                       strict_duplicates: bool = False) -> DetectionFrame:
    """
    Decode a Detection2DArray into one landmark per detection at its box centre.

    ``id_source`` is 'class_id' (results[0].hypothesis.class_id) or 'id' (Detection2D.id).
    Raise MalformedMessageError when the message does not have the structure above, and
    ValueError for an unknown ``id_source``.
    """
    if id_source not in ID_SOURCES:
        raise ValueError(f'id_source must be one of {ID_SOURCES}; got {id_source!r}')
    stamp_ns, frame_id = header_stamp_and_frame(msg, _WHERE)
    detections = require_attr(msg, 'detections', _WHERE)
    if isinstance(detections, (str, bytes)):
        raise MalformedMessageError(f'{_WHERE}.detections is a string; expected a sequence')
    try:
        detections = list(detections)
    except TypeError:
        raise MalformedMessageError(f'{_WHERE}.detections is {type(detections).__name__}; '
                                    f'expected a sequence') from None
    if len(detections) > max_detections:
        raise MalformedMessageError(
            f'{len(detections)} detections exceeds the maximum of {max_detections}')
    ids = np.empty(len(detections), dtype=np.int64)
    pixels = np.empty((len(detections), 2))
    for index, detection in enumerate(detections):
        where = f'{_WHERE}.detections[{index}]'
        ids[index] = parse_landmark_id(_id_text(detection, id_source, where))
        bbox = require_attr(detection, 'bbox', where)
        center = require_attr(bbox, 'center', f'{where}.bbox')
        point = getattr(center, 'position', center)
        what = f'{where}.bbox.center' + ('.position' if point is not center else '')
        pixels[index] = (require_float(require_attr(point, 'x', what), f'{what}.x'),
                         require_float(require_attr(point, 'y', what), f'{what}.y'))
    return frame_from_candidates(stamp_ns, frame_id, ids, pixels, None, valid_id=ids >= 0,
                                 strict_duplicates=strict_duplicates)


def _id_text(detection: Any, id_source: str, where: str) -> Any:
    """Return the raw id string of one detection, or None when it has no hypothesis."""
    if id_source == 'id':
        return require_attr(detection, 'id', where)
    results = require_attr(detection, 'results', where)
    try:
        first = next(iter(results), None)
    except TypeError:
        raise MalformedMessageError(f'{where}.results is {type(results).__name__}; expected '
                                    f'a sequence') from None
    if first is None:
        return None
    hypothesis = require_attr(first, 'hypothesis', f'{where}.results[0]')
    return require_attr(hypothesis, 'class_id', f'{where}.results[0].hypothesis')
