"""PointCloud2 detections: real rclpy and rosbags (CDR round-tripped) messages, and garbage."""

import array
from types import SimpleNamespace

from builtin_interfaces.msg import Time
from hypothesis import given, HealthCheck, settings, strategies as st
from msg_definitions import make_typestore, round_trip
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.pointcloud import (
    decode_pointcloud, encode_pointcloud, FLOAT32, FLOAT64, INT32, INT8, pointcloud_layout,
    UINT32)

TYPESTORE = make_typestore()
CODES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}


def pack(fields, values, point_step, big_endian=False, width=None, height=1, row_step=None):
    """Lay out ``values`` {name: array} with (name, offset, datatype) fields; return bytes."""
    order = '>' if big_endian else '<'
    dtype = np.dtype({'names': [f[0] for f in fields],
                      'formats': [order + CODES[f[2]] for f in fields],
                      'offsets': [f[1] for f in fields], 'itemsize': point_step})
    n = len(next(iter(values.values())))
    width = n // height if width is None else width
    points = np.zeros(n, dtype=dtype)
    for name, column in values.items():
        points[name] = column
    row_step = width * point_step if row_step is None else row_step
    rows = np.zeros((height, row_step), dtype=np.uint8)
    rows[:, :width * point_step] = np.frombuffer(points.tobytes(), np.uint8).reshape(
        height, width * point_step)
    return rows.tobytes(), row_step


def make_cloud(flavour, fields, data, width, point_step, row_step, height=1,
               big_endian=False, counts=None):
    """Build a PointCloud2 of the given flavour: 'rclpy', 'rosbags' (CDR round trip)."""
    counts = counts or [1] * len(fields)
    if flavour == 'rclpy':
        return PointCloud2(
            header=Header(stamp=Time(sec=12, nanosec=345), frame_id='camera'),
            height=height, width=width, is_bigendian=big_endian, point_step=point_step,
            row_step=row_step, is_dense=False, data=data,
            fields=[PointField(name=n, offset=o, datatype=d, count=c)
                    for (n, o, d), c in zip(fields, counts)])
    types = TYPESTORE.types
    msg = types['sensor_msgs/msg/PointCloud2'](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=12, nanosec=345),
            frame_id='camera'),
        height=height, width=width, is_bigendian=big_endian, point_step=point_step,
        row_step=row_step, is_dense=False, data=np.frombuffer(data, np.uint8).copy(),
        fields=[types['sensor_msgs/msg/PointField'](name=n, offset=o, datatype=d, count=c)
                for (n, o, d), c in zip(fields, counts)])
    return round_trip(TYPESTORE, msg)


def duck_cloud(fields, data, width, point_step, row_step, height=1, big_endian=False,
               counts=None):
    """Build a duck-typed PointCloud2 (no ROS types) for garbage the real types refuse."""
    if fields is not None:
        counts = counts or [1] * len(fields)
        fields = [SimpleNamespace(name=n, offset=o, datatype=d, count=c)
                  for (n, o, d), c in zip(fields, counts)]
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=2), frame_id='camera'),
        height=height, width=width, is_bigendian=big_endian, point_step=point_step,
        row_step=row_step, is_dense=True, data=data, fields=fields)


STANDARD = [('id', 0, INT32), ('u', 4, FLOAT32), ('v', 8, FLOAT32)]


def standard_cloud(flavour, ids, u, v, **kwargs):
    """Build an id/u/v FLOAT32 cloud."""
    data, row_step = pack(STANDARD, {'id': ids, 'u': u, 'v': v}, 12)
    return make_cloud(flavour, STANDARD, data, len(ids), 12, row_step, **kwargs)


FLAVOURS = pytest.mark.parametrize('flavour', ['rclpy', 'rosbags'])


