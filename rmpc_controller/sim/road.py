"""Road conditions, payload and motor limits of the simulated robot (no CAN, no ROS).

Used by the plant (:mod:`rmpc_controller.sim.plant`) and parsed from
``config/scenarios.yaml`` by :mod:`rmpc_controller.tools.scenarios`.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

GRAVITY = 9.81  # [m/s^2]


class RoadConditions:
    """Hooks for the road and the load; the base class is an ideal flat road, no slip.

    Subclasses may override :meth:`ground_speeds` (slip, roughness) and
    :meth:`load_acceleration` (slope, bumps, rolling resistance felt by a motor).
    """

    def ground_speeds(self, v_left: float, v_right: float, pose: np.ndarray,
                      dt: float) -> tuple[float, float]:
        """Map wheel surface speeds [m/s] to the contact points' ground speeds [m/s]."""
        return v_left, v_right

    def load_acceleration(self, side: str, pose: np.ndarray, wheel_speed: float,
                          wheel_position: float = 0.0) -> float:
        """Acceleration the load demands from one wheel's motor [m/s^2] (0: none).

        Positive: the motor must push forward to hold the speed (uphill, up a bump, rolling
        resistance while driving forward). ``wheel_speed`` [m/s] and ``wheel_position`` [m]
        are the wheel's surface speed and travel, positive forward.
        """
        return 0.0


@dataclass(frozen=True)
class MotorSpec:
    """Wheel motor and gear, for the torque limit of the simulated drives.

    Attributes
    ----------
    torque_constant : float
        [N m / A] (paper: 72.1 mN m/A).
    peak_current : float
        Current limit of the drive [A].
    gear_efficiency : float
        Efficiency of the gear, (0, 1].
    """

    torque_constant: float = 0.0721
    peak_current: float = 4.0
    gear_efficiency: float = 0.85

    def wheel_force(self, gear_ratio: float, wheel_radius: float) -> float:
        """Peak traction force of one wheel [N]."""
        return (self.torque_constant * self.peak_current * gear_ratio * self.gear_efficiency
                / wheel_radius)


def motor_acceleration(motor: MotorSpec, mass: float, gear_ratio: float,
                       wheel_radius: float) -> float:
    """Peak acceleration [m/s^2] one motor gives its half of the robot's mass ``mass`` [kg]."""
    return motor.wheel_force(gear_ratio, wheel_radius) / (0.5 * mass)


@dataclass(frozen=True)
class RoadSpec:
    """One road surface (``roads:`` in config/scenarios.yaml); the defaults are ideal.

    Attributes
    ----------
    friction : float or None
        Tyre/ground friction coefficient; the contact cannot transmit more than
        ``friction * g`` [m/s^2] of traction and slides beyond (None: no limit).
    creep : float
        Slip ratio at full traction (linear creep: slip = creep * traction / (friction g)),
        0..0.5; needs ``friction``.
    rolling_resistance : float
        Rolling resistance coefficient (a load ``c g`` against the motion), 0..0.2.
    slope_deg : float
        Slope of the plane [deg], 0..30; gravity along the heading loads the motors.
    uphill_deg : float
        Direction of steepest ascent in the scenario's frame [deg] (0: +x).
    bump_load : float
        Peak load acceleration of a bump [m/s^2] (up the bump, then down), 0..50.
    bump_spacing : float
        Length of the track segments [m]; a bump starts half of them (at random).
    bump_length : float
        Length of one bump [m].
    radius_noise : float
        Bound of the relative variation of the effective rolling radius (|e| <= value,
        constant over each track segment), 0..0.1; not seen by the encoders.
    """

    name: str = 'flat_hard'
    friction: float | None = None
    creep: float = 0.0
    rolling_resistance: float = 0.0
    slope_deg: float = 0.0
    uphill_deg: float = 0.0
    bump_load: float = 0.0
    bump_spacing: float = 0.2
    bump_length: float = 0.03
    radius_noise: float = 0.0

    _RANGES = {'friction': (0.05, 2.0), 'creep': (0.0, 0.5), 'rolling_resistance': (0.0, 0.2),
               'slope_deg': (0.0, 30.0), 'uphill_deg': (-360.0, 360.0),
               'bump_load': (0.0, 50.0), 'bump_spacing': (0.01, 10.0),
               'bump_length': (0.001, 1.0), 'radius_noise': (0.0, 0.1)}

    def __post_init__(self) -> None:
        for key, (lo, hi) in self._RANGES.items():
            value = getattr(self, key)
            if key == 'friction' and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value) or not lo <= value <= hi:
                raise ValueError(f'road {self.name}: {key} (={value!r}) must be a number in '
                                 f'[{lo:g}, {hi:g}]')
            object.__setattr__(self, key, float(value))
        if self.creep and self.friction is None:
            raise ValueError(f'road {self.name}: creep (={self.creep}) needs a friction')

    @classmethod
    def keys(cls) -> set[str]:
        """Return the YAML keys of a road."""
        return set(cls._RANGES)


