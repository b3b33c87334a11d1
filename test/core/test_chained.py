"""Tests of rmpc_controller.core.chained: wrap, pose error, chained coordinates."""

import math

import numpy as np
import pytest

from rmpc_controller.core.chained import (
    chained_to_unicycle,
    from_chained,
    pose_error,
    to_chained,
    unicycle_to_chained,
    wrap_angle,
)
from rmpc_controller.core.kinematics import integrate_unicycle

PI = math.pi


@pytest.mark.parametrize(
    ('angle', 'expected'),
    [
        (0.0, 0.0),
        (PI, PI),
        (-PI, PI),
        (3 * PI, PI),
        (-3 * PI, PI),
        (2 * PI, 0.0),
        (-2 * PI, 0.0),
        (PI / 2, PI / 2),
        (-PI / 2, -PI / 2),
        (PI + 0.1, -PI + 0.1),
        (-PI - 0.1, PI - 0.1),
        (-1e-20, -1e-20),
        (7.0, 7.0 - 2 * PI),
    ],
)
def test_wrap_angle_values(angle, expected):
    got = wrap_angle(angle)
    assert isinstance(got, float)
    assert got == pytest.approx(expected, abs=1e-12)
    assert -PI < got <= PI


def test_wrap_angle_array_range_and_equivalence():
    a = np.linspace(-50.0, 50.0, 10001)
    w = wrap_angle(a)
    assert w.shape == a.shape
    assert np.all(w > -PI) and np.all(w <= PI)
    # Same angle: the difference is a multiple of 2 pi.
    k = (a - w) / (2 * PI)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


def test_wrap_angle_keeps_shape_of_2d_input():
    a = np.array([[PI, -PI], [3 * PI, 0.5]])
    np.testing.assert_allclose(wrap_angle(a), [[PI, PI], [PI, 0.5]], atol=1e-12)


@pytest.mark.parametrize(
    ('pose', 'goal', 'expected'),
    [
        # Goal faces world +y: one metre further along world +y is one metre ahead.
        ((1.0, 3.0, PI / 2 + 0.3), (1.0, 2.0, PI / 2), (1.0, 0.0, 0.3)),
        # One metre along world -x is one metre to the goal's left.
        ((0.0, 2.0, PI), (1.0, 2.0, PI / 2), (0.0, 1.0, PI / 2)),
        # Goal at 45 degrees, robot at the world origin facing world +x.
        (
            (0.0, 0.0, 0.0),
            (1.0, 1.0, PI / 4),
            (-math.sqrt(2.0), 0.0, -PI / 4),
        ),
        # Heading error is wrapped: -3 - 3 = -6 rad -> 2 pi - 6.
        ((0.0, 0.0, -3.0), (0.0, 0.0, 3.0), (0.0, 0.0, 2 * PI - 6.0)),
        # Identity.
        ((2.0, -1.0, 0.7), (2.0, -1.0, 0.7), (0.0, 0.0, 0.0)),
    ],
)
def test_pose_error_hand_examples(pose, goal, expected):
    np.testing.assert_allclose(pose_error(pose, goal), expected, atol=1e-12)


def test_pose_error_vectorised_matches_loop():
    rng = np.random.default_rng(1)
    poses = rng.uniform(-3, 3, size=(20, 3))
    goal = np.array([0.5, -1.0, 2.5])
    batch = pose_error(poses, goal)
    assert batch.shape == (20, 3)
    for p, e in zip(poses, batch):
        np.testing.assert_allclose(pose_error(p, goal), e, atol=1e-12)
    # Leading dims broadcast between pose and goal too.
    goals = rng.uniform(-3, 3, size=(4, 1, 3))
    assert pose_error(poses[None, :5], goals).shape == (4, 5, 3)


def test_pose_error_is_inverse_of_goal_frame_transform():
    goal = np.array([1.0, 2.0, -2.0])
    err = np.array([0.3, -0.4, 0.2])
    c, s = math.cos(goal[2]), math.sin(goal[2])
    world = np.array(
        [
            goal[0] + c * err[0] - s * err[1],
            goal[1] + s * err[0] + c * err[1],
            goal[2] + err[2],
        ]
    )
    np.testing.assert_allclose(pose_error(world, goal), err, atol=1e-12)


def test_to_chained_hand_example():
    # theta = pi/2 at (1, 0): xi1 = x sin - y cos = 1, xi2 = x cos + y sin = 0.
    np.testing.assert_allclose(to_chained([1.0, 0.0, PI / 2]), [PI / 2, 1.0, 0.0], atol=1e-12)
    # theta = 0: xi1 = -y, xi2 = x.
    np.testing.assert_allclose(to_chained([2.0, 3.0, 0.0]), [0.0, -3.0, 2.0], atol=1e-12)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_chained_round_trips(seed):
    rng = np.random.default_rng(seed)
    err = rng.uniform([-5, -5, -PI], [5, 5, PI], size=(50, 3))
    chi = to_chained(err)
    assert chi.shape == (50, 3)
    np.testing.assert_allclose(from_chained(chi), err, atol=1e-12)
    chi2 = rng.uniform(-3, 3, size=(7, 2, 3))
    np.testing.assert_allclose(to_chained(from_chained(chi2)), chi2, atol=1e-12)


