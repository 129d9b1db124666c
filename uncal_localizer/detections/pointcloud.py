"""
The node's native input: sensor_msgs/msg/PointCloud2 with one point per landmark.

Contract (what :func:`decode_pointcloud` accepts):

* field ``id``: INT32 (5) or UINT32 (6), the landmark id (negative ids are dropped);
* fields ``u``, ``v``: FLOAT32 (7) or FLOAT64 (8), the pixel, u right and v down, in the
  image whose frame is ``header.frame_id``;
* optional field ``sigma``: FLOAT32 or FLOAT64, the pixel standard deviation (> 0);
* every such field has ``count`` 1 and fits inside ``point_step``; they do not overlap;
* any other field is ignored; ``is_bigendian``, ``point_step``, ``row_step`` (row padding
  allowed), ``width`` x ``height`` and the field offsets are honoured;
* ``len(data) == height * row_step`` and ``row_step >= width * point_step``.

What :func:`encode_pointcloud` writes: height 1, little-endian unless asked, ``id`` INT32 at
offset 0, then ``u``, ``v`` (and ``sigma`` if the frame has sigmas) as FLOAT64 at offsets
8, 16, 24 (point_step 24 or 32, 4 pad bytes after the id keep doubles aligned), or as
FLOAT32 at offsets 4, 8, 12 (point_step 12 or 16) with ``float_datatype=FLOAT32``.
FLOAT64 is the default so that encode -> decode returns the pixels bit for bit.

Decoding is vectorised: one structured numpy dtype is built from the fields and laid over
``msg.data`` (bytes, array.array('B') from rclpy, or the np.ndarray rosbags gives).
"""

import array
import dataclasses
from dataclasses import dataclass
import functools
from typing import Any, NamedTuple, Optional, Tuple

import numpy as np

from .errors import MalformedMessageError
from .frame import (DetectionFrame, frame_from_candidates, header_stamp_and_frame,
                    NANOSECONDS_PER_SECOND, require_attr, require_int)

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPE_NAMES = {INT8: 'INT8', UINT8: 'UINT8', INT16: 'INT16', UINT16: 'UINT16',
                  INT32: 'INT32', UINT32: 'UINT32', FLOAT32: 'FLOAT32', FLOAT64: 'FLOAT64'}
_NUMPY_CODES = {INT8: 'i1', UINT8: 'u1', INT16: 'i2', UINT16: 'u2', INT32: 'i4',
                UINT32: 'u4', FLOAT32: 'f4', FLOAT64: 'f8'}
_ACCEPTED = {'id': (INT32, UINT32), 'u': (FLOAT32, FLOAT64), 'v': (FLOAT32, FLOAT64),
             'sigma': (FLOAT32, FLOAT64)}
_REQUIRED = ('id', 'u', 'v')
_UINT32_MAX = 2 ** 32 - 1
_WHERE = 'PointCloud2'

# A camera image holds a few hundred landmarks at most; far more is a broken publisher.
DEFAULT_MAX_POINTS = 100_000


def decode_pointcloud(msg: Any, *, max_points: int = DEFAULT_MAX_POINTS,
                      strict_duplicates: bool = False) -> DetectionFrame:
    """
    Decode a PointCloud2 in the contract above into a DetectionFrame.

    Raise MalformedMessageError when the layout breaks the contract (missing or mistyped
    field, short data, more than ``max_points`` points, ...). Non-finite u/v/sigma,
    non-positive sigma, negative and duplicate ids drop points and are counted instead.

    A message whose attributes all have the plain types rosbags and rclpy give (int, str,
    bool, a list of fields, bytes-like data) and whose layout was seen before takes a
    short path (:func:`plain_cloud`); anything else, and every refusal, goes through
    :func:`_decode_checked`, which checks one attribute after the other and says what is
    wrong. Both accept exactly the same messages and return the same frames.
    """
    plain = plain_cloud(msg, max_points)
    if plain is None:
        return _decode_checked(msg, max_points, strict_duplicates)
    ids, pixels, sigmas = read_points(plain.layout, plain.data)
    return frame_from_candidates(plain.stamp_ns, plain.frame_id, ids, pixels, sigmas,
                                 strict_duplicates=strict_duplicates)


