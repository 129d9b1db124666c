"""
One message's worth of landmark detections as validated numpy arrays.

Every adapter (PointCloud2, AprilTag, Detection2D) ends in :func:`frame_from_candidates`,
so all inputs share one policy for bad points. Each candidate point is dropped for at most
one reason, checked in this order:

1. ``dropped_invalid_id``: the id is negative or not an integer (e.g. a class_id 'chair').
2. ``dropped_duplicate``: its id occurs more than once among the points with valid ids;
   *all* copies are dropped (which one is right is unknowable) and the id is listed in
   ``duplicate_ids``. With ``strict_duplicates=True`` this raises instead.
3. ``dropped_nonfinite``: u or v is NaN or infinite.
4. ``dropped_bad_sigma``: the sigma is NaN, infinite or not > 0.

Points excluded on purpose (e.g. another AprilTag family) count as ``dropped_filtered``.
"""

from dataclasses import dataclass
import numbers
from typing import Any, Optional

import numpy as np

from .errors import MalformedMessageError

NANOSECONDS_PER_SECOND = 1_000_000_000


@dataclass(frozen=True, eq=False)
class DetectionFrame:
    """
    Unique landmark ids with their pixels (u right, v down) from one message.

    Arrays are read-only copies: ``ids`` int64 (n,), all >= 0 and unique; ``pixels``
    float64 (n, 2), finite; ``sigmas`` float64 (n,) finite and > 0 (pixel standard
    deviation), or None when the source gives none. The ``dropped_*`` counts say how many
    candidate points of the message were left out and why (see the module docstring).
    """

    stamp_ns: int
    frame_id: str
    ids: np.ndarray
    pixels: np.ndarray
    sigmas: Optional[np.ndarray] = None
    dropped_invalid_id: int = 0
    dropped_duplicate: int = 0
    duplicate_ids: tuple = ()
    dropped_nonfinite: int = 0
    dropped_bad_sigma: int = 0
    dropped_filtered: int = 0

    def __post_init__(self) -> None:
        """Check every invariant and freeze the arrays, so a frame is valid by construction."""
        object.__setattr__(self, 'stamp_ns', _checked_stamp(self.stamp_ns))
        _check_frame_id(self.frame_id)
        ids = np.asarray(self.ids)
        if ids.size == 0:
            ids = ids.astype(np.int64).reshape(0)
        if ids.ndim != 1 or ids.dtype.kind not in 'iu':
            raise MalformedMessageError(
                f'ids must be a 1-D integer array; got shape {ids.shape}, dtype {ids.dtype}')
        if ids.dtype.kind == 'u' and ids.size and ids.max() > np.iinfo(np.int64).max:
            raise MalformedMessageError('ids must fit in int64')
        ids = ids.astype(np.int64)
        n = len(ids)
        if n and ids.min() < 0:
            raise MalformedMessageError(f'ids must be >= 0; got {int(ids.min())}')
        repeated = _repeated(ids)
        if len(repeated):
            raise MalformedMessageError(
                f'ids must be unique; duplicate ids {repeated.tolist()}')
        pixels = np.asarray(self.pixels, dtype=np.float64)
        if pixels.size == 0:
            pixels = pixels.reshape(0, 2)
        if pixels.shape != (n, 2):
            raise MalformedMessageError(f'pixels must have shape ({n}, 2); got {pixels.shape}')
        if not np.all(np.isfinite(pixels)):
            raise MalformedMessageError('pixels must be finite')
        sigmas = self.sigmas
        if sigmas is not None:
            sigmas = np.asarray(sigmas, dtype=np.float64).reshape(-1)
            if sigmas.shape != (n,):
                raise MalformedMessageError(
                    f'sigmas must have shape ({n},); got {sigmas.shape}')
            if not np.all(np.isfinite(sigmas) & (sigmas > 0.0)):
                raise MalformedMessageError('sigmas must be finite and > 0')
            sigmas = _frozen(sigmas)
        for name in ('dropped_invalid_id', 'dropped_duplicate', 'dropped_nonfinite',
                     'dropped_bad_sigma', 'dropped_filtered'):
            object.__setattr__(self, name, _checked_count(name, getattr(self, name)))
        duplicates = tuple(int(i) for i in self.duplicate_ids)
        if len(duplicates) * 2 > self.dropped_duplicate and duplicates:
            raise MalformedMessageError(
                f'{len(duplicates)} duplicate ids need at least {2 * len(duplicates)} '
                f'dropped_duplicate points; got {self.dropped_duplicate}')
        if duplicates and np.isin(np.asarray(duplicates, dtype=np.int64), ids).any():
            raise MalformedMessageError('an id listed in duplicate_ids is still in ids')
        object.__setattr__(self, 'duplicate_ids', duplicates)
        object.__setattr__(self, 'ids', _frozen(ids))
        object.__setattr__(self, 'pixels', _frozen(pixels))
        object.__setattr__(self, 'sigmas', sigmas)

    @classmethod
    def _from_clean(cls, stamp_ns: int, frame_id: str, ids: np.ndarray, pixels: np.ndarray,
                    sigmas: Optional[np.ndarray], dropped_filtered: int) -> 'DetectionFrame':
        """
        Build a frame of candidates :func:`frame_from_candidates` found all clean.

        ``ids`` int64 (n,) >= 0 and unique, ``pixels`` float64 (n, 2) finite, ``sigmas``
        float64 (n,) finite and > 0 or None, all contiguous copies the frame may own,
        nothing dropped but ``dropped_filtered``: the array invariants __post_init__ would
        check again hold already, so only the scalars are checked (with __post_init__'s
        messages) before the arrays are made read-only.
        """
        frame = object.__new__(cls)
        frame.__dict__.update(
            stamp_ns=_checked_stamp(stamp_ns), frame_id=_check_frame_id(frame_id),
            ids=_read_only(ids), pixels=_read_only(pixels),
            sigmas=None if sigmas is None else _read_only(sigmas), dropped_invalid_id=0,
            dropped_duplicate=0, duplicate_ids=(), dropped_nonfinite=0, dropped_bad_sigma=0,
            dropped_filtered=_checked_count('dropped_filtered', dropped_filtered))
        return frame

    def __len__(self) -> int:
        """Return the number of kept detections."""
        return len(self.ids)

    @property
    def n_dropped(self) -> int:
        """Return how many candidate points were dropped, for any reason."""
        return (self.dropped_invalid_id + self.dropped_duplicate + self.dropped_nonfinite
                + self.dropped_bad_sigma + self.dropped_filtered)

    @property
    def n_received(self) -> int:
        """Return how many candidate points the message held (kept + dropped)."""
        return len(self.ids) + self.n_dropped


