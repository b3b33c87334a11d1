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
    bump_height : float
        Height of a bump [m], 0..0.05 (0: no bumps). A bump is a cosine ridge
        ``h (1 - cos(2 pi u / bump_length)) / 2`` that the wheel must climb (see :class:`Road`).
    bump_spacing : float
        Length of the track segments [m]; a bump starts half of them (at random).
    bump_length : float
        Length of one bump along the track [m], at most ``bump_spacing``.
    tyre_contact : float
        Length of the tyre's contact patch [m], 0..0.2, over which the tyre envelops a
        bump: the wheel centre's path over a rigid bump is averaged over this length.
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
    bump_height: float = 0.0
    bump_spacing: float = 0.2
    bump_length: float = 0.03
    tyre_contact: float = 0.02
    radius_noise: float = 0.0

    _RANGES = {'friction': (0.05, 2.0), 'creep': (0.0, 0.5), 'rolling_resistance': (0.0, 0.2),
               'slope_deg': (0.0, 30.0), 'uphill_deg': (-360.0, 360.0),
               'bump_height': (0.0, 0.05), 'bump_spacing': (0.01, 10.0),
               'bump_length': (0.001, 1.0), 'tyre_contact': (0.0, 0.2),
               'radius_noise': (0.0, 0.1)}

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
        if self.bump_length > self.bump_spacing:
            raise ValueError(f'road {self.name}: bump_length (={self.bump_length}) must be at '
                             f'most bump_spacing (={self.bump_spacing})')

    @classmethod
    def keys(cls) -> set[str]:
        """Return the YAML keys of a road."""
        return set(cls._RANGES)