def _decode_checked(msg: Any, max_points: int, strict_duplicates: bool) -> DetectionFrame:
    """Decode ``msg`` checking every attribute in turn; refuse with a precise message."""
    stamp_ns, frame_id = header_stamp_and_frame(msg, _WHERE)
    height = _uint32(msg, 'height')
    width = _uint32(msg, 'width')
    point_step = _uint32(msg, 'point_step')
    row_step = _uint32(msg, 'row_step')
    big_endian = require_attr(msg, 'is_bigendian', _WHERE)
    if not isinstance(big_endian, (bool, np.bool_, int, np.integer)) or big_endian not in (0, 1):
        raise MalformedMessageError(f'is_bigendian is {big_endian!r}; expected a bool')
    fields = _wanted_fields(require_attr(msg, 'fields', _WHERE))
    count = width * height
    if count > max_points:
        raise MalformedMessageError(
            f'width*height = {width}*{height} = {count} points exceeds the maximum of '
            f'{max_points}')
    if count:
        _check_layout(fields, width, point_step, row_step)
    data = _data_bytes(require_attr(msg, 'data', _WHERE))
    expected = height * row_step
    if len(data) != expected:
        relation = '<' if len(data) < expected else '>'
        detail = (f'width*height*point_step {expected}' if row_step == width * point_step
                  else f'height*row_step {height}*{row_step} = {expected}')
        raise MalformedMessageError(f'data length {len(data)} {relation} {detail}')
    if count == 0:
        empty_sigmas = np.zeros(0) if 'sigma' in fields else None
        return frame_from_candidates(stamp_ns, frame_id, np.zeros(0, np.int64),
                                     np.zeros((0, 2)), empty_sigmas,
                                     strict_duplicates=strict_duplicates)
    dtype = _point_dtype(tuple(sorted(fields.items())), bool(big_endian), point_step)
    points = _points(data, dtype, height, width, point_step, row_step)
    ids = points['id'].astype(np.int64)
    pixels = np.column_stack((points['u'].astype(np.float64), points['v'].astype(np.float64)))
    sigmas = points['sigma'].astype(np.float64) if 'sigma' in fields else None
    return frame_from_candidates(stamp_ns, frame_id, ids, pixels, sigmas,
                                 strict_duplicates=strict_duplicates)


class _Field(NamedTuple):
    """A PointField's four attributes, as the layout cache keys and checks them."""

    name: str
    offset: int
    datatype: int
    count: int


@dataclass(frozen=True)
class _Layout:
    """A point layout that passed every field and layout check, ready to read points."""

    dtype: np.dtype  # fields id, then uv (float (2,)) or u and v, then sigma if present
    paired: bool  # u and v are adjacent and of one type: read as one (n, 2) field 'uv'
    has_sigma: bool


class PlainCloud(NamedTuple):
    """A plainly typed, valid message's stamp, frame, uint8 data and checked layout."""

    stamp_ns: int
    frame_id: str
    data: np.ndarray
    layout: 'CloudLayout'


class CloudLayout(NamedTuple):
    """A point layout that passed every check, with the size the data must have."""

    fields: '_Layout'
    height: int
    width: int
    point_step: int
    row_step: int


