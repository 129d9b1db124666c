"""
The invariants index on disk: one ``.npz`` of plain arrays (no pickle), next to the map.

Written by the ``anonymous_index`` executable (``uncal_localizer.maps.anonymous_index``),
read by the localizer and replay at start. The file keeps the map digest
(``index.map_digest``) of the landmarks it was built from, so a map edited since is
refused (``anonymous.py``) rather than searched with wrong keys. The KD-trees are rebuilt
on load (a fraction of a second for M = 1,000); everything else is stored as built.
"""

import os
from pathlib import Path
import tempfile
import zipfile

import numpy as np

from .index import InvariantIndex, Plane

FORMAT = 'uncal_localizer invariants index 2'  # 2: ordering-free vertex keys


def default_index_path(map_file: str) -> Path:
    """Return where the index of ``map_file`` lives: the map's name with .index.npz."""
    path = Path(map_file)
    return path.with_name(path.stem + '.index.npz')


def save_index(index: InvariantIndex, path: str) -> None:
    """Write ``index`` to ``path`` atomically (temp file in the same folder, then rename)."""
    target = Path(path)
    arrays = {'format': np.array(FORMAT), 'map_digest': np.array(index.map_digest),
              'build_seconds': np.array(index.build_seconds),
              'ids': index.ids, 'positions': index.positions, 'groups': index.groups,
              'group_plane': index.group_plane, 'group_hull': index.group_hull,
              'group_features': index.group_features, 'group_coords': index.group_coords,
              'landmark_plane': index.landmark_plane, 'group_nearby': index.group_nearby,
              'group_keys': index.group_keys,
              'plane_count': np.array(len(index.planes))}
    for number, plane in enumerate(index.planes):
        arrays[f'plane{number}_members'] = plane.members
        arrays[f'plane{number}_origin'] = plane.origin
        arrays[f'plane{number}_basis'] = plane.basis
    handle, temp = tempfile.mkstemp(dir=target.parent or '.', suffix='.npz.tmp')
    try:
        with os.fdopen(handle, 'wb') as stream:
            np.savez(stream, **arrays)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, target)
    except BaseException:
        if os.path.exists(temp):
            os.unlink(temp)
        raise


def load_index(path: str) -> InvariantIndex:
    """Read an index written by ``save_index``; ValueError says why a file is not one."""
    if os.path.isfile(path) and not zipfile.is_zipfile(path):
        raise ValueError(f'{path} is not an invariants index (not an .npz file); build one '
                         'with anonymous_index')
    try:
        with np.load(path, allow_pickle=False) as data:
            if 'format' not in data.files or str(data['format']) != FORMAT:
                raise ValueError(f'{path} is not an invariants index of this version '
                                 f'(expected {FORMAT!r}); rebuild it with anonymous_index')
            planes = tuple(Plane(data[f'plane{n}_members'], data[f'plane{n}_origin'],
                                 data[f'plane{n}_basis'])
                           for n in range(int(data['plane_count'])))
            index = InvariantIndex(data['ids'], data['positions'], planes, data['groups'],
                                   data['group_plane'], data['group_hull'],
                                   data['group_features'], str(data['map_digest']),
                                   float(data['build_seconds']),
                                   landmark_plane=data['landmark_plane'],
                                   group_coords=data['group_coords'],
                                   group_nearby=data['group_nearby'],
                                   group_keys=data['group_keys'])
    except OSError as error:
        raise ValueError(f'cannot read the invariants index {path}: {error}') from None
    except (KeyError, EOFError, zipfile.BadZipFile, ValueError) as error:
        if isinstance(error, ValueError) and str(error).startswith(str(path)):
            raise
        raise ValueError(f'{path} is a damaged invariants index ({error}); rebuild it '
                         'with anonymous_index') from None
    index.build_trees()
    return index
