"""From a configuration to what a search runs: the path, and a line or an area plan.

:func:`plan_search` is where a configuration becomes a plan, and the one place where "line or
area" is decided (from ``path.kind``): a :class:`LinePlan` (a coin at a path coordinate; the
paper's closed-form profile, or the optimizer's for :data:`RADIUS_OPTIMAL`) or an
:class:`AreaPlan` (a coin anywhere in the raster's rectangle). Everything downstream asks the
plan (its :attr:`~LinePlan.kind`, the coin it takes, where a coin is found and when, what a
recording shows of it) instead of testing the configuration again. Every number comes from
the configuration (the sensing radius, the acceleration bound, the return limits, the
sensing offset): nothing is assumed here.

:func:`control.trial.plan_trial` builds a trial on it: configuration + robot + policy + a
typed coin (:class:`CoinOnPath`, :class:`CoinInPlane`, or ``None`` for the coin-independent
plan) → :class:`control.trial.TrialPlan`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import numpy.typing as npt

from control.coins import (
    CoinInPlane,
    CoinOnPath,
    PathKind,
    Placement,
    check_in_rectangle,
    random_coins_m,
    rectangle_test_coins_m,
)
from control.feedback import detect_latency_s
from control.path_setup import (
    RADIUS_OPTIMAL,
    Box,
    path_box_m,
    path_from_config,
    return_limits,
    search_profile,
)
from control.plan_store import PlanStore
from drivers.config import PathConfig, SeekerConfig
from drivers.errors import ConfigError, TrialError
from planner.chord_locate import ChordLocator, ErrorBounds, LocateModel, error_bounds_m
from planner.cost import expected_time_s, total_times_s
from planner.density import Density
from planner.errors import PlanningError
from planner.localize import CoinLocator, DetectionGeometry, rectangle_support
from planner.optimizer import optimize
from planner.path_returns import StraightReturn
from planner.paths import (
    CurvatureSpeedLimit,
    Path,
    RasterPath,
    speed_limit_mps,
)
from planner.policies import Policy, parse_policy
from planner.profiles import Profile
from planner.returns import RuckigReturn
from planner.runout import runout_m

if TYPE_CHECKING:  # the arm model is the caller's (control.trial); planning needs none
    from drivers.robot import Robot

FloatArray = npt.NDArray[np.float64]
XY = tuple[float, float]

#: detection instants sampled by the runout check
RUNOUT_SAMPLES = 101
#: spacing of the path points a recording shows of an area plan (every pass) [m]
SCENE_POINT_SPACING_M = 0.002
#: path points a recording shows at least
SCENE_POINTS = 101


# --------------------------------------------------------------------------- the line


@dataclass(frozen=True)
class LinePlan:
    """A coin at a path coordinate 0..search_length_m: the line trial's plan (s, m)."""

    kind: ClassVar[PathKind] = PathKind.LINE
    #: the policies a comparison (``seeker campaign``) runs by default
    compared_policies: ClassVar[tuple[str, ...]] = (
        Policy.OPTIMAL.value,
        Policy.BANG_BANG.value,
        Policy.CERTAINTY_EQUIVALENCE.value,
    )
    #: the coin this plan places
    coin_type: ClassVar[type] = CoinOnPath
    #: no 2-D estimator and no straight return: the return runs back along the path
    locator: ClassVar[CoinLocator | None] = None
    straight: ClassVar[StraightReturn | None] = None
    #: the coin is not located by the chord (control.locate): the edges lie on the path
    chord: ClassVar[ChordLocator | None] = None

    policy: str
    path: Path
    profile: Profile
    returns: RuckigReturn
    #: coin estimate = detection point + this along the path (control.detect_offset_m)
    offset_m: float
    search_length_m: float
    #: path the profile and its returns need past the search interval
    runout_m: float
    #: the sensor switches off this much farther out than it switches on (sensor.hysteresis_m)
    hysteresis_m: float
    #: box (x_min, y_min, x_max, y_max) [m] of the path: every return runs along it
    motion_box_m: Box

    @property
    def available_runout_m(self) -> float:
        return self.path.length_m - self.search_length_m

    def default_coin(self, seed: int) -> CoinOnPath:
        """The coin of a trial that names none: the middle of the search interval."""
        del seed  # the line's default is not drawn
        return CoinOnPath(self.search_length_m / 2)

    def centripetal_scale(self, s_m: float) -> float:
        """The torque envelope's factor on κ·v²(peak) at s_m: the line has no speed limit."""
        del s_m
        return 1.0

    def check_reach(self, robot: Robot, elbow: int) -> None:
        """The returns run along the path, which the torque envelope checks point by point."""
        del robot, elbow

    def place(self, coin: CoinOnPath) -> Placement:
        """The coin at s on this plan: its point and the predicted times (TrialError when it
        lies outside the search interval or cannot be planned)."""
        s = coin.s_m
        L = self.search_length_m
        if not (math.isfinite(s) and 0.0 <= s <= L):
            raise TrialError(
                f"coin at s = {s!r} m is outside the search interval [0, {L:g}] m "
                "(path.search_length_m): pass --coin between 0 and the search length"
            )
        try:
            total = float(self.predicted_total_times_s(s)[0])
        except PlanningError as exc:
            raise TrialError(f"cannot plan the trial: {exc}") from None
        p, t, k = np.zeros(2), np.zeros(2), np.zeros(2)
        self.path.eval(s, p, t, k)
        predicted, detect = self._predictions(s, total)
        return Placement(float(s), (float(p[0]), float(p[1])), predicted, detect)

    def predicted_total_times_s(self, coins_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The one model of a line trial's total time [s] for each coin position [m]: what
        the trial predicts (``predicted_total_time_s``), the campaign's summary and the
        report's table and Fig. 3b use. The cost model's detection plus the Ruckig return
        from the sensing offset ahead, and for a coin under the sensor at the start (within
        the offset of s = 0) the falling edge's time plus the return to it. PlanningError
        for a coin off the interval."""
        z = np.atleast_1d(np.asarray(coins_m, dtype=float))
        totals = np.array(total_times_s(self.profile, z, self.returns, self.offset_m), float)
        for i in np.flatnonzero(z < self.offset_m):
            totals[i] = self._predictions(float(z[i]), float(totals[i]))[0]
        return totals

    def predicted_expected_time_s(self, nodes: int = 48) -> float:
        """The expectation [s] of :meth:`predicted_total_times_s` over a coin uniform on the
        search interval: the cost model's expectation with the same return and offset, its
        first offset's worth (a coin under the sensor at the start) by the falling edge."""
        ret, r = self.returns, self.offset_m
        expected = expected_time_s(self.profile, return_model=ret, sensor_radius_m=r)
        if r <= 0.0:
            return expected
        x, w = np.polynomial.legendre.leggauss(nodes)
        z = 0.5 * r * (x + 1.0)
        zero = np.zeros_like(z)
        gap = self.predicted_total_times_s(z) - ret.times_s(zero, zero, zero, z)
        return expected + 0.5 * r * float(np.sum(w * gap)) / self.profile.length_m

    def _predictions(self, coin_s_m: float, total_s: float) -> tuple[float, float]:
        """(total, detect) time [s]: the cost model's total and the rising edge's time, or for
        a coin under the sensor at the start (within the sensing radius of s = 0), which the
        controller locates by the falling edge (coin + radius + hysteresis) and then returns
        to, the falling edge's."""
        radius, profile = self.offset_m, self.profile
        if coin_s_m < radius:
            t_off = profile.time_at_position(coin_s_m + radius + self.hysteresis_m)
            if math.isfinite(t_off):
                s, v, a = profile.state_at(t_off)
                return t_off + self.returns.time_s(s, v, a, coin_s_m), t_off
        detect_at = coin_s_m - radius
        return total_s, profile.time_at_position(detect_at) if detect_at > 0 else 0.0

    def recording_meta(self) -> dict[str, object]:
        """What a recording shows of this plan (the path for Foxglove's 3D panel)."""
        return {"path_points_m": self.path.points_m(SCENE_POINTS).tolist()}

    def result_fields(self, coin_xy_m: XY) -> dict[str, object]:
        """A trial result's fields of the plan (every trial's result and summary): none."""
        del coin_xy_m  # the coin's path coordinate is every result's coin_s_m
        return {}

    def report_fields(self) -> dict[str, object]:
        """Fields of ``seeker trial``'s result beyond the trial's own: none for the line."""
        return {}

    def summary_text(self) -> str | None:
        """A line about the plan for the text result: none for the line."""
        return None


def line_plan(cfg: SeekerConfig, policy: str) -> LinePlan:
    """The line plan of ``policy``; TrialError when the path has too little runout."""
    try:
        name = RADIUS_OPTIMAL if policy == RADIUS_OPTIMAL else parse_policy(policy).value
    except PlanningError as exc:
        raise TrialError(f"{exc} (or {RADIUS_OPTIMAL})") from None
    path = path_from_config(cfg)
    ret = return_limits(cfg)
    offset = cfg.control.detect_offset_m
    try:
        profile = search_profile(cfg, name)
        runout = runout_m(profile, ret, offset, samples=RUNOUT_SAMPLES)
    except PlanningError as exc:
        raise TrialError(f"cannot plan the trial: {exc}") from None
    lp = LinePlan(
        name,
        path,
        profile,
        ret,
        offset,
        cfg.path.search_length_m,
        runout,
        cfg.sensor.hysteresis_m,
        path_box_m(path),
    )
    if runout > lp.available_runout_m + 1e-9:
        raise TrialError(
            f"policy {name} needs {runout:.3f} m of runout past the search interval but the "
            f"path has {lp.available_runout_m:.3f} m ({path.length_m:.3f} m path, "
            f"{lp.search_length_m:g} m search): lengthen the path, shorten "
            "path.search_length_m or choose another policy"
        )
    return lp


# --------------------------------------------------------------------------- the area


@dataclass(frozen=True)
class AreaPlan:
    """A coin anywhere in the rectangle of a raster: the area trial's plan (times in s,
    distances in m). Policy optimal: the optimizer's profile for the Ruckig return and the
    sensing radius, the 2-D coin estimator and the straight two-axis return to its estimate."""

    kind: ClassVar[PathKind] = PathKind.RASTER
    coin_type: ClassVar[type] = CoinInPlane
    policy: ClassVar[str] = Policy.OPTIMAL.value
    compared_policies: ClassVar[tuple[str, ...]] = (Policy.OPTIMAL.value,)

    path: RasterPath
    density: Density
    speed_limit: CurvatureSpeedLimit
    profile: Profile
    returns: RuckigReturn
    straight: StraightReturn
    locator: CoinLocator
    geometry: DetectionGeometry
    #: the rectangle the coin lies in (path.raster_origin_m, raster_size_m)
    origin_m: tuple[float, float]
    size_m: tuple[float, float]
    sensing_radius_m: float
    #: how far [m] any return (from every possible detection point to its estimate) goes
    #: beyond the path's bounding box: the real runout of the area plan
    runout_m: float = 0.0
    #: box (x_min, y_min, x_max, y_max) [m] of the path and every possible return
    motion_box_m: Box = (0.0, 0.0, 0.0, 0.0)
    #: path.raster_locate = "chord": the chord locator, the model of its manoeuvre (the
    #: predictions) and its stated error bounds; None for "first-edge" (``locator`` alone)
    chord: ChordLocator | None = None
    model: LocateModel | None = None
    bounds: ErrorBounds | None = None

    @property
    def raster_locate(self) -> str:
        """How the coin is located (path.raster_locate): "chord" or "first-edge"."""
        return "chord" if self.chord is not None else "first-edge"

    @property
    def locate_error_bound_m(self) -> float:
        """The stated worst-case error [m] of the coin estimate (before the settling)."""
        return self.bounds.worst_m if self.bounds is not None else self.locator.worst_error_m

    def default_coin(self, seed: int) -> CoinInPlane:
        """The coin of a trial that names none: uniform over the rectangle from ``seed``."""
        x, y = random_coins_m(self.origin_m, self.size_m, 1, seed)[0]
        return CoinInPlane(x, y)

    def centripetal_scale(self, s_m: float) -> float:
        """The torque envelope checks every point at the peak speed: the centripetal term is
        scaled to the speed the curvature limit allows at s_m (the profile never exceeds it)."""
        peak = max(self.profile.peak_speed_mps, 1e-9)
        vlim = float(self.speed_limit(np.array([s_m]))[0])
        return min(1.0, (vlim / peak) ** 2)

    def check_reach(self, robot: Robot, elbow: int) -> None:
        """TrialError unless the arm reaches every corner of the box of the path and returns."""
        x0, y0, x1, y1 = self.motion_box_m
        for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
            try:
                robot.ik(x, y, elbow)
            except TrialError as exc:
                raise TrialError(
                    f"the returns of this raster reach {self.runout_m:.3f} m past the path (box "
                    f"{x0:.3f}..{x1:.3f} x {y0:.3f}..{y1:.3f} m), beyond the arm: {exc}; lower "
                    "path.accel_mps2 or raise the return.accel_mps2/jerk_mps3"
                ) from None

    def place(self, coin: CoinInPlane) -> Placement:
        """The coin at (x, y) on this plan: TrialError for a coin outside the rectangle or one
        the raster never passes close enough to."""
        x, y = check_in_rectangle(self.origin_m, self.size_m, coin)
        s_det, t_det, total = self.predicted_times_s((x, y))
        if not math.isfinite(total):
            raise TrialError(
                f"the raster never passes within {self.sensing_radius_m:g} m of the coin at "
                f"({x:g}, {y:g}) m: reduce path.raster_spacing_m"
            )
        return Placement(s_det, (x, y), total, t_det)

    def predicted_times_s(self, coin_xy_m: tuple[float, float]) -> tuple[float, float, float]:
        """(detection arc length [m], detection time [s], total time [s]) for the coin at
        coin_xy_m: with the chord, the manoeuvre of :class:`planner.chord_locate.LocateModel`;
        else the straight return to the first-edge locator's estimate; NaNs when never
        detected."""
        if self.model is not None:
            pr = self.model.predict(self.profile, coin_xy_m)
            return pr.s_on_m, pr.t_on_s, pr.total_s
        s_det = self.geometry.first_detection_m(coin_xy_m)
        if not math.isfinite(s_det):
            return math.nan, math.nan, math.nan
        t_det = self.profile.time_at_position(s_det)
        start, vel, acc, goal = self.return_from(s_det)
        return s_det, t_det, t_det + self.straight.time_s(start, vel, acc, goal)

    def return_from(self, s_det: float) -> tuple[XY, XY, XY, XY]:
        """(position, velocity, acceleration, goal) of the straight return from detection
        point s_det [m] (the profile's state there, in the plane) to the locator's estimate."""
        s, v, a = self.profile.state_at(self.profile.time_at_position(s_det))
        p, t, k, goal = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
        self.path.eval(s, p, t, k)
        self.locator.estimate(s_det, goal)
        return (
            (float(p[0]), float(p[1])),
            (v * float(t[0]), v * float(t[1])),
            (a * float(t[0]) + v * v * float(k[0]), a * float(t[1]) + v * v * float(k[1])),
            (float(goal[0]), float(goal[1])),
        )

    def recording_meta(self) -> dict[str, object]:
        """What a recording shows of this plan: the raster densely enough to show every pass
        and switch-back in Foxglove's 3D panel, and how well one edge locates the coin."""
        n = max(SCENE_POINTS, int(self.path.length_m / SCENE_POINT_SPACING_M) + 1)
        return {
            "path_points_m": self.path.points_m(n).tolist(),
            "path_kind": self.kind.value,
            "locate_error_bound_m": self.locate_error_bound_m,
            "raster_locate": self.raster_locate,
        }

    def result_fields(self, coin_xy_m: XY) -> dict[str, object]:
        """A trial result's fields of the plan (every trial's result and summary): the coin's
        point (coin_s_m is its predicted first detection)."""
        return {"coin_xy_m": list(coin_xy_m)}

    def report_fields(self) -> dict[str, object]:
        """Fields of ``seeker trial``'s result beyond the trial's own: the raster's."""
        return {
            "path": self.kind.value,
            "locate_error_bound_m": self.locate_error_bound_m,
            "raster_locate": self.raster_locate,
            "raster_passes": self.path.passes,
            "raster_spacing_m": self.path.spacing_m,
        }

    def summary_text(self) -> str:
        """A line about the raster for the text result."""
        return (
            f"{self.path.passes} passes {self.path.spacing_m * 1000:.2f} mm apart; "
            f"{_HOW[self.raster_locate]} locates the coin to "
            f"{self.locate_error_bound_m * 1000:.2f} mm (worst case); the returns reach "
            f"{self.runout_m * 1000:.1f} mm past the path"
        )


#: how an area trial locates the coin (path.raster_locate), in words
_HOW = {
    "chord": "the chord (and a cross move when the side is unknown)",
    "first-edge": "one edge",
}


#: coins drawn from the prior to tabulate the density of the first detection along the path
DENSITY_SAMPLES = 20_000
DENSITY_SEED = 7
#: coins (and the rectangle's corners) whose detection points the return-envelope check
#: tries: their first detections spread over all possible ones
ENVELOPE_SAMPLES = 500
#: spacing of the detection points tried [m], and of the samples of each return [s]
DETECTION_SPACING_M = 0.003
RETURN_SAMPLE_S = 0.01
#: spacing of the path points the bounding box is taken over [m]
BOX_POINT_SPACING_M = 0.001


def area_density(geometry: DetectionGeometry, pc: PathConfig) -> Density:
    """Density along the raster of where a coin uniform over the rectangle is first seen.

    The sensor sees a coin from every pass within its radius, so a coin is found on the first
    such pass (up to r/d passes before its own strip): the planner's density is that of the
    first detection (+ r), from DENSITY_SAMPLES seeded coins.
    """
    coins = random_coins_m(pc.raster_origin_m, pc.raster_size_m, DENSITY_SAMPLES, DENSITY_SEED)
    return geometry.density(np.array(coins))


def _without_state(ap: AreaPlan) -> AreaPlan:
    """What of an area plan is kept (control.plan_store): not the parts that keep state
    while they run (the Ruckig returns, the locate model), which plan_area makes anew."""
    return replace(ap, returns=None, straight=None, model=None)  # type: ignore[arg-type]


#: area plans by configuration, planned once per process and kept on disk between processes:
#: seconds of work (the density of DENSITY_SAMPLES coins, the locators' tables, the envelope
#: of ENVELOPE_SAMPLES predicted trials) whose tables are read-only once built
AREA_PLANS: PlanStore[AreaPlan] = PlanStore(
    "area", lambda cfg: _plan_area(cfg), AreaPlan, _without_state
)


def plan_area(cfg: SeekerConfig) -> AreaPlan:
    """The raster of the configuration, its optimal profile, coin estimator and the box of
    every possible return (TrialError when the optimizer cannot plan it).

    Planned once per configuration (:data:`AREA_PLANS`: in the process, and on disk for the
    next one); each call gets its own copy of the parts that keep state while they run (the
    Ruckig returns, the locate model's scratch), so plans returned to two threads never
    share them."""
    base = AREA_PLANS.get(cfg)
    rc = cfg.ret
    straight = StraightReturn(rc.speed_mps, rc.accel_mps2, rc.jerk_mps3)
    return replace(
        base,
        returns=RuckigReturn(rc.speed_mps, rc.accel_mps2, rc.jerk_mps3),
        straight=straight,
        model=None if base.chord is None else _locate_model(base, base.chord, straight, cfg),
    )


def _locate_model(
    ap: AreaPlan, chord: ChordLocator, straight: StraightReturn, cfg: SeekerConfig
) -> LocateModel:
    """The model of the chord's manoeuvre (its predictions, dated by the sensor's latency)."""
    period = cfg.control.period_ns / 1e9
    return LocateModel(ap.path, chord, straight, period, detect_latency_s(cfg), ap.geometry)


def _plan_area(cfg: SeekerConfig) -> AreaPlan:
    """:func:`plan_area` planned afresh."""
    pc, rc = cfg.path, cfg.ret
    radius = cfg.sensor.sensing_radius_m
    path = path_from_config(cfg)
    if not isinstance(path, RasterPath):
        raise TrialError(
            f'path.kind {pc.kind!r}: a coin anywhere in an area needs path.kind = "raster"'
        )
    ret = RuckigReturn(rc.speed_mps, rc.accel_mps2, rc.jerk_mps3)
    try:
        geometry = DetectionGeometry(path, radius)
        dens = area_density(geometry, pc)
        limit = speed_limit_mps(path, pc.normal_accel_mps2)
        profile = optimize(
            path.length_m, pc.accel_mps2, dens, limit, ret, cfg.control.detect_offset_m
        )
        locator = CoinLocator(path, radius, rectangle_support(pc.raster_origin_m, pc.raster_size_m))
    except PlanningError as exc:
        raise TrialError(f"cannot plan the raster trial: {exc}") from None
    straight = StraightReturn(rc.speed_mps, rc.accel_mps2, rc.jerk_mps3)
    ap = AreaPlan(
        path,
        dens,
        limit,
        profile,
        ret,
        straight,
        locator,
        geometry,
        pc.raster_origin_m,
        pc.raster_size_m,
        radius,
    )
    coins = random_coins_m(pc.raster_origin_m, pc.raster_size_m, ENVELOPE_SAMPLES, DENSITY_SEED)
    coins += rectangle_test_coins_m(pc.raster_origin_m, pc.raster_size_m)
    if pc.raster_locate == "chord":
        ap = with_chord(ap, cfg)
        box, runout = chord_envelope_m(ap, coins)
    else:
        box, runout = return_envelope_m(ap, np.array(coins))
    return replace(ap, runout_m=runout, motion_box_m=box)


def with_chord(ap: AreaPlan, cfg: SeekerConfig) -> AreaPlan:
    """The area plan located by the chord (path.raster_locate = "chord"): its locator, the
    model of its manoeuvre (the predictions, dated by the sensor's latency) and the stated
    error bounds."""
    pc, radius, hyst = cfg.path, cfg.sensor.sensing_radius_m, cfg.sensor.hysteresis_m
    period = cfg.control.period_ns / 1e9
    try:
        chord = ChordLocator(ap.path, radius, hyst, pc.raster_origin_m, pc.raster_size_m)
    except PlanningError as exc:
        raise TrialError(f"cannot plan the raster trial: {exc}") from None
    model = _locate_model(ap, chord, ap.straight, cfg)
    bounds = error_bounds_m(
        radius,
        hyst,
        ap.path.spacing_m,
        ap.profile.peak_speed_mps * period / 2.0,
        chord.settings.cross_speed_mps * period / 2.0,
    )
    return replace(ap, chord=chord, model=model, bounds=bounds)


def chord_envelope_m(ap: AreaPlan, coins_m: list[tuple[float, float]]) -> tuple[Box, float]:
    """(box of the path and every move after a chord, its largest excursion past the path's
    box) [m] over the predicted trials of coins_m (the chord's returns and cross moves)."""
    assert ap.model is not None
    pts = ap.path.points_m(max(201, math.ceil(ap.path.length_m / BOX_POINT_SPACING_M) + 1))
    x0, y0 = float(pts[:, 0].min()), float(pts[:, 1].min())
    x1, y1 = float(pts[:, 0].max()), float(pts[:, 1].max())
    box = [x0, y0, x1, y1]
    for c in coins_m:
        ap.model.predict(ap.profile, c, box)
    runout = max(x0 - box[0], y0 - box[1], box[2] - x1, box[3] - y1, 0.0)
    return (box[0], box[1], box[2], box[3]), runout


def return_envelope_m(ap: AreaPlan, coins_m: FloatArray) -> tuple[Box, float]:
    """(box of the path and every return, the returns' largest excursion past the path's box)
    [m]: the straight return from the profile's state at every detection point (from the
    first to the last first detection of coins_m) to the locator's estimate."""
    pts = ap.path.points_m(max(201, math.ceil(ap.path.length_m / BOX_POINT_SPACING_M) + 1))
    x0, y0 = float(pts[:, 0].min()), float(pts[:, 1].min())
    x1, y1 = float(pts[:, 0].max()), float(pts[:, 1].max())
    first = ap.geometry.first_detections_m(coins_m)
    first = first[np.isfinite(first)]
    if first.size == 0:
        return (x0, y0, x1, y1), 0.0
    # every point between the earliest and the latest first detection (a superset of the
    # possible ones: the extreme returns lie between the sampled coins)
    lo, hi = float(first.min()), float(first.max())
    s_all = np.linspace(lo, hi, max(2, math.ceil((hi - lo) / DETECTION_SPACING_M) + 1))
    bx0, by0, bx1, by1 = x0, y0, x1, y1
    for s_det in s_all.tolist():
        traj = ap.straight.trajectory(*ap.return_from(s_det))
        # sampled: Ruckig's Trajectory.position_extrema misses the overshoot of these moves
        for ts in np.linspace(
            0.0, traj.duration, max(2, math.ceil(traj.duration / RETURN_SAMPLE_S) + 1)
        ):
            (qx, qy), _, _ = traj.at_time(float(ts))
            bx0, bx1 = min(bx0, qx), max(bx1, qx)
            by0, by1 = min(by0, qy), max(by1, qy)
    runout = max(x0 - bx0, y0 - by0, bx1 - x1, by1 - y1, 0.0)
    return (bx0, by0, bx1, by1), runout


# --------------------------------------------------------------------------- the decision

#: what a search runs
SearchPlan = LinePlan | AreaPlan


def plan_search(cfg: SeekerConfig, policy: str) -> SearchPlan:
    """The plan of the configuration's search: a LinePlan, or an AreaPlan for a raster
    (policy optimal only). TrialError/ConfigError with the fix when it cannot be run.
    The one place a line and an area are told apart."""
    if cfg.path.kind == PathKind.RASTER:
        if policy != AreaPlan.policy:
            raise ConfigError(
                "--policy", policy, "optimal (the raster runs the optimizer's profile)"
            )
        return plan_area(cfg)
    if cfg.path.kind != PathKind.LINE:
        raise TrialError(
            f"path.kind {cfg.path.kind!r}: a trial runs on a line or a raster; plan it with "
            f"seeker plan --path {cfg.path.kind}"
        )
    return line_plan(cfg, policy)
