"""``rmpc_drive_sim``: two simulated Elmo drives and the plant on a CAN bus (bench testing).

Run it on the bus the bridge uses (e.g. ``can_interface:=socketcan can_channel:=vcan0`` on a
machine with vcan, or in-process with ``virtual``). It publishes the plant's true pose as
``~/ground_truth`` (nav_msgs/Odometry, odom -> base_link) for comparison with ``odom``.
"""

from __future__ import annotations

import sys
from typing import Any

import can
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from rmpc_controller.ros import conversions
from rmpc_controller.sim.plant import RoadConditions, SimulatedBase, WheelGeometry

#: name -> (default, (lo, hi) or None, description)
SIM_PARAMETERS: dict[str, tuple[Any, tuple[float, float] | None, str]] = {
    'can_interface': ('virtual', None, 'python-can interface'),
    'can_channel': ('rmpc', None, 'python-can channel'),
    'can_bitrate': (500000, (10000, 1000000), 'bit rate [bit/s] (not for virtual)'),
    'left_node_id': (1, (1, 127), 'node id of the simulated left drive'),
    'right_node_id': (2, (1, 127), 'node id of the simulated right drive'),
    'wheel_radius': (0.195, (0.01, 2.0), 'wheel radius [m]'),
    'wheel_separation': (0.45, (0.05, 5.0), 'wheel separation [m]'),
    'gear_ratio': (85.33, (0.01, 10000.0), 'motor turns per wheel turn'),
    'encoder_lines': (2048, (1, 1000000), 'encoder lines per motor turn'),
    'left_sign': (1, (-1, 1), 'sign of the left drive'),
    'right_sign': (-1, (-1, 1), 'sign of the right drive'),
    'publish_period': (0.02, (0.001, 10.0), 'period of ~/ground_truth [s]'),
}


class DriveSimNode(Node):
    """Simulated base on an injected bus, publishing the true pose.

    ``conditions`` (road and load of the plant) and ``drive_kwargs`` (e.g. the drives'
    ``rated_acceleration``) are passed to :class:`SimulatedBase` (used by ``rmpc_demo``).
    """

    def __init__(self, bus: can.BusABC | None = None, *, bus_factory=None,
                 conditions: RoadConditions | None = None, drive_kwargs: dict | None = None,
                 **kwargs: Any) -> None:
        super().__init__('rmpc_drive_sim', **kwargs)
        for name, (default, rng, doc) in SIM_PARAMETERS.items():
            desc = ParameterDescriptor(description=doc, read_only=True)
            if rng is not None and isinstance(default, int):
                step = 2 if name.endswith('_sign') else 1
                desc.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]),
                                                   step=step)]
            elif rng is not None:
                desc.floating_point_range = [FloatingPointRange(from_value=rng[0],
                                                                to_value=rng[1])]
            self.declare_parameter(name, default, desc)
        p = {name: self.get_parameter(name).value for name in SIM_PARAMETERS}
        self._own_bus = None
        if bus is None:
            bus = self._own_bus = bus_factory(p)
        geometry = WheelGeometry(p['wheel_radius'], p['wheel_separation'], p['gear_ratio'],
                                 p['encoder_lines'], p['left_sign'], p['right_sign'])
        self.sim = SimulatedBase(bus, p['left_node_id'], p['right_node_id'], geometry=geometry,
                                 conditions=conditions, drive_kwargs=drive_kwargs)
        self.truth_pub = self.create_publisher(Odometry, '~/ground_truth', 10)
        self.create_timer(p['publish_period'], self._publish)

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
    if params['can_interface'] != 'virtual':
        kwargs['bitrate'] = params['can_bitrate']
    return can.Bus(**kwargs)


def main(args=None) -> int:
    """Entry point of ``rmpc_drive_sim``."""
    rclpy.init(args=args)
    node = None
    try:
        node = DriveSimNode(bus_factory=open_bus)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
