"""A simulated Elmo Gold drive: a CiA 402 slave on :class:`canopen.LocalNode`.

What it does, as a real drive would:

- NMT: boot-up message at power-on and after reset communication / reset node (which restore
  the communication objects 0x1000-0x1FFF, resp. all objects, to their defaults); PDOs only in
  OPERATIONAL; its own heartbeat (0x1017, run by canopen's NmtSlave).
- CiA 402 power state machine from :mod:`rmpc_controller.drive.cia402` (the same tables the
  master uses): exact statusword bits, one command-driven transition per evaluation, fault
  reset only on a rising edge of controlword bit 7, 0x6060 mirrored to 0x6061 for supported
  modes.
- Profile velocity loop: the velocity follows the target with the ramps 0x6083 / 0x6084
  (0x6085 in a quick stop), the acceleration limited by the max torque 0x6072; position
  actual is the exact integral of the velocity (trapezoid over each step, constant
  acceleration), reported as a wrapping INTEGER32.
- SYNC: synchronous RPDOs are applied and the physics advanced by the communication cycle
  period 0x1006 (or the measured SYNC interval when 0x1006 = 0), then synchronous TPDOs sent.
  A master can therefore step the simulation faster than real time by sending SYNCs quickly.
  Without SYNC (master silent) the drive keeps running on its own wall clock.
- Heartbeat consumer 0x1016: when the master's heartbeat stops for longer than the consumer
  time, EMCY 0x8130 and the reaction of 0x6007 (3 = quick stop).
- Fault injection: :meth:`DriveSim.inject_fault`, :meth:`DriveSim.set_mute`,
  :meth:`DriveSim.set_position`.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from typing import Callable

import canopen
from canopen.sdo import SdoAbortedError

from rmpc_controller.drive import cia402
from rmpc_controller.drive.cia402 import State
from rmpc_controller.drive.od import build_object_dictionary

LOG = logging.getLogger(__name__)

SYNC_COB_ID = 0x80
EMCY_HEARTBEAT = 0x8130
ERROR_REGISTER_GENERIC = 0x01
ERROR_REGISTER_CURRENT = 0x02
ERROR_REGISTER_COMMUNICATION = 0x10

_POWERED = frozenset({State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                      State.QUICK_STOP_ACTIVE})


def wrap_int32(value: float) -> int:
    """Round ``value`` to an integer and wrap it into the INTEGER32 range."""
    return (int(round(value)) + (1 << 31)) % (1 << 32) - (1 << 31)


class DriveSim:
    """Simulated CiA 402 drive on a canopen network.

    Parameters
    ----------
    network : canopen.Network
        Connected network of the simulation side.
    node_id : int
        Node id, 1..127.
    object_dictionary : canopen.ObjectDictionary, optional
        Default: the project's own (:func:`rmpc_controller.drive.od.build_object_dictionary`).
    name : str
        Label for logs.
    rated_acceleration : float
        Motor acceleration at rated torque (1000 per mille) [counts/s^2]; with 0x6072 it
        bounds the acceleration (torque limit).
    coast_deceleration : float
        Deceleration of the free-wheeling motor when the power stage is off [counts/s^2].
    supported_modes : set of int
        Modes of operation accepted into 0x6061 (the velocity loop runs in mode 3 only).
    own_clock : bool
        True: subscribe to SYNC and free-run by itself. False: an owner (e.g.
        :class:`rmpc_controller.sim.plant.SimulatedBase`) calls :meth:`step` and
        :meth:`transmit_tpdos`.
    clock : callable
        Monotonic wall clock [s] (heartbeat consumer, free-running).
    """

    def __init__(self, network: canopen.Network, node_id: int, *,
                 object_dictionary: canopen.ObjectDictionary | None = None, name: str = '',
                 rated_acceleration: float = 6.0e6, coast_deceleration: float = 3.0e6,
                 supported_modes: frozenset[int] | set[int] = frozenset({3}),
                 own_clock: bool = True, clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name or f'drive{node_id}'
        self.node_id = node_id
        self.network = network
        self.rated_acceleration = float(rated_acceleration)
        self.coast_deceleration = float(coast_deceleration)
        self.supported_modes = frozenset(supported_modes)
        self._clock = clock
        self._lock = threading.RLock()
        od = object_dictionary if object_dictionary is not None else build_object_dictionary(
            node_id)
        self.node = canopen.LocalNode(node_id, od)
        network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        for pdo_map in self.node.rpdo.map.values():
            pdo_map.add_callback(self._on_rpdo)
        network.subscribe(0, self._on_nmt)
        # drive state
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self.target_velocity = 0
        self.mode_display = 0
        self.velocity = 0.0  # [counts/s]
        self.position = 0.0  # [counts], unwrapped
        self.torque = 0.0  # [per mille]
        self.error_code = 0
        self.error_register = 0
        self.torque_limited = False
        self.transitions: list[int] = []
        self.emcy_sent: list[int] = []
        self.sync_count = 0
        self.step_count = 0
        self.sim_time = 0.0
        self.load_acceleration: Callable[[DriveSim], float] | None = None  # hook: plant load
        self._fault_persistent = False
        self._mute = False
        self._pending: dict[tuple[int, int], bytes] = {}
        self._sync_counters: dict[int, int] = {}
        self._consumer: tuple[int, float] | None = None  # (master node id, timeout [s])
        self._master_hb_time: float | None = None
        self._own_clock = own_clock
        self._last_sync_wall: float | None = None
        self._last_step_wall = clock()
        self._stop = threading.Event()
        self._hb_sub: int | None = None
        if own_clock:
            network.subscribe(SYNC_COB_ID, self._on_sync)
        self._thread = threading.Thread(target=self._watchdog, name=f'{self.name}-watchdog',
                                        daemon=True)
        self._thread.start()
        self.power_on()

    # -- life cycle --------------------------------------------------------------------------

    def power_on(self) -> None:
        """Transitions 0 and 1, boot-up message, PRE-OPERATIONAL with the heartbeat running."""
        with self._lock:
            self.state = State.NOT_READY_TO_SWITCH_ON
            self.transitions += [0, 1]
            self.state = State.SWITCH_ON_DISABLED
            self._boot()

    def _boot(self) -> None:
        self.node.nmt.send_command(0x81)  # -> INITIALISING: sends the boot-up message
        self.node.nmt.send_command(0x80)  # -> PRE-OPERATIONAL: starts the 0x1017 heartbeat

    def close(self) -> None:
        """Stop the watchdog thread and the heartbeat (the network is left to its owner)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.node.nmt.stop_heartbeat()

    # -- object access -----------------------------------------------------------------------

    def _get(self, index: int, subindex: int = 0):
        obj = self.node.object_dictionary.get_variable(index, subindex)
        return obj.decode_raw(self.node.get_data(index, subindex))

    def _param(self, index: int, default: int = 0) -> int:
        try:
            return int(self._get(index))
        except (SdoAbortedError, KeyError, AttributeError):
            return default

    @property
    def statusword(self) -> int:
        """Statusword 0x6041 of the current state and loop condition."""
        sw = cia402.STATE_BITS[self.state] | cia402.SW_REMOTE
        if self.state is not State.NOT_READY_TO_SWITCH_ON:
            sw |= cia402.SW_VOLTAGE_ENABLED
        if abs(self.velocity) < 0.5:
            sw |= cia402.SW_SPEED_ZERO
        if self.state is State.OPERATION_ENABLED and abs(self.velocity - self.target_velocity) < 1:
            sw |= cia402.SW_TARGET_REACHED
        if self.torque_limited:
            sw |= cia402.SW_INTERNAL_LIMIT
        return sw

    @property
    def position_actual(self) -> int:
        """Position actual value 0x6064 [counts], wrapping INTEGER32."""
        return wrap_int32(self.position)

    _READERS: dict[int, Callable[[DriveSim], int]] = {
        0x6041: lambda d: d.statusword,
        0x6061: lambda d: d.mode_display,
        0x6064: lambda d: d.position_actual,
        0x606C: lambda d: int(round(d.velocity)),
        0x6077: lambda d: max(-32768, min(32767, int(round(d.torque)))),
        0x603F: lambda d: d.error_code,
        0x1001: lambda d: d.error_register,
        0x6040: lambda d: d.controlword,
        0x60FF: lambda d: d.target_velocity,
    }

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        reader = self._READERS.get(index)
        if reader is None:
            return None
        with self._lock:
            return reader(self)

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        with self._lock:
            if index == 0x6040:
                self._set_controlword(value)
                self._evaluate()
            elif index == 0x60FF:
                self.target_velocity = value
            elif index == 0x6060:
                if value in self.supported_modes:
                    self.mode_display = value
            elif index == 0x1016 and subindex == 1:
                node, ms = (value >> 16) & 0x7F, value & 0xFFFF
                self._set_consumer(node, ms)

    def _set_consumer(self, node: int, ms: int) -> None:
        if self._hb_sub is not None:
            self.network.unsubscribe(0x700 + self._hb_sub, self._on_master_heartbeat)
            self._hb_sub = None
        self._master_hb_time = None
        if ms == 0 or node == 0:
            self._consumer = None
            return
        self._consumer = (node, ms / 1000.0)
        self._hb_sub = node
        self.network.subscribe(0x700 + node, self._on_master_heartbeat)

    # -- NMT, SYNC, PDO ----------------------------------------------------------------------

    @property
    def nmt_state(self) -> str:
        """NMT state of the simulated node."""
        return self.node.nmt.state

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        command, node = struct.unpack_from('BB', data)
        if node not in (0, self.node_id):
            return
        with self._lock:
            if command in (0x81, 0x82):  # reset node / reset communication
                keep = (lambda i: i < 0x1000 or i >= 0x2000) if command == 0x82 else (
                    lambda i: False)
                for index in list(self.node.data_store):
                    if not keep(index):
                        del self.node.data_store[index]
                self._set_consumer(0, 0)
                self._pending.clear()
                for pdo_map in list(self.node.rpdo.map.values()) + list(
                        self.node.tpdo.map.values()):
                    if pdo_map.enabled and pdo_map.cob_id:
                        try:
                            self.network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
                        except (KeyError, ValueError):
                            pass
                    pdo_map.enabled = False
                if command == 0x81:
                    self.controlword = 0
                    self.target_velocity = 0
                    self.mode_display = 0
                    self.state = State.SWITCH_ON_DISABLED
                self._boot()
            elif command == 0x01:  # start remote node
                self.node.rpdo.read()
                self.node.tpdo.read()
                self._sync_counters.clear()

    def _on_rpdo(self, pdo_map) -> None:
        if self.node.nmt.state != 'OPERATIONAL':
            return
        with self._lock:
            for var in pdo_map.map:
                if var.length:
                    self._pending[(var.index, var.subindex)] = bytes(var.get_data())
            if pdo_map.trans_type is not None and pdo_map.trans_type > 240:
                self._apply_pending()

    def _apply_pending(self) -> None:
        pending, self._pending = self._pending, {}
        for (index, subindex), data in pending.items():
            od = self.node.object_dictionary.get_variable(index, subindex)
            value = od.decode_raw(data)
            if index == 0x6040:
                self._set_controlword(value)
            elif index == 0x60FF:
                self.target_velocity = value
            else:
                self.node.data_store.setdefault(index, {})[subindex] = data

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self._lock:
            dt = self.sync_dt()
            self.step(dt)
            self.transmit_tpdos()

    def sync_dt(self) -> float:
        """Time step of one SYNC [s]: 0x1006, or the measured SYNC interval if that is 0."""
        now = self._clock()
        last, self._last_sync_wall = self._last_sync_wall, now
        period_us = self._param(0x1006)
        if period_us > 0:
            return period_us * 1e-6
        if last is None:
            return 0.0
        return min(max(now - last, 0.0), 0.1)

    def transmit_tpdos(self) -> None:
        """Send the synchronous TPDOs due at this SYNC (only in OPERATIONAL, not when mute)."""
        if self.node.nmt.state != 'OPERATIONAL' or self._mute:
            return
        self.sync_count += 1
        for number, pdo_map in self.node.tpdo.map.items():
            trans = pdo_map.trans_type
            if not pdo_map.enabled or trans is None or not 1 <= trans <= 240:
                continue
            count = self._sync_counters.get(number, 0) + 1
            self._sync_counters[number] = count
            if count % trans:
                continue
            # the mapping's length, always: a frame of this COB-ID from elsewhere on the bus
            # (canopen's map takes it as its data) must not change what this drive sends
            pdo_map.data = bytearray(-(-pdo_map.length // 8))
            for var in pdo_map.map:
                if var.length:
                    var.set_data(self.node.get_data(var.index, var.subindex))
            pdo_map.transmit()

    # -- CiA 402 state machine ---------------------------------------------------------------

    def _set_controlword(self, value: int) -> None:
        rising = bool(value & cia402.CW_FAULT_RESET) and not (
            self.controlword & cia402.CW_FAULT_RESET)
        self.controlword = value
        if rising and self.state is State.FAULT and not self._fault_persistent:
            self._go(State.SWITCH_ON_DISABLED, 15)
            self.error_code = 0
            self.error_register = 0
            self._emcy(0x0000, 0)

    def _go(self, state: State, transition: int) -> None:
        LOG.debug('%s: %s -> %s (transition %d)', self.name, self.state.value, state.value,
                  transition)
        self.state = state
        self.transitions.append(transition)

    def _evaluate(self) -> None:
        state = self.state
        if state is State.FAULT_REACTION_ACTIVE:
            self._go(State.FAULT, 14)
            return
        if state is State.QUICK_STOP_ACTIVE and self.velocity == 0.0:
            if self._param(0x605A, 2) in cia402.QUICK_STOP_OPTIONS_TO_DISABLED:
                self._go(State.SWITCH_ON_DISABLED, 12)
                return
        if state in (State.FAULT, State.NOT_READY_TO_SWITCH_ON):
            return
        command = cia402.decode_command(self.controlword)
        step = cia402.TRANSITIONS.get((state, command))
        if step is None:
            return
        new_state, number = step
        if number == 16 and self._param(0x605A, 2) in cia402.QUICK_STOP_OPTIONS_TO_DISABLED:
            return
        if number == 4 and self.mode_display != cia402.MODE_PROFILE_VELOCITY:
            pass  # enabling in another mode is allowed; the velocity loop only runs in mode 3
        self._go(new_state, number)

    # -- velocity loop -----------------------------------------------------------------------

    def step(self, dt: float) -> float:
        """Advance the drive by ``dt`` [s]: RPDO data, state machine, velocity loop.

        Returns
        -------
        float
            Position change over the step [counts].
        """
        with self._lock:
            self._last_step_wall = self._clock()
            if self.node.nmt.state == 'OPERATIONAL':
                self._apply_pending()
            self._evaluate()
            self.step_count += 1
            self.sim_time += dt
            if dt <= 0.0:
                return 0.0
            v = self.velocity
            torque_acc = self._param(0x6072, 1000) / 1000.0 * self.rated_acceleration
            if self.state is State.OPERATION_ENABLED and self.mode_display == 3:
                target = float(self.target_velocity)
                faster = abs(target) > abs(v) and target * v >= 0.0
                ramp = self._param(0x6083 if faster else 0x6084, 2_000_000_000)
            elif self.state is State.QUICK_STOP_ACTIVE:
                target = 0.0
                option = self._param(0x605A, 2)
                ramp = self._param(0x6084 if option in (1, 5) else 0x6085, 2_000_000_000)
            else:
                target = 0.0
                ramp = self.coast_deceleration
                torque_acc = math.inf  # the power stage is off: no torque limit applies
            load = self.load_acceleration(self) if self.load_acceleration else 0.0
            # The loop asks for the ramp-limited change; the motor delivers it plus the load,
            # within its torque limit; the load (slope, bumps) takes the rest. load = 0: the
            # velocity follows the ramp, limited by the torque (min of both).
            ramp_dv = max(-ramp * dt, min(ramp * dt, target - v))
            self.torque_limited = abs(ramp_dv / dt + load) > torque_acc
            if self.torque_limited:
                motor_acc = math.copysign(torque_acc, ramp_dv / dt + load)
                dv = (motor_acc - load) * dt
            else:
                dv = ramp_dv
            v_new = v + dv
            self.torque = 1000.0 * (dv / dt + load) / self.rated_acceleration if (
                self.state in _POWERED) else 0.0
            dpos = 0.5 * (v + v_new) * dt
            self.velocity = v_new
            self.position += dpos
            if self.state is State.QUICK_STOP_ACTIVE and v_new == 0.0:
                self._evaluate()  # transition 12 as soon as the ramp is done
            return dpos

    # -- heartbeat consumer and free-running -------------------------------------------------

    def _on_master_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self._lock:
            self._master_hb_time = self._clock()

    def check_heartbeat(self) -> None:
        """Run the heartbeat consumer: react (EMCY 0x8130 + 0x6007) when the master is silent."""
        with self._lock:
            if self._consumer is None or self._master_hb_time is None:
                return
            if self._clock() - self._master_hb_time <= self._consumer[1]:
                return
            self._master_hb_time = None  # one event; monitoring restarts with the next one
            self.error_register |= ERROR_REGISTER_COMMUNICATION
            self._emcy(EMCY_HEARTBEAT, self.error_register)
            option = self._param(0x6007, 1)
            LOG.warning('%s: master heartbeat lost, abort connection option %d', self.name,
                        option)
            if option == cia402.ABORT_CONNECTION_FAULT:
                self._enter_fault(EMCY_HEARTBEAT, send=False)
            elif option == cia402.ABORT_CONNECTION_DISABLE_VOLTAGE and self.state in _POWERED:
                self._go(State.SWITCH_ON_DISABLED, 9)
            elif option == cia402.ABORT_CONNECTION_QUICK_STOP:
                if self.state is State.OPERATION_ENABLED:
                    self._go(State.QUICK_STOP_ACTIVE, 11)
                elif self.state in (State.SWITCHED_ON, State.READY_TO_SWITCH_ON):
                    self._go(State.SWITCH_ON_DISABLED, 10)

    def _watchdog(self) -> None:
        while not self._stop.wait(0.003):
            try:
                self.check_heartbeat()
                if self._own_clock:
                    self.free_run()
            except Exception:  # keep the simulated drive alive whatever happens
                LOG.exception('%s: watchdog', self.name)

    def free_run_due(self) -> float:
        """Wall time since the last step if the drive should step on its own, else 0 [s]."""
        period = max(self._param(0x1006) * 1e-6, 0.01)
        elapsed = self._clock() - self._last_step_wall
        return elapsed if elapsed > 3.0 * period else 0.0

    def free_run(self) -> None:
        """Step on the wall clock when no SYNC came for three cycle periods."""
        with self._lock:
            elapsed = self.free_run_due()
            if elapsed:
                self.step(min(elapsed, 0.1))

    # -- fault injection ---------------------------------------------------------------------

    def _emcy(self, code: int, register: int) -> None:
        self.emcy_sent.append(code)
        self.node.emcy.send(code, register)

    def _enter_fault(self, code: int, send: bool = True) -> None:
        self.error_code = code
        self.error_register |= ERROR_REGISTER_GENERIC
        if code & 0xF000 == 0x2000:
            self.error_register |= ERROR_REGISTER_CURRENT
        if self.state is not State.FAULT:
            self._go(State.FAULT_REACTION_ACTIVE, 13)
        if send:
            self._emcy(code, self.error_register)

    def inject_fault(self, code: int = 0x2310, persistent: bool = False) -> None:
        """Make the drive detect a fault: transition 13, 0x603F = code, EMCY.

        Parameters
        ----------
        code : int
            EMCY / 0x603F error code (default 0x2310, continuous over-current).
        persistent : bool
            If True the fault condition stays, so fault resets fail until
            :meth:`clear_fault_condition`.
        """
        with self._lock:
            self._fault_persistent = persistent
            self._enter_fault(code)

    def clear_fault_condition(self) -> None:
        """Remove a persistent fault condition (a later fault reset then succeeds)."""
        with self._lock:
            self._fault_persistent = False

    def set_mute(self, mute: bool) -> None:
        """Stop (or resume) the drive's heartbeat and TPDOs, as a drive losing its bus would."""
        with self._lock:
            self._mute = mute
            if mute:
                self.node.nmt.stop_heartbeat()
            else:
                self.node.nmt.start_heartbeat(self._param(0x1017))

    def set_position(self, counts: float) -> None:
        """Set the (unwrapped) position counter, e.g. just below the INTEGER32 limit."""
        with self._lock:
            self.position = float(counts)
