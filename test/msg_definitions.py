"""
Test helpers: a rosbags Jazzy typestore with apriltag_msgs and vision_msgs registered.

The .msg texts live in uncal_localizer.detections.msg_definitions (one source for tests and
the bag reader); this module builds message objects from them and round-trips them through
CDR, so tests decode exactly what a bag gives.
"""

from rosbags.typesys import get_typestore, Stores

from uncal_localizer.detections.msg_definitions import (APRILTAG_MSGS, DETECTION_MSGS,
                                                        register_detection_types, VISION_MSGS)

__all__ = ['APRILTAG_MSGS', 'DETECTION_MSGS', 'VISION_MSGS', 'make_typestore', 'round_trip']


def make_typestore():
    """Return a fresh Jazzy typestore with the detection message types registered."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    register_detection_types(typestore)
    return typestore


def round_trip(typestore, message):
    """Serialise ``message`` to CDR and back, as writing and reading a bag does."""
    typename = message.__msgtype__
    return typestore.deserialize_cdr(typestore.serialize_cdr(message, typename), typename)
