"""The bridge as a managed node, its emergency stop and its TF, against the simulated drives.

Real rclpy in one process (real DDS), the simulated Elmo drives on a python-can virtual bus.
Every lifecycle transition is asked for over ``~/change_state`` (lifecycle_msgs) and read back
over ``~/get_state``; after each one the CiA 402 state of both simulated drives is checked:
configure leaves them SWITCH ON DISABLED and NMT OPERATIONAL, activate OPERATION ENABLED,
deactivate disabled at standstill, cleanup NMT STOPPED.
"""

import math
import time

from geometry_msgs.msg import Twist
import lifecycle_calls
import pytest
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from test_can_bridge import Harness

from rmpc_controller.drive.cia402 import State
from rmpc_controller.ros.conversions import quaternion_to_yaw


@pytest.fixture
def h(request):
    harness = Harness(request.node.name)
    yield harness
    harness.close()


def call(h, srv_type, name, request):
    return lifecycle_calls.call(h.probe, h.spin, f'{h.ns}/rmpc_can_bridge/{name}', srv_type,
                                request, timeout=15.0)


def transition(h, label: str) -> bool:
    return lifecycle_calls.change_state(h.probe, h.spin, f'{h.ns}/rmpc_can_bridge', label,
                                        timeout=15.0)


def state(h) -> str:
    return lifecycle_calls.get_state(h.probe, h.spin, f'{h.ns}/rmpc_can_bridge')


def drive_states(h):
    return [d.state for d in h.sim.drives]


def drive(h, pub, seconds, v=0.3, w=0.0):
    twist = Twist()
    twist.linear.x, twist.angular.z = v, w
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pub.publish(twist)
        h.spin(0.02)


@pytest.mark.slow
def test_transitions_leave_the_drives_in_their_cia402_states(h):
    bridge = h.start_bridge(autostart=False)
    pub = h.probe.create_publisher(Twist, f'{h.ns}/cmd_vel', 10)
    assert state(h) == 'unconfigured' and bridge.base is None
    assert all(d.nmt_state != 'OPERATIONAL' for d in h.sim.drives)
    assert not call(h, Trigger, 'enable', Trigger.Request()).success

    assert transition(h, 'configure') and state(h) == 'inactive'
    h.spin(0.3)
    assert drive_states(h) == [State.SWITCH_ON_DISABLED] * 2
    assert [d.nmt_state for d in h.sim.drives] == ['OPERATIONAL'] * 2
    drive(h, pub, 0.3)   # not active: commands are not taken
    assert bridge.base.targets == (0, 0) and h.sim.plant.v == 0.0

    assert transition(h, 'activate') and state(h) == 'active'
    assert drive_states(h) == [State.OPERATION_ENABLED] * 2
    drive(h, pub, 0.6)
    assert h.sim.plant.v > 0.1 and h.inbox['odom']

    assert transition(h, 'deactivate') and state(h) == 'inactive'
    assert all(s in (State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED)
               for s in drive_states(h)), drive_states(h)
    assert all(d.velocity == 0 for d in h.sim.drives)
    drive(h, pub, 0.3)
    assert bridge.base.targets == (0, 0)

    assert transition(h, 'cleanup') and state(h) == 'unconfigured'
    assert bridge.base is None
    assert [d.nmt_state for d in h.sim.drives] == ['STOPPED'] * 2

    # and up again, then shutdown from active: a commanded stop
    assert transition(h, 'configure') and transition(h, 'activate')
    assert drive_states(h) == [State.OPERATION_ENABLED] * 2
    drive(h, pub, 0.4)
    assert transition(h, 'shutdown') and state(h) == 'finalized'
    assert all(d.velocity == 0 for d in h.sim.drives)
    assert [d.nmt_state for d in h.sim.drives] == ['STOPPED'] * 2


@pytest.mark.slow
def test_e_stop_quick_stops_and_holds_until_released_and_enabled(h):
    bridge = h.start_bridge()
    pub = h.probe.create_publisher(Twist, f'{h.ns}/cmd_vel', 10)
    stop = h.probe.create_publisher(Bool, f'{h.ns}/e_stop', 10)
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
    assert h.spin(3.0, until=lambda: stop.get_subscription_count() >= 1)
    drive(h, pub, 1.0)
    assert h.sim.plant.v > 0.2
    stop.publish(Bool(data=True))
    t0 = time.monotonic()
    assert h.spin(1.0, until=lambda: bridge.base.targets == (0, 0))
    t_zero = time.monotonic() - t0
    assert t_zero <= 0.2
    assert h.spin(3.0, until=lambda: all(d.velocity == 0 for d in h.sim.drives))
    for d in bridge.base.drives:   # through QUICK STOP ACTIVE, as the master saw it
        assert ('OPERATION ENABLED', 'QUICK STOP ACTIVE') in [t[:2] for t in
                                                              d.control.transitions]
    assert drive_states(h) == [State.SWITCH_ON_DISABLED] * 2
    # commands in between are rejected and counted; enable is refused while engaged
    drive(h, pub, 0.5)
    assert bridge.base.targets == (0, 0) and all(d.velocity == 0 for d in h.sim.drives)
    assert bridge.base.counters.e_stop_rejected > 0
    refused = call(h, Trigger, 'enable', Trigger.Request())
    assert not refused.success and 'emergency stop' in refused.message
    # released: still stopped until ~/enable
    stop.publish(Bool(data=False))
    drive(h, pub, 0.5)
    assert bridge.base.targets == (0, 0)
    diag = [kv.value for batch in h.inbox['diag'] for s in batch for kv in s.values
            if kv.key == 'e_stop']
    assert 'engaged' in diag
    assert call(h, Trigger, 'enable', Trigger.Request()).success
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
    drive(h, pub, 0.8)
    assert h.sim.plant.v > 0.1
    print(f'\ne-stop: zero wheel command {t_zero * 1e3:.0f} ms after the message')


