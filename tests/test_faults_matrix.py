"""The fault matrix (issue 8): every scenario on the simulator over the socketcand bus.

The simulator runs in its own process (``seeker sim --port N``), shared by the scenarios
that leave it usable, and a private one for the scenarios that kill it. Faults are injected
through the simulation-control node (SDO 0x2003/0x2004) by a second socketcand client, the
*injector*, either before the trial or mid-trial, when the controller's telemetry says the
trial reached a given bus time. For every scenario the test asserts:

- the stop reason, the exit code and the one-line reason of the trial;
- the arm ends at rest (completed trials) and the drives end disabled (every trial);
- the MCAP file (``out_path``) is readable and contains the fault: the controller's
  ``stop:`` event naming it and the trial summary;
- nothing is left running: every process the scenario started has exited.

docs/FAULTS.md is the table of these scenarios.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import can
import canopen
import pytest
from procs import alive, argv_of, children_of

from control.coins import CoinOnPath
from control.loop import Pacing
from control.safety import StopReason
from control.telemetry import CycleRecord, LogLevel, NullSink
from drivers.bus import BusSpec, open_bus, socketcand_spec
from drivers.cia402 import DriveState, state_from_statusword
from drivers.config import SeekerConfig
from drivers.sdo import eds_path
from sim.sim_control import SimControlClient, TrueState
from tools.recording.mcap_read import McapContents, read_mcap
from tools.trial.runner import TrialRequest, TrialResult, free_port, run_trial, wait_for_line

ROOT = Path(__file__).resolve().parents[1]
CFG = SeekerConfig()
#: how long a simulator process may take to print its ready line [s]
READY_TIMEOUT_S = 60.0

pytestmark = pytest.mark.slow


# --------------------------------------------------------------------------- processes


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_line(proc: subprocess.Popen[str], words: tuple[str, ...], timeout_s: float) -> str:
    """Read proc's stdout until a line containing one of ``words``; fail on exit/timeout."""
    line = wait_for_line(proc, words, timeout_s)
    if line is None:
        raise AssertionError(f"process {proc.args!r} printed none of {words} (exit {proc.poll()})")
    return line


class SimProcess:
    """``seeker sim --port N`` in its own process group (stopped by :meth:`stop`)."""

    def __init__(self, *extra: str) -> None:
        self.port = free_port()
        #: children of the test process that predate this simulator (other modules' helpers,
        #: e.g. multiprocessing's resource tracker): not the matrix's to account for
        self.preexisting = set(children_of(os.getpid()))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "sim", "--port", str(self.port), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
            cwd=ROOT,
            start_new_session=True,
        )
        try:
            _wait_line(self.proc, ("listening on",), READY_TIMEOUT_S)
        except AssertionError:
            self.stop()
            raise

    @property
    def spec(self) -> BusSpec:
        return socketcand_spec("127.0.0.1", self.port, CFG.bus.channel, bitrate=CFG.bus.bitrate)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        with contextlib.suppress(ProcessLookupError):
            self.proc.kill()
        self.proc.wait(10.0)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        for s in (self.proc.stdout, self.proc.stderr):
            if s is not None:
                s.close()
        return int(self.proc.returncode)


# --------------------------------------------------------------------------- the injector


class Injector:
    """A second socketcand client: fault injection, true state and drive states over SDO."""

    def __init__(self, spec: BusSpec) -> None:
        self.bus = open_bus(spec)
        self.network = canopen.Network(self.bus)
        self.network.notifier = can.Notifier(self.bus, self.network.listeners, 0.05)
        self.sim = SimControlClient(self.network, CFG.sim_control.node_id)
        self.drives = []
        for d in CFG.drives:
            node = canopen.RemoteNode(d.node_id, str(eds_path(d.name)))
            node.sdo.MAX_RETRIES = 5
            self.network.add_node(node)
            self.drives.append(node)

    def close(self) -> None:
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
            self.network.notifier = None
        self.bus.shutdown()

    def clear(self) -> None:
        """Every fault off, the nominal model, no sensor noise."""
        self.sim.inject(sensor_miss=False, silence_node=0, drop_rate_permille=0, latency_us=0)
        self.sim.foreign(sync_period_ms=0, rpdo_cob_id=0)
        self.sim.set_model(1.0, 1.0)
        self.sim.set_sensor_noise(0.0)

    def drive_states(self) -> list[DriveState]:
        """CiA 402 state of both drives (NMT pre-operational first: SDO needs it)."""
        states = []
        for node in self.drives:
            self.network.send_message(0x000, bytes((0x80, int(node.id or 0))))
            time.sleep(0.02)
            sw = int(node.sdo[0x6041].raw)
            states.append(state_from_statusword(sw))
        return states

    def true_state(self) -> TrueState:
        return self.sim.true_state()


