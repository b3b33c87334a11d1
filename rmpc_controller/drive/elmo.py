"""One Elmo Gold drive seen from the master, over the ``canopen`` library.

The drive is a :class:`canopen.RemoteNode` on an injected :class:`canopen.Network`; NMT, SDO,
PDO, heartbeat and EMCY are the library's job. This module adds the drive-specific sequence:

1. boot: NMT reset communication, wait for the boot-up message (-> PRE-OPERATIONAL);
2. identity: 0x1000 must be a CiA 402 device, 0x1018:1 the expected vendor (else a start-up
   error), 0x1018:2 the expected product (else a warning);
3. configuration by SDO (:func:`configuration_writes`), then 0x6061 read back = 3;
4. PDO mapping (:data:`PDO_LAYOUT`, unused PDOs disabled), heartbeat producer / consumer;
5. NMT start; then per cycle a controlword from the CiA 402 route tables and a target
   velocity in RPDO1, feedback from TPDO1/TPDO2 after each SYNC.

Units on this level are the drive's: counts/s and counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import struct
import threading
import time
from typing import Callable

import canopen
from canopen.emcy import EmcyError
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from rmpc_controller.drive import cia402
from rmpc_controller.drive.cia402 import Command, State
from rmpc_controller.drive.od import build_object_dictionary

LOG = logging.getLogger(__name__)

INT32_MODULUS = 1 << 32
NMT_RESET_COMMUNICATION = 0x82
NMT_START = 0x01
NMT_STOP = 0x02
PDO_INVALID = 0x80000000
SYNC_TRANSMISSION = 1  # RPDO: apply at the next SYNC; TPDO: send on every SYNC
TPDO1_LENGTH = 6       # statusword (2) + position actual (4) [bytes]
TPDO2_LENGTH = 6       # velocity actual (4) + torque actual (2) [bytes]

#: PDO layout: (kind, number, base COB-ID, ((index, subindex, bits), ...)).
PDO_LAYOUT: tuple[tuple[str, int, int, tuple[tuple[int, int, int], ...]], ...] = (
    ('rpdo', 1, 0x200, ((0x6040, 0, 16), (0x60FF, 0, 32))),  # controlword, target velocity
    ('tpdo', 1, 0x180, ((0x6041, 0, 16), (0x6064, 0, 32))),  # statusword, position actual
    ('tpdo', 2, 0x280, ((0x606C, 0, 32), (0x6077, 0, 16))),  # velocity actual, torque actual
)

#: CANopen EMCY error codes (CiA 301 / CiA 402) with a short description; matched by mask.
EMCY_CODES: tuple[tuple[int, int, str], ...] = (
    (0x0000, 0xFF00, 'error reset / no error'),
    (0x2310, 0xFFFF, 'continuous over-current'),
    (0x2320, 0xFFFF, 'short circuit at outputs'),
    (0x3210, 0xFFFF, 'DC link over-voltage'),
    (0x3220, 0xFFFF, 'DC link under-voltage'),
    (0x4210, 0xFFFF, 'excess temperature device'),
    (0x5441, 0xFFFF, 'safe torque off / enable input'),
    (0x7121, 0xFFFF, 'motor blocked'),
    (0x7300, 0xFF00, 'sensor (encoder) error'),
    (0x8110, 0xFFFF, 'CAN overrun'),
    (0x8120, 0xFFFF, 'CAN in error passive mode'),
    (0x8130, 0xFFFF, 'life guard or heartbeat error'),
    (0x8140, 0xFFFF, 'recovered from bus off'),
    (0x8611, 0xFFFF, 'following error'),
    (0x2000, 0xF000, 'current'),
    (0x3000, 0xF000, 'voltage'),
    (0x4000, 0xF000, 'temperature'),
    (0x5000, 0xFF00, 'device hardware'),
    (0x6000, 0xF000, 'device software'),
    (0x7000, 0xFF00, 'additional modules'),
    (0x8000, 0xF000, 'monitoring'),
    (0x9000, 0xFF00, 'external error'),
    (0xFF00, 0xFF00, 'device specific'),
    (0x1000, 0xFF00, 'generic error'),
)


class DriveError(Exception):
    """Base class of the drive errors."""


class DriveStartupError(DriveError):
    """Boot, identity check or configuration of a drive failed."""


def describe_emcy(code: int) -> str:
    """Return a short description of an EMCY error code (``'unknown'`` if none matches)."""
    for value, mask, text in EMCY_CODES:
        if code & mask == value:
            return text
    return 'unknown'


def position_delta(new: int, old: int) -> int:
    """Signed difference of two 32-bit position counters, safe across wraparound.

    Parameters
    ----------
    new, old : int
        Position actual values [counts], as INTEGER32 (or UNSIGNED32) readings.

    Returns
    -------
    int
        ``new - old`` reduced to [-2**31, 2**31), i.e. the shortest way around the counter.
    """
    return (new - old + (1 << 31)) % INT32_MODULUS - (1 << 31)


@dataclass(frozen=True)
class EmcyRecord:
    """One EMCY message as received (time on the master's monotonic clock)."""

    code: int
    register: int
    data: bytes
    time: float
    description: str

    @property
    def is_reset(self) -> bool:
        """True for an "error reset / no error" EMCY (code 0x00xx)."""
        return self.code & 0xFF00 == 0


@dataclass(frozen=True)
class Identity:
    """Device type and identity object (0x1000, 0x1018:1..3) as read from a drive."""

    device_type: int
    vendor_id: int
    product_code: int
    revision: int


@dataclass
class Feedback:
    """Latest TPDO values of a drive."""

    statusword: int | None = None
    position: int | None = None  # position actual value [counts], INTEGER32
    velocity: int = 0  # velocity actual value [counts/s]
    torque: int = 0  # torque actual value [per mille of rated torque]
    time: float | None = None  # monotonic time of the last TPDO1
    tpdo1_count: int = 0
    tpdo2_count: int = 0
    #: TPDOs with another length than their mapping's (dropped: a missing TPDO to the cycle)
    bad_length: int = 0


@dataclass(frozen=True)
class SdoWrite:
    """One configuration write: object, value and what it is for."""

    index: int
    subindex: int
    value: int
    what: str


def configuration_writes(profile_acceleration: int, profile_deceleration: int,
                         quick_stop_deceleration: int, cycle_period_us: int) -> list[SdoWrite]:
    """Return the SDO writes that configure a drive for profile velocity mode, in order.

    Parameters
    ----------
    profile_acceleration, profile_deceleration, quick_stop_deceleration : int
        Ramps 0x6083, 0x6084, 0x6085 [counts/s^2], 1..2**32-1.
    cycle_period_us : int
        SYNC period written to 0x1006 [us].

    Returns
    -------
    list of SdoWrite
    """
    return [
        SdoWrite(0x6060, 0, cia402.MODE_PROFILE_VELOCITY, 'modes of operation: profile velocity'),
        SdoWrite(0x6083, 0, profile_acceleration, 'profile acceleration [counts/s^2]'),
        SdoWrite(0x6084, 0, profile_deceleration, 'profile deceleration [counts/s^2]'),
        SdoWrite(0x6085, 0, quick_stop_deceleration, 'quick stop deceleration [counts/s^2]'),
        SdoWrite(0x6007, 0, cia402.ABORT_CONNECTION_QUICK_STOP,
                 'abort connection option: quick stop'),
        SdoWrite(0x60FF, 0, 0, 'target velocity 0 before enabling'),
        SdoWrite(0x1006, 0, cycle_period_us, 'communication cycle period [us]'),
    ]


@dataclass
class _Control:
    """Master-side progress of one drive toward its target state."""

    target: cia402.Target = cia402.Target.DISABLED
    state: State | None = None
    state_since: float = 0.0
    error: str | None = None
    # fault reset: phase 0 = bit 7 low, 1 = bit 7 high; attempts made so far
    resetting: bool = False
    reset_phase: int = 0
    reset_attempts: int = 0
    reset_started: float = 0.0
    last_controlword: int = 0
    transitions: list[tuple[str, str, int]] = field(default_factory=list)


class ElmoDrive:
    """One Elmo Gold drive (CiA 402, profile velocity mode) on an injected network.

    Parameters
    ----------
    network : canopen.Network
        Connected network (its notifier feeds the callbacks of this drive).
    node_id : int
        CANopen node id, 1..127.
    name : str
        Label used in logs and diagnostics (``'left'``, ``'right'``).
    object_dictionary : canopen.ObjectDictionary or str, optional
        Dictionary for SDO typing and PDO mapping; default: the project's own.
    sdo_timeout : float
        SDO response timeout [s].
    max_fault_reset_attempts : int
        Rising edges of controlword bit 7 tried before a fault reset is given up.
    fault_reset_timeout : float
        Time per fault-reset attempt [s].
    clock : callable
        Monotonic clock [s]; injectable for tests.
    """

    def __init__(self, network: canopen.Network, node_id: int, name: str, *,
                 object_dictionary: canopen.ObjectDictionary | str | None = None,
                 sdo_timeout: float = 0.3, max_fault_reset_attempts: int = 3,
                 fault_reset_timeout: float = 0.3,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if object_dictionary is None:
            object_dictionary = build_object_dictionary(node_id)
        self.name = name
        self.node_id = node_id
        self.network = network
        self.node = canopen.RemoteNode(node_id, object_dictionary)
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        self.max_fault_reset_attempts = max_fault_reset_attempts
        self.fault_reset_timeout = fault_reset_timeout
        self._clock = clock
        self._lock = threading.Lock()
        self._bootup = threading.Event()
        self.feedback = Feedback()
        self.heartbeat_time: float | None = None
        self.heartbeat_state: int | None = None
        self.heartbeat_count = 0
        self.emcy_log: list[EmcyRecord] = []
        self._emcy_pending: list[EmcyRecord] = []
        self.identity: Identity | None = None
        self.control = _Control()
        self.tpdo_listeners: list[Callable[[ElmoDrive], None]] = []
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)
        self.node.emcy.add_callback(self._on_emcy)

    # -- callbacks (notifier thread) ---------------------------------------------------------

    def _on_heartbeat(self, state: int) -> None:
        with self._lock:
            self.heartbeat_time = self._clock()
            self.heartbeat_state = state
            self.heartbeat_count += 1
        if state == 0:
            self._bootup.set()

    def _on_emcy(self, emcy: EmcyError) -> None:
        record = EmcyRecord(emcy.code, emcy.register, bytes(emcy.data), self._clock(),
                            describe_emcy(emcy.code))
        with self._lock:
            self.emcy_log.append(record)
            self._emcy_pending.append(record)
        log = LOG.info if record.is_reset else LOG.error
        log('%s drive (node %d): EMCY 0x%04X (%s), error register 0x%02X', self.name,
            self.node_id, record.code, record.description, record.register)

    def _wrong_length(self, pdo_map, want: int) -> bool:
        """Count and drop a TPDO whose data length is not its mapping's ``want`` bytes."""
        if len(pdo_map.data) == want:
            return False
        with self._lock:
            self.feedback.bad_length += 1
        return True

    def _on_tpdo1(self, pdo_map) -> None:
        if self._wrong_length(pdo_map, TPDO1_LENGTH):
            return
        statusword, position = struct.unpack_from('<Hl', bytes(pdo_map.data))
        with self._lock:
            self.feedback.statusword = statusword
            self.feedback.position = position
            self.feedback.time = self._clock()
            self.feedback.tpdo1_count += 1
        for listener in self.tpdo_listeners:
            listener(self)

    def _on_tpdo2(self, pdo_map) -> None:
        if self._wrong_length(pdo_map, TPDO2_LENGTH):
            return
        velocity, torque = struct.unpack_from('<lh', bytes(pdo_map.data))
        with self._lock:
            self.feedback.velocity = velocity
            self.feedback.torque = torque
            self.feedback.tpdo2_count += 1

    def take_emcy(self) -> list[EmcyRecord]:
        """Return and clear the EMCYs received since the last call."""
        with self._lock:
            pending, self._emcy_pending = self._emcy_pending, []
        return pending

    def snapshot(self) -> Feedback:
        """Return a copy of the latest feedback."""
        with self._lock:
            return Feedback(**vars(self.feedback))

    # -- start-up ----------------------------------------------------------------------------

    def boot(self, timeout: float) -> None:
        """Reset communication and wait for the boot-up message (drive -> PRE-OPERATIONAL).

        Raises
        ------
        DriveStartupError
            If no boot-up message arrives within ``timeout`` [s].
        """
        self._bootup.clear()
        self.node.nmt.send_command(NMT_RESET_COMMUNICATION)
        if not self._bootup.wait(timeout):
            raise DriveStartupError(
                f'{self.name} drive (node {self.node_id}): no boot-up message within '
                f'{timeout:g} s after NMT reset communication')
        LOG.info('%s drive (node %d) booted', self.name, self.node_id)

    def _sdo_read(self, index: int, subindex: int | None = None) -> int:
        try:
            obj = self.node.sdo[index] if subindex is None else self.node.sdo[index][subindex]
            return obj.raw
        except (SdoCommunicationError, SdoAbortedError) as exc:
            where = f'0x{index:04X}' + ('' if subindex is None else f':{subindex}')
            raise DriveStartupError(f'{self.name} drive (node {self.node_id}): SDO read of '
                                    f'{where} failed: {exc}') from exc

    def _sdo_write(self, index: int, subindex: int, value: int) -> None:
        try:
            if isinstance(self.node.object_dictionary[index], ODVariable):
                self.node.sdo[index].raw = value
            else:
                self.node.sdo[index][subindex].raw = value
        except (SdoCommunicationError, SdoAbortedError) as exc:
            raise DriveStartupError(f'{self.name} drive (node {self.node_id}): SDO write of '
                                    f'0x{index:04X}:{subindex} = {value} failed: {exc}') from exc

    def check_identity(self, expected_vendor_id: int, expected_product_code: int) -> Identity:
        """Read 0x1000 and 0x1018; check the profile and the vendor.

        Parameters
        ----------
        expected_vendor_id : int
            Required vendor id; 0 disables the check.
        expected_product_code : int
            Expected product code; a mismatch is logged as a warning; 0 disables it.

        Raises
        ------
        DriveStartupError
            If the device is not a CiA 402 drive or has the wrong vendor id.
        """
        identity = Identity(self._sdo_read(0x1000), self._sdo_read(0x1018, 1),
                            self._sdo_read(0x1018, 2), self._sdo_read(0x1018, 3))
        self.identity = identity
        if identity.device_type & 0xFFFF != cia402.DEVICE_PROFILE_CIA402:
            raise DriveStartupError(
                f'{self.name} drive (node {self.node_id}): device type 0x1000 '
                f'(=0x{identity.device_type:08X}) is not a CiA 402 drive (low word must be 402)')
        if expected_vendor_id and identity.vendor_id != expected_vendor_id:
            LOG.warning('%s drive (node %d): vendor id 0x%X, expected 0x%X', self.name,
                        self.node_id, identity.vendor_id, expected_vendor_id)
            raise DriveStartupError(
                f'{self.name} drive (node {self.node_id}): vendor id 0x1018:1 '
                f'(=0x{identity.vendor_id:X}) must be 0x{expected_vendor_id:X} (Elmo)')
        if expected_product_code and identity.product_code != expected_product_code:
            LOG.warning('%s drive (node %d): product code 0x%X, expected 0x%X', self.name,
                        self.node_id, identity.product_code, expected_product_code)
        return identity

    def configure(self, writes: list[SdoWrite], producer_heartbeat_ms: int,
                  master_node_id: int, consumer_heartbeat_ms: int,
                  mode_readback_timeout: float = 0.5) -> None:
        """Write the configuration, check the mode, map the PDOs, set up heartbeats.

        Raises
        ------
        DriveStartupError
            On an SDO timeout / abort, or if 0x6061 does not report profile velocity mode.
        """
        for write in writes:
            if write.index not in self.node.object_dictionary:
                LOG.info('%s drive: 0x%04X (%s) not in the dictionary, skipped', self.name,
                         write.index, write.what)
                continue
            self._sdo_write(write.index, write.subindex, write.value)
        deadline = self._clock() + mode_readback_timeout
        while True:
            mode = self._sdo_read(0x6061)
            if mode == cia402.MODE_PROFILE_VELOCITY:
                break
            if self._clock() > deadline:
                raise DriveStartupError(
                    f'{self.name} drive (node {self.node_id}): modes of operation display '
                    f'0x6061 (={mode}) must be {cia402.MODE_PROFILE_VELOCITY} (profile velocity);'
                    ' the drive does not support the mode')
            time.sleep(0.01)
        self._map_pdos()
        self._sdo_write(0x1017, 0, producer_heartbeat_ms)
        self._sdo_write(0x1016, 1, (master_node_id << 16) | consumer_heartbeat_ms)

    def _map_pdos(self) -> None:
        used = {(kind, number) for kind, number, _, _ in PDO_LAYOUT}
        try:
            for kind, number, base, entries in PDO_LAYOUT:
                pdo_map = getattr(self.node, kind)[number]
                pdo_map.clear()
                for index, subindex, bits in entries:
                    pdo_map.add_variable(index, subindex, bits)
                pdo_map.cob_id = base + self.node_id
                pdo_map.trans_type = SYNC_TRANSMISSION
                pdo_map.enabled = True
                pdo_map.save()
            for kind, com in (('rpdo', 0x1400), ('tpdo', 0x1800)):
                for number in range(1, 5):
                    od = self.node.object_dictionary
                    if (kind, number) in used or com + number - 1 not in od:
                        continue
                    base = (0x200 if kind == 'rpdo' else 0x180) + 0x100 * (number - 1)
                    self.node.sdo[com + number - 1][1].raw = PDO_INVALID | (base + self.node_id)
        except (SdoCommunicationError, SdoAbortedError) as exc:
            raise DriveStartupError(f'{self.name} drive (node {self.node_id}): PDO mapping '
                                    f'failed: {exc}') from exc
        self.node.tpdo[1].add_callback(self._on_tpdo1)
        self.node.tpdo[2].add_callback(self._on_tpdo2)

    def start(self) -> None:
        """NMT start: the drive goes OPERATIONAL and PDOs run."""
        self.node.nmt.send_command(NMT_START)

    def stop(self) -> None:
        """NMT stop: PDOs and SDOs cease; only NMT and heartbeat remain."""
        self.node.nmt.send_command(NMT_STOP)

    # -- per cycle ---------------------------------------------------------------------------

    @property
    def state(self) -> State | None:
        """CiA 402 state from the last statusword (None before the first TPDO)."""
        sw = self.feedback.statusword
        if sw is None:
            return None
        try:
            return cia402.decode_state(sw)
        except cia402.UnknownStatuswordError:
            return None

    def set_target(self, target: cia402.Target) -> None:
        """Pursue ``target`` (enabled, disabled, quick stop or off) from now on."""
        try:
            target = cia402.Target(target)
        except ValueError:
            raise ValueError(f'target (={target!r}) must be one of '
                             f'{sorted(t.value for t in cia402.Target)}') from None
        if target != self.control.target:
            self.control.target = target
            self.control.state = self.state  # a new route starts from the present state
            self.control.state_since = self._clock()
            self.control.error = None

    def request_fault_reset(self) -> None:
        """Start a bounded fault reset (edges of controlword bit 7) if the drive is in FAULT."""
        c = self.control
        c.resetting = True
        c.reset_phase = 0
        c.reset_attempts = 0
        c.reset_started = self._clock()
        c.error = None

    @property
    def target_reached(self) -> bool:
        """True when the drive is in a state that completes its current target."""
        return self.state in cia402.PATHS[self.control.target][1]

    def next_controlword(self) -> int:
        """Return the controlword for this cycle from the route tables; track timeouts.

        Sets ``control.error`` when the drive stays in a state longer than
        :data:`~rmpc_controller.drive.cia402.STATE_TIMEOUTS` allows, or when a fault reset
        fails :attr:`max_fault_reset_attempts` times.
        """
        c = self.control
        now = self._clock()
        state = self.state
        if state != c.state:
            if c.state is not None and state is not None:
                c.transitions.append((c.state.value, state.value, int(now * 1000)))
            c.state = state
            c.state_since = now
        if c.resetting:
            cw = self._fault_reset_step(state, now)
            if cw is not None:
                c.last_controlword = cw
                return cw
        route, done = cia402.PATHS[c.target]
        step = route.get(state) if state is not None else None
        cw = int(Command.DISABLE_VOLTAGE) if step is None else int(step[0])
        if state not in done and state in cia402.STATE_TIMEOUTS and c.error is None:
            limit = cia402.STATE_TIMEOUTS[state]
            if now - c.state_since > limit:
                c.error = (f'{self.name} drive: timeout, still {state.value} after '
                           f'{limit:g} s on the way to {c.target}')
        c.last_controlword = cw
        return cw

    def _fault_reset_step(self, state: State | None, now: float) -> int | None:
        c = self.control
        if state is State.FAULT_REACTION_ACTIVE:
            return int(Command.DISABLE_VOLTAGE)  # wait for FAULT
        if state is not State.FAULT:
            c.resetting = False  # reset done, or nothing to reset: back to the route table
            return None
        if c.reset_phase == 0:
            c.reset_phase = 1
            c.reset_attempts += 1
            c.reset_started = now
            return int(Command.DISABLE_VOLTAGE)  # bit 7 low: prepares the rising edge
        if now - c.reset_started <= self.fault_reset_timeout:
            return int(Command.FAULT_RESET)  # bit 7 high (the edge is on the first of these)
        if c.reset_attempts >= self.max_fault_reset_attempts:
            c.resetting = False
            c.error = (f'{self.name} drive: fault reset failed after {c.reset_attempts} '
                       'attempts; the drive stays in FAULT')
            return int(Command.DISABLE_VOLTAGE)
        c.reset_phase = 0
        return self._fault_reset_step(state, now)

    def send_rpdo(self, controlword: int, target_velocity: int) -> None:
        """Put controlword and target velocity [counts/s] into RPDO1 and transmit it."""
        pdo_map = self.node.rpdo[1]
        pdo_map.data = bytearray(struct.pack('<Hl', controlword & 0xFFFF, target_velocity))
        pdo_map.transmit()
