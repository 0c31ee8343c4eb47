"""A trial with the coin anywhere in an area: the raster scan of issue 7, end to end.

:func:`prepare_area_trial` is :func:`control.trial.prepare_trial` for a coin at a point
(x, y) [m] of the rectangle path.raster_origin_m + raster_size_m: the raster path
(:func:`control.trial.path_from_config`), the target density along it (uniform over the
rectangle's area, none on the lead-in passes and switch-backs), the speed limit from the
normal-acceleration bound, the optimizer's profile for the Ruckig return and the sensing
radius, the 2-D coin estimator (:class:`planner.localize.CoinLocator`) and the straight
two-axis return to its estimate, which the controller executes
(:class:`control.reference.ReferenceStreamer`) and the prediction uses.

The planning is cached per path/return/sensor configuration (a campaign plans once).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from control.computed_torque import torque_envelope
from control.loop import detect_latency_s
from control.plans import path_from_config, return_limits
from control.trial import TrialPlan, torque_limits_nm
from drivers.config import PathConfig, ReturnConfig, SeekerConfig
from drivers.errors import TrialError
from drivers.robot import Robot
from planner.chord_locate import ChordLocator, ErrorBounds, LocateModel, error_bounds_m
from planner.density import Density
from planner.errors import PlanningError
from planner.localize import CoinLocator, DetectionGeometry, rectangle_support
from planner.optimizer import optimize
from planner.path_plan import PathPlan
from planner.path_returns import StraightReturn
from planner.paths import CurvatureSpeedLimit, RasterPath, speed_limit_mps
from planner.profiles import Profile
from planner.returns import RuckigReturn

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class AreaPlan:
    """The coin-independent part of an area trial (times in s, distances in m)."""

    path: RasterPath
    density: Density
    speed_limit: CurvatureSpeedLimit
    profile: Profile
    returns: RuckigReturn
    straight: StraightReturn
    locator: CoinLocator
    geometry: DetectionGeometry
    #: how far [m] any return (from every possible detection point to its estimate) goes
    #: beyond the path's bounding box: the real runout of the area plan
    runout_m: float = 0.0
    #: box (x_min, y_min, x_max, y_max) [m] of the path and every possible return
    motion_box_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    #: path.raster_locate = "chord": the chord locator, the model of its manoeuvre (the
    #: predictions) and its stated error bounds; None for "first-edge" (``locator`` alone)
    chord: ChordLocator | None = None
    model: LocateModel | None = None
    bounds: ErrorBounds | None = None

    @property
    def locate_error_bound_m(self) -> float:
        """The stated worst-case error [m] of the coin estimate (before the settling)."""
        return self.bounds.worst_m if self.bounds is not None else self.locator.worst_error_m


#: coins drawn from the prior to tabulate the density of the first detection along the path
DENSITY_SAMPLES = 20_000
DENSITY_SEED = 7


def area_density(geometry: DetectionGeometry, pc: PathConfig) -> Density:
    """Density along the raster of where a coin uniform over the rectangle is first seen.

    The sensor sees a coin from every pass within its radius, so a coin is found on the first
    such pass (up to r/d passes before its own strip): the planner's density is that of the
    first detection (+ r), from DENSITY_SAMPLES seeded coins.
    """
    coins = random_coins_m(pc.raster_origin_m, pc.raster_size_m, DENSITY_SAMPLES, DENSITY_SEED)
    return geometry.density(np.array(coins))


@functools.lru_cache(maxsize=8)
def _plan_area(
    pc: PathConfig,
    rc: ReturnConfig,
    sensing_radius_m: float,
    offset_m: float,
    hysteresis_m: float,
    period_s: float,
    reaction_s: float,
) -> AreaPlan:
    path = path_from_config(pc, sensing_radius_m, hysteresis_m)
    if not isinstance(path, RasterPath):
        raise TrialError(
            f'path.kind {pc.kind!r}: a coin anywhere in an area needs path.kind = "raster"'
        )
    ret = RuckigReturn(rc.speed_mps, rc.accel_mps2, rc.jerk_mps3)
    try:
        geometry = DetectionGeometry(path, sensing_radius_m)
        dens = area_density(geometry, pc)
        limit = speed_limit_mps(path, pc.normal_accel_mps2)
        profile = optimize(path.length_m, pc.accel_mps2, dens, limit, ret, offset_m)
        locator = CoinLocator(
            path, sensing_radius_m, rectangle_support(pc.raster_origin_m, pc.raster_size_m)
        )
    except PlanningError as exc:
        raise TrialError(f"cannot plan the raster trial: {exc}") from None
    straight = StraightReturn(rc.speed_mps, rc.accel_mps2, rc.jerk_mps3)
    ap = AreaPlan(path, dens, limit, profile, ret, straight, locator, geometry)
    coins = random_coins_m(pc.raster_origin_m, pc.raster_size_m, ENVELOPE_SAMPLES, DENSITY_SEED)
    coins += rectangle_test_coins_m(pc.raster_origin_m, pc.raster_size_m)
    if pc.raster_locate == "chord":
        try:
            chord = ChordLocator(
                path, sensing_radius_m, hysteresis_m, pc.raster_origin_m, pc.raster_size_m
            )
        except PlanningError as exc:
            raise TrialError(f"cannot plan the raster trial: {exc}") from None
        model = LocateModel(path, chord, straight, period_s, reaction_s, geometry)
        bounds = error_bounds_m(
            sensing_radius_m,
            hysteresis_m,
            path.spacing_m,
            profile.peak_speed_mps * period_s / 2.0,
            chord.settings.cross_speed_mps * period_s / 2.0,
        )
        ap = replace(ap, chord=chord, model=model, bounds=bounds)
        box, runout = chord_envelope_m(ap, coins)
    else:
        box, runout = return_envelope_m(ap, np.array(coins))
    return replace(ap, runout_m=runout, motion_box_m=box)


def rectangle_test_coins_m(
    origin_m: tuple[float, float], size_m: tuple[float, float]
) -> list[tuple[float, float]]:
    """The rectangle's corners and edge midpoints [m]: coins the envelope always tries."""
    (x0, y0), (w, h) = origin_m, size_m
    return [(x0 + fx * w, y0 + fy * h) for fx in (0.0, 0.5, 1.0) for fy in (0.0, 0.5, 1.0)]