@FLAVOURS
@pytest.mark.parametrize('float_datatype', [FLOAT32, FLOAT64])
@pytest.mark.parametrize('big_endian', [False, True])
@pytest.mark.parametrize('with_sigma', [False, True])
def test_encode_decode_round_trip(flavour, float_datatype, big_endian, with_sigma):
    frame = DetectionFrame(
        stamp_ns=1_700_000_000_123_456_789, frame_id='cam_optical',
        ids=np.array([5, 2, 2_000_000_000]),
        pixels=np.array([[0.5, 1.25], [640.0, 480.0], [-3.0, 1e4]]),
        sigmas=np.array([0.5, 1.0, 2.0]) if with_sigma else None)
    if flavour == 'rclpy':
        msg = encode_pointcloud(frame, PointCloud2, PointField, float_datatype=float_datatype,
                                big_endian=big_endian)
        assert isinstance(msg.data, array.array)
    else:
        types = TYPESTORE.types
        msg = round_trip(TYPESTORE, encode_pointcloud(
            frame, types['sensor_msgs/msg/PointCloud2'], types['sensor_msgs/msg/PointField'],
            header_class=types['std_msgs/msg/Header'],
            time_class=types['builtin_interfaces/msg/Time'], float_datatype=float_datatype,
            big_endian=big_endian))
        assert isinstance(msg.data, np.ndarray)
    layout, point_step = pointcloud_layout(with_sigma, float_datatype)
    assert msg.point_step == point_step and msg.height == 1 and msg.width == 3
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        (name, offset, code, 1) for name, offset, code in layout]
    decoded = decode_pointcloud(msg)
    assert decoded.stamp_ns == frame.stamp_ns and decoded.frame_id == 'cam_optical'
    np.testing.assert_array_equal(decoded.ids, frame.ids)
    assert decoded.ids.dtype == np.int64 and decoded.pixels.dtype == np.float64
    if float_datatype == FLOAT64:
        np.testing.assert_array_equal(decoded.pixels, frame.pixels)
    else:
        np.testing.assert_allclose(decoded.pixels, frame.pixels, rtol=1e-6)
    if with_sigma:
        np.testing.assert_allclose(decoded.sigmas, frame.sigmas)
    else:
        assert decoded.sigmas is None
    assert decoded.n_dropped == 0


@FLAVOURS
def test_padded_layout_uint32_ids_mixed_floats_unknown_fields(flavour):
    fields = [('x', 0, FLOAT32), ('y', 4, FLOAT32), ('z', 8, FLOAT32), ('id', 16, UINT32),
              ('v', 24, FLOAT64), ('u', 32, FLOAT32), ('rgb', 36, UINT32),
              ('sigma', 40, FLOAT64), ('intensity', 48, INT8)]
    ids = np.array([4_000_000_000, 7, 0], dtype=np.uint64)
    values = {'x': [1, 2, 3], 'y': [9, 9, 9], 'z': [7, 7, 7], 'id': ids, 'v': [10.5, 20.25, 0],
              'u': [1.5, 2.5, 3.5], 'rgb': [1, 2, 3], 'sigma': [0.25, 0.5, 4.0],
              'intensity': [-1, 0, 1]}
    data, row_step = pack(fields, values, 64, big_endian=True)
    msg = make_cloud(flavour, fields, data, 3, 64, row_step, big_endian=True)
    frame = decode_pointcloud(msg)
    assert frame.ids.tolist() == [4_000_000_000, 7, 0]
    np.testing.assert_array_equal(frame.pixels, [[1.5, 10.5], [2.5, 20.25], [3.5, 0.0]])
    np.testing.assert_array_equal(frame.sigmas, [0.25, 0.5, 4.0])
    assert (frame.stamp_ns, frame.frame_id) == (12_000_000_345, 'camera')


@FLAVOURS
def test_row_padding_and_height(flavour):
    values = {'id': np.arange(6), 'u': np.arange(6) + 0.5, 'v': np.arange(6) * 2.0}
    data, row_step = pack(STANDARD, values, 16, width=3, height=2, row_step=60)
    msg = make_cloud(flavour, STANDARD, data, 3, 16, row_step, height=2)
    frame = decode_pointcloud(msg)
    assert frame.ids.tolist() == list(range(6))
    np.testing.assert_array_equal(frame.pixels[:, 0], values['u'])
    np.testing.assert_array_equal(frame.pixels[:, 1], values['v'])


@FLAVOURS
def test_non_finite_and_bad_sigma_points_are_dropped_and_counted(flavour):
    fields = STANDARD + [('sigma', 12, FLOAT32)]
    values = {'id': [1, 2, 3, 4, 5, 6, 7], 'u': [1, np.nan, 3, np.inf, 5, 6, 7],
              'v': [1, 2, -np.inf, 4, 5, 6, 7], 'sigma': [1, 1, 1, 1, np.nan, -1.0, 0.0]}
    data, row_step = pack(fields, values, 16)
    frame = decode_pointcloud(make_cloud(flavour, fields, data, 7, 16, row_step))
    assert frame.ids.tolist() == [1]
    assert frame.dropped_nonfinite == 3 and frame.dropped_bad_sigma == 3
    assert frame.n_dropped == 6 and frame.n_received == 7


