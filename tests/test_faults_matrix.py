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
import selectors
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from control.loop import Pacing
from control.safety import StopReason
from control.telemetry import LogLevel, NullSink
from drivers.bus import BusSpec, open_bus, socketcand_spec
from drivers.cia402 import DriveState, state_from_statusword
from drivers.config import SeekerConfig
from drivers.sdo import eds_path
from sim.sim_control import SimControlClient, TrueState
from tools.mcap_read import McapContents, read_mcap
from tools.trial_runner import TrialRequest, TrialResult, free_port, run_trial

ROOT = Path(__file__).resolve().parents[1]
CFG = SeekerConfig()
#: how long a simulator process may take to print its ready line [s]
READY_TIMEOUT_S = 60.0
#: a frame lost in lockstep costs one lockstep timeout; keep it short in the loss scenarios
LOSSY = replace(CFG, control=replace(CFG.control, lockstep_timeout_ms=10.0))

pytestmark = pytest.mark.slow


# --------------------------------------------------------------------------- processes


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_line(proc: subprocess.Popen[str], words: tuple[str, ...], timeout_s: float) -> str:
    """Read proc's stdout until a line containing one of ``words``; fail on exit/timeout."""
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end:
            if not sel.select(timeout=0.2):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if not line:
                break
            if any(w in line for w in words):
                return line
    finally:
        sel.close()
    raise AssertionError(f"process {proc.args} printed none of {words} (exit {proc.poll()})")


class SimProcess:
    """``seeker sim --port N`` in its own process group (stopped by :meth:`stop`)."""

    def __init__(self, *extra: str) -> None:
        self.port = free_port()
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


def children_of(pid: int) -> list[int]:
    """Live child processes of ``pid`` (from /proc), zombies excluded."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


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
        self.sim.inject(
            sensor_miss=False, silence_node=0, drop_rate_permille=0, latency_us=0
        )
        self.sim.set_model(1.0, 1.0)
        self.sim.set_sensor_noise(0.0)

    def drive_states(self) -> list[DriveState]:
        """CiA 402 state of both drives (NMT pre-operational first: SDO needs it)."""
        states = []
        for node in self.drives:
            self.network.send_message(0x000, bytes((0x80, node.id)))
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

    def cycle(self, ts_ns: int, *args: Any) -> None:
        if ts_ns >= self.at_ns and not self.fired.is_set():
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


@dataclass
class Scenario:
    """One row of the matrix."""

    name: str
    reason: StopReason
    #: text the one-line reason must contain
    says: str
    policy: str = "bang-bang"
    coin_s_m: float = 0.3
    pace: Pacing = Pacing.LOCKSTEP
    config: SeekerConfig = CFG
    #: injector calls before the trial
    before: Callable[[Injector], None] | None = None
    #: (bus time [s], injector call) during the trial
    during: tuple[float, Callable[[Injector], None]] | None = None


def run_scenario(sim: SimProcess, inj: Injector, sc: Scenario, out: Path) -> TrialResult:
    inj.clear()
    if sc.before is not None:
        sc.before(inj)
    sink = None
    if sc.during is not None:
        at_s, action = sc.during
        sink = TriggerSink(at_s, lambda: action(inj))
    req = TrialRequest(
        sc.policy, sc.coin_s_m, pace=sc.pace, config=sc.config, bus=sim.spec, out_path=str(out)
    )
    result = run_trial(req, sink=sink)
    if sink is not None:
        assert sink.fired.is_set(), "the trial ended before the fault was injected"
        sink.join()
    return result


@pytest.fixture(scope="module")
def shared_sim() -> Iterator[SimProcess]:
    sim = SimProcess()
    try:
        yield sim
    finally:
        assert sim.alive(), "the shared simulator died during the matrix"
        assert sim.stop() == 0


@pytest.fixture(scope="module")
def injector(shared_sim: SimProcess) -> Iterator[Injector]:
    inj = Injector(shared_sim.spec)
    try:
        yield inj
    finally:
        inj.close()
