"""Locating the coin in the plane from the sensor's edges: the chord along the pass, and one
short move across it when the side is unknown (issue 25).

Sensor (``sim/sensor.py``, any inductive switch): on when the distance from its axis to the
coin's centre drops below r, off when it rises above r + h (hysteresis h), each edge after the
switching delay, which the controller removes (it dates an edge back by its latency). So the
tool is at distance r from the coin at a rising edge (p_on) and at r + h at a falling edge
(p_off).

**Chord.** The coin lies on both circles. With the chord from p_on to p_off (length c, unit
vector u, left normal n) the coin's foot on the chord is a = (c² − H) / (2c) from p_on, with
H = (r + h)² − r², and its distance from the chord's line is e = √(r² − a²). On a straight
pass that reads: the chord's midpoint minus H/(2c) (the hysteresis correction) is the coin's
along-pass coordinate, and the half-length c/2 gives the distance from the pass through
a = c/2 − H/(2c). Two candidates remain, mirror images across the line: f ± e·n (f = p_on + a·u).
On a curve (a coin seen on a pass and lost after the switch-back) the same two circles hold.

**Side.** A candidate is impossible when it lies outside the rectangle or within r of a point
of the path before the rising edge (that point would have seen it): on a raster with spacing
d, the previous pass rules out the far side when e > d − r. Otherwise one short move across:
along the line through both candidates (perpendicular to the chord at f), entering at
``cross_speed_mps`` from beyond the disc of one candidate. Its first edge on that line gives
the coin's coordinate along it directly (a rising edge: r ahead; a falling edge: r + h behind,
when the approach already switched the sensor on), the foot f the other coordinate.

**Error.** Each edge is dated to within half a control period, so a position error of at most
δ = v·T/2 at speed v along the motion (``edge_error_m``). :func:`error_bounds_m` propagates
that through the formulas above (worst case over the coin's distance from the pass and the
signs of the edge errors): the along-pass coordinate, the distance from the pass when the
side is known (then e > d − r: well conditioned), and the cross coordinate. The stated bound
of a plan is their worst case; the final error of a trial adds the controller's settling.

:class:`ChordLocator` is what the controller calls, once per trial at each decision (small
numpy work over the path samples before the edge; never raises for finite input);
:func:`predict_locate` runs the same decisions and Ruckig moves for a known coin: the
predicted time of a trial and, over coins drawn from the prior, the plan's expected time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
import numpy.typing as npt
from ruckig import Trajectory

from planner.errors import PlanningError
from planner.localize import DetectionGeometry
from planner.path_returns import StraightReturn
from planner.paths import Path
from planner.profiles import Profile

FloatArray = npt.NDArray[np.float64]
Point = tuple[float, float]


class LocateStep(Enum):
    """What follows the chord (or the cross move)."""

    RETURN = "return"  #: the estimate is final: the jerk-limited return to it
    CROSS = "cross"  #: both sides of the chord are possible: one short move across it


@dataclass(frozen=True)
class LocateSettings:
    """The cross move's parameters (m, m/s)."""

    #: speed along the cross line at its start [m/s] (an edge is dated to δ = v·T/2)
    cross_speed_mps: float = 0.25
    #: the cross line starts and ends this far outside the candidates' discs [m]
    cross_margin_m: float = 0.002
    #: a candidate is ruled out by an earlier path point only when this much inside its
    #: disc [m] (covers the estimate's error: a coin is never ruled out by mistake)
    side_tolerance_m: float = 0.0015
    #: ... and by the rectangle only when this far outside it [m]
    support_tolerance_m: float = 0.0015

    def __post_init__(self) -> None:
        for name in ("cross_speed_mps", "cross_margin_m", "side_tolerance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise PlanningError(f"locate setting {name}={v!r} must be positive")
        if not (math.isfinite(self.support_tolerance_m) and self.support_tolerance_m >= 0):
            raise PlanningError("locate setting support_tolerance_m must be >= 0")


def hysteresis_term_m2(r_m: float, h_m: float) -> float:
    """H = (r + h)² − r² [m²]: what the hysteresis adds to the chord's geometry."""
    return (r_m + h_m) ** 2 - r_m * r_m


def chord_geometry(
    p_on: Point, p_off: Point, r_m: float, h_m: float
) -> tuple[Point, Point, float, float]:
    """(foot f, unit normal n, distance e from the chord's line, chord length c) [m] of the
    coin for a rising edge at p_on and a falling edge at p_off (see the module docstring).
    Degenerate input (a zero chord) gives the foot at p_on, n = (0, 1) and e = r."""
    ux, uy = p_off[0] - p_on[0], p_off[1] - p_on[1]
    c = math.hypot(ux, uy)
    if not c > 1e-9:
        return p_on, (0.0, 1.0), r_m, 0.0
    ux, uy = ux / c, uy / c
    a = (c * c - hysteresis_term_m2(r_m, h_m)) / (2.0 * c)
    e = math.sqrt(max(r_m * r_m - a * a, 0.0))
    return (p_on[0] + a * ux, p_on[1] + a * uy), (-uy, ux), e, c


@dataclass(frozen=True)
class ChordFix:
    """The decision after the chord: the candidates, which survive, and the cross line."""

    step: LocateStep
    #: the estimate to return to (RETURN), or the better guess should the cross move fail
    estimate_m: Point
    candidates_m: tuple[Point, Point]
    feasible: tuple[bool, bool]
    foot_m: Point
    #: unit vector of the cross line (from its start to its end) [-]
    normal: Point
    offset_m: float
    chord_m: float
    #: the edges the fix was made from [m]
    rising_m: Point
    falling_m: Point
    #: the cross line: start (entered at cross_velocity_mps), end (at rest) [m], [m/s]
    cross_start_m: Point
    cross_end_m: Point
    cross_velocity_mps: Point

    def cross_estimate_m(self, p_edge: Point, rising: bool, r_m: float, h_m: float) -> Point:
        """The coin from the first edge on the cross line at p_edge (rising: r ahead along
        the line; falling: r + h behind); the foot gives the coordinate across the line."""
        nx, ny = self.normal
        t = (p_edge[0] - self.foot_m[0]) * nx + (p_edge[1] - self.foot_m[1]) * ny
        t_c = t + r_m if rising else t - (r_m + h_m)
        return self.foot_m[0] + t_c * nx, self.foot_m[1] + t_c * ny


class ChordLocator:
    """The coin from its chord (and the cross move) on a path over a rectangle.

    Args:
        path: the search path (arc length from its start).
        sensing_radius_m, hysteresis_m: the sensor's r and h [m].
        origin_m, size_m: the rectangle the coin lies in [m].
        settings: the cross move and the tolerances.
        step_m: spacing of the path samples the side test uses [m].
    """

    def __init__(
        self,
        path: Path,
        sensing_radius_m: float,
        hysteresis_m: float,
        origin_m: Point,
        size_m: Point,
        settings: LocateSettings | None = None,
        step_m: float = 0.0005,
    ) -> None:
        r, h = float(sensing_radius_m), float(hysteresis_m)
        if not (math.isfinite(r) and r > 0 and math.isfinite(h) and 0 <= h < r):
            raise PlanningError(
                f"sensor radius {sensing_radius_m!r} m and hysteresis {hysteresis_m!r} m: need "
                "r > 0 and 0 <= h < r"
            )
        self.path = path
        self.r_m, self.h_m = r, h
        self.origin_m = (float(origin_m[0]), float(origin_m[1]))
        self.size_m = (float(size_m[0]), float(size_m[1]))
        self.settings = settings if settings is not None else LocateSettings()
        n = max(2, math.ceil(path.length_m / step_m) + 1)
        self._s = np.linspace(0.0, path.length_m, n)
        self._pts = path.points_m(n)

    def _inside(self, c: Point) -> bool:
        tol = self.settings.support_tolerance_m
        (x0, y0), (w, hgt) = self.origin_m, self.size_m
        return x0 - tol <= c[0] <= x0 + w + tol and y0 - tol <= c[1] <= y0 + hgt + tol

    def clearance_m(self, c: Point, s_on_m: float) -> float:
        """Distance [m] from c to the path before s_on_m (inf when there is none)."""
        i = int(np.searchsorted(self._s, s_on_m, side="left"))
        if i <= 0:
            return math.inf
        pts = self._pts[:i]
        return float(np.sqrt(np.min((pts[:, 0] - c[0]) ** 2 + (pts[:, 1] - c[1]) ** 2)))

    def feasible(self, c: Point, s_on_m: float) -> bool:
        """Could the coin be at c, first seen at s_on_m? Inside the rectangle and not within
        r of an earlier point of the path (both with their tolerances)."""
        if not self._inside(c):
            return False
        return self.clearance_m(c, s_on_m) > self.r_m - self.settings.side_tolerance_m

    def resolve(self, s_on_m: float, p_on: Point, p_off: Point) -> ChordFix:
        """The fix from the rising edge at p_on (path coordinate s_on_m) and the falling edge
        at p_off [m]."""
        r, h = self.r_m, self.h_m
        f, n, e, c = chord_geometry(p_on, p_off, r, h)
        plus = (f[0] + e * n[0], f[1] + e * n[1])
        minus = (f[0] - e * n[0], f[1] - e * n[1])
        ok = (self.feasible(plus, s_on_m), self.feasible(minus, s_on_m))
        st = self.settings
        # the cross line runs from beyond the minus candidate's disc to beyond the plus one's
        t0 = -(e + r + st.cross_margin_m)
        t1 = e + r + h + st.cross_margin_m
        start = (f[0] + t0 * n[0], f[1] + t0 * n[1])
        end = (f[0] + t1 * n[0], f[1] + t1 * n[1])
        vel = (st.cross_speed_mps * n[0], st.cross_speed_mps * n[1])
        if ok[0] and ok[1]:
            step, est = LocateStep.CROSS, plus
        elif ok[0] or ok[1]:
            step, est = LocateStep.RETURN, plus if ok[0] else minus
        else:  # neither (edge errors beyond the tolerances): the one less ruled out
            step = LocateStep.RETURN
            cl = (self.clearance_m(plus, s_on_m), self.clearance_m(minus, s_on_m))
            est = plus if cl[0] >= cl[1] else minus
        return ChordFix(step, est, (plus, minus), ok, f, n, e, c, p_on, p_off, start, end, vel)


@dataclass(frozen=True)
class ErrorBounds:
    """Worst-case estimate errors [m] for an edge position error of edge_error_m."""

    edge_error_m: float
    along_m: float
    side_known_m: float
    cross_m: float

    @property
    def worst_m(self) -> float:
        return max(self.side_known_m, math.hypot(self.along_m, self.cross_m))


def error_bounds_m(
    r_m: float,
    h_m: float,
    spacing_m: float,
    edge_error_m: float,
    cross_edge_error_m: float,
    samples: int = 200,
) -> ErrorBounds:
    """Worst-case errors of the fix on a straight pass (see the module docstring): each edge
    displaced by up to its error along the motion, every sign combination, coins from the
    pass out to r; the side is known only beyond e = d − r (the previous pass)."""
    along = known = 0.0
    e_known = max(spacing_m - r_m, 0.0)
    for e in np.linspace(0.0, r_m * (1 - 1e-6), samples):
        a_true = math.sqrt(r_m * r_m - e * e)
        b_true = math.sqrt((r_m + h_m) ** 2 - e * e)
        for d_on in (-edge_error_m, edge_error_m):
            for d_off in (-edge_error_m, edge_error_m):
                f, _, e_est, _ = chord_geometry(
                    (-a_true + d_on, 0.0), (b_true + d_off, 0.0), r_m, h_m
                )
                along = max(along, abs(f[0]))
                if e >= e_known:
                    known = max(known, math.hypot(f[0], e_est - e))
    # the cross line: its first edge dated to cross_edge_error_m, the line off the coin by the
    # along error (r − √(r² − δ²) on the rising edge's distance)
    cross = cross_edge_error_m + r_m - math.sqrt(max(r_m * r_m - along * along, 0.0))
    return ErrorBounds(edge_error_m, along, known, cross)


# --------------------------------------------------------------------------- prediction


@dataclass(frozen=True)
class LocatePrediction:
    """What a trial with the coin at a known point does (times from the start of the search)."""

    s_on_m: float
    s_off_m: float
    t_on_s: float
    t_off_s: float
    step: LocateStep
    #: time [s] of the cross line's edge (NaN without a cross move)
    t_cross_edge_s: float
    total_s: float


def _crossing(d0: float, d1: float, thr: float) -> float:
    return 0.0 if d0 == d1 else min(max((d0 - thr) / (d0 - d1), 0.0), 1.0)


class LocateModel:
    """The search, the chord, the cross move and the return for a coin at a known point,
    as the controller runs them (Ruckig moves at the control period, edges acted on
    ``reaction_s`` after the physical crossing). The planner's prediction of a trial."""

    def __init__(
        self,
        path: Path,
        locator: ChordLocator,
        straight: StraightReturn,
        period_s: float,
        reaction_s: float,
        geometry: DetectionGeometry,
    ) -> None:
        self.path = path
        self.locator = locator
        self.straight = straight
        self.period_s = float(period_s)
        self.reaction_s = float(reaction_s)
        self.geometry = geometry
        self._p, self._t, self._k = np.empty(2), np.empty(2), np.empty(2)

    def _falling_s(self, coin: Point, s_on: float) -> float:
        """First arc length after s_on where the tool is farther than r + h from the coin."""
        loc = self.locator
        thr = loc.r_m + loc.h_m
        s, pts = loc._s, loc._pts
        i = int(np.searchsorted(s, s_on, side="right"))
        d = np.hypot(pts[i:, 0] - coin[0], pts[i:, 1] - coin[1])
        out = np.nonzero(d > thr)[0]
        if out.size == 0:
            return math.nan
        j = i + int(out[0])
        lo, hi = float(s[j - 1]), float(s[j])
        p = self._p
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            self.path.eval(mid, p, self._t, self._k)
            if math.hypot(p[0] - coin[0], p[1] - coin[1]) > thr:
                hi = mid
            else:
                lo = mid
        return hi

    def _task_state(self, profile: Profile, t_s: float) -> tuple[Point, Point, Point]:
        s, v, a = profile.state_at(t_s)
        p, t, k = self._p, self._t, self._k
        self.path.eval(s, p, t, k)
        return (
            (float(p[0]), float(p[1])),
            (v * float(t[0]), v * float(t[1])),
            (a * float(t[0]) + v * v * float(k[0]), a * float(t[1]) + v * v * float(k[1])),
        )

    def predict(
        self, profile: Profile, coin: Point, box: list[float] | None = None
    ) -> LocatePrediction:
        """The prediction for the search ``profile`` and the coin at ``coin`` [m] (NaN times
        when it is never seen). ``box`` [x_min, y_min, x_max, y_max] [m], when given, grows
        to cover the moves after the chord (sampled every RETURN_SAMPLE_S)."""
        nan = math.nan
        s_on = self.geometry.first_detection_m(coin)
        if not math.isfinite(s_on):
            return LocatePrediction(nan, nan, nan, nan, LocateStep.RETURN, nan, nan)
        prof = profile
        t_on = prof.time_at_position(s_on)
        s_off = self._falling_s(coin, s_on)
        t_off = prof.time_at_position(s_off) if math.isfinite(s_off) else math.nan
        loc = self.locator
        if math.isfinite(t_off):
            p_off = self.path.position_m(s_off)
            t_act = t_off + self.reaction_s
            p0, v0, a0 = self._task_state(prof, t_act)
        else:  # the search came to rest with the coin still seen: on along its end tangent
            s_end, _, _ = prof.state_at(prof.end_time_s)
            start, _, _ = self._task_state(prof, prof.end_time_s)
            goal = search_extension_m(self.path, s_end, loc.r_m, loc.h_m)
            ext = self.straight.trajectory(start, (0.0, 0.0), (0.0, 0.0), goal)
            _grow(box, ext)
            t_ext = self._first_edge_s(ext, float(ext.duration), coin, True)
            if not math.isfinite(t_ext):
                return LocatePrediction(s_on, nan, t_on, nan, LocateStep.RETURN, nan, nan)
            (x, y), _, _ = ext.at_time(t_ext)
            p_off, s_off = (x, y), s_end
            t_off = _ceil_period(prof.end_time_s, self.period_s) + t_ext
            tr = min(t_ext + self.reaction_s, float(ext.duration))
            t_act = t_off - t_ext + tr
            (px, py), (vx, vy), (ax, ay) = ext.at_time(tr)
            p0, v0, a0 = (px, py), (vx, vy), (ax, ay)
        fix = loc.resolve(s_on, self.path.position_m(s_on), p_off)
        if fix.step is LocateStep.RETURN:
            traj = self.straight.trajectory(p0, v0, a0, coin)
            _grow(box, traj)
            total = t_act + float(traj.duration)
            return LocatePrediction(s_on, s_off, t_on, t_off, fix.step, nan, total)
        # the approach to the cross line: watch the comparator on the way
        traj1 = self.straight.trajectory(p0, v0, a0, fix.cross_start_m, fix.cross_velocity_mps)
        t1 = float(traj1.duration)
        on = self._comparator_after(traj1, t1, coin)
        _grow(box, traj1)
        traj2 = self.straight.trajectory(
            fix.cross_start_m, fix.cross_velocity_mps, (0.0, 0.0), fix.cross_end_m
        )
        t2 = float(traj2.duration)
        _grow(box, traj2)
        t_edge = self._first_edge_s(traj2, t2, coin, on)
        if not math.isfinite(t_edge):
            return LocatePrediction(s_on, s_off, t_on, t_off, fix.step, nan, nan)
        tr = min(t_edge + self.reaction_s, t2)
        (px, py), (vx, vy), (ax, ay) = traj2.at_time(tr)
        traj3 = self.straight.trajectory((px, py), (vx, vy), (ax, ay), coin)
        _grow(box, traj3)
        t3 = float(traj3.duration)
        # each move starts at the cycle after the previous one ended
        t_cross = t_act + _ceil_period(t1, self.period_s)
        total = t_cross + tr + t3
        return LocatePrediction(s_on, s_off, t_on, t_off, fix.step, t_cross + t_edge, total)

    def _comparator_after(self, traj: Trajectory, dur: float, coin: Point) -> bool:
        """The sensor's comparator at the end of traj, off at its start (just switched off)."""
        r, thr_off = self.locator.r_m, self.locator.r_m + self.locator.h_m
        at = traj.at_time
        # sampled every half period from the start, the comparator switches on below r and
        # off beyond r + h whatever its state, and holds in between: its state at the end is
        # that of the last sample outside the band (off when there is none), found from the end
        for ts in np.arange(0.0, dur + self.period_s, self.period_s * 0.5)[::-1].tolist():
            (x, y), _, _ = at(min(ts, dur))
            d = math.hypot(x - coin[0], y - coin[1])
            if d < r:
                return True
            if d > thr_off:
                return False
        return False

    def _first_edge_s(self, traj: Trajectory, dur: float, coin: Point, on: bool) -> float:
        """Time [s] of the first comparator edge along traj from state ``on`` (NaN: none)."""
        thr = self.locator.r_m + self.locator.h_m if on else self.locator.r_m
        at = traj.at_time
        dt = self.period_s * 0.5
        d_prev = math.nan
        t_prev = 0.0
        for ts in np.arange(0.0, dur + dt, dt):
            t = min(float(ts), dur)
            (x, y), _, _ = at(t)
            d = math.hypot(x - coin[0], y - coin[1])
            if math.isfinite(d_prev) and ((on and d > thr) or (not on and d < thr)):
                return t_prev + _crossing(d_prev, d, thr) * (t - t_prev)
            d_prev, t_prev = d, t
        return math.nan


#: spacing [s] of the samples of a move that grow the motion box
RETURN_SAMPLE_S = 0.005


def _grow(box: list[float] | None, traj: Trajectory) -> None:
    """Grow box [x_min, y_min, x_max, y_max] [m] over traj (sampled: Ruckig's
    position_extrema misses the overshoot of moves that start away from their target)."""
    if box is None:
        return
    dur = float(traj.duration)
    for ts in np.linspace(0.0, dur, max(2, math.ceil(dur / RETURN_SAMPLE_S) + 1)):
        (x, y), _, _ = traj.at_time(float(ts))
        box[0], box[1] = min(box[0], x), min(box[1], y)
        box[2], box[3] = max(box[2], x), max(box[3], y)


def search_extension_m(path: Path, s_m: float, r_m: float, h_m: float) -> Point:
    """Where LOCATE goes on to when the search came to rest at s_m with the coin still seen:
    2·(r + h) on along the path's tangent there (the coin is within r + h, so its falling
    edge comes on the way)."""
    p, t, k = np.empty(2), np.empty(2), np.empty(2)
    path.eval(s_m, p, t, k)
    d = 2.0 * (r_m + h_m)
    return float(p[0] + d * t[0]), float(p[1] + d * t[1])


def locate_extensions_m(r_m: float, h_m: float, margin_m: float = 0.002) -> tuple[float, float]:
    """(head, tail) [m] a raster searched with the chord needs before its first pass and past
    its last one: the first pass starts beyond r of the rectangle (every coin gives a rising
    edge) and the last one ends beyond r + h (every chord closes)."""
    return r_m + margin_m, r_m + h_m + margin_m


def _ceil_period(t_s: float, period_s: float) -> float:
    return math.ceil(t_s / period_s - 1e-9) * period_s
