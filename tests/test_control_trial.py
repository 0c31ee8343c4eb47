"""End to end: `seeker trial` against the simulator in another process, over socketcand."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from control.coins import CoinOnPath
from control.loop import Pacing
from control.safety import StopReason
from control.telemetry import CycleRecord, NullSink
from drivers.bus import BusSpec, open_bus
from drivers.config import SeekerConfig
from drivers.errors import TrialError
from sim.sim_control import SimControlClient
from tools.trial.runner import TrialRequest, TrialResult, embedded_simulator, run_trial

ROOT = Path(__file__).resolve().parent.parent
CFG = SeekerConfig()
POLICIES = ("optimal", "bang-bang", "certainty-equivalence")


@pytest.fixture(scope="module")
def sim_bus() -> Iterator[BusSpec]:
    with embedded_simulator(CFG) as spec:
        yield spec


class BusLog(can.Listener):
    """A second client on the bus recording what the controller sent."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []
        self.counts: dict[int, int] = {}

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data)))
        self.counts[msg.arbitration_id] = self.counts.get(msg.arbitration_id, 0) + 1


class InjectAt(NullSink):
    """Injects a simulator fault from the cycle at bus time at_s (a test-only sink)."""

    def __init__(self, spec: BusSpec, at_s: float, **fault: object) -> None:
        self.spec = spec
        self.at_ns = int(at_s * 1e9)
        self.fault = fault
        self.done = False

    def cycle(self, rec: CycleRecord) -> None:
        if not self.done and rec.ts_ns >= self.at_ns:
            self.done = True
            bus = open_bus(self.spec)
            try:
                with SimControlClient(bus, CFG.sim_control.node_id) as c:
                    c.inject(**self.fault)  # type: ignore[arg-type]
            finally:
                bus.shutdown()


def _trial(spec: BusSpec, policy: str, coin: float, **kw: object) -> TrialResult:
    return run_trial(TrialRequest(policy, CoinOnPath(coin), Pacing.LOCKSTEP, CFG, bus=spec), **kw)  # type: ignore[arg-type]


def _clear_faults(spec: BusSpec) -> None:
    bus = open_bus(spec)
    try:
        with SimControlClient(bus, CFG.sim_control.node_id) as c:
            c.inject(silence_node=0, sensor_miss=False)
            c.inject(reboot_node=CFG.drives[0].node_id)
            c.inject(reboot_node=CFG.drives[1].node_id)
    finally:
        bus.shutdown()


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("coin", [0.04, 0.25, 0.47])
def test_trial_finds_the_coin_as_predicted(sim_bus: BusSpec, policy: str, coin: float) -> None:
    r = _trial(sim_bus, policy, coin)
    assert r.stop_reason is StopReason.COMPLETED_FOUND, r.stop_message
    assert r.found and r.exit_code == 0
    assert r.final_error_m is not None and r.final_error_m < 0.005
    tol = max(0.03 * r.predicted_total_time_s, 0.020)
    assert abs(r.total_time_s - r.predicted_total_time_s) <= tol, (
        r.total_time_s,
        r.predicted_total_time_s,
    )
    assert r.detect_time_s is not None and r.detect_time_s < r.total_time_s
    assert r.max_tracking_error_m < CFG.control.max_tracking_error_m


def test_lockstep_is_deterministic(sim_bus: BusSpec) -> None:
    a = _trial(sim_bus, "optimal", 0.31)
    b = _trial(sim_bus, "optimal", 0.31)
    keys = (
        "found",
        "detect_time_s",
        "total_time_s",
        "final_error_m",
        "coin_estimate_m",
        "max_tracking_error_m",
        "cycles",
        "stop_reason",
    )
    da, db = a.to_json_dict(), b.to_json_dict()
    assert {k: da[k] for k in keys} == {k: db[k] for k in keys}
    assert a.outcome is not None and b.outcome is not None
    assert a.outcome.final_q_rad == b.outcome.final_q_rad


