"""Validated, frozen configuration of the CAN bridge: bus, drives, wheel geometry, timing.

The fields of :class:`BridgeConfig` (:func:`~rmpc_controller.core.schema.param`, one line
each) are the one place where the names, defaults, ranges and meanings of the bridge's
parameters live (:data:`BRIDGE_SCHEMA`); construction validates them (a
:class:`~rmpc_controller.core.schema.ConfigError` names the parameter, the value and the
allowed range; unknown keys are rejected) and the ROS node declares its parameters from
them. Units: metres, seconds, radians; CAN times in seconds here,
converted to the milliseconds / microseconds of the objects when written to a drive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from rmpc_controller.core.robot import DriveLimits, WheelGeometry
from rmpc_controller.core.schema import (
    ConfigError,
    Param,
    autostart_param,
    enable_odom_tf_param,
    param,
    schema_of,
    tf_frame_prefix_enable_param,
    tf_frame_prefix_param,
)

_COV6 = (1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2)
_f = param


@dataclass(frozen=True)
class BridgeConfig(WheelGeometry, DriveLimits):
    """All bridge parameters (ROS parameter names are the same); :data:`BRIDGE_SCHEMA`.

    The wheel geometry and the limits are the robot description's
    (:mod:`~rmpc_controller.core.robot`); ``counts_per_metre`` and ``counts_per_radian`` come
    with it.
    """

    # bus
    can_interface: str = _f('socketcan', 'python-can interface (socketcan, kvaser, virtual, ...)')
    can_channel: str = _f('can0', 'python-can channel')
    can_bitrate: int = _f(500000, 'CAN bit rate [bit/s] (ignored by socketcan)',
                          lo=10000, hi=1000000)
    left_node_id: int = _f(1, 'CANopen node id of the left wheel drive', lo=1, hi=127)
    right_node_id: int = _f(2, 'CANopen node id of the right wheel drive', lo=1, hi=127)
    master_node_id: int = _f(127, 'node id of the master heartbeat (0x700 + id)', lo=1, hi=127)
    eds_path: str = _f('', 'EDS/DCF of the drives for the master; empty = built-in dictionary')
    expected_vendor_id: int = _f(0x9A, 'required 0x1018:1 vendor id (Elmo 0x9A); 0 = no check',
                                 lo=0, hi=0xFFFFFFFF)
    expected_product_code: int = _f(0, 'expected 0x1018:2; a mismatch only warns; 0 = no check',
                                    lo=0, hi=0xFFFFFFFF)
    # geometry, signs and limits: WheelGeometry, DriveLimits (core/robot.py)
    quick_stop_deceleration: float = _f(10.0, 'wheel deceleration of a quick stop [m/s^2] '
                                        '(0x6085)', lo=0.01, hi=200.0)
    # timing
    sync_period: float = _f(0.01, 'SYNC / command cycle period [s] (also written to 0x1006)',
                            lo=0.001, hi=0.5)
    tpdo_timeout: float = _f(0.004, 'how long a cycle waits for the TPDOs of its SYNC [s]',
                             lo=0.0005, hi=1.0)
    max_missed_tpdo: int = _f(10, 'consecutive cycles without TPDOs before a stale-TPDO fault',
                              lo=1, hi=1000)
    # heartbeats at 20 Hz: a timeout of 0.35 s then needs 6 lost in a row (a frame loss of
    # 10 %: 1e-6 a heartbeat), not 3 (1e-3 a heartbeat at 10 Hz, a trip every ~15 s)
    master_heartbeat_period: float = _f(0.05, 'master heartbeat producer period [s]',
                                        lo=0.01, hi=10.0)
    drive_heartbeat_period: float = _f(0.05, 'drive heartbeat producer time 0x1017 [s]',
                                       lo=0.01, hi=10.0)
    drive_heartbeat_timeout: float = _f(0.35, 'master declares a drive lost after this [s]',
                                        lo=0.02, hi=30.0)
    consumer_heartbeat_time: float = _f(0.35, 'drive stops by itself (0x1016, 0x6007 = quick '
                                        'stop) when the master is silent this long [s]',
                                        lo=0.02, hi=30.0)
    cmd_vel_timeout: float = _f(0.5, 'ramp the wheels to zero when no cmd_vel for this long [s]',
                                lo=0.01, hi=60.0)
    sdo_timeout: float = _f(0.3, 'SDO response timeout [s]', lo=0.01, hi=10.0)
    boot_timeout: float = _f(2.0, 'time allowed for a boot-up message after NMT reset [s]',
                             lo=0.05, hi=60.0)
    max_fault_reset_attempts: int = _f(3, 'fault-reset edges tried before giving up',
                                       lo=1, hi=20)
    fault_reset_timeout: float = _f(0.3, 'time per fault-reset attempt [s]', lo=0.01, hi=10.0)
    stop_timeout: float = _f(2.0, 'longest wait for the wheels to stop during shutdown [s]',
                             lo=0.0, hi=30.0)
    zero_speed_threshold: float = _f(0.005, 'wheel speed regarded as standstill [m/s]',
                                     lo=0.0, hi=1.0)
    auto_enable: bool = _f(True, 'activate enables the drives (else call ~/enable)')
    autostart: bool = autostart_param()
    e_stop_timeout: float = _f(0.0, 'e_stop silent this long counts as engaged [s] (as a '
                               'twist_mux lock); 0: off', lo=0.0, hi=60.0)
    # ROS side (not used by the drive layer)
    use_stamped_cmd_vel: bool = _f(False, 'subscribe geometry_msgs/TwistStamped on cmd_vel')
    odom_frame_id: str = _f('odom', 'frame of the odometry')
    base_frame_id: str = _f('base_link', 'child frame of the odometry')
    enable_odom_tf: bool = enable_odom_tf_param()
    tf_frame_prefix_enable: bool = tf_frame_prefix_enable_param()
    tf_frame_prefix: str = tf_frame_prefix_param()
    left_wheel_joint: str = _f('left_wheel_joint', 'joint name of the left wheel')
    right_wheel_joint: str = _f('right_wheel_joint', 'joint name of the right wheel')
    pose_covariance_diagonal: tuple[float, ...] = _f(
        _COV6, 'diagonal of the odometry pose covariance (x, y, z, roll, pitch, yaw)',
        length=6, lo=0.0)
    twist_covariance_diagonal: tuple[float, ...] = _f(
        _COV6, 'diagonal of the odometry twist covariance', length=6, lo=0.0)
    diagnostics_period: float = _f(1.0, 'period of /diagnostics [s]', lo=0.05, hi=60.0)
    thread_priority: int = _f(0, 'SCHED_FIFO priority of the CAN threads (SYNC, heartbeat, '
                              'receive) and the executor; 0: the normal scheduler', lo=0, hi=99)


    KIND: ClassVar[str] = 'bridge'

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.left_node_id == self.right_node_id:
            raise ConfigError(
                f'right_node_id (={self.right_node_id}) must differ from left_node_id')
        if self.master_node_id in (self.left_node_id, self.right_node_id):
            raise ConfigError(
                f'master_node_id (={self.master_node_id}) must differ from the drive node ids')
        if self.tpdo_timeout >= self.sync_period:
            raise ConfigError(
                f'tpdo_timeout (={self.tpdo_timeout}) must be in [0.0005, sync_period = '
                f'{self.sync_period})')
        if self.consumer_heartbeat_time <= self.master_heartbeat_period:
            raise ConfigError(
                f'consumer_heartbeat_time (={self.consumer_heartbeat_time}) must be > '
                f'master_heartbeat_period (={self.master_heartbeat_period})')
        if self.drive_heartbeat_timeout <= self.drive_heartbeat_period:
            raise ConfigError(
                f'drive_heartbeat_timeout (={self.drive_heartbeat_timeout}) must be > '
                f'drive_heartbeat_period (={self.drive_heartbeat_period})')


#: name -> Param of every bridge parameter (the fields of :class:`BridgeConfig`).
BRIDGE_SCHEMA: dict[str, Param] = schema_of(BridgeConfig)
