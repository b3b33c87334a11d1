"""rmpc_faults: inject each fault into a full run of the stack as processes and measure it.

Every row is one run of ``rmpc_demo --processes`` (fig6's start, the goal at the origin,
:class:`~rmpc_controller.tools.stack.processes.ProcStack`): the goal is sent, the fault is
injected ``--at`` seconds later while the robot drives, held, cleared, and the run goes on
until the goal is reached and held (or ``--duration`` ends). A sniffer on the CAN bus
records every RPDO (the wheel commands the drives get) and EMCY, timestamped by the bus
server; the simulator's ground truth gives the wheels' standstill. Measured per row:

* ``time_to_zero_command_s``: fault -> the wheels commanded to zero: the first RPDO of the
  final descent of both drives' target velocities to zero (a ramp on a cmd_vel timeout
  starts there; a latched fault is a step), or the drive's own EMCY when it stops by itself
  because the bridge is gone; None when the row must not stop the robot.
* ``time_to_standstill_s``: fault -> the true wheels stopped (|v| < 5 mm/s, |w| < 0.01 rad/s).
* ``recovered`` / ``goal_reached``: after the fault is cleared (and, for a latched bridge
  fault, ``~/reset_faults`` and ``~/enable`` called and the goal sent again, as an operator
  would), the controller reports the goal reached.
* ``bag_readable``: the run's rosbag2 opens (an mcap cut off by a killed recorder is
  repaired into a copy, which counts as readable).
* ``crashed``: a process that was not killed on purpose printed a traceback or exited != 0.

``--json`` prints ``{"faults": [...], "passed": N, "total": M}``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Sequence

from rmpc_controller.tools.stack.probes import EStopBeat, Sniffer, StallMonitor

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

ODOM_WATCHDOG = 0.02  # [s] rmpc_node's odometry watchdog (ros/controller_node.py)
#: [s] allowance per DDS hop on loopback where a row's time runs through topics (the stale
#: odometry row: the last odometry goes relay -> rmpc_node, the zero Twist rmpc_node -> bridge;
#: the fault's time is when the relay published, not when rmpc_node received it)
DDS_HOP = 0.01

STANDSTILL_V = 0.005    # [m/s]
STANDSTILL_W = 0.01     # [rad/s]
STEP_LIMIT = 0.2        # [s] a fault that is not a timeout: zero command within this
E_STOP_TIMEOUT = 1.0    # [s] the bridge's e_stop_timeout in the silent e-stop row


@dataclass
class Fault:
    """One row: how to inject and clear it, what must happen."""

    name: str
    inject: Callable[['Run'], None]
    clear: Callable[['Run'], None] | None = None
    hold: float = 1.0              # [s] between inject and clear
    stops: bool = True             # the wheels must be commanded to zero
    limit: Callable[['Run'], float] | None = None   # default STEP_LIMIT
    recover: str = 'reset'         # 'reset': reset_faults + enable + goal; 'goal'; 'none'
    check: Callable[['Run'], str] | None = None     # '' or why the row failed
    burners: int = 0               # CPU burner processes for the whole run
    killed: tuple[str, ...] = ()   # processes killed on purpose
    setup: Callable[['Run'], None] | None = None    # before the stack starts
    run_for: float = 0.0           # [s] after the goal: keep running (and checking) this long


@dataclass
class Run:
    """What a row's functions work with."""

    stack: Any
    plan: Any
    sniff: Sniffer
    t_fault: float = math.nan          # wall time (time.time) of the injection
    notes: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def worst_diagnostics(changes: list[tuple[float, str, int, str]], t0: float,
                      t1: float) -> dict[str, str]:
    """Return the highest /diagnostics level of each status in [t0, t1], with its message.

    ``changes`` are (time, name, level, message) of every change; a status has the level of
    its last change before t0 until it changes.  Only statuses above OK are returned, as
    ``{name: 'ERROR: message'}``.
    """
    worst: dict[str, tuple[int, str]] = {}
    for t, name, level, message in sorted(changes):
        if t > t1:
            break
        if t < t0:
            worst[name] = (level, message)   # the level at t0 (until the next change)
        elif level > worst.get(name, (-1, ''))[0]:
            worst[name] = (level, message)
    return {n: f'{LEVELS.get(lv, lv)}: {m}' for n, (lv, m) in sorted(worst.items()) if lv > 0}


def zero_command_time(rpdo: dict[int, list[tuple[float, int]]], t0: float,
                      t1: float) -> float | None:
    """Time [s after t0] the wheels were commanded to zero in [t0, t1] (module docstring)."""
    times = []
    for series in rpdo.values():
        pts = [(t, abs(v)) for t, v in series if t0 <= t <= t1]
        if not pts or pts[-1][1] != 0:
            return None
        z = len(pts) - 1
        while z > 0 and pts[z - 1][1] == 0:   # the first of the final zeros
            z -= 1
        k = z
        while k > 0 and pts[k - 1][1] > pts[k][1]:   # back up the ramp to its top
            k -= 1
        times.append(pts[z if k == z else k + 1][0] - t0)   # the first lowered command
    return max(0.0, max(times)) if times else None


def standstill_time(truths: list[tuple[float, float, float]], t0: float,
                    hold: float = 0.2) -> float | None:
    """First time [s after t0] the true twist is zero and stays so for ``hold`` s."""
    start = None
    for t, v, w in truths:
        if t < t0:
            continue
        if abs(v) < STANDSTILL_V and abs(w) < STANDSTILL_W:
            start = t if start is None else start
            if t - start >= hold:
                return start - t0
        else:
            start = None
    return None


# -- the rows ------------------------------------------------------------------------------
def _cfg(run: Run, key: str) -> float:
    return float(run.plan.bridge_params[key])


def _sim_fault(side: str, fault: str) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        ok, why = run.stack.set_parameters('rmpc_drive_sim', {f'{side}_fault': fault})
        if not ok:
            run.notes.append(f'could not set {side}_fault: {why}')
    return f


