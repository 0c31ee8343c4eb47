"""Optimal search along any path: speed limit, target density, optimum and the naive baseline.

:func:`plan_path` composes the pieces for a :class:`~planner.paths.Path`: the speed limit
from the normal-acceleration bound at each curvature (and any extra limit, e.g. from the
arm's joint speeds and torques, computed outside the planner), the target density on the
path (for a raster: from the target's density over the rectangle), the optimizer's profile,
and the naive baseline of issue 7 — the straight-line optimum slowed everywhere to the
path's lowest limit (the switch-back limit of a raster). Both are evaluated with the same
return model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.cost import expected_time_s
from planner.density import Density, uniform
from planner.errors import PlanningError
from planner.optimizer import Grid, optimize
from planner.paths import CurvatureSpeedLimit, Path, RasterPath, speed_limit_mps
from planner.profiles import Profile
from planner.returns import IdealReturn, ReturnModel
from planner.runout import runout_m

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PathPlan:
    """The optimum on a path and its naive baseline (times in s, distances in m)."""

    path: Path
    density: Density
    speed_limit: CurvatureSpeedLimit
    profile: Profile
    expected_time_s: float
    naive_profile: Profile
    naive_expected_time_s: float
    runout_m: float

    @property
    def saving(self) -> float:
        """Fraction of the naive expected time the optimum saves (0.4 = 40 % faster)."""
        return 1.0 - self.expected_time_s / self.naive_expected_time_s


def plan_path(
    path: Path,
    accel_mps2: float,
    normal_accel_mps2: float,
    density: Density | None = None,
    extra_limit: float | Callable[[FloatArray], FloatArray] | None = None,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
    grid: Grid | None = None,
) -> PathPlan:
    """Plan the optimal search along ``path`` (whole path searched, from s = 0).

    density: on the path's arc length (default: a raster's area-uniform density, or uniform
    along any other path); extra_limit [m/s]: combined with the curvature limit by the
    minimum; return_model: for the optimizer and the evaluation (default ideal, A).
    """
    dens = density
    if dens is None:
        dens = path.density() if isinstance(path, RasterPath) else uniform(path.length_m)
    if abs(dens.length_m - path.length_m) > 1e-9 * max(1.0, path.length_m):
        raise PlanningError(
            f"density covers 0..{dens.length_m:g} m but the path is {path.length_m:g} m long; "
            "give a density over the whole path"
        )
    ret = return_model if return_model is not None else IdealReturn(accel_mps2)
    limit = speed_limit_mps(path, normal_accel_mps2, extra_limit)
    profile = optimize(path.length_m, accel_mps2, dens, limit, ret, sensor_radius_m, grid)
    return path_plan_of(path, profile, dens, limit, accel_mps2, ret, sensor_radius_m, grid)


def path_plan_of(
    path: Path,
    profile: Profile,
    density: Density,
    limit: CurvatureSpeedLimit,
    accel_mps2: float,
    return_model: ReturnModel,
    sensor_radius_m: float,
    grid: Grid | None = None,
) -> PathPlan:
    """The PathPlan of ``profile`` planned along ``path`` for ``density`` and ``limit``: its
    expected time, runout and the naive baseline (the optimum at the lowest limit)."""
    naive = optimize(
        path.length_m, accel_mps2, density, limit.min_mps(), return_model, sensor_radius_m, grid
    )
    return PathPlan(
        path=path,
        density=density,
        speed_limit=limit,
        profile=profile,
        expected_time_s=expected_time_s(profile, density, return_model, sensor_radius_m),
        naive_profile=naive,
        naive_expected_time_s=expected_time_s(naive, density, return_model, sensor_radius_m),
        runout_m=runout_m(profile, return_model, sensor_radius_m),
    )
