"""rmpc_unicycle_sim: a simple simulated robot (exact unicycle) for trying rmpc_node.

Subscribes ``cmd_vel`` (Twist, or TwistStamped with ``use_stamped_cmd_vel``), integrates the
exact unicycle with the latest command (saturated curvature-preserving at v_max, omega_max)
on a timer and publishes ``odom`` (nav_msgs/Odometry, ``odom`` -> ``base_link``).  A command
older than ``cmd_vel_timeout`` counts as zero.  No CAN, no drives: for the full stack use
the CAN bridge with the simulated Elmo drives.
"""

from __future__ import annotations

import math
from typing import Any

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
from rmpc_controller.ros import conversions as conv


class UnicycleSim(Node):
    """Exact-unicycle plant publishing odometry."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmpc_unicycle_sim', **kwargs)
        self.declare_parameter('rate', 50.0)
        self.declare_parameter('start', [0.0, 0.0, 0.0])
        self.declare_parameter('v_max', 0.5)
        self.declare_parameter('omega_max', 0.5)
        self.declare_parameter('cmd_vel_timeout', 0.5)
        self.declare_parameter('use_stamped_cmd_vel', False)
        rate = float(self.get_parameter('rate').value)
        start = [float(v) for v in self.get_parameter('start').value]
        if not (0.0 <= rate <= 1000.0) or len(start) != 3 or not np.all(np.isfinite(start)):
            raise ValueError(f'rate (={rate}) must be in [0, 1000] Hz (0: stepped by its owner) '
                             f'and start (={start}) three finite numbers')
        self.pose = np.array(start, float)
        self.steps = 0
        self.commands = 0     # commands received
        self.cmd = (0.0, 0.0)
        self.cmd_time = None
        stamped = bool(self.get_parameter('use_stamped_cmd_vel').value)
        self.create_subscription(TwistStamped if stamped else Twist, 'cmd_vel', self._on_cmd,
                                 10)
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        if rate > 0.0:
            self.create_timer(1.0 / rate, lambda: self.step(1.0 / rate))

    def _on_cmd(self, msg) -> None:
        v, w = conv.twist_to_vw(msg)
        self.commands += 1
        if math.isfinite(v) and math.isfinite(w):
            self.cmd = (v, w)
            self.cmd_time = self.get_clock().now()

    def step(self, dt: float, publish: bool = True) -> None:
        """Integrate over ``dt`` [s] with the latest command, then publish odometry."""
        now = self.get_clock().now()
        v, w = self.cmd
        timeout = float(self.get_parameter('cmd_vel_timeout').value)
        if self.cmd_time is None or (now - self.cmd_time).nanoseconds * 1e-9 > timeout:
            v, w = 0.0, 0.0
        v, w = saturate_curvature(v, w, float(self.get_parameter('v_max').value),
                                  float(self.get_parameter('omega_max').value))
        self.pose = np.asarray(integrate_unicycle(self.pose, v, w, dt), float)
        self.steps += 1
        if publish:
            self.odom_pub.publish(self.odometry(v, w))

    def odometry(self, v: float = 0.0, w: float = 0.0) -> Odometry:
        """Odometry message of the current pose, stamped now."""
        return conv.odometry_msg(self.get_clock().now().to_msg(), 'odom', 'base_link',
                                 self.pose, v, w, [1e-4] * 6, [1e-4] * 6)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run rmpc_controller rmpc_unicycle_sim``."""
    rclpy.init(args=args)
    node = None
    try:
        node = UnicycleSim()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
