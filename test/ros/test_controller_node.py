"""rmpc_node with the real rclpy and DDS in one process, on simulated time (/clock)."""

import math
import os
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from geometry_msgs.msg import PoseStamped, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from rmpc_controller.core.config import ConfigError  # noqa: E402
from rmpc_controller.ros import conversions as conv_mod  # noqa: E402
from rmpc_controller.ros.controller_node import DEBUG_FIELDS, RmpcNode  # noqa: E402
from rmpc_controller.ros.lockstep import Lockstep as Harness  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def harness_factory():
    made = []

    def make(**kw):
        h = Harness(**kw)
        made.append(h)
        return h
    yield make
    for h in made:
        h.close()


def pose_error(h, goal):
    dx, dy = h.sim.pose[0] - goal[0], h.sim.pose[1] - goal[1]
    dth = math.atan2(math.sin(h.sim.pose[2] - goal[2]), math.cos(h.sim.pose[2] - goal[2]))
    return math.hypot(dx, dy), abs(dth)


@pytest.mark.slow
def test_reaches_the_fig6_goal_with_the_rob1_parameter_file(harness_factory):
    h = harness_factory(start=(3.0, 2.0, 0.0), params_file=REPO / 'config' / 'rob1.yaml')
    h.send_goal(0.0, 0.0, 0.0)
    reached = h.run(30.0, until=lambda: h.ctrl.counters['goals_reached'] == 1)
    assert reached, f'not reached, state {h.ctrl.state}, pose {h.sim.pose}'
    dist, yaw = pose_error(h, (0.0, 0.0, 0.0))
    assert dist <= 0.05 + 0.03 and yaw <= 0.05 + 0.03   # one sim step of motion after the check
    assert h.ctrl.state == 'goal reached' and h.ctrl.goal is None
    assert h.cmds[-1].linear.x == 0.0 and h.cmds[-1].angular.z == 0.0
    assert all(abs(c.linear.x) <= 0.5 + 1e-9 and abs(c.angular.z) <= 0.5 + 1e-9
               for c in h.cmds)
    assert h.paths and len(h.paths[-1].poses) == h.ctrl.cfg.n1
    assert h.debug and h.debug[-1].layout.dim[0].label == ','.join(DEBUG_FIELDS)
    p50, p99 = h.ctrl.tick_time_percentiles()
    assert 0 < p50 <= p99
    values = {kv.key: kv.value for d in h.diags for s in d.status for kv in s.values}
    keys = set(values)
    assert {'tick_time_ms_p50', 'tick_time_ms_p99', 'rejected_odom', 'last_iterations2',
            'tick_period_ms_p99', 'tick_period_ms_max'} <= keys
    # the robot file's hold policy: a goal reached without a disturbance does not engage it
    assert values['hold_policy_active'] == 'false'
    assert 0.0 <= float(values['hold_miss_m']) < 0.005
    per = h.ctrl.tick_period_stats()
    assert 0 < per[0] <= per[1] <= per[2]   # wall time between ticks (lockstep: not 0.1 s)
    # the parameter file was applied
    assert h.ctrl.get_parameter('xy_goal_tolerance').value == pytest.approx(0.05)


@pytest.mark.slow
def test_goal_away_from_the_origin_with_a_heading(harness_factory):
    h = harness_factory(start=(0.5, 0.2, 0.3))
    goal = (2.0, -1.0, 1.2)
    h.send_goal(*goal)
    assert h.run(30.0, until=lambda: h.ctrl.counters['goals_reached'] == 1)
    dist, yaw = pose_error(h, goal)
    assert dist <= 0.08 and yaw <= 0.08


