"""
Read rosbag2 bags (directories with metadata.yaml, or bare ``.mcap`` files), ROS-free.

What is read:

* a rosbag2 directory (metadata.yaml version <= 9) with ``mcap`` or ``sqlite3`` storage,
  split into several files or not, compressed per file or per message (zstd) or not;
* a directory of ``.mcap`` files without metadata.yaml (a recorder that died early);
* a bare ``.mcap`` file as ``ros2 bag record`` writes it: profile ``ros2``, schema
  encoding ``ros2msg`` (or ``ros2idl``), message encoding ``cdr``, chunks uncompressed,
  zstd or lz4, indexed or not.

MCAP files are read straight from their own channels and schemas: chunk by chunk
(:mod:`.mcap_chunks`) when they are indexed and their chunks do not overlap in time, as
recorders write them, and with the ``mcap`` library otherwise. metadata.yaml only names
the files: its QoS profiles are never compared with the channels' (rosbags' directory
reader pairs connections by QoS, and a bag whose two copies differ silently yields
nothing). Message types are decoded with a rosbags typestore (ROS 2
Jazzy) extended with the definitions embedded in the bag; types the bag does not describe
fall back to :func:`uncal_localizer.detections.msg_definitions.register_detection_types`.

An MCAP file cut short (a recorder killed or without power: no summary, no footer, the
file cut inside a chunk or a record; typically the last file of a split bag) is read in
order up to its last complete message by :mod:`.recovery`; :attr:`BagReader.recovered`
says what was recovered of which file and where it ends.

Messages come out in log-time order (ties keep file order) as
``BagMessage(topic, msgtype, log_time_ns, msg)``, or undecoded as :class:`RawMessage`.
"""

from dataclasses import dataclass, replace
import heapq
import os
from pathlib import Path
import shutil
import struct
import tempfile
from typing import Any, Dict, Iterable, Iterator, List, NamedTuple, Optional, Tuple, Union

from mcap.exceptions import McapError
from mcap.reader import make_reader
import yaml
import zstandard

from .mcap_chunks import channel_table, chunk_messages, ordered_chunks
from .recovery import needs_recovery, read_messages, RecoveredFile, Recovery, RecoveryError, scan
from ..detections.msg_definitions import DETECTION_MSGS, register_detection_types
from ..files.yaml_text import safe_load

METADATA_FILE = 'metadata.yaml'
MAX_METADATA_VERSION = 9


class BagError(ValueError):
    """The path is not a readable bag, or a message in it cannot be decoded."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of the bag: its type, message count and embedded definition."""

    name: str
    msgtype: str
    message_count: int
    message_encoding: str = 'cdr'
    schema_encoding: str = ''
    definition: str = ''


class RawMessage(NamedTuple):
    """One undecoded message: CDR bytes (with the 4-byte encapsulation header)."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


class BagMessage(NamedTuple):
    """One decoded message (a rosbags typestore dataclass)."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


