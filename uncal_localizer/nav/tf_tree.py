"""
A TF tree kept from /tf and /tf_static messages, looked up between stamps (ROS-free).

tf2_ros (a C++ library) is not on PyPI, so the node keeps its own small buffer: each
child frame has one parent; dynamic edges keep a time-ordered history for
``cache_s`` seconds and are interpolated between the two stamps around a lookup (no
extrapolation, as tf2); static edges hold at every stamp. Stamps are integer
nanoseconds, so sim time and wall time are handled alike. Thread-safe: a listener
thread may add transforms while the node looks them up.
"""

from bisect import bisect_left, insort
from dataclasses import dataclass, field
import threading
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..core.transforms import compose, interpolate, invert


class TransformLookupError(LookupError):
    """A transform is not known at the stamp asked for; the message says why."""


@dataclass
class _Edge:
    """The history of one parent -> child edge."""

    parent: str
    static: bool
    stamps: List[int] = field(default_factory=list)
    transforms: Dict[int, np.ndarray] = field(default_factory=dict)


class TransformTree:
    """Parent -> child transforms over time; lookups compose them through the tree."""

    def __init__(self, cache_s: float = 10.0):
        self.cache_ns = int(cache_s * 1e9)
        self._edges: Dict[str, _Edge] = {}
        self._lock = threading.Lock()

    def set_transform(self, parent: str, child: str, stamp_ns: int,
                      parent_from_child: np.ndarray, static: bool = False) -> None:
        """Add T_parent_child at a stamp (static: valid at every stamp, replaces the last)."""
        parent, child = parent.lstrip('/'), child.lstrip('/')
        if not parent or not child or parent == child:
            raise ValueError(f'a transform needs two different frames; got {parent!r} -> '
                             f'{child!r}')
        with self._lock:
            self._set(parent, child, stamp_ns, parent_from_child, static)

    def _set(self, parent: str, child: str, stamp_ns: int, parent_from_child: np.ndarray,
             static: bool) -> None:
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            edge = self._edges[child] = _Edge(parent, static)
        if static:
            edge.stamps, edge.transforms = [0], {0: parent_from_child}
            return
        if stamp_ns not in edge.transforms:
            insort(edge.stamps, stamp_ns)
        edge.transforms[stamp_ns] = parent_from_child
        oldest = edge.stamps[-1] - self.cache_ns
        while edge.stamps[0] < oldest:
            del edge.transforms[edge.stamps.pop(0)]

    def has_frame(self, frame: str) -> bool:
        """Return True when the frame appears in the tree (as a parent or a child)."""
        frame = frame.lstrip('/')
        with self._lock:
            return frame in self._edges or any(e.parent == frame
                                               for e in self._edges.values())

    def latest_stamp(self, child: str) -> Optional[int]:
        """Return the newest stamp of the edge into `child` (None: unknown or static)."""
        with self._lock:
            edge = self._edges.get(child.lstrip('/'))
            if edge is None or edge.static:
                return None
            return edge.stamps[-1]

    def lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray:
        """
        Return T_target_source at the stamp; raise TransformLookupError saying why not.

        A stamp of 0 asks for the newest transform of every edge, as tf2's Time(0).
        """
        target, source = target.lstrip('/'), source.lstrip('/')
        if target == source:
            return np.eye(4)
        with self._lock:
            up_source, up_target = self._chain(source), self._chain(target)
            frames_target = [frame for frame, _ in up_target]
            common = next((frame for frame, _ in up_source if frame in frames_target), None)
            if common is not None:
                root_from_source = self._along(up_source, common, stamp_ns)
                root_from_target = self._along(up_target, common, stamp_ns)
                return compose(invert(root_from_target), root_from_source)
        for frame in (source, target):
            if not self.has_frame(frame):
                raise TransformLookupError(f'frame {frame!r} has not been received on '
                                           '/tf or /tf_static')
        raise TransformLookupError(f'frames {target!r} and {source!r} are not connected '
                                   'in the TF tree received so far')

    def _chain(self, frame: str) -> List[Tuple[str, Optional[_Edge]]]:
        """Return [(frame, edge to its parent), ...] up to the root (root edge None)."""
        chain, seen = [], set()
        while frame not in seen:
            seen.add(frame)
            edge = self._edges.get(frame)
            chain.append((frame, edge))
            if edge is None:
                break
            frame = edge.parent
        return chain

    def _along(self, chain, common: str, stamp_ns: int) -> np.ndarray:
        """Return T_common_start composed along the chain's edges below `common`."""
        result = np.eye(4)
        for frame, edge in chain:
            if frame == common:
                return result
            result = compose(self._edge_at(frame, edge, stamp_ns), result)
        return result

    @staticmethod
    def _edge_at(child: str, edge: _Edge, stamp_ns: int) -> np.ndarray:
        if edge.static:
            return edge.transforms[0]
        stamps = edge.stamps
        if stamp_ns == 0:  # tf2's "latest available" (here: each edge's newest)
            return edge.transforms[stamps[-1]]
        index = bisect_left(stamps, stamp_ns)
        if index < len(stamps) and stamps[index] == stamp_ns:
            return edge.transforms[stamp_ns]
        if index == 0 or index == len(stamps):
            side = 'past' if index == 0 else 'future'
            raise TransformLookupError(
                f'{edge.parent} -> {child} at {stamp_ns * 1e-9:.3f} s would be an '
                f'extrapolation into the {side}: known from {stamps[0] * 1e-9:.3f} to '
                f'{stamps[-1] * 1e-9:.3f} s')
        before, after = stamps[index - 1], stamps[index]
        fraction = (stamp_ns - before) / (after - before)
        return interpolate(edge.transforms[before], edge.transforms[after], fraction)
