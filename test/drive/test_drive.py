"""Bridge <-> simulated Elmo drives on python-can's virtual bus, real canopen on both ends.

Every test gets its own virtual channel with three endpoints: the master (DiffDriveBase),
the simulation (SimulatedBase: two DriveSim + plant) and a sniffer that sees every frame.
Cycles run back to back (``realtime=False``) unless a test needs wall-clock behaviour: the
simulated drives advance by 0x1006 per SYNC, so 10 s of driving take well under 10 s.
"""

import math
from pathlib import Path
import struct
import time
import uuid

import can
import numpy as np
import pytest

from rmpc_controller.drive.base import DiffDriveBase
from rmpc_controller.drive.cia402 import State
from rmpc_controller.drive.config import BridgeConfig
from rmpc_controller.drive.elmo import DriveStartupError
from rmpc_controller.drive.od import build_object_dictionary, load_object_dictionary
from rmpc_controller.sim.plant import SimulatedBase, wait_until

REPO = Path(__file__).resolve().parents[2]
ELMO_EDS = REPO.parent / 'shared' / 'data' / 'elmo_gold.eds'

FAST = dict(can_interface='virtual', sync_period=0.01, tpdo_timeout=0.009,
            master_heartbeat_period=0.05, consumer_heartbeat_time=0.2,
            drive_heartbeat_period=0.05, drive_heartbeat_timeout=0.3, boot_timeout=1.0,
            cmd_vel_timeout=0.3, sdo_timeout=0.3)
CPM = 4 * 2048 * 85.33 / (2 * math.pi * 0.195)  # counts per metre, by hand


class Rig:
    """Three endpoints on one fresh virtual channel; builds the base and the simulation."""

    def __init__(self, name: str) -> None:
        self.channel = f'rmpc-{name}-{uuid.uuid4().hex[:8]}'
        self.buses = [can.Bus(interface='virtual', channel=self.channel) for _ in range(3)]
        self.master_bus, self.sim_bus, self.sniffer = self.buses
        self.base: DiffDriveBase | None = None
        self.sim: SimulatedBase | None = None

    def make(self, sim_od=None, sim_kwargs=None, start=True, **overrides) -> DiffDriveBase:
        self.sim = SimulatedBase(self.sim_bus, object_dictionary=sim_od, drive_kwargs=sim_kwargs)
        cfg = BridgeConfig(**{**FAST, 'can_channel': self.channel, **overrides})
        self.base = DiffDriveBase(self.master_bus, cfg)
        if start:
            self.base.start()
        return self.base

    def enable(self) -> None:
        self.base.enable()
        assert self.base.run_until(lambda: self.base.enabled, 1.0, realtime=False)

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.sniffer.recv(0)) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        if self.base is not None:
            self.base.close()
        if self.sim is not None:
            self.sim.close()
        for bus in self.buses:
            bus.shutdown()


@pytest.fixture
def rig(request):
    r = Rig(request.node.name)
    yield r
    r.close()


def is_heartbeat(msg: can.Message) -> bool:
    """Periodic heartbeats (not boot-up messages): asynchronous, left out of sequences."""
    return 0x700 < msg.arbitration_id <= 0x77F and bytes(msg.data) != b'\x00'


def pairs(msgs) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in msgs if not is_heartbeat(m)]


# -- expected frames, built by hand from CiA 301 --------------------------------------------

def sdo_download(n, index, sub, value, size):
    cmd = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    raw = (value % (1 << (8 * size))).to_bytes(size, 'little')
    return [(0x600 + n, struct.pack('<BHB', cmd, index, sub) + raw.ljust(4, b'\0')),
            (0x580 + n, struct.pack('<BHB', 0x60, index, sub) + b'\0' * 4)]


def sdo_upload(n, index, sub, value, size):
    cmd = 0x43 | ((4 - size) << 2)
    raw = (value % (1 << (8 * size))).to_bytes(size, 'little')
    return [(0x600 + n, struct.pack('<BHB', 0x40, index, sub) + b'\0' * 4),
            (0x580 + n, struct.pack('<BHB', cmd, index, sub) + raw.ljust(4, b'\0'))]