class TriggerSink(NullSink):
    """Telemetry sink that runs ``action`` in a thread once the trial's bus time passes
    ``at_s`` (the action must not touch the controller's bus)."""

    def __init__(self, at_s: float, action: Callable[[], None]) -> None:
        self.at_ns = int(at_s * 1e9)
        self.fired = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self._action = action
        self._thread: threading.Thread | None = None

    def cycle(self, rec: CycleRecord) -> None:
        if rec.ts_ns >= self.at_ns and not self.fired.is_set():
            self.fired.set()
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            self._action()
        except BaseException as exc:  # reported by join()
            self.error = exc
        finally:
            self.done.set()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join(30.0)
        if self.error is not None:
            raise self.error


# --------------------------------------------------------------------------- checks


def mcap_fault(path: Path, reason: StopReason, *, recover: bool = False) -> McapContents:
    """The file reads back; its log holds the stop event of ``reason`` and the summary."""
    c = read_mcap(path, recover=recover)
    logs = [m.data for m in c.topic("/log")]
    stops = [m["message"] for m in logs if m["message"].startswith("stop: ")]
    assert stops, f"no stop event in {path}: {[m['message'] for m in logs]}"
    summary = c.topic("/trial/summary")
    assert summary and summary[-1].data["result"]["stop_reason"] == reason.value
    if not reason.completed:
        assert any(m["level"] >= LogLevel.ERROR.value for m in logs if m["message"] in stops)
    return c


def assert_disabled(inj: Injector) -> None:
    states = inj.drive_states()
    assert all(s is not DriveState.OPERATION_ENABLED for s in states), states


def assert_at_rest(inj: Injector) -> None:
    st = inj.true_state()
    assert max(abs(w) for w in st.dq_rad_s) < 0.05, st


def assert_only_sim_child(sim: SimProcess) -> None:
    """The shared simulator ``sim`` is the only child this module has left running."""
    strays = set(children_of(os.getpid())) - sim.preexisting - {sim.proc.pid}
    assert not strays, f"processes left running: {sorted(strays)}"
    assert sim.alive()


def assert_nothing_left(sim: SimProcess, threads_before: set[threading.Thread]) -> None:
    """No process but the shared simulator ``sim``, no thread the trial started, still
    running."""
    assert_only_sim_child(sim)
    deadline = time.monotonic() + 2.0
    while True:
        extra = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not extra, f"threads left running: {[t.name for t in extra]}"


def rx_times_ns(c: McapContents, cob_id: int) -> list[int]:
    """Log times of the frames with ``cob_id`` the controller received."""
    return [
        m.log_time_ns
        for m in c.topic("/can/raw")
        if m.data["id"] == cob_id and m.data["direction"] == "rx"
    ]


def feedback_gaps(c: McapContents) -> int:
    """Cycles (SYNCs sent) in which a motion TPDO of a drive did not arrive."""
    syncs = {
        m.log_time_ns
        for m in c.topic("/can/raw")
        if m.data["id"] == CFG.control.sync_cob_id and m.data["direction"] == "tx"
    }
    gaps = 0
    for d in CFG.drives:
        assert d.tpdo_motion is not None
        gaps += len(syncs - set(rx_times_ns(c, d.tpdo_motion.cob_id)))
    return gaps


