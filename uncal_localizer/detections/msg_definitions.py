"""
Message definitions (.msg text) of the detection types rclpy may lack: apriltag, vision.

apriltag_msgs and vision_msgs are not in the rosbags Jazzy typestore and cannot be
installed here. These texts follow the ROS 2 Jazzy releases (apriltag_msgs 2.0.x,
vision_msgs 4.1.x) field for field, so CDR bytes they serialise match a real bag. The bag
reader can register them (:func:`register_detection_types`) when a bag lacks embedded
definitions; the tests use them to build real rosbags message objects.
"""

from typing import Any

APRILTAG_MSGS = {
    'apriltag_msgs/msg/Point': 'float64 x\nfloat64 y\n',
    'apriltag_msgs/msg/AprilTagDetection': (
        'string family\n'
        'int32 id\n'
        'int32 hamming\n'
        'float32 goodness\n'
        'float32 decision_margin\n'
        'Point centre\n'
        'Point[4] corners\n'
        'float64[9] homography\n'),
    'apriltag_msgs/msg/AprilTagDetectionArray': (
        'std_msgs/Header header\n'
        'AprilTagDetection[] detections\n'),
}

VISION_MSGS = {
    'vision_msgs/msg/Point2D': 'float64 x\nfloat64 y\n',
    'vision_msgs/msg/Pose2D': 'vision_msgs/Point2D position\nfloat64 theta\n',
    'vision_msgs/msg/BoundingBox2D': (
        'vision_msgs/Pose2D center\n'
        'float64 size_x\n'
        'float64 size_y\n'),
    'vision_msgs/msg/ObjectHypothesis': 'string class_id\nfloat64 score\n',
    'vision_msgs/msg/ObjectHypothesisWithPose': (
        'vision_msgs/ObjectHypothesis hypothesis\n'
        'geometry_msgs/PoseWithCovariance pose\n'),
    'vision_msgs/msg/Detection2D': (
        'std_msgs/Header header\n'
        'vision_msgs/ObjectHypothesisWithPose[] results\n'
        'vision_msgs/BoundingBox2D bbox\n'
        'string id\n'),
    'vision_msgs/msg/Detection2DArray': (
        'std_msgs/Header header\n'
        'vision_msgs/Detection2D[] detections\n'),
}

DETECTION_MSGS = {**APRILTAG_MSGS, **VISION_MSGS}


def register_detection_types(typestore: Any) -> None:
    """Register the definitions above in a rosbags Typestore (idempotent)."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    for name, text in DETECTION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    typestore.register(types)
