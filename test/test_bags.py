"""Bag I/O: rosbag2 directories (v8, v9), bare MCAP (none/zstd/lz4), embedded types, QoS."""

import shutil

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer as McapWriter
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from uncal_localizer.bags import BagError, BagReader, BagWriter, default_qos
from uncal_localizer.bags.mcap_chunks import ordered_chunks
from uncal_localizer.detections.apriltag import decode_apriltag
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.msg_definitions import register_detection_types
from uncal_localizer.detections.pointcloud import decode_pointcloud, encode_pointcloud
import yaml

APRILTAG = 'apriltag_msgs/msg/AprilTagDetectionArray'
CLOUD = 'sensor_msgs/msg/PointCloud2'
BLOB = 'test_msgs_unknown/msg/Blob'
BLOB_DEFINITION = 'string label\nint32[] values\n'


def _store(with_detections: bool = True, with_blob: bool = False):
    store = get_typestore(Stores.ROS2_JAZZY)
    if with_detections:
        register_detection_types(store)
    if with_blob:
        store.register(get_types_from_msg(BLOB_DEFINITION, BLOB))
    return store


def _header(store, stamp_ns: int, frame_id: str = 'camera_optical'):
    time_class = store.types['builtin_interfaces/msg/Time']
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return store.types['std_msgs/msg/Header'](stamp=time_class(sec=sec, nanosec=nanosec),
                                              frame_id=frame_id)


def _cloud(store, stamp_ns: int, n: int = 5):
    rng = np.random.default_rng(stamp_ns % 1000)
    frame = DetectionFrame(stamp_ns=stamp_ns, frame_id='camera_optical',
                           ids=np.arange(n) + 1, pixels=rng.uniform(0, 640, (n, 2)))
    types = store.types
    return frame, encode_pointcloud(frame, types['sensor_msgs/msg/PointCloud2'],
                                    types['sensor_msgs/msg/PointField'],
                                    header_class=types['std_msgs/msg/Header'],
                                    time_class=types['builtin_interfaces/msg/Time'])


def _tags(store, stamp_ns: int, tag_id: int = 3):
    types = store.types
    point = types['apriltag_msgs/msg/Point']
    detection = types['apriltag_msgs/msg/AprilTagDetection'](
        family='36h11', id=tag_id, hamming=0, goodness=0.0, decision_margin=40.0,
        centre=point(x=100.0, y=120.0),
        corners=[point(x=90.0, y=130.0), point(x=110.0, y=130.0), point(x=110.0, y=110.0),
                 point(x=90.0, y=110.0)], homography=np.zeros(9))
    return types[APRILTAG](header=_header(store, stamp_ns), detections=[detection])


def _blob(store, label: str):
    return store.types[BLOB](label=label, values=np.array([1, 2, 3], dtype=np.int32))


@pytest.mark.parametrize('version', [8, 9])
def test_rosbag2_directory_round_trip_in_log_time_order(tmp_path, version):
    store = _store()
    path = tmp_path / 'bag'
    stamps = [30, 10, 20, 50, 40]
    with BagWriter(str(path), store, version=version) as writer:
        writer.add_topic('/detections', CLOUD)
        writer.add_topic('/tags', APRILTAG, qos=[default_qos(reliable=False, depth=5)])
        for stamp in stamps:  # deliberately out of order, two topics interleaved
            writer.write('/detections', stamp, _cloud(store, stamp)[1])
            writer.write('/tags', stamp + 1, _tags(store, stamp))
    metadata = yaml.safe_load((path / 'metadata.yaml').read_text())
    assert metadata['rosbag2_bagfile_information']['version'] == version

    with BagReader(str(path)) as reader:  # a fresh Jazzy store: apriltag from the schema
        assert APRILTAG not in get_typestore(Stores.ROS2_JAZZY).fielddefs
        assert set(reader.topics) == {'/detections', '/tags'}
        assert reader.topics['/tags'].message_count == len(stamps)
        messages = list(reader.messages())
    times = [m.log_time_ns for m in messages]
    assert times == sorted(times) and len(times) == 2 * len(stamps)
    for topic, msgtype, log_time, msg in messages:
        if topic == '/detections':
            assert msgtype == CLOUD
            frame = decode_pointcloud(msg)
            expected, _ = _cloud(store, log_time)
            assert frame.stamp_ns == log_time
            assert np.array_equal(frame.pixels, expected.pixels)
        else:
            frame = decode_apriltag(msg)
            assert frame.ids.tolist() == [30, 31, 32, 33, 34]


