"""The CAN loop in a process of its own: :class:`DiffDriveBase` behind a proxy.

Why: rclpy holds Python's GIL while a publisher writes to DDS, and a reliable DataWriter
waits (Fast DDS: up to its ``max_blocking_time``, 100 ms a sample) when a subscriber is slow
to acknowledge, e.g. a recorder or a visualiser on a busy computer. In the bridge's own
process that stopped every thread for 0.33 s (three blocked writes, measured with a
``faulthandler`` dump of all threads): no SYNC, no master heartbeat, and the drives
quick-stopped by their consumer heartbeat (EMCY 0x8130). ros2_control keeps its control loop
away from the publishers for the same reason (``realtime_tools::RealtimePublisher``).

So the entry point of ``rmpc_can_bridge`` runs the CAN work (bus, notifier, SYNC, heartbeat,
safety checks, wheel commands, odometry) in a child process (multiprocessing ``spawn``, no
rclpy in it) and talks to it through two queues of typed messages (NamedTuples):

* node -> loop: :class:`Command`, :class:`NewConfig`, :class:`EStop` and :class:`Call` (enable /
  disable / reset_faults / shutdown);
* loop -> node: :class:`LoopState` after every cycle (odometry, wheel angles and rates, targets,
  enabled, faults, drive and e-stop states), :class:`LoopStatus` every ``diagnostics_period``,
  :class:`Reply`, and at start-up :class:`~rmpc_controller.runtime.processes.Started` or
  :class:`~rmpc_controller.runtime.processes.StartFailed`.

Both :class:`CanProcess` and the in-process :class:`~rmpc_controller.drive.base.DiffDriveBase`
are a :class:`~rmpc_controller.drive.base.WheelBase`, the interface the bridge node uses.

The loop runs its cycle on its own clock (``sync_period``, at ``thread_priority`` under
SCHED_FIFO where the OS allows), whatever the node's process is doing. It dies with the node
(``PR_SET_PDEATHSIG``: a killed bridge stops the heartbeat at once, and the drives stop by
their consumer heartbeat), ignores SIGINT / SIGTERM (the node shuts it down in order) and
brings the wheels to zero by itself when the node's commands stop (``cmd_vel_timeout``).
"""

from __future__ import annotations

import itertools
import math
import queue
import time
from typing import Any, NamedTuple

import numpy as np

from rmpc_controller.drive.base import Odometry
from rmpc_controller.drive.config import BridgeConfig
from rmpc_controller.drive.elmo import DriveStartupError
from rmpc_controller.runtime.processes import (
    ChildStartError,
    Started,
    StartFailed,
    await_message,
    die_with_parent,
    fifo_calling_thread,
    ignore_stop_signals,
    spawn_child,
    stop_child,
)

#: [s] how long a call (enable, reset_faults, ...) waits for the loop's reply
CALL_TIMEOUT = 2.0
#: [s] how long shutdown waits for the loop's safe CAN shutdown (zero, quick stop, disable)
SHUTDOWN_TIMEOUT = 10.0
#: [s] how long start-up waits for the drives to be booted and configured
START_TIMEOUT = 60.0
CALLS = ('enable', 'disable', 'reset_faults', 'shutdown')


class CanLoopError(ChildStartError):
    """The CAN loop process failed to start (its message names the step) or died."""


# -- the messages (node -> loop) -------------------------------------------------------------
class Command(NamedTuple):
    """A twist to drive [m/s, rad/s]."""

    v: float
    omega: float


class NewConfig(NamedTuple):
    """Changed parameters."""

    config: BridgeConfig


class EStop(NamedTuple):
    """Engage or release the emergency stop."""

    engaged: bool
    reason: str


class Call(NamedTuple):
    """Call ``name`` (one of :data:`CALLS`); the loop answers with a :class:`Reply`."""

    ident: int
    name: str


# -- the messages (loop -> node) -------------------------------------------------------------
class LoopState(NamedTuple):
    """The loop's state after one cycle."""

    pose: tuple[float, float, float]
    v: float
    omega: float
    time: float
    updates: int
    angles: tuple[float, float]
    rates: tuple[float, float]
    targets: tuple[int, int]
    enabled: bool
    faults: list[str]
    drives: dict[str, str]
    e_stop: str
    e_stop_reason: str


class LoopStatus(NamedTuple):
    """The base's status (:meth:`DiffDriveBase.status`), every ``diagnostics_period``."""

    status: dict


class Reply(NamedTuple):
    """The result of the :class:`Call` ``ident``."""

    ident: int
    result: Any


