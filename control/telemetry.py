"""What the 1 kHz loop tells the outside world, without ever waiting for it.

The controller calls a :class:`TelemetrySink` from inside its cycle. Every method must return
immediately (enqueue and go: never block, never raise); an implementation that cannot keep up
drops and counts. ``tools.recording.recorder.McapRecorder`` writes MCAP (and feeds the live view);
:class:`NullSink` discards.

All timestamps are integer nanoseconds on the *bus clock*: the controller's SYNC count times
the period (``cycle * period_ns``), which is also the simulator's clock, so logs of the
controller and the simulator line up exactly.
"""

from __future__ import annotations

from enum import Enum
from typing import NamedTuple, Protocol


class LogLevel(Enum):
    """Severity of an event (values match foxglove.Log's level enum)."""

    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class CycleRecord(NamedTuple):
    """The state of one control cycle: joint space, task space, reference and actual.

    An immutable typed record built once per cycle (one allocation; a ``NamedTuple`` because
    building it costs ~0.6 µs where a frozen dataclass of 19 fields costs ~4 µs). Joint 1 is
    the shoulder, joint 2 the elbow; x, y are base-frame task coordinates.
    """

    ts_ns: int
    q1_rad: float
    q2_rad: float
    dq1_rad_s: float
    dq2_rad_s: float
    tau1_cmd_nm: float
    tau2_cmd_nm: float
    tau1_meas_nm: float
    tau2_meas_nm: float
    x_ref_m: float
    y_ref_m: float
    x_act_m: float
    y_act_m: float
    vx_ref_mps: float
    vy_ref_mps: float
    vx_act_mps: float
    vy_act_mps: float
    s_ref_m: float
    phase: str


XY = tuple[float, float]


class LocateRecord(NamedTuple):
    """An area search's localisation (planner.chord_locate), once at the chord's fix and
    once after the cross move's edge: positions (x, y) [m] in the base frame."""

    #: "return" (the fix is final), "cross" (the cross move follows), "crossed" (its edge)
    step: str
    rising_m: XY
    falling_m: XY
    candidates_m: tuple[XY, XY]
    feasible: tuple[bool, bool]
    estimate_m: XY
    #: the coin's distance from the chord's line and the chord's length [m]
    offset_m: float
    chord_m: float
    cross_start_m: XY
    cross_end_m: XY
    #: the cross line's first edge (None before it) and whether it was a rising one
    cross_edge_m: XY | None
    cross_rising: bool


class TelemetrySink(Protocol):
    """Receiver of the controller's telemetry. Methods are called from the cycle: O(1), no I/O."""

    def can_frame(self, ts_ns: int, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        """One raw CAN frame the controller sent (is_rx False) or received (is_rx True).

        Error and remote frames carry SocketCAN's flag bits in ``arbitration_id``
        (``CAN_ERR_FLAG`` 0x20000000, ``CAN_RTR_FLAG`` 0x40000000: drivers.can_errors)."""

    def cycle(self, rec: CycleRecord) -> None:
        """The state of one control cycle."""

    def segments(self, ts_ns: int, phase: str, segments: list[dict[str, float]]) -> None:
        """Planner segments now in force (search at start, return at the hand-over)."""

    def sensor_edge(self, ts_ns: int, active: bool, device_time_us: int, s_ref_m: float) -> None:
        """A rising or falling edge of the proximity sensor."""

    def locate(self, ts_ns: int, rec: LocateRecord) -> None:
        """An area search's edges, chord and estimate (LOCATE/CROSS)."""

    def event(self, ts_ns: int, level: LogLevel, text: str) -> None:
        """A bring-up step, a state change, a fault or a stop, in one human-readable line."""

    def summary(self, ts_ns: int, result: dict[str, object]) -> None:
        """The trial summary (the same fields as ``seeker trial --json``)."""


class NullSink:
    """A sink that discards everything (the default)."""

    def can_frame(self, ts_ns: int, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        return None

    def cycle(self, rec: CycleRecord) -> None:
        return None

    def segments(self, ts_ns: int, phase: str, segments: list[dict[str, float]]) -> None:
        return None

    def sensor_edge(self, ts_ns: int, active: bool, device_time_us: int, s_ref_m: float) -> None:
        return None

    def locate(self, ts_ns: int, rec: LocateRecord) -> None:
        return None

    def event(self, ts_ns: int, level: LogLevel, text: str) -> None:
        return None

    def summary(self, ts_ns: int, result: dict[str, object]) -> None:
        return None
