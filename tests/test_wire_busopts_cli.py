"""Every command that opens a bus, typed with python-can's own syntax, against `seeker sim`.

A `seeker sim --port N` subprocess serves the bus; each command runs as its own `seeker ...`
subprocess, as a CAN engineer types it: ``-i socketcand -c vcan0 --bus-kwargs host=127.0.0.1
port=N tcp_tune=True``. `seeker bus` serves a bus that `seeker sim -i socketcand ...` joins.
`seeker campaign` opens no bus (each trial runs its own simulator): README says so.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tools.trial.runner import free_port, wait_for_line

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def _seeker(*args: str, timeout_s: float = 120, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=ROOT,
        env=_env(**env),
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def _start(*args: str, ready: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    if wait_for_line(proc, (ready,), 60) is None:
        _stop(proc)
        pytest.fail(f"`seeker {' '.join(args)}` did not start")
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


@pytest.fixture(scope="module")
def sim_port() -> Iterator[int]:
    port = free_port()
    proc = _start("sim", "--port", str(port), ready="listening on")
    try:
        yield port
    finally:
        _stop(proc)


def _python_can(port: int) -> list[str]:
    return ["-i", "socketcand", "-c", "vcan0", "--bus-kwargs", "host=127.0.0.1",
            f"port={port}", "tcp_tune=True"]  # fmt: skip


def test_probe_with_python_cans_syntax(sim_port: int) -> None:
    r = _seeker("probe", *_python_can(sim_port), "--listen", "0.3")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"bus: socketcand vcan0@127.0.0.1:{sim_port} (command line)" in r.stdout
    assert "OK: the bus matches the configuration" in r.stdout


def test_dump_with_python_cans_syntax(sim_port: int) -> None:
    r = _seeker("dump", *_python_can(sim_port), "-b", "1000000", "--count", "3", "--timeout", "10")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 3 and all("HEARTBEAT" in ln for ln in lines), r.stdout
    assert f"# listening on socketcand vcan0@127.0.0.1:{sim_port} (command line)" in r.stderr


def test_trial_then_probe_finds_the_nodes_usable(sim_port: int) -> None:
    """A trial leaves the nodes pre-operational: the next probe is clean (no node-silent,
    no raw "Transfer aborted" lines), without --write."""
    r = _seeker("trial", "--policy", "optimal", "--coin", "0.3", *_python_can(sim_port), "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    result = json.loads(r.stdout)
    assert result["stop_reason"] == "completed_found"
    after = _seeker("probe", *_python_can(sim_port), "--listen", "0.3", "--json")
    assert after.returncode == 0, after.stdout + after.stderr
    doc = json.loads(after.stdout)
    assert doc["ok"] and doc["findings"] == []
    assert [n["nmt_state"] for n in doc["nodes"] if n["role"] != "sim-control"] == [
        "PRE_OPERATIONAL"
    ] * 3
    assert "Transfer aborted" not in after.stderr and after.stderr == ""


def test_can_interface_socketcand_from_python_cans_environment(
    sim_port: int, tmp_path: Path
) -> None:
    """python-can's environment names the interface; seeker's configuration the server."""
    toml = tmp_path / "port.toml"
    toml.write_text(f"[bus]\nport = {sim_port}\n")
    r = _seeker("probe", "--config", str(toml), "--listen", "0.3", CAN_INTERFACE="socketcand")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"socketcand vcan0@127.0.0.1:{sim_port} (python-can config)" in r.stdout


def test_bus_and_a_simulator_joining_it_with_python_cans_syntax() -> None:
    """`seeker bus` serves (-c, -b, --port); `seeker sim -i socketcand ...` joins it as a
    python-can client; the probe then finds the simulated arm there."""
    port = free_port()
    bus = _start("bus", "--port", str(port), "-c", "vcan0", "-b", "1000000",
                 "--stats-interval", "0", ready="seeker bus: socketcand on")  # fmt: skip
    try:
        sim = _start("sim", *_python_can(port), ready="seeker sim: attached to")
        try:
            r = _seeker("probe", *_python_can(port), "--listen", "0.3")
        finally:
            _stop(sim)
    finally:
        _stop(bus)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "OK: the bus matches the configuration" in r.stdout


def test_python_cans_parser_errors_are_one_line_exit_2() -> None:
    r = _seeker("probe", "-i", "nosuchbus")
    assert r.returncode == 2 and "invalid choice: 'nosuchbus'" in r.stderr
    assert "Traceback" not in r.stderr
    r = _seeker("dump", "-i", "socketcand", "--bus-kwargs", "port=1", "--count", "1")
    assert r.returncode == 2 and "no socketcand server at 127.0.0.1:1" in r.stderr
    assert "Traceback" not in r.stderr


def test_stopped_nodes_are_a_finding_and_probe_write_recovers_them(sim_port: int) -> None:
    """Nodes left NMT STOPPED (as trials used to leave them): `seeker probe` says so in one
    finding per node, without SDO timeouts or canopen's raw log lines; `--write` sends NMT
    pre-operational and the probe after it is clean."""
    import can

    bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=sim_port)
    try:
        for node_id in (1, 2, 3):
            bus.send(can.Message(arbitration_id=0, data=[0x02, node_id], is_extended_id=False))
    finally:
        bus.shutdown()
    r = _seeker("probe", *_python_can(sim_port), "--listen", "0.3")
    assert r.returncode == 1, r.stdout + r.stderr
    stopped = [ln for ln in r.stdout.splitlines() if "node-stopped" in ln]
    assert len(stopped) == 3 and all("is NMT STOPPED" in ln for ln in stopped), r.stdout
    assert "node-silent" not in r.stdout and "sdo-failed" not in r.stdout
    assert r.stderr == ""  # no "Transfer aborted by client" lines
    w = _seeker("probe", *_python_can(sim_port), "--listen", "0.3", "--write")
    assert w.returncode == 0, w.stdout + w.stderr
    assert w.stdout.count("was STOPPED, NMT enter pre-operational: it answers") == 3
    again = _seeker("probe", *_python_can(sim_port), "--listen", "0.3")
    assert again.returncode == 0, again.stdout