@pytest.mark.slow
def test_a_silent_e_stop_with_a_timeout_stops_the_robot(h):
    bridge = h.start_bridge(e_stop_timeout=0.3)
    pub = h.probe.create_publisher(Twist, f'{h.ns}/cmd_vel', 10)
    stop = h.probe.create_publisher(Bool, f'{h.ns}/e_stop', 10)
    assert h.spin(3.0, until=lambda: stop.get_subscription_count() >= 1)
    # not heard yet: commands refused (as a twist_mux lock before its first message), but no
    # quick stop and nothing latched
    drive(h, pub, 0.8)
    assert bridge.base.targets == (0, 0) and bridge.e_stop_unheard_rejected > 0
    assert not bridge.e_stop_engaged and bridge.base.enabled
    assert any(kv.key == 'e_stop' and kv.value == 'not heard yet'
               for batch in h.inbox['diag'] for s in batch for kv in s.values)
    twist = Twist()
    twist.linear.x = 0.3
    end = time.monotonic() + 1.0
    while time.monotonic() < end:   # e_stop false at 20 Hz: driving
        stop.publish(Bool(data=False))
        pub.publish(twist)
        h.spin(0.05)
    assert h.sim.plant.v > 0.1 and not bridge.e_stop_engaged
    t0 = time.monotonic()
    drive(h, pub, 1.0)   # e_stop silent
    assert bridge.e_stop_engaged and bridge.base.targets == (0, 0)
    assert h.spin(3.0, until=lambda: all(d.velocity == 0 for d in h.sim.drives))
    assert 'silent' in bridge.base.e_stop_reason
    assert time.monotonic() - t0 < 3.5


def test_odom_tf_carries_the_prefixed_frames_and_equals_the_odometry(h):
    from tf2_msgs.msg import TFMessage
    tfs = []
    h.probe.create_subscription(TFMessage, '/tf', tfs.append, 100)
    bridge = h.start_bridge()
    pub = h.probe.create_publisher(Twist, f'{h.ns}/cmd_vel', 10)
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
    drive(h, pub, 1.0, 0.3, 0.3)
    h.spin(0.3)
    prefix = h.ns.strip('/') + '/'
    assert bridge.odom_frame_id == prefix + 'odom'
    by_stamp = {}
    for odom in h.inbox['odom']:
        assert odom.header.frame_id == prefix + 'odom'
        assert odom.child_frame_id == prefix + 'base_link'
        by_stamp[(odom.header.stamp.sec, odom.header.stamp.nanosec)] = odom
    mine = [t for m in tfs for t in m.transforms if t.header.frame_id == prefix + 'odom']
    assert len(mine) > 50
    matched = 0
    for t in mine:
        assert t.child_frame_id == prefix + 'base_link'
        odom = by_stamp.get((t.header.stamp.sec, t.header.stamp.nanosec))
        if odom is None:
            continue
        p = odom.pose.pose
        assert abs(t.transform.translation.x - p.position.x) <= 1e-9
        assert abs(t.transform.translation.y - p.position.y) <= 1e-9
        assert abs(quaternion_to_yaw(t.transform.rotation)
                   - quaternion_to_yaw(p.orientation)) <= 1e-9
        matched += 1
    assert matched >= 0.9 * len(mine)
    assert math.hypot(mine[-1].transform.translation.x, mine[-1].transform.translation.y) > 0.1


def test_no_odom_tf_when_switched_off(h):
    from tf2_msgs.msg import TFMessage
    tfs = []
    h.probe.create_subscription(TFMessage, '/tf', tfs.append, 100)
    bridge = h.start_bridge(enable_odom_tf=False, tf_frame_prefix_enable=False)
    assert bridge.tf_pub is None
    assert h.spin(3.0, until=lambda: len(h.inbox['odom']) > 20)
    assert h.inbox['odom'][-1].header.frame_id == 'odom'
    assert not [t for m in tfs for t in m.transforms if t.child_frame_id.endswith('base_link')
                and t.header.frame_id.startswith(h.ns.strip('/'))]


def test_an_e_stop_while_unconfigured_holds_the_drives_through_configure_and_activate(h):
    bridge = h.start_bridge(autostart=False)
    stop = h.probe.create_publisher(Bool, f'{h.ns}/e_stop', 10)
    assert h.spin(3.0, until=lambda: stop.get_subscription_count() >= 1)
    stop.publish(Bool(data=True))
    assert h.spin(1.0, until=lambda: bridge.e_stop_engaged)
    assert transition(h, 'configure') and transition(h, 'activate')
    assert state(h) == 'active'
    h.spin(0.5)
    assert drive_states(h) == [State.SWITCH_ON_DISABLED] * 2   # not enabled
    stop.publish(Bool(data=False))
    assert h.spin(1.0, until=lambda: not bridge.e_stop_engaged)
    h.spin(0.3)
    assert drive_states(h) == [State.SWITCH_ON_DISABLED] * 2   # released, not reset
    assert call(h, Trigger, 'enable', Trigger.Request()).success
    assert h.spin(3.0, until=lambda: bridge.base.enabled)
