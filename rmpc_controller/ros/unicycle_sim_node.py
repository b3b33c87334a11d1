"""rmpc_unicycle_sim: a simple simulated robot (exact unicycle) for trying rmpc_node.

Subscribes ``cmd_vel`` (Twist, or TwistStamped with ``use_stamped_cmd_vel``), integrates the
exact unicycle with the latest command (saturated curvature-preserving at v_max, omega_max)
on a timer and publishes ``odom`` (nav_msgs/Odometry, ``odom`` -> ``base_link``).  A command
older than ``cmd_vel_timeout`` counts as zero.  No CAN, no drives: for the full stack use
the CAN bridge with the simulated Elmo drives.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import sys
from typing import Any, ClassVar

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node

from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
from rmpc_controller.core.schema import Config, ConfigError, param
from rmpc_controller.ros import conversions as conv
from rmpc_controller.ros.entry import run_node
from rmpc_controller.ros.params import declare_parameters


@dataclass(frozen=True)
class UnicycleSimConfig(Config):
    """Parameters of ``rmpc_unicycle_sim`` (v_max, omega_max, cmd_vel_timeout may change)."""

    rate: float = param(50.0, 'integration and odometry rate [Hz]; 0 = stepped by its owner',
                        lo=0.0, hi=1000.0)
    start: tuple[float, ...] = param((0.0, 0.0, 0.0), 'start pose x [m], y [m], theta [rad]',
                                     length=3)
    v_max: float = param(0.5, 'linear velocity bound of the saturation [m/s]', lo=0.01, hi=10.0)
    omega_max: float = param(0.5, 'angular velocity bound of the saturation [rad/s]',
                             lo=0.01, hi=20.0)
    cmd_vel_timeout: float = param(0.5, 'a command older than this counts as zero [s]',
                                   lo=0.01, hi=60.0)
    use_stamped_cmd_vel: bool = param(False, 'subscribe geometry_msgs/TwistStamped on cmd_vel')

    KIND: ClassVar[str] = 'unicycle simulator'


#: read only at start-up
READ_ONLY = frozenset({'rate', 'start', 'use_stamped_cmd_vel'})


class UnicycleSim(Node):
    """Exact-unicycle plant publishing odometry."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmpc_unicycle_sim', **kwargs)
        cfg = UnicycleSimConfig.from_dict(
            declare_parameters(self, UnicycleSimConfig.schema(), read_only=READ_ONLY))
        rate = cfg.rate
        self.pose = np.array(cfg.start, float)
        self.steps = 0
        self.commands = 0     # commands received
        self.cmd = (0.0, 0.0)
        self.cmd_time = None
        self.twist = (0.0, 0.0)   # (v, omega) of the last step
        self.create_subscription(TwistStamped if cfg.use_stamped_cmd_vel else Twist, 'cmd_vel',
                                 self._on_cmd, 10)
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
        self.twist = (float(v), float(w))
        self.steps += 1
        if publish:
            self.odom_pub.publish(self.odometry())

    def odometry(self, v: float | None = None, w: float | None = None) -> Odometry:
        """Odometry message of the current pose and (default) the last step's twist."""
        v = self.twist[0] if v is None else v
        w = self.twist[1] if w is None else w
        return conv.odometry_msg(self.get_clock().now().to_msg(), 'odom', 'base_link',
                                 self.pose, v, w, [1e-4] * 6, [1e-4] * 6)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run rmpc_controller rmpc_unicycle_sim``."""
    return run_node('rmpc_unicycle_sim', UnicycleSim, args, config_errors=(ConfigError,))



if __name__ == '__main__':
    sys.exit(main())
