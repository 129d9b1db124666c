"""
Recover the complete messages of an MCAP file cut short (no summary, no footer), ROS-free.

A recorder that loses power or is killed leaves its last MCAP file without the summary
and footer, often cut inside a chunk or inside a record. Such a file is read here in file
order, record by record (MCAP spec, https://mcap.dev/spec): Schemas, Channels and
Messages at the top level and inside Chunks, up to the last complete record. A chunk cut
short gives the messages of the part of its records that can be decompressed: all of the
complete records of an uncompressed chunk, those of the zstd blocks or lz4 blocks that
arrived whole of a compressed one. A chunk that is whole but fails its CRC, an invalid
opcode (0x00, as a zero-filled tail) or a record running past the end of the file ends the
scan there; what came before is kept.

:func:`needs_recovery` is the cheap test (the file does not end with the MCAP magic);
:func:`scan` reads the file once and returns a :class:`RecoveredFile`: the channels,
schemas and message counts found, where each piece of messages lives (for
:func:`read_messages` to read again without holding the file in memory) and
:class:`Recovery`, the account of what was recovered and where and how the file ends.
"""

from dataclasses import dataclass, field
from operator import itemgetter
import os
import struct
from typing import BinaryIO, Dict, Iterator, List, Optional, Tuple
import zlib

import zstandard

MAGIC = b'\x89MCAP0\r\n'

_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_CHUNK, _DATA_END = 0x06, 0x0F
_NAMES = {0x01: 'Header', 0x02: 'Footer', 0x03: 'Schema', 0x04: 'Channel', 0x05: 'Message',
          0x06: 'Chunk', 0x07: 'MessageIndex', 0x08: 'ChunkIndex', 0x09: 'Attachment',
          0x0A: 'AttachmentIndex', 0x0B: 'Statistics', 0x0C: 'Metadata',
          0x0D: 'MetadataIndex', 0x0E: 'SummaryOffset', 0x0F: 'DataEnd'}
_MAX_OPCODE = 0x0F

_RECORD = struct.Struct('<BQ')  # opcode, record length
_CHUNK_HEAD = struct.Struct('<QQQI')  # message start and end time, uncompressed size, CRC
_MESSAGE_HEAD = struct.Struct('<HIQQ')  # channel id, sequence, log time, publish time
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')

MessageTuple = Tuple[int, int, bytes]  # log time, channel id, data


class RecoveryError(ValueError):
    """The file holds nothing recoverable (no MCAP magic, or cut inside its header)."""


@dataclass(frozen=True)
class Recovery:
    """What was recovered from one file cut short, and where and how the file ends."""

    path: str
    messages: int
    file_size: int
    ends: str
    """How the file ends: 'inside a chunk', 'inside a Message record', 'at a record
    boundary', 'in the summary section', ... (the kind of record the cut fell in)."""
    end_offset: int
    """The byte the last complete record ends at (where the cut record or chunk starts)."""
    chunk_offset: Optional[int] = None
    """The byte the cut chunk starts at, when the file ends inside a chunk."""
    chunk_messages: int = 0
    """Messages recovered from the cut chunk."""
    detail: str = ''

    def describe(self) -> str:
        """Return the line replay prints: what was recovered and where the file ends."""
        text = (f'{self.path}: recovered {self.messages:,} messages; file ends {self.ends} '
                f'at byte {self.file_size:,}')
        if self.chunk_offset is not None:
            text += (f' (the chunk from byte {self.chunk_offset:,}: {self.chunk_messages:,} '
                     'of its messages recovered)')
        elif self.ends == 'in the summary section':
            text += ' (the data section is whole)'
        elif self.end_offset < self.file_size:
            text += f' (the last complete record ends at byte {self.end_offset:,})'
        return f'{text}; {self.detail}' if self.detail else text


@dataclass(frozen=True)
class Channel:
    """A Channel record (the fields the reader needs)."""

    channel_id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class Schema:
    """A Schema record."""

    schema_id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Piece:
    """Where messages live: one chunk (whole or cut), or one top-level Message record."""

    offset: int  # of the Chunk record, or of the top-level Message record
    available: int  # bytes of the record present in the file
    start_time: int
    end_time: int
    channels: frozenset


@dataclass
class RecoveredFile:
    """The result of :func:`scan`: what the readable part of the file holds."""

    path: str
    profile: str
    channels: Dict[int, Channel] = field(default_factory=dict)
    schemas: Dict[int, Schema] = field(default_factory=dict)
    counts: Dict[int, int] = field(default_factory=dict)
    pieces: List[_Piece] = field(default_factory=list)
    recovery: Optional[Recovery] = None


def needs_recovery(stream: BinaryIO) -> bool:
    """Return True when the file does not end with the MCAP magic (it was cut short)."""
    stream.seek(0, os.SEEK_END)
    size = stream.tell()
    if size < 2 * len(MAGIC):
        stream.seek(0)
        return True
    stream.seek(size - len(MAGIC))
    tail = stream.read(len(MAGIC))
    stream.seek(0)
    return tail != MAGIC


