"""CiA 402 drive profile: object indices, modes, the power state machine as enums.

The statusword (0x6041) encodes the drive state in bits 0-3, 5 and 6; the controlword
(0x6040) encodes commands in bits 0-3 and 7 (fault reset on a rising edge of bit 7).
:func:`next_state` is the complete device-side transition table (CiA 402 figure "state
machine", transitions 1-16) that the simulated drive runs once per cycle; the controller uses
:func:`state_from_statusword` and :func:`controlword_for`.

Everything here is table look-ups: allocation-free, exception-free, safe in the 1 kHz cycle.
"""

from __future__ import annotations

from enum import Enum, IntEnum


class Obj(IntEnum):
    """Object dictionary indices used by seeker (CiA 301 communication, CiA 402/401 device)."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    COB_ID_SYNC = 0x1005
    COMM_CYCLE_PERIOD = 0x1006
    COB_ID_EMCY = 0x1014
    CONSUMER_HEARTBEAT_TIME = 0x1016
    PRODUCER_HEARTBEAT_TIME = 0x1017
    IDENTITY = 0x1018
    RPDO1_COMM = 0x1400
    RPDO1_MAPPING = 0x1600
    TPDO1_COMM = 0x1800
    TPDO1_MAPPING = 0x1A00
    #: CiA 401 digital inputs, 8-bit groups (sub 1 = inputs 0..7)
    DIGITAL_INPUTS_8 = 0x6000
    #: manufacturer object of the seeker sensor: UNSIGNED32 device time of the last edge [µs]
    DETECTION_TIME_US = 0x2100
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION_CODE = 0x605A
    MODES_OF_OPERATION = 0x6060
    MODES_OF_OPERATION_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    VELOCITY_ACTUAL = 0x606C
    TARGET_TORQUE = 0x6071
    MAX_TORQUE = 0x6072
    RATED_TORQUE = 0x6076
    TORQUE_ACTUAL = 0x6077
    SUPPORTED_DRIVE_MODES = 0x6502


class OperationMode(IntEnum):
    """Modes of operation (0x6060 / 0x6061)."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


class DriveState(Enum):
    """States of the CiA 402 power state machine.

    UNKNOWN is not a CiA 402 state: a statusword matching no defined pattern (a protocol
    violation the controller treats like a fault).
    """

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"