def frame_from_candidates(stamp_ns: int, frame_id: str, ids: np.ndarray, pixels: np.ndarray,
                          sigmas: Optional[np.ndarray] = None, *,
                          valid_id: Optional[np.ndarray] = None, dropped_filtered: int = 0,
                          strict_duplicates: bool = False) -> DetectionFrame:
    """
    Apply the drop policy of the module docstring to raw candidates and build the frame.

    ``ids`` int64 (n,) (entries where ``valid_id`` is False are ignored; negative ids are
    invalid too), ``pixels`` (n, 2), ``sigmas`` (n,) or None. Vectorised: O(n log n).
    Candidates of which none would be dropped (the usual message) are recognised with a
    few whole-array tests and frozen into the frame without the per-point masks.
    """
    # Fresh contiguous copies (decoders hand in strided views of the message's points):
    # the clean path checks and freezes them as they are.
    ids = np.array(ids, dtype=np.int64).reshape(-1)
    n = len(ids)
    pixels = np.array(pixels, dtype=np.float64).reshape(n, 2)
    if sigmas is not None:
        sigmas = np.array(sigmas, dtype=np.float64).reshape(n)
    if valid_id is None and _all_clean(ids, pixels, sigmas):
        return DetectionFrame._from_clean(stamp_ns, frame_id, ids, pixels, sigmas,
                                          dropped_filtered)
    valid = np.ones(n, dtype=bool) if valid_id is None else np.asarray(valid_id, dtype=bool)
    valid = valid & (ids >= 0)
    keep = valid.copy()
    duplicate_ids = _repeated(ids[valid])
    duplicate = (valid & np.isin(ids, duplicate_ids) if len(duplicate_ids)
                 else np.zeros(n, dtype=bool))
    if strict_duplicates and len(duplicate_ids):
        raise MalformedMessageError(f'duplicate ids {duplicate_ids.tolist()}')
    keep &= ~duplicate
    finite = np.isfinite(pixels).all(axis=1)
    nonfinite = keep & ~finite
    keep &= finite
    bad_sigma = np.zeros(n, dtype=bool)
    if sigmas is not None:
        with np.errstate(invalid='ignore'):
            good = np.isfinite(sigmas) & (sigmas > 0.0)
        bad_sigma = keep & ~good
        keep &= good
    return DetectionFrame(
        stamp_ns=stamp_ns, frame_id=frame_id, ids=ids[keep], pixels=pixels[keep],
        sigmas=None if sigmas is None else sigmas[keep],
        dropped_invalid_id=int(np.count_nonzero(~valid)),
        dropped_duplicate=int(np.count_nonzero(duplicate)),
        duplicate_ids=tuple(duplicate_ids.tolist()),
        dropped_nonfinite=int(np.count_nonzero(nonfinite)),
        dropped_bad_sigma=int(np.count_nonzero(bad_sigma)),
        dropped_filtered=dropped_filtered)