def _string(data, pos: int) -> Tuple[str, int]:
    (length,) = _U32.unpack_from(data, pos)
    end = pos + 4 + length
    if end > len(data):
        raise struct.error('a string runs past its record')
    return bytes(data[pos + 4:end]).decode('utf-8', 'replace'), end


def _parse_schema(body) -> Schema:
    (schema_id,) = _U16.unpack_from(body, 0)
    name, pos = _string(body, 2)
    encoding, pos = _string(body, pos)
    (length,) = _U32.unpack_from(body, pos)
    return Schema(schema_id, name, encoding, bytes(body[pos + 4:pos + 4 + length]))


def _parse_channel(body) -> Channel:
    channel_id, schema_id = struct.unpack_from('<HH', body, 0)
    topic, pos = _string(body, 4)
    encoding, _ = _string(body, pos)
    return Channel(channel_id, schema_id, topic, encoding)


def _chunk_head(data: bytes) -> Optional[tuple]:
    """Return (start, end, size, crc, compression, records length, records at) or None."""
    fixed = _RECORD.size + _CHUNK_HEAD.size
    if len(data) < fixed + 4:
        return None
    start, end, size, crc = _CHUNK_HEAD.unpack_from(data, _RECORD.size)
    (name_length,) = _U32.unpack_from(data, fixed)
    at = fixed + 4 + name_length
    if len(data) < at + 8:
        return None
    compression = data[fixed + 4:at].decode('utf-8', 'replace')
    (records_length,) = _U64.unpack_from(data, at)
    return start, end, size, crc, compression, records_length, at + 8


def _decompress_prefix(payload: bytes, compression: str, size: int) -> bytes:
    """Return what the first bytes of a chunk's records decompress to (a cut chunk)."""
    if compression == '':
        return payload
    try:
        if compression == 'zstd':
            return zstandard.ZstdDecompressor().decompressobj().decompress(payload)[:size]
        if compression == 'lz4':
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(payload)[:size]
    except Exception:  # noqa: B902 - a damaged stream: nothing of it is usable
        return b''
    raise ValueError(f"unsupported chunk compression '{compression}'")


def _decompress_whole(payload: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return payload
    if compression == 'zstd':
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == 'lz4':
        import lz4.frame

        return lz4.frame.decompress(payload)
    raise ValueError(f"unsupported chunk compression '{compression}'")


def _chunk_records(data: bytes) -> Tuple[bytes, bool, str]:
    """
    Return (records, whole, detail) of a Chunk record's bytes (whole or cut).

    ``whole`` is False when the chunk is cut short or its records are damaged, and
    ``detail`` then says why no more could be read.
    """
    head = _chunk_head(data)
    if head is None:
        return b'', False, 'cut inside the chunk header'
    _, _, size, crc, compression, records_length, at = head
    payload = data[at:at + records_length]
    if len(payload) == records_length:
        try:
            records = _decompress_whole(payload, compression, size)
        except Exception as error:  # noqa: B902 - zstd, lz4 or ValueError: a damaged chunk
            return b'', False, f'a chunk does not decompress ({type(error).__name__}: {error})'
        if len(records) != size or (crc and zlib.crc32(records) != crc):
            return b'', False, 'a chunk fails its CRC or size check'
        return records, True, ''
    return _decompress_prefix(payload, compression, size), False, 'cut inside a chunk'


def _inner_records(records: bytes) -> Iterator[Tuple[int, memoryview]]:
    """Yield (opcode, body) of the complete records of a chunk's (possibly cut) records."""
    view = memoryview(records)
    pos, end = 0, len(records)
    while pos + _RECORD.size <= end:
        opcode, length = _RECORD.unpack_from(records, pos)
        body_end = pos + _RECORD.size + length
        if body_end > end or opcode == 0 or opcode > _MAX_OPCODE:
            return
        yield opcode, view[pos + _RECORD.size:body_end]
        pos = body_end


def _message(body) -> MessageTuple:
    channel_id, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body, 0)
    return log_time, channel_id, bytes(body[_MESSAGE_HEAD.size:])


