"""Closed-form policies: the paper's numbers (ERRATA.md), scaling, and the segment stream."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.cost import expected_time_s
from planner.errors import PlanningError
from planner.policies import Policy, parse_policy, plan
from planner.profiles import Profile, Segment

SQRT2 = math.sqrt(2.0)
J_STAR = (2.0 / 3.0) * (2.0 + SQRT2)


def test_optimal_expected_time_arrival_and_switch() -> None:
    prof = plan(Policy.OPTIMAL, 1.0, 1.0)
    assert expected_time_s(prof) == pytest.approx(J_STAR, rel=1e-6)
    assert prof.arrival_time_s == pytest.approx(2.0 + SQRT2, rel=1e-9)
    first = prof.segments[0]
    assert first.accel_mps2 == 1.0
    assert first.s_end_m == pytest.approx(3.0 - 2.0 * SQRT2, rel=1e-9)
    assert first.t_end_s == pytest.approx(2.0 - SQRT2, rel=1e-9)
    assert prof.segments[1].accel_mps2 == pytest.approx(-1.0 / (2.0 * (1.0 + SQRT2)))
    assert prof.end_position_m == pytest.approx(1.0, abs=1e-12)


def test_baseline_ratios() -> None:
    j = {p: expected_time_s(plan(p, 1.0, 1.0)) for p in Policy}
    assert j[Policy.BANG_BANG] / j[Policy.OPTIMAL] == pytest.approx(1.146447, abs=1e-5)
    assert j[Policy.CERTAINTY_EQUIVALENCE] / j[Policy.OPTIMAL] == pytest.approx(SQRT2, abs=1e-5)
    assert j[Policy.BANG_BANG] == pytest.approx(1.0 + 2.0 * (1.0 + SQRT2) / 3.0, rel=1e-9)


def test_certainty_equivalence_runs_out_and_stops() -> None:
    prof = plan(Policy.CERTAINTY_EQUIVALENCE, 0.5, 2.0)
    assert prof.arrival_time_s == pytest.approx(math.sqrt(2 * 0.5 / 2.0))
    assert prof.speed_at_position(0.5 - 1e-12) == pytest.approx(math.sqrt(2 * 2.0 * 0.5), rel=1e-6)
    assert prof.end_position_m == pytest.approx(1.0)
    assert prof.segments[-1].v_end_mps == 0.0


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(list(Policy)),
    st.floats(min_value=0.01, max_value=50.0),
    st.floats(min_value=0.01, max_value=50.0),
)
def test_scaling_by_sqrt_l_over_a(policy: Policy, length_m: float, accel: float) -> None:
    unit = plan(policy, 1.0, 1.0)
    prof = plan(policy, length_m, accel)
    scale_t = math.sqrt(length_m / accel)
    assert expected_time_s(prof) == pytest.approx(expected_time_s(unit) * scale_t, rel=1e-9)
    assert prof.arrival_time_s == pytest.approx(unit.arrival_time_s * scale_t, rel=1e-9)
    assert prof.peak_speed_mps == pytest.approx(unit.peak_speed_mps * math.sqrt(accel * length_m))
    for a, b in zip(prof.segments, unit.segments, strict=True):
        assert a.s_start_m == pytest.approx(b.s_start_m * length_m, abs=1e-12 * length_m)
        assert a.accel_mps2 == pytest.approx(b.accel_mps2 * accel)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(list(Policy)), st.floats(min_value=0.0, max_value=1.0))
def test_time_and_speed_at_position_invert_sampling(policy: Policy, frac: float) -> None:
    prof = plan(policy, 0.7, 1.3)
    s = frac * 0.7
    t = prof.time_at_position(s)
    s_back, v, _ = prof.state_at(t)
    assert s_back == pytest.approx(s, abs=1e-9)
    assert v == pytest.approx(prof.speed_at_position(s), abs=1e-6)
    assert prof.times_at_positions(np.array([s]))[0] == pytest.approx(t, abs=1e-12)


def test_sample_writes_state_and_holds_ends() -> None:
    prof = plan(Policy.OPTIMAL, 1.0, 2.0)
    out = np.full(3, np.nan)
    prof.sample(-1.0, out)
    assert out.tolist() == [0.0, 0.0, 0.0]
    prof.sample(prof.end_time_s + 5.0, out)
    assert out[0] == pytest.approx(1.0) and out[1] == 0.0 and out[2] == 0.0
    t = np.linspace(0.0, prof.end_time_s, 101)
    s, v, _a = prof.states_at(t)
    for k, tk in enumerate(t):
        prof.sample(float(tk), out)
        assert out[0] == pytest.approx(s[k], abs=1e-12)
        assert out[1] == pytest.approx(v[k], abs=1e-12)
    # numerically differentiate s: the speed it reports is the derivative of the position
    dt = 1e-6
    prof.sample(0.3, out)
    s0 = out[0]
    prof.sample(0.3 + dt, out)
    assert (out[0] - s0) / dt == pytest.approx(out[1], rel=1e-5)


def test_profile_rejects_gaps_and_not_stopping() -> None:
    with pytest.raises(PlanningError, match="does not continue"):
        Profile([Segment(0, 1, 0, 0, 1), Segment(1, 1, 0.7, 1, -1)], "x", 1.0, 1.0)
    with pytest.raises(PlanningError, match="ends at"):
        Profile([Segment(0, 1, 0, 0, 1)], "x", 0.5, 1.0)


@pytest.mark.parametrize(("length", "accel"), [(-1.0, 1.0), (0.0, 1.0), (1.0, -2.0), (math.nan, 1)])
def test_bad_bounds_name_the_value(length: float, accel: float) -> None:
    with pytest.raises(PlanningError) as info:
        plan(Policy.OPTIMAL, length, accel)
    assert repr(length if length <= 0 or math.isnan(length) else accel) in str(info.value)


def test_unknown_policy_lists_choices() -> None:
    with pytest.raises(PlanningError, match="bang-bang"):
        parse_policy("fastest")
