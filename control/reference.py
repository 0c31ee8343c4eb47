"""The task-space reference of a trial: the planner's search, then the Ruckig return.

The planner works along the path (arc length s [m], speed ṡ [m/s], acceleration s̈ [m/s²]);
the controller needs the tool's task-space reference. With the path's position p(s), unit
tangent t(s) and curvature κ(s) with unit normal n(s)::

    x_ref = p(s),   v_ref = t·ṡ,   a_ref = t·s̈ + κ·n·ṡ²

:class:`ReferenceStreamer` runs the phases (:class:`Phase`): SEARCH samples the search
profile; on the sensor's rising edge (:meth:`ReferenceStreamer.detect`) it estimates the coin
at the detection point plus ``detect_offset_m`` along the path and hands over to the planner's
jerk-limited :class:`planner.returns.ReturnStreamer`, starting from the current reference
state (s, ṡ, s̈); RETURN streams it; HOLD keeps the final point. Every per-cycle method
writes into preallocated arrays and never raises.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Protocol

import numpy as np

from planner.localize import CoinLocator
from planner.path_returns import PathReturn, ReturnKind, StraightStreamer
from planner.paths import Path
from planner.profiles import Profile


class Phase(Enum):
    """Phases of the reference."""

    SEARCH = "search"  #: following the search profile
    CROSS = "cross"  #: the short move across the pass that locates the coin (area search)
    RETURN = "return"  #: jerk-limited return to the estimated coin
    BRAKE = "brake"  #: a controlled stop: jerk-limited braking to rest where it can
    HOLD = "hold"  #: at rest at the end of the return, the search profile or a brake


class ReturnStream(Protocol):
    """The planner's streamed return (planner.returns.ReturnStreamer)."""

    def start(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> None: ...

    def step(self, out: np.ndarray) -> bool:
        """Advance one period; write (s, v, a) into out[0:3]; True once at rest at the target."""
        ...


class LoopReference(Protocol):
    """What the control loop (:class:`control.loop.ControlLoop`) reads of its reference:
    :class:`ReferenceStreamer` (a trial's search and return) or
    :class:`control.joint_reference.JointReference` (a joint-space trajectory, e.g. the
    identification's excitation). Per-cycle methods never raise."""

    sva: np.ndarray
    x_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray
    detect_offset_m: float
    coin_estimate_m: float
    handover_sva: tuple[float, float, float]
    returned: bool
    search_finished: bool
    #: the return runs straight in task space (no falling-edge refinement along the path)
    straight_active: bool

    @property
    def label(self) -> str:
        """What the reference runs (the policy of a search), for the log."""
        ...

    def segment_dicts(self) -> list[dict[str, float]]:
        """The planner segments in force at the start (none for a joint trajectory)."""
        ...

    def step(self, t_s: float) -> Phase: ...

    def detect(self, s_detect_m: float) -> bool: ...

    def retarget(self, target_m: float) -> bool:
        """A better estimate [m] along the path during the return (its falling edge); True
        when it was taken."""
        ...

    def brake(self, accel_mps2: float, jerk_mps3: float) -> None: ...

    def path_coordinate(self, x_m: float, y_m: float) -> float: ...


class ReferenceStreamer:
    """Streams search and return into task space, one control period at a time.

    Args:
        profile: the search profile (positions from the path start).
        path: the planner's path (arc length from its start; the search starts at s = 0).
        returner: the planner's ReturnStreamer, configured with the return limits and the
            control period.
        period_s: control period [s].
        detect_offset_m: coin estimate = detection point + this offset along the path [m].
        straight: the planner's StraightStreamer (two-axis return in task space), or None.
        locator: a 2-D coin estimator (a target anywhere in an area, e.g. under a raster):
            the return then goes straight to its estimate (needs ``straight``).
        chooser: for a target on a curved path: the straight return runs when
            :meth:`PathReturn.choose` predicts it faster than the along-path one.

    After every :meth:`step`: ``x_m``, ``v_mps``, ``a_mps2`` (task space, arrays of 2) and
    ``sva`` (path coordinate s [m], ṡ [m/s], s̈ [m/s²]).
    """

    def __init__(
        self,
        profile: Profile,
        path: Path,
        returner: ReturnStream,
        period_s: float,
        detect_offset_m: float,
        straight: StraightStreamer | None = None,
        locator: CoinLocator | None = None,
        chooser: PathReturn | None = None,
    ) -> None:
        self.profile = profile
        self.path = path
        self.returner = returner
        self.period_s = float(period_s)
        self.detect_offset_m = float(detect_offset_m)
        self.phase = Phase.SEARCH
        self.sva = np.zeros(3)
        self.x_m = np.zeros(2)
        self.v_mps = np.zeros(2)
        self.a_mps2 = np.zeros(2)
        self._p = np.zeros(2)
        self._t = np.zeros(2)
        self._k = np.zeros(2)
        self._search_end_s = profile.end_time_s
        #: set by detect(): the coin estimate [m] along the path and the state handed over
        self.coin_estimate_m = float("nan")
        self.handover_sva = (0.0, 0.0, 0.0)
        self.returned = False
        self.search_finished = False
        self._t_s = 0.0
        self.straight = straight
        self.locator = locator if straight is not None else None
        self.chooser = chooser if straight is not None else None
        #: the coin estimate in the plane [m] (set by detect())
        self.coin_estimate_xy_m = np.full(2, np.nan)
        #: True while (and after) the return runs straight in task space
        self.straight_active = False
        self._goal = np.zeros(2)
        #: the cross move (CROSS): its line's end [m], and whether the line is running (its
        #: approach, the first stage, is not)
        self._cross_end = (0.0, 0.0)
        self.cross_line_active = False
        #: periods streamed of the along-path return (its elapsed time: retarget)
        self._return_steps = 0

    @property
    def label(self) -> str:
        """The search profile's policy."""
        return self.profile.policy

    def segment_dicts(self) -> list[dict[str, float]]:
        """The search profile's segments."""
        return [s.to_dict() for s in self.profile.segments]

    @property
    def t_s(self) -> float:
        """Time [s] since the start of the search of the last :meth:`step`."""
        return self._t_s

    def start_state(self) -> tuple[float, float]:
        """Task-space start point (x, y) [m] of the search (s = 0)."""
        self.path.eval(float(self.profile.segments[0].s_start_m), self._p, self._t, self._k)
        return float(self._p[0]), float(self._p[1])

    def step(self, t_s: float) -> Phase:
        """Reference at time t_s [s] since the search started (SEARCH) or one more period
        (RETURN); writes the arrays and returns the phase."""
        self._t_s = t_s
        sva = self.sva
        if self.phase is Phase.SEARCH:
            self.profile.sample(t_s, sva)
            if t_s >= self._search_end_s:
                self.search_finished = True
                self.phase = Phase.HOLD
        elif self.straight_active:
            if self.phase is not Phase.HOLD and self.straight is not None:
                if self.straight.step(self.x_m, self.v_mps, self.a_mps2):
                    if self.phase is Phase.CROSS and not self.cross_line_active:
                        self._start_cross_line()
                        return self.phase
                    self.returned = self.phase is Phase.RETURN
                    self.phase = Phase.HOLD
            else:
                self.v_mps[:] = 0.0
                self.a_mps2[:] = 0.0
            return self.phase
        elif self.phase is Phase.RETURN or self.phase is Phase.BRAKE:
            self._return_steps += 1
            if self.returner.step(sva):
                self.returned = self.phase is Phase.RETURN
                self.phase = Phase.HOLD
        else:
            sva[1] = 0.0
            sva[2] = 0.0
        self._to_task_space()
        return self.phase

    def detect(self, s_detect_m: float) -> bool:
        """The sensor's rising edge: the tool was at path coordinate s_detect_m [m].

        Hands over to the return from the current reference state; returns False (and does
        nothing) unless the phase is SEARCH. Call after :meth:`step` of the cycle.
        """
        if self.phase is not Phase.SEARCH:
            return False
        sva = self.sva
        target = s_detect_m + self.detect_offset_m
        self.coin_estimate_m = target
        self.handover_sva = (float(sva[0]), float(sva[1]), float(sva[2]))
        goal = self._goal
        if self.locator is not None:
            self.locator.estimate(s_detect_m, goal)
            self._start_straight(goal)
        elif (
            self.chooser is not None
            and self.chooser.choose(float(sva[0]), float(sva[1]), float(sva[2]), target)[0]
            is ReturnKind.STRAIGHT
        ):
            self.path.eval(target, goal, self._t, self._k)
            self._start_straight(goal)
        else:
            self.path.eval(target, self.coin_estimate_xy_m, self._t, self._k)
            self.returner.start(float(sva[0]), float(sva[1]), float(sva[2]), target)
            self._return_steps = 0
        self.phase = Phase.RETURN
        return True

    def retarget(self, target_m: float) -> bool:
        """A better estimate [m] along the path while the along-path return still moves on
        past the coin (its falling edge): the return from the current state to it, only when
        that ends no later than the return under way. True when it was taken."""
        if self.phase is not Phase.RETURN or self.straight_active:
            return False
        s, v, a = float(self.sva[0]), float(self.sva[1]), float(self.sva[2])
        limits = getattr(self.returner, "limits", None)
        old_s = float(getattr(self.returner, "duration_s", math.nan))
        if v <= 0.0 or limits is None or not math.isfinite(old_s):
            return False
        remaining_s = old_s - self._return_steps * self.period_s
        try:
            new_s = float(limits.time_s(s, v, a, target_m))
        except Exception:  # a state Ruckig refuses: keep the return under way
            return False
        if not new_s <= remaining_s:
            return False
        self.returner.start(s, v, a, target_m)
        self._return_steps = 0
        self.coin_estimate_m = target_m
        self.path.eval(target_m, self.coin_estimate_xy_m, self._t, self._k)
        return True

    def start_cross(
        self,
        start_m: tuple[float, float],
        velocity_mps: tuple[float, float],
        end_m: tuple[float, float],
    ) -> bool:
        """The cross move: a jerk-limited approach from the current reference state to
        ``start_m``, reached at ``velocity_mps`` (and no acceleration), then the straight
        line on to rest at ``end_m`` [m] (``cross_line_active`` while it runs); with
        start = end at rest, one straight move there. False (and nothing done) without a
        straight streamer or once returning."""
        if self.straight is None or self.phase not in (Phase.SEARCH, Phase.HOLD, Phase.CROSS):
            return False
        self._cross_end = end_m
        self.cross_line_active = False
        self.straight.start(
            (float(self.x_m[0]), float(self.x_m[1])),
            (float(self.v_mps[0]), float(self.v_mps[1])),
            (float(self.a_mps2[0]), float(self.a_mps2[1])),
            start_m,
            velocity_mps,
        )
        self.straight_active = True
        self.search_finished = False
        self.phase = Phase.CROSS
        return True

    def _start_cross_line(self) -> None:
        """The approach has ended at the line's start: on along the line to its end (the
        move starts on the line, moving along it, so it stays on the line)."""
        assert self.straight is not None
        self.cross_line_active = True
        self.straight.start(
            (float(self.x_m[0]), float(self.x_m[1])),
            (float(self.v_mps[0]), float(self.v_mps[1])),
            (0.0, 0.0),
            self._cross_end,
        )

    def return_to(self, goal_x_m: float, goal_y_m: float) -> bool:
        """The straight jerk-limited return from the current reference state to rest at
        (goal_x_m, goal_y_m) [m] (after the chord or the cross move of an area search).
        False (and nothing done) without a straight streamer or once returning."""
        if self.straight is None or self.phase not in (Phase.SEARCH, Phase.CROSS, Phase.HOLD):
            return False
        self.handover_sva = (float(self.sva[0]), float(self.sva[1]), float(self.sva[2]))
        goal = self._goal
        goal[0] = goal_x_m
        goal[1] = goal_y_m
        self._start_straight(goal)
        self.cross_line_active = False
        self.search_finished = False
        self.phase = Phase.RETURN
        return True

    def _start_straight(self, goal_m: np.ndarray) -> None:
        """Hand over to the two-axis return from the current task-space reference state."""
        assert self.straight is not None
        self.coin_estimate_xy_m[:] = goal_m
        self.straight.start(
            (float(self.x_m[0]), float(self.x_m[1])),
            (float(self.v_mps[0]), float(self.v_mps[1])),
            (float(self.a_mps2[0]), float(self.a_mps2[1])),
            (float(goal_m[0]), float(goal_m[1])),
        )
        self.straight_active = True

    def brake(self, accel_mps2: float, jerk_mps3: float) -> None:
        """Controlled stop: from the current reference state to rest at the nearest point the
        bounds allow (v²/2A plus the jerk ramp ahead), jerk-limited. Outside the cycle's
        normal path; called once when a stop is requested."""
        if self.straight_active and self.straight is not None:
            vx, vy = float(self.v_mps[0]), float(self.v_mps[1])
            speed = math.hypot(vx, vy)
            lead = speed / (2.0 * accel_mps2) + accel_mps2 / jerk_mps3  # ahead / speed
            self._goal[0] = float(self.x_m[0]) + vx * lead
            self._goal[1] = float(self.x_m[1]) + vy * lead
            self.straight.start(
                (float(self.x_m[0]), float(self.x_m[1])),
                (vx, vy),
                (float(self.a_mps2[0]), float(self.a_mps2[1])),
                (float(self._goal[0]), float(self._goal[1])),
            )
            self.search_finished = False
            self.phase = Phase.BRAKE
            return
        s, v, a = float(self.sva[0]), float(self.sva[1]), float(self.sva[2])
        ahead = v * abs(v) / (2.0 * accel_mps2) + v * accel_mps2 / jerk_mps3
        self.returner.start(s, v, a, s + ahead)
        self.search_finished = False
        self.phase = Phase.BRAKE

    def _to_task_space(self) -> None:
        p, t, k = self._p, self._t, self._k
        s, sd, sdd = self.sva.tolist()  # one read of the three floats
        self.path.eval(s, p, t, k)
        tx, ty = t.tolist()
        kx, ky = k.tolist()
        x, v, a = self.x_m, self.v_mps, self.a_mps2
        x[0] = p[0]
        x[1] = p[1]
        v[0] = tx * sd
        v[1] = ty * sd
        sd2 = sd * sd
        a[0] = tx * sdd + kx * sd2
        a[1] = ty * sdd + ky * sd2

    def path_coordinate(self, x_m: float, y_m: float) -> float:
        """First-order projection [m] of a tool position near the reference onto the path:
        s_ref + t·(x − x_ref) (exact for a straight line)."""
        p, t = self._p, self._t
        self.path.eval(float(self.sva[0]), p, t, self._k)
        s = float(self.sva[0])
        return s + float(t[0]) * (x_m - float(p[0])) + float(t[1]) * (y_m - float(p[1]))