def scan(stream: BinaryIO, path: str) -> RecoveredFile:
    """Read the file in order up to its last complete message; raise RecoveryError if none."""
    stream.seek(0, os.SEEK_END)
    size = stream.tell()
    stream.seek(0)
    if stream.read(len(MAGIC)) != MAGIC:
        raise RecoveryError(f'{path}: not a readable MCAP file: it does not start with the '
                            'MCAP magic')
    first = stream.read(_RECORD.size)
    if len(first) < _RECORD.size or first[0] != _HEADER:
        raise RecoveryError(f'{path}: not a readable MCAP file: no Header record')
    (length,) = _U64.unpack_from(first, 1)
    body = stream.read(length)
    if len(body) < length:
        raise RecoveryError(f'{path}: not a readable MCAP file: it ends inside its Header '
                            f'record (file of {size} bytes)')
    try:
        profile, _ = _string(body, 0)
    except struct.error:
        raise RecoveryError(f'{path}: not a readable MCAP file: a bad Header record') from None
    found = RecoveredFile(path=path, profile=profile)
    pos = len(MAGIC) + _RECORD.size + length
    ends, detail, chunk_at, chunk_count = 'at a record boundary', '', None, 0
    while True:
        if pos == size:
            break
        stream.seek(pos)
        raw_head = stream.read(_RECORD.size)
        if len(raw_head) < _RECORD.size:  # the opcode says what was cut
            if raw_head[0] == _CHUNK:
                ends, chunk_at = 'inside a chunk', pos
            else:
                ends = f"inside a {_NAMES.get(raw_head[0], 'record')} record"
            break
        opcode, length = _RECORD.unpack(raw_head)
        if opcode == 0 or opcode > _MAX_OPCODE:
            ends, detail = 'at an invalid record', f'opcode 0x{opcode:02x}'
            break
        kind = _NAMES[opcode]
        record_end = pos + _RECORD.size + length
        if opcode == _DATA_END:  # the data section is whole; the summary is missing or cut
            ends, pos = 'in the summary section', min(record_end, size)
            break
        if opcode == _CHUNK:
            stream.seek(pos)
            data = stream.read(min(length, size - pos - _RECORD.size) + _RECORD.size)
            records, whole, why = _chunk_records(data)
            messages = _scan_records(found, records)
            if messages:
                head = _chunk_head(data)
                found.pieces.append(_Piece(pos, len(data), head[0], head[1],
                                           frozenset(messages)))
            if not whole:
                chunk_at, chunk_count = pos, sum(messages.values())
                if why.startswith('cut inside'):
                    ends = 'inside a chunk'
                else:
                    ends, detail = 'at a damaged chunk', why
                break
            pos = record_end
            continue
        if record_end > size:
            ends = f'inside a {kind} record'
            break
        stream.seek(pos + _RECORD.size)
        body = stream.read(length)
        try:
            if opcode == _MESSAGE:
                log_time, channel_id, _ = _message(body)
                found.counts[channel_id] = found.counts.get(channel_id, 0) + 1
                found.pieces.append(_Piece(pos, _RECORD.size + length, log_time, log_time,
                                           frozenset((channel_id,))))
            elif opcode in (_SCHEMA, _CHANNEL):
                _scan_records(found, _RECORD.pack(opcode, length) + body)
        except struct.error:
            ends, detail = f'at a damaged {kind} record', 'its fields run past it'
            break
        pos = record_end
    total = sum(found.counts.values())
    found.recovery = Recovery(path=path, messages=total, file_size=size, ends=ends,
                              end_offset=pos, chunk_offset=chunk_at,
                              chunk_messages=chunk_count, detail=detail)
    return found


def _scan_records(found: RecoveredFile, records: bytes) -> Dict[int, int]:
    """Register the Schemas and Channels of ``records``; return their message counts."""
    counts: Dict[int, int] = {}
    for opcode, body in _inner_records(records):
        try:
            if opcode == _MESSAGE:
                (channel_id,) = _U16.unpack_from(body, 0)
                counts[channel_id] = counts.get(channel_id, 0) + 1
            elif opcode == _SCHEMA:
                schema = _parse_schema(body)
                found.schemas.setdefault(schema.schema_id, schema)
            elif opcode == _CHANNEL:
                channel = _parse_channel(body)
                found.channels.setdefault(channel.channel_id, channel)
        except struct.error:
            break
    for channel_id, count in counts.items():
        found.counts[channel_id] = found.counts.get(channel_id, 0) + count
    return counts


def read_messages(stream: BinaryIO, found: RecoveredFile,
                  channel_ids: Optional[set]) -> Iterator[MessageTuple]:
    """
    Yield the recovered messages of ``channel_ids`` (None: all) in log-time order.

    Ties keep file order. Pieces are read again one at a time; when they follow each
    other in time (as recorders write them) each is sorted and yielded alone, otherwise
    every wanted message is gathered and sorted.
    """
    pieces = [piece for piece in found.pieces
              if channel_ids is None or not channel_ids.isdisjoint(piece.channels)]
    in_order = all(before.end_time <= after.start_time
                   for before, after in zip(pieces, pieces[1:]))
    gathered: List[MessageTuple] = []
    for piece in pieces:
        messages = _piece_messages(stream, piece, channel_ids)
        if in_order:
            yield from messages
        else:
            gathered.extend(messages)
    if not in_order:
        gathered.sort(key=itemgetter(0))  # stable: ties keep file order
        yield from gathered


def _piece_messages(stream: BinaryIO, piece: _Piece,
                    channel_ids: Optional[set]) -> List[MessageTuple]:
    stream.seek(piece.offset)
    data = stream.read(piece.available)
    if data[0] == _MESSAGE:
        records = data
    else:
        records = _chunk_records(data)[0]
    found = []
    for opcode, body in _inner_records(records):
        if opcode != _MESSAGE:
            continue
        message = _message(body)
        if channel_ids is None or message[1] in channel_ids:
            found.append(message)
    found.sort(key=itemgetter(0))  # stable
    return found