class CanProcess:
    """A :class:`DiffDriveBase` in a child process, with the methods the bridge node uses.

    ``start()`` spawns the loop and returns once both drives are configured and started
    (raises :class:`DriveStartupError` with the loop's message otherwise). ``cycle()`` takes
    the states the loop sent since the last call (True if there was one); ``odometry``,
    ``faults``, ``enabled``, ``targets``, ``wheel_angles()``, ``wheel_rates()`` and
    ``status()`` are the latest of them. ``set_command``, ``set_e_stop``, ``enable``,
    ``disable``, ``reset_faults``, ``shutdown`` and assigning ``config`` are forwarded;
    ``wait_until`` and ``drive_states`` are as :class:`DiffDriveBase`'s.
    """

    def __init__(self, config: BridgeConfig) -> None:
        self._config = config
        self._proc, self._to_loop, self._from_loop = spawn_child(run_loop, (config,),
                                                                 'rmpc_can_loop')
        self._ids = itertools.count(1)
        self._replies: dict[int, Any] = {}
        self.odometry = Odometry()
        self.faults: list[str] = []
        self.enabled = False
        self.targets = (0, 0)
        self._angles = (0.0, 0.0)
        self._rates = (0.0, 0.0)
        self._status: dict = {}
        self._drive_states: dict[str, str] = {}
        self._e_stop = ('off', '')   # (state, reason), as DiffDriveBase.e_stop_state()
        self._dead = False
        self.priority_note = ''   # the loop's SCHED_FIFO outcome ('' at priority 0)

    # -- life --------------------------------------------------------------------------------
    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Spawn the loop; wait until the drives are started (or raise its start-up error)."""
        self._proc.start()
        deadline = time.monotonic() + timeout
        msg = await_message(self._proc, self._from_loop, (Started, StartFailed), timeout,
                            'the CAN loop process', CanLoopError)
        if isinstance(msg, StartFailed):
            raise (DriveStartupError if msg.kind == 'DriveStartupError' else CanLoopError)(
                msg.message)
        self.priority_note = msg.note
        while not self._status and self._proc.is_alive() and time.monotonic() < deadline:
            self._drain(block=0.05)   # and its first status (diagnostics need it)

    def close(self) -> None:
        """Stop the loop process (no CAN shutdown: see :meth:`shutdown`)."""
        stop_child(self._proc, (self._to_loop, self._from_loop))

    @property
    def pid(self) -> int | None:
        """The loop process's pid."""
        return self._proc.pid

    # -- forwarded ---------------------------------------------------------------------------
    @property
    def config(self) -> BridgeConfig:
        return self._config

    @config.setter
    def config(self, new: BridgeConfig) -> None:
        self._config = new
        self._send(NewConfig(new))

    def set_command(self, v: float, omega: float) -> bool:
        """Forward a twist; False if it is not finite (the loop rejects and counts it)."""
        self._send(Command(float(v), float(omega)))
        return math.isfinite(v) and math.isfinite(omega)

    def enable(self) -> tuple[bool, str]:
        return self._call('enable')

    def disable(self) -> tuple[bool, str]:
        return self._call('disable')

    def reset_faults(self) -> tuple[bool, str]:
        return self._call('reset_faults')

    def set_e_stop(self, engaged: bool, reason: str = 'e_stop') -> None:
        """Forward the emergency stop (:meth:`DiffDriveBase.set_e_stop`)."""
        self._send(EStop(bool(engaged), str(reason)))

    def wait_until(self, predicate, timeout: float) -> bool:
        """Take the loop's states until ``predicate()`` holds or ``timeout`` [s] passes."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline or self._dead:
                return False
            self._drain(block=0.01)
            self.cycle()
        return True

    def drive_states(self) -> dict[str, str]:
        """CiA 402 state of each drive by name, from the loop's latest state."""
        return dict(self._drive_states)

    def shutdown(self) -> list[str]:
        """Safe CAN shutdown in the loop (zero, quick stop, disable, NMT stop); its report."""
        if self._dead or not self._proc.is_alive():
            return ['the CAN loop process had exited: nothing to shut down '
                    '(the drives stop by their consumer heartbeat)']
        report = self._call('shutdown', timeout=SHUTDOWN_TIMEOUT)
        self._proc.join(2.0)
        return report if isinstance(report, list) else [str(report)]

    # -- state -------------------------------------------------------------------------------
    def cycle(self) -> bool:
        """Take what the loop sent; True if a new state came (publish then)."""
        fresh = self._drain()
        if not self._dead and not self._proc.is_alive():
            self._dead = True
            self.enabled = False
            self.faults = self.faults + [f'CAN loop process exited ({self._proc.exitcode}): '
                                         'no SYNC, no heartbeat; the drives stop by their '
                                         'consumer heartbeat']
        return fresh

    def wheel_angles(self) -> tuple[float, float]:
        return self._angles

    def wheel_rates(self) -> tuple[float, float]:
        return self._rates

    def status(self) -> dict:
        """Return the loop's latest status; faults, enabled and e-stop as of the last cycle.

        (The status is sent every ``diagnostics_period``, the rest with every cycle's state.)
        """
        out = dict(self._status)
        out['faults'] = list(self.faults)
        out['enabled'] = self.enabled
        out['e_stop'], out['e_stop_reason'] = self._e_stop
        out['loop_pid'] = self._proc.pid
        return out

    # -- plumbing ----------------------------------------------------------------------------
    def _send(self, msg: Command | NewConfig | EStop) -> None:
        if not self._dead:
            self._to_loop.put(msg)

    def _call(self, name: str, timeout: float = CALL_TIMEOUT):
        if self._dead or not self._proc.is_alive():
            return False, 'the CAN loop process has exited'
        ident = next(self._ids)
        self._to_loop.put(Call(ident, name))
        deadline = time.monotonic() + timeout
        while ident not in self._replies:
            if time.monotonic() > deadline or not self._proc.is_alive():
                return False, f'{name}: no answer from the CAN loop within {timeout:g} s'
            self._drain(block=0.01)
        return self._replies.pop(ident)

    def _drain(self, block: float = 0.0) -> bool:
        fresh = False
        while True:
            try:
                msg = self._from_loop.get(timeout=block) if block else \
                    self._from_loop.get_nowait()
            except (queue.Empty, OSError, ValueError):
                return fresh
            block = 0.0
            if isinstance(msg, LoopState):
                odo = self.odometry
                odo.pose, odo.v, odo.omega, odo.time, odo.updates = (
                    np.array(msg.pose), msg.v, msg.omega, msg.time, msg.updates)
                self._angles, self._rates = msg.angles, msg.rates
                self.targets, self.enabled = msg.targets, msg.enabled
                self.faults, self._drive_states = msg.faults, msg.drives
                self._e_stop = (msg.e_stop, msg.e_stop_reason)
                fresh = True
            elif isinstance(msg, LoopStatus):
                self._status = msg.status
            elif isinstance(msg, Reply):
                self._replies[msg.ident] = msg.result