def pdo_mapping(n, com, mapping, cob, entries):
    out = sdo_download(n, com, 1, 0x80000000 | cob, 4)
    out += sdo_download(n, com, 2, 1, 1)  # transmission type 1: synchronous
    out += sdo_download(n, mapping, 0, 0, 1)
    for k, entry in enumerate(entries, start=1):
        out += sdo_download(n, mapping, k, entry, 4)
    out += sdo_download(n, mapping, 0, len(entries), 1)
    out += sdo_download(n, com, 1, cob, 4)
    return out


def expected_startup(n, cfg):
    acc = round(cfg.a_max * CPM)
    qs = round(cfg.quick_stop_deceleration * CPM)
    out = [(0x000, bytes([0x82, n])), (0x700 + n, b'\x00')]  # reset communication, boot-up
    out += sdo_upload(n, 0x1000, 0, 0x00020192, 4)  # CiA 402 device
    out += sdo_upload(n, 0x1018, 1, 0x9A, 4)  # Elmo
    out += sdo_upload(n, 0x1018, 2, 0x00030923, 4)
    out += sdo_upload(n, 0x1018, 3, 0x00010000, 4)
    out += sdo_download(n, 0x6060, 0, 3, 1)  # profile velocity mode
    out += sdo_download(n, 0x6083, 0, acc, 4)
    out += sdo_download(n, 0x6084, 0, acc, 4)
    out += sdo_download(n, 0x6085, 0, qs, 4)
    out += sdo_download(n, 0x6007, 0, 3, 2)  # abort connection: quick stop
    out += sdo_download(n, 0x60FF, 0, 0, 4)
    out += sdo_download(n, 0x1006, 0, round(cfg.sync_period * 1e6), 4)  # SYNC period [µs]
    out += sdo_upload(n, 0x6061, 0, 3, 1)  # mode display mirrors 3
    out += pdo_mapping(n, 0x1400, 0x1600, 0x200 + n, [0x60400010, 0x60FF0020])
    out += pdo_mapping(n, 0x1800, 0x1A00, 0x180 + n, [0x60410010, 0x60640020])
    out += pdo_mapping(n, 0x1801, 0x1A01, 0x280 + n, [0x606C0020, 0x60770010])
    for com, cob in ((0x1401, 0x300), (0x1402, 0x400), (0x1403, 0x500), (0x1802, 0x380),
                     (0x1803, 0x480)):
        out += sdo_download(n, com, 1, 0x80000000 | (cob + n), 4)
    out += sdo_download(n, 0x1017, 0, 50, 2)  # drive heartbeat 50 ms
    out += sdo_download(n, 0x1016, 1, (127 << 16) | 200, 4)  # consumer: master 127, 200 ms
    return out


def cycle_frames(cw, sw, position=0, velocity=0, torque=0, target=0, nodes=(1, 2)):
    out = [(0x200 + n, struct.pack('<Hl', cw, target)) for n in nodes]
    out.append((0x080, b''))
    for n in nodes:
        out.append((0x180 + n, struct.pack('<Hl', sw, position)))
        out.append((0x280 + n, struct.pack('<lh', velocity, torque)))
    return out