def plain_cloud(msg: Any, max_points: int = DEFAULT_MAX_POINTS) -> Optional[PlainCloud]:
    """
    Return the stamp, frame_id, data and layout of a plainly typed, valid message.

    Return None, to have :func:`_decode_checked` decide and explain, when an attribute is
    missing or not of the exact type rosbags and rclpy produce (int, str, bool, a list of
    fields, bytes / array('B') / a 1-D uint8 ndarray), or when any check fails: the header
    ranges, ``0 < width*height <= max_points``, the fields and their layout (checked once
    per distinct layout by :func:`_fast_layout`, with the checked path's own functions),
    ``row_step`` and the data length. Empty clouds take the checked path too.
    """
    try:
        header = msg.header
        stamp = header.stamp
        sec, nanosec, frame_id = stamp.sec, stamp.nanosec, header.frame_id
        height, width, point_step, row_step = (msg.height, msg.width, msg.point_step,
                                               msg.row_step)
        big_endian, fields, data = msg.is_bigendian, msg.fields, msg.data
    except Exception:  # whatever an attribute raises, the checked path raises it again
        return None
    if not (type(sec) is int and type(nanosec) is int and type(frame_id) is str
            and type(height) is int and type(width) is int and type(point_step) is int
            and type(row_step) is int and type(big_endian) is bool
            and type(fields) in (list, tuple)):
        return None
    if not (-2 ** 31 <= sec < 2 ** 31 and 0 <= nanosec < NANOSECONDS_PER_SECOND
            and 0 <= height <= _UINT32_MAX and 0 <= width <= _UINT32_MAX
            and 0 <= point_step <= _UINT32_MAX and 0 <= row_step <= _UINT32_MAX):
        return None
    count = width * height
    if not 0 < count <= max_points or row_step < width * point_step:
        return None
    key = []
    for field in fields:
        try:
            entry = _Field(field.name, field.offset, field.datatype, field.count)
        except Exception:  # as above
            return None
        if not (type(entry.name) is str and type(entry.offset) is int
                and type(entry.datatype) is int and type(entry.count) is int):
            return None
        key.append(entry)
    layout = _fast_layout(tuple(key), point_step, big_endian)
    if layout is None:
        return None
    if type(data) is np.ndarray:
        if data.dtype != np.uint8 or data.ndim != 1:
            return None
    elif type(data) is bytes or (type(data) is array.array and data.typecode == 'B'):
        data = np.frombuffer(data, dtype=np.uint8)
    else:
        return None
    if len(data) != height * row_step:
        return None
    return PlainCloud(sec * NANOSECONDS_PER_SECOND + nanosec, frame_id, data,
                      CloudLayout(layout, height, width, point_step, row_step))


def read_points(layout: CloudLayout, data: np.ndarray) -> tuple:
    """Return (ids, pixels, sigmas or None) of uint8 ``data`` of ``layout``'s size."""
    fields = layout.fields
    points = _points(data, fields.dtype, layout.height, layout.width, layout.point_step,
                     layout.row_step)
    if fields.paired:
        pixels = points['uv']
    else:
        pixels = np.column_stack((points['u'], points['v']))
    # Views where the types already match: frame_from_candidates copies what it keeps.
    return (np.asarray(points['id'], dtype=np.int64), np.asarray(pixels, dtype=np.float64),
            np.asarray(points['sigma'], dtype=np.float64) if fields.has_sigma else None)


@functools.lru_cache(maxsize=64)
def _fast_layout(fields: Tuple[_Field, ...], point_step: int,
                 big_endian: bool) -> Optional[_Layout]:
    """
    Check a layout with the checked path's functions; return how to read it, or None.

    Cached (publishers keep one layout; the key holds every value the checks read, all of
    exact types, so a hit implies the checks pass). A refusal is cached as None, which
    only sends the message to the checked path again.
    """
    try:
        wanted = _wanted_fields(fields)
        _check_layout(wanted, 0, point_step, 0)
    except MalformedMessageError:
        return None
    order = '>' if big_endian else '<'
    (u_offset, u_type), (v_offset, v_type) = wanted['u'], wanted['v']
    paired = u_type == v_type and v_offset == u_offset + np.dtype(_NUMPY_CODES[u_type]).itemsize
    names, formats, offsets = ['id'], [order + _NUMPY_CODES[wanted['id'][1]]], [wanted['id'][0]]
    if paired:
        names.append('uv')
        formats.append((order + _NUMPY_CODES[u_type], (2,)))
        offsets.append(u_offset)
    else:
        names += ['u', 'v']
        formats += [order + _NUMPY_CODES[u_type], order + _NUMPY_CODES[v_type]]
        offsets += [u_offset, v_offset]
    if 'sigma' in wanted:
        names.append('sigma')
        formats.append(order + _NUMPY_CODES[wanted['sigma'][1]])
        offsets.append(wanted['sigma'][0])
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                      'itemsize': point_step})
    return _Layout(dtype, paired, 'sigma' in wanted)


