"""``rmpc_can_bridge``: Twist -> two Elmo drives over CANopen -> odometry.

Subscribes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``use_stamped_cmd_vel``);
publishes ``odom`` (nav_msgs/Odometry, odom -> base_link), ``joint_states`` and
``/diagnostics``; services ``~/enable``, ``~/disable``, ``~/reset_faults`` (std_srvs/Trigger).
Parameters: :data:`rmpc_controller.drive.config.BRIDGE_SCHEMA` (declared with ranges; values
outside them are rejected with the name and the range). The CAN work is in
:class:`rmpc_controller.drive.base.DiffDriveBase`; this node only converts and publishes.

Fault recovery (the documented reset path): ``~/reset_faults`` clears latched faults and
fault-resets drives in FAULT (bounded attempts), leaving the drives disabled; then
``~/enable`` runs the CiA 402 enable sequence again.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable

import can
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from rmpc_controller.core.schema import ConfigError
from rmpc_controller.drive.base import DiffDriveBase
from rmpc_controller.drive.can_process import CanProcess
from rmpc_controller.drive.config import BRIDGE_SCHEMA, BridgeConfig
from rmpc_controller.ros import conversions
from rmpc_controller.ros.entry import early_thread_priority, run_node
from rmpc_controller.ros.params import declare_parameters

#: Parameters that may change while the node runs; all others are read-only after start.
DYNAMIC_PARAMETERS = frozenset({
    'cmd_vel_timeout', 'v_max', 'omega_max', 'pose_covariance_diagonal',
    'twist_covariance_diagonal',
})


class CanBridgeNode(Node):
    """The CAN bridge node.

    Parameters
    ----------
    bus : can.BusABC, optional
        Injected python-can bus (tests); it is not shut down by the node.
    bus_factory : callable, optional
        ``BridgeConfig -> can.BusABC`` used when no bus is injected; a bus it opens is shut
        down by :meth:`destroy_node`. The CAN cycle then runs on this node's executor.
    own_process : bool
        Run the CAN loop in a child process of its own that opens the bus from the
        parameters (:class:`~rmpc_controller.drive.can_process.CanProcess`; the entry point
        does this): a DDS write that blocks this process (rclpy holds the GIL while a
        reliable writer waits for a slow subscriber) cannot delay SYNC or the heartbeat.
    node_name : str
        Node name (default ``rmpc_can_bridge``).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ...).
    """

    def __init__(self, bus: can.BusABC | None = None, *,
                 bus_factory: Callable[[BridgeConfig], can.BusABC] | None = None,
                 own_process: bool = False,
                 node_name: str = 'rmpc_can_bridge', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = declare_parameters(self, BRIDGE_SCHEMA,
                                    read_only=set(BRIDGE_SCHEMA) - DYNAMIC_PARAMETERS)
        self.config = BridgeConfig.from_dict(values)  # ConfigError names the parameter
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.thread_priority = self.config.thread_priority
        self._own_bus = None
        self.bus = bus
        self._destroyed = False
        if own_process:   # the CAN loop in a process of its own (drive/can_process.py)
            self.base = CanProcess(self.config)
            self.thread_priority_applied = True   # to the loop; this process needs none
        else:
            early_thread_priority(self, self.thread_priority)  # before the CAN threads start
            if bus is None:
                if bus_factory is None:
                    raise ValueError('either bus, bus_factory or own_process must be given')
                self.bus = self._own_bus = bus_factory(self.config)
            self.base = DiffDriveBase(self.bus, self.config)
        try:
            self.base.start()
        except Exception:
            self.base.close()
            self._close_bus()
            raise
        note = getattr(self.base, 'priority_note', '')
        if note:
            (self.get_logger().warning if note.startswith('could not') else
             self.get_logger().info)(note)
        if self.config.auto_enable:
            self.base.enable()
        msg_type = TwistStamped if self.config.use_stamped_cmd_vel else Twist
        self.rejected_commands = 0
        self.create_subscription(msg_type, 'cmd_vel', self._on_cmd_vel, 10)
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self.joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_service(Trigger, '~/enable', self._srv(self.base.enable))
        self.create_service(Trigger, '~/disable', self._srv(self.base.disable))
        self.create_service(Trigger, '~/reset_faults', self._srv(self.base.reset_faults))
        self.create_timer(self.config.sync_period, self._on_cycle)
        self.create_timer(self.config.diagnostics_period, self._publish_diagnostics)
        self.get_logger().info(
            f'CAN bridge on {self.config.can_interface}:{self.config.can_channel}, drives '
            f'{self.config.left_node_id}/{self.config.right_node_id}, SYNC '
            f'{self.config.sync_period * 1000:g} ms')

    # -- state -------------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True when both drives are in OPERATION ENABLED and no fault is latched."""
        return self.base.enabled

    @property
    def faults(self) -> list[str]:
        """The latched faults (a copy; empty when none)."""
        return list(self.base.faults)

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
        self.base.config = new
        return SetParametersResult(successful=True)

    # -- callbacks ---------------------------------------------------------------------------

    def _on_cmd_vel(self, msg) -> None:
        v, omega = conversions.twist_to_vw(msg)
        if not self.base.set_command(v, omega):
            self.rejected_commands += 1
            self.get_logger().warning(
                f'cmd_vel rejected (non-finite v={v}, omega={omega}); '
                f'{self.rejected_commands} rejected so far', throttle_duration_sec=1.0)

    def _srv(self, action: Callable[[], tuple[bool, str]]):
        def callback(request, response):
            response.success, response.message = action()
            return response
        return callback

    def _on_cycle(self) -> None:
        if self._destroyed:
            return
        if self.base.cycle() is False:   # the CAN process sent nothing new: nothing to publish
            return
        stamp = self.get_clock().now().to_msg()
        cfg = self.config
        odo = self.base.odometry
        self.odom_pub.publish(conversions.odometry_msg(
            stamp, cfg.odom_frame_id, cfg.base_frame_id, odo.pose, odo.v, odo.omega,
            cfg.pose_covariance_diagonal, cfg.twist_covariance_diagonal))
        self.joint_pub.publish(conversions.joint_state_msg(
            stamp, (cfg.left_wheel_joint, cfg.right_wheel_joint), self.base.wheel_angles(),
            self.base.wheel_rates()))

    def diagnostics(self) -> DiagnosticArray:
        """Build the current /diagnostics message."""
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        hw = f'can:{self.config.can_interface}:{self.config.can_channel}'
        msg.status = conversions.bridge_diagnostics(self.get_fully_qualified_name(), hw,
                                                    self.base.status())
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
            try:
                report = self.base.shutdown()
                self.get_logger().info('CAN shutdown: ' + '; '.join(report))
            finally:
                self.base.close()
                self._close_bus()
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
