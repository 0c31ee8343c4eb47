"""A real campaign on the embedded simulator: ratios to optimal consistent with the model.

30 lockstep trials (3 policies x 10 coins), two at a time, half a minute to a minute per
setup: the default setup (15 mm sensing radius, Ruckig return) at seeded random coins, within
the summary's standard errors; and the ideal-like one of examples/ideal_like.toml (2 mm
radius, stiff return) on a grid of coins, within 0.02 of the model's ratios and 0.03 of the
paper's 1.146 (bang-bang) and 1.414 (certainty equivalence); measured 2026-12-15: 1.155 and
1.425.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.config import SeekerConfig
from drivers.validation import load_config

ROOT = Path(__file__).resolve().parents[1]
IDEAL_LIKE = ROOT / "examples" / "ideal_like.toml"
POLICIES = ("optimal", "bang-bang", "certainty-equivalence")
#: the paper's ratios to optimal with the ideal return
PAPER_RATIO = {"bang-bang": 1.146447, "certainty-equivalence": math.sqrt(2.0)}


@pytest.mark.slow
@pytest.mark.parametrize("setup", ["default", "ideal-like"])
def test_real_campaign_ratios_are_consistent_with_the_model(setup: str, tmp_path: Path) -> None:
    from tools.campaign.run import run_campaign
    from tools.campaign.spec import plan_campaign

    cfg = SeekerConfig() if setup == "default" else load_config(IDEAL_LIKE)
    config_path = None if setup == "default" else str(IDEAL_LIKE)
    # default: seeded random coins, judged by the summary's standard errors; ideal-like: a
    # grid of 10 coins (the mean over a grid is a quadrature of the expectation), judged
    # against the model's and the paper's ratios directly
    grid = setup == "ideal-like"
    p = plan_campaign(POLICIES, 10, 1, 11, grid, cfg, config_path)
    out = run_campaign(p, tmp_path, cfg=cfg, workers=2, progress=False)
    assert not out.failed, out.failed
    s = out.summary["policies"]
    assert s["optimal"]["n_found"] == 10
    for e in s.values():  # the controller reproduces the model at the same coins to 2 %
        assert abs(e["mean_total_time_s"] - e["model_mean_at_targets_s"]) <= (
            0.02 * e["model_mean_at_targets_s"]
        )
    for name in ("bang-bang", "certainty-equivalence"):
        e = s[name]
        print(
            f"{setup} {name}: ratio {e['ratio_to_optimal']:.3f} ± {e['ratio_sem']:.3f} "
            f"(model {e['model_ratio_to_optimal']:.3f}, paper {PAPER_RATIO[name]:.3f})"
        )
        assert e["n_found"] == 10
        # the measured ratio agrees with the model's ratio at the same coins within 3 SE
        model_at_coins = e["model_mean_at_targets_s"] / s["optimal"]["model_mean_at_targets_s"]
        assert abs(e["ratio_to_optimal"] - model_at_coins) <= 3 * e["ratio_sem"] + 0.01
        assert abs(e["ratio_to_optimal"] - e["model_ratio_to_optimal"]) <= 3 * e["ratio_sem"] + 0.01
        if grid:
            assert abs(e["ratio_to_optimal"] - e["model_ratio_to_optimal"]) <= 0.02
            assert abs(e["ratio_to_optimal"] - PAPER_RATIO[name]) <= 0.03