@pytest.mark.parametrize(
    ('v', 'omega', 'xi1'),
    [(0.5, 0.2, 1.0), (-0.3, 1.5, -0.7), (0.0, 0.0, 3.0), (1.0, -2.0, 0.0)],
)
def test_unicycle_chained_input_round_trip(v, omega, xi1):
    u1, u2 = unicycle_to_chained(v, omega, xi1)
    assert u1 == pytest.approx(omega)
    assert u2 == pytest.approx(v - omega * xi1)
    v2, omega2 = chained_to_unicycle(u1, u2, xi1)
    assert isinstance(v2, float) and isinstance(omega2, float)
    assert v2 == pytest.approx(v, abs=1e-15)
    assert omega2 == pytest.approx(omega, abs=1e-15)


def test_input_maps_vectorised():
    u1 = np.array([0.1, -0.2, 0.3])
    v, omega = chained_to_unicycle(u1, 0.5, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(v, [0.6, 0.1, 1.4])
    np.testing.assert_allclose(omega, u1)


@pytest.mark.parametrize(
    ('start', 'goal', 'v_of_t', 'omega_of_t'),
    [
        ((0.5, -0.3, 0.2), (0.0, 0.0, 0.0), lambda t: 0.4, lambda t: 0.3),
        ((2.0, 1.0, -1.0), (1.0, -0.5, 0.8), lambda t: -0.3, lambda t: 0.0),
        (
            (-1.0, 0.5, 2.5),
            (0.3, 0.2, -2.0),
            lambda t: 0.5 + 0.3 * math.sin(2 * t),
            lambda t: 0.8 * math.cos(t),
        ),
    ],
)
def test_chained_coordinates_follow_chained_dynamics(start, goal, v_of_t, omega_of_t):
    """Differentiate the chained coordinates along a unicycle path (paper eq. 3).

    Inputs are held constant over windows of two steps; the central difference at
    each window's midpoint is compared with x1' = u1, xi1' = u1 xi2, xi2' = u2, where
    u1 = omega and u2 = v - omega xi1.
    """
    h = 1e-3
    windows = 400
    pose = np.asarray(start, dtype=float)
    poses = [pose]
    inputs = []
    for j in range(windows):
        v, omega = v_of_t(2 * j * h), omega_of_t(2 * j * h)
        inputs.append((v, omega))
        for _ in range(2):
            pose = integrate_unicycle(pose, v, omega, h)
            poses.append(pose)
    chi = to_chained(pose_error(np.array(poses), goal))
    chi[:, 0] = np.unwrap(chi[:, 0])
    v, omega = np.array(inputs).T
    mid = chi[1::2]
    deriv = (chi[2::2] - chi[0:-1:2]) / (2 * h)
    u1 = omega
    u2 = v - omega * mid[:, 1]
    np.testing.assert_allclose(deriv[:, 0], u1, atol=1e-6)
    np.testing.assert_allclose(deriv[:, 1], u1 * mid[:, 2], atol=1e-6)
    np.testing.assert_allclose(deriv[:, 2], u2, atol=1e-6)
    # And the inverse map recovers the unicycle twist from (u1, u2).
    v_back, omega_back = chained_to_unicycle(u1, u2, mid[:, 1])
    np.testing.assert_allclose(v_back, v, atol=1e-12)
    np.testing.assert_allclose(omega_back, omega, atol=1e-12)


@pytest.mark.parametrize(
    ('call', 'match'),
    [
        (lambda: wrap_angle(float('nan')), r'^a must be finite, got nan$'),
        (lambda: wrap_angle([0.0, math.inf]), r'a must be finite, got inf at index \(1,\)'),
        (lambda: pose_error([0.0, np.nan, 0.0], [0, 0, 0]), r'pose must be finite, got nan'),
        (lambda: pose_error([0, 0, 0], [0, 0, -np.inf]), r'goal must be finite, got -inf'),
        (lambda: pose_error([0, 0], [0, 0, 0]), r'pose must have shape \(\.\.\., 3\)'),
        (lambda: pose_error([0, 0, 0], 1.0), r'goal must have shape \(\.\.\., 3\)'),
        (lambda: to_chained([[0, 0, 0], [1, np.nan, 0]]), r'err must be finite.*index \(1, 1\)'),
        (lambda: to_chained(['a', 'b', 'c']), r'err must be numeric'),
        (lambda: from_chained([np.inf, 0, 0]), r'chi must be finite, got inf'),
        (lambda: chained_to_unicycle(np.nan, 0.0, 0.0), r'u1 must be finite, got nan'),
        (lambda: chained_to_unicycle(0.0, np.inf, 0.0), r'u2 must be finite, got inf'),
        (lambda: chained_to_unicycle(0.0, 0.0, np.nan), r'xi1 must be finite'),
        (lambda: unicycle_to_chained(np.nan, 0.0, 0.0), r'^v must be finite'),
        (lambda: unicycle_to_chained(0.0, np.nan, 0.0), r'omega must be finite'),
        (lambda: unicycle_to_chained(0.0, 0.0, [1.0, np.nan]), r'xi1 must be finite'),
    ],
)
def test_validation(call, match):
    with pytest.raises(ValueError, match=match):
        call()
