"""`seeker plan --config` plans what `seeker trial --config` runs; strict numeric options;
options that do not apply are refused (issue 12 items 4-5, issue 13 items 4, 8-10)."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from control.path_setup import (
    RADIUS_OPTIMAL,
    path_from_config,
    return_limits,
    search_kind,
    search_profile,
)
from control.plans import LinePlan, plan_search
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.validation import load_config
from planner.cost import expected_time_s
from planner.runout import runout_m
from tools.cli import argtypes as at
from tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
SIM = str(ROOT / "configs" / "sim.toml")
RASTER = str(ROOT / "configs" / "raster.toml")


def _plan_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    assert main(["plan", "--json", *args]) == 0
    out: dict[str, object] = json.loads(capsys.readouterr().out)
    return out


@pytest.mark.parametrize("policy", ["optimal", "bang-bang", RADIUS_OPTIMAL])
def test_plan_with_config_is_the_trials_plan(
    capsys: pytest.CaptureFixture[str], policy: str
) -> None:
    cfg = load_config(SIM)
    out = _plan_json(capsys, "--config", SIM, "--policy", policy)
    # the defaults come from the file: L, A, radius, return
    assert out["length_m"] == cfg.path.search_length_m == 0.5
    assert out["accel_mps2"] == cfg.path.accel_mps2 == 2.0
    assert out["sensor_radius_m"] == cfg.control.detect_offset_m
    assert out["return_model"] == "ruckig" and out["jerk_mps3"] == cfg.ret.jerk_mps3
    sources = out["sources"]
    assert (
        isinstance(sources, dict)
        and sources["accel_mps2"] == "path.accel_mps2 of the configuration"
    )
    # ... and the profile is the one the trial runs, evaluated with the trial's return
    lp = plan_search(cfg, policy)
    assert isinstance(lp, LinePlan)
    segs = out["segments"]
    assert isinstance(segs, list) and len(segs) == len(lp.profile.segments)
    assert [s["accel_mps2"] for s in segs] == pytest.approx(
        [s.accel_mps2 for s in lp.profile.segments]
    )
    ret, r = return_limits(cfg), cfg.control.detect_offset_m
    assert out["expected_time_s"] == pytest.approx(expected_time_s(lp.profile, None, ret, r))
    assert out["runout_m"] == pytest.approx(runout_m(lp.profile, ret, r), abs=1e-3)


def test_plan_without_config_is_the_papers_problem_and_says_so(
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = _plan_json(capsys)
    assert (out["length_m"], out["accel_mps2"], out["sensor_radius_m"]) == (1.0, 1.0, 0.0)
    assert out["return_model"] == "ideal"
    assert out["expected_time_s"] == pytest.approx(2.276142, abs=1e-6)  # the paper's J*
    assert main(["plan"]) == 0
    text = capsys.readouterr().out
    assert "the paper's problem (no --config)" in text
    assert main(["plan", "--config", SIM, "--accel", "1"]) == 0
    text = capsys.readouterr().out
    assert "from the command line: A (--accel)" in text and "configs/sim.toml" in text


def test_the_command_in_raster_toml_runs(capsys: pytest.CaptureFixture[str]) -> None:
    # the command written in configs/raster.toml's own comment
    assert "seeker plan --path raster --config configs/raster.toml" in Path(RASTER).read_text()
    out = _plan_json(capsys, "--path", "raster", "--config", RASTER)
    path = out["path"]
    assert isinstance(path, dict)
    assert path["spacing_m"] < 0.0021 and out["accel_mps2"] == 2.0
    assert isinstance(path["trial_return_runout_m"], float) and path["trial_return_runout_m"] > 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--raster-size", "0.1,0.2"], "--raster-size"),
        (["--spacing", "0.01"], "--spacing"),
        (["--jerk", "100"], "--jerk"),
        (["--config", SIM, "--return", "ideal", "--jerk", "100"], "--jerk"),
        (["--normal-accel", "2"], "--normal-accel"),
        (["--arm-limits"], "--arm-limits"),
        (["--path", "raster", "--length", "1"], "--length"),
        (["--plot", "fig.xyz"], "fig.xyz"),
    ],
)
def test_options_that_do_not_apply_are_refused(
    capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    assert main(["plan", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_plot_without_suffix_names_the_file_it_writes(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    target = tmp_path / "noext"
    assert main(["plan", "--plot", str(target)]) == 0
    out = capsys.readouterr().out
    assert f"plot written to {target}.png" in out
    assert (tmp_path / "noext.png").is_file() and not target.exists()


def test_density_csv_with_a_byte_order_mark_is_read(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    f = tmp_path / "d.csv"
    f.write_bytes("\ufeffs,density\n0,1\n1,3\n".encode())
    out = _plan_json(capsys, "--density", str(f), "--solver", "numeric")
    assert out["density"] == str(f) and out["length_m"] == 1.0


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["plan", "--accel", "inf"], "'inf'"),
        (["plan", "--length", "nan"], "'nan'"),
        (["trial", "--coin", "nan"], "'nan'"),
        (["trial", "--coin-xy", "0.1"], "'0.1'"),
        (["trial", "--coin-xy", "0.1,inf"], "'0.1,inf'"),
        (["sim", "--mass-scale", "-1"], "'-1'"),
        (["bus", "--drop-rate", "nan"], "'nan'"),
        (["dump", "--timeout", "inf"], "'inf'"),
        (["dump", "--count", "1.5"], "'1.5'"),
        (["probe", "--sdo-timeout", "nan"], "'nan'"),
        (["campaign", "--out", "x", "--policies", ""], "--policies"),
        (["campaign", "--out", "x", "--seed", "-1"], "'-1'"),
        (["report", "x", "--target", "-2"], "'-2'"),
    ],
)
def test_numeric_options_are_checked_by_argparse(
    capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_negative_values_are_values_not_options() -> None:
    from tools.cli import build_parser

    args = build_parser().parse_args(["trial", "--coin-xy", "-0.04,0.40", "--path", "raster"])
    assert args.coin_xy == (-0.04, 0.40)
    args = build_parser().parse_args(["plan", "--accel", "-1e-3"])
    assert args.accel == -1e-3  # then refused by the plan, with its own message


def test_argtypes_units() -> None:
    assert at.point()("-1.5, 2") == (-1.5, 2.0)
    assert at.float_in(0, 1, hi_open=True)("0") == 0.0
    for bad in ("1", "nan", "x", "-0.1"):
        with pytest.raises(argparse.ArgumentTypeError):
            at.float_in(0, 1, hi_open=True)(bad)
    assert at.int_in(0, 5)("5") == 5
    for bad in ("6", "-1", "1.5", "0x3"):
        with pytest.raises(argparse.ArgumentTypeError):
            at.int_in(0, 5)(bad)
    with pytest.raises(argparse.ArgumentTypeError):
        at.point(positive=True)("0.1,-0.2")


def test_trial_and_campaign_refuse_a_line_on_a_raster_file(tmp_path: Path) -> None:
    cfg = load_config(RASTER)
    with pytest.raises(ConfigError, match=r"path\.kind is 'raster'"):
        search_kind(cfg, "line")
    assert search_kind(cfg, None) == "raster" and search_kind(SeekerConfig(), "raster") == "raster"
    out = tmp_path / "c"
    for cmd in (["campaign", "--out", str(out)], ["trial", "--coin", "0.1"]):
        p = subprocess.run(
            [sys.executable, "-m", "tools.cli", *cmd, "--config", RASTER, "--path", "line"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 2, p.stderr
        assert "path.kind is 'raster'" in p.stderr and len(p.stderr.splitlines()) == 1
    assert not out.exists()


def test_nothing_hard_codes_the_sensing_radius() -> None:
    small = load_config(ROOT / "examples" / "ideal_like.toml")  # r = 2 mm
    raster_cfg = replace(small, path=replace(small.path, kind="raster"))
    path = path_from_config(raster_cfg)
    # the derived spacing comes from the configured radius (0.9 x 2r), not from 15 mm
    assert path.spacing_m <= 2 * small.sensor.sensing_radius_m  # type: ignore[attr-defined]
    ro = search_profile(small, RADIUS_OPTIMAL)
    assert ro.segments != search_profile(SeekerConfig(), RADIUS_OPTIMAL).segments
    src = (ROOT / "control" / "trial.py").read_text() + (ROOT / "control" / "plans.py").read_text()
    assert "0.015" not in src


@pytest.mark.timeout(300)
def test_default_raster_trial_stays_inside_its_workspace() -> None:
    """Issue 13 item 4: the default configuration's raster, default coin, detected at 2.79 s:
    the return left the workspace box while the plan said runout 0. The area plan now tries
    every possible detection point and draws the workspace around every return."""
    from control.plans import plan_area

    cfg = replace(SeekerConfig(), path=replace(SeekerConfig().path, kind="raster"))
    ap = plan_area(cfg)
    x0, _, x1, _ = ap.motion_box_m
    pts = ap.path.points_m(4001)
    assert x1 - float(pts[:, 0].max()) > 0.05  # the returns overshoot past the old box margin
    assert ap.runout_m == pytest.approx(
        max(x1 - float(pts[:, 0].max()), float(pts[:, 0].min()) - x0), abs=2e-3
    )
    p = subprocess.run(
        [sys.executable, "-m", "tools.cli", "trial", "--path", "raster", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=280,
    )
    d = json.loads(p.stdout)
    # issue 25: at coverage spacing the chord locates the coin; the trial ends over it
    assert d["stop_reason"] == "completed_found", d["stop_message"]
    assert p.returncode == 0, p.stderr
    assert d["final_error_m"] <= cfg.control.found_tolerance_m
    assert d["locate_error_bound_m"] == pytest.approx(ap.locate_error_bound_m)
    _, t_det, total = ap.predicted_times_s((d["coin_xy_m"][0], d["coin_xy_m"][1]))
    assert d["detect_time_s"] == pytest.approx(t_det, abs=0.005)
    assert d["total_time_s"] == pytest.approx(total, rel=0.01)
    assert d["runout_m"] == pytest.approx(ap.runout_m) and d["runout_m"] > 0.05
    assert math.isfinite(d["final_error_m"])


def test_campaign_refuses_a_policy_the_path_cannot_run_before_starting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = tmp_path / "short.toml"
    short.write_text("[path]\nend_m = [0.05, 0.45]\n", encoding="utf-8")
    out = tmp_path / "c"
    assert main(["campaign", "--config", str(short), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "certainty-equivalence needs 0.500 m of runout" in err and not out.exists()


def _cli(*args: str) -> str:
    """`seeker ARGS...` as a user types it; its stdout (exit 0 asserted)."""
    p = subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    return p.stdout


def _recorded_segments(mcap: Path) -> list[dict[str, float]]:
    from tools.recording.mcap_read import read_mcap

    segs: list[dict[str, float]] = read_mcap(mcap).trial_meta()["profile"]["segments"]
    return segs


@pytest.mark.timeout(900)
@pytest.mark.parametrize(
    ("config", "coin"),
    [(SIM, ("--coin", "0.3")), (RASTER, ("--coin-xy", "0.01,0.41"))],
    ids=["line", "raster"],
)
def test_plan_trial_and_campaign_plan_the_same_search_from_the_same_file(
    tmp_path: Path, config: str, coin: tuple[str, str]
) -> None:
    """Issue 22: `seeker plan --config configs/raster.toml` planned a line (L = 0.5 m) while
    `seeker trial` with the same file ran the raster. Now all three plan the file's search:
    the profile `seeker plan` prints is the one the trial and the campaign's trial record."""
    cfg = load_config(config)
    plan = json.loads(_cli("plan", "--config", config, "--json"))
    trial_mcap = tmp_path / "trial.mcap"
    trial = json.loads(
        _cli("trial", "--config", config, "--twin", *coin, "--out", str(trial_mcap), "--json")
    )
    out = tmp_path / "campaign"
    _cli(
        *("campaign", "--config", config, "--policies", "optimal", "--targets", "1"),
        *("--workers", "1", "--no-progress", "--out", str(out)),
    )
    planned = plan["segments"]
    assert isinstance(planned, list) and len(planned) > 1
    for recorded in (
        _recorded_segments(trial_mcap),
        _recorded_segments(out / "optimal" / "t000_r00.mcap"),
    ):
        assert len(recorded) == len(planned)
        for a, b in zip(recorded, planned, strict=True):
            assert a == pytest.approx(b, rel=1e-12, abs=1e-15)
    assert trial["found"] and trial["stop_reason"] == "completed_found"
    if cfg.path.kind == "raster":
        path = plan["path"]
        assert isinstance(path, dict) and path["kind"] == "raster" and plan["as_trial"] is True
        assert plan["length_m"] == pytest.approx(path_from_config(cfg).length_m)
        assert plan["length_m"] > 3 * cfg.path.search_length_m  # not the 0.5 m line of before
        assert trial["path"] == "raster" and trial["raster_passes"] == path["passes"]
        assert path["trial_return_runout_m"] == pytest.approx(trial["runout_m"])
    else:
        assert plan["length_m"] == cfg.path.search_length_m
        assert plan["runout_m"] == pytest.approx(trial["runout_m"], abs=1e-3)