def test_written_bag_opens_with_rosbags_and_mcap_as_ros2_record_writes(tmp_path):
    store = _store()
    path = tmp_path / 'bag'
    with BagWriter(str(path), store, compress=True) as writer:
        for stamp in range(1, 11):
            writer.write('/detections', stamp * 100, _cloud(store, stamp * 100)[1])
            writer.write('/tags', stamp * 100, _tags(store, stamp * 100))
        mcap_path = writer.mcap_path
    with AnyReader([path], default_typestore=_store()) as reader:
        counts = {}
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            assert msg.header.stamp.nanosec == timestamp
    assert counts == {'/detections': 10, '/tags': 10}
    with open(mcap_path, 'rb') as stream:
        mcap = make_reader(stream)
        assert mcap.get_header().profile == 'ros2'
        summary = mcap.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert all(b'offered_qos_profiles' in str(c.metadata).encode()
                   for c in summary.channels.values())
        apriltag_schema = next(s for s in summary.schemas.values() if s.name == APRILTAG)
        assert b'MSG: apriltag_msgs/AprilTagDetection' in apriltag_schema.data
        assert sum(1 for _ in mcap.iter_messages()) == 20


def _bare_mcap(path, compression, store, embed: bool = True, chunked: bool = True,
               order=(1, 2, 3, 4)):
    """Write an .mcap as rosbag2's recorder does: profile ros2, ros2msg schemas, cdr."""
    qos = yaml.safe_dump([{'history': 1, 'depth': 10, 'reliability': 1, 'durability': 2}])
    with open(path, 'wb') as stream:
        writer = McapWriter(stream, compression=compression, use_chunking=chunked)
        writer.start(profile='ros2', library='rosbag2 (test)')
        ids = {}
        for topic, msgtype in (('/detections', CLOUD), ('/tags', APRILTAG), ('/blob', BLOB)):
            text = store.generate_msgdef(msgtype, ros_version=2)[0] if embed else ''
            schema = writer.register_schema(msgtype, 'ros2msg', text.encode())
            ids[topic] = writer.register_channel(topic, 'cdr', schema,
                                                 {'offered_qos_profiles': qos})
        for index in order:
            stamp = index * 1_000_000
            writer.add_message(ids['/detections'], stamp,
                               bytes(store.serialize_cdr(_cloud(store, stamp)[1], CLOUD)),
                               stamp)
            writer.add_message(ids['/tags'], stamp + 1,
                               bytes(store.serialize_cdr(_tags(store, stamp, index), APRILTAG)),
                               stamp + 1)
            if embed:
                writer.add_message(ids['/blob'], stamp + 2,
                                   bytes(store.serialize_cdr(_blob(store, str(index)), BLOB)),
                                   stamp + 2)
        writer.finish()


@pytest.mark.parametrize('compression', [CompressionType.NONE, CompressionType.ZSTD,
                                         CompressionType.LZ4])
def test_bare_mcap_with_embedded_definitions(tmp_path, compression):
    store = _store(with_blob=True)
    path = tmp_path / 'recorded.mcap'
    _bare_mcap(path, compression, store)
    with BagReader(str(path)) as reader:
        assert reader.topics['/blob'].msgtype == BLOB
        messages = list(reader.messages())
    assert [m.log_time_ns for m in messages] == sorted(m.log_time_ns for m in messages)
    blobs = [m.msg for m in messages if m.topic == '/blob']
    assert [b.label for b in blobs] == ['1', '2', '3', '4']  # only the bag defines Blob
    assert blobs[0].values.tolist() == [1, 2, 3]
    tags = [decode_apriltag(m.msg).ids[0] for m in messages if m.topic == '/tags']
    assert tags == [10, 20, 30, 40]