def chord_envelope_m(
    ap: AreaPlan, coins_m: list[tuple[float, float]]
) -> tuple[tuple[float, float, float, float], float]:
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


#: coins (and the rectangle's corners) whose detection points the return-envelope check
#: tries: their first detections spread over all possible ones
ENVELOPE_SAMPLES = 500
#: spacing of the detection points tried [m], and of the samples of each return [s]
DETECTION_SPACING_M = 0.003
RETURN_SAMPLE_S = 0.01
#: spacing of the path points the bounding box is taken over [m]
BOX_POINT_SPACING_M = 0.001


def return_envelope_m(
    ap: AreaPlan, coins_m: FloatArray
) -> tuple[tuple[float, float, float, float], float]:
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
    p, t, k, goal = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    for s_det in s_all.tolist():
        s, v, a = ap.profile.state_at(ap.profile.time_at_position(s_det))
        ap.path.eval(s, p, t, k)
        ap.locator.estimate(s_det, goal)
        traj = ap.straight.trajectory(
            (float(p[0]), float(p[1])),
            (v * float(t[0]), v * float(t[1])),
            (a * float(t[0]) + v * v * float(k[0]), a * float(t[1]) + v * v * float(k[1])),
            (float(goal[0]), float(goal[1])),
        )
        # sampled: Ruckig's Trajectory.position_extrema misses the overshoot of these moves
        for ts in np.linspace(
            0.0, traj.duration, max(2, math.ceil(traj.duration / RETURN_SAMPLE_S) + 1)
        ):
            (qx, qy), _, _ = traj.at_time(float(ts))
            bx0, bx1 = min(bx0, qx), max(bx1, qx)
            by0, by1 = min(by0, qy), max(by1, qy)
    runout = max(x0 - bx0, y0 - by0, bx1 - x1, by1 - y1, 0.0)
    return (bx0, by0, bx1, by1), runout


#: what an area plan depends on (the cache key of the plans of one configuration)
AreaKey = tuple[PathConfig, ReturnConfig, float, float, float, float, float]


def _area_key(cfg: SeekerConfig) -> AreaKey:
    return (
        cfg.path,
        cfg.ret,
        cfg.sensor.sensing_radius_m,
        cfg.control.detect_offset_m,
        cfg.sensor.hysteresis_m,
        cfg.control.period_ns / 1e9,
        detect_latency_s(cfg),
    )