@pytest.mark.slow
@pytest.mark.parametrize('start, goal', [
    ((2.5, -2.0, -1.0), (0.5, 0.5, 1.5)),     # parked 0.9 m beside it with the clock law
    ((1.0, 1.0, 0.0), (-0.5, 1.0, 0.0)),      # straight behind the robot
    ((1.0, 1.0, 0.0), (1.0, 2.0, 0.0)),       # purely sideways, same heading
    ((1.0, 1.0, 0.0), (1.0, 1.0, 2.5)),       # purely a rotation
])
def test_rob1_file_settles_goals_behind_sideways_and_on_the_spot(harness_factory, start, goal):
    h = harness_factory(start=start, params_file=REPO / 'config' / 'rob1.yaml')
    h.send_goal(*goal)
    assert h.run(30.0, until=lambda: h.ctrl.counters['goals_reached'] == 1), \
        f'not reached, state {h.ctrl.state}, pose {h.sim.pose}'
    dist, yaw = pose_error(h, goal)
    assert dist <= 0.05 + 0.03 and yaw <= 0.05 + 0.03   # one sim step of motion after the check


def test_goal_is_declared_only_once_the_robot_has_stopped(harness_factory):
    # A turn on the spot passes the 0.05 rad tolerance at speed; the goal is declared only
    # when the odometry's turn rate is below rot_stopped_velocity (0.1 rad/s) as well.
    h = harness_factory(start=(0.0, 0.0, 0.6), params_file=REPO / 'config' / 'rob1.yaml')
    h.send_goal(0.0, 0.0, 0.0)
    assert h.run(20.0, until=lambda: h.ctrl.counters['goals_reached'] == 1)
    assert max(abs(c.angular.z) for c in h.cmds) == pytest.approx(0.5, abs=1e-5)
    v_odom, w_odom = h.ctrl.odom_twist                   # the odometry when it was declared
    assert abs(w_odom) <= 0.1 and abs(v_odom) <= 0.05
    # while the heading was first inside the tolerance the robot still turned fast
    headings = [abs(c.angular.z) for c in h.cmds]
    assert max(headings[-15:]) > 0.1
    assert pose_error(h, (0.0, 0.0, 0.0))[1] <= 0.05 + 0.03   # one sim step after the check


def test_stale_odometry_stops_the_robot(harness_factory):
    h = harness_factory(start=(2.0, 1.0, 0.0))
    h.send_goal(0.0, 0.0, 0.0)
    h.run(2.0)
    assert any(abs(c.linear.x) > 0.05 for c in h.cmds)
    h.odom_enabled = False   # odometry stops
    h.run(2.0)
    assert h.ctrl.state == 'stale'
    assert all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in h.cmds[-5:])
    levels = [s.level for d in h.diags[-2:] for s in d.status]
    assert levels and levels[-1] == b'\x02'   # ERROR


def test_nan_inputs_are_rejected_and_counted(harness_factory):
    h = harness_factory(start=(1.0, 1.0, 0.0))
    bad = PoseStamped()
    bad.header.frame_id = 'odom'
    bad.pose.position.x = math.nan
    bad.pose.orientation.w = 1.0
    h.goal_pub.publish(bad)
    h.spin(10)
    assert h.ctrl.counters['rejected_goal'] == 1 and h.ctrl.goal is None
    h.send_goal(0.0, 0.0, 0.0, frame='map')      # not the odometry frame
    assert h.ctrl.counters['rejected_goal'] == 2 and h.ctrl.goal is None
    h.send_goal(0.0, 0.0, 0.0)
    odom = Odometry()
    odom.header.frame_id = 'odom'
    odom.pose.pose.position.y = math.inf
    odom.pose.pose.orientation.w = 1.0
    h.odom_pub.publish(odom)
    h.run(1.0)
    assert h.ctrl.counters['rejected_odom'] >= 1
    assert all(math.isfinite(c.linear.x) and math.isfinite(c.angular.z) for c in h.cmds)
    assert np.all(np.isfinite(h.ctrl.odom_pose))


@pytest.mark.parametrize('field', ['frame', 'child_frame', 'oversized_frame', 'nan_covariance',
                                   'negative_variance'])
