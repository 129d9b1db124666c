"""
Write rosbag2 MCAP directories (metadata.yaml + one .mcap), ROS-free.

The result is what ``ros2 bag record -s mcap`` writes: MCAP profile ``ros2``, one schema
per type with encoding ``ros2msg`` (the full definition, dependencies included, as
rosbag2 embeds it), message encoding ``cdr``, and each channel's ``offered_qos_profiles``
identical to the topic's entry in metadata.yaml. rosbag2 (``ros2 bag info/play``) opens the
directory; Foxglove and the mcap tools open the ``.mcap`` file. Metadata version 8 (ROS 2
Jazzy) is the default; 9 is what Kilted writes.

The MCAP records are packed here (:mod:`.mcap_writer`), a message costing one ``struct``
call and two appends, not through rosbags' ``rosbag2.Writer`` (some 10 µs a message);
metadata.yaml has the fields and values rosbags' Writer gives it (rosbags 0.11.9), and the
MCAP file the same records, plus each channel's ``topic_type_hash`` as rosbag2 writes it.
The message definitions and type hashes come from the rosbags typestore.
"""

from pathlib import Path
import shutil
import struct
from typing import Any, Dict, List, Optional, Sequence

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)

from .mcap_writer import CHUNK_SIZE, McapWriter
from ..files.yaml_text import safe_dump

# rosbag2 records "infinite" durations as these (RMW_DURATION_INFINITE).
_INFINITE = QosTime(9223372036, 854775807)
_IDL_PREFIX = '=' * 80 + '\nIDL: '
_NO_MESSAGE_YET = 2 ** 63 - 1  # rosbags' starting time of a bag without messages
LIBRARY = 'uncal_localizer'
"""The MCAP header's library field."""
ROS_DISTRO = 'rosbags'
"""metadata.yaml's ros_distro, as rosbags' Writer has always filled it in here."""


