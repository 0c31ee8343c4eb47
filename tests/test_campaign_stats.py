"""One statistics helper (tools.campaign.stats.mean_sem) for campaigns and reports, n = 1
decided once.

The standard error of a single sample is undefined: NaN in Python, ``null`` in
summary.json, "–" in the tables, no error bar in Fig. 3b; campaign and report agree.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tools.campaign.stats import mean_sem


def test_mean_sem() -> None:
    m, e = mean_sem([1.0, 2.0, 4.0])
    assert m == pytest.approx(7 / 3)
    sd = math.sqrt(((1 - m) ** 2 + (2 - m) ** 2 + (4 - m) ** 2) / 2)
    assert e == pytest.approx(sd / math.sqrt(3))
    one = mean_sem([2.5])
    assert one[0] == 2.5 and math.isnan(one[1])
    assert all(math.isnan(x) for x in mean_sem([]))


def test_campaign_and_report_agree_on_one_trial_per_policy(tmp_path: Path) -> None:
    from test_log_campaign import CFG, fake_trial

    from tools.campaign.run import run_campaign
    from tools.campaign.spec import plan_campaign
    from tools.report.campaign import make_report

    plan = plan_campaign(("optimal", "bang-bang"), 1, 1, 2, True, CFG)
    out = run_campaign(plan, tmp_path, cfg=CFG, workers=1, run_fn=fake_trial, progress=False)
    assert out.ran == 2
    for e in out.summary["policies"].values():
        assert e["n_found"] == 1 and math.isnan(e["sem_total_time_s"])
    written = json.loads((tmp_path / "summary.json").read_text())
    assert all(e["sem_total_time_s"] is None for e in written["policies"].values())
    report = make_report(tmp_path)
    row = next(ln for ln in report.table_md.splitlines() if ln.startswith("| optimal"))
    assert "–" in row and " 0.0000 " not in row  # no claimed zero scatter
