"""CiA 402 (drive profile) device control as data: controlword commands, statusword states.

Everything here is a protocol fact from CiA 402-2 (device control, section "state machine"),
kept as named constants and tables so that both the master (:mod:`.elmo`) and the simulated
slave (:mod:`rmpc_controller.sim.drive_sim`) use the same definitions, and tests can check
them against byte-exact frames. No I/O happens in this module.
"""

from __future__ import annotations

import enum
from typing import Final

# -- controlword 0x6040 -----------------------------------------------------------------------

CW_SWITCH_ON: Final = 0x0001  # bit 0
CW_ENABLE_VOLTAGE: Final = 0x0002  # bit 1
CW_QUICK_STOP: Final = 0x0004  # bit 2, active low
CW_ENABLE_OPERATION: Final = 0x0008  # bit 3
CW_FAULT_RESET: Final = 0x0080  # bit 7, acts on its rising edge
CW_HALT: Final = 0x0100  # bit 8
CW_COMMAND_MASK: Final = 0x008F  # bits 0-3 and 7 select the device-control command


class Command(enum.IntEnum):
    """Device-control commands: the controlword value the master sends for each."""

    SHUTDOWN = 0x0006  # transitions 2, 6, 8
    SWITCH_ON = 0x0007  # transition 3 (also "disable operation", transition 5)
    ENABLE_OPERATION = 0x000F  # transitions 4, 16
    DISABLE_VOLTAGE = 0x0000  # transitions 7, 9, 10, 12
    QUICK_STOP = 0x0002  # transitions 7, 10, 11
    FAULT_RESET = 0x0080  # transition 15, on the 0 -> 1 edge of bit 7


DISABLE_OPERATION: Final = Command.SWITCH_ON  # same bit pattern, transition 5


def decode_command(controlword: int) -> Command:
    """Return the device-control command a controlword encodes (bit 7 ignored).

    Decoding follows the priority of the CiA 402 command table: "disable voltage" (bit 1 = 0)
    wins over "quick stop" (bit 2 = 0), which wins over "shutdown" (bit 0 = 0); then bit 3
    distinguishes "switch on" / "disable operation" from "enable operation".

    Parameters
    ----------
    controlword : int
        Value of 0x6040, 0..0xFFFF.

    Returns
    -------
    Command
        The command of bits 0-3.
    """
    if not controlword & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if not controlword & CW_ENABLE_OPERATION:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


# -- statusword 0x6041 ------------------------------------------------------------------------

SW_READY_TO_SWITCH_ON: Final = 0x0001
SW_SWITCHED_ON: Final = 0x0002
SW_OPERATION_ENABLED: Final = 0x0004
SW_FAULT: Final = 0x0008
SW_VOLTAGE_ENABLED: Final = 0x0010
SW_QUICK_STOP: Final = 0x0020  # active low: 0 while a quick stop is active
SW_SWITCH_ON_DISABLED: Final = 0x0040
SW_WARNING: Final = 0x0080
SW_REMOTE: Final = 0x0200
SW_TARGET_REACHED: Final = 0x0400
SW_INTERNAL_LIMIT: Final = 0x0800
SW_SPEED_ZERO: Final = 0x1000  # profile velocity mode: bit 12 = speed is zero

SW_MASK_SHORT: Final = 0x4F  # states decoded without the quick-stop bit
SW_MASK_LONG: Final = 0x6F  # states decoded with the quick-stop bit


class State(enum.Enum):
    """The eight states of the CiA 402 power state machine."""

    NOT_READY_TO_SWITCH_ON = 'NOT READY TO SWITCH ON'
    SWITCH_ON_DISABLED = 'SWITCH ON DISABLED'
    READY_TO_SWITCH_ON = 'READY TO SWITCH ON'
    SWITCHED_ON = 'SWITCHED ON'
    OPERATION_ENABLED = 'OPERATION ENABLED'
    QUICK_STOP_ACTIVE = 'QUICK STOP ACTIVE'
    FAULT_REACTION_ACTIVE = 'FAULT REACTION ACTIVE'
    FAULT = 'FAULT'


