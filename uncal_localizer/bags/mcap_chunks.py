"""
Read an indexed MCAP file's messages chunk by chunk, in log-time order, with ``struct``.

The ``mcap`` library orders messages by (log time, chunk offset, record position) through
a heap of Python objects, some ten microseconds a message. When the chunks the wanted
channels live in do not overlap in time (what ``ros2 bag record`` and our own writer
produce), that order is simply the chunks in time order, each chunk's messages sorted by
log time (a stable sort keeps ties in record order), so a chunk can be unpacked at once.
:func:`ordered_chunks` says whether that holds (None when it does not, and the library
must order the messages); :func:`chunk_messages` unpacks one chunk. Both follow the MCAP
specification's record layouts; bad bytes raise ValueError or struct.error.
"""

from operator import itemgetter
import struct
from typing import Dict, List, Optional, Sequence, Tuple

import zstandard

CHUNK_OPCODE = 0x06
MESSAGE_OPCODE = 0x05

_RECORD = struct.Struct('<BQ')  # opcode, record length
_CHUNK_TIMES = struct.Struct('<QQQI')  # message start and end time, uncompressed size, CRC
_UINT32 = struct.Struct('<I')
_UINT64 = struct.Struct('<Q')
_MESSAGE = struct.Struct('<HIQQ')  # channel id, sequence, log time, publish time

MessageTuple = Tuple[int, int, bytes]  # log time, channel id, data


def ordered_chunks(chunk_indexes: Sequence, channel_ids: Optional[set]) -> Optional[list]:
    """
    Return the chunk indexes that may hold ``channel_ids`` (None: all), in log-time order.

    Return None when two of them overlap in time, or touch in an order their file offsets
    do not keep (the library would interleave their messages).
    """
    chosen = [index for index in chunk_indexes
              if channel_ids is None or not index.message_index_offsets
              or not channel_ids.isdisjoint(index.message_index_offsets)]
    chosen.sort(key=lambda index: (index.message_start_time, index.chunk_start_offset))
    for before, after in zip(chosen, chosen[1:]):
        if (before.message_end_time > after.message_start_time
                or (before.message_end_time == after.message_start_time
                    and before.chunk_start_offset > after.chunk_start_offset)):
            return None
    return chosen


def chunk_messages(stream, chunk_index, channel_ids: Optional[set]) -> List[MessageTuple]:
    """Return the chunk's messages of ``channel_ids`` (None: all), sorted by log time."""
    stream.seek(chunk_index.chunk_start_offset)
    raw = stream.read(chunk_index.chunk_length)
    opcode, length = _RECORD.unpack_from(raw, 0)
    if opcode != CHUNK_OPCODE or 9 + length > len(raw):
        raise ValueError(f'no chunk record at offset {chunk_index.chunk_start_offset}')
    _, _, size, _ = _CHUNK_TIMES.unpack_from(raw, 9)
    pos = 9 + _CHUNK_TIMES.size
    (name_length,) = _UINT32.unpack_from(raw, pos)
    compression = raw[pos + 4:pos + 4 + name_length].decode()
    pos += 4 + name_length
    (records_length,) = _UINT64.unpack_from(raw, pos)
    pos += 8
    if pos + records_length > len(raw):
        raise ValueError('chunk records run past the chunk record')
    records = _decompress(raw[pos:pos + records_length], compression, size)
    return _messages(records, channel_ids)


def _decompress(records: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        data = records
    elif compression == 'zstd':
        data = zstandard.ZstdDecompressor().decompress(records, max_output_size=size)
    elif compression == 'lz4':
        import lz4.frame

        data = lz4.frame.decompress(records)
    else:
        raise ValueError(f"unsupported chunk compression '{compression}'")
    if len(data) != size:
        raise ValueError(f'chunk holds {len(data)} bytes, its header says {size}')
    return data


def _messages(records: bytes, channel_ids: Optional[set]) -> List[MessageTuple]:
    found: List[MessageTuple] = []
    pos, end = 0, len(records)
    latest, in_order = 0, True
    unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
    while pos < end:
        opcode, length = unpack_record(records, pos)
        start = pos + 9
        pos = start + length
        if pos > end:
            raise ValueError('a record runs past the end of its chunk')
        if opcode != MESSAGE_OPCODE:
            continue
        if length < _MESSAGE.size:
            raise ValueError(f'a message record of {length} bytes')
        channel_id, _, log_time, _ = unpack_message(records, start)
        if channel_ids is not None and channel_id not in channel_ids:
            continue
        if log_time < latest:
            in_order = False
        latest = log_time
        found.append((log_time, channel_id, records[start + _MESSAGE.size:pos]))
    if not in_order:
        found.sort(key=itemgetter(0))  # stable: ties keep record order
    return found


def channel_table(channels: Dict[int, object], schemas: Dict[int, object],
                  topics: Optional[set]) -> Dict[int, Tuple[str, str]]:
    """Return {channel id: (topic, schema name or '')} for the channels of ``topics``."""
    table = {}
    for channel_id, channel in channels.items():
        if topics is not None and channel.topic not in topics:
            continue
        schema = schemas.get(channel.schema_id) if channel.schema_id else None
        table[channel_id] = (channel.topic, schema.name if schema is not None else '')
    return table