class _McapSource:
    """An MCAP file read with the mcap library."""

    def __init__(self, path: Path, zstd_messages: bool):
        self.path = path
        self.zstd_messages = zstd_messages
        self.recovery: Optional[Recovery] = None
        self._found: Optional[RecoveredFile] = None
        self._stream = open(path, 'rb')
        try:
            if needs_recovery(self._stream):
                self._recover(None)
                return
            try:
                self._reader = make_reader(self._stream)
                header = self._reader.get_header()
                summary = self._reader.get_summary()
            except (McapError, ValueError, EOFError, OSError, struct.error) as error:
                self._recover(error)  # a summary that does not read: recover, or refuse
                return
            self._check_profile(header.profile)
            self._indexed = summary is not None and len(summary.chunk_indexes) > 0
            self._summary = summary
            self._topics = self._scan_topics(summary)
        except BaseException:
            self._stream.close()
            raise

    def _check_profile(self, profile: str) -> None:
        if profile not in ('ros2', ''):
            raise BagError(f"{self.path}: MCAP profile is '{profile}', expected 'ros2'")

    def _recover(self, error: Optional[Exception]) -> None:
        """Read a file cut short (or whose summary is unreadable) in order (:mod:`.recovery`)."""
        try:
            found = scan(self._stream, str(self.path))
        except RecoveryError as failure:
            if error is not None:
                raise BagError(f'{self.path}: not a readable MCAP file: {error}') from None
            raise BagError(str(failure)) from None
        except OSError as failure:
            raise BagError(f'{self.path}: cannot be read: {failure}') from None
        self._check_profile(found.profile)
        if error is not None:
            found.recovery = replace(found.recovery, detail=f'its summary is unreadable '
                                     f'({type(error).__name__}: {error})')
        self._found, self.recovery = found, found.recovery
        self._indexed, self._summary = False, None
        self._topics = self._topic_infos(found.channels, found.schemas, found.counts)

    def _scan_topics(self, summary) -> List[TopicInfo]:
        if summary is None:
            channels, schemas, counts = self._scan_linear()
        else:
            channels, schemas = summary.channels, summary.schemas
            counts = (dict(summary.statistics.channel_message_counts)
                      if summary.statistics is not None else self._scan_linear()[2])
        return self._topic_infos(channels, schemas, counts)

    @staticmethod
    def _topic_infos(channels: dict, schemas: dict, counts: dict) -> List[TopicInfo]:
        found = {}
        for channel_id, channel in sorted(channels.items()):
            schema = schemas.get(channel.schema_id)
            name = schema.name if schema is not None else ''
            info = TopicInfo(
                name=channel.topic, msgtype=name,
                message_count=int(counts.get(channel_id, 0)),
                message_encoding=channel.message_encoding,
                schema_encoding=schema.encoding if schema is not None else '',
                definition=_text(schema.data) if schema is not None else '')
            previous = found.get(channel.topic)
            if previous is not None:  # one topic on several channels (publishers)
                info = TopicInfo(info.name, info.msgtype or previous.msgtype,
                                 info.message_count + previous.message_count,
                                 info.message_encoding, info.schema_encoding or
                                 previous.schema_encoding, info.definition or
                                 previous.definition)
            found[channel.topic] = info
        return list(found.values())

    def _scan_linear(self) -> tuple:
        channels, schemas, counts = {}, {}, {}
        self._stream.seek(0)
        for schema, channel, message in make_reader(self._stream).iter_messages(
                log_time_order=False):
            channels[channel.id] = channel
            if schema is not None:
                schemas[schema.id] = schema
            counts[channel.id] = counts.get(channel.id, 0) + 1
        return channels, schemas, counts

    def topics(self) -> List[TopicInfo]:
        return self._topics

    def messages(self, topics: Optional[set]) -> Iterator[Tuple[int, str, str, bytes]]:
        try:
            yield from self._messages(topics)
        except BagError:
            raise
        except Exception as error:  # corrupt data fails inside mcap, zstd, lz4 or struct
            raise BagError(f'{self.path}: corrupt MCAP data: {type(error).__name__}: '
                           f'{error}') from None

    def _messages(self, topics: Optional[set]) -> Iterator[Tuple[int, str, str, bytes]]:
        if self._found is not None:
            yield from self._recovered_messages(topics)
            return
        chunks = None
        if self._indexed:
            summary = self._summary
            table = channel_table(summary.channels, summary.schemas, topics)
            wanted = set(table)
            chunks = ordered_chunks(summary.chunk_indexes, wanted)
        if chunks is None:
            yield from self._library_messages(topics)
            return
        for chunk_index in chunks:
            for log_time, channel_id, data in chunk_messages(self._stream, chunk_index,
                                                             wanted):
                topic, msgtype = table[channel_id]
                if self.zstd_messages:
                    data = zstandard.ZstdDecompressor().decompress(data)
                yield log_time, topic, msgtype, data

    def _recovered_messages(self, topics: Optional[set]
                            ) -> Iterator[Tuple[int, str, str, bytes]]:
        found = self._found
        table = channel_table(found.channels, found.schemas, topics)
        decompress = zstandard.ZstdDecompressor().decompress
        for log_time, channel_id, data in read_messages(self._stream, found, set(table)):
            topic, msgtype = table[channel_id]
            if self.zstd_messages:
                data = decompress(data)
            yield log_time, topic, msgtype, data

    def _library_messages(self, topics: Optional[set]) -> Iterator[Tuple[int, str, str, bytes]]:
        """Read through the mcap library (unindexed files, chunks that overlap in time)."""
        self._stream.seek(0)
        reader = make_reader(self._stream)
        selected = None if topics is None else sorted(topics)
        records = reader.iter_messages(topics=selected, log_time_order=True)
        if not self._indexed:  # linear reads come in file order: sort them here
            records = sorted(records, key=lambda record: record[2].log_time)
        for schema, channel, message in records:
            data = message.data
            if self.zstd_messages:
                data = zstandard.ZstdDecompressor().decompress(data)
            yield (message.log_time, channel.topic,
                   schema.name if schema is not None else '', bytes(data))

    def close(self) -> None:
        self._stream.close()