def test_boot_configure_enable_frame_by_frame(rig):
    # a long TPDO wait, so that a loaded machine cannot reorder the cycles' frames
    base = rig.make(sync_period=0.5, tpdo_timeout=0.45)
    cfg = base.config
    base.enable()
    for _ in range(5):
        base.cycle()
    got = pairs(rig.frames())
    expected = [(0x701, b'\x00'), (0x702, b'\x00')]  # power-on boot-up of the drives
    expected += expected_startup(1, cfg) + expected_startup(2, cfg)
    expected += [(0x000, bytes([0x01, 1])), (0x000, bytes([0x01, 2]))]  # NMT start
    # CiA 402 enable: 0x06 (2) -> RTSO 0x21, 0x07 (3) -> SO 0x23, 0x0F (4) -> OE 0x27;
    # statusword extras: 0x0200 remote, 0x0010 voltage enabled, 0x1000 speed 0,
    # 0x0400 target reached (in OPERATION ENABLED).
    expected += cycle_frames(0x0000, 0x1250)  # no feedback yet: disable voltage; SOD 0x50
    expected += cycle_frames(0x0006, 0x1231)  # shutdown -> READY TO SWITCH ON
    expected += cycle_frames(0x0007, 0x1233)  # switch on -> SWITCHED ON
    expected += cycle_frames(0x000F, 0x1637)  # enable operation -> OPERATION ENABLED
    expected += cycle_frames(0x000F, 0x1637)  # hold
    for i, (g, e) in enumerate(zip(got, expected)):
        assert g == e, f'frame {i}: got {g[0]:03X} {g[1].hex()}, expected {e[0]:03X} {e[1].hex()}'
    assert len(got) == len(expected)
    assert base.enabled


def test_twist_gives_hand_computed_counts_with_saturation_and_ramp(rig):
    base = rig.make()
    rig.enable()
    rig.frames()
    base.set_command(1.0, 0.8)  # rho = max(1, 0.8/0.5, 1.0/0.5) = 2 -> v = 0.5, w = 0.4
    for _ in range(20):
        base.cycle()
    frames = rig.frames()
    rpdo = {n: [struct.unpack('<Hl', bytes(m.data))[1] for m in frames
                if m.arbitration_id == 0x200 + n] for n in (1, 2)}
    v_left, v_right = 0.5 - 0.4 * 0.45 / 2, 0.5 + 0.4 * 0.45 / 2  # 0.41, 0.59 m/s
    step = 5.0 * 0.01  # a_max * dt: the larger (right) wheel gains 0.05 m/s per cycle
    for k in range(1, 21):
        s = min(1.0, k * step / v_right)  # both wheels scaled by the same factor
        assert rpdo[1][k - 1] == round(+1 * s * v_left * CPM), k  # left sign +1
        assert rpdo[2][k - 1] == round(-1 * s * v_right * CPM), k  # right sign -1
    # 8192 counts x 85.33 / (2 pi 0.195 m) = 570528.32 counts/m
    assert rpdo[1][-1] == round(0.41 * CPM) == 233917
    assert rpdo[2][-1] == round(-0.59 * CPM) == -336612
    assert rpdo[1][0] == round(0.05 / 0.59 * 0.41 * CPM) == 19823  # first ramp step
    assert rpdo[2][0] == round(-0.05 * CPM) == -28526


def test_nan_and_inf_twists_are_rejected_and_counted(rig):
    base = rig.make(start=False)
    assert base.set_command(0.1, 0.0)
    for v, w in ((math.nan, 0.0), (0.0, math.inf), (-math.inf, math.nan)):
        assert not base.set_command(v, w)
    assert base.counters.rejected_commands == 3
    assert base._cmd == (0.1, 0.0)