def default_qos(reliable: bool = True, depth: int = 10) -> Qos:
    """Return a publisher QoS as rosbag2 records it (keep last, volatile)."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.VOLATILE, _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC,
               _INFINITE, False)


def _time(value: QosTime) -> Dict[str, int]:
    return {'sec': value.sec, 'nsec': value.nsec}


def _qos_metadata(profiles: Sequence[Qos], version: int) -> Any:
    """
    Return ``offered_qos_profiles`` as metadata.yaml of ``version`` holds it.

    Version 8 holds a YAML string of the profiles with enum values as numbers; version 9
    a list of mappings with enum names in lower case.
    """
    def name(value: Any) -> Any:
        return value.name.lower() if version >= 9 else value.value

    profiles = [{'history': name(x.history), 'depth': x.depth,
                 'reliability': name(x.reliability), 'durability': name(x.durability),
                 'deadline': _time(x.deadline), 'lifespan': _time(x.lifespan),
                 'liveliness': name(x.liveliness),
                 'liveliness_lease_duration': _time(x.liveliness_lease_duration),
                 'avoid_ros_namespace_conventions': x.avoid_ros_namespace_conventions}
                for x in profiles]
    if version >= 9:
        return profiles
    return safe_dump(profiles, default_flow_style=None).strip() if profiles else ''


def _yaml_text(value: Any) -> str:
    return value if isinstance(value, str) else safe_dump(
        value, default_flow_style=False).strip()


class BagWriter:
    """
    A rosbag2 MCAP directory being written; use as a context manager.

    ``compress`` zstd-compresses the MCAP chunks (readers need zstandard; rosbag2 and
    Foxglove read them). ``overwrite`` replaces an existing directory; otherwise an
    existing ``path`` is refused. ``chunk_size`` (bytes of records a chunk holds before it
    is closed) is there for tests.
    """

    def __init__(self, path: str, typestore: Any = None, *, version: int = 8,
                 compress: bool = False, overwrite: bool = False,
                 chunk_size: int = CHUNK_SIZE):
        if version not in (8, 9):
            raise ValueError(f'unsupported rosbag2 metadata version {version}; expected 8 or 9')
        self.path = Path(path)
        if typestore is None:
            from rosbags.typesys import get_typestore, Stores
            typestore = get_typestore(Stores.ROS2_JAZZY)
        self.typestore = typestore
        self.version = version
        if self.path.exists():
            if not overwrite:
                raise FileExistsError(f'{self.path} exists; not overwriting it')
            if self.path.is_dir():
                shutil.rmtree(self.path)
            else:
                self.path.unlink()
        self.path.mkdir(mode=0o755, parents=True)
        self._stream = open(self.mcap_path, 'xb')
        self._mcap = McapWriter(self._stream, profile='ros2', library=LIBRARY,
                                compression='zstd' if compress else '',
                                chunk_size=chunk_size)
        self._channels: Dict[str, int] = {}  # topic: MCAP channel id
        self._topics: List[Dict[str, Any]] = []  # metadata.yaml topic_metadata, by channel
        self._schemas: Dict[str, int] = {}  # msgtype: MCAP schema id
        self._closed = False

    @property
    def mcap_path(self) -> Path:
        """Return the path of the .mcap storage file inside the bag directory."""
        return self.path / f'{self.path.name}.mcap'

    def add_topic(self, topic: str, msgtype: str,
                  qos: Optional[Sequence[Qos]] = None) -> None:
        """Declare a topic (done implicitly by the first write with default QoS)."""
        if self._closed:
            raise ValueError(f'bag {self.path} is closed')
        if topic in self._channels:
            raise ValueError(f'topic {topic} was added already')
        profiles = _qos_metadata(list(qos) if qos is not None else [default_qos()],
                                 self.version)
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            encoding = 'ros2idl' if msgdef.startswith(_IDL_PREFIX) else 'ros2msg'
            schema_id = self._mcap.add_schema(msgtype, encoding, msgdef.encode())
            self._schemas[msgtype] = schema_id
        digest = self.typestore.hash_rihs01(msgtype)
        self._channels[topic] = self._mcap.add_channel(
            topic, 'cdr', schema_id,
            {'offered_qos_profiles': _yaml_text(profiles), 'topic_type_hash': digest})
        self._topics.append({'name': topic, 'type': msgtype, 'serialization_format': 'cdr',
                             'offered_qos_profiles': profiles,
                             'type_description_hash': digest})

    def write(self, topic: str, log_time_ns: int, msg: Any, msgtype: str = '') -> None:
        """Serialise a rosbags message to CDR and append it at ``log_time_ns``."""
        msgtype = msgtype or msg.__msgtype__
        self.write_raw(topic, log_time_ns, self.typestore.serialize_cdr(msg, msgtype),
                       msgtype)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes, msgtype: str) -> None:
        """Append CDR bytes (encapsulation header included) of ``msgtype`` on ``topic``."""
        try:
            channel_id = self._channels[topic]
        except KeyError:
            self.add_topic(topic, msgtype)
            channel_id = self._channels[topic]
        try:
            self._mcap.add_message(channel_id, log_time_ns, data)
        except struct.error:  # not an int (a float, say): as int() makes it, or refuse it
            try:
                self._mcap.add_message(channel_id, int(log_time_ns), data)
            except (struct.error, TypeError, ValueError, OverflowError):
                raise ValueError(f'log time {log_time_ns!r} on {topic} is not a time in '
                                 'nanoseconds from 0 to 2^64 - 1') from None

    def _metadata(self) -> Dict[str, Any]:
        counts = self._mcap.message_counts()
        first, last = self._mcap.log_time_span() or (_NO_MESSAGE_YET, 0)
        duration = {'nanoseconds': max(0, last - first)}
        start = {'nanoseconds_since_epoch': first}
        total = sum(counts)
        name = self.mcap_path.name
        return {
            'version': self.version,
            'storage_identifier': 'mcap',
            'relative_file_paths': [name],
            'duration': duration,
            'starting_time': start,
            'message_count': total,
            'topics_with_message_count': [
                {'topic_metadata': entry, 'message_count': count}
                for entry, count in zip(self._topics, counts)],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': name, 'starting_time': dict(start),
                       'duration': dict(duration), 'message_count': total}],
            'custom_data': None,
            'ros_distro': ROS_DISTRO,
        }

    def close(self) -> None:
        """Finish the MCAP summary and write metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        self._channels = {}  # a later write goes to add_topic, which refuses it
        try:
            self._mcap.flush()
            info = self._metadata()
            self._mcap.add_metadata('rosbag2', {'serialized_metadata': _yaml_text(info)})
            self._mcap.finish()
        finally:
            self._stream.close()
        document = safe_dump({'rosbag2_bagfile_information': info}, default_flow_style=False)
        temporary = self.path / 'metadata.yaml.tmp'
        temporary.write_text(document, encoding='utf-8')
        temporary.replace(self.path / 'metadata.yaml')

    def __enter__(self) -> 'BagWriter':
        """Return the open writer."""
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        """Close on success; on an exception remove the half-written bag."""
        if exc_type is None:
            self.close()
            return
        self._closed = True
        self._channels = {}
        self._stream.close()
        shutil.rmtree(self.path, ignore_errors=True)