@FLAVOURS
def test_duplicate_ids_drop_every_copy(flavour):
    msg = standard_cloud(flavour, [3, 1, 7, 3, 7, 7, 9], [0, 1, 2, 3, 4, 5, 6], [0] * 7)
    frame = decode_pointcloud(msg)
    assert frame.ids.tolist() == [1, 9]
    assert frame.duplicate_ids == (3, 7) and frame.dropped_duplicate == 5
    with pytest.raises(MalformedMessageError, match=r'duplicate ids \[3, 7\]'):
        decode_pointcloud(msg, strict_duplicates=True)


@FLAVOURS
def test_negative_int32_ids_are_invalid(flavour):
    frame = decode_pointcloud(standard_cloud(flavour, [-1, 4, -2 ** 31], [1, 2, 3], [1, 2, 3]))
    assert frame.ids.tolist() == [4] and frame.dropped_invalid_id == 2


@FLAVOURS
def test_empty_cloud(flavour):
    frame = decode_pointcloud(make_cloud(flavour, STANDARD, b'', 0, 12, 0))
    assert len(frame) == 0 and frame.pixels.shape == (0, 2) and frame.sigmas is None
    sigma_fields = STANDARD + [('sigma', 12, FLOAT32)]
    frame = decode_pointcloud(make_cloud(flavour, sigma_fields, b'', 0, 16, 0, height=0))
    assert frame.sigmas is not None and frame.sigmas.shape == (0,)


def test_default_constructed_cloud_is_refused():
    with pytest.raises(MalformedMessageError, match="missing field 'id'"):
        decode_pointcloud(PointCloud2())


@pytest.mark.parametrize('data', [
    lambda raw: raw, lambda raw: bytearray(raw), lambda raw: array.array('B', raw),
    lambda raw: list(raw), lambda raw: np.frombuffer(raw, np.uint8),
    lambda raw: np.frombuffer(raw, np.uint8).astype(np.int64), lambda raw: memoryview(raw)])
def test_data_container_types(data):
    raw, row_step = pack(STANDARD, {'id': [8, 9], 'u': [1, 2], 'v': [3, 4]}, 12)
    frame = decode_pointcloud(duck_cloud(STANDARD, data(raw), 2, 12, row_step))
    assert frame.ids.tolist() == [8, 9]
    np.testing.assert_array_equal(frame.pixels, [[1, 3], [2, 4]])


def _good():
    raw, row_step = pack(STANDARD, {'id': [1, 2, 3, 4], 'u': [1] * 4, 'v': [2] * 4}, 12)
    return {'fields': STANDARD, 'data': raw, 'width': 4, 'point_step': 12, 'row_step': row_step}


@pytest.mark.parametrize('change, message', [
    ({'fields': STANDARD[:1] + STANDARD[2:]}, "missing field 'u'"),
    ({'fields': [('id', 0, FLOAT32)] + STANDARD[1:]},
     r"unsupported datatype 7 \(FLOAT32\) for 'id'; expected INT32 \(5\) or UINT32 \(6\)"),
    ({'fields': STANDARD[:2] + [('v', 8, INT32)]}, "unsupported datatype 5 .* for 'v'"),
    ({'fields': STANDARD[:2] + [('v', 8, 42)]}, r'unsupported datatype 42 \(unknown\)'),
    ({'data': b'\0' * 37, 'width': 4}, r'data length 37 < width\*height\*point_step 48'),
    ({'data': b'\0' * 50}, 'data length 50 > width'),
    ({'width': 10 ** 6, 'row_step': 12 * 10 ** 6},
     r'width\*height = 1000000\*1 = 1000000 points exceeds the maximum of 100000'),
    ({'fields': STANDARD + [('u', 8, FLOAT32)]}, "field 'u' appears more than once"),
    ({'fields': STANDARD[:2] + [('v', 10, FLOAT32)]},
     "field 'v' at offset 10 with size 4 does not fit in point_step 12"),
    ({'fields': STANDARD[:2] + [('v', 6, FLOAT32)]}, "fields 'u' and 'v' overlap"),
    ({'row_step': 40}, r'row_step 40 < width\*point_step 4\*12 = 48'),
    ({'width': -1}, r'PointCloud2.width is -1; expected 0..4294967295'),
    ({'width': 2.0}, 'PointCloud2.width is 2.0; expected an integer'),
    ({'data': [1, 2, 300]}, 'data must be a sequence of bytes'),
    ({'data': np.zeros(48)}, r'data must be a sequence of bytes \(uint8\); got float64'),
    ({'data': None}, 'data must be a sequence of bytes'),
    ({'fields': None}, 'fields is NoneType; expected a list'),
])
def test_malformed_clouds_say_what_is_wrong(change, message):
    args = {**_good(), **change}
    with pytest.raises(MalformedMessageError, match=message):
        decode_pointcloud(duck_cloud(**args))


