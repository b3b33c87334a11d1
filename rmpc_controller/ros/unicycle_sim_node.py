"""rmpc_unicycle_sim: a simple simulated robot (exact unicycle) for trying rmpc_node.

Subscribes ``cmd_vel`` (Twist, or TwistStamped with ``use_stamped_cmd_vel``), integrates the
exact unicycle with the latest command (saturated curvature-preserving at v_max, omega_max,
followed ``input_delay`` after it arrives) on a timer and publishes ``odom``
(nav_msgs/Odometry, ``odom`` -> ``base_link`` with the frame prefix) and the same transform on
``/tf`` (``enable_odom_tf``).  A command older than ``cmd_vel_timeout`` counts as zero.  No
CAN, no drives: for the full stack use the CAN bridge with the simulated Elmo drives.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions

from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
from rmpc_controller.core.latency import CommandHistory
from rmpc_controller.core.schema import (
    ConfigError,
)
from rmpc_controller.ros import conversions as conv
from rmpc_controller.ros.entry import run_node
from rmpc_controller.ros.names import frame_prefix
from rmpc_controller.ros.odom_tf import create_tf_publisher, odom_tf_message
from rmpc_controller.ros.params import declare_parameters
from rmpc_controller.sim.config import UnicycleSimConfig

#: read only at start-up
READ_ONLY = frozenset({'rate', 'start', 'input_delay', 'use_stamped_cmd_vel', 'odom_frame_id',
                       'base_frame_id', 'enable_odom_tf', 'tf_frame_prefix_enable',
                       'tf_frame_prefix'})


class UnicycleSim(Node):
    """Exact-unicycle plant publishing odometry."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmpc_unicycle_sim', **kwargs)
        cfg = UnicycleSimConfig.from_dict(
            declare_parameters(self, UnicycleSimConfig.schema(), read_only=READ_ONLY,
                               cli_args=kwargs.get('cli_args')))
        rate = cfg.rate
        prefix = frame_prefix(cfg.tf_frame_prefix_enable, cfg.tf_frame_prefix,
                              self.get_namespace())
        self.odom_frame_id = prefix + cfg.odom_frame_id
        self.base_frame_id = prefix + cfg.base_frame_id
        self.tf_pub = create_tf_publisher(self) if cfg.enable_odom_tf else None
        self.pose = np.array(cfg.start, float)
        self.steps = 0
        self.commands = 0     # commands received
        self.cmd = (0.0, 0.0)
        self.cmd_time = None
        self.twist = (0.0, 0.0)   # (v, omega) of the last step
        self.input_delay = cfg.input_delay
        # the commands as they arrived (saturated), followed input_delay later
        self.history = CommandHistory(cfg.cmd_vel_timeout + cfg.input_delay + 1.0)
        self.create_subscription(TwistStamped if cfg.use_stamped_cmd_vel else Twist, 'cmd_vel',
                                 self._on_cmd, 10,
                                 qos_overriding_options=QoSOverridingOptions.with_default_policies())
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        if rate > 0.0:
            self.create_timer(1.0 / rate, lambda: self.step(1.0 / rate))

    def _on_cmd(self, msg) -> None:
        v, w = conv.twist_to_vw(msg)
        self.commands += 1
        if math.isfinite(v) and math.isfinite(w):
            self.cmd = (v, w)
            self.cmd_time = self.get_clock().now()
            self.history.sent(self.cmd_time.nanoseconds * 1e-9, *self._saturate(v, w))

    def _saturate(self, v: float, w: float) -> tuple[float, float]:
        v, w = saturate_curvature(v, w, float(self.get_parameter('v_max').value),
                                  float(self.get_parameter('omega_max').value))
        return float(v), float(w)

    def step(self, dt: float, publish: bool = True, start: float | None = None) -> None:
        """Integrate over ``dt`` [s] with the latest command, then publish odometry.

        With ``input_delay`` the wheels follow each command that long after it arrived, over
        the interval from ``start`` (default: ``dt`` before now) [s].
        """
        now = self.get_clock().now()
        v, w = self.cmd
        timeout = float(self.get_parameter('cmd_vel_timeout').value)
        if self.cmd_time is None or (now - self.cmd_time).nanoseconds * 1e-9 > timeout:
            v, w = 0.0, 0.0
            self.history.clear()
        if self.input_delay > 0.0 and len(self.history):
            t0 = now.nanoseconds * 1e-9 - dt if start is None else start
            self.pose = self.history.predict(self.pose, t0, t0 + dt, self.input_delay)
            self.twist = self.history.twist_at(t0 + dt - self.input_delay)
        else:
            v, w = self._saturate(v, w)
            self.pose = np.asarray(integrate_unicycle(self.pose, v, w, dt), float)
            self.twist = (v, w)
        self.steps += 1
        if publish:
            msg = self.odometry()
            self.odom_pub.publish(msg)
            if self.tf_pub is not None:
                self.tf_pub.publish(odom_tf_message(msg.header.stamp, self.odom_frame_id,
                                                    self.base_frame_id, self.pose))

    def odometry(self, v: float | None = None, w: float | None = None) -> Odometry:
        """Odometry message of the current pose and (default) the last step's twist."""
        v = self.twist[0] if v is None else v
        w = self.twist[1] if w is None else w
        return conv.odometry_msg(self.get_clock().now().to_msg(), self.odom_frame_id,
                                 self.base_frame_id, self.pose, v, w, [1e-4] * 6, [1e-4] * 6)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run rmpc_controller rmpc_unicycle_sim``."""
    return run_node('rmpc_unicycle_sim', UnicycleSim, args, config_errors=(ConfigError,))



if __name__ == '__main__':
    sys.exit(main())
