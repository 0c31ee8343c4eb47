"""What the cycle hears: the frames of one SYNC, decoded into the controller's feedback state.

:class:`Feedback` owns the receive side of the loop: the compiled codecs, the dispatch table
(COB-ID → handler), the feedback state (joint angles and speeds, measured torques,
statuswords, the sensor's state and a pending edge) and the matching of the drives' motion
TPDOs to SYNCs by count (:meth:`Feedback.collect`). Every method is allocation-light and never
raises: a frame of the wrong length is counted (``bad_frames``), a fault latches in the
safety monitor, a bus error trips :data:`~control.safety.StopReason.BUS_ERROR`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can
import numpy as np

from control.bus_watch import BusWatch
from control.safety import SafetyMonitor, StopReason
from control.telemetry import NullSink, TelemetrySink
from drivers.can_errors import flagged_id
from drivers.cia402 import DriveState, Obj, state_from_statusword
from drivers.config import SeekerConfig
from drivers.emcy import EMCY_BASE, EmcyCode, decode_emcy
from drivers.errors import ConfigError, FrameError
from drivers.foreign import guard_bus
from drivers.nmt import HEARTBEAT_BASE, NmtState, decode_heartbeat
from drivers.pdo import PdoCodec
from drivers.sensor_io import DetectionCodec
from drivers.units import DriveUnits

#: frames a realtime cycle takes in after its own without waiting (bounds the cycle's work)
MAX_DRAIN = 64
#: frames left over from bring-up discarded at most before the first cycle
_MAX_STALE = 10_000

#: a frame handler: (data, index of the drive/node, cycle, bus time [ns], wall time [ns])
Handler = Callable[[bytearray, int, int, int, int], None]


def torque_codecs(cfg: SeekerConfig) -> tuple[PdoCodec, PdoCodec]:
    """The two drives' target-torque RPDO codecs (ConfigError unless they map 0x6071 alone)."""
    d0, d1 = cfg.drives
    assert d0.rpdo_torque and d1.rpdo_torque
    codecs = (PdoCodec.from_config(d0.rpdo_torque), PdoCodec.from_config(d1.rpdo_torque))
    for t in codecs:
        t.index_of(Obj.TARGET_TORQUE)
        if len(t.mapping) != 1:
            raise ConfigError(
                f"PDO 0x{t.cob_id:03X} mapping", t.mapping, "only 0x6071 (target torque)"
            )
    return codecs


def detect_latency_s(cfg: SeekerConfig) -> float:
    """Latency [s] from the sensor's physical crossing to the feedback sample the loop pairs
    its edge with: ``control.detect_latency_s``, or when that is negative (the default) the
    sensor's switching delay plus half a control period (see ControlConfig)."""
    c = cfg.control
    if c.detect_latency_s >= 0.0:
        return c.detect_latency_s
    return cfg.sensor.switching_delay_s + 0.5 * c.period_ns / 1e9


