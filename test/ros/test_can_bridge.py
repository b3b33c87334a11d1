"""The rmpc_can_bridge node with real rclpy (one process, real DDS) and simulated drives.

Each test has its own rclpy Context, node namespace and virtual CAN channel. The bridge
runs in real time here (its timer paces the SYNC), so the drives are short.
"""

import math
import time
import uuid

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from rmpc_controller.drive.cia402 import State
from rmpc_controller.ros.can_bridge_node import CanBridgeNode
from rmpc_controller.ros.conversions import quaternion_to_yaw
from rmpc_controller.sim.plant import SimulatedBase

# Heartbeat timeouts of 1 s: the bridge, the simulated drives and the test share one process,
# and on a loaded machine (pytest -n: the other workers) one stall beyond 0.3 s latched a
# heartbeat fault mid-test; the supervision has its own tests (test_drive,
# test_processes_stack, rmpc_faults).
FAST = dict(can_interface='virtual', sync_period=0.01, tpdo_timeout=0.008,
            master_heartbeat_period=0.05, consumer_heartbeat_time=1.0,
            drive_heartbeat_period=0.05, drive_heartbeat_timeout=1.0, boot_timeout=1.0,
            cmd_vel_timeout=0.3, diagnostics_period=0.2, max_missed_tpdo=50)


