"""Configuration of the simulators: the drives and plant (``rmpc_drive_sim``), the unicycle.

:class:`DriveSimConfig` composes the robot description's wheel geometry
(:mod:`~rmpc_controller.core.robot`) with the bus, the road under the plant and the
simulated faults; :class:`UnicycleSimConfig` (``rmpc_unicycle_sim``) the velocity box with the
integration rate, the start pose and the frames. The ROS nodes declare their parameters from
them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from rmpc_controller.core.robot import VelocityLimits, WheelGeometry
from rmpc_controller.core.schema import (
    enable_odom_tf_param,
    param,
    tf_frame_prefix_enable_param,
    tf_frame_prefix_param,
)
from rmpc_controller.sim.road import Road, RoadSpec

__all__ = ['DriveSimConfig', 'UnicycleSimConfig']


@dataclass(frozen=True)
class DriveSimConfig(WheelGeometry):
    """Parameters of ``rmpc_drive_sim`` (read-only but the ``*_fault`` ones).

    The wheel geometry and the drives' signs are the robot description's
    (:class:`~rmpc_controller.core.robot.WheelGeometry`).
    """

    can_interface: str = param('virtual', 'python-can interface')
    can_channel: str = param('rmpc', 'python-can channel')
    can_bitrate: int = param(500000, 'bit rate [bit/s] (not for virtual)', lo=10000, hi=1000000)
    left_node_id: int = param(1, 'node id of the simulated left drive', lo=1, hi=127)
    right_node_id: int = param(2, 'node id of the simulated right drive', lo=1, hi=127)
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


@dataclass(frozen=True)
class UnicycleSimConfig(VelocityLimits):
    """Parameters of ``rmpc_unicycle_sim`` (v_max, omega_max, cmd_vel_timeout may change).

    The velocity box is the robot description's
    (:class:`~rmpc_controller.core.robot.VelocityLimits`).
    """

    rate: float = param(50.0, 'integration and odometry rate [Hz]; 0 = stepped by its owner',
                        lo=0.0, hi=1000.0)
    start: tuple[float, ...] = param((0.0, 0.0, 0.0), 'start pose x [m], y [m], theta [rad]',
                                     length=3)
    cmd_vel_timeout: float = param(0.5, 'a command older than this counts as zero [s]',
                                   lo=0.01, hi=60.0)
    input_delay: float = param(0.0, 'the wheels follow a command this long after it arrives '
                               '[s]', lo=0.0, hi=1.0)
    use_stamped_cmd_vel: bool = param(False, 'subscribe geometry_msgs/TwistStamped on cmd_vel')
    odom_frame_id: str = param('odom', 'frame of the odometry', nonempty=True)
    base_frame_id: str = param('base_link', 'child frame of the odometry', nonempty=True)
    enable_odom_tf: bool = enable_odom_tf_param()
    tf_frame_prefix_enable: bool = tf_frame_prefix_enable_param()
    tf_frame_prefix: str = tf_frame_prefix_param()

    KIND: ClassVar[str] = 'unicycle simulator'
