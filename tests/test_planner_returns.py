"""Return models: the paper's ideal return, Ruckig offline, and the streamed Ruckig return."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import PlanningError
from planner.returns import IdealReturn, ReturnStreamer, RuckigReturn, StreamStatus, return_model

A_CONST = 1.0 + math.sqrt(2.0)


@pytest.mark.parametrize("v", [0.0, 0.1, 0.5853, 2.0])
def test_ideal_return_passing_the_target(v: float) -> None:
    ret = IdealReturn(2.0)
    assert ret.time_s(0.3, v, 1.0, 0.3) == pytest.approx(A_CONST * v / 2.0, rel=1e-12, abs=1e-15)


@settings(max_examples=80, deadline=None)
@given(
    st.floats(min_value=-0.5, max_value=0.5),
    st.floats(min_value=-1.5, max_value=1.5),
)
def test_ideal_return_is_a_valid_bang_bang_move(x_m: float, v: float) -> None:
    """Simulate the two-phase move the formula implies and check it ends at rest on the target."""
    A = 1.5
    ret = IdealReturn(A)
    T = ret.time_s(x_m, v, 0.0, 0.0)
    vec = ret.times_s(np.array([x_m]), np.array([v]), np.array([0.0]), np.array([0.0]))[0]
    assert vec == pytest.approx(T, rel=1e-9, abs=1e-12)
    sigma = x_m + v * abs(v) / (2 * A)
    u = -A if sigma > 0 else A
    # phase 1 at u, phase 2 at -u; ending at rest needs t1 - t2 = -v/u
    t1 = (T - v / u) / 2.0 if sigma != 0 else T
    x1 = x_m + v * t1 + 0.5 * u * t1 * t1
    v1 = v + u * t1
    t2 = T - t1
    x2 = x1 + v1 * t2 - 0.5 * u * t2 * t2
    v2 = v1 - u * t2
    assert t1 >= -1e-9 and t2 >= -1e-9
    assert x2 == pytest.approx(0.0, abs=1e-9)
    assert v2 == pytest.approx(0.0, abs=1e-9)


def test_ruckig_with_huge_jerk_approaches_ideal() -> None:
    ideal = IdealReturn(1.0)
    stiff = RuckigReturn(speed_mps=10.0, accel_mps2=1.0, jerk_mps3=1e7)
    for state in [(0.5, 0.8, 0.0, 0.5), (0.0, 0.0, 0.0, 0.015), (0.5, 0.3, 0.0, 0.4)]:
        assert stiff.time_s(*state) == pytest.approx(ideal.time_s(*state), rel=1e-4)


def test_jerk_limit_costs_time() -> None:
    soft = RuckigReturn(2.0, 1.0, 20.0)
    stiff = RuckigReturn(2.0, 1.0, 2000.0)
    assert soft.time_s(0.5, 0.5, 1.0, 0.5) > stiff.time_s(0.5, 0.5, 1.0, 0.5)


def test_ruckig_max_position_is_the_overshoot() -> None:
    ret = RuckigReturn(2.0, 1.0, 1e6)
    # braking from 0.3 m/s at 1 m/s² goes 0.045 m past the start
    assert ret.max_position_m(0.5, 0.3, 0.0, 0.4) == pytest.approx(0.545, abs=1e-5)
    assert IdealReturn(1.0).max_position_m(0.5, 0.3, 0.0, 0.4) == pytest.approx(0.545)


@pytest.mark.parametrize(
    "state", [(0.5, 0.8, 1.0, 0.5), (0.2, 0.3, -0.2, 0.215), (0.1, 0.0, 0.0, 0.05)]
)
def test_streamer_duration_agrees_with_offline(state: tuple[float, float, float, float]) -> None:
    limits = RuckigReturn(2.0, 2.0, 200.0)
    period = 0.001
    streamer = ReturnStreamer(limits, period)
    streamer.start(*state)
    assert streamer.duration_s == pytest.approx(limits.time_s(*state), rel=1e-12)
    out = np.zeros(3)
    steps = 1
    while not streamer.step(out):
        steps += 1
        assert steps < 100_000
    assert steps == math.ceil(streamer.duration_s / period - 1e-9)
    assert out[0] == pytest.approx(state[3], abs=1e-9)
    assert out[1] == pytest.approx(0.0, abs=1e-9)
    assert streamer.status == StreamStatus.FINISHED
    assert streamer.step(out) and out[0] == pytest.approx(state[3], abs=1e-9)


def test_streamer_restarts_and_reports_errors_without_raising() -> None:
    streamer = ReturnStreamer(RuckigReturn(2.0, 2.0, 200.0), 0.001)
    assert math.isnan(streamer.duration_s)
    streamer.start(0.0, 0.5, 0.0, 0.0)
    first = streamer.duration_s
    streamer.start(0.0, 1.0, 0.0, 0.0)
    assert streamer.duration_s > first
    streamer.start(math.nan, 0.0, 0.0, 0.0)
    out = np.zeros(3)
    assert streamer.status == StreamStatus.ERROR
    assert streamer.step(out) is True


def test_models_validate_and_pickle() -> None:
    with pytest.raises(PlanningError, match="jerk"):
        RuckigReturn(2.0, 2.0, -1.0)
    with pytest.raises(PlanningError, match="ideal or ruckig"):
        return_model("teleport", 1.0)
    ret = RuckigReturn(2.0, 2.0, 200.0)
    back = pickle.loads(pickle.dumps(ret))
    assert back == ret and back.time_s(0, 0.5, 0, 0) == ret.time_s(0, 0.5, 0, 0)