#: (mask, value, state): a statusword is in ``state`` when ``sw & mask == value``.
STATUSWORD_STATES: Final[tuple[tuple[int, int, State], ...]] = (
    (SW_MASK_SHORT, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (SW_MASK_SHORT, 0x40, State.SWITCH_ON_DISABLED),
    (SW_MASK_LONG, 0x21, State.READY_TO_SWITCH_ON),
    (SW_MASK_LONG, 0x23, State.SWITCHED_ON),
    (SW_MASK_LONG, 0x27, State.OPERATION_ENABLED),
    (SW_MASK_LONG, 0x07, State.QUICK_STOP_ACTIVE),
    (SW_MASK_SHORT, 0x0F, State.FAULT_REACTION_ACTIVE),
    (SW_MASK_SHORT, 0x08, State.FAULT),
)

#: The statusword bits 0-6 a slave reports in each state (the sim uses these).
STATE_BITS: Final[dict[State, int]] = {state: value for _, value, state in STATUSWORD_STATES}


class UnknownStatuswordError(ValueError):
    """A statusword matches none of the CiA 402 state patterns."""


def decode_state(statusword: int) -> State:
    """Return the CiA 402 state encoded in a statusword.

    Parameters
    ----------
    statusword : int
        Value of 0x6041, 0..0xFFFF.

    Returns
    -------
    State
        The state whose (mask, value) pattern matches.

    Raises
    ------
    UnknownStatuswordError
        If no pattern matches (e.g. 0x0001).
    """
    for mask, value, state in STATUSWORD_STATES:
        if statusword & mask == value:
            return state
    raise UnknownStatuswordError(f'statusword (=0x{statusword:04X}) matches no CiA 402 state')


# -- transitions ------------------------------------------------------------------------------

#: (from state, command) -> (to state, transition number) for command-driven transitions.
#: Automatic transitions (0, 1, 13, 14 and 12 after a completed quick stop) are made by the
#: slave itself and are listed in :data:`AUTOMATIC_TRANSITIONS`.
TRANSITIONS: Final[dict[tuple[State, Command], tuple[State, int]]] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 2),
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): (State.SWITCHED_ON, 3),
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): (State.SWITCHED_ON, 3),
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.OPERATION_ENABLED, Command.SWITCH_ON): (State.SWITCHED_ON, 5),
    (State.SWITCHED_ON, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 6),
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 7),
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 7),
    (State.OPERATION_ENABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 8),
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 9),
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 10),
    (State.SWITCHED_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 10),
    (State.OPERATION_ENABLED, Command.QUICK_STOP): (State.QUICK_STOP_ACTIVE, 11),
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 12),
    # 16 only with quick-stop option codes 5..8 (stay in QUICK STOP ACTIVE); checked by the slave
    (State.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 16),
}

#: Transition 15: FAULT -> SWITCH ON DISABLED on a rising edge of controlword bit 7.
FAULT_RESET_TRANSITION: Final = (State.FAULT, State.SWITCH_ON_DISABLED, 15)

#: Transitions the slave makes on its own: number -> (from, to, trigger).
AUTOMATIC_TRANSITIONS: Final[dict[int, tuple[State | None, State, str]]] = {
    0: (None, State.NOT_READY_TO_SWITCH_ON, 'power on / reset'),
    1: (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, 'self test done'),
    12: (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED, 'quick stop done, option 1..4'),
    13: (None, State.FAULT_REACTION_ACTIVE, 'fault detected (from any state)'),
    14: (State.FAULT_REACTION_ACTIVE, State.FAULT, 'fault reaction done'),
}

#: The master's route to OPERATION ENABLED: state -> (command to send, expected transition).
#: ``None`` means "wait": the slave moves on its own (or only a fault reset can help).
ENABLE_PATH: Final[dict[State, tuple[Command, int] | None]] = {
    State.NOT_READY_TO_SWITCH_ON: None,
    State.SWITCH_ON_DISABLED: (Command.SHUTDOWN, 2),
    State.READY_TO_SWITCH_ON: (Command.SWITCH_ON, 3),
    State.SWITCHED_ON: (Command.ENABLE_OPERATION, 4),
    State.OPERATION_ENABLED: (Command.ENABLE_OPERATION, 0),  # hold
    State.QUICK_STOP_ACTIVE: (Command.DISABLE_VOLTAGE, 12),
    State.FAULT_REACTION_ACTIVE: None,
    State.FAULT: None,
}

#: The master's route to a powered-down drive (READY TO SWITCH ON or below).
DISABLE_PATH: Final[dict[State, tuple[Command, int] | None]] = {
    State.NOT_READY_TO_SWITCH_ON: None,
    State.SWITCH_ON_DISABLED: (Command.DISABLE_VOLTAGE, 0),  # hold
    State.READY_TO_SWITCH_ON: (Command.SHUTDOWN, 0),  # hold
    State.SWITCHED_ON: (Command.SHUTDOWN, 6),
    State.OPERATION_ENABLED: (Command.SHUTDOWN, 8),
    State.QUICK_STOP_ACTIVE: (Command.DISABLE_VOLTAGE, 12),
    State.FAULT_REACTION_ACTIVE: None,
    State.FAULT: None,
}

