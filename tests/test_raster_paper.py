"""Issue 7 Must show: on the straight line with the ideal return, the new code paths (area
density from first detections, raster planning, search_profile, the return chooser) give
the paper's numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.path_setup import RADIUS_OPTIMAL, return_limits, search_profile
from control.reference import Phase, ReferenceStreamer
from drivers.config import SeekerConfig
from planner.cost import expected_time_s
from planner.localize import DetectionGeometry
from planner.optimizer import optimize
from planner.path_returns import PathReturn, StraightReturn, StraightStreamer
from planner.paths import LinePath, RasterPath, speed_limit_mps
from planner.policies import plan
from planner.returns import IdealReturn, ReturnStreamer, RuckigReturn

L_M = 0.5
A_MPS2 = 2.0


def test_first_detection_on_a_line_is_the_target_minus_the_radius() -> None:
    path = LinePath((-0.25, 0.45), (0.25, 0.45))
    geo = DetectionGeometry(path, 0.015)
    z = np.array([0.005, 0.1, 0.2371, 0.49])
    s = geo.first_detections_m(np.column_stack((z - 0.25, np.full(z.size, 0.45))))
    assert s == pytest.approx(np.maximum(z - 0.015, 0.0), abs=1e-6)
    assert math.isnan(geo.first_detection_m((0.0, 0.6)))  # 150 mm off the line: never seen


def test_one_pass_raster_with_ideal_return_gives_the_paper_optimum() -> None:
    """A raster of one pass over a thin strip is the paper's line: the density of first
    detections is uniform, the curvature limit is absent, the optimum is the closed form."""
    r = 1e-4
    path = RasterPath((-0.25, 0.45 - 1e-5), (L_M, 2e-5), 1)
    geo = DetectionGeometry(path, r, step_m=0.0005)
    rng = np.random.default_rng(3)
    coins = np.column_stack((rng.uniform(-0.25, 0.25, 40_000), np.full(40_000, 0.45)))
    dens = geo.density(coins, bin_m=0.01)
    ideal = IdealReturn(A_MPS2)
    limit = speed_limit_mps(path, 2.0)
    prof = optimize(path.length_m, A_MPS2, dens, limit, ideal, 0.0)
    paper = plan("optimal", L_M, A_MPS2)
    j_paper = expected_time_s(paper)
    # the paper's J for the optimal policy: its ratio to bang-bang is 1.146447 (ERRATA)
    assert expected_time_s(plan("bang-bang", L_M, A_MPS2)) / j_paper == pytest.approx(
        1.146447, 1e-5
    )
    assert expected_time_s(prof, dens, ideal) == pytest.approx(j_paper, rel=0.01)
    # naive (slowed to the lowest limit) equals the optimum where nothing curves
    naive = optimize(path.length_m, A_MPS2, dens, limit.min_mps(), ideal, 0.0)
    assert expected_time_s(naive, dens, ideal) == pytest.approx(
        expected_time_s(prof, dens, ideal), rel=1e-6
    )


def test_search_profile_is_the_closed_form_and_radius_optimal_beats_it() -> None:
    cfg = SeekerConfig()
    for pol in ("optimal", "bang-bang", "certainty-equivalence"):
        assert search_profile(cfg, pol).segments == plan(pol, L_M, A_MPS2).segments
    ret, r = return_limits(cfg), cfg.control.detect_offset_m
    ro = search_profile(cfg, RADIUS_OPTIMAL)
    j_paper = expected_time_s(plan("optimal", L_M, A_MPS2), return_model=ret, sensor_radius_m=r)
    j_ro = expected_time_s(ro, return_model=ret, sensor_radius_m=r)
    assert j_ro < j_paper * (1 - 0.005)  # the finite radius is worth more than half a percent
    assert ro.search_end_m == pytest.approx(L_M - r)


def _run(ref: ReferenceStreamer, detect_at_s: float, period_s: float) -> list[tuple[float, ...]]:
    out: list[tuple[float, ...]] = []
    k = 0
    detected = False
    while k < 5000:
        t = k * period_s
        phase = ref.step(t)
        if not detected and ref.sva[0] >= detect_at_s:
            detected = ref.detect(float(ref.sva[0]))
        out.append((float(ref.x_m[0]), float(ref.x_m[1]), float(ref.v_mps[0]), float(ref.v_mps[1])))
        if phase is Phase.HOLD and detected:
            break
        k += 1
    return out


def test_chooser_on_a_line_keeps_the_along_path_return() -> None:
    """On a line the straight return (per-axis limits / √2) is never faster: the reference
    with the chooser is the line trial's reference, sample for sample."""
    period = 0.001
    path = LinePath((-0.5, 0.45), (0.5, 0.45))
    prof = plan("optimal", L_M, A_MPS2)
    along = RuckigReturn(2.0, 2.0, 200.0)
    straight = StraightReturn(2.0, 2.0, 200.0)
    plain = ReferenceStreamer(prof, path, ReturnStreamer(along, period), period, 0.015)
    chosen = ReferenceStreamer(
        prof,
        path,
        ReturnStreamer(along, period),
        period,
        0.015,
        straight=StraightStreamer(straight, period),
        chooser=PathReturn(path, along, straight),
    )
    a = _run(plain, 0.3, period)
    b = _run(chosen, 0.3, period)
    assert not chosen.straight_active
    assert len(a) == len(b)
    assert np.allclose(np.array(a), np.array(b), atol=1e-12)
    assert a[-1][0] == pytest.approx(-0.5 + plain.coin_estimate_m, abs=1e-6)
