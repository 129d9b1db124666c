"""
PointCloud2 detections that may carry no landmark id (issue 19's contract).

A point is anonymous when the cloud has no ``id`` field, or its id is -1 in an INT32
field or 0xFFFFFFFF in a UINT32 field (``core.association.contract``). Everything else
follows :mod:`.pointcloud`: the same layout checks and refusals, the same drop policy for
the identified points. Anonymous points with non-finite u/v or a bad sigma are dropped
and counted too.

The node and replay use it when the map has anonymous landmarks
(``localizer_config.detection_decoder``); otherwise :func:`.pointcloud.decode_pointcloud`
reads 0xFFFFFFFF as an id and -1 as an invalid one, as before.
"""

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from .errors import MalformedMessageError
from .frame import DetectionFrame, frame_from_candidates, header_stamp_and_frame, require_attr
from .pointcloud import (_check_layout, _data_bytes, _point_dtype, _points, _uint32,
                         _wanted_fields, DEFAULT_MAX_POINTS, encode_pointcloud)
from ..core.association.contract import anonymous_mask

_WHERE = 'PointCloud2'


@dataclass(frozen=True, eq=False)
class MixedDetections:
    """The identified points as a DetectionFrame and the anonymous ones as pixels."""

    identified: DetectionFrame
    anonymous_pixels: np.ndarray  # (k, 2) float64, finite
    anonymous_sigmas: Optional[np.ndarray]  # (k,) or None when the cloud has no sigma
    dropped_anonymous: int = 0  # anonymous points with bad u/v or sigma


def decode_mixed_pointcloud(msg: Any, *, max_points: int = DEFAULT_MAX_POINTS,
                            strict_duplicates: bool = False) -> MixedDetections:
    """
    Decode a PointCloud2 whose points may be anonymous; refuse a broken layout.

    Raise MalformedMessageError as :func:`.pointcloud.decode_pointcloud` does, except that
    the ``id`` field is optional.
    """
    stamp_ns, frame_id = header_stamp_and_frame(msg, _WHERE)
    height, width = _uint32(msg, 'height'), _uint32(msg, 'width')
    point_step, row_step = _uint32(msg, 'point_step'), _uint32(msg, 'row_step')
    big_endian = require_attr(msg, 'is_bigendian', _WHERE)
    if not isinstance(big_endian, (bool, np.bool_, int, np.integer)) or big_endian not in (0, 1):
        raise MalformedMessageError(f'is_bigendian is {big_endian!r}; expected a bool')
    fields = _wanted_fields(require_attr(msg, 'fields', _WHERE), required=('u', 'v'))
    count = width * height
    if count > max_points:
        raise MalformedMessageError(f'width*height = {width}*{height} = {count} points '
                                    f'exceeds the maximum of {max_points}')
    if count:
        _check_layout(fields, width, point_step, row_step)
    data = _data_bytes(require_attr(msg, 'data', _WHERE))
    if len(data) != height * row_step:
        raise MalformedMessageError(f'data length {len(data)} != height*row_step '
                                    f'{height}*{row_step} = {height * row_step}')
    has_sigma = 'sigma' in fields
    if count == 0:
        ids, pixels = np.zeros(0, np.int64), np.zeros((0, 2))
        sigmas = np.zeros(0) if has_sigma else None
        anonymous = np.zeros(0, bool)
    else:
        points = _points(data, _point_dtype(tuple(sorted(fields.items())), bool(big_endian),
                                            point_step), height, width, point_step, row_step)
        pixels = np.column_stack((points['u'].astype(np.float64),
                                  points['v'].astype(np.float64)))
        sigmas = points['sigma'].astype(np.float64) if has_sigma else None
        if 'id' in fields:
            ids = points['id'].astype(np.int64)
            anonymous = anonymous_mask(points['id'], fields['id'][1])
        else:
            ids = np.full(count, -1, np.int64)
            anonymous = np.ones(count, bool)
    named = ~anonymous
    identified = frame_from_candidates(stamp_ns, frame_id, ids[named], pixels[named],
                                       None if sigmas is None else sigmas[named],
                                       strict_duplicates=strict_duplicates)
    good = anonymous & np.isfinite(pixels).all(axis=1)
    if sigmas is not None:
        with np.errstate(invalid='ignore'):
            good &= np.isfinite(sigmas) & (sigmas > 0.0)
    return MixedDetections(identified, pixels[good].copy(),
                           None if sigmas is None else sigmas[good].copy(),
                           int(np.count_nonzero(anonymous & ~good)))


@dataclass(frozen=True, eq=False)
class _Points:
    """Duck-typed frame for encode_pointcloud: ids may be -1 (anonymous)."""

    stamp_ns: int
    frame_id: str
    ids: np.ndarray
    pixels: np.ndarray
    sigmas: Optional[np.ndarray]


def encode_mixed_pointcloud(detections: MixedDetections, msg_class: Any, field_class: Any,
                            **options: Any) -> Any:
    """
    Build a PointCloud2 of identified and anonymous points (id -1 in the INT32 field).

    As :func:`.pointcloud.encode_pointcloud` (same ``options``); when only one side has
    sigmas, the other's points get sigma 1 px.
    """
    frame = detections.identified
    k = len(detections.anonymous_pixels)
    sigmas = None
    if frame.sigmas is not None or detections.anonymous_sigmas is not None:
        own = frame.sigmas if frame.sigmas is not None else np.ones(len(frame.ids))
        other = (detections.anonymous_sigmas if detections.anonymous_sigmas is not None
                 else np.ones(k))
        sigmas = np.concatenate((own, other))
    points = _Points(frame.stamp_ns, frame.frame_id,
                     np.concatenate((frame.ids, np.full(k, -1, dtype=np.int64))),
                     np.vstack((frame.pixels, detections.anonymous_pixels)), sigmas)
    return encode_pointcloud(points, msg_class, field_class, **options)
