"""``rmpc_drive_sim``: two simulated Elmo drives and the plant on a CAN bus (bench testing).

Run it on the bus the bridge uses (e.g. ``can_interface:=socketcan can_channel:=vcan0`` on a
machine with vcan, or in-process with ``virtual``). It publishes the plant's true pose as
``~/ground_truth`` (nav_msgs/Odometry, odom -> base_link) for comparison with ``odom``.
"""

from __future__ import annotations

import sys
from typing import Any

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from rmpc_controller.core.schema import (
    ConfigError,
)
from rmpc_controller.drive.can_process import CanLoopError
from rmpc_controller.ros import conversions
from rmpc_controller.ros.entry import early_thread_priority, run_node
from rmpc_controller.ros.names import frame_prefix, hardware_id
from rmpc_controller.ros.params import declare_parameters
from rmpc_controller.sim.config import DriveSimConfig
from rmpc_controller.sim.plant import RoadConditions, SimulatedRobot, road_stats
from rmpc_controller.sim.sim_process import SimProcess, build_sim

#: the dynamic fault parameters -> drive
FAULT_PARAMS = {'left_fault': 'left', 'right_fault': 'right'}


class DriveSimNode(Node):
    """Simulated base on an injected bus, publishing the true pose.

    ``conditions`` (road and load of the plant) and ``drive_kwargs`` (e.g. the drives'
    ``rated_acceleration``) are passed to :class:`SimulatedBase` (used by ``rmpc_demo``);
    without them the ``road_*`` and ``rated_acceleration`` parameters give them (the node
    as its own process).
    """

    def __init__(self, bus: can.BusABC | None = None, *, bus_factory=None,
                 conditions: RoadConditions | None = None, drive_kwargs: dict | None = None,
                 own_process: bool = False, **kwargs: Any) -> None:
        super().__init__('rmpc_drive_sim', **kwargs)
        values = declare_parameters(self, DriveSimConfig.schema(),
                                    read_only=set(DriveSimConfig.schema()) - set(FAULT_PARAMS),
                                    cli_args=kwargs.get('cli_args'))
        cfg = DriveSimConfig.from_dict(values)
        p = cfg.to_dict()
        prefix = frame_prefix(cfg.tf_frame_prefix_enable, cfg.tf_frame_prefix,
                              self.get_namespace())
        self.frames = (prefix + 'odom', prefix + 'base_link')
        self.hardware_id = hardware_id(self.get_fully_qualified_name(), 'simulation')
        if conditions is None:
            try:
                conditions = cfg.road()
            except ValueError as e:
                raise ConfigError(str(e)) from None
        if drive_kwargs is None and cfg.rated_acceleration > 0.0:
            drive_kwargs = {'rated_acceleration': cfg.rated_acceleration}
        self.road = conditions
        self._own_bus = None
        self.thread_priority = cfg.thread_priority
        self.sim: SimulatedRobot | None = None
        if own_process:   # the drives and the plant in a child process (sim/sim_process.py)
            self.thread_priority_applied = True   # to the child; this process needs none
            child = SimProcess(p, conditions, drive_kwargs)
            child.start()
            if child.priority_note:
                self.get_logger().info(child.priority_note)
            self.sim = child
        else:
            early_thread_priority(self, self.thread_priority)  # before the drives' threads
            if bus is None:
                bus = self._own_bus = bus_factory(p)
            self.sim = build_sim(bus, p, conditions, drive_kwargs)
        for name, side in FAULT_PARAMS.items():
            if p[name]:
                self.get_logger().warning(f'{side} drive: simulated fault {p[name]!r}')
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.truth_pub = self.create_publisher(Odometry, '~/ground_truth', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(p['publish_period'], self._publish)
        self.create_timer(1.0, self._publish_diagnostics)

    def true_pose(self) -> np.ndarray:
        """Return the plant's true pose (x, y, theta) in ``odom`` [m, m, rad] (a copy)."""
        self.sim.poll()
        return self.sim.truth()[0]

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY error codes each simulated drive has sent so far, by drive name."""
        return self.sim.emcy_sent()

    def _apply_fault(self, side: str, fault: str) -> None:
        self.sim.apply_fault(side, fault)
        if fault:
            self.get_logger().warning(f'{side} drive: simulated fault {fault!r}')

    def _on_set_parameters(self, params) -> SetParametersResult:
        for prm in params:
            if prm.name not in FAULT_PARAMS:
                return SetParametersResult(successful=False,
                                           reason=f'{prm.name} is read-only; restart the node')
            if prm.value not in ('', 'emcy', 'mute'):
                return SetParametersResult(
                    successful=False, reason=f"{prm.name} (={prm.value!r}) must be one of "
                                             "'', 'emcy', 'mute'")
        for prm in params:
            self._apply_fault(FAULT_PARAMS[prm.name], prm.value)
        return SetParametersResult(successful=True)

    def diagnostics(self) -> DiagnosticArray:
        """Build the simulator's /diagnostics: EMCY codes sent, the road's wheel statistics."""
        values = {f'emcy_sent_{name}': ' '.join(f'0x{c:04X}' for c in codes)
                  for name, codes in self.emcy_sent().items()}
        stats = self.sim.road_stats() or road_stats(self.road)
        values.update({k: v if isinstance(v, str) else f'{v:.6g}' for k, v in stats.items()})
        st = DiagnosticStatus(level=DiagnosticStatus.OK, message='simulating',
                              name=f'{self.get_fully_qualified_name()}: simulated drives',
                              hardware_id=self.hardware_id)
        st.values = conversions.key_values(values)
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [st]
        return msg

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.diagnostics())

    def _publish(self) -> None:
        if not self.sim.poll():
            return
        pose, v, omega = self.sim.truth()
        self.truth_pub.publish(conversions.odometry_msg(
            self.get_clock().now().to_msg(), *self.frames, pose, v, omega, [0.0] * 6,
            [0.0] * 6))

    def destroy_node(self) -> None:
        """Stop the simulated drives, then the node."""
        if self.sim is not None:
            self.sim.close()
        if self._own_bus is not None:
            self._own_bus.shutdown()
            self._own_bus = None
        super().destroy_node()


def main(args=None) -> int:
    """Entry point of ``rmpc_drive_sim`` (SIGINT / SIGTERM stop the drives, exit 0)."""
    return run_node('rmpc_drive_sim', lambda: DriveSimNode(own_process=True), args,
                    config_errors=(ConfigError,),
                    startup_errors=(OSError, can.CanError, CanLoopError))

if __name__ == '__main__':
    sys.exit(main())
