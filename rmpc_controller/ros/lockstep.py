"""rmpc_node in closed loop with the unicycle simulator on simulated time, in one process.

Used by the tests of the node (``test/ros/test_controller_node.py``) and by ``rmpc_bench --node``
(the node's timer-callback time).
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from rmpc_controller.ros.controller_node import RmpcNode
from rmpc_controller.ros.conversions import yaw_to_quaternion
from rmpc_controller.ros.unicycle_sim_node import UnicycleSim

SIM_TIME = Parameter('use_sim_time', value=True)


class Lockstep:
    """rmpc_node + the unicycle simulator + a /clock driver + probes, in one executor.

    Simulated time advances tick by tick (:meth:`run`), so a closed loop of the real node
    over real DDS is deterministic and as fast as the machine allows.  The probe node
    records ``cmd_vel``, ``/diagnostics``, ``~/predicted_path`` and ``~/debug``.  The
    simulator's wheels follow each command the controller's ``input_delay`` late (the robot
    its file describes); ``plant_overrides`` sets the simulator's parameters.
    """

    def __init__(self, start=(0.0, 0.0, 0.0), controller_overrides=(), stamped=False,
                 params_file=None, domain_id=None, plant_overrides=()):
        self.ctx = rclpy.Context()
        args = ['--ros-args', '--params-file', str(params_file)] if params_file else None
        rclpy.init(context=self.ctx, args=args, domain_id=domain_id)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self._nodes = []
        try:
            self._build(start, controller_overrides, stamped, plant_overrides)
        except BaseException:
            self.close()     # nothing left running if a node cannot be made
            raise

    def _build(self, start, controller_overrides, stamped, plant_overrides=()):
        over = [SIM_TIME, *controller_overrides]
        if stamped:
            over.append(Parameter('use_stamped_cmd_vel', value=True))
        self.ctrl = RmpcNode(context=self.ctx, parameter_overrides=over)
        self._nodes.append(self.ctrl)
        # the robot the controller's file describes: its wheels follow input_delay late
        delay = Parameter('input_delay', value=float(self.ctrl.p.input_delay))
        self.sim = UnicycleSim(context=self.ctx, parameter_overrides=[
            SIM_TIME, Parameter('start', value=list(start)), Parameter('rate', value=0.0),
            Parameter('use_stamped_cmd_vel', value=stamped), delay, *plant_overrides])
        self._nodes.append(self.sim)
        self.probe = rclpy.create_node('probe', context=self.ctx)
        self._nodes.append(self.probe)
        self.clock_pub = self.probe.create_publisher(Clock, '/clock', 10)
        self.goal_pub = self.probe.create_publisher(PoseStamped, 'goal_pose', 10)
        self.odom_pub = self.probe.create_publisher(Odometry, 'odom', 10)
        self.cmds, self.diags, self.paths, self.debug = [], [], [], []
        self.odom_enabled = True
        self.probe.create_subscription(TwistStamped if stamped else Twist, 'cmd_vel',
                                       self.cmds.append, 50)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append, 50)
        self.probe.create_subscription(PathMsg, 'rmpc_node/predicted_path', self.paths.append,
                                       50)
        self.probe.create_subscription(Float64MultiArray, 'rmpc_node/debug', self.debug.append,
                                       50)
        for n in self._nodes:
            self.ex.add_node(n)
        self.t = 0.0
        self.run(0.5)   # discovery and a first odometry

    def spin(self, rounds=3):
        for _ in range(rounds):
            self.ex.spin_once(timeout_sec=0.002)

    def _wait(self, cond, limit=5.0):
        deadline = time.monotonic() + limit
        while not cond() and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.005)

    def run(self, seconds, until=None):
        """Advance simulated time tick by tick, in lockstep; the odometry is not delayed.

        Per period: the plant's odometry reaches the controller, /clock moves to the tick, the
        controller's tick runs, its command reaches the plant, the plant integrates the period.
        """
        period = self.ctrl.cfg.period
        for _ in range(int(round(seconds / period))):
            if self.odom_enabled:
                got = self.ctrl.counters['odom_received']
                # the plant's pose is the one at the coming tick: stamped with its time, so
                # that the node's input-delay compensation has no delay to predict over
                msg = self.sim.odometry()
                msg.header.stamp = self._time(self.t + period).to_msg()
                self.sim.odom_pub.publish(msg)
                self._wait(lambda: self.ctrl.counters['odom_received'] > got)
            ticks, cmds = self.ctrl._ticks, self.sim.commands
            had_goal = self.ctrl.goal is not None   # a tick with a goal publishes a command
            self.t += period
            self._publish_clock()
            self._wait(lambda: self.ctrl._ticks > ticks, limit=60.0)
            if had_goal or self.ctrl.goal is not None:
                self._wait(lambda: self.sim.commands > cmds, limit=5.0)
            self.spin(2)
            if self.odom_enabled:
                self.sim.step(period, publish=False, start=self.t)
            if until is not None and until():
                return True
        return False

    @staticmethod
    def _time(t: float) -> Time:
        return Time(nanoseconds=round(t * 1e9))

    def _publish_clock(self) -> None:
        msg = Clock()
        msg.clock = self._time(self.t).to_msg()
        self.clock_pub.publish(msg)

    def rewind(self, seconds):
        """Send /clock back by ``seconds`` (a bag replayed in a loop, a simulator reset)."""
        self.t -= seconds
        self._publish_clock()
        self.spin(10)

    def send_goal(self, x, y, theta, frame='odom'):
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y = float(x), float(y)
        msg.pose.orientation = yaw_to_quaternion(theta)
        self.goal_pub.publish(msg)
        self.spin(10)

    def drop_debug_subscribers(self, limit=5.0):
        """Unsubscribe the probe from ``~/predicted_path`` and ``~/debug``.

        Waits until the node sees no subscriber (RuntimeError after ``limit`` seconds).
        """
        for sub in list(self.probe.subscriptions):
            if sub.topic_name.startswith('/rmpc_node/'):
                self.probe.destroy_subscription(sub)
        deadline = time.monotonic() + limit
        while self._debug_subscribers() and time.monotonic() < deadline:
            self.spin(5)
        if self._debug_subscribers():
            raise RuntimeError('rmpc_node still sees a subscriber of its debug topics')

    def _debug_subscribers(self):
        return (self.ctrl.path_pub.get_subscription_count() +
                self.ctrl.debug_pub.get_subscription_count())

    def close(self):
        self.ex.shutdown()
        for n in self._nodes:
            n.destroy_node()
        self._nodes = []
        if self.ctx.ok():
            rclpy.shutdown(context=self.ctx)
