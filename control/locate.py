"""Where the tool was at a sensor edge (:class:`EdgePoints`, the loop's path coordinate and
point of an edge), and LOCATE and CROSS: an area search that locates the coin by its chord
(:class:`ChordSteps`, issue 25).

A rising edge of the search opens the chord (:meth:`ChordSteps.open`); LOCATE stays on the
search profile to the falling edge, then fixes the coin from both edges
(:class:`planner.chord_locate.ChordLocator`: at r from the rising-edge point and r + h from the
falling-edge point, two mirror candidates; one outside the rectangle or within r of the path
before the rising edge is ruled out) and either returns to it or, when both sides of the pass
remain possible, runs CROSS: one short move across the pass whose first edge gives the
coordinate across (the approach's edges do not count; a cross line without an edge returns to
the better candidate). A search that comes to rest with the coin still under the sensor goes
on along its end tangent to the falling edge. Each step returns the
:class:`~control.phases.Event` it ends in (None: the phase goes on); the loop
(:class:`control.loop.ControlLoop`) applies it. Nothing here raises or allocates per cycle
beyond the fix itself.
"""

from __future__ import annotations

from control.feedback import Feedback
from control.phases import Event
from control.reference import LoopReference, Phase, ReferenceStreamer
from control.telemetry import LocateRecord, LogLevel, TelemetrySink
from drivers.robot import Robot
from planner.chord_locate import ChordFix, ChordLocator, LocateStep, search_extension_m

XY = tuple[float, float]


class EdgePoints:
    """Where the tool was at a sensor edge: the measured (not predicted) tool position at the
    feedback paired with the edge, taken back to the SYNC whose frames carried it and then by
    the sensor's own lag ``lag_s`` [s] along the reference."""

    def __init__(
        self,
        robot: Robot,
        fb: Feedback,
        reference: LoopReference,
        period_s: float,
        lag_s: float,
    ) -> None:
        self.robot = robot
        self.fb = fb
        self.reference = reference
        self.period_s = period_s
        self.lag_s = lag_s

    def _lag_s(self, edge_sync: int) -> float:
        return max(self.fb.sample_sync[0] - edge_sync, 0) * self.period_s + self.lag_s

    def s(self, edge_sync: int) -> float:
        """The path coordinate [m] at an edge paired with motion sample ``edge_sync``:
        s(t - lag) = s - v·lag + a·lag²/2 along the path."""
        ref, fb = self.reference, self.fb
        xm, ym = self.robot.tool_position((fb.q_rad[0], fb.q_rad[1]))
        s_meas = ref.path_coordinate(xm, ym)
        lag_s = self._lag_s(edge_sync)
        return s_meas - lag_s * (float(ref.sva[1]) - 0.5 * float(ref.sva[2]) * lag_s)

    def xy(self, edge_sync: int) -> XY:
        """The point (x, y) [m] at an edge paired with motion sample ``edge_sync``: taken back
        along the reference's task-space velocity and acceleration."""
        fb, ref = self.fb, self.reference
        xm, ym = self.robot.tool_position((fb.q_rad[0], fb.q_rad[1]))
        lag_s = self._lag_s(edge_sync)
        vx, vy = float(ref.v_mps[0]), float(ref.v_mps[1])
        ax, ay = float(ref.a_mps2[0]), float(ref.a_mps2[1])
        half = 0.5 * lag_s * lag_s
        return float(xm) - vx * lag_s + ax * half, float(ym) - vy * lag_s + ay * half