def stop_time_s(message: str) -> float:
    """The ``at t = X s`` of a one-line stop reason."""
    m = re.search(r"at t = ([0-9.]+) s", message)
    assert m is not None, message
    return float(m.group(1))


def burst(ms: int) -> Callable[[Injector], None]:
    """Start a silence burst with a raw SDO download that expects no answer (the burst
    swallows the answer: see test_silence_burst_injection_is_confirmed)."""

    def action(inj: Injector) -> None:
        data = struct.pack("<BHBH2x", 0x2B, 0x2003, 6, ms)
        inj.network.send_message(0x600 + CFG.sim_control.node_id, data)

    return action


#: a trial of the matrix takes a few seconds; after this long it has stalled [s]
STALL_GUARD_S = 15.0


class StallGuard:
    """Unsticks a stalled trial: after STALL_GUARD_S it silences the drives and the sensor,
    so that a controller waiting for frames sees none and its watchdog ends the trial."""

    def __init__(self, inj: Injector, after_s: float = STALL_GUARD_S) -> None:
        self.fired = False
        self.after_s = after_s
        self._inj = inj
        self._timer = threading.Timer(after_s, self._fire)
        self._timer.daemon = True
        self._timer.start()

    def _fire(self) -> None:
        self.fired = True
        for d in (*CFG.drives, CFG.sensor):
            with contextlib.suppress(Exception):
                self._inj.sim.inject(silence_node=d.node_id)

    def cancel(self) -> None:
        self._timer.cancel()
        self._timer.join()


Check = Callable[[TrialResult, McapContents], None]


@dataclass(frozen=True)
class Scenario:
    """One row of the matrix (docs/FAULTS.md)."""

    name: str
    #: the expected stop reason; None: any but a timeout, ``check`` asserts the rest
    reason: StopReason | None
    exit_code: int
    #: text the one-line reason must contain
    says: str
    policy: str = "bang-bang"
    coin_s_m: float = 0.3
    pace: Pacing = Pacing.LOCKSTEP
    config: SeekerConfig = CFG
    #: injector call before the trial
    before: Callable[[Injector], None] | None = None
    #: (bus time [s], injector call) during the trial
    during: tuple[float, Callable[[Injector], None]] | None = None
    #: what the MCAP file must show of the fault
    check: Check | None = None
    #: wall-clock time after which the trial counts as stalled [s]
    stall_after_s: float = STALL_GUARD_S


def run_scenario(sim: SimProcess, inj: Injector, sc: Scenario, out: Path) -> TrialResult:
    inj.clear()
    if sc.before is not None:
        sc.before(inj)
    sink = None
    if sc.during is not None:
        at_s, action = sc.during
        sink = TriggerSink(at_s, lambda: action(inj))
    req = TrialRequest(
        sc.policy,
        CoinOnPath(sc.coin_s_m),
        pace=sc.pace,
        config=sc.config,
        bus=sim.spec,
        out_path=str(out),
    )
    guard = StallGuard(inj, sc.stall_after_s)
    try:
        result = run_trial(req, sink=sink)
    finally:
        guard.cancel()
    assert not guard.fired, (
        f"the trial stalled for more than {guard.after_s:.0f} s of wall clock and ended only "
        f"once the drives and the sensor were silenced: {result.stop_message}"
    )
    if sink is not None:
        assert sink.fired.is_set(), f"the trial ended before the fault: {result.stop_message}"
        sink.join()
    return result


# --------------------------------------------------------------------------- the scenarios

#: a false detection must end the trial well before this
SHORT = replace(CFG, control=replace(CFG.control, max_trial_s=6.0))


def _gaps(at_least: int) -> Check:
    def check(r: TrialResult, c: McapContents) -> None:
        assert feedback_gaps(c) >= at_least

    return check


def _emcy(r: TrialResult, c: McapContents) -> None:
    frames = [m.data for m in c.topic("/can/raw") if m.data["id"] == 0x81]
    assert any(f["direction"] == "rx" and f["data"].startswith("0050") for f in frames)


def _silent_elbow(r: TrialResult, c: McapContents) -> None:
    last = max(rx_times_ns(c, 0x182))
    assert stop_time_s(r.stop_message) * 1e9 - last > CFG.control.watchdog_cycles * 1e6


