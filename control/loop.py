"""The 1 kHz control cycle as a phase machine: SYNC → feedback → reference → torque RPDOs.

Each cycle k:

1. pacing (:mod:`control.pacing`): ``REALTIME`` waits for the absolute deadline
   t0 + k·period on ``time.monotonic_ns`` (sleep, then spin the last stretch); ``LOCKSTEP``
   goes at once;
2. SYNC (COB-ID ``control.sync_cob_id``, no data);
3. feedback (:mod:`control.feedback`): frames until both drives' motion TPDOs of this SYNC
   are in (or the collection deadline passes); status TPDOs, sensor edges, EMCY and
   heartbeats are handled as they come; then the comms checks (watchdog, heartbeats);
4. the phase's step (below): the reference (:mod:`control.reference`), the state predicted
   over the actuation delay, the computed torque (:mod:`control.computed_torque`), the state
   checks (:mod:`control.safety`), and the phase's own work (detection, at rest, brake);
5. torque RPDOs (per mille of rated torque), then the cycle's telemetry.

The phases (:class:`LoopPhase`) and their transitions (:data:`TRANSITIONS`, the one table;
docs/ARCHITECTURE.md has it as a table)::

    HANDOVER  feedback -> SEARCH; fault -> STOP
    SEARCH    detected -> RETURN; chord open -> LOCATE; at target (end of the search) ->
              SETTLE; fault -> BRAKE
    LOCATE    located -> RETURN; side unknown -> CROSS; fault -> BRAKE
    CROSS     located -> RETURN; fault -> BRAKE
    RETURN    at target -> SETTLE; fault -> BRAKE
    SETTLE    settled -> STOP; fault -> BRAKE
    BRAKE     settled or brake over -> STOP
    any       hard fault (or any fault when nothing can brake) -> STOP

HANDOVER (from bring-up): zero torque and no trial clock until both drives have reported
once. SEARCH follows the search profile and turns a rising edge into a coin estimate (a
line search), or, in an area search that locates by the chord (a ChordLocator), opens the
chord: LOCATE stays on the search profile to the falling edge, then fixes the coin from both
edges (planner.chord_locate) and either returns to it or, when either side of the pass is
possible, runs CROSS: one short move across the pass whose first edge gives the coordinate
across (the approach's edges do not count; a cross line without an edge returns to the
better candidate). RETURN streams the return to the estimate. SETTLE holds until at rest:
over the coin (sensor on) -> COMPLETED_FOUND, else NOT_FOUND; a dry run
(:mod:`control.actuator`) -> DRY_RUN. BRAKE is a controlled stop (the reference brakes to
rest). STOP ends the loop. Within one cycle the phase's own event comes first,
then faults, then at rest.

Nothing in the cycle raises or formats text: faults latch a :class:`~control.safety.StopReason`
in the safety monitor; the one-line description is made afterwards. The cycle records its
compute time and its lateness in preallocated arrays, and hands every frame and cycle to the
telemetry sink (which must not block). Timestamps given to the sink are integer nanoseconds
on the bus clock: ``cycle * period_ns``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum

import can
import numpy as np

from control.actuator import Actuator, TorqueActuator
from control.bus_watch import BusWatch
from control.computed_torque import ComputedTorque, CtStatus
from control.feedback import Feedback, torque_codecs
from control.pacing import Pacing, RealtimeContext, wait_for_deadline
from control.reference import Phase, ReferenceStreamer
from control.safety import SafetyMonitor, StopReason
from control.settle import SettleWindow
from control.telemetry import CycleRecord, LocateRecord, LogLevel, NullSink, TelemetrySink
from drivers.config import SeekerConfig
from drivers.link import link_failure
from drivers.robot import Robot
from drivers.units import DriveUnits
from planner.chord_locate import ChordFix, ChordLocator, LocateStep, search_extension_m

__all__ = [
    "DRY_RUN_NOTE",
    "TRANSITIONS",
    "ControlLoop",
    "Event",
    "LoopOutcome",
    "LoopPhase",
    "Pacing",
    "detect_latency_s",
    "next_phase",
    "wait_for_deadline",
]


def detect_latency_s(cfg: SeekerConfig) -> float:
    """Latency [s] from the sensor's physical crossing to the feedback sample the loop pairs
    its edge with: ``control.detect_latency_s``, or when that is negative (the default) the
    sensor's switching delay plus half a control period (see ControlConfig)."""
    c = cfg.control
    if c.detect_latency_s >= 0.0:
        return c.detect_latency_s
    return cfg.sensor.switching_delay_s + 0.5 * c.period_ns / 1e9


