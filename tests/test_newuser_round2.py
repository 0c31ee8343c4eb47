"""Issue 28: tried as a new user would, round two. Every test runs the command as it is
typed (``seeker ...`` in a subprocess) and checks the exit code and the one line (or the
figure's data)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SEEKER = str(Path(sys.executable).with_name("seeker"))
#: a small campaign with two coins under the sensor at the start (0.0132 and 0.0066 m,
#: within the 15 mm sensing offset: found by the falling edge) and one far out (0.4732 m)
SMALL = ["--targets", "3", "--seed", "316", "--policies", "optimal,bang-bang"]


def seeker(
    *argv: str, cwd: Path | None = None, timeout: float = 240
) -> subprocess.CompletedProcess[str]:
    """``seeker ARGV...`` as a user types it."""
    return subprocess.run(
        [SEEKER, *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd or ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def one_line(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    """The stderr of a refused command: exactly one line, holding every needle, no traceback."""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def tree(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


# --------------------------------------------------------------------------- item 1


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("round2") / "c"
    proc = seeker("campaign", *SMALL, "--workers", "1", "--no-progress", "--out", str(out))
    assert proc.returncode in (0, 1), proc.stderr  # 1: a trial failed (its row is not used)
    return out


def _found_rows(out: Path) -> dict[str, list[dict[str, Any]]]:
    rows: dict[str, list[dict[str, Any]]] = {}
    for f in sorted(out.glob("*/t*.json")):
        r = json.loads(f.read_text())
        if r.get("found"):
            rows.setdefault(str(r["policy"]), []).append(r)
    return rows


def test_report_model_is_the_mean_of_the_trials_own_predictions(small_campaign: Path) -> None:
    proc = seeker("report", str(small_campaign))
    assert proc.returncode == 0, proc.stderr
    rows = _found_rows(small_campaign)
    summary = json.loads((small_campaign / "summary.json").read_text())
    under = [r for rs in rows.values() for r in rs if float(r["coin_s_m"]) < 0.015]
    assert under, "the campaign must hold a coin under the sensor at the start"
    table = {
        cells[1].strip(): cells
        for line in proc.stdout.splitlines()
        if len(cells := line.split("|")) > 4
    }
    for policy, rs in rows.items():
        mean_pred = float(np.mean([float(r["predicted_total_time_s"]) for r in rs]))
        model = summary["policies"][policy]["model_mean_at_targets_s"]
        assert abs(model - mean_pred) <= 1e-3, (policy, model, mean_pred)
        assert abs(float(table[policy][4]) - mean_pred) <= 1.5e-3  # the table, 3 decimals


def test_fig3b_model_curve_passes_through_every_trials_prediction(small_campaign: Path) -> None:
    from drivers.validation import load_config
    from tools.campaign.spec import load_plan
    from tools.report.campaign import model_curve

    plan = load_plan(small_campaign)
    cfg = load_config(plan.config_path)
    for policy, rs in _found_rows(small_campaign).items():
        z, t = model_curve(cfg, policy, plan.targets_m)
        for r in rs:
            at = float(np.interp(float(r["coin_s_m"]), z, t))
            assert abs(at - float(r["predicted_total_time_s"])) <= 5e-3, (policy, r["coin_s_m"])


# --------------------------------------------------------------------------- item 3


def test_a_recording_that_fails_at_its_first_write_is_one_line_and_exit_3(tmp_path: Path) -> None:
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this machine")
    full = tmp_path / "full.mcap"
    full.symlink_to("/dev/full")
    proc = seeker("trial", "--twin", "--coin", "0.3", "--out", str(full))
    assert proc.returncode == 3, proc.stderr
    line = one_line(proc, "recording failed", str(full), "No space left on device")
    assert line.startswith("seeker trial:")
    assert "found    True" in proc.stdout  # the trial itself ran to the end


# --------------------------------------------------------------------------- item 4


def test_report_takes_the_file_url_a_campaign_takes(small_campaign: Path) -> None:
    proc = seeker("report", small_campaign.as_uri())
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {small_campaign / 'report' / 'results.md'}" in proc.stdout


def test_report_refuses_a_remote_url_in_one_line() -> None:
    proc = seeker("report", "memory://nowhere/c")
    assert proc.returncode == 2
    one_line(proc, "DIR", "memory://nowhere/c", "file://")


# --------------------------------------------------------------------------- item 5


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["trial", "--twin", "--coin", "0.3", "--out", "{missing}/x.mcap"], "--out"),
        (["trial", "--twin", "--coin", "0.3", "--out", "{dir}"], "--out"),
        (
            ["trial", "--path", "raster", "--coin-xy", "-0.04,0.405", "--out", "{missing}/x.mcap"],
            "--out",
        ),
        (["plan", "--plot", "{dir}"], "--plot"),
        (["plan", "--plot", "{missing}/p.png"], "--plot"),
        (["plan", "--path", "raster", "--plot", "{missing}/p.png"], "--plot"),
        (["campaign", "--targets", "1", "--out", "{file}/c"], "--out"),
        (["campaign", "--targets", "1", "--out", "{file}"], "--out"),
        (["identify", "--out", "{missing}/x.mcap"], "--out"),
        (["identify", "--model-out", "{dir}"], "--model-out"),
        (["bench", "--out", "{dir}"], "--out"),
        (["bench", "--out", "{missing}/B.md"], "--out"),
    ],
)
def test_output_options_refuse_missing_parents_and_directories(
    tmp_path: Path, argv: Sequence[str], option: str
) -> None:
    d = tmp_path / "d"
    d.mkdir()
    f = tmp_path / "f.txt"
    f.write_text("x")
    missing = tmp_path / "nonexistent" / "dir"
    values = {"missing": str(missing), "dir": str(d), "file": str(f)}
    typed = [a.format(**values) for a in argv]
    before = tree(tmp_path)
    proc = seeker(*typed)
    assert proc.returncode == 2, proc.stderr
    one_line(proc, option)
    assert tree(tmp_path) == before  # nothing created, nothing written beside
    assert not (tmp_path / "nonexistent").exists()


# --------------------------------------------------------------------------- item 6


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_campaign_refused_for_its_executor_writes_nothing(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "c"
    port = _free_port()  # nothing listens there
    proc = seeker(
        "campaign", "--executor", f"dask://127.0.0.1:{port}", "--targets", "2", "--out", str(out)
    )
    assert proc.returncode == 2, proc.stderr
    one_line(proc, "Dask scheduler", f"127.0.0.1:{port}")
    assert not out.exists()
    assert tree(tmp_path) == []


# --------------------------------------------------------------------------- items 12, 13


def test_report_of_a_file_that_is_not_mcap_says_what_to_give(tmp_path: Path) -> None:
    toml = tmp_path / "w.toml"
    toml.write_text("[path]\n")
    proc = seeker("report", str(toml))
    assert proc.returncode == 2
    line = one_line(proc, str(toml), "not an MCAP file", "seeker trial --out")
    assert "recover=True" not in line


def test_report_of_a_truncated_trial_reports_what_is_left(tmp_path: Path) -> None:
    full = tmp_path / "t.mcap"
    assert seeker("trial", "--twin", "--coin", "0.3", "--out", str(full)).returncode == 0
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    proc = seeker("report", str(cut))
    assert proc.returncode == 0, proc.stderr
    line = one_line(proc, str(cut), "incomplete")
    assert "recover=True" not in line
    assert (tmp_path / "cut_report" / "report.md").is_file()


def test_report_target_on_a_trial_file_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    assert seeker("trial", "--twin", "--coin", "0.3", "--out", str(out)).returncode == 0
    proc = seeker("report", str(out), "--target", "99")
    assert proc.returncode == 2
    one_line(proc, "--target", "campaign directory")
    assert not (tmp_path / "x_report").exists()


# --------------------------------------------------------------------------- item 7


def _is_sdo_to(msg: Any, node: int, index: int) -> bool:
    d = bytes(msg.data)
    return (
        msg.arbitration_id == 0x600 + node and len(d) >= 3 and d[1:3] == index.to_bytes(2, "little")
    )


#: when the watcher kills the simulator: the first frame of each phase of a trial's life
KILL_POINTS: dict[str, Any] = {
    "staging": lambda m, n: m.arbitration_id == 0x600 + 0x7D,
    "identification": lambda m, n: _is_sdo_to(m, 1, 0x1018),
    "nmt-start": lambda m, n: m.arbitration_id == 0x000 and bytes(m.data[:1]) == b"\x01",
    "enable": lambda m, n: m.arbitration_id == 0x301 or _is_sdo_to(m, 1, 0x6040),
    "search": lambda m, n: m.arbitration_id == 0x080 and n["sync"] == 300,
    "shutdown": lambda m, n: m.arbitration_id == 0x301 and bytes(m.data[:1]) == b"\x02",
}


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_the_simulator_killed_at_any_point_of_a_trial_is_one_line(
    point: str, tmp_path: Path
) -> None:
    import can

    # a watchdog that a loaded machine's late frames never trip: the kill is the only fault
    cfg = tmp_path / "patient.toml"
    cfg.write_text("[control]\nwatchdog_cycles = 500\n")

    sim = subprocess.Popen(
        [SEEKER, "sim", "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    trial = None
    try:
        assert sim.stdout is not None
        ready = sim.stdout.readline()
        port = int(ready.split("listening on 127.0.0.1:")[1].split()[0])
        watch = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0")
        trial = subprocess.Popen(
            [
                SEEKER,
                "trial",
                "--pace",
                "realtime",
                "-i",
                "socketcand",
                "--port",
                str(port),
                "--config",
                str(cfg),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        seen = {"sync": 0}
        hit = KILL_POINTS[point]
        try:
            while trial.poll() is None:
                msg = watch.recv(0.5)
                if msg is None:
                    continue
                seen["sync"] += msg.arbitration_id == 0x080
                if hit(msg, seen):
                    trial.send_signal(signal.SIGSTOP)  # hold the trial where it is
                    seen["hit"] = 1
                    break
        finally:
            sim.kill()
            sim.wait()
            trial.send_signal(signal.SIGCONT)  # and let it find the simulator gone
            watch.shutdown()
        out, err = trial.communicate(timeout=120)
    finally:
        sim.kill()
        sim.wait()
        if trial is not None and trial.poll() is None:
            trial.kill()
            trial.wait()
    assert seen.get("hit"), f"the trial ended before {point}: {out} {err}"
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"connection to the socketcand server 127.0.0.1:{port}" in lines[0], lines[0]
    assert trial.returncode in (1, 2), (trial.returncode, out, err)


# --------------------------------------------------------------------------- item 2


def test_plan_plot_draws_the_chosen_policy(tmp_path: Path) -> None:
    from matplotlib.image import imread

    images = {}
    for policy in ("optimal", "bang-bang", "certainty-equivalence"):
        png = tmp_path / f"{policy}.png"
        proc = seeker("plan", "--policy", policy, "--plot", str(png))
        assert proc.returncode == 0, proc.stderr
        images[policy] = imread(png)
    a, b, c = images.values()
    assert not np.array_equal(a, b) and not np.array_equal(b, c) and not np.array_equal(a, c)


# --------------------------------------------------------------------------- item 9


@pytest.mark.parametrize(
    "argv",
    [
        ["bus", "-b", "123"],
        ["sim", "-b", "123", "--port", "0"],
        ["dump", "-b", "123"],
        ["probe", "-b", "123"],
        ["trial", "-b", "123", "--twin"],
    ],
)
def test_every_bitrate_option_takes_only_the_allowed_values(argv: list[str]) -> None:
    proc = seeker(*argv, timeout=60)
    assert proc.returncode == 2, proc.stderr
    one_line(proc, "--bitrate = 123", "125000, 250000, 500000, 800000, 1000000")


# --------------------------------------------------------------------------- items 10, 11


def test_closed_form_solver_with_radius_optimal_is_refused() -> None:
    proc = seeker("plan", "--solver", "closed-form", "--policy", "radius-optimal")
    assert proc.returncode == 2
    one_line(proc, "--solver", "closed-form", "numeric or auto")
    assert proc.stdout == ""


def test_an_option_the_planner_refuses_is_named_as_typed() -> None:
    proc = seeker("plan", "--path", "raster", "--spacing", "1")
    assert proc.returncode == 2
    line = one_line(proc, "--spacing = 1.0", "spacing <= ")
    assert "path.raster_size_m" not in line


# --------------------------------------------------------------------------- items 14, 15


def test_config_md_says_which_commands_take_which_path_kinds(tmp_path: Path) -> None:
    row = next(
        line
        for line in (ROOT / "docs" / "CONFIG.md").read_text().splitlines()
        if line.startswith("| `kind` |") and "polyline" in line
    )
    assert "seeker trial" in row and "seeker plan --path polyline" in row
    poly = tmp_path / "poly.toml"
    poly.write_text('[path]\nkind = "polyline"\n')
    for command in ("trial", "campaign"):
        extra = ["--out", str(tmp_path / "c")] if command == "campaign" else []
        proc = seeker(command, "--config", str(poly), *extra)
        assert proc.returncode == 2, proc.stderr
        one_line(proc, "path.kind = 'polyline'", "seeker plan --path polyline")
    assert seeker("plan", "--config", str(poly), "--path", "polyline").returncode == 0
    assert not (tmp_path / "c").exists()


def test_a_line_out_of_reach_shows_the_span_of_the_line(tmp_path: Path) -> None:
    far = tmp_path / "far.toml"
    far.write_text("[path]\nstart_m = [-2.0, 0.45]\n")
    proc = seeker("trial", "--config", str(far))
    assert proc.returncode == 2
    # the line from (-2, 0.45) to (0.5, 0.45) passes 0.45 m from the base, ends 2.05 m out
    one_line(proc, "path.start_m", "this spans 0.450 .. 2.050 m")


# --------------------------------------------------------------------------- item 16


def test_live_wait_holds_the_trial_until_a_viewer_subscribes() -> None:
    from test_live_trial import _connect, _watch

    from tools.trial.runner import free_port

    port = free_port()
    cmd = [SEEKER, "trial", "--twin", "--coin", "0.3", "--json"]
    cmd += ["--live", f"127.0.0.1:{port}", "--live-wait", "120"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # the trial says it waits before a viewer is there
            if "waiting up to 120 s for a viewer" in line:
                break
        with _connect(f"ws://127.0.0.1:{port}", proc) as ws:
            got = _watch(ws, proc)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "viewer connected; starting" in stderr
    assert json.loads(stdout)["found"]
    # subscribed before the trial began: the viewer saw its very first cycle (bus time 0)
    first = min(t for t, _ in got["/joint_states"])
    assert first <= 2_000_000, first


def test_live_wait_without_a_viewer_starts_after_its_timeout_and_needs_live() -> None:
    from tools.trial.runner import free_port

    port = free_port()
    proc = seeker("trial", "--twin", "--coin", "0.3", "--live", str(port), "--live-wait", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert "no viewer within 0.5 s; starting without one" in proc.stderr
    refused = seeker("trial", "--twin", "--live-wait", "5")
    assert refused.returncode == 2
    one_line(refused, "--live-wait", "only with --live")


# --------------------------------------------------------------------------- item 17


def test_a_raster_trials_report_rounds_the_coin_for_people(tmp_path: Path) -> None:
    out = tmp_path / "r.mcap"
    ran = seeker(
        "trial",
        "--config",
        "configs/raster.toml",
        "--coin-xy",
        "-0.04,0.405",
        "--twin",
        "--out",
        str(out),
    )
    assert ran.returncode in (0, 1), ran.stderr
    proc = seeker("report", str(out))
    assert proc.returncode == 0, proc.stderr
    first = (tmp_path / "r_report" / "report.md").read_text().splitlines()[0]
    assert "xy (-0.040, 0.405) m" in first, first


def test_fig4_legend_sits_below_the_x_label() -> None:
    from drivers.validation import load_config
    from tools.report.raster import compare_profiles, fig4_figure

    cfg = load_config(ROOT / "configs" / "raster.toml")
    fig = fig4_figure(cfg, compare_profiles(cfg), ((-0.04, 0.405),))
    ax = fig.axes[0]
    label = ax.xaxis.label.get_window_extent()
    legend = ax.get_legend().get_window_extent()
    assert legend.y1 < label.y0, (legend, label)  # under the label, not across it


def test_dump_shows_simulation_control_real32_writes_as_numbers() -> None:
    sim = subprocess.Popen(
        [SEEKER, "sim", "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    dump = None
    try:
        assert sim.stdout is not None
        port = sim.stdout.readline().split("listening on 127.0.0.1:")[1].split()[0]
        dump = subprocess.Popen(
            [SEEKER, "dump", "--port", port],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert dump.stdout is not None
        ran = seeker("trial", "-i", "socketcand", "--port", port, "--coin", "0.3")
        assert ran.returncode == 0, ran.stderr
        # the coin at s = 0.3 m of the line from x = -0.5 m: placed at x = -0.2 m (0x2001:01)
        line = next(ln for ln in dump.stdout if "0x2001:01 =" in ln and "write" in ln)
    finally:
        late = [p.args for p in (dump, sim) if p is not None and not _interrupted(p)]
    assert not late, f"did not stop within 30 s of Ctrl-C (killed): {late}"
    assert line.rstrip().endswith("(-0.2)"), line


def _interrupted(proc: subprocess.Popen[str]) -> bool:
    """Ctrl-C ``proc``; False when it did not stop within 30 s, and then it is killed (a
    failing test leaves nothing running)."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=30)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return False


# --------------------------------------------------------------------------- item 8


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["plan", "--path", "raster"], "seeker plan: planning the raster search"),
        (
            ["trial", "--config", "configs/raster.toml", "--coin-xy", "-0.04,0.405", "--twin"],
            "seeker trial: planning the area search over the raster",
        ),
    ],
)
def test_a_long_computation_says_first_what_it_computes(argv: list[str], line: str) -> None:
    merged = subprocess.run(
        [SEEKER, *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=240,
    )
    assert merged.returncode in (0, 1), merged.stdout
    assert merged.stdout.splitlines()[0].startswith(line), merged.stdout[:500]
    quiet = seeker(*argv, "--json")  # stdout stays the result alone
    json.loads(quiet.stdout)
    assert line in quiet.stderr


def test_a_refused_long_computation_is_still_one_line() -> None:
    proc = seeker("trial", "--config", "configs/raster.toml", "--coin-xy", "5,5", "--twin")
    assert proc.returncode == 2
    one_line(proc, "coin at (5.0, 5.0) m is outside the raster rectangle")
