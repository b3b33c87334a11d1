"""Tests of rmpc_controller.core.kinematics."""

import math

import numpy as np
import pytest

from rmpc_controller.core import kinematics
from rmpc_controller.core.kinematics import (
    body_twist,
    integrate_arcs,
    integrate_diff_drive,
    integrate_unicycle,
    limit_wheel_acceleration,
    saturate_curvature,
    wheel_speeds,
)

PI = math.pi


def rk4_unicycle(pose, v, omega, dt, steps=2000):
    """Integrate the unicycle with classic RK4 (reference solution)."""

    def f(p):
        return np.array([v * math.cos(p[2]), v * math.sin(p[2]), omega])

    p = np.asarray(pose, dtype=float)
    h = dt / steps
    for _ in range(steps):
        k1 = f(p)
        k2 = f(p + 0.5 * h * k1)
        k3 = f(p + 0.5 * h * k2)
        k4 = f(p + h * k3)
        p = p + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return p


def assert_pose_close(a, b, atol):
    a = np.asarray(a)
    b = np.asarray(b)
    np.testing.assert_allclose(a[..., :2], b[..., :2], rtol=0, atol=atol)
    dth = np.angle(np.exp(1j * (a[..., 2] - b[..., 2])))
    np.testing.assert_allclose(dth, 0.0, rtol=0, atol=atol)


# --- saturate_curvature -------------------------------------------------------------


@pytest.mark.parametrize(
    ('v', 'omega', 'expected'),
    [
        # rho = 1: inside the limits, unchanged.
        (0.5, 0.5, (0.5, 0.5)),
        (-1.0, 2.0, (-1.0, 2.0)),  # exactly on both limits
        (0.0, 0.0, (0.0, 0.0)),
        # rho = |omega| / omega_max = 2.
        (0.5, 4.0, (0.25, 2.0)),
        (0.5, -4.0, (0.25, -2.0)),
        (0.0, 3.0, (0.0, 2.0)),
        # rho = |v| / v_max = 3.
        (3.0, 1.5, (1.0, 0.5)),
        (-3.0, 1.5, (-1.0, 0.5)),
        # both over, omega dominates: rho = max(2, 5) = 5.
        (2.0, 10.0, (0.4, 2.0)),
    ],
)
def test_saturate_curvature_branches(v, omega, expected):
    v_c, omega_c = saturate_curvature(v, omega, v_max=1.0, omega_max=2.0)
    assert isinstance(v_c, float) and isinstance(omega_c, float)
    assert (v_c, omega_c) == pytest.approx(expected, abs=1e-15)


def test_saturate_curvature_vectorised_limits_and_curvature():
    rng = np.random.default_rng(3)
    v = rng.uniform(-4, 4, 1000)
    omega = rng.uniform(-6, 6, 1000)
    v_c, omega_c = saturate_curvature(v, omega, 0.8, 1.5)
    assert v_c.shape == omega_c.shape == (1000,)
    assert np.all(np.abs(v_c) <= 0.8 + 1e-12)
    assert np.all(np.abs(omega_c) <= 1.5 + 1e-12)
    # Curvature preserved: omega_c * v == omega * v_c (same direction in the (v, w) plane).
    np.testing.assert_allclose(omega_c * v, omega * v_c, atol=1e-12)
    assert np.all(np.sign(v_c) == np.sign(v))
    # Every output is on a limit or equal to the input.
    inside = (np.abs(v) <= 0.8) & (np.abs(omega) <= 1.5)
    np.testing.assert_array_equal(v_c[inside], v[inside])
    on_limit = np.isclose(np.abs(v_c), 0.8) | np.isclose(np.abs(omega_c), 1.5)
    assert np.all(on_limit[~inside])


