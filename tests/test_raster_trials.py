"""Raster trials on the embedded simulator (issue 7 Must show): coins at random points of the
rectangle are all found, returned to within 5 mm, in a total time within 5 % of the
prediction; the MCAP log carries the raster for the 3D scene. About 25 s (the campaigns:
test_raster_campaign.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from control.area_trial import plan_area, random_coins_m
from drivers.config import load_config
from tools.recording.mcap_read import read_mcap
from tools.trial.raster import run_area_trial
from tools.trial.runner import TrialRequest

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