def _sensor_heartbeat_stopped(r: TrialResult, c: McapContents) -> None:
    last = max(rx_times_ns(c, 0x703))
    assert stop_time_s(r.stop_message) * 1e9 - last >= CFG.control.heartbeat_timeout_ms * 1e6


def _bootup(r: TrialResult, c: McapContents) -> None:
    assert any(
        m.data["id"] == 0x702 and m.data["data"] == "00" and m.data["direction"] == "rx"
        for m in c.topic("/can/raw")
    )


def _foreign(cob_id: int, data_hex: str) -> Check:
    """The MCAP holds the foreign frames (received on ``cob_id``, which the controller only
    ever sends), as many as the stop line counts, the first one logged with its data."""

    def check(r: TrialResult, c: McapContents) -> None:
        assert stop_time_s(r.stop_message) >= 0.2  # not before the injection
        foreign = [
            m.data
            for m in c.topic("/can/raw")
            if m.data["id"] == cob_id and m.data["direction"] == "rx"
        ]
        assert foreign and all(f["data"] == data_hex for f in foreign)
        n = int(r.stop_message.split("on this bus: ")[1].split()[0])
        if c.topic("/trial/summary")[-1].data["recorder_dropped"] == 0:
            assert n == len(foreign), (n, len(foreign))
        first = [
            m.data
            for m in c.topic("/log")
            if m.data["message"].startswith(f"foreign frame #1 on 0x{cob_id:03X} (data ")
        ]
        assert len(first) == 1 and first[0]["level"] == LogLevel.ERROR.value
        assert f"data {data_hex or 'none'})" in first[0]["message"]

    return check


def _no_edges(r: TrialResult, c: McapContents) -> None:
    assert c.topic("/sensor/edges") == []
    assert r.final_error_m is not None and r.final_error_m > CFG.sensor.sensing_radius_m


def _chatter(r: TrialResult, c: McapContents) -> None:
    edges = [m.data["active"] for m in c.topic("/sensor/edges")]
    assert len(edges) > 4, edges  # a clean pass has 3 (on, off on the way, on at the coin)
    assert r.final_error_m is not None and r.final_error_m < 0.005


def _tracked(r: TrialResult, c: McapContents) -> None:
    assert r.max_tracking_error_m < CFG.control.max_tracking_error_m
    assert r.final_error_m is not None and r.final_error_m < 0.005
    assert c.topic("/trial/summary")[-1].data["result"]["max_tracking_error_m"] < 0.02


def _false_detection(r: TrialResult, c: McapContents) -> None:
    first = c.topic("/sensor/edges")[0]
    assert first.data["active"] and first.log_time_ns < 0.3e9  # the spurious pulse
    # the trial may resume and find the real coin, but never claim the spurious spot
    if r.found:
        assert r.final_error_m is not None and r.final_error_m < 0.005
    # it ends soon after the return, not at control.max_trial_s
    assert r.total_time_s < 4.0 and r.cycles < 4000


