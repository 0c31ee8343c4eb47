"""The chord localisation of issue 25 in the planner: geometry, side test, error bounds and the
manoeuvre's model, on the default configuration's coverage raster (25 mm passes, r = 15 mm).
Planning only: a few seconds (the trials: test_raster_trials.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control.coins import random_coins_m
from control.plans import plan_area
from drivers.config import SeekerConfig
from planner.chord_locate import (
    ChordLocator,
    LocateStep,
    chord_geometry,
    error_bounds_m,
    locate_extensions_m,
)
from planner.paths import RasterPath

R, H = 0.015, 0.0015
CFG = replace(SeekerConfig(), path=replace(SeekerConfig().path, kind="raster"))


def _edges(coin: tuple[float, float], y_pass: float) -> tuple[tuple[float, float], ...]:
    """The exact rising (r) and falling (r + h) points of a +x pass at y_pass."""
    e = coin[1] - y_pass
    a, b = math.sqrt(R * R - e * e), math.sqrt((R + H) ** 2 - e * e)
    return (coin[0] - a, y_pass), (coin[0] + b, y_pass)


@pytest.mark.parametrize("e_m", [-0.0149, -0.009, -0.002, 0.0, 0.0031, 0.0124])
def test_the_chord_gives_the_along_pass_coordinate_and_the_distance(e_m: float) -> None:
    coin = (0.0123, 0.41 + e_m)
    p_on, p_off = _edges(coin, 0.41)
    foot, n, e, c = chord_geometry(p_on, p_off, R, H)
    # the midpoint alone is off by the hysteresis term H/(2c); the foot is not
    assert abs((p_on[0] + p_off[0]) / 2 - coin[0]) > 1e-4
    assert foot == pytest.approx((coin[0], 0.41), abs=1e-9)
    assert e == pytest.approx(abs(e_m), abs=2e-6 if abs(e_m) > 1e-3 else 1e-4)
    assert c == pytest.approx(p_off[0] - p_on[0])
    assert n == pytest.approx((0.0, 1.0))


def _locator() -> tuple[ChordLocator, RasterPath]:
    ap = plan_area(CFG)
    assert ap.chord is not None and isinstance(ap.path, RasterPath)
    return ap.chord, ap.path


def _pass_y(path: RasterPath, k: int) -> float:
    return path.origin_m[1] + path.spacing_m * (k + 0.5)


def test_the_previous_pass_decides_the_side_beyond_d_minus_r() -> None:
    loc, path = _locator()
    d = path.spacing_m
    assert d == pytest.approx(0.025)
    k = 3  # a middle pass (+x after the first: k odd runs -x; the geometry is symmetric)
    y = _pass_y(path, k)
    s_pass = path.pass_intervals_m[k][0] + 0.2  # 0.2 m into the pass: away from its ends
    x_c = path.position_m(s_pass)[0]
    for e, step in ((d - R + 0.003, LocateStep.RETURN), (0.004, LocateStep.CROSS)):
        coin = (x_c, y + e)  # above the pass: the previous one is below
        s_on = path.pass_intervals_m[k][0] + 0.2 - 0.02
        p_on, p_off = _edges(coin, y)
        fix = loc.resolve(s_on, p_on, p_off)
        assert fix.step is step, (e, fix)
        if step is LocateStep.RETURN:
            assert fix.estimate_m == pytest.approx(coin, abs=1e-6)
            assert fix.feasible.count(True) == 1
        else:  # both candidates possible: the cross line runs through both
            assert fix.feasible == (True, True)
            (x0, y0), (x1, y1) = fix.cross_start_m, fix.cross_end_m
            assert x0 == pytest.approx(x_c, abs=1e-6) and x1 == pytest.approx(x_c, abs=1e-6)
            assert min(y0, y1) < coin[1] - R and max(y0, y1) > coin[1] + R + H
            assert min(y0, y1) < y - e - R  # beyond the mirror candidate's disc too


def test_the_rectangle_rules_out_the_mirror_below_the_first_pass() -> None:
    loc, path = _locator()
    y0 = path.origin_m[1]
    y = _pass_y(path, 0)
    s = path.head_m + 0.25
    x_c = path.position_m(s)[0]
    coin = (x_c, y + 0.0145)  # 14.5 mm above the first pass: its mirror is 2 mm below y0
    assert coin[1] - 2 * 0.0145 < y0 - 0.0015
    p_on, p_off = _edges(coin, y)
    fix = loc.resolve(s - 0.01, p_on, p_off)
    assert fix.step is LocateStep.RETURN and fix.feasible == (True, False)
    assert math.dist(fix.estimate_m, coin) < 1e-6
    # 12 mm above, the mirror is inside the rectangle: the cross move decides
    coin = (x_c, y + 0.012)
    p_on, p_off = _edges(coin, y)
    assert loc.resolve(s - 0.01, p_on, p_off).step is LocateStep.CROSS


def test_the_cross_edge_gives_the_coordinate_across() -> None:
    loc, path = _locator()
    y = _pass_y(path, 2)
    coin = (0.01, y - 0.003)
    p_on, p_off = _edges(coin, y)
    fix = loc.resolve(path.pass_intervals_m[2][0] + 0.2, p_on, p_off)
    assert fix.step is LocateStep.CROSS
    nx, ny = fix.normal
    # entering the coin's disc along the line (rising) or leaving the r + h disc (falling)
    rising = (coin[0] - R * nx, coin[1] - R * ny)
    falling = (coin[0] + (R + H) * nx, coin[1] + (R + H) * ny)
    assert fix.cross_estimate_m(rising, True, R, H) == pytest.approx(coin, abs=1e-9)
    assert fix.cross_estimate_m(falling, False, R, H) == pytest.approx(coin, abs=1e-9)


def test_the_stated_bounds_hold_for_displaced_edges() -> None:
    """Every edge displaced by up to δ along the pass: the fix stays within the bounds."""
    delta = 0.0005
    b = error_bounds_m(R, H, 0.025, delta, delta / 4)
    assert 0 < b.along_m < 3 * delta and b.side_known_m < 4 * delta
    assert b.worst_m < 0.005  # well inside control.found_tolerance_m
    rng = np.random.default_rng(5)
    for _ in range(400):
        e = rng.uniform(0.025 - R, R * 0.999)  # where the side is known
        coin = (0.0, 0.41 + e)
        p_on, p_off = _edges(coin, 0.41)
        d_on, d_off = rng.uniform(-delta, delta, 2)
        foot, n, e_est, _ = chord_geometry((p_on[0] + d_on, 0.41), (p_off[0] + d_off, 0.41), R, H)
        est = (foot[0] + e_est * n[0], foot[1] + e_est * n[1])
        assert abs(foot[0] - coin[0]) <= b.along_m + 1e-12
        assert math.dist(est, coin) <= b.side_known_m + 1e-12


def test_the_plan_predicts_every_coin_of_the_rectangle_including_its_edges() -> None:
    ap = plan_area(CFG)
    assert ap.model is not None and ap.bounds is not None
    head, tail = locate_extensions_m(R, H)
    assert isinstance(ap.path, RasterPath)
    assert ap.path.head_m == pytest.approx(head) and ap.path.tail_m == pytest.approx(tail)
    (x0, y0), (w, h) = CFG.path.raster_origin_m, CFG.path.raster_size_m
    d = ap.path.spacing_m
    edge_coins = [
        (x0, y0), (x0 + w, y0), (x0, y0 + h), (x0 + w, y0 + h),  # corners
        (x0 + w / 2, y0), (x0 + w / 2, y0 + h), (x0, y0 + h / 2), (x0 + w, y0 + h / 2),
        (x0 + 0.1, y0 + d / 2), (x0 + 0.2, y0 + h - d / 2),  # under the first, last pass
        (x0 + 0.3, y0 + d), (x0 + 0.05, y0 + 3 * d),  # exactly between two passes
    ]  # fmt: skip
    coins = edge_coins + random_coins_m(CFG.path.raster_origin_m, CFG.path.raster_size_m, 60, 9)
    steps = set()
    for c in coins:
        pr = ap.model.predict(ap.profile, c)
        assert math.isfinite(pr.total_s) and pr.t_off_s > pr.t_on_s, c
        assert pr.s_on_m > 0.0  # a rising edge for every coin: none under the start
        steps.add(pr.step)
        # the noise-free fix of the model's own edges is the coin itself
        p_on, p_off = ap.path.position_m(pr.s_on_m), ap.path.position_m(pr.s_off_m)
        fix = ap.chord.resolve(pr.s_on_m, p_on, p_off) if ap.chord else None
        assert fix is not None
        if fix.step is LocateStep.RETURN:
            assert math.dist(fix.estimate_m, c) < 1e-4, c
        else:
            assert min(math.dist(p, c) for p in fix.candidates_m) < 1e-4, c
    assert steps == {LocateStep.RETURN, LocateStep.CROSS}