class Road(RoadConditions):
    """A road surface of :class:`RoadSpec` under a robot (see the module docstring).

    The bumps and the radius variation are laid out along each wheel's track (a function of
    the wheel's travel), so they are the same whichever way and however fast it rolls.

    **Bumps.** A wheel of radius r rolling over a ridge z(u) of height h lifts its centre
    along the envelope y(x) = max_u [z(u) + sqrt(r^2 - (x - u)^2)] - r: it touches a short
    bump first on its flank (a step of height h: slope sqrt(2 r h - h^2) / (r - h), the
    classic step-climbing ratio), then rolls over its top.  The tyre envelops the bump over
    its contact length (``tyre_contact``): y is averaged over it, so the slope has no jump.
    The wheel carries its share m of the robot (half: the same share as the motor's
    :func:`motor_acceleration`), and holding the horizontal speed v over the bump takes the
    horizontal force m (g y' + y' y'' v^2) (from the energy m (g y + (y' v)^2 / 2)), i.e.
    the load acceleration g y' + y' y'' v^2: the weight's share times the slope under the
    wheel, and the kinetic term of lifting the mass at speed.  It averages out over a bump
    (what is climbed is given back on the way down) and a standing wheel climbs a bump as
    long as the motor's peak acceleration exceeds g max y' plus the rolling resistance; the
    term y'^2 dv/dt (a few % more effective mass on the flank) is left out.

    Parameters
    ----------
    spec : RoadSpec
        The surface.
    uphill : float
        Direction of steepest ascent in the plant's frame [rad] (the scenario's
        ``uphill_deg`` minus the start heading, as the plant starts at the origin).
    seed : int
        Seed of the bumps and of the radius variation.
    wheel_radius : float
        Radius of the wheels that roll over the bumps [m] (the robot's ``wheel_radius``).
    """

    def __init__(self, spec: RoadSpec, uphill: float = 0.0, seed: int = 0, *,
                 wheel_radius: float) -> None:
        if not (math.isfinite(wheel_radius) and wheel_radius > 0.0):
            raise ValueError(f'wheel_radius (={wheel_radius!r}) must be a finite number > 0')
        self.spec = spec
        self.wheel_radius = float(wheel_radius)
        self.uphill = float(uphill)
        self.g_slope = GRAVITY * math.sin(math.radians(spec.slope_deg))
        self.limit = spec.friction * GRAVITY if spec.friction is not None else math.inf
        rng = np.random.default_rng(seed)
        n = 4096  # track segments of bump_spacing on each side of the start (wrapping)
        self._radius_err = {s: rng.uniform(-1.0, 1.0, n) * spec.radius_noise
                            for s in ('left', 'right')}
        self._bump_at = {s: rng.uniform(0.0, 1.0, n) < 0.5 for s in ('left', 'right')}
        self._bumps = {s: self._bump_track(self._bump_at[s]) for s in ('left', 'right')} \
            if spec.bump_height > 0.0 else None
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

    def _bump_track(self, bump_at: np.ndarray) -> tuple[float, np.ndarray, np.ndarray,
                                                          np.ndarray]:
        """Wheel centre height y, slope y' and curvature y'' along one side's track.

        Sampled every ``dx`` (about 1 mm) over up to 1024 segments (the track wraps).
        """
        spec = self.spec
        per_seg = max(int(math.ceil(spec.bump_spacing / min(1e-3, spec.bump_length / 20))),
                      2)
        dx = spec.bump_spacing / per_seg
        n_seg = int(min(1024, max(8, 2 ** 17 // per_seg)))
        u = dx * np.arange(per_seg)
        ridge = np.where(u <= spec.bump_length, 0.5 * spec.bump_height * (
            1.0 - np.cos(2.0 * math.pi * np.minimum(u / spec.bump_length, 1.0))), 0.0)
        # the rigid wheel: its centre is lifted by the highest point of the profile under it,
        # here for one bump (the ridges are disjoint, so the track's envelope is the highest
        # of the single bumps' envelopes and the flat ground)
        r = self.wheel_radius
        h = min(spec.bump_height, r)
        reach = min(int(math.sqrt(2.0 * r * h - h * h) / dx) + 2, int(r / dx))
        on = np.flatnonzero(ridge > 0.0)
        offsets = np.arange(on[0] - reach, on[-1] + reach + 1)
        gap = dx * (offsets[:, None] - on[None, :])
        lift = ridge[None, on] + np.sqrt(np.maximum(r * r - gap * gap, 0.0)) - r
        single = np.maximum(np.where(np.abs(gap) < r, lift, -np.inf).max(axis=1), 0.0)
        starts = per_seg * np.flatnonzero(bump_at[:n_seg])
        y = np.zeros(n_seg * per_seg)
        index = (starts[:, None] + offsets[None, :]) % y.size
        np.maximum.at(y, index.ravel(), np.broadcast_to(single, index.shape).ravel())
        # the tyre envelops the bump over its contact length (moving average, wrapping)
        m = 2 * int(round(0.5 * spec.tyre_contact / dx)) + 1
        if m > 1:
            pad = m // 2
            c = np.cumsum(np.concatenate([[0.0], y[-pad:], y, y[:pad]]))
            y = (c[m:] - c[:-m]) / m
        slope = (np.roll(y, -1) - np.roll(y, 1)) / (2.0 * dx)
        curvature = (np.roll(y, -1) - 2.0 * y + np.roll(y, 1)) / (dx * dx)
        return dx, y, slope, curvature

    def bump(self, side: str, wheel_position: float) -> tuple[float, float, float]:
        """Wheel centre height [m], its slope and curvature [1/m] at a wheel's travel [m].

        All 0 on a road without bumps; linear between the samples of the track.
        """
        if self._bumps is None:
            return 0.0, 0.0, 0.0
        dx, y, slope, curvature = self._bumps[side]
        x = wheel_position / dx
        i = math.floor(x)
        f = x - i
        n = len(y)
        i0, i1 = i % n, (i + 1) % n
        return (y[i0] + f * (y[i1] - y[i0]), slope[i0] + f * (slope[i1] - slope[i0]),
                curvature[i0] + f * (curvature[i1] - curvature[i0]))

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

        ``wheel_position`` is the wheel's travel along its track [m] (for the bumps, see the
        class docstring: g y' + y' y'' v^2 at the wheel's position and speed).
        """
        spec = self.spec
        load = self.gravity_along(float(pose[2]))
        if spec.rolling_resistance and abs(wheel_speed) > 1e-3:
            load += math.copysign(spec.rolling_resistance * GRAVITY, wheel_speed)
        if self._bumps is not None:
            # weight share times the slope under the wheel, and lifting the mass at speed
            _, slope, curvature = self.bump(side, wheel_position)
            load += GRAVITY * slope + slope * curvature * wheel_speed * wheel_speed
        return load