# --- wheel speeds ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ('v', 'omega', 'sep', 'expected'),
    [
        (1.0, 2.0, 0.5, (0.5, 1.5)),
        (1.0, 0.0, 0.4, (1.0, 1.0)),
        (0.0, 1.0, 0.6, (-0.3, 0.3)),  # turn on the spot, counter-clockwise
        (-0.5, -1.0, 0.2, (-0.4, -0.6)),
    ],
)
def test_wheel_speeds_hand_values(v, omega, sep, expected):
    got = wheel_speeds(v, omega, sep)
    assert got == pytest.approx(expected, abs=1e-15)
    assert body_twist(*got, sep) == pytest.approx((v, omega), abs=1e-15)


def test_wheel_speeds_round_trip_vectorised():
    rng = np.random.default_rng(4)
    v, omega = rng.uniform(-2, 2, (2, 30))
    vl, vr = wheel_speeds(v, omega, 0.45)
    v2, omega2 = body_twist(vl, vr, 0.45)
    np.testing.assert_allclose(v2, v, atol=1e-14)
    np.testing.assert_allclose(omega2, omega, atol=1e-14)


# --- limit_wheel_acceleration ---------------------------------------------------------


@pytest.mark.parametrize(
    ('target', 'previous', 'expected'),
    [
        # Reachable (largest change 0.4 <= 1.0 * 0.5): target returned.
        ((0.4, 0.2), (0.0, 0.0), (0.4, 0.2)),
        ((0.5, -0.5), (0.0, 0.0), (0.5, -0.5)),  # exactly the step
        # From rest: both changes scaled by 0.5 / 2 = 0.25, ratio (curvature) kept.
        ((1.0, 2.0), (0.0, 0.0), (0.25, 0.5)),
        # Deceleration toward a stop, right wheel limits: scale 0.5 / 1.5.
        ((0.0, 0.0), (1.0, 1.5), (1.0 - 1.0 / 3.0, 1.0)),
        # Same curvature at another speed: stays on the ray (ratio 2).
        ((1.0, 2.0), (0.2, 0.4), (0.45, 0.9)),
    ],
)
def test_limit_wheel_acceleration_cases(target, previous, expected):
    got = limit_wheel_acceleration(target, previous, a_max=1.0, dt=0.5)
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_limit_wheel_acceleration_bound_and_direction_vectorised():
    rng = np.random.default_rng(5)
    target = rng.uniform(-2, 2, (200, 2))
    previous = rng.uniform(-2, 2, (200, 2))
    got = limit_wheel_acceleration(target, previous, a_max=2.0, dt=0.1)
    assert got.shape == (200, 2)
    change = got - previous
    assert np.all(np.abs(change) <= 0.2 + 1e-12)
    # The change is parallel to (target - previous), pointing the same way.
    delta = target - previous
    cross = change[:, 0] * delta[:, 1] - change[:, 1] * delta[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-12)
    assert np.all(np.sum(change * delta, axis=-1) >= 0.0)


def test_limit_wheel_acceleration_converges_from_rest_keeping_curvature():
    speeds = np.zeros(2)
    target = np.array([0.3, 0.9])
    for _ in range(100):
        speeds = limit_wheel_acceleration(target, speeds, a_max=0.5, dt=0.02)
        assert speeds[1] == pytest.approx(3.0 * speeds[0])
    np.testing.assert_allclose(speeds, target)


# --- integration ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ('pose', 'v', 'omega', 'dt'),
    [
        ((0.0, 0.0, 0.0), 1.0, 0.0, 2.0),
        ((1.0, -2.0, 0.7), 0.5, 0.3, 1.0),
        ((0.0, 0.0, 3.0), 0.8, -1.2, 0.5),
        ((0.0, 0.0, -1.0), -0.4, 2.5, 2.0),  # reversing, more than a quarter turn
        ((0.5, 0.5, 0.0), 0.0, 1.0, 1.0),  # on the spot
        ((0.0, 0.0, 1.0), 1.0, 1e-9, 1.0),  # series branch
        ((0.0, 0.0, 1.0), 1.0, 5e-4, 1.0),  # series branch, near its edge
        ((0.0, 0.0, 1.0), 1.0, 2e-3, 1.0),  # closed form, just past the edge
    ],
)
def test_integrate_unicycle_matches_rk4(pose, v, omega, dt):
    exact = integrate_unicycle(pose, v, omega, dt)
    assert exact.shape == (3,)
    assert_pose_close(exact, rk4_unicycle(pose, v, omega, dt), atol=1e-10)


