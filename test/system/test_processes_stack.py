"""The stack as OS processes on python-can-remote's bus, and the pieces rmpc_faults measures with.

The whole fault matrix is a command (``rmpc_faults``, minutes); here: fig6 to the goal with
every node its own process, the bus across processes (client-side periodic frames, lost
frames), and the measurement functions on hand-made series.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import can  # noqa: E402
import pytest  # noqa: E402

from rmpc_controller.drive.bus import open_bus  # noqa: E402
from rmpc_controller.tools.faults import rows, standstill_time, zero_command_time  # noqa: E402
from rmpc_controller.tools.stack.launch import CanServer  # noqa: E402


def _drain(bus, seconds):
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = bus.recv(0.05)
        if m is not None:
            out.append(m)
    return out


@pytest.mark.slow
@pytest.mark.processes
def test_frames_cross_processes_and_the_server_loses_them_on_request(tmp_path):
    srv = CanServer(tmp_path / 'srv.log', channel='t')
    a, b = open_bus('remote', srv.url, 0), open_bus('remote', srv.url, 0)
    try:
        for i in range(200):
            a.send(can.Message(arbitration_id=0x181, data=[i % 256], is_extended_id=False))
        got = _drain(b, 1.0)
        assert [m.data[0] for m in got] == [i % 256 for i in range(200)]   # all, in order
        srv.set_drop(0.3)
        time.sleep(0.3)
        for i in range(400):
            a.send(can.Message(arbitration_id=0x181, data=[1], is_extended_id=False))
        lost = 400 - len(_drain(b, 1.0))
        assert 60 <= lost <= 180, lost   # 30 % of 400 = 120, binomial sd 9
        srv.set_drop(0.0)
        time.sleep(0.3)
        for i in range(100):
            a.send(can.Message(arbitration_id=0x181, data=[1], is_extended_id=False))
        assert len(_drain(b, 1.0)) == 100
    finally:
        a.shutdown()
        b.shutdown()
        srv.close()


@pytest.mark.processes
def test_periodic_frames_stop_when_their_sender_process_dies(tmp_path):
    # python-can-remote would run periodic frames on the server; a killed bridge's
    # heartbeat would go on and the drives would never stop by their consumer heartbeat
    srv = CanServer(tmp_path / 'srv.log', channel='t')
    sniff = open_bus('remote', srv.url, 0)
    code = ('import sys, time, can\n'
            'from rmpc_controller.drive.bus import open_bus\n'
            f'bus = open_bus("remote", "{srv.url}", 0)\n'
            'bus.send_periodic(can.Message(arbitration_id=0x77F, data=[5], '
            'is_extended_id=False), 0.02)\n'
            'print("sending", flush=True)\n'
            'time.sleep(60)\n')
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b'sending'
        assert len([m for m in _drain(sniff, 0.5) if m.arbitration_id == 0x77F]) >= 10
        proc.send_signal(signal.SIGKILL)
        proc.wait(5.0)
        _drain(sniff, 0.2)
        assert not [m for m in _drain(sniff, 0.5) if m.arbitration_id == 0x77F]
    finally:
        proc.kill()
        sniff.shutdown()
        srv.close()


def test_zero_command_time_finds_the_step_and_the_start_of_the_ramp():
    t0 = 100.0
    step = {1: [(99.9, 500), (100.0, 500), (100.05, 0), (100.1, 0)],
            2: [(99.9, -500), (100.02, -500), (100.06, 0), (100.1, 0)]}
    assert abs(zero_command_time(step, t0, 101.0) - 0.06) < 1e-9
    ramp = {1: [(100.0, 500), (100.5, 500), (100.51, 400), (100.52, 300), (100.53, 0)],
            2: [(100.0, 500), (100.5, 500), (100.51, 400), (100.52, 300), (100.53, 0)]}
    assert abs(zero_command_time(ramp, t0, 101.0) - 0.51) < 1e-9
    never = {1: [(100.0, 500), (100.5, 400)], 2: [(100.0, 0)]}
    assert zero_command_time(never, t0, 101.0) is None


def test_standstill_needs_the_twist_to_stay_zero():
    truths = [(10.0 + 0.02 * i, 0.3 if i < 10 else 0.0, 0.0) for i in range(40)]
    truths[15] = (truths[15][0], 0.01, 0.0)   # a twitch restarts the count
    assert abs(standstill_time(truths, 10.0) - 0.32) < 1e-9
    assert standstill_time(truths[:20], 10.0) is None


def test_the_fault_matrix_has_the_issue_rows():
    names = {f.name for f in rows()}
    for need in ('drive_fault_emcy_left', 'drive_fault_emcy_right', 'drive_heartbeat_loss_left',
                 'bridge_sigkill', 'controller_sigkill', 'recorder_sigkill',
                 'can_frames_dropped_10pct_5s', 'can_error_frames_bus_off', 'stale_odometry',
                 'odometry_nan', 'odometry_inf', 'cmd_vel_nan', 'cmd_vel_inf',
                 'goal_wrong_frame', 'goal_outside_state_bounds', 'infeasible_qp',
                 'pdnn_iteration_cap', 'invalid_parameter_at_run_time',
                 'cpu_load_2_burners_per_core', 'e_stop_mid_drive', 'e_stop_topic_silent',
                 'odometry_teleport_1m', 'odometry_stamped_in_the_past',
                 'odometry_stamped_in_the_future', 'odometry_bad_fields_flood_1khz_10s',
                 'goal_pose_flood_1khz_10s', 'cmd_vel_flood_10khz_10s',
                 'can_garbage_10k_frames', 'can_second_sync_producer', 'can_foreign_nmt_stop'):
        assert need in names


def test_the_garbage_frames_are_of_the_kinds_the_bridge_counts():
    """The CAN garbage row's mix: seeded, 10,000 frames, each of the kind it is counted as."""
    from rmpc_controller.drive.base import _BusMonitor
    from rmpc_controller.tools.faults import GARBAGE_FRAMES, _garbage_frames
    ids = (1, 2)
    frames = _garbage_frames(5, ids, GARBAGE_FRAMES)
    assert frames == _garbage_frames(5, ids, GARBAGE_FRAMES) != _garbage_frames(6, ids, 100)
    monitor = _BusMonitor(ids)
    kinds = {k: 0 for k in ('tpdo_bad_length', 'unknown_cob_id', 'emcy_other_node')}
    for kind, cob, data in frames:
        kinds[kind] += 1
        if kind == 'tpdo_bad_length':
            assert cob in (0x181, 0x182, 0x281, 0x282) and len(data) != 6
            assert monitor.kind(cob) is None   # a drive's own COB-ID: the length tells
        else:
            assert monitor.kind(cob) == kind and len(data) <= 8
    assert len(frames) == GARBAGE_FRAMES and min(kinds.values()) > 3000


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.alone
def test_fig6_with_every_node_its_own_process_reaches_the_goal(tmp_path):
    from rmpc_controller.tools.demo import run
    s = run('fig6', out=tmp_path / 'run', duration=60.0, progress=False, processes=True)
    assert s['status'] == 'goal reached and held', s['status']
    assert s['final_position_error_m'] <= 0.1 and s['final_heading_error_rad'] <= 0.1
    procs = s['processes']
    assert set(procs['exit_codes']) == {'rmpc_node', 'rmpc_can_bridge', 'rmpc_record',
                                        'rmpc_drive_sim'}
    assert all(c == 0 for c in procs['exit_codes'].values()), procs
    assert not procs['tracebacks'], procs['tracebacks']
    assert s['bag_message_counts']['/cmd_vel'] > 50
    assert Path(s['png']).is_file()


