"""`seeker trial` with its embedded simulator: posing as other hardware, dying with the trial.

Each test starts `seeker trial` as a subprocess without bus options, so the trial starts (and
must stop) its own `seeker sim` child.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from procs import alive, argv_of, children_of

from drivers.bus import open_bus, socketcand_spec
from drivers.config import SeekerConfig

ROOT = Path(__file__).resolve().parents[1]
CFG = SeekerConfig()


def _trial(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "trial", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _sim_children(parent: int) -> list[tuple[int, list[str]]]:
    """(pid, argv) of the `seeker sim` processes whose parent is ``parent``."""
    out = []
    for pid in children_of(parent):
        argv = argv_of(pid)
        if "tools.cli" in argv and "sim" in argv:
            out.append((pid, argv))
    return out


def _posed_toml(tmp_path: Path) -> Path:
    """configs/sim.toml with a 17-bit elbow encoder: the simulator poses as other drives."""
    text = (ROOT / "configs" / "sim.toml").read_text(encoding="utf-8")
    elbow = text.index("[nodes.elbow]")
    head, tail = text[:elbow], text[elbow:]
    old = "encoder_counts_per_rev = 1048576"
    assert tail.count(old) == 1
    path = tmp_path / "posed.toml"
    path.write_text(head + tail.replace(old, "encoder_counts_per_rev = 131072"), encoding="utf-8")
    return path


def test_sim_config_poses_as_other_hardware_and_the_trial_refuses(tmp_path: Path) -> None:
    p = _trial("--policy", "optimal", "--coin", "0.2", "--sim-config", str(_posed_toml(tmp_path)))
    out, err = p.communicate(timeout=120)
    assert p.returncode == 2, (out, err)
    assert "Traceback" not in err
    assert "0x608F" in err and "nodes.elbow.encoder_counts_per_rev = 1048576" in err, err
    assert "nothing was enabled" in err


def test_sim_config_errors_name_the_option(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    p = _trial("--policy", "optimal", "--coin", "0.2", "--sim-config", str(missing))
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "--sim-config" in err and "Traceback" not in err, err
    p = _trial("--policy", "optimal", "--coin", "0.2", "--port", "29999", "--sim-config", "x.toml")
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "only with the embedded simulator" in err, err
    p = _trial("--policy", "optimal", "--path", "raster", "--sim-config", "x.toml")
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "only for a trial on the line path" in err, err


def test_sigkilled_trial_leaves_no_simulator_behind() -> None:
    if not Path("/proc/self/stat").exists():
        pytest.skip("needs /proc to find the trial's simulator child")
    p = _trial("--policy", "certainty-equivalence", "--coin", "0.45", "--json")
    sims: list[tuple[int, list[str]]] = []
    try:
        deadline = time.monotonic() + 90
        while not sims and time.monotonic() < deadline and p.poll() is None:
            sims = _sim_children(p.pid)
            time.sleep(0.05)
        assert sims, "the trial started no `seeker sim` child"
        ((sim_pid, argv),) = sims
        port = int(argv[argv.index("--port") + 1])
        # mid-trial: wait until the loop has sent a few hundred torque RPDOs
        torque_cob = CFG.drives[0].rpdo_torque.cob_id  # type: ignore[union-attr]
        bus = None
        while bus is None and time.monotonic() < deadline:
            try:
                bus = open_bus(socketcand_spec("127.0.0.1", port, CFG.bus.channel))
            except Exception:  # the server may not listen yet
                time.sleep(0.05)
        assert bus is not None
        seen = 0
        try:
            while seen < 300 and time.monotonic() < deadline:
                msg = bus.recv(0.5)
                if isinstance(msg, can.Message) and msg.arbitration_id == torque_cob:
                    seen += 1
        finally:
            bus.shutdown()
        assert seen >= 300 and p.poll() is None, "the trial ended before it could be killed"
        p.kill()  # SIGKILL: no handler, no finally in the trial runs
        p.wait(10)
        assert p.returncode == -signal.SIGKILL
        gone = time.monotonic() + 1.0
        while alive(sim_pid) and time.monotonic() < gone:
            time.sleep(0.02)
        assert not alive(sim_pid), f"seeker sim (pid {sim_pid}) survived its trial"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
        for pid, _ in sims:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        if p.stdout is not None:
            p.stdout.close()
        if p.stderr is not None:
            p.stderr.close()


def test_trial_runs_on_posed_hardware_when_the_configuration_says_so(tmp_path: Path) -> None:
    posed = str(_posed_toml(tmp_path))
    p = _trial(
        "--policy",
        "bang-bang",
        "--coin",
        "0.3",
        "--json",
        "--config",
        posed,
        "--sim-config",
        str(ROOT / "configs" / "sim.toml"),
    )
    _, err = p.communicate(timeout=120)  # a 20-bit simulator under a 17-bit configuration
    assert p.returncode == 2 and "0x608F" in err and "131072" in err, err
    p = _trial(
        "--policy",
        "bang-bang",
        "--coin",
        "0.3",
        "--json",
        "--config",
        posed,
        "--sim-config",
        posed,
    )
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    d = json.loads(out)
    assert d["found"] is True and d["final_error_m"] < 0.005


def _real_hardware_toml(tmp_path: Path, source: Path, name: str) -> Path:
    """``source`` with ``[sim_control] node_id = 0``: the trial treats the bus as real
    hardware (no staging, the operator's prompt) while the embedded simulator, started with
    --sim-config, keeps its own simulation-control node."""
    text = source.read_text(encoding="utf-8")
    old = "[sim_control]\nnode_id = 0x7D"
    assert text.count(old) == 1
    path = tmp_path / name
    path.write_text(text.replace(old, "[sim_control]\nnode_id = 0"), encoding="utf-8")
    return path


def _trial_stdin(stdin: str | None, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "trial", *args],
        input=stdin,
        stdin=subprocess.DEVNULL if stdin is None else None,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


PROMPT = "press Enter to start"


def test_real_hardware_prompt_comes_after_the_identity_check(tmp_path: Path) -> None:
    """Mismatching hardware is refused before the operator is asked to place the coin."""
    posed = _real_hardware_toml(tmp_path, _posed_toml(tmp_path), "real-posed.toml")
    r = _trial_stdin(
        "\n",
        "--policy",
        "optimal",
        "--coin",
        "0.3",
        "--config",
        str(posed),
        "--sim-config",
        str(ROOT / "configs" / "sim.toml"),
    )
    assert r.returncode == 2, r.stderr
    assert "refusing to enable" in r.stderr and "0x608F" in r.stderr, r.stderr
    assert PROMPT not in r.stderr, r.stderr


def test_real_hardware_prompt_without_an_operator_is_one_line_and_exit_2(tmp_path: Path) -> None:
    """stdin not a terminal and empty: the prompt (after the checks) ends in one clear line."""
    real = _real_hardware_toml(tmp_path, ROOT / "configs" / "sim.toml", "real.toml")
    r = _trial_stdin(
        None,
        "--policy",
        "optimal",
        "--coin",
        "0.3",
        "--config",
        str(real),
        "--sim-config",
        str(ROOT / "configs" / "sim.toml"),
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "EOFError" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert PROMPT in lines[0], r.stderr  # asked once the bring-up checks had passed
    assert len(lines) == 2 and lines[1].startswith("seeker trial: error: no operator"), r.stderr
    assert r.stdout == ""


def _real_hardware_args(tmp_path: Path, path: str) -> list[str]:
    """`seeker trial` options of a real-hardware trial (``sim_control.node_id = 0``: no
    staging, the operator's prompt) on the line or the raster, the embedded simulator
    posing as the hardware."""
    if path == "line":
        real = _real_hardware_toml(tmp_path, ROOT / "configs" / "sim.toml", "real.toml")
        return ["--coin", "0.3", "--config", str(real)]
    real = tmp_path / "real-raster.toml"
    text = (ROOT / "configs" / "raster.toml").read_text(encoding="utf-8")
    real.write_text(text + "\n[sim_control]\nnode_id = 0\n", encoding="utf-8")
    return ["--coin-xy", "0.01,0.41", "--config", str(real)]


def test_the_raster_prompt_without_an_operator_is_one_line_and_exit_2(tmp_path: Path) -> None:
    """Issue 22: the raster trial asks through the same prompt as the line (an ended stdin
    was an EOFError there)."""
    r = _trial_stdin(None, *_real_hardware_args(tmp_path, "raster"))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "EOFError" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not _progress(ln)]
    assert PROMPT in lines[0] and "(0.0100, 0.4100) m" in lines[0], r.stderr
    assert len(lines) == 2 and lines[1].startswith("seeker trial: error: no operator"), r.stderr
    assert r.stdout == ""


def _progress(line: str) -> bool:
    """The line a long computation prints before it starts (tools.cli.progress.working)."""
    return line.startswith("seeker trial: ") and line.rstrip().endswith(" ...")


@pytest.mark.parametrize("path", ["line", "raster"])
def test_ctrl_c_at_the_prompt_aborts_with_nothing_enabled(tmp_path: Path, path: str) -> None:
    """Ctrl-C while the operator is asked (line or raster: the one prompt): exit 130, one
    line, no traceback, no trial result."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "trial", *_real_hardware_args(tmp_path, path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stderr is not None
        first = proc.stderr.readline()  # blocks until the prompt (after bring-up's checks)
        while _progress(first):  # a raster trial first says what it plans (issue 28)
            first = proc.stderr.readline()
        assert PROMPT in first, first
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)  # stdin stays open: the interrupt, not an ended stdin, stops it
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == ["seeker trial: interrupted"], err
    assert out == ""