@pytest.mark.slow
def test_10s_drive_odometry_matches_plant(rig):
    # The loop runs faster than real time, the heartbeat supervision on the wall clock: a
    # stall of the loaded CI machine beyond the FAST timeouts (0.2-0.3 s) made both drives
    # quick-stop with EMCY 0x8130.  Supervision has its own tests; here it is relaxed.
    base = rig.make(consumer_heartbeat_time=2.0, drive_heartbeat_timeout=2.0,
                    cmd_vel_timeout=2.0)
    rig.enable()
    t0 = time.perf_counter()
    for k in range(1000):  # 10 s of SYNC cycles: straight, left arc, spin, right arc
        t = 0.01 * k
        v, w = (0.4, 0.0) if t < 2 else (0.3, 0.4) if t < 5 else (0.0, 0.5) if t < 7 else (
            0.5, -0.3)
        base.set_command(v, w)
        base.cycle()
    base.set_command(0.0, 0.0)
    assert base.run_until(lambda: all(d.snapshot().velocity == 0 for d in base.drives), 2.0,
                          realtime=False)
    wall = time.perf_counter() - t0
    odo, truth = base.odometry.pose, rig.sim.plant.pose
    err_xy = float(np.hypot(*(odo[:2] - truth[:2])))
    err_th = abs(math.remainder(odo[2] - truth[2], 2 * math.pi))
    print(f'\n10 s drive: {wall:.2f} s wall, sim time {rig.sim.plant.time:.2f} s, '
          f'pose {truth}, odometry error {err_xy * 1e3:.4f} mm, {err_th:.2e} rad, '
          f'missed TPDO cycles {base.counters.missed_tpdo}, faults {base.faults}')
    assert not base.faults
    # it really drove: 2.2 m from the start on a quiet machine; the bridge's ramps run on the
    # wall clock, so a stall of a loaded machine bends the path (1.6 m once in CI)
    assert np.hypot(*truth[:2]) > 1.0
    assert err_xy < 0.01 and err_th < 0.01


def test_cmd_vel_timeout_ramps_wheels_to_zero(rig):
    base = rig.make()
    rig.enable()
    base.set_command(0.5, 0.0)
    base.run_until(lambda: False, 0.2, realtime=True)
    assert base.targets[0] == round(0.5 * CPM)
    rig.frames()
    base.run_until(lambda: base.targets == (0, 0), 1.0, realtime=True)  # 0.3 s timeout
    left = [struct.unpack('<Hl', bytes(m.data))[1] for m in rig.frames()
            if m.arbitration_id == 0x201]
    drops = np.diff(left)
    assert left[-1] == 0 and not base.faults
    assert np.all(drops <= 0) and np.min(drops) >= -round(0.05 * CPM) - 1  # a_max ramp
    assert np.sum(drops < 0) >= 10  # 0.5 m/s at 0.05 m/s per cycle: ten steps


def _zero_rpdo_after(frames, t_fault):
    """Time of the first RPDO pair with zero target of both drives after ``t_fault``."""
    seen = set()
    for m in frames:
        if m.timestamp >= t_fault and m.arbitration_id in (0x201, 0x202):
            if struct.unpack('<Hl', bytes(m.data))[1] == 0:
                seen.add(m.arbitration_id)
                if len(seen) == 2:
                    return m.timestamp
    return None


def test_injected_fault_zero_command_and_reset(rig):
    base = rig.make()
    rig.enable()
    base.set_command(0.4, 0.0)
    base.run_until(lambda: False, 0.2, realtime=True)
    rig.frames()
    rig.sim.right.inject_fault(0x2310)  # over-current
    assert base.run_until(lambda: bool(base.faults), 0.5, realtime=True)
    base.run_until(lambda: False, 0.05, realtime=True)
    frames = rig.frames()
    emcy = [m for m in frames if m.arbitration_id == 0x082]
    assert emcy and struct.unpack_from('<H', bytes(emcy[0].data))[0] == 0x2310
    t_zero = _zero_rpdo_after(frames, emcy[0].timestamp)
    latency = t_zero - emcy[0].timestamp
    print(f'\nfault (EMCY frame) -> zero command on both drives: {latency * 1e3:.2f} ms')
    assert latency < 1.0
    assert any('EMCY 0x2310' in f for f in base.faults)
    assert base.targets == (0, 0)
    assert rig.sim.right.state is State.FAULT
    ok, msg = base.enable()
    assert not ok and 'reset_faults' in msg  # recovery only through the reset path
    base.reset_faults()
    assert base.run_until(lambda: rig.sim.right.state is State.SWITCH_ON_DISABLED, 1.0,
                          realtime=False)
    assert 15 in rig.sim.right.transitions and not base.faults
    rig.enable()
    base.set_command(0.2, 0.0)
    base.run_until(lambda: False, 0.05, realtime=False)
    assert base.targets[0] > 0 and not base.faults


