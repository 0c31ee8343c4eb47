"""tools.report / seeker report: figures and the results table from a campaign directory."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from test_log_campaign import CFG, POLICIES, fake_trial

from planner.policies import plan
from tools.campaign import load_plan, plan_campaign, run_campaign
from tools.cli import main as cli_main
from tools.report import _series, make_report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report_campaign")
    run_campaign(
        plan_campaign(POLICIES, 6, 2, 5, True, CFG),
        out,
        cfg=CFG,
        workers=2,
        run_fn=fake_trial,
        progress=False,
    )
    return out


def test_report_writes_three_figures_and_the_results_table(campaign: Path) -> None:
    outcome = make_report(campaign)
    names = sorted(f.name for f in outcome.figures)
    assert names == [
        "fig1_velocity_profiles.png",
        "fig3a_velocity_one_target.png",
        "fig3b_total_time_vs_target.png",
    ]
    for f in outcome.figures:
        data = f.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000
    md = (campaign / "report" / "results.md").read_text()
    for p in POLICIES:
        assert f"| {p} | 12/12 |" in md
    assert "1.146 (+14.6 %)" in md and "1.414 (+41.4 %)" in md
    for f in outcome.figures:
        assert f"]({f.name})" in md


def test_fig3a_reads_the_measured_speed_from_the_mcap_files(campaign: Path) -> None:
    outcome = make_report(campaign, target_index=4)
    assert outcome.fig3a_target_index == 4
    plan_ = load_plan(campaign)
    spec = next(s for s in plan_.specs(campaign) if s.policy == "optimal" and s.target_index == 4)
    t, v_act, v_ref, t_det = _series(spec.out_path)
    prof = plan("optimal", CFG.path.search_length_m, CFG.path.accel_mps2)
    assert max(v_act) == pytest.approx(prof.peak_speed_mps, rel=0.02)
    assert v_ref == v_act and t == sorted(t)
    assert t_det is not None and 0 < t_det < t[-1]


def test_cli_report_and_its_errors(
    campaign: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["report", str(campaign)]) == 0
    assert "certainty-equivalence" in capsys.readouterr().out
    assert cli_main(["report", str(tmp_path)]) == 2
    assert "not a campaign directory" in capsys.readouterr().err
    assert cli_main(["report", str(campaign), "--target", "99"]) == 2
    assert "--target" in capsys.readouterr().err


def test_a_truncated_mcap_is_a_clear_error_naming_the_file(
    campaign: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "c"
    shutil.copytree(campaign, copy)
    victim = copy / "optimal" / "t004_r00.mcap"
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    assert cli_main(["report", str(copy), "--target", "4"]) == 2
    err = capsys.readouterr().err
    assert "t004_r00.mcap" in err and "truncated or corrupt" in err
