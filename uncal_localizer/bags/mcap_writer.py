"""
Write chunked, indexed MCAP files record by record: the layout rosbag2's recorder writes.

The file is ``magic, Header, data section, DataEnd, summary section, summary offsets,
Footer, magic`` (MCAP spec, https://mcap.dev/spec). The data section is a series of
Chunks of about :data:`CHUNK_SIZE` bytes of records (uncompressed, or zstd), each followed
by one MessageIndex per channel it holds messages of; Schemas and Channels go into the
chunk open when they are added, as the mcap C++ writer under rosbag2 puts them, and
Metadata records come after the last chunk. The summary repeats every Schema and Channel,
then holds the Statistics, the ChunkIndexes and the MetadataIndexes, each group located by
a SummaryOffset. Chunk CRCs and the summary CRC are computed (once a chunk, once at the
end); the data section CRC is 0, "not computed", as the C++ writer leaves it by default.

:meth:`McapWriter.add_message` is the hot path: one precompiled ``struct`` call packs the
record header, header and payload are appended to the chunk's ``bytearray`` and the
record's offset to a list. The chunk's message indexes, times and counts are read back
from the records (channel id and log time at fixed offsets) with numpy when the chunk is
written.
"""

import struct
from typing import BinaryIO, List, Mapping, Optional, Tuple
import zlib

import numpy as np
import zstandard

MAGIC = b'\x89MCAP0\r\n'
CHUNK_SIZE = 1 << 20
"""Close a chunk once its records pass this many bytes (uncompressed; rosbags': 1 MiB)."""
ZSTD_LEVEL = 1
"""zstd level of compressed chunks: the mcap C++ writer's default ("Default" = 1)."""

_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_CHUNK, _MESSAGE_INDEX, _CHUNK_INDEX, _STATISTICS = 0x06, 0x07, 0x08, 0x0B
_METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

_RECORD = struct.Struct('<BQ')  # opcode, length of what follows
# A Message record's head: opcode, length, channel id, sequence, log time, publish time.
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')
_MESSAGE_FIXED = _MESSAGE_HEAD.size - _RECORD.size  # the head's bytes counted in length
_CHANNEL_ID_AT, _LOG_TIME_AT = 9, 15  # offsets in the record
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_PAIR = struct.Struct('<QQ')
_CHANNEL_U64 = struct.Struct('<HQ')  # channel id and a count or an offset
_CHUNK_HEAD = struct.Struct('<QQQI')  # start, end, uncompressed size, uncompressed crc
_STATISTICS_HEAD = struct.Struct('<QHIIIIQQ')
_SUMMARY_OFFSET_BODY = struct.Struct('<BQQ')


def _string(text: str) -> bytes:
    data = text.encode()
    return _U32.pack(len(data)) + data


def _prefixed(data: bytes) -> bytes:
    return _U32.pack(len(data)) + data


def _string_map(items: Mapping[str, str]) -> bytes:
    return _prefixed(b''.join(_string(key) + _string(value) for key, value in items.items()))


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD.pack(opcode, len(body)) + body


def _fields(chunk: np.ndarray, offsets: np.ndarray, at: int, dtype: str) -> np.ndarray:
    """Return the little-endian ``dtype`` field ``at`` bytes into each record."""
    width = np.dtype(dtype).itemsize
    return chunk[offsets[:, None] + np.arange(at, at + width)].view(dtype).ravel()