class Road(RoadConditions):
    """A road surface of :class:`RoadSpec` under a robot (see the module docstring).

    The bumps and the radius variation are laid out along each wheel's track (a function of
    the wheel's travel), so they are the same whichever way and however fast it rolls.

    Parameters
    ----------
    spec : RoadSpec
        The surface.
    uphill : float
        Direction of steepest ascent in the plant's frame [rad] (the scenario's
        ``uphill_deg`` minus the start heading, as the plant starts at the origin).
    seed : int
        Seed of the bumps and of the radius variation.
    """

    def __init__(self, spec: RoadSpec, uphill: float = 0.0, seed: int = 0) -> None:
        self.spec = spec
        self.uphill = float(uphill)
        self.g_slope = GRAVITY * math.sin(math.radians(spec.slope_deg))
        self.limit = spec.friction * GRAVITY if spec.friction is not None else math.inf
        rng = np.random.default_rng(seed)
        n = 4096  # track segments of bump_spacing on each side of the start (wrapping)
        self._radius_err = {s: rng.uniform(-1.0, 1.0, n) * spec.radius_noise
                            for s in ('left', 'right')}
        self._bump_at = {s: rng.uniform(0.0, 1.0, n) < 0.5 for s in ('left', 'right')}
        self._rolling: dict[str, float | None] = {'left': None, 'right': None}
        self._travel = {'left': 0.0, 'right': 0.0}  # [m] of contact travel, for the radius
        self._wheel: dict[str, float | None] = {'left': None, 'right': None}
        self.sliding_time = 0.0  # [s], both wheels summed
        self.max_slip_speed = 0.0  # [m/s], |wheel surface speed - ground speed|
        self.max_wheel_acceleration = 0.0  # [m/s^2] of the wheel surfaces

    def gravity_along(self, theta: float) -> float:
        """Gravity's pull backward along the heading ``theta`` [rad] [m/s^2]."""
        return self.g_slope * math.cos(theta - self.uphill)

    def _segment(self, position: float) -> int:
        return int(math.floor(position / self.spec.bump_spacing)) % 4096

    def _contact(self, side: str, w: float, theta: float, dt: float) -> float:
        spec = self.spec
        g_along = self.gravity_along(theta)
        if self._wheel[side] is not None:
            self.max_wheel_acceleration = max(self.max_wheel_acceleration,
                                              abs(w - self._wheel[side]) / dt)
        self._wheel[side] = w
        prev = self._rolling[side]
        prev = w if prev is None else prev
        traction = (w - prev) / dt + g_along  # what the contact must transmit to roll
        if abs(traction) <= self.limit:
            r = w
        else:  # sliding: friction saturated, the contact speed lags the wheel
            traction = math.copysign(self.limit, traction)
            r = prev + (traction - g_along) * dt
            if (w - r) * (w - prev) <= 0.0:
                r = w  # caught up within the step
            self.sliding_time += dt
        self._rolling[side] = r
        c = r
        if spec.creep:
            c -= spec.creep * abs(r) * traction / self.limit
        if spec.radius_noise:
            self._travel[side] += c * dt
            c *= 1.0 + self._radius_err[side][self._segment(self._travel[side])]
        self.max_slip_speed = max(self.max_slip_speed, abs(w - c))
        return c

    def ground_speeds(self, v_left: float, v_right: float, pose: np.ndarray,
                      dt: float) -> tuple[float, float]:
        """Contact speeds [m/s] of both wheels: friction-limited rolling, creep, radius."""
        theta = float(pose[2])
        return (self._contact('left', v_left, theta, dt),
                self._contact('right', v_right, theta, dt))

    def load_acceleration(self, side: str, pose: np.ndarray, wheel_speed: float,
                          wheel_position: float = 0.0) -> float:
        """Slope along the heading, rolling resistance and bumps [m/s^2] (see the base).

        ``wheel_position`` is the wheel's travel along its track [m] (for the bumps).
        """
        spec = self.spec
        load = self.gravity_along(float(pose[2]))
        if spec.rolling_resistance and abs(wheel_speed) > 1e-3:
            load += math.copysign(spec.rolling_resistance * GRAVITY, wheel_speed)
        if spec.bump_load:
            seg = self._segment(wheel_position)
            into = wheel_position - math.floor(wheel_position / spec.bump_spacing) * \
                spec.bump_spacing
            if self._bump_at[side][seg] and into < spec.bump_length:
                # height profile up then down: the load is its slope, whichever way it rolls
                load += spec.bump_load if into < 0.5 * spec.bump_length else -spec.bump_load
        return load