class ChordSteps:
    """The LOCATE and CROSS phases of one trial (the chord's edges, fix and cross move).

    Args:
        chord: the area plan's chord locator.
        edges: where the tool was at an edge (the loop's).
        fb: the loop's feedback (the edges of this cycle).
        reference: the loop's reference streamer (needs its straight streamer).
        sink: telemetry: the fix and the cross edge (:class:`~control.telemetry.LocateRecord`).
    """

    def __init__(
        self,
        chord: ChordLocator,
        edges: EdgePoints,
        fb: Feedback,
        reference: ReferenceStreamer,
        sink: TelemetrySink,
    ) -> None:
        self.chord = chord
        self.edges = edges
        self.fb = fb
        self.reference = reference
        self.sink = sink
        #: the rising edge (path coordinate [m], point (x, y) [m]) and the fix
        self._s_on = 0.0
        self._p_on = (0.0, 0.0)
        self.fix: ChordFix | None = None
        #: LOCATE went on past the end of the search (search_extension_m)
        self._extended = False

    def open(self, s_on_m: float, edge_sync: int) -> Event:
        """SEARCH: the rising edge at path coordinate ``s_on_m`` opens the chord."""
        self._s_on = s_on_m
        self._p_on = self.edges.xy(edge_sync)
        return Event.CHORD_OPEN

    def step(self, locating: bool, ts_ns: int, ref_phase: Phase, tool_xy_m: XY) -> Event | None:
        """One cycle of LOCATE (``locating``) or CROSS: :meth:`locate` or :meth:`cross`."""
        if locating:
            return self.locate(ts_ns, ref_phase, tool_xy_m)
        return self.cross(ts_ns, ref_phase)

    def locate(self, ts_ns: int, ref_phase: Phase, tool_xy_m: XY) -> Event | None:
        """LOCATE: on along the search profile to the falling edge; then the fix from both
        edges (at the end of the search without one: the fix from where it ended,
        ``tool_xy_m``) and the return to it, or the cross move when either side of the pass
        is possible."""
        fb, ref, chord = self.fb, self.reference, self.chord
        if fb.fall_pending:
            p_off = self.edges.xy(fb.fall_sync)
        elif ref_phase is Phase.HOLD and not self._extended:
            # the search came to rest with the coin still seen: on along its end tangent,
            # watching for the falling edge (planner.chord_locate.search_extension_m)
            self._extended = True
            goal = search_extension_m(ref.path, float(ref.sva[0]), chord.r_m, chord.h_m)
            ref.start_cross(goal, (0.0, 0.0), goal)
            return None
        elif ref_phase is Phase.HOLD:  # no falling edge at all: the fix from here
            p_off = tool_xy_m
        else:
            return None
        fix = chord.resolve(self._s_on, self._p_on, p_off)
        self.fix = fix
        self.sink.locate(ts_ns, self._record(fix, fix.step.value))
        if fix.step is LocateStep.CROSS and ref.start_cross(
            fix.cross_start_m, fix.cross_velocity_mps, fix.cross_end_m
        ):
            return Event.SIDE_UNKNOWN
        return self._return_to(fix.estimate_m)

    def cross(self, ts_ns: int, ref_phase: Phase) -> Event | None:
        """CROSS: the first edge on the cross line gives the coordinate across the pass (the
        approach's edges do not count); a line that ends without an edge returns to the fix's
        better candidate."""
        fix, fb = self.fix, self.fb
        if fix is None:
            return None
        if self.reference.cross_line_active and (fb.edge_pending or fb.fall_pending):
            rising = fb.edge_pending
            p_edge = self.edges.xy(fb.edge_sync if rising else fb.fall_sync)
            est = fix.cross_estimate_m(p_edge, rising, self.chord.r_m, self.chord.h_m)
            self.sink.locate(ts_ns, self._record(fix, "crossed", est, p_edge, rising))
            return self._return_to(est)
        if ref_phase is Phase.HOLD:
            self.sink.event(
                ts_ns, LogLevel.WARNING, "cross move: no edge on the line; the better candidate"
            )
            return self._return_to(fix.estimate_m)
        return None

    def _return_to(self, est: XY) -> Event | None:
        ref = self.reference
        if ref.return_to(est[0], est[1]):
            ref.coin_estimate_xy_m[0], ref.coin_estimate_xy_m[1] = est
            return Event.LOCATED
        return None

    def _record(
        self,
        fix: ChordFix,
        step: str,
        estimate: XY | None = None,
        cross_edge: XY | None = None,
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
