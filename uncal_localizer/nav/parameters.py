"""
Parameters of the navigation-facing outputs and of the managed nodes (ROS-free tables).

The localizer declares NAV_PARAMETERS beside LOCALIZER_PARAMETERS; every managed node
declares LIFECYCLE_PARAMETERS. See README.md, "With nav2".
"""

from typing import Mapping

from .map_odom import MapOdomConfig
from ..parameters import ParameterSpec

LIFECYCLE_PARAMETERS = (
    ParameterSpec('autostart', True, 'Configure and activate at start (ros2 run). false: '
                  'wait in unconfigured for a lifecycle manager or `ros2 lifecycle set`.',
                  read_only=True),
)

NAV_PARAMETERS = (
    ParameterSpec('publish_tf', True, 'Publish map_frame -> odom_frame (REP 105) on /tf.',
                  read_only=True),
    ParameterSpec('odom_frame', 'odom', 'Odometry frame; odom_frame -> base_frame is read '
                  'from /tf. Empty: publish map_frame -> base_frame directly.',
                  read_only=True),
    ParameterSpec('base_frame', 'base_link', 'Robot base frame of base_pose, '
                  'base_pose_with_covariance and TF. The camera mount is camera_to_base, '
                  'else base_frame -> the frame_id of the detections from /tf_static.',
                  read_only=True),
    ParameterSpec('transform_tolerance', 0.1, 'Seconds the published transform is '
                  'post-dated by (as AMCL), so TF users can look up the present.', low=0.0,
                  high=10.0, read_only=True),
    ParameterSpec('tf_publish_rate', 20.0, 'Rate (Hz) at which the last map -> odom is '
                  'republished between detections, until the state is lost; 0: only on '
                  'new estimates.', low=0.0, high=1000.0, read_only=True),
)


def map_odom_config(params: Mapping) -> MapOdomConfig:
    """Return the MapOdomConfig of the localizer's parameters."""
    return MapOdomConfig(map_frame=params['map_frame'], odom_frame=params['odom_frame'],
                         base_frame=params['base_frame'],
                         transform_tolerance_s=params['transform_tolerance'],
                         lost_after_s=params['lost_after_s'])