def _all_clean(ids: np.ndarray, pixels: np.ndarray, sigmas: Optional[np.ndarray]) -> bool:
    """
    Say, cheaply, whether no candidate would be dropped (the common case).

    True only when every id is >= 0 and unique, every pixel finite and every sigma finite
    and > 0; then the per-point policy would keep every point and drop none.
    """
    values = ids.tolist()
    if not values or min(values) < 0 or len(set(values)) != len(values):
        return False
    if not np.isfinite(pixels).all():
        return False
    return sigmas is None or bool(((sigmas > 0.0) & (sigmas < np.inf)).all())


def _repeated(ids: np.ndarray) -> np.ndarray:
    """Return the sorted distinct values that occur more than once (cheap when none do)."""
    ordered = np.sort(ids)
    same = ordered[1:] == ordered[:-1]
    if not same.any():
        return ordered[:0]
    return np.unique(ordered[1:][same])


def require_attr(obj: Any, name: str, where: str) -> Any:
    """Return ``obj.name`` or raise MalformedMessageError saying which attribute is missing."""
    try:
        return getattr(obj, name)
    except AttributeError:
        raise MalformedMessageError(
            f'{where} has no attribute {name!r} (got {type(obj).__name__})') from None


def require_int(value: Any, what: str, low: Optional[int] = None,
                high: Optional[int] = None) -> int:
    """Return ``value`` as int if it is an integer (not bool) in [low, high], else refuse."""
    if not _is_int(value):
        raise MalformedMessageError(f'{what} is {value!r}; expected an integer')
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        raise MalformedMessageError(f'{what} is {value}; expected {low}..{high}')
    return value


def require_float(value: Any, what: str) -> float:
    """Return ``value`` as float if it is a real number (NaN allowed, bool not), else refuse."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.number)) or (
            isinstance(value, np.number) and value.dtype.kind not in 'iuf'):
        raise MalformedMessageError(f'{what} is {value!r}; expected a number')
    return float(value)


def header_stamp_and_frame(msg: Any, where: str) -> tuple:
    """Return (stamp in integer nanoseconds, frame_id) from ``msg.header`` (std_msgs/Header)."""
    header = require_attr(msg, 'header', where)
    stamp = require_attr(header, 'stamp', f'{where}.header')
    sec = require_int(require_attr(stamp, 'sec', f'{where}.header.stamp'),
                      f'{where}.header.stamp.sec', -2 ** 31, 2 ** 31 - 1)
    nanosec = require_int(require_attr(stamp, 'nanosec', f'{where}.header.stamp'),
                          f'{where}.header.stamp.nanosec', 0, NANOSECONDS_PER_SECOND - 1)
    frame_id = require_attr(header, 'frame_id', f'{where}.header')
    if not isinstance(frame_id, str):
        raise MalformedMessageError(f'{where}.header.frame_id is {frame_id!r}; expected a str')
    return sec * NANOSECONDS_PER_SECOND + nanosec, frame_id


def _checked_stamp(stamp_ns: Any) -> int:
    """Return ``stamp_ns`` as int, refusing anything but an integer."""
    if not _is_int(stamp_ns):
        raise MalformedMessageError(f'stamp_ns must be an integer; got {stamp_ns!r}')
    return int(stamp_ns)


def _check_frame_id(frame_id: Any) -> str:
    """Return ``frame_id``, refusing anything but a str."""
    if not isinstance(frame_id, str):
        raise MalformedMessageError(f'frame_id must be a str; got {frame_id!r}')
    return frame_id


def _checked_count(name: str, value: Any) -> int:
    """Return the dropped-point count ``name`` as int, refusing all but integers >= 0."""
    if not _is_int(value) or value < 0:
        raise MalformedMessageError(f'{name} must be an integer >= 0; got {value!r}')
    return int(value)


def _is_int(value: Any) -> bool:
    """Say whether ``value`` is a Python or numpy integer (bool is not an id or a count)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _read_only(array: np.ndarray) -> np.ndarray:
    """Return ``array`` (a copy the frame owns) made read-only."""
    array.setflags(write=False)
    return array


def _frozen(array: np.ndarray) -> np.ndarray:
    """Return a read-only contiguous copy, so a frozen frame cannot change under a caller."""
    array = np.array(array, copy=True, order='C')
    array.setflags(write=False)
    return array
