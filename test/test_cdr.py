"""
The hand-laid CDR of bags/cdr.py against rosbags' generated serialiser and deserialiser.

Replay encodes its outputs with OutputEncoder and reads PointCloud2 detections with
decode_pointcloud2 instead of rosbags; both must agree with rosbags byte for byte and
refusal for refusal, whatever the values, frame ids (string lengths move every later
field's alignment) and corruptions; and a replayed bag must hold exactly the bytes rosbags
would have written for its poses.
"""

from pathlib import Path

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores
from test_decode_fast_paths import assert_same_frame
from uncal_localizer.bags import BagError, BagReader, BagWriter, RawMessage
from uncal_localizer.bags.cdr import (CAMERA_INFO, CloudFrameReader, decode_pointcloud2,
                                      has_jazzy_pointcloud2, OutputEncoder, POINT_CLOUD2,
                                      PointCloud2, POSE_STAMPED, POSE_WITH_COVARIANCE_STAMPED)
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.pointcloud import (decode_pointcloud, FLOAT32, FLOAT64,
                                                   pointcloud_layout)
from uncal_localizer.localizer_config import image_size
from uncal_localizer.nav.outputs import PublishedPose
from uncal_localizer.tools import replay

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
T = TYPESTORE.types
FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])

# Frame ids of every length modulo 8 (ASCII and multi-byte UTF-8) and edge values.
FRAME_IDS = ['', 'm', 'ma', 'map', 'odom', 'world', 'map_01', 'map/abc', 'earth_00',
             'a' * 9, 'b' * 15, 'c' * 16, 'c' * 17, 'caf\u00e9', '\u5730\u56f3', 'x\x00y']
SPECIAL = [float('nan'), float('inf'), -float('inf'), 0.0, -0.0, 5e-324, -1e-310, 1e308]


