"""Rough concrete: bumps of a height in millimetres that a wheel climbs with its motor.

The wheel runs in a simulated drive (:class:`DriveSim`, the velocity loop and torque limit of
``rmpc_demo``) with Rob2's motor, loaded by :class:`Road` at its position and speed.
"""

import math
import uuid

import can
import canopen
import numpy as np
import pytest

from rmpc_controller.core.kinematics import counts_per_metre
from rmpc_controller.drive.cia402 import State
from rmpc_controller.sim.drive_sim import DriveSim
from rmpc_controller.sim.plant import GRAVITY, Road, RoadSpec, UnicyclePlant, motor_acceleration
from rmpc_controller.tools import scenarios as scen

DATA = scen.load()
ROUGH = DATA['roads']['rough_concrete']
ROB2 = DATA['robots']['rob2']
CPM = counts_per_metre(ROB2.encoder_lines, ROB2.gear_ratio, ROB2.wheel_radius)
PEAK = motor_acceleration(DATA['motor'], ROB2.mass, ROB2.gear_ratio, ROB2.wheel_radius)
TURN_WHEEL_SPEED = 0.5 * ROB2.wheel_separation / 2   # omega 0.5 on the spot: 0.1125 m/s
DT = 0.01   # the CAN cycle


@pytest.fixture
def drives():
    """Make enabled simulated drives: velocity mode, the bridge's a_max ramps, Rob2's torque."""
    bus = can.Bus(interface='virtual', channel=f'road-{uuid.uuid4().hex[:8]}')
    network = canopen.Network(bus)
    network.connect()
    made = []

    def make(node_id: int) -> DriveSim:
        d = DriveSim(network, node_id, own_clock=False, rated_acceleration=PEAK * CPM)
        for index in (0x6083, 0x6084):
            d.node.sdo[index].raw = int(ROB2.a_max * CPM)
        d.state, d.controlword, d.mode_display = State.OPERATION_ENABLED, 0x0F, 3
        made.append(d)
        return d
    yield make
    for d in made:
        d.close()
    network.disconnect()
    bus.shutdown()


def _hook(drive: DriveSim, road: Road, side: str, sign: int = 1) -> None:
    drive.load_acceleration = lambda d: sign * CPM * road.load_acceleration(
        side, np.zeros(3), sign * d.velocity / CPM, sign * d.position / CPM)


def _run(drive: DriveSim, targets) -> tuple[np.ndarray, np.ndarray]:
    """Step the drive through wheel speed commands [m/s]; (speeds, positions) [m/s, m]."""
    v, x = [], []
    for target in targets:
        drive.target_velocity = int(round(target * CPM))
        drive.step(DT)
        v.append(drive.velocity / CPM)
        x.append(drive.position / CPM)
    return np.array(v), np.array(x)


def _steepest(road: Road, side: str = 'left', within: float = 5.0) -> float:
    """Track position [m] where the bump load of a standing wheel is largest."""
    x = np.arange(0.0, within, 0.0005)
    return float(x[np.argmax([road.bump(side, p)[1] for p in x])])


def test_the_bump_is_a_wheel_rolling_over_a_ridge_of_millimetres():
    road = Road(ROUGH, seed=3, wheel_radius=ROB2.wheel_radius)
    x = np.arange(0.0, 10.0, 0.001)
    y, slope, curv = np.array([road.bump('left', p) for p in x]).T
    h = ROUGH.bump_height
    assert 0.002 <= h <= 0.005
    assert 0.9 * h < y.max() <= h   # the tyre rounds the top off a little
    # half of the 10 cm segments hold a bump
    starts = np.flatnonzero((y[1:] > 1e-6) & (y[:-1] <= 1e-6))
    assert 0.3 < len(starts) / 100 < 0.7
    # the rigid wheel on a short ridge gives the classic step-climbing ratio
    r = ROB2.wheel_radius
    step = Road(RoadSpec('step', bump_height=h, bump_length=0.002, bump_spacing=0.1,
                         tyre_contact=0.0), seed=3, wheel_radius=r)
    s_step = max(step.bump('left', p)[1] for p in np.arange(0.0, 2.0, 0.0002))
    assert s_step == pytest.approx(math.sqrt(2 * r * h - h * h) / (r - h), rel=0.03)
    # the tyre smooths it; a standing Rob2 wheel can climb (with the rolling resistance)
    assert 0.08 < slope.max() < s_step
    rr = ROUGH.rolling_resistance * GRAVITY
    assert GRAVITY * slope.max() + rr < 0.85 * PEAK
    # load = g y' + y' y'' v^2: a bump gives back what it takes, at any speed
    for v in (0.0, 0.1125, 0.5):
        load = np.array([road.load_acceleration('left', np.zeros(3), v, p) for p in x])
        load -= rr if v else 0.0   # rolling resistance only while rolling
        assert np.max(np.abs(load - GRAVITY * slope - slope * curv * v * v)) < 1e-9
        assert abs(np.mean(load)) < 0.01 * GRAVITY * slope.max()
    kinetic = np.max(slope * curv) * 0.5 ** 2
    assert 0.02 < kinetic < 0.3   # [m/s^2] at 0.5 m/s: small, but there
    # a bigger wheel feels less of the same bump
    big = Road(ROUGH, seed=3, wheel_radius=0.4)
    assert max(big.bump('left', p)[1] for p in x[:2000]) < slope[:2000].max()


