"""The numerical optimizer against the closed form, and its behaviour off the paper's problem."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.cost import expected_time_s
from planner.density import Density
from planner.errors import InfeasibleError, PlanningError
from planner.optimizer import Grid, optimize
from planner.policies import OPTIMAL_EXPECTED_TIME, Policy, plan
from planner.profiles import Profile
from planner.returns import RuckigReturn

SQRT2 = math.sqrt(2.0)


@pytest.fixture(scope="module")
def numeric_unit() -> Profile:
    return optimize(1.0, 1.0)


def test_numeric_reproduces_closed_form(numeric_unit: Profile) -> None:
    prof = numeric_unit
    j = expected_time_s(prof)
    assert abs(j - OPTIMAL_EXPECTED_TIME) < 1e-4
    assert j >= OPTIMAL_EXPECTED_TIME - 1e-9  # no feasible profile beats the optimum


def test_numeric_profile_is_the_papers(numeric_unit: Profile) -> None:
    prof = numeric_unit
    closed = plan(Policy.OPTIMAL, 1.0, 1.0)
    first = prof.segments[0]
    assert first.accel_mps2 == pytest.approx(1.0)
    assert first.s_end_m == pytest.approx(3.0 - 2.0 * SQRT2, abs=2.0 / 200)
    t = np.linspace(0.0, closed.arrival_time_s, 300)
    _, v_closed, _ = closed.states_at(t)
    _, v_num, _ = prof.states_at(t)
    assert np.max(np.abs(v_num - v_closed)) < 0.02 * closed.peak_speed_mps
    assert prof.arrival_time_s == pytest.approx(2.0 + SQRT2, rel=0.01)


def test_numeric_scales_like_the_closed_form() -> None:
    L, A = 0.5, 2.0
    j = expected_time_s(optimize(L, A))
    assert j == pytest.approx(OPTIMAL_EXPECTED_TIME * math.sqrt(L / A), rel=1e-4)


def test_speed_limit_is_respected_and_never_beats_the_unconstrained(numeric_unit: Profile) -> None:
    free = expected_time_s(numeric_unit)
    previous = free
    for vmax in (0.5, 0.3, 0.15):
        prof = optimize(1.0, 1.0, vmax=vmax)
        assert prof.peak_speed_mps <= vmax * (1 + 1e-9)
        j = expected_time_s(prof)
        assert j >= previous - 1e-9
        previous = j

    def bump(s: np.ndarray) -> np.ndarray:
        return np.where(np.abs(s - 0.5) < 0.1, 0.2, 5.0)

    prof = optimize(1.0, 1.0, vmax=bump)
    s = np.linspace(0.41, 0.59, 50)
    speeds = np.array([prof.speed_at_position(float(x)) for x in s])
    assert np.all(speeds <= 0.2 + 1e-9)
    assert expected_time_s(prof) > free


def test_infeasible_speed_limit_is_explained() -> None:
    with pytest.raises(InfeasibleError, match="vmax"):
        optimize(1.0, 1.0, vmax=lambda s: np.where(s > 0.5, 0.0, 1.0))
    with pytest.raises(PlanningError, match="speed limit"):
        optimize(1.0, 1.0, vmax=-1.0)


def test_non_uniform_densities() -> None:
    rising = Density([0.0, 1.0], [0.2, 1.8])
    falling = Density([0.0, 1.0], [1.8, 0.2])
    j_rise = expected_time_s(optimize(1.0, 1.0, rising), rising)
    j_fall = expected_time_s(optimize(1.0, 1.0, falling), falling)
    assert j_rise > OPTIMAL_EXPECTED_TIME > j_fall
    closed = plan(Policy.OPTIMAL, 1.0, 1.0)
    # the optimizer does at least as well as the paper's profile on the prior it is given
    assert j_rise <= expected_time_s(closed, rising) + 1e-9
    assert j_fall <= expected_time_s(closed, falling) + 1e-9


def test_sensing_radius_optimum_beats_the_papers_profile() -> None:
    r = 0.015
    closed = plan(Policy.OPTIMAL, 1.0, 1.0)
    prof = optimize(1.0, 1.0, sensor_radius_m=r)
    assert prof.search_end_m == pytest.approx(1.0 - r)
    j = expected_time_s(prof, sensor_radius_m=r)
    assert j < expected_time_s(closed, sensor_radius_m=r)
    assert prof.segments[-1].v_end_mps == pytest.approx(0.0, abs=1e-9)


def test_ruckig_return_optimum_beats_the_papers_profile_under_ruckig() -> None:
    ret = RuckigReturn(2.0, 2.0, 100.0)
    grid = Grid(steps=100)
    prof = optimize(0.5, 2.0, return_model=ret, grid=grid)
    j = expected_time_s(prof, None, ret)
    assert j <= expected_time_s(plan(Policy.OPTIMAL, 0.5, 2.0), None, ret) + 1e-6


def test_grid_is_validated() -> None:
    with pytest.raises(PlanningError, match="steps"):
        Grid(steps=1)


@settings(max_examples=8, deadline=None)
@given(st.floats(min_value=0.05, max_value=20.0), st.floats(min_value=0.1, max_value=20.0))
def test_numeric_scaling_property(length_m: float, accel: float) -> None:
    j = expected_time_s(optimize(length_m, accel, grid=Grid(steps=100)))
    assert j == pytest.approx(OPTIMAL_EXPECTED_TIME * math.sqrt(length_m / accel), rel=1e-5)
