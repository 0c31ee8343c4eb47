"""The 2-D coin estimate after the first rising edge on a raster, and its straight return."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.coins import random_coins_m
from control.plans import plan_area
from control.reference import Phase, ReferenceStreamer
from drivers.validation import load_config
from planner.localize import CoinLocator, DetectionGeometry, rectangle_support
from planner.path_returns import StraightStreamer
from planner.paths import RasterPath
from planner.returns import ReturnStreamer

R_M = 0.015
ORIGIN = (-0.05, 0.40)
SIZE = (0.1, 0.02)


def _errors(path: RasterPath, loc: CoinLocator, n: int, seed: int) -> np.ndarray:
    geo = DetectionGeometry(path, R_M)
    coins = np.array(random_coins_m(ORIGIN, SIZE, n, seed))
    s = geo.first_detections_m(coins)
    assert np.all(np.isfinite(s)), "the raster must see every coin of the rectangle"
    est = np.empty(2)
    out = []
    for c, sd in zip(coins, s, strict=True):
        loc.estimate(float(sd), est)
        out.append(math.hypot(est[0] - c[0], est[1] - c[1]))
    return np.array(out)


def test_dense_raster_with_lead_in_locates_every_coin_within_its_bound() -> None:
    d = 0.002
    lead = R_M
    path = RasterPath(
        (ORIGIN[0], ORIGIN[1] - lead), (SIZE[0], SIZE[1] + lead), round((SIZE[1] + lead) / d)
    )
    loc = CoinLocator(path, R_M, rectangle_support(ORIGIN, SIZE))
    err = _errors(path, loc, 300, 11)
    # the arc's half chord: about sqrt(r d / 2) = 3.9 mm for 2 mm passes
    assert loc.worst_error_m == pytest.approx(math.sqrt(R_M * d / 2), rel=0.15)
    assert loc.worst_error_m < 0.005
    assert err.max() <= loc.worst_error_m + 2e-4


def test_without_lead_in_the_first_pass_cannot_locate_the_coin() -> None:
    """The first pass over the rectangle sees coins up to r beside it with no earlier pass to
    exclude them: the bound grows to the size of the sensing radius."""
    path = RasterPath(ORIGIN, SIZE, 10)
    loc = CoinLocator(path, R_M, rectangle_support(ORIGIN, SIZE))
    assert loc.worst_error_m > 0.008
    assert _errors(path, loc, 300, 11).max() > 0.005


def test_reference_runs_the_straight_return_to_the_estimate() -> None:
    cfg = load_config("configs/raster.toml")
    ap = plan_area(cfg)
    period = 0.001
    ref = ReferenceStreamer(
        ap.profile,
        ap.path,
        ReturnStreamer(ap.returns, period),
        period,
        cfg.control.detect_offset_m,
        straight=StraightStreamer(ap.straight, period),
        locator=ap.locator,
    )
    coin = (0.0123, 0.4111)
    s_det = ap.geometry.first_detection_m(coin)
    k = 0
    while True:
        ref.step(k * period)
        if float(ref.sva[0]) >= s_det:
            assert ref.detect(s_det)
            break
        k += 1
    assert ref.straight_active
    est = ref.coin_estimate_xy_m.copy()
    assert math.hypot(est[0] - coin[0], est[1] - coin[1]) <= ap.locator.worst_error_m + 1e-4
    steps = 0
    while ref.step(0.0) is not Phase.HOLD:
        steps += 1
        assert steps < 5000
    assert ref.returned
    assert ref.x_m == pytest.approx(est, abs=1e-9)
    assert np.abs(ref.v_mps).max() < 1e-12
    ref.step(0.0)  # HOLD stays over the estimate (not back on the path)
    assert ref.x_m == pytest.approx(est, abs=1e-9)
