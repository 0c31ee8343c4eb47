"""tools.report.campaign / seeker report: figures and the results table from a campaign
directory."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from test_log_campaign import CFG, POLICIES, fake_trial

from planner.policies import plan
from tools.campaign.run import run_campaign
from tools.campaign.spec import load_plan, plan_campaign
from tools.cli import main as cli_main
from tools.report.campaign import _series, make_report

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


def test_report_on_an_interrupted_campaign_says_it_is_incomplete(
    campaign: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "interrupted"
    shutil.copytree(campaign, copy)
    results = sorted(copy.glob("*/*.json"))
    assert len(results) == 36
    for f in results[2:]:  # what a campaign stopped after its first 2 trials leaves
        f.unlink()
    assert cli_main(["report", str(copy)]) == 0
    captured = capsys.readouterr()
    assert "incomplete campaign: 2 of 36 trials finished" in captured.err
    assert "incomplete campaign: 2 of 36" in (copy / "report" / "results.md").read_text()
    assert cli_main(["report", str(campaign)]) == 0  # the whole campaign: no such note
    assert "incomplete" not in capsys.readouterr().err


@pytest.mark.slow
def test_report_takes_a_trial_mcap_file(tmp_path: Path) -> None:
    """DEPLOY: a trial's MCAP opens with `seeker report`."""
    import subprocess
    import sys

    seeker = str(Path(sys.executable).with_name("seeker"))
    out = tmp_path / "first.mcap"
    trial = [seeker, "trial", "--policy", "optimal", "--coin", "0.25", "--out", str(out)]
    subprocess.run(trial, check=True, capture_output=True, timeout=300)
    r = subprocess.run([seeker, "report", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "| stop_reason | completed_found |" in r.stdout and "| found | True |" in r.stdout
    assert "| /joint_states |" in r.stdout
    speed = tmp_path / "first_report" / "speed.png"
    assert speed.read_bytes().startswith(PNG_MAGIC) and speed.stat().st_size > 20_000
    assert "![speed](speed.png)" in (tmp_path / "first_report" / "report.md").read_text()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(out.read_bytes()[:5000])
    r = subprocess.run([seeker, "report", str(bad)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and str(bad) in r.stderr and "Traceback" not in r.stderr
