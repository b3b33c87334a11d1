"""odom -> base_link on ``/tf``, as diff_drive_controller publishes it (``enable_odom_tf``).

``/tf`` is absolute: one tree for every robot of a domain, the robots' frames told apart by
their prefix (:func:`rmpc_controller.ros.names.frame_prefix`). The publisher is what tf2's
``TransformBroadcaster`` makes (tf2_msgs/msg/TFMessage, reliable, depth 100). tf2_msgs is
imported only when the TF is on, so a node with ``enable_odom_tf`` false needs no tf2_msgs.
"""

from __future__ import annotations

from typing import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from rclpy.qos import QoSProfile

from rmpc_controller.core.schema import ConfigError
from rmpc_controller.ros.conversions import yaw_to_quaternion

TF_TOPIC = '/tf'
#: as tf2_ros.TransformBroadcaster (reliable, volatile, keep last 100)
TF_QOS = QoSProfile(depth=100)


def tf_message_class():
    """tf2_msgs/msg/TFMessage; ConfigError saying how to get it if it cannot be imported."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError as e:
        raise ConfigError(
            f'enable_odom_tf (=true) needs tf2_msgs, which cannot be imported ({e}): install '
            'it (apt: ros-jazzy-tf2-msgs; development: scripts/setup.sh builds it) or set '
            'enable_odom_tf false') from None
    return TFMessage


def create_tf_publisher(node):
    """Return the node's publisher on ``/tf`` (ConfigError when tf2_msgs is missing)."""
    return node.create_publisher(tf_message_class(), TF_TOPIC, TF_QOS)


def odom_tf_message(stamp: Time, frame_id: str, child_frame_id: str, pose: Sequence[float]):
    """Return the TFMessage of the transform ``frame_id`` -> ``child_frame_id`` at ``pose``."""
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = frame_id
    t.child_frame_id = child_frame_id
    t.transform.translation.x = float(pose[0])
    t.transform.translation.y = float(pose[1])
    t.transform.rotation = yaw_to_quaternion(float(pose[2]))
    return tf_message_class()(transforms=[t])


__all__ = ['TF_QOS', 'TF_TOPIC', 'create_tf_publisher', 'odom_tf_message', 'tf_message_class']