def test_persistent_fault_reset_attempts_are_bounded(rig):
    base = rig.make(max_fault_reset_attempts=2, fault_reset_timeout=0.05)
    rig.enable()
    rig.sim.left.inject_fault(0x7300, persistent=True)
    assert base.run_until(lambda: bool(base.faults), 0.5, realtime=False)
    base.reset_faults()
    rig.frames()
    assert base.run_until(lambda: any('fault reset failed after 2' in f for f in base.faults),
                          1.0, realtime=True)
    cws = [struct.unpack('<Hl', bytes(m.data))[0] for m in rig.frames()
           if m.arbitration_id == 0x201]
    edges = sum(1 for a, b in zip(cws, cws[1:]) if not a & 0x80 and b & 0x80)
    assert edges == 2 and rig.sim.left.state is State.FAULT
    rig.sim.left.clear_fault_condition()
    base.reset_faults()
    assert base.run_until(lambda: rig.sim.left.state is State.SWITCH_ON_DISABLED, 1.0,
                          realtime=False)


def test_master_silence_drive_quick_stops_by_itself(rig):
    base = rig.make()
    rig.enable()
    base.set_command(0.5, 0.0)
    base.run_until(lambda: False, 0.3, realtime=True)
    assert rig.sim.left.velocity > 0.4 * CPM
    rig.frames()
    t_silent = time.time()
    base.close()  # master process gone: no heartbeat, no SYNC, no RPDO
    assert wait_until(lambda: all(d.state is State.SWITCH_ON_DISABLED for d in rig.sim.drives),
                      3.0)
    frames = rig.frames()
    emcy = [m for m in frames if m.arbitration_id in (0x081, 0x082)]
    assert {struct.unpack_from('<H', bytes(m.data))[0] for m in emcy} == {0x8130}
    for drive in rig.sim.drives:
        assert 11 in drive.transitions and 12 in drive.transitions  # quick stop, then done
        assert drive.velocity == 0.0
    print(f'\nmaster silent -> drive EMCY 0x8130 after {emcy[0].timestamp - t_silent:.3f} s '
          '(consumer time 0.2 s)')


def test_drive_silence_latches_fault_and_zero(rig):
    base = rig.make()
    rig.enable()
    base.set_command(0.3, 0.0)
    base.run_until(lambda: False, 0.1, realtime=True)
    rig.sim.left.set_mute(True)
    assert base.run_until(lambda: bool(base.faults), 1.0, realtime=True)
    base.cycle()
    assert base.targets == (0, 0)
    assert any('stale TPDO' in f or 'heartbeat' in f for f in base.faults)
    for _ in range(3 * base.config.max_missed_tpdo):   # still silent: the list does not grow
        base.cycle()
    assert len(base.faults) == len(set(base.faults)) <= 6, base.faults
    assert sum('stale TPDO' in f for f in base.faults) <= 1, base.faults


def test_position_counter_wraparound(rig):
    # faster than real time like the 10 s odometry test: supervision relaxed (own tests)
    base = rig.make(consumer_heartbeat_time=2.0, drive_heartbeat_timeout=2.0,
                    cmd_vel_timeout=2.0)
    for drive, start in zip(rig.sim.drives, (2**31 - 50_000, -(2**31) + 50_000)):
        drive.set_position(start)  # left counts up, right (sign -1) counts down
    rig.enable()
    for _ in range(100):  # 1 s at up to 0.5 m/s: ~285k counts, across the INT32 limit
        base.set_command(0.5, 0.0)
        base.cycle()
    base.set_command(0.0, 0.0)
    base.run_until(lambda: all(d.snapshot().velocity == 0 for d in base.drives), 2.0,
                   realtime=False)
    assert rig.sim.left.position > 2**31 and rig.sim.left.position_actual < 0  # wrapped
    assert rig.sim.right.position < -(2**31) and rig.sim.right.position_actual > 0
    odo, truth = base.odometry.pose, rig.sim.plant.pose
    assert truth[0] > 0.3
    assert abs(odo[0] - truth[0]) < 1e-4 and abs(odo[2] - truth[2]) < 1e-4