class Command(Enum):
    """Device control commands (controlword). SWITCH_ON and DISABLE_OPERATION share the
    controlword 0x07: the drive's current state gives it its meaning."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    DISABLE_OPERATION = "disable operation"
    FAULT_RESET = "fault reset"


# statusword bits
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # active low: 0 = quick stop active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11

# controlword bits
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # active low
CW_ENABLE_OPERATION = 1 << 3
CW_FAULT_RESET = 1 << 7

#: (mask, value, state), checked in order (CiA 402 statusword table)
_SW_PATTERNS: tuple[tuple[int, int, DriveState], ...] = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)

#: state bits of the statusword each state shows (bits 0-3, 5, 6)
_SW_BITS: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x00,
    DriveState.SWITCH_ON_DISABLED: 0x40,
    DriveState.READY_TO_SWITCH_ON: 0x21,
    DriveState.SWITCHED_ON: 0x23,
    DriveState.OPERATION_ENABLED: 0x27,
    DriveState.QUICK_STOP_ACTIVE: 0x07,
    DriveState.FAULT_REACTION_ACTIVE: 0x0F,
    DriveState.FAULT: 0x08,
    DriveState.UNKNOWN: 0x48,  # fault + switch on disabled: matches no pattern
}

_CONTROLWORDS: dict[Command, int] = {
    Command.SHUTDOWN: 0x06,
    Command.SWITCH_ON: 0x07,
    Command.ENABLE_OPERATION: 0x0F,
    Command.DISABLE_VOLTAGE: 0x00,
    Command.QUICK_STOP: 0x02,
    Command.DISABLE_OPERATION: 0x07,
    Command.FAULT_RESET: 0x80,
}

#: 256 entries: the state for every value of the statusword's low byte
_STATE_BY_LOW_BYTE: tuple[DriveState, ...] = tuple(
    next((s for mask, val, s in _SW_PATTERNS if b & mask == val), DriveState.UNKNOWN)
    for b in range(256)
)


def state_from_statusword(statusword: int) -> DriveState:
    """The drive state a statusword (0x6041) reports; UNKNOWN for undefined bit patterns."""
    return _STATE_BY_LOW_BYTE[statusword & 0xFF]


def statusword_for(
    state: DriveState,
    *,
    voltage_enabled: bool = True,
    remote: bool = True,
    target_reached: bool = False,
    warning: bool = False,
) -> int:
    """The statusword a drive in ``state`` reports, with the given informational bits."""
    sw = _SW_BITS[state]
    if voltage_enabled:
        sw |= SW_VOLTAGE_ENABLED
    if remote:
        sw |= SW_REMOTE
    if target_reached:
        sw |= SW_TARGET_REACHED
    if warning:
        sw |= SW_WARNING
    return sw


def controlword_for(command: Command) -> int:
    """The controlword (0x6040) value that issues ``command`` (FAULT_RESET: 0x80, send 0x00
    before it so that bit 7 rises)."""
    return _CONTROLWORDS[command]


def command_from_controlword(controlword: int) -> Command | None:
    """The command a controlword (0x6040) encodes, decoded by CiA 402 priority.

    Bit 7 set reads as FAULT_RESET (whether it *rose* is :func:`next_state`'s business); then
    bit 1 clear = DISABLE_VOLTAGE, bit 2 clear = QUICK_STOP, bit 0 clear = SHUTDOWN, bit 3 set
    = ENABLE_OPERATION, else SWITCH_ON (0x07, which means DISABLE_OPERATION in
    OPERATION_ENABLED). Every 16-bit value is some command; None only outside 0..0xFFFF.
    """
    if not 0 <= controlword <= 0xFFFF:
        return None
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET
    if not controlword & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if controlword & CW_ENABLE_OPERATION:
        return Command.ENABLE_OPERATION
    return Command.SWITCH_ON


def _low_command(controlword: int) -> Command | None:
    """The command of bits 0-3 only (bit 7 ignored)."""
    return command_from_controlword(controlword & ~CW_FAULT_RESET & 0xFFFF)


#: (state, command) -> next state, for commands from bits 0-3 (transition numbers of CiA 402)
_TRANSITIONS: dict[tuple[DriveState, Command], DriveState] = {
    (DriveState.SWITCH_ON_DISABLED, Command.SHUTDOWN): DriveState.READY_TO_SWITCH_ON,  # 2
    (DriveState.READY_TO_SWITCH_ON, Command.SWITCH_ON): DriveState.SWITCHED_ON,  # 3
    # 3 (the drive switches on first; the same controlword enables it on the next cycle)
    (DriveState.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): DriveState.SWITCHED_ON,
    (DriveState.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): DriveState.SWITCH_ON_DISABLED,  # 7
    (DriveState.READY_TO_SWITCH_ON, Command.QUICK_STOP): DriveState.SWITCH_ON_DISABLED,  # 7
    (DriveState.SWITCHED_ON, Command.ENABLE_OPERATION): DriveState.OPERATION_ENABLED,  # 4
    (DriveState.SWITCHED_ON, Command.SHUTDOWN): DriveState.READY_TO_SWITCH_ON,  # 6
    (DriveState.SWITCHED_ON, Command.DISABLE_VOLTAGE): DriveState.SWITCH_ON_DISABLED,  # 10
    (DriveState.SWITCHED_ON, Command.QUICK_STOP): DriveState.SWITCH_ON_DISABLED,  # 10
    (DriveState.OPERATION_ENABLED, Command.SWITCH_ON): DriveState.SWITCHED_ON,  # 5 (= disable op.)
    (DriveState.OPERATION_ENABLED, Command.SHUTDOWN): DriveState.READY_TO_SWITCH_ON,  # 8
    (DriveState.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): DriveState.SWITCH_ON_DISABLED,  # 9
    (DriveState.OPERATION_ENABLED, Command.QUICK_STOP): DriveState.QUICK_STOP_ACTIVE,  # 11
    (DriveState.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): DriveState.SWITCH_ON_DISABLED,  # 12
    (DriveState.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): DriveState.OPERATION_ENABLED,  # 16
}


def next_state(state: DriveState, controlword: int, prev_controlword: int) -> DriveState:
    """The device-side CiA 402 transition for one cycle.

    ``controlword`` is the current 0x6040, ``prev_controlword`` the one of the previous cycle
    (needed for the fault-reset edge). Automatic transitions: NOT_READY_TO_SWITCH_ON ->
    SWITCH_ON_DISABLED (1) and FAULT_REACTION_ACTIVE -> FAULT (14) happen on the next call
    whatever the controlword. FAULT -> SWITCH_ON_DISABLED (15) only on a rising edge of bit 7.
    Entering FAULT_REACTION_ACTIVE (13) is the drive's own decision, not a command.
    Commands that are not allowed in a state leave it unchanged.
    """
    if state is DriveState.NOT_READY_TO_SWITCH_ON:
        return DriveState.SWITCH_ON_DISABLED
    if state is DriveState.FAULT_REACTION_ACTIVE:
        return DriveState.FAULT
    if state is DriveState.FAULT or state is DriveState.UNKNOWN:
        rising = bool(controlword & CW_FAULT_RESET) and not prev_controlword & CW_FAULT_RESET
        return DriveState.SWITCH_ON_DISABLED if rising else state
    command = _low_command(controlword)
    if command is None:
        return state
    return _TRANSITIONS.get((state, command), state)