class Harness:
    def __init__(self, name: str) -> None:
        tag = uuid.uuid4().hex[:8]
        self.channel = f'rmpc-node-{name[:30]}-{tag}'
        self.ns = f'/t{tag}'
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.buses = [can.Bus(interface='virtual', channel=self.channel) for _ in range(2)]
        self.sim = SimulatedBase(self.buses[1])
        self.bridge: CanBridgeNode | None = None
        self.probe = Node('probe', namespace=self.ns, context=self.context)
        self.executor.add_node(self.probe)
        self.inbox: dict[str, list] = {'odom': [], 'joint_states': [], 'diag': []}
        self.probe.create_subscription(Odometry, f'{self.ns}/odom',
                                       self.inbox['odom'].append, 10)
        self.probe.create_subscription(JointState, f'{self.ns}/joint_states',
                                       self.inbox['joint_states'].append, 10)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_diag(self, msg):
        mine = [s for s in msg.status if s.name.startswith(f'{self.ns}/')]
        if mine:
            self.inbox['diag'].append(mine)

    def start_bridge(self, **params):
        overrides = [Parameter(k, value=v) for k, v in {**FAST, 'can_channel': self.channel,
                                                         **params}.items()]
        self.bridge = CanBridgeNode(self.buses[0], namespace=self.ns, context=self.context,
                                    parameter_overrides=overrides)
        self.executor.add_node(self.bridge)
        return self.bridge

    def spin(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def call(self, service: str) -> Trigger.Response:
        client = self.probe.create_client(Trigger, f'{self.ns}/rmpc_can_bridge/{service}')
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(Trigger.Request())
        assert self.spin(5.0, until=future.done)
        self.probe.destroy_client(client)
        return future.result()

    def close(self):
        if self.bridge is not None:
            self.executor.remove_node(self.bridge)
            self.bridge.destroy_node()
        self.executor.shutdown()
        self.probe.destroy_node()
        self.sim.close()
        for bus in self.buses:
            bus.shutdown()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def h(request):
    harness = Harness(request.node.name)
    yield harness
    harness.close()


def test_bridge_drives_and_publishes_odometry(h):
    bridge = h.start_bridge()
    pub = h.probe.create_publisher(Twist, f'{h.ns}/cmd_vel', 10)
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
    twist = Twist()
    twist.linear.x, twist.angular.z = 0.3, 0.2
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        pub.publish(twist)
        h.spin(0.05)
    pub.publish(Twist())  # stop
    h.spin(2.0, until=lambda: bridge.base.targets == (0, 0) and all(
        d.velocity == 0 for d in h.sim.drives))
    h.spin(0.1)
    odom = h.inbox['odom'][-1]
    truth = h.sim.plant.pose
    # the frames carry the namespace's prefix (tf_frame_prefix_enable, as diff_drive_controller)
    prefix = h.ns.strip('/') + '/'
    assert odom.header.frame_id == prefix + 'odom'
    assert odom.child_frame_id == prefix + 'base_link'
    assert truth[0] > 0.2
    err = math.hypot(odom.pose.pose.position.x - truth[0], odom.pose.pose.position.y - truth[1])
    assert err < 0.01
    assert abs(quaternion_to_yaw(odom.pose.pose.orientation) - truth[2]) < 0.01
    assert odom.pose.covariance[0] == pytest.approx(1e-3)
    js = h.inbox['joint_states'][-1]
    assert js.name == ['left_wheel_joint', 'right_wheel_joint']
    assert js.position[0] > 0 and js.position[1] > js.position[0]  # turning left
    print(f'\nnode drive: odom error {err * 1e3:.3f} mm, {len(h.inbox["odom"])} odom msgs')


def test_stamped_cmd_vel_and_nan_rejected_and_counted(h):
    bridge = h.start_bridge(use_stamped_cmd_vel=True)
    pub = h.probe.create_publisher(TwistStamped, f'{h.ns}/cmd_vel', 10)
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
    bad = TwistStamped()
    bad.twist.linear.x = math.nan
    for _ in range(3):
        pub.publish(bad)
    assert h.spin(2.0, until=lambda: bridge.rejected_commands == 3)
    good = TwistStamped()
    good.twist.linear.x = 0.2
    pub.publish(good)
    assert h.spin(2.0, until=lambda: bridge.base.targets[0] > 0)
    assert h.spin(2.0, until=lambda: any(
        kv.key == 'rejected_commands' and kv.value == '3'
        for batch in h.inbox['diag'] for s in batch for kv in s.values))


def test_services_fault_diagnostics_and_reset_path(h):
    bridge = h.start_bridge()
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
    assert h.call('disable').success
    assert h.spin(2.0, until=lambda: all(d.state is State.READY_TO_SWITCH_ON
                                         for d in h.sim.drives))
    assert h.call('enable').success
    assert h.spin(2.0, until=lambda: bridge.base.enabled)
    h.sim.left.inject_fault(0x3210)  # DC link over-voltage
    assert h.spin(2.0, until=lambda: bool(bridge.base.faults))
    h.inbox['diag'].clear()

    def error_reported():
        return any(s.level == DiagnosticStatus.ERROR and 'EMCY 0x3210' in s.message
                   for batch in h.inbox['diag'] for s in batch)
    assert h.spin(2.0, until=error_reported)
    assert bridge.base.targets == (0, 0)
    refused = h.call('enable')
    assert not refused.success and 'reset_faults' in refused.message
    assert h.call('reset_faults').success
    assert h.spin(2.0, until=lambda: h.sim.left.state is State.SWITCH_ON_DISABLED)
    assert h.call('enable').success
    assert h.spin(2.0, until=lambda: bridge.base.enabled)


def test_parameters_validated_at_start_and_at_runtime(h):
    with pytest.raises(Exception, match=r'wheel_radius'):
        h.start_bridge(wheel_radius=-1.0)
    h.bridge = None
    with pytest.raises(Exception, match=r'tpdo_timeout \(=0.02\) must be in'):
        h.start_bridge(tpdo_timeout=0.02)
    h.bridge = None
    bridge = h.start_bridge()
    result = bridge.set_parameters([Parameter('v_max', value=-1.0)])[0]
    assert not result.successful
    result = bridge.set_parameters([Parameter('can_channel', value='can1')])[0]
    assert not result.successful and 'read-only' in result.reason
    result = bridge.set_parameters([Parameter('v_max', value=0.25)])[0]
    assert result.successful and bridge.base.config.v_max == 0.25
    assert np.isclose(bridge.get_parameter('v_max').value, 0.25)
