# The localizer's navigation settings, keyed by node name: applied to the node named
# `localizer` in any namespace (write `/my_ns/localizer:` to target one). Use it beside a
# landmark map file (keyed /**, see landmarks.yaml):
#   ros2 run uncal_localizer localizer --ros-args --params-file landmarks.yaml \
#       --params-file nav2_localizer.yaml
#   ros2 launch uncal_localizer localizer.launch.py params_file:=landmarks.yaml
# Frames follow REP 105: the localizer publishes map_frame -> odom_frame on /tf, odometry
# publishes odom_frame -> base_frame. README.md, "With nav2", has the whole picture.
localizer:
  ros__parameters:
    odom_frame: odom            # '' publishes map -> base_frame directly (no odometry)
    base_frame: base_link
    publish_tf: true
    transform_tolerance: 0.1    # s the transform is post-dated by, as AMCL
    tf_publish_rate: 20.0       # Hz, republished between detections until lost
    lost_after_s: 1.0
    # camera_to_base: [x, y, z, qx, qy, qz, qw]   # else base_link -> camera from /tf_static
    autostart: true             # false: wait for nav2's lifecycle manager
