"""
What "anonymous" means, for detections and for map landmarks.

Detections: a PointCloud2 point is anonymous when the cloud has no ``id`` field, or its
id is -1 in an INT32 field or 0xFFFFFFFF in a UINT32 field (the same bit pattern).
Other negative INT32 ids stay invalid (dropped and counted, as before).

Map: landmarks keep their ids (they name the association in the output), and the params
file may say which of them carry no id in the image: ``landmarks.anonymous_ids`` (an
integer array, a subset of the map's ids) or ``landmarks.all_anonymous: true``. Only
those landmarks enter the invariants index; identified and anonymous landmarks can mix.
"""

from typing import Any, Mapping

import numpy as np

ANONYMOUS_ID = -1
ANONYMOUS_UINT32 = 0xFFFFFFFF
INT32, UINT32 = 5, 6


def anonymous_mask(raw_ids: np.ndarray, datatype: int) -> np.ndarray:
    """Return which raw ids of a PointCloud2 ``id`` field of ``datatype`` mean "no id"."""
    raw = np.asarray(raw_ids).astype(np.int64)
    if datatype == INT32:
        return raw == ANONYMOUS_ID
    if datatype == UINT32:
        return raw == ANONYMOUS_UINT32
    raise ValueError(f'id datatype {datatype} is neither INT32 ({INT32}) nor UINT32 ({UINT32})')


def anonymous_ids_from_params(params: Mapping[str, Any], map_ids: np.ndarray) -> np.ndarray:
    """
    Return the sorted ids of the map's anonymous landmarks from flat node parameters.

    ``params`` is what ``landmark_map.load_params_file`` returns. Raise ValueError naming
    the entry when an anonymous id is not in the map or the parameters contradict.
    """
    map_ids = np.asarray(map_ids, dtype=np.int64)
    listed = params.get('landmarks.anonymous_ids', None)
    everything = params.get('landmarks.all_anonymous', False)
    if not isinstance(everything, bool):
        raise ValueError(f'landmarks.all_anonymous is {everything!r}; expected true or false')
    if everything:
        if listed not in (None, [], ()):
            raise ValueError('give landmarks.all_anonymous or landmarks.anonymous_ids, '
                             'not both')
        return np.sort(map_ids)
    if listed is None:
        return np.zeros(0, dtype=np.int64)
    if not isinstance(listed, (list, tuple)) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in listed):
        raise ValueError(f'landmarks.anonymous_ids must be an integer array; got {listed!r}')
    ids = np.asarray(listed, dtype=np.int64).reshape(-1)
    missing = ids[~np.isin(ids, map_ids)]
    if len(missing):
        raise ValueError(f'landmarks.anonymous_ids[{int(np.flatnonzero(ids == missing[0])[0])}]'
                         f' is {int(missing[0])}, which is not a landmark of the map')
    if len(np.unique(ids)) != len(ids):
        raise ValueError('landmarks.anonymous_ids lists an id twice')
    return np.sort(ids)