def test_odometry_with_frames_or_covariances_out_of_range_is_rejected(harness_factory, field):
    """Out of range fields: rejected and counted; the last valid pose is kept, no jump."""
    h = harness_factory(start=(1.0, 1.0, 0.0))
    h.run(0.3)
    before, pose = h.ctrl.counters['rejected_odom'], h.ctrl.odom_pose.copy()
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
    odom.pose.pose.position.x = -3.0                # far away: a jump if it were taken
    odom.pose.pose.orientation.w = 1.0
    if field == 'frame':
        odom.header.frame_id = 'map'
    elif field == 'child_frame':
        odom.child_frame_id = 'rob2/base_link'
    elif field == 'oversized_frame':
        odom.header.frame_id = 'x' * 100_000
    elif field == 'nan_covariance':
        odom.pose.covariance[7] = math.nan
    else:
        odom.twist.covariance[35] = -0.01
    for _ in range(5):
        odom.header.stamp = h.ctrl.get_clock().now().to_msg()
        h.odom_pub.publish(odom)
        h.spin(2)
    h.spin(5)
    assert h.ctrl.counters['rejected_odom'] - before >= 5
    assert h.ctrl.counters['odometry_jumps'] == 0
    assert np.linalg.norm(h.ctrl.odom_pose[:2] - pose[:2]) < 0.1


def test_invalid_parameters_are_refused_with_their_range(harness_factory):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ConfigError, match=r'n2 \(=0\) must be an integer in \[1, 100\]'):
            RmpcNode(context=ctx, parameter_overrides=[Parameter('n2', value=0)])
        with pytest.raises(ConfigError, match=r'xy_goal_tolerance \(=-1.0\) must be'):
            RmpcNode(context=ctx, parameter_overrides=[Parameter('xy_goal_tolerance',
                                                                 value=-1.0)])
    finally:
        rclpy.shutdown(context=ctx)
    h = harness_factory()
    res = h.ctrl.set_parameters([Parameter('q_x1', value=-1.0)])[0]
    assert not res.successful and 'q_x1 (=-1.0) must be a finite number in (0' in res.reason
    res = h.ctrl.set_parameters([Parameter('robust', value='minmax')])[0]
    assert not res.successful and 'one of' in res.reason
    res = h.ctrl.set_parameters([Parameter('period', value=0.05)])[0]
    assert not res.successful and 'read-only' in res.reason
    res = h.ctrl.set_parameters([Parameter('r_u2', value=0.2)])[0]
    assert res.successful and h.ctrl.cfg.r_u2 == 0.2


def test_stamped_cmd_vel_and_cancel(harness_factory):
    h = harness_factory(start=(1.5, 0.5, 0.0), stamped=True)
    h.send_goal(0.0, 0.0, 0.0)
    h.run(1.0)
    assert h.cmds and isinstance(h.cmds[-1], TwistStamped)
    assert h.cmds[-1].header.frame_id == 'base_link'
    assert h.cmds[-1].header.stamp.sec + h.cmds[-1].header.stamp.nanosec * 1e-9 > 0.5
    client = h.probe.create_client(Trigger, 'rmpc_node/cancel')
    fut = client.call_async(Trigger.Request())
    h.run(0.5, until=fut.done)
    assert fut.result().success and h.ctrl.goal is None
    n = len(h.cmds)
    h.run(1.0)
    assert h.cmds[n - 1].twist.linear.x == 0.0
    assert len(h.cmds) == n, 'an idle controller must not publish cmd_vel'


def test_an_exception_in_the_tick_stops_the_robot_and_the_node_survives(harness_factory):
    h = harness_factory(start=(1.0, 1.0, 0.0))
    h.send_goal(0.0, 0.0, 0.0)
    h.run(0.5)

    def boom(*a, **k):
        raise RuntimeError('solver exploded')
    h.ctrl.rmpc.step = boom
    h.run(0.5)
    assert h.ctrl.counters['callback_errors'] >= 1 and h.ctrl.state == 'error'
    assert h.cmds[-1].linear.x == 0.0 and h.cmds[-1].angular.z == 0.0