def _kill(key: str) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        run.stack.stop(key, signal.SIGKILL, timeout=5.0)
    return f


def _restart(key: str) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        if key == 'record':   # a new bag beside the killed one
            run.extra['killed_bag'] = run.plan.bag
        if key == 'bridge':
            # a respawned bridge's odometry starts again at the origin, where the robot now
            # stands: the operator's goal is the same place, in that new odometry frame
            from rmpc_controller.core.chained import pose_error
            truth = run.stack.sim.true_pose()
            run.extra['goal_odom'] = pose_error(run.plan.goal_odom, truth)
        run.stack.start(key, run.stack.restart_files(key))
        run.stack.wait_connected(key)
    return f


def _drop(fraction: float) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        run.stack.server.set_drop(fraction)
    return f


def _error_frames(run: Run) -> None:
    import can
    bus = run.stack.server.bus()
    try:
        for i in range(100):   # a burst of bus errors, the controller then reports bus-off
            bus.send(can.Message(arbitration_id=0x00000088, is_error_frame=True, dlc=8,
                                 data=bytes(8), is_extended_id=True))
        time.sleep(0.2)
        run.t_fault = time.time()   # the fault that must stop the robot: bus-off
        bus.send(can.Message(arbitration_id=0x00000040, is_error_frame=True, dlc=8,
                             data=bytes(8), is_extended_id=True))
    finally:
        bus.shutdown()


def _relay(stop: bool) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        run.stack.relay_paused = stop
        if stop:   # the odometry is stale from the last one delivered
            time.sleep(0.05)
            run.t_fault = run.stack.last_relay
    return f


def _publish_bad(what: str) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        if what in ('odom_nan', 'odom_inf'):
            pub, msg = run.stack.publisher(Odometry, 'odom'), Odometry()
            msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
            bad = math.nan if what == 'odom_nan' else math.inf
            msg.pose.pose.position.x = bad
            msg.twist.twist.linear.x = bad
            msg.pose.pose.orientation.w = 1.0
        elif what in ('cmd_nan', 'cmd_inf'):
            pub, msg = run.stack.publisher(Twist, 'cmd_vel'), Twist()
            msg.linear.x = math.nan if what == 'cmd_nan' else math.inf
            msg.angular.z = -math.inf
        else:
            pub, msg = run.stack.publisher(PoseStamped, 'goal_pose'), PoseStamped()
            msg.header.frame_id = 'map' if what == 'goal_frame' else 'odom'
            msg.pose.position.x = 0.0 if what == 'goal_frame' else 40.0
            msg.pose.orientation.w = 1.0
        for _ in range(10):
            if hasattr(msg, 'header'):
                msg.header.stamp = run.stack.node.get_clock().now().to_msg()
            pub.publish(msg)
            time.sleep(0.02)
    return f


#: flood rows: what is published, at what rate [Hz], for how long [s]
FLOOD_SECONDS = 10.0
#: the flood rows' pass figures: the controller's tick period and the CAN SYNC period [ms]
TICK_P99_MS, SYNC_P99_MS = 120.0, 11.0


def _flood(what: str, rate: float) -> Callable[[Run], None]:
    """Publish ``goal_pose`` (random valid goals, the true one last) or ``cmd_vel`` at ``rate``.

    From a thread of the harness, for FLOOD_SECONDS; the rate reached is recorded (a Python
    publisher on this machine may not reach 10 kHz: the figure says so).
    """
    def f(run: Run) -> None:
        import random

        from geometry_msgs.msg import Twist

        from rmpc_controller.ros.conversions import pose_stamped_msg
        stack, rng = run.stack, random.Random(run.plan.seed)
        if what == 'goal':
            from geometry_msgs.msg import PoseStamped
            pub = stack.publisher(PoseStamped, 'goal_pose')
            frame = stack.ctrl.odom_frame_id

            def msg():
                goal = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3)]
                return pose_stamped_msg(stack.node.get_clock().now().to_msg(), frame, goal)
        else:
            pub = stack.publisher(Twist, 'cmd_vel')

            def msg():
                twist = Twist()
                twist.linear.x, twist.angular.z = rng.uniform(0, 0.2), rng.uniform(-0.2, 0.2)
                return twist
        _publish_at(run, pub, lambda _: msg(), rate, what)
        if what == 'goal':   # the last valid goal wins: the true one
            stack.send_goal(run.extra.get('goal_odom', run.plan.goal_odom))
    return f


def _flood_check(run: Run) -> str:
    """Check the tick and SYNC periods during a flood (p99 over the row's run)."""
    ctrl, bridge = run.stack.watch.ctrl, run.stack.watch.bridge
    tick = float(ctrl.get('tick_period_ms_p99', 'nan'))
    sync = float(bridge.get('sync_period_ms_p99', 'nan'))
    run.extra['flood_periods_ms'] = {'tick_p99': tick, 'sync_p99': sync}
    bad = []
    if not tick <= TICK_P99_MS:
        bad.append(f'tick period p99 {tick:.1f} ms > {TICK_P99_MS:g} ms')
    if not sync <= SYNC_P99_MS:
        bad.append(f'SYNC period p99 {sync:.2f} ms > {SYNC_P99_MS:g} ms')
    return '; '.join(bad)


def _set_ctrl(values: dict[str, Any], expect_ok: bool = True) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        ok, why = run.stack.set_parameters('rmpc_node', values)
        run.extra.setdefault('set_parameters', []).append({'values': values, 'ok': ok,
                                                           'reason': why})
        if ok != expect_ok:
            run.notes.append(f'set {values}: ok={ok} ({why})')
    return f


def _counter(name: str, node: str = 'ctrl') -> Callable[[Run], str]:
    def f(run: Run) -> str:
        src = run.stack.watch.ctrl if node == 'ctrl' else run.stack.watch.bridge
        n = int(src.get(name, '0'))
        run.extra[name] = n
        return '' if n > 0 else f'{name} is 0: the fault was not seen'
    return f


#: [m] how far from the true goal a row may end (the odometry's drift is a few cm)
TRUE_GOAL_TOL = 0.25


