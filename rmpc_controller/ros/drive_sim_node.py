"""``rmpc_drive_sim``: two simulated Elmo drives and the plant on a CAN bus (bench testing).

Run it on the bus the bridge uses (e.g. ``can_interface:=socketcan can_channel:=vcan0`` on a
machine with vcan, or in-process with ``virtual``). It publishes the plant's true pose as
``~/ground_truth`` (nav_msgs/Odometry, odom -> base_link) for comparison with ``odom``.
"""

from __future__ import annotations

from dataclasses import dataclass
import sys
from typing import Any, ClassVar

import can
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node

from rmpc_controller.core.schema import Config, ConfigError, param
from rmpc_controller.ros import conversions
from rmpc_controller.ros.entry import run_node
from rmpc_controller.ros.params import declare_parameters
from rmpc_controller.sim.plant import RoadConditions, SimulatedBase, WheelGeometry


@dataclass(frozen=True)
class DriveSimConfig(Config):
    """Parameters of ``rmpc_drive_sim`` (all read-only)."""

    can_interface: str = param('virtual', 'python-can interface')
    can_channel: str = param('rmpc', 'python-can channel')
    can_bitrate: int = param(500000, 'bit rate [bit/s] (not for virtual)', lo=10000, hi=1000000)
    left_node_id: int = param(1, 'node id of the simulated left drive', lo=1, hi=127)
    right_node_id: int = param(2, 'node id of the simulated right drive', lo=1, hi=127)
    wheel_radius: float = param(0.195, 'wheel radius [m]', lo=0.01, hi=2.0)
    wheel_separation: float = param(0.45, 'wheel separation [m]', lo=0.05, hi=5.0)
    gear_ratio: float = param(85.33, 'motor turns per wheel turn', lo=0.01, hi=10000.0)
    encoder_lines: int = param(2048, 'encoder lines per motor turn', lo=1, hi=1000000)
    left_sign: int = param(1, 'sign of the left drive', choices=(-1, 1))
    right_sign: int = param(-1, 'sign of the right drive', choices=(-1, 1))
    publish_period: float = param(0.02, 'period of ~/ground_truth [s]', lo=0.001, hi=10.0)

    KIND: ClassVar[str] = 'drive simulator'


class DriveSimNode(Node):
    """Simulated base on an injected bus, publishing the true pose.

    ``conditions`` (road and load of the plant) and ``drive_kwargs`` (e.g. the drives'
    ``rated_acceleration``) are passed to :class:`SimulatedBase` (used by ``rmpc_demo``).
    """

    def __init__(self, bus: can.BusABC | None = None, *, bus_factory=None,
                 conditions: RoadConditions | None = None, drive_kwargs: dict | None = None,
                 **kwargs: Any) -> None:
        super().__init__('rmpc_drive_sim', **kwargs)
        values = declare_parameters(self, DriveSimConfig.schema(), read_only=True)
        p = DriveSimConfig.from_dict(values).to_dict()
        self._own_bus = None
        if bus is None:
            bus = self._own_bus = bus_factory(p)
        geometry = WheelGeometry(p['wheel_radius'], p['wheel_separation'], p['gear_ratio'],
                                 p['encoder_lines'], p['left_sign'], p['right_sign'])
        self.sim = SimulatedBase(bus, p['left_node_id'], p['right_node_id'], geometry=geometry,
                                 conditions=conditions, drive_kwargs=drive_kwargs)
        self.truth_pub = self.create_publisher(Odometry, '~/ground_truth', 10)
        self.create_timer(p['publish_period'], self._publish)

    def true_pose(self) -> np.ndarray:
        """Return the plant's true pose (x, y, theta) in ``odom`` [m, m, rad] (a copy)."""
        return self.sim.plant.pose.copy()

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY error codes each simulated drive has sent so far, by drive name."""
        return {d.name: list(d.emcy_sent) for d in self.sim.drives}

    def _publish(self) -> None:
        plant = self.sim.plant
        self.truth_pub.publish(conversions.odometry_msg(
            self.get_clock().now().to_msg(), 'odom', 'base_link', plant.pose, plant.v,
            plant.omega, [0.0] * 6, [0.0] * 6))

    def destroy_node(self) -> None:
        """Stop the simulated drives, then the node."""
        self.sim.close()
        if self._own_bus is not None:
            self._own_bus.shutdown()
            self._own_bus = None
        super().destroy_node()


def open_bus(params: dict) -> can.BusABC:
    """Open the bus named by the parameters (entry point only)."""
    kwargs: dict[str, Any] = dict(interface=params['can_interface'],
                                  channel=params['can_channel'])
    if params['can_interface'] not in ('virtual', 'remote'):  # remote: the server's bus
        kwargs['bitrate'] = params['can_bitrate']
    return can.Bus(**kwargs)


def main(args=None) -> int:
    """Entry point of ``rmpc_drive_sim`` (SIGINT / SIGTERM stop the drives, exit 0)."""
    return run_node('rmpc_drive_sim', lambda: DriveSimNode(bus_factory=open_bus), args,
                    config_errors=(ConfigError,), startup_errors=(OSError, can.CanError))

if __name__ == '__main__':
    sys.exit(main())