def test_predicted_path_is_the_plan_in_the_odom_frame_and_built_only_when_subscribed(
        harness_factory):
    from rmpc_controller.core.chained import from_chained
    from rmpc_controller.ros.conversions import quaternion_to_yaw
    goal = (1.0, -0.5, 0.7)
    h = harness_factory(start=(3.0, 2.0, 0.0))
    h.send_goal(*goal)
    h.run(1.0)
    rec, path = h.ctrl.last_record.robot(0), h.paths[-1]
    local = from_chained(np.column_stack([rec.pred_x1, rec.pred_xi[:, 0], rec.pred_xi[:, 1]]))
    c, s = math.cos(goal[2]), math.sin(goal[2])
    for (x, y, th), ps in zip(local, path.poses):      # analytic frame change goal -> odom
        assert ps.pose.position.x == pytest.approx(goal[0] + c * x - s * y, abs=1e-12)
        assert ps.pose.position.y == pytest.approx(goal[1] + s * x + c * y, abs=1e-12)
        err = quaternion_to_yaw(ps.pose.orientation) - (goal[2] + th)
        assert math.atan2(math.sin(err), math.cos(err)) == pytest.approx(0.0, abs=1e-12)
        assert ps.header.frame_id == 'odom'
    # with nobody subscribed the debug topics are not built (they cost ~0.3 ms a tick)
    h.drop_debug_subscribers()
    assert not h.ctrl.path_pub.get_subscription_count()
    built = []
    orig = conv_mod.predicted_path
    conv_mod.predicted_path = lambda *a, **k: built.append(1) or orig(*a, **k)
    try:
        ticks = h.ctrl.counters['ticks']
        h.run(0.5)
        assert h.ctrl.counters['ticks'] > ticks and not built
    finally:
        conv_mod.predicted_path = orig


def test_rmpc_bench_node_measures_the_callback_with_and_without_subscribers():
    from rmpc_controller.tools import bench
    res = bench.bench_node(runs=1, seconds=1.0)
    assert set(res) == {'with_subscribers', 'no_subscribers'}
    for rows in res.values():
        (r,) = rows
        assert r['ticks'] == 10
        assert 0 < r['step_p50_ms'] <= r['p50_ms'] and r['p50_ms'] <= r['p99_ms']


def test_wheels_that_do_not_follow_abort_the_goal_and_stop(harness_factory):
    # the wheels are blocked: the robot neither moves nor reports motion (encoders at rest)
    h = harness_factory(start=(2.0, 0.0, 0.0), params_file=REPO / 'config' / 'rob1.yaml')
    real_step = h.sim.step

    def blocked(dt, publish=True, start=None):
        h.sim.twist = (0.0, 0.0)
    h.sim.step = blocked
    h.send_goal(0.0, 0.0, 0.0)
    timeout = h.ctrl.p.stall_timeout
    assert h.run(timeout + 2.0, until=lambda: h.ctrl.state == 'stalled')
    assert h.ctrl.counters['stalls'] == 1 and h.ctrl.goal is None
    assert h.cmds[-1].linear.x == 0.0 and h.cmds[-1].angular.z == 0.0
    assert h.t >= timeout   # not before the timeout
    h.run(1.0)
    levels = [s.level for d in h.diags for s in d.status if s.name.endswith('RMPC controller')]
    assert levels and levels[-1] in (b'\x02', 2)
    # unblocked, a new goal is driven to
    h.sim.step = real_step
    h.send_goal(0.0, 0.0, 0.0)
    assert h.run(30.0, until=lambda: h.ctrl.counters['goals_reached'] == 1)