class _SqliteSource:
    """A rosbag2 sqlite3 (.db3) file read with rosbags' storage reader."""

    def __init__(self, path: Path, zstd_messages: bool):
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

        self.zstd_messages = zstd_messages
        self._reader = Sqlite3Reader(path)
        try:
            self._reader.open()
        except Exception as error:  # rosbags raises several types for a bad database
            raise BagError(f'{path}: not a readable rosbag2 sqlite3 file: {error}') from None

    def topics(self) -> List[TopicInfo]:
        result = []
        for conn in self._reader.connections:
            encoding = {'MSG': 'ros2msg', 'IDL': 'ros2idl'}.get(conn.msgdef.format.name, '')
            result.append(TopicInfo(conn.topic, conn.msgtype, int(conn.msgcount), 'cdr',
                                    encoding, conn.msgdef.data if encoding else ''))
        return result

    def messages(self, topics: Optional[set]) -> Iterator[Tuple[int, str, str, bytes]]:
        connections = [c for c in self._reader.connections
                       if topics is None or c.topic in topics]
        if not connections:
            return
        for conn, timestamp, data in self._reader.messages(connections):
            if self.zstd_messages:
                data = zstandard.ZstdDecompressor().decompress(data)
            yield timestamp, conn.topic, conn.msgtype, bytes(data)

    def close(self) -> None:
        self._reader.close()


