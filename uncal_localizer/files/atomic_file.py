"""
Atomic file replacement: readers (and a restart after a crash) see the old file or the new.

Write to a temp file in the same directory, fsync it, os.replace it over the target, then
fsync the directory; on any failure the temp file is removed and the target is untouched.
"""

from contextlib import contextmanager
import os
import tempfile
from typing import IO, Iterator


@contextmanager
def atomic_write(path: str, binary: bool = False) -> Iterator[IO]:
    """Yield a stream whose content replaces `path` atomically when the block ends."""
    directory = os.path.dirname(os.path.abspath(path))
    handle, temp_path = tempfile.mkstemp(prefix=f'.{os.path.basename(path)}.', suffix='.tmp',
                                         dir=directory)
    try:
        with os.fdopen(handle, 'wb' if binary else 'w',
                       **({} if binary else {'encoding': 'utf-8'})) as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        mode = os.stat(path).st_mode & 0o777 if os.path.exists(path) else 0o644
        os.chmod(temp_path, mode)
        os.replace(temp_path, path)
    except BaseException:
        if os.path.exists(temp_path):
            os.unlink(temp_path)
        raise
    _fsync_directory(directory)


def _fsync_directory(directory: str) -> None:
    """Flush the directory entry of the replaced file (best effort where unsupported)."""
    try:
        handle = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(handle)
    except OSError:
        pass
    finally:
        os.close(handle)
