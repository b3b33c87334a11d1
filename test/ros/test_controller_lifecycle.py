"""rmpc_node as a managed node, the unicycle simulator's TF, and a node without tf2_msgs.

Real rclpy and DDS in one process (the node's ``~/change_state`` and ``~/get_state`` called
over their services); the missing-tf2_msgs case in a subprocess whose ``tf2_msgs`` import
fails.
"""

import math
import subprocess
import sys
import time
import uuid

from geometry_msgs.msg import PoseStamped, Twist
import lifecycle_calls
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from rmpc_controller.ros.controller_node import RmpcNode
from rmpc_controller.ros.conversions import quaternion_to_yaw
from rmpc_controller.ros.unicycle_sim_node import UnicycleSim


class Rig:
    """rmpc_node (autostart off), a probe publishing odometry and goals and recording cmd_vel."""

    def __init__(self) -> None:
        self.ns = f'/l{uuid.uuid4().hex[:8]}'
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.ctrl = RmpcNode(context=self.ctx, namespace=self.ns,
                             parameter_overrides=[Parameter('autostart', value=False)])
        self.probe = rclpy.create_node('probe', context=self.ctx, namespace=self.ns)
        self.cmds: list[Twist] = []
        self.probe.create_subscription(Twist, 'cmd_vel', self.cmds.append, 10)
        self.odom_pub = self.probe.create_publisher(Odometry, 'odom', 10)
        self.goal_pub = self.probe.create_publisher(PoseStamped, 'goal_pose', 10)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.ctrl)
        self.ex.add_node(self.probe)

    def spin(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = Odometry()
            msg.header.frame_id = self.ctrl.odom_frame_id
            msg.header.stamp = self.probe.get_clock().now().to_msg()
            msg.pose.pose.position.x = 1.0
            msg.pose.pose.orientation.w = 1.0
            self.odom_pub.publish(msg)
            self.ex.spin_once(timeout_sec=0.01)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def transition(self, label: str) -> bool:
        return lifecycle_calls.change_state(self.probe, self.spin, f'{self.ns}/rmpc_node', label)

    def state(self) -> str:
        return lifecycle_calls.get_state(self.probe, self.spin, f'{self.ns}/rmpc_node')

    def goal(self) -> None:
        msg = PoseStamped()
        msg.header.frame_id = self.ctrl.odom_frame_id
        msg.pose.orientation.w = 1.0
        self.goal_pub.publish(msg)

    def close(self) -> None:
        self.ex.shutdown()
        self.ctrl.destroy_node()
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_controller_controls_only_while_active_and_holds_on_deactivate(rig):
    assert rig.state() == 'unconfigured' and rig.ctrl.rmpc is None
    assert rig.spin(3.0, until=lambda: rig.goal_pub.get_subscription_count() >= 1)
    rig.goal()
    assert rig.spin(1.0, until=lambda: rig.ctrl.counters['rejected_goal'] == 1)
    assert rig.ctrl.goal is None and not rig.cmds
    assert rig.transition('configure') and rig.state() == 'inactive'
    assert rig.ctrl.rmpc is not None
    rig.goal()
    assert rig.spin(1.0, until=lambda: rig.ctrl.counters['rejected_goal'] == 2)
    assert rig.transition('activate') and rig.state() == 'active'
    rig.goal()
    assert rig.spin(3.0, until=lambda: any(abs(c.linear.x) > 0.01 for c in rig.cmds))
    assert rig.ctrl.goal is not None
    assert rig.transition('deactivate') and rig.state() == 'inactive'
    rig.spin(0.3)
    last = rig.cmds[-1]
    assert last.linear.x == 0.0 and last.angular.z == 0.0
    assert rig.ctrl.goal is None and rig.ctrl.state == 'inactive'
    n = len(rig.cmds)
    rig.spin(0.5)
    assert len(rig.cmds) == n   # holds: no more commands while inactive
    assert rig.transition('cleanup') and rig.state() == 'unconfigured'
    assert rig.ctrl.rmpc is None
    assert rig.transition('shutdown') and rig.state() == 'finalized'


def test_unicycle_sim_publishes_its_prefixed_odom_tf():
    from tf2_msgs.msg import TFMessage
    ns = f'/u{uuid.uuid4().hex[:8]}'
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    sim = UnicycleSim(context=ctx, namespace=ns, parameter_overrides=[
        Parameter('rate', value=0.0), Parameter('start', value=[0.5, -0.2, 0.3])])
    probe = rclpy.create_node('probe', context=ctx)
    tfs, odoms = [], []
    probe.create_subscription(TFMessage, '/tf', tfs.append, 100)
    probe.create_subscription(Odometry, f'{ns}/odom', odoms.append, 100)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(probe)
    try:
        end = time.monotonic() + 3.0
        while time.monotonic() < end and len(odoms) < 5:
            sim.step(0.02)
            ex.spin_once(timeout_sec=0.02)
        prefix = ns.strip('/') + '/'
        mine = [t for m in tfs for t in m.transforms if t.header.frame_id == prefix + 'odom']
        assert odoms and mine
        assert odoms[-1].header.frame_id == prefix + 'odom'
        assert mine[-1].child_frame_id == prefix + 'base_link'
        last = {(t.header.stamp.sec, t.header.stamp.nanosec): t for t in mine}
        for odom in odoms:
            t = last[(odom.header.stamp.sec, odom.header.stamp.nanosec)]
            assert abs(t.transform.translation.x - odom.pose.pose.position.x) <= 1e-9
            assert abs(quaternion_to_yaw(t.transform.rotation) - 0.3) <= 1e-9
        assert math.isclose(mine[-1].transform.translation.x, 0.5)
    finally:
        ex.shutdown()
        sim.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.parametrize('tf', [True, False], ids=['tf_on', 'tf_off'])
def test_without_tf2_msgs_a_node_with_the_tf_on_refuses_to_start(tmp_path, tf):
    code = ('import sys; sys.modules["tf2_msgs"] = None\n'   # import tf2_msgs now fails
            'from rmpc_controller.ros.unicycle_sim_node import main\n'
            'sys.exit(main(sys.argv[1:]))')
    args = ['--ros-args', '-p', f'enable_odom_tf:={str(tf).lower()}']
    proc = subprocess.Popen([sys.executable, '-c', code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=3.0 if not tf else 30.0)
    except subprocess.TimeoutExpired:   # it started (and runs): stop it
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=10.0)
        assert not tf, out
        assert 'Traceback' not in out, out
        return
    assert tf, f'exited {proc.returncode} with the TF off:\n{out}'
    assert proc.returncode == 2, out
    assert 'invalid parameter: enable_odom_tf (=true) needs tf2_msgs' in out, out
    assert 'Traceback' not in out, out
