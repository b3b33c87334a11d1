"""Validated, frozen configuration of the CAN bridge: bus, drives, wheel geometry, timing.

:data:`BRIDGE_SCHEMA` is the one place where the names, defaults, ranges and meanings of the
bridge's parameters live; :class:`BridgeConfig` validates against it (errors name the
parameter, the value and the allowed range, unknown keys are rejected) and the ROS node
declares its parameters from it. Units: metres, seconds, radians; CAN times in seconds here,
converted to the milliseconds / microseconds of the objects when written to a drive.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import Any, Mapping

from rmpc_controller.core.kinematics import counts_per_metre, counts_per_radian


class BridgeConfigError(ValueError):
    """A bridge parameter is unknown, of the wrong type or outside its range."""


@dataclass(frozen=True)
class Param:
    """Type, default, range and description of one bridge parameter."""

    default: Any
    doc: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[Any, ...] | None = None
    length: int | None = None  # for float lists

    @property
    def kind(self) -> type:
        """Python type of the value: bool, int, float, str or list."""
        return type(self.default)

    def describe(self) -> str:
        """Describe the allowed values, for error messages."""
        if self.choices is not None:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        if self.kind is bool:
            return 'true or false'
        if self.kind is str:
            return 'a string'
        if self.kind is list:
            return f'a list of {self.length} finite numbers >= 0'
        kind = 'an integer' if self.kind is int else 'a finite number'
        lo = '-inf' if self.lo is None else f'{self.lo:g}'
        hi = 'inf' if self.hi is None else f'{self.hi:g}'
        return f'{kind} in [{lo}...{hi}]'

    def check(self, name: str, value: Any) -> Any:
        """Return ``value`` converted to the parameter's type or raise BridgeConfigError."""
        bad = BridgeConfigError(f'{name} (={value!r}) must be {self.describe()}.')
        kind = self.kind
        if kind is bool:
            if not isinstance(value, bool):
                raise bad
        elif kind is str:
            if not isinstance(value, str):
                raise bad
        elif kind is list:
            try:
                value = [float(x) for x in value]
            except (TypeError, ValueError):
                raise bad from None
            if len(value) != self.length or not all(math.isfinite(x) and x >= 0 for x in value):
                raise bad
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad
            if kind is int:
                if isinstance(value, float) and (not value.is_integer()):
                    raise bad
                value = int(value)
            else:
                value = float(value)
                if not math.isfinite(value):
                    raise bad
            if (self.lo is not None and value < self.lo) or (
                    self.hi is not None and value > self.hi):
                raise bad
        if self.choices is not None and value not in self.choices:
            raise bad
        return value


_COV6 = [1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]

