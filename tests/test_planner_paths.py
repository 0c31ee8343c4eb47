"""Paths: arc-length geometry, raster coverage, fillets, curvature speed limit, path density."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.cost import expected_time_s
from planner.errors import PlanningError
from planner.optimizer import optimize
from planner.paths import LinePath, Path, fillet_polyline, raster, speed_limit_mps
from planner.policies import OPTIMAL_EXPECTED_TIME


def _walk(path: Path, n: int = 4001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.linspace(0.0, path.length_m, n)
    p = np.empty((n, 2))
    t = np.empty((n, 2))
    k = np.empty((n, 2))
    for i, si in enumerate(s):
        path.eval(float(si), p[i], t[i], k[i])
    return p, t, k


def _check_arc_length_geometry(path: Path) -> None:
    """Positions are arc-length parameterised, t = dp/ds is unit, k = dt/ds matches curvature."""
    n = 8001
    p, t, k = _walk(path, n)
    ds = path.length_m / (n - 1)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.all(steps <= ds * (1 + 1e-9))
    assert np.sum(steps) == pytest.approx(path.length_m, rel=1e-5)
    assert np.allclose(np.linalg.norm(t, axis=1), 1.0)
    s = np.linspace(0.0, path.length_m, n)
    # the chord of each step points along the tangent at the step's middle
    tm = np.empty((n - 1, 2))
    scratch = np.empty(2)
    for i, sm in enumerate(0.5 * (s[1:] + s[:-1])):
        path.eval(float(sm), scratch, tm[i], np.empty(2))
    fd = np.diff(p, axis=0) / ds
    # second order inside a piece; a step straddling a line/arc junction is off by <= ds·κ/8
    kmax = float(np.max(np.abs(path.curvature_1pm(s))))
    assert np.max(np.linalg.norm(fd - tm, axis=1)) <= ds * kmax / 8 + 1e-9
    signed = path.curvature_1pm(s)
    cross = t[:, 0] * k[:, 1] - t[:, 1] * k[:, 0]
    assert np.allclose(cross, signed, atol=1e-9)


def test_line_path() -> None:
    line = LinePath((-0.5, 0.45), (0.5, 0.45))
    assert line.length_m == pytest.approx(1.0)
    p, t, k = np.empty(2), np.empty(2), np.empty(2)
    line.eval(0.25, p, t, k)
    assert p.tolist() == pytest.approx([-0.25, 0.45]) and t.tolist() == [1.0, 0.0]
    line.eval(7.0, p, t, k)  # clamped, no raise
    assert p.tolist() == pytest.approx([0.5, 0.45])
    _check_arc_length_geometry(line)
    with pytest.raises(PlanningError, match="zero length"):
        LinePath((0.1, 0.1), (0.1, 0.1))


def test_raster_spacing_covers_the_rectangle() -> None:
    r = 0.015
    rp = raster((-0.25, 0.35), (0.5, 0.2), r)
    assert rp.spacing_m <= 2 * r and rp.covers(r)
    assert rp.passes == math.ceil(0.2 / (2 * 0.9 * r))
    _check_arc_length_geometry(rp)
    # brute force: every point of the rectangle is within r of the path
    pts = rp.points_m(20001)
    gx, gy = np.meshgrid(np.linspace(-0.25, 0.25, 41), np.linspace(0.35, 0.55, 41))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    dist = np.min(np.linalg.norm(grid[:, None, :] - pts[None, ::4, :], axis=2), axis=1)
    assert np.max(dist) <= r
    assert np.max(dist) == pytest.approx(rp.max_gap_m, abs=1e-3)
    with pytest.raises(PlanningError, match="miss points"):
        raster((0, 0), (0.5, 0.2), r, spacing_m=0.04)


def test_raster_length_and_curvature() -> None:
    rp = raster((0.0, 0.0), (0.4, 0.1), 0.02, spacing_m=0.025)
    d = rp.spacing_m
    assert rp.length_m == pytest.approx(rp.passes * 0.4 + (rp.passes - 1) * math.pi * d / 2)
    s_turn = rp.pass_intervals_m[0][1] + 0.01
    assert rp.curvature_1pm([s_turn])[0] == pytest.approx(2 / d)  # left turn at the right end
    s_turn2 = rp.pass_intervals_m[1][1] + 0.01
    assert rp.curvature_1pm([s_turn2])[0] == pytest.approx(-2 / d)


def test_fillet_polyline() -> None:
    radius = 0.05
    fp = fillet_polyline([(0, 0), (0.3, 0), (0.3, 0.3), (0.6, 0.3)], radius)
    # each 90° corner trades 2R of straight legs for a quarter circle
    assert fp.length_m == pytest.approx(0.9 - 4 * radius + 2 * (math.pi / 2) * radius)
    _check_arc_length_geometry(fp)
    kappa = fp.curvature_1pm(np.linspace(0, fp.length_m, 1001))
    assert set(np.round(np.unique(kappa), 9)) == {-20.0, 0.0, 20.0}
    assert fp.position_m(fp.length_m) == pytest.approx((0.6, 0.3))
    with pytest.raises(PlanningError, match="does not fit"):
        fillet_polyline([(0, 0), (0.1, 0), (0.1, 0.1)], 0.2)
    with pytest.raises(PlanningError, match="reverses"):
        fillet_polyline([(0, 0), (0.3, 0), (0.0, 0.0)], 0.01)


def test_curvature_speed_limit() -> None:
    rp = raster((0.0, 0.0), (0.4, 0.1), 0.015)
    lim = speed_limit_mps(rp, 2.0)
    s = np.array([0.1, rp.pass_intervals_m[0][1] + 0.005])
    v = lim(s)
    assert math.isinf(v[0])
    assert v[1] == pytest.approx(math.sqrt(2.0 * rp.spacing_m / 2))
    both = speed_limit_mps(rp, 2.0, extra=0.5)
    assert both(s)[0] == 0.5 and both(s)[1] == pytest.approx(v[1])
    assert lim.min_mps() == pytest.approx(v[1])


def test_straight_line_through_the_path_code_gives_the_paper() -> None:
    line = LinePath((-0.5, 0.45), (0.5, 0.45))
    prof = optimize(line.length_m, 1.0, vmax=speed_limit_mps(line, 2.0))
    assert expected_time_s(prof) == pytest.approx(OPTIMAL_EXPECTED_TIME, abs=1e-4)


def test_raster_density_and_optimum_beats_the_naive_profile() -> None:
    rp = raster((-0.25, 0.35), (0.5, 0.2), 0.015)
    dens = rp.density()
    # all the probability lies on the passes, uniformly (area-uniform target)
    on_pass = sum(dens.cdf(b) - dens.cdf(a) for a, b in rp.pass_intervals_m)
    assert on_pass == pytest.approx(1.0, abs=1e-5)
    a, b = rp.pass_intervals_m[2]
    assert dens.pdf(a + 0.1) == pytest.approx(1.0 / (rp.passes * 0.5), rel=1e-5)
    assert dens.pdf(b + 0.01) == 0.0
    lim = speed_limit_mps(rp, 2.0)
    best = optimize(rp.length_m, 2.0, dens, lim)
    naive = optimize(rp.length_m, 2.0, dens, lim.min_mps())
    s = np.linspace(0.0, rp.length_m, 5001)
    speeds = np.array([best.speed_at_position(float(x)) for x in s])
    assert np.all(speeds <= lim(s) + 1e-9)
    assert expected_time_s(best, dens) < 0.6 * expected_time_s(naive, dens)


def test_non_uniform_area_density() -> None:
    rp = raster((0.0, 0.0), (0.5, 0.2), 0.015)

    def top_heavy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return 1.0 + 10.0 * y

    dens = rp.density(top_heavy)
    first, last = rp.pass_intervals_m[0], rp.pass_intervals_m[-1]
    assert dens.pdf(last[0] + 0.2) > dens.pdf(first[0] + 0.2)
    assert expected_time_s(optimize(rp.length_m, 2.0, dens, speed_limit_mps(rp, 2.0)), dens) > (
        expected_time_s(
            optimize(rp.length_m, 2.0, rp.density(), speed_limit_mps(rp, 2.0)), rp.density()
        )
    )