def test_unindexed_mcap_comes_out_in_log_time_order(tmp_path):
    store = _store(with_blob=True)
    path = tmp_path / 'unindexed.mcap'
    _bare_mcap(path, CompressionType.NONE, store, chunked=False, order=(3, 1, 4, 2))
    with BagReader(str(path)) as reader:
        times = [m.log_time_ns for m in reader.raw_messages(['/detections'])]
    assert times == [1_000_000, 2_000_000, 3_000_000, 4_000_000]


def test_detection_types_fall_back_when_the_bag_embeds_no_definition(tmp_path):
    store = _store(with_blob=True)
    path = tmp_path / 'no_schemas.mcap'
    _bare_mcap(path, CompressionType.ZSTD, store, embed=False)
    with BagReader(str(path)) as reader:
        assert reader.topics['/tags'].definition == ''
        tags = [m.msg for m in reader.messages(['/tags'])]
    assert [decode_apriltag(t).ids[0] for t in tags] == [10, 20, 30, 40]


def test_metadata_qos_differing_from_mcap_channel_qos_still_reads_everything(tmp_path):
    """Pairing connections by QoS (rosbags' directory reader) yields nothing for this bag."""
    store = _store()
    path = tmp_path / 'trap'
    with BagWriter(str(path), store) as writer:
        for stamp in range(1, 21):
            writer.write('/detections', stamp, _cloud(store, stamp)[1])
    metadata_path = path / 'metadata.yaml'
    metadata = yaml.safe_load(metadata_path.read_text())
    topic = metadata['rosbag2_bagfile_information']['topics_with_message_count'][0]
    profiles = yaml.safe_load(topic['topic_metadata']['offered_qos_profiles'])
    profiles[0]['reliability'], profiles[0]['depth'] = 2, 5  # best effort, as a recorder saw
    topic['topic_metadata']['offered_qos_profiles'] = yaml.safe_dump(profiles)
    metadata_path.write_text(yaml.safe_dump(metadata))

    with AnyReader([path], default_typestore=store) as rosbags_reader:
        assert sum(1 for _ in rosbags_reader.messages()) == 0, 'the trap no longer bites'
    with BagReader(str(path)) as reader:
        assert reader.topics['/detections'].message_count == 20
        stamps = [decode_pointcloud(m.msg).stamp_ns for m in reader.messages()]
    assert stamps == list(range(1, 21))


def test_message_compressed_and_split_bags(tmp_path):
    store = _store()
    path = tmp_path / 'compressed'
    writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with writer:
        connection = writer.add_connection('/detections', CLOUD, typestore=store)
        for stamp in range(1, 6):
            writer.write(connection, stamp, store.serialize_cdr(_cloud(store, stamp)[1], CLOUD))
    with BagReader(str(path)) as reader:
        assert [decode_pointcloud(m.msg).stamp_ns for m in reader.messages()] == [1, 2, 3, 4, 5]

    # A recorder that died before writing metadata.yaml leaves split .mcap files only.
    split = tmp_path / 'split'
    split.mkdir()
    for part, order in enumerate(((1, 3), (2, 4))):
        _bare_mcap(split / f'split_{part}.mcap', CompressionType.ZSTD, _store(with_blob=True),
                   order=order)
    with BagReader(str(split)) as reader:
        stamps = [m.log_time_ns for m in reader.raw_messages(['/detections'])]
    assert stamps == [1_000_000, 2_000_000, 3_000_000, 4_000_000]


def test_bad_paths_raise_bag_error(tmp_path):
    with pytest.raises(BagError, match='does not exist'):
        BagReader(str(tmp_path / 'missing'))
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='not a rosbag2 bag'):
        BagReader(str(tmp_path / 'empty'))
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(b'not an mcap file at all' * 10)
    with pytest.raises(BagError, match='not a readable MCAP'):
        BagReader(str(garbage))
    store = _store()
    path = tmp_path / 'bag'
    with BagWriter(str(path), store) as writer:
        writer.write('/detections', 1, _cloud(store, 1)[1])
    shutil.move(str(path / 'bag.mcap'), str(tmp_path / 'moved.mcap'))
    with pytest.raises(BagError, match='missing'):
        BagReader(str(path))
    with pytest.raises(FileExistsError):
        BagWriter(str(path), store)