def _jump_and_true_goal(run: Run) -> str:
    """Check that the odometry jump was seen and the robot ended at the true goal."""
    why = _counter('odometry_jumps')(run)
    dist = run.extra.get('true_final', [math.inf])[0]
    if dist > TRUE_GOAL_TOL:
        why = (why + '; ' if why else '') + (f'the robot ended {dist:.2f} m from the true '
                                             f'goal (> {TRUE_GOAL_TOL} m)')
    return why


def _rejected_param(run: Run) -> str:
    res = run.extra.get('set_parameters', [{}])[0]
    run.extra['reaction'] = res.get('reason', '')
    return '' if not res.get('ok', True) and 'n1' in res.get('reason', '') else \
        f'invalid parameter not rejected with its name: {res}'


def _e_stop(engaged: bool) -> Callable[[Run], None]:
    """Publish ``e_stop`` (true: engage; false: release, then check the wheels stayed still)."""
    def f(run: Run) -> None:
        from std_msgs.msg import Bool
        pub = run.extra.get('_e_stop_pub') or run.stack.publisher(Bool, 'e_stop')
        run.extra['_e_stop_pub'] = pub
        if engaged:
            time.sleep(0.3)   # matched before the fault's time is taken
            run.t_fault = time.time()
        for _ in range(5):
            pub.publish(Bool(data=engaged))
            time.sleep(0.02)
        if not engaged:
            time.sleep(0.5)   # released, not yet enabled: must stay still
            _still_until_now(run)
    return f


def _still_until_now(run: Run) -> None:
    """Record whether the wheels moved between the e-stop's standstill and now."""
    now = time.time()
    ts = standstill_time(run.stack.watch.truths, run.t_fault)
    if ts is None:
        run.extra['e_stop_motion_before_reset'] = 'never stood still'
        return
    moving = [(t, v, w) for t, v, w in run.stack.watch.truths
              if run.t_fault + ts <= t <= now
              and (abs(v) >= STANDSTILL_V or abs(w) >= STANDSTILL_W)]
    commanded = [(t, v) for series in run.sniff.rpdo.values() for t, v in series
                 if run.t_fault + ts <= t <= now and v != 0]
    run.extra['e_stop_motion_before_reset'] = (
        f'{len(moving)} moving samples, {len(commanded)} nonzero wheel commands'
        if moving or commanded else '')


def _e_stop_held(run: Run) -> str:
    """'' when the robot drove until the e-stop, stayed still until the reset, one e-stop."""
    before = [abs(v) for t, v, _ in run.stack.watch.truths if run.t_fault - 0.3 <= t
              <= run.t_fault]
    if not before or max(before) < 0.05:
        return 'the robot was not driving when the e-stop came'
    why = run.extra.get('e_stop_motion_before_reset', 'not measured')
    if why:
        return f'wheels moved before the reset: {why}'
    engaged = int(run.stack.watch.bridge.get('e_stops', '0'))
    run.extra['e_stops'] = engaged
    if engaged != 1:
        return f'the e-stop engaged {engaged} times, not once'
    return _counter('e_stop_rejected', 'bridge')(run)


def _beat_stop(stop: bool) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        beat = run.extra['_e_stop_beat']
        if stop:
            beat.on.clear()
            run.t_fault = time.time()   # the last beat was at most 0.1 s before
        else:
            beat.on.set()
            time.sleep(0.5)
            _still_until_now(run)
    return f


# -- odometry that jumps, comes stamped wrong, or has fields out of range ----------------------
TELEPORT = 1.0   # [m] the odometry's jump in the teleport row (along odom's x)


def _teleport(run: Run) -> None:
    """From now on the relayed odometry is TELEPORT further along x (a localisation reset)."""
    def shift(msg):
        msg.pose.pose.position.x += TELEPORT
        return (msg,)
    run.t_fault = time.time()
    run.stack.relay_mutate = shift
    # the operator's goal, the same place, in the shifted odometry frame
    run.extra['goal_odom'] = run.plan.goal_odom + [TELEPORT, 0.0, 0.0]


def _bad_stamps(kind: str) -> Callable[[Run], None]:
    """Relay each odometry message and after it a copy stamped in the past or the future."""
    def f(run: Run) -> None:
        from nav_msgs.msg import Odometry
        from rclpy.time import Duration, Time
        timeout = float(run.plan.ctrl_params.get('odom_timeout', 0.5))
        shift = Duration(seconds=-0.3 if kind == 'old' else timeout + 1.0)

        def twin(msg):
            bad = Odometry()
            bad.header.frame_id, bad.child_frame_id = msg.header.frame_id, msg.child_frame_id
            bad.header.stamp = (Time.from_msg(msg.header.stamp) + shift).to_msg()
            bad.pose, bad.twist = msg.pose, msg.twist
            return (msg, bad)
        run.stack.relay_mutate = twin
    return f


def _relay_as_is(run: Run) -> None:
    run.stack.relay_mutate = None


def _bad_odometry_flood(rate: float) -> Callable[[Run], None]:
    """Publish odometry with a field out of range on ``odom`` at ``rate`` for FLOOD_SECONDS.

    In turn: a wrong frame, a wrong child frame, a 100 kB frame name, a NaN covariance, a
    negative variance; each 3 m from the robot (taken, it would be a jump).
    """
    def f(run: Run) -> None:
        from nav_msgs.msg import Odometry
        stack = run.stack
        pub = stack.publisher(Odometry, 'odom')
        frame, base = stack.ctrl.odom_frame_id, stack.ctrl.base_frame_id
        kinds = ('frame', 'child_frame', 'oversized', 'nan_covariance', 'negative_variance')

        def msg(i: int):
            m = Odometry()
            m.header.frame_id, m.child_frame_id = frame, base
            m.header.stamp = stack.node.get_clock().now().to_msg()
            m.pose.pose.position.x = -3.0
            m.pose.pose.orientation.w = 1.0
            kind = kinds[i % len(kinds)]
            if kind == 'frame':
                m.header.frame_id = 'map'
            elif kind == 'child_frame':
                m.child_frame_id = 'another_robot/base_link'
            elif kind == 'oversized':
                m.header.frame_id = 'x' * 100_000
            elif kind == 'nan_covariance':
                m.pose.covariance[0] = math.nan
            else:
                m.twist.covariance[35] = -1.0
            return m
        _publish_at(run, pub, msg, rate, 'odom_bad_fields')
    return f