def test_the_readme_table_of_a_result():
    from rmpc_controller.tools.faults import table
    doc = {'faults': [{'name': 'x', 'reaction': 'left drive: EMCY 0x2310; more',
                       'time_to_zero_command_s': 0.0123, 'limit_s': 0.2,
                       'time_to_standstill_s': None, 'goal_reached': True,
                       'bag_readable': True, 'passed': True,
                       'sync_period_ms': {'p50': '10.0', 'p99': '10.5', 'max': '30.1'},
                       'late_cycles': '2', 'tick_period_ms': {'p99': 104.26},
                       'diagnostics': {'/rmpc_can_bridge: bridge': 'ERROR: fault: x'}}],
           'passed': 1, 'total': 1}
    out = table(doc)
    assert '| x | left drive: EMCY 0x2310 | bridge ERROR | 0.012 | 0.200 | – | yes | readable | ' \
           '10.0 / 10.5 / 30.1 | 2 | 104.3 | yes |' in out
    assert '1 of 1 passed.' in out


@pytest.mark.processes
def test_the_stall_monitor_sees_a_machine_that_stood_still():
    import os
    import signal
    import time

    from rmpc_controller.tools.stack.probes import StallMonitor
    mon = StallMonitor()
    time.sleep(1.0)                     # the interpreter is up and looping
    os.kill(mon.proc.pid, signal.SIGSTOP)   # as a host that takes the CPUs for 0.3 s
    time.sleep(0.3)
    os.kill(mon.proc.pid, signal.SIGCONT)
    time.sleep(0.2)
    t_end = time.time()
    res = mon.result(t_end)
    assert res['count'] >= 1
    assert 280 <= res['max_ms'] <= 2000
    assert -0.6 <= res['at_s'] <= 0.0


