"""
Recovery of MCAP files cut short: real bags cut everywhere, checked message by message.

Bags are written by this package's writer (uncompressed, zstd), by rosbags' rosbag2 writer
(uncompressed, zstd chunks, zstd per message) and by the mcap library as a recorder would
(lz4, zstd, uncompressed), then cut at every chunk boundary, inside every chunk (header,
payload, last byte), inside records and in the summary. What must come back is worked out
from the intact file with the mcap library (its chunk and message indexes): every message
of the chunks that are whole, and of the cut chunk the messages whose records end inside
the bytes its compression can give back (all of an uncompressed chunk's complete records;
a compressed chunk's whole zstd or lz4 blocks), in log-time order.
"""

import io
from pathlib import Path
import shutil

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import breakup_chunk, StreamReader
from mcap.writer import CompressionType, Writer as LibraryWriter
import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from uncal_localizer.bags import BagError, BagReader, BagWriter
from uncal_localizer.bags.recovery import needs_recovery
from uncal_localizer.tools import replay
import yaml
import zstandard

DATA = Path(__file__).resolve().parent / 'data'
STRING = 'std_msgs/msg/String'
POSE = 'geometry_msgs/msg/PoseStamped'
CHUNK = 150_000
COUNT = 1_200


def _store():
    return get_typestore(Stores.ROS2_JAZZY)


def _messages(store, count: int = COUNT):
    """Return (topic, msgtype, log time, CDR) of two topics, strings of ~700 bytes."""
    rng = np.random.default_rng(7)
    types = store.types
    found = []
    for index in range(count):
        stamp = 1_000_000 + 1_000 * index + int(rng.integers(0, 900))  # in time order
        if index % 4 == 3:
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=1, nanosec=index),
                frame_id='map')
            pose = types['geometry_msgs/msg/Pose'](
                position=types['geometry_msgs/msg/Point'](x=float(index), y=0.5, z=-1.0),
                orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
            found.append(('/pose', POSE, stamp, bytes(store.serialize_cdr(
                types[POSE](header=header, pose=pose), POSE))))
        else:
            words = ' '.join(f'{index}-{int(value)}' for value in rng.integers(0, 50, 120))
            found.append(('/text', STRING, stamp, bytes(store.serialize_cdr(
                types[STRING](data=words), STRING))))
    return found


def _own(folder: Path, store, messages, compression: str) -> Path:
    with BagWriter(str(folder / 'bag'), store, compress=compression == 'zstd',
                   chunk_size=CHUNK) as writer:
        for topic, msgtype, stamp, data in messages:
            writer.write_raw(topic, stamp, data, msgtype)
        return writer.mcap_path


def _rosbags(folder: Path, store, messages, compression: str) -> Path:
    writer = Writer(folder / 'bag', version=8, storage_plugin=StoragePlugin.MCAP)
    if compression == 'zstd':
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    elif compression == 'zstd-message':
        writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    elif compression == 'zstd-file':
        writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with writer:
        connections = {}
        for topic, msgtype, stamp, data in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], stamp, data)
    return next((folder / 'bag').glob('*.mcap*'))


def _library(folder: Path, store, messages, compression: str) -> Path:
    path = folder / 'recorded.mcap'
    kind = {'': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
            'lz4': CompressionType.LZ4}[compression]
    with open(path, 'wb') as stream:
        writer = LibraryWriter(stream, compression=kind, chunk_size=CHUNK)
        writer.start(profile='ros2', library='rosbag2 (test)')
        ids = {}
        for topic, msgtype, stamp, data in messages:
            if topic not in ids:
                text = store.generate_msgdef(msgtype, ros_version=2)[0]
                schema = writer.register_schema(msgtype, 'ros2msg', text.encode())
                ids[topic] = writer.register_channel(topic, 'cdr', schema)
            writer.add_message(ids[topic], stamp, data, stamp)
        writer.finish()
    return path


WRITERS = {'own': _own, 'rosbags': _rosbags, 'library': _library}


def _prefix_length(payload: bytes, compression: str) -> int:
    """Bytes of records the compression library gives back from a cut chunk payload."""
    if compression == '':
        return len(payload)
    if compression == 'zstd':
        return len(zstandard.ZstdDecompressor().decompressobj().decompress(payload))
    import lz4.frame

    return len(lz4.frame.LZ4FrameDecompressor().decompress(payload))


