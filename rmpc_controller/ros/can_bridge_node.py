"""``rmpc_can_bridge``: Twist -> two Elmo drives over CANopen -> odometry.

A managed node (configure / activate / deactivate / cleanup / shutdown through
``~/change_state``; ``autostart`` does the first two). Subscribes ``cmd_vel``
(geometry_msgs/Twist, or TwistStamped with ``use_stamped_cmd_vel``) and ``e_stop``
(std_msgs/Bool); publishes ``odom`` (nav_msgs/Odometry, odom -> base_link, with the frame
prefix), odom -> base_link on ``/tf`` (``enable_odom_tf``), ``joint_states`` and
``/diagnostics``; services ``~/enable``, ``~/disable``, ``~/reset_faults`` (std_srvs/Trigger).
Every topic and service but ``/tf`` and ``/diagnostics`` is relative (the namespace tells
robots apart).

Emergency stop: ``e_stop`` true quick-stops both drives; they stay stopped until ``e_stop``
is false again and ``~/enable`` is called (commands in between are rejected and counted).
With ``e_stop_timeout`` > 0 a silent ``e_stop`` counts as engaged (a twist_mux lock); until
its first message, commands are refused (not latched: the first message releases them).
Parameters: :data:`rmpc_controller.drive.config.BRIDGE_SCHEMA` (declared with ranges; values
outside them are rejected with the name and the range). The CAN work is in
:class:`rmpc_controller.drive.base.DiffDriveBase`; this node only converts and publishes.

Fault recovery (the documented reset path): ``~/reset_faults`` clears latched faults and
fault-resets drives in FAULT (bounded attempts), leaving the drives disabled; then
``~/enable`` runs the CiA 402 enable sequence again.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Any, Callable

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from rmpc_controller.core.schema import ConfigError
from rmpc_controller.drive.base import DiffDriveBase, WheelBase
from rmpc_controller.drive.can_process import CanProcess
from rmpc_controller.drive.config import BRIDGE_SCHEMA, BridgeConfig
from rmpc_controller.ros import conversions
from rmpc_controller.ros.entry import early_thread_priority, run_node
from rmpc_controller.ros.names import frame_prefix, hardware_id
from rmpc_controller.ros.odom_tf import create_tf_publisher, odom_tf_message
from rmpc_controller.ros.params import declare_parameters

#: Parameters that may change while the node runs; all others are read-only after start.
DYNAMIC_PARAMETERS = frozenset({
    'cmd_vel_timeout', 'v_max', 'omega_max', 'pose_covariance_diagonal',
    'twist_covariance_diagonal',
})
#: [s] how long activate waits for both drives to reach OPERATION ENABLED
ENABLE_TIMEOUT = 2.0


class CanBridgeNode(LifecycleNode):
    """The CAN bridge node, a managed (lifecycle) node as ros2_canopen's CiA 402 driver.

    ``configure`` opens the bus and boots and configures the drives (NMT, SDOs) without
    enabling them; ``activate`` enables them (CiA 402 OPERATION ENABLED, with
    ``auto_enable``) and starts taking ``cmd_vel``; ``deactivate`` ramps the wheels to zero
    and disables the drives; ``cleanup`` stops them (NMT stop) and closes the bus;
    ``shutdown`` from any state is a commanded stop. With ``autostart`` the constructor
    configures and activates (a start-up error is raised, as before the lifecycle).

    Parameters
    ----------
    bus : can.BusABC, optional
        Injected python-can bus (tests); it is not shut down by the node.
    bus_factory : callable, optional
        ``BridgeConfig -> can.BusABC`` used when no bus is injected; a bus it opens is shut
        down at cleanup. The CAN cycle then runs on this node's executor.
    own_process : bool
        Run the CAN loop in a child process of its own that opens the bus from the
        parameters (:class:`~rmpc_controller.drive.can_process.CanProcess`; the entry point
        does this): a DDS write that blocks this process (rclpy holds the GIL while a
        reliable writer waits for a slow subscriber) cannot delay SYNC or the heartbeat.
    node_name : str
        Node name (default ``rmpc_can_bridge``).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ``cli_args``, ...).
    """

    def __init__(self, bus: can.BusABC | None = None, *,
                 bus_factory: Callable[[BridgeConfig], can.BusABC] | None = None,
                 own_process: bool = False,
                 node_name: str = 'rmpc_can_bridge', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        if bus is None and bus_factory is None and not own_process:
            raise ValueError('either bus, bus_factory or own_process must be given')
        values = declare_parameters(self, BRIDGE_SCHEMA,
                                    read_only=set(BRIDGE_SCHEMA) - DYNAMIC_PARAMETERS,
                                    cli_args=kwargs.get('cli_args'))
        self.config = cfg = BridgeConfig.from_dict(values)  # ConfigError names the parameter
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.thread_priority = cfg.thread_priority
        prefix = frame_prefix(cfg.tf_frame_prefix_enable, cfg.tf_frame_prefix,
                              self.get_namespace())
        self.odom_frame_id = prefix + cfg.odom_frame_id
        self.base_frame_id = prefix + cfg.base_frame_id
        self.hardware_id = hardware_id(self.get_fully_qualified_name(),
                                       f'can:{cfg.can_interface}:{cfg.can_channel}')
        self._injected_bus = bus
        self._bus_factory = bus_factory
        self._own_process = own_process
        self._own_bus = None
        self.bus = bus
        self.base: WheelBase | None = None
        self.active = False
        self._destroyed = False
        self._startup_error: BaseException | None = None
        self.rejected_commands = 0
        self.e_stop_messages = 0
        self.e_stop_engaged = False   # as the e_stop input says (the drives' latch: base)
        self._e_stop_reason = ''
        self._e_stop_since = None   # ROS time of the last e_stop message, or of activation
        self._e_stop_heard = False   # an e_stop message came (arms the e_stop_timeout watch)
        self.e_stop_unheard_rejected = 0   # commands refused before the e_stop was heard
        self.tf_pub = create_tf_publisher(self) if cfg.enable_odom_tf else None
        msg_type = TwistStamped if cfg.use_stamped_cmd_vel else Twist
        qos = QoSOverridingOptions.with_default_policies()
        self.create_subscription(msg_type, 'cmd_vel', self._on_cmd_vel, 10,
                                 qos_overriding_options=qos)
        self.create_subscription(Bool, 'e_stop', self._on_e_stop, 10,
                                 qos_overriding_options=qos)
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self.joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_service(Trigger, '~/enable', self._srv(lambda b: b.enable()))
        self.create_service(Trigger, '~/disable', self._srv(lambda b: b.disable()))
        self.create_service(Trigger, '~/reset_faults', self._srv(lambda b: b.reset_faults()))
        self.create_timer(cfg.sync_period, self._on_cycle)
        self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)
        if cfg.e_stop_timeout > 0.0:
            self.create_timer(min(0.02, cfg.e_stop_timeout / 4), self._watch_e_stop)
        if cfg.autostart:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise self._startup_error or RuntimeError('configure failed')
            if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                self.get_logger().error('activate failed: the bridge stays inactive')

    # -- lifecycle ---------------------------------------------------------------------------

    def _make_base(self) -> WheelBase:
        cfg = self.config
        if self._own_process:   # the CAN loop in a process of its own (drive/can_process.py)
            self.thread_priority_applied = True   # to the loop; this process needs none
            return CanProcess(cfg)
        early_thread_priority(self, self.thread_priority)  # before the CAN threads start
        if self._injected_bus is None:
            self.bus = self._own_bus = self._bus_factory(cfg)
        return DiffDriveBase(self.bus, cfg)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus; boot, identify and configure both drives; NMT start (not enabled)."""
        self._startup_error = None
        try:
            base = self._make_base()
        except Exception as e:  # noqa: BLE001 - reported, the node stays unconfigured
            return self._configure_failed(e)
        try:
            base.start()
        except Exception as e:  # noqa: BLE001 - reported, the node stays unconfigured
            base.close()
            self._close_bus()
            return self._configure_failed(e)
        self.base = base
        if self.e_stop_engaged:   # an e-stop that came while unconfigured holds the drives
            base.set_e_stop(True, self._e_stop_reason)
        note = getattr(base, 'priority_note', '')
        if note:
            (self.get_logger().warning if note.startswith('could not') else
             self.get_logger().info)(note)
        cfg = self.config
        self.get_logger().info(
            f'CAN bridge configured on {cfg.can_interface}:{cfg.can_channel}, drives '
            f'{cfg.left_node_id}/{cfg.right_node_id}, SYNC {cfg.sync_period * 1000:g} ms')
        return TransitionCallbackReturn.SUCCESS

    def _configure_failed(self, e: BaseException) -> TransitionCallbackReturn:
        self._startup_error = e
        self.get_logger().error(f'configure failed: {e}')
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start taking ``cmd_vel``; enable the drives (``auto_enable``).

        Waits up to :data:`ENABLE_TIMEOUT` for OPERATION ENABLED. Drives that do not get
        there (a latched fault, an engaged e-stop) are reported and the node is active all
        the same, so that the documented recovery (``~/reset_faults``, ``~/enable``) works
        without another transition; the drives take no command until they are enabled.
        """
        if self.config.auto_enable:
            ok, why = self.base.enable()
            if not ok or not self.base.wait_until(lambda: self.base.enabled, ENABLE_TIMEOUT):
                self.get_logger().error(
                    f'activate: drives not enabled ({why if not ok else "timeout"}): '
                    f'{self.base.drive_states()}; see ~/reset_faults, ~/enable')
        self.active = True
        # a silent e_stop counts from here (the e-stop source has e_stop_timeout to be heard)
        self._e_stop_since = self.get_clock().now()
        self.get_logger().info(f'active: drives {self.base.drive_states()}')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop taking commands; ramp the wheels to zero, then disable the drives."""
        self.active = False
        self.base.disable()
        off = self.base.wait_until(lambda: not any(
            s == 'OPERATION ENABLED' for s in self.base.drive_states().values()),
            self.config.stop_timeout + ENABLE_TIMEOUT)
        self.get_logger().info(f'inactive: drives {self.base.drive_states()}'
                               + ('' if off else ' (not disabled in time)'))
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Commanded stop, NMT stop; close the bus."""
        self._stop_base()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: a commanded stop (zero, quick stop, disable, NMT stop)."""
        self.active = False
        self._stop_base()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the drives after a transition raised; back to unconfigured."""
        self.active = False
        self._stop_base()
        return TransitionCallbackReturn.SUCCESS

    def _stop_base(self) -> None:
        base, self.base = self.base, None
        if base is None:
            return
        try:
            report = base.shutdown()
            self.get_logger().info('CAN shutdown: ' + '; '.join(report))
        finally:
            base.close()
            self._close_bus()

    @property
    def lifecycle_state(self) -> str:
        """The lifecycle state's label ('unconfigured', 'inactive', 'active', 'finalized')."""
        return self._state_machine.current_state[1]

    # -- state -------------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True when both drives are in OPERATION ENABLED and no fault is latched."""
        return self.base is not None and self.base.enabled

    @property
    def faults(self) -> list[str]:
        """The latched faults (a copy; empty when none)."""
        return [] if self.base is None else list(self.base.faults)

    def odometry_pose(self) -> np.ndarray:
        """Return the odometry's pose (x, y, theta) in ``odom`` [m, m, rad] (a copy)."""
        return np.array(self.base.odometry.pose)

    def status(self) -> dict[str, Any]:
        """Counters, faults and per-drive state (:meth:`DiffDriveBase.status`)."""
        return self.base.status()

    # -- parameters --------------------------------------------------------------------------

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {}
        for param in params:
            if param.name not in BRIDGE_SCHEMA:
                continue
            if param.name not in DYNAMIC_PARAMETERS:
                return SetParametersResult(
                    successful=False, reason=f'{param.name} is read-only; restart the node')
            changes[param.name] = param.value
        try:
            new = dataclasses.replace(self.config, **changes)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.config = new
        if self.base is not None:
            self.base.config = new
        return SetParametersResult(successful=True)

    # -- callbacks ---------------------------------------------------------------------------

    def _on_cmd_vel(self, msg) -> None:
        v, omega = conversions.twist_to_vw(msg)
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.rejected_commands += 1
            if self.base is not None:
                self.base.set_command(v, omega)   # counted there too (diagnostics)
            self.get_logger().warning(
                f'cmd_vel rejected (non-finite v={v}, omega={omega}); '
                f'{self.rejected_commands} rejected so far', throttle_duration_sec=1.0)
        elif self.active and self._waiting_for_e_stop():
            self.e_stop_unheard_rejected += 1   # as twist_mux: locked until the lock is heard
        elif self.active:
            self.base.set_command(v, omega)   # rejected and counted while the e-stop is latched

    def _waiting_for_e_stop(self) -> bool:
        """With ``e_stop_timeout`` set, True until the first e_stop message came."""
        return self.config.e_stop_timeout > 0.0 and not self._e_stop_heard

    def _on_e_stop(self, msg: Bool) -> None:
        self.e_stop_messages += 1
        self._e_stop_heard = True
        self._e_stop_since = self.get_clock().now()
        self._set_e_stop(bool(msg.data), 'e_stop topic')

    def _watch_e_stop(self) -> None:
        if not self.active or not self._e_stop_heard:
            return
        silent = (self.get_clock().now() - self._e_stop_since).nanoseconds * 1e-9
        if silent > self.config.e_stop_timeout and not self.e_stop_engaged:
            self._set_e_stop(True, f'e_stop silent for more than {self.config.e_stop_timeout:g} s')

    def _set_e_stop(self, engaged: bool, reason: str) -> None:
        was = self.e_stop_engaged
        self.e_stop_engaged, self._e_stop_reason = engaged, reason
        if self.base is not None:
            self.base.set_e_stop(engaged, reason)
        if engaged and not was:
            self.get_logger().error(f'EMERGENCY STOP ({reason}): drives quick-stopped; release '
                                    'e_stop, then call ~/enable')
        elif was and not engaged:
            self.get_logger().warning('emergency stop released: call ~/enable to drive again')

    def _srv(self, action: Callable[[Any], tuple[bool, str]]):
        def callback(request, response):
            if self.base is None:
                response.success, response.message = False, \
                    f'the bridge is {self.lifecycle_state}: configure it first'
            else:
                response.success, response.message = action(self.base)
            return response
        return callback

    def _on_cycle(self) -> None:
        if self._destroyed or self.base is None:
            return
        if not self.base.cycle() or not self.active:
            return   # nothing new from the CAN loop, or not active: nothing to publish
        cfg = self.config
        odo = self.base.odometry
        # stamped when the encoders were read (the CAN loop's cycle), not when published: a
        # publish held up by the executor must not carry older motion under a newer stamp
        age = min(max(time.monotonic() - odo.time, 0.0), 1.0) if odo.time else 0.0
        stamp = (self.get_clock().now() - Duration(nanoseconds=int(age * 1e9))).to_msg()
        self.odom_pub.publish(conversions.odometry_msg(
            stamp, self.odom_frame_id, self.base_frame_id, odo.pose, odo.v, odo.omega,
            cfg.pose_covariance_diagonal, cfg.twist_covariance_diagonal))
        if self.tf_pub is not None:
            self.tf_pub.publish(odom_tf_message(stamp, self.odom_frame_id, self.base_frame_id,
                                                odo.pose))
        self.joint_pub.publish(conversions.joint_state_msg(
            stamp, (cfg.left_wheel_joint, cfg.right_wheel_joint), self.base.wheel_angles(),
            self.base.wheel_rates()))

    def diagnostics(self) -> DiagnosticArray:
        """Build the current /diagnostics message."""
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        name = self.get_fully_qualified_name()
        if self.base is None:
            msg.status = [DiagnosticStatus(
                level=DiagnosticStatus.WARN, name=f'{name}: bridge', hardware_id=self.hardware_id,
                message=f'{self.lifecycle_state}: drives not configured')]
            return msg
        status = self.base.status()
        status['lifecycle'] = self.lifecycle_state
        status['counters'] = {**status.get('counters', {}),
                              'e_stop_messages': self.e_stop_messages,
                              'e_stop_unheard_rejected': self.e_stop_unheard_rejected}
        if self._waiting_for_e_stop() and status.get('e_stop', 'off') == 'off':
            status['e_stop'] = 'not heard yet'
            status['e_stop_reason'] = 'commands refused until the first e_stop message'
        msg.status = conversions.bridge_diagnostics(name, self.hardware_id, status)
        return msg

    def _publish_diagnostics(self) -> None:
        if not self._destroyed:
            self.diag_pub.publish(self.diagnostics())

    # -- shutdown ----------------------------------------------------------------------------

    def _close_bus(self) -> None:
        if self._own_bus is not None:
            self._own_bus.shutdown()
            self._own_bus = None

    def destroy_node(self) -> None:
        """Safe CAN shutdown (zero, quick stop, disable, NMT stop), then the ROS node."""
        if not getattr(self, '_destroyed', True):
            self._destroyed = True
            self.active = False
            self._stop_base()
        super().destroy_node()


def main(args=None) -> int:
    """Entry point of ``rmpc_can_bridge``.

    SIGINT / SIGTERM: the wheels are commanded to zero, the drives quick-stopped and
    disabled, NMT stopped (:meth:`CanBridgeNode.destroy_node`), exit 0; an invalid parameter
    exits 2, a start-up error (a drive that does not answer, wrong vendor) 1.
    """
    return run_node('rmpc_can_bridge', lambda: CanBridgeNode(own_process=True), args,
                    config_errors=(ConfigError,), startup_errors=(Exception,))

if __name__ == '__main__':
    sys.exit(main())