def test_worst_diagnostics_in_the_fault_window():
    from rmpc_controller.tools.faults import worst_diagnostics
    changes = [(0.0, 'b: bridge', 0, 'ok'), (5.0, 'c: RMPC controller', 1, 'fallback'),
               (9.5, 'a: old', 2, 'error before'), (10.2, 'b: bridge', 2, 'fault: EMCY'),
               (10.4, 'b: bridge', 0, 'ok'), (10.5, 'c: RMPC controller', 0, 'active'),
               (12.0, 'd: late', 2, 'after the window')]
    out = worst_diagnostics(changes, 10.0, 11.0)
    assert out == {'a: old': 'ERROR: error before', 'b: bridge': 'ERROR: fault: EMCY',
                   'c: RMPC controller': 'WARN: fallback'}
    assert worst_diagnostics(changes[:1], 10.0, 11.0) == {}


def _max_gap(times):
    """Longest interval [s] between successive times of a sorted list."""
    return max(b - a for a, b in zip(times, times[1:]))


def _enabled_loop(cfg):
    """Return a started CanProcess on ``cfg`` with both drives enabled."""
    from rmpc_controller.drive.can_process import CanProcess
    loop = CanProcess(cfg)
    loop.start()
    assert loop.enable()[0]
    deadline = time.monotonic() + 5.0
    while not loop.enabled and time.monotonic() < deadline:
        loop.cycle()
        time.sleep(0.01)
    assert loop.enabled, loop.faults
    return loop


