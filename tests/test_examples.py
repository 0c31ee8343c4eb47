"""The examples folder runs: `examples/demo.py` (the `make demo` job) on a small grid."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_runs_a_small_campaign_and_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "demo.py"), "--out", str(out), "--targets", "2"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for policy in ("optimal", "bang-bang", "certainty-equivalence"):
        assert len(list((out / policy).glob("*.mcap"))) == 2, policy
    assert (out / "summary.csv").is_file()
    assert (out / "summary.json").is_file()
    report = out / "report"
    assert (report / "results.md").is_file()
    assert len(list(report.glob("*.png"))) >= 3
    # the results table is printed at the end, with the paper's ratios beside ours
    assert "bang-bang" in proc.stdout and "certainty-equivalence" in proc.stdout