class McapWriter:
    """
    An MCAP file being written to a binary stream; call :meth:`finish` at the end.

    ``compression`` is ``''`` or ``'zstd'`` (per chunk). Schema and channel ids count from
    1. Past the header, the stream is written to when a chunk is full, on :meth:`flush`
    and on :meth:`finish`; it is not closed.
    """

    def __init__(self, stream: BinaryIO, *, profile: str, library: str,
                 compression: str = '', chunk_size: int = CHUNK_SIZE) -> None:
        if compression not in ('', 'zstd'):
            raise ValueError(f"MCAP chunk compression '{compression}' is not supported")
        self._stream = stream
        self._compression = compression
        self._compressor = (zstandard.ZstdCompressor(level=ZSTD_LEVEL) if compression
                            else None)
        self._chunk_size = chunk_size
        self._position = 0
        self._write(MAGIC + _record(_HEADER, _string(profile) + _string(library)))
        self._schemas: List[bytes] = []  # records; id = index + 1
        self._channels: List[bytes] = []
        self._chunk_indexes: List[bytes] = []
        self._metadata: List[Tuple[str, bytes]] = []
        self._counts = np.zeros(1, dtype=np.int64)  # messages written, by channel id
        self._times: Optional[Tuple[int, int]] = None  # first and last log time written
        self._chunk = bytearray()
        self._offsets: List[int] = []  # of the open chunk's Message records
        self._pack = _MESSAGE_HEAD.pack

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._position += len(data)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a Schema record and return its id."""
        record = _record(_SCHEMA, _U16.pack(len(self._schemas) + 1) + _string(name)
                         + _string(encoding) + _prefixed(data))
        self._schemas.append(record)
        self._chunk += record
        return len(self._schemas)

    def add_channel(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: Mapping[str, str]) -> int:
        """Add a Channel record and return its id."""
        channel_id = len(self._channels) + 1
        if channel_id > 0xFFFF:
            raise ValueError('an MCAP file holds at most 65535 channels')
        record = _record(_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id)
                         + _string(topic) + _string(message_encoding)
                         + _string_map(metadata))
        self._channels.append(record)
        self._chunk += record
        self._counts = np.append(self._counts, 0)
        return channel_id

    def add_message(self, channel_id: int, log_time: int, data: bytes) -> None:
        """Append a Message record (publish time = log time, sequence 0) to the chunk."""
        chunk = self._chunk
        offset = len(chunk)
        chunk += self._pack(_MESSAGE, _MESSAGE_FIXED + len(data), channel_id, 0, log_time,
                            log_time)
        chunk += data
        self._offsets.append(offset)
        if offset >= self._chunk_size:
            self._close_chunk()

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """Add a Metadata record (written, and indexed, by :meth:`finish`)."""
        self._metadata.append((name, _record(_METADATA, _string(name)
                                             + _string_map(metadata))))

    def _close_chunk(self) -> None:
        chunk, self._chunk = self._chunk, bytearray()
        offsets, self._offsets = np.array(self._offsets, dtype=np.int64), []
        if not chunk:
            return
        records = np.frombuffer(chunk, dtype=np.uint8)
        channels = _fields(records, offsets, _CHANNEL_ID_AT, '<u2')
        times = _fields(records, offsets, _LOG_TIME_AT, '<u8')
        start, end = (int(times.min()), int(times.max())) if len(times) else (0, 0)
        if len(times):
            self._times = ((min(start, self._times[0]), max(end, self._times[1]))
                           if self._times else (start, end))
        self._counts += np.bincount(channels, minlength=len(self._counts))

        payload = self._compressor.compress(chunk) if self._compressor else chunk
        head = (_CHUNK_HEAD.pack(start, end, len(chunk), zlib.crc32(chunk))
                + _string(self._compression) + _U64.pack(len(payload)))
        chunk_start = self._position
        self._write(_RECORD.pack(_CHUNK, len(head) + len(payload)) + head)
        self._write(payload)
        indexes_start = self._position
        index_offsets = []
        for channel_id in np.unique(channels).tolist():
            mine = channels == channel_id
            entries = np.empty((int(mine.sum()), 2), dtype='<u8')
            entries[:, 0], entries[:, 1] = times[mine], offsets[mine]
            index_offsets.append(_CHANNEL_U64.pack(channel_id, self._position))
            self._write(_record(_MESSAGE_INDEX, _U16.pack(channel_id)
                                + _prefixed(entries.tobytes())))
        self._chunk_indexes.append(_record(_CHUNK_INDEX, (
            _PAIR.pack(start, end) + _PAIR.pack(chunk_start, indexes_start - chunk_start)
            + _prefixed(b''.join(index_offsets)) + _U64.pack(self._position - indexes_start)
            + _string(self._compression) + _PAIR.pack(len(payload), len(chunk)))))

    def flush(self) -> None:
        """Write the open chunk (if it holds any record) and its message indexes."""
        self._close_chunk()

    def message_counts(self) -> List[int]:
        """Return the number of messages written of each channel, by id from 1."""
        return self._counts[1:].tolist()

    def log_time_span(self) -> Optional[Tuple[int, int]]:
        """Return the first and last log time written (None before any message)."""
        return self._times

    def finish(self) -> None:
        """Write the open chunk, Metadata, DataEnd, the summary and the footer."""
        self._close_chunk()
        metadata_indexes = []
        for name, record in self._metadata:
            metadata_indexes.append(_record(_METADATA_INDEX, _PAIR.pack(
                self._position, len(record)) + _string(name)))
            self._write(record)
        self._write(_record(_DATA_END, _U32.pack(0)))

        start, end = self._times or (0, 0)
        counts = b''.join(_CHANNEL_U64.pack(channel_id, count)
                          for channel_id, count in enumerate(self.message_counts(), 1))
        statistics = _record(_STATISTICS, _STATISTICS_HEAD.pack(
            sum(self.message_counts()), len(self._schemas), len(self._channels), 0,
            len(self._metadata), len(self._chunk_indexes), start, end) + _prefixed(counts))
        summary_start = self._position
        summary = bytearray()
        offsets = bytearray()
        for opcode, group in ((_SCHEMA, self._schemas), (_CHANNEL, self._channels),
                              (_STATISTICS, [statistics]), (_CHUNK_INDEX, self._chunk_indexes),
                              (_METADATA_INDEX, metadata_indexes)):
            if group:
                records = b''.join(group)
                offsets += _record(_SUMMARY_OFFSET, _SUMMARY_OFFSET_BODY.pack(
                    opcode, summary_start + len(summary), len(records)))
                summary += records
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        summary += _RECORD.pack(_FOOTER, 20) + _PAIR.pack(summary_start, summary_offset_start)
        summary += _U32.pack(zlib.crc32(summary)) + MAGIC  # CRC from summary start to here
        self._write(bytes(summary))
