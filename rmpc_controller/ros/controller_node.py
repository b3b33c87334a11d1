"""rmpc_node: the RMPC controller as a thin rclpy node over the core.

Subscribes ``odom`` (nav_msgs/Odometry) and ``goal_pose`` (geometry_msgs/PoseStamped); a
timer with the MPC period runs one RMPC tick on the latest odometry and publishes
``cmd_vel`` (Twist, or TwistStamped with ``use_stamped_cmd_vel``), ``~/predicted_path``
(nav_msgs/Path), ``~/debug`` (std_msgs/Float64MultiArray, layout :data:`DEBUG_FIELDS`) and
``/diagnostics``.  ``~/cancel`` (std_srvs/Trigger) stops and drops the goal.

A managed node (``~/change_state``; ``autostart`` configures and activates at start): goals
are taken and the MPC ticks only while it is active. The odometry and goal frames carry the
frame prefix (``tf_frame_prefix_enable``, ``tf_frame_prefix``: under ``/rob1`` they are
``rob1/odom``); ``odom`` and ``goal_pose`` take rclpy's QoS overrides (a best-effort source).
"""

from __future__ import annotations

from collections import deque
from enum import Enum
import math
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile
from rclpy.qos_overriding_options import QoSOverridingOptions
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from rmpc_controller.core.chained import pose_error, to_chained, wrap_angle
from rmpc_controller.core.config import ConfigError
from rmpc_controller.core.goal import GoalChecker, StallChecker, odometry_stale
from rmpc_controller.core.kinematics import saturate_curvature
from rmpc_controller.core.latency import CommandHistory
from rmpc_controller.core.odometry_gate import OdometryGate
from rmpc_controller.core.record import DEBUG_LABELS, TickRecord
from rmpc_controller.core.rmpc import RMPC
from rmpc_controller.ros import conversions as conv
from rmpc_controller.ros.entry import run_node
from rmpc_controller.ros.names import frame_prefix, hardware_id
from rmpc_controller.ros.params import NODE_PARAMS, READ_ONLY, build, declare_all

#: ``~/debug`` labels (``layout.dim[0].label``), from ``core.record.DEBUG_COLUMNS``
DEBUG_FIELDS = DEBUG_LABELS
DIAG_EVERY = 10   # ticks between /diagnostics messages (1 Hz at T = 0.1 s)
#: ticks in the window of the tick-period statistics of /diagnostics (5 min at T = 0.1 s;
#: a multiple of DIAG_EVERY, so that the message at ``tick_count`` k * TICK_WINDOW holds
#: exactly the k-th window: ``rmpc_faults --soak`` reads its windows so)
TICK_WINDOW = 3000
ODOM_WATCHDOG = 0.02  # [s] period of the odometry watchdog between ticks
COMPUTE_WINDOW = 20   # ticks over which the tick's own time (odometry read to publish) is taken


class NodeState(str, Enum):
    """What the controller node is doing (``RmpcNode.state``; the value is the diagnostic)."""

    IDLE = 'idle'                   # no goal yet
    ACTIVE = 'active'               # driving to the goal
    STALE = 'stale'                 # odometry too old: stopped, goal kept
    ERROR = 'error'                 # a tick failed: stopped, goal kept
    CANCELLED = 'cancelled'         # goal dropped by ~/cancel
    GOAL_REACHED = 'goal reached'   # goal dropped on arrival
    STALLED = 'stalled'             # goal dropped: the wheels did not follow the commands
    ODOMETRY_JUMP = 'odometry jump'  # goal dropped: the odometry jumped (a reset, a respawn)
    CLOCK_RESET = 'clock reset'     # goal dropped: the clock went backwards (bag loop, sim)
    INACTIVE = 'inactive'           # lifecycle: not active, zero command sent, no goal

    def __str__(self) -> str:
        return self.value


#: the states that are errors, with their /diagnostics message
ERROR_MESSAGES = {
    NodeState.STALE: 'odometry stale, robot stopped',
    NodeState.ERROR: 'tick failed, robot stopped',
    NodeState.STALLED: 'wheels did not follow the commands: goal aborted, robot stopped',
    NodeState.ODOMETRY_JUMP: 'odometry_jump: the odometry jumped (a restart, a reset): goal '
                             'dropped, robot stopped',
    NodeState.CLOCK_RESET: 'the clock went backwards: goal dropped, robot stopped',
}


