"""rmpc_demo: the full stack in one process, and the road / payload model of the plant.

The full stack is the controller, the CAN bridge, the simulated drives and the recorder.
"""

import json
import math

import pytest

from rmpc_controller.core import metrics
from rmpc_controller.io.bagio import open_any
from rmpc_controller.sim.plant import GRAVITY, MotorSpec, Road, RoadSpec, motor_acceleration
from rmpc_controller.tools import demo
from rmpc_controller.tools import scenarios as scen

#: the wheel radius of the shipped robots
R = scen.load()['robots']['rob1'].wheel_radius

EXPECTED_TOPICS = {'/goal_pose', '/odom', '/cmd_vel', '/rmpc_node/debug',
                   '/rmpc_node/predicted_path', '/joint_states', '/diagnostics',
                   '/rmpc_drive_sim/ground_truth'}


@pytest.mark.slow
@pytest.mark.alone
def test_short_full_stack_run_reaches_the_goal_and_leaves_bag_png_summary(tmp_path,
                                                                          relaxed_heartbeats):
    out = tmp_path / 'run'
    s = demo.run('fig7', start=(1.0, 0.5, 0.3), goal=(0.2, -0.1, 0.1), duration=25.0,
                 out=out, progress=False, hold_time=0.5)
    assert s['status'] == 'goal reached and held', s
    assert s['final_position_error_m'] <= 0.1 and s['final_heading_error_rad'] <= 0.1
    assert s['final_position_error_odom_m'] <= 0.05 + 0.01
    assert s['faults']['bridge'] == []
    assert s['can_frames']['sync_tx'] > 100 and s['can_frames']['rx_frames'] > 100
    assert s['max_abs_v'] <= 0.5 + 1e-9 and s['max_abs_omega'] <= 0.5 + 1e-9
    assert 0 < s['tick_time_ms_p50'] <= s['tick_time_ms_p99']
    # the PDNN solved every tick's QPs (with polishing it may need 0 network steps)
    assert s['controller']['ticks'] > 10 and s['solve_time_ms_p50'] > 0
    assert s['controller']['not_converged'] == 0
    summary = json.loads((out / 'summary.json').read_text())
    for key in ('settle_time_s', 'final_position_error_m', 'final_heading_error_rad',
                'settle_time_odom_s', 'final_position_error_odom_m',
                'final_heading_error_odom_rad', 'max_abs_v', 'max_abs_omega',
                'max_wheel_acceleration', 'tick_time_ms_p50', 'tick_time_ms_p99',
                'pdnn_iterations_max', 'can_frames', 'faults'):
        assert key in summary
    assert (out / 'fig7.png').stat().st_size > 10000
    # the bag opens with rosbags and holds the run's topics with consistent counts
    reader = open_any(out / 'bag')
    try:
        assert not reader.repaired
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert EXPECTED_TOPICS <= set(counts)
        read = {}
        for conn, _, _ in reader.messages():
            read[conn.topic] = read.get(conn.topic, 0) + 1
    finally:
        reader.close()
    assert read == {t: n for t, n in counts.items() if n}
    assert counts['/goal_pose'] == 1
    ticks = s['controller']['ticks']
    assert counts['/rmpc_node/debug'] == ticks
    assert ticks <= counts['/cmd_vel'] <= ticks + 2  # + the stop at the goal
    # the bridge publishes odometry once per CAN cycle; the recorder starts a bit later
    assert 0.8 * s['can_frames']['cycles'] < counts['/odom'] <= s['can_frames']['cycles']


def test_unknown_scenario_and_bad_poses_are_rejected(tmp_path):
    assert demo.main(['--scenario', 'fig5', '--out', str(tmp_path / 'x')]) == 2
    with pytest.raises(SystemExit):
        demo.main(['--duration', '-1'])


def test_demo_functions_are_short_and_read_the_nodes_through_their_public_api():
    import ast
    import inspect
    import re
    src = inspect.getsource(demo)
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            lines = node.end_lineno - node.lineno + 1
            if ast.get_docstring(node):
                doc = node.body[0]
                lines -= doc.end_lineno - doc.lineno + 1
            assert lines < 80, f'demo.{node.name} has {lines} lines'
    # no reaching through a node into its internals (sim.sim.plant, bridge.base, ctrl._x)
    assert not re.search(r'\bsim\.sim\b|\bbridge\.base\b|\bctrl\._', src)


def test_settle_time_is_the_last_entry_into_the_box():
    import numpy as np
    t = np.arange(5.0)
    err = np.array([[1, 0, 0], [0.01, 0, 0], [0.2, 0, 0], [0.01, 0, 0.01], [0, 0, 0]], float)
    assert metrics.settle_time(t, err) == 3.0
    assert metrics.settle_time(t, err[::-1]) is None


# ---------------------------------------------------------------- road and payload