#: the dry run's label in the log (events, and the meaning of the recorded torques)
DRY_RUN_NOTE = (
    "dry run: the drives stay disabled and every torque RPDO carries 0; the commanded torques "
    "recorded (/joint_states torque_cmd_nm) are what the controller would have sent at the "
    "measured state of an arm that does not move"
)


_SINGULAR = int(CtStatus.SINGULAR)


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


@dataclass
class LoopOutcome:
    """What the loop measured (arrays are trimmed to ``cycles``)."""

    reason: StopReason
    message: str
    cycles: int
    detect_cycle: int  #: cycle of the rising edge, -1 when none
    settle_cycle: int  #: first cycle of the final at-rest window, -1 when none
    coin_estimate_m: float
    handover_sva: tuple[float, float, float]
    return_duration_s: float
    max_tracking_error_m: float
    deadline_misses: int
    bad_frames: int
    final_x_m: tuple[float, float]
    final_q_rad: tuple[float, float]
    #: per cycle: feedback complete -> torques ready to send [ns]
    compute_ns: np.ndarray
    #: per cycle (realtime): SYNC sent minus its deadline [ns]; 0 in lockstep
    lateness_ns: np.ndarray
    rt_features: tuple[str, ...]
    #: wall-clock duration of the cycles [s]
    wall_s: float
    #: control period [s]
    period_s: float

    @property
    def simulated_per_wall(self) -> float:
        """Bus-clock seconds per wall-clock second of the loop."""
        return self.cycles * self.period_s / self.wall_s if self.wall_s > 0 else 0.0

    def stats_us(self) -> dict[str, float]:
        """Compute time and lateness statistics [µs]."""
        c = self.compute_ns / 1e3
        lat = self.lateness_ns / 1e3
        if len(c) == 0:
            return {}
        return {
            "compute_median_us": float(np.median(c)),
            "compute_p99_us": float(np.percentile(c, 99)),
            "compute_max_us": float(np.max(c)),
            "lateness_p50_us": float(np.median(lat)),
            "lateness_p99_us": float(np.percentile(lat, 99)),
            "lateness_p999_us": float(np.percentile(lat, 99.9)),
            "lateness_max_us": float(np.max(lat)),
        }