class RmpcNode(LifecycleNode):
    """The controller node (see the module docstring and docs/robot.md's topic table).

    A managed node: ``configure`` builds the controller and warms its solver up,
    ``activate`` starts control, ``deactivate`` sends a zero Twist, drops the goal and holds,
    ``cleanup`` frees the controller, ``shutdown`` sends a zero Twist. With ``autostart``
    (default) the constructor configures and activates.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmpc_node', **kwargs)
        declare_all(self, cli_args=kwargs.get('cli_args'))
        names = [*self._schema_names()]
        self.cfg, self.p = build({n: self.get_parameter(n).value for n in names})
        prefix = frame_prefix(self.p.tf_frame_prefix_enable, self.p.tf_frame_prefix,
                              self.get_namespace())
        self.odom_frame_id = prefix + self.p.odom_frame_id
        self.base_frame_id = prefix + self.p.base_frame_id
        self.hardware_id = hardware_id(self.get_fully_qualified_name(), 'rmpc_controller')
        qos = QoSProfile(depth=self.p.qos_depth)
        overridable = QoSOverridingOptions.with_default_policies()
        self.create_subscription(Odometry, 'odom', self._on_odom, qos,
                                 qos_overriding_options=overridable)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, qos,
                                 qos_overriding_options=overridable)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.cmd_pub = self.create_publisher(
            TwistStamped if self.p.use_stamped_cmd_vel else Twist, 'cmd_vel', qos)
        self.path_pub = self.create_publisher(Path, '~/predicted_path', qos)
        self.debug_pub = self.create_publisher(Float64MultiArray, '~/debug', qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', qos)
        self.create_service(Trigger, '~/cancel', self._on_cancel)
        self.thread_priority = self.p.thread_priority  # applied by the entry point
        self.rmpc: RMPC | None = None
        self.active = False
        self.goal: np.ndarray | None = None
        self.goal_time = None
        self.goal_fresh = False
        self.odom_pose: np.ndarray | None = None
        self.odom_twist: tuple[float, float] = (0.0, 0.0)   # (v, omega) of the odometry
        self.odom_time = None
        self.odom_stamp: float | None = None   # the odometry's header stamp [s]
        self.state = NodeState.IDLE
        self.commands = self._command_history()
        self.compute_times: deque[float] = deque(maxlen=COMPUTE_WINDOW)   # clock time [s]
        self.latencies: deque[float] = deque(maxlen=TICK_WINDOW)   # predicted over [s]
        self.counters = dict.fromkeys(('rejected_odom', 'rejected_goal', 'callback_errors',
                                       'fallbacks', 'not_converged', 'ticks', 'goals_reached',
                                       'stale_ticks', 'odom_received', 'stalls',
                                       'rejected_odom_old', 'rejected_odom_future',
                                       'odometry_jumps', 'clock_jumps',
                                       'untrusted_odom_stamps'), 0)
        self._last_cmd = (0.0, 0.0)   # the last command published while driving
        self._stall = self._stall_checker()
        self._goal = self._goal_checker()
        self.odom_gate = self._odometry_gate()
        self._last_now = None   # the clock's last reading (a later one before it: a reset)
        self.tick_times: deque[float] = deque(maxlen=1000)
        self.tick_periods: deque[float] = deque(maxlen=TICK_WINDOW)   # between ticks [s]
        self._last_tick_wall: float | None = None
        self.last_record: TickRecord | None = None
        self._ticks = 0
        self.timer = self.create_timer(self.cfg.period, self._on_timer)
        # odometry watchdog between ticks: a stale odometry stops the robot within
        # odom_timeout + ODOM_WATCHDOG, not + one MPC period
        self.watchdog = self.create_timer(ODOM_WATCHDOG, self._watch_odometry)
        # a /clock going backwards is taken when it happens (the timers would not fire until
        # the clock is back where it was)
        self._jump_handler = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_clock_jump)
        if self.p.autostart:
            self.trigger_configure()
            self.trigger_activate()

    # ----------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build the controller and warm its solver up."""
        self._solve_hold_policy()
        self.rmpc = RMPC(self.cfg)
        self._warm_up()
        self.state = NodeState.IDLE
        self.get_logger().info(f'rmpc_node configured: period {self.cfg.period} s, solver '
                               f'{self.cfg.solver}, robust {self.cfg.robust}, odometry frame '
                               f"'{self.odom_frame_id}'")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start control: goals are taken and the MPC ticks."""
        self.active = True
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero Twist, goal dropped; the robot holds until activated and given a goal."""
        self._drop_goal(NodeState.INACTIVE)
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Free the controller."""
        self.rmpc = None
        self.state = NodeState.INACTIVE
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Send a zero Twist, from any state."""
        if self.active or self.goal is not None:
            self._drop_goal(NodeState.INACTIVE)
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    @property
    def lifecycle_state(self) -> str:
        """The lifecycle state's label ('unconfigured', 'inactive', 'active', 'finalized')."""
        return self._state_machine.current_state[1]

    def _hold_policy(self, cfg, solve: bool):
        """Return the hold policy of ``cfg``, solved if ``solve``, else None if not cached."""
        from rmpc_controller.core.hold_policy import hold_policy_for
        return hold_policy_for(cfg, log=self.get_logger().info, solve=solve)

    def _solve_hold_policy(self) -> None:
        """Load the hold policy from the cache, or solve it (10-20 s, once per machine)."""
        if self.cfg.hold_policy:
            self._hold_policy(self.cfg, solve=True)

    def _warm_up(self) -> None:
        """Run one throw-away tick so that the first real one is not slow.

        The compiled PDNN kernel is loaded (or, if ``rmpc_compile`` was not run after the
        install, compiled: minutes on a small computer) on its first solve; doing that here
        keeps the first tick of a goal within the period.
        """
        t0 = time.perf_counter()
        try:
            RMPC(self.cfg).step(np.array([[1.0, 0.5, 0.2]]))
        except Exception as e:   # noqa: BLE001 - a failing warm-up must not stop the node
            self.get_logger().warn(f'solver warm-up failed: {e!r}')
        self.get_logger().info(f'solver warm-up took {time.perf_counter() - t0:.2f} s')

    @staticmethod
    def _schema_names():
        from rmpc_controller.core.config import controller_schema
        yield from controller_schema()
        yield from NODE_PARAMS

    # ----------------------------------------------------------------- parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        values = {n: self.get_parameter(n).value for n in self._schema_names()}
        params = [prm for prm in params if prm.name in values]
        if not params:
            return SetParametersResult(successful=True)
        for prm in params:
            if prm.name in READ_ONLY:
                return SetParametersResult(successful=False,
                                           reason=f'{prm.name} is read-only after start')
            values[prm.name] = prm.value
        try:
            cfg, node = build(values)
        except ConfigError as e:
            return SetParametersResult(successful=False, reason=str(e))
        if cfg.hold_policy and self._hold_policy(cfg, solve=False) is None:
            # a solve takes 10-20 s: not in a parameter callback, where the ticks would stop
            return SetParametersResult(
                successful=False,
                reason='the hold policy of these parameters is not solved yet (10-20 s): '
                       'set them at start (or run rmpc_compile with them), or hold_policy '
                       'false')
        self.cfg, self.p = cfg, node
        self._stall = self._stall_checker()
        self._goal = self._goal_checker()
        self.odom_gate = self._odometry_gate()
        self.commands.keep = self._command_keep()
        if self.rmpc is not None:
            self.rmpc = RMPC(cfg)
        self.goal_fresh = True   # restart the goal's excitation with the new parameters
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------- inputs
    def _on_odom(self, msg: Odometry) -> None:
        try:
            pose = conv.pose_from_msg(msg.pose.pose)
            twist = conv.twist_to_vw(msg.twist.twist)
            if not all(map(math.isfinite, twist)):
                raise ValueError(f'odometry twist (v, omega) = {twist} is not finite')
            conv.check_odometry_fields(msg, self.odom_frame_id, self.base_frame_id)
        except ValueError as e:
            self.counters['rejected_odom'] += 1
            self.get_logger().warn(f'odometry rejected: {e}', throttle_duration_sec=1.0)
            return
        now = self._now()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        verdict = self.odom_gate.check(stamp, pose, now.nanoseconds * 1e-9)
        if verdict in ('old', 'future'):
            self.counters[f'rejected_odom_{verdict}'] += 1
            self.get_logger().warn(
                f'odometry rejected: stamped {stamp:.3f} s, '
                + ('before the last one' if verdict == 'old' else
                   f'more than odom_timeout (={self.p.odom_timeout:g} s) after now'),
                throttle_duration_sec=1.0)
            return
        self.odom_pose = pose
        self.odom_twist = twist
        self.odom_time = now
        self.odom_stamp = stamp
        self.counters['odom_received'] += 1
        if verdict == 'jump':
            self._odometry_jumped()

    def _odometry_jumped(self) -> None:
        """Stop and drop the goal: the odometry jumped farther than the robot can move."""
        dist, turn, dt = self.odom_gate.last_jump
        self.counters['odometry_jumps'] += 1
        had = self.goal is not None
        self.get_logger().error(
            f'odometry_jump: the odometry moved {dist:.3f} m and turned {turn:.3f} rad in '
            f'{dt:.3f} s, more than the robot can (a restarted bridge, a reset of odom)'
            + (': robot stopped, goal dropped (it was in the old odometry frame); send it '
               'again in the new one' if had else ''))
        if had:
            self._drop_goal(NodeState.ODOMETRY_JUMP)

    def _on_goal(self, msg: PoseStamped) -> None:
        try:
            if not self.active:
                raise ValueError(f'the controller is {self.lifecycle_state}, not active')
            if msg.header.frame_id != self.odom_frame_id:
                raise ValueError(f"goal frame '{msg.header.frame_id}' is not the odometry "
                                 f"frame '{self.odom_frame_id}' (no tf2 transform is done)")
            goal = conv.pose_from_msg(msg.pose)
            self._check_goal_bounds(goal)
        except ValueError as e:
            self.counters['rejected_goal'] += 1
            self.get_logger().error(f'goal rejected: {e}')
            return
        self.goal = goal
        self.goal_time = self.get_clock().now()
        self.goal_fresh = True
        self.state = NodeState.ACTIVE
        self.get_logger().info(f'new goal x={goal[0]:.3f} y={goal[1]:.3f} '
                               f'theta={goal[2]:.3f}')

    def _check_goal_bounds(self, goal: np.ndarray) -> None:
        """ValueError when the robot, seen from ``goal``, is outside the state bounds.

        The MPC's state constraints |xi1|, |xi2| <= xi_max hold in the goal's chained
        coordinates; a goal so far away that the current pose violates them has no feasible
        QP (checked against the latest odometry; without odometry the tick checks later).
        """
        if self.odom_pose is None:
            return
        chi = to_chained(pose_error(self.odom_pose, goal))
        worst = float(max(abs(chi[1]), abs(chi[2])))
        if worst > self.cfg.xi_max:
            raise ValueError(f'goal x={goal[0]:.3f} y={goal[1]:.3f} is outside the state bounds '
                             f'from the current pose: |xi| = {worst:.3f} m > xi_max '
                             f'(={self.cfg.xi_max:.3f} m)')

    def _on_cancel(self, request, response):
        had = self.goal is not None
        self._drop_goal(NodeState.CANCELLED)
        response.success = True
        response.message = 'goal cancelled, robot stopped' if had else 'no goal to cancel'
        return response

    # ----------------------------------------------------------------- the tick
    def _on_timer(self) -> None:
        t0 = time.perf_counter()
        if self._last_tick_wall is not None:
            self.tick_periods.append(t0 - self._last_tick_wall)
        self._last_tick_wall = t0
        try:
            self._tick()
        except Exception as e:   # noqa: BLE001 - never die with the wheels turning
            self.counters['callback_errors'] += 1
            self.get_logger().error(f'tick failed, stopping the robot: {e!r}')
            self.state = NodeState.ERROR
            self._publish_cmd(0.0, 0.0)
        self.tick_times.append(time.perf_counter() - t0)
        self._ticks += 1
        if self._ticks % DIAG_EVERY == 0:
            self._publish_diagnostics()

    def _odometry_stale(self, now) -> bool:
        last = None if self.odom_pose is None else self.odom_time.nanoseconds * 1e-9
        return odometry_stale(last, now.nanoseconds * 1e-9, self.p.odom_timeout)

    def _odometry_gate(self) -> OdometryGate:
        return OdometryGate(self.cfg.v_max, self.cfg.omega_max, self.p.odom_timeout)

    def _now(self):
        """Return the clock's time; a time before the last one read is a clock reset."""
        now = self.get_clock().now()
        if self._last_now is not None and now < self._last_now:
            self._clock_reset((self._last_now - now).nanoseconds * 1e-9)
        self._last_now = now
        return now

    def _on_clock_jump(self, jump) -> None:
        """Take a backward jump of the clock (/clock with use_sim_time) as it happens."""
        if jump.delta.nanoseconds < 0:
            self._clock_reset(-jump.delta.nanoseconds * 1e-9)
            self._last_now = self.get_clock().now()

    def _clock_reset(self, back: float) -> None:
        """Stop, drop the goal and start the controller afresh: the clock went backwards."""
        self.counters['clock_jumps'] += 1
        self.get_logger().error(f'the clock went back by {back:.3f} s (a bag replayed in a '
                                'loop, a simulator reset): robot stopped, goal dropped, timers '
                                'and warm start reset; send a new goal')
        self.odom_gate.reset()
        self.odom_pose = self.odom_time = self.odom_stamp = None
        self.commands.clear()
        self.compute_times.clear()
        for timer in (self.timer, self.watchdog):   # due again from the new time on, not the old
            timer.reset()
        if self.rmpc is not None:
            self.rmpc = RMPC(self.cfg)
        self._drop_goal(NodeState.CLOCK_RESET)

    def _command_history(self) -> CommandHistory:
        return CommandHistory(self._command_keep())

    def _command_keep(self) -> float:
        # odometry older than odom_timeout stops the robot: no prediction reaches farther back
        return self.p.odom_timeout + self.p.input_delay + 2 * self.cfg.period

    def _pose_when_acting(self, now) -> np.ndarray:
        """Return the odometry pose predicted for when this tick's command reaches the wheels.

        From the odometry's stamp to ``now`` + the tick's own time (the median over the last
        ticks, odometry read to publish, on the node's clock) + ``input_delay``, under the
        commands published (:class:`~rmpc_controller.core.latency.CommandHistory`). The
        measured pose with ``latency_compensation`` false. A stamp ahead of the clock counts
        as now; one more than ``odom_timeout`` behind it (the clocks of two computers not
        synchronised: the odometry itself arrived in time) is not trusted either, counted as
        ``untrusted_odom_stamps``; the tick's own time counts at most one period.
        """
        if not self.p.latency_compensation:
            return self.odom_pose
        t_now = now.nanoseconds * 1e-9
        compute = float(np.median(self.compute_times)) if self.compute_times else 0.0
        t_from = min(self.odom_stamp, t_now)
        if t_now - t_from > self.p.odom_timeout:
            self.counters['untrusted_odom_stamps'] += 1
            self.get_logger().warn(
                f'odometry stamped {t_now - t_from:.3f} s before now, more than odom_timeout '
                f'(={self.p.odom_timeout:g} s) although it arrived in time: are the clocks '
                'synchronised? The latency compensation takes it as measured now',
                throttle_duration_sec=5.0)
            t_from = t_now
        t_to = t_now + min(compute, self.cfg.period) + self.p.input_delay
        self.latencies.append(t_to - t_from)
        return self.commands.predict(self.odom_pose, t_from, t_to, self.p.input_delay)

    def _stall_checker(self) -> StallChecker:
        p = self.p
        return StallChecker(p.stall_timeout, p.trans_stopped_velocity, p.rot_stopped_velocity)

    def _goal_checker(self) -> GoalChecker:
        p = self.p
        return GoalChecker(p.xy_goal_tolerance, p.yaw_goal_tolerance, p.trans_stopped_velocity,
                           p.rot_stopped_velocity)

    def _watch_odometry(self) -> None:
        now = self._now()
        if self.goal is None or self.state is NodeState.STALE:
            return
        if self._odometry_stale(now):
            self._stop_stale()

    def _stop_stale(self) -> None:
        self.counters['stale_ticks'] += 1
        if self.state is not NodeState.STALE:
            self.get_logger().error('odometry is stale: stopping')
        self.state = NodeState.STALE
        self._publish_cmd(0.0, 0.0)

    def _tick(self) -> None:
        now = self._now()
        if self.goal is None or not self.active:
            return
        if self._odometry_stale(now):
            self._stop_stale()
            return
        err = pose_error(self.odom_pose, self.goal)
        checker = self._goal
        stopped = checker.stopped(*self.odom_twist)
        if checker.reached(err, *self.odom_twist):
            dist, yaw = checker.distances(err)
            self.counters['goals_reached'] += 1
            self.get_logger().info(f'goal reached: {dist:.3f} m, {yaw:.3f} rad')
            self._drop_goal(NodeState.GOAL_REACHED)
            return
        # the MPC starts from the pose its command will meet; the goal check above took the
        # measured one
        err = pose_error(self._pose_when_acting(now), self.goal)
        if self.goal_fresh:
            self.rmpc.reset(err[None, :])
            self.goal_time = now
            self.goal_fresh = False
        self.state = NodeState.ACTIVE
        t = (now - self.goal_time).nanoseconds * 1e-9
        rec = self.rmpc.step(err[None, :], t)
        self.last_record = rec
        self.counters['ticks'] += 1
        s1, s2 = rec.sub1, rec.sub2
        self.counters['fallbacks'] += int(s1.fallback[0]) + int(s2.fallback[0])
        self.counters['not_converged'] += int(not s1.converged[0]) + int(not s2.converged[0])
        v, w = float(rec.v[0]), float(rec.omega[0])
        if not (math.isfinite(v) and math.isfinite(w)):
            raise FloatingPointError(f'non-finite command v={v} omega={w}')
        v, w = saturate_curvature(v, w, self.cfg.v_max, self.cfg.omega_max)
        if self._stalled(now, stopped):
            return
        self._publish_cmd(float(v), float(w))
        self._last_cmd = (float(v), float(w))
        self.compute_times.append(max(0.0, (self._now() - now).nanoseconds * 1e-9))
        # built only for a subscriber (RViz, a recorder): the path alone costs ~0.3 ms
        if not self.p.debug_topics:
            return
        debug, path = (pub.get_subscription_count() for pub in (self.debug_pub, self.path_pub))
        if debug or path:
            tick = rec.robot(0)
            if debug:
                self.debug_pub.publish(conv.debug_array(tick))
            if path:
                self.path_pub.publish(conv.predicted_path(tick, self.goal, self.odom_frame_id,
                                                          now.to_msg(), self.cfg.period))

    def _stalled(self, now, stopped: bool) -> bool:
        """Abort the goal when the wheels do not follow the commands for ``stall_timeout``.

        The progress check of :class:`~rmpc_controller.core.goal.StallChecker`; a new goal
        starts again.
        """
        stalled_for = self._stall.update(now.nanoseconds * 1e-9, self._last_cmd, stopped)
        if stalled_for is None:
            return False
        v, w = self._last_cmd
        self.counters['stalls'] += 1
        self.get_logger().error(
            f'wheels do not follow the command (v={v:.3f} m/s, omega={w:.3f} rad/s, odometry '
            f'stopped for {stalled_for:.1f} s): goal aborted, robot stopped')
        self._drop_goal(NodeState.STALLED)
        return True

    def _drop_goal(self, why: NodeState) -> None:
        self.goal = None
        self.state = why
        self._publish_cmd(0.0, 0.0)
        self._last_cmd = (0.0, 0.0)
        self._stall.reset()

    def _publish_cmd(self, v: float, w: float) -> None:
        twist = Twist()
        twist.linear.x, twist.angular.z = v, w
        now = self.get_clock().now()
        if self.p.use_stamped_cmd_vel:
            msg = TwistStamped()
            msg.header.stamp = now.to_msg()
            msg.header.frame_id = self.base_frame_id
            msg.twist = twist
            self.cmd_pub.publish(msg)
        else:
            self.cmd_pub.publish(twist)
        self.commands.sent(now.nanoseconds * 1e-9, v, w)

    # ----------------------------------------------------------------- diagnostics
    def tick_time_percentiles(self) -> tuple[float, float]:
        """p50 and p99 of the measured tick time [s] over the last 1000 ticks."""
        if not self.tick_times:
            return math.nan, math.nan
        arr = np.array(self.tick_times)
        return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))

    def tick_period_stats(self) -> tuple[float, float, float]:
        """p50, p99 and max of the wall time between ticks [s] over the last 1000 ticks."""
        if not self.tick_periods:
            return math.nan, math.nan, math.nan
        arr = np.array(self.tick_periods)
        return float(np.percentile(arr, 50)), float(np.percentile(arr, 99)), float(arr.max())

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus()
        st.name = f'{self.get_fully_qualified_name()}: RMPC controller'
        st.hardware_id = self.hardware_id
        rec = self.last_record
        if self.state in ERROR_MESSAGES:
            st.level = DiagnosticStatus.ERROR
            st.message = ERROR_MESSAGES[self.state]
        elif rec is not None and self.goal is not None and (
                rec.sub1.fallback[0] or rec.sub2.fallback[0]):
            st.level = DiagnosticStatus.WARN
            st.message = 'QP solver fallback in use'
        else:
            st.level = DiagnosticStatus.OK
            st.message = self.state.value
        p50, p99 = self.tick_time_percentiles()
        values = {'state': self.state.value, 'lifecycle': self.lifecycle_state,
                  'tick_time_ms_p50': f'{p50 * 1e3:.3f}',
                  'tick_time_ms_p99': f'{p99 * 1e3:.3f}', 'solver': self.cfg.solver,
                  **{f'tick_period_ms_{k}': f'{v * 1e3:.3f}' for k, v in
                     zip(('p50', 'p99', 'max'), self.tick_period_stats())},
                  'robust': self.cfg.robust, 'tick_count': str(self._ticks)}
        if self.latencies:
            values['latency_ms_p50'] = f'{float(np.median(self.latencies)) * 1e3:.3f}'
        if self.rmpc is not None and self.rmpc.hold is not None:
            # the hold policy: holding the goal by its plan, and the miss that engages it
            values['hold_policy_active'] = str(bool(self.rmpc.by_policy[0])).lower()
            values['hold_miss_m'] = f'{float(self.rmpc.hold_miss[0]):.4f}'
        if self.goal is not None:
            values['goal'] = ' '.join(f'{g:.3f}' for g in self.goal)
        if self.odom_pose is not None and self.goal is not None:
            err = pose_error(self.odom_pose, self.goal)
            values['distance_m'] = f'{math.hypot(err[0], err[1]):.4f}'
            values['heading_error_rad'] = f'{float(wrap_angle(err[2])):.4f}'
        if rec is not None:
            for i, sub in ((1, rec.sub1), (2, rec.sub2)):
                values[f'last_iterations{i}'] = f'{float(sub.iterations[0]):.3g}'
            for i, sub in ((1, rec.sub1), (2, rec.sub2)):
                values[f'last_residual{i}'] = f'{float(sub.residual[0]):.3g}'
            solve = rec.sub1.solve_time + rec.sub2.solve_time
            values['last_solve_time_ms'] = f'{solve * 1e3:.3f}'
        values.update({k: str(v) for k, v in self.counters.items()})
        st.values = conv.key_values(values)
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [st]
        self.diag_pub.publish(msg)


    def stop_robot(self, ack_timeout: float = 0.25) -> None:
        """Publish a zero command and wait (at most ``ack_timeout`` s) until it is delivered."""
        self._publish_cmd(0.0, 0.0)
        self.cmd_pub.wait_for_all_acked(Duration(seconds=ack_timeout))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run rmpc_controller rmpc_node``.

    SIGINT / SIGTERM publish a zero command before the node goes, then exit 0
    (:func:`rmpc_controller.ros.entry.run_node`); an invalid parameter exits 2.
    """
    return run_node('rmpc_node', RmpcNode, args, on_exit=RmpcNode.stop_robot,
                    config_errors=(ConfigError,))



if __name__ == '__main__':
    sys.exit(main())