def reference_messages(typestore, frame_id, size, sec, nanosec, pose):
    """Build the three outputs with rosbags classes, as replay did before OutputEncoder."""
    types = typestore.types
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
        frame_id=frame_id)

    def pose_msg():
        x, y, z = (float(c) for c in pose.position)
        qx, qy, qz, qw = (float(c) for c in pose.quaternion)
        return types['geometry_msgs/msg/Pose'](
            position=types['geometry_msgs/msg/Point'](x=x, y=y, z=z),
            orientation=types['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw))

    width, height = size if size is not None else (0, 0)
    return [
        types[POSE_STAMPED](header=header, pose=pose_msg()),
        types[POSE_WITH_COVARIANCE_STAMPED](
            header=header, pose=types['geometry_msgs/msg/PoseWithCovariance'](
                pose=pose_msg(), covariance=pose.covariance.copy())),
        types[CAMERA_INFO](
            header=header, height=int(height), width=int(width), distortion_model='plumb_bob',
            d=np.zeros(5), k=pose.camera_matrix, r=np.eye(3).reshape(9),
            p=pose.projection_matrix, binning_x=0, binning_y=0,
            roi=types['sensor_msgs/msg/RegionOfInterest'](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))]


def encoded(encoder, sec, nanosec, pose):
    """Encode the three outputs as replay's OutputWriter does."""
    values = pose.position.tolist() + pose.quaternion.tolist()
    return [encoder.pose_stamped(sec, nanosec, values),
            encoder.pose_with_covariance_stamped(sec, nanosec, values,
                                                 pose.covariance.tolist()),
            encoder.camera_info(sec, nanosec, pose.camera_matrix.tolist(),
                                pose.projection_matrix.tolist())]


def random_pose(rng, special=False):
    """Return a PublishedPose of random (optionally non-finite or signed-zero) values."""
    values = rng.normal(size=3 + 4 + 36 + 4) * rng.choice([1e-3, 1.0, 1e6])
    if special:
        mask = rng.random(values.size) < 0.3
        values[mask] = rng.choice(SPECIAL, int(mask.sum()))
    return PublishedPose(stamp_ns=0, position=values[:3], rotation=np.eye(3),
                         quaternion=values[3:7], covariance=values[7:43],
                         intrinsics=Intrinsics(*values[43:47].tolist()))


@pytest.mark.parametrize('frame_id', FRAME_IDS)
@pytest.mark.parametrize('size', [None, (640, 480), (0, 0), (2 ** 32 - 1, 1)])
def test_outputs_are_byte_identical_to_rosbags(frame_id, size):
    rng = np.random.default_rng(len(frame_id))
    encoder = OutputEncoder(frame_id, size)
    for trial in range(25):
        pose = random_pose(rng, special=trial % 2 == 1)
        sec = int(rng.choice([-2 ** 31, -1, 0, 1, 2 ** 31 - 1, rng.integers(-2 ** 31, 2 ** 31)]))
        nanosec = int(rng.choice([0, 999_999_999, 2 ** 32 - 1, rng.integers(0, 10 ** 9)]))
        expected = [bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
                    for msg in reference_messages(TYPESTORE, frame_id, size, sec, nanosec,
                                                  pose)]
        assert encoded(encoder, sec, nanosec, pose) == expected


@settings(FUZZ, max_examples=150)
@given(frame_id=st.text(max_size=20), seed=st.integers(0, 2 ** 32 - 1),
       width=st.integers(0, 2 ** 32 - 1), height=st.integers(0, 2 ** 32 - 1))
def test_outputs_are_byte_identical_for_any_frame_id(frame_id, seed, width, height):
    rng = np.random.default_rng(seed)
    pose = random_pose(rng, special=seed % 3 == 0)
    sec, nanosec = int(rng.integers(-2 ** 31, 2 ** 31)), int(rng.integers(0, 2 ** 32))
    encoder = OutputEncoder(frame_id, (width, height))
    expected = [bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
                for msg in reference_messages(TYPESTORE, frame_id, (width, height), sec,
                                              nanosec, pose)]
    assert encoded(encoder, sec, nanosec, pose) == expected


def test_encoder_refuses_wrong_lengths_and_out_of_range_stamps():
    encoder = OutputEncoder('map', None)
    with pytest.raises(ValueError, match='36'):
        encoder.pose_with_covariance_stamped(0, 0, [0.0] * 7, [0.0] * 35)
    with pytest.raises(ValueError, match='9 and 12'):
        encoder.camera_info(0, 0, [0.0] * 9, [0.0] * 9)
    with pytest.raises(Exception):  # struct.error, as rosbags raises for the same stamp
        encoder.pose_stamped(2 ** 31, 0, [0.0] * 7)


def test_encoded_outputs_write_and_read_back_through_the_bag_writer(tmp_path):
    rng = np.random.default_rng(3)
    encoder = OutputEncoder('map_frame', (320, 240))
    poses = [random_pose(rng) for _ in range(5)]
    with BagWriter(str(tmp_path / 'out')) as writer:
        for index, pose in enumerate(poses):
            for (topic, msgtype), data in zip(
                    [('/pose', POSE_STAMPED), ('/cov', POSE_WITH_COVARIANCE_STAMPED),
                     ('/info', CAMERA_INFO)], encoded(encoder, index, 7, pose)):
                writer.write_raw(topic, 100 + index, data, msgtype)
    with BagReader(str(tmp_path / 'out')) as reader:
        messages = list(reader.messages())
    assert len(messages) == 15
    for index, pose in enumerate(poses):
        stamped, with_cov, info = (m.msg for m in messages[3 * index:3 * index + 3])
        assert all(m.log_time_ns == 100 + index for m in messages[3 * index:3 * index + 3])
        assert (stamped.header.stamp.sec, stamped.header.stamp.nanosec) == (index, 7)
        assert stamped.header.frame_id == info.header.frame_id == 'map_frame'
        position = stamped.pose.position
        assert [position.x, position.y, position.z] == pose.position.tolist()
        assert with_cov.pose.covariance.tolist() == pose.covariance.tolist()
        assert (info.width, info.height, info.distortion_model) == (320, 240, 'plumb_bob')
        assert info.k.tolist() == pose.camera_matrix.tolist()
        assert info.p.tolist() == pose.projection_matrix.tolist()
        assert info.d.tolist() == [0.0] * 5 and info.r.tolist() == np.eye(3).ravel().tolist()


def test_camera_and_projection_matrices_are_k_and_k_with_a_zero_column():
    pose = random_pose(np.random.default_rng(5))
    matrix = pose.intrinsics.matrix
    assert pose.camera_matrix.tolist() == matrix.reshape(9).tolist()
    assert pose.projection_matrix.tolist() == np.hstack(
        (matrix, np.zeros((3, 1)))).reshape(12).tolist()


# PointCloud2 input ----------------------------------------------------------------------

NAMES = st.one_of(st.sampled_from(['id', 'u', 'v', 'sigma', '', 'rgb']), st.text(max_size=9))


@st.composite
def pointcloud_cdr(draw):
    """Draw a rosbags-serialised PointCloud2 with arbitrary (valid CDR) field values."""
    uint32 = st.integers(0, 2 ** 32 - 1)
    fields = [T['sensor_msgs/msg/PointField'](name=name, offset=offset, datatype=datatype,
                                              count=count)
              for name, offset, datatype, count in draw(st.lists(
                  st.tuples(NAMES, uint32, st.integers(0, 255), uint32), max_size=5))]
    msg = T[POINT_CLOUD2](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=draw(st.integers(-2 ** 31, 2 ** 31 - 1)),
                                                   nanosec=draw(uint32)),
            frame_id=draw(st.text(max_size=12))),
        height=draw(uint32), width=draw(uint32), fields=fields,
        is_bigendian=draw(st.booleans()), point_step=draw(uint32), row_step=draw(uint32),
        data=np.frombuffer(draw(st.binary(max_size=64)), np.uint8).copy(),
        is_dense=draw(st.booleans()))
    return bytes(TYPESTORE.serialize_cdr(msg, POINT_CLOUD2, little_endian=True))


