"""
Image -> landmark detections, ROS-free (OpenCV and numpy only).

:mod:`.fiducials` finds square fiducials (AprilTag, ArUco) with OpenCV (4.6 on) and
turns them into a :class:`~uncal_localizer.detections.frame.DetectionFrame` with the tag
landmark ids of :mod:`uncal_localizer.maps.landmark_map`; it also converts sensor_msgs/Image
messages (duck-typed) to grey numpy images.
"""
