"""
Hand-laid little-endian CDR for replay: its three output messages and its PointCloud2 input.

Replay writes a PoseStamped, a PoseWithCovarianceStamped and a CameraInfo for every
accepted frame. Building rosbags message objects and running rosbags' generated
serialisers for them costs some fifteen times the encoding itself, yet all that changes from
frame to frame is the stamp and a few dozen doubles: the frame_id, the image size, the
distortion model and D, R, binning and ROI are the same for the whole replay. So
:class:`OutputEncoder` computes, once, the CDR layout of each message for its frame_id and
packs every message with one ``struct`` call.

The bytes are exactly what ``typestore.serialize_cdr(msg, msgtype)`` of rosbags gives on
a little-endian machine (test/test_cdr.py checks that over random values and frame ids of
every length modulo 8): a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE), then the
payload, in which every primitive is aligned to its own size counted from the payload's
start, strings are a uint32 length (the NUL included), the UTF-8 bytes and a NUL, and
sequences a uint32 count followed by the (aligned) elements.

The input side is the mirror image: :func:`decode_pointcloud2` reads the detections'
sensor_msgs/PointCloud2 straight from its CDR bytes into light named tuples that
:func:`uncal_localizer.detections.pointcloud.decode_pointcloud` accepts like rosbags'
messages, at half the cost of ``typestore.deserialize_cdr``. It accepts exactly what that
accepts, or returns None (for big-endian CDR, say) so the caller falls back on rosbags,
which then decodes or says why it cannot.
"""

import struct
from typing import Any, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from ..detections.frame import DetectionFrame, frame_from_candidates, NANOSECONDS_PER_SECOND
from ..detections.pointcloud import (CloudLayout, decode_pointcloud, DEFAULT_MAX_POINTS,
                                     plain_cloud, read_points)

POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_WITH_COVARIANCE_STAMPED = 'geometry_msgs/msg/PoseWithCovarianceStamped'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
POINT_CLOUD2 = 'sensor_msgs/msg/PointCloud2'
# The types decode_pointcloud2 lays out by hand, as ROS 2 Jazzy defines them.
POINT_CLOUD2_TYPES = (POINT_CLOUD2, 'sensor_msgs/msg/PointField', 'std_msgs/msg/Header',
                      'builtin_interfaces/msg/Time')

ENCAPSULATION_LE = b'\x00\x01\x00\x00'


class _Layout:
    """
    A struct format for one CDR payload under construction, aligned as CDR requires.

    Values to be given at encode time are appended with :meth:`values`; bytes fixed for
    the encoder's lifetime with the ``constant`` methods, which pack them right away and
    stand for them with one ``Ns`` item (so the encoder passes them back in order).
    """

    def __init__(self) -> None:
        self.format: List[str] = ['<4s']
        self.constants: List[bytes] = []
        self.offset = 0  # bytes since the payload started (after the encapsulation)
        self._pending = b''

    def _pad(self, alignment: int) -> bytes:
        padding = -self.offset % alignment
        self.offset += padding
        return b'\x00' * padding

    def constant(self, fmt: str, *values: object) -> None:
        """Append primitives known now (``fmt`` one struct code, e.g. ``'2I'``), aligned."""
        size = struct.calcsize('<' + fmt[-1])
        padded = self._pad(size) + struct.pack('<' + fmt, *values)
        self.offset += struct.calcsize('<' + fmt)
        self._pending += padded

    def constant_string(self, text: str) -> None:
        """Append a string known now: aligned uint32 length (with the NUL), bytes, NUL."""
        data = text.encode()
        self.constant('I', len(data) + 1)
        self._pending += data + b'\x00'
        self.offset += len(data) + 1

    def constant_doubles(self, values: Sequence[float]) -> None:
        """Append a fixed-size float64 array known now, aligned to 8."""
        self._pending += self._pad(8) + np.asarray(values, dtype='<f8').tobytes()
        self.offset += 8 * len(values)

    def constant_double_sequence(self, values: Sequence[float]) -> None:
        """Append a float64 sequence known now: uint32 count, then the doubles (8-aligned)."""
        self.constant('I', len(values))
        if len(values):
            self.constant_doubles(values)

    def values(self, code: str, count: int = 1) -> None:
        """Append ``count`` primitives of struct ``code`` to be given at encode time."""
        self._flush(self._pad(struct.calcsize('<' + code)))
        self.format.append(f'{count}{code}')
        self.offset += count * struct.calcsize('<' + code)

    def _flush(self, padding: bytes = b'') -> None:
        data = self._pending + padding
        self._pending = b''
        if data:
            self.format.append(f'{len(data)}s')
            self.constants.append(data)

    def finish(self) -> Tuple[struct.Struct, List[bytes]]:
        """Return the compiled Struct and the constant runs, in format order."""
        self._flush()
        return struct.Struct(''.join(self.format)), self.constants