def test_rob2_wheel_at_turn_on_the_spot_speed_climbs_from_standing_on_the_steepest_point(
        drives):
    road = Road(ROUGH, seed=1, wheel_radius=ROB2.wheel_radius)
    wheel = drives(1)
    _hook(wheel, road, 'left')
    x0 = _steepest(road)
    wheel.position = x0 * CPM
    v, x = _run(wheel, [TURN_WHEEL_SPEED] * 1000)   # 10 s
    # the bump slows the start (1.77 - 1.35 m/s^2 left to accelerate instead of 1.57) ...
    t_reach = DT * np.argmax(v >= 0.99 * TURN_WHEEL_SPEED)
    assert t_reach > 1.5 * TURN_WHEEL_SPEED / (PEAK - ROUGH.rolling_resistance * GRAVITY)
    assert t_reach < 0.5
    # ... but the wheel gets going, rolls over the next ~10 bumps and never stalls
    assert np.all(np.diff(x) > 0)
    assert x[-1] - x0 > 0.95 * TURN_WHEEL_SPEED * 10.0
    assert v[int(0.5 / DT):].min() > 0.98 * TURN_WHEEL_SPEED


def test_rob2_wheel_at_the_slow_start_of_a_turn_creeps_over_the_bumps(drives):
    road = Road(ROUGH, seed=2, wheel_radius=ROB2.wheel_radius)
    wheel = drives(1)
    _hook(wheel, road, 'left')
    x0 = _steepest(road)
    wheel.position = x0 * CPM
    # the command grows from 0 to the turn's wheel speed in 3 s, then a very slow crawl
    ramp = list(np.linspace(0.0, TURN_WHEEL_SPEED, 300)) + [0.005] * 1500
    v, x = _run(wheel, ramp)
    assert np.all(np.diff(x[5:]) > 0)          # it never stops or rolls back
    lag = np.abs(v[:300] - np.array(ramp[:300]))
    assert lag.max() < 0.01                     # it follows the ramp within 1 cm/s
    crawl = v[400:]
    assert crawl.min() > 0.9 * 0.005 and x[-1] - x[400] > 0.9 * 0.005 * 14.0


def test_a_bump_too_high_for_the_motor_stops_a_standing_wheel_and_a_rolling_one_dips(drives):
    high = RoadSpec('high', rolling_resistance=0.02, bump_height=0.008, bump_spacing=0.1,
                    bump_length=0.03, tyre_contact=0.02)
    road = Road(high, seed=1, wheel_radius=ROB2.wheel_radius)
    x0 = _steepest(road)
    assert GRAVITY * road.bump('left', x0)[1] > PEAK   # beyond the torque limit
    standing = drives(1)
    _hook(standing, road, 'left')
    standing.position = (x0 - 0.02) * CPM   # at the foot of the bump
    _, x = _run(standing, [TURN_WHEEL_SPEED] * 500)
    assert x.max() - (x0 - 0.02) < 0.03        # it never gets over the top
    # a wheel arriving at 0.5 m/s carries its momentum over it, with a dip in its speed
    rolling = drives(2)
    _hook(rolling, road, 'left')
    rolling.position = (x0 - 0.3) * CPM
    rolling.velocity = 0.5 * CPM
    v, x = _run(rolling, [0.5] * 200)
    assert x[-1] > x0 + 0.1 and v.min() < 0.49


def test_rob2_turns_on_the_spot_on_rough_concrete(drives):
    road = Road(ROUGH, seed=4, wheel_radius=ROB2.wheel_radius)
    plant = UnicyclePlant(ROB2.wheel_separation, conditions=road)
    left, right = drives(1), drives(2)
    _hook(left, road, 'left')
    _hook(right, road, 'right')
    theta = []
    for _ in range(int(2 * math.pi / 0.5 / DT)):   # one full turn at omega = 0.5
        for d, target in ((left, -TURN_WHEEL_SPEED), (right, TURN_WHEEL_SPEED)):
            d.target_velocity = int(round(target * CPM))
        dl, dr = left.step(DT), right.step(DT)
        plant.step(dl / CPM / DT, dr / CPM / DT, DT)
        theta.append(plant.omega)
    # both wheels climb their own bumps, the robot keeps turning at 0.5 rad/s
    assert min(theta[50:]) > 0.45 and np.mean(theta) > 0.47
    assert left.position < 0 < right.position


def test_bump_length_must_fit_a_segment_and_wheel_radius_is_checked():
    with pytest.raises(ValueError, match=r'bump_length \(=0.2\) must be at most bump_spacing'):
        RoadSpec('r', bump_height=0.003, bump_length=0.2, bump_spacing=0.1)
    with pytest.raises(ValueError, match=r'bump_height \(=0.1\)'):
        RoadSpec('r', bump_height=0.1)
    with pytest.raises(ValueError, match=r'wheel_radius \(=0.0\)'):
        Road(ROUGH, wheel_radius=0.0)
    flat = Road(DATA['roads']['flat_hard'], wheel_radius=ROB2.wheel_radius)
    assert flat.bump('left', 1.234) == (0.0, 0.0, 0.0)
    assert flat.load_acceleration('left', np.zeros(3), 0.3, 1.234) == 0.0