def _disabled(log: BusLog) -> bool:
    """The controller sent quick stop, then disable voltage, to both drives, then NMT
    pre-operational (the nodes stay usable for the next tool; no NMT stop)."""
    ok = True
    for d in CFG.drives:
        assert d.rpdo_control is not None
        words = [data for cob, data in log.frames if cob == d.rpdo_control.cob_id]
        ok &= bytes([0x02, 0]) in words and words[-1] == bytes([0x00, 0])
        ok &= (0x000, bytes([0x80, d.node_id])) in log.frames
        ok &= (0x000, bytes([0x02, d.node_id])) not in log.frames
    return ok


def _with_log(spec: BusSpec, fn: object) -> tuple[TrialResult, BusLog]:
    bus = open_bus(spec)
    log = BusLog()
    notifier = can.Notifier(bus, [log], 0.05)
    try:
        r = fn()  # type: ignore[operator]
        # the trial's last frames (disable, NMT pre-operational) on their way to this reader:
        # until they are in, or a generous deadline (the callers' _disabled(log) then fails)
        deadline = time.monotonic() + 30.0
        while not _disabled(log) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        notifier.stop()
        bus.shutdown()
    return r, log


def _assert_arm_stops(spec: BusSpec) -> None:
    bus = open_bus(spec)
    try:
        with SimControlClient(bus, CFG.sim_control.node_id) as c:
            st = c.true_state()
    finally:
        bus.shutdown()
    assert max(abs(w) for w in st.dq_rad_s) < 0.05, st


def test_silent_drive_stops_on_the_watchdog(sim_bus: BusSpec) -> None:
    inj = InjectAt(sim_bus, 0.3, silence_node=CFG.drives[1].node_id)
    try:
        r, log = _with_log(sim_bus, lambda: _trial(sim_bus, "optimal", 0.4, sink=inj))
    finally:
        _clear_faults(sim_bus)
    assert r.stop_reason in (StopReason.WATCHDOG, StopReason.HEARTBEAT_LOST), r.stop_message
    assert "elbow" in r.stop_message and r.exit_code == 1 and not r.found
    assert _disabled(log)


def test_drive_fault_emcy_stops(sim_bus: BusSpec) -> None:
    inj = InjectAt(sim_bus, 0.3, drive_fault=CFG.drives[0].node_id)
    try:
        r, log = _with_log(sim_bus, lambda: _trial(sim_bus, "bang-bang", 0.4, sink=inj))
    finally:
        _clear_faults(sim_bus)
    assert r.stop_reason in (StopReason.EMCY, StopReason.DRIVE_FAULT), r.stop_message
    assert "shoulder" in r.stop_message and r.exit_code == 1
    assert _disabled(log)


def test_missed_detection_is_not_found_at_the_end_of_the_path(sim_bus: BusSpec) -> None:
    inj = InjectAt(sim_bus, 0.0, sensor_miss=True)
    try:
        r, log = _with_log(sim_bus, lambda: _trial(sim_bus, "optimal", 0.2, sink=inj))
    finally:
        _clear_faults(sim_bus)
    assert r.stop_reason is StopReason.NOT_FOUND, r.stop_message
    assert not r.found and r.exit_code == 0 and r.detect_time_s is None
    assert r.outcome is not None
    end_x = CFG.path.start_m[0] + CFG.path.search_length_m
    assert abs(r.outcome.final_x_m[0] - end_x) < 0.002
    assert _disabled(log)
    _assert_arm_stops(sim_bus)


def test_bad_input_is_refused_before_anything_moves() -> None:
    for policy, coin in (("optimal", 0.8), ("optimal", -0.1), ("nonsense", 0.2)):
        with pytest.raises(TrialError):
            run_trial(TrialRequest(policy, CoinOnPath(coin), bus=BusSpec("virtual", "unused")))
    from dataclasses import replace

    from drivers.config import PathConfig

    short = replace(CFG, path=PathConfig(start_m=(-0.5, 0.45), end_m=(0.2, 0.45)))
    with pytest.raises(TrialError, match="runout"):
        run_trial(
            TrialRequest(
                "certainty-equivalence",
                CoinOnPath(0.2),
                config=short,
                bus=BusSpec("virtual", "unused"),
            )
        )