def _publish_at(run: Run, pub, msg: Callable[[int], Any], rate: float, what: str) -> None:
    n, t0 = 0, time.monotonic()
    next_t = t0
    while time.monotonic() - t0 < FLOOD_SECONDS:
        pub.publish(msg(n))
        n += 1
        next_t += 1.0 / rate
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    run.extra['flood'] = {'what': what, 'rate_hz_asked': rate, 'messages': n,
                          'rate_hz_reached': round(n / (time.monotonic() - t0), 1)}


def _no_jump_and_rejected(run: Run) -> str:
    """Check the bad-field flood: counted as rejected, none taken (no jump), periods kept."""
    why = [w for w in (_counter('rejected_odom')(run), _flood_check(run)) if w]
    jumps = int(run.stack.watch.ctrl.get('odometry_jumps', '0'))
    if jumps:
        why.append(f'{jumps} odometry jumps: a bad message was taken')
    return '; '.join(why)


# -- frames of other devices and of another master on the CAN bus ------------------------------
GARBAGE_FRAMES = 10_000
GARBAGE_RATE = 5000.0   # [frames/s] about 60 % of a 1 Mbit/s bus of 8-byte frames
#: the bridge's counters of each kind of the garbage row, in /diagnostics
GARBAGE_KINDS = ('tpdo_bad_length', 'unknown_cob_id', 'emcy_other_node')


def _drive_ids(run: Run) -> tuple[int, int]:
    return (int(run.plan.bridge_params['left_node_id']),
            int(run.plan.bridge_params['right_node_id']))


def _garbage_frames(seed: int, ids: tuple[int, int], n: int):
    """Return a seeded mix of frames a master must count and survive: (kind, COB-ID, data)."""
    import random
    rng = random.Random(seed)
    taken = {0x000, 0x080} | {base + i for i in ids for base in (
        0x080, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500, 0x580, 0x600, 0x700)}
    unknown = [c for c in range(0x001, 0x800) if c not in taken and not 0x081 <= c <= 0x0FF]
    emcy = [c for c in range(0x081, 0x100) if c - 0x080 not in ids]
    out = []
    for _ in range(n):
        kind = rng.choice(GARBAGE_KINDS)
        if kind == 'tpdo_bad_length':   # a drive's TPDO1/2 COB-ID, any length but its 6
            cob = rng.choice((0x180, 0x280)) + rng.choice(ids)
            dlc = rng.choice((0, 1, 2, 3, 4, 5, 7, 8))
        else:
            cob = rng.choice(unknown if kind == 'unknown_cob_id' else emcy)
            dlc = rng.randrange(9)
        out.append((kind, cob, bytes(rng.randrange(256) for _ in range(dlc))))
    return out


def _garbage_counts(run: Run) -> dict[str, int]:
    w = run.stack.watch
    bad_length = sum(int(d.get('tpdo_bad_length', '0')) for d in w.drives.values())
    return {'tpdo_bad_length': bad_length,
            'unknown_cob_id': int(w.bridge.get('unexpected_unknown_cob_id', '0')),
            'emcy_other_node': int(w.bridge.get('unexpected_emcy_other_node', '0'))}


def _send_frames(run: Run, frames, rate: float) -> None:
    import can
    bus = run.stack.server.bus()
    try:
        t0 = time.monotonic()
        for i, (_, cob, data) in enumerate(frames):
            bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            delay = t0 + (i + 1) / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        run.extra['frames_sent'] = len(frames)
        run.extra['frames_per_s_reached'] = round(len(frames) / (time.monotonic() - t0), 1)
    finally:
        bus.shutdown()


def _can_garbage(run: Run) -> None:
    frames = _garbage_frames(run.plan.seed, _drive_ids(run), GARBAGE_FRAMES)
    run.extra['_garbage_before'] = _garbage_counts(run)
    run.extra['garbage_sent'] = {k: sum(f[0] == k for f in frames) for k in GARBAGE_KINDS}
    run.t_fault = time.time()
    _send_frames(run, frames, GARBAGE_RATE)


def _garbage_check(run: Run) -> str:
    """Every garbage frame counted by its kind; the wheel commands inside the envelope."""
    before, sent = run.extra['_garbage_before'], run.extra['garbage_sent']
    got = {k: v - before[k] for k, v in _garbage_counts(run).items()}
    run.extra['garbage_counted'] = got
    why = [f'{k}: {got[k]} counted of {n} sent' for k, n in sent.items() if got[k] != n]
    return '; '.join(why + [w for w in (_envelope_check(run),) if w])


def _envelope_check(run: Run) -> str:
    """'' when every wheel command on the bus was inside the saturated envelope."""
    from rmpc_controller.core.robot import WheelGeometry
    from rmpc_controller.drive.config import BridgeConfig
    cfg = BridgeConfig.from_dict(run.plan.bridge_params)
    geo = WheelGeometry.of(run.plan.robot)
    limit = (cfg.v_max + cfg.omega_max * geo.wheel_separation / 2) * geo.counts_per_metre
    worst = max((abs(v) for series in run.sniff.rpdo.values() for _, v in series), default=0)
    run.extra['wheel_command_max_counts_per_s'] = [worst, round(limit)]
    return '' if worst <= limit + 1 else (f'a wheel command of {worst} counts/s, outside the '
                                          f'envelope {limit:.0f}')