SHARED = [
    Scenario("nominal", StopReason.COMPLETED_FOUND, 0, "at rest over the coin", check=_tracked),
    Scenario(
        "frame loss 0.1 %",
        StopReason.COMPLETED_FOUND,
        0,
        "at rest over the coin",
        during=(0.02, lambda i: i.sim.inject(drop_rate_permille=1)),
        check=_gaps(1),
    ),
    Scenario(
        "frame loss 1 %",
        StopReason.COMPLETED_FOUND,
        0,
        "at rest over the coin",
        during=(0.02, lambda i: i.sim.inject(drop_rate_permille=10)),
        check=_gaps(5),
    ),
    Scenario(
        "frame loss 5 %",
        StopReason.COMPLETED_FOUND,
        0,
        "at rest over the coin",
        during=(0.02, lambda i: i.sim.inject(drop_rate_permille=50)),
        check=_gaps(50),
        stall_after_s=45.0,
    ),
    *[
        Scenario(
            f"silence burst {ms} ms",
            StopReason.COMPLETED_FOUND,
            0,
            "at rest over the coin",
            during=(0.2, burst(ms)),
            check=_gaps(1),
        )
        for ms in (2, 5, 50)
    ],
    Scenario(
        "added latency 1 ms",
        StopReason.COMPLETED_FOUND,
        0,
        "at rest over the coin",
        during=(0.02, lambda i: i.sim.inject(latency_us=1000)),
        check=_tracked,
    ),
    Scenario(
        "drive goes silent",
        StopReason.WATCHDOG,
        1,
        "watchdog: elbow drive sent no feedback",
        during=(0.2, lambda i: i.sim.inject(silence_node=2)),
        check=_silent_elbow,
    ),
    Scenario(
        "drive fault (EMCY)",
        StopReason.EMCY,
        1,
        "EMCY from shoulder: error code 0x5000",
        during=(0.2, lambda i: i.sim.inject(drive_fault=1)),
        check=_emcy,
    ),
    Scenario(
        "heartbeat stops",
        StopReason.HEARTBEAT_LOST,
        1,
        "heartbeat lost: sensor",
        policy="optimal",
        coin_s_m=0.45,
        during=(0.02, lambda i: i.sim.inject(silence_node=3)),
        check=_sensor_heartbeat_stopped,
    ),
    Scenario(
        "node reboot",
        StopReason.NODE_REBOOT,
        1,
        "node reboot: elbow sent a boot-up message",
        during=(0.2, lambda i: i.sim.inject(reboot_node=2)),
        check=_bootup,
    ),
    Scenario(
        "foreign SYNC producer",
        StopReason.FOREIGN_PRODUCER,
        1,
        "another node sends SYNC (0x080) on this bus",
        during=(0.2, lambda i: i.sim.foreign(sync_period_ms=2, duration_ms=3000)),
        check=_foreign(0x080, ""),
    ),
    Scenario(
        "foreign torque RPDO",
        StopReason.FOREIGN_PRODUCER,
        1,
        "another node sends the shoulder's torque RPDO (0x201) on this bus",
        during=(
            0.2,
            lambda i: i.sim.foreign(
                rpdo_cob_id=0x201, rpdo_value=1000, rpdo_period_ms=2, duration_ms=2000
            ),
        ),
        check=_foreign(0x201, "e803"),
    ),
    Scenario(
        "sensor misses the coin",
        StopReason.NOT_FOUND,
        0,
        "not found: reached the end of the path",
        before=lambda i: i.sim.inject(sensor_miss=True),
        check=_no_edges,
    ),
    Scenario(
        "false trigger",
        None,
        0,
        "",
        config=SHORT,
        during=(0.1, lambda i: i.sim.inject(false_trigger=True)),
        check=_false_detection,
    ),
    Scenario(
        "chatter at the switching distance",
        StopReason.COMPLETED_FOUND,
        0,
        "at rest over the coin",
        before=lambda i: i.sim.set_sensor_noise(0.002),
        check=_chatter,
    ),
    Scenario(
        "model error: mass +20 %, friction x3",
        StopReason.COMPLETED_FOUND,
        0,
        "at rest over the coin",
        policy="optimal",
        before=lambda i: i.sim.set_model(1.2, 3.0),
        check=_tracked,
    ),
]


@pytest.fixture(scope="module")
def shared_sim() -> Iterator[SimProcess]:
    sim = SimProcess()
    try:
        yield sim
    finally:
        alive = sim.alive()
        code = sim.stop()
        assert alive, "the shared simulator died during the matrix"
        assert code == 0


@pytest.fixture(scope="module")
def injector(shared_sim: SimProcess) -> Iterator[Injector]:
    inj = Injector(shared_sim.spec)
    try:
        yield inj
    finally:
        inj.close()


