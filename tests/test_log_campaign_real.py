"""A real campaign on the embedded simulator: ratios to optimal consistent with the model.

30 lockstep trials (3 policies x 10 random coins), two at a time: about a minute.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from drivers.config import SeekerConfig
from tools.campaign import plan_campaign, run_campaign

CFG = SeekerConfig()
POLICIES = ("optimal", "bang-bang", "certainty-equivalence")


def _real_trials_available() -> bool:
    from tools.cli import COMMANDS

    return importlib.util.find_spec("tools.trial_runner") is not None and "sim" in COMMANDS


@pytest.mark.slow
@pytest.mark.skipif(
    not _real_trials_available(),
    reason="real trials need tools.trial_runner and the embedded simulator "
    "(`seeker sim`), which are not available yet",
)
def test_real_campaign_ratios_are_consistent_with_the_model(tmp_path: Path) -> None:
    p = plan_campaign(POLICIES, 10, 1, 11, False, CFG)
    out = run_campaign(p, tmp_path, cfg=CFG, workers=2, progress=False)
    assert not out.failed, out.failed
    s = out.summary["policies"]
    assert s["optimal"]["n_found"] == 10
    for e in s.values():  # the controller reproduces the model at the same coins to 2 %
        assert abs(e["mean_total_time_s"] - e["model_mean_at_targets_s"]) <= (
            0.02 * e["model_mean_at_targets_s"]
        )
    for name in ("bang-bang", "certainty-equivalence"):
        e = s[name]
        assert e["n_found"] == 10
        # the measured ratio agrees with the model's ratio at the same coins within 3 SE
        model_at_coins = e["model_mean_at_targets_s"] / s["optimal"]["model_mean_at_targets_s"]
        assert abs(e["ratio_to_optimal"] - model_at_coins) <= 3 * e["ratio_sem"] + 0.01
        assert abs(e["ratio_to_optimal"] - e["model_ratio_to_optimal"]) <= 3 * e["ratio_sem"] + 0.01
