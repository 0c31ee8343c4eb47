"""Reference streaming: search along the path, hand-over to the Ruckig return, hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.reference import Phase, ReferenceStreamer
from planner.paths import LinePath
from planner.policies import plan
from planner.returns import ReturnStreamer, RuckigReturn

PERIOD_S = 0.001
PATH = LinePath((-0.5, 0.45), (0.5, 0.45))


def _streamer(policy: str = "optimal") -> ReferenceStreamer:
    prof = plan(policy, 0.5, 2.0)
    ret = ReturnStreamer(RuckigReturn(2.0, 2.0, 200.0), PERIOD_S)
    return ReferenceStreamer(prof, PATH, ret, PERIOD_S, 0.015)


def test_search_maps_the_profile_onto_the_line() -> None:
    ref = _streamer()
    out = np.zeros(3)
    for t in (0.0, 0.1, 0.37, 0.6):
        assert ref.step(t) is Phase.SEARCH
        ref.profile.sample(t, out)
        assert ref.x_m[0] == pytest.approx(-0.5 + out[0])
        assert ref.x_m[1] == pytest.approx(0.45)
        assert ref.v_mps[0] == pytest.approx(out[1]) and ref.v_mps[1] == 0.0
        assert ref.a_mps2[0] == pytest.approx(out[2])


def test_detection_hands_over_and_the_return_ends_at_rest_on_the_estimate() -> None:
    ref = _streamer()
    t = 0.0
    while ref.sva[0] < 0.2:
        ref.step(t)
        t += PERIOD_S
    handover = ref.sva.copy()
    assert ref.detect(float(ref.sva[0]))
    assert ref.detect(0.1) is False  # only once, only in SEARCH
    assert ref.handover_sva == pytest.approx(tuple(handover))
    assert ref.coin_estimate_m == pytest.approx(handover[0] + 0.015)
    n = 0
    prev_s = float(ref.sva[0])
    max_jump = 0.0
    while ref.step(t) is Phase.RETURN:
        max_jump = max(max_jump, abs(float(ref.sva[0]) - prev_s))
        prev_s = float(ref.sva[0])
        t += PERIOD_S
        n += 1
    assert ref.returned and not ref.search_finished
    assert float(ref.sva[0]) == pytest.approx(ref.coin_estimate_m, abs=1e-9)
    assert float(ref.sva[1]) == pytest.approx(0.0, abs=1e-9)
    assert ref.x_m[0] == pytest.approx(-0.5 + ref.coin_estimate_m, abs=1e-9)
    assert max_jump <= 2.0 * PERIOD_S * 1.0001  # continuous: never faster than the limit
    # it took as long as the planner's model says
    s0, v0, a0 = (float(x) for x in handover)
    expected = RuckigReturn(2.0, 2.0, 200.0).time_s(s0, v0, a0, ref.coin_estimate_m)
    assert n + 1 == math.ceil(expected / PERIOD_S - 1e-9)
    assert ref.step(t + 1.0) is Phase.HOLD


@pytest.mark.parametrize("policy", ["optimal", "bang-bang", "certainty-equivalence"])
def test_without_detection_the_search_ends_at_rest(policy: str) -> None:
    ref = _streamer(policy)
    t = 0.0
    while ref.step(t) is Phase.SEARCH:
        t += PERIOD_S
    assert ref.search_finished and not ref.returned
    assert t == pytest.approx(ref.profile.end_time_s, abs=PERIOD_S)
    assert float(ref.sva[1]) == 0.0
    assert float(ref.sva[0]) == pytest.approx(ref.profile.end_position_m)


def test_projection_onto_the_path() -> None:
    ref = _streamer()
    ref.step(0.3)
    s = float(ref.sva[0])
    assert ref.path_coordinate(float(ref.x_m[0]) + 0.002, 0.46) == pytest.approx(s + 0.002)


def _return_under_way() -> tuple[ReferenceStreamer, int]:
    """Detected at s = 0.2 m, 30 periods into the return (still moving on past the coin)."""
    ref = _streamer()
    t = 0.0
    while ref.sva[0] < 0.2:
        ref.step(t)
        t += PERIOD_S
    assert ref.detect(float(ref.sva[0]))
    for _ in range(30):
        ref.step(t)
    assert float(ref.sva[1]) > 0.0
    return ref, 30


def _periods_to_rest(ref: ReferenceStreamer) -> int:
    n = 0
    while ref.step(0.0) is Phase.RETURN:
        n += 1
    return n


def test_a_falling_edge_retargets_the_return_only_when_it_ends_no_later() -> None:
    """Issue 25 item 3: the two-edge estimate is taken when the return does not get longer."""
    ref, _ = _return_under_way()
    old = ref.coin_estimate_m
    baseline, _ = _return_under_way()
    n_old = _periods_to_rest(baseline)
    # a target 0.3 mm further on (less to come back): taken, and the return is not longer
    assert ref.retarget(old + 0.0003)
    assert ref.coin_estimate_m == pytest.approx(old + 0.0003)
    n_new = _periods_to_rest(ref)
    assert n_new <= n_old
    assert float(ref.sva[0]) == pytest.approx(old + 0.0003, abs=1e-9)
    # a target 5 mm back (a longer return): refused, the return under way goes on
    ref2, _ = _return_under_way()
    assert not ref2.retarget(old - 0.005)
    assert ref2.coin_estimate_m == old
    assert _periods_to_rest(ref2) == n_old