#: name -> Param for every bridge parameter (ROS parameter names are the same).
BRIDGE_SCHEMA: dict[str, Param] = {
    # bus
    'can_interface': Param('socketcan', 'python-can interface (socketcan, kvaser, virtual, ...)'),
    'can_channel': Param('can0', 'python-can channel'),
    'can_bitrate': Param(500000, 'CAN bit rate [bit/s] (ignored by socketcan)',
                         lo=10000, hi=1000000),
    'left_node_id': Param(1, 'CANopen node id of the left wheel drive', lo=1, hi=127),
    'right_node_id': Param(2, 'CANopen node id of the right wheel drive', lo=1, hi=127),
    'master_node_id': Param(127, 'node id of the master heartbeat (0x700 + id)', lo=1, hi=127),
    'eds_path': Param('', 'EDS/DCF of the drives for the master; empty = built-in dictionary'),
    'expected_vendor_id': Param(0x9A, 'required 0x1018:1 vendor id (Elmo 0x9A); 0 = no check',
                                lo=0, hi=0xFFFFFFFF),
    'expected_product_code': Param(0, 'expected 0x1018:2; a mismatch only warns; 0 = no check',
                                   lo=0, hi=0xFFFFFFFF),
    # geometry and units
    'wheel_radius': Param(0.195, 'wheel radius [m]', lo=0.01, hi=2.0),
    'wheel_separation': Param(0.45, 'distance between the wheel contact points [m]',
                              lo=0.05, hi=5.0),
    'gear_ratio': Param(85.33, 'motor turns per wheel turn', lo=0.01, hi=10000.0),
    'encoder_lines': Param(2048, 'encoder lines per motor turn (counts = lines x 4)',
                           lo=1, hi=1000000),
    'left_sign': Param(1, 'sign of the left drive: +1 if positive counts drive the robot '
                       'forward, -1 if mounted mirrored', choices=(-1, 1)),
    'right_sign': Param(-1, 'sign of the right drive', choices=(-1, 1)),
    # limits
    'v_max': Param(0.5, 'linear velocity bound of the saturation [m/s]', lo=0.01, hi=10.0),
    'omega_max': Param(0.5, 'angular velocity bound of the saturation [rad/s]',
                       lo=0.01, hi=20.0),
    'a_max': Param(5.0, 'wheel acceleration bound [m/s^2] (ramp and 0x6083/0x6084)',
                   lo=0.01, hi=100.0),
    'quick_stop_deceleration': Param(10.0, 'wheel deceleration of a quick stop [m/s^2] '
                                     '(0x6085)', lo=0.01, hi=200.0),
    # timing
    'sync_period': Param(0.01, 'SYNC / command cycle period [s] (also written to 0x1006)',
                         lo=0.001, hi=0.5),
    'tpdo_timeout': Param(0.004, 'how long a cycle waits for the TPDOs of its SYNC [s]',
                          lo=0.0005, hi=1.0),
    'max_missed_tpdo': Param(10, 'consecutive cycles without TPDOs before a stale-TPDO fault',
                             lo=1, hi=1000),
    'master_heartbeat_period': Param(0.1, 'master heartbeat producer period [s]',
                                     lo=0.01, hi=10.0),
    'drive_heartbeat_period': Param(0.1, 'drive heartbeat producer time 0x1017 [s]',
                                    lo=0.01, hi=10.0),
    'drive_heartbeat_timeout': Param(0.35, 'master declares a drive lost after this [s]',
                                     lo=0.02, hi=30.0),
    'consumer_heartbeat_time': Param(0.35, 'drive stops by itself (0x1016, 0x6007 = quick '
                                     'stop) when the master is silent this long [s]',
                                     lo=0.02, hi=30.0),
    'cmd_vel_timeout': Param(0.5, 'ramp the wheels to zero when no cmd_vel for this long [s]',
                             lo=0.01, hi=60.0),
    'sdo_timeout': Param(0.3, 'SDO response timeout [s]', lo=0.01, hi=10.0),
    'boot_timeout': Param(2.0, 'time allowed for a boot-up message after NMT reset [s]',
                          lo=0.05, hi=60.0),
    'max_fault_reset_attempts': Param(3, 'fault-reset edges tried before giving up',
                                      lo=1, hi=20),
    'fault_reset_timeout': Param(0.3, 'time per fault-reset attempt [s]', lo=0.01, hi=10.0),
    'stop_timeout': Param(2.0, 'longest wait for the wheels to stop during shutdown [s]',
                          lo=0.0, hi=30.0),
    'zero_speed_threshold': Param(0.005, 'wheel speed regarded as standstill [m/s]',
                                  lo=0.0, hi=1.0),
    'auto_enable': Param(True, 'enable the drives after start-up (else call ~/enable)'),
    # ROS side (not used by the drive layer)
    'use_stamped_cmd_vel': Param(False, 'subscribe geometry_msgs/TwistStamped on cmd_vel'),
    'odom_frame_id': Param('odom', 'frame of the odometry'),
    'base_frame_id': Param('base_link', 'child frame of the odometry'),
    'left_wheel_joint': Param('left_wheel_joint', 'joint name of the left wheel'),
    'right_wheel_joint': Param('right_wheel_joint', 'joint name of the right wheel'),
    'pose_covariance_diagonal': Param(list(_COV6), 'diagonal of the odometry pose '
                                      'covariance (x, y, z, roll, pitch, yaw)', length=6),
    'twist_covariance_diagonal': Param(list(_COV6), 'diagonal of the odometry twist '
                                       'covariance', length=6),
    'diagnostics_period': Param(1.0, 'period of /diagnostics [s]', lo=0.05, hi=60.0),
}


