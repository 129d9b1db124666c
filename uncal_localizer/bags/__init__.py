"""
ROS-free rosbag2 / MCAP input and output (rosbags + mcap; never rclpy).

:class:`BagReader` reads rosbag2 directories and bare ``.mcap`` files; :class:`BagWriter`
writes rosbag2 MCAP directories that rosbag2 and Foxglove open.
"""

from .reader import BagError, BagMessage, BagReader, RawMessage, TopicInfo
from .recovery import Recovery
from .writer import BagWriter, default_qos

__all__ = ['BagError', 'BagMessage', 'BagReader', 'BagWriter', 'RawMessage', 'Recovery',
           'TopicInfo', 'default_qos']