class ControlLoop:
    """One trial's cycle over an opened, brought-up bus.

    Args:
        cfg: the configuration (drives, sensor, control).
        robot: the controller's arm model (the measured tool position at an edge).
        bus: the python-can bus (nobody else may read it while the loop runs).
        reference: the reference streamer (profile, path, return).
        controller: the computed-torque law.
        safety: the safety monitor (limits already set).
        sink: telemetry (non-blocking).
        pacing: REALTIME or LOCKSTEP.
        actuator: what the torques do (:mod:`control.actuator`): the real drives (default),
            or a dry run that sends zero torque and records what it would have commanded.
        chord: an area search's chord locator (planner.chord_locate): a rising edge opens
            LOCATE instead of the return (needs the reference's straight streamer).
    """

    def __init__(
        self,
        cfg: SeekerConfig,
        robot: Robot,
        bus: can.BusABC,
        reference: ReferenceStreamer,
        controller: ComputedTorque,
        safety: SafetyMonitor,
        sink: TelemetrySink | None = None,
        pacing: Pacing = Pacing.LOCKSTEP,
        actuator: Actuator | None = None,
        chord: ChordLocator | None = None,
    ) -> None:
        self.cfg = cfg
        #: an area search that locates the coin by the chord (LOCATE, CROSS), else None
        self.chord = chord
        self.robot = robot
        self.bus = bus
        self.reference = reference
        self.ct = controller
        self.safety = safety
        self.sink: TelemetrySink = sink if sink is not None else NullSink()
        self.pacing = pacing
        self.actuator: Actuator = actuator if actuator is not None else TorqueActuator()
        #: the arm moves under the torques: track it, and brake it on a controlled stop
        self._moves = self.actuator.enables_drives
        self.stop_requested = False
        self._rt: RealtimeContext | None = None
        c = cfg.control
        self.period_ns = c.period_ns
        self.period_s = c.period_ns / 1e9
        self._brake_cycles = math.ceil(c.max_brake_s * 1e9 / c.period_ns)
        self.max_cycles = safety.limits.max_cycles + 1 + self._brake_cycles
        self.fb = Feedback(
            cfg,
            bus,
            safety,
            self.sink,
            reference.sva,
            pacing is Pacing.LOCKSTEP,
            expect_enabled=self._moves,
        )
        self._init_send(cfg)
        self._init_cycle_state(cfg)

    def _init_send(self, cfg: SeekerConfig) -> None:
        """The preallocated SYNC and torque messages."""
        self._torque = torque_codecs(cfg)
        self._units = (DriveUnits(cfg.drives[0]), DriveUnits(cfg.drives[1]))
        self._sync_msg = can.Message(
            arbitration_id=cfg.control.sync_cob_id, data=b"", is_extended_id=False
        )
        self._tq_buf = (bytearray(self._torque[0].size), bytearray(self._torque[1].size))
        self._tq_msg = tuple(
            can.Message(arbitration_id=t.cob_id, data=self._tq_buf[i], is_extended_id=False)
            for i, t in enumerate(self._torque)
        )

    def _init_cycle_state(self, cfg: SeekerConfig) -> None:
        """The per-trial state of the phase machine (preallocated)."""
        c = cfg.control
        self.phase = LoopPhase.HANDOVER
        self.compute_ns = np.zeros(self.max_cycles, dtype=np.int64)
        self.lateness_ns = np.zeros(self.max_cycles, dtype=np.int64)
        self._collect_ns = int(c.period_ns * c.realtime_collect_fraction)
        self._spin_ns = c.spin_ns
        self._lead_s = c.delay_compensation_cycles * self.period_s
        self._watch_sensor_hb = cfg.sensor.heartbeat_ms > 0
        self._max_age = self.safety.limits.watchdog_cycles
        #: controlled stops brake at the path's acceleration bound, the return's jerk limit
        self._brake_accel = cfg.path.accel_mps2
        self._brake_jerk = cfg.ret.jerk_mps3
        #: lag [s] from the physical crossing to the feedback sample paired with its edge
        self._edge_lag_s = detect_latency_s(cfg)
        #: the sensor switches off this much farther out than it switches on [m]
        self._hysteresis_m = cfg.sensor.hysteresis_m
        self._on_at_start = False
        self._settle = SettleWindow(c.settle_cycles, c.settle_speed_mps, self.period_s)
        self._reason: StopReason | None = None
        self._misses = 0
        self._max_err = 0.0
        self._detect_cycle = -1
        self._start_cycle = -1
        self._brake_end = 0
        self._false_detection = False
        self._t_start_ns = 0
        #: the chord (LOCATE/CROSS): rising edge (s [m], x, y [m]), falling edge (x, y), fix
        self._s_on = 0.0
        self._p_on = (0.0, 0.0)
        self._fix: ChordFix | None = None
        #: LOCATE went on past the end of the search (search_extension_m)
        self._extended = False
        #: the line: refine the estimate by the falling edge (once), and whether it was
        self._refine = False
        self._refined = False
        self._xy = np.zeros(2)

    @property
    def sensor_on(self) -> bool:
        """The sensor's logical state (set from bring-up: a coin under it at the start)."""
        return self.fb.sensor_on

    @sensor_on.setter
    def sensor_on(self, on: bool) -> None:
        self.fb.sensor_on = on

    @property
    def bus_watch(self) -> BusWatch:
        """The screen of received frames (error, remote, foreign, own)."""
        return self.fb.bus_watch

    @property
    def bad_frames(self) -> int:
        return self.fb.bad_frames

    # ------------------------------------------------------------------ sending

    def _send(self, msg: can.Message, cycle: int, ts_ns: int) -> bool:
        try:
            self.bus.send(msg)
        except (can.CanError, OSError, ValueError):
            self.safety.trip(StopReason.BUS_ERROR, cycle)
            return False
        self.fb.bus_watch.sent(msg)
        self.sink.can_frame(ts_ns, msg.arbitration_id, bytes(msg.data), False)
        return True

    def _send_torques(self, t0_nm: float, t1_nm: float, cycle: int, ts_ns: int) -> None:
        for i, tau in enumerate((t0_nm, t1_nm)):
            pm = self._units[i].target_permille(tau)
            self._torque[i].layout.pack_into(self._tq_buf[i], 0, pm)
            self._send(self._tq_msg[i], cycle, ts_ns)

    # ------------------------------------------------------------------ the loop

    def run(self) -> LoopOutcome:
        """Run cycles until the trial ends; returns the outcome (never raises for faults).
        Inside :meth:`realtime` when that was entered, else in a realtime context of its own."""
        if self._rt is not None:
            return self._run(self._rt.features)
        with self.realtime():
            assert self._rt is not None
            return self._run(self._rt.features)

    @contextlib.contextmanager
    def realtime(self) -> Iterator[None]:
        """The trial's real-time measures (:class:`~control.pacing.RealtimeContext`: GC
        collected and frozen, memory locked, priority, CPU). Enter it before bring-up enables
        the drives, so that its slow set-up (a full collection, locking every page) never
        leaves enabled drives without SYNC for their communication timeout."""
        c = self.cfg.control
        with RealtimeContext(c.rt_priority, c.lock_memory, c.cpu) as rt:
            self._rt = rt
            try:
                yield
            finally:
                self._rt = None

    def _begin(self) -> int:
        """Before the first SYNC: drain bring-up's frames, start the safety clocks, log the
        start. Returns the first deadline [monotonic ns]."""
        self.fb.drain_stale()
        t0_ns = time.monotonic_ns() + self.period_ns
        self.safety.reset(0, t0_ns)
        #: the coin is under the sensor from the start: no rising edge will tell where it
        #: is, the falling edge will (SEARCH goes on until the sensor switches off)
        self._on_at_start = self.fb.sensor_on
        ref = self.reference
        self.sink.segments(0, Phase.SEARCH.value, [s.to_dict() for s in ref.profile.segments])
        self.sink.event(
            0,
            LogLevel.INFO,
            f"trial started: {self.pacing.value} pacing, policy {ref.profile.policy}",
        )
        if self.actuator.dry_run:
            self.sink.event(0, LogLevel.WARNING, DRY_RUN_NOTE)
        return t0_ns

    def _run(self, rt_features: list[str]) -> LoopOutcome:
        wall_start = time.monotonic()
        deadline = self._begin()
        period_ns = self.period_ns
        realtime = self.pacing is Pacing.REALTIME
        cycle = 0
        while cycle < self.max_cycles:
            ts_ns = cycle * period_ns
            if realtime:
                deadline, self.lateness_ns[cycle], skipped = wait_for_deadline(
                    deadline, self._spin_ns, period_ns
                )
                self._misses += skipped  # fell behind: re-anchored, the missed ones counted
            if not self._send(self._sync_msg, cycle, ts_ns):
                break
            self.fb.collect(cycle, ts_ns, deadline + self._collect_ns)
            self._t_start_ns = time.perf_counter_ns()
            if self.stop_requested:
                self.safety.trip(StopReason.INTERRUPTED, cycle)
            self.safety.check_comms(cycle, time.monotonic_ns(), self._watch_sensor_hb)
            if self.phase is LoopPhase.HANDOVER:
                self._handover(cycle, ts_ns)
                if self.phase is LoopPhase.STOP:
                    break  # a fault before the trial began
                if self.phase is LoopPhase.HANDOVER:
                    cycle += 1
                    deadline += period_ns
                    continue
            self._step(cycle, ts_ns)
            if realtime and time.monotonic_ns() > deadline + period_ns:
                self._misses += 1
            cycle += 1
            deadline += period_ns
            if self.phase is LoopPhase.STOP:
                break
        return self._finish(cycle, wall_start, rt_features)

    def _move(self, event: Event, cycle: int, ts_ns: int) -> None:
        """Apply ``event`` (:func:`next_phase`) and run the entry action of the new phase."""
        new = next_phase(self.phase, event)
        if new is self.phase:
            return
        self.phase = new
        if new is LoopPhase.SEARCH:
            self._start_cycle = cycle
        elif new is LoopPhase.RETURN:
            if self._detect_cycle < 0:  # an area search's chord opened at its rising edge
                self._detect_cycle = cycle
            self.sink.segments(ts_ns, Phase.RETURN.value, [])
        elif new is LoopPhase.BRAKE:
            self.reference.brake(self._brake_accel, self._brake_jerk)
            self._brake_end = cycle + self._brake_cycles
            self._settle.reset()
            reason = self.safety.reason
            assert reason is not None
            self.sink.event(ts_ns, LogLevel.WARNING, f"controlled stop: {reason.value}")

    # ------------------------------------------------------------------ the phases

    def _handover(self, cycle: int, ts_ns: int) -> None:
        """HANDOVER: no torque and no trial clock before both drives have reported once."""
        if self.fb.seen[0] and self.fb.seen[1]:
            self._move(Event.FEEDBACK, cycle, ts_ns)
            return
        if self.safety.reason is not None:
            self._reason = self.safety.reason
            self._move(Event.FAULT, cycle, ts_ns)
            return
        self._send_torques(0.0, 0.0, cycle, ts_ns)
        self.compute_ns[cycle] = time.perf_counter_ns() - self._t_start_ns

    def _step(self, cycle: int, ts_ns: int) -> None:
        """One cycle of SEARCH, RETURN, SETTLE or BRAKE: control, the phase's own work, the
        transitions, the torques and the record."""
        ref_phase = self._control(cycle)
        phase = self.phase
        if phase is LoopPhase.SEARCH:
            self._search(cycle, ts_ns, ref_phase)
        elif phase is LoopPhase.LOCATE:
            self._locate(cycle, ts_ns, ref_phase)
        elif phase is LoopPhase.CROSS:
            self._cross(cycle, ts_ns, ref_phase)
        elif phase is LoopPhase.RETURN:
            self._return(cycle, ts_ns, ref_phase)
        self.fb.edge_pending = self.fb.fall_pending = False  # edges count in the search only
        ct = self.ct
        settled = self._settle.update(cycle, ct.tool_x_m, ct.tool_y_m, ref_phase is Phase.HOLD)
        self._ends(cycle, ts_ns, settled)
        if self.phase is LoopPhase.STOP:  # zero once stopping
            t0 = t1 = 0.0
        else:
            t0 = ct.tau0_nm
            t1 = ct.tau1_nm
        # compute time: feedback in -> torques ready (the two RPDO sends are bus I/O)
        self.compute_ns[cycle] = time.perf_counter_ns() - self._t_start_ns
        act = self.actuator
        self._send_torques(act.sent_nm(t0), act.sent_nm(t1), cycle, ts_ns)
        self._record(ts_ns, t0, t1, ref_phase)  # commanded (a dry run: would have been)

    def _search(self, cycle: int, ts_ns: int, ref_phase: Phase) -> None:
        """SEARCH: a rising edge becomes the coin estimate (its point plus the sensing
        offset); with the coin under the sensor from the start, the falling edge does (its
        point minus the offset and the sensor's hysteresis). The end of the profile settles."""
        fb = self.fb
        if ref_phase is Phase.HOLD:
            self._move(Event.AT_TARGET, cycle, ts_ns)
        elif self._on_at_start:
            if fb.fall_pending:
                # the reference takes "detection point + offset": hand it the point that
                # puts its estimate at the falling edge minus the offset and the hysteresis
                offset = self.reference.detect_offset_m
                estimate = self._edge_s(fb.fall_sync) - offset - self._hysteresis_m
                # the coin lies on the search interval, which starts at s = 0
                if self.reference.detect(max(estimate, 0.0) - offset):
                    self._move(Event.DETECTED, cycle, ts_ns)
        elif fb.edge_pending and self.chord is not None:
            self._s_on = self._edge_s(fb.edge_sync)
            self._p_on = self._edge_xy(fb.edge_sync)
            self._detect_cycle = cycle
            self._move(Event.CHORD_OPEN, cycle, ts_ns)
        elif fb.edge_pending:
            s_on = self._edge_s(fb.edge_sync)
            if self.reference.detect(s_on):
                self._s_on = s_on
                self._refine = not self.reference.straight_active
                self._move(Event.DETECTED, cycle, ts_ns)

    def _return(self, cycle: int, ts_ns: int, ref_phase: Phase) -> None:
        """RETURN: at target -> SETTLE. On the line, a falling edge while the return still
        moves on past the coin gives the estimate from both edges, (s_on + s_off)/2 − h/2
        (the sensing radius drops out), taken when it does not make the return longer."""
        if ref_phase is Phase.HOLD:
            self._move(Event.AT_TARGET, cycle, ts_ns)
        elif self._refine and self.fb.fall_pending:
            self._refine = False
            s_off = self._edge_s(self.fb.fall_sync)
            both = 0.5 * (self._s_on + s_off) - 0.5 * self._hysteresis_m
            if self.reference.retarget(both):
                self._refined = True

    def _locate(self, cycle: int, ts_ns: int, ref_phase: Phase) -> None:
        """LOCATE: on along the search profile to the falling edge; then the fix from both
        edges (at the end of the search without one: the fix from where it ended) and the
        return to it, or the cross move when either side of the pass is possible."""
        chord = self.chord
        if chord is None:
            return
        fb = self.fb
        ref = self.reference
        if fb.fall_pending:
            p_off = self._edge_xy(fb.fall_sync)
        elif ref_phase is Phase.HOLD and not self._extended:
            # the search came to rest with the coin still seen: on along its end tangent,
            # watching for the falling edge (planner.chord_locate.search_extension_m)
            self._extended = True
            goal = search_extension_m(ref.path, float(ref.sva[0]), chord.r_m, chord.h_m)
            ref.start_cross(goal, (0.0, 0.0), goal)
            return
        elif ref_phase is Phase.HOLD:  # no falling edge at all: the fix from here
            p_off = (float(self.ct.tool_x_m), float(self.ct.tool_y_m))
        else:
            return
        fix = chord.resolve(self._s_on, self._p_on, p_off)
        self._fix = fix
        self.sink.locate(ts_ns, self._locate_record(fix, fix.step.value))
        if fix.step is LocateStep.CROSS and self.reference.start_cross(
            fix.cross_start_m, fix.cross_velocity_mps, fix.cross_end_m
        ):
            self._move(Event.SIDE_UNKNOWN, cycle, ts_ns)
        else:
            self._return_to(fix.estimate_m, cycle, ts_ns)

    def _cross(self, cycle: int, ts_ns: int, ref_phase: Phase) -> None:
        """CROSS: the first edge on the cross line gives the coordinate across the pass (the
        approach's edges do not count); a line that ends without an edge returns to the fix's
        better candidate."""
        fix = self._fix
        ref = self.reference
        if fix is None:
            return
        fb = self.fb
        if ref.cross_line_active and (fb.edge_pending or fb.fall_pending):
            rising = fb.edge_pending
            p_edge = self._edge_xy(fb.edge_sync if rising else fb.fall_sync)
            chord = self.chord
            assert chord is not None
            est = fix.cross_estimate_m(p_edge, rising, chord.r_m, chord.h_m)
            self.sink.locate(ts_ns, self._locate_record(fix, "crossed", est, p_edge, rising))
            self._return_to(est, cycle, ts_ns)
        elif ref_phase is Phase.HOLD:
            self.sink.event(
                ts_ns, LogLevel.WARNING, "cross move: no edge on the line; the better candidate"
            )
            self._return_to(fix.estimate_m, cycle, ts_ns)

    def _return_to(self, est: tuple[float, float], cycle: int, ts_ns: int) -> None:
        ref = self.reference
        if ref.return_to(est[0], est[1]):
            ref.coin_estimate_xy_m[0], ref.coin_estimate_xy_m[1] = est
            self._move(Event.LOCATED, cycle, ts_ns)

    def _locate_record(
        self,
        fix: ChordFix,
        step: str,
        estimate: tuple[float, float] | None = None,
        cross_edge: tuple[float, float] | None = None,
        cross_rising: bool = False,
    ) -> LocateRecord:
        return LocateRecord(
            step,
            fix.rising_m,
            fix.falling_m,
            fix.candidates_m,
            fix.feasible,
            fix.estimate_m if estimate is None else estimate,
            fix.offset_m,
            fix.chord_m,
            fix.cross_start_m,
            fix.cross_end_m,
            cross_edge,
            cross_rising,
        )

    def _edge_xy(self, edge_sync: int) -> tuple[float, float]:
        """The tool's position (x, y) [m] at an edge paired with motion sample ``edge_sync``:
        the measured position taken back by the lag (as :meth:`_edge_s`) along the
        reference's task-space velocity and acceleration."""
        fb = self.fb
        ref = self.reference
        xm, ym = self.robot.tool_position((fb.q_rad[0], fb.q_rad[1]))
        lag_s = max(fb.sample_sync[0] - edge_sync, 0) * self.period_s + self._edge_lag_s
        vx, vy = float(ref.v_mps[0]), float(ref.v_mps[1])
        ax, ay = float(ref.a_mps2[0]), float(ref.a_mps2[1])
        half = 0.5 * lag_s * lag_s
        return float(xm) - vx * lag_s + ax * half, float(ym) - vy * lag_s + ay * half

    def _edge_s(self, edge_sync: int) -> float:
        """The tool's path coordinate [m] at an edge paired with motion sample ``edge_sync``.

        The measured (not predicted) tool position, taken back to the SYNC whose frames
        carried the edge and then by the sensor's own lag, back along the reference:
        s(t - lag) = s - v·lag + a·lag²/2."""
        ref = self.reference
        fb = self.fb
        xm, ym = self.robot.tool_position((fb.q_rad[0], fb.q_rad[1]))
        s_meas = ref.path_coordinate(xm, ym)
        lag_s = max(fb.sample_sync[0] - edge_sync, 0) * self.period_s
        lag_s += self._edge_lag_s
        return s_meas - lag_s * (float(ref.sva[1]) - 0.5 * float(ref.sva[2]) * lag_s)

    def _ends(self, cycle: int, ts_ns: int, settled: bool) -> None:
        """Faults, at rest and the brake's end, in this order of precedence."""
        safety = self.safety
        if safety.hard_fault or (safety.reason is not None and not self._moves):
            self._reason = safety.reason  # a dry run cannot brake: nothing moves
            self._move(Event.HARD_FAULT, cycle, ts_ns)
        elif self.phase is LoopPhase.BRAKE:
            if settled or cycle >= self._brake_end:
                self._reason = safety.reason
                self._move(Event.SETTLED if settled else Event.BRAKE_OVER, cycle, ts_ns)
        elif safety.reason is not None:
            self._move(Event.FAULT, cycle, ts_ns)
        elif settled:
            self._reason = self._at_rest_reason()
            self._move(Event.SETTLED, cycle, ts_ns)

    def _at_rest_reason(self) -> StopReason:
        """SETTLE's end: at rest over the coin, or not found (also after a false detection:
        at rest over the estimate with the sensor off)."""
        ref = self.reference
        if not self._moves:
            return StopReason.DRY_RUN  # the reference ran its course; nothing moved
        if self.fb.sensor_on and not ref.search_finished:
            return StopReason.COMPLETED_FOUND
        self._false_detection = ref.returned
        return StopReason.NOT_FOUND

    # ------------------------------------------------------------------ control

    def _control(self, cycle: int) -> Phase:
        """Reference, prediction, computed torque and the state checks; returns the phase of
        the reference."""
        ref = self.reference
        ct = self.ct
        ref_phase = ref.step((cycle - self._start_cycle) * self.period_s + self._lead_s)
        xr, yr = ref.x_m.tolist()
        vxr, vyr = ref.v_mps.tolist()
        axr, ayr = ref.a_mps2.tolist()
        q0, q1 = self.fb.q_rad
        dq0, dq1 = self.fb.dq_rad_s
        h0, h1 = self._horizons_s(cycle)
        a0, a1 = ct.ddq0_rad_s2, ct.ddq1_rad_s2  # asked for by the last command
        status = ct.update_scalars(
            q0 + dq0 * h0 + 0.5 * a0 * h0 * h0,
            q1 + dq1 * h1 + 0.5 * a1 * h1 * h1,
            dq0 + a0 * h0,
            dq1 + a1 * h1,
            xr,
            yr,
            vxr,
            vyr,
            axr,
            ayr,
        )
        x, y = ct.tool_x_m, ct.tool_y_m
        if status & _SINGULAR:
            self.safety.trip(StopReason.WORKSPACE_LIMIT, cycle, -1, x, y)
        ex = xr - x
        ey = yr - y
        err = math.sqrt(ex * ex + ey * ey)
        if err > self._max_err:
            self._max_err = err
        # a dry run does not move: nothing to track
        self.safety.check_state(cycle, q0, q1, dq0, dq1, x, y, err if self._moves else 0.0)
        return ref_phase

    def _horizons_s(self, cycle: int) -> tuple[float, float]:
        """How far ahead [s] each drive's state is predicted: over the actuation delay, and a
        drive whose TPDO of this SYNC is missing is extrapolated from its older sample."""
        smp = self.fb.sample_sync
        lead_s = self._lead_s
        period_s = self.period_s
        max_age = self._max_age
        return (
            lead_s + min(max(cycle + 1 - smp[0], 0), max_age) * period_s,
            lead_s + min(max(cycle + 1 - smp[1], 0), max_age) * period_s,
        )

    def _record(self, ts_ns: int, t0: float, t1: float, ref_phase: Phase) -> None:
        """The cycle's telemetry (the one call of the sink's cycle())."""
        fb = self.fb
        ref = self.reference
        ct = self.ct
        xr, yr = ref.x_m.tolist()
        vxr, vyr = ref.v_mps.tolist()
        q, dq, tau = fb.q_rad, fb.dq_rad_s, fb.tau_meas_nm
        self.sink.cycle(
            CycleRecord(
                ts_ns,
                q[0],
                q[1],
                dq[0],
                dq[1],
                t0,
                t1,
                tau[0],
                tau[1],
                xr,
                yr,
                ct.tool_x_m,
                ct.tool_y_m,
                vxr,
                vyr,
                ct.tool_vx_mps,
                ct.tool_vy_mps,
                float(ref.sva[0]),
                ref_phase.value,
            )
        )

    # ------------------------------------------------------------------ the end

    def _finish(self, cycle: int, wall_start: float, rt_features: list[str]) -> LoopOutcome:
        """The stop reason (a broken-off cycle, a timeout), its line, and the outcome."""
        safety = self.safety
        reason = self._reason
        if reason is None:
            if safety.reason is not None:  # broke off mid-cycle: a send failed (bus error)
                reason = safety.reason
            else:
                reason = StopReason.TIMEOUT
                safety.trip(reason, cycle, -1, float(cycle))
        start = max(self._start_cycle, 0)
        settle_start = self._settle.start_cycle
        if safety.reason is None:
            safety.trip(reason, cycle, -1, 1.0 if self._false_detection else 0.0)
            safety.cycle_at_stop = settle_start - start if settle_start >= 0 else cycle
        self.phase = LoopPhase.STOP
        message = safety.describe(self.period_ns)
        failure = link_failure(self.bus)
        if reason is StopReason.BUS_ERROR and failure:  # say what failed
            message = f"{message}: {failure}"
        self.sink.event(
            cycle * self.period_ns,
            LogLevel.INFO if reason.completed else LogLevel.ERROR,
            f"stop: {message}",
        )
        return self._outcome(reason, message, cycle, wall_start, rt_features)

    def _outcome(
        self,
        reason: StopReason,
        message: str,
        cycle: int,
        wall_start: float,
        rt_features: list[str],
    ) -> LoopOutcome:
        ref = self.reference
        ct = self.ct
        start = self._start_cycle
        return LoopOutcome(
            reason=reason,
            message=message,
            cycles=cycle,
            detect_cycle=self._detect_cycle - start if self._detect_cycle >= 0 else -1,
            settle_cycle=self._settle.start_cycle - start if reason.completed else -1,
            coin_estimate_m=ref.coin_estimate_m,
            handover_sva=ref.handover_sva,
            return_duration_s=float(getattr(ref.returner, "duration_s", math.nan)),
            max_tracking_error_m=self._max_err,
            deadline_misses=self._misses,
            bad_frames=self.fb.bad_frames,
            final_x_m=(float(ct.x_m[0]), float(ct.x_m[1])),
            final_q_rad=(self.fb.q_rad[0], self.fb.q_rad[1]),
            compute_ns=self.compute_ns[:cycle].copy(),
            lateness_ns=self.lateness_ns[:cycle].copy(),
            rt_features=tuple(rt_features),
            wall_s=time.monotonic() - wall_start,
            period_s=self.period_s,
        )

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        """A context in which SIGINT/SIGTERM request a controlled stop instead of raising.

        Only in the main thread of a process that does not ignore SIGINT (the CLI's own):
        elsewhere (a Dask worker's thread, a campaign's worker process) it changes nothing
        and whoever owns the process decides when the trial stops."""
        import signal
        import threading

        if (
            threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        ):
            yield
            return

        def handler(signum: int, frame: object) -> None:
            self.stop_requested = True

        old_int = signal.signal(signal.SIGINT, handler)
        old_term = signal.signal(signal.SIGTERM, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
