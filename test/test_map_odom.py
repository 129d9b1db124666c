"""map->odom republishing (ROS-free): how long a transform stays fresh."""

import numpy as np

from uncal_localizer.nav.map_odom import BasePose, MapOdom, MapOdomConfig
from uncal_localizer.nav.tf_tree import TransformTree

S = 1_000_000_000


def _late_pose(stamp_ns: int, processed_ns: int) -> MapOdom:
    """Return a MapOdom (no odom frame) given one pose stamped stamp_ns at processed_ns."""
    map_odom = MapOdom(MapOdomConfig(odom_frame='', lost_after_s=1.0,
                                     transform_tolerance_s=0.1))
    pose = BasePose(stamp_ns, np.eye(4), np.eye(6))
    assert map_odom.update(pose, TransformTree(), processed_ns) == [(stamp_ns + S // 10,
                                                                     pose.map_from_base)]
    return map_odom


def test_a_pose_processed_late_is_as_old_as_its_detection():
    # Detected at 10 s, processed 0.5 s later: lost 1 s after the detection, not the processing.
    map_odom = _late_pose(10 * S, 10 * S + S // 2)
    stamp, _ = map_odom.republish(10 * S + 9 * S // 10)
    assert stamp == 11 * S
    assert map_odom.republish(11 * S + S // 10) is None
    assert map_odom.republish(10 * S + S // 2) is None  # cleared: nothing until a new pose


def test_a_stamp_ahead_of_the_clock_counts_from_its_arrival():
    # A camera clock 2 s ahead of the node's: freshness is measured from the arrival.
    map_odom = _late_pose(12 * S, 10 * S)
    assert map_odom.republish(10 * S + 9 * S // 10) is not None
    assert map_odom.republish(11 * S + S // 10) is None