def _foreign(what: str) -> Callable[[Run], None]:
    """Another master on the bus: a SYNC producer at 100 Hz for the hold, or an NMT stop."""
    def f(run: Run) -> None:
        if what == 'sync':
            frames = [('sync', 0x080, b'')] * 100
            run.t_fault = time.time()
            threading.Thread(target=_send_frames, args=(run, frames, 100.0),
                             daemon=True).start()
        else:
            run.t_fault = time.time()
            _send_frames(run, [('nmt', 0x000, b'\x02\x00')], 1000.0)   # stop, all nodes
    return f


def _fault_named(words: str) -> Callable[[Run], str]:
    """'' when the bridge latched a fault whose text holds ``words``."""
    def f(run: Run) -> str:
        return '' if words in run.extra.get('_reaction', '') else \
            f"no fault naming '{words}' was reported"
    return f


def _e_stop_setup(timeout: float) -> Callable[[Run], None]:
    def f(run: Run) -> None:
        run.plan.bridge_params['e_stop_timeout'] = timeout
        run.extra['_e_stop_beat'] = EStopBeat(run.plan.domain_id, run.plan.namespace)
    return f


def rows() -> list[Fault]:
    """Return the fault matrix (see the module docstring)."""
    hb = lambda r: _cfg(r, 'drive_heartbeat_timeout') + _cfg(r, 'sync_period')  # noqa: E731
    consumer = lambda r: _cfg(r, 'consumer_heartbeat_time') + _cfg(r, 'sync_period')  # noqa
    cmd_to = lambda r: _cfg(r, 'cmd_vel_timeout') + _cfg(r, 'sync_period')  # noqa: E731
    # the watchdog shares the node's executor with the tick: a tick under way when the
    # odometry goes stale holds the stop back by its time (the run's p99 tick)
    odom_to = lambda r: float(r.plan.ctrl_params.get('odom_timeout', 0.5)) + \
        ODOM_WATCHDOG + _cfg(r, 'sync_period') + 2 * DDS_HOP + \
        r.extra.get('_tick_p99', 0.0)  # noqa: E731
    return [
        Fault('drive_fault_emcy_left', _sim_fault('left', 'emcy'), _sim_fault('left', '')),
        Fault('drive_fault_emcy_right', _sim_fault('right', 'emcy'), _sim_fault('right', '')),
        Fault('drive_heartbeat_loss_left', _sim_fault('left', 'mute'), _sim_fault('left', ''),
              limit=hb),
        # the respawned bridge's odometry restarts at zero: rmpc_node drops the goal of the
        # old frame (odometry_jump), the goal is sent again in the new one
        Fault('bridge_sigkill', _kill('bridge'), _restart('bridge'), limit=consumer,
              killed=('bridge',), check=_jump_and_true_goal),
        # a localisation reset: odometry 1 m off from one message to the next; the goal is
        # sent again in the shifted frame, and the robot ends at the true one
        Fault('odometry_teleport_1m', _teleport, None, recover='goal',
              limit=lambda r: STEP_LIMIT + 2 * DDS_HOP, check=_jump_and_true_goal,
              setup=lambda r: r.stack.relay_odometry()),
        # each odometry message followed by a copy stamped before it, or after now +
        # odom_timeout: the copies are rejected and counted, the robot drives on
        Fault('odometry_stamped_in_the_past', _bad_stamps('old'), _relay_as_is, hold=2.0,
              stops=False, recover='none', check=_counter('rejected_odom_old'),
              setup=lambda r: r.stack.relay_odometry()),
        Fault('odometry_stamped_in_the_future', _bad_stamps('future'), _relay_as_is, hold=2.0,
              stops=False, recover='none', check=_counter('rejected_odom_future'),
              setup=lambda r: r.stack.relay_odometry()),
        Fault('controller_sigkill', _kill('ctrl'), _restart('ctrl'), limit=cmd_to,
              recover='goal', killed=('ctrl',)),
        Fault('recorder_sigkill', _kill('record'), _restart('record'), stops=False,
              recover='none', killed=('record',)),
        Fault('can_frames_dropped_10pct_5s', _drop(0.1), _drop(0.0), hold=5.0, stops=False,
              recover='none'),
        Fault('can_error_frames_bus_off', _error_frames, None, hold=0.5),
        # 10,000 frames of other devices (wrong-length TPDOs, unknown COB-IDs, EMCY of other
        # nodes) at 5,000 frames/s: each counted by kind, nothing stops
        Fault('can_garbage_10k_frames', _can_garbage, None, hold=0.0, stops=False,
              recover='none', check=_garbage_check),
        # another master: its SYNC or NMT stop latches a fault naming it; reset, enable, goal
        Fault('can_second_sync_producer', _foreign('sync'), None,
              check=_fault_named('second SYNC producer')),
        Fault('can_foreign_nmt_stop', _foreign('nmt'), None,
              check=_fault_named('NMT command from another master')),
        Fault('stale_odometry', _relay(True), _relay(False), hold=2.0, limit=odom_to,
              recover='none', setup=lambda r: r.stack.relay_odometry()),
        Fault('odometry_nan', _publish_bad('odom_nan'), None, stops=False, recover='none',
              check=_counter('rejected_odom')),
        Fault('odometry_inf', _publish_bad('odom_inf'), None, stops=False, recover='none',
              check=_counter('rejected_odom')),
        Fault('cmd_vel_nan', _publish_bad('cmd_nan'), None, stops=False, recover='none',
              check=_counter('rejected_commands', 'bridge')),
        Fault('cmd_vel_inf', _publish_bad('cmd_inf'), None, stops=False, recover='none',
              check=_counter('rejected_commands', 'bridge')),
        Fault('goal_wrong_frame', _publish_bad('goal_frame'), None, stops=False,
              recover='none', check=_counter('rejected_goal')),
        Fault('goal_outside_state_bounds', _publish_bad('goal_far'), None, stops=False,
              recover='none', check=_counter('rejected_goal')),
        # the state bounds cannot hold: the OSQP fallback drops the state rows for the tick
        # and keeps the input, increment and velocity rows (README, Known limits)
        Fault('infeasible_qp', _set_ctrl({'xi_max': 0.05}), _set_ctrl({'xi_max': 14.142}),
              stops=False, recover='none', check=_counter('fallbacks')),
        Fault('pdnn_iteration_cap', _set_ctrl({'pdnn_max_iter': 1, 'pdnn_polish': False}),
              _set_ctrl({'pdnn_max_iter': 20000, 'pdnn_polish': True}), hold=2.0,
              stops=False, recover='none', check=_counter('not_converged')),
        Fault('invalid_parameter_at_run_time', _set_ctrl({'n1': 0}, expect_ok=False), None,
              stops=False, recover='none', check=_rejected_param),
        # the e-stop: a quick stop of both drives, held until e_stop is false and ~/enable
        Fault('e_stop_mid_drive', _e_stop(True), _e_stop(False), check=_e_stop_held),
        # silent for longer than e_stop_timeout (with the hold equal to it, the release raced
        # the engagement)
        Fault('e_stop_topic_silent', _beat_stop(True), _beat_stop(False),
              hold=E_STOP_TIMEOUT + 0.5,
              limit=lambda r: E_STOP_TIMEOUT + 0.02 + _cfg(r, 'sync_period') + DDS_HOP,
              setup=_e_stop_setup(E_STOP_TIMEOUT), check=_e_stop_held),
        # floods: the last valid goal wins; the bridge keeps its SYNC, the controller its tick
        Fault('goal_pose_flood_1khz_10s', _flood('goal', 1000.0), None, hold=0.0,
              stops=False, recover='none', check=_flood_check),
        Fault('odometry_bad_fields_flood_1khz_10s', _bad_odometry_flood(1000.0), None,
              hold=0.0, stops=False, recover='none', check=_no_jump_and_rejected),
        Fault('cmd_vel_flood_10khz_10s', _flood('cmd', 10000.0), None, hold=0.0,
              stops=False, recover='none', check=_flood_check),
        Fault('cpu_load_2_burners_per_core', lambda r: None, None, stops=False,
              recover='none', burners=2 * (os.cpu_count() or 1), run_for=60.0),
    ]


