"""
Detector node: camera images in, fiducial landmark detections (PointCloud2) out.

Subscribes ``image`` (sensor_msgs/Image, mono8, bgr8 or rgb8), finds AprilTag/ArUco
markers with OpenCV and publishes ``detections`` (sensor_msgs/PointCloud2 with fields id,
u, v[, sigma], the contract of uncal_localizer.detections.pointcloud) with the image's
header. Tag T gives landmark ids 10*T (centre) and 10*T+1..4 (corners: top-left,
top-right, bottom-right, bottom-left of the official AprilTag image, or of OpenCV's marker
for ArUco dictionaries), as the localizer's ``tags.*`` map parameters and the apriltag_msgs
adapter expect. Parameters: ``detector --help``.
"""

import sys
from typing import Optional

import cv2
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2, PointField

from ..detections.pointcloud import encode_pointcloud
from ..maps.landmark_map import TAG_ID_STRIDE
from ..parameters import ParameterSpec
from ..ros import conversions
from ..ros.node_main import run_node
from ..ros.parameters import declare
from ..vision.fiducials import (DEFAULT_DICTIONARY, DEFAULT_MIN_MARKER_PERIMETER_RATE,
                                FiducialDetector, IMAGE_ENCODINGS, image_to_gray,
                                to_detection_frame)

PARAMETERS = (
    ParameterSpec('dictionary', DEFAULT_DICTIONARY, 'Marker dictionary: an OpenCV '
                  'cv2.aruco DICT_* name (AprilTag 36h11, 25h9, 16h5, ArUco 4X4_50, ...).',
                  read_only=True),
    ParameterSpec('tag_ids', (), 'Only publish these tag ids (unset or empty: every tag '
                  'found).', read_only=True, array='integer'),
    ParameterSpec('sigma_px', 0.0, 'Pixel standard deviation written to the sigma field '
                  'of every point; 0 omits the field.', low=0.0, high=1000.0, read_only=True),
    ParameterSpec('refine_corners', True, 'Sub-pixel corner refinement (about 0.2 px instead '
                  'of about 0.7 px on sharp images, a little slower).', read_only=True),
    ParameterSpec('min_marker_perimeter_rate', DEFAULT_MIN_MARKER_PERIMETER_RATE,
                  'Smallest marker perimeter as a fraction of the larger image side.',
                  low=1e-4, high=4.0, read_only=True),
    ParameterSpec('image_qos', 'sensor_data', 'QoS of the image subscription: sensor_data '
                  '(best effort) also accepts reliable publishers.',
                  choices=('sensor_data', 'reliable'), read_only=True),
    ParameterSpec('image_queue_depth', 2, 'Images kept while the detector is busy (old '
                  'images are dropped first).', low=1, high=100, read_only=True),
)


class DetectorNode(Node):
    """Detect fiducials in every image and publish their landmark pixels."""

    def __init__(self, **kwargs):
        super().__init__('detector', **kwargs)
        self.params = declare(self, PARAMETERS)
        p = self.params
        self.detector = FiducialDetector(
            p['dictionary'], refine_corners=p['refine_corners'],
            min_marker_perimeter_rate=p['min_marker_perimeter_rate'],
            tag_ids=p['tag_ids'] or None)
        self.sigma_px: Optional[float] = p['sigma_px'] if p['sigma_px'] > 0.0 else None
        self.images = self.malformed = 0
        self.publisher = self.create_publisher(PointCloud2, 'detections', 10)
        self.create_subscription(Image, 'image', self._on_image, self._image_qos())
        tags = ', '.join(map(str, sorted(self.detector.tag_ids or ()))) or 'all'
        turns = self.detector.quarter_turns
        relabel = (f'; OpenCV {cv2.__version__} corners re-labelled by {90 * turns} degrees to '
                   f'the official tag' if turns else '')
        self.get_logger().info(f"detecting {p['dictionary']} tags ({tags}) on "
                               f"'{self.resolve_topic_name('image')}'{relabel}")

    def _image_qos(self) -> QoSProfile:
        depth = self.params['image_queue_depth']
        if self.params['image_qos'] == 'reliable':
            return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        qos = QoSProfile(depth=depth)
        qos.reliability = qos_profile_sensor_data.reliability
        qos.durability = qos_profile_sensor_data.durability
        qos.history = qos_profile_sensor_data.history
        return qos

    def _on_image(self, msg: Image) -> None:
        self.images += 1
        try:
            found = self.detector.detect(image_to_gray(msg))
        except ValueError as error:  # MalformedMessageError is a ValueError
            self.malformed += 1
            self.get_logger().warning(
                f'image dropped ({self.malformed} of {self.images} so far): {error}',
                throttle_duration_sec=5.0)
            return
        frame = to_detection_frame(found, conversions.stamp_to_ns(msg.header.stamp),
                                   msg.header.frame_id, self.sigma_px)
        if frame.dropped_duplicate:
            tags = sorted({i // TAG_ID_STRIDE for i in frame.duplicate_ids})
            self.get_logger().warning(f'tags seen twice in one image, dropped: {tags}',
                                      throttle_duration_sec=5.0)
        cloud = encode_pointcloud(frame, PointCloud2, PointField)
        cloud.header = msg.header
        self.publisher.publish(cloud)


DESCRIPTION = (
    'Fiducial (AprilTag/ArUco) detector for the uncal_localizer.\n'
    'Subscribes: image (sensor_msgs/Image: ' + ', '.join(IMAGE_ENCODINGS) + ').\n'
    'Publishes: detections (sensor_msgs/PointCloud2 id,u,v[,sigma], header of the image).\n'
    'Tag T gives landmark ids 10*T (centre) and 10*T+1..4 (corners: top-left, top-right,\n'
    'bottom-right, bottom-left of the printed tag in its official orientation), as in the\n'
    'localizer tags.* parameters and the apriltag_msgs adapter.')


def main(args=None) -> int:
    """Run the detector node until shutdown."""
    return run_node('detector', DESCRIPTION, PARAMETERS, DetectorNode, args)


if __name__ == '__main__':
    sys.exit(main())
