"""
The short paths of PointCloud2 decoding and frame building agree with the checked ones.

decode_pointcloud tries plain_cloud first and falls back on _decode_checked (the full,
attribute-by-attribute validation); frame_from_candidates skips the per-point policy and
the DetectionFrame re-check when no candidate would be dropped. Here random messages and
candidates go through both ways and must give the same frame or the same refusal.
"""

import array
from types import SimpleNamespace

from builtin_interfaces.msg import Time
from hypothesis import given, HealthCheck, settings, strategies as st
from msg_definitions import make_typestore, round_trip
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header
from uncal_localizer.bags.cdr import decode_pointcloud2
from uncal_localizer.detections import pointcloud
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.frame import DetectionFrame, frame_from_candidates
from uncal_localizer.detections.pointcloud import (decode_pointcloud, DEFAULT_MAX_POINTS,
                                                   encode_pointcloud, FLOAT32, FLOAT64)

TYPESTORE = make_typestore()
T = TYPESTORE.types
FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
CODES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
SPECIAL = [np.nan, np.inf, -np.inf, 0.0, -0.0, -1.0, 1e308]


def assert_same_frame(got: DetectionFrame, expected: DetectionFrame) -> None:
    """Assert two frames are equal in every field, bit for bit, and both frozen."""
    assert type(got.stamp_ns) is int and got.stamp_ns == expected.stamp_ns
    assert got.frame_id == expected.frame_id
    for name in ('ids', 'pixels', 'sigmas'):
        a, b = getattr(got, name), getattr(expected, name)
        if b is None:
            assert a is None, name
            continue
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
        assert not a.flags.writeable and a.flags.c_contiguous, name
    for name in ('dropped_invalid_id', 'dropped_duplicate', 'duplicate_ids',
                 'dropped_nonfinite', 'dropped_bad_sigma', 'dropped_filtered'):
        assert getattr(got, name) == getattr(expected, name), name


def outcome(call):
    """Return ('frame', frame) or ('refused', message) of ``call()``."""
    try:
        return 'frame', call()
    except MalformedMessageError as error:
        return 'refused', str(error)


def assert_paths_agree(msg, max_points=DEFAULT_MAX_POINTS, strict_duplicates=False):
    """Decode ``msg`` both ways; assert the same frame or the same refusal."""
    got = outcome(lambda: decode_pointcloud(msg, max_points=max_points,
                                            strict_duplicates=strict_duplicates))
    expected = outcome(lambda: pointcloud._decode_checked(msg, max_points,
                                                          strict_duplicates))
    assert got[0] == expected[0], (got, expected)
    if got[0] == 'frame':
        assert_same_frame(got[1], expected[1])
    else:
        assert got[1] == expected[1]
    return got


@st.composite
def layouts(draw):
    """Draw a contract layout: fields (name, offset, datatype) in random order, and a step."""
    names = ['id', 'u', 'v'] + (['sigma'] if draw(st.booleans()) else []) + draw(
        st.lists(st.sampled_from(['x', 'rgb']), max_size=2, unique=True))
    fields, offset = [], 0
    for name in draw(st.permutations(names)):
        if name == 'id':
            code = draw(st.sampled_from([5, 6]))
        elif name in ('u', 'v', 'sigma'):
            code = draw(st.sampled_from([7, 8]))
        else:
            code = draw(st.sampled_from(sorted(CODES)))
        offset += draw(st.sampled_from([0, 0, 0, 1, 4]))
        fields.append([name, offset, code, 1])
        offset += np.dtype(CODES[code]).itemsize
    return fields, offset + draw(st.sampled_from([0, 0, 3]))


# One thing wrong (or odd but valid) at a time, or nothing.
CHANGES = ['none'] * 8 + ['sec', 'nanosec', 'frame_id', 'height', 'row_step', 'point_step',
                          'is_bigendian', 'count', 'datatype', 'offset', 'name', 'data',
                          'fields', 'numpy']