def test_failed_write_leaves_no_half_bag(tmp_path):
    store = _store()
    path = tmp_path / 'bag'
    with pytest.raises(RuntimeError):
        with BagWriter(str(path), store) as writer:
            writer.write('/detections', 1, _cloud(store, 1)[1])
            raise RuntimeError('simulated failure')
    assert not path.exists()


def _timed_mcap(path, compression, chunks):
    """Write chunks of (topic, log time) messages (one MCAP chunk each), file order kept."""
    with open(path, 'wb') as stream:
        writer = McapWriter(stream, compression=compression, chunk_size=1 << 30)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema(BLOB, 'ros2msg', BLOB_DEFINITION.encode())
        ids = {topic: writer.register_channel(topic, 'cdr', schema) for topic in ('/a', '/b')}
        for number, chunk in enumerate(chunks):
            for position, (topic, stamp) in enumerate(chunk):
                writer.add_message(ids[topic], stamp, f'{number}.{position}'.encode(), stamp)
            writer._Writer__finalize_chunk()  # one chunk per list, as a recorder's flushes
        writer.finish()


@pytest.mark.parametrize('compression', [CompressionType.NONE, CompressionType.ZSTD,
                                         CompressionType.LZ4])
@pytest.mark.parametrize('chunks, chunk_by_chunk', [
    # in time order, with messages out of order and ties inside chunks and across them
    ([[('/a', 5), ('/b', 3), ('/a', 3), ('/b', 5)], [('/a', 5), ('/b', 9), ('/a', 7)],
      [('/b', 12), ('/a', 10)]], True),
    # chunks written out of time order but disjoint
    ([[('/a', 20), ('/b', 21)], [('/a', 1), ('/b', 2)], [('/b', 30)]], True),
    # overlapping chunks: the library interleaves them
    ([[('/a', 1), ('/b', 10)], [('/a', 5), ('/b', 6)], [('/a', 8), ('/b', 2)]], False),
    # touching in time with the later chunk first in the file
    ([[('/a', 10), ('/b', 12)], [('/a', 4), ('/b', 10)]], False),
])
def test_indexed_mcap_reads_in_the_libraries_order(tmp_path, compression, chunks,
                                                   chunk_by_chunk):
    path = tmp_path / 'timed.mcap'
    _timed_mcap(path, compression, chunks)
    for topics in (None, ['/a'], ['/b']):
        with open(path, 'rb') as stream:
            reader = make_reader(stream)
            expected = [(channel.topic, message.log_time, bytes(message.data))
                        for _, channel, message in reader.iter_messages(
                            topics=topics, log_time_order=True)]
            ids = None if topics is None else {
                cid for cid, channel in reader.get_summary().channels.items()
                if channel.topic in topics}
            ordered = ordered_chunks(reader.get_summary().chunk_indexes, ids)
        assert (ordered is not None) == chunk_by_chunk
        with BagReader(str(path)) as bag:
            got = [(raw.topic, raw.log_time_ns, raw.data) for raw in bag.raw_messages(topics)]
        assert got == expected
        assert len(got) == sum(1 for chunk in chunks for topic, _ in chunk
                               if topics is None or topic in topics)


def test_a_chunk_cut_short_raises_bag_error(tmp_path):
    path = tmp_path / 'timed.mcap'
    _timed_mcap(path, CompressionType.NONE, [[('/a', 1), ('/b', 2)], [('/a', 3)]])
    with open(path, 'rb') as stream:
        first = make_reader(stream).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    # The first chunk's records say they run 100 bytes further than the chunk holds.
    records_length_at = first.chunk_start_offset + 9 + 28 + 4
    length = int.from_bytes(data[records_length_at:records_length_at + 8], 'little')
    data[records_length_at:records_length_at + 8] = (length + 100).to_bytes(8, 'little')
    path.write_bytes(bytes(data))
    with BagReader(str(path)) as bag:
        with pytest.raises(BagError, match='corrupt MCAP data'):
            list(bag.raw_messages())
