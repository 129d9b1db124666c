"""
A TF listener and broadcaster of our own over /tf and /tf_static (tf2_msgs/TFMessage).

tf2_ros is a C++ library with Python bindings that is not on PyPI, so the package keeps
this small shell over ``uncal_localizer.nav.tf_tree`` (ROS-free, unit tested): the same code
runs on a robot with apt's ROS and in the tests. It subscribes with tf2_ros's QoS (/tf
reliable, depth 100; /tf_static transient local, so late joiners get the static tree)
and publishes the same way, so tf2_ros listeners and broadcasters interoperate with it.

Like tf2_ros's TransformListener(spin_thread=True) the listener has a hidden node and an
executor thread of its own: an executor takes one message per subscription and wait, so
on the node's executor /tf (odometry at 50-100 Hz plus our own broadcasts) would fall
seconds behind the detections while the solver runs.
"""

import importlib
import threading
from typing import Optional

from geometry_msgs.msg import TransformStamped
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .conversions import stamp_from_ns, stamp_to_ns
from ..core.transforms import make_transform, translation_quaternion
from ..nav.tf_tree import TransformTree

DYNAMIC_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
STATIC_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATIC_PUBLISHER_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                                  reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)


def tf_message_class():
    """Return tf2_msgs/TFMessage, with an install hint when tf2_msgs is missing."""
    try:
        return importlib.import_module('tf2_msgs.msg').TFMessage
    except ImportError:
        raise ValueError('TF needs the ROS package tf2_msgs, which is not installed: apt '
                         'install ros-jazzy-tf2-msgs (development: make generates it)') from None


def to_matrix(transform_stamped) -> np.ndarray:
    """Return the 4x4 T_parent_child of a geometry_msgs/TransformStamped."""
    t, q = transform_stamped.transform.translation, transform_stamped.transform.rotation
    return make_transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))


def to_message(parent: str, child: str, stamp_ns: int,
               parent_from_child: np.ndarray) -> TransformStamped:
    """Return the TransformStamped of T_parent_child at a stamp."""
    msg = TransformStamped()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id, msg.child_frame_id = parent, child
    translation, quaternion = translation_quaternion(parent_from_child)
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in translation)
    q.x, q.y, q.z, q.w = (float(v) for v in quaternion)
    return msg


class TfListener:
    """Fill a (thread-safe) TransformTree from /tf and /tf_static on a thread of its own."""

    def __init__(self, node: Node, tree: Optional[TransformTree] = None):
        self.logger = node.get_logger()
        self.tree = tree if tree is not None else TransformTree()
        self.refused = 0
        self.last_refusal = ''
        message = tf_message_class()
        self._node = rclpy.create_node(f'_{node.get_name()}_tf_listener',
                                       namespace=node.get_namespace(), context=node.context,
                                       start_parameter_services=False)
        self._node.create_subscription(message, '/tf', self._on_tf, DYNAMIC_QOS)
        self._node.create_subscription(message, '/tf_static', self._on_tf_static, STATIC_QOS)
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(self._node)
        self._thread = threading.Thread(target=self._spin, name='tf_listener', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except Exception:  # the context went down under us (shutdown): nothing to do
            if rclpy.ok(context=self._node.context):
                raise

    def _add(self, msg, static: bool) -> None:
        for item in msg.transforms:
            try:
                self.tree.set_transform(item.header.frame_id, item.child_frame_id,
                                        stamp_to_ns(item.header.stamp), to_matrix(item),
                                        static=static)
            except ValueError as error:
                self.refused += 1
                self.last_refusal = f'TF {item.header.frame_id} -> {item.child_frame_id}: {error}'
                self.logger.warning(self.last_refusal, throttle_duration_sec=5.0)

    def _on_tf(self, msg) -> None:
        self._add(msg, static=False)

    def _on_tf_static(self, msg) -> None:
        self._add(msg, static=True)

    def destroy(self) -> None:
        """Stop the thread and remove the listener's node."""
        self._executor.shutdown(timeout_sec=5.0)
        self._thread.join(5.0)
        self._node.destroy_node()


class TfBroadcaster:
    """Publish transforms on /tf (or /tf_static, latched) as tf2_ros's broadcasters do."""

    def __init__(self, node: Node, static: bool = False, lifecycle: bool = False):
        self.node = node
        create = node.create_lifecycle_publisher if lifecycle else node.create_publisher
        self.publisher = create(tf_message_class(), '/tf_static' if static else '/tf',
                                STATIC_PUBLISHER_QOS if static else DYNAMIC_QOS)

    def send(self, *transforms: TransformStamped) -> None:
        """Publish the transforms in one TFMessage."""
        self.publisher.publish(tf_message_class()(transforms=list(transforms)))

    def destroy(self) -> None:
        """Remove the publisher from the node."""
        if hasattr(self.node, 'destroy_lifecycle_publisher') and \
                hasattr(self.publisher, 'on_activate'):
            self.node.destroy_lifecycle_publisher(self.publisher)
        else:
            self.node.destroy_publisher(self.publisher)
