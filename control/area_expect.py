"""An area plan's one expected total time, and its naive baseline (issue 25).

:func:`expected_time_s` is the mean of the trial's own prediction
(:meth:`control.plans.AreaPlan.predicted_times_s`: the search, the localisation and the
return, as the controller runs them) over :data:`EXPECTED_COINS` seeded coins uniform over the
rectangle. :func:`area_path_plan` puts the area plan's profile and the naive one, each with
that number, in a :class:`planner.path_plan.PathPlan`: what ``seeker plan --path raster``, a
raster campaign's summary and ``seeker report`` say.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from control.coins import random_coins_m
from control.plan_store import PlanStore
from control.plans import AreaPlan, plan_area
from drivers.config import SeekerConfig
from drivers.errors import TrialError
from planner.errors import PlanningError
from planner.optimizer import optimize
from planner.path_plan import PathPlan
from planner.profiles import Profile

__all__ = ["EXPECTED_COINS", "EXPECTED_SEED", "area_path_plan", "expected_time_s", "naive_profile"]

#: coins (seeded, uniform over the rectangle) of an area plan's expected time
EXPECTED_COINS = 400
EXPECTED_SEED = 0


def expected_time_s(
    ap: AreaPlan,
    profile: Profile | None = None,
    coins: int = EXPECTED_COINS,
    seed: int = EXPECTED_SEED,
) -> float:
    """The area plan's expected total time [s]: the mean of the trial's prediction over
    ``coins`` seeded coins uniform over its rectangle; ``profile``: another search profile on
    the same plan (the naive one)."""
    pl = ap if profile is None else replace(ap, profile=profile)
    sample = random_coins_m(ap.origin_m, ap.size_m, coins, seed)
    return float(np.mean([pl.predicted_times_s(c)[2] for c in sample]))


def naive_profile(ap: AreaPlan, accel_mps2: float, offset_m: float) -> Profile:
    """The naive baseline of an area plan (issue 7): the straight-line optimum slowed to the
    path's lowest speed limit everywhere, for the same density and return."""
    return optimize(
        ap.path.length_m, accel_mps2, ap.density, ap.speed_limit.min_mps(), ap.returns, offset_m
    )


def area_path_plan(cfg: SeekerConfig, ap: AreaPlan | None = None) -> PathPlan:
    """The area plan of the configuration (``ap``: already planned for it) as a PathPlan: its
    profile and the naive one, each with :func:`expected_time_s` (the localisation
    included). Computed once per configuration (a PathPlan is read-only; its expected times
    predict hundreds of trials), and kept on disk for the next process
    (control.plan_store)."""
    if ap is not None:
        return _PATH_PLANS.get(cfg, lambda c: _area_path_plan(c, ap))
    return _PATH_PLANS.get(cfg)


#: area path plans by configuration, in this process and on disk
_PATH_PLANS: PlanStore[PathPlan] = PlanStore(
    "area-expect", lambda cfg: _area_path_plan(cfg, plan_area(cfg)), PathPlan
)


def _area_path_plan(cfg: SeekerConfig, ap: AreaPlan) -> PathPlan:
    try:
        naive = naive_profile(ap, cfg.path.accel_mps2, cfg.control.detect_offset_m)
    except PlanningError as exc:
        raise TrialError(f"cannot plan the naive raster profile: {exc}") from None
    return PathPlan(
        path=ap.path,
        density=ap.density,
        speed_limit=ap.speed_limit,
        profile=ap.profile,
        expected_time_s=expected_time_s(ap),
        naive_profile=naive,
        naive_expected_time_s=expected_time_s(ap, profile=naive),
        runout_m=ap.runout_m,
    )
