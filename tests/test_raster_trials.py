"""Raster trials on the embedded simulator (issue 7 Must show): coins at random points of the
rectangle are all found, returned to within 5 mm, in a total time within 5 % of the
prediction; the MCAP log carries the raster for the 3D scene; the finite-radius campaign on
the line and the raster campaign reach the report. About a minute on two cores."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from control.area_trial import plan_area, random_coins_m
from drivers.config import load_config
from tools.campaign import plan_campaign, run_campaign
from tools.mcap_read import read_mcap
from tools.raster_trial import run_area_trial
from tools.report import make_report
from tools.trial_runner import TrialRequest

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
        req = TrialRequest(policy="optimal", coin_s_m=0.0, config=CFG, out_path=out, seed=k)
        res = run_area_trial(req, coin, config_path=RASTER_TOML)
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


@pytest.mark.timeout(300)
def test_raster_campaign_report_has_fig4_and_the_comparison(tmp_path: Path) -> None:
    plan = plan_campaign(("optimal",), 2, 1, 5, False, CFG, RASTER_TOML)
    assert len(plan.coins_xy_m) == 2 and not plan.targets_m
    out = run_campaign(plan, tmp_path, cfg=CFG, progress=False)
    assert not out.failed, out.failed
    ra = out.summary["raster"]
    assert ra["n_found"] == 2 and ra["max_final_error_m"] < 0.005
    assert ra["max_time_deviation"] < 0.05
    cmp = out.summary["comparison"]
    assert cmp["mc_optimal_s"] < cmp["mc_naive_s"] and cmp["model_optimal_s"] < cmp["model_naive_s"]
    rep = make_report(tmp_path)
    assert (tmp_path / "report" / "fig4_raster_profile.png").stat().st_size > 10_000
    md = (tmp_path / "report" / "results.md").read_text()
    assert "naive" in md and f"{cmp['mc_saving'] * 100:.1f} %" in md
    assert rep.results_md is not None
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored["raster"]["n_found"] == 2


@pytest.mark.timeout(300)
def test_finite_radius_campaign_on_the_line(tmp_path: Path) -> None:
    line = load_config(None)
    plan = plan_campaign(("optimal", "radius-optimal"), 3, 1, 9, True, line)
    out = run_campaign(plan, tmp_path, cfg=line, progress=False)
    assert not out.failed, out.failed
    pol = out.summary["policies"]
    ro = pol["radius-optimal"]
    assert ro["n_found"] == 3
    assert ro["model_ratio_to_optimal"] < 0.995  # the optimum for r = 15 mm saves time
    # the controller reproduces the model at the same coins, for both profiles
    for e in pol.values():
        assert abs(e["mean_total_time_s"] / e["model_mean_at_targets_s"] - 1.0) < 0.02
    make_report(tmp_path)
    md = (tmp_path / "report" / "results.md").read_text()
    assert "Finite sensing radius" in md and "| radius-optimal |" in md