@pytest.mark.parametrize('omega', [0.0, 1e-15, -1e-12, 1e-8, -1e-6, 9.99e-4, -1.001e-3])
def test_integrate_unicycle_small_omega_limit(omega):
    pose = np.array([1.0, 2.0, 0.4])
    v, dt = 0.7, 1.0
    got = integrate_unicycle(pose, v, omega, dt)
    assert np.all(np.isfinite(got))
    assert_pose_close(got, rk4_unicycle(pose, v, omega, dt, steps=200), atol=1e-13)
    # As omega -> 0 the arc tends to the straight line; its sagitta is |omega| v dt^2 / 2.
    line = pose + [v * dt * math.cos(0.4), v * dt * math.sin(0.4), omega * dt]
    assert_pose_close(got, line, atol=0.5 * abs(omega) * v * dt * dt + 1e-15)


def test_arc_factors_continuous_at_series_threshold():
    edge = kinematics._SERIES_THRESHOLD
    phi = np.array([edge * (1 - 1e-9), edge * (1 + 1e-9)])
    s_fac, c_fac = kinematics._arc_factors(phi)
    assert s_fac[0] == pytest.approx(s_fac[1], abs=1e-15)
    assert c_fac[0] == pytest.approx(c_fac[1], rel=1e-8)
    s_neg, c_neg = kinematics._arc_factors(-phi)
    np.testing.assert_allclose(s_neg, s_fac)
    np.testing.assert_allclose(c_neg, -c_fac)


def test_integrate_unicycle_full_circle_returns_to_start():
    pose = np.array([0.3, -0.2, 1.1])
    got = integrate_unicycle(pose, 0.5, 2 * PI / 4.0, 4.0)
    assert_pose_close(got, pose, atol=1e-12)


def test_integrate_unicycle_wraps_heading_and_is_vectorised():
    poses = np.array([[0.0, 0.0, 3.0], [1.0, 1.0, -3.0], [0.0, 0.0, 0.0]])
    v = np.array([0.1, 0.2, 0.3])
    omega = np.array([1.0, -1.0, 0.0])
    got = integrate_unicycle(poses, v, omega, 0.5)
    assert got.shape == (3, 3)
    assert np.all(got[:, 2] > -PI) and np.all(got[:, 2] <= PI)
    for i in range(3):
        assert_pose_close(got[i], integrate_unicycle(poses[i], v[i], omega[i], 0.5), 1e-15)
    np.testing.assert_allclose(integrate_unicycle(poses, 1.0, 1.0, 0.0), poses)


@pytest.mark.parametrize(
    ('v', 'omega'),
    [(0.5, 0.0), (0.4, 0.8), (-0.3, 1.7), (0.0, -2.0), (0.6, 1e-7)],
)
def test_diff_drive_odometry_matches_unicycle(v, omega):
    sep, dt = 0.42, 0.8
    pose = np.array([1.0, -0.5, 2.9])
    vl, vr = wheel_speeds(v, omega, sep)
    odo = integrate_diff_drive(pose, vl * dt, vr * dt, sep)
    assert_pose_close(odo, integrate_unicycle(pose, v, omega, dt), atol=1e-13)


def test_diff_drive_odometry_many_small_steps_equals_one_arc():
    sep = 0.5
    pose = np.zeros(3)
    for _ in range(1000):
        pose = integrate_diff_drive(pose, 0.001, 0.002, sep)
    one = integrate_diff_drive(np.zeros(3), 1.0, 2.0, sep)
    assert_pose_close(pose, one, atol=1e-12)