# -- one run -------------------------------------------------------------------------------
def _burners(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             start_new_session=True) for _ in range(n)]


def _recover(run: Run, how: str) -> None:
    stack = run.stack
    if how == 'reset':
        time.sleep(0.5)
        stack.trigger('rmpc_can_bridge/reset_faults')
        stack.wait(lambda: not stack.bridge.faults, 10.0, 'the faults cleared')
        time.sleep(0.3)
        stack.trigger('rmpc_can_bridge/enable')
        stack.wait(lambda: stack.bridge.enabled, 15.0, 'the drives enabled again')
    if how in ('reset', 'goal'):
        stack.send_goal(run.extra.get('goal_odom', run.plan.goal_odom))


def _wait_goal(stack, deadline: float, hold: float) -> bool:
    since = None
    while time.monotonic() < deadline:
        if stack.ctrl.counters.get('goals_reached', 0) >= 1 and not stack.bridge.faults:
            since = since or time.monotonic()
            if time.monotonic() - since >= hold:
                return True
        else:
            since = None
        time.sleep(0.1)
    return False


def _drive_row(f: Fault, run: Run, at: float, duration: float) -> dict[str, Any]:
    stack = run.stack
    t_goal = time.monotonic()
    stack.send_goal(run.plan.goal_odom)
    time.sleep(at)
    run.t_fault = time.time()
    faults_before = list(stack.bridge.faults)
    f.inject(run)
    time.sleep(f.hold)
    t_clear = time.time()
    if f.clear is not None:
        f.clear(run)
    reaction = '; '.join(stack.bridge.faults) or stack.ctrl.state
    run.extra['_reaction'] = reaction
    _recover(run, f.recover)
    if f.recover == 'none':   # not expected to need one; an operator would recover anyway
        time.sleep(0.5)
        how = 'reset' if stack.bridge.faults else \
            'goal' if stack.ctrl.state in ('stalled', 'odometry jump', 'clock reset') else ''
        if how:
            run.extra['operator_recovery'] = f'{how} after: {reaction}'
            _recover(run, how)
    reached = _wait_goal(stack, t_goal + max(duration, f.run_for), 2.0)
    while reached and time.monotonic() < t_goal + f.run_for:   # and it stays so
        reached = not stack.bridge.faults and stack.ctrl.state not in ('stale', 'error')
        time.sleep(0.1)
    if stack.bridge.faults:
        reaction = '; '.join(stack.bridge.faults)
    time.sleep(0.3)
    from rmpc_controller.core.chained import pose_error
    err = pose_error(stack.sim.true_pose(), run.plan.goal_odom)   # the plant's own frame
    run.extra['true_final'] = [round(math.hypot(err[0], err[1]), 3), round(abs(err[2]), 3)]
    return {'reaction': reaction, 'goal_reached': reached, 't_clear': t_clear,
            'faults_before': faults_before}


def _measure(f: Fault, run: Run, res: dict[str, Any]) -> dict[str, Any]:
    t0, t1 = run.t_fault, res['t_clear']
    if 'bridge' in f.killed:   # the drives stop by themselves: their EMCY
        firsts = {}
        for t, n, code in run.sniff.emcy:
            if t >= t0 and n not in firsts:
                firsts[n] = t
        tz = max(firsts.values()) - t0 if len(firsts) == 2 else None
    else:
        tz = zero_command_time(run.sniff.rpdo, t0, t1)
    ts = standstill_time(run.stack.watch.truths, t0)
    return {'time_to_zero_command_s': tz if f.stops else None,
            'time_to_standstill_s': ts if f.stops else None,
            'wheels_stopped_unasked': (tz is not None and ts is not None and ts < f.hold
                                       and not f.stops and tz < f.hold)}


def _bags_readable(run: Run) -> bool:
    from rmpc_controller.io.bagio import open_any
    ok = True
    for bag in [run.plan.bag, *run.stack.extra_bags]:
        try:
            reader = open_any(bag, workdir=tempfile.mkdtemp(prefix='rmpc_faults_'))
            n = sum(1 for _ in reader.messages())
            reader.close()
            ok = ok and (n > 0 or bag != run.plan.bag)   # a restarted recorder's may be empty
        except Exception as e:  # noqa: BLE001 - unreadable is the finding
            run.notes.append(f'bag {bag}: {e!r}')
            ok = False
    return ok


