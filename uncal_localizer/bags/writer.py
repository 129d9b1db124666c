"""
Write rosbag2 MCAP directories (metadata.yaml + one .mcap) with rosbags, ROS-free.

The result is what ``ros2 bag record -s mcap`` writes: MCAP profile ``ros2``, one schema
per type with encoding ``ros2msg`` (the full definition, dependencies included, as
rosbag2 embeds it), message encoding ``cdr``, and each channel's ``offered_qos_profiles``
identical to the topic's entry in metadata.yaml. rosbag2 (``ros2 bag info/play``) opens the
directory; Foxglove and the mcap tools open the ``.mcap`` file. Metadata version 8 (ROS 2
Jazzy) is the default; 9 is what Kilted writes.
"""

from pathlib import Path
import shutil
from typing import Any, Dict, Optional, Sequence

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import (CompressionFormat, CompressionMode, StoragePlugin, Writer,
                             WriterError)

# rosbag2 records "infinite" durations as these (RMW_DURATION_INFINITE).
_INFINITE = QosTime(9223372036, 854775807)


def default_qos(reliable: bool = True, depth: int = 10) -> Qos:
    """Return a publisher QoS as rosbag2 records it (keep last, volatile)."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.VOLATILE, _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC,
               _INFINITE, False)


class BagWriter:
    """
    A rosbag2 MCAP directory being written; use as a context manager.

    ``compress`` zstd-compresses the MCAP chunks (readers need zstandard; rosbag2 and
    Foxglove read them). ``overwrite`` replaces an existing directory; otherwise an
    existing ``path`` is refused.
    """

    def __init__(self, path: str, typestore: Any = None, *, version: int = 8,
                 compress: bool = False, overwrite: bool = False):
        self.path = Path(path)
        if typestore is None:
            from rosbags.typesys import get_typestore, Stores
            typestore = get_typestore(Stores.ROS2_JAZZY)
        self.typestore = typestore
        if self.path.exists():
            if not overwrite:
                raise FileExistsError(f'{self.path} exists; not overwriting it')
            if self.path.is_dir():
                shutil.rmtree(self.path)
            else:
                self.path.unlink()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=version, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._connections: Dict[str, Any] = {}
        self._writer.open()
        self._closed = False

    @property
    def mcap_path(self) -> Path:
        """Return the path of the .mcap storage file inside the bag directory."""
        return self.path / f'{self.path.name}.mcap'

    def add_topic(self, topic: str, msgtype: str,
                  qos: Optional[Sequence[Qos]] = None) -> None:
        """Declare a topic (done implicitly by the first write with default QoS)."""
        if topic in self._connections:
            raise ValueError(f'topic {topic} was added already')
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore,
            offered_qos_profiles=list(qos) if qos is not None else [default_qos()])

    def write(self, topic: str, log_time_ns: int, msg: Any, msgtype: str = '') -> None:
        """Serialise a rosbags message to CDR and append it at ``log_time_ns``."""
        msgtype = msgtype or msg.__msgtype__
        self.write_raw(topic, log_time_ns, self.typestore.serialize_cdr(msg, msgtype),
                       msgtype)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes, msgtype: str) -> None:
        """Append CDR bytes (encapsulation header included) of ``msgtype`` on ``topic``."""
        if topic not in self._connections:
            self.add_topic(topic, msgtype)
        self._writer.write(self._connections[topic], int(log_time_ns), data)

    def close(self) -> None:
        """Finish the MCAP summary and write metadata.yaml."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> 'BagWriter':
        """Return the open writer."""
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        """Close on success; on an exception remove the half-written bag."""
        if exc_type is None:
            self.close()
            return
        self._closed = True
        try:
            self._writer.close()
        except (WriterError, OSError):
            pass
        shutil.rmtree(self.path, ignore_errors=True)