@pytest.mark.parametrize("sc", SHARED, ids=[s.name for s in SHARED])
def test_fault_matrix(
    sc: Scenario, shared_sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    threads = set(threading.enumerate())
    out = tmp_path / "trial.mcap"
    with listening(injector) as log:
        result = run_scenario(shared_sim, injector, sc, out)
        if not result.stop_reason.completed:
            # a drive the controller left enabled trips its communication-loss reaction
            # not an assertion: a late trip is missed below (a slow host only hides a defect)
            time.sleep(max(d.comm_timeout_ms for d in CFG.drives) / 1e3 + 0.2)
    if "0x8130" not in result.stop_message:
        comm_loss = [hex(cob) for cob, data in log.emcy if data[:2] == b"\x30\x81"]
        assert not comm_loss, f"drives {comm_loss} were left enabled after: {result.stop_message}"
    injector.clear()  # un-silence before asking the drives
    if sc.reason is None:
        # several reactions are right (end not found, resume the search): the check decides
        assert result.stop_reason is not StopReason.TIMEOUT, result.stop_message
        assert result.exit_code == sc.exit_code
        mcap_fault(out, result.stop_reason)
    else:
        assert result.stop_reason is sc.reason, result.stop_message
        assert result.exit_code == sc.exit_code
        assert sc.says in result.stop_message
        mcap_fault(out, sc.reason)
    contents = read_mcap(out)
    if sc.check is not None:
        sc.check(result, contents)
    if result.stop_reason.completed:
        assert_at_rest(injector)
    assert_disabled(injector)
    assert_nothing_left(shared_sim, threads)


# --------------------------------------------------------------------------- processes die


class FrameLog(can.Listener):
    """Counts SYNCs and keeps the EMCY frames seen on the injector's bus."""

    def __init__(self) -> None:
        self.syncs = 0
        self.emcy: list[tuple[int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == CFG.control.sync_cob_id:
            self.syncs += 1
        elif 0x81 <= msg.arbitration_id <= 0xFF:
            self.emcy.append((msg.arbitration_id, bytes(msg.data)))


@contextlib.contextmanager
def listening(inj: Injector) -> Iterator[FrameLog]:
    """A FrameLog on the injector's bus for the duration of the context."""
    log = FrameLog()
    notifier = inj.network.notifier
    assert notifier is not None
    notifier.add_listener(log)
    try:
        yield log
    finally:
        notifier.remove_listener(log)


def _wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _trial_cli(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "trial",
            "--policy",
            "bang-bang",
            "--coin",
            "0.3",
            *args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=ROOT,
    )


def test_simulator_killed_mid_trial(shared_sim: SimProcess, tmp_path: Path) -> None:
    """SIGKILL of the simulator process (a private one): the controller ends with a bus
    error, exit 1."""
    threads = set(threading.enumerate())
    sim = SimProcess()
    out = tmp_path / "trial.mcap"
    try:
        sink = TriggerSink(0.3, sim.kill)
        req = TrialRequest("bang-bang", CoinOnPath(0.3), bus=sim.spec, out_path=str(out))
        result = run_trial(req, sink=sink)
        sink.join()
    finally:
        sim.stop()
    assert not sim.alive()
    assert result.stop_reason is StopReason.BUS_ERROR, result.stop_message
    assert result.exit_code == 1
    assert result.stop_message.startswith("bus error at t = ")
    assert stop_time_s(result.stop_message) >= 0.3
    assert result.final_error_m is None  # nobody left to ask
    mcap_fault(out, StopReason.BUS_ERROR)
    assert sim.proc.pid not in children_of(os.getpid())
    assert_nothing_left(shared_sim, threads)


def test_controller_killed_drives_fall_back_on_their_own(
    shared_sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """SIGKILL of ``seeker trial`` mid-trial: both drives detect the communication loss
    (EMCY 0x8130 within comm_timeout_ms) and end in FAULT, torque off; the MCAP file of the
    killed process reads back in recover mode."""
    injector.clear()
    out = tmp_path / "killed.mcap"
    with listening(injector) as log:
        proc = _trial_cli("--port", str(shared_sim.port), "--out", str(out))
        _wait_for(lambda: log.syncs > 300, 60.0, "300 SYNCs of the trial")
        killed_at = time.monotonic()
        proc.kill()
        proc.communicate(timeout=10.0)
        timeout_s = max(d.comm_timeout_ms for d in CFG.drives) / 1e3
        _wait_for(
            lambda: {cob for cob, data in log.emcy if data[:2] == b"\x30\x81"} >= {0x81, 0x82},
            timeout_s + 2.0,
            "EMCY 0x8130 from both drives",
        )
        reaction_s = time.monotonic() - killed_at
    assert proc.returncode == -signal.SIGKILL
    assert timeout_s * 0.9 <= reaction_s <= timeout_s + 2.0
    assert injector.drive_states() == [DriveState.FAULT, DriveState.FAULT]
    c = read_mcap(out, recover=True)
    assert not c.complete and c.stopped_because
    assert len(c.topic("/joint_states")) > 200
    assert any(m.data["message"].startswith("trial started") for m in c.topic("/log"))
    assert_only_sim_child(shared_sim)


def test_a_lockstep_trial_its_host_stops_for_a_while_does_not_trip_the_drives(
    shared_sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """SIGSTOP of a lockstep ``seeker trial`` over the wire for three communication timeouts
    (a loaded host that does not run it), then SIGCONT: the trial goes on and completes over
    the coin, no drive tripped. It declared lockstep pacing (sim-control 0x2006), so the
    simulated drives wait for it; a killed one still trips them (the test above), and a
    realtime master is held to the drives' own timeout (test_sim_drive.py)."""
    injector.clear()
    out = tmp_path / "stopped.mcap"
    timeout_s = max(d.comm_timeout_ms for d in CFG.drives) / 1e3
    with listening(injector) as log:
        proc = _trial_cli("--port", str(shared_sim.port), "--out", str(out), "--json")
        _wait_for(lambda: log.syncs > 300, 60.0, "300 SYNCs of the trial")
        proc.send_signal(signal.SIGSTOP)
        try:
            stat = Path(f"/proc/{proc.pid}/stat")  # state field: T once the stop took
            _wait_for(lambda: stat.read_text().rsplit(")", 1)[1].split()[0] == "T", 30.0, "T")
            # not an assertion: the host does not run the trial for three timeouts
            time.sleep(3 * timeout_s)
        finally:
            proc.send_signal(signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert '"stop_reason": "completed_found"' in stdout, stdout
    assert not [cob for cob, data in log.emcy if data[:2] == b"\x30\x81"]
    assert_only_sim_child(shared_sim)


def test_controller_sigterm_mid_trial_is_a_controlled_stop(
    shared_sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """SIGTERM of ``seeker trial``: brake to rest, drives disabled, exit 130, one line."""
    injector.clear()
    out = tmp_path / "term.mcap"
    with listening(injector) as log:
        proc = _trial_cli("--port", str(shared_sim.port), "--out", str(out), "--json")
        _wait_for(lambda: log.syncs > 300, 60.0, "300 SYNCs of the trial")
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30.0)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("seeker trial:")]
    assert len(lines) == 1 and "interrupted by the operator" in lines[0], stderr
    assert '"stop_reason": "interrupted"' in stdout
    assert_at_rest(injector)
    assert_disabled(injector)
    mcap_fault(out, StopReason.INTERRUPTED)
    assert_only_sim_child(shared_sim)


def test_cli_reports_a_drive_fault_with_exit_1_and_one_line(
    shared_sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """``seeker trial`` itself: a drive fault mid-trial is exit code 1, the text result and one
    stderr line with the reason, no traceback, and the MCAP file names it."""
    injector.clear()
    out = tmp_path / "cli.mcap"
    with listening(injector) as log:
        proc = _trial_cli("--port", str(shared_sim.port), "--out", str(out))
        _wait_for(lambda: log.syncs > 300, 60.0, "300 SYNCs of the trial")
        injector.sim.inject(drive_fault=2)
        stdout, stderr = proc.communicate(timeout=30.0)
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("seeker trial:")]
    assert len(lines) == 1 and "EMCY from elbow: error code 0x5000" in lines[0], stderr
    assert "result   emcy: EMCY from elbow" in stdout
    mcap_fault(out, StopReason.EMCY)
    assert_disabled(injector)


def test_cli_reports_a_foreign_sync_producer_with_exit_1_and_one_line(
    shared_sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """``seeker trial`` itself with a second SYNC producer on the bus after 300 SYNCs: exit 1,
    one stderr line naming the COB-ID, the JSON stop reason, the MCAP, drives disabled."""
    injector.clear()
    out = tmp_path / "foreign.mcap"
    try:
        with listening(injector) as log:
            proc = _trial_cli("--port", str(shared_sim.port), "--out", str(out), "--json")
            _wait_for(lambda: log.syncs > 300, 60.0, "300 SYNCs of the trial")
            injector.sim.foreign(sync_period_ms=2, duration_ms=5000)
            stdout, stderr = proc.communicate(timeout=30.0)
    finally:
        injector.clear()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("seeker trial:")]
    assert len(lines) == 1 and "another node sends SYNC (0x080) on this bus" in lines[0], stderr
    assert '"stop_reason": "foreign_producer"' in stdout
    mcap_fault(out, StopReason.FOREIGN_PRODUCER)
    assert_disabled(injector)


def test_embedded_simulator_does_not_outlive_a_killed_trial(tmp_path: Path) -> None:
    """``seeker trial`` without a bus starts its own simulator; when the trial process is
    killed (SIGKILL: no cleanup possible) that simulator must not keep running."""
    proc = _trial_cli("--out", str(tmp_path / "t.mcap"))
    sims: list[int] = []
    try:

        def sim_started() -> bool:  # forked and exec'd: its own command line shows
            kids = children_of(proc.pid)
            return bool(kids) and "--port" in argv_of(kids[0])

        _wait_for(sim_started, 60.0, "the embedded simulator")
        sims = children_of(proc.pid)
        cmd = Path(f"/proc/{sims[0]}/cmdline").read_bytes().split(b"\0")
        port = int(cmd[cmd.index(b"--port") + 1])
        bus = None
        end = time.monotonic() + 60.0
        while bus is None:
            try:
                bus = open_bus(socketcand_spec("127.0.0.1", port, CFG.bus.channel))
            except Exception:
                if time.monotonic() > end:
                    raise
                time.sleep(0.1)
        log = FrameLog()
        notifier = can.Notifier(bus, [log], 0.05)
        try:
            _wait_for(lambda: log.syncs > 300, 60.0, "300 SYNCs of the trial")
            proc.kill()
            proc.communicate(timeout=10.0)
        finally:
            notifier.stop(1.0)
            bus.shutdown()

        def gone() -> bool:
            return not any(Path(f"/proc/{pid}").exists() and alive(pid) for pid in sims)

        end = time.monotonic() + 60.0  # generous: it stops at once, a loaded host is slow
        while not gone() and time.monotonic() < end:
            time.sleep(0.05)
        assert gone(), f"simulator process(es) {sims} still running after the trial was killed"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10.0)
        for pid in sims:  # never leave a stray simulator behind, whatever the outcome
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


# --------------------------------------------------------------------------- fault plumbing


def test_silence_burst_injection_is_confirmed(shared_sim: SimProcess, injector: Injector) -> None:
    """Starting a burst over SDO must be answered: the burst may not swallow the answer to the
    write that started it (else the client retries, restarting the burst, and fails)."""
    injector.clear()
    t0 = time.monotonic()
    injector.sim.inject(silence_burst_ms=5)
    assert time.monotonic() - t0 < 0.25  # answered at once, not after SDO retries


def test_lockstep_timeout_rides_through_two_lost_frames() -> None:
    """In lockstep a lost SYNC or TPDO costs one lockstep timeout of wall clock with no SYNC on
    the bus; two in a row must stay inside the drives' communication-loss timeout, or 1 %
    frame loss ends trials with EMCY 0x8130."""
    c = CFG.control
    for d in CFG.drives:
        assert 2 * c.lockstep_timeout_ms < d.comm_timeout_ms, (
            f"control.lockstep_timeout_ms = {c.lockstep_timeout_ms} vs "
            f"nodes.{d.name}.comm_timeout_ms = {d.comm_timeout_ms}"
        )
