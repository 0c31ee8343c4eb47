"""Planning along paths: returns along the path or straight, the composed plan, `plan --path`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner.cost import expected_time_s
from planner.density import uniform
from planner.errors import PlanningError
from planner.path_plan import plan_path
from planner.path_returns import PathReturn, ReturnKind, StraightReturn, StraightStreamer
from planner.paths import LinePath, raster
from planner.policies import OPTIMAL_EXPECTED_TIME, Policy, plan
from planner.returns import RuckigReturn, StreamStatus
from tools.cli import main


def test_straight_return_matches_along_path_on_a_line_axis_move() -> None:
    """On a line along x, the straight move with per-axis limits /√2 is never faster."""
    along = RuckigReturn(2.0, 2.0, 200.0)
    pr = PathReturn(LinePath((-0.5, 0.45), (0.5, 0.45)), along, StraightReturn(2.0, 2.0, 200.0))
    kind, t = pr.choose(0.3, 0.5, 0.0, 0.315)
    assert kind is ReturnKind.ALONG_PATH
    assert t == pytest.approx(along.time_s(0.3, 0.5, 0.0, 0.315))
    # the paper's numbers survive the path return model on a straight line
    prof = plan(Policy.OPTIMAL, 1.0, 2.0)
    j_path = expected_time_s(prof, None, pr)
    assert j_path == pytest.approx(expected_time_s(prof, None, along), rel=1e-9)


def test_straight_return_wins_across_a_switch_back() -> None:
    rp = raster((-0.25, 0.35), (0.5, 0.2), 0.015)
    along = RuckigReturn(2.0, 2.0, 200.0)
    pr = PathReturn(rp, along, StraightReturn(2.0, 2.0, 200.0))
    end_first = rp.pass_intervals_m[0][1]
    after_turn = end_first + math.pi * rp.spacing_m / 2 + 0.05
    kind, t = pr.choose(after_turn, 0.05, 0.0, end_first - 0.05)
    assert kind is ReturnKind.STRAIGHT
    assert t < along.time_s(after_turn, 0.05, 0.0, end_first - 0.05)
    assert t == pytest.approx(pr.straight_time_s(after_turn, 0.05, 0.0, end_first - 0.05))


def test_plan_path_on_a_line_is_the_paper() -> None:
    pp = plan_path(LinePath((0.0, 0.0), (1.0, 0.0)), 1.0, 2.0)
    assert pp.expected_time_s == pytest.approx(OPTIMAL_EXPECTED_TIME, abs=1e-4)
    assert pp.saving == pytest.approx(0.0, abs=1e-12)


def test_plan_path_raster_beats_naive_and_respects_density_length() -> None:
    rp = raster((-0.25, 0.35), (0.5, 0.2), 0.015)
    pp = plan_path(rp, 2.0, 2.0)
    assert pp.expected_time_s < pp.naive_expected_time_s
    assert 0.0 < pp.saving < 1.0
    assert pp.naive_profile.peak_speed_mps <= pp.speed_limit.min_mps() * (1 + 1e-9)
    with pytest.raises(PlanningError, match="whole path"):
        plan_path(rp, 2.0, 2.0, density=uniform(1.0))


def test_cli_plan_raster_reports_spacing_and_saving(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "--path", "raster", "--accel", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    info = out["path"]
    assert info["covered"] is True
    assert info["spacing_m"] <= 2 * info["sensing_radius_m"]
    assert out["expected_time_s"] < out["naive_expected_time_s"]
    assert main(["plan", "--path", "raster", "--accel", "2"]) == 0
    text = capsys.readouterr().out
    assert "passes" in text and "covered" in text


def test_cli_plan_path_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "--path", "raster", "--spacing", "0.05"]) == 2
    assert "miss points" in capsys.readouterr().err
    assert main(["plan", "--path", "line", "--policy", "bang-bang"]) == 2
    assert "--policy" in capsys.readouterr().err
    assert main(["plan", "--path", "polyline", "--normal-accel", "-1"]) == 2
    assert "--normal-accel" in capsys.readouterr().err


def test_straight_streamer_agrees_with_offline_and_ends_on_target() -> None:
    limits = StraightReturn(2.0, 2.0, 200.0)
    state = ((0.2, 0.45), (0.4, 0.05), (0.5, -0.3), (0.19, 0.47))
    streamer = StraightStreamer(limits, 0.001)
    streamer.start(*state)
    assert streamer.duration_s == pytest.approx(limits.time_s(*state), rel=1e-12)
    p, v, a = np.zeros(2), np.zeros(2), np.zeros(2)
    steps = 1
    speeds = []
    while not streamer.step(p, v, a):
        speeds.append(float(np.hypot(*v)))
        steps += 1
        assert steps < 100_000
    assert steps == math.ceil(streamer.duration_s / 0.001 - 1e-9)
    assert p.tolist() == pytest.approx([0.19, 0.47], abs=1e-9)
    assert max(speeds) <= 2.0
    streamer.start((math.nan, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    assert streamer.status == StreamStatus.ERROR and streamer.step(p, v, a)