class Feedback:
    """The receive side of the cycle for two drives (index 0, 1) and the sensor (index 2).

    Args:
        cfg: the configuration (PDO mappings, node ids, sensor, drive units).
        bus: the python-can bus (read by nobody else while the loop runs).
        safety: the safety monitor that faults latch in.
        sink: telemetry (every received frame, sensor edges).
        s_ref: the reference's (s, ṡ, s̈) array; s is logged with each sensor edge.
        lockstep: lockstep collection (wait for the drives) or realtime (until a deadline).
        expect_enabled: a statusword other than OPERATION ENABLED is a drive fault.
    """

    def __init__(
        self,
        cfg: SeekerConfig,
        bus: can.BusABC,
        safety: SafetyMonitor,
        sink: TelemetrySink,
        s_ref: np.ndarray,
        lockstep: bool,
        expect_enabled: bool,
    ) -> None:
        #: the bus behind the master's own-frame guard (the loop's, if it guarded it)
        self.bus = bus = guard_bus(bus, cfg)
        self.safety = safety
        #: the safety monitor's feedback watchdog clocks (SafetyMonitor.feedback)
        self._last_feedback = safety.last_feedback_cycles
        self.sink = sink
        #: received frames go to the sink (not to a NullSink: nothing to hand over)
        self._log_frames = not isinstance(sink, NullSink)
        self._s_ref = s_ref
        self._lockstep = lockstep
        self._expect_enabled = expect_enabled
        d0, d1 = cfg.drives
        self._units = (DriveUnits(d0), DriveUnits(d1))
        assert d0.tpdo_motion and d1.tpdo_motion and d0.tpdo_status and d1.tpdo_status
        self._motion = (PdoCodec.from_config(d0.tpdo_motion), PdoCodec.from_config(d1.tpdo_motion))
        self._status = (PdoCodec.from_config(d0.tpdo_status), PdoCodec.from_config(d1.tpdo_status))
        self._sensor = DetectionCodec.from_config(cfg.sensor)
        self._pos_i = tuple(m.index_of(Obj.POSITION_ACTUAL) for m in self._motion)
        self._vel_i = tuple(m.index_of(Obj.VELOCITY_ACTUAL) for m in self._motion)
        self._sw_i = tuple(s.index_of(Obj.STATUSWORD) for s in self._status)
        self._tq_i = tuple(s.index_of(Obj.TORQUE_ACTUAL) for s in self._status)
        self._dispatch = self._dispatch_table(cfg)
        #: error, remote, foreign and own frames never reach the decoding (issue 19)
        self.bus_watch = BusWatch(cfg, bus, sink, safety)
        c = cfg.control
        self._lockstep_timeout_s = c.lockstep_timeout_ms / 1000.0
        self._partial_timeout_s = c.lockstep_partial_timeout_ms / 1000.0
        # the state
        #: joint angles [rad] and speeds [rad/s] of the latest samples (floats: the cycle
        #: reads them as plain numbers)
        self.q_rad = [0.0, 0.0]
        self.dq_rad_s = [0.0, 0.0]
        self.tau_meas_nm = [0.0, 0.0]
        self.statusword = [0, 0]
        self.sensor_on = False
        #: a rising edge not yet handled by the cycle
        self.edge_pending = False
        #: the motion-sample count the pending edge belongs to
        self.edge_sync = 0
        #: a falling edge not yet handled by the cycle, and its motion-sample count
        self.fall_pending = False
        self.fall_sync = 0
        self.bad_frames = 0
        #: each drive has reported at least once
        self.seen = [False, False]
        #: motion TPDOs received per drive (matched to SYNCs by count)
        self.n_rx = [0, 0]
        #: the SYNC (count) each drive's current feedback sample answers
        self.sample_sync = [0, 0]
        self._got = [False, False]
        #: the drive whose motion TPDO has the lower COB-ID answers each SYNC first
        self._first = 0 if self._motion[0].cob_id < self._motion[1].cob_id else 1
        #: the previous cycle heard no drive at all (a lost SYNC or a stalled bus)
        self._quiet_prev = False

    def _dispatch_table(self, cfg: SeekerConfig) -> dict[int, tuple[Handler, int]]:
        d0, d1 = cfg.drives
        table: dict[int, tuple[Handler, int]] = {
            self._motion[0].cob_id: (self._on_motion, 0),
            self._motion[1].cob_id: (self._on_motion, 1),
            self._status[0].cob_id: (self._on_status, 0),
            self._status[1].cob_id: (self._on_status, 1),
            self._sensor.cob_id: (self._on_sensor, 2),
        }
        for i, n in enumerate((d0.node_id, d1.node_id, cfg.sensor.node_id)):
            table[EMCY_BASE + n] = (self._on_emcy, i)
            table[HEARTBEAT_BASE + n] = (self._on_heartbeat, i)
        return table

    # ------------------------------------------------------------------ one frame

    def handle(self, msg: can.Message, cycle: int, ts_ns: int, now_ns: int) -> None:
        """Handle one received frame (never raises): screen it (error, remote, foreign and own
        frames stop here), log it, then its handler by COB-ID."""
        if self.bus_watch.screen(msg, cycle, ts_ns):
            return
        aid = msg.arbitration_id
        data = msg.data
        if self._log_frames:
            self.sink.can_frame(ts_ns, aid, bytes(data), True)
        entry = self._dispatch.get(aid)
        if entry is None or msg.is_extended_id:
            return
        entry[0](data, entry[1], cycle, ts_ns, now_ns)

    def _on_motion(self, data: bytearray, idx: int, cycle: int, ts_ns: int, now_ns: int) -> None:
        codec = self._motion[idx]
        if len(data) != codec.size:
            self.bad_frames += 1
            return
        vals = codec.layout.unpack(data)
        units = self._units[idx]
        self.q_rad[idx] = units.q_rad(vals[self._pos_i[idx]])
        self.dq_rad_s[idx] = units.dq_rad_s(vals[self._vel_i[idx]])
        self._got[idx] = True
        n = self.n_rx[idx] + 1
        self.n_rx[idx] = n
        self.sample_sync[idx] = n
        self.seen[idx] = True
        self._last_feedback[idx] = cycle  # safety.feedback(idx, cycle), inline

    def _on_status(self, data: bytearray, idx: int, cycle: int, ts_ns: int, now_ns: int) -> None:
        codec = self._status[idx]
        if len(data) != codec.size:
            self.bad_frames += 1
            return
        vals = codec.layout.unpack(data)
        sw = vals[self._sw_i[idx]]
        self.statusword[idx] = sw
        self.tau_meas_nm[idx] = self._units[idx].tau_nm(vals[self._tq_i[idx]])
        if self._expect_enabled and state_from_statusword(sw) is not DriveState.OPERATION_ENABLED:
            self.safety.trip(StopReason.DRIVE_FAULT, cycle, idx, float(sw))

    def _on_sensor(self, data: bytearray, idx: int, cycle: int, ts_ns: int, now_ns: int) -> None:
        sensor = self._sensor
        if len(data) != sensor.pdo.size:
            self.bad_frames += 1
            return
        vals = sensor.pdo.layout.unpack(data)
        on = bool(vals[sensor.input_pos] & sensor.mask) == sensor.active_high
        # the simulator (like a drive sampling at SYNC) releases an edge before the motion
        # TPDOs of the same SYNC: the edge belongs to the next motion sample
        if on and not self.sensor_on:
            self.edge_pending = True
            self.edge_sync = self.n_rx[0] + 1
        elif self.sensor_on and not on:
            self.fall_pending = True
            self.fall_sync = self.n_rx[0] + 1
        if on != self.sensor_on:  # an edge (the sensor repeats its frames: not again)
            self.sensor_on = on
            self.sink.sensor_edge(ts_ns, on, int(vals[sensor.time_pos]), float(self._s_ref[0]))

    def _on_emcy(self, data: bytearray, idx: int, cycle: int, ts_ns: int, now_ns: int) -> None:
        if len(data) != 8:
            self.bad_frames += 1
            return
        emcy = decode_emcy(data)  # 8 bytes: cannot fail
        if emcy.error_code != EmcyCode.NO_ERROR:
            self.safety.trip(
                StopReason.EMCY, cycle, idx, float(emcy.error_code), float(emcy.error_register)
            )

    def _on_heartbeat(self, data: bytearray, idx: int, cycle: int, ts_ns: int, now_ns: int) -> None:
        try:
            state = decode_heartbeat(data)
        except FrameError:  # wrong length or not an NMT state
            self.bad_frames += 1
            return
        if state is NmtState.BOOT_UP:
            self.safety.trip(StopReason.NODE_REBOOT, cycle, idx)
        else:
            self.safety.heartbeat(idx, cycle, now_ns)

    # ------------------------------------------------------------------ one SYNC

    def collect(self, cycle: int, ts_ns: int, deadline_ns: int) -> bool:
        """Receive until both drives' motion TPDOs of this SYNC are in, or time is up.

        Frames are matched to SYNCs by count (each drive sends one motion TPDO per SYNC, in
        order), so a TPDO that arrives late is not mistaken for the next SYNC's. Realtime
        waits until ``deadline_ns`` (monotonic). Lockstep has no deadline: it waits up to
        control.lockstep_timeout_ms while no drive is up to date (a stalled simulator is not
        a silent drive), but only control.lockstep_partial_timeout_ms for the second drive
        once the first is.

        Lost frames are resynchronised, using the bus's global order (both drives answer a
        SYNC in COB-ID order): once the later drive's answer to this SYNC is in, the earlier
        drive's is lost if it has not come; a drive's frame that arrives after the other
        drive's answer to this SYNC answers this SYNC too; when the previous cycle heard
        nothing (a lost SYNC) and both drives are behind by the same count, their frames
        answer this SYNC; at a timeout a drive that delivered something is resynchronised."""
        got = self._got
        got[0] = got[1] = False
        target = cycle + 1  # SYNCs sent so far
        if not self._await(cycle, ts_ns, deadline_ns, target):
            return False
        if not self._lockstep and not self._drain(cycle, ts_ns):
            return False
        n_rx = self.n_rx
        for i in range(2):
            if got[i] and n_rx[i] < target:
                n_rx[i] = target  # frames were lost: the newest one is this SYNC's
            elif n_rx[i] > target:
                n_rx[i] = target  # more answers than SYNCs: the newest one is this SYNC's
                self.sample_sync[i] = min(self.sample_sync[i], target)
        self._quiet_prev = not (got[0] or got[1])
        return n_rx[0] >= target and n_rx[1] >= target

    def _await(self, cycle: int, ts_ns: int, deadline_ns: int, target: int) -> bool:
        """The waiting part of :meth:`collect`; False on a bus error."""
        got = self._got
        n_rx = self.n_rx
        bus = self.bus
        lockstep = self._lockstep
        quiet_end = time.monotonic() + self._lockstep_timeout_s  # absolute: other frames
        partial_end = 0.0  # (heartbeats, EMCY) must not extend the wait
        lo, hi = self._first, 1 - self._first
        late = 0  # frames taken in after the lockstep wait ran out
        while n_rx[0] < target or n_rx[1] < target:
            if lockstep:
                if n_rx[0] >= target or n_rx[1] >= target:
                    if partial_end == 0.0:
                        partial_end = time.monotonic() + self._partial_timeout_s
                    end = partial_end if partial_end < quiet_end else quiet_end
                else:
                    end = quiet_end
                timeout = end - time.monotonic()
                if timeout <= 0.0:
                    # Time is up, but a frame that has already arrived is not lost: take in
                    # what is waiting (recv(0)) before giving up. Otherwise a thread that lost
                    # the CPU or the GIL for the partial timeout (another trial in the same
                    # process, a loaded host) would extrapolate a drive whose answer sat in
                    # the queue, and a lockstep trial would depend on the wall clock
                    # (issue 23: two twin trials in two threads gave different results).
                    late += 1
                    if late > MAX_DRAIN:
                        break
                    timeout = 0.0
            else:
                left = deadline_ns - time.monotonic_ns()
                if left <= 0:
                    break
                timeout = left / 1e9
            try:
                msg = bus.recv(timeout)
            except (can.CanError, OSError, ValueError):
                self.safety.trip(StopReason.BUS_ERROR, cycle)
                return False
            if msg is None:
                if lockstep:
                    break
                continue
            before_hi = n_rx[hi]
            self.handle(msg, cycle, ts_ns, time.monotonic_ns())
            if n_rx[hi] > before_hi:
                if n_rx[hi] >= target:
                    # the later-sent answer of this SYNC is in: the earlier one was lost if it
                    # has not come (CAN arbitration and the bus order send the lower COB-ID
                    # first)
                    n_rx[lo] = max(n_rx[lo], target)
                elif got[lo] and n_rx[lo] >= target:
                    n_rx[hi] = target  # after the other drive's answer to this SYNC
            if self._quiet_prev and got[0] and got[1] and n_rx[0] < target and n_rx[0] == n_rx[1]:
                n_rx[0] = n_rx[1] = target
        return True

    def _drain(self, cycle: int, ts_ns: int) -> bool:
        """Realtime: take in whatever else has already arrived, so that feedback never queues
        up behind a frame the count misattributed (every frame waiting answers a SYNC already
        sent: the newest sample is the one to use). False on a bus error."""
        for _ in range(MAX_DRAIN):
            try:
                msg = self.bus.recv(0.0)
            except (can.CanError, OSError, ValueError):
                self.safety.trip(StopReason.BUS_ERROR, cycle)
                return False
            if msg is None:
                break
            self.handle(msg, cycle, ts_ns, time.monotonic_ns())
        return True

    def drain_stale(self) -> None:
        """Discard frames left over from bring-up (answers to its SYNCs), so that the first
        TPDOs the loop counts are answers to its own first SYNC."""
        for _ in range(_MAX_STALE):
            try:
                msg = self.bus.recv(0.0)
            except (can.CanError, OSError, ValueError):
                return
            if msg is None:
                return
            self.sink.can_frame(0, flagged_id(msg), bytes(msg.data), True)