def plan_area(cfg: SeekerConfig) -> AreaPlan:
    """The raster, its optimal profile and coin estimator for the configuration (cached)."""
    return _plan_area(*_area_key(cfg))


#: coins (seeded, uniform over the rectangle) of an area plan's expected time
EXPECTED_COINS = 400
EXPECTED_SEED = 0


def expected_time_s(
    ap: AreaPlan,
    origin_m: tuple[float, float],
    size_m: tuple[float, float],
    profile: Profile | None = None,
    coins: int = EXPECTED_COINS,
    seed: int = EXPECTED_SEED,
) -> float:
    """The area plan's expected total time [s]: the mean of :func:`predicted_times_s` (the
    search, the localisation and the return, as the controller runs them) over ``coins``
    seeded coins uniform over the rectangle; ``profile``: another search profile on the same
    plan (the naive one). The one number seeker plan, campaign and report say."""
    pl = ap if profile is None else replace(ap, profile=profile)
    sample = random_coins_m(origin_m, size_m, coins, seed)
    return float(np.mean([predicted_times_s(pl, c)[2] for c in sample]))


def naive_profile(ap: AreaPlan, accel_mps2: float, offset_m: float) -> Profile:
    """The naive baseline of an area plan (issue 7): the straight-line optimum slowed to the
    path's lowest speed limit everywhere, for the same density and return."""
    return optimize(
        ap.path.length_m, accel_mps2, ap.density, ap.speed_limit.min_mps(), ap.returns, offset_m
    )


def area_path_plan(cfg: SeekerConfig) -> PathPlan:
    """The area plan of the configuration as a :class:`planner.path_plan.PathPlan`: its
    profile and the naive one, each with :func:`expected_time_s` (the localisation
    included). What ``seeker plan --path raster``, a raster campaign's summary and
    ``seeker report`` say (cached: computed once per configuration)."""
    return _area_path_plan(*_area_key(cfg))


@functools.lru_cache(maxsize=8)
def _area_path_plan(
    pc: PathConfig,
    rc: ReturnConfig,
    sensing_radius_m: float,
    offset_m: float,
    hysteresis_m: float,
    period_s: float,
    reaction_s: float,
) -> PathPlan:
    ap = _plan_area(pc, rc, sensing_radius_m, offset_m, hysteresis_m, period_s, reaction_s)
    try:
        naive = naive_profile(ap, pc.accel_mps2, offset_m)
    except PlanningError as exc:
        raise TrialError(f"cannot plan the naive raster profile: {exc}") from None
    return PathPlan(
        path=ap.path,
        density=ap.density,
        speed_limit=ap.speed_limit,
        profile=ap.profile,
        expected_time_s=expected_time_s(ap, pc.raster_origin_m, pc.raster_size_m),
        naive_profile=naive,
        naive_expected_time_s=expected_time_s(
            ap, pc.raster_origin_m, pc.raster_size_m, profile=naive
        ),
        runout_m=ap.runout_m,
    )


def predicted_times_s(ap: AreaPlan, coin_xy_m: tuple[float, float]) -> tuple[float, float, float]:
    """(detection arc length [m], detection time [s], total time [s]) for the coin at
    coin_xy_m: with the chord, the manoeuvre of :class:`planner.chord_locate.LocateModel`;
    else the straight return to the first-edge locator's estimate; NaNs when never detected."""
    if ap.model is not None:
        pr = ap.model.predict(ap.profile, coin_xy_m)
        return pr.s_on_m, pr.t_on_s, pr.total_s
    s_det = ap.geometry.first_detection_m(coin_xy_m)
    if not math.isfinite(s_det):
        return math.nan, math.nan, math.nan
    t_det = ap.profile.time_at_position(s_det)
    s, v, a = ap.profile.state_at(t_det)
    p, t, k = np.empty(2), np.empty(2), np.empty(2)
    ap.path.eval(s, p, t, k)
    goal = np.empty(2)
    ap.locator.estimate(s_det, goal)
    t_ret = ap.straight.time_s(
        (float(p[0]), float(p[1])),
        (v * float(t[0]), v * float(t[1])),
        (a * float(t[0]) + v * v * float(k[0]), a * float(t[1]) + v * v * float(k[1])),
        (float(goal[0]), float(goal[1])),
    )
    return s_det, t_det, t_det + t_ret