def test_shutdown_sequence(rig):
    # faster than real time like the 10 s odometry test: supervision relaxed (own tests; a
    # stall of the loaded CI machine latched a heartbeat fault before the shutdown once)
    base = rig.make(consumer_heartbeat_time=2.0, drive_heartbeat_timeout=2.0,
                    cmd_vel_timeout=2.0)
    rig.enable()
    base.set_command(0.3, 0.0)
    base.run_until(lambda: False, 0.1, realtime=False)
    rig.frames()
    report = base.shutdown(realtime=False)
    assert report[0] == 'zero: standstill'
    assert report[1] == 'quick stop: switch on disabled'
    assert report[-1] == 'nmt stop'
    frames = [m for m in rig.frames() if not is_heartbeat(m)]
    cws = [struct.unpack('<Hl', bytes(m.data)) for m in frames if m.arbitration_id == 0x201]
    first_qs = next(i for i, (cw, _) in enumerate(cws) if cw == 0x0002)
    assert all(cw == 0x000F and tv == 0 for cw, tv in cws[:first_qs])  # zero, still enabled
    assert cws[-1] == (0x0000, 0)  # disable voltage
    assert [(m.arbitration_id, bytes(m.data)) for m in frames[-2:]] == [
        (0x000, b'\x02\x01'), (0x000, b'\x02\x02')]  # NMT stop is the last frame
    for drive in rig.sim.drives:
        assert drive.state is State.SWITCH_ON_DISABLED and drive.nmt_state == 'STOPPED'
        assert 11 in drive.transitions and 12 in drive.transitions
    time.sleep(0.15)
    assert not [m for m in rig.frames() if m.arbitration_id == 0x77F]  # master heartbeat off


def test_wrong_vendor_is_a_startup_error(rig):
    def foreign(node_id):
        od = build_object_dictionary(node_id)
        od[0x1018][1].default = 0x1234
        return od
    base = rig.make(sim_od=foreign, start=False)
    with pytest.raises(DriveStartupError, match=r'vendor id 0x1018:1 \(=0x1234\) must be 0x9A'):
        base.start()


def test_unsupported_mode_is_a_startup_error(rig):
    base = rig.make(sim_kwargs={'supported_modes': {1}}, start=False)
    with pytest.raises(DriveStartupError, match=r'0x6061 \(=0\) must be 3'):
        base.start()


def test_missing_drive_is_a_startup_error(rig):
    cfg = BridgeConfig(**{**FAST, 'can_channel': rig.channel, 'boot_timeout': 0.1})
    rig.base = DiffDriveBase(rig.master_bus, cfg)
    with pytest.raises(DriveStartupError, match='left drive .node 1.: no boot-up message'):
        rig.base.start()


def test_sdo_timeout_is_a_startup_error(rig):
    base = rig.make(start=False, sdo_timeout=0.05)
    # the drive boots but its SDO server stops answering (e.g. a wrong node id assignment)
    rig.sim.network.unsubscribe(0x601)
    with pytest.raises(DriveStartupError, match='SDO read of 0x1000 failed'):
        base.start()


@pytest.mark.skipif(not ELMO_EDS.is_file(), reason=f'{ELMO_EDS} not available')
def test_bridge_configures_drive_built_from_elmo_eds(rig):
    base = rig.make(sim_od=lambda n: load_object_dictionary(ELMO_EDS, n),
                    expected_product_code=0x00030923, consumer_heartbeat_time=2.0,
                    drive_heartbeat_timeout=2.0, cmd_vel_timeout=2.0)  # faster than real time
    assert base.left.identity.product_code == 0x00030923
    rig.enable()
    for _ in range(50):
        base.set_command(0.3, 0.0)
        base.cycle()
    assert base.odometry.pose[0] > 0.05 and not base.faults
    assert rig.sim.left.node.data_store[0x6083][0] == struct.pack('<L', round(5.0 * CPM))