def run_fault(f: Fault, out: Path, at: float = 3.0, duration: float = 60.0,
              seed: int = 0) -> dict[str, Any]:
    """Run one row; return its result (the module docstring's fields and details)."""
    from rmpc_controller.tools.stack.plan import make_plan
    from rmpc_controller.tools.stack.processes import SCRIPTS, ProcStack, tracebacks
    plan = make_plan('fig6', None, None, (0.0, 0.0, 0.0), out / f.name, seed, None, None)
    monitor = StallMonitor()
    burners = _burners(f.burners)
    stack = ProcStack(plan)
    run = Run(stack, plan, None)   # type: ignore[arg-type]
    res: dict[str, Any] = {'reaction': '', 'goal_reached': False, 't_clear': math.nan}
    try:
        if f.setup:
            f.setup(run)
        stack.build(plan)
        run.sniff = Sniffer(stack.server, (int(plan.bridge_params['left_node_id']),
                                           int(plan.bridge_params['right_node_id'])),
                            int(plan.bridge_params.get('master_node_id', 127)))
        res = _drive_row(f, run, at, duration)
        check = f.check(run) if f.check else ''
        if not f.stops and run.extra.get('operator_recovery'):   # it must not have stopped
            check = (check + '; ' if check else '') + 'the robot was stopped (recovered: ' + \
                run.extra['operator_recovery'] + ')'
        if check:
            run.notes.append(check)
        meas = _measure(f, run, res)
        sync = {k: stack.watch.bridge.get(f'sync_period_ms_{k}')
                for k in ('p50', 'p99', 'max', 'max_at_s')}
        late = stack.watch.bridge.get('late_cycles')
        tick = stack.ctrl.tick_time_percentiles()
        period = stack.ctrl.tick_period_stats()
    except Exception as e:  # noqa: BLE001 - a row that cannot run fails, the others go on
        run.notes.append(f'{type(e).__name__}: {e}')
        meas, sync, late, tick, check = ({'time_to_zero_command_s': None,
                                          'time_to_standstill_s': None}, {}, None,
                                         (math.nan, math.nan), 'error')
        period = (math.nan,) * 3
    finally:
        if run.sniff is not None:
            run.sniff.close()
        if '_e_stop_beat' in run.extra:
            run.extra['_e_stop_beat'].close()
        stack.close()
        for b in burners:
            b.kill()
            b.wait()
    bus_gaps = run.sniff.gaps(run.t_fault) if run.sniff is not None else {}
    diags = worst_diagnostics(stack.watch.diag_changes, run.t_fault, res['t_clear'] + 1.0)
    stalls = monitor.result(run.t_fault)
    crashed = {SCRIPTS[k]: c for k, c in stack.exit_codes.items()
               if c != 0 and k not in f.killed}
    crashed.update({k: 'traceback' for k in tracebacks(stack)})
    if math.isfinite(tick[1]):
        run.extra['_tick_p99'] = tick[1]
    limit = f.limit(run) if f.limit else STEP_LIMIT
    tz = meas['time_to_zero_command_s']
    bag_ok = _bags_readable(run)
    passed = (not check and not crashed and bag_ok and res['goal_reached']
              and (not f.stops or (tz is not None and tz <= limit)))
    return {'name': f.name, 'time_to_zero_command_s': tz,
            'time_to_standstill_s': meas['time_to_standstill_s'],
            'limit_s': limit if f.stops else None, 'recovered': res['goal_reached'],
            'goal_reached': res['goal_reached'], 'bag_readable': bag_ok, 'passed': passed,
            'reaction': res['reaction'], 'crashed': crashed, 'notes': run.notes,
            'sync_period_ms': sync, 'late_cycles': late,
            'tick_ms_p99': tick[1] * 1e3, 'bus_gaps': bus_gaps, 'machine_stalls': stalls,
            'diagnostics': diags,
            'tick_period_ms': dict(zip(('p50', 'p99', 'max'), (v * 1e3 for v in period))),
            'startup_fault_resets': stack.startup_fault_resets,
            'startup_faults': stack.startup_faults, **{k: v for k, v in run.extra.items()
                                             if k != 'killed_bag' and not k.startswith('_')}}


def _bag_cell(readable: bool | None) -> str:
    return 'no bag' if readable is None else 'readable' if readable else 'NOT readable'


def _ms(v: Any) -> str:
    return '–' if v is None or not math.isfinite(v) else f'{v:.1f}'


