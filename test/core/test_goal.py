"""The goal, progress and staleness decisions of rmpc_node (core/goal.py), without ROS."""

import math

import numpy as np
import pytest

from rmpc_controller.core.goal import GoalChecker, StallChecker, odometry_stale

#: rmpc_node's default tolerances and stopped velocities (Nav2's SimpleGoalChecker's 0.05 m,
#: and its stopped velocities)
CHECK = GoalChecker(xy_goal_tolerance=0.05, yaw_goal_tolerance=0.05,
                    trans_stopped_velocity=0.05, rot_stopped_velocity=0.1)


@pytest.mark.parametrize('error, v, omega, reached', [
    ((0.0, 0.0, 0.0), 0.0, 0.0, True),
    ((0.03, 0.03, 0.04), 0.04, 0.09, True),          # |xy| 0.042 <= 0.05, all within
    ((0.04, 0.04, 0.0), 0.0, 0.0, False),            # |xy| 0.057 > 0.05
    ((0.0, 0.0, 0.06), 0.0, 0.0, False),             # heading 0.06 > 0.05
    ((0.0, 0.0, 2 * math.pi - 0.01), 0.0, 0.0, True),  # the heading error is wrapped
    ((0.0, 0.0, 0.0), 0.06, 0.0, False),             # still driving
    ((0.0, 0.0, 0.0), 0.0, -0.11, False),            # still turning
])
def test_goal_checker(error, v, omega, reached):
    assert CHECK.reached(np.array(error), v, omega) is reached
    dist, yaw = CHECK.distances(np.array(error))
    assert dist == pytest.approx(math.hypot(error[0], error[1]))
    assert yaw == pytest.approx(abs(math.remainder(error[2], 2 * math.pi)))


def test_stall_checker_declares_a_stall_after_the_timeout_of_commanded_motion_without_motion():
    stall = StallChecker(3.0, CHECK.trans_stopped_velocity, CHECK.rot_stopped_velocity)
    assert stall.update(0.0, (0.3, 0.0), stopped=True) is None       # starts the clock
    assert stall.update(2.9, (0.3, 0.0), stopped=True) is None
    assert stall.update(3.0, (0.3, 0.0), stopped=True) == pytest.approx(3.0)
    # motion, a zero command or a reset restarts the clock
    for event in ((0.0, 0.0), True), ((0.3, 0.0), False):
        stall.update(3.1, *event)
        assert stall.since is None
        assert stall.update(4.0, (0.0, 0.2), stopped=True) is None   # turning counts too
        assert stall.update(6.9, (0.0, 0.2), stopped=True) is None
        assert stall.update(7.0, (0.0, 0.2), stopped=True) == pytest.approx(3.0)
    stall.reset()
    assert stall.update(8.0, (0.3, 0.0), stopped=True) is None
    assert StallChecker(0.0, 0.05, 0.1).update(100.0, (0.5, 0.5), True) is None   # off


def test_odometry_staleness():
    assert odometry_stale(None, 0.0, 0.5)            # never received
    assert not odometry_stale(10.0, 10.5, 0.5)
    assert odometry_stale(10.0, 10.51, 0.5)


def test_odometry_gate_orders_stamps_and_bounds_the_motion():
    from rmpc_controller.core.odometry_gate import OdometryGate
    gate = OdometryGate(v_max=0.5, omega_max=0.5, timeout=0.5)
    assert gate.check(10.0, np.array([0.0, 0.0, 0.0]), now=10.0) == 'ok'
    # 0.1 s later the robot can be 1.5 * 0.5 * 0.1 + 0.05 = 0.125 m and 0.125 rad away
    assert gate.check(10.1, np.array([0.12, 0.0, 0.12]), now=10.1) == 'ok'
    assert gate.check(10.05, np.array([0.12, 0.0, 0.12]), now=10.2) == 'old'    # out of order
    assert gate.check(10.8, np.array([0.12, 0.0, 0.12]), now=10.2) == 'future'  # > 0.5 s ahead
    assert gate.check(10.2, np.array([0.26, 0.0, 0.12]), now=10.2) == 'jump'    # 0.14 m
    assert gate.last_jump == pytest.approx((0.14, 0.0, 0.1))
    # the jumped-to pose is the new reference; a reset to the origin is a jump too
    assert gate.check(10.3, np.array([0.3, 0.0, 0.12]), now=10.3) == 'ok'
    assert gate.check(10.4, np.array([0.0, 0.0, 0.0]), now=10.4) == 'jump'
    assert gate.check(10.5, np.array([0.0, 0.0, 0.3]), now=10.5) == 'jump'     # a turn
    # a long silence allows a long way; unstamped messages are taken at their receive time
    assert gate.check(0.0, np.array([1.0, 0.0, 0.3]), now=12.0) == 'ok'
    # ... but not a reset to the origin exactly (a respawned bridge after its restart)
    assert gate.check(20.0, np.zeros(3), now=20.0) == 'jump'
    assert gate.check(25.0, np.array([0.0, 0.0, 0.0]), now=25.0) == 'ok'   # and standing there
    assert gate.check(30.0, np.array([0.03, 0.0, 0.0]), now=30.0) == 'ok'
    assert gate.check(35.0, np.zeros(3), now=35.0) == 'ok'   # from within the margin: noise
    gate.reset()
    assert gate.check(1.0, np.array([5.0, 5.0, 0.0]), now=1.0) == 'ok'         # clock reset


def test_odometry_gate_takes_stamps_closer_than_min_dt_as_min_dt_apart():
    """A source stamping at publish time, held up once: 0.068 m in 9 ms is not a jump."""
    from rmpc_controller.core.odometry_gate import OdometryGate
    gate = OdometryGate(v_max=0.5, omega_max=0.5, timeout=0.5)
    assert gate.min_dt == 0.1
    assert gate.check(10.0, np.array([0.0, 0.0, 0.0]), now=10.0) == 'ok'
    assert gate.check(10.009, np.array([0.068, 0.0, 0.04]), now=10.009) == 'ok'
    assert gate.check(10.018, np.array([0.25, 0.0, 0.04]), now=10.018) == 'jump'  # > 0.125 m
    assert gate.last_jump == pytest.approx((0.182, 0.0, 0.1))
