"""Bag I/O: rosbag2 directories (v8, v9), bare MCAP (none/zstd/lz4), embedded types, QoS."""

import shutil
import zlib

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer as McapWriter
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from uncal_localizer.bags import BagError, BagReader, BagWriter, default_qos
from uncal_localizer.bags.mcap_chunks import ordered_chunks
from uncal_localizer.detections.apriltag import decode_apriltag
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.detections.msg_definitions import register_detection_types
from uncal_localizer.detections.pointcloud import decode_pointcloud, encode_pointcloud
import yaml
import zstandard

APRILTAG = 'apriltag_msgs/msg/AprilTagDetectionArray'
CLOUD = 'sensor_msgs/msg/PointCloud2'
BLOB = 'test_msgs_unknown/msg/Blob'
POSE = 'geometry_msgs/msg/PoseStamped'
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


FAST_TOPICS = (('/detections', CLOUD), ('/tags', APRILTAG), ('/pose', POSE))


def _pose(store, stamp_ns: int):
    types = store.types
    pose = types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=1.0, y=2.0, z=3.0),
        orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
    return types[POSE](header=_header(store, stamp_ns), pose=pose)


def _fast_messages(store, count: int = 60):
    """Return (topic, msgtype, log time, CDR bytes): three topics, log times shuffled."""
    stamps = np.random.default_rng(7).permutation(count) * 1_000 + 1_700_000_000_000_000_000
    pose = _pose(store, 5)
    messages = []
    for index, stamp in enumerate(stamps.tolist()):
        topic, msgtype = FAST_TOPICS[index % 3]
        msg = (_cloud(store, stamp)[1] if topic == '/detections'
               else _tags(store, stamp, index) if topic == '/tags' else pose)
        messages.append((topic, msgtype, stamp, bytes(store.serialize_cdr(msg, msgtype))))
    return messages


def _write_fast(path, store, messages, version, compress, chunk_size=2_000):
    """Write with BagWriter in chunks of about ``chunk_size`` bytes; return the .mcap."""
    with BagWriter(str(path), store, version=version, compress=compress,
                   chunk_size=chunk_size) as writer:
        writer.add_topic('/tags', APRILTAG, qos=[default_qos(reliable=False, depth=5)])
        for topic, msgtype, stamp, data in messages:
            writer.write_raw(topic, stamp, data, msgtype)
        return writer.mcap_path


@pytest.mark.parametrize('version', [8, 9])
@pytest.mark.parametrize('compress', [False, True])
def test_packed_mcap_reads_back_identically_everywhere(tmp_path, version, compress):
    store = _store()
    messages = _fast_messages(store)
    mcap_path = _write_fast(tmp_path / 'bag', store, messages, version, compress)
    expected = sorted(messages, key=lambda m: m[2])  # log times are distinct
    counts = {topic: sum(1 for m in messages if m[0] == topic) for topic, _ in FAST_TOPICS}

    with open(mcap_path, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True)
        assert reader.get_header().profile == 'ros2'
        read = [(channel.topic, schema.name, message.log_time, bytes(message.data))
                for schema, channel, message
                in reader.iter_messages(log_time_order=True)]
        summary = reader.get_summary()
    assert read == expected
    statistics = summary.statistics
    assert statistics.message_count == len(messages)
    assert statistics.chunk_count == len(summary.chunk_indexes) > 3
    assert statistics.schema_count == statistics.channel_count == 3
    assert (statistics.message_start_time, statistics.message_end_time) == (
        expected[0][2], expected[-1][2])
    assert {summary.channels[cid].topic: n
            for cid, n in statistics.channel_message_counts.items()} == counts
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {s.name: s.data.decode() for s in summary.schemas.values()} == {
        msgtype: store.generate_msgdef(msgtype, ros_version=2)[0]
        for _, msgtype in FAST_TOPICS}
    assert {c.topic: c.metadata['topic_type_hash'] for c in summary.channels.values()} == {
        topic: store.hash_rihs01(msgtype) for topic, msgtype in FAST_TOPICS}
    assert all(i.compression == ('zstd' if compress else '') for i in summary.chunk_indexes)

    with AnyReader([tmp_path / 'bag'], default_typestore=_store()) as any_reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in any_reader.connections} == {
            topic: (msgtype, counts[topic]) for topic, msgtype in FAST_TOPICS}
        read = [(c.topic, c.msgtype, stamp, bytes(raw))
                for c, stamp, raw in any_reader.messages()]
        assert read == expected
        tags = [any_reader.deserialize(raw, c.msgtype)
                for c, _, raw in any_reader.messages() if c.topic == '/tags']
        assert len(tags) == counts['/tags'] and tags[0].detections[0].family == '36h11'
    with Reader(tmp_path / 'bag') as rosbag2_reader:
        assert rosbag2_reader.message_count == len(messages)
        assert [stamp for _, stamp, _ in rosbag2_reader.messages()] == [
            e[2] for e in expected]
        tags_qos = next(c for c in rosbag2_reader.connections if c.topic == '/tags').ext
        assert tags_qos.offered_qos_profiles == [default_qos(reliable=False, depth=5)]

    with BagReader(str(tmp_path / 'bag')) as bag_reader:
        assert {t.name: (t.msgtype, t.message_count) for t in bag_reader.topics.values()} == {
            topic: (msgtype, counts[topic]) for topic, msgtype in FAST_TOPICS}
        assert [tuple(m) for m in bag_reader.raw_messages()] == expected