#: Longest time [s] the master tolerates a drive staying in a state on its way to the target
#: state before it reports a timeout (values in the range of Elmo Gold reaction times; the
#: quick-stop entry covers a full quick-stop ramp of a wheel at speed).
STATE_TIMEOUTS: Final[dict[State, float]] = {
    State.NOT_READY_TO_SWITCH_ON: 2.0,
    State.SWITCH_ON_DISABLED: 0.5,
    State.READY_TO_SWITCH_ON: 0.5,
    State.SWITCHED_ON: 0.5,
    State.QUICK_STOP_ACTIVE: 3.0,
    State.FAULT_REACTION_ACTIVE: 1.0,
}

#: Quick-stop option codes (0x605A) after which the slave leaves QUICK STOP ACTIVE by itself.
QUICK_STOP_OPTIONS_TO_DISABLED: Final = frozenset({1, 2, 3, 4})

# -- modes of operation 0x6060 / 0x6061 and abort-connection option 0x6007 --------------------

MODE_PROFILE_VELOCITY: Final = 3
ABORT_CONNECTION_NO_ACTION: Final = 0
ABORT_CONNECTION_FAULT: Final = 1
ABORT_CONNECTION_DISABLE_VOLTAGE: Final = 2
ABORT_CONNECTION_QUICK_STOP: Final = 3

#: Device type 0x1000: the low 16 bits give the device profile number.
DEVICE_PROFILE_CIA402: Final = 402

#: The master's route to a quick stop: afterwards the drive rests in SWITCH ON DISABLED.
QUICK_STOP_PATH: Final[dict[State, tuple[Command, int] | None]] = {
    State.NOT_READY_TO_SWITCH_ON: None,
    State.SWITCH_ON_DISABLED: (Command.DISABLE_VOLTAGE, 0),  # hold
    State.READY_TO_SWITCH_ON: (Command.QUICK_STOP, 7),
    State.SWITCHED_ON: (Command.QUICK_STOP, 10),
    State.OPERATION_ENABLED: (Command.QUICK_STOP, 11),
    State.QUICK_STOP_ACTIVE: (Command.QUICK_STOP, 0),  # hold until the slave makes 12
    State.FAULT_REACTION_ACTIVE: None,
    State.FAULT: None,
}

#: The master's route to "power stage off" (disable voltage) from wherever the drive is.
OFF_PATH: Final[dict[State, tuple[Command, int] | None]] = {
    State.NOT_READY_TO_SWITCH_ON: None,
    State.SWITCH_ON_DISABLED: (Command.DISABLE_VOLTAGE, 0),  # hold
    State.READY_TO_SWITCH_ON: (Command.DISABLE_VOLTAGE, 7),
    State.SWITCHED_ON: (Command.DISABLE_VOLTAGE, 10),
    State.OPERATION_ENABLED: (Command.DISABLE_VOLTAGE, 9),
    State.QUICK_STOP_ACTIVE: (Command.DISABLE_VOLTAGE, 12),
    State.FAULT_REACTION_ACTIVE: None,
    State.FAULT: (Command.DISABLE_VOLTAGE, 0),  # hold (a reset is a separate request)
}

class Target(str, enum.Enum):
    """A state the master can drive a drive to (its route in :data:`PATHS`).

    The values are the names diagnostics show (``str(Target.ENABLED) == 'enabled'``).
    """

    ENABLED = 'enabled'
    DISABLED = 'disabled'
    QUICK_STOP = 'quick_stop'
    OFF = 'off'

    def __str__(self) -> str:
        return self.value


#: Every target the master can pursue: target -> (route table, state that completes it).
PATHS: Final[dict[Target, tuple[dict[State, tuple[Command, int] | None], frozenset[State]]]] = {
    Target.ENABLED: (ENABLE_PATH, frozenset({State.OPERATION_ENABLED})),
    Target.DISABLED: (DISABLE_PATH, frozenset({State.READY_TO_SWITCH_ON,
                                               State.SWITCH_ON_DISABLED})),
    Target.QUICK_STOP: (QUICK_STOP_PATH, frozenset({State.SWITCH_ON_DISABLED})),
    Target.OFF: (OFF_PATH, frozenset({State.SWITCH_ON_DISABLED, State.FAULT})),
}