def corrupt(raw: bytes, kind: str, where: int, value: int, extra: bytes) -> bytes:
    """Cut, overwrite one byte, append or splice in bytes past the encapsulation header."""
    position = 2 + where % (len(raw) - 2)  # keep the little-endian encapsulation
    if kind == 'cut':
        return raw[:position]
    if kind == 'byte':
        return raw[:position] + bytes([value]) + raw[position + 1:]
    if kind == 'append':
        return raw + extra
    if kind == 'splice':
        return raw[:position] + extra + raw[position:]
    return raw


def rosbags_or_none(raw):
    """Return rosbags' decoding of ``raw``, or None when it refuses the bytes."""
    try:
        return TYPESTORE.deserialize_cdr(raw, POINT_CLOUD2)
    except Exception:  # noqa: B902 - any refusal counts; which one is rosbags' business
        return None


def assert_same_cloud(got, expected):
    """Assert every attribute of the two PointCloud2 messages is equal."""
    assert got.header.stamp.sec == expected.header.stamp.sec
    assert got.header.stamp.nanosec == expected.header.stamp.nanosec
    assert got.header.frame_id == expected.header.frame_id
    for name in ('height', 'width', 'is_bigendian', 'point_step', 'row_step', 'is_dense'):
        assert getattr(got, name) == getattr(expected, name), name
        assert type(getattr(got, name)) is type(getattr(expected, name)), name
    assert [tuple(f) for f in got.fields] == [
        (f.name, f.offset, f.datatype, f.count) for f in expected.fields]
    assert got.data.dtype == np.uint8 and bytes(got.data) == bytes(expected.data)


@settings(FUZZ, max_examples=300)
@given(raw=pointcloud_cdr())
def test_pointcloud2_decodes_as_rosbags_does(raw):
    got = decode_pointcloud2(raw)
    assert got is not None
    assert_same_cloud(got, TYPESTORE.deserialize_cdr(raw, POINT_CLOUD2))


@settings(FUZZ, max_examples=600)
@given(raw=pointcloud_cdr(), kind=st.sampled_from(['cut', 'byte', 'append', 'splice']),
       where=st.integers(0, 10 ** 6), value=st.integers(0, 255),
       extra=st.binary(min_size=1, max_size=9))
def test_corrupted_pointcloud2_is_refused_exactly_when_rosbags_refuses(raw, kind, where,
                                                                       value, extra):
    raw = corrupt(raw, kind, where, value, extra)
    expected = rosbags_or_none(raw)
    got = decode_pointcloud2(raw)
    assert (got is None) == (expected is None)
    if got is not None:
        assert_same_cloud(got, expected)


