"""The simulator over the wire as a real-time citizen (issue 27): ``[sim_control]
rt_priority``, ``lock_memory`` and ``cpu`` follow the controller's rule (drivers.realtime):
asked for when configured, what the OS grants is reported, a refusal is reported with its
reason and never raised; a bad value is refused when the file is loaded.
"""

from __future__ import annotations

import errno
import gc
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from cli_procs import ready_line, running, seeker, stop

import drivers.realtime as rt
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.validation import load_config
from sim.realtime import apply_realtime

CFG = SeekerConfig()
ROOT = Path(__file__).resolve().parents[1]


def _cfg(**sim_control: object) -> SeekerConfig:
    return replace(CFG, sim_control=replace(CFG.sim_control, **sim_control))


@pytest.fixture(autouse=True)
def _restore_interpreter() -> Iterator[None]:
    """apply_realtime freezes the heap (and may lower the switch interval): undo it for the
    tests that run after these in this process."""
    switch = sys.getswitchinterval()
    yield
    gc.unfreeze()
    sys.setswitchinterval(switch)


@pytest.fixture
def idle_thread() -> Iterator[int]:
    """A thread that waits (its native id), stopped after the test."""
    stop_ev = threading.Event()
    t = threading.Thread(target=stop_ev.wait, daemon=True)
    t.start()
    assert t.native_id is not None
    try:
        yield t.native_id
    finally:
        stop_ev.set()
        t.join(5)


def _refuse(*args: object) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_a_refused_priority_is_reported_with_its_reason_not_raised(
    idle_thread: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    monkeypatch.setattr(os, "sched_setaffinity", _refuse)
    switch = sys.getswitchinterval()
    got = apply_realtime(_cfg(rt_priority=50, cpu=0), {"dispatch": idle_thread})
    assert not any(f.startswith(("SCHED_FIFO", "cpu", "GIL")) for f in got.features)
    assert "SCHED_FIFO 50 for dispatch (Operation not permitted)" in got.refused
    assert "SCHED_FIFO 50 for main (Operation not permitted)" in got.refused  # every thread
    assert got.refused[-1] == "cpu 0 (Operation not permitted)"
    assert "refused: SCHED_FIFO 50 for dispatch (Operation not permitted)" in got.describe()
    assert sys.getswitchinterval() == switch  # nothing obtained, nothing changed


def test_no_priority_asked_for_changes_no_thread(idle_thread: int) -> None:
    before = rt.get_policy(idle_thread)
    switch = sys.getswitchinterval()
    got = apply_realtime(CFG, {"dispatch": idle_thread})
    assert rt.get_policy(idle_thread) == before and sys.getswitchinterval() == switch
    assert got.refused == [] and got.features == ["heap frozen"]
    assert got.describe() == "heap frozen"


#: in a process of its own (it raises every thread of its process): a simulator's threads
_GRANTED = """
import os, sys, threading
import drivers.realtime as rt
from dataclasses import replace
from drivers.config import SeekerConfig
from sim.realtime import apply_realtime
if rt.set_fifo(0, 1):
    print("REFUSED"); sys.exit(0)
rt.restore_policy(0, (os.SCHED_OTHER, 0))
cfg = SeekerConfig()
cfg = replace(cfg, sim_control=replace(cfg.sim_control, rt_priority=20))
stop = threading.Event()
t = threading.Thread(target=stop.wait, name="worker")
t.start()
got = apply_realtime(cfg, {"dispatch": t.native_id})
print(got.describe())
print(rt.get_policy(t.native_id) == (os.SCHED_FIFO, 20), rt.get_policy(0) == (os.SCHED_FIFO, 20))
print(sys.getswitchinterval())
stop.set()
"""


def _granted_child(script: str) -> list[str]:
    """The stdout lines of ``script`` in a Python of its own; a skip where the machine does
    not grant SCHED_FIFO (the script prints REFUSED)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, check=True
    ).stdout.splitlines()
    if out[0] == "REFUSED":
        pytest.skip("this machine does not grant SCHED_FIFO (no CAP_SYS_NICE / rtprio limit)")
    return out


def test_a_granted_priority_covers_every_python_thread_and_is_reported() -> None:
    out = _granted_child(_GRANTED)
    assert out[0] == "SCHED_FIFO 20 (main+dispatch), GIL switch 0.2 ms, heap frozen"
    assert out[1] == "True True"
    assert float(out[2]) == pytest.approx(rt.SWITCH_INTERVAL_S)  # µs-rounded by CPython


def test_bad_values_are_refused_at_load(tmp_path: Path) -> None:
    for key, value, allowed in (
        ("rt_priority", "100", "0..99"),
        ("rt_priority", "-1", "0..99"),
        ("cpu", "-2", "-1..4095"),
        ("lock_memory", '"yes"', ""),
    ):
        f = tmp_path / "bad.toml"
        f.write_text(f"[sim_control]\n{key} = {value}\n")
        with pytest.raises(ConfigError, match=f"sim_control.{key} = .*{allowed}"):
            load_config(str(f))


@pytest.mark.slow
def test_seeker_sim_says_what_is_in_effect(tmp_path: Path) -> None:
    f = tmp_path / "rt.toml"
    f.write_text("[sim_control]\nrt_priority = 30\n")
    with running("sim", "--port", "0", "--config", str(f), ready="listening on") as (_, line):
        assert "SCHED_FIFO 30 (main+dispatch+ticker)" in line or "refused: SCHED_FIFO 30" in line
        assert "heap frozen" in line
    proc = seeker("sim", "--port", "0")
    try:
        assert "; realtime: heap frozen; Ctrl-C to stop" in ready_line(proc, "listening on")
    finally:
        stop(proc)


#: the controller's RealtimeContext in a process of its own, beside a writer-like thread
_LOOP = """
import os, sys, threading
import drivers.realtime as rt
from control.pacing import RealtimeContext
if rt.set_fifo(0, 1):
    print("REFUSED"); sys.exit(0)
rt.restore_policy(0, (os.SCHED_OTHER, 0))
stop = threading.Event()
t = threading.Thread(target=stop.wait, name="mcap-recorder")
t.start()
with RealtimeContext(30, False, -1) as ctx:
    loop, writer = rt.get_policy(0), rt.get_policy(t.native_id)
    print(loop == (os.SCHED_FIFO, 30), writer == (os.SCHED_FIFO, 29))
    print(ctx.features)
print(rt.get_policy(0)[0] == rt.get_policy(t.native_id)[0] == os.SCHED_OTHER)
stop.set()
"""


def test_the_controllers_other_threads_run_one_below_the_loop_and_are_restored() -> None:
    out = _granted_child(_LOOP)
    assert out[0] == "True True"
    assert "'SCHED_FIFO 30', 'SCHED_FIFO 29 (1 other threads)'" in out[1]
    assert out[2] == "True"
