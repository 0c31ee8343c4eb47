"""One entry point for a search profile: closed form where it applies, the optimizer otherwise.

``seeker plan`` and a trial both go through :func:`solve`, so the profile a trial runs is
the one the planner reports. The closed forms are optimal only for the paper's problem
(uniform density, ideal return, no speed limit, zero sensing radius); ``Solver.AUTO`` uses
them there (and for the two baselines, which are closed forms by definition) and the
numerical optimizer for the optimal policy anywhere else.
"""

from __future__ import annotations

from enum import StrEnum

from planner.density import Density
from planner.errors import PlanningError
from planner.optimizer import Grid, SpeedLimit, optimize
from planner.policies import Policy, parse_policy, plan
from planner.profiles import Profile
from planner.returns import IdealReturn, ReturnModel


class Solver(StrEnum):
    AUTO = "auto"
    CLOSED_FORM = "closed-form"
    NUMERIC = "numeric"


def parse_solver(name: str) -> Solver:
    try:
        return Solver(name)
    except ValueError:
        choices = ", ".join(s.value for s in Solver)
        raise PlanningError(f"unknown solver {name!r}; choose one of: {choices}") from None


def is_paper_problem(
    density: Density | None,
    vmax: SpeedLimit | None,
    return_model: ReturnModel | None,
    sensor_radius_m: float,
) -> bool:
    """True when the closed-form optimum is the true optimum."""
    return (
        (density is None or density.is_uniform)
        and vmax is None
        and sensor_radius_m == 0.0
        and (return_model is None or isinstance(return_model, IdealReturn))
    )


def solve(
    policy: Policy | str,
    length_m: float,
    accel_mps2: float,
    density: Density | None = None,
    vmax: SpeedLimit | None = None,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
    solver: Solver | str = Solver.AUTO,
    grid: Grid | None = None,
) -> tuple[Profile, Solver]:
    """The profile for ``policy`` and the solver that produced it (never AUTO).

    PlanningError when the request contradicts itself: a baseline policy with the numeric
    solver, or a closed form that exceeds a constant speed limit.
    """
    pol = policy if isinstance(policy, Policy) else parse_policy(policy)
    sol = solver if isinstance(solver, Solver) else parse_solver(solver)
    if sol is Solver.AUTO:
        paper = is_paper_problem(density, vmax, return_model, sensor_radius_m)
        sol = Solver.CLOSED_FORM if (paper or pol is not Policy.OPTIMAL) else Solver.NUMERIC
    if sol is Solver.NUMERIC:
        if pol is not Policy.OPTIMAL:
            raise PlanningError(
                f"the numeric solver optimises the profile; it cannot produce the {pol.value} "
                "baseline; drop --solver or use --policy optimal"
            )
        prof = optimize(length_m, accel_mps2, density, vmax, return_model, sensor_radius_m, grid)
        return prof, sol
    prof = plan(pol, length_m, accel_mps2)
    if isinstance(vmax, int | float) and prof.peak_speed_mps > float(vmax) * (1 + 1e-12):
        fix = (
            "use the numeric solver (--solver numeric or auto) to respect it"
            if pol is Policy.OPTIMAL
            else "only --policy optimal (numeric solver) respects a speed limit"
        )
        raise PlanningError(
            f"the closed-form {pol.value} profile peaks at {prof.peak_speed_mps:.4g} m/s, above "
            f"--vmax {float(vmax):g} m/s; {fix}"
        )
    return prof, sol
