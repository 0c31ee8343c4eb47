"""The phases of a trial's cycle and the one table of their transitions (the phase machine
that :class:`control.loop.ControlLoop` runs; docs/ARCHITECTURE.md has it as a table)."""

from __future__ import annotations

from enum import Enum


class LoopPhase(Enum):
    """The phases of a trial's cycle."""

    HANDOVER = "handover"  #: from bring-up: zero torque until both drives have reported
    SEARCH = "search"  #: following the search profile, watching for the rising edge
    LOCATE = "locate"  #: area search: on along the search to the falling edge (the chord)
    CROSS = "cross"  #: area search: the short move across the pass (side of the chord)
    RETURN = "return"  #: streaming the return to the coin estimate
    SETTLE = "settle"  #: holding at the end of the return or the search until at rest
    BRAKE = "brake"  #: a controlled stop: braking to rest
    STOP = "stop"  #: the trial ended (the loop exits)


class Event(Enum):
    """What moves the cycle from one phase to the next."""

    FEEDBACK = "feedback"  #: both drives have reported once
    DETECTED = "detected"  #: a rising edge during the search gave a coin estimate
    CHORD_OPEN = "chord open"  #: a rising edge of an area search that locates by the chord
    LOCATED = "located"  #: the edges fixed the coin: the return to the estimate began
    SIDE_UNKNOWN = "side unknown"  #: the chord left both sides of the pass possible
    AT_TARGET = "at target"  #: the reference came to rest (end of search or return)
    SETTLED = "settled"  #: the arm is at rest (SettleWindow)
    BRAKE_OVER = "brake over"  #: control.max_brake_s elapsed while braking
    FAULT = "fault"  #: a controlled-stop reason latched (the arm can be braked)
    HARD_FAULT = "hard fault"  #: a fault after which the controller cannot brake


_P, _E = LoopPhase, Event
#: the one transition table: (phase, event) → next phase; a pair not listed leaves the phase
TRANSITIONS: dict[tuple[LoopPhase, Event], LoopPhase] = {
    (_P.HANDOVER, _E.FEEDBACK): _P.SEARCH,
    (_P.HANDOVER, _E.FAULT): _P.STOP,
    (_P.HANDOVER, _E.HARD_FAULT): _P.STOP,
    (_P.SEARCH, _E.DETECTED): _P.RETURN,
    (_P.SEARCH, _E.CHORD_OPEN): _P.LOCATE,
    (_P.SEARCH, _E.AT_TARGET): _P.SETTLE,
    (_P.SEARCH, _E.FAULT): _P.BRAKE,
    (_P.SEARCH, _E.HARD_FAULT): _P.STOP,
    (_P.LOCATE, _E.LOCATED): _P.RETURN,
    (_P.LOCATE, _E.SIDE_UNKNOWN): _P.CROSS,
    (_P.LOCATE, _E.FAULT): _P.BRAKE,
    (_P.LOCATE, _E.HARD_FAULT): _P.STOP,
    (_P.CROSS, _E.LOCATED): _P.RETURN,
    (_P.CROSS, _E.FAULT): _P.BRAKE,
    (_P.CROSS, _E.HARD_FAULT): _P.STOP,
    (_P.RETURN, _E.AT_TARGET): _P.SETTLE,
    (_P.RETURN, _E.FAULT): _P.BRAKE,
    (_P.RETURN, _E.HARD_FAULT): _P.STOP,
    (_P.SETTLE, _E.SETTLED): _P.STOP,
    (_P.SETTLE, _E.FAULT): _P.BRAKE,
    (_P.SETTLE, _E.HARD_FAULT): _P.STOP,
    (_P.BRAKE, _E.SETTLED): _P.STOP,
    (_P.BRAKE, _E.BRAKE_OVER): _P.STOP,
    (_P.BRAKE, _E.HARD_FAULT): _P.STOP,
}


def next_phase(phase: LoopPhase, event: Event) -> LoopPhase:
    """The phase after ``event`` in ``phase`` (:data:`TRANSITIONS`; unchanged when not listed)."""
    return TRANSITIONS.get((phase, event), phase)