def _cli(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "trial", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_cli_json_and_exit_codes(sim_bus: BusSpec) -> None:
    port = str(sim_bus.kwargs["port"])
    p = _cli("--policy", "optimal", "--coin", "0.2", "--json", "-i", "socketcand", "--port", port)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    d = json.loads(out)
    for key in (
        "policy",
        "coin_s_m",
        "found",
        "detect_time_s",
        "total_time_s",
        "predicted_total_time_s",
        "final_error_m",
        "max_tracking_error_m",
        "cycles",
        "deadline_misses",
        "stop_reason",
    ):
        assert key in d
    assert d["found"] is True and d["stop_reason"] == "completed_found"
    p = _cli("--policy", "optimal", "--coin", "0.9", "-i", "socketcand", "--port", port)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "outside the search interval" in err and "Traceback" not in err


@pytest.mark.parametrize("coin", ["0", "0.008"])
def test_coin_under_the_sensor_at_the_start_is_located_by_the_falling_edge(
    sim_bus: BusSpec, coin: str
) -> None:
    """Issue 13 item 5: the sensor is on before anything moves, so no rising edge says where
    the coin is; the search goes on to the falling edge (coin + radius + hysteresis) and the
    arm comes back to rest over the coin, not a sensing radius past it."""
    port = str(sim_bus.kwargs["port"])
    p = _cli("--policy", "optimal", "--coin", coin, "--json", "-i", "socketcand", "--port", port)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    d = json.loads(out)
    assert d["stop_reason"] == "completed_found" and d["found"] is True, d
    assert d["final_error_m"] < CFG.control.found_tolerance_m, d  # 14.96 mm before the fix
    assert abs(d["coin_estimate_m"] - float(coin)) < 0.002, d
    # it had to move past the coin to see the sensor switch off, and the plan says so
    assert d["detect_time_s"] > 0.05, d
    tol = max(0.03 * d["predicted_total_time_s"], 0.020)
    assert abs(d["total_time_s"] - d["predicted_total_time_s"]) <= tol, d


def test_at_rest_with_the_sensor_on_but_off_the_coin_is_its_own_outcome(
    sim_bus: BusSpec,
) -> None:
    """A miscalibrated sensing offset (10 mm too short) leaves the arm at rest with the
    sensor on, 10 mm from the coin: that is not "at rest over the coin". The coin at 35 mm is
    detected slowly (0.28 m/s): the return stops before the falling edge, which would
    otherwise give the estimate from both edges, whatever the offset (issue 25: at 0.3 m the
    same miscalibration ends over the coin)."""
    from dataclasses import replace

    cfg = replace(CFG, control=replace(CFG.control, detect_offset_m=0.005))
    fast = run_trial(TrialRequest("optimal", CoinOnPath(0.3), Pacing.LOCKSTEP, cfg, bus=sim_bus))
    assert fast.stop_reason is StopReason.COMPLETED_FOUND, fast.stop_message
    assert fast.coin_estimate_m is not None and abs(fast.coin_estimate_m - 0.3) < 0.001
    r = run_trial(TrialRequest("optimal", CoinOnPath(0.035), Pacing.LOCKSTEP, cfg, bus=sim_bus))
    assert r.final_error_m is not None and r.final_error_m > cfg.control.found_tolerance_m
    assert r.stop_reason is StopReason.COMPLETED_OFF_TARGET, r.stop_message
    assert not r.found and r.exit_code == 1
    assert r.stop_message.startswith("completed off target: ") and "mm from the coin" in (
        r.stop_message
    )
    assert "over the coin" not in r.stop_message


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_mid_trial_is_a_controlled_stop(
    sim_bus: BusSpec, tmp_path: Path, signum: signal.Signals
) -> None:
    from tools.recording.mcap_read import read_mcap

    port = str(sim_bus.kwargs["port"])
    mcap = tmp_path / "interrupted.mcap"
    # a lenient watchdog: this test is about the interruption, not about a loaded machine
    # stalling the simulator for more than 5 cycles
    config = tmp_path / "lenient.toml"
    config.write_text("[control]\nwatchdog_cycles = 100\n", encoding="utf-8")
    bus = open_bus(sim_bus)
    log = BusLog()
    notifier = can.Notifier(bus, [log], 0.05)
    try:
        p = _cli(
            "--policy",
            "certainty-equivalence",
            "--coin",
            "0.45",
            "--json",
            "--pace",
            "lockstep",
            "-i",
            "socketcand",
            "--port",
            port,
            "--config",
            str(config),
            "--out",
            str(mcap),
        )
        deadline = time.monotonic() + 60
        # passively count the loop's torque RPDOs (no SDO: the trial talks to sim control)
        torque_cob = CFG.drives[0].rpdo_torque.cob_id  # type: ignore[union-attr]
        while time.monotonic() < deadline:
            if log.counts.get(torque_cob, 0) > 400:
                break
            time.sleep(0.01)
        p.send_signal(signum)
        out, err = p.communicate(timeout=60)
    finally:
        notifier.stop()
        bus.shutdown()
    assert p.returncode == 130, err
    assert out.strip(), err
    d = json.loads(out)
    assert d["stop_reason"] == "interrupted" and d["found"] is False
    assert "interrupted" in err
    assert _disabled(log)
    _assert_arm_stops(sim_bus)  # braked to rest before disabling
    contents = read_mcap(mcap)  # finalised: reads without recovery
    assert contents.trial_meta()["policy"] == "certainty-equivalence"


def test_dry_run_sends_zero_torque_never_enables_and_records_what_it_would_command(
    sim_bus: BusSpec, tmp_path: Path
) -> None:
    from control.actuator import DRY_RUN_NOTE
    from tools.recording.mcap_read import read_mcap

    out = tmp_path / "dry.mcap"
    r, log = _with_log(
        sim_bus,
        lambda: run_trial(
            TrialRequest(
                "optimal",
                CoinOnPath(0.3),
                Pacing.LOCKSTEP,
                CFG,
                bus=sim_bus,
                dry_run=True,
                out_path=str(out),
            )
        ),
    )
    # its own outcome: not a failed search
    assert r.dry_run and not r.found and r.stop_reason is StopReason.DRY_RUN, r.stop_message
    assert r.exit_code == 0 and r.stop_message.startswith("dry run: ")
    for d in CFG.drives:
        assert d.rpdo_torque is not None
        torques = [data for cob, data in log.frames if cob == d.rpdo_torque.cob_id]
        assert len(torques) > 1000 and set(torques) == {bytes(2)}
        sdo_rx = 0x600 + d.node_id  # no enable-operation controlword by SDO (0x6040 = 0x0F)
        assert not any(
            cob == sdo_rx and data[1:3] == b"\x40\x60" and data[4] == 0x0F
            for cob, data in log.frames
        )
    # the recording: the torques it would have commanded (labelled), the zero it sent
    c = read_mcap(out)
    cmd = [m.data["torque_cmd_nm"] for m in c.topic("/joint_states")]
    assert len(cmd) > 1000 and max(abs(t) for pair in cmd for t in pair) > 0.1
    cobs = {d.rpdo_torque.cob_id for d in CFG.drives if d.rpdo_torque is not None}
    sent = {
        m.data["data"]
        for m in c.topic("/can/raw")
        if m.data["direction"] == "tx" and m.data["id"] in cobs
    }
    assert any(DRY_RUN_NOTE in m.data["message"] for m in c.topic("/log"))
    assert c.trial_meta()["dry_run"] is True
    (summary,) = c.topic("/trial/summary")
    assert summary.data["result"]["stop_reason"] == "dry_run"
    assert sent == {"0000"}  # and the zero torque it sent


def test_recording_to_mcap(sim_bus: BusSpec, tmp_path: Path) -> None:
    from tools.recording.mcap_read import read_mcap

    out = tmp_path / "trial.mcap"
    r = run_trial(
        TrialRequest(
            "bang-bang", CoinOnPath(0.2), Pacing.LOCKSTEP, CFG, bus=sim_bus, out_path=str(out)
        )
    )
    assert r.found and r.recorder_dropped == 0
    contents = read_mcap(out)
    assert len(contents.topics()) >= 3
    assert contents.trial_meta()["policy"] == "bang-bang"


def test_identity_mismatch_refuses_to_enable(sim_bus: BusSpec) -> None:
    from dataclasses import replace

    from drivers.config import Identity
    from drivers.errors import IdentityMismatchError

    elbow = replace(CFG.drives[1], identity=Identity(0x1234, 0x5678, 0x1))
    cfg = replace(CFG, drives=(CFG.drives[0], elbow))
    with pytest.raises(IdentityMismatchError, match="elbow"):
        run_trial(TrialRequest("optimal", CoinOnPath(0.2), Pacing.LOCKSTEP, cfg, bus=sim_bus))


def test_bring_up_writes_the_configured_pdo_transmission_type(sim_bus: BusSpec) -> None:
    from dataclasses import replace

    from drivers.config import PdoConfig

    shoulder = CFG.drives[0]
    assert shoulder.tpdo_status is not None
    status_cob = shoulder.tpdo_status.cob_id
    every_sync = PdoConfig(status_cob, 1, shoulder.tpdo_status.mapping)
    cfg = replace(CFG, drives=(replace(shoulder, tpdo_status=every_sync), CFG.drives[1]))

    def ratio(c: SeekerConfig) -> float:
        r, log = _with_log(
            sim_bus,
            lambda: run_trial(
                TrialRequest("optimal", CoinOnPath(0.2), Pacing.LOCKSTEP, c, bus=sim_bus)
            ),
        )
        assert r.found
        return log.counts.get(status_cob, 0) / log.counts[CFG.control.sync_cob_id]

    assert ratio(cfg) == pytest.approx(1.0, abs=0.05)  # status TPDO on every SYNC
    assert ratio(CFG) == pytest.approx(0.5, abs=0.05)  # back to every 2nd SYNC


@pytest.mark.parametrize("coin", [0.40, 0.45])
def test_detection_latency_compensation_at_certainty_equivalence_speed(
    sim_bus: BusSpec, coin: float
) -> None:
    """At 1.2-1.4 m/s the sensor's switching delay and the SYNC sampling put the raw
    detection point ~1-2 mm late; stepping back by speed × latency removes that bias."""
    from dataclasses import replace

    from control.feedback import detect_latency_s

    raw = replace(CFG, control=replace(CFG.control, detect_latency_s=0.0))
    period_s = CFG.control.period_ns / 1e9
    assert detect_latency_s(CFG) == CFG.sensor.switching_delay_s + 0.5 * period_s
    got = {}
    for name, cfg in (("compensated", CFG), ("raw", raw)):
        r = run_trial(
            TrialRequest(
                "certainty-equivalence", CoinOnPath(coin), Pacing.LOCKSTEP, cfg, bus=sim_bus
            )
        )
        assert r.found and r.coin_estimate_m is not None and r.final_error_m is not None
        assert r.outcome is not None
        got[name] = (r.coin_estimate_m - coin, r.final_error_m, r.outcome.handover_sva[1])
    (est, final, speed), (raw_est, raw_final, _) = got["compensated"], got["raw"]
    assert 1.2 < speed < 1.4
    assert raw_est > 0.0  # the uncompensated estimate lands past the coin
    assert abs(est) < abs(raw_est) and final < raw_final, got
    # what is left is the sampling: at most half a period of travel (plus 0.1 mm)
    assert abs(est) <= speed * 0.5 * period_s + 1e-4, got
