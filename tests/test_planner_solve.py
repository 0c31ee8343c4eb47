"""planner.solve: the closed form where it is optimal, the optimizer elsewhere."""

from __future__ import annotations

import pytest

from planner.cost import expected_time_s
from planner.density import Density, uniform
from planner.errors import PlanningError
from planner.policies import Policy, plan
from planner.returns import IdealReturn, ReturnModel, RuckigReturn
from planner.solve import Solver, is_paper_problem, solve


def test_auto_picks_closed_form_on_the_paper_problem() -> None:
    prof, used = solve(Policy.OPTIMAL, 1.0, 1.0, uniform(1.0), None, IdealReturn(1.0))
    assert used is Solver.CLOSED_FORM
    assert prof.segments == plan(Policy.OPTIMAL, 1.0, 1.0).segments


@pytest.mark.parametrize(
    ("density", "vmax", "ret_kind", "radius"),
    [
        (Density([0, 1], [1, 2]), None, None, 0.0),
        (None, 0.4, None, 0.0),
        (None, None, None, 0.015),
        (None, None, "ruckig", 0.0),
    ],
)
def test_auto_goes_numeric_off_the_paper_and_does_better(
    density: Density | None, vmax: float | None, ret_kind: str | None, radius: float
) -> None:
    # built here, not in the parameter list: module-level Ruckig objects outlive the
    # interpreter's nanobind teardown and it reports them as leaks
    ret: ReturnModel | None = RuckigReturn(2.0, 1.0, 200.0) if ret_kind == "ruckig" else None
    assert not is_paper_problem(density, vmax, ret, radius)
    prof, used = solve(Policy.OPTIMAL, 1.0, 1.0, density, vmax, ret, radius)
    assert used is Solver.NUMERIC and prof.policy == "numeric"
    j_num = expected_time_s(prof, density, ret, radius)
    if vmax is None:  # the closed form is feasible: the optimum must not lose to it
        closed = plan(Policy.OPTIMAL, 1.0, 1.0)
        assert j_num <= expected_time_s(closed, density, ret, radius) + 1e-6
    else:
        assert prof.peak_speed_mps <= vmax * (1 + 1e-9)


def test_baselines_stay_closed_form_and_contradictions_are_refused() -> None:
    prof, used = solve("bang-bang", 1.0, 1.0, sensor_radius_m=0.015)
    assert used is Solver.CLOSED_FORM and prof.policy == "bang-bang"
    with pytest.raises(PlanningError, match="cannot produce"):
        solve("bang-bang", 1.0, 1.0, solver="numeric")
    with pytest.raises(PlanningError, match="above --vmax"):
        solve("optimal", 1.0, 1.0, vmax=0.2, solver="closed-form")
    with pytest.raises(PlanningError, match="unknown solver"):
        solve("optimal", 1.0, 1.0, solver="magic")