def _header(layout: _Layout, frame_id: str) -> None:
    """Append std_msgs/Header: stamp (int32 sec, uint32 nanosec) then the constant frame_id."""
    layout.values('i')
    layout.values('I')
    layout.constant_string(frame_id)


class OutputEncoder:
    """
    CDR bytes of /pose, /pose_with_covariance and /camera_info for one frame_id.

    ``image_size`` (width, height) fills CameraInfo's width and height, 0 x 0 when None.
    The distortion model is fixed (``distortion_model``, with ``distortion_count``
    coefficients, given per message: plumb_bob's five zeros by default), R the identity,
    binning 0 and the ROI all zero, as the node publishes them (ros/conversions.camera_info).
    """

    def __init__(self, frame_id: str, image_size: Optional[Tuple[int, int]] = None,
                 distortion_model: str = 'plumb_bob', distortion_count: int = 5):
        self.frame_id = frame_id
        width, height = image_size if image_size is not None else (0, 0)
        self.image_size = (int(width), int(height))

        layout = _Layout()
        _header(layout, frame_id)
        layout.values('d', 7)  # Pose: position x y z, orientation x y z w
        self._pose, (self._pose_frame,) = layout.finish()

        layout = _Layout()
        _header(layout, frame_id)
        layout.values('d', 7 + 36)  # PoseWithCovariance: pose, then covariance[36]
        self._with_cov, (self._with_cov_frame,) = layout.finish()

        layout = _Layout()
        _header(layout, frame_id)
        layout.constant('2I', self.image_size[1], self.image_size[0])  # height, width
        layout.constant_string(distortion_model)
        layout.constant('I', distortion_count)
        self._zeros = (0.0,) * distortion_count
        if distortion_count:
            layout.values('d', distortion_count)  # D
        layout.values('d', 9)  # K
        layout.constant_doubles(np.eye(3).reshape(9))  # R
        layout.values('d', 12)  # P
        layout.constant('6I', 0, 0, 0, 0, 0, 0)  # binning x y, ROI x_offset y_offset h w
        layout.constant('?', False)  # ROI do_rectify
        self._info, self._info_constants = layout.finish()

    def pose_stamped(self, sec: int, nanosec: int, pose: Sequence[float]) -> bytes:
        """Return a PoseStamped; ``pose`` is (x, y, z, qx, qy, qz, qw)."""
        return self._pose.pack(ENCAPSULATION_LE, sec, nanosec, self._pose_frame, *pose)

    def pose_with_covariance_stamped(self, sec: int, nanosec: int, pose: Sequence[float],
                                     covariance: Sequence[float]) -> bytes:
        """Return a PoseWithCovarianceStamped; ``covariance`` is the 36 values row-major."""
        if len(covariance) != 36:
            raise ValueError(f'covariance has {len(covariance)} values; expected 36')
        return self._with_cov.pack(ENCAPSULATION_LE, sec, nanosec, self._with_cov_frame,
                                   *pose, *covariance)

    def camera_info(self, sec: int, nanosec: int, k: Sequence[float],
                    p: Sequence[float], d: Optional[Sequence[float]] = None) -> bytes:
        """Return a CameraInfo with K (9 values), P (12 values) row-major and D."""
        if len(k) != 9 or len(p) != 12:
            raise ValueError(f'K has {len(k)} values and P {len(p)}; expected 9 and 12')
        d = self._zeros if d is None else d
        if len(d) != len(self._zeros):
            raise ValueError(f'D has {len(d)} values; this encoder writes {len(self._zeros)}')
        head, middle, tail = self._info_constants
        return self._info.pack(ENCAPSULATION_LE, sec, nanosec, head, *d, *k, middle, *p,
                               tail)