@st.composite
def clouds(draw):
    """Draw a duck-typed cloud: a contract layout with values (some dropped), one change."""
    fields, point_step = draw(layouts())
    width = draw(st.sampled_from([30, 1, 2, 3, 7, 0]))
    height = draw(st.sampled_from([1, 1, 1, 2, 0]))
    row_step = point_step * width + draw(st.sampled_from([0, 0, 5]))
    big_endian = draw(st.booleans())
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    n = width * height
    dirt = draw(st.sampled_from([0.0, 0.0, 0.1, 0.5]))
    values = {'id': rng.permutation(50)[:n] if n <= 50 else rng.integers(0, 50, n),
              'u': rng.uniform(-5, 700, n), 'v': rng.uniform(-5, 500, n),
              'sigma': rng.uniform(0.2, 3, n), 'x': rng.integers(0, 100, n),
              'rgb': rng.integers(0, 100, n)}
    for name in ('u', 'v', 'sigma'):
        mask = rng.random(n) < dirt
        values[name][mask] = rng.choice(SPECIAL, int(mask.sum()))
    if n > 1 and rng.random() < dirt:
        values['id'][1] = values['id'][0]
    order = '>' if big_endian else '<'
    dtype = np.dtype({'names': [f[0] for f in fields],
                      'formats': [order + CODES[f[2]] for f in fields],
                      'offsets': [f[1] for f in fields], 'itemsize': point_step})
    points = np.zeros(n, dtype)
    with np.errstate(over='ignore', invalid='ignore'):
        for name, _, code, _ in fields:
            column = values[name]
            if name == 'id' and code == 5 and rng.random() < dirt:
                column = column.copy()
                column[rng.random(n) < 0.3] = -1
            points[name] = column
    rows = np.zeros((height, row_step), np.uint8)
    rows[:, :width * point_step] = np.frombuffer(points.tobytes(), np.uint8).reshape(
        height, width * point_step)
    data = rows.tobytes()
    sec, nanosec, frame_id = 12, 345, 'camera'
    change = draw(st.sampled_from(CHANGES))
    if change == 'sec':
        sec = draw(st.sampled_from([-2 ** 31, 2 ** 31 - 1, 2 ** 31, -2 ** 31 - 1, True, 1.0,
                                    np.int32(3)]))
    elif change == 'nanosec':
        nanosec = draw(st.sampled_from([0, 999_999_999, 10 ** 9, -1, np.uint32(3)]))
    elif change == 'frame_id':
        frame_id = draw(st.sampled_from(['', 3, b'cam', None]))
    elif change == 'height':
        height = draw(st.sampled_from([height + 1, 2 ** 32, True]))
    elif change == 'row_step':
        row_step = draw(st.sampled_from([row_step - 1, -1, row_step + 1, 2 ** 32]))
    elif change == 'point_step':
        point_step = draw(st.sampled_from([point_step - 1, point_step + 1, np.uint32(
            point_step)]))
    elif change == 'is_bigendian':
        big_endian = draw(st.sampled_from([2, 0, 1, np.bool_(big_endian), None]))
    elif change in ('count', 'datatype', 'offset', 'name'):
        field = fields[draw(st.integers(0, len(fields) - 1))]
        index = ['name', 'offset', 'datatype', 'count'].index(change)
        field[index] = draw(st.sampled_from({
            'count': [0, 2, True, 1.0], 'datatype': [0, 9, 1, 7, 8, True, np.uint8(7)],
            'offset': [field[1] + 1, point_step, 2 ** 32, -1, np.int64(field[1])],
            'name': ['id', 'u', 'sigma', 'x', 1, 'U']}[change]))
    elif change == 'data':
        data = draw(st.sampled_from([data[:-1], data + b'\x00', list(data), bytearray(data),
                                     np.frombuffer(data, np.uint8).astype(np.int16),
                                     array.array('B', data), array.array('b', data),
                                     memoryview(data), None]))
    elif change == 'fields':
        fields = draw(st.sampled_from([fields[1:], fields + fields[:1], fields[::-1]]))
    elif change == 'numpy':
        data = np.frombuffer(data, np.uint8)
    fields = tuple(fields) if draw(st.booleans()) else fields
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec),
                               frame_id=frame_id),
        height=height, width=width, point_step=point_step, row_step=row_step,
        is_bigendian=big_endian, is_dense=True, data=data,
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=c)
                for n, o, d, c in fields])


