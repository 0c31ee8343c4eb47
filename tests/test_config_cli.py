"""Every command that takes --config refuses a bad file with one line, exit 2, before it
starts anything: no traceback, no bus, no simulator, no file written.

The matrix (every command × every hostile file) runs through ``tools.cli.main`` in this
process; one real subprocess per command runs it as a user types it.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tools.cli import main
from tools.trial.runner import free_port

ROOT = Path(__file__).resolve().parents[1]

#: (file name, TOML text, the key the error must name)
HOSTILE: list[tuple[str, str, str]] = [
    ("tracking.toml", "[control]\nmax_tracking_error_m = -5.0\n", "control.max_tracking_error_m"),
    ("sync.toml", "[control]\nsync_cob_id = 99999\n", "control.sync_cob_id"),
    (
        "pdo_clash.toml",
        "[nodes.elbow]\ntpdo_motion = { cob_id = 0x181 }\n",
        "nodes.elbow.tpdo_motion.cob_id",
    ),
    ("margin.toml", "[control]\nworkspace_margin_m = -0.05\n", "control.workspace_margin_m"),
    (
        "limits.toml",
        "[arm]\njoint_limits_rad = [[3.14, -3.14], [-2.9, 2.9]]\n",
        "arm.joint_limits_rad[0]",
    ),
    ("speeds.toml", "[arm]\nmax_joint_speed_rad_s = [-1, 0]\n", "arm.max_joint_speed_rad_s[0]"),
    ("start.toml", "[path]\nstart_m = [0.0]\n", "path.start_m"),
    ("heartbeat.toml", "[sensor]\nheartbeat_ms = -5\n", "sensor.heartbeat_ms"),
    ("jerk.toml", "[return]\njerk_mps3 = -1.0\n", "return.jerk_mps3"),
    ("typo.toml", "[control]\nwatchdog_cycle = 5\n", "control.watchdog_cycle"),
    ("nan.toml", "[path]\naccel_mps2 = nan\n", "path.accel_mps2"),
    ("string.toml", '[nodes.shoulder]\nrated_torque_nm = "6"\n', "nodes.shoulder.rated_torque_nm"),
    ("ids.toml", "[sensor]\nnode_id = 2\n", "sensor.node_id"),
    ("array.toml", "nodes = [1, 2]\n", "nodes"),
    ("syntax.toml", "[control\nkp_per_s2 = 1\n", "--config"),
]

#: argv of each command that takes --config (the file is appended), and what it would write
COMMANDS: dict[str, list[str]] = {
    "plan": ["plan"],
    "sim": ["sim", "--port", "{port}"],
    "bus": ["bus", "--port", "{port}"],
    "dump": ["dump", "--port", "{port}", "--count", "1"],
    "probe": ["probe", "--port", "{port}"],
    "trial": ["trial", "--coin", "0.2", "--out", "{tmp}/t.mcap"],
    "campaign": ["campaign", "--targets", "1", "--out", "{tmp}/camp"],
}


def _argv(cmd: str, tmp: Path, port: int, config: Path) -> list[str]:
    args = [a.format(tmp=tmp, port=port) for a in COMMANDS[cmd]]
    return [*args, "--config", str(config)]


def _port_is_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_every_command_refuses_every_hostile_file(
    cmd: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = free_port()
    threads = threading.active_count()
    for name, text, key in HOSTILE:
        cfg = tmp_path / name
        cfg.write_text(text, encoding="utf-8")
        code = main(_argv(cmd, tmp_path, port, cfg))
        out, err = capsys.readouterr()
        assert code == 2, (cmd, name, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, (cmd, name, err)
        assert lines[0].startswith(f"seeker {cmd}: error: {key}"), (cmd, name, lines[0])
        assert "Traceback" not in err and out == ""
    # nothing started, nothing written
    assert threading.active_count() == threads
    assert _port_is_free(port)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(n for n, _, _ in HOSTILE)


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_the_real_command_refuses_a_bad_file_before_anything(cmd: str, tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[nodes.elbow]\ntpdo_motion = { cob_id = 99999 }\n", encoding="utf-8")
    port = free_port()
    argv = _argv(cmd, tmp_path, port, cfg)
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"seeker {cmd}: error: nodes.elbow.tpdo_motion.cob_id = 99999 is invalid: an 11-bit "
        "COB-ID 0x001..0x7FF"
    ]
    assert _port_is_free(port)
    assert [p.name for p in tmp_path.iterdir()] == ["bad.toml"]


def test_the_shipped_configs_are_accepted_by_plan(capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("sim.toml", "raster.toml", "real-arm.example.toml"):
        assert main(["plan", "--config", str(ROOT / "configs" / name), "--json"]) == 0
        capsys.readouterr()


def test_a_file_that_is_not_a_urdf_is_one_line(tmp_path: Path) -> None:
    """The URDF parser (C++) prints its own lines on stderr; the user sees ours only."""
    junk = tmp_path / "arm.urdf"
    junk.write_text("this is not XML", encoding="utf-8")
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[arm]\nurdf = "arm.urdf"\n', encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "plan", "--config", str(cfg)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"seeker plan: error: arm.urdf = '{junk}' is invalid: a valid URDF (The file {junk} "
        "does not contain a valid URDF model.)"
    ]