def test_malformed_field_attributes():
    args = _good()
    with pytest.raises(MalformedMessageError, match=r"'id'\).count is 1.0"):
        decode_pointcloud(duck_cloud(**args, counts=[1.0, 1, 1]))
    with pytest.raises(MalformedMessageError, match="field 'u' has count 3; expected 1"):
        decode_pointcloud(duck_cloud(**args, counts=[1, 3, 1]))
    msg = duck_cloud(**args)
    msg.is_bigendian = 'yes'
    with pytest.raises(MalformedMessageError, match='is_bigendian'):
        decode_pointcloud(msg)
    del msg.header
    with pytest.raises(MalformedMessageError, match="PointCloud2 has no attribute 'header'"):
        decode_pointcloud(msg)


def test_max_points_is_configurable():
    with pytest.raises(MalformedMessageError, match='maximum of 3'):
        decode_pointcloud(duck_cloud(**_good()), max_points=3)


def test_encode_refuses_ids_beyond_int32():
    frame = DetectionFrame(0, 'c', np.array([2 ** 31]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match='does not fit the INT32 id field'):
        encode_pointcloud(frame, PointCloud2, PointField)


FIELD = st.tuples(st.sampled_from(['id', 'u', 'v', 'sigma', 'x', 'rgb']),
                  st.integers(-2, 40), st.integers(-1, 10), st.integers(-1, 3))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fields=st.lists(FIELD, max_size=7), width=st.integers(-1, 6),
       height=st.integers(-1, 3), point_step=st.integers(-1, 40),
       row_step=st.integers(-1, 200), big_endian=st.sampled_from([False, True, 0, 1, 2]),
       data=st.binary(max_size=400))
def test_fuzz_random_layouts_only_raise_malformed(fields, width, height, point_step,
                                                  row_step, big_endian, data):
    msg = duck_cloud([f[:3] for f in fields], data, width, point_step, row_step,
                     height=height, big_endian=big_endian, counts=[f[3] for f in fields])
    try:
        frame = decode_pointcloud(msg)
    except MalformedMessageError:
        return
    assert isinstance(frame, DetectionFrame)
    assert np.all(np.isfinite(frame.pixels)) and len(np.unique(frame.ids)) == len(frame)


@st.composite
def valid_layouts(draw):
    """Draw a contract-conforming layout, in random field order, offsets and padding."""
    names = ['id', 'u', 'v'] + (['sigma'] if draw(st.booleans()) else []) + \
        draw(st.lists(st.sampled_from(['x', 'rgb', 'ring']), max_size=2, unique=True))
    names = draw(st.permutations(names))
    fields, offset = [], 0
    for name in names:
        if name == 'id':
            code = draw(st.sampled_from([INT32, UINT32]))
        elif name in ('u', 'v', 'sigma'):
            code = draw(st.sampled_from([FLOAT32, FLOAT64]))
        else:
            code = draw(st.sampled_from(list(CODES)))
        offset += draw(st.integers(0, 3))
        fields.append((name, offset, code))
        offset += np.dtype(CODES[code]).itemsize
    point_step = offset + draw(st.integers(0, 5))
    return fields, point_step


@settings(max_examples=100, deadline=None)
@given(layout=valid_layouts(), n=st.integers(0, 12), big_endian=st.booleans(),
       pad=st.integers(0, 9), seed=st.integers(0, 2 ** 32 - 1))
def test_fuzz_valid_layouts_decode_exactly(layout, n, big_endian, pad, seed):
    fields, point_step = layout
    rng = np.random.default_rng(seed)
    ids = rng.permutation(1000)[:n]
    values = {'id': ids, 'u': rng.uniform(-10, 2000, n).astype(np.float32),
              'v': rng.uniform(-10, 2000, n).astype(np.float32),
              'sigma': rng.uniform(0.1, 5, n).astype(np.float32),
              'x': rng.integers(0, 100, n), 'rgb': rng.integers(0, 100, n),
              'ring': rng.integers(0, 100, n)}
    values = {f[0]: values[f[0]] for f in fields}
    if n == 0:
        data, row_step = b'', 0
    else:
        data, row_step = pack(fields, values, point_step, big_endian,
                              row_step=n * point_step + pad)
    frame = decode_pointcloud(duck_cloud(fields, data, n, point_step, row_step,
                                         big_endian=big_endian))
    assert frame.ids.tolist() == ids.tolist()
    np.testing.assert_array_equal(frame.pixels[:, 0], values['u'])
    np.testing.assert_array_equal(frame.pixels[:, 1], values['v'])
    if 'sigma' in values:
        np.testing.assert_array_equal(frame.sigmas, values['sigma'])
