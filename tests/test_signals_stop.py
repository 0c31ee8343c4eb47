"""SIGTERM/SIGINT at random moments always stop the servers and trials cleanly (issue 23).

A ``seeker sim`` once hung for good: its SIGTERM handler called ``threading.Event.set()``, a
second SIGTERM arrived while the first handler held the Event's lock, and the second handler
blocked on that lock in the same thread (1 hang in 40 double SIGTERMs). The handlers now only
set a flag (tools/cli/stop_signal.py); these tests send single and back-to-back signals
(SIGTERM+SIGTERM, SIGINT+SIGTERM) at random moments and require a clean stop every time:
the exit code, no process left, a readable MCAP file where one is written.

The many rounds run the real ``seeker sim``/``seeker bus``/``seeker trial`` code
(``tools.cli.main``) again and again in one child process, which the test signals with
``os.kill`` (a process start per round would cost a second each); a few rounds start the
real commands as processes. ``SEEKER_SIGNAL_ROUNDS`` scales the round counts (e.g. 5 for a
five-fold soak). Nothing here asserts on time: each wait is for an event (a line, an exit)
with a generous deadline, failing with what was seen.
"""

from __future__ import annotations

import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.procs import alive, children_of

ROOT = Path(__file__).resolve().parents[1]
SCALE = float(os.environ.get("SEEKER_SIGNAL_ROUNDS", "1"))
DEADLINE_S = 60.0  # per awaited event: generous, a loaded 2-core host is slow
# (the tests' own timeout is raised to 300 s so that a hang fails with what was seen)
PATTERNS = (
    (signal.SIGTERM,),
    (signal.SIGINT,),
    (signal.SIGTERM, signal.SIGTERM),
    (signal.SIGINT, signal.SIGTERM),
    (signal.SIGTERM, signal.SIGINT),
    (signal.SIGTERM, signal.SIGTERM),
    (signal.SIGTERM, signal.SIGTERM, signal.SIGTERM),
)

# The child: runs a seeker command (argv after the round count) again and again in one
# process, one line "round I" before each and "exit I CODE" after it. Its own handlers
# behave as Python's defaults during a round (SIGINT raises KeyboardInterrupt, SIGTERM
# exits 143) and only count a signal that lands between rounds (the test signals a round
# that may just have ended), so that a late signal never kills the loop itself.
_LOOP = r"""
import signal, sys
from tools.cli import main
rounds = int(sys.argv[1])
argv = sys.argv[2:]
state = {"in_round": False, "late": 0}
def base(signum, frame):
    if not state["in_round"]:
        state["late"] += 1
        return
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)
for s in (signal.SIGINT, signal.SIGTERM):
    signal.signal(s, base)
# a trial's round -1, never signalled: every module the command imports on its way is imported (an
# exception in the middle of a first import would leave the module half-loaded for the
# rounds after it in this process; a real process simply exits)
if argv[0] == "trial":  # (a server's round runs until signalled)
    print("warm-up", flush=True)
    main([a.replace("{i}", "warm") for a in argv])
    print("warm-up done", flush=True)
for i in range(rounds):
    print(f"round {i}", flush=True)
    code = None
    try:
        try:
            state["in_round"] = True
            code = main([a.replace("{i}", str(i)) for a in argv])
        finally:
            state["in_round"] = False
    except SystemExit as exc:  # SIGTERM outside the trial's loop (the recorder finalised)
        code = exc.code if code is None else code
    except KeyboardInterrupt:
        code = 130 if code is None else code
    print(f"exit {i} {code}", flush=True)
# the last round may end before its signal is sent: a signal that comes after it must find
# this process still here (a Python that is finalising has restored the default actions)
sys.stdin.read()
"""


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


