"""CiA 402 state machine: statusword/controlword tables and the device transition table."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from drivers.cia402 import (
    Command,
    DriveState,
    Obj,
    OperationMode,
    command_from_controlword,
    controlword_for,
    next_state,
    state_from_statusword,
    statusword_for,
)

REAL_STATES = [s for s in DriveState if s is not DriveState.UNKNOWN]


def test_statusword_round_trip_for_every_state_and_flag() -> None:
    for state in REAL_STATES:
        for voltage in (False, True):
            for remote in (False, True):
                for reached in (False, True):
                    for warning in (False, True):
                        sw = statusword_for(
                            state,
                            voltage_enabled=voltage,
                            remote=remote,
                            target_reached=reached,
                            warning=warning,
                        )
                        assert state_from_statusword(sw) is state
                        assert bool(sw & 0x10) is voltage
                        assert bool(sw & 0x200) is remote
                        assert bool(sw & 0x400) is reached
                        assert bool(sw & 0x80) is warning


def test_known_statusword_values_from_drive_manuals() -> None:
    assert state_from_statusword(0x0250) is DriveState.SWITCH_ON_DISABLED
    assert state_from_statusword(0x0231) is DriveState.READY_TO_SWITCH_ON
    assert state_from_statusword(0x0233) is DriveState.SWITCHED_ON
    assert state_from_statusword(0x0237) is DriveState.OPERATION_ENABLED
    assert state_from_statusword(0x0217) is DriveState.QUICK_STOP_ACTIVE
    assert state_from_statusword(0x0218) is DriveState.FAULT
    assert state_from_statusword(0x021F) is DriveState.FAULT_REACTION_ACTIVE
    assert state_from_statusword(0x0000) is DriveState.NOT_READY_TO_SWITCH_ON
    assert statusword_for(DriveState.OPERATION_ENABLED) == 0x0237


@given(st.integers(0, 0xFFFF))
def test_informational_bits_never_change_the_state(sw: int) -> None:
    info = 0x0E90  # voltage enabled, warning, remote, target reached, internal limit
    assert state_from_statusword(sw | info) is state_from_statusword(sw & ~info)


def test_unknown_pattern() -> None:
    assert state_from_statusword(0x48) is DriveState.UNKNOWN
    assert state_from_statusword(0x01) is DriveState.UNKNOWN


def test_controlword_round_trip() -> None:
    for cmd in Command:
        cw = controlword_for(cmd)
        decoded = command_from_controlword(cw)
        if cmd is Command.DISABLE_OPERATION:
            assert decoded is Command.SWITCH_ON  # same bits; the state gives the meaning
        else:
            assert decoded is cmd
    assert controlword_for(Command.SHUTDOWN) == 0x06
    assert controlword_for(Command.SWITCH_ON) == 0x07
    assert controlword_for(Command.ENABLE_OPERATION) == 0x0F
    assert command_from_controlword(0x1_0000) is None
    assert command_from_controlword(-1) is None


def _drive(state: DriveState, cws: list[int], prev: int = 0) -> DriveState:
    for cw in cws:
        state = next_state(state, cw, prev)
        prev = cw
    return state


def test_bring_up_sequence_reaches_operation_enabled() -> None:
    s = DriveState.NOT_READY_TO_SWITCH_ON
    s = next_state(s, 0, 0)
    assert s is DriveState.SWITCH_ON_DISABLED
    s = next_state(s, 0x06, 0)
    assert s is DriveState.READY_TO_SWITCH_ON
    s = next_state(s, 0x07, 0x06)
    assert s is DriveState.SWITCHED_ON
    s = next_state(s, 0x0F, 0x07)
    assert s is DriveState.OPERATION_ENABLED
    # the same controlword keeps it enabled
    assert next_state(s, 0x0F, 0x0F) is DriveState.OPERATION_ENABLED


def test_enable_directly_from_ready_takes_two_cycles() -> None:
    s = next_state(DriveState.READY_TO_SWITCH_ON, 0x0F, 0x06)
    assert s is DriveState.SWITCHED_ON
    assert next_state(s, 0x0F, 0x0F) is DriveState.OPERATION_ENABLED


def test_transitions_out_of_operation_enabled() -> None:
    op = DriveState.OPERATION_ENABLED
    assert next_state(op, 0x07, 0x0F) is DriveState.SWITCHED_ON  # 5 disable operation
    assert next_state(op, 0x06, 0x0F) is DriveState.READY_TO_SWITCH_ON  # 8
    assert next_state(op, 0x00, 0x0F) is DriveState.SWITCH_ON_DISABLED  # 9
    assert next_state(op, 0x02, 0x0F) is DriveState.QUICK_STOP_ACTIVE  # 11
    qs = DriveState.QUICK_STOP_ACTIVE
    assert next_state(qs, 0x02, 0x02) is qs  # stays while quick stop held
    assert next_state(qs, 0x00, 0x02) is DriveState.SWITCH_ON_DISABLED  # 12
    assert next_state(qs, 0x0F, 0x02) is DriveState.OPERATION_ENABLED  # 16
    assert next_state(qs, 0x06, 0x02) is qs  # shutdown not allowed in quick stop


def test_fault_reset_needs_a_rising_edge() -> None:
    f = DriveState.FAULT
    assert next_state(f, 0x80, 0x80) is f  # held high: no edge
    assert next_state(f, 0x0F, 0x00) is f  # commands are ignored in fault
    assert next_state(f, 0x80, 0x00) is DriveState.SWITCH_ON_DISABLED
    assert next_state(DriveState.FAULT_REACTION_ACTIVE, 0x80, 0) is DriveState.FAULT


@given(st.sampled_from(REAL_STATES), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF))
def test_next_state_is_total_and_only_legal_moves(state: DriveState, cw: int, prev: int) -> None:
    nxt = next_state(state, cw, prev)
    assert isinstance(nxt, DriveState)
    assert nxt is not DriveState.FAULT_REACTION_ACTIVE  # only the drive enters it
    if nxt is DriveState.OPERATION_ENABLED and state is not DriveState.OPERATION_ENABLED:
        assert state in (DriveState.SWITCHED_ON, DriveState.QUICK_STOP_ACTIVE)
        assert cw & 0x0F == 0x0F


def test_enums_have_the_standard_values() -> None:
    assert OperationMode.CYCLIC_SYNC_TORQUE == 10
    assert Obj.TARGET_TORQUE == 0x6071
    assert Obj.IDENTITY == 0x1018
    assert Obj.CONSUMER_HEARTBEAT_TIME == 0x1016
