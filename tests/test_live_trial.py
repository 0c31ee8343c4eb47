"""``seeker trial --live``: a Foxglove WebSocket client (the ``websockets`` package, subprotocol
``foxglove.sdk.v1``) watches a running trial and sees what the trial's MCAP holds (issue 18)."""

from __future__ import annotations

import itertools
import json
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from drivers.errors import ConfigError
from tools.foxglove.live import parse_address
from tools.recording.mcap_read import read_mcap
from tools.trial.runner import free_port

ROOT = Path(__file__).resolve().parents[1]
SEEKER = str(Path(sys.executable).with_name("seeker"))
SUBPROTOCOL = "foxglove.sdk.v1"
WATCHED = ("/tf", "/scene", "/joint_states")


def _connect(url: str, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> ClientConnection:
    end = time.monotonic() + timeout_s
    while True:
        try:
            return connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5, max_size=None)  # type: ignore[list-item]
        except OSError:
            if proc.poll() is not None or time.monotonic() > end:
                raise
            time.sleep(0.05)


def _watch(ws: ClientConnection, proc: subprocess.Popen[str]) -> dict[str, list[tuple[int, Any]]]:
    """Subscribe to WATCHED once advertised; collect (log time, decoded message) per topic,
    each received while the trial process was still running."""
    assert ws.subprotocol == SUBPROTOCOL
    channels: dict[int, str] = {}
    subs: dict[int, str] = {}
    got: dict[str, list[tuple[int, Any]]] = {t: [] for t in WATCHED}
    while True:
        try:
            frame = ws.recv(timeout=120)
        except (ConnectionClosed, TimeoutError):
            return got
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get("op") == "advertise":
                new = []
                for ch in msg["channels"]:
                    channels[ch["id"]] = ch["topic"]
                    if ch["topic"] in WATCHED:
                        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
                        sub_id = len(subs) + 1
                        subs[sub_id] = ch["topic"]
                        new.append({"id": sub_id, "channelId": ch["id"]})
                if new:
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            continue
        assert frame[0] == 0x01  # MessageData: opcode, subscription id, log time, payload
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        running = proc.poll() is None
        got[subs[sub_id]].append((log_time, (json.loads(frame[13:]), running)))


@pytest.mark.slow
def test_a_websocket_client_sees_the_running_trial_as_its_mcap_records_it(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "live.mcap"
    cmd = [SEEKER, "trial", "--policy", "optimal", "--coin", "0.4", "--out", str(out)]
    cmd += ["--live", f"127.0.0.1:{port}", "--json"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        with _connect(f"ws://127.0.0.1:{port}", proc) as ws:
            got = _watch(ws, proc)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert f"live view on ws://127.0.0.1:{port}" in stderr
    assert json.loads(stdout)["found"]
    contents = read_mcap(out)
    for topic in WATCHED:
        live = got[topic]
        assert live, f"no {topic} message received live"
        assert all(running for _, (_, running) in live), f"{topic}: received after the trial"
        recorded = {}
        for m in contents.topic(topic):
            recorded.setdefault(m.log_time_ns, []).append(m.data)
        for log_time, (data, _) in live:
            if topic == "/scene":  # sent again every second for late viewers: same content
                assert any(data in v for v in recorded.values())
            else:
                assert data in recorded.get(log_time, []), (topic, log_time)
    # the cycle's channels arrived as a stream, not a trickle: most of the trial's cycles
    n_cycles = len(contents.topic("/joint_states"))
    live_cycles = len(got["/joint_states"])
    assert live_cycles >= min(100, n_cycles // 2), (live_cycles, n_cycles)
    assert len(got["/tf"]) >= min(10, len(contents.topic("/tf")) // 2)
    entities = {e["id"] for _, (scene, _) in got["/scene"] for e in scene["entities"]}
    assert {"path", "coin", "sensing_disc", "link1", "link2"} <= entities


def test_live_addresses_default_to_loopback_and_bad_ones_are_refused() -> None:
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("", "host:", "port", "1:99999"):
        with pytest.raises(ConfigError, match="--live"):
            parse_address(bad)


def test_trial_live_on_a_taken_port_is_one_clear_line(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(
            [SEEKER, "trial", "--policy", "optimal", "--coin", "0.4", "--live", str(port)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert r.returncode == 2, r.stderr
    assert "--live" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_campaign_live_shows_each_trial_in_progress(tmp_path: Path) -> None:
    port = free_port()
    cmd = [SEEKER, "campaign", "--policies", "optimal", "--targets", "2", "--repeats", "1"]
    cmd += ["--out", str(tmp_path / "c"), "--no-progress", "--live", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        with _connect(f"ws://127.0.0.1:{port}", proc, timeout_s=120) as ws:
            got = _watch(ws, proc)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "2 trials: 2 run" in stdout
    times = [t for t, (_, running) in got["/joint_states"] if running]
    assert len(times) > 100
    # bus time starts again at 0 with the second trial: both were shown while they ran
    assert any(b < a for a, b in itertools.pairwise(times))


def test_campaign_live_needs_one_worker(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main as cli_main

    code = cli_main(["campaign", "--targets", "2", "--out", "/tmp/x", "--live", "--workers", "2"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--live" in err and "--workers 1" in err