# -- the loop (child process) ----------------------------------------------------------------
def _state(base) -> LoopState:
    odo = base.odometry
    return LoopState(
        pose=tuple(float(x) for x in odo.pose), v=float(odo.v), omega=float(odo.omega),
        time=float(odo.time), updates=int(odo.updates), angles=tuple(base.wheel_angles()),
        rates=tuple(base.wheel_rates()), targets=tuple(base.targets),
        enabled=bool(base.enabled), faults=list(base.faults), drives=base.drive_states(),
        e_stop=base.e_stop_state(), e_stop_reason=base.e_stop_reason)


def _serve(base, msg: Command | NewConfig | EStop | Call, out) -> bool:
    """Carry out one request; False after shutdown (the loop ends)."""
    if isinstance(msg, Command):
        base.set_command(msg.v, msg.omega)
    elif isinstance(msg, NewConfig):
        base.config = msg.config
    elif isinstance(msg, EStop):
        base.set_e_stop(msg.engaged, msg.reason)
    elif isinstance(msg, Call) and msg.name in CALLS:
        out.put(Reply(msg.ident, getattr(base, msg.name)()))
        return msg.name != 'shutdown'
    return True


def run_loop(config: BridgeConfig, requests, out, parent: int) -> None:
    """Body of the loop process: open the bus, start the drives, cycle until shut down."""
    import logging

    from rmpc_controller.drive.base import DiffDriveBase
    from rmpc_controller.drive.bus import open_bus

    ignore_stop_signals()    # the node shuts the loop down in order
    die_with_parent(parent)
    logging.basicConfig(format='[rmpc_can_loop] %(levelname)s %(message)s', level=logging.WARNING)
    note = fifo_calling_thread(config.thread_priority, 'CAN loop')   # before its threads
    try:
        bus = open_bus(config.can_interface, config.can_channel, config.can_bitrate)
    except Exception as exc:  # noqa: BLE001 - reported to the node, which exits 1
        out.put(StartFailed(type(exc).__name__, f'could not open the CAN bus: {exc}'))
        return
    base = DiffDriveBase(bus, config)
    try:
        base.start()
    except Exception as exc:  # noqa: BLE001 - reported to the node, which exits 1
        out.put(StartFailed(type(exc).__name__, str(exc)))
        base.close()
        bus.shutdown()
        return
    out.put(Started(note))
    try:
        _cycle_forever(base, requests, out)
    finally:
        base.close()
        bus.shutdown()


def _cycle_forever(base, requests, out) -> None:
    next_t = time.monotonic()
    next_status = next_t
    while True:
        while True:
            try:
                msg = requests.get_nowait()
            except queue.Empty:
                break
            if not _serve(base, msg, out):
                return
        base.cycle()
        out.put(_state(base))
        now = time.monotonic()
        if now >= next_status:
            out.put(LoopStatus(base.status()))
            next_status = now + base.config.diagnostics_period
        period = base.config.sync_period
        next_t += period
        if next_t < now - period:   # more than a period behind: do not try to catch up
            next_t = now
        time.sleep(max(0.0, next_t - time.monotonic()))


__all__ = ['CALLS', 'Call', 'CanLoopError', 'CanProcess', 'Command', 'EStop', 'LoopState',
           'LoopStatus', 'NewConfig', 'Reply', 'run_loop']
