"""Why a trial stopped, and the per-cycle checks that stop it.

:class:`StopReason` is the one vocabulary of trial outcomes (the ``stop_reason`` of
``seeker trial --json``). :class:`SafetyMonitor` runs inside the 1 kHz cycle: it is told
which feedback arrived (:meth:`SafetyMonitor.feedback`, :meth:`SafetyMonitor.heartbeat`), which
frames were not what their COB-ID says (:meth:`SafetyMonitor.foreign_frame`,
:meth:`SafetyMonitor.error_frame`, from :mod:`control.bus_watch`) and checks the state
(:meth:`SafetyMonitor.check`); it never raises and never formats text in the cycle. The first
fault latches; :meth:`SafetyMonitor.describe` turns it into one line afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from drivers.config import SeekerConfig
from drivers.foreign import Produced


class StopReason(Enum):
    """How a trial ended. Values are the JSON spelling."""

    COMPLETED_FOUND = "completed_found"  #: at rest over the coin
    #: at rest with the sensor on, but farther from the coin than control.found_tolerance_m
    #: (the simulator's true distance): not "over the coin"
    COMPLETED_OFF_TARGET = "completed_off_target"
    NOT_FOUND = "not_found"  #: end of the path without a detection (not an error)
    WATCHDOG = "watchdog"  #: a drive's cyclic feedback went silent
    EMCY = "emcy"  #: a node sent an emergency message
    DRIVE_FAULT = "drive_fault"  #: a statusword shows fault or the drive left OPERATION ENABLED
    HEARTBEAT_LOST = "heartbeat_lost"  #: a node's heartbeat stopped
    NODE_REBOOT = "node_reboot"  #: a node sent a boot-up message mid-trial
    JOINT_LIMIT = "joint_limit"  #: a joint angle or speed left its limits
    WORKSPACE_LIMIT = "workspace_limit"  #: the tool left the path's box plus the margin
    TRACKING_ERROR = "tracking_error"  #: |x_ref − x| above control.max_tracking_error_m
    INTERRUPTED = "interrupted"  #: Ctrl-C / SIGTERM
    TIMEOUT = "timeout"  #: control.max_trial_s elapsed
    BUS_ERROR = "bus_error"  #: the bus failed (send or receive error)
    #: another node sends on a COB-ID this master produces (SYNC, its RPDOs, NMT)
    FOREIGN_PRODUCER = "foreign_producer"
    BUS_OFF = "bus_off"  #: an error frame says this node's CAN controller went bus-off
    CAN_RESTARTED = "can_restarted"  #: an error frame says the CAN controller restarted
    #: a dry run ran its course: drives disabled, zero torque sent, nothing moved (not a search)
    DRY_RUN = "dry_run"

    @property
    def controlled_stop(self) -> bool:
        """True when the controller itself can still brake the arm to rest (the drives and
        the bus work); otherwise the drives are quick-stopped at once."""
        return self in _CONTROLLED_STOP

    @property
    def completed(self) -> bool:
        """True for a trial that ran to its end (found, not found, or a dry run's course)."""
        return self in (StopReason.COMPLETED_FOUND, StopReason.NOT_FOUND, StopReason.DRY_RUN)

    @property
    def exit_code(self) -> int:
        """CLI exit code: 0 completed, 130 interrupted, 1 any fault stop."""
        if self.completed:
            return 0
        return 130 if self is StopReason.INTERRUPTED else 1


_CONTROLLED_STOP = frozenset(
    {
        StopReason.INTERRUPTED,
        StopReason.TRACKING_ERROR,
        StopReason.WORKSPACE_LIMIT,
        StopReason.JOINT_LIMIT,
        StopReason.TIMEOUT,
        StopReason.FOREIGN_PRODUCER,
    }
)


#: error class bits (drivers.can_errors.ErrorClass) that stop a trial
_CAN_ERR_BUSOFF = 0x040
_CAN_ERR_RESTARTED = 0x100


@dataclass(frozen=True)
class SafetyLimits:
    """Limits checked every cycle (derived from the configuration once)."""

    joint_limits_rad: tuple[tuple[float, float], tuple[float, float]]
    joint_speed_max_rad_s: tuple[float, float]
    #: allowed tool box (x_min, y_min, x_max, y_max) [m]
    workspace_m: tuple[float, float, float, float]
    max_tracking_error_m: float
    watchdog_cycles: int
    heartbeat_timeout_cycles: int
    heartbeat_timeout_ns: int
    max_cycles: int

    @classmethod
    def from_config(
        cls, cfg: SeekerConfig, path_box_m: tuple[float, float, float, float]
    ) -> SafetyLimits:
        """Limits of ``cfg`` around the path's bounding box (x_min, y_min, x_max, y_max) [m]."""
        c = cfg.control
        m = c.workspace_margin_m
        x0, y0, x1, y1 = path_box_m
        period_ms = c.period_ns / 1e6
        return cls(
            joint_limits_rad=cfg.arm.joint_limits_rad,
            joint_speed_max_rad_s=cfg.arm.max_joint_speed_rad_s,
            workspace_m=(x0 - m, y0 - m, x1 + m, y1 + m),
            max_tracking_error_m=c.max_tracking_error_m,
            watchdog_cycles=c.watchdog_cycles,
            heartbeat_timeout_cycles=max(1, math.ceil(c.heartbeat_timeout_ms / period_ms)),
            heartbeat_timeout_ns=c.heartbeat_timeout_ms * 1_000_000,
            max_cycles=math.ceil(c.max_trial_s * 1e9 / c.period_ns),
        )


class SafetyMonitor:
    """Cycle-side safety checks for two drives and the sensor (node index 0, 1, 2).

    All methods are O(1), allocation-free and never raise. ``reason`` is None until the first
    fault latches; ``detail`` keeps the numbers of that fault for :meth:`describe`.
    """

    NODE_NAMES = ("shoulder", "elbow", "sensor")

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self.reason: StopReason | None = None
        self.detail: tuple[float, ...] = ()
        self.node: int = -1
        self.cycle_at_stop: int = -1
        #: set by any fault after which the controller cannot brake (even if another
        #: reason latched first): the loop ends at once
        self.hard_fault = False
        self._last_feedback = [0, 0]
        self._last_hb_cycle = [0, 0, 0]
        self._last_hb_ns = [0, 0, 0]
        #: frames on a produced COB-ID that this master did not send, since reset
        self.foreign_frames = 0
        #: error frames received since reset (all classes)
        self.error_frames = 0

    def reset(self, cycle: int, now_ns: int) -> None:
        """Start watching at ``cycle`` (wall time ``now_ns`` from time.monotonic_ns)."""
        self.reason = None
        self.detail = ()
        self.node = -1
        self.cycle_at_stop = -1
        self.hard_fault = False
        self.foreign_frames = 0
        self.error_frames = 0
        for i in range(2):
            self._last_feedback[i] = cycle
        for i in range(3):
            self._last_hb_cycle[i] = cycle
            self._last_hb_ns[i] = now_ns

    def trip(self, reason: StopReason, cycle: int, node: int = -1, *detail: float) -> None:
        """Latch ``reason`` (the first one wins)."""
        if not reason.controlled_stop and not reason.completed:
            self.hard_fault = True
        if self.reason is None:
            self.reason = reason
            self.node = node
            self.detail = detail
            self.cycle_at_stop = cycle

    @property
    def last_feedback_cycles(self) -> list[int]:
        """The cycle of each drive's last motion TPDO: the live list :meth:`feedback` writes
        (the receive side writes it in place, on its hot path)."""
        return self._last_feedback

    def feedback(self, drive: int, cycle: int) -> None:
        """Drive ``drive`` (0 shoulder, 1 elbow) delivered its cyclic motion TPDO at ``cycle``."""
        self._last_feedback[drive] = cycle

    def heartbeat(self, node: int, cycle: int, now_ns: int) -> None:
        """Node index ``node`` (0, 1 drives, 2 sensor) sent a heartbeat."""
        self._last_hb_cycle[node] = cycle
        self._last_hb_ns[node] = now_ns

    def foreign_frame(self, cycle: int, cob_id: int, produced: Produced, node: int) -> None:
        """A frame on ``cob_id``, which this master produces (``produced``, of drive ``node``
        or -1), that this master did not send: a controlled stop."""
        self.foreign_frames += 1
        self.trip(StopReason.FOREIGN_PRODUCER, cycle, node, float(cob_id), float(produced.value))

    def error_frame(self, cycle: int, classes: int) -> None:
        """An error frame of error classes ``classes`` (its id): bus-off and a restart of the
        CAN controller stop the trial; the others are only counted."""
        self.error_frames += 1
        if classes & _CAN_ERR_BUSOFF:
            self.trip(StopReason.BUS_OFF, cycle, -1, float(classes))
        elif classes & _CAN_ERR_RESTARTED:
            self.trip(StopReason.CAN_RESTARTED, cycle, -1, float(classes))

    def check_comms(self, cycle: int, now_ns: int, watch_sensor_heartbeat: bool) -> bool:
        """Watchdog and heartbeat checks at ``cycle``. Returns True while nothing tripped.

        A heartbeat is lost only when both the bus clock (cycles) and the wall clock say so,
        which keeps lockstep runs that are faster or slower than real time honest.
        """
        lim = self.limits
        for i in range(2):
            silent = cycle - self._last_feedback[i]
            if silent > lim.watchdog_cycles:
                self.trip(StopReason.WATCHDOG, cycle, i, float(silent))
        n = 3 if watch_sensor_heartbeat else 2
        for i in range(n):
            dc = cycle - self._last_hb_cycle[i]
            dt = now_ns - self._last_hb_ns[i]
            if dc > lim.heartbeat_timeout_cycles and dt > lim.heartbeat_timeout_ns:
                self.trip(StopReason.HEARTBEAT_LOST, cycle, i, dt / 1e6)
        return self.reason is None

    def check_state(
        self,
        cycle: int,
        q0_rad: float,
        q1_rad: float,
        dq0_rad_s: float,
        dq1_rad_s: float,
        x_m: float,
        y_m: float,
        tracking_error_m: float,
    ) -> bool:
        """Joint, workspace, tracking and duration checks. Returns True while nothing tripped."""
        lim = self.limits
        (lo0, hi0), (lo1, hi1) = lim.joint_limits_rad
        if not lo0 <= q0_rad <= hi0:
            self.trip(StopReason.JOINT_LIMIT, cycle, 0, q0_rad, lo0, hi0, 0.0)
        if not lo1 <= q1_rad <= hi1:
            self.trip(StopReason.JOINT_LIMIT, cycle, 1, q1_rad, lo1, hi1, 0.0)
        w0, w1 = lim.joint_speed_max_rad_s
        if abs(dq0_rad_s) > w0:
            self.trip(StopReason.JOINT_LIMIT, cycle, 0, dq0_rad_s, -w0, w0, 1.0)
        if abs(dq1_rad_s) > w1:
            self.trip(StopReason.JOINT_LIMIT, cycle, 1, dq1_rad_s, -w1, w1, 1.0)
        bx0, by0, bx1, by1 = lim.workspace_m
        if not (bx0 <= x_m <= bx1 and by0 <= y_m <= by1):
            self.trip(StopReason.WORKSPACE_LIMIT, cycle, -1, x_m, y_m)
        if not tracking_error_m <= lim.max_tracking_error_m:  # also catches NaN
            self.trip(StopReason.TRACKING_ERROR, cycle, -1, tracking_error_m)
        if cycle >= lim.max_cycles:
            self.trip(StopReason.TIMEOUT, cycle, -1, float(cycle))
        return self.reason is None

    def describe(self, period_ns: int) -> str:
        """One line: what tripped, where, with the numbers (call after the cycle ended)."""
        r = self.reason
        if r is None:
            return "no fault"
        t_s = self.cycle_at_stop * period_ns / 1e9
        who = self.NODE_NAMES[self.node] if 0 <= self.node < 3 else ""
        d = self.detail
        lim = self.limits
        if r is StopReason.WATCHDOG:
            return (
                f"watchdog: {who} drive sent no feedback for {d[0]:.0f} cycles "
                f"(limit {lim.watchdog_cycles}) at t = {t_s:.3f} s"
            )
        if r is StopReason.HEARTBEAT_LOST:
            return f"heartbeat lost: {who} silent for {d[0]:.0f} ms at t = {t_s:.3f} s"
        if r is StopReason.JOINT_LIMIT:
            kind, unit = ("speed", "rad/s") if d[3] else ("angle", "rad")
            return (
                f"joint limit: {who} {kind} {d[0]:.3f} {unit} outside "
                f"[{d[1]:.3f}, {d[2]:.3f}] at t = {t_s:.3f} s"
            )
        if r is StopReason.WORKSPACE_LIMIT:
            return (
                f"workspace limit: tool at ({d[0]:.3f}, {d[1]:.3f}) m left the box "
                f"{tuple(round(v, 3) for v in lim.workspace_m)} m at t = {t_s:.3f} s"
            )
        if r is StopReason.TRACKING_ERROR:
            return (
                f"tracking error {d[0] * 1000:.1f} mm over the limit "
                f"{lim.max_tracking_error_m * 1000:.1f} mm at t = {t_s:.3f} s"
            )
        if r is StopReason.TIMEOUT:
            return f"timeout: trial still running after {t_s:.3f} s"
        if r is StopReason.EMCY:
            return (
                f"EMCY from {who or 'node'}: error code 0x{int(d[0]):04X}, register "
                f"0x{int(d[1]):02X} at t = {t_s:.3f} s"
            )
        if r is StopReason.DRIVE_FAULT:
            return f"drive fault: {who} statusword 0x{int(d[0]):04X} at t = {t_s:.3f} s"
        if r is StopReason.NODE_REBOOT:
            return f"node reboot: {who} sent a boot-up message at t = {t_s:.3f} s"
        if r is StopReason.BUS_ERROR:
            return f"bus error at t = {t_s:.3f} s"
        if r is StopReason.FOREIGN_PRODUCER:
            what = Produced(int(d[1])).text(who)
            n = self.foreign_frames
            return (
                f"another node sends {what} (0x{int(d[0]):03X}) on this bus: {n} foreign "
                f"frame{'s' if n != 1 else ''}, the first at t = {t_s:.3f} s"
            )
        if r is StopReason.BUS_OFF:
            return (
                f"bus-off: an error frame (class 0x{int(d[0]):03X}) says this node's CAN "
                f"controller left the bus at t = {t_s:.3f} s"
            )
        if r is StopReason.CAN_RESTARTED:
            return (
                f"CAN controller restarted: an error frame (class 0x{int(d[0]):03X}) at "
                f"t = {t_s:.3f} s says frames were lost"
            )
        if r is StopReason.INTERRUPTED:
            return f"interrupted by the operator at t = {t_s:.3f} s"
        if r is StopReason.DRY_RUN:
            return (
                f"dry run: the reference ran its course in {t_s:.3f} s with the drives disabled "
                "and zero torque sent (the arm did not move; no search took place)"
            )
        if r is StopReason.NOT_FOUND:
            if d and d[0]:
                return (
                    f"not found: the detection was false (at rest over the estimate with the "
                    f"sensor off) at t = {t_s:.3f} s"
                )
            return f"not found: reached the end of the path at t = {t_s:.3f} s without a detection"
        return f"completed: at rest over the coin at t = {t_s:.3f} s"


def judge_final_error(
    reason: StopReason, message: str, final_error_m: float | None, tolerance_m: float
) -> tuple[StopReason, str]:
    """The stop reason and line once the true final distance to the coin is known (the
    simulator's): a COMPLETED_FOUND farther than ``tolerance_m`` [m] from the coin is
    COMPLETED_OFF_TARGET (at rest with the sensor on, but not over the coin); anything else,
    or no known distance (real hardware), is left as it is."""
    if reason is not StopReason.COMPLETED_FOUND or final_error_m is None:
        return reason, message
    if final_error_m <= tolerance_m:
        return reason, message
    return StopReason.COMPLETED_OFF_TARGET, (
        f"completed off target: at rest with the sensor on but {final_error_m * 1000:.2f} mm "
        f"from the coin, over the tolerance {tolerance_m * 1000:.2f} mm "
        "(control.found_tolerance_m)"
    )
