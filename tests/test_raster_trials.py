"""Raster trials on the embedded simulator (issue 7 Must show): coins at random points of the
rectangle are all found, returned to within 5 mm, in a total time within 5 % of the
prediction; the MCAP log carries the raster for the 3D scene (the campaigns:
test_raster_campaign.py)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from control.coins import CoinInPlane, random_coins_m
from control.plans import plan_area
from drivers.config import SeekerConfig
from drivers.validation import load_config
from tools.recording.mcap_read import read_mcap
from tools.trial.runner import TrialRequest, run_trial

ROOT = Path(__file__).resolve().parent.parent
RASTER_TOML = str(ROOT / "configs" / "raster.toml")
CFG = load_config(RASTER_TOML)
N_COINS = 4


@pytest.mark.timeout(300)
def test_raster_trials_find_every_coin_within_5mm_and_5_percent(tmp_path: Path) -> None:
    pc = CFG.path
    coins = random_coins_m(pc.raster_origin_m, pc.raster_size_m, N_COINS, 2026)
    for k, coin in enumerate(coins):
        out = str(tmp_path / f"t{k}.mcap") if k == 0 else None
        req = TrialRequest("optimal", CoinInPlane(*coin), config=CFG, out_path=out, seed=k)
        res = run_trial(req, config_path=RASTER_TOML)
        assert res.found, (coin, res.stop_reason, res.stop_message)
        assert res.final_error_m is not None and res.final_error_m < 0.005, (coin, res)
        assert abs(res.total_time_s / res.predicted_total_time_s - 1.0) < 0.05, (coin, res)
    mc = read_mcap(tmp_path / "t0.mcap")
    meta = mc.trial_meta()
    pts = meta["path_points_m"]
    ap = plan_area(CFG)
    assert len(pts) >= 10 * ap.path.passes  # every pass and switch-back, not a zigzag
    ys = sorted({round(p[1], 4) for p in pts})
    assert ys[0] < pc.raster_origin_m[1] - 0.01  # the lead-in passes below the rectangle
    assert meta["coin_xy_m"] == pytest.approx(list(coins[0]))
    assert any("scene" in t.lower() for t in mc.topics())


def test_cli_refuses_a_coin_outside_the_rectangle() -> None:
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "trial",
            "--policy",
            "optimal",
            "--config",
            RASTER_TOML,
            "--coin-xy",
            "0.3,0.1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert "outside the raster rectangle" in p.stderr and "Traceback" not in p.stderr


# --------------------------------------------------------------------------- issue 25

DEFAULT = replace(SeekerConfig(), path=replace(SeekerConfig().path, kind="raster"))


def _edge_coins() -> list[tuple[str, tuple[float, float]]]:
    (x0, y0), (w, h) = DEFAULT.path.raster_origin_m, DEFAULT.path.raster_size_m
    d = plan_area(DEFAULT).path.spacing_m
    return [
        ("lower-left corner", (x0, y0)),
        ("upper-right corner", (x0 + w, y0 + h)),
        ("upper-left corner", (x0, y0 + h)),
        ("right edge", (x0 + w, y0 + 0.4 * h)),
        ("under the first pass", (x0 + 0.1, y0 + d / 2)),
        ("under the last pass", (x0 + 0.3, y0 + h - d / 2)),
        ("between passes 2 and 3", (x0 + 0.2, y0 + 2 * d)),
        ("between passes 5 and 6", (x0 + 0.45, y0 + 5 * d)),
    ]


@pytest.mark.timeout(600)
def test_coverage_raster_ends_over_every_coin_at_the_edges_and_between_passes() -> None:
    """The default configuration's raster (25 mm passes, 15 mm sensor) locates the coin by its
    chord and the cross move: at rest over it (found, final error within the tolerance) for
    coins at the rectangle's corners and edges, under the first and last pass and exactly
    between two passes, in the predicted time. On the in-process twin (the same frames and
    results as over the wire: tests/test_twin_equivalence.py runs a raster trial both ways;
    the trials of the test at the top of this file run over the wire)."""
    ap = plan_area(DEFAULT)
    assert ap.path.spacing_m == pytest.approx(0.025) and ap.chord is not None
    for name, coin in _edge_coins():
        req = TrialRequest("optimal", CoinInPlane(*coin), config=DEFAULT, seed=1, twin=True)
        res = run_trial(req)
        assert res.found and res.stop_reason.value == "completed_found", (name, res.stop_message)
        assert res.final_error_m is not None, name
        assert res.final_error_m <= DEFAULT.control.found_tolerance_m, (name, res.final_error_m)
        assert res.final_error_m <= ap.locate_error_bound_m + 5e-4, (name, res.final_error_m)
        assert res.total_time_s == pytest.approx(res.predicted_total_time_s, rel=0.02), name


@pytest.mark.timeout(300)
def test_the_mcap_scene_shows_the_chord_and_the_estimate(tmp_path: Path) -> None:
    """The localisation is recorded: the /scene "locate" entity carries the edges, the chord
    and the estimate (and a cross move's edge), its estimate where the arm came to rest."""
    # 8.5 mm below pass 2 (y 0.4125 m), 16.5 mm above pass 1 (unseen): either side of pass 2
    coin = (0.012, 0.404)
    out = tmp_path / "locate.mcap"
    res = run_trial(TrialRequest("optimal", CoinInPlane(*coin), config=DEFAULT, out_path=str(out)))
    assert res.found, res.stop_message
    mc = read_mcap(out)
    locs = [e for m in mc.topic("/scene") for e in m.data["entities"] if e["id"] == "locate"]
    steps = [dict((kv["key"], kv["value"]) for kv in e["metadata"])["step"] for e in locs]
    assert steps == ["cross", "crossed"]
    last = dict((kv["key"], kv["value"]) for kv in locs[-1]["metadata"])
    est = tuple(float(v) for v in last["estimate_m"].split(","))
    assert abs(est[0] - coin[0]) < 1e-3 and abs(est[1] - coin[1]) < 1e-3
    assert "cross_edge_m" in last and float(last["chord_m"]) > 0.02
    assert len(locs[-1]["spheres"]) >= 5 and locs[-1]["lines"]


@pytest.mark.timeout(300)
def test_a_coin_still_seen_where_the_search_ends_is_located_on_along_its_end() -> None:
    """configs/raster.toml's rectangle at coverage spacing is one pass: a coin near its end
    is still under the sensor when the search comes to rest; LOCATE goes on along the end
    tangent to the falling edge (planner.chord_locate.search_extension_m), then over it."""
    pc = replace(CFG.path, raster_spacing_m=0.0, raster_lead_in_m=0.0, raster_locate="chord")
    cfg = replace(CFG, path=pc)
    ap = plan_area(cfg)
    assert ap.path.passes == 1 and ap.model is not None
    coin = (0.047, 0.4063)
    pr = ap.model.predict(ap.profile, coin)
    assert pr.s_off_m == pytest.approx(ap.profile.state_at(ap.profile.end_time_s)[0])
    res = run_trial(TrialRequest("optimal", CoinInPlane(*coin), config=cfg))
    assert res.found, res.stop_message
    assert res.final_error_m is not None and res.final_error_m < 0.001
    assert res.total_time_s == pytest.approx(pr.total_s, rel=0.02)