def _points(data: np.ndarray, dtype: np.dtype, height: int, width: int, point_step: int,
            row_step: int) -> np.ndarray:
    """Return the (width*height,) structured view (or copy, with row padding) of the points."""
    if height == 1 and row_step == width * point_step and data.flags.c_contiguous:
        return data.view(dtype)
    rows = data.reshape(height, row_step)[:, :width * point_step]
    return np.ascontiguousarray(rows).view(dtype).reshape(width * height)


@functools.lru_cache(maxsize=64)
def _point_dtype(fields: tuple, big_endian: bool, point_step: int) -> np.dtype:
    """Return (cached: publishers keep one layout) the structured dtype of one point."""
    order = '>' if big_endian else '<'
    return np.dtype({'names': [name for name, _ in fields],
                     'formats': [order + _NUMPY_CODES[datatype] for _, (_, datatype) in fields],
                     'offsets': [offset for _, (offset, _) in fields], 'itemsize': point_step})


def pointcloud_layout(has_sigma: bool, float_datatype: int = FLOAT64) -> tuple:
    """Return ((name, offset, datatype), ...) and point_step of the layout encode writes."""
    if float_datatype == FLOAT64:
        offsets, point_step = (8, 16, 24), 24
    elif float_datatype == FLOAT32:
        offsets, point_step = (4, 8, 12), 12
    else:
        raise ValueError(f'float_datatype must be FLOAT32 ({FLOAT32}) or FLOAT64 ({FLOAT64}); '
                         f'got {float_datatype!r}')
    layout = [('id', 0, INT32), ('u', offsets[0], float_datatype),
              ('v', offsets[1], float_datatype)]
    if has_sigma:
        layout.append(('sigma', offsets[2], float_datatype))
        point_step += 8 if float_datatype == FLOAT64 else 4
    return tuple(layout), point_step


def encode_pointcloud(frame: DetectionFrame, msg_class: Any, field_class: Any, *,
                      header_class: Any = None, time_class: Any = None,
                      float_datatype: int = FLOAT64, big_endian: bool = False) -> Any:
    """
    Build a ``msg_class`` PointCloud2 carrying ``frame`` in the contract of this module.

    Works with rclpy's sensor_msgs.msg.PointCloud2/PointField (defaults fill the header,
    which is then set from the frame) and with a rosbags typestore's classes, which have
    no defaults: pass their std_msgs Header and builtin_interfaces Time as
    ``header_class``/``time_class`` too. ``data`` is an np.ndarray of uint8 for dataclass
    (rosbags) messages and bytes otherwise (rclpy stores it as array.array('B')).
    """
    ids = frame.ids
    if len(ids) and ids.max() > 2 ** 31 - 1:
        raise ValueError(f'id {int(ids.max())} does not fit the INT32 id field')
    layout, point_step = pointcloud_layout(frame.sigmas is not None, float_datatype)
    order = '>' if big_endian else '<'
    dtype = np.dtype({'names': [name for name, _, _ in layout],
                      'formats': [order + _NUMPY_CODES[code] for _, _, code in layout],
                      'offsets': [offset for _, offset, _ in layout], 'itemsize': point_step})
    points = np.zeros(len(ids), dtype=dtype)
    points['id'] = ids
    points['u'] = frame.pixels[:, 0]
    points['v'] = frame.pixels[:, 1]
    if frame.sigmas is not None:
        points['sigma'] = frame.sigmas
    raw = points.tobytes()
    data = np.frombuffer(raw, dtype=np.uint8).copy() if dataclasses.is_dataclass(
        msg_class) else raw
    fields = [field_class(name=name, offset=offset, datatype=code, count=1)
              for name, offset, code in layout]
    sec, nanosec = divmod(frame.stamp_ns, NANOSECONDS_PER_SECOND)
    if not -2 ** 31 <= sec < 2 ** 31:
        raise ValueError(f'stamp_ns {frame.stamp_ns} does not fit builtin_interfaces/Time')
    body = {'height': 1, 'width': len(ids), 'fields': fields,
            'is_bigendian': bool(big_endian), 'point_step': point_step,
            'row_step': point_step * len(ids), 'data': data, 'is_dense': True}
    if header_class is not None:
        if time_class is None:
            raise ValueError('pass time_class together with header_class')
        header = header_class(stamp=time_class(sec=sec, nanosec=nanosec),
                              frame_id=frame.frame_id)
        return msg_class(header=header, **body)
    msg = msg_class(**body)
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = nanosec
    msg.header.frame_id = frame.frame_id
    return msg