def _records(region: bytes) -> list:
    """Return the mcap library's records of a stretch of top-level records."""
    found = []
    try:
        for record in StreamReader(io.BytesIO(region), skip_magic=True).records:
            found.append(record)
    except EndOfFile:  # the stretch ends without a footer
        pass
    return found


class Layout:
    """Every message of an intact file and where its record lies, from the mcap library."""

    def __init__(self, path: Path):
        self.data = path.read_bytes()
        with open(path, 'rb') as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            library_order = [(channel.topic, message.log_time, bytes(message.data))
                             for _, channel, message in reader.iter_messages(
                                 log_time_order=True)]
        topics = {cid: channel.topic for cid, channel in summary.channels.items()}
        self.chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        records = [r for r in StreamReader(io.BytesIO(self.data), emit_chunks=True).records
                   if isinstance(r, Chunk)]
        assert len(records) == len(self.chunks) > 1
        self.messages = []  # (chunk number, record end in the chunk's records, message)
        for number, (index, chunk) in enumerate(zip(self.chunks, records)):
            start = index.chunk_start_offset + index.chunk_length
            region = self.data[start:start + index.message_index_length]
            offsets = sorted(offset for record in _records(region)
                             if isinstance(record, MessageIndex)
                             for _, offset in record.records)
            inner = [r for r in breakup_chunk(chunk, validate_crc=True)
                     if type(r).__name__ == 'Message']
            assert len(inner) == len(offsets)
            for offset, message in zip(offsets, inner):
                end = offset + 9 + 22 + len(message.data)
                self.messages.append((number, end, (topics[message.channel_id],
                                                    message.log_time, bytes(message.data))))
        assert sorted(m[2] for m in self.messages) == sorted(library_order)
        self.summary_start = len(self.data) - 8 - 20 - 9 - 8  # a byte inside the footer

    def payload_at(self, index) -> int:
        """Return the file offset of a chunk's compressed records."""
        return (index.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(index.compression)
                + 8)

    def expected(self, cut: int) -> list:
        """Return the messages that must come back from the file cut at ``cut``."""
        available = {}
        for number, index in enumerate(self.chunks):
            if cut >= index.chunk_start_offset + index.chunk_length:
                available[number] = index.uncompressed_size
            elif cut > self.payload_at(index):
                payload = self.data[self.payload_at(index):cut]
                available[number] = _prefix_length(payload, index.compression)
        kept = [message for number, end, message in self.messages
                if number in available and end <= available[number]]
        return sorted(kept, key=lambda message: message[1])  # stable: ties in file order

    def cuts(self) -> dict:
        """Return {cut offset: kind} at chunk boundaries, inside chunks and records."""
        points = {}
        for index in self.chunks:
            start, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
            points[start] = 'boundary'
            points[end] = 'boundary'  # between the chunk and its message indexes
            points[end + index.message_index_length] = 'boundary'
        for index in self.chunks:  # boundaries win where a point is both
            start, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
            points.setdefault(end + 5, 'message index')
            points.setdefault(start + 5, 'chunk')  # inside the chunk's record header
            points.setdefault(start + 30, 'chunk')  # inside its chunk header
            payload = self.payload_at(index)
            for part in range(0, 8):
                points.setdefault(payload + part * index.compressed_size // 8, 'chunk')
            points.setdefault(end - 1, 'chunk')
            if index.compression == '':  # inside records and at their ends
                number = self.chunks.index(index)
                ends = [e for n, e, _ in self.messages if n == number]
                for record_end in ends[1:len(ends):max(1, len(ends) // 4)]:
                    points.setdefault(payload + record_end - 7, 'chunk')
                    points.setdefault(payload + record_end, 'chunk')
        points.setdefault(len(self.data) - 1, 'summary')
        points.setdefault(self.summary_start, 'summary')
        return points


CASES = [('own', ''), ('own', 'zstd'), ('rosbags', ''), ('rosbags', 'zstd'),
         ('rosbags', 'zstd-message'), ('library', 'lz4'), ('library', 'zstd'),
         ('library', '')]


@pytest.mark.parametrize('writer, compression', CASES)
def test_a_cut_file_gives_back_exactly_its_complete_messages(tmp_path, writer, compression):
    store = _store()
    # rosbags closes chunks at 1 MiB: enough messages for two of them
    scale = {'zstd-message': 5, '': 2, 'zstd': 2}[compression] if writer == 'rosbags' else 1
    messages = _messages(store, scale * COUNT)
    path = WRITERS[writer](tmp_path, store, messages, compression)
    layout = Layout(path)
    intact = path.read_bytes()
    bag = path.parent if writer != 'library' else path  # rosbag2 directories read whole
    per_message = compression == 'zstd-message'
    partial_compressed_chunks = 0
    for cut, kind in sorted(layout.cuts().items()):
        path.write_bytes(intact[:cut])
        expected = layout.expected(cut)
        if per_message:
            decompress = zstandard.ZstdDecompressor().decompress
            expected = [(t, s, decompress(d)) for t, s, d in expected]
        with BagReader(str(bag), store) as reader:
            got = [(m.topic, m.log_time_ns, m.data) for m in reader.raw_messages()]
            (recovery,) = reader.recovered
            counts = {name: info.message_count for name, info in reader.topics.items()}
        assert got == expected, (writer, compression, cut, kind)
        assert recovery.messages == len(expected) == sum(counts.values())
        assert recovery.file_size == cut
        if kind == 'chunk':
            assert recovery.ends == 'inside a chunk', recovery
            assert recovery.chunk_offset <= cut
            assert f'file ends inside a chunk at byte {cut:,}' in recovery.describe()
            whole = [m for m in layout.messages
                     if layout.chunks[m[0]].chunk_start_offset + layout.chunks[m[0]]
                     .chunk_length <= cut]
            if compression not in ('', 'zstd-message') and len(expected) > len(whole):
                partial_compressed_chunks += 1
        elif kind == 'message index':
            assert recovery.ends == 'inside a MessageIndex record'
        elif kind == 'boundary':
            assert recovery.ends == 'at a record boundary'
        else:
            assert recovery.ends in ('in the summary section', 'inside a Metadata record')
            assert len(expected) == len(messages)
        # the cut chunk's recovered messages are a prefix of it, never a gap
        assert [m[:2] for m in got] == [m[:2] for m in sorted(
            got, key=lambda message: message[1])]
    if compression in ('zstd', 'lz4'):
        assert partial_compressed_chunks > 0, 'no compressed chunk gave back a part'
    path.write_bytes(intact)
    with open(path, 'rb') as stream:
        assert not needs_recovery(stream)
    with BagReader(str(bag), store) as reader:
        assert reader.recovered == []


def test_a_zero_filled_tail_and_a_cut_header(tmp_path):
    store = _store()
    messages = _messages(store)[:200]
    path = _own(tmp_path, store, messages, '')
    data = path.read_bytes()
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    (chunk,) = summary.chunk_indexes
    after_chunk = chunk.chunk_start_offset + chunk.chunk_length
    path.write_bytes(data[:after_chunk] + bytes(4096))  # power lost: the tail reads as zeros
    with BagReader(str(path), store) as reader:
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.raw_messages()]
        (recovery,) = reader.recovered
    assert got == sorted([(t, s, d) for t, _, s, d in messages], key=lambda m: m[1])
    assert recovery.ends == 'at an invalid record' and recovery.end_offset == after_chunk
    assert 'opcode 0x00' in recovery.describe()
    path.write_bytes(data[:20])
    with pytest.raises(BagError, match='ends inside its Header record'):
        BagReader(str(path), store)
    path.write_bytes(b'\x00' * 100)
    with pytest.raises(BagError, match='not a readable MCAP file'):
        BagReader(str(path), store)


def _split(folder: Path, store, messages, with_metadata: bool, cut_share: float) -> tuple:
    """Write a two-file bag; cut the second file at ``cut_share`` of its length."""
    half = len(messages) // 2
    paths = []
    for part, chunk in enumerate((messages[:half], messages[half:])):
        with BagWriter(str(folder / f'part{part}'), store, chunk_size=CHUNK) as writer:
            for topic, msgtype, stamp, data in chunk:
                writer.write_raw(topic, stamp, data, msgtype)
            paths.append(writer.mcap_path)
    bag = folder / 'split'
    bag.mkdir()
    for number, path in enumerate(paths):
        shutil.copy(path, bag / f'split_{number}.mcap')
    last = bag / 'split_1.mcap'
    layout = Layout(last)
    cut = int(cut_share * len(layout.data))
    last.write_bytes(layout.data[:cut])
    if with_metadata:
        document = yaml.safe_load((folder / 'part0' / 'metadata.yaml').read_text())
        document['rosbag2_bagfile_information']['relative_file_paths'] = [
            'split_0.mcap', 'split_1.mcap']
        (bag / 'metadata.yaml').write_text(yaml.safe_dump(document))
    first = sorted([(t, s, d) for t, _, s, d in messages[:half]], key=lambda m: m[1])
    return bag, first + layout.expected(cut), cut


@pytest.mark.parametrize('with_metadata', [True, False])
def test_the_last_file_of_a_split_bag_cut_short(tmp_path, with_metadata):
    store = _store()
    messages = _messages(store)
    bag, expected, cut = _split(tmp_path, store, messages, with_metadata, 0.6)
    with BagReader(str(bag), store) as reader:
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.raw_messages()]
        (recovery,) = reader.recovered
    assert got == expected and COUNT // 2 < len(got) < COUNT
    assert recovery.path.endswith('split_1.mcap') and recovery.file_size == cut
    assert recovery.messages == len(got) - COUNT // 2


def test_replay_of_a_cut_bag_processes_what_came_back_and_says_so(tmp_path, capsys):
    source = DATA / 'smooth_zoom'  # rewritten in zstd chunks of 8 kB, as a recorder flushes
    intact = tmp_path / 'intact'
    with BagReader(str(source)) as reader, BagWriter(str(intact), compress=True,
                                                     chunk_size=8_000) as writer:
        for raw in reader.raw_messages():
            writer.write_raw(raw.topic, raw.log_time_ns, raw.data, raw.msgtype)
    shutil.copy(source / 'map.yaml', intact / 'map.yaml')
    bag = tmp_path / 'smooth_zoom'
    shutil.copytree(intact, bag)
    shutil.move(str(bag / 'intact.mcap'), str(bag / 'smooth_zoom.mcap'))
    metadata = (bag / 'metadata.yaml').read_text().replace('intact.mcap', 'smooth_zoom.mcap')
    (bag / 'metadata.yaml').write_text(metadata)
    mcap = bag / 'smooth_zoom.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(0.6 * len(data))])
    whole = replay.replay(replay.ReplayOptions(bag=str(intact), map_file=str(intact / 'map.yaml'),
                                               ground_truth_topic='/ground_truth/pose'))
    with BagReader(str(bag)) as reader:
        frames = sum(1 for _ in reader.raw_messages(['/detections']))
    assert 0 < frames < whole.frames
    code = replay.main([str(bag), '--map', str(bag / 'map.yaml'), '--ground-truth',
                        '/ground_truth/pose', '--summary-json', str(tmp_path / 's.json')])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f'RECOVERED {mcap}: recovered ' in out and 'file ends inside a chunk at byte' in out
    assert f'frames: {frames} ' in out
    summary = yaml.safe_load((tmp_path / 's.json').read_text())
    (row,) = summary['bags']
    assert row['recovered'] is True and row['frames'] == frames
    assert 'file ends inside a chunk' in row['recovery'][0]
    cut = replay.replay(replay.ReplayOptions(bag=str(bag), map_file=str(bag / 'map.yaml')))
    assert cut.is_recovered and not whole.is_recovered
    # the pipeline is causal: the cut bag's poses are the intact bag's first poses
    assert [p.stamp_ns for p in cut.poses] == [p.stamp_ns for p in whole.poses][:len(cut.poses)]
    for a, b in zip(cut.poses, whole.poses):
        assert np.array_equal(a.position, b.position)


def test_a_file_compressed_bag_cut_short_gives_back_a_prefix(tmp_path):
    """rosbag2's file compression (.mcap.zstd): the whole zstd blocks of the cut file."""
    store = _store()
    messages = _messages(store, 2 * COUNT)
    path = _rosbags(tmp_path, store, messages, 'zstd-file')
    assert path.name.endswith('.mcap.zstd')
    with BagReader(str(tmp_path / 'bag'), store) as reader:
        whole = [(m.topic, m.log_time_ns, m.data) for m in reader.raw_messages()]
        assert reader.recovered == []
    assert len(whole) == len(messages)
    data = path.read_bytes()
    path.write_bytes(data[:int(0.7 * len(data))])
    with BagReader(str(tmp_path / 'bag'), store) as reader:
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.raw_messages()]
        (recovery,) = reader.recovered
    assert 0 < len(got) < len(whole) and got == whole[:len(got)]
    assert recovery.messages == len(got)