# --- validation -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ('call', 'match'),
    [
        (lambda: saturate_curvature(1.0, 1.0, 0.0, 1.0), r'v_max must be > 0, got 0\.0'),
        (lambda: saturate_curvature(1.0, 1.0, 1.0, -2.0), r'omega_max must be > 0, got -2\.0'),
        (lambda: saturate_curvature(np.nan, 1.0, 1.0, 1.0), r'^v must be finite, got nan'),
        (lambda: saturate_curvature(1.0, [0.0, np.inf], 1.0, 1.0), r'omega must be finite'),
        (lambda: saturate_curvature(1.0, 1.0, np.inf, 1.0), r'v_max must be finite'),
        (lambda: wheel_speeds(1.0, 1.0, 0.0), r'wheel_separation must be > 0'),
        (lambda: wheel_speeds(np.nan, 1.0, 0.5), r'^v must be finite'),
        (lambda: body_twist(1.0, 1.0, -0.1), r'wheel_separation must be > 0'),
        (lambda: body_twist(1.0, np.nan, 0.5), r'v_right must be finite'),
        (lambda: limit_wheel_acceleration((1, 1), (0, 0), 0.0, 0.1), r'a_max must be > 0'),
        (lambda: limit_wheel_acceleration((1, 1), (0, 0), 1.0, 0.0), r'dt must be > 0'),
        (lambda: limit_wheel_acceleration((1, 1, 1), (0, 0), 1.0, 0.1), r'target must have'),
        (lambda: limit_wheel_acceleration((1, 1), (0, np.nan), 1.0, 0.1), r'previous must be'),
        (lambda: integrate_unicycle((0, 0, 0), 1.0, 1.0, -0.1), r'dt must be >= 0, got -0\.1'),
        (lambda: integrate_unicycle((0, 0), 1.0, 1.0, 0.1), r'pose must have shape'),
        (lambda: integrate_unicycle((0, 0, np.nan), 1.0, 1.0, 0.1), r'pose must be finite'),
        (lambda: integrate_unicycle((0, 0, 0), np.inf, 1.0, 0.1), r'^v must be finite'),
        (lambda: integrate_unicycle((0, 0, 0), 1.0, np.nan, 0.1), r'omega must be finite'),
        (lambda: integrate_diff_drive((0, 0, 0), 0.1, 0.1, 0.0), r'wheel_separation must be'),
        (lambda: integrate_diff_drive((0, 0, 0), np.nan, 0.1, 0.5), r'd_left must be finite'),
        (lambda: integrate_diff_drive((0, 0, 0), 0.1, np.inf, 0.5), r'd_right must be finite'),
    ],
)
def test_validation(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_integrate_arcs_is_integrate_unicycle_arc_after_arc():
    rng = np.random.default_rng(5)
    for _ in range(200):
        pose = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
        n = int(rng.integers(1, 6))
        # turn rates from none, through the series' range (|phi| < 1e-3), to full turns
        arcs = [(float(rng.uniform(-0.5, 0.5)),
                 float(rng.choice([0.0, 1e-4, -3e-3, rng.uniform(-8, 8)])),
                 float(rng.uniform(0.0, 0.4))) for _ in range(n)]
        want = pose
        for v, w, dt in arcs:
            want = integrate_unicycle(want, v, w, dt)
        got = integrate_arcs(pose, arcs)
        np.testing.assert_allclose(got[:2], want[:2], atol=1e-12)
        assert abs(np.angle(np.exp(1j * (got[2] - want[2])))) < 1e-12
        assert -np.pi < got[2] <= np.pi
    np.testing.assert_array_equal(integrate_arcs([1.0, 2.0, 0.5], []), [1.0, 2.0, 0.5])
    for bad in [(np.nan, 0.0, 0.1), (0.1, np.inf, 0.1), (0.1, 0.0, -0.1)]:
        with pytest.raises(ValueError, match='arc'):
            integrate_arcs([0.0, 0.0, 0.0], [bad])
