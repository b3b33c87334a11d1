"""tf2_msgs/msg/TFMessage: importable, upstream's definition and type hash, real DDS on /tf.

Development: scripts/build_interfaces.sh builds it (run by scripts/setup.sh) and a .pth file
puts it on .venv/bin/python's paths; on the robot it is apt's ros-jazzy-tf2-msgs (the stand-in of
scripts/robot_env_test.sh builds it into its /opt/ros/jazzy). No skip: without tf2_msgs these
tests fail, as the odom -> base_link TF needs it.
"""

import os
from pathlib import Path
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from geometry_msgs.msg import TransformStamped  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
import rosidl_parser.definition as idl  # noqa: E402

#: Jazzy's tf2_msgs/msg/TFMessage type hash (RIHS01), as Jazzy nodes announce it on /tf
JAZZY_TFMESSAGE_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
#: tf2_ros's TransformBroadcaster publisher and TransformListener subscription: depth 100, reliable
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)


def tf2_msgs_prefix():
    """Return the install prefix of tf2_msgs (share/ beside lib/pythonX.Y/site-packages/)."""
    import tf2_msgs

    return Path(tf2_msgs.__file__).resolve().parents[4]


def test_tfmessage_has_upstreams_definition():
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {
        'transforms': 'sequence<geometry_msgs/TransformStamped>'}
    (slot,) = TFMessage.SLOT_TYPES
    assert isinstance(slot, idl.UnboundedSequence)
    assert slot.value_type == idl.NamespacedType(['geometry_msgs', 'msg'], 'TransformStamped')
    msg = TFMessage()
    assert list(msg.transforms) == []
    msg.transforms = [TransformStamped()]
    share = tf2_msgs_prefix() / 'share' / 'tf2_msgs'
    lines = [line.split('#')[0].strip()
             for line in (share / 'msg' / 'TFMessage.msg').read_text().splitlines()]
    assert [line for line in lines if line] == ['geometry_msgs/TransformStamped[] transforms']
    assert (share / 'package.xml').read_text().count('<name>tf2_msgs</name>') == 1


def test_tfmessage_type_hash_is_jazzys():
    """The generated type description's hash is upstream Jazzy's (rosbags' Jazzy typestore)."""
    import json

    from rosbags.typesys import Stores, get_typestore

    desc = json.loads((tf2_msgs_prefix() / 'share' / 'tf2_msgs' / 'msg' / 'TFMessage.json')
                      .read_text())
    hashes = {h['type_name']: h['hash_string'] for h in desc['type_hashes']}
    assert hashes['tf2_msgs/msg/TFMessage'] == JAZZY_TFMESSAGE_HASH
    store = get_typestore(Stores.ROS2_JAZZY)
    assert store.hash_rihs01('tf2_msgs/msg/TFMessage') == JAZZY_TFMESSAGE_HASH
    assert hashes['geometry_msgs/msg/TransformStamped'] == store.hash_rihs01(
        'geometry_msgs/msg/TransformStamped')


def test_tfmessage_round_trip_on_tf_over_dds():
    """A TransformBroadcaster-like publisher and a TransformListener-like subscription."""
    from tf2_msgs.msg import TFMessage

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    pub_node = rclpy.create_node('tf2_msgs_test_pub', context=ctx)
    sub_node = rclpy.create_node('tf2_msgs_test_sub', context=ctx)
    try:
        got = []
        sub_node.create_subscription(TFMessage, '/tf', got.append, TF_QOS)
        pub = pub_node.create_publisher(TFMessage, '/tf', TF_QOS)
        executor.add_node(pub_node)
        executor.add_node(sub_node)
        t = TransformStamped()
        t.header.stamp.sec, t.header.stamp.nanosec = 12, 345
        t.header.frame_id, t.child_frame_id = 'rob1/odom', 'rob1/base_link'
        t.transform.translation.x, t.transform.translation.y = 1.5, -0.25
        t.transform.rotation.z, t.transform.rotation.w = 0.6, 0.8
        deadline = time.monotonic() + 20.0
        while not got and time.monotonic() < deadline:
            pub.publish(TFMessage(transforms=[t]))
            executor.spin_once(timeout_sec=0.1)
        assert got, 'no TFMessage received on /tf within 20 s'
        (r,) = got[0].transforms
        assert (r.header.frame_id, r.child_frame_id) == ('rob1/odom', 'rob1/base_link')
        assert (r.header.stamp.sec, r.header.stamp.nanosec) == (12, 345)
        assert (r.transform.translation.x, r.transform.translation.y) == (1.5, -0.25)
        assert (r.transform.rotation.z, r.transform.rotation.w) == (0.6, 0.8)
        # the type and hash DDS announces for /tf: what a Jazzy tf2 listener matches
        infos = sub_node.get_publishers_info_by_topic('/tf')
        mine = [i for i in infos if i.node_name == 'tf2_msgs_test_pub']
        assert mine, infos
        assert mine[0].topic_type == 'tf2_msgs/msg/TFMessage'
        assert str(mine[0].topic_type_hash) == JAZZY_TFMESSAGE_HASH
    finally:
        executor.shutdown()
        pub_node.destroy_node()
        sub_node.destroy_node()
        rclpy.shutdown(context=ctx)


SUBSCRIBER = """
import sys, time
import rclpy
from tf2_msgs.msg import TFMessage
rclpy.init()
node = rclpy.create_node('tf2_msgs_test_subprocess')
got = []
node.create_subscription(TFMessage, '/tf', got.append, 100)
print('ready', flush=True)
deadline = time.monotonic() + 20.0
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print(got[0].transforms[0].child_frame_id if got else 'nothing', flush=True)
rclpy.shutdown()
"""


@pytest.mark.processes
def test_tfmessage_from_this_process_to_a_subprocess():
    """A subprocess with this environment imports tf2_msgs and receives the message."""
    import subprocess
    import sys

    from tf2_msgs.msg import TFMessage

    proc = subprocess.Popen([sys.executable, '-c', SUBSCRIBER], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('tf2_msgs_test_publisher', context=ctx)
    try:
        pub = node.create_publisher(TFMessage, '/tf', TF_QOS)
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = 'odom', 'base_link'
        t.transform.rotation.w = 1.0
        deadline = time.monotonic() + 60.0
        while proc.poll() is None and time.monotonic() < deadline:
            pub.publish(TFMessage(transforms=[t]))
            time.sleep(0.1)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, err
    assert out.split() == ['ready', 'base_link'], (out, err)