class BagReader:
    """
    A bag opened for reading; use as a context manager.

    ``typestore``: a rosbags Typestore to decode with (default: a fresh ROS 2 Jazzy
    store); the bag's embedded definitions are registered in it.
    """

    def __init__(self, path: str, typestore: Any = None):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f'bag {path} does not exist')
        if typestore is None:
            from rosbags.typesys import get_typestore, Stores
            typestore = get_typestore(Stores.ROS2_JAZZY)
        self.typestore = typestore
        self.metadata: Dict[str, Any] = {}
        self._tempdir: Optional[str] = None
        self._sources: List[Union[_McapSource, _SqliteSource]] = []
        try:
            self._open()
            self.topics: Dict[str, TopicInfo] = self._merge_topics()
            self._register_definitions()
        except BaseException:
            self.close()
            raise

    # Opening ------------------------------------------------------------------------------

    def _open(self) -> None:
        files, storage, compression = self._storage_files()
        for file in files:
            if compression == 'file':
                file = self._decompress_file(file)
            zstd_messages = compression == 'message'
            if storage == 'sqlite3' or file.suffix == '.db3':
                self._sources.append(_SqliteSource(file, zstd_messages))
            else:
                self._sources.append(_McapSource(file, zstd_messages))

    def _storage_files(self) -> tuple:
        """Return (files, storage identifier, compression mode) of the bag."""
        if self.path.is_file():
            if self.path.suffix == '.db3':
                return [self.path], 'sqlite3', ''
            return [self.path], 'mcap', ''
        metadata_path = self.path / METADATA_FILE
        if not metadata_path.is_file():
            files = sorted(self.path.glob('*.mcap'))
            if not files:
                raise BagError(f'{self.path} has neither {METADATA_FILE} nor .mcap files; '
                               'not a rosbag2 bag')
            return files, 'mcap', ''
        try:
            document = safe_load(metadata_path.read_text(encoding='utf-8'))
            info = document['rosbag2_bagfile_information']
            version = int(info['version'])
            storage = str(info['storage_identifier'])
            relative = list(info['relative_file_paths'])
            if not all(isinstance(name, str) for name in relative):
                raise TypeError('relative_file_paths must be a list of file names')
        except (yaml.YAMLError, KeyError, TypeError, ValueError, OverflowError,
                UnicodeDecodeError) as error:
            raise BagError(f'{metadata_path}: not rosbag2 metadata ({type(error).__name__}: '
                           f'{error})') from None
        if version > MAX_METADATA_VERSION:
            raise BagError(f'{metadata_path}: rosbag2 metadata version {version} is newer '
                           f'than the newest supported ({MAX_METADATA_VERSION})')
        if storage not in ('mcap', 'sqlite3'):
            raise BagError(f"{metadata_path}: storage '{storage}' is not supported (mcap, "
                           'sqlite3)')
        mode = str(info.get('compression_mode', '') or '').lower()
        mode = '' if mode == 'none' else mode
        if mode and str(info.get('compression_format', '')).lower() != 'zstd':
            raise BagError(f'{metadata_path}: compression format '
                           f"'{info.get('compression_format')}' is not supported (zstd)")
        self.metadata = info
        files = [self.path / Path(name).name for name in relative]
        missing = [str(file) for file in files if not file.is_file()]
        if missing:
            raise BagError(f'{metadata_path} lists files that are missing: {missing}')
        return files, storage, mode

    def _decompress_file(self, file: Path) -> Path:
        if self._tempdir is None:
            self._tempdir = tempfile.mkdtemp(prefix='uncal_bag_')
        target = Path(self._tempdir) / (file.stem if file.suffix == '.zstd' else file.name)
        try:
            with open(file, 'rb') as source, open(target, 'wb') as sink:
                zstandard.ZstdDecompressor().copy_stream(source, sink)
        except zstandard.ZstdError as error:
            raise BagError(f'{file}: metadata says zstd-compressed, but it is not: '
                           f'{error}') from None
        return target

    def _merge_topics(self) -> Dict[str, TopicInfo]:
        merged: Dict[str, TopicInfo] = {}
        for source in self._sources:
            for info in source.topics():
                previous = merged.get(info.name)
                if previous is not None:
                    info = TopicInfo(info.name, info.msgtype or previous.msgtype,
                                     info.message_count + previous.message_count,
                                     info.message_encoding,
                                     info.schema_encoding or previous.schema_encoding,
                                     info.definition or previous.definition)
                merged[info.name] = info
        entries = self.metadata.get('topics_with_message_count', []) or []
        for entry in entries if isinstance(entries, list) else []:
            meta = entry.get('topic_metadata', {}) if isinstance(entry, dict) else {}
            if not isinstance(meta, dict):
                continue
            name, msgtype = meta.get('name'), meta.get('type')
            if name in merged and not merged[name].msgtype and msgtype:
                old = merged[name]
                merged[name] = TopicInfo(name, msgtype, old.message_count,
                                         old.message_encoding, old.schema_encoding,
                                         old.definition)
        return dict(sorted(merged.items()))

    def _register_definitions(self) -> None:
        """Add the bag's embedded definitions, then the detection fallbacks, if needed."""
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        for info in self.topics.values():
            if not info.definition.strip() or info.msgtype in self.typestore.fielddefs:
                continue
            try:
                if info.schema_encoding == 'ros2idl':
                    types = get_types_from_idl(info.definition)
                else:
                    types = get_types_from_msg(info.definition, info.msgtype)
            except Exception:  # an unparsable definition: fall back below
                continue
            self._register(types)
        missing = {info.msgtype for info in self.topics.values()
                   if info.msgtype not in self.typestore.fielddefs}
        if missing & set(DETECTION_MSGS):
            try:
                register_detection_types(self.typestore)
            except Exception:  # a bag defined some of them differently: add the rest
                from rosbags.typesys import get_types_from_msg
                for name, text in DETECTION_MSGS.items():
                    if name not in self.typestore.fielddefs:
                        self._register(get_types_from_msg(text, name))

    def _register(self, types: dict) -> None:
        from rosbags.typesys import TypesysError

        try:
            self.typestore.register(types)
        except TypesysError:
            # A type the store knows is defined differently (another distro): keep the
            # store's and add only the new ones.
            new = {name: value for name, value in types.items()
                   if name not in self.typestore.fielddefs}
            try:
                self.typestore.register(new)
            except TypesysError:
                pass

    # Reading ------------------------------------------------------------------------------

    def __enter__(self) -> 'BagReader':
        """Return the open reader."""
        return self

    def __exit__(self, *exc) -> None:
        """Close the files."""
        self.close()

    def close(self) -> None:
        """Close every file and remove decompressed copies."""
        for source in self._sources:
            source.close()
        self._sources = []
        if self._tempdir is not None:
            shutil.rmtree(self._tempdir, ignore_errors=True)
            self._tempdir = None

    @property
    def recovered(self) -> List[Recovery]:
        """Return what was recovered of each file that was cut short (empty: none was)."""
        return [source.recovery for source in self._sources
                if getattr(source, 'recovery', None) is not None]

    @property
    def message_count(self) -> int:
        """Return the number of messages on all topics."""
        return sum(info.message_count for info in self.topics.values())

    def describe_topics(self) -> str:
        """Return 'topic (type, N messages)' lines, for error messages."""
        if not self.topics:
            return '  (no topics)'
        return '\n'.join(f'  {info.name} ({info.msgtype}, {info.message_count} messages)'
                         for info in self.topics.values())

    def raw_messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[RawMessage]:
        """Yield undecoded messages of ``topics`` (default all) in log-time order."""
        wanted = None if topics is None else set(topics)
        streams = [source.messages(wanted) for source in self._sources]
        merged = streams[0] if len(streams) == 1 else heapq.merge(
            *streams, key=lambda item: item[0])
        types = {name: info.msgtype for name, info in self.topics.items()}
        for log_time, topic, msgtype, data in merged:
            yield RawMessage(topic, msgtype or types.get(topic, ''), int(log_time), data)

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """Decode CDR bytes of ``msgtype``; BagError when the type is unknown or bytes bad."""
        if msgtype not in self.typestore.fielddefs:
            raise BagError(f"no definition for message type '{msgtype}': the bag embeds "
                           'none and the typestore lacks it')
        try:
            return self.typestore.deserialize_cdr(data, msgtype)
        except Exception as error:  # rosbags raises assorted errors on short/bad CDR
            raise BagError(f'cannot decode a {msgtype} message: {error}') from None

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """Yield decoded messages of ``topics`` (default all) in log-time order."""
        for raw in self.raw_messages(topics):
            yield BagMessage(raw.topic, raw.msgtype, raw.log_time_ns,
                             self.deserialize(raw.data, raw.msgtype))


def _text(data: bytes) -> str:
    try:
        return bytes(data).decode('utf-8')
    except UnicodeDecodeError:
        return ''


def is_bag(path: str) -> bool:
    """Return True when ``path`` looks like a bag this reader opens."""
    if os.path.isfile(path):
        return path.endswith(('.mcap', '.db3'))
    return os.path.isfile(os.path.join(path, METADATA_FILE)) or any(
        Path(path).glob('*.mcap'))
