"""Nodes as real OS processes started from their console scripts, stopped by real signals.

rmpc_node drives rmpc_unicycle_sim (its own process) towards a goal; SIGINT or SIGTERM
mid-drive must leave a zero Twist on ``cmd_vel`` within 0.1 s, exit 0 and print no traceback.
The bridge and the simulated drives as processes on python-can-remote's bus are in
test_processes_stack.py.
"""

import math
import os
from pathlib import Path
import signal
import threading
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from rmpc_controller.tools.stack.launch import NodeProcess, random_domain_id  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
ROB1 = REPO / 'config' / 'rob1.yaml'
pytestmark = pytest.mark.processes


class Watcher:
    """A node of the test process: publishes the goal, records cmd_vel and odom with times."""

    def __init__(self, domain_id: int) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node('watcher', context=self.ctx)
        self.cmds: list[tuple[float, float, float]] = []
        self.odom: list[tuple[float, float, float]] = []
        self.node.create_subscription(Twist, 'cmd_vel', self._on_cmd, 50)
        self.node.create_subscription(Odometry, 'odom', self._on_odom, 50)
        self.goal_pub = self.node.create_publisher(PoseStamped, 'goal_pose', 10)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._spin, daemon=True)
        self._th.start()

    def _spin(self):
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.01)

    def _on_cmd(self, msg):
        self.cmds.append((time.monotonic(), msg.linear.x, msg.angular.z))

    def _on_odom(self, msg):
        self.odom.append((time.monotonic(), msg.pose.pose.position.x, msg.pose.pose.position.y))

    def send_goal(self, x, y, yaw):
        msg = PoseStamped()
        msg.header.frame_id = 'odom'
        msg.pose.position.x, msg.pose.position.y = float(x), float(y)
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        self.goal_pub.publish(msg)

    def wait(self, pred, timeout, what):
        deadline = time.monotonic() + timeout
        while not pred():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            time.sleep(0.02)

    def close(self):
        self._stop.set()
        self._th.join(2.0)
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def domain_id():
    return random_domain_id()


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_mid_drive_leaves_a_zero_twist_and_exits_0(tmp_path, domain_id, sig):
    sim = NodeProcess('rmpc_unicycle_sim', [], tmp_path / 'sim.log', domain_id,
                      overrides={'rate': 50.0})
    ctrl = NodeProcess('rmpc_node', [ROB1], tmp_path / 'ctrl.log', domain_id)
    w = Watcher(domain_id)
    try:
        w.wait(lambda: w.goal_pub.get_subscription_count() >= 1 and w.odom, 90.0,
               'rmpc_node subscribed and odometry flowing')
        w.send_goal(2.0, 1.0, 0.0)
        w.wait(lambda: sum(1 for _, v, _w in w.cmds if abs(v) > 0.1) >= 5, 60.0,
               'the robot driving')
        t_sig = ctrl.signal(sig)
        code = ctrl.stop(sig, timeout=10.0)
        time.sleep(0.3)
        after = [(t - t_sig, v, om) for t, v, om in w.cmds if t >= t_sig]
        out = ctrl.output()
        assert code == 0, out
        assert 'Traceback' not in out and 'RCLError' not in out, out
        zeros = [dt for dt, v, om in after if v == 0.0 and om == 0.0]
        assert zeros, f'no zero Twist after the signal; after it: {after}\n{out}'
        assert zeros[0] <= 0.1, f'zero Twist {zeros[0]:.3f} s after the signal'
        # and nothing nonzero after the zero one
        assert all(v == 0.0 and om == 0.0 for dt, v, om in after if dt >= zeros[0])
        assert f'stopped by {signal.Signals(sig).name}' in out
    finally:
        w.close()
        for p in (ctrl, sim):
            p.stop(signal.SIGINT)


def test_invalid_parameter_exits_2_with_the_name_and_range(tmp_path, domain_id):
    ctrl = NodeProcess('rmpc_node', [ROB1], tmp_path / 'ctrl.log', domain_id,
                       overrides={'n1': 0})
    code = ctrl.proc.wait(30.0)
    ctrl.stop()
    out = ctrl.output()
    assert code == 2, out
    assert 'invalid parameter' in out and 'n1' in out, out
    assert 'Traceback' not in out, out


@pytest.mark.parametrize('script, section, typo, near', [
    ('rmpc_node', '/**/rmpc_node', 'q_xi_2', 'q_xi2'),
    ('rmpc_can_bridge', '/**/rmpc_can_bridge', 'sync_perod', 'sync_period'),
    ('rmpc_record', '/**', 'flush_priod', 'flush_period')])
def test_a_misspelt_key_in_a_parameter_file_stops_the_start(tmp_path, domain_id, script,
                                                           section, typo, near):
    """ROS drops an override of an undeclared parameter; the nodes refuse it by name."""
    typo_file = tmp_path / 'typo.yaml'
    typo_file.write_text(f'{section}:\n  ros__parameters:\n    {typo}: 1.0\n')
    files = [ROB1, typo_file] if script != 'rmpc_record' else [typo_file]
    p = NodeProcess(script, files, tmp_path / f'{script}.log', domain_id)
    code = p.proc.wait(60.0)
    p.stop()
    out = p.output()
    assert code == 2, out
    assert f"invalid parameter: parameter file {typo_file}, section '{section}': '{typo}' is " \
           f"not a parameter of /{script}; did you mean '{near}'?" in out, out
    assert 'Traceback' not in out, out


def test_a_parameter_file_that_is_not_yaml_stops_the_start(tmp_path, domain_id):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/rmpc_node: {ros__parameters: [unclosed\n')
    p = NodeProcess('rmpc_node', [bad], tmp_path / 'ctrl.log', domain_id)
    code = p.proc.wait(30.0)
    p.stop()
    out = p.output()
    assert code == 2, out
    assert 'rmpc_node: invalid arguments' in out and 'Traceback' not in out, out


@pytest.mark.parametrize('script', ['rmpc_unicycle_sim', 'rmpc_record'])
def test_other_nodes_exit_0_on_sigterm(tmp_path, domain_id, script):
    over = {'output': str(tmp_path / 'bag')} if script == 'rmpc_record' else {}
    p = NodeProcess(script, [], tmp_path / f'{script}.log', domain_id, overrides=over)
    time.sleep(2.0)
    assert p.alive(), p.output()
    code = p.stop(signal.SIGTERM)
    out = p.output()
    assert code == 0 and 'Traceback' not in out, out
    if script == 'rmpc_record':
        from rmpc_controller.io.bagio import open_any
        reader = open_any(tmp_path / 'bag')   # closed as it is, not repaired
        try:
            assert not reader.repaired
        finally:
            reader.close()