def test_pointcloud2_defers_on_what_it_does_not_read():
    msg = T[POINT_CLOUD2](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=1, nanosec=2), frame_id='camera'),
        height=1, width=0, fields=[T['sensor_msgs/msg/PointField'](
            name=name, offset=0, datatype=7, count=1) for name in 'abc'],
        is_bigendian=False, point_step=0, row_step=0, data=np.zeros(0, np.uint8),
        is_dense=True)
    little = bytes(TYPESTORE.serialize_cdr(msg, POINT_CLOUD2, little_endian=True))
    big = bytes(TYPESTORE.serialize_cdr(msg, POINT_CLOUD2, little_endian=False))
    assert decode_pointcloud2(little) is not None
    assert decode_pointcloud2(big) is None  # rosbags decodes big-endian CDR itself
    assert decode_pointcloud2(memoryview(little)) is None
    assert decode_pointcloud2(little, max_sequence_length=2) is None  # three fields
    assert decode_pointcloud2(b'') is None and decode_pointcloud2(b'\x00\x01') is None


def test_jazzy_layout_check():
    assert has_jazzy_pointcloud2(get_typestore(Stores.ROS2_JAZZY))
    assert not has_jazzy_pointcloud2(get_typestore(Stores.EMPTY))


# Replay: outputs and detections ---------------------------------------------------------

DATA = Path(__file__).resolve().parent / 'data'


@pytest.mark.parametrize('name', ['smooth_zoom', 'dropouts'])
def test_replay_writes_rosbags_serialisations_of_its_poses(tmp_path, name):
    bag = DATA / name
    report = replay.replay(replay.ReplayOptions(bag=str(bag), map_file=str(bag / 'map.yaml'),
                                                out=str(tmp_path / 'out')))
    params, _ = replay.load_parameters(str(bag / 'map.yaml'), None, 'localizer')
    size = image_size(params)
    with BagReader(str(tmp_path / 'out')) as reader:
        raws = list(reader.raw_messages())
    assert report.published > 0 and len(raws) == 3 * report.published
    with BagReader(str(bag)) as reader:
        log_times = {pose_stamp: raw.log_time_ns for raw, pose_stamp in (
            (raw, decode_pointcloud(reader.deserialize(raw.data, raw.msgtype)).stamp_ns)
            for raw in reader.raw_messages(['/detections']))}
    for index, pose in enumerate(report.poses):
        sec, nanosec = divmod(pose.stamp_ns, 1_000_000_000)
        expected = reference_messages(TYPESTORE, params['map_frame'], size, sec, nanosec,
                                      pose)
        written = raws[3 * index:3 * index + 3]
        assert [raw.topic for raw in written] == ['/pose', '/pose_with_covariance',
                                                  '/camera_info']
        assert all(raw.log_time_ns == log_times[pose.stamp_ns] for raw in written)
        assert [raw.data for raw in written] == [
            bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__)) for msg in expected]


def test_message_reader_reads_pointclouds_directly_and_the_rest_with_rosbags(tmp_path):
    with BagReader(str(DATA / 'smooth_zoom')) as reader:
        read = replay.message_reader(reader)
        for raw in reader.raw_messages():
            msg = read(raw)
            reference = reader.deserialize(raw.data, raw.msgtype)
            if raw.msgtype == POINT_CLOUD2:
                assert isinstance(msg, PointCloud2)
                assert_same_cloud(msg, reference)
            else:
                assert type(msg) is type(reference) and msg == reference
        cloud = next(reader.raw_messages(['/detections']))
        big_endian = bytes(TYPESTORE.serialize_cdr(reader.deserialize(
            cloud.data, cloud.msgtype), POINT_CLOUD2, little_endian=False))
        msg = read(RawMessage(cloud.topic, cloud.msgtype, cloud.log_time_ns, big_endian))
        assert not isinstance(msg, PointCloud2)  # rosbags decoded it
        assert_same_cloud(decode_pointcloud2(cloud.data), msg)
        for garbage in (cloud.data[:40], cloud.data + b'\x00' * 4, b'\x00\x01\x00'):
            with pytest.raises(BagError) as raised:
                read(RawMessage(cloud.topic, cloud.msgtype, 0, garbage))
            with pytest.raises(BagError) as expected:
                reader.deserialize(garbage, cloud.msgtype)
            assert str(raised.value) == str(expected.value)


