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
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from control.computed_torque import torque_envelope
from control.trial import TrialPlan, path_from_config, return_limits, torque_limits_nm
from drivers.config import PathConfig, ReturnConfig, SeekerConfig
from drivers.errors import TrialError
from drivers.robot import Robot
from planner.density import Density
from planner.errors import PlanningError
from planner.localize import CoinLocator, DetectionGeometry, rectangle_support
from planner.optimizer import optimize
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
    pc: PathConfig, rc: ReturnConfig, sensing_radius_m: float, offset_m: float
) -> AreaPlan:
    path = path_from_config(pc, sensing_radius_m)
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
    return AreaPlan(path, dens, limit, profile, ret, straight, locator, geometry)


def plan_area(cfg: SeekerConfig) -> AreaPlan:
    """The raster, its optimal profile and coin estimator for the configuration (cached)."""
    return _plan_area(cfg.path, cfg.ret, cfg.sensor.sensing_radius_m, cfg.control.detect_offset_m)


def predicted_times_s(ap: AreaPlan, coin_xy_m: tuple[float, float]) -> tuple[float, float, float]:
    """(detection arc length [m], detection time [s], total time [s]) for the coin at
    coin_xy_m with the straight return to the locator's estimate; NaNs when never detected."""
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
        runout_m=0.0,
        envelope=envelope,
        start_q_rad=ik(start[0], start[1]),
        locator=ap.locator,
        straight=ap.straight,
    )