def _drive_straight(road: Road, accel: float, seconds: float, dt: float = 0.01):
    """Wheel speeds ramping at ``accel`` to 0.5 m/s; return (wheel travel, ground travel)."""
    import numpy as np
    w = g = 0.0
    pose = np.zeros(3)
    v = 0.0
    for _ in range(int(seconds / dt)):
        v = min(0.5, v + accel * dt)
        gl, gr = road.ground_speeds(v, v, pose, dt)
        w += v * dt
        g += 0.5 * (gl + gr) * dt
    return w, g


def test_tile_slips_flat_hard_does_not():
    data = scen.load()
    roads = data['roads']
    assert {'ceramic_tile', 'flat_hard', 'rough_concrete', 'slope_10deg'} <= set(roads)
    w, g = _drive_straight(Road(roads['flat_hard'], wheel_radius=R), 5.0, 2.0)
    assert g == pytest.approx(w)
    tile = Road(roads['ceramic_tile'], wheel_radius=R)
    w, g = _drive_straight(tile, 5.0, 2.0)   # 5 m/s^2 > friction 0.2 g: slides
    assert g < w and tile.sliding_time > 0
    gentle = Road(roads['ceramic_tile'], wheel_radius=R)
    w2, g2 = _drive_straight(gentle, 1.0, 2.0)   # below the friction limit: creep only
    assert gentle.sliding_time == 0 and w2 - g2 < w - g


def test_slope_loads_the_motors_along_the_heading_and_payload_matters():
    import numpy as np
    data = scen.load()
    slope = Road(data['roads']['slope_10deg'], uphill=0.0, wheel_radius=R)
    g10 = GRAVITY * math.sin(math.radians(10.0))
    up = slope.load_acceleration('left', np.array([0, 0, 0.0]), 0.0)
    across = slope.load_acceleration('left', np.array([0, 0, math.pi / 2]), 0.0)
    down = slope.load_acceleration('left', np.array([0, 0, math.pi]), 0.0)
    assert up == pytest.approx(g10) and across == pytest.approx(0.0, abs=1e-9)
    assert down == pytest.approx(-g10)
    motor, rob1, rob2 = data['motor'], data['robots']['rob1'], data['robots']['rob2']
    a1 = motor_acceleration(motor, rob1.mass, rob1.gear_ratio, rob1.wheel_radius)
    a2 = motor_acceleration(motor, rob2.mass, rob2.gear_ratio, rob2.wheel_radius)
    assert a1 / a2 == pytest.approx(121.0 / 85.0)
    assert a2 < a1 < data['robots']['rob1'].a_max   # the torque limit bites before a_max
    assert a1 > g10   # Rob1 climbs the 10 deg slope
    assert isinstance(motor, MotorSpec)


# rough concrete's bumps (a wheel climbing them in a simulated drive): test_road.py


@pytest.mark.parametrize('bad, match', [
    ({'friction': 0.0}, r'friction \(=0.0\) must be a number in'),
    ({'creep': 0.1}, r'creep \(=0.1\) needs a friction'),
    ({'slope_deg': 45}, r'slope_deg \(=45\)'),
])
def test_road_spec_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        RoadSpec('r', **bad)


@pytest.mark.parametrize('text, match', [
    ('roads: {tile: {grip: 1}}\n', r"road tile: unknown key\(s\) \['grip'\]"),
    ('motor: {volts: 24}\n', r"motor: unknown key\(s\) \['volts'\]"),
    ('roads: {tile: {friction: -1}}\n', r'friction \(=-1\)'),
])
def test_bad_roads_and_motor_in_scenarios_yaml(tmp_path, text, match):
    base = ('robots: {rob1: {mass: 1}}\nscenarios: {}\nrandom_starts: '
            '{robot: rob1, xy_max: 1}\n')
    path = tmp_path / 'scenarios.yaml'
    path.write_text(base + text)
    with pytest.raises(scen.ConfigError, match=match):
        scen.load(path)


def test_scenario_road_must_exist_and_payload_adds_mass(tmp_path):
    base = ('robots: {rob1: {mass: 80}}\nroads: {flat: {}}\nrandom_starts: '
            '{robot: rob1, xy_max: 1}\nscenarios: {s: {robot: rob1, '
            'start: [0, 0, 0], paper: {lambda: 1, alpha: 1}, ')
    path = tmp_path / 'scenarios.yaml'
    path.write_text(base + 'road: ice}}\n')
    with pytest.raises(scen.ConfigError, match=r"road \(='ice'\) must be one of \['flat'\]"):
        scen.load(path)
    path.write_text(base + 'road: flat, payload: 20}}\n')
    assert scen.load(path)['scenarios']['s'].mass == 100.0
    path.write_text(base + 'road: flat, payload: -5}}\n')
    with pytest.raises(scen.ConfigError, match=r'payload \(=-5\)'):
        scen.load(path)