class Child:
    """A child process whose stdout lines arrive on a queue (read by a thread)."""

    def __init__(self, argv: list[str], err_path: Path) -> None:
        self._err = open(err_path, "w")  # noqa: SIM115 (closed in close())
        self.err_path = err_path
        self.proc = subprocess.Popen(
            argv,
            cwd=ROOT,
            env=_env(),
            # _LOOP's end waits for its stdin, closed by wait(); a command gets none
            stdin=subprocess.PIPE if _LOOP in argv else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._err,
            text=True,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def expect(self, prefix: str) -> str:
        """The next line starting with prefix (others are kept in seen)."""
        end = time.monotonic() + DEADLINE_S
        while True:
            left = end - time.monotonic()
            try:
                line = self.lines.get(timeout=max(left, 0.01))
            except queue.Empty:
                line = ""
                if left <= 0:
                    self.fail(f"no line {prefix!r} within {DEADLINE_S:g} s")
                continue
            if line is None:
                self.fail(f"the process ended before a line {prefix!r}")
            self.seen.append(line)
            if line.startswith(prefix):
                return line

    def fail(self, what: str) -> None:
        self.proc.kill()
        self.proc.wait()
        err = self.err_path.read_text()[-3000:]
        tail = "\n".join(self.seen[-15:])
        pytest.fail(f"{what}; last stdout lines:\n{tail}\nstderr tail:\n{err}")

    def wait(self) -> int:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            return self.proc.wait(DEADLINE_S)
        except subprocess.TimeoutExpired:
            self.fail(f"still running {DEADLINE_S:g} s after its last round")
            raise

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._err.close()


def _send(pid: int, pattern: tuple[int, ...], rng: random.Random) -> None:
    """The signals of pattern, each after the one before by 0-0.5 ms (spun, not slept: a
    sleep that short overshoots): the window in which the old handler deadlocked, a second
    signal landing while the first handler ran."""
    for k, sig in enumerate(pattern):
        if k and rng.random() < 0.8:  # else back to back
            until = time.perf_counter() + rng.uniform(0.0, 0.0005)
            while time.perf_counter() < until:  # when the next signal goes: not an assertion
                pass
        os.kill(pid, sig)


def _rounds(n: int) -> int:
    return max(1, round(n * SCALE))


def _serve_rounds(tmp_path: Path, command: list[str], ready: str, rounds: int, seed: int) -> None:
    rng = random.Random(seed)
    child = Child([sys.executable, "-c", _LOOP, str(rounds), *command], tmp_path / "err.txt")
    try:
        for i in range(rounds):
            child.expect(f"round {i}")
            child.expect(ready)
            time.sleep(rng.uniform(0.0, 0.03))  # a random moment of the serving loop
            _send(child.proc.pid, rng.choice(PATTERNS), rng)
            line = child.expect(f"exit {i} ")
            assert line == f"exit {i} 0", (i, child.seen[-10:])
        assert child.wait() == 0
        assert children_of(child.proc.pid) == []
    finally:
        child.close()


@pytest.mark.timeout(int(300 * max(1.0, SCALE)))
def test_sim_stops_cleanly_on_signals_at_random_moments(tmp_path: Path) -> None:
    _serve_rounds(tmp_path, ["sim", "--port", "0"], "seeker sim: listening on", _rounds(150), 1)


@pytest.mark.timeout(int(300 * max(1.0, SCALE)))
def test_bus_stops_cleanly_on_signals_at_random_moments(tmp_path: Path) -> None:
    _serve_rounds(tmp_path, ["bus", "--port", "0"], "seeker bus: socketcand on", _rounds(150), 2)


@pytest.mark.timeout(int(300 * max(1.0, SCALE)))
@pytest.mark.parametrize("command", ["sim", "bus"])
def test_server_process_exits_0_on_two_sigterms(tmp_path: Path, command: str) -> None:
    """The real processes, as a trial stops its simulator (its own SIGTERM and the
    parent-death signal close together)."""
    ready = {"sim": "seeker sim: listening on", "bus": "seeker bus: socketcand on"}[command]
    rng = random.Random(3)
    for k in range(_rounds(3)):
        child = Child(
            [sys.executable, "-m", "tools.cli", command, "--port", "0"], tmp_path / f"e{k}.txt"
        )
        try:
            child.expect(ready)
            time.sleep(rng.uniform(0.0, 0.05))
            _send(child.proc.pid, PATTERNS[2 + k % 3], rng)
            assert child.wait() == 0, child.err_path.read_text()
            assert not alive(child.proc.pid)
        finally:
            child.close()


def _readable(path: Path) -> None:
    from tools.recording.mcap_read import read_mcap

    if path.exists():  # a signal before the recorder opened leaves no file
        contents = read_mcap(path)  # strict: the summary section and footer are there
        assert contents.complete, path


TRIAL = ["trial", "--twin", "--policy", "optimal", "--coin", "0.4", "--json"]
#: exit codes of a trial stopped by a signal: 0 it had completed, 130 interrupted (a
#: controlled stop, or SIGTERM taken as Ctrl-C before or after the loop)
STOPPED = {0, 130}


@pytest.mark.timeout(int(300 * max(1.0, SCALE)))
def test_twin_trial_stops_cleanly_on_signals_at_random_moments(tmp_path: Path) -> None:
    rng = random.Random(4)
    rounds = _rounds(12)
    out = tmp_path / "t{i}.mcap"
    child = Child(
        [sys.executable, "-c", _LOOP, str(rounds), *TRIAL, "--out", str(out)],
        tmp_path / "err.txt",
    )
    try:
        for i in range(rounds):
            child.expect(f"round {i}")
            time.sleep(rng.uniform(0.0, 1.5))  # imports, bring-up, the loop or the shutdown
            _send(child.proc.pid, rng.choice(PATTERNS), rng)
            line = child.expect(f"exit {i} ")
            code = int(line.split()[2])
            # 143: the child's stand-in for SIGTERM's default action, before the command
            # installed its handlers (the first round's imports)
            assert code in (*STOPPED, 143), (i, child.seen[-10:])
            _readable(tmp_path / f"t{i}.mcap")
        assert child.wait() == 0
        assert children_of(child.proc.pid) == []
    finally:
        child.close()


@pytest.mark.timeout(int(300 * max(1.0, SCALE)))
def test_wire_trial_and_its_simulator_stop_cleanly_on_signals(tmp_path: Path) -> None:
    """Over the wire the trial runs a ``seeker sim`` subprocess; a trial stopped by
    signals leaves no simulator behind and a readable file."""
    rng = random.Random(5)
    for k in range(_rounds(3)):
        out = tmp_path / f"w{k}.mcap"
        child = Child(
            [
                sys.executable,
                "-m",
                "tools.cli",
                *TRIAL[:1],
                "--wire",
                *TRIAL[2:],
                "--out",
                str(out),
            ],
            tmp_path / f"e{k}.txt",
        )
        try:
            sims: set[int] = set()
            end = time.monotonic() + DEADLINE_S
            while not sims:  # the simulator subprocess is up
                assert time.monotonic() < end, "no simulator subprocess appeared"
                assert child.proc.poll() is None, child.err_path.read_text()
                sims.update(children_of(child.proc.pid))
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 1.0))
            _send(child.proc.pid, PATTERNS[2 + k % 3], rng)
            code = child.wait()
            assert code in STOPPED, child.err_path.read_text()
            end = time.monotonic() + DEADLINE_S
            while any(alive(p) for p in sims):  # the simulator stops with its trial
                assert time.monotonic() < end, f"simulator(s) {sims} still running"
                time.sleep(0.05)
            _readable(out)
        finally:
            child.close()


