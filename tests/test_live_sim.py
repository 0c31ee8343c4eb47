"""``seeker sim --live``: the simulator's ground truth in Foxglove whatever controller drives it
(issue 18 item 2): a websockets client watches the simulator while a trial runs against it."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from test_live_trial import _connect
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection

from tools.foxglove import schemas as fx
from tools.trial.runner import free_port

ROOT = Path(__file__).resolve().parents[1]
SEEKER = str(Path(sys.executable).with_name("seeker"))


def _collect(ws: ClientConnection, done: threading.Event) -> dict[str, list[Any]]:
    subs: dict[int, str] = {}
    schemas: dict[str, Any] = {}
    got: dict[str, list[Any]] = {t: [] for t in fx.SIM_TOPICS}
    while not done.is_set():
        try:
            frame = ws.recv(timeout=1)
        except TimeoutError:
            continue
        except ConnectionClosed:
            break
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get("op") == "advertise":
                new = []
                for ch in msg["channels"]:
                    subs[len(subs) + 1] = ch["topic"]
                    schemas[ch["topic"]] = jsonschema.Draft202012Validator(json.loads(ch["schema"]))
                    new.append({"id": len(subs), "channelId": ch["id"]})
                ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            continue
        sub_id, _ = struct.unpack_from("<IQ", frame, 1)
        topic = subs[sub_id]
        data = json.loads(frame[13:])
        schemas[topic].validate(data)
        got[topic].append(data)
    return got


@pytest.mark.slow
def test_sim_live_shows_the_arm_moving_under_a_trial(tmp_path: Path) -> None:
    bus_port, live_port = free_port(), free_port()
    sim = subprocess.Popen(
        [SEEKER, "sim", "--port", str(bus_port), "--live", f"127.0.0.1:{live_port}"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert sim.stdout is not None
        lines = [sim.stdout.readline(), sim.stdout.readline()]
        assert any(f"live view on ws://127.0.0.1:{live_port}" in ln for ln in lines), lines
        done = threading.Event()
        result: dict[str, Any] = {}
        with _connect(f"ws://127.0.0.1:{live_port}", sim) as ws:
            t = threading.Thread(target=lambda: result.update(_collect(ws, done)))
            t.start()
            trial = subprocess.run(
                [SEEKER, "trial", "--policy", "optimal", "--coin", "0.4", "--port", str(bus_port)],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=300,
            )
            done.set()
            t.join(10)
        assert trial.returncode == 0, trial.stderr
    finally:
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(timeout=30)
        finally:
            if sim.poll() is None:
                sim.kill()
                sim.wait()
    states = result["/sim/state"]
    assert len(states) > 10
    syncs = [s["sync_count"] for s in states]
    assert syncs == sorted(syncs) and syncs[-1] - syncs[0] > 100  # the trial's SYNCs counted
    assert any("OPERATION_ENABLED" in s["drive_states"] for s in states)
    assert any(s["coin_xy_m"] is not None for s in states)  # the trial placed the coin
    near = [s["sensor_distance_m"] for s in states if s["sensor_distance_m"] is not None]
    assert near and min(near) < 0.03  # the sensor came within 30 mm of the coin
    assert max(s["bus_load_percent"] for s in states) > 0
    q1 = [j["position_rad"][0] for j in result["/joint_states"]]
    assert max(q1) - min(q1) > 0.05  # the arm moved
    assert result["/tf"] and result["/scene"]