def _uint32(msg: Any, name: str) -> int:
    """Return the uint32 attribute ``name`` of the message, refusing anything else."""
    return require_int(require_attr(msg, name, _WHERE), f'{_WHERE}.{name}', 0, _UINT32_MAX)


def _wanted_fields(fields: Any, required: Tuple[str, ...] = _REQUIRED) -> dict:
    """Return {name: (offset, datatype)} of the contract's fields, checking each one."""
    try:
        fields = list(fields)
    except TypeError:
        raise MalformedMessageError(
            f'{_WHERE}.fields is {type(fields).__name__}; expected a list') from None
    found = {}
    for index, field in enumerate(fields):
        name = require_attr(field, 'name', f'{_WHERE}.fields[{index}]')
        if not isinstance(name, str):
            raise MalformedMessageError(f'{_WHERE}.fields[{index}].name is '
                                        f'{type(name).__name__}; expected a string')
        if name not in _ACCEPTED:
            continue
        if name in found:
            raise MalformedMessageError(f'field {name!r} appears more than once')
        where = f'{_WHERE}.fields[{index}] ({name!r})'
        datatype = require_int(require_attr(field, 'datatype', where), f'{where}.datatype')
        if datatype not in _ACCEPTED[name]:
            allowed = ' or '.join(f'{DATATYPE_NAMES[c]} ({c})' for c in _ACCEPTED[name])
            got = DATATYPE_NAMES.get(datatype, 'unknown')
            raise MalformedMessageError(
                f'unsupported datatype {datatype} ({got}) for {name!r}; expected {allowed}')
        count = require_int(require_attr(field, 'count', where), f'{where}.count')
        if count != 1:
            raise MalformedMessageError(f'field {name!r} has count {count}; expected 1')
        offset = require_int(require_attr(field, 'offset', where), f'{where}.offset',
                             0, _UINT32_MAX)
        found[name] = (offset, datatype)
    for name in required:
        if name not in found:
            raise MalformedMessageError(f'missing field {name!r}')
    return found


def _check_layout(fields: dict, width: int, point_step: int, row_step: int) -> None:
    """Refuse fields outside point_step, overlapping fields and rows shorter than a row."""
    spans = []
    for name, (offset, datatype) in fields.items():
        size = np.dtype(_NUMPY_CODES[datatype]).itemsize
        if offset + size > point_step:
            raise MalformedMessageError(
                f'field {name!r} at offset {offset} with size {size} does not fit in '
                f'point_step {point_step}')
        spans.append((offset, offset + size, name))
    spans.sort()
    for (_, end, first), (start, _, second) in zip(spans, spans[1:]):
        if start < end:
            raise MalformedMessageError(f'fields {first!r} and {second!r} overlap')
    if row_step < width * point_step:
        raise MalformedMessageError(
            f'row_step {row_step} < width*point_step {width}*{point_step} = '
            f'{width * point_step}')


def _data_bytes(data: Any) -> np.ndarray:
    """Return ``data`` as a 1-D uint8 array without copying when it already is bytes."""
    try:
        if isinstance(data, (bytes, bytearray, memoryview)) or (
                isinstance(data, array.array) and data.itemsize == 1):
            return np.frombuffer(data, dtype=np.uint8)
        values = np.asarray(data)
    except (TypeError, ValueError) as error:
        raise MalformedMessageError(f'{_WHERE}.data is not a byte sequence: {error}') from None
    if values.dtype == np.uint8 and values.ndim == 1:
        return values
    if values.size == 0 and values.ndim == 1:
        return np.zeros(0, dtype=np.uint8)
    if values.ndim == 1 and values.dtype.kind in 'iu' and values.min() >= 0 \
            and values.max() <= 255:
        return values.astype(np.uint8)
    raise MalformedMessageError(
        f'{_WHERE}.data must be a sequence of bytes (uint8); got {values.dtype} values of '
        f'shape {values.shape}')
