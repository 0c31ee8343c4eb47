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

The phases (:class:`~control.phases.LoopPhase`) and their transitions
(:data:`~control.phases.TRANSITIONS`, the one table; docs/ARCHITECTURE.md has it as a table)::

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
once. SEARCH follows the search profile and turns a rising edge into a coin estimate, or
in an area search located by the chord opens the chord: LOCATE and CROSS
(:mod:`control.locate`) fix the coin from its edges. RETURN streams the return to the
estimate (on the line, a falling edge on the way refines it). SETTLE holds until at rest:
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

import can
import numpy as np

from control.actuator import DRY_RUN_NOTE, Actuator, TorqueActuator
from control.bus_watch import BusWatch
from control.computed_torque import ComputedTorque, CtStatus
from control.feedback import Feedback, detect_latency_s, torque_codecs
from control.locate import ChordSteps, EdgePoints
from control.outcome import LoopOutcome
from control.pacing import (
    Pacer,
    Pacing,
    RealtimeContext,
    StopRequest,
)
from control.phases import Event, LoopPhase, next_phase
from control.reference import LoopReference, Phase, ReferenceStreamer
from control.safety import SafetyMonitor, StopReason
from control.settle import SettleWindow
from control.telemetry import CycleRecord, LogLevel, NullSink, TelemetrySink
from drivers.config import SeekerConfig
from drivers.foreign import guard_bus
from drivers.link import check_link
from drivers.robot import Robot
from drivers.units import DriveUnits
from planner.chord_locate import ChordLocator

__all__ = ["ControlLoop", "LoopOutcome", "Pacing"]


_SINGULAR = int(CtStatus.SINGULAR)


