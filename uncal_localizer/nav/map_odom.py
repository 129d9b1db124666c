"""
What the localizer gives the navigation stack (ROS-free): base pose, map->odom over time.

REP 105: the localizer owns map->odom and odometry owns odom->base_link, so map->odom
is (map->base from the estimate) o (odom->base at the detection's stamp)^-1. Like AMCL
the transform is post-dated by ``transform_tolerance`` so consumers can look up the
robot "now" without extrapolating, and it is republished (stamped now + tolerance) so
TF continues between detections, until the track has been without an accepted pose
for ``lost_after_s``. With no odom frame map->base is published directly.
"""

from collections import deque
from dataclasses import dataclass
from typing import Deque, List, Optional, Tuple

import numpy as np

from .outputs import PublishedPose
from .tf_tree import TransformLookupError, TransformTree
from ..core.transforms import carry_covariance, compose, invert


@dataclass
class BasePose:
    """base_frame in the map at a stamp, with its 6x6 REP 103 covariance."""

    stamp_ns: int
    map_from_base: np.ndarray
    covariance: np.ndarray


def base_pose(published: PublishedPose, camera_in_base: np.ndarray) -> BasePose:
    """Return base_frame's pose and covariance from the camera's, through the mount."""
    map_from_camera = np.eye(4)
    map_from_camera[:3, :3], map_from_camera[:3, 3] = published.rotation, published.position
    camera_from_base = invert(camera_in_base)
    return BasePose(published.stamp_ns, compose(map_from_camera, camera_from_base),
                    carry_covariance(published.covariance, map_from_camera, camera_from_base))


@dataclass
class MapOdomConfig:
    """Frames and timing of the published transform (the node's parameters)."""

    map_frame: str = 'map'
    odom_frame: str = 'odom'
    base_frame: str = 'base_link'
    transform_tolerance_s: float = 0.1
    lost_after_s: float = 1.0

    @property
    def child_frame(self) -> str:
        """Return the frame the transform is published for: odom, or base with no odom."""
        return self.odom_frame or self.base_frame


class MapOdom:
    """
    The last map->child transform and whether it may still be published.

    ``update`` takes an accepted base pose; one whose odometry has not arrived yet (the
    detection came first) waits, up to MAX_WAITING of them, and ``retry`` resolves it
    when odometry arrives. ``republish`` answers what to send at a clock time. Clock
    times are the node's clock (sim time with use_sim_time), in nanoseconds.
    """

    MAX_WAITING = 20

    def __init__(self, config: MapOdomConfig):
        self.config = config
        self.map_from_child: Optional[np.ndarray] = None
        self.last_error = ''
        self.dropped = 0
        self._estimated_at_ns: Optional[int] = None
        self._newest_stamp_ns: Optional[int] = None
        self._waiting: Deque[Tuple[BasePose, int]] = deque()

    @property
    def tolerance_ns(self) -> int:
        """Return the post-dating in nanoseconds."""
        return int(round(self.config.transform_tolerance_s * 1e9))

    def clear(self) -> None:
        """Forget the transform (reset, lost): nothing is republished."""
        self.map_from_child = None
        self._estimated_at_ns = None
        self._newest_stamp_ns = None
        self._waiting.clear()

    def update(self, base: BasePose, tree: TransformTree,
               now_ns: int) -> List[Tuple[int, np.ndarray]]:
        """Return the (stamp, T_map_child) to publish now that a new base pose came."""
        if len(self._waiting) == self.MAX_WAITING:
            self._waiting.popleft()
            self.dropped += 1
        self._waiting.append((base, now_ns))
        return self.retry(tree)

    def retry(self, tree: TransformTree) -> List[Tuple[int, np.ndarray]]:
        """Resolve the poses whose odometry is now known; return their (stamp, T)."""
        resolved, still = [], deque()
        for base, received_ns in self._waiting:
            transform = self._resolve(base, tree)
            if transform is None:
                newest = tree.latest_stamp(self.config.base_frame)
                if newest is not None and newest > base.stamp_ns:
                    self.dropped += 1  # odometry moved past it: it will never resolve
                else:
                    still.append((base, received_ns))
                continue
            resolved.append((base.stamp_ns + self.tolerance_ns, transform))
            if self._newest_stamp_ns is None or base.stamp_ns >= self._newest_stamp_ns:
                self._newest_stamp_ns = base.stamp_ns
                self.map_from_child = transform
                # Fresh from the detection's time, or its arrival if that is earlier (a
                # camera clock ahead of the node's): a frame processed late is that old.
                self._estimated_at_ns = min(received_ns, base.stamp_ns)
        self._waiting = still
        return resolved

    def _resolve(self, base: BasePose, tree: TransformTree) -> Optional[np.ndarray]:
        if not self.config.odom_frame:
            return base.map_from_base
        try:
            odom_from_base = tree.lookup(self.config.odom_frame, self.config.base_frame,
                                         base.stamp_ns)
        except TransformLookupError as error:
            self.last_error = f'no map->odom for the pose at {base.stamp_ns} ns yet: {error}'
            return None
        return compose(base.map_from_base, invert(odom_from_base))

    def republish(self, now_ns: int) -> Optional[Tuple[int, np.ndarray]]:
        """
        Return (now + tolerance, T) while the last estimate is fresh, else None.

        Fresh: at most lost_after_s since its detection's stamp (or its arrival, if earlier).
        """
        if self.map_from_child is None or self._estimated_at_ns is None:
            return None
        if (now_ns - self._estimated_at_ns) * 1e-9 > self.config.lost_after_s:
            self.clear()
            return None
        return now_ns + self.tolerance_ns, self.map_from_child