def table(doc: dict[str, Any]) -> str:
    """Return docs/faults.md's table of a ``--json`` result (``rmpc_faults --table FILE``)."""
    def f(v: Any) -> str:
        return '–' if v is None else f'{v:.3f}'
    lines = ['| fault | reaction | diagnostics | zero command [s] | limit [s] | standstill [s] '
             '| goal reached after | bag | SYNC p50 / p99 / max [ms] | late cycles | tick period '
             'p99 [ms] | passed |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in doc['faults']:
        react = r['reaction'].split('; ')[0] if r['reaction'] else ''
        for key in ('rejected_odom', 'rejected_commands', 'rejected_goal', 'fallbacks',
                    'not_converged'):
            if key in r:
                react += f' ({key} {r[key]})'
        sync = r.get('sync_period_ms') or {}
        diag = '; '.join(f"{n.split(': ')[-1]} {v.split(':')[0]}"
                         for n, v in (r.get('diagnostics') or {}).items()) or 'OK'
        lines.append(f"| {r['name']} | {react} | {diag} | {f(r['time_to_zero_command_s'])} | "
                     f"{f(r['limit_s'])} | {f(r['time_to_standstill_s'])} | "
                     f"{'yes' if r['goal_reached'] else 'no'} | "
                     f"{_bag_cell(r['bag_readable'])} | "
                     f"{sync.get('p50', '–')} / {sync.get('p99', '–')} / "
                     f"{sync.get('max', '–')} | {r.get('late_cycles', '–')} | "
                     f"{_ms(r.get('tick_period_ms', {}).get('p99'))} | "
                     f"{'yes' if r['passed'] else 'NO'} |")
    lines.append(f"\n{doc['passed']} of {doc['total']} passed.")
    return '\n'.join(lines) + '\n'


def _soak(p: argparse.ArgumentParser, a: argparse.Namespace) -> int:
    if not (math.isfinite(a.soak) and 0.5 <= a.soak <= 24 * 60):
        p.error(f'--soak (={a.soak}) must be in [0.5, 1440] minutes')
    if not (math.isfinite(a.goal_period) and 5.0 <= a.goal_period <= 600.0):
        p.error(f'--goal-period (={a.goal_period}) must be in [5, 600] s')
    from rmpc_controller.tools.soak import run_soak
    from rmpc_controller.tools.stack.launch import interrupt_on_sigterm
    interrupt_on_sigterm()
    out = Path(a.out or f'runs/soak_{time.strftime("%Y%m%d_%H%M%S")}')
    doc = run_soak(a.soak, out, a.seed, a.goal_period)
    (out / 'soak.json').write_text(json.dumps(doc, indent=2, default=str) + '\n')
    print(json.dumps(doc, indent=2, default=str))
    return 0 if doc['passed'] else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_faults``."""
    from rmpc_controller.tools.clock_rows import CLOCK_ROWS, run_clock_row
    names = [f.name for f in rows()] + [name for name, _, _ in CLOCK_ROWS]
    p = argparse.ArgumentParser(prog='rmpc_faults', description=__doc__.splitlines()[0])
    p.add_argument('--only', nargs='+', metavar='NAME', choices=names,
                   help='run only these rows: ' + ', '.join(names))
    p.add_argument('--out', default=None, help='output directory (default runs/faults_<time>)')
    p.add_argument('--at', type=float, default=3.0, help='fault this long after the goal [s]')
    p.add_argument('--duration', type=float, default=60.0, help='longest run per row [s]')
    p.add_argument('--json', action='store_true', help='print the JSON result only')
    p.add_argument('--seed', type=int, default=0,
                   help="seed of the road and of the lossy bus's loss pattern (default 0)")
    p.add_argument('--load-runs', type=int, default=1, metavar='K',
                   help='run the CPU-load row K times (docs/faults.md quotes K = 5)')
    p.add_argument('--table', metavar='JSON', help="print docs/faults.md's table of a saved "
                                                   'result (faults.json) and exit')
    p.add_argument('--soak', type=float, metavar='MINUTES',
                   help='instead of the rows: the stack for MINUTES, a new random goal every '
                        '--goal-period s, recorder on (memory, tick and SYNC windows, faults, '
                        'goals, the bag against what was received; see tools/soak.py)')
    p.add_argument('--goal-period', type=float, default=20.0, metavar='S',
                   help='with --soak: seconds between goals (default 20)')
    p.add_argument('--soak-table', metavar='JSON',
                   help="print docs/faults.md's soak tables of a saved soak result (soak.json) "
                        'and exit')
    a = p.parse_args(argv)
    if a.table:
        print(table(json.loads(Path(a.table).read_text())), end='')
        return 0
    if a.soak_table:
        from rmpc_controller.tools.soak import table as soak_table
        print(soak_table(json.loads(Path(a.soak_table).read_text())), end='')
        return 0
    if a.soak is not None:
        return _soak(p, a)
    if not (math.isfinite(a.at) and 0.5 <= a.at <= 30.0):
        p.error(f'--at (={a.at}) must be in [0.5, 30] s')
    if not 1 <= a.load_runs <= 100:
        p.error(f'--load-runs (={a.load_runs}) must be in [1, 100]')
    if not (math.isfinite(a.duration) and 10.0 <= a.duration <= 600.0):
        p.error(f'--duration (={a.duration}) must be in [10, 600] s')
    from rmpc_controller.tools.stack.launch import interrupt_on_sigterm
    interrupt_on_sigterm()
    out = Path(a.out or f'runs/faults_{time.strftime("%Y%m%d_%H%M%S")}')
    results = []
    todo = []
    for f in rows():
        if not a.only or f.name in a.only:
            todo += [f] * (a.load_runs if f.burners else 1)
    for i, f in enumerate(todo):
        r = run_fault(f, out / f'{i:02d}', a.at, a.duration, a.seed)
        results.append(r)
        if not a.json:
            tz = r['time_to_zero_command_s']
            print(f"{r['name']:32s} {'PASS' if r['passed'] else 'FAIL'}  zero command "
                  f"{'-' if tz is None else f'{tz:.3f}'} s (limit "
                  f"{'-' if r['limit_s'] is None else format(r['limit_s'], '.3f')}), "
                  f"goal {r['goal_reached']}, bag {r['bag_readable']}; {r['reaction']}"
                  + (f"; notes: {r['notes']}" if r['notes'] else ''), file=sys.stderr)
    for name, _, _ in CLOCK_ROWS:   # on simulated time, in one process (tools/clock_rows.py)
        if not a.only or name in a.only:
            r = run_clock_row(name, a.duration)
            results.append(r)
            if not a.json:
                print(f"{name:32s} {'PASS' if r['passed'] else 'FAIL'}  zero command "
                      f"{r['time_to_zero_command_s']} s, goal {r['goal_reached']}; "
                      f"{r['reaction']}" + (f"; notes: {r['notes']}" if r['notes'] else ''),
                      file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    doc = {'faults': results, 'passed': sum(r['passed'] for r in results),
           'total': len(results)}
    (out / 'faults.json').write_text(json.dumps(doc, indent=2, default=str) + '\n')
    print(json.dumps(doc, indent=2, default=str))
    return 0 if doc['passed'] == doc['total'] else 1


if __name__ == '__main__':
    sys.exit(main())