def test_a_goal_outside_the_state_bounds_is_rejected_with_the_bound(harness_factory):
    h = harness_factory(start=(0.0, 0.0, 0.0), params_file=REPO / 'config' / 'rob1.yaml')
    h.send_goal(40.0, 0.0, 0.0)
    h.run(0.3)
    assert h.ctrl.counters['rejected_goal'] == 1 and h.ctrl.goal is None
    h.send_goal(3.0, 0.0, 0.0)
    h.run(0.3)
    assert h.ctrl.goal is not None


def _odom_at(h, pose, stamp):
    """Odometry of ``pose`` stamped ``stamp`` [s], from the probe, delivered."""
    msg = h.sim.odometry(0.0, 0.0)
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
    msg.pose.pose.orientation = conv_mod.yaw_to_quaternion(pose[2])
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int((stamp % 1.0) * 1e9)
    got = h.ctrl.counters['odom_received'] + sum(
        h.ctrl.counters[k] for k in ('rejected_odom_old', 'rejected_odom_future'))
    h.odom_pub.publish(msg)
    h._wait(lambda: h.ctrl.counters['odom_received'] + sum(
        h.ctrl.counters[k] for k in ('rejected_odom_old', 'rejected_odom_future')) > got)


@pytest.mark.slow
def test_odometry_out_of_order_or_from_the_future_is_rejected_and_counted(harness_factory):
    h = harness_factory(start=(1.0, 0.5, 0.0))
    h.send_goal(0.0, 0.0, 0.0)
    h.run(1.0)
    pose = h.ctrl.odom_pose.copy()
    _odom_at(h, pose, h.t - 0.5)            # older than the last one
    assert h.ctrl.counters['rejected_odom_old'] == 1
    _odom_at(h, pose, h.t + 2.0)            # 2 s ahead of the clock (odom_timeout 0.5 s)
    assert h.ctrl.counters['rejected_odom_future'] == 1
    assert h.ctrl.counters['odometry_jumps'] == 0 and h.ctrl.goal is not None
    n = len(h.cmds)
    h.run(1.0)   # and the goal is driven to on the good odometry
    assert h.ctrl.state == 'active' and any(abs(c.linear.x) > 0.05 for c in h.cmds[n:])


@pytest.mark.slow
def test_an_odometry_stamp_far_behind_the_clock_is_not_predicted_over(harness_factory):
    # the odometry arrives in time but is stamped 2 s back (another computer's clock): the
    # latency compensation does not integrate 2 s of commands over it
    h = harness_factory(start=(1.0, 0.5, 0.0),
                        controller_overrides=[Parameter('input_delay', value=0.03)])
    h.odom_enabled = False
    h.t += 3.0
    h._publish_clock()
    h.spin(5)
    _odom_at(h, h.sim.pose, h.t - 2.0)
    h.send_goal(0.0, 0.0, 0.0)
    h.run(0.1)
    assert h.ctrl.counters['untrusted_odom_stamps'] == 1
    assert h.ctrl.latencies[-1] == pytest.approx(0.03)   # input_delay alone
    assert h.ctrl.state == 'active' and h.ctrl.counters['stale_ticks'] == 0


@pytest.mark.slow
def test_an_odometry_jump_stops_the_robot_and_drops_the_goal(harness_factory):
    h = harness_factory(start=(2.0, 1.0, 0.0))
    h.send_goal(0.0, 0.0, 0.0)
    h.run(2.0)
    assert any(abs(c.linear.x) > 0.05 for c in h.cmds)
    teleported = h.ctrl.odom_pose + np.array([1.0, 0.0, 0.0])   # 1 m in 0 s
    _odom_at(h, teleported, h.t)
    h.spin(10)
    assert h.ctrl.counters['odometry_jumps'] == 1
    assert h.ctrl.state == 'odometry jump' and h.ctrl.goal is None
    assert h.cmds[-1].linear.x == 0.0 and h.cmds[-1].angular.z == 0.0
    n = len(h.cmds)
    h.odom_enabled = False
    h.run(1.0)
    assert all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in h.cmds[n - 1:])
    statuses = [s for d in h.diags for s in d.status if s.name.endswith('RMPC controller')]
    assert statuses[-1].level in (b'\x02', 2) and 'odometry_jump' in statuses[-1].message
    # the true odometry again: a jump back from the teleported pose
    h.odom_enabled = True
    h.run(0.3)
    assert h.ctrl.counters['odometry_jumps'] == 2
    # a respawned bridge: its odometry starts again at the origin, wherever the robot is
    h.send_goal(0.0, 0.0, 0.0)
    h.run(0.5)
    assert h.ctrl.goal is not None
    h.sim.pose = np.zeros(3)
    h.run(0.2)
    assert h.ctrl.counters['odometry_jumps'] == 3 and h.ctrl.state == 'odometry jump'
    # the goal sent again, in the new odometry frame, is driven to
    h.send_goal(0.5, 0.3, 0.0)
    assert h.run(30.0, until=lambda: h.ctrl.counters['goals_reached'] == 1)
    assert h.ctrl.counters['odometry_jumps'] == 3