def _rosbags_bag(path, store, messages, version, compress):
    """Write ``messages`` with rosbags' own Writer, as BagWriter did before."""
    writer = Writer(path, version=version, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connections = {'/tags': writer.add_connection(
            '/tags', APRILTAG, typestore=store,
            offered_qos_profiles=[default_qos(reliable=False, depth=5)])}
        for topic, msgtype, stamp, data in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, msgtype, typestore=store, offered_qos_profiles=[default_qos()])
            writer.write(connections[topic], stamp, data)
    return path / f'{path.name}.mcap'


def _without_paths(info):
    info = dict(info)
    assert info.pop('relative_file_paths') == [info['files'][0]['path']]
    info['files'] = [{k: v for k, v in f.items() if k != 'path'} for f in info['files']]
    return info


@pytest.mark.parametrize('version', [8, 9])
@pytest.mark.parametrize('compress', [False, True])
@pytest.mark.parametrize('count', [0, 1, 60])
def test_packed_bag_metadata_is_what_rosbags_writes(tmp_path, version, compress, count):
    store = _store()
    messages = _fast_messages(store, count)
    ours = _write_fast(tmp_path / 'ours', store, messages, version, compress)
    theirs = _rosbags_bag(tmp_path / 'theirs', store, messages, version, compress)
    ours_info, theirs_info = (
        yaml.safe_load((p.parent / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        for p in (ours, theirs))
    assert ours_info['files'][0]['path'] == ours.name
    assert _without_paths(ours_info) == _without_paths(theirs_info)
    assert ours_info['version'] == version and ours_info['message_count'] == count

    summaries, records = [], []
    for path in (ours, theirs):
        with open(path, 'rb') as stream:
            reader = make_reader(stream, validate_crcs=True)
            summaries.append(reader.get_summary())
            records.append(list(reader.iter_metadata()))
    (our_summary, their_summary), (our_records, their_records) = summaries, records
    assert ({s.name: (s.encoding, s.data) for s in our_summary.schemas.values()}
            == {s.name: (s.encoding, s.data) for s in their_summary.schemas.values()})
    # The channel's QoS is byte for byte rosbags'; rosbag2 adds the type hash.
    assert ({c.topic: (c.message_encoding, c.metadata['offered_qos_profiles'],
                       c.metadata['topic_type_hash']) for c in our_summary.channels.values()}
            == {c.topic: (c.message_encoding, c.metadata['offered_qos_profiles'],
                          store.hash_rihs01(next(m for t, m in FAST_TOPICS if t == c.topic)))
                for c in their_summary.channels.values()})
    for summary in summaries:
        for channel in summary.channels.values():
            entry = next(e['topic_metadata'] for e in ours_info['topics_with_message_count']
                         if e['topic_metadata']['name'] == channel.topic)
            profiles = entry['offered_qos_profiles']
            assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == (
                yaml.safe_load(profiles) if version == 8 else profiles)
    assert [r.name for r in our_records] == [r.name for r in their_records] == ['rosbag2']
    assert _without_paths(yaml.safe_load(our_records[0].metadata['serialized_metadata'])) == \
        _without_paths(yaml.safe_load(their_records[0].metadata['serialized_metadata']))
    statistics = our_summary.statistics
    assert statistics.message_count == their_summary.statistics.message_count == count
    assert statistics.channel_message_counts == their_summary.statistics.channel_message_counts


def _uint(data, at: int, size: int) -> int:
    return int.from_bytes(data[at:at + size], 'little')


def test_packed_mcap_indexes_point_at_their_records(tmp_path):
    store = _store()
    messages = _fast_messages(store)
    mcap_path = _write_fast(tmp_path / 'bag', store, messages, 8, True, chunk_size=3_000)
    data = mcap_path.read_bytes()
    with open(mcap_path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    chunk, message_index, message = 0x06, 0x07, 0x05
    seen = 0
    for index in summary.chunk_indexes:
        assert data[index.chunk_start_offset] == chunk
        indexes_start = index.chunk_start_offset + index.chunk_length
        assert min(index.message_index_offsets.values()) == indexes_start
        records = zstandard.ZstdDecompressor().decompress(
            data[indexes_start - index.compressed_size:indexes_start],
            max_output_size=index.uncompressed_size)
        assert len(records) == index.uncompressed_size
        index_bytes = 0
        for channel_id, offset in index.message_index_offsets.items():
            assert data[offset] == message_index and _uint(data, offset + 9, 2) == channel_id
            length = _uint(data, offset + 1, 8)
            index_bytes += 9 + length
            entries = np.frombuffer(data[offset + 15:offset + 9 + length], dtype='<u8')
            for log_time, position in entries.reshape(-1, 2).tolist():
                assert records[position] == message
                assert _uint(records, position + 9, 2) == channel_id
                assert _uint(records, position + 15, 8) == log_time
                assert index.message_start_time <= log_time <= index.message_end_time
                seen += 1
        assert index.message_index_length == index_bytes
    assert seen == len(messages)

    kinds = [type(record).__name__ for record in StreamReader(
        str(mcap_path), emit_chunks=True, validate_crcs=True).records]
    assert kinds[0] == 'Header' and kinds[-1] == 'Footer'
    data_end = kinds.index('DataEnd')
    assert set(kinds[1:data_end - 1]) == {'Chunk', 'MessageIndex'}
    assert kinds[data_end - 1] == 'Metadata'
    offsets = [r for r in StreamReader(str(mcap_path)).records
               if type(r).__name__ == 'SummaryOffset']
    assert sorted(o.group_opcode for o in offsets) == [0x03, 0x04, 0x08, 0x0B, 0x0D]
    for summary_offset in offsets:  # schemas, channels, statistics, chunk/metadata indexes
        assert data[summary_offset.group_start] == summary_offset.group_opcode
    # The footer's summary CRC covers the summary through the footer's summary_offset_start
    # (the mcap library does not check it).
    footer = len(data) - 8 - 29
    assert data[footer] == 0x02 and data[-8:] == data[:8] == b'\x89MCAP0\r\n'
    summary_start = _uint(data, footer + 9, 8)
    assert zlib.crc32(data[summary_start:footer + 25]) == _uint(data, footer + 25, 4)


def test_writer_refuses_a_topic_twice_and_writes_after_close(tmp_path):
    store = _store()
    writer = BagWriter(str(tmp_path / 'bag'), store)
    writer.add_topic('/pose', POSE)
    with pytest.raises(ValueError, match='added already'):
        writer.add_topic('/pose', POSE)
    data = bytes(store.serialize_cdr(_pose(store, 1), POSE))
    writer.write_raw('/pose', 1.9, data, POSE)  # a float log time: int() of it, as before
    for bad in (-1, 2 ** 64, float('nan'), 'soon'):
        with pytest.raises(ValueError, match='not a time in nanoseconds'):
            writer.write_raw('/pose', bad, data, POSE)
    writer.close()
    writer.close()
    with pytest.raises(ValueError, match='closed'):
        writer.write_raw('/pose', 2, b'\x00\x01\x00\x00', POSE)
    with BagReader(str(tmp_path / 'bag')) as reader:
        assert [m.log_time_ns for m in reader.raw_messages()] == [1]
