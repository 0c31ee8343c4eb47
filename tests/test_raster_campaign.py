"""Campaigns of issue 7 on the embedded simulator: the raster campaign's report (Fig. 4, the
optimizer against the naive profile) and the finite-radius campaign on the line (the
planner's optimum for the 15 mm radius against the paper's profile). About 45 s."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.config import load_config
from tools.campaign.run import plan_campaign, run_campaign
from tools.report.campaign import make_report

ROOT = Path(__file__).resolve().parent.parent
RASTER_TOML = str(ROOT / "configs" / "raster.toml")
CFG = load_config(RASTER_TOML)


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
