"""``seeker bench``'s ratio column (issue 27): every figure also over a reference measured in
the same run, so that figures from different machines compare."""

from __future__ import annotations

import math

import pytest

from tools.cli.bench import table
from tools.cli.bench_ratios import Row, physics_floor_us, with_ratios


def test_times_are_divided_by_the_floor_by_their_unit() -> None:
    rows = with_ratios(
        [
            Row("a", "compute", 30.0, "µs"),
            Row("a", "solver", 2.0, "ms", "J/J* − 1 = 1e-6"),
            Row("a", "start-up", 0.5, "s"),
            Row("a", "per period", 45.0, "µs per 1 ms period"),
            Row("a", "rate", 2.0, "simulated s per wall s"),
            Row("a", "throughput", 50_000.0, "frames/s"),
            Row("a", "campaign", 120.0, "trials/min"),
        ],
        floor_us=10.0,
    )
    assert [r.x for r in rows] == pytest.approx([3.0, 200.0, 50_000.0, 4.5, 50.0, 2.0, 50_000.0])
    assert all(r.ref == "physics floor (10.0 µs)" for r in rows)
    assert rows[0].ratio == "3 × physics floor (10.0 µs)"
    assert rows[1].ratio == "200 × physics floor (10.0 µs); J/J* − 1 = 1e-6"  # kept after


def test_a_rows_own_reference_wins_and_a_non_time_says_it_is_machine_independent() -> None:
    own = Row("c", "lateness", 24.0, "µs", x=2.0, ref="the bare timer's p50 (12 µs)")
    size = Row("l", "MCAP bytes per simulated second", 300.0, "KiB/s")
    bus = Row("b", "longest control-frame wait", 400.0, "µs (bus clock)")
    got = with_ratios([own, size, bus], floor_us=10.0)
    assert got[0].ratio == "2 × the bare timer's p50 (12 µs)"
    assert got[1].ratio == got[2].ratio == "machine-independent"
    assert math.isnan(got[1].x)


def test_the_table_shows_the_ratio_column() -> None:
    row = with_ratios([Row("x", "figure", 2.5, "µs", "", "n")], floor_us=5.0)[0]
    assert "| x | figure | 2.5 | µs | 0.5 × physics floor (5.0 µs) | n |" in table([row])


def test_the_floor_is_one_rk4_step_of_the_arm() -> None:
    floor = physics_floor_us()
    assert 0.0 < floor < 1e5  # a time was measured (its size is the benchmark's business)
