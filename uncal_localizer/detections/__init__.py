"""
ROS message -> numpy adapters for landmark detections (duck-typed, no ROS imports).

Each decoder turns one detections message (a live rclpy message or a rosbags-deserialised
one: they share attribute names) into a :class:`DetectionFrame` of unique landmark ids and
pixels. Bad structure raises :class:`MalformedMessageError`; bad individual points are
dropped and counted in the frame.
"""
