"""Campaigns of issue 7 on the embedded simulator: the raster campaign's report (Fig. 4, the
optimizer against the naive profile) and the finite-radius campaign on the line (the
planner's optimum for the 15 mm radius against the paper's profile). About 45 s."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from control.area_expect import area_path_plan
from drivers.validation import load_config
from tools.campaign.run import CampaignError, run_campaign
from tools.campaign.spec import plan_campaign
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
    assert cmp["expected_optimal_s"] < cmp["expected_naive_s"]
    # one expected time: the one seeker plan --path raster says for the same file
    pp = area_path_plan(CFG)
    assert cmp["expected_optimal_s"] == pp.expected_time_s
    assert cmp["expected_naive_s"] == pp.naive_expected_time_s
    # the dense first-edge file against its rectangle at coverage spacing, by the chord
    assert cmp["counterpart_locate"] == "chord" and cmp["counterpart_spacing_m"] == 0.0
    assert 0 < cmp["counterpart_expected_s"] < cmp["expected_optimal_s"]
    rep = make_report(tmp_path)
    assert (tmp_path / "report" / "fig4_raster_profile.png").stat().st_size > 10_000
    md = (tmp_path / "report" / "results.md").read_text()
    assert "naive" in md and f"{cmp['saving'] * 100:.1f} %" in md
    assert f"| {cmp['expected_optimal_s']:.3f} |" in md
    assert rep.results_md is not None
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored["raster"]["n_found"] == 2


def test_plan_says_the_expected_time_the_campaign_says(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    assert main(["plan", "--path", "raster", "--config", RASTER_TOML, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    pp = area_path_plan(CFG)
    assert out["expected_time_s"] == pp.expected_time_s
    assert out["naive_expected_time_s"] == pp.naive_expected_time_s
    assert out["segments"] == [s.to_dict() for s in pp.profile.segments]


def _off_target_trial(spec: Any) -> dict[str, Any]:
    """A trial that comes to rest 7.6 mm off the coin (as the first edge alone at coverage
    spacing does)."""
    return {
        "stop_reason": "completed_off_target",
        "stop_message": "completed off target: 7.60 mm from the coin",
        "found": False,
        "final_error_m": 0.0076 + 0.001 * spec.target_index,
        "total_time_s": 3.0,
        "predicted_total_time_s": 3.0,
        "coin_xy_m": list(spec.coin_xy_m),
    }


def test_off_target_trials_fail_the_campaign_and_show_their_errors(tmp_path: Path) -> None:
    plan = plan_campaign(("optimal",), 3, 1, 5, False, CFG, RASTER_TOML)
    out = run_campaign(plan, tmp_path, cfg=CFG, workers=1, run_fn=_off_target_trial, progress=False)
    assert [e for _, e in out.failed] == [
        f"completed off target, {7.6 + k:.2f} mm from the coin" for k in range(3)
    ]
    ra = out.summary["raster"]
    assert ra["n_found"] == 0 and ra["n_off_target"] == 3
    assert ra["max_final_error_m"] == pytest.approx(0.0096)
    assert ra["median_final_error_m"] == pytest.approx(0.0086)
    # a resumed run (nothing left to do) still says so
    again = run_campaign(
        plan, tmp_path, cfg=CFG, workers=1, run_fn=_off_target_trial, progress=False
    )
    assert again.ran == 0 and len(again.failed) == 3
    md = make_report(tmp_path).table_md
    assert md is not None and "| 0/3 | 3 |" in md and "8.60 / " in md and " / 9.60 |" in md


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


def test_report_compares_with_another_raster_campaign(tmp_path: Path) -> None:
    """seeker report DIR --compare DIR2: Fig. 4 and results.md carry the other campaign's
    way to locate, its expected and its measured mean total time."""
    plan = plan_campaign(("optimal",), 2, 1, 5, False, CFG, RASTER_TOML)
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        run_campaign(plan, d, cfg=CFG, workers=1, run_fn=_off_target_trial, progress=False)
    other = json.loads((b / "summary.json").read_text())
    other["setup"]["raster_locate"] = "chord"
    other["setup"]["spacing_m"] = 0.025
    other["comparison"]["expected_optimal_s"] = 1.234
    other["raster"]["mean_total_time_s"] = 1.3
    (b / "summary.json").write_text(json.dumps(other))
    rep = make_report(a, compare=b)
    md = (a / "report" / "results.md").read_text()
    assert "| compared campaign |" in md and "| chord | 25.0 mm | 0/2 | 1.234 | 1.300 |" in md
    assert (a / "report" / "fig4_raster_profile.png").stat().st_size > 10_000
    assert rep.table_md is not None
    with pytest.raises(CampaignError, match="not a raster campaign"):
        (b / "summary.json").write_text(json.dumps({"policies": {}}))
        make_report(a, compare=b)