@pytest.mark.skipif(not ELMO_EDS.is_file(), reason=f'{ELMO_EDS} not available')
def test_bridge_with_elmo_eds_as_master_dictionary(rig):
    base = rig.make(eds_path=str(ELMO_EDS))
    rig.enable()
    base.set_command(0.2, 0.1)
    base.run_until(lambda: False, 0.2, realtime=False)
    assert base.odometry.pose[0] > 0.0 and not base.faults


def test_bus_off_error_frame_latches_a_fault_and_zero(rig):
    base = rig.make()
    rig.enable()
    base.set_command(0.3, 0.0)
    base.run_until(lambda: False, 0.1, realtime=True)
    # error frames that are not bus-off (e.g. a protocol violation, class 0x08) are counted
    for _ in range(5):
        rig.sniffer.send(can.Message(arbitration_id=0x08, is_error_frame=True, dlc=8,
                                     data=bytes(8), is_extended_id=True))
    base.run_until(lambda: False, 0.05, realtime=True)
    assert not base.faults and base.monitor.error_frames == 5
    rig.sniffer.send(can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8,
                                 data=bytes(8), is_extended_id=True))   # CAN_ERR_BUSOFF
    assert base.run_until(lambda: bool(base.faults), 0.5, realtime=True)
    assert base.faults == ['CAN controller bus-off (error frame)']
    assert base.targets == (0, 0)


def test_cycle_period_statistics_and_late_cycles(rig):
    base = rig.make()
    rig.enable()
    for _ in range(20):
        base.cycle()
        time.sleep(base.config.sync_period)
    time.sleep(4 * base.config.sync_period)   # one late cycle
    base.cycle()
    st = base.status()
    assert st['counters']['late_cycles'] >= 1
    sync = st['sync_period_ms']
    assert sync['p50'] >= base.config.sync_period * 1e3 * 0.9
    assert sync['max'] >= 4 * base.config.sync_period * 1e3
    assert sync['p50'] <= sync['p99'] <= sync['max']


def test_a_tpdo_after_the_wait_counts_for_the_next_cycle(rig):
    # a slow bus: the drives answer SYNC later than tpdo_timeout; the bridge must not call
    # them stale as long as their TPDOs keep coming once a period
    base = rig.make(tpdo_timeout=0.0005)
    rig.enable()
    for _ in range(3 * base.config.max_missed_tpdo):
        base.cycle()
        time.sleep(base.config.sync_period)
    assert not base.faults, base.faults


def test_tpdos_of_the_wrong_length_are_counted_and_dropped_like_missing_ones(rig):
    """A frame on a drive's TPDO COB-ID whose length is not the mapping's 6 bytes.

    Shorter ones would not unpack, longer ones would unpack into garbage: both are dropped
    and counted, and a drive whose every TPDO has the wrong length goes stale after the same
    ``max_missed_tpdo`` cycles as a silent one.
    """
    base = rig.make()
    rig.enable()
    base.set_command(0.2, 0.0)
    base.run_until(lambda: False, 0.1, realtime=True)
    left = base.drives[0]
    good = left.feedback.tpdo1_count
    for dlc in (0, 3, 5, 7, 8):
        for cob in (0x180 + left.node_id, 0x280 + left.node_id):
            rig.sniffer.send(can.Message(arbitration_id=cob, data=bytes(range(1, dlc + 1)),
                                         is_extended_id=False))
    assert base.run_until(lambda: left.feedback.bad_length == 10, 1.0, realtime=True)
    assert not base.faults and left.feedback.tpdo1_count > good   # the real ones still count
    assert abs(left.feedback.position) < 2**24                   # no garbage taken
    assert base.status()['drives']['left']['tpdo_bad_length'] == 10
    # the drive's real TPDOs replaced by wrong-length ones: stale, as when they are missing
    real = rig.sim.left.transmit_tpdos
    rig.sim.left.transmit_tpdos = lambda: rig.sniffer.send(can.Message(
        arbitration_id=0x180 + left.node_id, data=b'\x00' * 8, is_extended_id=False))
    try:
        assert base.run_until(lambda: bool(base.faults), 1.0, realtime=True)
    finally:
        rig.sim.left.transmit_tpdos = real
    assert any('stale TPDO' in f for f in base.faults), base.faults
    assert base.targets == (0, 0)


