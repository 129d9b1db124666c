"""
What "anonymous" means, for detections and for map landmarks.

Detections: a PointCloud2 point is anonymous when the cloud has no ``id`` field, or its
id is -1 in an INT32 field or 0xFFFFFFFF in a UINT32 field (the same bit pattern).
Other negative INT32 ids stay invalid (dropped and counted, as before).

Map: landmarks keep their ids (they name the association in the output), and the params
file may say which of them carry no id in the image: ``landmarks.anonymous_ids`` (an
integer array, a subset of the map's ids) or ``landmarks.all_anonymous: true``
(``LandmarkMap.anonymous_ids``). Only those landmarks enter the invariants index;
identified and anonymous landmarks can mix.
"""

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