def _hold_the_gil(sniff, loop):
    """Hold this process's GIL for about 0.5 s; return (frames around it, start, length)."""
    _drain(sniff, 0.3)
    t0 = time.time()
    sum(range(30_000_000))            # one C call: the GIL is not released
    held = time.time() - t0
    frames = _drain(sniff, 0.5)
    loop.cycle()
    assert held >= 0.3, held          # long enough to matter
    return frames, t0, held


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.alone
def test_the_can_loop_keeps_sync_and_heartbeat_while_the_node_process_holds_the_gil(tmp_path):
    """The bridge's CAN loop is a process of its own (drive/can_process.py).

    In the node's process rclpy holds the GIL while a reliable DDS write waits for a slow
    subscriber (0.33 s measured in rmpc_faults). Here the test process, which owns the
    CanProcess proxy, holds its GIL for about 0.5 s in one C call; the loop must go on
    sending SYNC and the master heartbeat, and the drives (another process) stay enabled.
    """
    from rmpc_controller.drive.config import BridgeConfig
    srv = CanServer(tmp_path / 'srv.log', channel='t')
    sim_code = ('import time\n'
                'from rmpc_controller.drive.bus import open_bus\n'
                'from rmpc_controller.sim.plant import SimulatedBase\n'
                f'sim = SimulatedBase(open_bus("remote", "{srv.url}", 0))\n'
                'print("up", flush=True)\n'
                'time.sleep(120)\n')
    sim = subprocess.Popen([sys.executable, '-c', sim_code], stdout=subprocess.PIPE)
    sniff = open_bus('remote', srv.url, 0)
    loop = None
    try:
        assert sim.stdout.readline().strip() == b'up'
        cfg = BridgeConfig(can_interface='remote', can_channel=srv.url, boot_timeout=5.0,
                           consumer_heartbeat_time=0.2, drive_heartbeat_timeout=0.3)
        loop = _enabled_loop(cfg)
        frames, t0, held = _hold_the_gil(sniff, loop)          # the hold was long enough to matter
        sync = sorted(m.timestamp for m in frames if m.arbitration_id == 0x80)
        hb = sorted(m.timestamp for m in frames if m.arbitration_id == 0x700 + cfg.master_node_id)
        during = [t for t in sync if t0 <= t <= t0 + held]
        # in one process with the GIL holder, nothing would be sent for the whole hold; the
        # margins allow for a loaded 2-core machine (the loop and server run unprivileged)
        assert len(during) >= 0.5 * held / cfg.sync_period, (len(during), held)
        assert _max_gap(sync) < min(0.2, 0.6 * held)
        assert _max_gap(hb) < cfg.master_heartbeat_period + 0.15
        assert loop.enabled and not loop.faults, loop.faults
        report = loop.shutdown()
        assert report and report[0] == 'zero: standstill', report
    finally:
        if loop is not None:
            loop.close()
        sim.kill()
        sniff.shutdown()
        srv.close()


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.alone
def test_the_simulated_drives_go_on_while_the_simulator_node_holds_the_gil(tmp_path):
    """rmpc_drive_sim's drives and plant are a process of their own (sim/sim_process.py).

    Both proxies (the simulator's and the bridge's) live in this process, which holds its
    GIL for about 0.5 s: the drives go on answering SYNC and sending heartbeats, and the
    bridge sees no stale TPDOs and no missing heartbeat.
    """
    from rmpc_controller.drive.config import BridgeConfig
    from rmpc_controller.runtime.processes import fifo_process
    from rmpc_controller.sim.config import DriveSimConfig
    from rmpc_controller.sim.sim_process import SimProcess
    from rmpc_controller.tools.stack.processes import SIM_PRIORITY
    srv = CanServer(tmp_path / 'srv.log', channel='t')
    fifo_process(srv.proc.pid, SIM_PRIORITY)   # as rmpc_demo --processes (where the OS allows):
    sniff = open_bus('remote', srv.url, 0)  # a starved bus would be another test
    params = {**DriveSimConfig().to_dict(), 'can_interface': 'remote', 'can_channel': srv.url,
              'thread_priority': SIM_PRIORITY}
    sim = SimProcess(params, None, None)
    loop = None
    try:
        sim.start()
        cfg = BridgeConfig(can_interface='remote', can_channel=srv.url, boot_timeout=5.0,
                           thread_priority=50)
        loop = _enabled_loop(cfg)
        frames, t0, held = _hold_the_gil(sniff, loop)
        for node in (cfg.left_node_id, cfg.right_node_id):
            hb = sorted(m.timestamp for m in frames if m.arbitration_id == 0x700 + node)
            tpdo = sorted(m.timestamp for m in frames if m.arbitration_id == 0x180 + node)
            assert any(t0 <= t <= t0 + held for t in hb), node   # sent during the hold
            assert _max_gap(hb) < cfg.drive_heartbeat_period + 0.15
            assert _max_gap(tpdo) < min(0.2, 0.6 * held), node
        assert loop.enabled and not loop.faults, loop.faults
        assert sim.poll() and sim.alive
    finally:
        if loop is not None:
            loop.close()
        sim.close()
        sniff.shutdown()
        srv.close()