@pytest.mark.slow
def test_frames_of_other_devices_are_counted_and_another_master_is_a_fault(rig):
    """Every unexpected frame is counted by kind; a second master's SYNC, NMT or RPDO stops."""
    import random
    base = rig.make()
    rig.enable()
    base.set_command(0.2, 0.0)
    base.run_until(lambda: False, 0.1, realtime=True)

    def send(cob, data=b''):
        rig.sniffer.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    # harmless: another node's EMCY, an SDO request to a drive (another tool), unknown ids
    send(0x085, bytes(8))
    send(0x601, b'\x40\x00\x10\x00\x00\x00\x00\x00')
    rng = random.Random(7)
    harmless = [c for c in range(0x001, 0x7FF) if base.monitor.kind(c) in (
        'unknown_cob_id', 'emcy_other_node', 'sdo_request')]
    burst = [rng.choice(harmless) for _ in range(10_000)]
    for cob in burst:
        send(cob, bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
    sent = {k: sum(base.monitor.kind(c) == k for c in burst) for k in
            ('unknown_cob_id', 'emcy_other_node', 'sdo_request')}
    sent['emcy_other_node'] += 1
    sent['sdo_request'] += 1
    unexpected = base.monitor.unexpected
    assert base.run_until(lambda: all(unexpected[k] == n for k, n in sent.items()), 5.0,
                          realtime=True), (unexpected, sent)
    assert not base.faults and base.enabled
    counters = base.status()['counters']
    assert counters['unexpected_unknown_cob_id'] == sent['unknown_cob_id']
    # another master: each of its frames latches a fault naming it; the wheels go to zero
    for cob, data, words in ((0x080, b'', 'second SYNC producer'),
                             (0x000, b'\x02\x01', 'NMT command from another master'),
                             (0x201, bytes(6), 'RPDOs to the drives from another master')):
        send(cob, data)
        assert base.run_until(lambda: any(words in f for f in base.faults), 1.0,
                              realtime=True), (words, base.faults)
        base.cycle()
        assert base.targets == (0, 0)
    assert any('0x000 [0201]' in f for f in base.faults), base.faults


@pytest.mark.slow
def test_a_foreign_nmt_stop_is_a_fault_and_reset_faults_starts_the_drives_again(rig):
    """Another master stops every node: reported; ``reset_faults`` + ``enable`` recover."""
    base = rig.make()
    rig.enable()
    base.set_command(0.2, 0.0)
    base.run_until(lambda: False, 0.2, realtime=True)
    rig.sniffer.send(can.Message(arbitration_id=0x000, data=b'\x02\x00', is_extended_id=False))
    assert base.run_until(lambda: any('NMT command from another master' in f
                                      for f in base.faults), 1.0, realtime=True), base.faults
    assert base.run_until(lambda: all(d.heartbeat_state == 0x04 for d in base.drives), 2.0,
                          realtime=True)   # the drives obeyed: NMT STOPPED, no PDOs
    base.cycle()
    assert base.targets == (0, 0)
    assert base.reset_faults()[0]
    assert base.run_until(lambda: all(d.heartbeat_state == 0x05 for d in base.drives), 2.0,
                          realtime=True)   # NMT started again
    assert base.run_until(lambda: not base.faults, 1.0, realtime=True), base.faults
    assert base.enable()[0]
    assert base.run_until(lambda: base.enabled, 3.0, realtime=True)
    base.set_command(0.2, 0.0)
    assert base.run_until(lambda: all(t != 0 for t in base.targets), 2.0, realtime=True)
    assert not base.faults
