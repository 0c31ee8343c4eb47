"""MCAP files of real trials on the embedded simulator (`seeker trial --out`), read back.

Skipped until the controller's trial runner and the embedded simulator are available.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from test_log_recorder import OFFICIAL_REQUIRED, _objects_at

from control.coins import CoinOnPath
from drivers.config import SeekerConfig
from tools.recording.mcap_read import read_mcap

ROOT = Path(__file__).resolve().parents[1]
CFG = SeekerConfig()


pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    from tools.trial.runner import TrialRequest, run_trial

    path = tmp_path_factory.mktemp("trial") / "bang-bang.mcap"
    result = run_trial(
        TrialRequest("bang-bang", CoinOnPath(0.3), config=CFG, out_path=str(path), seed=3)
    )
    return path, result.to_json_dict()


def test_real_trial_file_conforms_and_holds_every_cyclic_frame(trial: Any) -> None:
    path, result = trial
    assert result["found"] and result["recorder_dropped"] == 0
    c = read_mcap(path)
    assert c.complete
    schemas = {ch.topic: ch for ch in c.channels.values()}
    # one validator per channel, its schema checked once (jsonschema.validate checks the
    # schema against the meta-schema again for every message: ~100 s for one trial's file)
    validators = {}
    for topic, ch in schemas.items():
        assert ch.schema is not None, topic
        jsonschema.Draft202012Validator.check_schema(ch.schema)
        validators[topic] = jsonschema.Draft202012Validator(ch.schema)
    for m in c.messages:
        validators[m.topic].validate(m.data)
        required = OFFICIAL_REQUIRED.get(schemas[m.topic].schema_name, {})
        for where, fields in required.items():
            for obj in _objects_at(m.data, where):
                assert all(f in obj for f in fields), (m.topic, where)
    frames = Counter((m.data["id"], m.data["direction"]) for m in c.topic("/can/raw"))
    cycles = result["cycles"]
    # every SYNC and torque RPDO the controller sent; the motion TPDOs it read (over the wire
    # the answers to the last SYNCs may still be on their way when the loop ends: the twin's
    # file below holds every one)
    sync = CFG.control.sync_cob_id
    assert frames[(sync, "tx")] == cycles
    for d in CFG.drives:
        assert d.rpdo_torque is not None and d.tpdo_motion is not None
        assert frames[(d.rpdo_torque.cob_id, "tx")] == cycles
        assert 0 < frames[(d.tpdo_motion.cob_id, "rx")] <= cycles
    assert 0 < len(c.topic("/joint_states")) == len(c.topic("/task")) <= cycles


def test_a_twin_trials_file_holds_every_cyclic_frame(tmp_path: Path) -> None:
    """On the twin every answer arrives before the next SYNC goes (the wire's frames, in
    lockstep: tests/test_twin_equivalence.py): one SYNC, two torque RPDOs and two motion
    TPDOs per cycle, a joint state and a task message per cycle."""
    from tools.trial.runner import TrialRequest, run_trial

    path = tmp_path / "twin.mcap"
    req = TrialRequest("bang-bang", CoinOnPath(0.3), config=CFG, out_path=str(path), seed=3)
    result = run_trial(replace(req, twin=True))
    assert result.found and result.recorder_dropped == 0
    c = read_mcap(path)
    assert c.complete
    frames = Counter((m.data["id"], m.data["direction"]) for m in c.topic("/can/raw"))
    cycles = result.cycles
    assert frames[(CFG.control.sync_cob_id, "tx")] == cycles
    for d in CFG.drives:
        assert d.rpdo_torque is not None and d.tpdo_motion is not None
        assert frames[(d.rpdo_torque.cob_id, "tx")] == cycles
        assert frames[(d.tpdo_motion.cob_id, "rx")] == cycles
    assert len(c.topic("/joint_states")) == len(c.topic("/task")) >= cycles - 1


def test_real_trial_events_edges_and_summary(trial: Any) -> None:
    path, result = trial
    c = read_mcap(path)
    (summary,) = c.topic("/trial/summary")
    assert summary.data["result"]["total_time_s"] == result["total_time_s"]
    rising = [m for m in c.topic("/sensor/edges") if m.data["active"]]
    assert rising and rising[0].log_time_ns == pytest.approx(result["detect_time_s"] * 1e9, abs=1e6)
    phases = [m.data["phase"] for m in c.topic("/planner/segments")]
    assert phases[0] == "search" and "return" in phases
    assert len(c.topic("/log")) >= 3
    times = [m.log_time_ns for m in c.topic("/task")]
    assert times == sorted(times) and times[1] - times[0] == CFG.control.period_ns


#: the interrupted trials: slower (A = 0.5 m/s², about 3.5 s of trial) so that a signal
#: always lands mid-trial, and a feedback watchdog of 100 cycles so that the realtime trial
#: rides out this shared machine's pauses (a bare 1 kHz timer here misses ~0.5 % of its
#: deadlines, by up to 5 ms) instead of stopping before the kill
SLOW_TOML = """
[path]
accel_mps2 = 0.5

[control]
watchdog_cycles = 100
"""


def _start_trial(path: Path, pace: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    config = path.with_suffix(".toml")
    config.write_text(SLOW_TOML)
    cmd = [
        sys.executable,
        "-m",
        "tools.cli",
        "trial",
        "--policy",
        "certainty-equivalence",
        "--coin",
        "0.45",
        "--pace",
        pace,
        "--config",
        str(config),
        "--out",
        str(path),
    ]
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for_cycles(path: Path, proc: subprocess.Popen[str], min_bytes: int) -> None:
    end = time.monotonic() + 60
    while time.monotonic() < end and proc.poll() is None:
        if path.exists() and path.stat().st_size >= min_bytes:
            return
        time.sleep(0.01)
    err = proc.stderr.read() if proc.stderr and proc.poll() is not None else ""
    pytest.fail(f"the trial did not start recording (exit {proc.poll()}): {err}")


def test_sigint_mid_trial_leaves_a_complete_file(tmp_path: Path) -> None:
    path = tmp_path / "int.mcap"
    proc = _start_trial(path, "lockstep")
    try:
        _wait_for_cycles(path, proc, 60_000)
        assert proc.poll() is None, "the trial ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    c = read_mcap(path)
    assert c.complete
    assert len(c.topic("/joint_states")) > 100
    assert any("interrupt" in m.data["message"].lower() for m in c.topic("/log"))


def test_sigkill_mid_trial_leaves_a_recoverable_file(tmp_path: Path) -> None:
    path = tmp_path / "kill.mcap"
    proc = _start_trial(path, "realtime")
    try:
        _wait_for_cycles(path, proc, 60_000)
        t_seen = time.monotonic()
        # not an assertion: the realtime trial runs on, then is killed
        time.sleep(1.2)
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            pytest.fail(f"the realtime trial ended before it could be killed: {err.strip()[-300:]}")
        proc.kill()
        t_kill = time.monotonic()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    c = read_mcap(path, recover=True)
    reasons = [m.data["result"].get("stop_reason") for m in c.topic("/trial/summary")]
    assert not c.complete, f"the trial had ended and finalised its file before the kill: {reasons}"
    # nothing lost before the cut: the recorder numbers its messages 0, 1, 2, ...
    assert [m.sequence for m in c.messages] == list(range(len(c.messages)))
    times = [m.log_time_ns for m in c.topic("/joint_states")]
    assert times == sorted(times)
    # realtime pacing: bus time advances with the wall clock. When the file first held
    # 60 kB the loop was running; the data of all but the last second before the kill are there
    assert times[-1] * 1e-9 >= (t_kill - t_seen) - 1.0