class ControlLoop:
    """One trial's cycle over an opened, brought-up bus.

    Args:
        cfg: the configuration (drives, sensor, control).
        robot: the controller's arm model (the measured tool position at an edge).
        bus: the python-can bus (nobody else may read it while the loop runs).
        reference: the reference (:class:`~control.reference.LoopReference`): a trial's
            search and return, or a joint-space trajectory.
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
        reference: LoopReference,
        controller: ComputedTorque,
        safety: SafetyMonitor,
        sink: TelemetrySink | None = None,
        pacing: Pacing = Pacing.LOCKSTEP,
        actuator: Actuator | None = None,
        chord: ChordLocator | None = None,
    ) -> None:
        self.cfg = cfg
        self.robot = robot
        #: every frame in and out passes the master's own-frame guard (drivers.foreign)
        self.bus = guard_bus(bus, cfg)
        self.reference = reference
        self.ct = controller
        self.safety = safety
        self.sink: TelemetrySink = sink if sink is not None else NullSink()
        #: sent frames go to the sink (not to a NullSink: nothing to hand over)
        self._log_frames = not isinstance(self.sink, NullSink)
        self.pacing = pacing
        self.actuator: Actuator = actuator if actuator is not None else TorqueActuator()
        #: the arm moves under the torques: track it, and brake it on a controlled stop
        self._moves = self.actuator.enables_drives
        #: Ctrl-C/SIGTERM (control.pacing.StopRequest): a controlled stop at the next cycle
        self.stop = StopRequest()
        self._rt: RealtimeContext | None = None
        c = cfg.control
        self.period_ns = c.period_ns
        self.period_s = c.period_ns / 1e9
        self._brake_cycles = math.ceil(c.max_brake_s * 1e9 / c.period_ns)
        self.max_cycles = safety.limits.max_cycles + 1 + self._brake_cycles
        self.fb = Feedback(
            cfg,
            self.bus,
            safety,
            self.sink,
            reference.sva,
            pacing is Pacing.LOCKSTEP,
            expect_enabled=self._moves,
        )
        self._init_send(cfg)
        self._init_cycle_state(cfg)
        #: where the tool was at an edge; LOCATE and CROSS of an area search by the chord
        self.edges = EdgePoints(robot, self.fb, reference, self.period_s, detect_latency_s(cfg))
        self.chord: ChordSteps | None = None
        if chord is not None:
            if not isinstance(reference, ReferenceStreamer):
                raise TypeError("an area search's chord needs a ReferenceStreamer reference")
            self.chord = ChordSteps(chord, self.edges, self.fb, reference, self.sink)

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
        self.pacer = Pacer(self.pacing, c.period_ns, c.spin_ns, self.max_cycles)
        self._collect_ns = int(c.period_ns * c.realtime_collect_fraction)
        self._lead_s = c.delay_compensation_cycles * self.period_s
        self._watch_sensor_hb = cfg.sensor.heartbeat_ms > 0
        self._max_age = self.safety.limits.watchdog_cycles
        #: controlled stops brake at the path's acceleration bound, the return's jerk limit
        self._brake_accel = cfg.path.accel_mps2
        self._brake_jerk = cfg.ret.jerk_mps3
        #: the sensor switches off this much farther out than it switches on [m]
        self._hysteresis_m = cfg.sensor.hysteresis_m
        self._on_at_start = False
        self._settle = SettleWindow(c.settle_cycles, c.settle_speed_mps, self.period_s)
        self._reason: StopReason | None = None
        self._max_err = 0.0
        self._sum_err2 = 0.0  # [m²] over the cycles that tracked (for the RMS)
        self._err_cycles = 0
        self._detect_cycle = -1
        self._start_cycle = -1
        self._brake_end = 0
        self._false_detection = False
        self._t_start_ns = 0
        #: the line: the rising edge's path coordinate [m]; refine the estimate by the
        #: falling edge (once)
        self._s_on = 0.0
        self._refine = False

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
        if self._log_frames:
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
        with self.realtime() as rt:
            return self._run(rt.features)

    @contextlib.contextmanager
    def realtime(self) -> Iterator[RealtimeContext]:
        """The trial's real-time measures (:class:`~control.pacing.RealtimeContext`: GC
        collected and frozen, memory locked, priority, CPU). Enter it before bring-up enables
        the drives, so that its slow set-up (a full collection, locking every page) never
        leaves enabled drives without SYNC for their communication timeout."""
        c = self.cfg.control
        # a lockstep loop has no deadline for locked pages to protect: mlockall would only
        # cost its set-up (every page of the process made resident, ~80 ms per trial)
        lock = c.lock_memory and self.pacing is Pacing.REALTIME
        with RealtimeContext(c.rt_priority, lock, c.cpu) as self._rt:
            try:
                yield self._rt
            finally:
                self._rt = None

    def _begin(self) -> int:
        """Before the first SYNC: drain bring-up's frames, start the safety clocks, log the
        start. Returns the first deadline [monotonic ns]."""
        self.fb.drain_stale()
        self.bus.arm(None)  # a foreign frame from now on is a controlled stop, not a refusal
        t0_ns = self.pacer.start()
        self.safety.reset(0, t0_ns)
        #: the coin is under the sensor from the start: no rising edge will tell where it
        #: is, the falling edge will (SEARCH goes on until the sensor switches off)
        self._on_at_start = self.fb.sensor_on
        ref = self.reference
        self.sink.segments(0, Phase.SEARCH.value, ref.segment_dicts())
        self.sink.event(
            0, LogLevel.INFO, f"trial started: {self.pacing.value} pacing, policy {ref.label}"
        )
        if self.actuator.dry_run:
            self.sink.event(0, LogLevel.WARNING, DRY_RUN_NOTE)
        return t0_ns

    def _run(self, rt_features: list[str]) -> LoopOutcome:
        wall_start = time.monotonic()
        self._begin()
        period_ns = self.period_ns
        pacer, stop = self.pacer, self.stop
        cycle = 0
        while cycle < self.max_cycles:
            ts_ns = cycle * period_ns
            pacer.wait(cycle)
            if not self._send(self._sync_msg, cycle, ts_ns):
                break
            self.fb.collect(cycle, ts_ns, pacer.deadline_ns + self._collect_ns)
            self._t_start_ns = time.perf_counter_ns()
            if stop.requested:
                self.safety.trip(StopReason.INTERRUPTED, cycle)
            self.safety.check_comms(cycle, time.monotonic_ns(), self._watch_sensor_hb)
            if self.phase is LoopPhase.HANDOVER:
                self._handover(cycle, ts_ns)
                if self.phase is LoopPhase.STOP:
                    break  # a fault before the trial began
                if self.phase is LoopPhase.HANDOVER:
                    cycle += 1
                    pacer.next(count_overrun=False)
                    continue
            self._step(cycle, ts_ns)
            cycle += 1
            pacer.next()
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
        elif self.chord is not None and phase in (LoopPhase.LOCATE, LoopPhase.CROSS):
            tool = (float(self.ct.tool_x_m), float(self.ct.tool_y_m))
            event = self.chord.step(phase is LoopPhase.LOCATE, ts_ns, ref_phase, tool)
            if event is not None:
                self._move(event, cycle, ts_ns)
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
                estimate = self.edges.s(fb.fall_sync) - offset - self._hysteresis_m
                # the coin lies on the search interval, which starts at s = 0
                if self.reference.detect(max(estimate, 0.0) - offset):
                    self._move(Event.DETECTED, cycle, ts_ns)
        elif fb.edge_pending and self.chord is not None:
            self._detect_cycle = cycle
            self._move(self.chord.open(self.edges.s(fb.edge_sync), fb.edge_sync), cycle, ts_ns)
        elif fb.edge_pending:
            s_on = self.edges.s(fb.edge_sync)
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
            s_off = self.edges.s(self.fb.fall_sync)
            both = 0.5 * (self._s_on + s_off) - 0.5 * self._hysteresis_m
            self.reference.retarget(both)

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
        fb = self.fb
        q0, q1 = fb.q_rad
        dq0, dq1 = fb.dq_rad_s
        # how far ahead [s] each drive's state is predicted: over the actuation delay, and a
        # drive whose TPDO of this SYNC is missing is extrapolated from its older sample
        smp0, smp1 = fb.sample_sync
        lead_s, period_s, max_age = self._lead_s, self.period_s, self._max_age
        h0 = lead_s + min(max(cycle + 1 - smp0, 0), max_age) * period_s
        h1 = lead_s + min(max(cycle + 1 - smp1, 0), max_age) * period_s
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
        self._sum_err2 += err * err
        self._err_cycles += 1
        # a dry run does not move: nothing to track
        self.safety.check_state(cycle, q0, q1, dq0, dq1, x, y, err if self._moves else 0.0)
        return ref_phase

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
        failure = check_link(self.bus) if not reason.completed else None
        if failure:  # say what failed (a watchdog, say, after the simulator was killed)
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
            return_duration_s=float(
                getattr(getattr(ref, "returner", None), "duration_s", math.nan)
            ),
            max_tracking_error_m=self._max_err,
            rms_tracking_error_m=math.sqrt(self._sum_err2 / self._err_cycles)
            if self._err_cycles
            else 0.0,
            deadline_misses=self.pacer.misses,
            bad_frames=self.fb.bad_frames,
            final_x_m=(float(ct.x_m[0]), float(ct.x_m[1])),
            final_q_rad=(self.fb.q_rad[0], self.fb.q_rad[1]),
            compute_ns=self.compute_ns[:cycle].copy(),
            lateness_ns=self.pacer.lateness_ns[:cycle].copy(),
            rt_features=tuple(rt_features),
            wall_s=time.monotonic() - wall_start,
            period_s=self.period_s,
        )
