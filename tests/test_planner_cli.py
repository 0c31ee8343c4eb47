"""`seeker plan`: the CLI contract of issue 2."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tools.cli import main

SQRT2 = math.sqrt(2.0)


def _plan_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    assert main(["plan", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_default_json_has_the_papers_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    out = _plan_json(capsys)
    for key in (
        "policy",
        "solver",
        "length_m",
        "accel_mps2",
        "expected_time_s",
        "arrival_time_s",
        "runout_m",
        "segments",
    ):
        assert key in out
    assert out["policy"] == "optimal" and out["solver"] == "closed-form"
    assert out["expected_time_s"] == pytest.approx((2 / 3) * (2 + SQRT2), rel=1e-6)
    assert out["arrival_time_s"] == pytest.approx(2 + SQRT2, rel=1e-9)
    assert out["switch_position_m"] == pytest.approx(3 - 2 * SQRT2, rel=1e-9)
    segs = out["segments"]
    assert isinstance(segs, list) and len(segs) == 2
    assert set(segs[0]) == {"t_start_s", "duration_s", "s_start_m", "v_start_mps", "accel_mps2"}


def test_policy_ratios_through_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    opt = _plan_json(capsys)["expected_time_s"]
    bb = _plan_json(capsys, "--policy", "bang-bang")["expected_time_s"]
    ce = _plan_json(capsys, "--policy", "certainty-equivalence", "--length", "0.5", "--accel", "2")
    opt_half = _plan_json(capsys, "--length", "0.5", "--accel", "2")["expected_time_s"]
    assert bb / opt == pytest.approx(1.146447, abs=1e-5)  # type: ignore[operator]
    assert ce["expected_time_s"] / opt_half == pytest.approx(SQRT2, abs=1e-5)  # type: ignore[operator]
    assert ce["runout_m"] == pytest.approx(0.5)


def test_auto_solver_goes_numeric_off_the_paper(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = _plan_json(capsys, "--vmax", "0.4")
    assert out["solver"] == "numeric" and out["peak_speed_mps"] <= 0.4 + 1e-9  # type: ignore[operator]
    numeric = _plan_json(capsys, "--solver", "numeric")
    assert numeric["expected_time_s"] == pytest.approx((2 / 3) * (2 + SQRT2), abs=1e-4)
    dens = tmp_path / "d.csv"
    dens.write_text("s,density\n0,0.2\n1,1.8\n")
    rising = _plan_json(capsys, "--density", str(dens))
    assert rising["solver"] == "numeric"
    assert rising["expected_time_s"] > numeric["expected_time_s"]  # type: ignore[operator]


def test_table_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "fig1.png"
    assert main(["plan", "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "expected time" in text and "2.276142" in text
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--length", "-1"], "-1.0"),
        (["--accel", "0"], "0.0"),
        (["--vmax", "0"], "--vmax"),
        (["--vmax", "0.2", "--solver", "closed-form"], "--solver numeric"),
        (["--density", "/nonexistent/d.csv"], "/nonexistent/d.csv"),
        (["--sensor-radius", "2"], "--sensor-radius"),
        (["--policy", "bang-bang", "--solver", "numeric"], "--policy optimal"),
        (["--jerk", "-5", "--return", "ruckig"], "--jerk"),
    ],
)
def test_bad_input_exits_2_with_message(
    capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    assert main(["plan", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_bad_density_files(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    for name, text, needle in [
        ("neg.csv", "s,density\n0,1\n1,-1\n", "negative"),
        ("hdr.csv", "pos,p\n0,1\n1,1\n", "header"),
        ("empty.csv", "", "empty"),
    ]:
        f = tmp_path / name
        f.write_text(text)
        assert main(["plan", "--density", str(f)]) == 2
        assert needle in capsys.readouterr().err
    f = tmp_path / "long.csv"
    f.write_text("s,density\n0,1\n2,1\n")
    assert main(["plan", "--density", str(f), "--length", "1"]) == 2
    assert "--length 2" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "needle"), [(["--policy", "nope"], "invalid choice"), (["--length", "abc"], "'abc'")]
)
def test_argparse_rejections_exit_2(
    capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    with pytest.raises(SystemExit) as info:
        main(["plan", *args])
    assert info.value.code == 2
    assert needle in capsys.readouterr().err