@st.composite
def cloud_pair(draw):
    """Draw two detection clouds of one point layout, of any sizes and point values."""
    has_sigma = draw(st.booleans())
    float_datatype = draw(st.sampled_from([FLOAT32, FLOAT64]))
    layout, point_step = pointcloud_layout(has_sigma, float_datatype)
    code = 'f4' if float_datatype == FLOAT32 else 'f8'
    dtype = np.dtype({'names': [name for name, _, _ in layout],
                      'formats': ['i4'] + [code] * (len(layout) - 1),
                      'offsets': [offset for _, offset, _ in layout], 'itemsize': point_step})
    floats = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([np.nan, np.inf, 0.0, -1.0]))
    raws = []
    for _ in range(2):
        n = draw(st.integers(1, 12))
        points = np.zeros(n, dtype)
        points['id'] = draw(st.lists(st.integers(-3, 20), min_size=n, max_size=n))
        for name, _, _ in layout[1:]:
            points[name] = draw(st.lists(floats, min_size=n, max_size=n))
        msg = T[POINT_CLOUD2](
            header=T['std_msgs/msg/Header'](
                stamp=T['builtin_interfaces/msg/Time'](sec=draw(st.integers(0, 2 ** 31 - 1)),
                                                       nanosec=draw(st.integers(0, 10 ** 9))),
                frame_id=draw(st.text(max_size=9))),
            height=1, width=n, is_bigendian=False, point_step=point_step,
            row_step=n * point_step, is_dense=True, data=points.view(np.uint8).copy(),
            fields=[T['sensor_msgs/msg/PointField'](name=name, offset=offset,
                                                    datatype=datatype, count=1)
                    for name, offset, datatype in layout])
        raws.append(bytes(TYPESTORE.serialize_cdr(msg, POINT_CLOUD2, little_endian=True)))
    return raws


def full_route(raw):
    """Return what replay read PointCloud2 CDR as before CloudFrameReader: frame or refusal."""
    msg = decode_pointcloud2(raw)
    if msg is None:
        return 'deferred', None
    try:
        return 'frame', decode_pointcloud(msg)
    except MalformedMessageError as error:
        return 'refused', str(error)


@settings(FUZZ, max_examples=400)
@given(raws=cloud_pair(), kind=st.sampled_from(['none', 'cut', 'byte', 'append', 'splice']),
       where=st.integers(0, 10 ** 6), value=st.integers(0, 255),
       extra=st.binary(min_size=1, max_size=9))
def test_cloud_frame_reader_reads_repeated_layouts_as_the_full_route(raws, kind, where, value,
                                                                     extra):
    first, second = raws[0], corrupt(raws[1], kind, where, value, extra)
    reader = CloudFrameReader()
    for raw in (first, second):
        expected = full_route(raw)
        try:
            frame = reader(raw)
            got = ('deferred', None) if frame is None else ('frame', frame)
        except MalformedMessageError as error:
            got = ('refused', str(error))
        assert got[0] == expected[0]
        if got[0] == 'frame':
            assert_same_frame(got[1], expected[1])
        else:
            assert got[1] == expected[1]
    first_plain = full_route(first)[0] == 'frame' and decode_pointcloud2(first) is not None
    if kind == 'none' and first_plain and full_route(second)[0] == 'frame':
        assert reader.repeats == 1  # the second message took the short route


def test_replay_reads_every_detection_of_a_bag_by_the_short_route():
    with BagReader(str(DATA / 'smooth_zoom')) as reader:
        direct = CloudFrameReader(reader.typestore.max_sequence_length)
        read = replay.frame_reader(reader, decode_pointcloud, direct)
        raws = list(reader.raw_messages(['/detections']))
        frames = [read(raw) for raw in raws]
        for raw, frame in zip(raws, frames):
            assert_same_frame(frame, decode_pointcloud(reader.deserialize(raw.data,
                                                                          raw.msgtype)))
    assert len(frames) > 50 and direct.repeats == len(frames) - 1