@settings(FUZZ, max_examples=500)
@given(msg=clouds(), max_points=st.sampled_from([DEFAULT_MAX_POINTS, 4]),
       strict=st.booleans())
def test_fast_and_checked_paths_agree_on_random_clouds(msg, max_points, strict):
    assert_paths_agree(msg, max_points, strict)


@settings(FUZZ, max_examples=150)
@given(msg=clouds())
def test_fast_and_checked_paths_agree_on_typed_rosbags_and_cdr_clouds(msg):
    try:
        typed = T['sensor_msgs/msg/PointCloud2'](
            header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
                sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec),
                frame_id=msg.header.frame_id),
            height=msg.height, width=msg.width, point_step=msg.point_step,
            row_step=msg.row_step, is_bigendian=bool(msg.is_bigendian), is_dense=True,
            data=np.frombuffer(bytes(msg.data), np.uint8).copy(),
            fields=[T['sensor_msgs/msg/PointField'](name=f.name, offset=f.offset,
                                                    datatype=f.datatype, count=f.count)
                    for f in msg.fields])
        raw = bytes(TYPESTORE.serialize_cdr(typed, 'sensor_msgs/msg/PointCloud2'))
    except Exception:  # noqa: B902 - values CDR cannot hold (negative uint32, int frame_id)
        return
    assert_paths_agree(TYPESTORE.deserialize_cdr(raw, 'sensor_msgs/msg/PointCloud2'))
    assert_paths_agree(decode_pointcloud2(raw))


def standard_frame(n=30, sigmas=False):
    """Return a clean frame of ``n`` detections."""
    rng = np.random.default_rng(n)
    return DetectionFrame(stamp_ns=1_700_000_000_123_456_789, frame_id='camera',
                          ids=rng.permutation(100)[:n], pixels=rng.uniform(0, 640, (n, 2)),
                          sigmas=rng.uniform(0.5, 2, n) if sigmas else None)


def rosbags_cloud(frame, float_datatype):
    """Encode ``frame`` as a rosbags PointCloud2, CDR round-tripped."""
    return round_trip(TYPESTORE, encode_pointcloud(
        frame, T['sensor_msgs/msg/PointCloud2'], T['sensor_msgs/msg/PointField'],
        header_class=T['std_msgs/msg/Header'], time_class=T['builtin_interfaces/msg/Time'],
        float_datatype=float_datatype))


@pytest.mark.parametrize('flavour', ['rosbags', 'cdr', 'rclpy-bytes', 'rclpy-array'])
@pytest.mark.parametrize('float_datatype', [FLOAT32, FLOAT64])
@pytest.mark.parametrize('sigmas', [False, True])
def test_node_and_replay_messages_take_the_fast_path(monkeypatch, flavour, float_datatype,
                                                     sigmas):
    frame = standard_frame(sigmas=sigmas)
    if flavour.startswith('rclpy'):
        msg = encode_pointcloud(frame, PointCloud2, PointField, float_datatype=float_datatype)
        if flavour == 'rclpy-array':
            msg.data = array.array('B', bytes(msg.data))
    else:
        msg = rosbags_cloud(frame, float_datatype)
        if flavour == 'cdr':
            msg = decode_pointcloud2(bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__)))
    expected = pointcloud._decode_checked(msg, DEFAULT_MAX_POINTS, False)

    def checked(*args):
        raise AssertionError('took the checked path')

    monkeypatch.setattr(pointcloud, '_decode_checked', checked)
    got = decode_pointcloud(msg)
    assert_same_frame(got, expected)
    if float_datatype == FLOAT64:
        assert_same_frame(got, frame)


