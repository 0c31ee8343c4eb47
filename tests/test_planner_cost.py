"""Expected and per-target cost, densities, runout."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner.cost import expected_time_s, total_time_s, total_times_s
from planner.density import Density, load_csv, uniform
from planner.errors import PlanningError
from planner.policies import Policy, plan
from planner.returns import IdealReturn, RuckigReturn
from planner.runout import runout_m

A_CONST = 1.0 + math.sqrt(2.0)


def _mean_over_targets(values: np.ndarray, weights: np.ndarray | None = None) -> float:
    return float(np.average(values, weights=weights))


def test_total_time_is_pass_time_plus_ideal_return() -> None:
    prof = plan(Policy.OPTIMAL, 1.0, 2.0)
    for z in (0.05, 0.3, 0.9):
        t = prof.time_at_position(z)
        v = prof.speed_at_position(z)
        assert total_time_s(prof, z) == pytest.approx(t + A_CONST * v / 2.0, rel=1e-12)


@pytest.mark.parametrize("policy", list(Policy))
@pytest.mark.parametrize("radius", [0.0, 0.015, 0.1])
def test_expected_time_matches_target_average(policy: Policy, radius: float) -> None:
    """The quadrature agrees with the plain average of per-target times on a fine grid."""
    prof = plan(policy, 1.0, 1.0)
    z = (np.arange(200_000) + 0.5) / 200_000
    assert expected_time_s(prof, sensor_radius_m=radius) == pytest.approx(
        _mean_over_targets(total_times_s(prof, z, sensor_radius_m=radius)), rel=2e-6
    )


def test_ruckig_expected_time_matches_target_average() -> None:
    prof = plan(Policy.OPTIMAL, 0.5, 2.0)
    ret = RuckigReturn(2.0, 2.0, 200.0)
    z = (np.arange(4000) + 0.5) / 4000 * 0.5
    avg = _mean_over_targets(total_times_s(prof, z, ret, 0.015))
    assert expected_time_s(prof, None, ret, 0.015) == pytest.approx(avg, rel=1e-5)
    # the jerk limit makes the return slower than the ideal one
    assert expected_time_s(prof, None, ret) > expected_time_s(prof, None, IdealReturn(2.0))


def test_sensing_radius_saves_time() -> None:
    prof = plan(Policy.OPTIMAL, 1.0, 1.0)
    assert expected_time_s(prof, sensor_radius_m=0.015) < expected_time_s(prof)


def test_density_increasing_along_the_path_costs_more() -> None:
    prof = plan(Policy.OPTIMAL, 1.0, 1.0)
    rising = Density([0.0, 1.0], [0.0, 2.0])
    z = (np.arange(100_000) + 0.5) / 100_000
    weighted = _mean_over_targets(total_times_s(prof, z), rising.pdf(z))
    assert expected_time_s(prof, rising) == pytest.approx(weighted, rel=1e-6)
    assert expected_time_s(prof, rising) > expected_time_s(prof, uniform(1.0))


def test_density_normalises_and_integrates() -> None:
    d = Density([0.0, 0.25, 1.0], [2.0, 6.0, 0.0])
    s = np.linspace(0.0, 1.0, 200_001)
    assert np.trapezoid(d.pdf(s), s) == pytest.approx(1.0, rel=1e-9)
    inner = np.concatenate(([0.0], np.cumsum(0.5 * (d.pdf(s[1:]) + d.pdf(s[:-1])) * np.diff(s))))
    assert np.max(np.abs(d.cdf(s) - inner)) < 1e-9
    assert d.cdf(-1.0) == 0.0 and d.cdf(2.0) == 1.0
    assert d.mean_m() == pytest.approx(float(np.trapezoid(s * d.pdf(s), s)), rel=1e-8)
    assert not d.is_uniform and uniform(2.0).is_uniform


def test_load_csv_reads_and_rejects(tmp_path: Path) -> None:
    good = tmp_path / "g.csv"
    good.write_text("s,density\n0,1\n0.5,3\n1.0,1\n")
    d = load_csv(good)
    assert d.length_m == 1.0 and d.pdf(0.5) > d.pdf(0.0)
    cases = {
        "empty.csv": ("", "empty"),
        "header.csv": ("x,y\n0,1\n1,1\n", "header"),
        "neg.csv": ("s,density\n0,1\n1,-2\n", "negative"),
        "text.csv": ("s,density\n0,1\n1,abc\n", "not two numbers"),
        "order.csv": ("s,density\n0,1\n0.5,1\n0.4,1\n", "increase"),
        "zero.csv": ("s,density\n0,0\n1,0\n", "zero"),
        "start.csv": ("s,density\n0.1,1\n1,1\n", "start at s = 0"),
        "one.csv": ("s,density\n0,1\n", "at least two"),
    }
    for name, (text, message) in cases.items():
        f = tmp_path / name
        f.write_text(text)
        with pytest.raises(PlanningError, match=message):
            load_csv(f)
    with pytest.raises(PlanningError, match="cannot read"):
        load_csv(tmp_path / "missing.csv")


def test_targets_outside_the_interval_are_refused() -> None:
    prof = plan(Policy.OPTIMAL, 1.0, 1.0)
    with pytest.raises(PlanningError, match="outside the search interval"):
        total_time_s(prof, 1.5)
    with pytest.raises(PlanningError, match="sensor radius"):
        expected_time_s(prof, sensor_radius_m=-0.1)
    with pytest.raises(PlanningError, match="same length"):
        expected_time_s(prof, uniform(2.0))


def test_runout_per_policy() -> None:
    L, A = 0.5, 2.0
    assert runout_m(plan(Policy.OPTIMAL, L, A)) == pytest.approx(0.0, abs=1e-9)
    assert runout_m(plan(Policy.BANG_BANG, L, A)) == pytest.approx(0.0, abs=1e-9)
    assert runout_m(plan(Policy.CERTAINTY_EQUIVALENCE, L, A)) == pytest.approx(L, rel=1e-9)
    # the jerk-limited return overshoots further than the ideal one
    ret = RuckigReturn(2.0, 2.0, 200.0)
    ce = runout_m(plan(Policy.CERTAINTY_EQUIVALENCE, L, A), ret)
    assert ce > L
    assert runout_m(plan(Policy.BANG_BANG, L, A), ret) > 0.0
