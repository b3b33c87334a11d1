"""A best-effort odometry source (a micro-ROS base) reaches rmpc_node through a QoS override.

A reliable subscription never receives from a best-effort publisher (DDS's request/offer
rule), so the default node gets nothing from it; with rclpy's QoS override parameter
``qos_overrides.<topic>.subscription.reliability: best_effort`` the same node receives every
message. Real rclpy and DDS in one process.
"""

import time
import uuid

from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

from rmpc_controller.ros.controller_node import RmpcNode


@pytest.mark.slow
@pytest.mark.parametrize('override', [False, True], ids=['reliable', 'best_effort'])
def test_best_effort_odometry_needs_and_gets_the_override(override):
    ns = f'/q{uuid.uuid4().hex[:8]}'
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    params = [Parameter(f'qos_overrides.{ns}/odom.subscription.reliability',
                        value='best_effort')] if override else []
    ctrl = RmpcNode(context=ctx, namespace=ns, parameter_overrides=params)
    source = rclpy.create_node('micro_ros_base', context=ctx, namespace=ns)
    pub = source.create_publisher(Odometry, 'odom', qos_profile_sensor_data)   # best effort
    executor = SingleThreadedExecutor(context=ctx)
    for node in (ctrl, source):
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and pub.get_subscription_count() == 0:
            executor.spin_once(timeout_sec=0.02)
        msg = Odometry()
        msg.header.frame_id = ctrl.odom_frame_id
        msg.pose.pose.orientation.w = 1.0
        for _ in range(20):
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        received = ctrl.counters['odom_received']
        if override:
            assert ctrl.get_parameter(f'qos_overrides.{ns}/odom.subscription.reliability'
                                      ).value == 'best_effort'
            assert received >= 18, received   # loopback: best effort loses next to nothing
            assert ctrl.counters['rejected_odom'] == 0
        else:
            assert pub.get_subscription_count() == 0   # incompatible QoS: never matched
            assert received == 0
    finally:
        executor.shutdown()
        ctrl.destroy_node()
        source.destroy_node()
        rclpy.try_shutdown(context=ctx)