@dataclass(frozen=True)
class BridgeConfig:
    """All bridge parameters, validated against :data:`BRIDGE_SCHEMA`."""

    can_interface: str = BRIDGE_SCHEMA['can_interface'].default
    can_channel: str = BRIDGE_SCHEMA['can_channel'].default
    can_bitrate: int = BRIDGE_SCHEMA['can_bitrate'].default
    left_node_id: int = BRIDGE_SCHEMA['left_node_id'].default
    right_node_id: int = BRIDGE_SCHEMA['right_node_id'].default
    master_node_id: int = BRIDGE_SCHEMA['master_node_id'].default
    eds_path: str = BRIDGE_SCHEMA['eds_path'].default
    expected_vendor_id: int = BRIDGE_SCHEMA['expected_vendor_id'].default
    expected_product_code: int = BRIDGE_SCHEMA['expected_product_code'].default
    wheel_radius: float = BRIDGE_SCHEMA['wheel_radius'].default
    wheel_separation: float = BRIDGE_SCHEMA['wheel_separation'].default
    gear_ratio: float = BRIDGE_SCHEMA['gear_ratio'].default
    encoder_lines: int = BRIDGE_SCHEMA['encoder_lines'].default
    left_sign: int = BRIDGE_SCHEMA['left_sign'].default
    right_sign: int = BRIDGE_SCHEMA['right_sign'].default
    v_max: float = BRIDGE_SCHEMA['v_max'].default
    omega_max: float = BRIDGE_SCHEMA['omega_max'].default
    a_max: float = BRIDGE_SCHEMA['a_max'].default
    quick_stop_deceleration: float = BRIDGE_SCHEMA['quick_stop_deceleration'].default
    sync_period: float = BRIDGE_SCHEMA['sync_period'].default
    tpdo_timeout: float = BRIDGE_SCHEMA['tpdo_timeout'].default
    max_missed_tpdo: int = BRIDGE_SCHEMA['max_missed_tpdo'].default
    master_heartbeat_period: float = BRIDGE_SCHEMA['master_heartbeat_period'].default
    drive_heartbeat_period: float = BRIDGE_SCHEMA['drive_heartbeat_period'].default
    drive_heartbeat_timeout: float = BRIDGE_SCHEMA['drive_heartbeat_timeout'].default
    consumer_heartbeat_time: float = BRIDGE_SCHEMA['consumer_heartbeat_time'].default
    cmd_vel_timeout: float = BRIDGE_SCHEMA['cmd_vel_timeout'].default
    sdo_timeout: float = BRIDGE_SCHEMA['sdo_timeout'].default
    boot_timeout: float = BRIDGE_SCHEMA['boot_timeout'].default
    max_fault_reset_attempts: int = BRIDGE_SCHEMA['max_fault_reset_attempts'].default
    fault_reset_timeout: float = BRIDGE_SCHEMA['fault_reset_timeout'].default
    stop_timeout: float = BRIDGE_SCHEMA['stop_timeout'].default
    zero_speed_threshold: float = BRIDGE_SCHEMA['zero_speed_threshold'].default
    auto_enable: bool = BRIDGE_SCHEMA['auto_enable'].default
    use_stamped_cmd_vel: bool = BRIDGE_SCHEMA['use_stamped_cmd_vel'].default
    odom_frame_id: str = BRIDGE_SCHEMA['odom_frame_id'].default
    base_frame_id: str = BRIDGE_SCHEMA['base_frame_id'].default
    left_wheel_joint: str = BRIDGE_SCHEMA['left_wheel_joint'].default
    right_wheel_joint: str = BRIDGE_SCHEMA['right_wheel_joint'].default
    pose_covariance_diagonal: tuple = tuple(BRIDGE_SCHEMA['pose_covariance_diagonal'].default)
    twist_covariance_diagonal: tuple = tuple(BRIDGE_SCHEMA['twist_covariance_diagonal'].default)
    diagnostics_period: float = BRIDGE_SCHEMA['diagnostics_period'].default

    def __post_init__(self) -> None:
        for f in fields(self):
            value = BRIDGE_SCHEMA[f.name].check(f.name, getattr(self, f.name))
            if isinstance(value, list):
                value = tuple(value)
            object.__setattr__(self, f.name, value)
        if self.left_node_id == self.right_node_id:
            raise BridgeConfigError(
                f'right_node_id (={self.right_node_id}) must differ from left_node_id.')
        if self.master_node_id in (self.left_node_id, self.right_node_id):
            raise BridgeConfigError(
                f'master_node_id (={self.master_node_id}) must differ from the drive node ids.')
        if self.tpdo_timeout >= self.sync_period:
            raise BridgeConfigError(
                f'tpdo_timeout (={self.tpdo_timeout}) must be in [0.0005...sync_period = '
                f'{self.sync_period}).')
        if self.consumer_heartbeat_time <= self.master_heartbeat_period:
            raise BridgeConfigError(
                f'consumer_heartbeat_time (={self.consumer_heartbeat_time}) must be > '
                f'master_heartbeat_period (={self.master_heartbeat_period}).')
        if self.drive_heartbeat_timeout <= self.drive_heartbeat_period:
            raise BridgeConfigError(
                f'drive_heartbeat_timeout (={self.drive_heartbeat_timeout}) must be > '
                f'drive_heartbeat_period (={self.drive_heartbeat_period}).')

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'BridgeConfig':
        """Build from a mapping; unknown keys raise :class:`BridgeConfigError`."""
        unknown = sorted(set(data) - set(BRIDGE_SCHEMA))
        if unknown:
            raise BridgeConfigError(f'unknown bridge parameter(s) {unknown}; allowed: '
                                    f'{sorted(BRIDGE_SCHEMA)}')
        return cls(**dict(data))

    # -- unit conversion ---------------------------------------------------------------------

    @property
    def counts_per_motor_turn(self) -> int:
        """Encoder counts per motor turn (quadrature: lines x 4)."""
        return 4 * self.encoder_lines

    @property
    def counts_per_radian(self) -> float:
        """Encoder counts per radian of wheel rotation (without the side sign)."""
        return counts_per_radian(self.encoder_lines, self.gear_ratio)

    @property
    def counts_per_metre(self) -> float:
        """Encoder counts per metre of wheel travel (without the side sign)."""
        return counts_per_metre(self.encoder_lines, self.gear_ratio, self.wheel_radius)