_LATE = r"""
import os, signal, sys
from tools.cli import stop_signal
with stop_signal.StopSignal() as stop:
    os.kill(os.getpid(), signal.SIGTERM)  # the stop request
    assert stop.wait(30), "no stop seen"
stop_signal.ignore_late_stop_signals()
os.kill(os.getpid(), signal.SIGTERM)  # a late one, as the interpreter is about to finalise
os.kill(os.getpid(), signal.SIGINT)
print("still here", flush=True)
"""


def test_a_stop_signal_after_the_command_is_done_is_ignored_on_the_way_out() -> None:
    """Once a stop came, the process's own command line leaves SIGINT/SIGTERM ignored:
    Python's finalisation restores the default action of handled signals (not of ignored
    ones), so a late second SIGTERM would kill a `seeker bus` that stopped cleanly (exit -15,
    seen in a soak run); in-process calls of main(argv) leave the handlers alone."""
    proc = subprocess.run(
        [sys.executable, "-c", _LATE], cwd=ROOT, env=_env(), capture_output=True, text=True,
        timeout=60,
    )
    assert (proc.returncode, proc.stdout) == (0, "still here\n"), proc.stderr
    before = signal.getsignal(signal.SIGTERM)
    from tools.cli import main

    assert main(["bus", "--stats-interval", "-1"]) == 2  # a command line of a test
    assert signal.getsignal(signal.SIGTERM) is before