def random_coins_m(
    origin_m: tuple[float, float], size_m: tuple[float, float], n: int, seed: int
) -> list[tuple[float, float]]:
    """n coin positions [m] uniform over the rectangle (seeded, reproducible)."""
    rng = np.random.default_rng(seed)
    x = origin_m[0] + rng.uniform(0.0, size_m[0], n)
    y = origin_m[1] + rng.uniform(0.0, size_m[1], n)
    return [(float(a), float(b)) for a, b in zip(x, y, strict=True)]


def _check_reach(robot: Robot, elbow: int, ap: AreaPlan) -> None:
    """TrialError unless the arm reaches every corner of the box of the path and returns."""
    x0, y0, x1, y1 = ap.motion_box_m
    for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        try:
            robot.ik(x, y, elbow)
        except TrialError as exc:
            raise TrialError(
                f"the returns of this raster reach {ap.runout_m:.3f} m past the path (box "
                f"{x0:.3f}..{x1:.3f} x {y0:.3f}..{y1:.3f} m), beyond the arm: {exc}; lower "
                "path.accel_mps2 or raise the return.accel_mps2/jerk_mps3"
            ) from None


def prepare_area_trial(
    cfg: SeekerConfig, robot: Robot, coin_xy_m: tuple[float, float]
) -> TrialPlan:
    """Validate and plan a raster trial with the coin at coin_xy_m (x, y) [m].

    Raises TrialError before anything moves: not a raster configuration, a coin outside the
    rectangle, a path the arm cannot reach or follow within its torque limits.
    """
    pc = cfg.path
    x, y = (float(c) for c in coin_xy_m)
    (x0, y0), (w, h) = pc.raster_origin_m, pc.raster_size_m
    if not (math.isfinite(x) and math.isfinite(y) and x0 <= x <= x0 + w and y0 <= y <= y0 + h):
        raise TrialError(
            f"coin at ({x!r}, {y!r}) m is outside the raster rectangle x {x0:g}..{x0 + w:g}, "
            f"y {y0:g}..{y0 + h:g} m (path.raster_origin_m/raster_size_m): pass a point inside"
        )
    ap = plan_area(cfg)
    r = cfg.sensor.sensing_radius_m
    s_det, t_det, total = predicted_times_s(ap, (x, y))
    if not math.isfinite(total):
        raise TrialError(
            f"the raster never passes within {r:g} m of the coin at ({x:g}, {y:g}) m: "
            "reduce path.raster_spacing_m"
        )
    elbow = cfg.arm.elbow_sign
    path = ap.path
    pa, ta, ka = np.zeros(2), np.zeros(2), np.zeros(2)
    peak = max(ap.profile.peak_speed_mps, 1e-9)

    def ik(px: float, py: float) -> tuple[float, float]:
        return robot.ik(px, py, elbow)

    def sample(s: float) -> tuple[float, float, float, float, float, float]:
        # the envelope checks every point at the peak speed; the centripetal term is scaled
        # to the speed the curvature limit allows there (the profile never exceeds it)
        path.eval(s, pa, ta, ka)
        vlim = float(ap.speed_limit(np.array([s]))[0])
        f = min(1.0, (vlim / peak) ** 2)
        return float(pa[0]), float(pa[1]), float(ta[0]), float(ta[1]), ka[0] * f, ka[1] * f

    envelope = torque_envelope(
        robot.model,
        robot.tool_frame_id,
        ik,
        sample,
        path.length_m,
        peak,
        max(pc.accel_mps2, cfg.ret.accel_mps2),
        torque_limits_nm(cfg),
        cfg.arm.max_joint_speed_rad_s,
        fraction=cfg.control.envelope_fraction,
        samples=max(201, math.ceil(path.length_m / 0.002)),
    )
    _check_reach(robot, elbow, ap)
    start = sample(0.0)
    return TrialPlan(
        policy="optimal",
        coin_s_m=s_det,
        coin_xy_m=(x, y),
        profile=ap.profile,
        path=path,
        returns=return_limits(cfg),
        predicted_total_time_s=total,
        predicted_detect_time_s=t_det,
        runout_m=ap.runout_m,
        envelope=envelope,
        start_q_rad=ik(start[0], start[1]),
        locator=ap.locator,
        straight=ap.straight,
        search=ap,
        motion_box_m=ap.motion_box_m,
        chord=ap.chord,
    )