# Input: sensor_msgs/msg/PointCloud2 ----------------------------------------------------

class Time(NamedTuple):
    """builtin_interfaces/Time."""

    sec: int
    nanosec: int


class Header(NamedTuple):
    """std_msgs/Header."""

    stamp: Time
    frame_id: str


class PointField(NamedTuple):
    """sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int


class PointCloud2(NamedTuple):
    """sensor_msgs/PointCloud2; ``data`` is a read-only uint8 view of the CDR bytes."""

    header: Header
    height: int
    width: int
    fields: List[PointField]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: np.ndarray
    is_dense: bool


def has_jazzy_pointcloud2(typestore: Any) -> bool:
    """Say whether ``typestore`` defines the types decode_pointcloud2 reads as Jazzy does."""
    from rosbags.typesys import get_typestore, Stores

    jazzy = get_typestore(Stores.ROS2_JAZZY).fielddefs
    return all(typestore.fielddefs.get(name) == jazzy[name] for name in POINT_CLOUD2_TYPES)


_STAMP = struct.Struct('<iI')
_UINT32 = struct.Struct('<I')
_THREE_UINT32 = struct.Struct('<3I')
_TWO_UINT32 = struct.Struct('<2I')
_OFFSET_DATATYPE = struct.Struct('<IB')


def decode_pointcloud2(raw: Any,
                       max_sequence_length: int = 2 ** 32 - 1) -> Optional[PointCloud2]:
    """
    Return the PointCloud2 in little-endian CDR ``raw`` (bytes), or None to defer to rosbags.

    The checks are rosbags' (``deserialize_cdr`` with its generated code, 0.11): strings
    need a length >= 1 that fits and a NUL at the end, and must be UTF-8; a sequence
    count may not exceed the bytes left or ``max_sequence_length``; a bool is any byte,
    true unless zero; the message may be followed by at most three bytes of padding. None
    means rosbags would refuse the bytes, or they are not bytes or not little-endian CDR:
    either way ``typestore.deserialize_cdr`` then decides.
    """
    parts = _pointcloud2_parts(raw, max_sequence_length)
    return None if parts is None else parts[0]


def _pointcloud2_parts(raw: Any, limit: int) -> Optional[Tuple[PointCloud2, int, int]]:
    """Return (the message, where its layout starts, where its data starts), or None."""
    if type(raw) is not bytes or raw[:2] != ENCAPSULATION_LE[:2]:
        return None
    try:
        return _pointcloud2(raw, limit)
    except (struct.error, IndexError, UnicodeDecodeError, ValueError):
        return None


def _string(raw: bytes, pos: int) -> Tuple[Optional[str], int]:
    """Return (the CDR string at 4-aligned ``pos``, the position after it); None if bad."""
    (length,) = _UINT32.unpack_from(raw, pos)
    end = pos + 4 + length
    if length < 1 or end > len(raw) or raw[end - 1] != 0:
        return None, end
    return raw[pos + 4:end - 1].decode(), end


def _pointcloud2(raw: bytes, limit: int) -> Optional[Tuple[PointCloud2, int, int]]:
    """Decode as :func:`_pointcloud2_parts` says; may raise struct.error and the like."""
    # Positions count from the start of ``raw``; the payload starts at 4, so 4-byte
    # alignment (the largest in PointCloud2) is the same counted from either.
    sec, nanosec = _STAMP.unpack_from(raw, 4)
    frame_id, pos = _string(raw, 12)
    if frame_id is None:
        return None
    pos = (pos + 3) & -4
    layout_start = pos
    height, width, count = _THREE_UINT32.unpack_from(raw, pos)
    pos += 12
    if pos + count > len(raw) or count > limit:
        return None
    fields = []
    for _ in range(count):
        name, pos = _string(raw, (pos + 3) & -4)
        if name is None:
            return None
        pos = (pos + 3) & -4
        offset, datatype = _OFFSET_DATATYPE.unpack_from(raw, pos)
        pos = (pos + 8) & -4
        (field_count,) = _UINT32.unpack_from(raw, pos)
        fields.append(PointField(name, offset, datatype, field_count))
        pos += 4
    is_bigendian = raw[pos] != 0
    pos = (pos + 4) & -4
    point_step, row_step, size = _THREE_UINT32.unpack_from(raw, pos)
    pos += 12
    if pos + size > len(raw) or size > limit:
        return None
    data = np.frombuffer(raw, dtype=np.uint8, count=size, offset=pos)
    data_start = pos
    pos += size
    is_dense = raw[pos] != 0
    if pos + 1 + 3 < len(raw):
        return None
    return (PointCloud2(Header(Time(sec, nanosec), frame_id), height, width, fields,
                        is_bigendian, point_step, row_step, data, is_dense),
            layout_start, data_start)


class CloudFrameReader:
    """
    PointCloud2 CDR -> DetectionFrame as decode_pointcloud(decode_pointcloud2(raw)) gives.

    A publisher keeps one point layout, so in every message of a recording the bytes from
    the field count to point_step (the fields, is_bigendian, point_step) are the previous
    message's. When they are the last decoded message's, the rest (height, width,
    row_step, the data length, the header and the trailing bytes) is checked as
    decode_pointcloud2 and decode_pointcloud check it, the points are read with that
    message's checked layout and the frame is built as decode_pointcloud builds it, with
    no message object and no field checks; anything else takes the full route. Returns
    None where decode_pointcloud2 does (the caller then decodes with rosbags); raises what
    decode_pointcloud raises.
    """

    def __init__(self, max_sequence_length: int = 2 ** 32 - 1) -> None:
        """Read messages whose sequences hold at most ``max_sequence_length`` items."""
        self._limit = max_sequence_length
        self._repeated: Optional[Tuple[bytes, int, Any]] = None
        self.repeats = 0  # messages read by the short route

    def __call__(self, raw: Any) -> Optional[DetectionFrame]:
        """Return the frame of ``raw``, or None when decode_pointcloud2 defers it."""
        repeated = self._repeated
        if repeated is not None and type(raw) is bytes:
            frame = self._read_repeated(raw, *repeated)
            if frame is not None:
                self.repeats += 1
                return frame
        parts = _pointcloud2_parts(raw, self._limit)
        if parts is None:
            return None
        msg, layout_start, data_start = parts
        frame = decode_pointcloud(msg)
        # From the field count (after height and width) to point_step (before row_step and
        # the data length).
        fields_bytes = raw[layout_start + 8:data_start - 8]
        if repeated is None or repeated[0] != fields_bytes:  # a layout not seen last time
            plain = plain_cloud(msg)
            if plain is not None:
                self._repeated = (fields_bytes, msg.point_step, plain.layout.fields)
        return frame

    def _read_repeated(self, raw: bytes, fields_bytes: bytes, point_step: int,
                       fields: Any) -> Optional[DetectionFrame]:
        if raw[:2] != ENCAPSULATION_LE[:2] or len(raw) < 16:
            return None
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        try:
            frame_id, end = _string(raw, 12)
        except UnicodeDecodeError:
            return None
        if frame_id is None or nanosec >= NANOSECONDS_PER_SECOND:
            return None
        start = (end + 3) & -4
        fields_end = start + 8 + len(fields_bytes)
        data_start = fields_end + 8
        if data_start > len(raw) or raw[start + 8:fields_end] != fields_bytes:
            return None
        height, width = _TWO_UINT32.unpack_from(raw, start)
        row_step, size = _TWO_UINT32.unpack_from(raw, fields_end)
        data_end = data_start + size
        count = width * height
        if (not 0 < count <= DEFAULT_MAX_POINTS or row_step < width * point_step
                or size != height * row_step or size > self._limit
                or not data_end < len(raw) <= data_end + 4):
            return None
        data = np.frombuffer(raw, dtype=np.uint8, count=size, offset=data_start)
        ids, pixels, sigmas = read_points(CloudLayout(fields, height, width, point_step,
                                                      row_step), data)
        return frame_from_candidates(sec * NANOSECONDS_PER_SECOND + nanosec, frame_id, ids,
                                     pixels, sigmas)
