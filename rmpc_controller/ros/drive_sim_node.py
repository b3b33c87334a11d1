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
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from rmpc_controller.core.schema import (
    Config,
    ConfigError,
    param,
    tf_frame_prefix_enable_param,
    tf_frame_prefix_param,
)
from rmpc_controller.drive.can_process import CanLoopError
from rmpc_controller.ros import conversions
from rmpc_controller.ros.entry import early_thread_priority, run_node
from rmpc_controller.ros.names import frame_prefix, hardware_id
from rmpc_controller.ros.params import declare_parameters
from rmpc_controller.sim.plant import RoadConditions
from rmpc_controller.sim.road import Road, RoadSpec
from rmpc_controller.sim.sim_process import SimProcess, apply_fault, build_sim, road_stats


@dataclass(frozen=True)
class DriveSimConfig(Config):
    """Parameters of ``rmpc_drive_sim`` (read-only but the ``*_fault`` ones)."""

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
    # The road under the plant (sim/road.py RoadSpec; scenarios.yaml ``roads:``): the
    # defaults are the ideal flat road. rmpc_demo --processes writes a scenario's road here.
    road_name: str = param('flat_hard', 'name of the road (for the log)')
    road_friction: float = param(0.0, 'tyre/ground friction coefficient (0: no limit)',
                                 lo=0.0, hi=2.0)
    road_creep: float = param(0.0, 'slip ratio at full traction (needs a friction)',
                              lo=0.0, hi=0.5)
    road_rolling_resistance: float = param(0.0, 'rolling resistance coefficient',
                                           lo=0.0, hi=0.2)
    road_slope_deg: float = param(0.0, 'slope of the plane [deg]', lo=0.0, hi=30.0)
    road_uphill: float = param(0.0, 'direction of steepest ascent in odom [rad]',
                               lo=-6.2832, hi=6.2832)
    road_bump_height: float = param(0.0, 'height of a bump [m] (0: no bumps)', lo=0.0, hi=0.05)
    road_bump_spacing: float = param(0.2, 'length of the track segments [m]', lo=0.01, hi=10.0)
    road_bump_length: float = param(0.03, 'length of one bump [m]', lo=0.001, hi=1.0)
    road_tyre_contact: float = param(0.02, 'length of the tyre contact patch [m]',
                                     lo=0.0, hi=0.2)
    road_radius_noise: float = param(0.0, 'bound of the rolling radius variation (relative)',
                                     lo=0.0, hi=0.1)
    road_seed: int = param(0, 'seed of the bumps and of the radius variation', lo=0,
                           hi=2147483647)
    thread_priority: int = param(0, 'SCHED_FIFO priority of the simulated drives (they stand '
                                 'in for hardware with its own processor); 0: normal', lo=0,
                                 hi=99)
    left_fault: str = param('', "simulated fault of the left drive (dynamic): '' none, 'emcy' "
                            "a drive fault with EMCY 0x2310, 'mute' heartbeat and TPDOs lost",
                            choices=('', 'emcy', 'mute'))
    right_fault: str = param('', 'simulated fault of the right drive (as left_fault)',
                             choices=('', 'emcy', 'mute'))
    rated_acceleration: float = param(0.0, "drives' peak acceleration [counts/s^2] "
                                      '(0: the drive model default)', lo=0.0, hi=1e9)
    tf_frame_prefix_enable: bool = tf_frame_prefix_enable_param()
    tf_frame_prefix: str = tf_frame_prefix_param()

    def road(self) -> Road:
        """Return the road of the ``road_*`` parameters."""
        spec = RoadSpec(name=self.road_name, friction=self.road_friction or None,
                        creep=self.road_creep, rolling_resistance=self.road_rolling_resistance,
                        slope_deg=self.road_slope_deg, bump_height=self.road_bump_height,
                        bump_spacing=self.road_bump_spacing, bump_length=self.road_bump_length,
                        tyre_contact=self.road_tyre_contact,
                        radius_noise=self.road_radius_noise)
        return Road(spec, uphill=self.road_uphill, seed=self.road_seed,
                    wheel_radius=self.wheel_radius)

    KIND: ClassVar[str] = 'drive simulator'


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
        self.sim = self.sim_process = None
        if own_process:   # the drives and the plant in a child process (sim/sim_process.py)
            self.thread_priority_applied = True   # to the child; this process needs none
            self.sim_process = SimProcess(p, conditions, drive_kwargs)
            self.sim_process.start()
            if self.sim_process.priority_note:
                self.get_logger().info(self.sim_process.priority_note)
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
        if self.sim_process is not None:
            self.sim_process.poll()
            return self.sim_process.pose.copy()
        return self.sim.plant.pose.copy()

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY error codes each simulated drive has sent so far, by drive name."""
        if self.sim_process is not None:
            return {k: list(v) for k, v in self.sim_process.emcy.items()}
        return {d.name: list(d.emcy_sent) for d in self.sim.drives}

    def _apply_fault(self, side: str, fault: str) -> None:
        if self.sim_process is not None:
            self.sim_process.apply_fault(side, fault)
        else:
            apply_fault(self.sim, side, fault)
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
        stats = (self.sim_process and self.sim_process.road_stats) or road_stats(self.road)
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
        if self.sim_process is not None:
            if not self.sim_process.poll():
                return
            plant = self.sim_process
        else:
            plant = self.sim.plant
        self.truth_pub.publish(conversions.odometry_msg(
            self.get_clock().now().to_msg(), *self.frames, plant.pose, plant.v,
            plant.omega, [0.0] * 6, [0.0] * 6))

    def destroy_node(self) -> None:
        """Stop the simulated drives, then the node."""
        if self.sim_process is not None:
            self.sim_process.close()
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
