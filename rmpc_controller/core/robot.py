"""The one description of the robot's wheels and limits, composed by every configuration.

The fields below are defined here only.  A configuration that needs them derives from the
parts it uses, so that its parameter names stay flat (``wheel_radius``, ``v_max``, ... on
every node that has them) and the defaults, ranges and meanings are these:

- :class:`WheelGeometry`: radius, separation, gear, encoder and the mounting signs of the two
  drives (the bridge, the simulated drives and the plant);
- :class:`VelocityLimits`: ``v_max`` and ``omega_max``, the robot's velocity box (the
  controller's input bounds, the bridge's and the simulators' saturation);
- :class:`DriveLimits`: the velocity box and the wheel acceleration ``a_max`` (the bridge);
- :class:`RobotConfig`: one robot as the simulation tools know it (name, mass, geometry,
  limits); ``rmpc_controller.tools.scenarios`` builds it from the robot's parameter file.

:meth:`Part.of` takes a part out of any configuration that composes it, e.g.
``WheelGeometry.of(bridge_config)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, TypeVar

from rmpc_controller.core.kinematics import counts_per_metre, counts_per_radian
from rmpc_controller.core.schema import Config, param

__all__ = ['DriveLimits', 'Part', 'RobotConfig', 'VelocityLimits', 'WheelGeometry']

P = TypeVar('P', bound='Part')


class Part(Config):
    """A group of fields that larger configurations compose (by deriving from it)."""

    @classmethod
    def of(cls: type[P], config: Config) -> P:
        """Return this part's fields of ``config`` (a configuration that composes it)."""
        return cls(**{name: getattr(config, name) for name in cls.schema()})


@dataclass(frozen=True)
class WheelGeometry(Part):
    """Wheels, gears and encoders of the differential drive (Sec. VI of the paper)."""

    wheel_radius: float = param(0.195, 'wheel radius [m]', lo=0.01, hi=2.0)
    wheel_separation: float = param(0.45, 'distance between the wheel contact points [m]',
                                    lo=0.05, hi=5.0)
    gear_ratio: float = param(85.33, 'motor turns per wheel turn', lo=0.01, hi=10000.0)
    encoder_lines: int = param(2048, 'encoder lines per motor turn (counts = lines x 4)',
                               lo=1, hi=1000000)
    left_sign: int = param(1, 'sign of the left drive: +1 if positive counts drive the robot '
                           'forward, -1 if mounted mirrored', choices=(-1, 1))
    right_sign: int = param(-1, 'sign of the right drive', choices=(-1, 1))

    KIND: ClassVar[str] = 'wheel geometry'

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


@dataclass(frozen=True)
class VelocityLimits(Part):
    """The robot's velocity box |v| <= v_max, |omega| <= omega_max."""

    v_max: float = param(0.5, 'linear velocity bound [m/s] (the controller plans within it, '
                         'the bridge and the simulators saturate to it)', lo=0.01, hi=10.0)
    omega_max: float = param(0.5, 'angular velocity bound [rad/s] (the controller bounds '
                             'u1 = omega by it, the bridge and the simulators saturate to it)',
                             lo=0.01, hi=20.0)

    KIND: ClassVar[str] = 'velocity limits'


@dataclass(frozen=True)
class DriveLimits(VelocityLimits):
    """The velocity box and the wheel acceleration bound."""

    a_max: float = param(5.0, 'wheel acceleration bound [m/s^2] (ramp and 0x6083/0x6084)',
                         lo=0.01, hi=100.0)

    KIND: ClassVar[str] = 'drive limits'


@dataclass(frozen=True)
class RobotConfig(WheelGeometry, DriveLimits):
    """One simulated robot: its name and mass, with the geometry and limits of its file."""

    name: str = param('rob1', 'name of the robot (config/<name>.yaml)', nonempty=True)
    mass: float = param(85.0, 'mass of the simulated plant [kg]', lo=0.0, lo_open=True)

    KIND: ClassVar[str] = 'robot'