def test_a_cached_layout_does_not_admit_equal_values_of_other_types():
    frame = standard_frame()
    assert_paths_agree(rosbags_cloud(frame, FLOAT32))  # caches the layout
    for attribute, value in (('count', True), ('datatype', np.int32(7)), ('offset', 4.0)):
        msg = encode_pointcloud(frame, PointCloud2, PointField, float_datatype=FLOAT32)
        msg = SimpleNamespace(**{name: getattr(msg, name) for name in (
            'header', 'height', 'width', 'point_step', 'row_step', 'is_bigendian', 'data')},
            fields=[SimpleNamespace(name=f.name, offset=f.offset, datatype=f.datatype,
                                    count=f.count) for f in msg.fields])
        setattr(msg.fields[1], attribute, value)
        assert_paths_agree(msg)
    msg = PointCloud2(header=Header(stamp=Time(sec=1, nanosec=2), frame_id='c'))
    assert assert_paths_agree(msg)[0] == 'refused'  # default-constructed: no fields


@settings(FUZZ, max_examples=300)
@given(n=st.integers(0, 40), seed=st.integers(0, 2 ** 32 - 1),
       dirt=st.sampled_from([0.0, 0.0, 0.05, 0.5]), with_sigmas=st.booleans(),
       id_dtype=st.sampled_from([np.int64, np.int32, np.uint32]),
       strict=st.booleans(), filtered=st.integers(0, 3))
def test_clean_candidates_build_the_same_frame_as_the_full_policy(
        n, seed, dirt, with_sigmas, id_dtype, strict, filtered):
    rng = np.random.default_rng(seed)
    ids = rng.permutation(3 * n + 1)[:n]
    pixels = rng.uniform(-5, 700, (n, 2))
    sigmas = rng.uniform(0.1, 3, n) if with_sigmas else None
    if dirt:
        if n and rng.random() < dirt:
            ids[rng.integers(n)] = ids[0]  # a duplicate
        pixels[rng.random((n, 2)) < dirt] = rng.choice(SPECIAL)
        if with_sigmas:
            sigmas[rng.random(n) < dirt] = rng.choice(SPECIAL)
        if id_dtype is not np.uint32:
            ids[rng.random(n) < dirt] = -1
    ids = ids.astype(id_dtype)

    def build(valid_id):
        return outcome(lambda: frame_from_candidates(
            5, 'cam', ids, pixels, sigmas, valid_id=valid_id, dropped_filtered=filtered,
            strict_duplicates=strict))

    got = build(None)
    expected = build(np.ones(n, dtype=bool))  # valid_id given: the full policy always
    assert got[0] == expected[0]
    if got[0] == 'frame':
        assert_same_frame(got[1], expected[1])
        ids[...] = 0  # the frame holds copies
        pixels[...] = np.nan
        assert_same_frame(got[1], expected[1])
    else:
        assert got[1] == expected[1]


@pytest.mark.parametrize('stamp, frame_id, filtered, message', [
    (1.5, 'c', 0, 'stamp_ns must be an integer'), (True, 'c', 0, 'stamp_ns must be'),
    (1, None, 0, 'frame_id must be a str'), (1, 'c', -1, 'dropped_filtered must be'),
    (1, 'c', 1.0, 'dropped_filtered must be')])
def test_clean_candidates_still_check_the_scalars(stamp, frame_id, filtered, message):
    for valid_id in (None, np.ones(2, dtype=bool)):
        with pytest.raises(MalformedMessageError, match=message):
            frame_from_candidates(stamp, frame_id, np.array([1, 2]), np.zeros((2, 2)),
                                  valid_id=valid_id, dropped_filtered=filtered)