@pytest.mark.slow
def test_the_clock_going_back_stops_resets_and_takes_a_new_goal(harness_factory):
    h = harness_factory(start=(1.5, -1.0, 0.5))
    h.send_goal(0.0, 0.0, 0.0)
    h.run(2.0)
    h.rewind(2.0)          # a bag replayed in a loop, a simulator reset
    h.run(0.5)
    assert h.ctrl.counters['clock_jumps'] == 1
    assert h.ctrl.state == 'clock reset' and h.ctrl.goal is None
    assert h.cmds[-1].linear.x == 0.0 and h.cmds[-1].angular.z == 0.0
    assert h.ctrl.counters['rejected_odom_old'] == 0   # the odometry gate started afresh
    h.send_goal(0.0, 0.0, 0.0)
    n = len(h.cmds)
    h.run(2.0)   # the new goal is driven to on the new clock
    assert h.ctrl.state == 'active' and any(abs(c.linear.x) > 0.05 for c in h.cmds[n:])
    assert h.ctrl.counters['clock_jumps'] == 1


@pytest.mark.slow
def test_the_fault_matrix_clock_row_stops_and_reaches_a_new_goal():
    """``rmpc_faults``' bag-loop row, as the command runs it (rob1.yaml, lockstep /clock)."""
    from rmpc_controller.tools.clock_rows import run_clock_row
    r = run_clock_row('clock_backwards_bag_loop', duration=30.0)
    assert r['passed'], r
    assert r['counters']['clock_jumps'] == 1 and r['reaction'].startswith('clock reset')
    assert r['true_final'][0] < 0.05 and r['time_to_zero_command_s'] <= r['limit_s']


@pytest.mark.slow
def test_latency_compensation_settles_a_plant_whose_wheels_follow_late(harness_factory):
    """The wheels follow each command 0.2 s after it arrives (two periods).

    Uncompensated the rob1 controller rings about the goal; with input_delay 0.2 it predicts
    the pose its command meets and settles. Without the hold policy, which a robot ringing
    about its goal engages (its commands miss by the delay) and which then holds it too.
    """
    late = [Parameter('input_delay', value=0.2)]
    out = {}
    for compensate in (False, True):
        h = harness_factory(start=(0.8, 0.6, 0.2), params_file=REPO / 'config' / 'rob1.yaml',
                            plant_overrides=late, controller_overrides=[
                                *late, Parameter('latency_compensation', value=compensate),
                                Parameter('hold_policy', value=False)])
        h.send_goal(0.0, 0.0, 0.0)
        out[compensate] = h.run(20.0, until=lambda: h.ctrl.counters['goals_reached'] == 1)
        if compensate:
            # the prediction reached over the delay (simulated time: the tick takes none)
            keys = {kv.key: kv.value for d in h.diags for s in d.status for kv in s.values}
            assert float(keys['latency_ms_p50']) == pytest.approx(200.0, abs=1e-3)
        h.close()
    assert out == {False: False, True: True}
