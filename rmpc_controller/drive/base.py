"""The two-wheel base: both Elmo drives, unit conversion, command cycle, odometry, safety.

One :meth:`DiffDriveBase.cycle` is one CAN cycle:

1. safety checks (drive FAULT, EMCY, drive heartbeat, stale TPDOs, bus errors, state-machine
   timeouts) — any of them latches a fault: both wheels are commanded to zero from this very
   cycle on, and only :meth:`reset_faults` (then :meth:`enable`) brings the base back;
2. wheel command: the last twist (zero once ``cmd_vel_timeout`` has passed), saturated with
   the curvature-preserving ϱ, split into wheel speeds ``v ∓ ωL/2``, limited to ``a_max``,
   converted to counts/s with the per-side sign;
3. RPDO1 (controlword from the CiA 402 route table + target velocity) to both drives, SYNC;
4. wait (``tpdo_timeout``) for both drives' TPDOs of this SYNC; odometry from the position
   deltas (32-bit wraparound safe) by exact-arc diff-drive integration.

The bus is injected (the caller owns and shuts it down); everything else is built here.
:class:`WheelBase` is what the bridge node uses of a base: :class:`DiffDriveBase` here, or
:class:`~rmpc_controller.drive.can_process.CanProcess`, the same in a child process.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import logging
import math
import threading
import time
from typing import Callable, Protocol

import can
import canopen
import numpy as np

from rmpc_controller.core.kinematics import (
    body_twist,
    integrate_diff_drive,
    limit_wheel_acceleration,
    saturate_curvature,
    wheel_speeds,
)
from rmpc_controller.drive import cia402
from rmpc_controller.drive.cia402 import State, Target
from rmpc_controller.drive.config import BridgeConfig
from rmpc_controller.drive.elmo import (
    DriveStartupError,
    ElmoDrive,
    configuration_writes,
    position_delta,
)
from rmpc_controller.drive.od import load_object_dictionary

LOG = logging.getLogger(__name__)

NOTIFIER_CYCLE = 0.1  # [s] receive timeout of the notifier thread
PERIOD_WINDOW = 60000  # cycle periods kept for the statistics (10 min at 100 Hz)

HEARTBEAT_OPERATIONAL = 0x05


#: SocketCAN error class "bus off" (linux/can/error.h CAN_ERR_BUSOFF) in an error frame's id
CAN_ERR_BUSOFF = 0x00000040


#: kinds of unexpected frames the master counts (:class:`_BusMonitor`)
UNEXPECTED = ('sync', 'nmt', 'rpdo', 'sdo_request', 'emcy_other_node', 'unknown_cob_id')
#: the unexpected kinds that mean another master drives the bus: a fault (the robot stops)
#: heartbeat states (CiA 301) of a drive whose PDOs do not run: ``reset_faults`` starts it
NMT_NOT_RUNNING = {0x04: 'STOPPED', 0x7F: 'PRE-OPERATIONAL'}
FOREIGN_MASTER = {'sync': 'a second SYNC producer on the bus (COB-ID 0x080 not from this '
                          'master)',
                  'nmt': 'an NMT command from another master',
                  'rpdo': 'RPDOs to the drives from another master'}


class _BusMonitor(can.Listener):
    """Counts received frames, error frames (and bus-off reports) and unexpected frames.

    The master's own frames do not come back to it, so a SYNC (0x080), an NMT command (0x000)
    or an RPDO to a drive (0x200-0x500 + id) on the bus is another master's. The drives may
    send EMCY, TPDOs, SDO responses and heartbeats; an EMCY of another node, an SDO request to
    a drive and any other COB-ID are counted too.
    """

    def __init__(self, drive_ids: tuple[int, ...] = ()) -> None:
        self.rx_frames = 0
        self.error_frames = 0
        self.bus_off = 0
        self.unexpected = dict.fromkeys(UNEXPECTED, 0)
        self.last_unexpected: dict[str, str] = {}
        ids = set(drive_ids)
        self._expected = {base + n for n in ids
                          for base in (0x080, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700)}
        self._rpdo = {base + n for n in ids for base in (0x200, 0x300, 0x400, 0x500)}
        self._sdo_rx = {0x600 + n for n in ids}

    def kind(self, cob: int) -> str | None:
        """Return the unexpected kind of a frame's COB-ID (None: a drive's own frame)."""
        if cob in self._expected:
            return None
        if cob == 0x080:
            return 'sync'
        if cob == 0x000:
            return 'nmt'
        if cob in self._rpdo:
            return 'rpdo'
        if cob in self._sdo_rx:
            return 'sdo_request'
        return 'emcy_other_node' if 0x081 <= cob <= 0x0FF else 'unknown_cob_id'

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_off += 1
            return
        self.rx_frames += 1
        kind = self.kind(msg.arbitration_id)
        if kind is not None:
            self.unexpected[kind] += 1
            self.last_unexpected[kind] = f'0x{msg.arbitration_id:03X} [{bytes(msg.data).hex()}]'

    def stop(self) -> None:
        """Nothing to release."""


@dataclass
class Odometry:
    """Pose and twist from the encoders (REP 103: x forward, y left, theta CCW)."""

    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: float = 0.0
    omega: float = 0.0
    time: float = 0.0  # monotonic time of the last update
    updates: int = 0


@dataclass
class CycleCounters:
    """Frame and event counters of the master (for diagnostics)."""

    cycles: int = 0
    sync_tx: int = 0
    rpdo_tx: int = 0
    missed_tpdo: int = 0
    consecutive_missed: int = 0
    bus_errors: int = 0
    rejected_commands: int = 0
    late_cycles: int = 0  # cycles that started more than half a period late
    e_stops: int = 0  # times the emergency stop was engaged
    e_stop_rejected: int = 0  # commands rejected while the emergency stop was latched


def mps_to_counts(speed: float, sign: int, config: BridgeConfig) -> int:
    """Wheel surface speed [m/s] -> target velocity of its drive [counts/s] (rounded)."""
    return int(round(sign * speed * config.counts_per_metre))


def counts_to_metres(counts: float, sign: int, config: BridgeConfig) -> float:
    """Drive counts (or counts/s) -> wheel travel [m] (or surface speed [m/s])."""
    return sign * counts / config.counts_per_metre


class WheelBase(Protocol):
    """What the bridge node uses of the base (:class:`DiffDriveBase` or ``CanProcess``)."""

    config: BridgeConfig
    odometry: Odometry
    faults: list[str]      # the latched faults (empty: none)

    @property
    def enabled(self) -> bool:
        """Whether both drives are in OPERATION ENABLED."""

    def start(self) -> None:
        """Boot, identify and configure both drives, NMT start (not enabled)."""

    def cycle(self) -> bool:
        """Run one cycle (or take the loop's); True if there is a new state to publish."""

    def set_command(self, v: float, omega: float) -> bool:
        """Set the twist to drive; False if it is not finite (rejected and counted)."""

    def set_e_stop(self, engaged: bool, reason: str = 'e_stop') -> None:
        """Engage (quick stop, latched) or release the emergency stop."""

    def enable(self) -> tuple[bool, str]:
        """Enable both drives; (success, message)."""

    def disable(self) -> tuple[bool, str]:
        """Disable both drives; (success, message)."""

    def reset_faults(self) -> tuple[bool, str]:
        """Clear the latched faults (drive fault reset); (success, message)."""

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Cycle until ``predicate()`` holds or ``timeout`` [s] passes; whether it held."""

    def drive_states(self) -> dict[str, str]:
        """Return the CiA 402 state of each drive by name."""

    def wheel_angles(self) -> tuple[float, float]:
        """Return the left and right wheel angles [rad]."""

    def wheel_rates(self) -> tuple[float, float]:
        """Return the left and right wheel rates [rad/s]."""

    def status(self) -> dict:
        """Return counters, faults and per-drive state (for /diagnostics)."""

    def shutdown(self) -> list[str]:
        """Bring the wheels to zero, quick stop, disable, NMT stop; a report of each step."""

    def close(self) -> None:
        """Release the base's threads (not the bus)."""


class DiffDriveBase:
    """Both wheel drives of the differential-drive base.

    Parameters
    ----------
    bus : can.BusABC
        python-can bus (owned by the caller).
    config : BridgeConfig
        Validated parameters.
    object_dictionary : callable, optional
        ``node_id -> canopen.ObjectDictionary`` for the master's view of a drive; default:
        ``config.eds_path`` if set, else the project's own dictionary.
    clock : callable
        Monotonic clock [s].
    """

    def __init__(self, bus: can.BusABC, config: BridgeConfig, *,
                 object_dictionary: Callable[[int], canopen.ObjectDictionary] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self._clock = clock
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE  # bounds the time a shutdown waits
        self.monitor = _BusMonitor((config.left_node_id, config.right_node_id))
        self.network.listeners.append(self.monitor)
        if object_dictionary is None and config.eds_path:
            path = config.eds_path
            object_dictionary = lambda node_id: load_object_dictionary(path, node_id)  # noqa
        self.network.connect()
        kwargs = dict(sdo_timeout=config.sdo_timeout,
                      max_fault_reset_attempts=config.max_fault_reset_attempts,
                      fault_reset_timeout=config.fault_reset_timeout, clock=clock)
        self.left = ElmoDrive(self.network, config.left_node_id, 'left',
                              object_dictionary=object_dictionary(config.left_node_id)
                              if object_dictionary else None, **kwargs)
        self.right = ElmoDrive(self.network, config.right_node_id, 'right',
                               object_dictionary=object_dictionary(config.right_node_id)
                               if object_dictionary else None, **kwargs)
        self.signs = (config.left_sign, config.right_sign)
        self._tpdo_cond = threading.Condition()
        self._fresh: set[str] = set()
        for drive in self.drives:
            drive.tpdo_listeners.append(self._on_tpdo)
        self.counters = CycleCounters()
        self._last_cycle: float | None = None
        self._bus_off_seen = 0
        self._foreign_seen = dict.fromkeys(FOREIGN_MASTER, 0)
        self._max_period = (0.0, 0.0)  # (longest cycle period [s], when [s after start])
        self.cycle_periods: deque[float] = deque(maxlen=PERIOD_WINDOW)  # [s], the latest
        self.odometry = Odometry()
        self.faults: list[str] = []
        self.fault_time: float | None = None
        self.want_enabled = False
        # emergency stop (set_e_stop): engaged while the e-stop input says so; latched until
        # enable() after its release (commands in between are rejected and counted)
        self.e_stop_engaged = False
        self.e_stop_latched = False
        self.e_stop_reason = ''
        self.started = False
        self._started_time = clock()
        self._disable_time = clock()
        self._shutting_down = False
        self.shutdown_done = False
        self._heartbeat = None
        self._cmd: tuple[float, float] | None = None
        self._cmd_time: float | None = None
        self._wheel_cmd = np.zeros(2)  # last commanded wheel speeds [m/s]
        self.targets = (0, 0)  # last target velocities sent [counts/s]
        self._last_pos: list[int | None] = [None, None]
        self.wheel_counts = [0, 0]  # unwrapped positions [counts] since start (drive sign)
        self.wheel_velocity = [0.0, 0.0]  # [counts/s]
        self._lock = threading.RLock()

    @property
    def drives(self) -> tuple[ElmoDrive, ElmoDrive]:
        """The left and right drive."""
        return self.left, self.right

    # -- start-up ----------------------------------------------------------------------------

    def _counts_per_s2(self, accel: float) -> int:
        return max(1, min(0xFFFFFFFF, int(round(accel * self.config.counts_per_metre))))

    def start(self) -> None:
        """Master heartbeat; boot, identity check and configuration of both drives; NMT start.

        Raises
        ------
        DriveStartupError
            With a message naming the drive and the step that failed.
        """
        cfg = self.config
        self._heartbeat = self.network.send_periodic(
            0x700 + cfg.master_node_id, [HEARTBEAT_OPERATIONAL], cfg.master_heartbeat_period)
        writes = configuration_writes(
            self._counts_per_s2(cfg.a_max), self._counts_per_s2(cfg.a_max),
            self._counts_per_s2(cfg.quick_stop_deceleration),
            int(round(cfg.sync_period * 1e6)))
        for drive in self.drives:
            drive.boot(cfg.boot_timeout)
            drive.check_identity(cfg.expected_vendor_id, cfg.expected_product_code)
            drive.configure(writes, int(round(cfg.drive_heartbeat_period * 1000)),
                            cfg.master_node_id, int(round(cfg.consumer_heartbeat_time * 1000)))
        for drive in self.drives:
            drive.start()
        self.started = True
        self._started_time = self._clock()
        LOG.info('both drives configured and started')

    # -- commands ----------------------------------------------------------------------------

    def set_command(self, v: float, omega: float) -> bool:
        """Store a twist [m/s, rad/s] for the next cycles; reject (and count) NaN / inf.

        While the e-stop is latched every command is rejected and counted
        (``e_stop_rejected``).
        """
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.counters.rejected_commands += 1
            return False
        with self._lock:
            if self.e_stop_latched:
                self.counters.e_stop_rejected += 1
                return False
            self._cmd = (float(v), float(omega))
            self._cmd_time = self._clock()
        return True

    def set_e_stop(self, engaged: bool, reason: str = 'e_stop') -> None:
        """Engage (quick stop of both drives, latched) or release the emergency stop.

        Engaged: the wheels are commanded to zero at once, both drives are taken through
        QUICK STOP ACTIVE (``quick_stop_deceleration``) to SWITCH ON DISABLED, and commands are
        rejected. Released: the drives stay stopped until :meth:`enable`.
        """
        with self._lock:
            if engaged:
                if not self.e_stop_engaged:
                    self.counters.e_stops += 1
                    LOG.error('emergency stop engaged (%s): quick stop of both drives', reason)
                self.e_stop_engaged = self.e_stop_latched = True
                self.e_stop_reason = reason
                self.want_enabled = False
                self._cmd = None
                self._wheel_cmd[:] = 0.0
                for drive in self.drives:
                    drive.set_target(Target.QUICK_STOP)
            elif self.e_stop_engaged:
                self.e_stop_engaged = False
                LOG.warning('emergency stop released; the drives stay stopped until enable')

    def e_stop_state(self) -> str:
        """Return the e-stop's state: engaged, released (waiting for enable) or off."""
        if self.e_stop_engaged:
            return 'engaged'
        return 'released, waiting for enable' if self.e_stop_latched else 'off'

    def enable(self) -> tuple[bool, str]:
        """Pursue OPERATION ENABLED on both drives (refused while a fault or the e-stop is on).

        A released e-stop is reset here (its latch cleared).
        """
        with self._lock:
            if self.faults:
                return False, 'faults latched, call reset_faults first: ' + '; '.join(self.faults)
            if self.e_stop_engaged:
                return False, f'emergency stop engaged ({self.e_stop_reason}): release it first'
            self.e_stop_latched = False
            self.want_enabled = True
            self._wheel_cmd[:] = 0.0
            for drive in self.drives:
                drive.set_target(Target.ENABLED)
            return True, 'enable requested'

    def disable(self) -> tuple[bool, str]:
        """Zero both wheels, then take the drives to READY TO SWITCH ON (power stage off)."""
        with self._lock:
            self.want_enabled = False
            self._disable_time = self._clock()
            return True, 'disable requested'

    def reset_faults(self) -> tuple[bool, str]:
        """Clear latched faults and fault-reset drives in FAULT; enable again afterwards."""
        with self._lock:
            cleared = list(self.faults)
            self.faults.clear()
            self.fault_time = None
            self.want_enabled = False
            self.counters.consecutive_missed = 0
            for drive in self.drives:
                drive.take_emcy()
                drive.set_target(Target.DISABLED)
                if drive.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                    drive.request_fault_reset()
                if drive.heartbeat_state in NMT_NOT_RUNNING:   # another master's NMT stop
                    LOG.warning('%s drive (node %d) is NMT %s: NMT start', drive.name,
                                drive.node_id, NMT_NOT_RUNNING[drive.heartbeat_state])
                    drive.start()
            return True, 'reset requested; cleared: ' + ('; '.join(cleared) or 'nothing')

    def latch_fault(self, reason: str) -> None:
        """Record a fault: both wheels go to zero until :meth:`reset_faults`."""
        with self._lock:
            if reason not in self.faults:
                self.faults.append(reason)
                LOG.error('fault: %s', reason)
            if self.fault_time is None:
                self.fault_time = self._clock()

    # -- cycle -------------------------------------------------------------------------------

    def _on_tpdo(self, drive: ElmoDrive) -> None:
        with self._tpdo_cond:
            self._fresh.add(drive.name)
            self._tpdo_cond.notify_all()

    def _safety_checks(self, now: float) -> None:
        cfg = self.config
        for drive in self.drives:
            for emcy in drive.take_emcy():
                if not emcy.is_reset:
                    self.latch_fault(f'{drive.name} drive: EMCY 0x{emcy.code:04X} '
                                     f'({emcy.description})')
            state = drive.state
            if state in (State.FAULT, State.FAULT_REACTION_ACTIVE) and not drive.control.resetting:
                self.latch_fault(f'{drive.name} drive in {state.value}')
            if (self.want_enabled and drive.control.target is Target.ENABLED
                    and drive.control.state is State.OPERATION_ENABLED
                    and state not in (State.OPERATION_ENABLED, None)):
                self.latch_fault(f'{drive.name} drive left OPERATION ENABLED '
                                 f'(now {state.value})')
            hb = drive.heartbeat_time
            if hb is None or now - hb > cfg.drive_heartbeat_timeout:
                if hb is not None or now - self._started_time > cfg.drive_heartbeat_timeout:
                    self.latch_fault(f'{drive.name} drive: heartbeat missing for more than '
                                     f'{cfg.drive_heartbeat_timeout:g} s')
            if drive.control.error:
                self.latch_fault(drive.control.error)
                drive.control.error = None
        if self.monitor.bus_off > self._bus_off_seen:
            self._bus_off_seen = self.monitor.bus_off
            self.latch_fault('CAN controller bus-off (error frame)')
        self._foreign_master_check()
        if self.counters.consecutive_missed >= cfg.max_missed_tpdo:   # one entry, not one a cycle
            self.latch_fault(f'stale TPDOs: none for {cfg.max_missed_tpdo} cycles in a row')

    def _foreign_master_check(self) -> None:
        """Latch a fault when another master's SYNC, NMT command or RPDO was on the bus."""
        for kind, what in FOREIGN_MASTER.items():
            count = self.monitor.unexpected[kind]
            if count > self._foreign_seen[kind]:
                self._foreign_seen[kind] = count
                self.latch_fault(f'{what}: {self.monitor.last_unexpected.get(kind, "")}')

    def _wheel_command(self, now: float) -> np.ndarray:
        cfg = self.config
        enabled = all(d.state is State.OPERATION_ENABLED for d in self.drives)
        if self.faults or not self.want_enabled or not enabled:
            self._wheel_cmd = np.zeros(2)
            return self._wheel_cmd
        cmd = self._cmd
        if cmd is None or self._cmd_time is None or now - self._cmd_time > cfg.cmd_vel_timeout:
            target = np.zeros(2)
        else:
            v, omega = saturate_curvature(cmd[0], cmd[1], cfg.v_max, cfg.omega_max)
            target = np.array(wheel_speeds(v, omega, cfg.wheel_separation))
        self._wheel_cmd = limit_wheel_acceleration(target, self._wheel_cmd, cfg.a_max,
                                                   cfg.sync_period)
        return self._wheel_cmd

    def _update_targets(self, now: float) -> None:
        cfg = self.config
        if self.faults or self._shutting_down:
            return
        for drive in self.drives:
            if self.want_enabled:
                drive.set_target(Target.ENABLED)
            elif drive.control.target is Target.ENABLED:
                # disable: wait for standstill (bounded), then power down
                standstill = all(abs(counts_to_metres(d.snapshot().velocity, 1, cfg))
                                 <= cfg.zero_speed_threshold for d in self.drives)
                waited = now - self._disable_time
                if standstill or waited > cfg.stop_timeout:
                    drive.set_target(Target.DISABLED)

    def cycle(self) -> bool:
        """One CAN cycle: checks, wheel commands, RPDOs, SYNC, TPDO wait, odometry; True.

        (True: a new state to publish, as :meth:`CanProcess.cycle
        <rmpc_controller.drive.can_process.CanProcess.cycle>` says.)
        """
        with self._lock:
            now = self._clock()
            self.counters.cycles += 1
            if self._last_cycle is not None:
                period = now - self._last_cycle
                self.cycle_periods.append(period)
                if period > self._max_period[0]:
                    self._max_period = (period, now - self._started_time)
                if period > 1.5 * self.config.sync_period:
                    self.counters.late_cycles += 1
            self._last_cycle = now
            self._safety_checks(now)
            self._update_targets(now)
            wheel = self._wheel_command(now)
            targets = tuple(mps_to_counts(w, s, self.config) for w, s in zip(wheel, self.signs))
            try:
                for drive, target in zip(self.drives, targets):
                    drive.send_rpdo(drive.next_controlword(), target)
                    self.counters.rpdo_tx += 1
                self.network.sync.transmit()
                self.counters.sync_tx += 1
            except can.CanError as exc:
                self.counters.bus_errors += 1
                self.latch_fault(f'bus error: {exc}')
            self.targets = targets
            with self._tpdo_cond:
                self._tpdo_cond.wait_for(lambda: len(self._fresh) == 2,
                                         timeout=self.config.tpdo_timeout)
                # TPDOs that come after the wait (a slow bus or a busy computer) count for
                # the next cycle: a drive is missing only when nothing came for a whole period
                fresh = set(self._fresh)
                self._fresh.clear()
            if len(fresh) == 2:
                self.counters.consecutive_missed = 0
            else:
                self.counters.missed_tpdo += 1
                self.counters.consecutive_missed += 1
            self._update_odometry(self._clock())
        return True

    def _update_odometry(self, now: float) -> None:
        cfg = self.config
        snaps = [d.snapshot() for d in self.drives]
        if any(s.position is None for s in snaps):
            return
        deltas = []
        for i, snap in enumerate(snaps):
            last = self._last_pos[i]
            deltas.append(0 if last is None else position_delta(snap.position, last))
            self._last_pos[i] = snap.position
            self.wheel_counts[i] += deltas[-1]
            self.wheel_velocity[i] = float(snap.velocity)
        d_left = counts_to_metres(deltas[0], self.signs[0], cfg)
        d_right = counts_to_metres(deltas[1], self.signs[1], cfg)
        odo = self.odometry
        if deltas[0] or deltas[1]:
            odo.pose = integrate_diff_drive(odo.pose, d_left, d_right, cfg.wheel_separation)
        v_left = counts_to_metres(snaps[0].velocity, self.signs[0], cfg)
        v_right = counts_to_metres(snaps[1].velocity, self.signs[1], cfg)
        odo.v, odo.omega = body_twist(v_left, v_right, cfg.wheel_separation)
        odo.time = now
        odo.updates += 1

    def period_stats(self) -> dict[str, float]:
        """p50 / p99 / max [ms] of the latest cycle (SYNC) periods, and when the max was [s]."""
        d = np.array(self.cycle_periods) * 1e3
        if not len(d):
            return {'p50': math.nan, 'p99': math.nan, 'max': math.nan, 'max_at_s': math.nan}
        return {'p50': float(np.percentile(d, 50)), 'p99': float(np.percentile(d, 99)),
                'max': float(d.max()), 'max_at_s': self._max_period[1]}

    def wheel_angles(self) -> tuple[float, float]:
        """Wheel angles [rad] since start, positive forward on both sides."""
        per_rad = self.config.counts_per_radian
        return tuple(s * c / per_rad for s, c in zip(self.signs, self.wheel_counts))

    def wheel_rates(self) -> tuple[float, float]:
        """Wheel angular velocities [rad/s], positive forward on both sides."""
        per_rad = self.config.counts_per_radian
        return tuple(s * c / per_rad for s, c in zip(self.signs, self.wheel_velocity))

    @property
    def enabled(self) -> bool:
        """True when both drives are in OPERATION ENABLED and no fault is latched."""
        return not self.faults and all(d.state is State.OPERATION_ENABLED for d in self.drives)

    def run_until(self, predicate: Callable[[], bool], timeout: float,
                  realtime: bool = True) -> bool:
        """Run cycles until ``predicate()`` holds or ``timeout`` [s] passes.

        With ``realtime`` the cycles are paced at ``sync_period``; without, they follow one
        another as fast as the drives answer (the simulated drives then run faster than real
        time, as their time advances by 0x1006 per SYNC).
        """
        deadline = self._clock() + timeout
        next_time = self._clock()
        while True:
            self.cycle()
            if predicate():
                return True
            if self._clock() > deadline:
                return False
            if realtime:
                next_time += self.config.sync_period
                delay = next_time - self._clock()
                if delay > 0:
                    time.sleep(delay)

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Run real-time cycles until ``predicate()`` holds or ``timeout`` [s] passes."""
        return self.run_until(predicate, timeout)

    def drive_states(self) -> dict[str, str]:
        """CiA 402 state of each drive by name ('unknown' before its first TPDO)."""
        return {d.name: d.state.value if d.state else 'unknown' for d in self.drives}

    # -- shutdown ----------------------------------------------------------------------------

    def shutdown(self, realtime: bool = True) -> list[str]:
        """Zero -> quick stop -> disable -> NMT stop; then master heartbeat and notifier off.

        Returns
        -------
        list of str
            What each step achieved (for logs and tests).
        """
        report: list[str] = []
        cfg = self.config
        if self.shutdown_done:
            return report
        if self.started:
            with self._lock:
                self.want_enabled = False
                self._shutting_down = True
                self._cmd = None
            drives_on = [d for d in self.drives if d.state is State.OPERATION_ENABLED]
            # 1. zero: target velocity 0, wait for standstill
            for drive in drives_on:
                drive.set_target(Target.ENABLED)

            def standstill() -> bool:
                return all(abs(counts_to_metres(d.snapshot().velocity, 1, cfg))
                           <= cfg.zero_speed_threshold for d in self.drives)

            ok = self.run_until(standstill, cfg.stop_timeout, realtime)
            report.append('zero: ' + ('standstill' if ok else 'timeout'))
            # 2. quick stop
            for drive in self.drives:
                drive.set_target(Target.QUICK_STOP)
            ok = self.run_until(lambda: all(d.target_reached for d in self.drives),
                                cia402.STATE_TIMEOUTS[State.QUICK_STOP_ACTIVE], realtime)
            report.append('quick stop: ' + ('switch on disabled' if ok else 'timeout'))
            # 3. disable voltage
            for drive in self.drives:
                drive.set_target(Target.OFF)
            self.run_until(lambda: all(d.target_reached for d in self.drives), 0.2, realtime)
            report.append('disable voltage: ' + ', '.join(
                f'{d.name} {d.state.value if d.state else "unknown"}' for d in self.drives))
            # 4. NMT stop
            for drive in self.drives:
                drive.stop()
            report.append('nmt stop')
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None
        self.close()
        self.shutdown_done = True
        LOG.info('shutdown: %s', '; '.join(report))
        return report

    def close(self) -> None:
        """Stop the heartbeat and the notifier without any CAN traffic (bus left open)."""
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)
            self.network.notifier = None

    # -- diagnostics -------------------------------------------------------------------------

    def status(self) -> dict:
        """Plain-data snapshot for diagnostics."""
        drives = {}
        for drive in self.drives:
            fb = drive.snapshot()
            state = drive.state
            last = drive.emcy_log[-1] if drive.emcy_log else None
            drives[drive.name] = {
                'node_id': drive.node_id,
                'nmt': drive.node.nmt.state,
                'state': state.value if state else 'unknown',
                'statusword': fb.statusword,
                'target': drive.control.target.value,
                'position': fb.position,
                'velocity': fb.velocity,
                'torque': fb.torque,
                'tpdo1_rx': fb.tpdo1_count,
                'tpdo2_rx': fb.tpdo2_count,
                'tpdo_bad_length': fb.bad_length,
                'heartbeats_rx': drive.heartbeat_count,
                'emcy_rx': len(drive.emcy_log),
                'last_emcy': (f'0x{last.code:04X} {last.description}' if last else ''),
                'fault_reset_attempts': drive.control.reset_attempts,
            }
        c = self.counters
        return {
            'drives': drives,
            'faults': list(self.faults),
            'enabled': self.enabled,
            'want_enabled': self.want_enabled,
            'e_stop': self.e_stop_state(), 'e_stop_reason': self.e_stop_reason,
            'counters': {
                'cycles': c.cycles, 'sync_tx': c.sync_tx, 'rpdo_tx': c.rpdo_tx,
                'missed_tpdo': c.missed_tpdo, 'bus_errors': c.bus_errors,
                'error_frames': self.monitor.error_frames, 'rx_frames': self.monitor.rx_frames,
                'rejected_commands': c.rejected_commands, 'late_cycles': c.late_cycles,
                'e_stops': c.e_stops, 'e_stop_rejected': c.e_stop_rejected,
                **{f'unexpected_{k}': v for k, v in self.monitor.unexpected.items()},
            },
            'sync_period_ms': self.period_stats(),
            'targets': list(self.targets),
        }


__all__ = ['WheelBase', 'DiffDriveBase', 'DriveStartupError', 'Odometry', 'counts_to_metres',
           'mps_to_counts']
